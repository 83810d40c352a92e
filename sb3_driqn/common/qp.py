"""The dual quadratic program of DRIQN: weights on the probability simplex for J per-group gradients.

Given the gradients ``G`` (J x d, one row per group) and the losses ``f`` (J) of J groups, this module
finds ``lambda`` on the simplex that minimises ``1/2 * eta * lambda^T G G^T lambda - lambda^T f`` and
returns the descent direction ``-eta * G^T lambda``. It knows nothing of reinforcement learning and can be
tested alone. Only the J x J matrix ``P = G G^T`` (float64) and ``f`` enter a solver, never ``G`` itself.

Three backends:

- ``"cvxpy"`` (default): cvxpy with the Clarabel solver, one parametrised (DPP) problem built once per J
  whose Parameters are a factor ``L`` (``L L^T = P``) and ``f``; every solve only sets new values.
- ``"clarabel"``: the same interior-point solver through Clarabel's own Python API, built once per J and
  re-solved after ``solver.update(P=..., q=...)``.
- ``"exact"``: closed form for J = 2, an exact primal active-set method for larger J (support enumeration
  as its safety net).

Before every solve the problem is normalised: ``mean(f)`` is subtracted (the weights sum to one, so the
optimum is unchanged) and ``eta * P`` and ``f`` are divided by one common scale. Without that step
Clarabel was seen to report ``optimal`` on a badly wrong ``lambda`` for gradients of size 1e-6.

A failure never raises: groups that are inactive or non-finite get ``lambda_j = 0``; a backend answer is
accepted only with status ``optimal`` / ``optimal_inaccurate``, finite weights and an objective no worse
than the best vertex; the weights are clipped to >= 0 and renormalised. Otherwise the solver falls back
to ``"exact"``, then to the previous weights, then to uniform weights, counts the fallback, logs it and
warns once.
"""

from __future__ import annotations

import functools
import itertools
import logging
import time
import warnings
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch as th
from scipy.linalg.lapack import dgesv as _lapack_solve

__all__ = [
    "QP_BACKENDS",
    "SimplexQPResult",
    "SimplexQPSolver",
    "gram_matrix",
    "normalize_simplex_qp",
    "simplex_qp_objective",
    "solve_exact_simplex_qp",
    "solve_simplex_qp",
]

QP_BACKENDS = ("cvxpy", "clarabel", "exact")
ACCEPTED_STATUSES = ("optimal", "optimal_inaccurate")

logger = logging.getLogger(__name__)

# In the normalised problem (entries of P and f at most 1 in absolute value) these are absolute tolerances.
_CURVATURE_TOLERANCE = 1e-12
_KKT_TOLERANCE = 1e-9
_VERTEX_CHECK_TOLERANCE = 1e-6
_MAX_ENUMERATION_GROUPS = 16


ArrayOrTensor = np.ndarray | th.Tensor


@dataclass(frozen=True)
class SimplexQPResult:
    """Answer of one simplex QP solve.

    :param weights: ``lambda`` (float64, shape (J,)): non-negative, sums to one over the groups that entered
        the solve, 0 for inactive or non-finite groups (all zeros when no group was usable).
    :param direction: the descent direction ``-eta * G^T lambda`` with the type, dtype and device of ``G``
        (``None`` when only ``P`` was given).
    :param status: status of the answer: the backend's (``"optimal"``, ``"optimal_inaccurate"``),
        ``"trivial"`` (one group, or nothing to trade off), ``"no_valid_groups"``, or, after a fallback,
        the status of the fallback that produced the weights.
    :param backend: what produced the weights: ``"cvxpy"``, ``"clarabel"``, ``"exact"``, ``"previous"``,
        ``"uniform"``, ``"trivial"`` or ``"none"`` (no usable group).
    :param fallback: whether the requested backend's answer was rejected.
    :param objective: ``1/2 * eta * lambda^T P lambda - lambda^T f`` at the returned weights (original scale).
    :param solve_time: seconds spent in the call (Gram matrix, normalisation, solve and checks).
    :param active: which groups entered the solve (boolean, shape (J,)).
    :param reason: why the requested backend's answer was rejected (empty when it was not).
    :param gram: ``P = G G^T`` (float64, shape (J, J)) that the solve started from, before any group was left
        out (``None`` for a result made without a solve).
    """

    weights: np.ndarray
    direction: ArrayOrTensor | None
    status: str
    backend: str
    fallback: bool
    objective: float
    solve_time: float
    active: np.ndarray
    reason: str = ""
    gram: np.ndarray | None = None

    @property
    def lambda_(self) -> np.ndarray:
        """The simplex weights (``lambda`` is a Python keyword, hence the trailing underscore)."""
        return self.weights


