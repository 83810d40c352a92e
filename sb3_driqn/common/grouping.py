"""Noise subgroups without labels: per-episode noise signatures from observations alone, clustered into groups.

DRIQN needs every transition's noise group. A simulator can write it into ``info`` (``usv_nav`` does), a real
vessel cannot. Noise differs between episodes and stays the same within one, so an episode's observations carry
its noise condition: :class:`NoiseSignature` summarises one episode as a short vector of statistics that depend
on the noise more than on what the robot saw (how often a value repeats exactly, sits at its physical bound, or
reads exactly zero), and :class:`EpisodeGrouper` clusters those vectors with scikit-learn's ``GaussianMixture``,
choosing the number of groups by BIC when it is not given. Group ids stay stable from one fit to the next: the new
clusters are matched to the previous ones by their centroids (Hungarian matching, ``linear_sum_assignment``).

Offline, ``EpisodeGrouper(n_groups).fit_predict(episodes)`` labels a list of ``(T_i, obs_dim)`` arrays. Online
(what :class:`~sb3_driqn.common.inferred_groups.InferredGroupReplayBuffer` does for DRIQN),
:meth:`EpisodeGrouper.observe` takes each finished episode, refits on a schedule and returns the episode's group.
The grouper pickles without scikit-learn objects (:meth:`EpisodeGrouper.get_state` is plain arrays and numbers),
so checkpoints do not depend on scikit-learn's pickle format. ``docs/grouping.md`` is the manual.
"""

from __future__ import annotations

import math
import warnings
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sb3_driqn.common.io import is_integer

__all__ = [
    "DEFAULT_FEATURES",
    "SIGNATURE_FEATURES",
    "EpisodeGrouper",
    "NoiseSignature",
    "UnusableEpisodeError",
]

#: Every feature :class:`NoiseSignature` can compute.
SIGNATURE_FEATURES = ("repeats", "bounds", "zeros", "zero_drops", "distinct", "scale")
#: The default features: they separate the four noise types of ``usv_nav`` (``benchmarks/bench_grouping.py``).
DEFAULT_FEATURES = ("repeats", "bounds", "zeros")

# Standardisation floor of each feature, in its own units (square root of a share; natural log for "scale"):
# differences between episodes smaller than this are treated as noise of the estimate, not as a new group.
# "bounds" has a larger floor: additive noise clipped at the physical range puts a fraction of a percent of the
# readings at the bounds (sqrt ~ 0.05-0.08), which must not make a group of its own (seen with 0.1 on
# gaussian + poisson at 0.6, benchmarks/bench_grouping.py); salt-and-pepper at 0.5 puts 12% there (sqrt 0.35).
_FEATURE_MIN_SCALES = {
    "repeats": 0.1,
    "bounds": 0.2,
    "zeros": 0.1,
    "zero_drops": 0.1,
    "distinct": 0.1,
    "scale": 0.5,
}
_SCALE_EPSILON = 1e-6  # the "scale" of an episode whose values never change: log(1e-6)


class UnusableEpisodeError(ValueError):
    """An episode that cannot give a signature: too short, or a signature that is not finite."""


def _as_episode(observations: Any, name: str = "observations") -> np.ndarray:
    """One episode's observations as a float64 (T, obs_dim) array (an observation of any shape is flattened)."""
    array = np.asarray(observations)
    if array.dtype == object or not (np.issubdtype(array.dtype, np.number) or array.dtype == np.bool_):
        raise ValueError(f"{name} must be a numeric array of shape (T, obs_dim), got dtype {array.dtype}")
    if array.ndim < 2:
        raise ValueError(
            f"{name} has shape {array.shape}; an episode is an array of shape (T, obs_dim), one row per observation"
        )
    return array.reshape(array.shape[0], int(np.prod(array.shape[1:]))).astype(np.float64, copy=False)


