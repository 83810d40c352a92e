"""Implicit Quantile Network (IQN) as a Stable-Baselines3 off-policy algorithm, with CVaR risk-aware action selection.

Dabney, Ostrovski, Silver & Munos, "Implicit Quantile Networks for Distributional Reinforcement Learning" (ICML 2018),
as used for USV navigation by Lin, McConnell & Englot (IROS 2023). The arguments, the logging and save/load follow
sb3-contrib's ``QRDQN``; the specification is ``METHOD.md`` section 3.
"""

from __future__ import annotations

import json
import math
import os
import warnings
import zipfile
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, ReplayBufferSamples, Schedule
from stable_baselines3.common.utils import LinearSchedule, get_parameters_by_name, polyak_update

from sb3_driqn.common.guards import DEFAULT_MAX_CONSECUTIVE_NONFINITE, check_max_consecutive_nonfinite, guarded_gradient_check
from sb3_driqn.common.inferred_groups import observation_frames
from sb3_driqn.common.risk import adaptive_cvar, check_cvar, check_strategy, evenly_spaced_fractions, robust_adaptive_cvar
from sb3_driqn.common.torch_layers import NavigationFeaturesExtractor
from sb3_driqn.iqn.policies import (
    CnnPolicy,
    ImplicitQuantileNetwork,
    IQNPolicy,
    MlpPolicy,
    MultiInputPolicy,
    NavigationPolicy,
)

__all__ = ["IQN", "NEXT_ACTIONS", "check_training_schedule", "default_adam_eps", "quantile_huber_loss"]

#: How the target picks the next action (``IQN(next_action=...)``).
NEXT_ACTIONS = ("target", "online", "evenly_spaced")

SelfIQN = TypeVar("SelfIQN", bound="IQN")


def default_adam_eps(batch_size: int) -> float:
    """Adam's eps when ``policy_kwargs`` set none: ``0.01 / batch_size``, as sb3-contrib's QR-DQN (and Dopamine's IQN,
    0.01 / 32). torch's 1e-8 lets parameters with tiny, noisy gradients take full-size steps."""
    return 0.01 / batch_size


def quantile_huber_loss(
    current_quantiles: th.Tensor,
    target_quantiles: th.Tensor,
    fractions: th.Tensor,
    kappa: float = 1.0,
    reduction: str = "mean",
) -> th.Tensor:
    """
    Quantile Huber loss of IQN (Dabney et al. 2018, eq. 3) at the SAMPLED fractions of the current quantiles:

    ``delta_ij = target_j - current_i``, ``rho_ij = |tau_i - 1{delta_ij < 0}| * Huber_kappa(delta_ij) / kappa``,
    summed over i, averaged over j, then (``reduction="mean"``) over the batch. ``kappa = 0`` gives the plain
    quantile regression loss ``|tau_i - 1{delta_ij < 0}| * |delta_ij|``.

    :param current_quantiles: quantiles of the taken action at ``fractions``, shape (batch, N)
    :param target_quantiles: target quantiles (no gradient needed), shape (batch, N')
    :param fractions: the fractions tau_i of ``current_quantiles``, shape (batch, N)
    :param kappa: Huber threshold (>= 0)
    :param reduction: "mean" (a scalar) or "none" (the loss of each sample, shape (batch,))
    :return: the loss
    """
    if current_quantiles.ndim != 2 or target_quantiles.ndim != 2 or fractions.shape != current_quantiles.shape:
        raise ValueError(
            f"expected current_quantiles (batch, N), target_quantiles (batch, N') and fractions (batch, N); got "
            f"{tuple(current_quantiles.shape)}, {tuple(target_quantiles.shape)} and {tuple(fractions.shape)}"
        )
    if current_quantiles.shape[0] != target_quantiles.shape[0]:
        raise ValueError(
            f"batch sizes differ: current_quantiles {current_quantiles.shape[0]}, target_quantiles {target_quantiles.shape[0]}"
        )
    if not kappa >= 0:
        raise ValueError(f"kappa={kappa!r} must be >= 0 (0: plain quantile regression loss)")
    if reduction not in ("mean", "none"):
        raise ValueError(f"reduction={reduction!r}; allowed: 'mean', 'none'")
    batch_size, n_quantiles = current_quantiles.shape
    pair_shape = (batch_size, n_quantiles, target_quantiles.shape[1])  # (batch, N, N'): pairs (i, j)
    current_pairs = current_quantiles.unsqueeze(2).expand(pair_shape)
    target_pairs = target_quantiles.unsqueeze(1).expand(pair_shape)
    if kappa > 0:
        # Huber_kappa(delta_ij) = 0.5 delta^2 if |delta| <= kappa else kappa (|delta| - 0.5 kappa)
        huber = th.nn.functional.huber_loss(current_pairs, target_pairs, reduction="none", delta=kappa)
        if kappa != 1.0:
            huber = huber / kappa
    else:
        huber = (target_pairs - current_pairs).abs()
    # |tau_i - 1{delta_ij < 0}|: 1 - tau_i where target_j < current_i, tau_i elsewhere (tau in [0, 1])
    tau = fractions.unsqueeze(2)  # (batch, N, 1)
    quantile_weight = th.where(target_pairs.detach() < current_pairs.detach(), 1.0 - tau, tau)
    loss = quantile_weight * huber
    if reduction == "mean":
        # sum over i, mean over j and over the batch
        return loss.sum() / (batch_size * pair_shape[2])
    return loss.sum(dim=1).mean(dim=1)  # (batch,)


