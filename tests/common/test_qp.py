"""Tests of the simplex QP solver: every backend against an independent brute-force reference, failures."""

from __future__ import annotations

import itertools
import pickle
import warnings

import numpy as np
import pytest
import torch as th
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from sb3_driqn.common import qp
from sb3_driqn.common.qp import QP_BACKENDS, SimplexQPSolver, solve_simplex_qp

# ----------------------------------------------------------------------------------------------------------------------
# An independent reference: enumerate every support, solve its KKT system by least squares, keep the best
# point that is feasible and KKT-optimal. Written without any code of the module under test.
# ----------------------------------------------------------------------------------------------------------------------


def reference_normalised(gram: np.ndarray, losses: np.ndarray, eta: float) -> tuple[np.ndarray, np.ndarray, float]:
    centred = losses - losses.mean()
    scale = max(np.max(np.abs(eta * gram)), np.max(np.abs(centred)))
    if scale == 0:
        return eta * gram, centred, 1.0
    return eta * gram / scale, centred / scale, scale


def brute_force_weights(gram: np.ndarray, losses: np.ndarray, eta: float = 1.0) -> np.ndarray:
    n_groups = len(losses)
    scaled_gram, scaled_losses, _ = reference_normalised(gram, losses, eta)
    best, best_value = None, np.inf
    for size in range(1, n_groups + 1):
        for support in itertools.combinations(range(n_groups), size):
            support = list(support)
            kkt = np.zeros((size + 1, size + 1))
            kkt[:size, :size] = scaled_gram[np.ix_(support, support)]
            kkt[:size, size] = -1.0
            kkt[size, :size] = 1.0
            rhs = np.concatenate([scaled_losses[support], [1.0]])
            solution, *_ = np.linalg.lstsq(kkt, rhs, rcond=1e-13)
            if np.max(np.abs(kkt @ solution - rhs)) > 1e-9:
                continue  # inconsistent: no stationary point on this face
            weights = np.zeros(n_groups)
            weights[support] = solution[:size]
            if weights.min() < -1e-12:
                continue
            weights = np.clip(weights, 0, None)
            weights /= weights.sum()
            gradient = scaled_gram @ weights - scaled_losses
            mu = solution[size]
            if np.min(gradient - mu) < -1e-9:
                continue
            value = 0.5 * weights @ scaled_gram @ weights - weights @ scaled_losses
            if value < best_value:
                best, best_value = weights, value
    assert best is not None
    return best


def objective(weights: np.ndarray, gram: np.ndarray, losses: np.ndarray, eta: float = 1.0) -> float:
    """The dual objective up to the constant -mean(f) (weights sum to one), to avoid cancellation at f ~ 1e4."""
    return 0.5 * eta * weights @ gram @ weights - weights @ (losses - losses.mean())


# ----------------------------------------------------------------------------------------------------------------------
# Test problems
# ----------------------------------------------------------------------------------------------------------------------


def _cases() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(12345)
    cases: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for n_groups in (2, 3, 4, 8):
        cases[f"random_J{n_groups}"] = rng.standard_normal((n_groups, 40)), rng.standard_normal(n_groups)
    base = rng.standard_normal(40)
    cases["correlated_J4"] = base + 0.05 * rng.standard_normal((4, 40)), rng.standard_normal(4) * 0.1
    direction = rng.standard_normal(40)
    cases["colinear_J4"] = np.outer([1.0, -0.5, 2.0, 0.3], direction), rng.standard_normal(4)
    cases["colinear_same_sign_J3"] = np.outer([1.0, 2.0, 3.0], direction), np.array([0.5, 0.1, -0.2])
    cases["identical_rows_J3"] = np.tile(direction, (3, 1)), rng.standard_normal(3)
    partial = rng.standard_normal((4, 40))
    partial[2] = partial[0]
    cases["two_identical_rows_J4"] = partial, np.array([0.3, -0.1, 0.3, 0.2])
    cases["zero_gradients_J3"] = np.zeros((3, 40)), rng.standard_normal(3)
    cases["zero_gradients_equal_losses_J3"] = np.zeros((3, 40)), np.full(3, 2.5)
    cases["tiny_1e-6_J4"] = 1e-6 * rng.standard_normal((4, 40)), 1e-6 * rng.standard_normal(4)
    cases["tiny_gradients_unit_losses_J3"] = 1e-6 * rng.standard_normal((3, 40)), 1e-9 * rng.standard_normal(3)
    cases["large_1e3_J4"] = 1e3 * rng.standard_normal((4, 40)), 1e3 * rng.standard_normal(4)
    cases["losses_around_1e4_J4"] = rng.standard_normal((4, 40)), 1e4 + rng.standard_normal(4)
    cases["losses_around_1e4_tiny_gradients_J3"] = 1e-3 * rng.standard_normal((3, 40)), 1e4 + 1e-6 * rng.standard_normal(3)
    cases["rank_deficient_d2_J6"] = rng.standard_normal((6, 2)), rng.standard_normal(6)
    cases["one_group"] = rng.standard_normal((1, 40)), np.array([3.0])
    return cases


