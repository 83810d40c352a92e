"""Save/load round trips (in the style of sb3-contrib's test_save_load.py) and deterministic training."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_driqn import IQN
from sb3_driqn.iqn import IQNPolicy

FAST = dict(learning_starts=50, buffer_size=500, batch_size=16, target_update_interval=40)


def _state(model):
    return {key: value.clone() for key, value in model.policy.state_dict().items()}


@pytest.mark.parametrize("policy_kwargs", [dict(net_arch=[16]), dict(net_arch=[16, 8], cosine_index_start=1)])
def test_save_load_round_trip(tmp_path, policy_kwargs):
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    model = IQN(
        "MlpPolicy",
        env,
        n_quantiles=6,
        n_target_quantiles=5,
        n_policy_quantiles=7,
        n_cosines=12,
        huber_kappa=0.5,
        strategy="adaptive",
        cvar=0.7,
        policy_kwargs=policy_kwargs,
        seed=1,
        **FAST,
    )
    model.learn(total_timesteps=200)
    observations = np.random.default_rng(3).normal(size=(32, 4)).astype(np.float32)
    actions_before, _ = model.predict(observations, deterministic=True)
    params_before = _state(model)

    model.save(tmp_path / "iqn.zip")
    loaded = IQN.load(tmp_path / "iqn.zip", env=env)

    params_after = _state(loaded)
    assert params_before.keys() == params_after.keys()
    for key in params_before:
        th.testing.assert_close(params_before[key], params_after[key], rtol=0, atol=0)
    actions_after, _ = loaded.predict(observations, deterministic=True)
    np.testing.assert_array_equal(actions_before, actions_after)
    for name, value in dict(
        n_quantiles=6, n_target_quantiles=5, n_policy_quantiles=7, n_cosines=12, huber_kappa=0.5, strategy="adaptive", cvar=0.7
    ).items():
        assert getattr(loaded, name) == value, name
    assert loaded.quantile_net.cosine_embedding.cosine_index_start == policy_kwargs.get("cosine_index_start", 0)
    # the optimizer state comes back too, and training goes on
    assert loaded.policy.optimizer.state_dict()["state"].keys() == model.policy.optimizer.state_dict()["state"].keys()
    loaded.learn(total_timesteps=50, reset_num_timesteps=False)


def test_save_load_policy_alone(tmp_path):
    model = IQN("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=[16]), seed=0, **FAST)
    model.learn(total_timesteps=100)
    observations = np.random.default_rng(4).normal(size=(16, 4)).astype(np.float32)
    actions_before, _ = model.policy.predict(observations, deterministic=True)
    model.policy.save(tmp_path / "policy.pth")
    policy = IQNPolicy.load(tmp_path / "policy.pth")
    actions_after, _ = policy.predict(observations, deterministic=True)
    np.testing.assert_array_equal(actions_before, actions_after)
    np.testing.assert_array_equal(
        model.policy.predict(observations, deterministic=True, cvar=0.3)[0],
        policy.predict(observations, deterministic=True, cvar=0.3)[0],
    )


def _train(seed, steps=200):
    model = IQN("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=[16]), seed=seed, **FAST)
    model.learn(total_timesteps=steps)
    return model


def test_same_seed_same_parameters():
    first, second = _train(seed=7), _train(seed=7)
    assert first._n_updates == second._n_updates > 10
    for (key, a), (_, b) in zip(first.policy.state_dict().items(), second.policy.state_dict().items()):
        th.testing.assert_close(a, b, rtol=0, atol=0, msg=key)


def test_other_seed_other_parameters():
    first, other = _train(seed=7, steps=120), _train(seed=8, steps=120)
    differs = [not th.equal(a, b) for a, b in zip(first.policy.state_dict().values(), other.policy.state_dict().values())]
    assert any(differs)