def gram_matrix(gradients: ArrayOrTensor) -> np.ndarray:
    """``P = G G^T`` in float64 as a NumPy array.

    :param gradients: G, shape (J, d), a NumPy array or a torch tensor (any device).
    :return: the J x J Gram matrix.
    """
    if isinstance(gradients, th.Tensor):
        gradients64 = gradients.detach().to(dtype=th.float64)
        return (gradients64 @ gradients64.T).cpu().numpy()
    gradients64 = np.asarray(gradients, dtype=np.float64)
    return gradients64 @ gradients64.T


def simplex_qp_objective(weights: np.ndarray, gram: np.ndarray, losses: np.ndarray, eta: float = 1.0) -> float:
    """``1/2 * eta * w^T P w - w^T f``."""
    weights = np.asarray(weights, dtype=np.float64)
    return float(0.5 * eta * weights @ gram @ weights - weights @ losses)


def normalize_simplex_qp(gram: np.ndarray, losses: np.ndarray, eta: float = 1.0) -> tuple[np.ndarray, np.ndarray, float]:
    """Normalised data with the same minimisers on the simplex: ``(eta * P / s, (f - mean f) / s, s)``.

    ``s`` is the largest of ``eta * max_j P_jj`` (which bounds every ``|eta * P_ij|`` for a Gram matrix) and
    ``max_j |f_j - mean f|``; it is 0 when there is nothing to trade off (then every point is optimal).

    :param gram: P, shape (J, J), symmetric positive semi-definite.
    :param losses: f, shape (J,).
    :param eta: step scale of the dual (> 0).
    :return: normalised P, normalised f, and the scale s.
    """
    scaled_gram = eta * np.asarray(gram, dtype=np.float64)
    losses = np.asarray(losses, dtype=np.float64)
    centred = losses - losses.mean()
    scale = max(float(np.abs(scaled_gram.diagonal()).max()), float(np.abs(centred).max()))
    if scale == 0.0 or not np.isfinite(scale):
        return scaled_gram, centred, scale
    return scaled_gram / scale, centred / scale, scale


# ----------------------------------------------------------------------------------------------------------------------
# The exact backend
# ----------------------------------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=64)
def _sum_zero_basis(size: int) -> np.ndarray:
    """Orthonormal basis (size x size-1) of the vectors whose entries sum to zero."""
    spanning = np.column_stack([np.ones(size), np.eye(size)[:, : size - 1]])
    basis, _ = np.linalg.qr(spanning)
    basis = basis[:, 1:]
    basis.setflags(write=False)
    return basis


def _closed_form_two_groups(p11: float, p12: float, p22: float, f1: float, f2: float) -> float:
    """Weight t of group 1 (lambda = (t, 1 - t)) minimising the dual for J = 2; any scale of P and f.

    ``q(t) = 1/2 (t^2 P11 + 2 t (1 - t) P12 + (1 - t)^2 P22) - t f1 - (1 - t) f2`` has slope
    ``t (P11 - 2 P12 + P22) + P12 - P22 - f1 + f2``, so ``t* = (P22 - P12 + f1 - f2) / |g1 - g2|^2`` clipped to [0, 1];
    without curvature (g1 = g2) the slope's sign picks a vertex.
    """
    curvature = p11 - 2.0 * p12 + p22  # |g_1 - g_2|^2
    slope_at_zero = p12 - p22 - (f1 - f2)  # dq/dt at t = 0
    if curvature > _CURVATURE_TOLERANCE * (p11 + p22):
        return min(1.0, max(0.0, -slope_at_zero / curvature))
    if slope_at_zero < 0.0:
        return 1.0
    if slope_at_zero > 0.0:
        return 0.0
    return 0.5


def _solve_two_groups(gram: np.ndarray, losses: np.ndarray) -> np.ndarray:
    """Closed form for J = 2 (see :func:`_closed_form_two_groups`)."""
    (p11, p12), (_, p22) = gram.tolist()
    t = _closed_form_two_groups(p11, p12, p22, float(losses[0]), float(losses[1]))
    return np.array([t, 1.0 - t])