CASES = _cases()


def _check_against_reference(
    name: str, gradients: np.ndarray, losses: np.ndarray, result: qp.SimplexQPResult, tolerance: float, eta: float = 1.0
):
    gram = gradients @ gradients.T
    reference = brute_force_weights(gram, losses, eta)
    _, _, scale = reference_normalised(gram, losses, eta)
    weights = result.weights
    assert np.all(weights >= 0), name
    assert weights.sum() == pytest.approx(1.0, abs=1e-12), name
    # the objective on the original scale, relative to the problem's scale
    gap = abs(objective(weights, gram, losses, eta) - objective(reference, gram, losses, eta))
    assert gap <= tolerance * scale, f"{name}: objective gap {gap:.3g} > {tolerance:g} * {scale:.3g}"
    # G^T lambda is unique even where lambda is not; relative to the largest gradient
    gradient_scale = max(np.linalg.norm(gradients, axis=1).max(), np.finfo(float).tiny)
    difference = np.linalg.norm(gradients.T @ weights - gradients.T @ reference) / gradient_scale
    assert difference <= 1e-7, f"{name}: G^T lambda differs by {difference:.3g} (relative)"
    np.testing.assert_allclose(result.direction, -eta * gradients.T @ weights, rtol=1e-12, atol=1e-300)
    return difference, gap / scale


@pytest.mark.parametrize("name", list(CASES))
def test_exact_matches_brute_force_reference(name):
    gradients, losses = CASES[name]
    result = solve_simplex_qp(gradients, losses, backend="exact")
    assert not result.fallback
    _check_against_reference(name, gradients, losses, result, tolerance=1e-9)


@pytest.mark.parametrize("backend", ["cvxpy", "clarabel"])
def test_interior_point_backends_match_reference(backend):
    solver = SimplexQPSolver(backend=backend)
    worst_direction, worst_objective = 0.0, 0.0
    for name, (gradients, losses) in CASES.items():
        result = solver.solve(gradients, losses)
        assert not result.fallback, f"{name}: {backend} fell back ({result.reason})"
        assert result.backend in (backend, "trivial")
        gram = gradients @ gradients.T
        reference = brute_force_weights(gram, losses)
        _, _, scale = reference_normalised(gram, losses, 1.0)
        gap = abs(objective(result.weights, gram, losses) - objective(reference, gram, losses)) / scale
        gradient_scale = max(np.linalg.norm(gradients, axis=1).max(), np.finfo(float).tiny)
        difference = np.linalg.norm(gradients.T @ (result.weights - reference)) / gradient_scale
        assert gap <= 1e-4, f"{name}: objective gap {gap:.3g}"
        assert difference <= 1e-4, f"{name}: G^T lambda differs by {difference:.3g} (relative)"
        worst_direction, worst_objective = max(worst_direction, difference), max(worst_objective, gap)
    assert solver.n_fallbacks == 0


def test_backends_agree_with_each_other_on_direction():
    gradients, losses = CASES["random_J8"]
    directions = {backend: solve_simplex_qp(gradients, losses, backend=backend).direction for backend in QP_BACKENDS}
    for backend in ("cvxpy", "clarabel"):
        np.testing.assert_allclose(directions[backend], directions["exact"], atol=1e-4 * np.abs(gradients).max())


def test_two_group_closed_form_by_hand():
    # g1 = (1, 0), g2 = (0, 1), f equal: lambda = (1/2, 1/2), direction = -(1/2, 1/2)
    result = solve_simplex_qp(np.eye(2), np.zeros(2), backend="exact")
    np.testing.assert_allclose(result.weights, [0.5, 0.5])
    np.testing.assert_allclose(result.direction, [-0.5, -0.5])
    # a much larger loss in group 0 moves all weight there: t* = (1 - 0 + 5 - 0) / 2 > 1
    result = solve_simplex_qp(np.eye(2), np.array([5.0, 0.0]), backend="exact")
    np.testing.assert_allclose(result.weights, [1.0, 0.0])
    # interior optimum t* = (P22 - P12 + f1 - f2) / (P11 - 2 P12 + P22) = (1 + 0.5) / 2
    result = solve_simplex_qp(np.eye(2), np.array([0.5, 0.0]), backend="exact")
    np.testing.assert_allclose(result.weights, [0.75, 0.25])


