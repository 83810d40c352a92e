"""Tests of the persistent noise conditions of usv_nav.noise, ``salt_and_pepper_burst`` and ``persistent_occlusion``:
the law of their bursts and occlusions, that the affected beams stay the same while one lasts, seeding and common
random numbers, and that their state survives a checkpoint in the middle of an episode.

Statistical tolerances are 6 standard errors of the estimate (as in ``test_noise.py``); the steps of one condition are
serially correlated, so each standard error is the asymptotic one of the process (the formula is next to each
assertion), not the binomial one. The seeds are fixed: a failure is a real change, not bad luck.
"""

from __future__ import annotations

import math
import pickle
import warnings

import cloudpickle
import gymnasium
import numpy as np
import pytest
import usv_nav
from scipy import stats
from usv_nav.history import FrameHistory
from usv_nav.noise import (
    NOISE_CONDITIONS,
    NoiseMixture,
    PersistentOcclusionNoise,
    SaltAndPepperBurstNoise,
    make_noise_condition,
)

from tests.envs.test_noise import NUM_BEAMS, SONAR, SONAR_RANGE, FakeNavEnv, all_hits_observation, trajectory

NOISY_ID = "usv_nav/MarineNavNoisy-v0"
PERSISTENT = ("salt_and_pepper_burst", "persistent_occlusion")
N_STEPS = 40_000


def one_long_episode(condition, n_steps: int = N_STEPS, seed: int = 2024) -> np.ndarray:
    """``n_steps`` corrupted copies of the all-hits observation, as one episode of ``n_steps`` steps (the way
    :class:`NoiseMixture` drives a condition: ``start_episode`` then ``corrupt`` at every step, one generator)."""
    rng = np.random.default_rng(seed)
    clean = all_hits_observation()
    condition.start_episode(rng)
    return np.asarray([condition.corrupt(clean, rng) for _ in range(n_steps)], dtype=np.float64)


def runs(labels: np.ndarray) -> list[tuple[int, int, int]]:
    """The maximal runs of equal consecutive labels: (label, first step, length)."""
    change = np.flatnonzero(np.diff(labels)) + 1
    starts = np.concatenate([[0], change])
    lengths = np.diff(np.concatenate([starts, [len(labels)]]))
    return [(int(labels[start]), int(start), int(length)) for start, length in zip(starts, lengths)]


def complete(all_runs: list[tuple[int, int, int]]) -> list[tuple[int, int, int]]:
    """The runs that neither the start nor the end of the record cuts."""
    return all_runs[1:-1]


def first_changed_beam(frames: np.ndarray) -> np.ndarray:
    """Per frame, the first sonar beam that differs from the all-hits reading (2, -5), or -1."""
    beams = frames[:, SONAR].reshape(len(frames), NUM_BEAMS, 2)
    changed = np.any(beams != np.array([2.0, -5.0]), axis=2)
    return np.where(changed.any(axis=1), np.argmax(changed, axis=1), -1)


# -- salt_and_pepper_burst --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("level, burst_length", [(0.5, 8.0), (0.2, 3.0)])
def test_salt_and_pepper_burst_share_burst_lengths_and_gaps(level: float, burst_length: float) -> None:
    condition = SaltAndPepperBurstNoise(FakeNavEnv(), level=level, burst_length=burst_length)
    a, b = level / (burst_length * (1 - level)), 1 / burst_length
    assert (condition.start_probability, condition.end_probability) == pytest.approx((a, b))
    frames = one_long_episode(condition)
    first = first_changed_beam(frames)
    in_burst = first >= 0
    # the share of burst steps: a two-state chain's indicator has asymptotic variance pi (1 - pi) (1 + l) / (1 - l),
    # l = 1 - a - b (0.0094 at (0.5, 8)); per-step independent bursts would give the same share, so the runs decide
    correlation = 1 - a - b
    se_share = math.sqrt(level * (1 - level) * (1 + correlation) / (1 - correlation) / N_STEPS)
    assert abs(in_burst.mean() - level) < 6 * se_share
    bursts = [length for label, _, length in complete(runs(in_burst.astype(int))) if label == 1]
    gaps = [length for label, _, length in complete(runs(in_burst.astype(int))) if label == 0]
    # burst lengths are geometric on 1, 2, ...: mean 1/b, variance (1 - b)/b^2 (SE 0.15 at (0.5, 8)); independent
    # steps would give bursts of mean 1 / (1 - level) = 2
    assert abs(np.mean(bursts) - burst_length) < 6 * math.sqrt((1 - b) / b**2 / len(bursts))
    assert abs(np.mean(gaps) - 1 / a) < 6 * math.sqrt((1 - a) / a**2 / len(gaps))
    # geometric, not fixed: a share b of the bursts last one step
    one_step = np.mean(np.asarray(bursts) == 1)
    assert abs(one_step - b) < 6 * math.sqrt(b * (1 - b) / len(bursts))


