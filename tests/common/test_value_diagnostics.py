"""Value diagnostics: the greedy value and action gap read from IQN, DRIQN, DQN and QR-DQN, and the value bias."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from sb3_contrib import QRDQN
from stable_baselines3 import DQN

from sb3_driqn import DRIQN, IQN
from sb3_driqn.common.value_diagnostics import action_values, greedy_values, value_bias

ACTION_BIASES = [3.0, -1.0]  # CartPole: 2 actions


def output_layer(model):
    policy = model.policy
    if hasattr(policy, "quantile_net") and hasattr(policy.quantile_net, "output_layer"):
        return policy.quantile_net.output_layer
    network = policy.quantile_net if hasattr(policy, "quantile_net") else policy.q_net
    return [module for module in network.modules() if isinstance(module, th.nn.Linear)][-1]


@pytest.mark.parametrize("algo", [IQN, DRIQN, DQN, QRDQN])
def test_the_values_are_the_output_layer_when_its_weights_are_zero(algo):
    model = algo("MlpPolicy", "CartPole-v1", seed=0)
    layer = output_layer(model)
    n_outputs = layer.out_features
    with th.no_grad():
        layer.weight.zero_()
        # QR-DQN's layer has n_quantiles * n_actions outputs, action-minor
        layer.bias.copy_(th.tensor(ACTION_BIASES * (n_outputs // 2)))
    observations = np.random.default_rng(0).normal(size=(5, 4)).astype(np.float32)
    np.testing.assert_allclose(action_values(model, observations), np.tile(ACTION_BIASES, (5, 1)), rtol=1e-6)
    values, gaps = greedy_values(model, observations)
    np.testing.assert_allclose(values, 3.0, rtol=1e-6)
    np.testing.assert_allclose(gaps, 4.0, rtol=1e-6)


@pytest.mark.parametrize("algo", [IQN, DQN])
def test_the_greedy_value_belongs_to_the_action_predict_takes(algo):
    model = algo("MlpPolicy", "CartPole-v1", seed=1)
    observations = np.random.default_rng(1).normal(size=(64, 4)).astype(np.float32)
    actions, _ = model.predict(observations, deterministic=True)
    values = action_values(model, observations)
    greedy, gaps = greedy_values(model, observations)
    np.testing.assert_allclose(values[np.arange(64), actions], greedy)
    assert np.all(gaps >= 0) and np.any(gaps > 0)


def test_a_model_without_a_q_function_is_refused_with_a_clear_error():
    from stable_baselines3 import PPO

    with pytest.raises(ValueError, match="no Q-function"):
        action_values(PPO("MlpPolicy", "CartPole-v1"), np.zeros((1, 4), dtype=np.float32))
    with pytest.raises(ValueError, match="has no policy"):
        action_values(object(), np.zeros((1, 4)))


def test_value_bias_is_the_mean_of_predicted_minus_realised():
    assert value_bias([10.0, 0.0], [4.0, -2.0]) == pytest.approx(4.0)
    assert value_bias([1.0], [3.0]) == pytest.approx(-2.0)
    with pytest.raises(ValueError, match="one entry per episode"):
        value_bias([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="one entry per episode"):
        value_bias([], [])


def test_dict_observations_are_read_like_predict_reads_them():
    env = gym.wrappers.TransformObservation(
        gym.make("CartPole-v1"),
        lambda observation: {"state": observation},
        gym.spaces.Dict({"state": gym.make("CartPole-v1").observation_space}),
    )
    model = IQN("MultiInputPolicy", env, seed=0)
    observations = {"state": np.zeros((3, 4), dtype=np.float32)}
    values, gaps = greedy_values(model, observations)
    assert values.shape == (3,) and gaps.shape == (3,)
    np.testing.assert_allclose(values, values[0])


def test_has_q_function_tells_models_from_planners():
    from usv_nav.planners import APFPlanner

    from sb3_driqn.common.value_diagnostics import has_q_function

    assert has_q_function(IQN("MlpPolicy", "CartPole-v1")) and has_q_function(DQN("MlpPolicy", "CartPole-v1"))
    assert not has_q_function(APFPlanner()) and not has_q_function(object())
