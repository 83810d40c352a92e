"""Implicit quantile networks (Dabney et al. 2018) and the IQN policies, in the layout of sb3-contrib's QR-DQN.

``ImplicitQuantileNetwork`` maps an observation and quantile fractions ``taus`` (batch, N) to the return quantiles
``Z_tau(s, a)`` (batch, N, n_actions): state features phi(s) from a features extractor, times the cosine embedding
of the fractions, through hidden layers (``net_arch``) and a linear ``output_layer`` with one unit per action.
``IQNPolicy`` holds the online and the target network and picks actions by the mean over ``n_policy_quantiles``
fractions, CVaR-distorted (``tau -> cvar * tau``) when a risk level below 1 is asked for.
"""

from __future__ import annotations

import inspect
import os
from collections import OrderedDict
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    NatureCNN,
    create_mlp,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_driqn.common.risk import check_cvar, cvar_distorted_fractions, evenly_spaced_fractions
from sb3_driqn.common.torch_layers import CosineEmbedding, NavigationFeaturesExtractor, StateEmbeddingExtractor

__all__ = [
    "CnnPolicy",
    "IQNPolicy",
    "ImplicitQuantileNetwork",
    "MlpPolicy",
    "MultiInputPolicy",
    "NavigationPolicy",
    "load_original_iqn_weights",
    "optimizer_options",
]