def test_salt_and_pepper_burst_saturates_the_same_three_beams_for_a_whole_burst() -> None:
    condition = SaltAndPepperBurstNoise(FakeNavEnv(), level=0.5)
    frames = one_long_episode(condition, n_steps=20_000)
    low, high = condition.low, condition.high
    clean = all_hits_observation().astype(np.float64)
    np.testing.assert_array_equal(frames[:, :4], np.tile(clean[:4], (len(frames), 1)))  # velocity and goal clean
    first = first_changed_beam(frames)
    starts, at_high = [], []
    for label, start, length in runs(first):
        burst = frames[start : start + length]
        if label < 0:
            np.testing.assert_array_equal(burst, np.tile(clean, (length, 1)))  # outside bursts: clean
            continue
        np.testing.assert_array_equal(burst, np.tile(burst[0], (length, 1)))  # persistence: the very same frame
        beams = burst[0, SONAR].reshape(NUM_BEAMS, 2)
        changed = np.flatnonzero(np.any(beams != np.array([2.0, -5.0]), axis=1))
        np.testing.assert_array_equal(changed, label + np.arange(3))  # three contiguous beams
        sector = np.r_[SONAR.start + 2 * label : SONAR.start + 2 * label + 6]
        assert np.all((burst[0, sector] == low[sector]) | (burst[0, sector] == high[sector]))  # every value at a bound
        starts.append(label)
        at_high.extend(burst[0, sector] == high[sector])
    # the sector's position is uniform over the 9 starts; the bounds have equal odds
    observed = np.bincount(starts, minlength=NUM_BEAMS - 2)
    expected = np.full(NUM_BEAMS - 2, len(starts) / (NUM_BEAMS - 2))
    assert ((observed - expected) ** 2 / expected).sum() < stats.chi2.ppf(1 - 1e-6, df=NUM_BEAMS - 3)
    assert abs(np.mean(at_high) - 0.5) < 6 * math.sqrt(0.25 / len(at_high))
    assert np.all(np.abs(frames[:, SONAR]) <= SONAR_RANGE)


def test_salt_and_pepper_burst_spares_empty_beams_when_asked() -> None:
    empty = all_hits_observation()
    empty[SONAR] = 0.0
    spared = SaltAndPepperBurstNoise(FakeNavEnv(fixed_observation=empty), level=0.8, corrupt_empty_beams=False)
    hit = SaltAndPepperBurstNoise(FakeNavEnv(fixed_observation=empty), level=0.8)
    spared_frames, _ = collect_episodes(spared, 40)
    hit_frames, _ = collect_episodes(hit, 40)
    assert np.all(spared_frames[:, SONAR] == 0.0)
    assert np.mean(np.any(hit_frames[:, SONAR] != 0.0, axis=1)) > 0.5


# -- persistent_occlusion ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("level, duration", [(0.1, 10), (0.3, 4)])
def test_persistent_occlusion_share_and_duration(level: float, duration: int) -> None:
    condition = PersistentOcclusionNoise(FakeNavEnv(), level=level, duration=duration)
    share = level * duration / (1 - level + level * duration)
    assert condition.occluded_share == pytest.approx(share)
    frames = one_long_episode(condition)
    np.testing.assert_array_equal(frames[:, :4], np.tile(all_hits_observation()[:4], (len(frames), 1)))
    beams = frames[:, SONAR].reshape(len(frames), NUM_BEAMS, 2)
    dark = np.all(beams == 0.0, axis=2)
    np.testing.assert_array_equal(beams[~dark], np.tile([2.0, -5.0], ((~dark).sum(), 1)))  # the others unchanged
    assert set(np.unique(dark.sum(axis=1))) == {0, 3}
    first = np.where(dark.any(axis=1), np.argmax(dark, axis=1), -1)
    occluded = first >= 0
    # renewal-reward: cycles of `duration` occluded steps and a gap G geometric on 0, 1, ... (mean (1-p)/p, variance
    # (1-p)/p^2); the share's asymptotic variance is share^2 Var(G) / E[cycle] / n (SE 0.0057 at (0.1, 10))
    gap_variance, cycle = (1 - level) / level**2, duration + (1 - level) / level
    assert abs(occluded.mean() - share) < 6 * math.sqrt(share**2 * gap_variance / cycle / N_STEPS)
    # the same beams for `duration` steps: a run of one position lasts a multiple of duration (two occlusions back to
    # back at the same one of the 9 positions merge, probability q = p / 9); independent steps give runs of ~1 step
    same_beams = [length for label, _, length in complete(runs(first)) if label >= 0]
    assert all(length % duration == 0 for length in same_beams), sorted(set(same_beams))
    q = level / (NUM_BEAMS - 2)
    assert abs(np.mean(same_beams) - duration / (1 - q)) < 6 * duration * math.sqrt(q) / (1 - q) / math.sqrt(len(same_beams))
    # the clean runs between occlusions: G given G >= 1, mean 1/p, variance (1-p)/p^2
    clean_runs = [length for label, _, length in complete(runs(first)) if label < 0]
    assert abs(np.mean(clean_runs) - 1 / level) < 6 * math.sqrt(gap_variance / len(clean_runs))
    # positions uniform over the 9 starts
    observed = np.bincount([label for label, _, _ in runs(first) if label >= 0], minlength=NUM_BEAMS - 2)
    expected = np.full(NUM_BEAMS - 2, observed.sum() / (NUM_BEAMS - 2))
    assert ((observed - expected) ** 2 / expected).sum() < stats.chi2.ppf(1 - 1e-6, df=NUM_BEAMS - 3)


