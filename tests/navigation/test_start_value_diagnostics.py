"""The value diagnostics of the navigation evaluation: eval/value_bias, eval/start_value and eval/action_gap.

With an output layer of zero weights and fixed biases every state has the same action values, so what the
diagnostics must report is known exactly: the start value is the largest bias, the action gap the difference of
the two largest, and the value bias that value minus the realised discounted returns.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.logger import configure
from usv_nav import make_eval_suite
from usv_nav.env import MarineNavEnv
from usv_nav.planners import APFPlanner

from sb3_driqn import DRIQN, IQN
from sb3_driqn.navigation.callbacks import EvaluationHistory, NavigationEvalCallback, load_evaluations
from sb3_driqn.navigation.evaluation import evaluate_navigation, start_value_diagnostics

BIASES = [5.0, 1.0, -2.0, 0.0, 3.5, -1.0, 0.5, 2.0, -4.0]  # 9 actions: best 5.0, second 3.5
STEPS = 20

pytestmark = pytest.mark.filterwarnings("ignore:.*no gradient step will be made", "ignore:transition without info")


@pytest.fixture(scope="module")
def scenarios():
    return make_eval_suite(3, seed=11)


def constant_model(algo):
    kwargs = {"group_key": "missing"} if algo is DRIQN else {}
    model = algo("MlpPolicy", MarineNavEnv(), learning_starts=10_000, buffer_size=500, seed=0, **kwargs)
    if algo is DQN:
        layer = [module for module in model.q_net.modules() if isinstance(module, th.nn.Linear)][-1]
    else:
        layer = model.policy.quantile_net.output_layer
    with th.no_grad():
        layer.weight.zero_()
        layer.bias.copy_(th.tensor(BIASES))
    return model


@pytest.mark.parametrize("algo", [IQN, DRIQN, DQN])
def test_the_diagnostics_of_an_evaluation_are_known_for_constant_values(algo, scenarios):
    model = constant_model(algo)
    evaluation = evaluate_navigation(model, scenarios, max_episode_steps=STEPS)
    assert len(evaluation.start_observations) == 3
    diagnostics = start_value_diagnostics(model, evaluation)
    realised = np.mean([episode.discounted_return for episode in evaluation.episodes])
    assert diagnostics["start_value"] == pytest.approx(5.0, rel=1e-6)
    assert diagnostics["action_gap"] == pytest.approx(1.5, rel=1e-6)
    assert diagnostics["value_bias"] == pytest.approx(5.0 - realised, rel=1e-6)


def test_the_start_observations_are_the_episodes_first_ones(scenarios):
    evaluation = evaluate_navigation(constant_model(IQN), scenarios, max_episode_steps=STEPS, n_envs=2)
    env = MarineNavEnv()
    for observation, episode, scenario in zip(evaluation.start_observations, evaluation.episodes, scenarios):
        expected, _ = env.reset(seed=episode.seed, options={"scenario": scenario})
        np.testing.assert_array_equal(observation, expected)


def test_a_planner_has_no_value_diagnostics(scenarios):
    evaluation = evaluate_navigation(APFPlanner(), scenarios, max_episode_steps=STEPS)
    assert start_value_diagnostics(APFPlanner(), evaluation) is None


def test_the_callback_logs_and_saves_them(tmp_path, scenarios):
    model = constant_model(IQN)
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    callback = NavigationEvalCallback(scenarios=scenarios, eval_freq=50, log_path=tmp_path, max_episode_steps=STEPS)
    model.learn(100, callback=callback)
    history = load_evaluations(tmp_path / "evaluations.npz")
    for strategy in ("greedy", "adaptive"):
        np.testing.assert_allclose(history.values[strategy]["start_value"], 5.0, rtol=1e-6)
        np.testing.assert_allclose(history.values[strategy]["action_gap"], 1.5, rtol=1e-6)
    realised = np.load(tmp_path / "evaluations.npz")["greedy_returns"].mean(axis=1)
    np.testing.assert_allclose(history.values["greedy"]["value_bias"], 5.0 - realised, rtol=1e-6)
    with open(tmp_path / "evaluations.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [float(row["value_bias"]) for row in rows if row["strategy"] == "greedy"] == pytest.approx(5.0 - realised)
    with open(tmp_path / "log" / "progress.csv", newline="") as handle:
        logged = [row for row in csv.DictReader(handle) if row.get("eval/value_bias")]
    assert [float(row["eval/value_bias"]) for row in logged] == pytest.approx(5.0 - realised)
    assert {"eval/greedy/action_gap", "eval/adaptive/start_value", "eval/start_value"} <= set(logged[0])


def test_histories_written_before_the_diagnostics_read_back_with_nan(tmp_path, scenarios):
    model = constant_model(DQN)
    callback = NavigationEvalCallback(scenarios=scenarios, eval_freq=50, log_path=tmp_path, max_episode_steps=STEPS)
    model.learn(100, callback=callback)
    with np.load(tmp_path / "evaluations.npz") as data:
        old = {key: data[key] for key in data.files if not key.endswith(("value_bias", "start_value", "action_gap"))}
    history = EvaluationHistory.from_arrays(old)
    assert len(history) == 2 and np.isnan(history.values["greedy"]["value_bias"]).all()
    history.truncate(50)
    assert len(history.values["greedy"]["value_bias"]) == 1