class NoiseSignature:
    """
    The default per-episode noise signature: statistics of one episode's observations that depend on the noise.

    Each statistic is computed per observed value (column) and averaged over the values. Shares enter as their
    square root (it evens out the spread of a proportion estimated from few steps); ``"scale"`` as a logarithm.

    ``"repeats"``
        the share of steps at which a value equals its previous reading exactly (additive Poisson noise is
        discrete and repeats its most likely value; Gaussian noise never repeats; clean or partly clean readings
        repeat while the scene stays still).
    ``"bounds"``
        the share of readings at the lower or upper bound of their range (salt-and-pepper noise). With ``low`` and
        ``high`` only the values with a finite bound count; without them, the readings equal to a non-zero
        extreme of their column that occurs at least twice in the episode (saturation without known bounds).
    ``"zeros"``
        the share of readings that are exactly zero (a sonar beam without reflection reads (0, 0); additive noise
        moves it off zero, dropout noise such as occlusion adds zeros).
    ``"zero_drops"`` (not in the default)
        the share of steps at which a reading falls to exactly zero from a non-zero value that is not at a bound
        (the start of a run of zeros: dropouts).
    ``"distinct"`` (not in the default)
        one minus the number of distinct values of a column over the number of readings (discreteness).
    ``"scale"`` (not in the default)
        the log of the typical size of the non-zero step-to-step changes (median over time, then over values):
        separates one noise at different intensities, at the price of depending on the motion more.

    :param features: names out of :data:`SIGNATURE_FEATURES`, in the order of the vector
    :param low: lower bound of every observed value (``None``: unknown); with ``high``, for ``"bounds"``
    :param high: upper bound of every observed value (``None``: unknown)
    :param min_length: fewest observations an episode needs (>= 2: the step-to-step statistics need one step);
        a shorter episode raises :class:`UnusableEpisodeError`
    """

    def __init__(
        self,
        features: Sequence[str] = DEFAULT_FEATURES,
        low: Any = None,
        high: Any = None,
        min_length: int = 3,
    ) -> None:
        if isinstance(features, str):
            features = (features,)
        features = tuple(features)
        unknown = [name for name in features if name not in SIGNATURE_FEATURES]
        if not features or unknown:
            raise ValueError(
                f"features={list(features)!r} must be a non-empty list of names out of {list(SIGNATURE_FEATURES)}"
            )
        if len(set(features)) != len(features):
            raise ValueError(f"features={list(features)!r} names a feature twice")
        if not (is_integer(min_length) and min_length >= 2):
            raise ValueError(f"min_length={min_length!r} must be an integer >= 2 (observations per episode)")
        if (low is None) != (high is None):
            raise ValueError(f"low and high must be given together (got low={low!r}, high={high!r})")
        if low is not None:
            low = np.asarray(low, dtype=np.float64).reshape(-1)
            high = np.asarray(high, dtype=np.float64).reshape(-1)
            if low.shape != high.shape:
                raise ValueError(f"low (shape {low.shape}) and high (shape {high.shape}) must have the same shape")
            if np.any(np.isnan(low)) or np.any(np.isnan(high)) or np.any(low > high):
                raise ValueError("low and high must be numbers with low <= high for every value")
        self.features = features
        self.low = low
        self.high = high
        self.min_length = int(min_length)

    @property
    def feature_names(self) -> list[str]:
        """The names of the signature's entries."""
        return list(self.features)

    @property
    def min_scales(self) -> np.ndarray:
        """Standardisation floor of each entry (see :class:`EpisodeGrouper`)."""
        return np.array([_FEATURE_MIN_SCALES[name] for name in self.features])

    def with_bounds(self, low: Any, high: Any) -> NoiseSignature:
        """The same signature with the observation bounds ``low`` and ``high`` (e.g. an observation space's)."""
        return NoiseSignature(self.features, low=low, high=high, min_length=self.min_length)

    def __call__(self, observations: Any) -> np.ndarray:
        """The signature of one episode.

        :param observations: the episode's observations, shape (T, obs_dim)
        :return: the signature, shape (len(features),)
        :raises UnusableEpisodeError: fewer than ``min_length`` observations
        """
        x = _as_episode(observations)
        length, size = x.shape
        if length < self.min_length:
            raise UnusableEpisodeError(
                f"an episode of {length} observation(s) is too short for the noise signature: it needs at least "
                f"min_length={self.min_length}"
            )
        if self.low is not None and self.low.size != size:
            raise ValueError(f"the episode has {size} values per observation, but low/high have {self.low.size}")
        repeated = x[1:] == x[:-1]  # (T - 1, D)
        zero = x == 0.0
        at_bound = self._at_bound(x)
        values = {}
        for name in self.features:
            if name == "repeats":
                values[name] = math.sqrt(repeated.mean())
            elif name == "bounds":
                values[name] = math.sqrt(at_bound.mean()) if at_bound.size else 0.0
            elif name == "zeros":
                values[name] = math.sqrt(zero.mean())
            elif name == "zero_drops":
                drops = zero[1:] & ~zero[:-1]
                if self.low is not None:
                    drops &= ~((x[:-1] == self.low) | (x[:-1] == self.high))
                values[name] = math.sqrt(drops.mean())
            elif name == "distinct":
                ordered = np.sort(x, axis=0)
                values[name] = math.sqrt((ordered[1:] == ordered[:-1]).sum() / x.size)
            else:  # "scale"
                steps = np.abs(np.diff(x, axis=0))
                steps = np.where(steps > 0, steps, np.nan)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # columns that never change
                    per_value = np.nanmedian(steps, axis=0)
                finite = per_value[np.isfinite(per_value)]
                values[name] = math.log(float(np.median(finite)) + _SCALE_EPSILON) if finite.size else math.log(_SCALE_EPSILON)
        return np.array([values[name] for name in self.features], dtype=np.float64)

    def _at_bound(self, x: np.ndarray) -> np.ndarray:
        """Readings at a bound: (T, number of bounded values) with known bounds, else the repeated non-zero extremes."""
        if self.low is not None:
            bounded = np.isfinite(self.low) | np.isfinite(self.high)
            if np.any(bounded):
                return ((x == self.low) | (x == self.high))[:, bounded]
        top, bottom = x.max(axis=0), x.min(axis=0)
        at_top = (x == top) & (top != 0.0)
        at_bottom = (x == bottom) & (bottom != 0.0)
        at_top &= at_top.sum(axis=0) >= 2
        at_bottom &= at_bottom.sum(axis=0) >= 2
        return at_top | at_bottom

    def __repr__(self) -> str:
        bounds = "" if self.low is None else f", bounds of {self.low.size} values"
        return f"NoiseSignature(features={list(self.features)}{bounds}, min_length={self.min_length})"