def optimizer_options(optimizer_class: type[th.optim.Optimizer], optimizer_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The keyword arguments the optimizer is built with: ``optimizer_kwargs`` plus ``foreach=True`` when the optimizer
    takes ``foreach`` and neither ``foreach`` nor ``fused`` is set. On CPU torch's default is its per-tensor loop; the
    multi-tensor path computes the same update bit for bit (Adam, AdamW, SGD, RMSprop; tested) in fewer calls.
    The stored ``optimizer_kwargs`` stay as the user gave them."""
    options = dict(optimizer_kwargs)
    if "foreach" not in options and not options.get("fused") and "foreach" in inspect.signature(optimizer_class).parameters:
        options["foreach"] = True
    return options


def _default_net_arch(features_extractor_class: type[BaseFeaturesExtractor]) -> list[int]:
    # NatureCNN already ends with a 512-unit layer; one hidden layer after the product as in Dabney et al.
    # With the state embedding, [64, 64] is DQN's default network: phi (64), the product, one layer (64).
    return [512] if issubclass(features_extractor_class, NatureCNN) else [64, 64]


class ImplicitQuantileNetwork(BasePolicy):
    """
    Implicit quantile network: ``Z_tau(s, a) = output_layer(hidden_net(phi(s) * cosine_embedding(tau)))``.

    :param observation_space: Observation space
    :param action_space: Action space (discrete)
    :param features_extractor: the state encoder phi
    :param features_dim: number of features phi(s) (also the size of the cosine embedding)
    :param n_cosines: number of cosine features of the fraction embedding
    :param cosine_index_start: first cosine index (0: cos(0 * pi * tau), ..., as in the original code; 1: Dopamine)
    :param n_policy_quantiles: number of fractions K averaged to rank actions
    :param net_arch: sizes of the hidden layers between the product and the output layer
    :param activation_fn: activation of the hidden layers
    :param normalize_images: Whether to normalize images or not, dividing by 255.0 (True by default)
    """

    action_space: spaces.Discrete

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        n_cosines: int = 64,
        cosine_index_start: int = 0,
        n_policy_quantiles: int = 32,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
    ):
        super().__init__(
            observation_space,
            action_space,
            features_extractor=features_extractor,
            normalize_images=normalize_images,
        )
        if net_arch is None:
            net_arch = [64, 64]
        if n_policy_quantiles < 1:
            raise ValueError(f"n_policy_quantiles={n_policy_quantiles!r} must be a positive integer")

        self.net_arch = net_arch
        self.activation_fn = activation_fn
        self.features_dim = features_dim
        self.n_cosines = n_cosines
        self.cosine_index_start = cosine_index_start
        self.n_policy_quantiles = n_policy_quantiles
        action_dim = int(self.action_space.n)
        self.cosine_embedding = CosineEmbedding(n_cosines, features_dim, cosine_index_start)
        self.hidden_net = nn.Sequential(*create_mlp(features_dim, -1, net_arch, activation_fn))
        self.output_layer = nn.Linear(net_arch[-1] if len(net_arch) > 0 else features_dim, action_dim)

    def quantile_features(self, features: th.Tensor, fractions: th.Tensor) -> th.Tensor:
        """
        The input of the output layer.

        :param features: state features phi(s), shape (batch, features_dim)
        :param fractions: quantile fractions, shape (batch, N)
        :return: shape (batch, N, size of the last hidden layer)
        """
        embedded = features.unsqueeze(1) * self.cosine_embedding(fractions)  # (batch, N, features_dim)
        return self.hidden_net(embedded)

    def quantiles_from_features(self, features: th.Tensor, fractions: th.Tensor) -> th.Tensor:
        """
        :param features: state features phi(s), shape (batch, features_dim)
        :param fractions: quantile fractions, shape (batch, N)
        :return: quantiles, shape (batch, N, n_actions)
        """
        return self.output_layer(self.quantile_features(features, fractions))

    def forward(self, obs: PyTorchObs, fractions: th.Tensor) -> th.Tensor:
        """
        Predict the quantiles at the given fractions.

        :param obs: Observation
        :param fractions: quantile fractions in [0, 1], shape (batch, N)
        :return: The estimated quantiles for each action, shape (batch, N, n_actions)
        """
        features = self.extract_features(obs, self.features_extractor)
        if fractions.ndim != 2 or fractions.shape[0] != features.shape[0]:
            raise ValueError(
                f"fractions have shape {tuple(fractions.shape)}; expected (batch, N) with batch = {features.shape[0]}"
            )
        return self.quantiles_from_features(features, fractions)

    def q_values(
        self, obs: PyTorchObs, cvar: float | th.Tensor = 1.0, deterministic: bool = True, n_fractions: int | None = None
    ) -> th.Tensor:
        """
        Mean of the quantiles over ``n_fractions`` CVaR-distorted fractions: the action values used to act.

        :param obs: Observation
        :param cvar: CVaR level eta in (0, 1], one value or one per observation (tensor of shape (batch,))
        :param deterministic: evenly spaced fractions (k + 0.5) / K if True, uniform random ones otherwise
        :param n_fractions: number of fractions K (default: ``n_policy_quantiles``)
        :return: shape (batch, n_actions)
        """
        features = self.extract_features(obs, self.features_extractor)
        n_fractions = self.n_policy_quantiles if n_fractions is None else n_fractions
        batch_size = features.shape[0]
        if deterministic:
            fractions = evenly_spaced_fractions(n_fractions, batch_size, device=features.device)
        else:
            fractions = th.rand(batch_size, n_fractions, device=features.device)
        fractions = cvar_distorted_fractions(fractions, cvar)
        return self.quantiles_from_features(features, fractions).mean(dim=1)

    def _predict(self, observation: PyTorchObs, deterministic: bool = True, cvar: float | th.Tensor = 1.0) -> th.Tensor:
        return self.q_values(observation, cvar=cvar, deterministic=deterministic).argmax(dim=1).reshape(-1)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                net_arch=self.net_arch,
                features_dim=self.features_dim,
                n_cosines=self.n_cosines,
                cosine_index_start=self.cosine_index_start,
                n_policy_quantiles=self.n_policy_quantiles,
                activation_fn=self.activation_fn,
                features_extractor=self.features_extractor,
            )
        )
        return data


class IQNPolicy(BasePolicy):
    """
    Policy class with the online and the target implicit quantile networks for IQN.

    :param observation_space: Observation space
    :param action_space: Action space
    :param lr_schedule: Learning rate schedule (could be constant)
    :param n_cosines: number of cosine features of the fraction embedding
    :param cosine_index_start: first cosine index: 0 (original navigation code) or 1 (Dopamine)
    :param n_policy_quantiles: number of fractions K averaged to rank actions
    :param net_arch: sizes of the hidden layers (default [64, 64]; [512] with NatureCNN). With the default
        ``StateEmbeddingExtractor`` it is the whole network as for DQN and QR-DQN: the first layer is the state
        embedding phi, the product with the fraction embedding follows it, the others come after the product (so
        ``[256, 256]`` has the depth and widths of QR-DQN's ``[256, 256]``). With any other features extractor, phi
        is the extractor's output and every layer of ``net_arch`` comes after the product.
    :param activation_fn: Activation function
    :param features_extractor_class: Features extractor to use (phi); default ``StateEmbeddingExtractor``, a learned
        ``relu(Linear(flatten(obs)))`` of width ``net_arch[0]``
    :param features_extractor_kwargs: Keyword arguments to pass to the features extractor.
    :param normalize_images: Whether to normalize images or not, dividing by 255.0 (True by default)
    :param optimizer_class: The optimizer to use, ``th.optim.Adam`` by default
    :param optimizer_kwargs: Additional keyword arguments, excluding the learning rate, to pass to the optimizer
    """

    quantile_net: ImplicitQuantileNetwork
    quantile_net_target: ImplicitQuantileNetwork

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        n_cosines: int = 64,
        cosine_index_start: int = 0,
        n_policy_quantiles: int = 32,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = StateEmbeddingExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ):
        if net_arch is None:
            net_arch = _default_net_arch(features_extractor_class)
        if not isinstance(net_arch, list | tuple) or not all(
            isinstance(width, int | np.integer) and not isinstance(width, bool) and width > 0 for width in net_arch
        ):
            raise ValueError(
                f"net_arch={net_arch!r} must be a list of layer widths, e.g. [64, 64]: IQN has one network (no "
                "separate pi/vf or qf heads as in actor-critic policies)"
            )
        layers_after_product = list(net_arch)
        if issubclass(features_extractor_class, StateEmbeddingExtractor):
            # The embedding is the first layer of net_arch: obs -> net_arch[0] -> x psi(tau) -> net_arch[1:] -> output,
            # as deep as DQN's and QR-DQN's obs -> net_arch -> output (a network one layer deeper learned less well)
            if len(net_arch) == 0:
                raise ValueError(
                    f"net_arch={net_arch!r}: with StateEmbeddingExtractor the first layer of net_arch is the state "
                    "embedding phi; give at least one layer (e.g. [64, 64])"
                )
            features_extractor_kwargs = dict(features_extractor_kwargs or {})
            features_dim = features_extractor_kwargs.setdefault("features_dim", net_arch[0])
            if features_dim != net_arch[0]:
                raise ValueError(
                    f"features_extractor_kwargs['features_dim']={features_dim!r} differs from net_arch[0]={net_arch[0]!r}: "
                    "the state embedding is the first layer of net_arch; set its width there"
                )
            layers_after_product = list(net_arch[1:])
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
        )

        self.n_cosines = n_cosines
        self.cosine_index_start = cosine_index_start
        self.n_policy_quantiles = n_policy_quantiles
        self.net_arch = net_arch
        self.activation_fn = activation_fn

        self.net_args = {
            "observation_space": self.observation_space,
            "action_space": self.action_space,
            "n_cosines": self.n_cosines,
            "cosine_index_start": self.cosine_index_start,
            "n_policy_quantiles": self.n_policy_quantiles,
            "net_arch": layers_after_product,
            "activation_fn": self.activation_fn,
            "normalize_images": normalize_images,
        }
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        """
        Create the networks and the optimizer.

        :param lr_schedule: Learning rate schedule; lr_schedule(1) is the initial learning rate
        """
        self.quantile_net = self.make_quantile_net()
        self.quantile_net_target = self.make_quantile_net()
        self.quantile_net_target.load_state_dict(self.quantile_net.state_dict())
        self.quantile_net_target.set_training_mode(False)

        # Setup optimizer with initial learning rate
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.quantile_net.parameters(),
            lr=lr_schedule(1),
            **optimizer_options(self.optimizer_class, self.optimizer_kwargs),
        )

    def make_quantile_net(self) -> ImplicitQuantileNetwork:
        # Make sure we always have separate networks for features extractors etc
        net_args = self._update_features_extractor(self.net_args, features_extractor=None)
        return ImplicitQuantileNetwork(**net_args).to(self.device)

    @property
    def output_layer(self) -> nn.Linear:
        """The linear layer of the online network that outputs one quantile per action."""
        return self.quantile_net.output_layer

    def forward(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, obs: PyTorchObs, deterministic: bool = True, cvar: float | th.Tensor = 1.0) -> th.Tensor:
        return self.quantile_net._predict(obs, deterministic=deterministic, cvar=cvar)

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
        cvar: float | np.ndarray = 1.0,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        Get the action from an observation, ranking actions by their CVaR at level ``cvar``.

        :param observation: the input observation (one, or a batch from a VecEnv)
        :param state: unused (no recurrent state), returned as given
        :param episode_start: unused
        :param deterministic: evenly spaced fractions if True (reproducible), random ones otherwise
        :param cvar: CVaR level in (0, 1]: one value, or one per observation of a batch (1 = risk-neutral)
        :return: the action(s) and the state
        """
        if self.training or self.quantile_net.training:  # switching modes walks every module: only when needed
            self.set_training_mode(False)
        if isinstance(observation, tuple) and len(observation) == 2 and isinstance(observation[1], dict):
            raise ValueError(
                "You have passed a tuple to the predict() function instead of a Numpy array or a Dict. "
                "You are probably mixing Gym API with SB3 VecEnv API: `obs, info = env.reset()` (Gym) "
                "vs `obs = vec_env.reset()` (SB3 VecEnv)."
            )
        levels = check_cvar(cvar)
        obs_tensor, vectorized_env = self.obs_to_tensor(observation)
        if levels.ndim == 0:
            cvar_value: float | th.Tensor = float(levels)
        else:
            n_observations = next(iter(obs_tensor.values())).shape[0] if isinstance(obs_tensor, dict) else obs_tensor.shape[0]
            if levels.size != n_observations:
                raise ValueError(
                    f"cvar has {levels.size} levels for {n_observations} observations; give one level, or one per observation"
                )
            cvar_value = th.as_tensor(levels.reshape(-1), dtype=th.float32, device=self.device)
        with th.no_grad():
            actions = self._predict(obs_tensor, deterministic=deterministic, cvar=cvar_value)
        actions = actions.cpu().numpy().reshape((-1, *self.action_space.shape))  # type: ignore[misc]
        if not vectorized_env:
            actions = actions.squeeze(axis=0)
        return actions, state  # type: ignore[return-value]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                n_cosines=self.net_args["n_cosines"],
                cosine_index_start=self.net_args["cosine_index_start"],
                n_policy_quantiles=self.net_args["n_policy_quantiles"],
                net_arch=self.net_arch,
                activation_fn=self.net_args["activation_fn"],
                lr_schedule=self._dummy_schedule,  # dummy lr schedule, not needed for loading policy alone
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
                features_extractor_class=self.features_extractor_class,
                features_extractor_kwargs=self.features_extractor_kwargs,
            )
        )
        return data

    def load_state_dict(self, state_dict: Any, strict: bool = True, assign: bool = False) -> Any:
        """``nn.Module.load_state_dict``; parameters saved by an MlpPolicy of an earlier release (issue 14: its
        ``net_arch`` came entirely after the state embedding, one layer more) raise a ``ValueError`` that says how to
        load them."""
        try:
            return super().load_state_dict(state_dict, strict=strict, assign=assign)
        except RuntimeError as error:
            extractor = self.quantile_net.features_extractor
            if not (isinstance(extractor, StateEmbeddingExtractor) and "hidden_net" in str(error)):
                raise
            old_layout = [self.net_arch[0], *self.net_arch]
            raise ValueError(
                f"the saved parameters do not fit this MlpPolicy network (net_arch={self.net_arch}). An MlpPolicy saved "
                "before issue 14 had all of net_arch after its state embedding of width net_arch[0]; load it with "
                f"custom_objects={{'policy_kwargs': {{'net_arch': {old_layout}}}}} (plus its other policy_kwargs). "
                f"{error}"
            ) from error

    def set_training_mode(self, mode: bool) -> None:
        """
        Put the policy in either training or evaluation mode (affects batch norm / dropout).

        :param mode: if true, set to training mode, else set to evaluation mode
        """
        # SB3 calls this before every rollout and every train(); walking every module each time costs more than an
        # action, so only a change of mode walks them.
        if self.training == mode and self.quantile_net.training == mode:
            return
        self.quantile_net.set_training_mode(mode)
        self.training = mode