def test_eta_scales_the_quadratic_term():
    gradients, losses = CASES["random_J4"]
    for backend in QP_BACKENDS:
        result = solve_simplex_qp(gradients, losses, eta=3.0, backend=backend)
        reference = brute_force_weights(gradients @ gradients.T, losses, eta=3.0)
        np.testing.assert_allclose(gradients.T @ result.weights, gradients.T @ reference, atol=1e-4)
        np.testing.assert_allclose(result.direction, -3.0 * gradients.T @ result.weights, rtol=1e-12)


def test_torch_input_gives_torch_direction():
    gradients, losses = CASES["random_J3"]
    tensor = th.as_tensor(gradients, dtype=th.float32)
    result = solve_simplex_qp(tensor, th.as_tensor(losses), backend="exact")
    assert isinstance(result.direction, th.Tensor)
    assert result.direction.dtype == th.float32 and result.direction.shape == (40,)
    expected = -(th.as_tensor(result.weights, dtype=th.float32) @ tensor)
    assert th.allclose(result.direction, expected)
    # P is formed in float64 from the float32 gradients
    np.testing.assert_allclose(qp.gram_matrix(tensor), tensor.double().numpy() @ tensor.double().numpy().T, rtol=1e-12)


def test_normalisation_keeps_the_minimiser():
    gradients, losses = CASES["random_J4"]
    gram = gradients @ gradients.T
    normalised_gram, normalised_losses, scale = qp.normalize_simplex_qp(gram, losses + 1e4, eta=2.0)
    assert np.abs(normalised_gram).max() <= 1.0 + 1e-12 and np.abs(normalised_losses).max() <= 1.0 + 1e-12
    assert normalised_losses.mean() == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(
        qp.solve_exact_simplex_qp(normalised_gram, normalised_losses), brute_force_weights(gram, losses, eta=2.0), atol=1e-9
    )


# ----------------------------------------------------------------------------------------------------------------------
# Solver object: caching, DPP, pickling
# ----------------------------------------------------------------------------------------------------------------------


def test_cvxpy_problem_is_built_once_per_group_count_and_is_dpp():
    solver = SimplexQPSolver("cvxpy")
    rng = np.random.default_rng(0)
    first = solver.solve(rng.standard_normal((3, 10)), rng.standard_normal(3))
    problem = solver._problems[3]
    assert problem.problem.is_dpp()
    for _ in range(3):
        gradients, losses = rng.standard_normal((3, 10)), rng.standard_normal(3)
        result = solver.solve(gradients, losses)
        assert solver._problems[3] is problem  # re-solved with new parameter values, not rebuilt
        reference = brute_force_weights(gradients @ gradients.T, losses)
        np.testing.assert_allclose(gradients.T @ result.weights, gradients.T @ reference, atol=1e-5)
    solver.solve(rng.standard_normal((2, 10)), rng.standard_normal(2))
    assert set(solver._problems) == {2, 3}
    assert first.backend == "cvxpy" and solver.n_calls == 5


def test_clarabel_backend_updates_data_in_place():
    solver = SimplexQPSolver("clarabel")
    rng = np.random.default_rng(1)
    solver.solve(rng.standard_normal((4, 10)), rng.standard_normal(4))
    problem = solver._problems[4]
    assert problem.updates_allowed
    handle = problem.solver
    gradients, losses = rng.standard_normal((4, 10)), rng.standard_normal(4)
    result = solver.solve(gradients, losses)
    assert problem.solver is handle
    reference = brute_force_weights(gradients @ gradients.T, losses)
    np.testing.assert_allclose(gradients.T @ result.weights, gradients.T @ reference, atol=1e-5)


@pytest.mark.parametrize("backend", QP_BACKENDS)
def test_solver_pickles_and_keeps_working(backend):
    solver = SimplexQPSolver(backend, eta=0.5)
    gradients, losses = CASES["random_J3"]
    before = solver.solve(gradients, losses)
    restored = pickle.loads(pickle.dumps(solver))
    assert restored.eta == 0.5 and restored.n_calls == 1
    after = restored.solve(gradients, losses)
    np.testing.assert_allclose(after.weights, before.weights, atol=1e-6)


