"""Observation history: the last k observations of an episode side by side, so that a policy can see through noise.

The noise of the conditions in :mod:`usv_nav.noise` is drawn afresh at every step and on every value, so one frame
cannot tell a phantom reflection from a near obstacle; over a few frames the noise averages out while a real
obstacle stays where it is. :class:`FrameHistory` goes OUTSIDE the noise wrapper (every frame is corrupted on its
own, as the sensor would be) and returns the last ``n_frames`` observations concatenated, oldest first, with zeros
for the frames before the episode's first. That is the layout of Stable-Baselines3's ``VecFrameStack`` (the
``frame_stack`` key of rl-baselines3-zoo) for a flat observation, so a policy sees the same numbers either way; the
bounds of the observation space are the base bounds tiled frame by frame (``VecFrameStack`` repeats them value by
value instead, which mislabels every channel but the first).

The wrapper keeps its frames as plain attributes: a training environment pickled in the middle of an episode (the
checkpoints of :mod:`sb3_driqn.common.checkpoint`) resumes with its history.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["FrameHistory", "frame_history_of"]


class FrameHistory(gym.Wrapper):
    """
    The last ``n_frames`` observations, oldest first, flattened into one vector of ``n_frames * d`` values.

    ``info`` passes through unchanged (``info["noise_group"]`` is the episode's, whatever the history).
    ``observation_channels`` (the velocity, goal and sonar slices of the base environment) name the NEWEST frame,
    so that code reading the current sonar (the adaptive risk strategy) reads the current one.

    :param env: an environment with a flat ``Box`` observation space (``d`` values)
    :param n_frames: how many observations to keep (``1``: the observation itself, same space)
    """

    def __init__(self, env: gym.Env, n_frames: int):
        super().__init__(env)
        if isinstance(n_frames, bool) or not isinstance(n_frames, int | np.integer) or n_frames < 1:
            raise ValueError(f"n_frames={n_frames!r} must be a positive integer (1: no history)")
        space = env.observation_space
        if not isinstance(space, spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"FrameHistory needs a flat Box observation space, got {space!r}")
        self.n_frames = int(n_frames)
        self.frame_size = int(space.shape[0])
        self.observation_space = spaces.Box(
            low=np.tile(space.low, self.n_frames), high=np.tile(space.high, self.n_frames), dtype=space.dtype
        )
        self._frames = np.zeros((self.n_frames, self.frame_size), dtype=space.dtype)

    @property
    def observation_channels(self) -> dict[str, slice]:
        """The base environment's channel slices, in the newest frame."""
        channels = self.env.get_wrapper_attr("observation_channels")
        offset = self.frame_size * (self.n_frames - 1)
        return {name: slice(channel.start + offset, channel.stop + offset) for name, channel in channels.items()}

    def _observation(self) -> np.ndarray:
        return self._frames.reshape(-1).copy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        observation, info = self.env.reset(seed=seed, options=options)
        self._frames[:] = 0
        self._frames[-1] = observation
        return self._observation(), info

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict]:
        observation, reward, terminated, truncated, info = self.env.step(action)
        self._frames[:-1] = self._frames[1:]
        self._frames[-1] = observation
        return self._observation(), reward, terminated, truncated, info


def frame_history_of(env: gym.Env) -> int:
    """The number of frames an environment's observations hold: its outermost :class:`FrameHistory`'s, else 1."""
    while isinstance(env, gym.Wrapper):
        if isinstance(env, FrameHistory):
            return env.n_frames
        env = env.env
    return 1