def _kkt_violation(weights: np.ndarray, gram: np.ndarray, losses: np.ndarray) -> float:
    """Largest violation of the KKT conditions of the normalised simplex QP at ``weights``.

    KKT: ``P w - f = mu 1 + nu`` with ``nu >= 0``, ``nu_j w_j = 0``, ``w >= 0``, ``sum w = 1``.
    """
    gradient = gram @ weights - losses
    support = weights > 0
    mu = float(np.min(gradient[support])) if np.any(support) else float(np.min(gradient))
    multipliers = gradient - mu
    complementarity = float(np.max(np.abs(multipliers * weights)))
    return max(
        float(-np.min(weights)),
        abs(float(np.sum(weights)) - 1.0),
        float(-np.min(multipliers)),
        complementarity,
    )


def _face_step(gram: np.ndarray, losses: np.ndarray, weights: np.ndarray, free: np.ndarray) -> tuple[np.ndarray, bool]:
    """Step from ``weights`` to the minimiser of the objective on the affine hull of the free set.

    Returns ``(step on the free set, is_ray)``. ``is_ray`` marks a direction of zero curvature along which the
    objective decreases without bound on the affine hull: it is followed until a weight reaches zero.
    """
    size = len(free)
    if size == 1:
        return np.zeros(1), False
    sub_gram = gram if size == len(losses) else gram[np.ix_(free, free)]
    # Fast path: the KKT system [[P_FF, 1], [1^T, 0]] [x; -mu] = [f_F; 1] when the face is strictly convex.
    kkt = np.empty((size + 1, size + 1))
    kkt[:size, :size] = sub_gram
    kkt[:size, size] = 1.0
    kkt[size, :size] = 1.0
    kkt[size, size] = 0.0
    rhs = np.empty(size + 1)
    rhs[:size] = losses if size == len(losses) else losses[free]
    rhs[size] = 1.0
    _, _, solution, info = _lapack_solve(kkt, rhs)  # LU with partial pivoting (numpy's solve, less overhead)
    solution = solution[:size]
    # Gaussian elimination is backward stable; a face of (numerically) zero curvature shows as a huge solution.
    if info == 0 and np.max(np.abs(solution)) < 1e6:  # False for NaN as well
        return solution - weights[free], False
    # Robust path: eigen-decomposition of the reduced Hessian in an orthonormal basis of sum-zero directions.
    basis = _sum_zero_basis(size)
    gradient = sub_gram @ weights[free] - losses[free]
    eigenvalues, eigenvectors = np.linalg.eigh(basis.T @ sub_gram @ basis)
    flat = eigenvalues <= _CURVATURE_TOLERANCE * max(1.0, float(eigenvalues[-1]))
    projected = eigenvectors.T @ (basis.T @ gradient)
    if np.any(flat & (np.abs(projected) > _CURVATURE_TOLERANCE)):
        ray = basis @ (-(eigenvectors[:, flat] @ projected[flat]))
        return ray / max(float(np.max(np.abs(ray))), 1e-300), True
    curved = ~flat
    return basis @ (-(eigenvectors[:, curved] @ (projected[curved] / eigenvalues[curved]))), False


def _active_set(
    gram: np.ndarray, losses: np.ndarray, max_iterations: int, initial_support: np.ndarray | None = None
) -> np.ndarray | None:
    """Primal active-set method on the simplex for a positive semi-definite P (normalised data).

    Starts at the uniform weights on ``initial_support`` (default: every index), which is feasible. Each
    iteration moves towards the minimiser of the objective on the affine hull of the free set and drops the
    first weight that reaches zero on the way; at a face minimiser the bound multipliers
    ``nu_i = (P w - f)_i - mu`` decide whether an index re-enters. A good initial support (the previous
    solution's, in training) usually ends the search after one step. Returns ``None`` if it did not converge.
    """
    n_groups = len(losses)
    is_free = np.ones(n_groups, dtype=bool) if initial_support is None else np.asarray(initial_support, dtype=bool).copy()
    if not is_free.any():
        is_free[:] = True
    weights = is_free / float(is_free.sum())
    at_face_minimum = False
    for _ in range(max_iterations):
        free = np.flatnonzero(is_free)
        if not at_face_minimum:
            step, is_ray = _face_step(gram, losses, weights, free)
            at_face_minimum = not is_ray and float(np.max(np.abs(step))) <= 1e-15
        if at_face_minimum:
            if len(free) == n_groups:
                return weights
            gradient = gram @ weights - losses
            multipliers = gradient - float(np.mean(gradient[free]))
            multipliers[free] = np.inf
            entering = int(np.argmin(multipliers))
            if multipliers[entering] >= -1e-12:
                return weights
            is_free[entering] = True
            at_face_minimum = False
            continue
        decreasing = step < 0.0
        if not np.any(decreasing):
            if is_ray:
                return None
            weights[free] += step
            at_face_minimum = True
            continue
        ratios = weights[free][decreasing] / -step[decreasing]
        blocking_position = int(np.argmin(ratios))
        step_length = float(ratios[blocking_position])
        if not is_ray and step_length >= 1.0:
            weights[free] += step
            at_face_minimum = True
            continue
        weights[free] += step_length * step
        blocking = free[np.flatnonzero(decreasing)[blocking_position]]
        weights[blocking] = 0.0
        is_free[blocking] = False
        np.clip(weights, 0.0, None, out=weights)
    return None


