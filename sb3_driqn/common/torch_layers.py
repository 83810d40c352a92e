"""Network pieces of the implicit quantile networks: the cosine embedding of quantile fractions, the learned state
embedding of the MLP policy, and the encoder of the original navigation network (Lin et al. 2023), the last two as
Stable-Baselines3 features extractors."""

from __future__ import annotations

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

__all__ = ["FRAME_COMBINATIONS", "CosineEmbedding", "NavigationFeaturesExtractor", "StateEmbeddingExtractor"]

#: How :class:`NavigationFeaturesExtractor` combines the features of the frames of an observation history.
FRAME_COMBINATIONS = ("concat", "mean")


class CosineEmbedding(nn.Module):
    """
    Embedding of quantile fractions: ``relu(Linear(cos(pi * i * tau)))`` for ``i = start .. start + n_cosines - 1``
    (Dabney et al. 2018, eq. 4).

    :param n_cosines: number of cosine features (64 in the paper)
    :param embedding_dim: output size; equal to the state feature size so that the two can be multiplied
    :param cosine_index_start: first cosine index: 0 as in the original navigation code (the first feature is the
        constant cos(0) = 1), or 1 as in Dopamine
    """

    def __init__(self, n_cosines: int, embedding_dim: int, cosine_index_start: int = 0):
        super().__init__()
        if n_cosines < 1:
            raise ValueError(f"n_cosines={n_cosines!r} must be a positive integer")
        if cosine_index_start not in (0, 1):
            raise ValueError(f"cosine_index_start={cosine_index_start!r}; allowed: 0 (original code) or 1 (Dopamine)")
        self.n_cosines = n_cosines
        self.embedding_dim = embedding_dim
        self.cosine_index_start = cosine_index_start
        indices = th.arange(cosine_index_start, cosine_index_start + n_cosines, dtype=th.float32)
        # Not part of the state dict: it is fixed by the constructor arguments.
        self.register_buffer("frequencies", np.pi * indices, persistent=False)
        self.linear = nn.Linear(n_cosines, embedding_dim)

    def forward(self, fractions: th.Tensor) -> th.Tensor:
        """
        :param fractions: quantile fractions, shape (batch_size, n_fractions)
        :return: embeddings, shape (batch_size, n_fractions, embedding_dim)
        """
        cosines = th.cos(fractions.unsqueeze(-1) * self.frequencies)  # (batch, n_fractions, n_cosines)
        return th.relu(self.linear(cosines))


class StateEmbeddingExtractor(BaseFeaturesExtractor):
    """
    Learned state embedding phi(s) = activation(Linear(flatten(s))): the state features of an implicit quantile
    network on vector observations (the default of IQN's ``MlpPolicy``). Multiplying the raw observation with the
    fraction embedding instead would let a state near zero hide the fraction from the layers after the product.

    :param observation_space: the observation space (flattened)
    :param features_dim: size of the embedding
    :param activation_fn: activation after the linear layer
    """

    def __init__(self, observation_space: spaces.Space, features_dim: int = 64, activation_fn: type[nn.Module] = nn.ReLU):
        if features_dim < 1:
            raise ValueError(f"features_dim={features_dim!r} must be a positive integer")
        super().__init__(observation_space, features_dim)
        self.flatten = nn.Flatten()
        self.linear = nn.Linear(spaces.flatdim(observation_space), features_dim)
        self.activation = activation_fn()

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.activation(self.linear(self.flatten(observations)))