class IQN(OffPolicyAlgorithm):
    """
    Implicit Quantile Network (IQN)
    Paper: https://arxiv.org/abs/1806.06923
    The defaults are Stable-Baselines3 DQN's (``max_grad_norm=10`` included), for any Discrete task; the original
    navigation agent (Lin et al. 2023: ``learning_starts=10_000``, ``max_grad_norm=0.5``, ``NavigationPolicy``) is
    set in full by the packaged navigation hyperparameter files (``sb3_driqn/hyperparams/iqn.yml``).

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy, NavigationPolicy, ...)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: The learning rate, it can be a function of the current progress remaining (from 1 to 0)
    :param buffer_size: size of the replay buffer
    :param learning_starts: how many steps of the model to collect transitions for before learning starts
    :param batch_size: Minibatch size for each gradient update
    :param tau: the soft update coefficient ("Polyak update", between 0 and 1) default 1 for hard update
    :param gamma: the discount factor
    :param train_freq: Update the model every ``train_freq`` steps. Alternatively pass a tuple of frequency and unit
        like ``(5, "step")`` or ``(2, "episode")``.
    :param gradient_steps: How many gradient steps to do after each rollout. ``-1`` means as many gradient steps
        as steps done in the environment during the rollout.
    :param n_quantiles: number N of sampled fractions of the online network in the loss. The default 32 won a
        registered test against the paper's 8 on CartPole-v1 and Acrobot-v1 (``docs/iqn.md``, issue 14), at about
        twice the cost of a gradient step; the packaged navigation files keep the paper's 8
    :param n_target_quantiles: number N' of sampled fractions of the target network in the loss (default 32, as N)
    :param n_policy_quantiles: number K of fractions averaged to pick actions (and the next action of the target)
    :param n_cosines: number of cosine features embedding a fraction
    :param huber_kappa: threshold kappa of the quantile Huber loss (0: plain quantile regression loss)
    :param next_action: how the target picks the next action a*: ``"target"`` (the argmax of the target network's
        mean over K random fractions, as the paper and Dopamine do), ``"online"`` (the online network's, over its
        own K random fractions: double Q-learning, Dopamine's ``double_dqn``) or ``"evenly_spaced"`` (the target
        network's, over the K evenly spaced fractions that ``predict`` acts on); the quantiles of a* always come
        from the target network
    :param advantage_learning: alpha in [0, 1) of the advantage-learning operator (Bellemare et al. 2016): the
        target is lowered by ``alpha * (max_b Q(s, b) - Q(s, a))``, the target network's action gap of the taken
        action at the current state (means over the K evenly spaced fractions); 0 is IQN's target
    :param strategy: default risk strategy of ``predict``: "greedy" (CVaR level 1) or "adaptive" (level from the
        nearest sonar reflection, Lin et al. 2023)
    :param cvar: default fixed CVaR level in (0, 1] of ``predict``; ``None`` uses ``strategy``
    :param sonar_slice: where the sonar points are in the observation, for the adaptive strategy; ``None`` reads
        ``observation_channels["sonar"]`` from the environment if it has it, else ``slice(4, None)``
    :param sonar_range: sonar range in metres for the adaptive strategy; ``None`` reads ``sonar_range`` from the
        environment if it has it, else 10.0
    :param replay_buffer_class: Replay buffer class to use (for instance ``HerReplayBuffer``).
        If ``None``, it will be automatically selected.
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation.
    :param optimize_memory_usage: Enable a memory efficient variant of the replay buffer at a cost of more complexity.
    :param n_steps: When n_step > 1, uses n-step return (with the NStepReplayBuffer) when updating the Q-value network.
    :param target_update_interval: update the target network every ``target_update_interval`` environment steps.
    :param exploration_fraction: fraction of entire training period over which the exploration rate is reduced
    :param exploration_initial_eps: initial value of random action probability
    :param exploration_final_eps: final value of random action probability
    :param max_grad_norm: The maximum value for the gradient clipping (if None, no clipping)
    :param max_consecutive_nonfinite: a gradient step whose loss or gradient is NaN or infinite is skipped and
        counted (``n_skipped_steps``, logged as ``train/skipped_steps``); after this many in a row training stops
        with :class:`~sb3_driqn.common.guards.NonFiniteTrainingError` after a final checkpoint (``None``: never stop)
    :param stats_window_size: Window size for the rollout logging, specifying the number of episodes to average
        the reported success rate, mean episode length, and mean reward over
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation (``net_arch``,
        ``activation_fn``, ``features_extractor_class``, ``cosine_index_start``, ``optimizer_kwargs``, ...)
    :param verbose: the verbosity level: 0 no output, 1 info, 2 debug
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run.
        Setting it to auto, the code will be run on the GPU if possible.
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
        "NavigationPolicy": NavigationPolicy,
    }
    #: Marks models whose ``predict`` takes ``strategy=`` and ``cvar=`` (evaluation code checks it).
    supports_cvar: ClassVar[bool] = True
    # Linear schedule will be defined in `_setup_model()`
    exploration_schedule: Schedule
    quantile_net: ImplicitQuantileNetwork
    quantile_net_target: ImplicitQuantileNetwork
    policy: IQNPolicy

    def __init__(
        self,
        policy: str | type[IQNPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-4,
        buffer_size: int = 1_000_000,  # 1e6
        learning_starts: int = 100,
        batch_size: int = 32,
        tau: float = 1.0,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 4,
        gradient_steps: int = 1,
        n_quantiles: int = 32,
        n_target_quantiles: int = 32,
        n_policy_quantiles: int = 32,
        n_cosines: int = 64,
        huber_kappa: float = 1.0,
        next_action: str = "target",
        advantage_learning: float = 0.0,
        strategy: str = "greedy",
        cvar: float | None = None,
        sonar_slice: slice | None = None,
        sonar_range: float | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        target_update_interval: int = 10_000,
        exploration_fraction: float = 0.1,
        exploration_initial_eps: float = 1.0,
        exploration_final_eps: float = 0.05,
        max_grad_norm: float | None = 10.0,
        max_consecutive_nonfinite: int | None = DEFAULT_MAX_CONSECUTIVE_NONFINITE,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq,
            gradient_steps,
            action_noise=None,  # No action noise
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            supported_action_spaces=None,  # checked below, with a ValueError instead of SB3's assert
            support_multi_env=True,
        )
        if getattr(self, "action_space", None) is not None and not isinstance(self.action_space, spaces.Discrete):
            raise ValueError(
                f"{type(self).__name__} needs a Discrete action space (one quantile head per action); the environment "
                f"has {self.action_space}"
            )
        _check_off_policy_arguments(
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            target_update_interval=target_update_interval,
            exploration_fraction=exploration_fraction,
            exploration_initial_eps=exploration_initial_eps,
            exploration_final_eps=exploration_final_eps,
            max_grad_norm=max_grad_norm,
        )
        check_training_schedule(train_freq, gradient_steps)
        self._check_batch_fits_buffer(batch_size, buffer_size)
        # Work on a copy: the caller's dict is not ours to change.
        self.policy_kwargs = dict(self.policy_kwargs)
        _check_quantile_arguments(
            type(self).__name__,
            self.policy_kwargs,
            n_quantiles=n_quantiles,
            n_target_quantiles=n_target_quantiles,
            n_policy_quantiles=n_policy_quantiles,
            n_cosines=n_cosines,
            huber_kappa=huber_kappa,
            next_action=next_action,
            advantage_learning=advantage_learning,
        )

        self.n_quantiles = int(n_quantiles)
        self.n_target_quantiles = int(n_target_quantiles)
        self.n_policy_quantiles = int(n_policy_quantiles)
        self.n_cosines = int(n_cosines)
        self.huber_kappa = float(huber_kappa)
        self.next_action = next_action
        self.advantage_learning = float(advantage_learning)
        self.strategy = check_strategy(strategy)
        self.cvar = None if cvar is None else float(check_cvar(cvar))
        self.sonar_slice = sonar_slice if sonar_slice is not None else self._environment_attribute_sonar_slice()
        self.sonar_range = float(sonar_range) if sonar_range is not None else self._environment_attribute_sonar_range()
        self.exploration_initial_eps = exploration_initial_eps
        self.exploration_final_eps = exploration_final_eps
        self.exploration_fraction = exploration_fraction
        self.target_update_interval = target_update_interval
        # For updating the target network with multiple envs:
        self._n_calls = 0
        self.max_grad_norm = max_grad_norm
        # numerical guard (sb3_driqn.common.guards): skipped non-finite steps, the current streak, its limit
        self.max_consecutive_nonfinite = check_max_consecutive_nonfinite(max_consecutive_nonfinite)
        self.n_skipped_steps = 0
        self._consecutive_nonfinite_steps = 0
        # "epsilon" for the epsilon-greedy exploration
        self.exploration_rate = 0.0
        # Detached current quantiles (batch, N) of the last loss computation, for logging
        self._last_current_quantiles: th.Tensor | None = None

        if _init_setup_model:
            self._setup_model()

    def _check_batch_fits_buffer(self, batch_size: int, buffer_size: int) -> None:
        """A mini-batch larger than the replay buffer would repeat transitions in every gradient step: refused, as
        DRIQN refuses a group mini-batch larger than the buffer (DRIQN overrides this with its per-group check)."""
        if batch_size > buffer_size:
            raise ValueError(
                f"batch_size={batch_size!r} is larger than the replay buffer (buffer_size={buffer_size!r}): every "
                "mini-batch would repeat transitions; lower batch_size or raise buffer_size"
            )

    def _environment_attribute(self, name: str) -> Any:
        if self.env is None:
            return None
        # Ask first: a SubprocVecEnv worker dies on a get_attr of a missing attribute (VecEnv.has_attr: SB3 >= 2.6)
        has_attr = getattr(self.env, "has_attr", None)
        if has_attr is not None and not has_attr(name):
            return None
        try:
            return self.env.get_attr(name, indices=[0])[0]
        except AttributeError:
            return None

    def _environment_attribute_sonar_slice(self) -> slice:
        channels = self._environment_attribute("observation_channels")
        if isinstance(channels, dict) and isinstance(channels.get("sonar"), slice):
            return channels["sonar"]
        return slice(4, None)

    def _environment_attribute_sonar_range(self) -> float:
        sonar_range = self._environment_attribute("sonar_range")
        return float(sonar_range) if isinstance(sonar_range, (int, float)) else 10.0

    def _frames_from_environment(self) -> None:
        """Tell the navigation features extractor how many frames the environment's observations hold (an
        observation history: ``usv_nav.history.FrameHistory``, SB3's ``VecFrameStack``) when the caller did not:
        without it the extractor would read the stacked vector as one frame. Put into ``self.policy_kwargs``, so that
        the model is saved, and loads, with it."""
        frames = observation_frames(self.env) if self.env is not None else 1
        if frames <= 1:
            return
        policy_kwargs = dict(self.policy_kwargs or {})
        extractor = policy_kwargs.get("features_extractor_class")
        if extractor is None:
            navigation = isinstance(self.policy_class, type) and issubclass(self.policy_class, NavigationPolicy)
        else:
            navigation = isinstance(extractor, type) and issubclass(extractor, NavigationFeaturesExtractor)
        extractor_kwargs = dict(policy_kwargs.get("features_extractor_kwargs") or {})
        if navigation and "n_frames" not in extractor_kwargs:
            extractor_kwargs["n_frames"] = frames
            self.policy_kwargs = {**policy_kwargs, "features_extractor_kwargs": extractor_kwargs}

    def _setup_model(self) -> None:
        self._frames_from_environment()
        # The policy gets IQN's n_cosines and n_policy_quantiles; self.policy_kwargs (saved, and compared by load)
        # stays the dict the user passed.
        user_policy_kwargs = self.policy_kwargs
        self.policy_kwargs = {**user_policy_kwargs, "n_cosines": self.n_cosines, "n_policy_quantiles": self.n_policy_quantiles}
        if self.policy_kwargs.get("optimizer_class", th.optim.Adam) is th.optim.Adam:
            # Adam's eps of sb3-contrib's QR-DQN and of Dopamine's IQN, 0.01 / batch size (the QR-DQN paper's
            # 0.01 / 32), unless the caller set one. A loaded model's optimizer state restores the eps it was saved with.
            optimizer_kwargs = dict(self.policy_kwargs.get("optimizer_kwargs") or {})
            optimizer_kwargs.setdefault("eps", default_adam_eps(self.batch_size))
            self.policy_kwargs["optimizer_kwargs"] = optimizer_kwargs
        try:
            super()._setup_model()
        finally:
            self.policy_kwargs = user_policy_kwargs
        self._create_aliases()
        # Copy running stats, see https://github.com/DLR-RM/stable-baselines3/issues/996
        self.batch_norm_stats = get_parameters_by_name(self.quantile_net, ["running_"])
        self.batch_norm_stats_target = get_parameters_by_name(self.quantile_net_target, ["running_"])
        self.exploration_schedule = LinearSchedule(
            self.exploration_initial_eps, self.exploration_final_eps, self.exploration_fraction
        )

        if self.n_envs > 1:
            if self.n_envs > self.target_update_interval:
                warnings.warn(
                    "The number of environments used is greater than the target network "
                    f"update interval ({self.n_envs} > {self.target_update_interval}), "
                    "therefore the target network will be updated after each call to env.step() "
                    f"which corresponds to {self.n_envs} steps.",
                    stacklevel=2,
                )

    def _create_aliases(self) -> None:
        self.quantile_net = self.policy.quantile_net
        self.quantile_net_target = self.policy.quantile_net_target

    def _on_step(self) -> None:
        """
        Update the exploration rate and target network if needed.
        This method is called in ``collect_rollouts()`` after each step in the environment.
        """
        self._n_calls += 1
        # Each call to step() gives n_envs transitions: update whenever the environment-step count passes a multiple
        # of target_update_interval (with one environment: every target_update_interval calls, as SB3's DQN; SB3's
        # target_update_interval // n_envs calls would drift when n_envs does not divide it)
        steps = self._n_calls * self.n_envs
        if steps // self.target_update_interval > (steps - self.n_envs) // self.target_update_interval:
            polyak_update(self.quantile_net.parameters(), self.quantile_net_target.parameters(), self.tau)
            # Copy running stats, see https://github.com/DLR-RM/stable-baselines3/issues/996
            polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

        self.exploration_rate = self.exploration_schedule(self._current_progress_remaining)
        self.logger.record("rollout/exploration_rate", self.exploration_rate)

    def _compute_quantile_loss(self, replay_data: ReplayBufferSamples, reduction: str = "mean") -> th.Tensor:
        """
        The IQN loss of one mini-batch: target quantiles (no gradient), current quantiles, quantile Huber loss.

        Random numbers: one ``th.rand(batch, N + K + N')`` call (torch's generator) whose columns are, in that
        order, the N online fractions, the K fractions that pick the next action, and the N' target fractions.
        After the call, ``self._last_current_quantiles`` holds the detached current quantiles (batch, N).

        :param replay_data: a mini-batch from the replay buffer (``discounts`` of n-step buffers are used)
        :param reduction: "mean" for the scalar loss, "none" for the loss of each sample (shape (batch,))
        :return: the loss
        """
        if reduction not in ("mean", "none"):
            raise ValueError(f"reduction={reduction!r}; allowed: 'mean', 'none'")
        batch_size = replay_data.rewards.shape[0]
        n_quantiles, n_policy_quantiles = self.n_quantiles, self.n_policy_quantiles
        n_target_quantiles = self.n_target_quantiles
        # For n-step replay, discount factor is gamma**n_steps (when no early termination)
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        fractions = th.rand(batch_size, n_quantiles + n_policy_quantiles + n_target_quantiles, device=self.device)
        current_fractions = fractions[:, :n_quantiles]
        next_fractions = fractions[:, n_quantiles:]  # K policy fractions, then N' target fractions

        with th.no_grad():
            next_features = self.quantile_net_target.extract_features(
                replay_data.next_observations, self.quantile_net_target.features_extractor
            )
            if self.next_action == "target":
                # One pass of the target network for both sets of fractions: (batch, K + N', n_actions)
                next_quantiles = self.quantile_net_target.quantiles_from_features(next_features, next_fractions)
                # a* = argmax_a of the mean over the K fractions
                next_actions = next_quantiles[:, :n_policy_quantiles].mean(dim=1).argmax(dim=1)  # (batch,)
                next_quantiles = next_quantiles[:, n_policy_quantiles:]  # (batch, N', n_actions)
            else:
                next_quantiles = self.quantile_net_target.quantiles_from_features(
                    next_features, next_fractions[:, n_policy_quantiles:]
                )
                next_actions = self._next_actions(replay_data.next_observations, next_features, next_fractions)
            next_actions = next_actions.view(batch_size, 1, 1).expand(batch_size, n_target_quantiles, 1)
            next_quantiles = next_quantiles.gather(dim=2, index=next_actions).squeeze(dim=2)
            # TD target, (batch, N'); dones exclude timeouts (handled by the replay buffer)
            target_quantiles = replay_data.rewards + (1 - replay_data.dones) * discounts * next_quantiles
            if self.advantage_learning > 0:
                # advantage learning: T_AL Z(s, a) = T Z(s, a) - alpha (V(s) - Q(s, a)), with the target network
                values = self.quantile_net_target.q_values(replay_data.observations)  # (batch, n_actions)
                taken = values.gather(dim=1, index=replay_data.actions.long().view(batch_size, 1))  # (batch, 1)
                target_quantiles = target_quantiles - self.advantage_learning * (
                    values.max(dim=1, keepdim=True).values - taken
                )

        current_quantiles = self.quantile_net(replay_data.observations, current_fractions)  # (batch, N, n_actions)
        actions = replay_data.actions.long().view(batch_size, 1, 1).expand(batch_size, n_quantiles, 1)
        current_quantiles = current_quantiles.gather(dim=2, index=actions).squeeze(dim=2)  # (batch, N)
        self._last_current_quantiles = current_quantiles.detach()

        return quantile_huber_loss(current_quantiles, target_quantiles, current_fractions, self.huber_kappa, reduction)

    def _next_actions(self, next_observations: Any, next_features: th.Tensor, next_fractions: th.Tensor) -> th.Tensor:
        """a* for ``next_action="online"`` (the online network at the K random fractions of ``next_fractions``) or
        ``"evenly_spaced"`` (the target network at the K evenly spaced fractions), shape (batch,)."""
        batch_size, n_policy_quantiles = next_features.shape[0], self.n_policy_quantiles
        if self.next_action == "online":
            network = self.quantile_net
            features = network.extract_features(next_observations, network.features_extractor)
            fractions = next_fractions[:, :n_policy_quantiles]
        else:
            network, features = self.quantile_net_target, next_features
            fractions = evenly_spaced_fractions(n_policy_quantiles, batch_size, device=self.device)
        return network.quantiles_from_features(features, fractions).mean(dim=1).argmax(dim=1)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        # Switch to train mode (this affects batch norm / dropout)
        self.policy.set_training_mode(True)
        # Update learning rate according to schedule
        self._update_learning_rate(self.policy.optimizer)

        losses, current_quantiles, gradient_norms = [], [], []
        parameters = list(self.policy.parameters())
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            loss = self._compute_quantile_loss(replay_data)

            self.policy.optimizer.zero_grad()
            loss.backward()
            # Clip as before; a NaN or infinite loss or gradient skips the step (counted, see common.guards)
            if not guarded_gradient_check(self, parameters, self.max_grad_norm, loss=loss, optimizer=self.policy.optimizer):
                continue
            self.policy.optimizer.step()

            losses.append(loss.detach())
            current_quantiles.append(self._last_current_quantiles)
            gradient_norms.append(self._last_gradient_norm)

        # Increase update counter
        self._n_updates += gradient_steps

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/skipped_steps", self.n_skipped_steps)
        if not losses:  # every step of this call was skipped
            return
        quantiles = th.stack(current_quantiles)  # (gradient_steps, batch, N)
        self.logger.record("train/loss", th.stack(losses).mean().item())
        # the total gradient norm before clipping (max_grad_norm clips it)
        self.logger.record("train/grad_norm", th.stack(gradient_norms).mean().item())
        self.logger.record("train/quantile_mean", quantiles.mean().item())
        # spread: standard deviation over the N fractions, averaged over samples and steps
        self.logger.record("train/quantile_std", quantiles.std(dim=2).mean().item() if quantiles.shape[2] > 1 else 0.0)

    def risk_level(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        strategy: str | None = None,
        cvar: float | np.ndarray | None = None,
    ) -> float | np.ndarray:
        """
        The CVaR level ``predict`` uses: ``cvar`` if given, else that of ``strategy`` if given, else the model's
        default (``self.cvar`` if set, else ``self.strategy``).

        :param observation: the observation(s) passed to ``predict``
        :param strategy: "greedy" (1.0), "adaptive" (``adaptive_cvar`` of the observation) or "adaptive_robust"
            (``robust_adaptive_cvar`` of the observation)
        :param cvar: a fixed level in (0, 1], or one per observation
        :return: one level, or one per observation
        """
        if cvar is not None:
            return check_cvar(cvar)
        if strategy is None:
            if self.cvar is not None:
                return self.cvar
            strategy = self.strategy
        if check_strategy(strategy) == "greedy":
            return 1.0
        if isinstance(observation, dict):
            raise ValueError(f"strategy={strategy!r} needs flat observations with sonar points; got a dict observation")
        if strategy == "adaptive_robust":
            return robust_adaptive_cvar(observation, sonar_slice=self.sonar_slice, sonar_range=self.sonar_range)
        return adaptive_cvar(observation, sonar_slice=self.sonar_slice, sonar_range=self.sonar_range)

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
        *,
        strategy: str | None = None,
        cvar: float | np.ndarray | None = None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        Get the action from an observation: epsilon-greedy unless ``deterministic``, then the action with the best
        mean over CVaR-distorted fractions (evenly spaced if ``deterministic``, random otherwise).

        :param observation: the input observation
        :param state: unused (no recurrent state), returned as given
        :param episode_start: unused
        :param deterministic: no exploration and evenly spaced fractions (k + 0.5) / K (reproducible) if True
        :param strategy: "greedy" (CVaR level 1) or "adaptive" (level from the nearest sonar reflection);
            ``None``: the model's default
        :param cvar: a fixed CVaR level in (0, 1] (or one per observation); overrides ``strategy``
        :return: the model's action and the next hidden state (used in recurrent policies)
        """
        level = self.risk_level(observation, strategy=strategy, cvar=cvar)
        n_batch = self._batch_size_of(observation)
        if not deterministic and n_batch > 1:
            return self._explore_each(observation, state, episode_start, level, n_batch), state
        if not deterministic and np.random.rand() < self.exploration_rate:
            if n_batch:
                action = np.array([self.action_space.sample() for _ in range(n_batch)])
            else:
                action = np.array(self.action_space.sample())
        else:
            action, state = self.policy.predict(observation, state, episode_start, deterministic, cvar=level)
        return action, state

    def _batch_size_of(self, observation: np.ndarray | dict[str, np.ndarray]) -> int:
        """The number of observations in a batch (the training environments side by side); 0 for one observation."""
        if not self.policy.is_vectorized_observation(observation):
            return 0
        if isinstance(observation, dict):
            return int(observation[next(iter(observation.keys()))].shape[0])
        return int(observation.shape[0])

    def _explore_each(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None,
        episode_start: np.ndarray | None,
        level: float | np.ndarray,
        n_batch: int,
    ) -> np.ndarray:
        """Epsilon-greedy for a batch of observations, one coin per observation: each environment of several
        explores as one environment alone does (SB3's DQN tosses one coin for the whole batch). One batched forward
        pass for the greedy ones (none when every coin says explore)."""
        explore = np.random.rand(n_batch) < self.exploration_rate
        if explore.all():
            return np.array([self.action_space.sample() for _ in range(n_batch)])
        action, _ = self.policy.predict(observation, state, episode_start, False, cvar=level)
        action = np.array(action, copy=True)
        for index in np.flatnonzero(explore):
            action[index] = self.action_space.sample()
        return action

    def learn(
        self: SelfIQN,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "IQN",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfIQN:
        # SB3 trains only once num_timesteps > learning_starts: say so when this call never gets there
        end = int(total_timesteps) + (0 if reset_num_timesteps else int(self.num_timesteps))
        if end <= self.learning_starts:
            warnings.warn(
                f"{type(self).__name__}.learn: the run ends at {end} steps, not past learning_starts="
                f"{self.learning_starts}: no gradient step will be made (the network keeps its initial weights); "
                "train longer or lower learning_starts",
                UserWarning,
                stacklevel=2,
            )
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfIQN],
        path: str | os.PathLike | Any,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfIQN:
        """Load a model saved by ``save`` (SB3's ``load``, after checking that the file holds a model of this class).

        ``policy_kwargs``, if given, must equal the stored ones, as in SB3; ``n_cosines`` and ``n_policy_quantiles``
        count as equal when absent on one side and equal to the model's arguments on the other (older saved models, the
        shipped ones among them, hold them in their stored ``policy_kwargs``).

        :raises FileNotFoundError: no such file
        :raises ValueError: not a Stable-Baselines3 model file (truncated, damaged, another format), a model of
            another algorithm, or ``policy_kwargs`` other than the stored ones
        """
        if isinstance(path, str | os.PathLike):
            path = _check_model_file(Path(path), cls)
        specified_policy_kwargs = kwargs.pop("policy_kwargs", None)
        model = super().load(
            path,
            env=env,
            device=device,
            custom_objects=custom_objects,
            print_system_info=print_system_info,
            force_reset=force_reset,
            **kwargs,
        )
        if specified_policy_kwargs is None:
            return model
        if model._without_own_arguments(specified_policy_kwargs) != model._without_own_arguments(model.policy_kwargs):
            raise ValueError(
                "The specified policy kwargs do not equal the stored policy kwargs. "
                f"Stored kwargs: {model.policy_kwargs}, specified kwargs: {specified_policy_kwargs}"
            )
        return model

    def _without_own_arguments(self, policy_kwargs: dict[str, Any]) -> dict[str, Any]:
        """``policy_kwargs`` less the entries that repeat this model's ``n_cosines`` and ``n_policy_quantiles``."""
        return {
            key: value
            for key, value in policy_kwargs.items()
            if not (key in ("n_cosines", "n_policy_quantiles") and value == getattr(self, key))
        }

    def _excluded_save_params(self) -> list[str]:
        return super()._excluded_save_params() + [
            "quantile_net",
            "quantile_net_target",
            "_last_current_quantiles",
            "_last_gradient_norm",
        ]  # noqa: RUF005

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "policy.optimizer"]
        return state_dicts, []


