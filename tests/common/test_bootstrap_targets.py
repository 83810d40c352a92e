"""Terminal and time-limit transitions bootstrap correctly in every replay buffer the algorithms use.

A chain environment alternates two kinds of episode of 3 steps: kind 0 ends by termination (no bootstrap), kind 1
by truncation (a time limit: the target bootstraps from the last observation, not from the next episode's first).
The transitions are collected by the algorithms' own ``learn`` (no gradient step), then read back through each
buffer's sampling path: the flags, next observations and n-step returns must be exactly what the episodes were,
and IQN's loss must ignore the next observation of a terminal transition and depend on that of a truncated one.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import DictReplayBuffer, NStepReplayBuffer

from sb3_driqn import DRIQN, IQN
from sb3_driqn.common.buffers import GroupedDictReplayBuffer, GroupedReplayBuffer
from sb3_driqn.common.grouping import EpisodeGrouper
from sb3_driqn.common.inferred_groups import InferredGroupReplayBuffer

EPISODE_LENGTH = 3
GAMMA = 0.9


class ChainEnv(gym.Env):
    """Observation (step / 10, kind, episode serial / 100); reward 1 + step; kind 0 terminates, kind 1 truncates."""

    def __init__(self, dict_observations: bool = False):
        box = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self.observation_space = spaces.Dict({"state": box}) if dict_observations else box
        self.action_space = spaces.Discrete(2)
        self.dict_observations = dict_observations
        self.serial = -1

    def _observation(self):
        observation = np.array([self.step_count / 10, self.kind, self.serial / 100], dtype=np.float32)
        return {"state": observation} if self.dict_observations else observation

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.serial += 1
        self.kind = self.serial % 2
        self.step_count = 0
        return self._observation(), {"noise_group": self.kind}

    def step(self, action):
        reward = 1.0 + self.step_count
        self.step_count += 1
        ended = self.step_count == EPISODE_LENGTH
        terminated, truncated = ended and self.kind == 0, ended and self.kind == 1
        return self._observation(), reward, terminated, truncated, {"noise_group": self.kind}


def collect(algo, buffer_class=None, dict_observations=False, **kwargs):
    """The algorithm's model after ``learn`` collected 4 episodes (12 steps) without any gradient step."""
    env = ChainEnv(dict_observations)
    policy = "MultiInputPolicy" if dict_observations else "MlpPolicy"
    if buffer_class is not None:
        kwargs["replay_buffer_class"] = buffer_class
    model = algo(policy, env, learning_starts=1_000, gamma=GAMMA, seed=0, **kwargs)
    model.learn(4 * EPISODE_LENGTH)
    return model


def state(observations):
    observations = observations["state"] if isinstance(observations, dict) else observations
    return observations.cpu().numpy()


def all_samples(buffer):
    """Every stored transition through the buffer's own ``_get_samples`` (env 0: a single env)."""
    return buffer._get_samples(np.arange(buffer.pos))


def expected_one_step(observations):
    step, kind = np.rint(observations[:, 0] * 10).astype(int), np.rint(observations[:, 1]).astype(int)
    ends = step == EPISODE_LENGTH - 1
    done = (ends & (kind == 0)).astype(np.float32)
    next_step = step + 1  # the episode's own last observation at its end, never the next episode's first
    return done, next_step, 1.0 + step


pytestmark = pytest.mark.filterwarnings("ignore:.*no gradient step will be made")

BUFFERS = [
    pytest.param(IQN, None, False, {}, id="IQN-ReplayBuffer"),
    pytest.param(IQN, GroupedReplayBuffer, False, {}, id="IQN-GroupedReplayBuffer"),
    pytest.param(IQN, DictReplayBuffer, True, {}, id="IQN-DictReplayBuffer"),
    pytest.param(DRIQN, None, False, {}, id="DRIQN-GroupedReplayBuffer"),
    pytest.param(DRIQN, None, True, {}, id="DRIQN-GroupedDictReplayBuffer"),
    pytest.param(
        DRIQN, None, False, {"group_key": None, "grouping": EpisodeGrouper(n_groups=2)}, id="DRIQN-InferredGroupReplayBuffer"
    ),
    pytest.param(DQN, None, False, {}, id="DQN-ReplayBuffer"),
]