# ----------------------------------------------------------------------------------------------------------------------
# Failure handling
# ----------------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("backend", QP_BACKENDS)
def test_non_finite_and_inactive_groups_get_zero_weight(backend):
    rng = np.random.default_rng(3)
    gradients, losses = rng.standard_normal((4, 12)), rng.standard_normal(4)
    gradients[1, 3] = np.nan
    losses[2] = np.inf
    result = solve_simplex_qp(gradients, losses, backend=backend, active=[True, True, True, False])
    assert result.weights[1] == 0 and result.weights[2] == 0 and result.weights[3] == 0
    assert result.weights[0] == pytest.approx(1.0)
    assert np.all(np.isfinite(result.direction))
    np.testing.assert_allclose(result.direction, -gradients[0])
    assert list(result.active) == [True, False, False, False]

    gradients[3, 0] = np.nan
    result = solve_simplex_qp(gradients, losses, backend=backend, active=[True, True, True, True])
    sub = [0]
    assert result.weights[sub].sum() == pytest.approx(1.0)
    result = solve_simplex_qp(gradients[[0, 3]], losses[[0, 3]], backend=backend)
    np.testing.assert_allclose(result.weights, [1.0, 0.0])


def test_no_usable_group_returns_zero_direction():
    with pytest.warns(RuntimeWarning, match="fallback"):
        result = solve_simplex_qp(np.full((2, 3), np.nan), np.zeros(2), backend="exact")
    assert result.status == "no_valid_groups" and result.fallback
    np.testing.assert_array_equal(result.weights, [0.0, 0.0])
    np.testing.assert_array_equal(result.direction, np.zeros(3))


class _Raising:
    def __init__(self, error):
        self.error = error

    def solve(self, gram, losses):
        raise self.error


class _Returning:
    def __init__(self, weights, status):
        self.weights, self.status = weights, status

    def solve(self, gram, losses):
        return (None if self.weights is None else np.array(self.weights, dtype=float)), self.status


def _failing_solver(backend, stub, n_groups=3):
    solver = SimplexQPSolver(backend)
    solver._problems[n_groups] = stub
    return solver


@pytest.mark.parametrize(
    "stub, reason",
    [
        (_Raising(__import__("cvxpy").error.SolverError("boom")), "error:SolverError"),
        (_Raising(ValueError("bad")), "error:ValueError"),
        (_Returning([0.2, 0.3, 0.5], "user_limit"), "status:user_limit"),  # cvxpy fills a value with user_limit
        (_Returning([0.2, np.nan, 0.5], "optimal"), "non_finite_weights"),
        (_Returning(None, "optimal"), "no_value:optimal"),
        (_Returning([0.0, 0.0, 0.0], "optimal"), "zero_weights"),
        (_Returning([1.0, 0.0, 0.0], "optimal"), "worse_than_vertex"),  # a wrong answer reported as optimal
    ],
)
def test_backend_failures_fall_back_to_exact(stub, reason):
    gradients = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    losses = np.array([-5.0, 0.0, 0.0])  # vertex 0 is far from optimal
    solver = _failing_solver("cvxpy", stub)
    with pytest.warns(RuntimeWarning, match="fallback"):
        result = solver.solve(gradients, losses)
    assert result.fallback and result.backend == "exact" and result.reason == reason
    np.testing.assert_allclose(result.weights, brute_force_weights(gradients @ gradients.T, losses), atol=1e-9)
    assert solver.n_fallbacks == 1 and solver.fallback_reasons[reason] == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # warned once only
        solver.solve(gradients, losses)
    assert solver.n_fallbacks == 2


def test_clipping_and_renormalisation_of_slightly_infeasible_answers():
    gradients = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    losses = np.zeros(3)
    optimum = brute_force_weights(gradients @ gradients.T, losses)
    noisy = optimum * 1.001 - 1e-9
    solver = _failing_solver("cvxpy", _Returning(noisy, "optimal_inaccurate"))
    result = solver.solve(gradients, losses)
    assert not result.fallback and result.status == "optimal_inaccurate"
    assert np.all(result.weights >= 0) and result.weights.sum() == pytest.approx(1.0, abs=1e-15)


def test_exact_failure_falls_back_to_previous_then_uniform(monkeypatch):
    gradients, losses = CASES["random_J3"]
    solver = SimplexQPSolver("exact", warn=False)
    good = solver.solve(gradients, losses)

    def broken(*args, **kwargs):
        raise ArithmeticError("did not converge")

    monkeypatch.setattr(qp, "solve_exact_simplex_qp", broken)
    result = solver.solve(gradients, losses)
    assert result.backend == "previous" and result.fallback
    np.testing.assert_allclose(result.weights, good.weights)
    fresh = SimplexQPSolver("clarabel", warn=False)
    fresh._problems[3] = _Raising(RuntimeError("no"))
    result = fresh.solve(gradients, losses)
    assert result.backend == "uniform" and result.fallback
    np.testing.assert_allclose(result.weights, np.full(3, 1 / 3))
    assert result.reason == "error:RuntimeError+exact_error:ArithmeticError"