def _support_enumeration(gram: np.ndarray, losses: np.ndarray) -> np.ndarray:
    """Exhaustive search over supports: the best point satisfying the KKT conditions (J <= 16)."""
    n_groups = len(losses)
    best_weights, best_value = None, np.inf
    fallback_weights, fallback_value = None, np.inf
    for size in range(1, n_groups + 1):
        for support in itertools.combinations(range(n_groups), size):
            index = np.array(support)
            weights = np.zeros(n_groups)
            if size == 1:
                weights[index] = 1.0
            else:
                basis = _sum_zero_basis(size)
                centre = np.full(size, 1.0 / size)
                sub_gram = gram[np.ix_(index, index)]
                reduced_gradient = basis.T @ (sub_gram @ centre - losses[index])
                reduced_hessian = basis.T @ sub_gram @ basis
                offset, *_ = np.linalg.lstsq(reduced_hessian, -reduced_gradient, rcond=None)
                weights[index] = centre + basis @ offset
            if np.min(weights) < -1e-12:
                continue
            weights = np.clip(weights, 0.0, None)
            weights /= weights.sum()
            value = 0.5 * weights @ gram @ weights - weights @ losses
            if _kkt_violation(weights, gram, losses) <= _KKT_TOLERANCE and value < best_value:
                best_weights, best_value = weights, value
            if value < fallback_value:
                fallback_weights, fallback_value = weights, value
    return best_weights if best_weights is not None else fallback_weights


def solve_exact_simplex_qp(gram: np.ndarray, losses: np.ndarray, initial_support: np.ndarray | None = None) -> np.ndarray:
    """Exact minimiser of ``1/2 w^T P w - w^T f`` on the simplex (data normalised or not).

    Closed form for J <= 2; the active-set method for larger J, replaced by support enumeration (J <= 16)
    if it does not converge.

    :param gram: P, shape (J, J), symmetric positive semi-definite.
    :param losses: f, shape (J,).
    :param initial_support: optional guess of the support (boolean, shape (J,)) to start the active set from.
    :return: the weights, shape (J,).
    """
    gram = np.asarray(gram, dtype=np.float64)
    losses = np.asarray(losses, dtype=np.float64)
    n_groups = len(losses)
    if n_groups == 1:
        return np.ones(1)
    if n_groups == 2:
        return _solve_two_groups(gram, losses)
    # The active-set method stops only at a point that satisfies the KKT conditions (stationary on its face
    # by construction, bound multipliers checked); support enumeration covers the rare non-convergence.
    weights = _active_set(gram, losses, max_iterations=50 + 10 * n_groups, initial_support=initial_support)
    if weights is not None:
        return weights
    if n_groups > _MAX_ENUMERATION_GROUPS:
        raise ArithmeticError(f"active-set method did not converge for J={n_groups}")
    return _support_enumeration(gram, losses)


# ----------------------------------------------------------------------------------------------------------------------
# Interior-point backends (cvxpy + Clarabel, Clarabel directly)
# ----------------------------------------------------------------------------------------------------------------------


def _psd_factor(gram: np.ndarray) -> np.ndarray:
    """A J x J factor L with ``L L^T = P`` (negative eigenvalues from round-off clipped to zero)."""
    eigenvalues, eigenvectors = np.linalg.eigh(gram)
    return eigenvectors * np.sqrt(np.clip(eigenvalues, 0.0, None))