class NavigationFeaturesExtractor(BaseFeaturesExtractor):
    """
    The state encoder of the original IQN navigation network (Lin et al. 2023): separate linear encoders for the
    velocity (2 -> 16), the goal (2 -> 16) and the sonar points (22 -> 176), concatenated in that order (208
    features). With an :class:`~sb3_driqn.iqn.IQNPolicy`, ``net_arch=[64, 64]`` and 9 actions this is the whole
    original network (cosine embedding 64 -> 208, hidden 208 -> 64 -> 64, output 64 -> 9), and the authors'
    pretrained weights load into it with :func:`sb3_driqn.iqn.policies.load_original_iqn_weights`.

    :param observation_space: a flat ``Box`` observation space
    :param velocity_slice: where the velocity is in the observation
    :param goal_slice: where the goal position is in the observation
    :param sonar_slice: where the sonar points are in the observation (``None``: everything after the goal)
    :param velocity_features: output size of the velocity encoder
    :param goal_features: output size of the goal encoder
    :param sonar_features: output size of the sonar encoder
    :param activation_fn: activation applied to each encoder's output, or ``None`` for purely linear encoders
        (the default; this matches the pretrained weights, see ``docs/iqn.md``)
    :param n_frames: how many observations each input holds side by side, oldest first (the layout of
        :class:`usv_nav.history.FrameHistory` and of SB3's ``VecFrameStack``); the slices above address one frame,
        and the same encoders (shared weights) encode every frame
    :param frame_combination: how the frames' features are combined: ``"concat"`` (side by side: ``n_frames``
        times 208 features) or ``"mean"`` (their average: 208 features; with linear encoders, the encoding of the
        frames' average, so the noise averages out but the motion between frames is lost)
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        velocity_slice: slice = slice(0, 2),
        goal_slice: slice = slice(2, 4),
        sonar_slice: slice | None = None,
        velocity_features: int = 16,
        goal_features: int = 16,
        sonar_features: int = 176,
        activation_fn: type[nn.Module] | None = None,
        n_frames: int = 1,
        frame_combination: str = "concat",
    ):
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
            raise ValueError(
                f"NavigationFeaturesExtractor needs a flat Box observation space, got {observation_space!r}; "
                "use it with the usv_nav environments (26 values: velocity, goal, sonar points)"
            )
        if isinstance(n_frames, bool) or not isinstance(n_frames, int) or n_frames < 1:
            raise ValueError(f"n_frames={n_frames!r} must be a positive integer (1: one observation per input)")
        if frame_combination not in FRAME_COMBINATIONS:
            raise ValueError(f"frame_combination={frame_combination!r}; allowed: {FRAME_COMBINATIONS}")
        if observation_space.shape[0] % n_frames:
            raise ValueError(
                f"n_frames={n_frames} does not divide the observation's {observation_space.shape[0]} values: give the "
                "number of frames the environment stacks (frame_stack), e.g. 4 for 4 x 26 values"
            )
        obs_dim = int(observation_space.shape[0]) // n_frames  # one frame
        if sonar_slice is None:
            sonar_slice = slice(goal_slice.stop, obs_dim)
        sizes = {}
        for name, channel in (("velocity_slice", velocity_slice), ("goal_slice", goal_slice), ("sonar_slice", sonar_slice)):
            size = len(range(obs_dim)[channel])
            if size == 0:
                raise ValueError(f"{name}={channel!r} selects no value of an observation of size {obs_dim}")
            sizes[name] = size
        frame_features = velocity_features + goal_features + sonar_features
        combined = frame_features * n_frames if frame_combination == "concat" else frame_features
        super().__init__(observation_space, features_dim=combined)
        self.n_frames = n_frames
        self.frame_size = obs_dim
        self.frame_combination = frame_combination
        self.velocity_slice = velocity_slice
        self.goal_slice = goal_slice
        self.sonar_slice = sonar_slice
        self.velocity_encoder = nn.Linear(sizes["velocity_slice"], velocity_features)
        self.goal_encoder = nn.Linear(sizes["goal_slice"], goal_features)
        self.sonar_encoder = nn.Linear(sizes["sonar_slice"], sonar_features)
        self.activation = activation_fn() if activation_fn is not None else nn.Identity()

    def forward(self, observations: th.Tensor) -> th.Tensor:
        if self.n_frames > 1:  # (batch, k * d) -> (batch * k, d): every frame through the same encoders
            frames = observations.reshape(observations.shape[0] * self.n_frames, self.frame_size)
        else:
            frames = observations
        features = th.cat(
            (
                self.velocity_encoder(frames[:, self.velocity_slice]),
                self.goal_encoder(frames[:, self.goal_slice]),
                self.sonar_encoder(frames[:, self.sonar_slice]),
            ),
            dim=1,
        )
        features = self.activation(features)
        if self.n_frames == 1:
            return features
        features = features.reshape(observations.shape[0], self.n_frames, -1)  # (batch, k, 208), oldest first
        return features.reshape(observations.shape[0], -1) if self.frame_combination == "concat" else features.mean(dim=1)
