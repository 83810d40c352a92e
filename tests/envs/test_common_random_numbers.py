"""Common random numbers in training (issue 35): with the same seed, the k-th episode has the same scenario, the same
noise condition and the same noise values whatever the agent did in the episodes before it, so arms trained with
the same seed see the same episodes (a paired design has something to pair).

The simulator draws a scenario from its ``np_random`` at reset only (never during an episode), and the noise comes
from per-episode streams of its own (:class:`usv_nav.noise.EpisodeNoiseStreams`); the two agents below act
differently, so their episodes end at different steps and they step through a different number of transitions.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import usv_nav  # noqa: F401  (registers the environments)
from usv_nav.history import FrameHistory


def episodes(env, agent_seed: int, n_episodes: int, steps_recorded: int = 5, seed: int = 7) -> list[dict]:
    """What an agent acting at random (its own seed) meets in its first ``n_episodes`` after ``reset(seed=seed)``;
    later resets are unseeded, as a VecEnv's automatic resets are."""
    rng = np.random.default_rng(agent_seed)
    record = []
    observation, info = env.reset(seed=seed)
    for _ in range(n_episodes):
        scenario = info["scenario"]
        seen = {
            "start": tuple(np.round(scenario.start, 9)),
            "goal": tuple(np.round(scenario.goal, 9)),
            "condition": info["noise_condition"],
            "observations": [observation.copy()],
            "length": 0,
        }
        while True:
            observation, _, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
            seen["length"] += 1
            if terminated or truncated:
                break
        record.append(seen)
        observation, info = env.reset()
    return record


@pytest.mark.parametrize("history", [1, 4])
def test_the_kth_episode_is_the_same_whatever_the_agent_did_before(history):
    def make():
        env = gym.make("usv_nav/MarineNavNoisy-v0", max_episode_steps=60)
        return FrameHistory(env, history) if history > 1 else env

    first, second = episodes(make(), agent_seed=1, n_episodes=6), episodes(make(), agent_seed=2, n_episodes=6)
    assert [e["length"] for e in first] != [e["length"] for e in second], "the agents must act differently"
    for k, (a, b) in enumerate(zip(first, second)):
        assert (a["start"], a["goal"], a["condition"]) == (b["start"], b["goal"], b["condition"]), f"episode {k}"
        # the first observation is noisy: the same noise values, not only the same scenario
        np.testing.assert_array_equal(a["observations"][0], b["observations"][0], err_msg=f"episode {k}")
    other_seed = episodes(make(), agent_seed=1, n_episodes=2, seed=8)
    assert other_seed[0]["start"] != first[0]["start"], "another seed gives other episodes"