MlpPolicy = IQNPolicy


class CnnPolicy(IQNPolicy):
    """
    Policy class for IQN when using images as input (NatureCNN features). Arguments as :class:`IQNPolicy`.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        n_cosines: int = 64,
        cosine_index_start: int = 0,
        n_policy_quantiles: int = 32,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = NatureCNN,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ):
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            n_cosines,
            cosine_index_start,
            n_policy_quantiles,
            net_arch,
            activation_fn,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
        )


class MultiInputPolicy(IQNPolicy):
    """
    Policy class for IQN when using dict observations as input (CombinedExtractor). Arguments as :class:`IQNPolicy`.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        n_cosines: int = 64,
        cosine_index_start: int = 0,
        n_policy_quantiles: int = 32,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ):
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            n_cosines,
            cosine_index_start,
            n_policy_quantiles,
            net_arch,
            activation_fn,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
        )


class NavigationPolicy(IQNPolicy):
    """
    The original IQN navigation network of Lin et al. (2023): :class:`~sb3_driqn.common.torch_layers.
    NavigationFeaturesExtractor` (velocity / goal / sonar encoders, 208 features), cosine embedding 64 -> 208,
    hidden layers 208 -> 64 -> 64 (ReLU) and the output layer 64 -> n_actions. Arguments as :class:`IQNPolicy`.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        n_cosines: int = 64,
        cosine_index_start: int = 0,
        n_policy_quantiles: int = 32,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = NavigationFeaturesExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ):
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            n_cosines,
            cosine_index_start,
            n_policy_quantiles,
            [64, 64] if net_arch is None else net_arch,
            activation_fn,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
        )


#: Keys of the original IQN state dict (Lin et al. 2023) and where each lives in an ImplicitQuantileNetwork
#: built with NavigationFeaturesExtractor and net_arch=[64, 64].
ORIGINAL_IQN_KEY_MAP = OrderedDict(
    [
        ("velocity_encoder", "features_extractor.velocity_encoder"),
        ("goal_encoder", "features_extractor.goal_encoder"),
        ("sensor_encoder", "features_extractor.sonar_encoder"),
        ("cos_embedding", "cosine_embedding.linear"),
        ("hidden_layer", "hidden_net.0"),
        ("hidden_layer_2", "hidden_net.2"),
        ("output_layer", "output_layer"),
    ]
)


def load_original_iqn_weights(
    policy: IQNPolicy, weights: str | os.PathLike | dict[str, th.Tensor], load_target: bool = True
) -> IQNPolicy:
    """
    Load the pretrained weights of the original IQN navigation agent (a torch state dict with the keys
    ``velocity_encoder``, ``goal_encoder``, ``sensor_encoder``, ``cos_embedding``, ``hidden_layer``,
    ``hidden_layer_2``, ``output_layer``) into a policy with the original architecture (``"NavigationPolicy"``).

    :param policy: an IQN policy built with ``NavigationFeaturesExtractor``, ``net_arch=[64, 64]``, 64 cosines
        starting at index 0 (all defaults of ``NavigationPolicy``)
    :param weights: path of the ``.pth`` file, or the state dict itself
    :param load_target: also copy the weights into the target network
    :return: the policy (modified in place)
    """
    if isinstance(weights, (str, os.PathLike)):
        state_dict = th.load(weights, map_location=policy.device, weights_only=True)
    else:
        state_dict = weights
    network = policy.quantile_net
    if not isinstance(network.features_extractor, NavigationFeaturesExtractor) or len(network.net_arch) != 2:
        raise ValueError(
            "load_original_iqn_weights needs the original architecture: use IQN('NavigationPolicy', env) "
            f"(got features extractor {type(network.features_extractor).__name__} and net_arch={network.net_arch})"
        )
    if network.cosine_index_start != 0:
        raise ValueError(
            f"the original network uses cosine indices 0..63, got cosine_index_start={network.cosine_index_start}"
        )
    expected = {f"{old}.{part}" for old in ORIGINAL_IQN_KEY_MAP for part in ("weight", "bias")}
    if set(state_dict) != expected:
        raise ValueError(
            f"not an original IQN state dict: missing keys {sorted(expected - set(state_dict))}, "
            f"unexpected keys {sorted(set(state_dict) - expected)}"
        )
    ours = network.state_dict()
    mapped = {}
    for old, new in ORIGINAL_IQN_KEY_MAP.items():
        for part in ("weight", "bias"):
            tensor = state_dict[f"{old}.{part}"]
            target_key = f"{new}.{part}"
            if ours[target_key].shape != tensor.shape:
                raise ValueError(
                    f"shape mismatch for {old}.{part}: the file has {tuple(tensor.shape)}, the policy has "
                    f"{tuple(ours[target_key].shape)} at {target_key}; build the policy with the original sizes"
                )
            mapped[target_key] = tensor
    network.load_state_dict(mapped, strict=True)
    if load_target:
        policy.quantile_net_target.load_state_dict(network.state_dict())
    return policy