class _CvxpyProblem:
    """The parametrised simplex QP for one J, compiled once by cvxpy (DPP) and re-solved with new values."""

    def __init__(self, n_groups: int, solver_options: dict[str, Any]):
        import cvxpy as cp

        self.factor = cp.Parameter((n_groups, n_groups), name="gram_factor")
        self.losses = cp.Parameter(n_groups, name="losses")
        self.weights = cp.Variable(n_groups, name="weights")
        objective = cp.Minimize(0.5 * cp.sum_squares(self.factor.T @ self.weights) - self.losses @ self.weights)
        self.problem = cp.Problem(objective, [self.weights >= 0, cp.sum(self.weights) == 1])
        if not self.problem.is_dpp():
            raise RuntimeError("the simplex QP is expected to be DPP; cvxpy would recompile it at every solve")
        self.solver_options = solver_options
        # cvxpy builds a Clarabel solver on the first solve and updates it in place afterwards, and the two paths
        # differ in the last bits. One solve on placeholder data here makes every real solve an update, so an
        # answer does not depend on whether the problem is new (e.g. after resuming from a checkpoint).
        self.solve(np.eye(n_groups), np.zeros(n_groups))

    def solve(self, gram: np.ndarray, losses: np.ndarray) -> tuple[np.ndarray | None, str]:
        import cvxpy as cp

        self.factor.value = _psd_factor(gram)
        self.losses.value = losses
        self.problem.solve(solver=cp.CLARABEL, **self.solver_options)
        value = self.weights.value
        return (None if value is None else np.array(value, dtype=np.float64)), str(self.problem.status)


_CLARABEL_STATUS = {"Solved": "optimal", "AlmostSolved": "optimal_inaccurate"}


class _ClarabelProblem:
    """The simplex QP for one J as a persistent Clarabel solver, re-solved after ``update(P, q)``."""

    def __init__(self, n_groups: int, solver_options: dict[str, Any]):
        import clarabel
        from scipy import sparse

        self.n_groups = n_groups
        # Upper triangle of P in compressed-column order: column j holds rows 0..j. For a symmetric P that is
        # the lower triangle in row-major order, i.e. P[np.tril_indices(J)].
        self.triangle = np.tril_indices(n_groups)
        rows = np.concatenate([np.arange(j + 1) for j in range(n_groups)])
        indptr = np.concatenate([[0], np.cumsum(np.arange(1, n_groups + 1))])
        self.gram_pattern = sparse.csc_matrix(
            (np.ones(len(rows)), rows, indptr), shape=(n_groups, n_groups)
        )  # explicit entries everywhere so that any P can be written into the pattern later
        # sum(w) = 1 (zero cone), -w <= 0 (non-negative cone)
        constraints = sparse.csc_matrix(np.vstack([np.ones((1, n_groups)), -np.eye(n_groups)]))
        bounds = np.concatenate([[1.0], np.zeros(n_groups)])
        cones = [clarabel.ZeroConeT(1), clarabel.NonnegativeConeT(n_groups)]
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.presolve_enable = False  # required for data updates
        settings.input_sparse_dropzeros = False
        for name, value in solver_options.items():
            setattr(settings, name, value)
        self._build = lambda gram_data, linear: clarabel.DefaultSolver(
            sparse.csc_matrix((gram_data, self.gram_pattern.indices, self.gram_pattern.indptr), shape=(n_groups, n_groups)),
            linear,
            constraints,
            bounds,
            cones,
            settings,
        )
        self.solver = self._build(np.eye(n_groups)[self.triangle], np.zeros(n_groups))
        self.updates_allowed = bool(self.solver.is_data_update_allowed())

    def __getstate__(self) -> dict[str, Any]:
        raise TypeError("a Clarabel solver cannot be pickled; the QP solver rebuilds it on first use")

    def solve(self, gram: np.ndarray, losses: np.ndarray) -> tuple[np.ndarray | None, str]:
        gram_data = np.ascontiguousarray(gram[self.triangle])
        linear = -np.asarray(losses, dtype=np.float64)
        if self.updates_allowed:
            self.solver.update(P=gram_data, q=linear)
        else:
            self.solver = self._build(gram_data, linear)
        solution = self.solver.solve()
        status_name = str(solution.status)
        status = _CLARABEL_STATUS.get(status_name, status_name.lower())
        weights = np.array(solution.x, dtype=np.float64) if solution.x is not None else None
        return weights, status


# ----------------------------------------------------------------------------------------------------------------------
# The stateful solver and the one-shot function
# ----------------------------------------------------------------------------------------------------------------------


