"""FrameHistory: the last k observations, oldest first, zero-padded, as SB3's VecFrameStack lays them out."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
import usv_nav  # noqa: F401
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack
from usv_nav.env import MarineNavEnv
from usv_nav.history import FrameHistory, frame_history_of

ENV_ID = "usv_nav/MarineNavNoisy-Level0.6-v0"


def test_passes_gymnasiums_and_stable_baselines3s_env_checkers():
    check_env(FrameHistory(MarineNavEnv(), 4), skip_render_check=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # SB3's checker warns on anything suspicious: make that a failure
        sb3_check_env(FrameHistory(gym.make(ENV_ID), 4), warn=True)


def test_the_frames_are_the_last_observations_oldest_first_zero_padded():
    base, history = gym.make(ENV_ID), FrameHistory(gym.make(ENV_ID), 4)
    observation, info = history.reset(seed=5)
    frame, base_info = base.reset(seed=5)
    assert history.observation_space.shape == (4 * 26,) and observation.shape == (104,)
    np.testing.assert_array_equal(observation[:78], 0)
    np.testing.assert_array_equal(observation[78:], frame)
    assert info["noise_group"] == base_info["noise_group"]
    frames = [np.zeros(26), np.zeros(26), np.zeros(26), frame]
    for step in range(6):
        action = step % 9
        observation, reward, terminated, truncated, info = history.step(action)
        frame, base_reward, *_ = base.step(action)
        frames = [*frames[1:], frame]
        np.testing.assert_array_equal(observation, np.concatenate(frames).astype(np.float32))
        assert reward == base_reward and "noise_group" in info


def test_the_same_numbers_as_vec_frame_stack_including_the_terminal_observation():
    """Over two episodes cut short by a time limit, the gym-level history and SB3's VecFrameStack agree."""

    def make(wrapped):
        def factory():
            env = gym.wrappers.TimeLimit(gym.make(ENV_ID).unwrapped, max_episode_steps=5)
            env = FrameHistory(env, 3) if wrapped else env
            return env

        return factory

    ours = DummyVecEnv([make(True)])
    theirs = VecFrameStack(DummyVecEnv([make(False)]), n_stack=3)
    ours.seed(11)
    theirs.seed(11)
    np.testing.assert_array_equal(ours.reset(), theirs.reset())
    for step in range(12):
        mine, _, done, my_infos = ours.step(np.array([step % 9]))
        other, _, other_done, other_infos = theirs.step(np.array([step % 9]))
        np.testing.assert_array_equal(mine, other)
        assert done == other_done
        if done[0]:
            np.testing.assert_array_equal(my_infos[0]["terminal_observation"], other_infos[0]["terminal_observation"])


def test_bounds_are_tiled_frame_by_frame_and_channels_name_the_newest_frame():
    base = gym.make(ENV_ID)
    history = FrameHistory(base, 3)
    np.testing.assert_array_equal(history.observation_space.low, np.tile(base.observation_space.low, 3))
    channels = history.get_wrapper_attr("observation_channels")
    assert channels["sonar"] == slice(52 + 4, 52 + 26) and channels["velocity"] == slice(52, 54)
    assert frame_history_of(history) == 3 and frame_history_of(base) == 1


def test_one_frame_is_the_observation_itself():
    base, history = gym.make(ENV_ID), FrameHistory(gym.make(ENV_ID), 1)
    np.testing.assert_array_equal(history.reset(seed=1)[0], base.reset(seed=1)[0])
    assert history.observation_space == base.observation_space


def test_a_pickled_env_resumes_mid_episode_with_its_history():
    env = FrameHistory(gym.make(ENV_ID), 4)
    env.reset(seed=3)
    for action in (1, 4, 7):
        env.step(action)
    copy = pickle.loads(pickle.dumps(env))
    for action in (2, 5, 8, 0):
        np.testing.assert_array_equal(env.step(action)[0], copy.step(action)[0])


@pytest.mark.parametrize("n_frames", [0, -1, 2.0, True, "4", None])
def test_bad_frame_counts_are_refused(n_frames):
    with pytest.raises(ValueError, match="n_frames=.* must be a positive integer"):
        FrameHistory(gym.make(ENV_ID), n_frames)


def test_a_non_flat_space_is_refused():
    with pytest.raises(ValueError, match="flat Box observation space"):
        FrameHistory(_ImageEnv(), 2)


class _ImageEnv(gym.Env):
    observation_space = gym.spaces.Box(0, 255, shape=(4, 4, 1), dtype=np.uint8)
    action_space = gym.spaces.Discrete(2)