def test_persistent_occlusion_at_the_extremes() -> None:
    never = PersistentOcclusionNoise(FakeNavEnv(), level=0.0)
    np.testing.assert_array_equal(one_long_episode(never, 200), np.tile(all_hits_observation(), (200, 1)))
    always = PersistentOcclusionNoise(FakeNavEnv(), level=1.0, duration=5)
    assert always.occluded_share == 1.0
    frames = one_long_episode(always, 200)
    assert np.all((frames[:, SONAR] == 0.0).sum(axis=1) == 6)
    assert all(length % 5 == 0 for _, _, length in complete(runs(first_changed_beam(frames))))


# -- both ---------------------------------------------------------------------------------------------------------------


def collect_episodes(condition, n_episodes: int, first_seed: int = 0) -> tuple[np.ndarray, list[int]]:
    """Every frame of ``n_episodes`` episodes (reset with seeds ``first_seed, first_seed + 1, ...``) and their lengths."""
    frames, lengths = [], []
    for episode in range(n_episodes):
        observation, info = condition.reset(seed=first_seed + episode)
        frames.append(observation)
        for _ in range(info["episode_length"]):
            frames.append(condition.step(0)[0])
        lengths.append(info["episode_length"] + 1)
    return np.asarray(frames, dtype=np.float64), lengths


@pytest.mark.parametrize("name", PERSISTENT)
def test_each_episode_starts_in_the_stationary_law(name: str) -> None:
    """The first observation of an episode is corrupted with the long-run share, not with the (much smaller) chance
    that a burst or an occlusion starts at one step."""
    n_episodes = 3000
    condition = make_noise_condition(name, FakeNavEnv(fixed_observation=all_hits_observation(), max_episode_length=1))
    share = condition.level if name == "salt_and_pepper_burst" else condition.occluded_share  # 0.6 and 0.9375
    first_frames = np.asarray([condition.reset(seed=seed)[0] for seed in range(n_episodes)], dtype=np.float64)
    corrupted = np.mean(first_changed_beam(first_frames) >= 0)
    assert abs(corrupted - share) < 6 * math.sqrt(share * (1 - share) / n_episodes)


@pytest.mark.parametrize(
    "make",
    [
        lambda: SaltAndPepperBurstNoise(FakeNavEnv(max_episode_length=40), level=0.5),
        lambda: PersistentOcclusionNoise(FakeNavEnv(max_episode_length=40), level=0.2),
        lambda: NoiseMixture(FakeNavEnv(max_episode_length=40), PERSISTENT, level=(0.5, 0.2)),
    ],
    ids=["salt_and_pepper_burst", "persistent_occlusion", "mixture"],
)
def test_same_seed_same_noise_and_other_seed_other_noise(make) -> None:
    first, labels_first = trajectory(make(), seed=21, n_episodes=6)
    second, labels_second = trajectory(make(), seed=21, n_episodes=6)
    np.testing.assert_array_equal(first, second)
    assert labels_first == labels_second
    other, _ = trajectory(make(), seed=22, n_episodes=6)
    assert first.shape != other.shape or np.any(first != other)