@pytest.mark.parametrize("algo, buffer_class, dict_observations, kwargs", BUFFERS)
def test_terminal_and_truncated_transitions_are_sampled_as_they_happened(algo, buffer_class, dict_observations, kwargs):
    model = collect(algo, buffer_class, dict_observations, **kwargs)
    buffer = model.replay_buffer
    if algo is DRIQN:
        grouped = InferredGroupReplayBuffer if "grouping" in kwargs else GroupedReplayBuffer
        assert isinstance(buffer, GroupedDictReplayBuffer if dict_observations else grouped)
    elif buffer_class is not None:
        assert isinstance(buffer, buffer_class)
    assert buffer.pos == 4 * EPISODE_LENGTH
    samples = all_samples(buffer)
    observations, next_observations = state(samples.observations), state(samples.next_observations)
    done, next_step, reward = expected_one_step(observations)
    np.testing.assert_array_equal(samples.dones.cpu().numpy().ravel(), done)
    np.testing.assert_allclose(samples.rewards.cpu().numpy().ravel(), reward)
    np.testing.assert_allclose(next_observations[:, 0] * 10, next_step, atol=1e-5)
    # the same episode (kind and serial): a final transition's next observation is its episode's last one
    np.testing.assert_array_equal(next_observations[:, 1:], observations[:, 1:])
    if samples.discounts is not None:  # SB3 >= 2.6 gives one-step buffers' discounts as None
        np.testing.assert_allclose(samples.discounts.cpu().numpy().ravel(), GAMMA)
    # both kinds of ending were collected
    assert done.sum() == 2 and (np.rint(observations[:, 0] * 10) == EPISODE_LENGTH - 1).sum() == 4


@pytest.mark.parametrize("n_steps", [2, 3, 5])
def test_n_step_returns_stop_at_the_episode_end_and_bootstrap_only_through_time_limits(n_steps):
    model = collect(IQN, n_steps=n_steps)
    buffer = model.replay_buffer
    assert isinstance(buffer, NStepReplayBuffer)
    samples = all_samples(buffer)
    observations, next_observations = state(samples.observations), state(samples.next_observations)
    step, kind = np.rint(observations[:, 0] * 10).astype(int), np.rint(observations[:, 1]).astype(int)
    length = np.minimum(n_steps, EPISODE_LENGTH - step)  # rewards summed before the episode ends
    returns = np.array([sum(GAMMA**k * (1.0 + s + k) for k in range(n)) for s, n in zip(step, length)])
    reaches_end = step + length == EPISODE_LENGTH
    np.testing.assert_allclose(samples.rewards.cpu().numpy().ravel(), returns, rtol=1e-6)
    np.testing.assert_allclose(samples.discounts.cpu().numpy().ravel(), GAMMA**length, rtol=1e-6)
    np.testing.assert_array_equal(samples.dones.cpu().numpy().ravel(), (reaches_end & (kind == 0)).astype(np.float32))
    np.testing.assert_allclose(next_observations[:, 0] * 10, step + length, atol=1e-5)
    np.testing.assert_array_equal(next_observations[:, 1:], observations[:, 1:])


@pytest.mark.parametrize("algo", [IQN, DRIQN])
def test_the_quantile_target_ignores_the_next_state_after_termination_only(algo):
    model = collect(algo)
    samples = all_samples(model.replay_buffer)
    observations = state(samples.observations)
    done, _, _ = expected_one_step(observations)
    final = np.rint(observations[:, 0] * 10) == EPISODE_LENGTH - 1
    moved = samples.next_observations + 0.5  # another next state, same everything else

    def per_sample_loss(next_observations):
        th.manual_seed(0)
        data = samples._replace(next_observations=next_observations)
        return model._compute_quantile_loss(data, reduction="none").detach().numpy()

    before, after = per_sample_loss(samples.next_observations), per_sample_loss(moved)
    terminal, truncated = final & (done == 1), final & (done == 0)
    np.testing.assert_array_equal(before[terminal], after[terminal])
    assert np.all(before[truncated] != after[truncated])
    assert np.all(before[~final] != after[~final])