def _check_quantile_arguments(
    algorithm: str,
    policy_kwargs: dict[str, Any],
    *,
    n_quantiles: Any,
    n_target_quantiles: Any,
    n_policy_quantiles: Any,
    n_cosines: Any,
    huber_kappa: Any,
    next_action: Any,
    advantage_learning: Any,
) -> None:
    """IQN's own arguments, checked at the boundary (``ValueError`` naming the argument and what is allowed)."""
    for name, value in (
        ("n_quantiles", n_quantiles),
        ("n_target_quantiles", n_target_quantiles),
        ("n_policy_quantiles", n_policy_quantiles),
        ("n_cosines", n_cosines),
    ):
        if not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name}={value!r} must be a positive integer")
    if not huber_kappa >= 0:
        raise ValueError(f"huber_kappa={huber_kappa!r} must be >= 0 (0: plain quantile regression loss)")
    if next_action not in NEXT_ACTIONS:
        raise ValueError(f"next_action={next_action!r}; allowed: {', '.join(repr(name) for name in NEXT_ACTIONS)}")
    if isinstance(advantage_learning, bool) or not (
        isinstance(advantage_learning, int | float | np.floating) and 0 <= advantage_learning < 1
    ):
        raise ValueError(f"advantage_learning={advantage_learning!r} must be a number in [0, 1) (0: IQN's target)")
    for name in ("n_quantiles", "n_target_quantiles"):
        if name in policy_kwargs:  # QR-DQN takes n_quantiles in policy_kwargs; IQN's loss, not its policy, uses it
            raise ValueError(
                f"policy_kwargs[{name!r}]: {name} is an argument of {algorithm} itself, not of its policy "
                f"(QR-DQN's n_quantiles lives in policy_kwargs); pass {algorithm}(..., {name}="
                f"{policy_kwargs[name]!r})"
            )
    for name, value in (("n_cosines", n_cosines), ("n_policy_quantiles", n_policy_quantiles)):
        if name in policy_kwargs and policy_kwargs[name] != value:
            raise ValueError(
                f"policy_kwargs[{name!r}]={policy_kwargs[name]!r} contradicts {name}={value!r}; pass {name} to IQN only"
            )


