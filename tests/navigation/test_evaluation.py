"""evaluate_navigation: same seeds and noise for every method, records and summary, batching, errors."""

import json

import gymnasium as gym
import numpy as np
import pytest
from usv_nav import make_eval_suite
from usv_nav.env import MarineNavEnv
from usv_nav.planners import APFPlanner, BugPlanner

from sb3_driqn.navigation.evaluation import (
    assign_noise_groups,
    evaluate_navigation,
    noise_kwargs,
    pair_seed,
    resolve_strategy,
    scenario_seed,
)
from sb3_driqn.navigation.metrics import discounted_return, summarize_episodes

NOISE = {"conditions": ["gaussian", "poisson"], "level": 0.6}


@pytest.fixture(scope="module")
def suite():
    return make_eval_suite(4, seed=11)


class RecordingPolicy:
    """Always the same action; remembers every observation and the keyword arguments of predict."""

    def __init__(self, action=7, supports_cvar=False):
        self.action = action
        self.observations = []
        self.calls = []
        self.supports_cvar = supports_cvar
        self.action_space = gym.spaces.Discrete(9)

    def predict(self, observation, state=None, episode_start=None, deterministic=True, **kwargs):
        observation = np.asarray(observation)
        self.observations.extend(observation)
        self.calls.append(kwargs)
        return np.full(len(observation), self.action), state


def test_records_and_summary_fields(suite):
    result = evaluate_navigation(APFPlanner(), suite, seed=3, return_trajectories=True)
    assert len(result.episodes) == len(suite) and result.strategy == "greedy"
    assert [episode.scenario_id for episode in result.episodes] == [scenario.name for scenario in suite]
    for episode, scenario in zip(result.episodes, suite):
        assert episode.outcome in ("success", "collision", "timeout")
        assert episode.time == pytest.approx(episode.length * 1.0)  # 10 sub-steps of 0.1 s per action
        assert episode.trajectory.shape == (episode.length + 1, 2) and len(episode.actions) == episode.length
        np.testing.assert_allclose(episode.trajectory[0], scenario.start)
        assert episode.noise_group is None
    assert result.summary == summarize_episodes(result.episodes)
    json.dumps(result.to_dict())  # JSON-ready


def test_fcr_energy_and_length_match_a_manual_replay(suite):
    result = evaluate_navigation(BugPlanner(), suite[:2], seed=5, return_trajectories=True)
    env = MarineNavEnv()
    for index, episode in enumerate(result.episodes):
        env.reset(seed=scenario_seed(5, index), options={"scenario": suite[index]})
        rewards, energy = [], 0.0
        for action in episode.actions:
            _, reward, terminated, truncated, info = env.step(int(action))
            rewards.append(reward)
            energy += info["energy"]
        assert terminated or truncated
        assert info["outcome"] == episode.outcome
        assert episode.discounted_return == pytest.approx(discounted_return(rewards, 0.99))
        assert episode.total_reward == pytest.approx(sum(rewards)) and episode.energy == energy


def test_result_does_not_depend_on_the_number_of_envs(suite):
    one = evaluate_navigation(BugPlanner(), suite, noise=NOISE, seed=2, max_episode_steps=150)
    three = evaluate_navigation(BugPlanner(), suite, noise=NOISE, seed=2, max_episode_steps=150, n_envs=3)
    assert len({e.length for e in one.episodes}) > 1, "episodes of different lengths exercise the env queue"
    assert [e.to_dict() for e in one.episodes] == [e.to_dict() for e in three.episodes]


def test_every_method_sees_the_same_scenarios_and_noise(suite):
    first, second = RecordingPolicy(action=7), RecordingPolicy(action=1)
    a = evaluate_navigation(first, suite, noise=NOISE, seed=4, max_episode_steps=3)
    b = evaluate_navigation(second, suite, noise=NOISE, seed=4, max_episode_steps=3)
    # the first observation of every episode (after reset, noise included) is identical for both methods
    np.testing.assert_array_equal(np.stack(first.observations[::3]), np.stack(second.observations[::3]))
    assert [e.noise_group for e in a.episodes] == [e.noise_group for e in b.episodes] == [0, 1, 0, 1]
    assert [e.noise_condition for e in a.episodes] == ["gaussian", "poisson", "gaussian", "poisson"]
    clean = RecordingPolicy()
    evaluate_navigation(clean, suite, seed=4, max_episode_steps=3)
    assert not np.array_equal(np.stack(clean.observations[::3]), np.stack(first.observations[::3]))
    assert all(e.outcome == "timeout" and e.length == 3 for e in a.episodes)


