"""NavigationFeaturesExtractor over an observation history: one shared encoder per frame, frames combined."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import usv_nav  # noqa: F401
from usv_nav.history import FrameHistory

from sb3_driqn import IQN
from sb3_driqn.common.torch_layers import NavigationFeaturesExtractor

SPACE = gym.spaces.Box(-10.0, 10.0, shape=(26,), dtype=np.float32)


def stacked(n_frames):
    return gym.spaces.Box(-10.0, 10.0, shape=(26 * n_frames,), dtype=np.float32)


def test_one_frame_is_the_original_encoder():
    th.manual_seed(0)
    single = NavigationFeaturesExtractor(SPACE)
    th.manual_seed(0)
    same = NavigationFeaturesExtractor(SPACE, n_frames=1)
    observations = th.randn(5, 26)
    assert th.equal(single(observations), same(observations)) and single.features_dim == 208


@pytest.mark.parametrize("combination, width", [("concat", 4 * 208), ("mean", 208)])
def test_every_frame_goes_through_the_same_encoders(combination, width):
    extractor = NavigationFeaturesExtractor(stacked(4), n_frames=4, frame_combination=combination)
    single = NavigationFeaturesExtractor(SPACE)
    single.load_state_dict(extractor.state_dict())  # the same parameters: one encoder, shared by the frames
    frames = th.randn(3, 4, 26)
    per_frame = th.stack([single(frames[:, k]) for k in range(4)], dim=1)  # (3, 4, 208)
    expected = per_frame.reshape(3, -1) if combination == "concat" else per_frame.mean(dim=1)
    features = extractor(frames.reshape(3, 104))
    assert extractor.features_dim == width and features.shape == (3, width)
    th.testing.assert_close(features, expected)
    assert sum(p.numel() for p in extractor.parameters()) == sum(p.numel() for p in single.parameters())


def test_the_frames_are_read_oldest_first_as_frame_history_writes_them():
    env = FrameHistory(gym.make("usv_nav/MarineNavNoisy-Level0.6-v0"), 3)
    observation, _ = env.reset(seed=0)
    observation, *_ = env.step(4)
    extractor = NavigationFeaturesExtractor(env.observation_space, n_frames=3)
    single = NavigationFeaturesExtractor(SPACE)
    single.load_state_dict(extractor.state_dict())
    features = extractor(th.as_tensor(observation[None])).reshape(3, 208)
    newest = th.as_tensor(observation[None, 52:])
    th.testing.assert_close(features[2], single(newest)[0])
    th.testing.assert_close(features[0], single(th.zeros(1, 26))[0])  # the padding before the episode's first frame


def test_iqn_trains_and_predicts_on_a_history():
    env = FrameHistory(gym.make("usv_nav/MarineNavNoisy-Level0.6-v0"), 4)
    model = IQN(
        "NavigationPolicy",
        env,
        policy_kwargs=dict(features_extractor_kwargs=dict(n_frames=4)),
        learning_starts=32,
        n_quantiles=4,
        n_target_quantiles=4,
        seed=0,
    )
    model.learn(80)
    action, _ = model.predict(env.reset(seed=1)[0], deterministic=True)
    assert 0 <= int(action) < 9


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"n_frames": 0}, "n_frames=0 must be a positive integer"),
        ({"n_frames": 2.0}, "n_frames=2.0 must be a positive integer"),
        ({"n_frames": 3}, "n_frames=3 does not divide the observation's 104 values"),
        ({"n_frames": 4, "frame_combination": "max"}, "frame_combination='max'; allowed"),
    ],
)
def test_bad_arguments_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        NavigationFeaturesExtractor(stacked(4), **kwargs)
