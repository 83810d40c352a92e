"""sb3-contrib's and Stable-Baselines3's tests/test_identity.py (their QRDQN and DQN cases) for IQN and DRIQN: learn
the identity on IdentityEnv(4) to a mean reward of 90 (of 100) over 20 episodes. The multi-discrete and multi-binary
environments are skipped, as for QRDQN and DQN (one discrete action only)."""

import numpy as np
import pytest
from stable_baselines3.common.envs import IdentityEnv
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_driqn import DRIQN, IQN

MODEL_LIST = [IQN, DRIQN]
EXTRA = {IQN: {}, DRIQN: {"qp_backend": "exact"}}
DIM = 4


@pytest.mark.parametrize("model_class", MODEL_LIST)
def test_discrete(model_class):
    """sb3-contrib's arguments (QRDQN: policy_kwargs n_quantiles=25 is IQN's n_quantiles), unchanged for DRIQN: since
    0.2.0 its body follows ``learning_rate`` by default, as QR-DQN's whole network does. (With the paper's body decay
    1e-4 -> 1e-6, 10 times below this test's rate, DRIQN scored 75.35, 75.4 and 100 on seeds 0, 1, 2.)
    """
    env = IdentityEnv(DIM)
    vec_env = DummyVecEnv([lambda: env])
    kwargs = dict(
        learning_starts=0,
        n_quantiles=25,
        policy_kwargs=dict(net_arch=[32]),
        target_update_interval=10,
        train_freq=2,
        batch_size=256,
    )
    model = model_class("MlpPolicy", vec_env, learning_rate=1e-3, gamma=0.4, seed=0, **kwargs, **EXTRA[model_class])
    model.learn(1500)

    evaluate_policy(model, vec_env, n_eval_episodes=20, reward_threshold=90, warn=False)
    obs = vec_env.reset()
    assert np.shape(model.predict(obs)[0]) == np.shape(obs)


@pytest.mark.parametrize("model_class", MODEL_LIST)
def test_discrete_sb3(model_class):
    """Stable-Baselines3's arguments (DQN: only learning_starts=0 besides the shared ones). The test sets the
    learning rate of the whole network, which DRIQN's default body rate follows (with the paper's decay 1e-4 -> 1e-6,
    20 times below this rate, DRIQN scored 76.2, 48.65 and 75.15 on seeds 3, 0, 1, where it now scores as IQN).
    """
    env = IdentityEnv(DIM)
    env_ = DummyVecEnv([lambda: env])
    kwargs = EXTRA[model_class]
    model = model_class("MlpPolicy", env_, gamma=0.4, learning_rate=0.002, seed=3, learning_starts=0, **kwargs)
    model.learn(1200)

    evaluate_policy(model, env_, n_eval_episodes=20, reward_threshold=90, warn=False)
    obs, _ = env.reset()
    assert np.shape(model.predict(obs)[0]) == np.shape(obs)