def test_the_grid_has_every_scenario_under_every_condition_as_distinct_episodes(suite):
    policy = RecordingPolicy()
    grid = evaluate_navigation(policy, suite, noise=NOISE, seed=4, max_episode_steps=2, noise_groups="all")
    pairs = [(episode.scenario_id, episode.noise_group) for episode in grid.episodes]
    assert len(pairs) == len(set(pairs)) == len(suite) * 2
    assert pairs == [(scenario.name, group) for scenario in suite for group in (0, 1)], "scenario-major order"
    assert len({episode.seed for episode in grid.episodes}) == len(pairs), "one reset seed per pair"
    assert grid.episodes[0].seed == pair_seed(4, 0, 0) and grid.noise_assignment == "all"
    first_observations = np.stack(policy.observations[::2])
    assert len({row.tobytes() for row in first_observations}) == len(pairs), "every pair has its own noise"
    assert grid.summary["n_episodes"] == 8 and set(grid.summary["SR_by_condition"]) == {"gaussian", "poisson"}
    assert grid.to_dict()["noise_groups"] == "all" and "SR_worst" in grid.to_dict()["summary"]
    clean = evaluate_navigation(RecordingPolicy(), suite, seed=4, max_episode_steps=2, noise_groups="all")
    assert len(clean.episodes) == len(suite) and clean.noise_assignment is None, "without noise, one episode each"


def test_two_policies_get_identical_noise_on_each_pair_whatever_n_envs(suite):
    first, second = RecordingPolicy(action=7), RecordingPolicy(action=1)
    evaluate_navigation(first, suite, noise=NOISE, seed=4, max_episode_steps=3, noise_groups="all")
    evaluate_navigation(second, suite, noise=NOISE, seed=4, max_episode_steps=3, noise_groups="all")
    # the first observation of every episode (after reset, noise included) is identical for both methods
    np.testing.assert_array_equal(np.stack(first.observations[::3]), np.stack(second.observations[::3]))
    one = evaluate_navigation(BugPlanner(), suite, noise=NOISE, seed=2, max_episode_steps=150, noise_groups="all")
    every = evaluate_navigation(
        BugPlanner(), suite, noise=NOISE, seed=2, max_episode_steps=150, noise_groups="all", n_envs=None
    )
    assert len({e.length for e in one.episodes}) > 1, "episodes of different lengths exercise the env queue"
    assert [e.to_dict() for e in one.episodes] == [e.to_dict() for e in every.episodes]


def test_sonar_reliance_blanks_every_beam(suite):
    from sb3_driqn.navigation.evaluation import sonar_reliance

    policy = RecordingPolicy()
    reliance, evaluation = sonar_reliance(policy, suite, seed=1, max_episode_steps=2, n_envs=1)  # observations in order
    assert [e.noise_condition for e in evaluation.episodes] == ["none", "sonar_blanked"] * len(suite)
    observations = np.stack(policy.observations)
    blanked = np.array([e.noise_condition == "sonar_blanked" for e in evaluation.episodes]).repeat(2)
    assert np.all(observations[blanked, 4:] == 0.0), "every sonar value reads (0, 0)"
    clean = RecordingPolicy()
    evaluate_navigation(clean, suite, seed=1, max_episode_steps=2)
    np.testing.assert_array_equal(observations[~blanked], np.stack(clean.observations))
    np.testing.assert_array_equal(observations[blanked, :4], np.stack(clean.observations)[:, :4])
    assert reliance["SR_drop"] == reliance["SR_clean"] - reliance["SR_blanked"]
    apf, _ = sonar_reliance(APFPlanner(), suite, seed=1)
    assert apf["SR_clean"] == evaluate_navigation(APFPlanner(), suite, seed=1).summary["SR"], "clean is the clean suite"


def test_noise_group_assignment():
    assert assign_noise_groups(5, 2) == [0, 1, 0, 1, 0]
    drawn = assign_noise_groups(20, 4, "random", seed=1)
    assert drawn == assign_noise_groups(20, 4, "random", seed=1) and set(drawn) <= {0, 1, 2, 3}
    assert assign_noise_groups(3, 2, [1, 1, 0]) == [1, 1, 0]
    with pytest.raises(ValueError, match="one per scenario"):
        assign_noise_groups(3, 2, [1])
    with pytest.raises(ValueError, match="must lie in"):
        assign_noise_groups(2, 2, [0, 2])
    with pytest.raises(ValueError, match="not an assignment"):
        assign_noise_groups(2, 2, "balanced")
    assert scenario_seed(0, 1) != scenario_seed(0, 2) != scenario_seed(1, 1)
    assert len({pair_seed(0, 1, 0), pair_seed(0, 1, 1), pair_seed(0, 0, 1), scenario_seed(0, 1)}) == 4
    with pytest.raises(ValueError, match="evaluation_episodes"):
        assign_noise_groups(2, 2, "all")