def test_invalid_arguments_are_rejected_with_clear_messages():
    with pytest.raises(ValueError, match="backend='gurobi'"):
        SimplexQPSolver("gurobi")
    with pytest.raises(ValueError, match="eta=0"):
        SimplexQPSolver("exact", eta=0)
    with pytest.raises(ValueError, match=r"shape \(J, d\)"):
        solve_simplex_qp(np.ones(3), np.ones(3), backend="exact")
    with pytest.raises(ValueError, match=r"losses must have shape \(2,\)"):
        solve_simplex_qp(np.ones((2, 3)), np.ones(3), backend="exact")
    with pytest.raises(ValueError, match="active must be"):
        solve_simplex_qp(np.ones((2, 3)), np.ones(2), backend="exact", active=[True])


def test_support_enumeration_agrees_with_active_set():
    rng = np.random.default_rng(7)
    for _ in range(20):
        n_groups = int(rng.integers(3, 7))
        gradients = rng.standard_normal((n_groups, int(rng.integers(1, 6))))
        gram, losses, _ = qp.normalize_simplex_qp(gradients @ gradients.T, rng.standard_normal(n_groups))
        active_set = qp._active_set(gram, losses, 200)
        enumerated = qp._support_enumeration(gram, losses)
        assert objective(active_set, gram, losses) == pytest.approx(objective(enumerated, gram, losses), abs=1e-10)


# ----------------------------------------------------------------------------------------------------------------------
# Property tests
# ----------------------------------------------------------------------------------------------------------------------


@st.composite
def qp_problems(draw):
    n_groups = draw(st.integers(1, 6))
    dimension = draw(st.integers(1, 8))
    magnitude = draw(st.sampled_from([1e-6, 1e-2, 1.0, 1e3]))
    elements = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
    gradients = magnitude * draw(arrays(np.float64, (n_groups, dimension), elements=elements))
    if n_groups > 1 and draw(st.booleans()):
        gradients[-1] = gradients[0] * draw(st.sampled_from([1.0, -2.0, 0.0]))  # colinear / identical / zero rows
    losses = draw(st.sampled_from([0.0, 1e4])) + draw(arrays(np.float64, (n_groups,), elements=elements))
    return gradients, losses


def _kkt_violation_normalised(weights, gradients, losses):
    gram, normalised_losses, _ = reference_normalised(gradients @ gradients.T, losses, 1.0)
    gradient = gram @ weights - normalised_losses
    mu = gradient[weights > 1e-7].min() if np.any(weights > 1e-7) else gradient.min()
    return max(-(gradient - mu).min(), np.abs((gradient - mu) * weights).max())


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problem=qp_problems())
def test_property_exact_weights_on_simplex_and_kkt(problem):
    gradients, losses = problem
    result = solve_simplex_qp(gradients, losses, backend="exact")
    assert not result.fallback
    assert np.all(result.weights >= 0)
    assert result.weights.sum() == pytest.approx(1.0, abs=1e-12)
    assert _kkt_violation_normalised(result.weights, gradients, losses) <= 1e-8


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problem=qp_problems(), backend=st.sampled_from(["cvxpy", "clarabel"]))
def test_property_interior_point_weights_on_simplex_and_kkt(problem, backend):
    gradients, losses = problem
    result = solve_simplex_qp(gradients, losses, backend=backend)
    assert np.all(result.weights >= 0)
    assert result.weights.sum() == pytest.approx(1.0, abs=1e-12)
    assert _kkt_violation_normalised(result.weights, gradients, losses) <= 1e-4


def test_the_result_carries_the_gram_matrix_it_solved_from():
    rng = np.random.default_rng(4)
    gradients = rng.normal(size=(3, 7))
    losses = rng.uniform(size=3)
    solver = SimplexQPSolver("exact")
    from_gradients = solver.solve(gradients, losses)
    np.testing.assert_allclose(from_gradients.gram, gradients @ gradients.T, rtol=1e-12)
    gram = gradients @ gradients.T
    assert solver.solve_gram(gram, losses).gram is not None
    np.testing.assert_array_equal(solver.solve_gram(gram, losses).gram, gram)
