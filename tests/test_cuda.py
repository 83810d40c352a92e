"""The GPU path (issue 37): IQN and DRIQN with ``device="cuda"`` end to end: learning (the replay buffers on the
GPU, DRIQN's QP on the CPU with G moved once per step), save and load, and a checkpoint resumed on the GPU that ends
where the uninterrupted run ends. Skipped without a CUDA device: the project never needs one."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import usv_nav  # noqa: F401  (registers the environments)
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_driqn import DRIQN, IQN
from sb3_driqn.common.checkpoint import TrainingCheckpointCallback, find_checkpoint, resume_training

pytestmark = pytest.mark.skipif(not th.cuda.is_available(), reason="needs a CUDA device")

SMALL = dict(
    policy_kwargs=dict(net_arch=[16]),
    n_quantiles=4,
    n_target_quantiles=4,
    n_policy_quantiles=8,
    n_cosines=8,
    learning_starts=48,
    buffer_size=1000,
    batch_size=8,
    train_freq=4,
    target_update_interval=40,
    seed=3,
)


class StopAt(BaseCallback):
    def __init__(self, steps: int):
        super().__init__()
        self.steps = steps

    def _on_step(self) -> bool:
        return self.num_timesteps < self.steps


def make_env():
    return DummyVecEnv([lambda: Monitor(gym.make("usv_nav/MarineNavNoisy-v0", max_episode_steps=30))])


def build(algo: str, device: str):
    cls = DRIQN if algo == "driqn" else IQN
    extra = {"qp_backend": "exact"} if algo == "driqn" else {}
    return cls("MlpPolicy", make_env(), device=device, **SMALL, **extra)


@pytest.mark.parametrize("algo", ["iqn", "driqn"])
def test_learning_on_the_gpu_keeps_the_model_and_buffers_there_and_saves_and_loads(tmp_path, algo):
    model = build(algo, "cuda")
    model.learn(200)
    assert all(parameter.device.type == "cuda" for parameter in model.policy.parameters())
    assert model.replay_buffer.device.type == "cuda"
    if algo == "driqn":
        # G is formed on the GPU (the QP reads it once per step on the CPU, and the step's weights go back)
        assert model._last_group_gradients is not None and model._last_group_gradients.device.type == "cuda"
    observation = model.env.reset()
    action, _ = model.predict(observation, deterministic=True)
    model.save(tmp_path / "model.zip")
    on_cpu = type(model).load(tmp_path / "model.zip", device="cpu")
    np.testing.assert_array_equal(on_cpu.predict(observation, deterministic=True)[0], action)
    again = type(model).load(tmp_path / "model.zip", device="cuda")
    assert next(again.policy.parameters()).device.type == "cuda"


@pytest.mark.parametrize("algo", ["iqn", "driqn"])
def test_a_checkpoint_resumed_on_the_gpu_ends_where_the_uninterrupted_run_ends(tmp_path, algo):
    uninterrupted = build(algo, "cuda")
    uninterrupted.learn(240)
    interrupted = build(algo, "cuda")
    # stopped a little after its checkpoint at 120 of 240 steps, as a killed run is (its schedules are the 240-step run's)
    interrupted.learn(240, callback=[TrainingCheckpointCallback(120, tmp_path / "checkpoints"), StopAt(128)])
    resumed = resume_training(find_checkpoint(tmp_path / "checkpoints"), total_timesteps=240, device="cuda")
    assert resumed.num_timesteps == 240
    for name, value in uninterrupted.policy.state_dict().items():
        # the same operations on the same device; cuDNN/cuBLAS may differ in the last bits between runs
        th.testing.assert_close(value, resumed.policy.state_dict()[name], rtol=1e-4, atol=1e-5)