def what_the_agent_meets(env, agent_seed: int, n_episodes: int, seed: int = 7) -> list[dict]:
    """Per episode of an agent acting at random (its own seed): the condition and, per step, the affected beams and
    what the observation reads on them (later resets unseeded, as a VecEnv's automatic resets are)."""
    rng = np.random.default_rng(agent_seed)
    conditions = env.get_wrapper_attr("conditions")
    sonar_indices = conditions[0].sonar_indices
    record = []
    observation, info = env.reset(seed=seed)
    for _ in range(n_episodes):
        condition = conditions[info["noise_group"]]
        seen = {"condition": info["noise_condition"], "beams": [], "readings": []}
        while True:
            beams = condition.active_beams
            seen["beams"].append(tuple(beams))
            seen["readings"].append(tuple(observation[sonar_indices[beams].ravel()]))
            observation, _, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
            if terminated or truncated:
                break
        record.append(seen)
        observation, info = env.reset()
    return record


def test_common_random_numbers_the_same_noise_at_step_k_of_episode_e_whatever_the_actions() -> None:
    def make():
        return gymnasium.make(NOISY_ID, noise=list(PERSISTENT), level=[0.5, 0.2], max_episode_steps=60)

    first = what_the_agent_meets(make(), agent_seed=1, n_episodes=8)
    second = what_the_agent_meets(make(), agent_seed=2, n_episodes=8)
    assert [len(e["beams"]) for e in first] != [len(e["beams"]) for e in second], "the agents must act differently"
    assert {e["condition"] for e in first} == set(PERSISTENT)
    compared = 0
    for k, (a, b) in enumerate(zip(first, second)):
        assert a["condition"] == b["condition"], f"episode {k}"
        steps = min(len(a["beams"]), len(b["beams"]))
        assert a["beams"][:steps] == b["beams"][:steps], f"episode {k}"
        assert a["readings"][:steps] == b["readings"][:steps], f"episode {k}"  # the saturated or dark values too
        compared += sum(len(beams) > 0 for beams in a["beams"][:steps])
    assert compared > 20, "the comparison saw corrupted steps"
    # consecutive burst steps are one burst (a new one needs a clean step first): the same beams
    for episode in (e for e in first if e["condition"] == "salt_and_pepper_burst"):
        for before, after in zip(episode["beams"], episode["beams"][1:]):
            assert not (before and after) or before == after