#: The units of a ``train_freq`` pair, as SB3's ``TrainFrequencyUnit``.
STEP_UNITS = ("step", "episode")


def check_training_schedule(train_freq: Any, gradient_steps: Any) -> None:
    """``ValueError`` for a ``train_freq`` or ``gradient_steps`` that SB3 would take (and fail on with an
    ``AssertionError`` in ``learn``), and a warning for ``gradient_steps=0``, which trains nothing.

    :param train_freq: environment steps (or episodes) between training rounds: a positive integer, or a pair
        ``(n, "step")`` / ``(n, "episode")`` with ``n >= 1``
    :param gradient_steps: gradient steps per training round: an integer ``>= 0``, or ``-1`` (as many as the
        environment steps collected in the round)
    """
    if not isinstance(train_freq, list | tuple):
        frequency, unit = train_freq, "step"
    elif len(train_freq) == 2:
        frequency, unit = train_freq
    else:
        frequency, unit = None, None
    if isinstance(frequency, bool) or not isinstance(frequency, int | np.integer) or frequency < 1 or unit not in STEP_UNITS:
        raise ValueError(
            f"train_freq={train_freq!r} must be a positive integer (environment steps between training rounds) or a "
            "pair (n, 'step') or (n, 'episode') with n >= 1"
        )
    if isinstance(gradient_steps, bool) or not isinstance(gradient_steps, int | np.integer) or gradient_steps < -1:
        raise ValueError(
            f"gradient_steps={gradient_steps!r} must be an integer >= 0, or -1 (as many gradient steps as environment "
            "steps collected in the training round)"
        )
    if gradient_steps == 0:
        warnings.warn(
            "gradient_steps=0: no gradient step will be made, the model stays untrained; use a positive number of "
            "gradient steps per training round, or -1 (as many as the environment steps collected)",
            UserWarning,
            stacklevel=3,
        )


