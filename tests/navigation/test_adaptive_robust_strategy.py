"""The "adaptive_robust" strategy is accepted wherever strategies are: IQN.predict, evaluate_navigation, the
evaluation callback and the command line; and it acts on the robust level, not on the paper's."""

import numpy as np
import pytest
from usv_nav import make_eval_suite
from usv_nav.env import MarineNavEnv

from sb3_driqn import IQN
from sb3_driqn.common.risk import adaptive_cvar, robust_adaptive_cvar
from sb3_driqn.navigation.callbacks import NavigationEvalCallback
from sb3_driqn.navigation.evaluation import evaluate_navigation


@pytest.fixture(scope="module")
def model():
    return IQN("MlpPolicy", MarineNavEnv(), learning_starts=0, buffer_size=200, seed=0)


def _noisy_observations(n=8, seed=0):
    """Navigation observations with no obstacle in view, corrupted everywhere (empty beams included)."""
    observations = np.zeros((n, 26), dtype=np.float32)
    observations[:, :4] = [0.5, 0.0, 20.0, 3.0]
    return observations + np.random.default_rng(seed).normal(0.0, np.sqrt(0.6), observations.shape).astype(np.float32)


def test_iqn_risk_level_and_predict(model):
    observations = _noisy_observations()
    level = model.risk_level(observations, strategy="adaptive_robust")
    np.testing.assert_array_equal(level, robust_adaptive_cvar(observations))
    assert not np.allclose(level, adaptive_cvar(observations)), "the two rules must differ under noise"
    expected, _ = model.predict(observations, deterministic=True, cvar=level)
    actions, _ = model.predict(observations, deterministic=True, strategy="adaptive_robust")
    np.testing.assert_array_equal(actions, expected)
    with pytest.raises(ValueError, match="dict observation"):
        model.risk_level({"obs": observations}, strategy="adaptive_robust")


def test_evaluate_navigation_and_callback_accept_the_strategy(model):
    suite = make_eval_suite(1, seed=3)
    noise = {"conditions": ["gaussian"], "level": 0.6}
    result = evaluate_navigation(model, suite, noise=noise, strategy="adaptive_robust", seed=1, max_episode_steps=15)
    assert result.strategy == "adaptive_robust" and len(result.episodes) == 1
    callback = NavigationEvalCallback(
        scenarios=suite, eval_freq=10, noise=noise, strategies=["greedy", "adaptive_robust"], max_episode_steps=5, verbose=0
    )
    model.learn(10, callback=callback)
    assert callback.strategies == ["greedy", "adaptive_robust"]


def test_command_line_choices():
    from sb3_driqn.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(["evaluate", "--planner", "apf", "--strategy", "adaptive_robust"]).strategy == "adaptive_robust"
    arguments = parser.parse_args(["train", "--algo", "iqn", "--strategies", "greedy", "adaptive_robust"])
    assert arguments.strategies == ["greedy", "adaptive_robust"]