@pytest.mark.parametrize("name, level", [("salt_and_pepper_burst", 0.5), ("persistent_occlusion", 0.2)])
def test_a_checkpoint_mid_burst_resumes_exactly(name: str, level: float) -> None:
    """Checkpoints pickle the training VecEnv whole with cloudpickle (``sb3_driqn.common.checkpoint``): a copy taken
    in the middle of a burst or an occlusion continues exactly as the uninterrupted env does."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    actions = np.random.default_rng(0).integers(0, 9, size=200)

    def make():
        return DummyVecEnv([lambda: FrameHistory(gymnasium.make(NOISY_ID, noise=[name], level=level), 4)])

    def affected(venv) -> tuple[int, ...]:
        return tuple(venv.envs[0].get_wrapper_attr("conditions")[0].active_beams)

    # a dry run finds a step inside a burst that goes on after it
    dry = make()
    dry.seed(5)
    dry.reset()
    beams = []
    for action in actions:
        dry.step(np.array([action]))
        beams.append(affected(dry))
    inside = [t for t in range(1, len(beams) - 1) if beams[t] and beams[t - 1] == beams[t] == beams[t + 1]]
    assert inside, "no burst in the dry run"
    checkpoint_step = inside[len(inside) // 2]

    venv = make()
    venv.seed(5)
    venv.reset()
    for action in actions[: checkpoint_step + 1]:
        venv.step(np.array([action]))
    assert affected(venv) == beams[checkpoint_step]
    restored = pickle.loads(cloudpickle.dumps(venv))
    assert affected(restored) == affected(venv)
    for action in actions[checkpoint_step + 1 :]:
        expected = venv.step(np.array([action]))
        got = restored.step(np.array([action]))
        for value, other in zip(expected[:3], got[:3]):
            np.testing.assert_array_equal(value, other)
        assert affected(restored) == affected(venv)
    # and the burst in progress at the checkpoint went on after it, from the restored state
    assert beams[checkpoint_step + 1] == beams[checkpoint_step]


@pytest.mark.parametrize("name", PERSISTENT)
def test_the_env_checkers_accept_the_persistent_conditions(name: str) -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # check_env warns on anything suspicious: make that a failure
        sb3_check_env(gymnasium.make(NOISY_ID, noise=[name]), warn=True)
        # gymnasium's checker asks for the unwrapped env (the wrapper is what is checked here) and reports the goal
        # entries, unbounded by design, as tests/envs/test_env.py allows
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version")
        warnings.filterwarnings("ignore", message=r".*Box observation space (minimum|maximum) value is .?infinity")
        check_env(NOISE_CONDITIONS[name](usv_nav.MarineNavEnv()), skip_render_check=True)


def test_registered_and_exported() -> None:
    assert NOISE_CONDITIONS["salt_and_pepper_burst"] is SaltAndPepperBurstNoise is usv_nav.SaltAndPepperBurstNoise
    assert NOISE_CONDITIONS["persistent_occlusion"] is PersistentOcclusionNoise is usv_nav.PersistentOcclusionNoise


def test_the_defaults_and_a_subclass_changing_them_in_a_mixture() -> None:
    burst, occlusion = SaltAndPepperBurstNoise(FakeNavEnv()), PersistentOcclusionNoise(FakeNavEnv())
    assert (burst.burst_length, occlusion.duration) == (8.0, 10)

    class LongBursts(SaltAndPepperBurstNoise):
        default_burst_length = 20.0

    class LongOcclusions(PersistentOcclusionNoise):
        default_duration = 30

    mixture = NoiseMixture(FakeNavEnv(), conditions=(LongBursts, LongOcclusions), level=0.5)
    assert (mixture.conditions[0].burst_length, mixture.conditions[1].duration) == (20.0, 30)
    # the arguments are recorded, so a spec rebuilds the wrapper with them
    single = SaltAndPepperBurstNoise(gymnasium.make("usv_nav/MarineNav-v0"), level=0.3, burst_length=5)
    assert single.spec.additional_wrappers[-1].kwargs["burst_length"] == 5


@pytest.mark.parametrize(
    "make, message",
    [
        (
            lambda: SaltAndPepperBurstNoise(FakeNavEnv(), level=0.95),
            "level=0.95 for noise condition 'salt_and_pepper_burst' must be at most 0.888889 with burst_length=8",
        ),
        (lambda: SaltAndPepperBurstNoise(FakeNavEnv(), level=0.6, burst_length=1), "at most 0.5 with burst_length=1"),
        (lambda: SaltAndPepperBurstNoise(FakeNavEnv(), level=1.5), "must be at most 1 "),
        (lambda: SaltAndPepperBurstNoise(FakeNavEnv(), level=-0.1), "finite number >= 0"),
        (lambda: SaltAndPepperBurstNoise(FakeNavEnv(), burst_length=0.5), r"burst_length=0.5 .* finite number >= 1"),
        (lambda: SaltAndPepperBurstNoise(FakeNavEnv(), burst_length=float("inf")), "finite number >= 1"),
        (lambda: SaltAndPepperBurstNoise(FakeNavEnv(), burst_length=True), "burst_length=True .* number >= 1"),
        (lambda: SaltAndPepperBurstNoise(FakeNavEnv(), burst_length="8"), "burst_length='8' .* number >= 1"),
        (lambda: SaltAndPepperBurstNoise(FakeNavEnv(), channels=("velocity",)), "add 'sonar' to channels"),
        (lambda: SaltAndPepperBurstNoise(usv_nav.MarineNavEnv(num_beams=2)), "sectors of 3 beams, but the sonar"),
        (lambda: PersistentOcclusionNoise(FakeNavEnv(), level=1.5), "must be at most 1 "),
        (lambda: PersistentOcclusionNoise(FakeNavEnv(), level=float("nan")), "finite number >= 0"),
        (lambda: PersistentOcclusionNoise(FakeNavEnv(), duration=0), r"duration=0 .* integer >= 1"),
        (lambda: PersistentOcclusionNoise(FakeNavEnv(), duration=2.5), r"duration=2.5 .* integer >= 1"),
        (lambda: PersistentOcclusionNoise(FakeNavEnv(), duration=True), r"duration=True .* integer >= 1"),
        (lambda: PersistentOcclusionNoise(FakeNavEnv(), channels=("goal",)), "add 'sonar' to channels"),
        (lambda: PersistentOcclusionNoise(usv_nav.MarineNavEnv(num_beams=2)), "hides 3 beams, but the sonar has only 2"),
        (lambda: NoiseMixture(FakeNavEnv(), PERSISTENT, level=0.95), "must be at most 0.888889"),
    ],
)
def test_bad_arguments_give_one_line_value_errors(make, message: str) -> None:
    with pytest.raises(ValueError, match=message) as raised:
        make()
    assert "\n" not in str(raised.value)