@dataclass
class _FallbackState:
    count: int = 0
    reasons: Counter = field(default_factory=Counter)
    warned: bool = False


class SimplexQPSolver:
    """Reusable simplex QP solver: caches one compiled problem per number of groups and counts fallbacks.

    :param backend: ``"cvxpy"`` (cvxpy + Clarabel, default), ``"clarabel"`` (Clarabel's own API) or ``"exact"``.
    :param eta: the step scale of the dual, ``> 0`` (1 in the paper).
    :param solver_options: extra options for the backend (keyword arguments of ``cvxpy.Problem.solve`` for
        ``"cvxpy"``, attributes of ``clarabel.DefaultSettings`` for ``"clarabel"``; unused by ``"exact"``).
    :param warn: emit a ``RuntimeWarning`` the first time a fallback happens.
    """

    def __init__(
        self, backend: str = "cvxpy", eta: float = 1.0, solver_options: dict[str, Any] | None = None, warn: bool = True
    ):
        if backend not in QP_BACKENDS:
            raise ValueError(f"backend={backend!r} is not supported; choose one of {QP_BACKENDS}")
        if not (isinstance(eta, int | float) and np.isfinite(eta) and eta > 0):
            raise ValueError(f"eta={eta!r} must be a finite number > 0")
        if backend == "cvxpy":
            import cvxpy as cp

            if "CLARABEL" not in cp.installed_solvers():
                raise ValueError("backend='cvxpy' needs the Clarabel solver for cvxpy; install `clarabel`")
        self.backend = backend
        self.eta = float(eta)
        self.solver_options = dict(solver_options or {})
        self.warn = warn
        self.n_calls = 0
        self._problems: dict[int, _CvxpyProblem | _ClarabelProblem] = {}
        self._fallbacks = _FallbackState()
        self._previous_weights: np.ndarray | None = None

    # Compiled problems hold solver handles; rebuild them after unpickling rather than pickling them.
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_problems"] = {}
        return state

    @property
    def n_fallbacks(self) -> int:
        """How many solves used a fallback instead of the requested backend's answer."""
        return self._fallbacks.count

    @property
    def fallback_reasons(self) -> Counter:
        """Why the backend's answers were rejected (reason -> count)."""
        return self._fallbacks.reasons

    def _problem(self, n_groups: int) -> _CvxpyProblem | _ClarabelProblem:
        problem = self._problems.get(n_groups)
        if problem is None:
            problem_class = _CvxpyProblem if self.backend == "cvxpy" else _ClarabelProblem
            problem = problem_class(n_groups, self.solver_options)
            self._problems[n_groups] = problem
        return problem

    def solve(self, gradients: ArrayOrTensor, losses: ArrayOrTensor, active: ArrayOrTensor | None = None) -> SimplexQPResult:
        """Solve the simplex QP for the per-group gradients ``G`` and losses ``f``.

        :param gradients: G, shape (J, d), NumPy array or torch tensor.
        :param losses: f, shape (J,).
        :param active: optional boolean mask (J,) of the groups to use (e.g. those with data); the others get
            weight 0.
        :return: the result, with ``direction = -eta * G^T lambda`` of the same type as ``G``.
        """
        if gradients.ndim != 2:
            raise ValueError(f"gradients must have shape (J, d); got shape {tuple(gradients.shape)}")
        start = time.perf_counter()
        gram = gram_matrix(gradients)
        # A row of G with a NaN or an infinity gives a non-finite P_jj, so P's diagonal tells which rows are usable.
        result = self._solve(gram, losses, active, np.isfinite(gram.diagonal()), start)
        used = result.weights > 0
        if isinstance(gradients, th.Tensor):
            weights = th.as_tensor(result.weights, dtype=gradients.dtype, device=gradients.device)
            if not used.all():  # 0 * NaN would spread NaN from a dropped row
                gradients = th.where(th.as_tensor(used, device=gradients.device)[:, None], gradients, 0.0)
            direction = -self.eta * (weights @ gradients)
        else:
            gradients = np.asarray(gradients, dtype=np.float64)
            if not used.all():
                gradients = np.where(used[:, None], gradients, 0.0)
            direction = -self.eta * (result.weights @ gradients)
        object.__setattr__(result, "direction", direction)  # the result was created here: fill in the frozen fields
        object.__setattr__(result, "gram", gram)
        object.__setattr__(result, "solve_time", time.perf_counter() - start)
        return result

    def solve_gram(self, gram: np.ndarray, losses: ArrayOrTensor, active: ArrayOrTensor | None = None) -> SimplexQPResult:
        """Solve from ``P = G G^T`` directly (no direction is returned).

        A group whose row of P holds a non-finite entry is left out (weight 0).

        :param gram: P, shape (J, J).
        :param losses: f, shape (J,).
        :param active: optional boolean mask (J,) of the groups to use.
        """
        start = time.perf_counter()
        gram = np.asarray(gram, dtype=np.float64)
        if gram.ndim != 2 or gram.shape[0] != gram.shape[1]:
            raise ValueError(f"gram must be a square (J, J) matrix; got shape {gram.shape}")
        result = self._solve(gram, losses, active, np.isfinite(gram).all(axis=1), start)
        object.__setattr__(result, "gram", gram)
        return result

    def _solve(
        self, gram: np.ndarray, losses: ArrayOrTensor, active: ArrayOrTensor | None, finite_rows: np.ndarray, start: float
    ) -> SimplexQPResult:
        self.n_calls += 1
        losses = (losses.detach().cpu().numpy() if isinstance(losses, th.Tensor) else np.asarray(losses)).astype(np.float64)
        n_groups = gram.shape[0]
        if losses.shape != (n_groups,):
            raise ValueError(f"losses must have shape ({n_groups},) to match the gradients; got shape {losses.shape}")
        mask = np.ones(n_groups, dtype=bool) if active is None else np.asarray(active, dtype=bool).reshape(-1)
        if mask.shape != (n_groups,):
            raise ValueError(f"active must be a boolean mask of shape ({n_groups},); got shape {mask.shape}")
        # With finite rows of G, P_ij is finite whenever P_ii and P_jj are (Cauchy-Schwarz).
        valid = mask & finite_rows & np.isfinite(losses) & np.isfinite(gram.diagonal())
        all_valid = bool(valid.all())
        index = np.arange(n_groups) if all_valid else np.flatnonzero(valid)
        raw_gram = gram if all_valid else gram[np.ix_(index, index)]
        raw_losses = losses if all_valid else losses[index]

        def finish(sub_weights: np.ndarray, status: str, backend: str, fallback: bool, reason: str = "") -> SimplexQPResult:
            if all_valid:
                weights = sub_weights
            else:
                weights = np.zeros(n_groups)
                weights[index] = sub_weights
            objective = simplex_qp_objective(sub_weights, raw_gram, raw_losses, self.eta) if len(index) else 0.0
            if len(index):
                self._previous_weights = weights
            return SimplexQPResult(
                weights, None, status, backend, fallback, objective, time.perf_counter() - start, valid, reason
            )

        if len(index) == 0:
            self._record_fallback("no_valid_groups")
            return finish(np.zeros(0), "no_valid_groups", "none", True, "no_valid_groups")
        if len(index) == 1:
            return finish(np.ones(1), "trivial", "trivial", False)
        if self.backend == "exact" and len(index) == 2:
            # The closed form needs no normalisation: it is invariant to the scale of P and f and uses f1 - f2.
            (p11, p12), (_, p22) = (self.eta * raw_gram).tolist()
            f1, f2 = raw_losses.tolist()
            if p11 + p22 == 0.0 and f1 == f2:
                return finish(np.full(2, 0.5), "trivial", "trivial", False)
            t = _closed_form_two_groups(p11, p12, p22, f1, f2)
            return finish(np.array([t, 1.0 - t]), "optimal", "exact", False)
        sub_gram, sub_losses, scale = normalize_simplex_qp(raw_gram, raw_losses, self.eta)
        if scale == 0.0:
            return finish(np.full(len(index), 1.0 / len(index)), "trivial", "trivial", False)
        if not np.isfinite(scale):
            reason = "non_finite_scale"
            self._record_fallback(reason)
            return finish(np.full(len(index), 1.0 / len(index)), "uniform", "uniform", True, reason)

        reason = ""
        if self.backend != "exact":
            candidate, status, reason = self._interior_point(sub_gram, sub_losses)
            if candidate is not None:
                return finish(candidate, status, self.backend, False)
        previous = self._previous_weights
        warm_start = previous[index] > 0 if previous is not None and len(previous) == n_groups else None
        try:
            candidate = solve_exact_simplex_qp(sub_gram, sub_losses, initial_support=warm_start)
            exact_reason = "" if np.all(np.isfinite(candidate)) else "exact_non_finite"
        except (ArithmeticError, np.linalg.LinAlgError, ValueError) as error:
            candidate, exact_reason = None, f"exact_error:{type(error).__name__}"
        if not exact_reason:
            candidate = np.clip(candidate, 0.0, None)
            candidate /= candidate.sum()
            if self.backend == "exact":
                return finish(candidate, "optimal", "exact", False)
            self._record_fallback(reason)
            return finish(candidate, "optimal", "exact", True, reason)
        reason = f"{reason}+{exact_reason}" if reason else exact_reason
        self._record_fallback(reason)
        previous = self._previous_weights
        if previous is not None and len(previous) == n_groups and previous[index].sum() > 0:
            return finish(previous[index] / previous[index].sum(), "previous", "previous", True, reason)
        return finish(np.full(len(index), 1.0 / len(index)), "uniform", "uniform", True, reason)

    def _interior_point(self, gram: np.ndarray, losses: np.ndarray) -> tuple[np.ndarray | None, str, str]:
        """Run the interior-point backend on normalised data; ``(weights or None, status, rejection reason)``."""
        try:
            candidate, status = self._problem(len(losses)).solve(gram, losses)
        except Exception as error:  # noqa: BLE001 -- any solver error must fall back, never stop training
            logger.info("simplex QP backend %s raised %r", self.backend, error)
            return None, "error", f"error:{type(error).__name__}"
        except BaseException as error:  # Rust panics surface as pyo3 PanicException (a BaseException)
            if type(error).__name__ != "PanicException":
                raise
            return None, "error", "error:PanicException"
        if status not in ACCEPTED_STATUSES:
            return None, status, f"status:{status}"
        candidate, reason = _checked(candidate, status, gram, losses)
        return candidate, status, reason

    def _record_fallback(self, reason: str) -> None:
        self._fallbacks.count += 1
        self._fallbacks.reasons[reason] += 1
        logger.info("simplex QP fallback (%s) with backend %s", reason, self.backend)
        if self.warn and not self._fallbacks.warned:
            self._fallbacks.warned = True
            warnings.warn(
                f"simplex QP backend {self.backend!r} failed ({reason}); using a fallback. "
                "Further fallbacks are counted (SimplexQPSolver.n_fallbacks) without warning.",
                RuntimeWarning,
                stacklevel=3,
            )


