"""Tests of the grouped replay buffer for Dict observations: the same grouping and draws as the flat buffer, SB3's
dict storage, the arguments it refuses, and DRIQN choosing it for a Dict space."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.type_aliases import DictReplayBufferSamples

from sb3_driqn import DRIQN
from sb3_driqn.common.buffers import GroupedDictReplayBuffer, GroupedReplayBuffer

DICT_SPACE = spaces.Dict(
    {
        "vec": spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float32),
        "discrete": spaces.Discrete(5),
    }
)
FLAT_SPACE = spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float32)
ACTION_SPACE = spaces.Discrete(4)


def step_data(step: int, groups: list[int]) -> tuple[dict, dict, np.ndarray, np.ndarray, np.ndarray, list[dict]]:
    """One vectorised step: ``vec`` encodes (step, env, group), ``discrete`` is the step mod 5, the reward the group."""
    n_envs = len(groups)
    vec = np.array([[step, env, group] for env, group in enumerate(groups)], dtype=np.float32)
    discrete = np.array([step % 5] * n_envs)
    obs = {"vec": vec, "discrete": discrete}
    next_obs = {"vec": vec + np.array([1.0, 0.0, 0.0], dtype=np.float32), "discrete": (discrete + 1) % 5}
    actions = np.array([(step + env) % 4 for env in range(n_envs)])
    rewards = np.array(groups, dtype=np.float32)
    dones = np.zeros(n_envs, dtype=np.float32)
    infos = [{"noise_group": group} for group in groups]
    return obs, next_obs, actions, rewards, dones, infos


def fill(buffer, n_steps: int, n_envs: int, seed: int = 0, flat: bool = False) -> None:
    rng = np.random.default_rng(seed)
    for step in range(n_steps):
        obs, next_obs, actions, rewards, dones, infos = step_data(step, [int(g) for g in rng.integers(0, 3, size=n_envs)])
        if flat:
            obs, next_obs = obs["vec"], next_obs["vec"]
        buffer.add(obs, next_obs, actions, rewards, dones, infos)


@pytest.mark.parametrize("n_envs", [1, 2])
def test_each_group_batch_holds_only_its_group(n_envs):
    buffer = GroupedDictReplayBuffer(40, DICT_SPACE, ACTION_SPACE, device="cpu", n_envs=n_envs, n_groups=3)
    fill(buffer, 30, n_envs)  # wraps around when n_envs == 2 (20 slots per env)
    buffer.check_consistency()
    np.random.seed(0)
    batches = buffer.sample_groups(16)
    assert set(batches) == {group for group, count in enumerate(buffer.group_counts()) if count > 0}
    for group, batch in batches.items():
        assert isinstance(batch, DictReplayBufferSamples)
        assert batch.observations["vec"].shape == (16, 3)
        assert batch.observations["discrete"].shape == (16, 1)
        assert th.all(batch.observations["vec"][:, 2] == group)
        assert th.all(batch.rewards == group)
        # next observation of the same transition: one step later, same env
        assert th.equal(batch.next_observations["vec"][:, :2], batch.observations["vec"][:, :2] + th.tensor([1.0, 0.0]))
        assert th.equal(batch.next_observations["discrete"], (batch.observations["discrete"] + 1) % 5)
        step = batch.observations["vec"][:, 0].long()
        assert th.equal(batch.observations["discrete"][:, 0].long(), step % 5)


@pytest.mark.parametrize("n_envs", [1, 2])
def test_same_draws_as_the_flat_buffer(n_envs):
    """A dict buffer and a flat one filled alike return the same transitions for the same numpy seed."""
    dict_buffer = GroupedDictReplayBuffer(40, DICT_SPACE, ACTION_SPACE, device="cpu", n_envs=n_envs)
    flat_buffer = GroupedReplayBuffer(40, FLAT_SPACE, ACTION_SPACE, device="cpu", n_envs=n_envs)
    fill(dict_buffer, 30, n_envs)
    fill(flat_buffer, 30, n_envs, flat=True)
    np.testing.assert_array_equal(dict_buffer.group_counts(), flat_buffer.group_counts())
    for draw in ("sample", "sample_groups_concatenated", "sample_with_group_ids"):
        np.random.seed(3)
        dict_result = getattr(dict_buffer, draw)(12)
        np.random.seed(3)
        flat_result = getattr(flat_buffer, draw)(12)
        if draw == "sample_groups_concatenated":
            assert dict_result[:2] == flat_result[:2]
            dict_result, flat_result = dict_result[2], flat_result[2]
        elif draw == "sample_with_group_ids":
            np.testing.assert_array_equal(dict_result[1], flat_result[1])
            dict_result, flat_result = dict_result[0], flat_result[0]
        assert th.equal(dict_result.observations["vec"], flat_result.observations), draw
        assert th.equal(dict_result.next_observations["vec"], flat_result.next_observations), draw
        for field in ("actions", "rewards", "dones"):
            assert th.equal(getattr(dict_result, field), getattr(flat_result, field)), (draw, field)


def test_refused_arguments_say_what_to_use():
    with pytest.raises(ValueError, match="optimize_memory_usage=True is not supported with Dict observations"):
        GroupedDictReplayBuffer(10, DICT_SPACE, ACTION_SPACE, optimize_memory_usage=True)
    with pytest.raises(ValueError, match="needs a Dict observation space.*use GroupedReplayBuffer"):
        GroupedDictReplayBuffer(10, FLAT_SPACE, ACTION_SPACE)
    with pytest.raises(ValueError, match="use GroupedDictReplayBuffer"):
        GroupedReplayBuffer(10, DICT_SPACE, ACTION_SPACE)
    with pytest.raises(ValueError, match="n_groups=0"):
        GroupedDictReplayBuffer(10, DICT_SPACE, ACTION_SPACE, n_groups=0)


class TwoGroupDictEnv(gym.Env):
    """Dict observations; each episode (5 steps) is in noise group 0 or 1, alternately."""

    observation_space = spaces.Dict({"vec": spaces.Box(-1, 1, shape=(2,), dtype=np.float32), "discrete": spaces.Discrete(3)})
    action_space = spaces.Discrete(2)

    def __init__(self):
        self.episode = -1
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode += 1
        self.t = 0
        return self.observation_space.sample(), {"noise_group": self.episode % 2}

    def step(self, action):
        self.t += 1
        reward = float(action == self.episode % 2)
        return self.observation_space.sample(), reward, self.t >= 5, False, {"noise_group": self.episode % 2}


def test_driqn_trains_per_group_on_dict_observations():
    model = DRIQN(
        "MultiInputPolicy",
        TwoGroupDictEnv(),
        learning_starts=20,
        buffer_size=200,
        batch_size=8,
        train_freq=4,
        policy_kwargs=dict(net_arch=[16]),
        qp_backend="exact",
        seed=0,
    )
    assert type(model.replay_buffer) is GroupedDictReplayBuffer
    model.learn(60)
    counts = model.replay_buffer.group_counts()
    assert counts.tolist() == [30, 30]
    # both groups entered the QP (lambda logged for each), and the weights are a distribution
    weights = [model.logger.name_to_value[f"train/lambda_{group}"] for group in (0, 1)]
    assert min(weights) >= 0 and sum(weights) == pytest.approx(1.0)


class ShiftedTwoGroupDictEnv(TwoGroupDictEnv):
    """:class:`TwoGroupDictEnv` starting in group 1: beside one that starts in group 0, always the other group."""

    def __init__(self):
        super().__init__()
        self.episode = 0


def test_driqn_with_two_dict_envs_in_different_groups_at_every_step():
    from stable_baselines3.common.vec_env import DummyVecEnv

    env = DummyVecEnv([TwoGroupDictEnv, ShiftedTwoGroupDictEnv])
    model = DRIQN(
        "MultiInputPolicy", env, learning_starts=20, buffer_size=200, batch_size=8, train_freq=4,
        policy_kwargs=dict(net_arch=[16]), qp_backend="exact", seed=0,
    )  # fmt: skip
    model.learn(120)
    buffer = model.replay_buffer
    assert type(buffer) is GroupedDictReplayBuffer and buffer.n_envs == 2 and buffer.pos == 60
    # episodes of 5 steps, env 0 in group 0, 1, 0, ... and env 1 in 1, 0, 1, ...
    expected_env0 = (np.arange(60) // 5) % 2
    np.testing.assert_array_equal(buffer.group_ids[:60, 0], expected_env0)
    np.testing.assert_array_equal(buffer.group_ids[:60, 1], 1 - expected_env0)
    buffer.check_consistency()
    assert model._n_updates > 0
