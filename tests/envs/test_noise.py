"""Tests of usv_nav.noise on a small fake environment with MarineNavEnv's observation layout.

Statistical tolerances are 6 standard errors of the estimate at the sample size used (two-sided probability of a
false failure below 2e-9 for a normal estimate); the seeds are fixed, so a failure is a real change, not bad luck.
Samples are the values of many steps (each value of each step draws its own noise), so n = steps x values.
"""

from __future__ import annotations

import math

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from scipy import stats
from usv_nav.env import MarineNavEnv
from usv_nav.noise import (
    NOISE_CONDITIONS,
    NOISE_SEED_SALT,
    GaussianNoise,
    NoiseMixture,
    NoNoise,
    ObservationNoise,
    OcclusionNoise,
    PoissonNoise,
    PoissonShotNoise,
    SaltAndPepperNoise,
    make_noise_condition,
    register_noise_condition,
    resolve_noise_condition,
)

NUM_BEAMS = 11
SONAR_RANGE = 10.0
VELOCITY_BOUND = 3.0
SONAR = slice(4, 4 + 2 * NUM_BEAMS)
FOUR_TYPES = ("gaussian", "poisson", "salt_and_pepper", "occlusion")


class FakeNavEnv(gymnasium.Env):
    """MarineNavEnv's 26-float layout: velocity (+-3), goal (unbounded), 11 sonar beams (+-10), (0, 0) when empty.

    Observations are random (from ``np_random``) unless ``fixed_observation`` is given; episodes end after a random
    number of steps in ``[1, max_episode_length]`` drawn at reset, so the env's ``np_random`` is used at reset only.
    """

    metadata = {"render_modes": []}

    def __init__(self, fixed_observation: np.ndarray | None = None, max_episode_length: int = 6) -> None:
        self.sonar_range = SONAR_RANGE
        self.observation_channels = {"velocity": slice(0, 2), "goal": slice(2, 4), "sonar": SONAR}
        high = np.concatenate([np.full(2, VELOCITY_BOUND), np.full(2, np.inf), np.full(2 * NUM_BEAMS, SONAR_RANGE)])
        self.observation_space = spaces.Box(-high.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        self.action_space = spaces.Discrete(9)
        self.fixed_observation = None if fixed_observation is None else np.asarray(fixed_observation, np.float32)
        self.max_episode_length = max_episode_length
        self._observations: np.ndarray | None = None
        self._t = 0

    def _random_observations(self, n: int) -> np.ndarray:
        rng = self.np_random
        obs = np.zeros((n, 4 + 2 * NUM_BEAMS))
        obs[:, 0:2] = rng.uniform(-2.0, 2.0, (n, 2))
        obs[:, 2:4] = rng.uniform(-40.0, 40.0, (n, 2))
        hit = rng.random((n, NUM_BEAMS)) < 0.5
        distance = rng.uniform(1.0, SONAR_RANGE, (n, NUM_BEAMS))
        angle = np.deg2rad(-60.0 + 12.0 * np.arange(NUM_BEAMS))
        obs[:, 4::2] = np.where(hit, distance * np.cos(angle), 0.0)
        obs[:, 5::2] = np.where(hit, distance * np.sin(angle), 0.0)
        return obs.astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        length = int(self.np_random.integers(1, self.max_episode_length + 1))
        if self.fixed_observation is not None:
            self._observations = np.repeat(self.fixed_observation[None], length + 1, axis=0)
        else:
            self._observations = self._random_observations(length + 1)
        self._t = 0
        return self._observations[0].copy(), {"outcome": "running", "episode_length": length, "options": options}

    def step(self, action):
        self._t += 1
        terminated = self._t >= len(self._observations) - 1
        info = {"outcome": "success" if terminated else "running"}
        return self._observations[self._t].copy(), -1.0, terminated, False, info

    def clean_observation(self) -> np.ndarray:
        return self._observations[self._t].copy()


def all_hits_observation() -> np.ndarray:
    """Every beam hits at (2, -5), velocity (0.5, -0.5), goal (20, -30).

    At variance 0.6 the sonar values are 6.45 std or more from the +-10 bounds (P(clip) < 1e-10 per value), and
    2 + Poisson(0.6) - 0.6 exceeds 10 only for a count >= 9 (P ~ 1.5e-8).
    """
    observation = np.zeros(4 + 2 * NUM_BEAMS, dtype=np.float32)
    observation[0:2] = (0.5, -0.5)
    observation[2:4] = (20.0, -30.0)
    observation[4::2] = 2.0
    observation[5::2] = -5.0
    return observation


def collect(wrapper: gymnasium.Env, n_steps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(corrupted, clean) observations of ``n_steps`` steps, resetting at episode ends."""
    base = wrapper.unwrapped
    corrupted, clean = [], []
    observation, _ = wrapper.reset(seed=seed)
    corrupted.append(observation)
    clean.append(base.clean_observation())
    while len(corrupted) < n_steps:
        observation, _, terminated, truncated, _ = wrapper.step(0)
        corrupted.append(observation)
        clean.append(base.clean_observation())
        if terminated or truncated:
            observation, _ = wrapper.reset()
            corrupted.append(observation)
            clean.append(base.clean_observation())
    return np.asarray(corrupted[:n_steps], dtype=np.float64), np.asarray(clean[:n_steps], dtype=np.float64)


# -- each condition on its own -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(NOISE_CONDITIONS))
def test_every_condition_keeps_dtype_shape_and_space(name: str) -> None:
    env = make_noise_condition(name, FakeNavEnv(), level=0.6)
    corrupted, clean = collect(env, 300)
    observation, _ = env.reset(seed=1)
    assert observation.dtype == np.float32 and observation.shape == (26,)
    assert all(env.observation_space.contains(row.astype(np.float32)) for row in corrupted)
    assert np.all(np.isfinite(corrupted))
    if name == "none":
        np.testing.assert_array_equal(corrupted, clean)
    else:
        assert np.any(corrupted != clean)


def test_gaussian_mean_and_variance() -> None:
    level, n_steps = 0.6, 2000
    env = GaussianNoise(FakeNavEnv(fixed_observation=all_hits_observation()), level=level)
    corrupted, clean = collect(env, n_steps)
    # sonar (22) and goal (2) values are 6.45 std or more from any bound: clipping is negligible
    noise = (corrupted - clean)[:, 2:].ravel()
    n = noise.size  # 48,000
    assert abs(noise.mean()) < 6 * math.sqrt(level / n)  # SE of the mean: sqrt(s/n) = 0.0035
    assert abs(noise.var() - level) < 6 * level * math.sqrt(2 / n)  # SE of a normal variance: s*sqrt(2/n) = 0.0039
    # values are independent: correlation between neighbouring values within 6/sqrt(n) of 0
    per_step = (corrupted - clean)[:, 4:]
    assert abs(np.corrcoef(per_step[:, :-1].ravel(), per_step[:, 1:].ravel())[0, 1]) < 6 / math.sqrt(per_step[:, 1:].size)
    # symmetric: the third central moment is 0, SE = sqrt(15 s^3 / n) = 0.008
    assert abs(np.mean(noise**3)) < 6 * math.sqrt(15 * level**3 / n)


def test_poisson_is_additive_centred_discrete_and_skewed() -> None:
    level, n_steps = 0.6, 2000
    env = PoissonNoise(FakeNavEnv(fixed_observation=all_hits_observation()), level=level)
    corrupted, clean = collect(env, n_steps)
    noise = (corrupted - clean)[:, 2:].ravel()
    n = noise.size
    counts = noise + level  # Poisson(s) counts, integers up to float32 rounding
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-4)
    assert counts.min() > -1e-4
    assert abs(noise.mean()) < 6 * math.sqrt(level / n)
    # Var of the sample variance ~ (mu4 - s^2)/n with mu4 = s + 3 s^2 for Poisson(s): SE = sqrt((s + 2s^2)/n) = 0.0048
    assert abs(noise.var() - level) < 6 * math.sqrt((level + 2 * level**2) / n)
    # third central moment of Poisson(s) is s; Var of its estimate ~ (mu6 - mu3^2 - 6 mu4 mu2 + 9 mu2^3)/n
    mu2, mu3, mu4, mu6 = level, level, level + 3 * level**2, level + 25 * level**2 + 15 * level**3
    se_third = math.sqrt((mu6 - mu3**2 - 6 * mu4 * mu2 + 9 * mu2**3) / n)  # 0.013
    assert abs(np.mean((noise - noise.mean()) ** 3) - level) < 6 * se_third
    # the counts follow Poisson(0.6): chi-square over 0, 1, 2, >= 3 against a 1e-6 quantile
    observed = np.bincount(np.minimum(np.round(counts).astype(int), 3), minlength=4)
    expected_p = stats.poisson.pmf([0, 1, 2], level)
    expected = n * np.append(expected_p, 1 - expected_p.sum())
    assert ((observed - expected) ** 2 / expected).sum() < stats.chi2.ppf(1 - 1e-6, df=3)


def test_poisson_corrupts_empty_beams_but_shot_noise_does_not() -> None:
    empty = all_hits_observation()
    empty[SONAR] = 0.0
    poisson, _ = collect(PoissonNoise(FakeNavEnv(fixed_observation=empty), level=0.6), 200)
    shot, _ = collect(PoissonShotNoise(FakeNavEnv(fixed_observation=empty), level=0.6), 200)
    # P(a Poisson(0.6) count equals 0.6) = 0: every empty beam value changes under additive Poisson noise
    assert np.all(poisson[:, SONAR] != 0.0)
    assert np.all(shot[:, SONAR] == 0.0)


def test_poisson_shot_mean_and_variance() -> None:
    level, n_steps, x = 0.6, 2000, 5.0
    env = PoissonShotNoise(FakeNavEnv(fixed_observation=all_hits_observation()), level=level)
    corrupted, _ = collect(env, n_steps)
    values = -corrupted[:, 5::2].ravel()  # the beams' y = -5: |x| = 5, sign kept
    assert np.all(np.sign(corrupted[:, 4::2]) >= 0) and np.all(np.sign(corrupted[:, 5::2]) <= 0)
    n = values.size  # 22,000
    variance = level * x  # 3.0
    assert abs(values.mean() - x) < 6 * math.sqrt(variance / n)
    lam = x / level  # Y = s * Poisson(lam): Var of the sample variance ~ s^4 (lam + 2 lam^2) / n, SE = 0.029
    # clipping at 10 cuts the tail above 2x the mean (P ~ 3e-3): compare with the exact variance of the clipped law
    k = np.arange(0, 200)
    clipped = np.minimum(level * k, SONAR_RANGE)
    pmf = stats.poisson.pmf(k, lam)
    clipped_variance = np.sum(pmf * clipped**2) - np.sum(pmf * clipped) ** 2
    assert abs(values.var() - clipped_variance) < 6 * math.sqrt(level**4 * (lam + 2 * lam**2) / n)
    assert abs(clipped_variance - variance) < 0.1  # the clipping is a small effect on the formula's variance


def test_poisson_shot_survives_tiny_levels() -> None:
    env = PoissonShotNoise(FakeNavEnv(), level=1e-300)
    corrupted, clean = collect(env, 20)
    assert np.all(np.isfinite(corrupted))
    np.testing.assert_allclose(corrupted, clean, atol=1e-4)  # variance s*|x| ~ 1e-299: the value itself


def test_salt_and_pepper_rate_odds_and_unbounded_goal() -> None:
    level, n_steps = 0.6, 2000
    env = SaltAndPepperNoise(FakeNavEnv(fixed_observation=all_hits_observation()), level=level)
    corrupted, clean = collect(env, n_steps)
    low, high = env.observation_space.low.astype(np.float64), env.observation_space.high.astype(np.float64)
    np.testing.assert_array_equal(corrupted[:, 2:4], clean[:, 2:4])  # goal: no finite bound, never replaced
    bounded = np.r_[0:2, SONAR.start : SONAR.stop]
    at_high = corrupted[:, bounded] == high[bounded]
    at_low = corrupted[:, bounded] == low[bounded]
    replaced = at_high | at_low
    unchanged = corrupted[:, bounded] == clean[:, bounded]
    assert np.all(replaced | unchanged)  # a value is either kept or set to a bound
    n, p = replaced.size, level / 4  # 48,000 values, p = 0.15
    assert abs(replaced.mean() - p) < 6 * math.sqrt(p * (1 - p) / n)  # SE 0.0016
    m = int(replaced.sum())
    assert abs(at_high.sum() / m - 0.5) < 6 * math.sqrt(0.25 / m)  # equal odds; SE 0.006
    # per channel, velocity bounds +-3, sonar +-10
    assert set(np.unique(corrupted[:, 0:2])) <= {-VELOCITY_BOUND, 0.5, -0.5, VELOCITY_BOUND}


def test_salt_and_pepper_needs_a_bounded_channel() -> None:
    with pytest.raises(ValueError, match="unbounded"):
        SaltAndPepperNoise(FakeNavEnv(), level=0.5, channels=("goal",))
    with pytest.raises(ValueError, match="at most 4"):
        SaltAndPepperNoise(FakeNavEnv(), level=4.5)


def test_occlusion_rate_run_length_and_position() -> None:
    level, n_steps = 0.6, 3000
    env = OcclusionNoise(FakeNavEnv(fixed_observation=all_hits_observation()), level=level)
    corrupted, clean = collect(env, n_steps)
    np.testing.assert_array_equal(corrupted[:, :4], clean[:, :4])  # velocity and goal untouched
    beams = corrupted[:, SONAR].reshape(n_steps, NUM_BEAMS, 2)
    dark = np.all(beams == 0.0, axis=2)  # every beam of the clean observation hits at (2, -5)
    np.testing.assert_array_equal(beams[~dark], np.tile([2.0, -5.0], ((~dark).sum(), 1)))  # others unchanged
    dark_count = dark.sum(axis=1)
    assert set(np.unique(dark_count)) == {0, 3}
    occluded = dark_count == 3
    assert abs(occluded.mean() - level) < 6 * math.sqrt(level * (1 - level) / n_steps)  # SE 0.009
    first = np.argmax(dark[occluded], axis=1)
    rows = dark[occluded]
    for offset in range(3):  # contiguous: beams first, first+1, first+2
        assert np.all(rows[np.arange(len(first)), first + offset])
    # start beam uniform over the 9 possible positions
    observed = np.bincount(first, minlength=NUM_BEAMS - 2)
    expected = np.full(NUM_BEAMS - 2, len(first) / (NUM_BEAMS - 2))
    assert ((observed - expected) ** 2 / expected).sum() < stats.chi2.ppf(1 - 1e-6, df=NUM_BEAMS - 3)


def test_occlusion_needs_the_sonar_and_a_probability() -> None:
    with pytest.raises(ValueError, match="add 'sonar'"):
        OcclusionNoise(FakeNavEnv(), level=0.5, channels=("velocity", "goal"))
    with pytest.raises(ValueError, match="at most 1"):
        OcclusionNoise(FakeNavEnv(), level=1.5)
    always = OcclusionNoise(FakeNavEnv(fixed_observation=all_hits_observation()), level=1.0)
    corrupted, _ = collect(always, 50)
    assert np.all((corrupted[:, SONAR] == 0.0).sum(axis=1) == 6)


def test_dead_sector_darkens_the_same_contiguous_beams_for_a_whole_episode() -> None:
    from usv_nav.noise import NOISE_CONDITIONS, DeadSectorNoise

    assert NOISE_CONDITIONS["dead_sector"] is DeadSectorNoise
    env = DeadSectorNoise(FakeNavEnv(fixed_observation=all_hits_observation()), level=0.3)  # round(0.3 * 11) = 3 beams
    starts = []
    for episode in range(400):
        observation, info = env.reset(seed=episode)
        frames = [observation]
        for _ in range(info["episode_length"]):
            frames.append(env.step(0)[0])
        beams = np.asarray(frames, dtype=np.float64)[:, SONAR].reshape(len(frames), NUM_BEAMS, 2)
        dark = np.all(beams == 0.0, axis=2)
        assert np.all(dark == dark[0]), "the same beams at every step of the episode"
        (positions,) = np.nonzero(dark[0])
        assert len(positions) == 3 and np.all(np.diff(positions) == 1), positions
        np.testing.assert_array_equal(beams[~dark], np.tile([2.0, -5.0], ((~dark).sum(), 1)))
        np.testing.assert_array_equal(np.asarray(frames)[:, :4], np.asarray(frames)[0:1, :4].repeat(len(frames), 0))
        starts.append(positions[0])
    # the sector's position is uniform over the 9 possible starts, drawn per episode
    observed = np.bincount(starts, minlength=NUM_BEAMS - 2)
    expected = np.full(NUM_BEAMS - 2, len(starts) / (NUM_BEAMS - 2))
    assert ((observed - expected) ** 2 / expected).sum() < stats.chi2.ppf(1 - 1e-6, df=NUM_BEAMS - 3)
    assert (
        DeadSectorNoise(FakeNavEnv(), level=0.0).sector_size == 0
        and DeadSectorNoise(FakeNavEnv(), level=1.0).sector_size == 11
    )
    assert DeadSectorNoise(FakeNavEnv(), level=0.01).sector_size == 1, "a positive level kills at least one beam"
    with pytest.raises(ValueError, match="add 'sonar'"):
        DeadSectorNoise(FakeNavEnv(), level=0.5, channels=("velocity", "goal"))
    with pytest.raises(ValueError, match="at most 1"):
        DeadSectorNoise(FakeNavEnv(), level=1.5)


def test_sonar_blanked_reads_no_reflection_on_every_beam_and_leaves_the_rest() -> None:
    from usv_nav.noise import NOISE_CONDITIONS, SonarBlankedNoise

    assert NOISE_CONDITIONS["sonar_blanked"] is SonarBlankedNoise
    env = SonarBlankedNoise(FakeNavEnv(fixed_observation=all_hits_observation()), level=0.6)
    corrupted, clean = collect(env, 20)
    assert np.all(corrupted[:, SONAR] == 0.0) and np.all(clean[:, SONAR] != 0.0)
    np.testing.assert_array_equal(corrupted[:, :4], clean[:, :4])
    with pytest.raises(ValueError, match="add 'sonar'"):
        SonarBlankedNoise(FakeNavEnv(), channels=("velocity", "goal"))


def test_clipping_to_the_physical_range() -> None:
    env = GaussianNoise(FakeNavEnv(), level=100.0)  # std 10: a large share of values saturates
    corrupted, clean = collect(env, 400)
    low, high = env.observation_space.low, env.observation_space.high
    assert np.all(corrupted[:, 0:2] >= -VELOCITY_BOUND) and np.all(corrupted[:, 0:2] <= VELOCITY_BOUND)
    assert np.all(np.abs(corrupted[:, SONAR]) <= SONAR_RANGE)
    assert np.mean(np.isin(corrupted[:, SONAR], [-SONAR_RANGE, SONAR_RANGE])) > 0.2
    assert np.mean(np.isin(corrupted[:, 0:2], [-VELOCITY_BOUND, VELOCITY_BOUND])) > 0.5
    # goal is not clipped: with std 10 around |x| <= 40 some values leave [-40, 40]
    assert np.any(np.abs(corrupted[:, 2:4]) > 40.0)
    assert np.all((corrupted >= low) & (corrupted <= high))


@pytest.mark.parametrize("channels", [("velocity",), ("goal",), ("sonar",), ("velocity", "sonar")])
def test_only_the_selected_channels_change(channels: tuple[str, ...]) -> None:
    env = GaussianNoise(FakeNavEnv(), level=0.6, channels=channels)
    corrupted, clean = collect(env, 100)
    layout = env.unwrapped.observation_channels
    for name, part in layout.items():
        changed = np.any(corrupted[:, part] != clean[:, part])
        assert changed == (name in channels), name


def test_corrupt_empty_beams_option() -> None:
    level = 0.6
    with_phantoms, clean = collect(GaussianNoise(FakeNavEnv(), level=level), 500)
    without, clean_again = collect(GaussianNoise(FakeNavEnv(), level=level, corrupt_empty_beams=False), 500)
    np.testing.assert_array_equal(clean, clean_again)
    empty = np.repeat(np.all(clean[:, SONAR].reshape(-1, NUM_BEAMS, 2) == 0.0, axis=2), 2, axis=1)
    assert empty.mean() > 0.3  # the fake env leaves half the beams empty
    assert np.all(without[:, SONAR][empty] == 0.0)
    assert np.all(with_phantoms[:, SONAR][empty] != 0.0)
    # a phantom is close by: distance of the noisy empty beam from the robot ~ sqrt(2 s) on average (Rayleigh)
    phantom_distance = np.hypot(with_phantoms[:, 4::2], with_phantoms[:, 5::2])[empty[:, ::2]]
    assert abs(phantom_distance.mean() - math.sqrt(math.pi * level / 2)) < 0.05
    # beams that hit are corrupted either way, by the same draws (the noise stream ignores the option)
    np.testing.assert_array_equal(without[:, SONAR][~empty], with_phantoms[:, SONAR][~empty])


# -- the mixture --------------------------------------------------------------------------------------------------------


def run_episodes(env: NoiseMixture, n_episodes: int, seed: int, options: dict | None = None) -> list[list[dict]]:
    """Infos of every reset and step, per episode."""
    episodes = []
    for episode in range(n_episodes):
        _, info = env.reset(seed=seed if episode == 0 else None, options=options)
        infos = [info]
        done = False
        while not done:
            _, _, terminated, truncated, info = env.step(0)
            infos.append(info)
            done = terminated or truncated
        episodes.append(infos)
    return episodes


def test_mixture_label_on_every_step_and_constant_within_episode() -> None:
    env = NoiseMixture(FakeNavEnv(), conditions=FOUR_TYPES, level=0.5)
    episodes = run_episodes(env, 60, seed=3)
    for infos in episodes:
        groups = {info["noise_group"] for info in infos}
        names = {info["noise_condition"] for info in infos}
        assert len(groups) == 1 and len(names) == 1
        (group,) = groups
        assert isinstance(group, int) and names == {FOUR_TYPES[group]}
        assert infos[-1]["outcome"] == "success"  # the terminal step carries the label and the env's own info
    assert {infos[0]["noise_group"] for infos in episodes} == {0, 1, 2, 3}
    assert env.n_groups == 4 and env.condition_names == FOUR_TYPES


@pytest.mark.parametrize("weights", [None, (1.0, 2.0, 5.0)])
def test_mixture_group_frequencies_match_weights(weights: tuple[float, ...] | None) -> None:
    n_episodes = 3000
    env = NoiseMixture(FakeNavEnv(max_episode_length=1), conditions=("gaussian", "poisson", "none"), weights=weights)
    groups = np.array([env.reset(seed=11 if k == 0 else None)[1]["noise_group"] for k in range(n_episodes)])
    expected_p = np.full(3, 1 / 3) if weights is None else np.asarray(weights) / sum(weights)
    observed = np.bincount(groups, minlength=3)
    chi_square = ((observed - n_episodes * expected_p) ** 2 / (n_episodes * expected_p)).sum()
    assert chi_square < stats.chi2.ppf(1 - 1e-6, df=2)  # 27.6: a false failure once in a million seeds
    # and the test has power: against uniform, weights (1, 2, 5) give chi-square ~ 1,000
    if weights is not None:
        uniform = np.full(3, n_episodes / 3)
        assert ((observed - uniform) ** 2 / uniform).sum() > stats.chi2.ppf(1 - 1e-6, df=2)


def test_zero_weight_condition_is_never_drawn() -> None:
    env = NoiseMixture(FakeNavEnv(max_episode_length=1), conditions=("gaussian", "poisson"), weights=(0.0, 1.0))
    assert {env.reset(seed=k)[1]["noise_group"] for k in range(100)} == {1}


def test_forced_noise_group() -> None:
    env = NoiseMixture(FakeNavEnv(), conditions=("gaussian", "poisson", "none"))
    for group in (0, 1, 2, np.int64(1)):
        episodes = run_episodes(env, 3, seed=5, options={"noise_group": group})
        assert all(info["noise_group"] == group for infos in episodes for info in infos)
    # the key is not passed down to the env; other options are
    _, info = env.reset(seed=5, options={"noise_group": 0, "scenario": "x"})
    assert info["options"] == {"scenario": "x"}
    # None draws as usual
    _, info = env.reset(seed=5, options={"noise_group": None})
    assert info["noise_group"] == env.reset(seed=5)[1]["noise_group"]
    for bad in (3, -1, 1.0, "0", True):
        with pytest.raises(ValueError, match="noise_group"):
            env.reset(options={"noise_group": bad})


def test_forcing_a_group_does_not_shift_later_noise() -> None:
    free = NoiseMixture(FakeNavEnv(), conditions=("gaussian", "poisson"))
    forced = NoiseMixture(FakeNavEnv(), conditions=("gaussian", "poisson"))
    free.reset(seed=9)
    forced.reset(seed=9, options={"noise_group": 1})
    for _ in range(5):
        observation_free, info_free = free.reset()
        observation_forced, info_forced = forced.reset()
        assert info_free["noise_group"] == info_forced["noise_group"]
        np.testing.assert_array_equal(observation_free, observation_forced)


def test_mixture_levels_per_condition() -> None:
    env = NoiseMixture(FakeNavEnv(), conditions=("gaussian", "gaussian"), level=(0.0, 0.6))
    assert env.levels == (0.0, 0.6)
    observation, _ = env.reset(seed=0, options={"noise_group": 0})
    np.testing.assert_array_equal(observation, env.unwrapped.clean_observation())
    with pytest.raises(ValueError, match="one level or one per condition"):
        NoiseMixture(FakeNavEnv(), conditions=("gaussian", "poisson"), level=(0.2, 0.4, 0.6))


def test_mixture_empty_beams_and_level_per_condition() -> None:
    """Setting 2 of the DRO study: gaussian 0.6 on real returns only, poisson 5 on every value, empty beams too."""
    env = NoiseMixture(
        FakeNavEnv(max_episode_length=20),
        conditions=("gaussian", "poisson"),
        level=(0.6, 5.0),
        corrupt_empty_beams=[False, True],
    )
    assert env.corrupt_empty_beams_by_condition == (False, True) and env.corrupt_empty_beams == (False, True)
    assert env.levels == (0.6, 5.0)
    goal_noise: dict[int, list[np.ndarray]] = {0: [], 1: []}
    changed_empty: dict[int, list[np.ndarray]] = {0: [], 1: []}
    for episode in range(200):
        group = episode % 2
        observation, _ = env.reset(seed=episode, options={"noise_group": group})
        done = False
        while True:
            clean = env.unwrapped.clean_observation().astype(np.float64)
            goal_noise[group].append(observation[2:4].astype(np.float64) - clean[2:4])
            empty = np.repeat(np.all(clean[SONAR].reshape(-1, 2) == 0.0, axis=1), 2)
            changed_empty[group].append(observation[SONAR][empty] != 0.0)
            if done:
                break
            observation, _, terminated, truncated, _ = env.step(0)
            done = terminated or truncated
    for group in (0, 1):
        goal_noise[group], changed_empty[group] = np.concatenate(goal_noise[group]), np.concatenate(changed_empty[group])
    assert len(changed_empty[0]) > 1000 and len(goal_noise[1]) > 1000
    assert not changed_empty[0].any(), "empty beams stay (0, 0) under the first condition"
    # Poisson(5) - 5 is 0 with probability 5^5 e^-5 / 5! = 0.175: about 82% of the empty values become phantoms
    share = changed_empty[1].mean()
    assert abs(share - (1 - 5**5 * math.exp(-5) / 120)) < 6 * math.sqrt(0.825 * 0.175 / len(changed_empty[1]))
    # the unbounded goal channel shows each condition's own variance (6 standard errors of a sample variance)
    for group, level, fourth_moment in ((0, 0.6, 3 * 0.6**2), (1, 5.0, 5.0 * (1 + 3 * 5.0))):
        variance, n = goal_noise[group].var(), len(goal_noise[group])
        assert abs(variance - level) < 6 * math.sqrt((fourth_moment - level**2) / n), (group, variance)
    assert NoiseMixture(FakeNavEnv(), corrupt_empty_beams=[False, False]).corrupt_empty_beams is False


# -- seeding ------------------------------------------------------------------------------------------------------------


def trajectory(env: gymnasium.Env, seed: int, n_episodes: int = 4) -> tuple[np.ndarray, list]:
    observations, labels = [], []
    for episode in range(n_episodes):
        observation, info = env.reset(seed=seed if episode == 0 else None)
        observations.append(observation)
        labels.append(info.get("noise_group"))
        done = False
        while not done:
            observation, _, terminated, truncated, info = env.step(0)
            observations.append(observation)
            labels.append(info.get("noise_group"))
            done = terminated or truncated
    return np.asarray(observations), labels


@pytest.mark.parametrize("make", [lambda: NoiseMixture(FakeNavEnv(), FOUR_TYPES), lambda: GaussianNoise(FakeNavEnv())])
def test_same_seed_same_noise_and_other_seed_other_noise(make) -> None:
    first, labels_first = trajectory(make(), seed=21)
    second, labels_second = trajectory(make(), seed=21)
    np.testing.assert_array_equal(first, second)
    assert labels_first == labels_second
    other, _ = trajectory(make(), seed=22)
    assert first.shape != other.shape or np.any(first != other)


def test_noise_leaves_the_env_random_stream_alone() -> None:
    clean_env = FakeNavEnv()
    noisy_env = NoiseMixture(FakeNavEnv(), FOUR_TYPES)
    for seed in (0, 1, None, None, 7):
        _, clean_info = clean_env.reset(seed=seed)
        _, noisy_info = noisy_env.reset(seed=seed)
        assert clean_info["episode_length"] == noisy_info["episode_length"]
        assert clean_env.np_random.bit_generator.state == noisy_env.unwrapped.np_random.bit_generator.state
        np.testing.assert_array_equal(clean_env.clean_observation(), noisy_env.unwrapped.clean_observation())


def test_noise_stream_is_salted_seed_and_episode_index() -> None:
    """The noise of episode k comes from SeedSequence(seed, spawn_key=(salt,)) child k, whatever happened before."""
    env = GaussianNoise(FakeNavEnv(fixed_observation=all_hits_observation()), level=0.6)
    observation, _ = env.reset(seed=4)
    env.step(0)
    env.reset()  # episode 1, after a different number of steps than below
    observation_episode_1 = env.reset()[0]  # episode 2
    other = GaussianNoise(FakeNavEnv(fixed_observation=all_hits_observation()), level=0.6)
    other.reset(seed=4)
    for _ in range(3):
        other.step(0)
    other.reset()
    np.testing.assert_array_equal(other.reset()[0], observation_episode_1)
    # and it is exactly the documented stream: child 2 of the salted root, second sub-stream
    root = np.random.SeedSequence(entropy=4, spawn_key=(NOISE_SEED_SALT,))
    children = root.spawn(3)
    noise_rng = np.random.default_rng(children[2].spawn(2)[1])
    expected = np.float32(all_hits_observation() + noise_rng.normal(0.0, math.sqrt(0.6), 26))
    np.testing.assert_allclose(observation_episode_1, expected, rtol=0, atol=1e-6)


def test_unseeded_first_reset_is_random() -> None:
    first = GaussianNoise(FakeNavEnv()).reset()[0]
    second = GaussianNoise(FakeNavEnv()).reset()[0]
    assert np.any(first != second)


def test_step_before_reset_is_refused() -> None:
    with pytest.raises(gymnasium.error.ResetNeeded):
        NoiseMixture(FakeNavEnv()).step(0)
    with pytest.raises(gymnasium.error.ResetNeeded):
        GaussianNoise(FakeNavEnv()).step(0)


# -- bad input and the registry -----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"conditions": ("gaussian", "fog")}, r"unknown noise condition 'fog'.*'gaussian'.*'occlusion'"),
        ({"conditions": ()}, "empty"),
        ({"conditions": 3}, "list of noise condition names"),
        ({"level": -0.1}, "finite number >= 0"),
        ({"level": float("nan")}, "finite number >= 0"),
        ({"level": float("inf")}, "finite number >= 0"),
        ({"level": "high"}, "must be a number"),
        ({"level": None}, "must be a number"),
        ({"level": 1e5}, "at most"),
        ({"weights": (1.0,)}, "1 entries but there are 2 conditions"),
        ({"weights": (0.0, 0.0)}, "positive"),
        ({"weights": (-1.0, 2.0)}, ">= 0"),
        ({"weights": (float("nan"), 1.0)}, "finite"),
        ({"weights": ("a", "b")}, "numbers"),
        ({"channels": ("sonar", "lidar")}, r"unknown channel.*'lidar'.*'goal', 'sonar', 'velocity'"),
        ({"channels": ()}, "selects nothing"),
        ({"channels": 5}, "list of channel names"),
        ({"corrupt_empty_beams": "yes"}, "True or False"),
        ({"corrupt_empty_beams": (True,)}, "1 entries but there are 2 conditions"),
        ({"corrupt_empty_beams": (True, "no")}, "True or False"),
    ],
)
def test_bad_input_raises_value_error_with_the_fix(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        NoiseMixture(FakeNavEnv(), **kwargs)


def test_a_single_name_is_one_condition() -> None:
    env = NoiseMixture(FakeNavEnv(), conditions="poisson")
    assert env.condition_names == ("poisson",) and env.reset(seed=0)[1]["noise_condition"] == "poisson"


def test_needs_a_flat_box() -> None:
    class DictEnv(FakeNavEnv):
        def __init__(self):
            super().__init__()
            self.observation_space = spaces.Dict({"x": self.observation_space})

    with pytest.raises(ValueError, match="flat Box"):
        GaussianNoise(DictEnv())


class CalibrationBias(ObservationNoise):
    """A constant offset per episode: a miscalibrated sensor (the worked example of docs/noise.md)."""

    condition_name = "calibration_bias"

    def start_episode(self, rng: np.random.Generator) -> None:
        self.bias = rng.normal(0.0, math.sqrt(self.level), size=self.observation_size)

    def perturb(self, clean: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return clean + self.bias


@pytest.fixture
def calibration_bias_registered():
    register_noise_condition("calibration_bias", CalibrationBias)
    yield
    NOISE_CONDITIONS.pop("calibration_bias", None)


def test_registering_a_new_condition(calibration_bias_registered) -> None:
    assert resolve_noise_condition("calibration_bias") is CalibrationBias
    env = NoiseMixture(FakeNavEnv(fixed_observation=all_hits_observation()), ("calibration_bias", "none"), level=0.6)
    episodes = []
    for seed in range(6):
        observation, info = env.reset(seed=seed, options={"noise_group": 0})
        steps = [observation] + [env.step(0)[0] for _ in range(1)]
        episodes.append(steps)
        np.testing.assert_array_equal(steps[0], steps[1])  # constant within the episode
    assert np.any(episodes[0][0] != episodes[1][0])  # different between episodes
    with pytest.raises(ValueError, match="already registered"):
        register_noise_condition("calibration_bias", GaussianNoise)
    register_noise_condition("calibration_bias", CalibrationBias)  # same class again: fine
    with pytest.raises(ValueError, match="subclass"):
        register_noise_condition("bad", dict)
    with pytest.raises(ValueError, match="non-empty"):
        register_noise_condition("", CalibrationBias)
    # a class can be used without registering it
    assert NoiseMixture(FakeNavEnv(), conditions=(CalibrationBias,)).condition_names == ("calibration_bias",)


def test_builtin_registry_names() -> None:
    assert {"gaussian", "poisson", "poisson_shot", "salt_and_pepper", "occlusion", "none"} <= set(NOISE_CONDITIONS)
    assert NOISE_CONDITIONS["none"] is NoNoise


# -- fuzz ---------------------------------------------------------------------------------------------------------------

CHANNEL_NAMES = ("velocity", "goal", "sonar", "lidar")
levels = st.one_of(
    st.floats(min_value=0.0, max_value=1.0),
    st.floats(min_value=0.0, max_value=1.0),
    st.floats(min_value=0.0, max_value=200.0),
    st.sampled_from([0.0, 0.2, 0.4, 0.6, 1.0, 4.0, -0.5, float("nan"), float("inf"), 1e-300, 1e4]),
)


@st.composite
def mixture_configurations(draw):
    """Mostly valid configurations (so the stepping path is exercised), with every kind of bad input mixed in."""
    names = st.sampled_from(sorted(NOISE_CONDITIONS) * 3 + ["fog"])
    size = draw(st.sampled_from([0, 1, 1, 2, 2, 2, 3, 4, 4]))
    conditions = draw(st.lists(names, min_size=size, max_size=size))
    level = draw(st.one_of(levels, st.lists(levels, min_size=len(conditions), max_size=len(conditions))))
    channels = draw(st.one_of(st.none(), st.lists(st.sampled_from(CHANNEL_NAMES), min_size=0, max_size=3)))
    weights = draw(
        st.one_of(
            st.none(),
            st.lists(st.floats(min_value=0.0, max_value=5.0), min_size=len(conditions), max_size=len(conditions)),
            st.lists(st.one_of(st.floats(min_value=-1.0, max_value=5.0), st.just(float("nan"))), min_size=0, max_size=4),
        )
    )
    return {"conditions": conditions, "level": level, "channels": channels, "weights": weights}


@pytest.mark.parametrize("make_env", [FakeNavEnv, MarineNavEnv], ids=["fake", "MarineNavEnv"])
@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(
    configuration=mixture_configurations(),
    corrupt_empty_beams=st.booleans(),
    seed=st.integers(min_value=0, max_value=2**32),
    actions=st.lists(st.integers(min_value=0, max_value=8), min_size=1, max_size=12),
)
def test_fuzz_configurations(make_env, configuration, corrupt_empty_beams, seed, actions) -> None:
    conditions = configuration["conditions"]
    try:
        env = NoiseMixture(make_env(), corrupt_empty_beams=corrupt_empty_beams, **configuration)
    except ValueError as error:
        text = str(error)
        assert any(word in text for word in ("noise condition", "level", "weights", "channel", "occlusion", "salt"))
        event("rejected with ValueError")
        return
    event("built")
    observation, info = env.reset(seed=seed)
    for action in actions:
        assert observation.dtype == np.float32 and np.all(~np.isnan(observation))
        assert env.observation_space.contains(observation)
        assert 0 <= info["noise_group"] < len(conditions)
        assert info["noise_condition"] == conditions[info["noise_group"]]
        observation, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            observation, info = env.reset()