class EpisodeGrouper:
    """
    Cluster episodes into noise groups from their observations alone (Gaussian mixture on noise signatures).

    Each episode becomes a signature (:class:`NoiseSignature`, or ``signature``: any function of a (T, obs_dim)
    array that returns a 1-D vector of fixed length). The signatures are standardised (median, and the standard
    deviation after clipping to the 2nd-98th percentiles, floored by the signature's ``min_scales`` or
    ``scale_floor``) and clustered by a ``GaussianMixture``. With ``n_groups=None`` the number of groups is the one
    of lowest BIC among 1..``max_groups``.

    Stable ids: the first fit numbers its clusters by decreasing size; every later fit matches its clusters to the
    previous fit's by the distance between centroids (in the new standardised space, Hungarian matching), a
    matched cluster keeps its id and an unmatched one gets the smallest id not in use.

    Online use (:meth:`observe`): every finished episode's signature joins a history of the last ``max_history``
    episodes. The first fit happens once ``min_episodes`` episodes are seen; until then every episode is in group 0
    (one group: DRIQN then trains like IQN). Later refits happen after twice as many episodes as at the previous
    fit, at most ``refit_interval`` episodes apart. An episode without a signature (shorter than the signature
    needs, or a non-finite signature) joins :attr:`fallback_group`, the largest group of the current fit, is counted
    in :attr:`n_unusable_episodes` and not used for fitting; a warning is given once.

    Bad input offline: :meth:`fit_predict` and :meth:`fit` raise ``ValueError`` for an unusable episode, and for fewer
    episodes than ``n_groups``. When the episodes have fewer distinct signatures than the groups asked for (e.g.
    constant observations in every episode), the fit uses as many groups as there are distinct signatures and warns.

    :param n_groups: the number of groups, or ``None`` to choose it by BIC
    :param signature: the signature function (default: ``NoiseSignature()``)
    :param max_groups: the largest number of groups BIC may choose (``n_groups=None`` only)
    :param min_episodes: episodes before the first online fit (>= 2; default: 10, and at least ``2 * n_groups``)
    :param refit_interval: most episodes between two online refits (> 0)
    :param max_history: signatures kept for online refits (the most recent ones)
    :param covariance_type: ``GaussianMixture``'s ``covariance_type`` (``"diag"``, ``"full"``, ``"spherical"``,
        ``"tied"``)
    :param reg_covar: ``GaussianMixture``'s ``reg_covar``: variance added to the diagonal, in standardised units
    :param n_init: ``GaussianMixture``'s ``n_init`` (initialisations per number of groups)
    :param scale_floor: standardisation floor, one number or one per signature entry (``None``: the signature's
        ``min_scales`` if it has them, else 1e-9)
    :param seed: seed of the mixture fits (fit number k uses ``seed + k``)
    """

    def __init__(
        self,
        n_groups: int | None = None,
        *,
        signature: Callable[[np.ndarray], np.ndarray] | None = None,
        max_groups: int = 8,
        min_episodes: int | None = None,
        refit_interval: int = 100,
        max_history: int = 2000,
        covariance_type: str = "diag",
        reg_covar: float = 0.03,
        n_init: int = 3,
        scale_floor: float | Sequence[float] | None = None,
        seed: int = 0,
    ) -> None:
        if n_groups is not None and not (is_integer(n_groups) and n_groups >= 1):
            raise ValueError(f"n_groups={n_groups!r} must be None (chosen by BIC) or a positive integer")
        if signature is not None and not callable(signature):
            raise ValueError(f"signature={signature!r} must be a function of a (T, obs_dim) array, or None")
        if not (is_integer(max_groups) and max_groups >= 1):
            raise ValueError(f"max_groups={max_groups!r} must be a positive integer")
        if min_episodes is not None and not (is_integer(min_episodes) and min_episodes >= 2):
            raise ValueError(f"min_episodes={min_episodes!r} must be None or an integer >= 2 (a fit needs 2 episodes)")
        if n_groups is not None and min_episodes is not None and min_episodes < n_groups:
            raise ValueError(f"min_episodes={min_episodes!r} must be at least n_groups={n_groups!r}")
        if not (is_integer(refit_interval) and refit_interval >= 1):
            raise ValueError(f"refit_interval={refit_interval!r} must be a positive integer")
        if not (is_integer(max_history) and max_history >= 2):
            raise ValueError(f"max_history={max_history!r} must be an integer >= 2")
        if covariance_type not in ("diag", "full", "spherical", "tied"):
            raise ValueError(
                f"covariance_type={covariance_type!r} is not supported; choose one of 'diag', 'full', 'spherical', 'tied'"
            )
        if not (isinstance(reg_covar, int | float) and not isinstance(reg_covar, bool) and reg_covar > 0):
            raise ValueError(f"reg_covar={reg_covar!r} must be a number > 0")
        if not (is_integer(n_init) and n_init >= 1):
            raise ValueError(f"n_init={n_init!r} must be a positive integer")
        if scale_floor is not None:
            floor = np.asarray(scale_floor, dtype=np.float64)
            if floor.ndim > 1 or np.any(~np.isfinite(floor)) or np.any(floor <= 0):
                raise ValueError(f"scale_floor={scale_floor!r} must be None, a number > 0 or a list of numbers > 0")
        if not is_integer(seed):
            raise ValueError(f"seed={seed!r} must be an integer")
        self.n_groups = None if n_groups is None else int(n_groups)
        self.signature = signature if signature is not None else NoiseSignature()
        self.max_groups = int(max_groups)
        self.min_episodes = int(min_episodes) if min_episodes is not None else max(10, 2 * (self.n_groups or 1))
        self.refit_interval = int(refit_interval)
        self.max_history = int(max_history)
        self.covariance_type = covariance_type
        self.reg_covar = float(reg_covar)
        self.n_init = int(n_init)
        self.scale_floor = None if scale_floor is None else np.asarray(scale_floor, dtype=np.float64)
        self.seed = int(seed)
        if self.max_history < self.min_episodes:
            raise ValueError(f"max_history={max_history!r} must be at least min_episodes={self.min_episodes}")
        self._reset_state()

    def _reset_state(self) -> None:
        self._history: deque[np.ndarray] = deque(maxlen=self.max_history)
        self.n_episodes_seen = 0  # usable episodes given to observe
        self.n_unusable_episodes = 0
        self.n_fits = 0
        self._next_fit = self.min_episodes
        self._warned_unusable = False
        self._model: Any = None  # the fitted sklearn GaussianMixture
        self._center: np.ndarray | None = None
        self._scale: np.ndarray | None = None
        self._component_ids: np.ndarray | None = None  # group id of each mixture component
        self._centroids: np.ndarray | None = None  # component means in signature units (K, d)
        self.chosen_bic: dict[int, float] = {}

    # ------------------------------------------------------------------------------------------------------------------
    # Signatures
    # ------------------------------------------------------------------------------------------------------------------

    def signature_of(self, observations: Any) -> np.ndarray:
        """The signature of one episode, validated.

        :param observations: the episode's observations, shape (T, obs_dim)
        :return: a finite 1-D vector
        :raises UnusableEpisodeError: an episode too short for the signature, or a non-finite signature
        :raises ValueError: observations that are not a numeric (T, obs_dim) array
        """
        episode = _as_episode(observations)
        if episode.shape[0] == 0:
            raise UnusableEpisodeError("an episode without observations has no noise signature")
        vector = np.asarray(self.signature(episode), dtype=np.float64)
        if vector.ndim != 1 or vector.size == 0:
            raise ValueError(f"the signature function returned shape {vector.shape}; it must return a non-empty 1-D vector")
        if not np.all(np.isfinite(vector)):
            raise UnusableEpisodeError(f"the episode's signature is not finite: {vector.tolist()}")
        return vector

    def signatures(self, episodes: Sequence[Any]) -> np.ndarray:
        """The signatures of a list of episodes, shape (n_episodes, d).

        :raises ValueError: an unusable episode (its index is named), or signatures of different lengths
        """
        if isinstance(episodes, np.ndarray) and episodes.ndim == 2:
            raise ValueError("episodes must be a list of (T_i, obs_dim) arrays, one per episode, not one 2-D array")
        rows = []
        for index, episode in enumerate(episodes):
            try:
                rows.append(self.signature_of(episode))
            except ValueError as error:
                raise type(error)(f"episode {index}: {error}") from error
        if not rows:
            raise ValueError("episodes is empty; give at least one episode")
        sizes = {row.size for row in rows}
        if len(sizes) > 1:
            raise ValueError(f"the signatures have different lengths {sorted(sizes)}: the episodes differ in obs_dim?")
        return np.stack(rows)

    # ------------------------------------------------------------------------------------------------------------------
    # Fitting and predicting
    # ------------------------------------------------------------------------------------------------------------------

    @property
    def is_fitted(self) -> bool:
        """Whether a mixture has been fitted (before that, every episode is in group 0)."""
        return self._model is not None

    @property
    def group_ids(self) -> list[int]:
        """The group ids of the current fit (``[0]`` before the first fit)."""
        return [0] if self._component_ids is None else sorted(int(value) for value in self._component_ids)

    @property
    def fallback_group(self) -> int:
        """The group of episodes without a signature: the largest group of the current fit (0 before the first)."""
        if self._model is None:
            return 0
        return int(self._component_ids[int(np.argmax(self._model.weights_))])

    def _floor(self, size: int) -> np.ndarray:
        floor = self.scale_floor
        if floor is None:
            floor = getattr(self.signature, "min_scales", None)
        if floor is None:
            return np.full(size, 1e-9)
        floor = np.broadcast_to(np.asarray(floor, dtype=np.float64), (size,)) if np.ndim(floor) == 0 else np.asarray(floor)
        if floor.shape != (size,):
            raise ValueError(f"scale_floor has {floor.size} entries, the signatures have {size}")
        return floor

    def fit_signatures(self, signatures: np.ndarray) -> EpisodeGrouper:
        """Fit the mixture on signatures (n_episodes, d), keeping the ids of the previous fit where clusters match.

        :raises ValueError: fewer signatures than ``n_groups``, or signatures that are not a finite 2-D array
        """
        from sklearn.mixture import GaussianMixture
        from threadpoolctl import threadpool_limits

        data = np.asarray(signatures, dtype=np.float64)
        if data.ndim != 2 or data.shape[0] == 0 or not np.all(np.isfinite(data)):
            raise ValueError(f"signatures must be a finite array of shape (n_episodes, d), got shape {data.shape}")
        if self.n_groups is not None and data.shape[0] < self.n_groups:
            raise ValueError(f"n_groups={self.n_groups} needs at least {self.n_groups} episodes to fit; got {data.shape[0]}")
        if data.shape[0] < 2:
            raise ValueError(f"a fit needs at least 2 episodes; got {data.shape[0]}")
        if self._centroids is not None and self._centroids.shape[1] != data.shape[1]:
            raise ValueError(f"the signatures have {data.shape[1]} entries, the previous fit had {self._centroids.shape[1]}")
        center = np.median(data, axis=0)
        low, high = np.percentile(data, [2.0, 98.0], axis=0)
        scale = np.maximum(np.clip(data, low, high).std(axis=0), self._floor(data.shape[1]))
        standardised = (data - center) / scale
        n_distinct = len(np.unique(standardised, axis=0))
        candidates = [self.n_groups] if self.n_groups is not None else list(range(1, self.max_groups + 1))
        usable = [k for k in candidates if k <= n_distinct]
        if not usable:
            warnings.warn(
                f"EpisodeGrouper: the {data.shape[0]} episodes have only {n_distinct} distinct signature(s), fewer "
                f"than n_groups={self.n_groups}: fitting {n_distinct} group(s)",
                UserWarning,
                stacklevel=2,
            )
            usable = [n_distinct]
        fits = {}
        for n_components in usable:
            mixture = GaussianMixture(
                n_components=n_components,
                covariance_type=self.covariance_type,
                reg_covar=self.reg_covar,
                n_init=self.n_init,
                random_state=self.seed + self.n_fits,
            )
            # one thread: k-means initialisation of a few hundred points only loses time to thread start-up
            with warnings.catch_warnings(), threadpool_limits(1):
                warnings.simplefilter("ignore")  # ConvergenceWarning on near-duplicate points; BIC judges the fit
                mixture.fit(standardised)
            fits[n_components] = (mixture.bic(standardised), mixture)
        self.chosen_bic = {k: float(value[0]) for k, value in fits.items()}
        best = min(fits, key=lambda k: fits[k][0])
        mixture = fits[best][1]
        centroids = mixture.means_ * scale + center
        self._component_ids = self._match_ids(centroids, scale, mixture.weights_)
        self._model, self._center, self._scale, self._centroids = mixture, center, scale, centroids
        self.n_fits += 1
        return self

    def _match_ids(self, centroids: np.ndarray, scale: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """Group id of each new component: the matched previous component's id, else the smallest free id."""
        from scipy.optimize import linear_sum_assignment

        n_new = len(centroids)
        if self._centroids is None:
            order = np.argsort(-weights, kind="stable")  # first fit: ids by decreasing size
            ids = np.empty(n_new, dtype=np.int64)
            ids[order] = np.arange(n_new)
            return ids
        distances = np.linalg.norm((self._centroids[:, None, :] - centroids[None, :, :]) / scale, axis=2)  # (K_old, K)
        old_rows, new_columns = linear_sum_assignment(distances)
        ids = np.full(n_new, -1, dtype=np.int64)
        ids[new_columns] = self._component_ids[old_rows]
        used = set(ids[ids >= 0].tolist())
        free = (candidate for candidate in range(n_new + len(self._centroids)) if candidate not in used)
        for index in np.flatnonzero(ids < 0):
            ids[index] = next(free)
        return ids

    def predict_signatures(self, signatures: np.ndarray) -> np.ndarray:
        """Group ids of signatures (n, d) under the current fit (all 0 before the first fit)."""
        data = np.asarray(signatures, dtype=np.float64)
        if data.ndim != 2:
            raise ValueError(f"signatures must have shape (n_episodes, d), got {data.shape}")
        if self._model is None:
            return np.zeros(len(data), dtype=np.int64)
        if data.shape[1] != self._center.size:
            raise ValueError(f"the signatures have {data.shape[1]} entries, the fit has {self._center.size}")
        if len(data) == 0:
            return np.zeros(0, dtype=np.int64)
        return self._component_ids[self._model.predict((data - self._center) / self._scale)]

    def fit(self, episodes: Sequence[Any]) -> EpisodeGrouper:
        """Fit on a list of episodes (each (T_i, obs_dim)); ids follow the previous fit where clusters match."""
        return self.fit_signatures(self.signatures(episodes))

    def predict(self, episodes: Sequence[Any]) -> np.ndarray:
        """Group id of each episode under the current fit (all 0 before the first fit)."""
        return self.predict_signatures(self.signatures(episodes))

    def fit_predict(self, episodes: Sequence[Any]) -> np.ndarray:
        """Fit on the episodes and return their group ids.

        :param episodes: a list of per-episode observation arrays, each of shape (T_i, obs_dim)
        :return: integer labels, shape (n_episodes,)
        :raises ValueError: an unusable episode (too short, non-finite signature), or fewer episodes than ``n_groups``
        """
        signatures = self.signatures(episodes)
        return self.fit_signatures(signatures).predict_signatures(signatures)

    # ------------------------------------------------------------------------------------------------------------------
    # Online
    # ------------------------------------------------------------------------------------------------------------------

    def observe(self, observations: Any) -> tuple[int, np.ndarray | None]:
        """Take one finished episode: record its signature, refit when the schedule says so, return its group.

        :param observations: the episode's observations, shape (T, obs_dim)
        :return: the episode's group id, and its signature (``None`` for an episode without one, which goes to
            :attr:`fallback_group`)
        """
        try:
            vector = self.signature_of(observations)
            if self._history and vector.size != self._history[0].size:
                raise UnusableEpisodeError(
                    f"the signature has {vector.size} entries, earlier episodes had {self._history[0].size}"
                )
        except UnusableEpisodeError as error:
            self.n_unusable_episodes += 1
            if not self._warned_unusable:
                self._warned_unusable = True
                warnings.warn(
                    f"EpisodeGrouper: {error}; such episodes go to the largest group (fallback_group) and are not "
                    "used for fitting; warning only once",
                    UserWarning,
                    stacklevel=2,
                )
            return self.fallback_group, None
        self._history.append(vector)
        self.n_episodes_seen += 1
        if self.n_episodes_seen >= self._next_fit:
            self.fit_signatures(np.stack(self._history))
            seen = self.n_episodes_seen
            self._next_fit = min(2 * seen, seen + self.refit_interval)
        return int(self.predict_signatures(vector[None, :])[0]), vector

    # ------------------------------------------------------------------------------------------------------------------
    # State
    # ------------------------------------------------------------------------------------------------------------------

    def get_state(self) -> dict[str, Any]:
        """Everything the grouper knows, as plain numbers, lists and numpy arrays (no scikit-learn object)."""
        import cloudpickle

        model = None
        if self._model is not None:
            model = {
                "weights": self._model.weights_.copy(),
                "means": self._model.means_.copy(),
                "covariances": np.asarray(self._model.covariances_).copy(),
                "precisions_cholesky": np.asarray(self._model.precisions_cholesky_).copy(),
                "center": self._center.copy(),
                "scale": self._scale.copy(),
                "component_ids": self._component_ids.copy(),
                "centroids": self._centroids.copy(),
            }
        return {
            "format": 1,
            "config": {
                "n_groups": self.n_groups,
                "max_groups": self.max_groups,
                "min_episodes": self.min_episodes,
                "refit_interval": self.refit_interval,
                "max_history": self.max_history,
                "covariance_type": self.covariance_type,
                "reg_covar": self.reg_covar,
                "n_init": self.n_init,
                "scale_floor": None if self.scale_floor is None else self.scale_floor.copy(),
                "seed": self.seed,
            },
            "signature": cloudpickle.dumps(self.signature),
            "history": np.stack(self._history) if self._history else None,
            "n_episodes_seen": self.n_episodes_seen,
            "n_unusable_episodes": self.n_unusable_episodes,
            "n_fits": self.n_fits,
            "next_fit": self._next_fit,
            "warned_unusable": self._warned_unusable,
            "chosen_bic": dict(self.chosen_bic),
            "model": model,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state of :meth:`get_state`."""
        import pickle

        from sklearn.mixture import GaussianMixture

        if not isinstance(state, dict) or state.get("format") != 1:
            raise ValueError("not a state of EpisodeGrouper.get_state (format 1)")
        config = dict(state["config"])
        self.__init__(signature=pickle.loads(state["signature"]), **config)  # type: ignore[misc]
        if state["history"] is not None:
            self._history.extend(np.asarray(row) for row in state["history"])
        self.n_episodes_seen = int(state["n_episodes_seen"])
        self.n_unusable_episodes = int(state["n_unusable_episodes"])
        self.n_fits = int(state["n_fits"])
        self._next_fit = int(state["next_fit"])
        self._warned_unusable = bool(state["warned_unusable"])
        self.chosen_bic = dict(state["chosen_bic"])
        model = state["model"]
        if model is not None:
            mixture = GaussianMixture(
                n_components=len(model["weights"]), covariance_type=self.covariance_type, reg_covar=self.reg_covar
            )
            mixture.weights_ = np.asarray(model["weights"])
            mixture.means_ = np.asarray(model["means"])
            mixture.covariances_ = np.asarray(model["covariances"])
            mixture.precisions_cholesky_ = np.asarray(model["precisions_cholesky"])
            self._model = mixture
            self._center = np.asarray(model["center"])
            self._scale = np.asarray(model["scale"])
            self._component_ids = np.asarray(model["component_ids"], dtype=np.int64)
            self._centroids = np.asarray(model["centroids"])

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> EpisodeGrouper:
        """A grouper rebuilt from :meth:`get_state`."""
        grouper = cls.__new__(cls)
        grouper.set_state(state)
        return grouper

    def __getstate__(self) -> dict[str, Any]:
        return self.get_state()

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.set_state(state)

    def __repr__(self) -> str:
        fitted = f"fitted: groups {self.group_ids}" if self.is_fitted else "not fitted"
        return (
            f"EpisodeGrouper(n_groups={self.n_groups}, signature={self.signature!r}, {fitted}, "
            f"episodes seen {self.n_episodes_seen})"
        )
