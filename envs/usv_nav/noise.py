"""Observational noise for the marine navigation environment.

Natural sensor noise differs between environmental conditions and stays the same within one episode. This module
gives one Gymnasium ``ObservationWrapper`` per noise condition (``gaussian``, ``poisson``, ``poisson_shot``,
``salt_and_pepper``, ``occlusion``, ``dead_sector``, ``salt_and_pepper_burst``, ``persistent_occlusion``, ``none``,
and the diagnostic ``sonar_blanked``), a registry so that users can add conditions, and :class:`NoiseMixture`,
which draws ONE condition per episode and labels every ``info`` with ``noise_group`` (the index of the condition in
the configured list) and ``noise_condition`` (its name), so that a grouped replay buffer can file each transition
under its subgroup. The formulas are those of ``METHOD.md`` section 2; ``docs/noise.md`` is the manual.

Randomness: the noise never touches the environment's ``np_random``. Each ``reset(seed=...)`` (re)seeds a
``numpy.random.SeedSequence`` of the noise's own (the seed plus a fixed salt), from which every episode spawns an
independent child stream, so the same seed gives the same scenarios with and without noise, and the same noise.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, SupportsFloat

import gymnasium
import numpy as np
from gymnasium import spaces

__all__ = [
    "NOISE_CONDITIONS",
    "NOISE_SEED_SALT",
    "NOISY_ENV_PRESETS",
    "DeadSectorNoise",
    "EpisodeNoiseStreams",
    "GaussianNoise",
    "NoNoise",
    "NoiseMixture",
    "ObservationNoise",
    "OcclusionNoise",
    "PersistentOcclusionNoise",
    "PoissonNoise",
    "PoissonShotNoise",
    "SaltAndPepperBurstNoise",
    "SaltAndPepperNoise",
    "SonarBlankedNoise",
    "make_noise_condition",
    "make_noisy_env",
    "register_noise_condition",
    "register_noisy_envs",
    "resolve_noise_condition",
]

# "noise" in ASCII. Mixed into the seed so that the noise streams never coincide with the env's own np_random
# (Gymnasium seeds that one with SeedSequence(seed)).
NOISE_SEED_SALT = 0x6E6F697365

# Largest accepted variance for the additive conditions: a standard deviation of 100 m is already twice the
# diagonal of the 50 m map; larger values only overflow (numpy's Poisson sampler refuses lam > ~9e18).
MAX_VARIANCE_LEVEL = 1.0e4

# Above this mean the shot-noise Poisson draw is replaced by its normal approximation (skewness 1/sqrt(lam) < 1e-3);
# numpy cannot sample Poisson(lam) for lam beyond ~9e18, which |x|/s reaches when s is tiny.
_SHOT_NOISE_NORMAL_APPROXIMATION_LAM = 1.0e6


class EpisodeNoiseStreams:
    """Per-episode random generators of the noise, independent of the environment's ``np_random``.

    ``reset(seed=s)`` restarts the root ``SeedSequence(entropy=s, spawn_key=(NOISE_SEED_SALT,))``; every episode
    (every reset, seeded or not) spawns the next child of the root and splits it into a stream for the choice of the
    condition and a stream for the noise values. Episode k's noise therefore depends only on the last seed and on k,
    not on how long the earlier episodes were, so methods that act differently still see the same noise in episode k.
    A first reset without a seed draws the root from the operating system's entropy.
    """

    def __init__(self) -> None:
        self._root: np.random.SeedSequence | None = None

    def new_episode(self, seed: int | None = None) -> tuple[np.random.Generator, np.random.Generator]:
        """Start an episode and return its (condition choice, noise values) generators.

        :param seed: the seed given to ``reset``; ``None`` continues the current root (or draws one from entropy).
        :return: two independent generators.
        """
        if seed is not None or self._root is None:
            self._root = np.random.SeedSequence(entropy=seed, spawn_key=(NOISE_SEED_SALT,))
        (episode_sequence,) = self._root.spawn(1)
        choice_sequence, noise_sequence = episode_sequence.spawn(2)
        return np.random.default_rng(choice_sequence), np.random.default_rng(noise_sequence)


def observation_channels_of(env: gymnasium.Env) -> dict[str, slice]:
    """The named channels of ``env``'s observation (``env.unwrapped.observation_channels``).

    An environment without that attribute is treated as one channel called ``"observation"``.

    :param env: the environment.
    :return: channel name -> slice of the flat observation.
    """
    channels = getattr(env.unwrapped, "observation_channels", None)
    if channels is None:
        return {"observation": slice(0, int(np.prod(env.observation_space.shape)))}
    return {str(name): channel for name, channel in dict(channels).items()}


def _validate_channels(channels: Sequence[str] | str | None, available: Mapping[str, slice]) -> tuple[str, ...]:
    if channels is None:
        return tuple(available)
    if isinstance(channels, str):
        channels = (channels,)
    try:
        names = tuple(channels)
    except TypeError:
        raise ValueError(
            f"channels={channels!r} must be a list of channel names out of {sorted(available)} (or None for all)"
        ) from None
    if len(names) == 0:
        raise ValueError(f"channels=[] selects nothing; give some of {sorted(available)} or None for all of them")
    unknown = [name for name in names if name not in available]
    if unknown:
        raise ValueError(f"unknown channel(s) {unknown} in channels={list(names)}; the channels are {sorted(available)}")
    return tuple(dict.fromkeys(names))


class ObservationNoise(gymnasium.ObservationWrapper, gymnasium.utils.RecordConstructorArgs):
    """Base class of the noise conditions: an ``ObservationWrapper`` that corrupts the observation of every step.

    A condition is defined by :meth:`perturb` (value by value; the base class restricts it to the selected channels,
    optionally spares empty sonar beams, clips to the physical range and casts to the observation dtype) or, for
    conditions with structure across values, by overriding :meth:`corrupt` itself. :meth:`start_episode` is called at
    every reset with the episode's generator, for conditions with per-episode parameters. :class:`NoiseMixture` calls
    :meth:`corrupt` directly with its own generator; used on its own, the wrapper seeds itself from ``reset(seed=...)``
    (see :class:`EpisodeNoiseStreams`).

    :param env: the environment; its ``observation_space`` must be a flat ``Box`` whose ``low``/``high`` are the
        physical ranges used for clipping (infinite bounds: no clipping).
    :param level: the intensity ``s`` (the variance for the additive conditions, a probability scale for the others).
    :param channels: names of the channels to corrupt (keys of ``env.unwrapped.observation_channels``, for
        ``MarineNavEnv``: ``"velocity"``, ``"goal"``, ``"sonar"``); ``None`` (default) corrupts all.
    :param corrupt_empty_beams: when ``True`` (default), sonar beams with no reflection, encoded ``(0, 0)``, are
        corrupted like the others (they then read as phantom obstacles nearby); when ``False`` they stay ``(0, 0)``.
    """

    condition_name: ClassVar[str] = "base"
    max_level: ClassVar[float] = MAX_VARIANCE_LEVEL
    level_meaning: ClassVar[str] = "the noise variance, e.g. 0.6, 0.4 or 0.2"

    def __init__(
        self,
        env: gymnasium.Env,
        level: float = 0.6,
        channels: Sequence[str] | None = None,
        corrupt_empty_beams: bool = True,
    ) -> None:
        gymnasium.utils.RecordConstructorArgs.__init__(
            self, level=level, channels=channels, corrupt_empty_beams=corrupt_empty_beams
        )
        gymnasium.ObservationWrapper.__init__(self, env)
        self.level = self.validate_level(level)
        space = env.observation_space
        if not isinstance(space, spaces.Box) or len(space.shape) != 1:
            raise ValueError(
                f"{type(self).__name__} needs a flat Box observation space, got {space!r}; "
                "flatten the observation first (gymnasium.wrappers.FlattenObservation)"
            )
        if not isinstance(corrupt_empty_beams, (bool, np.bool_)):
            raise ValueError(f"corrupt_empty_beams={corrupt_empty_beams!r} must be True or False")
        self.corrupt_empty_beams = bool(corrupt_empty_beams)
        self.observation_size = int(space.shape[0])
        self.low = space.low.astype(np.float64)
        self.high = space.high.astype(np.float64)
        self.available_channels = observation_channels_of(env)
        self.channels = _validate_channels(channels, self.available_channels)
        self.channel_mask = np.zeros(self.observation_size, dtype=bool)
        for name in self.channels:
            self.channel_mask[self.available_channels[name]] = True
        sonar = self.available_channels.get("sonar")
        # (num_beams, 2) indices of the beams' (x, y) in the flat observation, or None without a sonar channel
        self.sonar_indices = None if sonar is None else np.arange(self.observation_size)[sonar].reshape(-1, 2)
        self._noise_streams = EpisodeNoiseStreams()
        self._noise_rng: np.random.Generator | None = None

    @classmethod
    def validate_level(cls, level: SupportsFloat) -> float:
        """Check an intensity for this condition.

        :param level: the intensity.
        :return: it as a float.
        :raises ValueError: when it is not a finite number in ``[0, max_level]``.
        """
        if isinstance(level, (bool, np.bool_)):
            raise ValueError(f"level={level!r} for noise condition {cls.condition_name!r} must be a number")
        try:
            value = float(level)
        except (TypeError, ValueError):
            raise ValueError(
                f"level={level!r} for noise condition {cls.condition_name!r} must be a number ({cls.level_meaning})"
            ) from None
        if not math.isfinite(value) or value < 0.0:
            raise ValueError(
                f"level={level!r} for noise condition {cls.condition_name!r} must be a finite number >= 0 "
                f"({cls.level_meaning})"
            )
        if value > cls.max_level:
            raise ValueError(
                f"level={level!r} for noise condition {cls.condition_name!r} must be at most {cls.max_level:g} "
                f"({cls.level_meaning})"
            )
        return value

    # -- the definition of a condition ------------------------------------------------------------------------------

    def start_episode(self, rng: np.random.Generator) -> None:
        """Hook called at every reset, before the first observation is corrupted (no-op by default).

        :param rng: the episode's noise generator.
        """

    def perturb(self, clean: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Corrupt every value of ``clean`` (float64, shape ``(observation_size,)``); override in a condition.

        Draw the random numbers for all values, selected or not, so the stream does not depend on ``channels``.

        :param clean: the clean observation.
        :param rng: the episode's noise generator.
        :return: the corrupted values (before channel selection and clipping).
        """
        raise NotImplementedError(f"{type(self).__name__} must override perturb() or corrupt()")

    def _require_sonar_channel(self, remedy: str) -> None:
        """``ValueError`` unless the sonar channel is selected (for conditions that act on the sonar beams only)."""
        if self.sonar_indices is None or "sonar" not in self.channels:
            raise ValueError(
                f"{self.condition_name} acts on the sonar beams only, but channels={list(self.channels)}; {remedy}"
            )

    def corruptible_mask(self, clean: np.ndarray) -> np.ndarray:
        """Which values of ``clean`` may be corrupted: the selected channels, less the empty beams unless
        ``corrupt_empty_beams``.

        :param clean: the clean observation.
        :return: boolean mask of shape ``(observation_size,)``.
        """
        if self.corrupt_empty_beams or self.sonar_indices is None:
            return self.channel_mask
        empty_beams = np.all(clean[self.sonar_indices] == 0.0, axis=1)
        mask = self.channel_mask.copy()
        mask[self.sonar_indices[empty_beams].ravel()] = False
        return mask

    def corrupt(self, observation: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The corrupted observation.

        :param observation: the clean observation.
        :param rng: the generator to draw the noise from.
        :return: a new array of the observation space's dtype, inside the space.
        """
        clean = np.asarray(observation, dtype=np.float64)
        corrupted = np.where(self.corruptible_mask(clean), self.perturb(clean, rng), clean)
        return self.clip_to_space(corrupted)

    def clip_to_space(self, values: np.ndarray) -> np.ndarray:
        """Clip to the physical range (the observation space's bounds) and cast to its dtype.

        The bounds are values of that dtype, so the cast of a clipped value stays inside them.

        :param values: the corrupted values.
        :return: the observation.
        """
        return np.clip(values, self.low, self.high).astype(self.observation_space.dtype)

    # -- the Gymnasium wrapper ---------------------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Reset the environment and start the episode's noise stream (seeded from ``seed`` and a fixed salt)."""
        observation, info = self.env.reset(seed=seed, options=options)
        _, self._noise_rng = self._noise_streams.new_episode(seed)
        self.start_episode(self._noise_rng)
        return self.observation(observation), info

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the environment and corrupt its observation (refused before the first reset)."""
        if self._noise_rng is None:
            raise gymnasium.error.ResetNeeded(f"call reset() on {type(self).__name__} before step()")
        return super().step(action)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        """Corrupt one observation with the current episode's generator."""
        if self._noise_rng is None:
            raise gymnasium.error.ResetNeeded(f"call reset() on {type(self).__name__} before step()")
        return self.corrupt(observation, self._noise_rng)


class NoNoise(ObservationNoise):
    """The ``none`` condition: the observation unchanged (``level`` is accepted and ignored)."""

    condition_name = "none"
    level_meaning = "ignored by the 'none' condition"

    def perturb(self, clean: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return clean

    def corrupt(self, observation: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return self.clip_to_space(np.asarray(observation, dtype=np.float64))


class GaussianNoise(ObservationNoise):
    """The ``gaussian`` condition: ``x + e`` with ``e ~ Normal(0, variance level)``, independently per value."""

    condition_name = "gaussian"

    def perturb(self, clean: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return clean + rng.normal(0.0, math.sqrt(self.level), size=clean.shape)


class PoissonNoise(ObservationNoise):
    """The ``poisson`` condition: ``x + (Poisson(level) - level)``: mean ``x``, variance ``level``, discrete, right
    skewed (third central moment ``level``) and independent of ``x``, so empty beams are corrupted too (see
    ``docs/noise.md`` for why this additive form, not the shot noise :class:`PoissonShotNoise`)."""

    condition_name = "poisson"

    def perturb(self, clean: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return clean + (rng.poisson(self.level, size=clean.shape) - self.level)


class PoissonShotNoise(ObservationNoise):
    """The ``poisson_shot`` condition (extra, in no preset): ``sign(x) * level * Poisson(|x| / level)``: mean ``x``,
    variance ``level * |x|``; a zero stays zero, so empty beams are never corrupted."""

    condition_name = "poisson_shot"

    def perturb(self, clean: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if self.level == 0.0:
            return clean
        magnitude = np.abs(clean)
        with np.errstate(over="ignore"):
            lam = magnitude / self.level
        huge = ~(lam <= _SHOT_NOISE_NORMAL_APPROXIMATION_LAM)
        counts = rng.poisson(np.where(huge, 0.0, lam)).astype(np.float64)
        standard_normal = rng.standard_normal(clean.shape)
        noisy_magnitude = np.where(huge, magnitude + np.sqrt(self.level * magnitude) * standard_normal, self.level * counts)
        return np.sign(clean) * noisy_magnitude


class SaltAndPepperNoise(ObservationNoise):
    """The ``salt_and_pepper`` condition: with probability ``level / 4`` per value, the value is replaced by the lower
    or the upper bound of its range (equal odds).

    Only values with finite bounds can saturate: the goal channel of ``MarineNavEnv`` is unbounded (the robot may
    leave the map) and is left unchanged by this condition. ``level`` must be in ``[0, 4]``.
    """

    condition_name = "salt_and_pepper"
    max_level = 4.0
    level_meaning = "4 x the probability that a value is replaced by a bound, in [0, 4]"

    def __init__(
        self,
        env: gymnasium.Env,
        level: float = 0.6,
        channels: Sequence[str] | None = None,
        corrupt_empty_beams: bool = True,
    ) -> None:
        super().__init__(env, level=level, channels=channels, corrupt_empty_beams=corrupt_empty_beams)
        self.bounded = np.isfinite(self.low) & np.isfinite(self.high)
        if not np.any(self.bounded & self.channel_mask):
            raise ValueError(
                f"salt_and_pepper replaces values by a finite bound, but channels={list(self.channels)} are unbounded; "
                "add a bounded channel (velocity, sonar) or drop 'salt_and_pepper'"
            )

    def perturb(self, clean: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        replaced = (rng.random(clean.shape) < self.level / 4.0) & self.bounded
        upper = rng.random(clean.shape) < 0.5
        return np.where(replaced, np.where(upper, self.high, self.low), clean)


class OcclusionNoise(ObservationNoise):
    """The ``occlusion`` condition: with probability ``level`` per step, a contiguous run of ``run_length`` = 3 sonar
    beams, at a uniformly random position, reads "no reflection" ``(0, 0)``.

    It acts on the sonar channel only, which must be selected; ``corrupt_empty_beams`` does not apply (an occluded beam
    reads like an empty one). ``level`` must be in ``[0, 1]``.
    """

    condition_name = "occlusion"
    max_level = 1.0
    level_meaning = "the probability per step of an occlusion, in [0, 1]"
    run_length: ClassVar[int] = 3

    def __init__(
        self,
        env: gymnasium.Env,
        level: float = 0.6,
        channels: Sequence[str] | None = None,
        corrupt_empty_beams: bool = True,
    ) -> None:
        super().__init__(env, level=level, channels=channels, corrupt_empty_beams=corrupt_empty_beams)
        self._require_sonar_channel("add 'sonar' to channels or drop 'occlusion'")
        self.num_beams = len(self.sonar_indices)
        if self.num_beams < self.run_length:
            raise ValueError(f"occlusion hides {self.run_length} beams, but the sonar has only {self.num_beams}")

    def corrupt(self, observation: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        corrupted = np.array(observation, dtype=np.float64)
        occluded = rng.random() < self.level
        first_beam = int(rng.integers(0, self.num_beams - self.run_length + 1))
        if occluded:
            corrupted[self.sonar_indices[first_beam : first_beam + self.run_length].ravel()] = 0.0
        return self.clip_to_space(corrupted)


class DeadSectorNoise(ObservationNoise):
    """The ``dead_sector`` condition, a sensor failure: for a whole episode, a contiguous sector of the sonar reads
    "no reflection" ``(0, 0)``. The sector covers ``round(level * num_beams)`` beams (at least one for a positive
    level), at a position drawn uniformly when the episode starts; the other beams and channels are left as they are.

    Unlike the per-step conditions, a history of frames cannot average it away: the same beams are dark at every
    step. It acts on the sonar channel only, which must be selected; ``corrupt_empty_beams`` does not apply (a dead
    beam reads like an empty one). ``level`` must be in ``[0, 1]``; 0 is no failure.
    """

    condition_name = "dead_sector"
    max_level = 1.0
    level_meaning = "the share of the sonar's beams in the dead sector, in [0, 1]"

    def __init__(
        self,
        env: gymnasium.Env,
        level: float = 0.6,
        channels: Sequence[str] | None = None,
        corrupt_empty_beams: bool = True,
    ) -> None:
        super().__init__(env, level=level, channels=channels, corrupt_empty_beams=corrupt_empty_beams)
        self._require_sonar_channel("add 'sonar' to channels or drop 'dead_sector'")
        self.num_beams = len(self.sonar_indices)
        self.sector_size = 0 if self.level == 0.0 else min(self.num_beams, max(1, round(self.level * self.num_beams)))
        self._dead: np.ndarray = np.zeros(0, dtype=np.int64)

    def start_episode(self, rng: np.random.Generator) -> None:
        first_beam = int(rng.integers(0, self.num_beams - self.sector_size + 1))
        self._dead = self.sonar_indices[first_beam : first_beam + self.sector_size].ravel()

    def corrupt(self, observation: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        corrupted = np.array(observation, dtype=np.float64)
        corrupted[self._dead] = 0.0
        return self.clip_to_space(corrupted)


def _check_sector_fits(condition: ObservationNoise, width: int, what: str) -> int:
    """The number of sonar beams, after checking that a contiguous sector of ``width`` beams fits in the sonar."""
    num_beams = len(condition.sonar_indices)
    if num_beams < width:
        raise ValueError(f"{condition.condition_name} {what} {width} beams, but the sonar has only {num_beams}")
    return num_beams


class SaltAndPepperBurstNoise(ObservationNoise):
    """The ``salt_and_pepper_burst`` condition: salt and pepper on a sector of the sonar, in bursts that last several
    steps, so that a short history of frames cannot average it away.

    A two-state Markov chain per episode (a Gilbert-Elliott channel) moves between clean steps and burst steps. After
    a burst step the burst ends with probability ``b = 1 / burst_length``; after a clean step a burst starts with
    probability ``a = level / (burst_length * (1 - level))``. Bursts therefore last ``burst_length`` steps on average
    (geometric on 1, 2, ...), the clean gaps between them ``1 / a = burst_length * (1 - level) / level``, and the
    long-run share of steps in a burst is ``a / (a + b) = level``. Each episode starts in the chain's stationary law
    (already in a burst with probability ``level``), so every step, the first included, is in a burst with
    probability ``level``, however short the episode.

    When a burst starts it draws a contiguous sector of ``sector_beams`` = 3 sonar beams at a uniformly random position
    and, for each of the sector's values, the lower or the upper bound of its range with equal odds (the replacement of
    ``salt_and_pepper``). For the whole burst those values read those bounds, a stuck, saturated sector: every frame of
    the burst shows the same wrong values, so neither averaging nor differencing frames recovers the true ones. Outside
    bursts the observation is clean; the other beams and channels are never touched. With
    ``corrupt_empty_beams=False`` the sector's empty beams stay ``(0, 0)``.

    Every step draws the same random numbers (the transition, a sector and its bounds), used or not, so the stream's
    position depends on the step alone. It acts on the sonar channel only, which must be selected. ``level`` must be in
    ``[0, burst_length / (burst_length + 1)]``: a burst is followed by at least one clean step.

    :param burst_length: the mean number of steps of a burst, a finite number >= 1; ``None`` (default) takes the
        class attribute ``default_burst_length`` (8), which is what :class:`NoiseMixture` uses (a subclass that sets it
        changes the default).
    """

    condition_name = "salt_and_pepper_burst"
    max_level = 1.0
    level_meaning = "the long-run share of steps in a burst, in [0, burst_length / (burst_length + 1)]"
    sector_beams: ClassVar[int] = 3
    default_burst_length: ClassVar[float] = 8.0

    def __init__(
        self,
        env: gymnasium.Env,
        level: float = 0.6,
        channels: Sequence[str] | None = None,
        corrupt_empty_beams: bool = True,
        burst_length: float | None = None,
    ) -> None:
        gymnasium.utils.RecordConstructorArgs.__init__(
            self, level=level, channels=channels, corrupt_empty_beams=corrupt_empty_beams, burst_length=burst_length
        )
        super().__init__(env, level=level, channels=channels, corrupt_empty_beams=corrupt_empty_beams)
        length = self.default_burst_length if burst_length is None else burst_length
        if isinstance(length, (bool, np.bool_)) or not isinstance(length, (int, float, np.integer, np.floating)):
            raise ValueError(
                f"burst_length={length!r} for noise condition {self.condition_name!r} must be a number >= 1 "
                "(the mean number of steps of a burst)"
            )
        if not (math.isfinite(length) and length >= 1.0):
            raise ValueError(
                f"burst_length={length!r} for noise condition {self.condition_name!r} must be a finite number >= 1 "
                "(the mean number of steps of a burst)"
            )
        self.burst_length = float(length)
        largest_level = self.burst_length / (self.burst_length + 1.0)
        if self.level > largest_level:
            raise ValueError(
                f"level={level!r} for noise condition {self.condition_name!r} must be at most {largest_level:g} with "
                f"burst_length={self.burst_length:g} (the long-run share of steps in a burst; each burst is followed "
                "by at least one clean step)"
            )
        self._require_sonar_channel(f"add 'sonar' to channels or drop {self.condition_name!r}")
        self.num_beams = _check_sector_fits(self, self.sector_beams, "saturates sectors of")
        #: probability that a burst starts after a clean step (a) and that it ends after a burst step (b)
        self.start_probability = self.level / (self.burst_length * (1.0 - self.level))
        self.end_probability = 1.0 / self.burst_length
        # the burst in progress: its first beam (-1: none) and the bounds its sector's values read
        self._burst_first_beam = -1
        self._burst_values: np.ndarray = np.zeros(2 * self.sector_beams)

    @property
    def active_beams(self) -> np.ndarray:
        """Indices of the sonar beams in the burst of the last corrupted observation (empty outside bursts)."""
        if self._burst_first_beam < 0:
            return np.zeros(0, dtype=np.int64)
        return np.arange(self._burst_first_beam, self._burst_first_beam + self.sector_beams)

    def _draw_burst(self, rng: np.random.Generator) -> tuple[float, int, np.ndarray]:
        """The random numbers of one step: the transition's uniform, a sector's first beam and its values' bounds."""
        switch = float(rng.random())
        first_beam = int(rng.integers(0, self.num_beams - self.sector_beams + 1))
        indices = self.sonar_indices[first_beam : first_beam + self.sector_beams].ravel()
        upper = rng.random(indices.size) < 0.5
        return switch, first_beam, np.where(upper, self.high[indices], self.low[indices])

    def start_episode(self, rng: np.random.Generator) -> None:
        # the state before the first step, drawn from the stationary law (geometric bursts are memoryless)
        switch, first_beam, values = self._draw_burst(rng)
        in_burst = switch < self.level
        self._burst_first_beam = first_beam if in_burst else -1
        self._burst_values = values

    def corrupt(self, observation: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        switch, first_beam, values = self._draw_burst(rng)
        if self._burst_first_beam >= 0:
            if switch < self.end_probability:
                self._burst_first_beam = -1
        elif switch < self.start_probability:
            self._burst_first_beam, self._burst_values = first_beam, values
        clean = np.asarray(observation, dtype=np.float64)
        corrupted = clean.copy()
        if self._burst_first_beam >= 0:
            sector = self.sonar_indices[self.active_beams].ravel()
            corrupted[sector] = np.where(self.corruptible_mask(clean)[sector], self._burst_values, clean[sector])
        return self.clip_to_space(corrupted)


class PersistentOcclusionNoise(ObservationNoise):
    """The ``persistent_occlusion`` condition: the occlusion of ``occlusion`` (a run of ``run_length`` = 3 contiguous
    sonar beams reads "no reflection" ``(0, 0)``) that, once it starts, stays at the same beams for ``duration``
    consecutive steps, so that a short history of frames cannot average it away.

    At every step with no occlusion in progress, one starts with probability ``p = level`` at a uniformly random
    position; it covers that step and the ``duration - 1`` next ones, and the step after its last may start the next.
    The clean gaps between occlusions are then geometric on 0, 1, 2, ... with mean ``(1 - p) / p``, and the long-run
    share of occluded steps is ``p * duration / (1 - p + p * duration)`` (``occluded_share``; ``p`` itself for
    ``duration`` = 1, 1 for ``p`` = 1). Each episode starts in the stationary law (an occlusion already in progress
    with the probability that share gives, its remaining steps uniform), so every step, the first included, is
    occluded with probability ``occluded_share``.

    Every step draws the same random numbers (a uniform and a position), used or not. It acts on the sonar channel
    only, which must be selected; ``corrupt_empty_beams`` does not apply (an occluded beam reads like an empty one).
    ``level`` must be in ``[0, 1]``.

    :param duration: the number of consecutive steps an occlusion lasts, an integer >= 1; ``None`` (default) takes
        the class attribute ``default_duration`` (10), which is what :class:`NoiseMixture` uses (a subclass that sets
        it changes the default).
    """

    condition_name = "persistent_occlusion"
    max_level = 1.0
    level_meaning = "the probability per step that an occlusion starts when none is in progress, in [0, 1]"
    run_length: ClassVar[int] = 3
    default_duration: ClassVar[int] = 10

    def __init__(
        self,
        env: gymnasium.Env,
        level: float = 0.6,
        channels: Sequence[str] | None = None,
        corrupt_empty_beams: bool = True,
        duration: int | None = None,
    ) -> None:
        gymnasium.utils.RecordConstructorArgs.__init__(
            self, level=level, channels=channels, corrupt_empty_beams=corrupt_empty_beams, duration=duration
        )
        super().__init__(env, level=level, channels=channels, corrupt_empty_beams=corrupt_empty_beams)
        steps = self.default_duration if duration is None else duration
        if isinstance(steps, (bool, np.bool_)) or not isinstance(steps, (int, np.integer)) or steps < 1:
            raise ValueError(
                f"duration={steps!r} for noise condition {self.condition_name!r} must be an integer >= 1 "
                "(the number of consecutive steps an occlusion lasts)"
            )
        self.duration = int(steps)
        self._require_sonar_channel(f"add 'sonar' to channels or drop {self.condition_name!r}")
        self.num_beams = _check_sector_fits(self, self.run_length, "hides")
        #: the long-run share of occluded steps, p * duration / (1 - p + p * duration)
        self.occluded_share = self.level * self.duration / (1.0 - self.level + self.level * self.duration)
        # the occlusion in progress: its first beam (-1: none at the last step) and how many more steps it covers
        self._first_beam = -1
        self._remaining = 0

    @property
    def active_beams(self) -> np.ndarray:
        """Indices of the sonar beams occluded in the last corrupted observation (empty when none)."""
        if self._first_beam < 0:
            return np.zeros(0, dtype=np.int64)
        return np.arange(self._first_beam, self._first_beam + self.run_length)

    def start_episode(self, rng: np.random.Generator) -> None:
        # the state before the first step, drawn from the stationary law: in an occlusion with probability
        # occluded_share, which then covers 0, 1, ..., duration - 1 more steps with equal odds
        in_progress = rng.random() < self.occluded_share
        remaining = int(rng.integers(0, self.duration))
        first_beam = int(rng.integers(0, self.num_beams - self.run_length + 1))
        self._remaining = remaining if in_progress else 0
        self._first_beam = first_beam if in_progress else -1

    def corrupt(self, observation: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        starts = rng.random() < self.level
        first_beam = int(rng.integers(0, self.num_beams - self.run_length + 1))
        if self._remaining == 0:
            self._first_beam, self._remaining = (first_beam, self.duration) if starts else (-1, 0)
        corrupted = np.array(observation, dtype=np.float64)
        if self._remaining > 0:
            self._remaining -= 1
            corrupted[self.sonar_indices[self.active_beams].ravel()] = 0.0
        return self.clip_to_space(corrupted)


class SonarBlankedNoise(ObservationNoise):
    """The ``sonar_blanked`` condition (a diagnostic, in no preset): every sonar beam reads "no reflection" ``(0, 0)``
    at every step, the other channels are left as they are. Comparing a policy's success with clean observations and
    with this condition says how much it relies on its sonar at all.

    It acts on the sonar channel only, which must be selected; ``level`` is accepted and ignored, and
    ``corrupt_empty_beams`` does not apply (an empty beam already reads ``(0, 0)``). It draws no random numbers.
    """

    condition_name = "sonar_blanked"
    level_meaning = "ignored by the 'sonar_blanked' condition"

    def __init__(
        self,
        env: gymnasium.Env,
        level: float = 0.6,
        channels: Sequence[str] | None = None,
        corrupt_empty_beams: bool = True,
    ) -> None:
        super().__init__(env, level=level, channels=channels, corrupt_empty_beams=corrupt_empty_beams)
        self._require_sonar_channel("add 'sonar' to channels (or None for all) or drop 'sonar_blanked'")

    def corrupt(self, observation: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        blanked = np.array(observation, dtype=np.float64)
        blanked[self.sonar_indices.ravel()] = 0.0
        return self.clip_to_space(blanked)


# -- the registry of conditions ----------------------------------------------------------------------------------------

NOISE_CONDITIONS: dict[str, type[ObservationNoise]] = {}


def register_noise_condition(name: str, wrapper_class: type[ObservationNoise], *, overwrite: bool = False) -> None:
    """Make a noise condition available by name to :class:`NoiseMixture`, :func:`make_noisy_env` and the noisy ids.

    :param name: the name used in ``noise=[...]`` lists.
    :param wrapper_class: a subclass of :class:`ObservationNoise`.
    :param overwrite: replace a condition already registered under ``name``.
    :raises ValueError: on an empty name, a class that is not an :class:`ObservationNoise`, or a taken name.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"name={name!r} must be a non-empty string")
    if not (isinstance(wrapper_class, type) and issubclass(wrapper_class, ObservationNoise)):
        raise ValueError(f"wrapper_class={wrapper_class!r} must be a subclass of usv_nav.noise.ObservationNoise")
    if name in NOISE_CONDITIONS and not overwrite and NOISE_CONDITIONS[name] is not wrapper_class:
        raise ValueError(
            f"a noise condition named {name!r} is already registered ({NOISE_CONDITIONS[name].__name__}); "
            "choose another name or pass overwrite=True"
        )
    NOISE_CONDITIONS[name] = wrapper_class


for _condition in (
    GaussianNoise,
    PoissonNoise,
    PoissonShotNoise,
    SaltAndPepperNoise,
    OcclusionNoise,
    DeadSectorNoise,
    SaltAndPepperBurstNoise,
    PersistentOcclusionNoise,
    SonarBlankedNoise,
    NoNoise,
):
    register_noise_condition(_condition.condition_name, _condition)


def resolve_noise_condition(condition: str | type[ObservationNoise]) -> type[ObservationNoise]:
    """The wrapper class of a condition given by its registered name (or by the class itself).

    :param condition: a registered name or an :class:`ObservationNoise` subclass.
    :return: the class.
    :raises ValueError: for an unknown name (the message lists the known ones).
    """
    if isinstance(condition, type) and issubclass(condition, ObservationNoise):
        return condition
    if isinstance(condition, str) and condition in NOISE_CONDITIONS:
        return NOISE_CONDITIONS[condition]
    raise ValueError(
        f"unknown noise condition {condition!r}; the known conditions are {sorted(NOISE_CONDITIONS)} "
        "(add one with usv_nav.noise.register_noise_condition)"
    )


def make_noise_condition(
    condition: str | type[ObservationNoise],
    env: gymnasium.Env,
    level: float = 0.6,
    channels: Sequence[str] | None = None,
    corrupt_empty_beams: bool = True,
) -> ObservationNoise:
    """Wrap ``env`` in one noise condition given by name.

    :param condition: a registered name (see :data:`NOISE_CONDITIONS`) or an :class:`ObservationNoise` subclass.
    :param env: the environment.
    :param level: the intensity.
    :param channels: channels to corrupt (``None``: all).
    :param corrupt_empty_beams: corrupt the empty ``(0, 0)`` sonar beams too.
    :return: the wrapped environment.
    """
    wrapper_class = resolve_noise_condition(condition)
    return wrapper_class(env, level=level, channels=channels, corrupt_empty_beams=corrupt_empty_beams)


# -- one condition per episode -----------------------------------------------------------------------------------------


def _condition_name_of(condition: Any) -> str:
    if isinstance(condition, type) and issubclass(condition, ObservationNoise):
        return condition.condition_name
    return str(condition)


def _validate_weights(weights: Sequence[float] | None, n_conditions: int, names: Sequence[str]) -> np.ndarray:
    if weights is None:
        return np.full(n_conditions, 1.0 / n_conditions)
    try:
        values = np.asarray(weights, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(
            f"weights={weights!r} must be a list of {n_conditions} numbers, one per condition {list(names)}"
        ) from None
    if values.shape != (n_conditions,):
        raise ValueError(
            f"weights={weights!r} has {values.size} entries but there are {n_conditions} conditions {list(names)}; "
            f"give one weight per condition (or None for uniform)"
        )
    if not np.all(np.isfinite(values)) or np.any(values < 0.0):
        raise ValueError(f"weights={weights!r} must be finite and >= 0 (one per condition {list(names)})")
    total = float(values.sum())
    if not total > 0.0:
        raise ValueError(f"weights={weights!r} must sum to a positive number (they are normalised to probabilities)")
    return values / total


class NoiseMixture(gymnasium.Wrapper, gymnasium.utils.RecordConstructorArgs):
    """Draws one noise condition per episode and labels every ``info`` with it.

    At every ``reset`` one condition is drawn from ``conditions`` with probabilities ``weights`` (uniform by default);
    it corrupts every observation of the episode. ``info["noise_group"]`` (int, the index in ``conditions``) and
    ``info["noise_condition"]`` (its name) are set at the reset and at every step, the terminal step included, since
    Stable-Baselines3's vector envs hand the replay buffer the terminal step's info, not the next reset's.
    ``reset(options={"noise_group": k})`` forces condition ``k`` for that episode (evaluation suites); the draw is
    made anyway so forcing does not shift the noise of later episodes.

    :param env: the environment (``MarineNavEnv`` or any env with a flat ``Box`` observation).
    :param conditions: condition names from :data:`NOISE_CONDITIONS` (or :class:`ObservationNoise` subclasses); a
        name may appear twice (for example at two levels).
    :param level: one intensity for all conditions, or one per condition.
    :param weights: one non-negative weight per condition (normalised), or ``None`` for uniform.
    :param channels: channels to corrupt (``None``: all; ``MarineNavEnv``: velocity, goal, sonar).
    :param corrupt_empty_beams: corrupt empty ``(0, 0)`` sonar beams too (default ``True``); one bool for all
        conditions, or one per condition (``[False, True]``: noise on real returns only under the first, phantom
        returns too under the second).
    """

    def __init__(
        self,
        env: gymnasium.Env,
        conditions: Sequence[str | type[ObservationNoise]] | str = ("gaussian", "poisson"),
        level: float | Sequence[float] = 0.6,
        weights: Sequence[float] | None = None,
        channels: Sequence[str] | None = None,
        corrupt_empty_beams: bool | Sequence[bool] = True,
    ) -> None:
        gymnasium.utils.RecordConstructorArgs.__init__(
            self,
            conditions=conditions,
            level=level,
            weights=weights,
            channels=channels,
            corrupt_empty_beams=corrupt_empty_beams,
        )
        gymnasium.Wrapper.__init__(self, env)
        if isinstance(conditions, str) or (isinstance(conditions, type) and issubclass(conditions, ObservationNoise)):
            conditions = (conditions,)
        try:
            conditions = tuple(conditions)
        except TypeError:
            raise ValueError(
                f"conditions={conditions!r} must be a list of noise condition names out of {sorted(NOISE_CONDITIONS)}"
            ) from None
        if len(conditions) == 0:
            raise ValueError(
                f"the list of noise conditions is empty; give at least one of {sorted(NOISE_CONDITIONS)} "
                "(['none'] for a noise-free episode)"
            )
        classes = [resolve_noise_condition(condition) for condition in conditions]
        if isinstance(level, Sequence) and not isinstance(level, str):
            if len(level) != len(classes):
                raise ValueError(
                    f"level={list(level)!r} has {len(level)} entries but there are {len(classes)} conditions "
                    f"{[_condition_name_of(c) for c in conditions]}; give one level or one per condition"
                )
            levels = list(level)
        else:
            levels = [level] * len(classes)
        if isinstance(corrupt_empty_beams, Sequence) and not isinstance(corrupt_empty_beams, str):
            if len(corrupt_empty_beams) != len(classes):
                raise ValueError(
                    f"corrupt_empty_beams={list(corrupt_empty_beams)!r} has {len(corrupt_empty_beams)} entries but there "
                    f"are {len(classes)} conditions {[_condition_name_of(c) for c in conditions]}; give one bool or one "
                    "per condition"
                )
            empty_beams = list(corrupt_empty_beams)
        else:
            empty_beams = [corrupt_empty_beams] * len(classes)
        self.conditions: tuple[ObservationNoise, ...] = tuple(
            wrapper_class(env, level=condition_level, channels=channels, corrupt_empty_beams=condition_empty_beams)
            for wrapper_class, condition_level, condition_empty_beams in zip(classes, levels, empty_beams)
        )
        self.condition_names: tuple[str, ...] = tuple(_condition_name_of(condition) for condition in conditions)
        self.levels: tuple[float, ...] = tuple(condition.level for condition in self.conditions)
        self.weights: np.ndarray = _validate_weights(weights, len(self.conditions), self.condition_names)
        self.channels = self.conditions[0].channels
        #: per condition, whether its empty beams are corrupted
        self.corrupt_empty_beams_by_condition: tuple[bool, ...] = tuple(c.corrupt_empty_beams for c in self.conditions)
        #: one bool when every condition agrees, else the tuple per condition
        self.corrupt_empty_beams: bool | tuple[bool, ...] = (
            self.corrupt_empty_beams_by_condition[0]
            if len(set(self.corrupt_empty_beams_by_condition)) == 1
            else self.corrupt_empty_beams_by_condition
        )
        self._noise_streams = EpisodeNoiseStreams()
        self._noise_rng: np.random.Generator | None = None
        self.noise_group: int | None = None

    @property
    def n_groups(self) -> int:
        """Number of noise groups J (the length of ``conditions``)."""
        return len(self.conditions)

    @property
    def noise_condition(self) -> str | None:
        """Name of the current episode's condition (``None`` before the first reset)."""
        return None if self.noise_group is None else self.condition_names[self.noise_group]

    def _validate_group(self, noise_group: Any) -> int:
        if isinstance(noise_group, (bool, np.bool_)) or not isinstance(noise_group, (int, np.integer)):
            raise ValueError(
                f"options['noise_group']={noise_group!r} must be an int in [0, {self.n_groups - 1}] "
                f"(the index of one of {list(self.condition_names)})"
            )
        if not 0 <= int(noise_group) < self.n_groups:
            raise ValueError(
                f"options['noise_group']={noise_group!r} is out of range; it must be in [0, {self.n_groups - 1}], "
                f"the index of one of {list(self.condition_names)}"
            )
        return int(noise_group)

    def _label(self, info: dict[str, Any]) -> dict[str, Any]:
        labelled = dict(info)
        labelled["noise_group"] = self.noise_group
        labelled["noise_condition"] = self.condition_names[self.noise_group]
        return labelled

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Reset, draw the episode's condition (or take ``options["noise_group"]``) and corrupt the first observation.

        :param seed: seeds the environment and, through a salted ``SeedSequence``, the noise.
        :param options: passed to the environment, less the key ``"noise_group"`` (an int, or ``None`` to draw).
        :return: the corrupted observation and the labelled info.
        """
        forced_group = None
        if options is not None and "noise_group" in options:
            options = dict(options)
            requested = options.pop("noise_group")
            if requested is not None:
                forced_group = self._validate_group(requested)
        observation, info = self.env.reset(seed=seed, options=options)
        choice_rng, self._noise_rng = self._noise_streams.new_episode(seed)
        drawn_group = int(choice_rng.choice(self.n_groups, p=self.weights))
        self.noise_group = drawn_group if forced_group is None else forced_group
        condition = self.conditions[self.noise_group]
        condition.start_episode(self._noise_rng)
        return condition.corrupt(observation, self._noise_rng), self._label(info)

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the environment and corrupt the observation with the episode's condition; label the info."""
        if self.noise_group is None or self._noise_rng is None:
            raise gymnasium.error.ResetNeeded("call reset() on NoiseMixture before step()")
        observation, reward, terminated, truncated, info = self.env.step(action)
        corrupted = self.conditions[self.noise_group].corrupt(observation, self._noise_rng)
        return corrupted, reward, terminated, truncated, self._label(info)


# -- entry point and registered presets --------------------------------------------------------------------------------

# The registered noisy presets, all on the paper preset of the simulator (METHOD.md section 2): the main tables use
# gaussian + poisson (J = 2) at one level, the four-type table all four conditions at 0.5. RareHard is setting 2 of
# the DRO study (issue 16), chosen by benchmarks/bench_dro_setting_pilot.py: a common condition under which the sonar
# stays useful (gaussian at 0.6 on real returns only, 85% of the episodes) and a rare, much harsher one (additive
# poisson at 5 on every value, empty beams included: phantom returns, 15%).
NOISY_ENV_PRESETS: dict[str, dict[str, Any]] = {
    "usv_nav/MarineNavNoisy-v0": {"noise": ("gaussian", "poisson"), "level": 0.6},
    "usv_nav/MarineNavNoisy-Level0.6-v0": {"noise": ("gaussian", "poisson"), "level": 0.6},
    "usv_nav/MarineNavNoisy-Level0.4-v0": {"noise": ("gaussian", "poisson"), "level": 0.4},
    "usv_nav/MarineNavNoisy-Level0.2-v0": {"noise": ("gaussian", "poisson"), "level": 0.2},
    "usv_nav/MarineNavNoisy-FourTypes0.5-v0": {
        "noise": ("gaussian", "poisson", "salt_and_pepper", "occlusion"),
        "level": 0.5,
    },
    "usv_nav/MarineNavNoisy-RareHard-v0": {
        "noise": ("gaussian", "poisson"),
        "level": (0.6, 5.0),
        "weights": (0.85, 0.15),
        "corrupt_empty_beams": (False, True),
    },
}

BASE_ENV_ID = "usv_nav/MarineNav-v0"


def _make_base_env(base_env_id: str, env_kwargs: dict[str, Any]) -> gymnasium.Env:
    """Build the registered base env without Gymnasium's outer wrappers (the noisy id's own ``make`` adds those)."""
    if base_env_id not in gymnasium.registry:
        raise ValueError(f"base_env_id={base_env_id!r} is not registered; use e.g. {BASE_ENV_ID!r}")
    spec = gymnasium.spec(base_env_id)
    creator = (
        spec.entry_point if callable(spec.entry_point) else gymnasium.envs.registration.load_env_creator(spec.entry_point)
    )
    env = creator(**{**spec.kwargs, **env_kwargs})
    if spec.max_episode_steps is not None:
        env = gymnasium.wrappers.TimeLimit(env, spec.max_episode_steps)
    return env


def make_noisy_env(
    noise: Sequence[str | type[ObservationNoise]] | str = ("gaussian", "poisson"),
    level: float | Sequence[float] = 0.6,
    weights: Sequence[float] | None = None,
    channels: Sequence[str] | None = None,
    corrupt_empty_beams: bool | Sequence[bool] = True,
    base_env_id: str = BASE_ENV_ID,
    **env_kwargs: Any,
) -> NoiseMixture:
    """The simulator under per-episode noise: the entry point of the ``usv_nav/MarineNavNoisy-*`` ids.

    ``gymnasium.make("usv_nav/MarineNavNoisy-v0", noise=["gaussian", "occlusion"], level=0.4, num_obstacles=8)``
    overrides the preset's noise and passes the other keywords to the simulator.

    :param noise: the conditions, one drawn per episode (see :class:`NoiseMixture`).
    :param level: one intensity, or one per condition.
    :param weights: probabilities of the conditions (``None``: uniform).
    :param channels: channels to corrupt (``None``: velocity, goal and sonar).
    :param corrupt_empty_beams: corrupt the empty ``(0, 0)`` sonar beams too (one bool, or one per condition).
    :param base_env_id: the registered simulator preset to wrap (default: the paper preset).
    :param env_kwargs: keyword arguments of the simulator (they override the preset's).
    :return: the wrapped environment.
    """
    # validate the noise arguments before building the simulator, so a typo fails fast
    names = (noise,) if isinstance(noise, (str, type)) else noise
    try:
        names = tuple(names)
    except TypeError:
        raise ValueError(
            f"noise={noise!r} must be a list of noise condition names out of {sorted(NOISE_CONDITIONS)}"
        ) from None
    for condition in names:
        resolve_noise_condition(condition)
    env = _make_base_env(base_env_id, env_kwargs)
    try:
        return NoiseMixture(
            env, conditions=names, level=level, weights=weights, channels=channels, corrupt_empty_beams=corrupt_empty_beams
        )
    except Exception:
        env.close()
        raise


def register_noisy_envs() -> list[str]:
    """Register the ids of :data:`NOISY_ENV_PRESETS` with Gymnasium (ids already registered are left alone).

    :return: the ids.
    """
    for env_id, preset in NOISY_ENV_PRESETS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point="usv_nav.noise:make_noisy_env", kwargs=dict(preset))
    return list(NOISY_ENV_PRESETS)