def _check_off_policy_arguments(**arguments: Any) -> None:
    """``ValueError`` for the SB3 arguments that SB3 takes without a check (or checks with an ``assert``)."""

    def number(name: str) -> float:
        value = arguments[name]
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float | np.integer | np.floating)
            or not math.isfinite(value)
        ):
            raise ValueError(f"{name}={value!r} must be a finite number")
        return float(value)

    learning_rate = arguments["learning_rate"]
    if not callable(learning_rate) and (isinstance(learning_rate, str) or number("learning_rate") < 0):
        raise ValueError(
            f"learning_rate={learning_rate!r} must be a number >= 0 or a schedule (a function of the progress "
            "remaining, 1 -> 0)"
        )
    for name, minimum in (("buffer_size", 1), ("learning_starts", 0), ("batch_size", 1), ("target_update_interval", 1)):
        value = arguments[name]
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
            raise ValueError(f"{name}={value!r} must be an integer >= {minimum}")
    for name in ("tau", "gamma", "exploration_fraction", "exploration_initial_eps", "exploration_final_eps"):
        if not 0.0 <= number(name) <= 1.0:
            raise ValueError(f"{name}={arguments[name]!r} must be in [0, 1]")
    max_grad_norm = arguments["max_grad_norm"]
    if max_grad_norm is not None and not number("max_grad_norm") > 0:
        raise ValueError(f"max_grad_norm={max_grad_norm!r} must be a number > 0 or None (no clipping)")