def _checked(candidate: np.ndarray | None, status: str, gram: np.ndarray, losses: np.ndarray) -> tuple[np.ndarray | None, str]:
    """Clip and renormalise a candidate; reject it if non-finite or worse than the best vertex."""
    if candidate is None:
        return None, f"no_value:{status}"
    candidate = np.asarray(candidate, dtype=np.float64).reshape(-1)
    if candidate.shape != losses.shape or not np.all(np.isfinite(candidate)):
        return None, "non_finite_weights"
    candidate = np.clip(candidate, 0.0, None)
    total = float(candidate.sum())
    if not total > 0.0:
        return None, "zero_weights"
    candidate = candidate / total
    value = 0.5 * candidate @ gram @ candidate - candidate @ losses
    best_vertex = float(np.min(0.5 * np.diag(gram) - losses))
    if value > best_vertex + _VERTEX_CHECK_TOLERANCE:
        return None, "worse_than_vertex"
    return candidate, ""


def solve_simplex_qp(
    gradients: ArrayOrTensor,
    losses: ArrayOrTensor,
    eta: float = 1.0,
    backend: str = "cvxpy",
    *,
    active: ArrayOrTensor | None = None,
    solver_options: dict[str, Any] | None = None,
) -> SimplexQPResult:
    """One-shot solve of ``min_{lambda in simplex} 1/2 eta lambda^T G G^T lambda - lambda^T f``.

    Builds a fresh :class:`SimplexQPSolver`; for repeated solves (training) keep one solver object so the
    compiled problem is reused.

    :param gradients: G, shape (J, d), NumPy array or torch tensor.
    :param losses: f, shape (J,).
    :param eta: step scale of the dual (> 0).
    :param backend: ``"cvxpy"``, ``"clarabel"`` or ``"exact"``.
    :param active: optional boolean mask (J,) of the groups to use.
    :param solver_options: extra options for the backend (see :class:`SimplexQPSolver`).
    :return: the result (weights, direction ``-eta G^T lambda``, status, backend, fallback flag, ...).
    """
    return SimplexQPSolver(backend=backend, eta=eta, solver_options=solver_options).solve(gradients, losses, active=active)