def test_explicit_noise_groups_are_forced(suite):
    result = evaluate_navigation(RecordingPolicy(), suite, noise=NOISE, seed=0, max_episode_steps=1, noise_groups=[1, 1, 1, 0])
    assert [e.noise_group for e in result.episodes] == [1, 1, 1, 0]


def test_strategy_is_passed_only_to_cvar_models(suite):
    risk_aware = RecordingPolicy(supports_cvar=True)
    evaluate_navigation(risk_aware, suite[:1], strategy="adaptive", max_episode_steps=2)
    assert risk_aware.calls[0] == {"strategy": "adaptive", "cvar": None}
    evaluate_navigation(risk_aware, suite[:1], cvar=0.25, max_episode_steps=1)
    assert risk_aware.calls[-1] == {"strategy": "greedy", "cvar": 0.25}
    plain = RecordingPolicy()
    evaluate_navigation(plain, suite[:1], max_episode_steps=1)
    assert plain.calls[0] == {}
    with pytest.raises(ValueError, match="no risk-aware action selection"):
        evaluate_navigation(plain, suite[:1], strategy="adaptive")
    with pytest.raises(ValueError, match="not a strategy"):
        resolve_strategy(risk_aware, "optimistic")
    with pytest.raises(ValueError, match="CVaR level"):
        resolve_strategy(risk_aware, cvar=1.5)


def test_sb3_dqn_and_iqn_models_run_through_the_same_call(suite):
    from stable_baselines3 import DQN

    from sb3_driqn import IQN

    env = MarineNavEnv()
    dqn = DQN("MlpPolicy", env, policy_kwargs={"net_arch": [8]}, learning_starts=0, seed=0)
    iqn = IQN("MlpPolicy", env, learning_starts=0, seed=0)
    for model, strategy in ((dqn, "greedy"), (iqn, "greedy"), (iqn, "adaptive")):
        result = evaluate_navigation(model, suite[:2], strategy=strategy, seed=1, max_episode_steps=20)
        again = evaluate_navigation(model, suite[:2], strategy=strategy, seed=1, max_episode_steps=20)
        assert [e.to_dict() for e in result.episodes] == [e.to_dict() for e in again.episodes]  # deterministic


def test_bad_input_errors(suite):
    with pytest.raises(ValueError, match="scenarios is empty"):
        evaluate_navigation(APFPlanner(), [])
    wrong = RecordingPolicy()
    wrong.action_space = gym.spaces.Discrete(5)
    with pytest.raises(ValueError, match="action space"):
        evaluate_navigation(wrong, suite)
    with pytest.raises(ValueError, match="observation shape"):
        evaluate_navigation(APFPlanner(num_beams=5), suite)
    with pytest.raises(TypeError, match="no predict"):
        evaluate_navigation(object(), suite)
    with pytest.raises(ValueError, match="n_envs"):
        evaluate_navigation(APFPlanner(), suite, n_envs=0)
    with pytest.raises(ValueError, match="noise_groups='every' is not an assignment"):
        evaluate_navigation(APFPlanner(), suite, noise=NOISE, noise_groups="every")
    with pytest.raises(ValueError, match="unknown keys"):
        noise_kwargs({"levels": 0.6})
    with pytest.raises(ValueError, match="not both"):
        evaluate_navigation(APFPlanner(), suite, noise="gaussian", env_factory=MarineNavEnv)


def test_the_paired_grid_runs_the_persistent_conditions(suite):
    """The persistent conditions keep their state per episode: on the grid two methods get the same noise on every
    pair, and the result does not depend on how many environments are stepped side by side."""
    noise = {"conditions": ["salt_and_pepper_burst", "persistent_occlusion"], "level": [0.5, 0.2]}
    first, second = RecordingPolicy(action=7), RecordingPolicy(action=1)
    evaluate_navigation(first, suite, noise=noise, seed=4, max_episode_steps=3, noise_groups="all")
    evaluate_navigation(second, suite, noise=noise, seed=4, max_episode_steps=3, noise_groups="all")
    np.testing.assert_array_equal(np.stack(first.observations[::3]), np.stack(second.observations[::3]))
    one = evaluate_navigation(APFPlanner(), suite, noise=noise, seed=2, max_episode_steps=150, noise_groups="all")
    every = evaluate_navigation(
        APFPlanner(), suite, noise=noise, seed=2, max_episode_steps=150, noise_groups="all", n_envs=None
    )
    assert set(one.summary["SR_by_condition"]) == {"salt_and_pepper_burst", "persistent_occlusion"}
    assert len({e.length for e in one.episodes}) > 1, "episodes of different lengths exercise the env queue"
    assert [e.to_dict() for e in one.episodes] == [e.to_dict() for e in every.episodes]