def read_model_data(path: Path) -> Any:
    """The ``data`` entry (JSON: class parameters and constructor arguments) of the SB3 model file ``path``.

    :raises ValueError: ``path`` is not a readable zip archive, has no ``data`` entry, or that entry is not JSON (the
        message says which, and that the file may be truncated or damaged)
    """
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except KeyError:
        problem = "the zip archive has no 'data' entry"
    except ValueError:
        problem = "its 'data' entry is not JSON"
    except (zipfile.BadZipFile, OSError) as error:
        problem = f"not a readable zip archive: {error}"
    else:
        problem = ""
    if problem:
        raise ValueError(f"{path} is not a Stable-Baselines3 model file ({problem}); it may be truncated or damaged")
    return data


def _check_model_file(path: Path, cls: type) -> Path:
    """The path SB3 will read (it adds ``.zip``), after checking that it holds a model ``cls`` can load."""
    if not path.is_file() and path.suffix != ".zip" and path.with_name(path.name + ".zip").is_file():
        path = path.with_name(path.name + ".zip")
    if not path.is_file():
        raise FileNotFoundError(f"model file {path} does not exist")
    data = read_model_data(path)
    saved_as_driqn = "qp_backend" in data or "substitution" in data
    if "n_cosines" not in data:
        policy = data.get("policy_class", {}).get("__module__", "unknown") if isinstance(data, dict) else "unknown"
        raise ValueError(
            f"{path} holds a model of another algorithm (policy from {policy}), not an IQN or DRIQN model; load it "
            "with the class that saved it"
        )
    wants_driqn = any(base.__name__ == "DRIQN" for base in cls.__mro__)
    if saved_as_driqn != wants_driqn:
        saved, other = ("a DRIQN", "an IQN") if saved_as_driqn else ("an IQN", "a DRIQN")
        raise ValueError(f"{path} holds {saved} model, not {other} one; load it with {saved.split()[1]}.load")
    return path
