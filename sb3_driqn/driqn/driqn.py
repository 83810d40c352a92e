"""DRIQN: IQN whose output layer follows the distributionally robust direction over noise groups.

The replay buffer is partitioned by noise group (:class:`~sb3_driqn.common.buffers.GroupedReplayBuffer`). At
every gradient step DRIQN samples one mini-batch per non-empty group, computes the IQN loss f_j of each group
and the gradients G (J x d) of those losses with respect to the output layer's parameters, solves the dual
quadratic program ``min_{lambda in simplex} 1/2 eta lambda^T G G^T lambda - lambda^T f``
(:mod:`sb3_driqn.common.qp`), and substitutes ``eta * G^T lambda`` for the output layer's gradient. The other
layers follow the gradient of ``sum_j lambda_j f_j`` (or of the plain mean loss), times a shrink factor, with
their own learning-rate schedule. ``substitution="whole_network"`` (DRIQN-W) takes G over all parameters.
The specification is ``METHOD.md`` section 4. ``group_weights="online"`` is not DRIQN but an alternative to it on the
same grouped batches and per-group losses: Sagawa et al.'s (2020) online group DRO weights
(:mod:`sb3_driqn.common.group_dro`), no QP, every parameter trained on ``sum_j q_j f_j``.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import FloatSchedule, LinearSchedule
from torch import nn

from sb3_driqn.common.buffers import GroupedDictReplayBuffer, GroupedReplayBuffer
from sb3_driqn.common.group_dro import OnlineGroupWeightsStep, initial_log_weights, online_group_weights_step
from sb3_driqn.common.grouping import EpisodeGrouper
from sb3_driqn.common.guards import guarded_gradient_check, record_nonfinite_step
from sb3_driqn.common.inferred_groups import InferredGroupReplayBuffer, observation_frames
from sb3_driqn.common.qp import QP_BACKENDS, SimplexQPResult, SimplexQPSolver
from sb3_driqn.driqn.substitution import (
    LayerRecord,
    assign_flat_gradient,
    capture_layer_io,
    check_step_size_optimizer,
    cut_dropped_group_rows,
    linear_group_gradients,
    optimizer_step_sizes,
    parameter_group_gradients,
)
from sb3_driqn.iqn import IQN
from sb3_driqn.iqn.policies import IQNPolicy, optimizer_options

__all__ = [
    "AUTO_ETA",
    "BODY_LOSSES",
    "DRIQN",
    "GROUPING_MODES",
    "GROUP_BATCH_SPLIT",
    "GROUP_WEIGHTS",
    "NO_SUBSTITUTION",
    "ONLINE_GROUP_WEIGHTS",
    "QP_ONLY_CONTROL",
    "SUBSTITUTIONS",
    "default_body_learning_rate",
    "resolve_grouping",
]

SelfDRIQN = TypeVar("SelfDRIQN", bound="DRIQN")

#: ``substitution`` value with no QP and no substitution: the plain gradient of the mean loss over the per-group batch.
NO_SUBSTITUTION = "none"
SUBSTITUTIONS = ("output_layer", "whole_network", NO_SUBSTITUTION)
BODY_LOSSES = ("weighted", "mean")
#: ``qp_eta`` value that ties eta to the optimizer's real step.
AUTO_ETA = "auto"
#: ``group_weights`` values: ``"qp"``, DRIQN's weights from the dual QP (the default), or ``"online"``, Sagawa et al.'s
#: (2020) online group DRO weights (:mod:`sb3_driqn.common.group_dro`; no QP, no substitution).
QP_GROUP_WEIGHTS = "qp"
ONLINE_GROUP_WEIGHTS = "online"
GROUP_WEIGHTS = (QP_GROUP_WEIGHTS, ONLINE_GROUP_WEIGHTS)
#: ``group_weights_step_size`` by default: eta_q of Sagawa et al.'s released code.
DEFAULT_GROUP_WEIGHTS_STEP_SIZE = 0.01
#: The arguments that only shape the QP step or the substitution, at the defaults ``group_weights="online"`` needs:
#: with them, DRIQN's update for fixed weights q is the gradient of ``sum_j q_j f_j`` over every parameter.
_ONLINE_NEEDS_DEFAULTS = {"substitution": "output_layer", "body_loss": "weighted", "body_grad_scale": 1.0, "qp_eta": 1.0}
#: ``group_batch_size`` value that splits ``batch_size`` over the groups.
GROUP_BATCH_SPLIT = "split"
#: ``body_learning_rate`` value that makes the body follow the output layer's ``learning_rate`` schedule (the
#: default: ``DRIQN(learning_rate=x)`` trains the whole network at ``x``, as ``QRDQN(learning_rate=x)`` does).
SAME_AS_LEARNING_RATE = "learning_rate"
#: ``body_learning_rate`` value for the paper's schedule of the body: linear from 1e-4 to 1e-6 over training
#: (:func:`default_body_learning_rate`); the navigation hyperparameter files set it. ``None`` means the same, for
#: models saved before 0.2.0, whose default it was.
PAPER_BODY_DECAY = "paper_decay"
BODY_LEARNING_RATE_NAMES = (SAME_AS_LEARNING_RATE, PAPER_BODY_DECAY)
#: ``grouping`` by name (the CLI's ``--grouping``, a hyperparameter file's ``grouping:``): ``"labels"`` reads each
#: step's group from ``info[group_key]`` (the same as ``None``); ``"auto"`` infers the groups from the episodes'
#: observations, their number chosen by BIC (``EpisodeGrouper()``). A positive integer N infers N groups.
GROUPING_LABELS = "labels"
GROUPING_AUTO = "auto"
GROUPING_MODES = (GROUPING_LABELS, GROUPING_AUTO)


#: The arguments that make DRIQN the ``driqn-qp-only`` control: IQN's body learning rate and IQN's number of
#: transitions per step (``batch_size`` split over the groups), so that the QP is its only difference from IQN.
QP_ONLY_CONTROL: dict[str, Any] = {"body_learning_rate": SAME_AS_LEARNING_RATE, "group_batch_size": GROUP_BATCH_SPLIT}


class _StepDiagnostics:
    """Per-step diagnostics of the QP, summed since the last logger dump (so that every mean covers the same steps).

    Per step: lambda of every group (0 for a group not sampled), the entropy and the largest entry of lambda,
    whether that entry is >= 0.9, the loss term's share of the QP objective at the solution
    ``|lambda^T (f - mean f)| / (|lambda^T (f - mean f)| + 1/2 eta lambda^T G G^T lambda)`` (0: the minimum-norm
    point, 1: the losses decide), the mean cosine between the group gradients, eta, and the highest-loss group
    with the weight it got.
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.steps = 0
        self.lambda_sums = np.zeros(0)
        self.sums: dict[str, float] = defaultdict(float)
        self.counts: dict[str, int] = defaultdict(int)
        self.highest_loss_groups: list[int] = []

    def _add(self, key: str, value: float) -> None:
        if np.isfinite(value):
            self.sums[key] += value
            self.counts[key] += 1

    def add(self, group_ids: list[int], weights: np.ndarray, losses: np.ndarray, gram: np.ndarray | None, eta: float) -> None:
        """One step: the groups sampled, lambda, their losses, ``P = G G^T`` of the QP (``None`` without a QP) and
        eta."""
        self.steps += 1
        if len(self.lambda_sums) <= max(group_ids):
            self.lambda_sums = np.concatenate([self.lambda_sums, np.zeros(max(group_ids) + 1 - len(self.lambda_sums))])
        self.lambda_sums[group_ids] += weights
        positive = weights[weights > 0]
        largest = float(weights.max())
        self._add("lambda_entropy", float(-(positive * np.log(positive)).sum()))
        self._add("lambda_max", largest)
        self._add("lambda_max_ge_0.9", float(largest >= 0.9))
        self._add("qp_eta", eta)
        valid = np.isfinite(losses)
        n_valid = int(valid.sum())
        if n_valid >= 2:
            highest = int(np.flatnonzero(valid)[np.argmax(losses[valid])])
            self.highest_loss_groups.append(group_ids[highest])
            self._add("highest_loss_group_weight", float(weights[highest]))
        if gram is None or gram.shape[0] < 2 or n_valid < 2:
            return
        if n_valid < len(valid):
            gram = gram[np.ix_(valid, valid)]
        used = weights[valid]
        centred = losses[valid] - losses[valid].mean()
        loss_term = abs(float(used @ centred))
        quadratic_term = 0.5 * eta * float(used @ gram @ used)
        if loss_term + quadratic_term > 0:
            self._add("qp_loss_share", loss_term / (loss_term + quadratic_term))
        norms = np.sqrt(np.clip(np.diag(gram), 0.0, None))
        rows, columns = np.triu_indices(len(norms), 1)
        paired = (norms[rows] > 0) & (norms[columns] > 0)
        if paired.any():
            rows, columns = rows[paired], columns[paired]
            self._add("group_grad_cosine", float(np.mean(gram[rows, columns] / (norms[rows] * norms[columns]))))

    def means(self, labels: list[int]) -> dict[str, float]:
        """The means since the last reset (empty before the first step), ``lambda_<k>`` for the group ``labels[k]``
        (:func:`dense_group_labels`)."""
        if self.steps == 0:
            return {}
        lambdas = np.zeros(max(max(labels, default=-1) + 1, len(self.lambda_sums)))
        lambdas[: len(self.lambda_sums)] = self.lambda_sums / self.steps
        result = {f"lambda_{index}": float(lambdas[label]) for index, label in enumerate(labels)}
        result |= {key: self.sums[key] / self.counts[key] for key in self.sums if self.counts[key]}
        if self.highest_loss_groups:  # the most frequent highest-loss group of the window, as its dense index
            highest = int(np.bincount(self.highest_loss_groups).argmax())
            result["highest_loss_group"] = labels.index(highest) if highest in labels else highest
        return result


def dense_group_labels(fixed_n_groups: int | None, buffer_n_groups: int, seen: set[int]) -> list[int]:
    """The group ids that the training log names, in the order of their columns (``train/lambda_<k>`` is the group
    ``labels[k]``): ``0..J-1`` with a fixed ``n_groups`` J; else the ids seen so far, sorted. With the ids
    ``0..J-1`` (every labelled env of usv_nav once each group has been seen) the column index is the id; sparse
    ids (1000, 1001, 1002) get the dense columns 0, 1, 2 instead of one column per id up to the largest, and
    DRIQN logs the map (``train/group_label_<k>``).

    :param fixed_n_groups: the buffer's fixed number of groups (``None``: grown on first sight)
    :param buffer_n_groups: the buffer's number of groups (the largest id seen plus one)
    :param seen: the ids seen so far (in the buffer or sampled)
    """
    if fixed_n_groups is not None:
        return list(range(int(fixed_n_groups)))
    labels = sorted(int(label) for label in seen if 0 <= label < buffer_n_groups)
    return labels if labels else list(range(buffer_n_groups))


def resolve_grouping(grouping: Any) -> EpisodeGrouper | None:
    """DRIQN's ``grouping`` argument as a grouper (``None``: labels from ``info``).

    :param grouping: ``None`` or ``"labels"`` (labels from ``info[group_key]``), ``"auto"`` (inferred groups, their
        number chosen by BIC), a positive integer N (N inferred groups), a dict of
        :class:`~sb3_driqn.common.grouping.EpisodeGrouper` arguments, or an ``EpisodeGrouper``
    :raises ValueError: any other value (naming the modes)
    """
    if grouping is None or grouping == GROUPING_LABELS:
        return None
    if grouping == GROUPING_AUTO:
        return EpisodeGrouper()
    if isinstance(grouping, int | np.integer) and not isinstance(grouping, bool):
        if grouping < 1:
            raise ValueError(f"grouping={grouping!r}: a number of inferred groups must be a positive integer")
        return EpisodeGrouper(n_groups=int(grouping))
    if isinstance(grouping, dict):  # keyword arguments (JSON- and YAML-friendly)
        return EpisodeGrouper(**grouping)
    if isinstance(grouping, EpisodeGrouper):
        return grouping
    raise ValueError(
        f"grouping={grouping!r} must be None (labels from info), an EpisodeGrouper or a dict of its arguments, "
        f"{GROUPING_LABELS!r} (the same as None), {GROUPING_AUTO!r} (groups inferred from the observations, their "
        "number chosen by BIC) or a positive integer (that many inferred groups)"
    )


def default_body_learning_rate() -> LinearSchedule:
    """The paper's schedule for the layers below the output layer: linear from 1e-4 to 1e-6 over training."""
    return LinearSchedule(1e-4, 1e-6, 1.0)


def _check_dro_arguments(
    *,
    n_groups: Any,
    group_batch_size: Any,
    qp_backend: Any,
    qp_eta: Any,
    substitution: Any,
    body_loss: Any,
    body_grad_scale: Any,
    body_learning_rate: Any,
    n_steps: Any,
    group_weights: Any = QP_GROUP_WEIGHTS,
    group_weights_step_size: Any = DEFAULT_GROUP_WEIGHTS_STEP_SIZE,
) -> None:
    """DRIQN's own arguments, checked at the boundary (``ValueError`` naming the argument and what is allowed)."""
    if n_groups is not None and not (isinstance(n_groups, int | np.integer) and n_groups >= 1):
        raise ValueError(f"n_groups={n_groups!r} must be None (grow on first sight) or a positive integer")
    if (
        group_batch_size is not None
        and group_batch_size != GROUP_BATCH_SPLIT
        and not (
            isinstance(group_batch_size, int | np.integer) and not isinstance(group_batch_size, bool) and group_batch_size >= 1
        )
    ):
        raise ValueError(
            f"group_batch_size={group_batch_size!r} must be None (batch_size per group), a positive integer, or "
            f"{GROUP_BATCH_SPLIT!r} (batch_size in all, split over the groups)"
        )
    if qp_backend not in QP_BACKENDS:
        raise ValueError(f"qp_backend={qp_backend!r} is not supported; choose one of {QP_BACKENDS}")
    if qp_eta != AUTO_ETA and not (
        isinstance(qp_eta, int | float) and not isinstance(qp_eta, bool) and np.isfinite(qp_eta) and qp_eta > 0
    ):
        raise ValueError(f"qp_eta={qp_eta!r} must be a finite number > 0 or {AUTO_ETA!r} (the optimizer's step)")
    if substitution not in SUBSTITUTIONS:
        raise ValueError(f"substitution={substitution!r} is not supported; choose one of {SUBSTITUTIONS}")
    if body_loss not in BODY_LOSSES:
        raise ValueError(f"body_loss={body_loss!r} is not supported; choose one of {BODY_LOSSES}")
    if not (isinstance(body_grad_scale, int | float) and np.isfinite(body_grad_scale) and body_grad_scale >= 0):
        raise ValueError(f"body_grad_scale={body_grad_scale!r} must be a finite number >= 0")
    if isinstance(body_learning_rate, str) and body_learning_rate not in BODY_LEARNING_RATE_NAMES:
        raise ValueError(
            f"body_learning_rate={body_learning_rate!r}: use a float, a schedule, {SAME_AS_LEARNING_RATE!r} (the "
            f"body follows learning_rate) or {PAPER_BODY_DECAY!r} (linear 1e-4 -> 1e-6, the paper's)"
        )
    if (
        body_learning_rate is not None
        and not isinstance(body_learning_rate, str | int | float)
        and not callable(body_learning_rate)
    ):
        raise ValueError(f"body_learning_rate={body_learning_rate!r} must be a float, a schedule, a string or None")
    if n_steps != 1:
        raise ValueError(
            f"n_steps={n_steps!r}: DRIQN samples per-group one-step transitions; n-step returns are not supported"
        )
    if not isinstance(group_weights, str) or group_weights not in GROUP_WEIGHTS:
        raise ValueError(
            f"group_weights={group_weights!r} is not supported; choose one of {GROUP_WEIGHTS} (the QP's weights, or "
            "Sagawa et al.'s online group DRO weights)"
        )
    step_size = group_weights_step_size
    if isinstance(step_size, bool) or not (isinstance(step_size, int | float) and np.isfinite(step_size) and step_size > 0):
        raise ValueError(
            f"group_weights_step_size={step_size!r} must be a finite number > 0 (eta_q of the online group weights; "
            f"Sagawa et al.'s default {DEFAULT_GROUP_WEIGHTS_STEP_SIZE})"
        )
    if group_weights == QP_GROUP_WEIGHTS and step_size != DEFAULT_GROUP_WEIGHTS_STEP_SIZE:
        raise ValueError(
            f"group_weights_step_size={step_size!r} is used only by group_weights='online' (here group_weights='qp', "
            "whose weights come from the QP); drop it or set group_weights='online'"
        )
    if group_weights == ONLINE_GROUP_WEIGHTS:
        given = {"substitution": substitution, "body_loss": body_loss, "body_grad_scale": body_grad_scale, "qp_eta": qp_eta}
        for name, default in _ONLINE_NEEDS_DEFAULTS.items():
            if given[name] != default:
                raise ValueError(
                    f"{name}={given[name]!r} contradicts group_weights='online' (no QP, no substitution: every "
                    f"parameter follows the gradient of sum_g q_g L_g); leave {name} at its default {default!r} or use "
                    "group_weights='qp'"
                )


class DRIQN(IQN):
    """
    Distributionally robust IQN (DRIQN): IQN with gradient substitution from the dual QP over noise groups.

    Takes every argument of :class:`~sb3_driqn.iqn.IQN` (same meaning, same defaults) plus the ones below.
    ``batch_size`` is the size of EACH group's mini-batch unless ``group_batch_size`` is given.

    :param policy: The policy model to use (MlpPolicy, NavigationPolicy, ...); it must expose ``output_layer``
        (an ``nn.Linear``), as :class:`~sb3_driqn.iqn.policies.IQNPolicy` does
    :param env: The environment to learn from; its ``info[group_key]`` labels each step's noise group
    :param group_key: the ``info`` key of the noise-group id (``usv_nav.noise.NoiseMixture`` sets ``"noise_group"``);
        with ``grouping``, the key of true labels recorded for diagnostics only (``None``: none)
    :param grouping: an :class:`~sb3_driqn.common.grouping.EpisodeGrouper`, a dict of its keyword arguments (``{}``:
        the defaults), ``"auto"`` (the defaults: the number of groups chosen by BIC) or a positive integer (that
        many groups): the groups are inferred from each finished episode's observations
        (:class:`~sb3_driqn.common.inferred_groups.InferredGroupReplayBuffer`), no label needed; ``None`` (default)
        or ``"labels"`` reads them from ``info[group_key]``
    :param n_groups: number of groups J if known (ids ``0..J-1``; others raise); ``None`` grows on first sight
    :param group_batch_size: transitions sampled from each non-empty group per gradient step (``None``: ``batch_size``);
        ``"split"``: ``batch_size`` transitions in all, split as evenly as possible over the non-empty groups (at
        least one each), so that a step sees as many transitions as an IQN step (the ``driqn-qp-only`` control)
    :param qp_backend: solver of the dual QP: ``"exact"`` (closed form for two groups, exact active set beyond;
        default: the same optimum as the interior-point backends to about 1e-7, at a fifteenth of cvxpy's time per
        solve for J = 2), ``"cvxpy"`` (cvxpy + Clarabel, the paper's tool) or ``"clarabel"`` (Clarabel's own API)
    :param qp_eta: the step scale eta of the dual QP (> 0; 1 in the paper); the output layer's gradient is
        ``eta * G^T lambda``. ``"auto"``: eta is, at every step, the optimizer's own step per unit gradient on the
        substituted parameters (:func:`~sb3_driqn.driqn.substitution.optimizer_step_sizes`: the learning rate for
        SGD; for Adam ``lr / (sqrt(v_hat) + eps)`` from its second-moment state, averaged with weights
        ``sum_j G_ji^2``), so that the QP's linearisation ``f_j + <g_j, delta>`` is taken at a step ``delta`` of
        the size the optimizer really takes; the gradient written is then ``G^T lambda`` (the optimizer applies
        the step itself). Supported with Adam, AdamW, SGD and RMSprop
    :param substitution: ``"output_layer"`` (DRIQN: G over the output layer), ``"whole_network"`` (DRIQN-W: G
        over every parameter of the online network) or ``"none"``: no QP and no substitution, every parameter
        takes the gradient of the plain mean loss over the per-group mini-batch (lambda is each group's share of
        the batch). With ``group_batch_size="split"`` this is IQN with group-balanced batches, the control that
        separates balanced sampling from the QP
    :param body_loss: gradient of the layers below the output layer: ``"weighted"`` (of ``sum_j lambda_j f_j``)
        or ``"mean"`` (of the plain mean loss over all sampled transitions); unused with ``"whole_network"``
    :param body_grad_scale: shrink factor (>= 0) applied to the body's gradient; unused with ``"whole_network"``
    :param group_weights: where the group weights come from: ``"qp"`` (DRIQN: lambda from the dual QP, the default)
        or ``"online"``, which is not DRIQN but Sagawa et al.'s (2020) online group DRO (their Algorithm 1): weights
        q on the simplex, uniform at the start, updated at every gradient step by ``q_g <- q_g exp(eta_q L_g)`` from
        this step's group losses and renormalised, and every parameter trained on ``sum_g q_g L_g`` (no QP, no
        substitution; :mod:`sb3_driqn.common.group_dro`). A group absent from a step (empty, or its loss not
        finite) keeps its weight; the step's loss weights are q renormalised over the groups present. q is model
        state (:attr:`online_group_weights`), saved with the model and in checkpoints; ``train/lambda_<g>`` logs the
        step's weights. It needs ``substitution``, ``body_loss``, ``body_grad_scale`` and ``qp_eta`` at their
        defaults (with them, DRIQN's update for fixed weights is that gradient); ``qp_backend`` is unused
    :param group_weights_step_size: eta_q of ``group_weights="online"`` (a finite number > 0; Sagawa et al.'s default
        0.01); only with ``"online"``
    :param body_learning_rate: learning rate of every parameter outside the output layer: ``"learning_rate"``
        (the default: the same schedule as ``learning_rate``, so that ``learning_rate`` sets the whole network's
        rate), a float, a schedule of the progress remaining (1 -> 0), or ``"paper_decay"`` for the paper's linear
        decay from 1e-4 to 1e-6 over training (the navigation hyperparameter files use it; ``None`` means the same,
        as it did before 0.2.0)
    :param learning_rate: learning rate of the output layer (float or schedule)
    :param replay_buffer_class: a :class:`~sb3_driqn.common.buffers.GroupedReplayBuffer` (sub)class; ``None``
        uses GroupedReplayBuffer (:class:`~sb3_driqn.common.buffers.GroupedDictReplayBuffer` for a ``Dict``
        observation space)
    :param replay_buffer_kwargs: keyword arguments of the buffer; ``group_key`` and ``n_groups`` default to
        the arguments above
    :param kwargs: see :class:`~sb3_driqn.iqn.IQN` (``buffer_size``, ``learning_starts``, ``batch_size``, ``tau``,
        ``gamma``, ``train_freq``, ``gradient_steps``, ``n_quantiles``, ``n_target_quantiles``,
        ``n_policy_quantiles``, ``n_cosines``, ``huber_kappa``, ``strategy``, ``cvar``, ``target_update_interval``,
        ``exploration_*``, ``max_grad_norm``, ``policy_kwargs``, ``seed``, ``device``, ...)
    """

    policy_aliases: ClassVar = IQN.policy_aliases
    policy: IQNPolicy
    replay_buffer: GroupedReplayBuffer

    def __init__(
        self,
        policy: str | type[IQNPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-4,
        *,
        group_key: str | None = "noise_group",
        grouping: EpisodeGrouper | dict[str, Any] | None = None,
        n_groups: int | None = None,
        group_batch_size: int | str | None = None,
        qp_backend: str = "exact",
        qp_eta: float | str = 1.0,
        substitution: str = "output_layer",
        body_loss: str = "weighted",
        body_grad_scale: float = 1.0,
        body_learning_rate: float | Schedule | str | None = SAME_AS_LEARNING_RATE,
        group_weights: str = QP_GROUP_WEIGHTS,
        group_weights_step_size: float = DEFAULT_GROUP_WEIGHTS_STEP_SIZE,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        n_steps: int = 1,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ):
        grouping = resolve_grouping(grouping)
        if not (isinstance(group_key, str) and group_key) and not (group_key is None and grouping is not None):
            raise ValueError(
                f"group_key={group_key!r} must be a non-empty string (an info key); None only with a grouping "
                "(inferred groups: grouping='auto', a number of groups or an EpisodeGrouper)"
            )
        if (
            grouping is not None
            and replay_buffer_class is not None
            and not (isinstance(replay_buffer_class, type) and issubclass(replay_buffer_class, InferredGroupReplayBuffer))
        ):
            raise ValueError(
                f"replay_buffer_class={replay_buffer_class!r} must be None or an InferredGroupReplayBuffer subclass "
                "with grouping (the groups come from the observations); in a hyperparameter file or --hyperparams: "
                "replay_buffer_class:InferredGroupReplayBuffer"
            )
        _check_dro_arguments(
            n_groups=n_groups,
            group_batch_size=group_batch_size,
            qp_backend=qp_backend,
            qp_eta=qp_eta,
            substitution=substitution,
            body_loss=body_loss,
            body_grad_scale=body_grad_scale,
            body_learning_rate=body_learning_rate,
            n_steps=n_steps,
            group_weights=group_weights,
            group_weights_step_size=group_weights_step_size,
        )
        if replay_buffer_class is not None and not (
            isinstance(replay_buffer_class, type) and issubclass(replay_buffer_class, GroupedReplayBuffer)
        ):
            raise ValueError(
                f"replay_buffer_class={replay_buffer_class!r} must be GroupedReplayBuffer or a subclass "
                "(DRIQN samples per group)"
            )
        replay_buffer_kwargs = dict(replay_buffer_kwargs or {})
        replay_buffer_kwargs.setdefault("group_key", group_key)
        replay_buffer_kwargs.setdefault("n_groups", n_groups)
        if grouping is not None:
            replay_buffer_kwargs.setdefault("grouping", grouping)
            replay_buffer_kwargs.setdefault("reference_key", group_key)
            replay_buffer_class = replay_buffer_class or InferredGroupReplayBuffer
            frames = observation_frames(env)
            if frames > 1:  # an observation history: the groups are inferred from the newest frame
                replay_buffer_kwargs.setdefault("n_frames", frames)

        self.group_key = group_key
        self.n_groups = None if n_groups is None else int(n_groups)
        self.group_batch_size = group_batch_size if group_batch_size in (None, GROUP_BATCH_SPLIT) else int(group_batch_size)
        self.qp_backend = qp_backend
        self.qp_eta = qp_eta if qp_eta == AUTO_ETA else float(qp_eta)
        self.substitution = substitution
        self.body_loss = body_loss
        self.body_grad_scale = float(body_grad_scale)
        self.body_learning_rate = body_learning_rate
        self.group_weights = group_weights
        self.group_weights_step_size = float(group_weights_step_size)
        #: ``log q`` of ``group_weights="online"`` by group id (``-inf``: not known yet); ``None`` with the QP. Model
        #: state: ``model.save`` keeps it (and so every checkpoint's ``model.zip``), ``_setup_model`` does not reset it.
        self.group_log_weights = initial_log_weights(self.n_groups) if group_weights == ONLINE_GROUP_WEIGHTS else None
        #: Gradient steps whose QP answer came from a fallback (kept across save/load).
        self.n_qp_fallbacks = 0
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            replay_buffer_class=replay_buffer_class or GroupedReplayBuffer,
            replay_buffer_kwargs=replay_buffer_kwargs,
            n_steps=n_steps,
            _init_setup_model=False,
            **kwargs,
        )
        per_group = self.batch_size if self.group_batch_size in (None, GROUP_BATCH_SPLIT) else self.group_batch_size
        if per_group > self.buffer_size:
            name = "batch_size" if self.group_batch_size in (None, GROUP_BATCH_SPLIT) else "group_batch_size"
            raise ValueError(
                f"{name}={per_group!r} is larger than the replay buffer (buffer_size={self.buffer_size!r}): every "
                f"group's mini-batch would repeat transitions; lower {name} or raise buffer_size"
            )
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------------------------------------------------------
    # Setup
    # ------------------------------------------------------------------------------------------------------------------

    def _check_batch_fits_buffer(self, batch_size: int, buffer_size: int) -> None:
        # checked once the group mini-batch size is known (after IQN.__init__): per group, with DRIQN's message
        return

    def _setup_model(self) -> None:
        if self.replay_buffer_class is GroupedReplayBuffer and isinstance(self.observation_space, spaces.Dict):
            self.replay_buffer_class = GroupedDictReplayBuffer  # the same grouping, for Dict observations
        super()._setup_model()
        if not isinstance(self.replay_buffer, GroupedReplayBuffer):
            raise ValueError(f"DRIQN needs a GroupedReplayBuffer; got {type(self.replay_buffer).__name__}")
        output_layer = getattr(self.policy, "output_layer", None)
        if not isinstance(output_layer, nn.Linear):
            raise ValueError(
                f"the policy {type(self.policy).__name__} must expose `output_layer` (an nn.Linear) for the gradient "
                f"substitution; got {type(output_layer).__name__}"
            )
        if self.body_learning_rate is None or self.body_learning_rate == PAPER_BODY_DECAY:
            self.body_lr_schedule = FloatSchedule(default_body_learning_rate())
        elif self.body_learning_rate == SAME_AS_LEARNING_RATE:
            self.body_lr_schedule = self._current_lr_schedule
        else:
            self.body_lr_schedule = FloatSchedule(self.body_learning_rate)
        self._build_optimizer()
        self.qp_solver = SimplexQPSolver(self.qp_backend, eta=1.0 if self.qp_eta == AUTO_ETA else self.qp_eta)
        if self.qp_eta == AUTO_ETA:
            check_step_size_optimizer(self.policy.optimizer)
        self._diagnostics = _StepDiagnostics()
        self._last_group_gradients: th.Tensor | None = None
        self._last_qp_eta = 1.0

    def _current_lr_schedule(self, progress_remaining: float) -> float:
        """``self.lr_schedule`` as it is when called: the body of ``body_learning_rate="learning_rate"`` follows a
        schedule replaced after construction (``model.lr_schedule = ...``) too."""
        return self.lr_schedule(progress_remaining)

    @property
    def online_group_weights(self) -> np.ndarray | None:
        """The online group DRO weights q by group id (0 for an id not seen yet) of ``group_weights="online"``; ``None``
        with ``group_weights="qp"``."""
        return None if self.group_log_weights is None else np.exp(self.group_log_weights)

    def _output_parameters(self) -> list[nn.Parameter]:
        return list(self.policy.output_layer.parameters())

    def _body_parameters(self) -> list[nn.Parameter]:
        output_ids = {id(parameter) for parameter in self._output_parameters()}
        return [parameter for parameter in self.quantile_net.parameters() if id(parameter) not in output_ids]

    def _build_optimizer(self) -> None:
        """One optimizer with two parameter groups: ``"body"`` and ``"output_layer"`` (their own learning rates)."""
        output_parameters = self._output_parameters()
        network_ids = {id(parameter) for parameter in self.quantile_net.parameters()}
        if not all(id(parameter) in network_ids for parameter in output_parameters):
            raise ValueError("policy.output_layer must be a layer of policy.quantile_net (the online network)")
        self.policy.optimizer = self.policy.optimizer_class(  # type: ignore[call-arg]
            [
                {"params": self._body_parameters(), "lr": self.body_lr_schedule(1.0), "name": "body"},
                {"params": output_parameters, "lr": self.lr_schedule(1.0), "name": "output_layer"},
            ],
            lr=self.lr_schedule(1.0),
            **optimizer_options(self.policy.optimizer_class, self.policy.optimizer_kwargs),
        )

    def _update_learning_rate(self, optimizers: list[th.optim.Optimizer] | th.optim.Optimizer) -> None:
        learning_rate = self.lr_schedule(self._current_progress_remaining)
        body_learning_rate = self.body_lr_schedule(self._current_progress_remaining)
        self.logger.record("train/learning_rate", learning_rate)
        self.logger.record("train/body_learning_rate", body_learning_rate)
        for optimizer in optimizers if isinstance(optimizers, list) else [optimizers]:
            for param_group in optimizer.param_groups:
                param_group["lr"] = body_learning_rate if param_group.get("name") == "body" else learning_rate

    # ------------------------------------------------------------------------------------------------------------------
    # Training
    # ------------------------------------------------------------------------------------------------------------------

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)

        losses, dro_losses, quantile_means, quantile_stds, solve_times, gradient_norms = [], [], [], [], [], []
        losses_by_group: dict[int, list[float]] = defaultdict(list)
        status = ""
        diagnostics = self._diagnostics
        if "train/lambda_0" not in self.logger.name_to_value:  # the logger dumped: a new window of steps
            diagnostics.reset()
        for _ in range(gradient_steps):
            group_ids, group_losses, loss, result, stepped = self._gradient_step(batch_size)
            status = result.status
            solve_times.append(result.solve_time)
            if result.fallback:
                self.n_qp_fallbacks += 1
            if not stepped:
                continue
            losses.append(loss)
            gradient_norms.append(float(self._last_gradient_norm))
            dro_losses.append(float(result.weights @ np.nan_to_num(group_losses)))
            for group, group_loss in zip(group_ids, group_losses):
                losses_by_group[group].append(float(group_loss))
            diagnostics.add(group_ids, result.weights, group_losses, result.gram, self._last_qp_eta)
            quantiles = self._last_current_quantiles
            quantile_means.append(quantiles.mean().item())
            quantile_stds.append(quantiles.std(dim=1).mean().item() if quantiles.shape[1] > 1 else 0.0)

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if losses:
            self.logger.record("train/loss", np.mean(losses))
            self.logger.record("train/dro_loss", np.mean(dro_losses))
            # the total gradient norm before clipping, of the substituted gradient that max_grad_norm clips
            self.logger.record("train/grad_norm", np.mean(gradient_norms))
            self.logger.record("train/quantile_mean", np.mean(quantile_means))
            self.logger.record("train/quantile_std", np.mean(quantile_stds))
        # lambda and the QP diagnostics: means over every step since the last dump (the same steps for every
        # group, a group not sampled in a step counting as lambda = 0), so the lambda means sum to 1
        counts = self.replay_buffer.group_counts()
        labels = self._logged_group_labels(counts, losses_by_group)
        for key, value in diagnostics.means(labels).items():
            self.logger.record(f"train/{key}", value, exclude="stdout" if key == "highest_loss_group" else None)
        index_of = {label: index for index, label in enumerate(labels)}
        for group in sorted(losses_by_group):
            self.logger.record_mean(f"train/group_loss_{index_of.get(group, group)}", float(np.mean(losses_by_group[group])))
        for index, label in enumerate(labels):
            self.logger.record(f"train/group_count_{index}", int(counts[label]) if label < len(counts) else 0)
        if labels != list(range(len(labels))):  # sparse ids: which id each column index stands for
            for index, label in enumerate(labels):
                self.logger.record(f"train/group_label_{index}", int(label), exclude="stdout")
        self.logger.record_mean("train/qp_solve_time_ms", 1e3 * float(np.mean(solve_times)))
        self.logger.record("train/qp_fallbacks", self.n_qp_fallbacks)
        self.logger.record("train/qp_status", status, exclude="tensorboard")
        self.logger.record("train/skipped_steps", getattr(self, "n_skipped_steps", 0))

    def _logged_group_labels(self, counts: np.ndarray, losses_by_group: dict[int, list[float]]) -> list[int]:
        """The group ids of the log's columns (:func:`dense_group_labels`): the ids seen so far, kept across
        logger windows so that a column keeps its id once every group has been seen."""
        seen = self.__dict__.setdefault("_seen_group_ids", set())
        seen.update(int(group) for group in np.flatnonzero(counts > 0))
        seen.update(int(group) for group in losses_by_group)
        labels = dense_group_labels(getattr(self.replay_buffer, "fixed_n_groups", None), len(counts), seen)
        self.group_labels = labels
        return labels

    def _sample(self, batch_size: int) -> tuple[list[int], list[int], Any]:
        """One mini-batch per non-empty group, concatenated: ``(group ids, sizes, samples)``."""
        if self.group_batch_size == GROUP_BATCH_SPLIT:
            return self.replay_buffer.sample_groups_split(batch_size, env=self._vec_normalize_env)
        per_group = self.group_batch_size or batch_size
        return self.replay_buffer.sample_groups_concatenated(per_group, env=self._vec_normalize_env)

    def _step_scale(self, parameters: list[nn.Parameter], gradients: th.Tensor) -> float:
        """eta of this step: ``qp_eta``, or for ``"auto"`` the optimizer's step per unit gradient on ``parameters``
        weighted by the gradient mass ``sum_j G_ji^2`` of each coordinate (the mean group gradient standing in for
        the gradient the optimizer is about to see)."""
        if self.qp_eta != AUTO_ETA:
            return float(self.qp_eta)
        gradients = gradients.detach()
        finite_rows = th.isfinite(gradients).all(dim=1)
        if not bool(finite_rows.any()):
            return 1.0  # no usable group: the step is skipped anyway
        gradients = gradients[finite_rows]
        step_sizes = optimizer_step_sizes(self.policy.optimizer, parameters, gradients.mean(dim=0))
        mass = gradients.pow(2).sum(dim=0)
        total = float(mass.sum())
        return float((step_sizes * mass).sum()) / total if total > 0 else float(step_sizes.mean())

    def _gradient_step(self, batch_size: int) -> tuple[list[int], np.ndarray, float, SimplexQPResult, bool]:
        """Sample, per-group losses and gradients, QP, gradient substitution, optimizer step (or, with
        ``group_weights="online"``, the online weights' update and the backward pass of the weighted loss).

        :return: group ids, group losses, mean loss, the QP result, and whether the optimizer stepped
        """
        group_ids, sizes, replay_data = self._sample(batch_size)
        output_layer = self.policy.output_layer
        with capture_layer_io(output_layer) as record:
            per_sample_loss = self._compute_quantile_loss(replay_data, reduction="none")  # (batch,)
        if len(set(sizes)) == 1:
            group_losses = per_sample_loss.view(len(sizes), sizes[0]).mean(dim=1)  # (J,)
        else:
            group_losses = th.stack([chunk.mean() for chunk in th.split(per_sample_loss, sizes)])
        group_losses_value = group_losses.detach().cpu().numpy().astype(np.float64)

        self.policy.optimizer.zero_grad()
        online_update = None
        if self.group_weights == ONLINE_GROUP_WEIGHTS:
            result, online_update = self._online_weights_backward(group_ids, group_losses, group_losses_value, sizes, record)
        elif self.substitution == NO_SUBSTITUTION:
            result = self._mean_loss_backward(group_losses, group_losses_value, sizes, record)
        elif self.substitution == "output_layer":
            result = self._output_layer_substitution(group_losses, group_losses_value, sizes, record)
        else:
            parameters = list(self.quantile_net.parameters())
            gradients = parameter_group_gradients(group_losses, parameters)  # (J, D)
            result = self._solve(parameters, gradients, group_losses_value)
            if result.status != "no_valid_groups":
                assign_flat_gradient(self.quantile_net.parameters(), self._substituted_gradient(result))
        if result.status == "no_valid_groups":  # every group's loss or gradient is NaN or infinite
            self.policy.optimizer.zero_grad()
            record_nonfinite_step(self, "loss of every group")
            return group_ids, group_losses_value, float("nan"), result, False
        # Clip as IQN does; skip (and count) the step if the substituted gradient is not finite.
        if not guarded_gradient_check(self, self.policy.parameters(), self.max_grad_norm, optimizer=self.policy.optimizer):
            return group_ids, group_losses_value, float("nan"), result, False
        self.policy.optimizer.step()
        if online_update is not None:  # kept only for a step taken: a skipped step leaves q as it was
            self.group_log_weights = online_update.log_weights
        valid = np.isfinite(group_losses_value)
        loss = float(np.average(group_losses_value[valid], weights=np.asarray(sizes)[valid]))
        return group_ids, group_losses_value, loss, result, True

    def _mean_loss_backward(
        self, group_losses: th.Tensor, group_losses_value: np.ndarray, sizes: list[int], record: LayerRecord
    ) -> SimplexQPResult:
        """``substitution="none"``: backward of the mean loss over the transitions of the groups with a finite
        loss, ``sum_j (b_j / sum b) f_j``; no QP. A group with a NaN loss is dropped: its rows are cut at the output
        layer (:func:`~sb3_driqn.driqn.substitution.cut_dropped_group_rows`). The returned weights are those shares
        (for the diagnostics)."""
        valid = np.isfinite(group_losses_value)
        self._last_group_gradients, self._last_qp_eta = None, float("nan")
        if not valid.any():
            return SimplexQPResult(np.zeros(len(sizes)), None, "no_valid_groups", "none", False, float("nan"), 0.0, valid)
        shares = np.where(valid, np.asarray(sizes, dtype=np.float64), 0.0)
        shares /= shares.sum()
        weights = th.as_tensor(shares, dtype=group_losses.dtype, device=group_losses.device)
        finite = th.where(th.as_tensor(valid, device=group_losses.device), group_losses, th.zeros_like(group_losses))
        with cut_dropped_group_rows(record, valid, sizes):
            (finite * weights).sum().backward()
        objective = -float(shares @ np.nan_to_num(group_losses_value))
        return SimplexQPResult(shares, None, "mean_loss", "none", False, objective, 0.0, valid)

    def _online_weights_backward(
        self,
        group_ids: list[int],
        group_losses: th.Tensor,
        group_losses_value: np.ndarray,
        sizes: list[int],
        record: LayerRecord,
    ) -> tuple[SimplexQPResult, OnlineGroupWeightsStep]:
        """``group_weights="online"`` (Sagawa et al. 2020, Algorithm 1): ``q_g <- q_g exp(eta_q f_g)`` from this step's
        losses, renormalised, then one backward pass of ``sum_g q_g f_g`` (q renormalised over the groups with a finite
        loss) through every parameter; no QP. The result's weights are those loss weights; the new q is returned for
        :meth:`_gradient_step` to keep once the optimizer has stepped."""
        self._last_group_gradients, self._last_qp_eta = None, float("nan")
        update = online_group_weights_step(self.group_log_weights, group_ids, group_losses_value, self.group_weights_step_size)
        valid = update.active
        if not valid.any():
            return SimplexQPResult(update.weights, None, "no_valid_groups", "none", False, float("nan"), 0.0, valid), update
        device = group_losses.device
        weights = th.as_tensor(update.weights, dtype=group_losses.dtype, device=device)
        finite = th.where(th.as_tensor(valid, device=device), group_losses, th.zeros_like(group_losses))
        with cut_dropped_group_rows(record, valid, sizes):  # as the QP path does: 0 * NaN is NaN
            (finite * weights).sum().backward()  # the gradient of sum_g q_g f_g for every parameter
        objective = -float(update.weights @ np.nan_to_num(group_losses_value))
        return SimplexQPResult(update.weights, None, "online", "online", False, objective, 0.0, valid), update

    def _solve(self, parameters: list[nn.Parameter], gradients: th.Tensor, group_losses_value: np.ndarray) -> SimplexQPResult:
        """The QP at this step's eta; keeps G and eta for the diagnostics."""
        eta = self._step_scale(parameters, gradients)
        self.qp_solver.eta = eta
        self._last_group_gradients, self._last_qp_eta = gradients.detach(), eta
        return self.qp_solver.solve(gradients, group_losses_value)

    def _substituted_gradient(self, result: SimplexQPResult) -> th.Tensor:
        """The gradient written into ``.grad``: ``eta * G^T lambda`` (= ``-direction``), or ``G^T lambda`` for
        ``qp_eta="auto"``, whose eta is the optimizer's own step."""
        if self.qp_eta == AUTO_ETA:
            return -result.direction / self.qp_solver.eta
        return -result.direction

    def _output_layer_substitution(
        self, group_losses: th.Tensor, group_losses_value: np.ndarray, sizes: list[int], record: LayerRecord
    ) -> SimplexQPResult:
        """One backward pass of ``sum_j f_j``; at the output layer's output z a hook takes dz, forms G, solves the
        QP and passes on the body's upstream gradient (dz reweighted by lambda, or by the mean-loss weights).
        Then the body's gradient is shrunk and the output layer's is replaced by ``eta * G^T lambda``."""
        output_layer = self.policy.output_layer
        output_parameters = self._output_parameters()
        layer_input, layer_output = record.single()  # (batch, N, hidden), (batch, N, n_actions)
        answer: dict[str, SimplexQPResult] = {}

        def on_output_gradient(output_gradient: th.Tensor) -> th.Tensor | None:
            # A sample's loss depends only on its own outputs, so dz of sum_j f_j holds every group's gradient.
            gradients = linear_group_gradients(output_layer, layer_input, output_gradient, sizes)  # (J, d)
            result = answer["result"] = self._solve(output_parameters, gradients, group_losses_value)
            if result.status == "no_valid_groups":
                return th.zeros_like(output_gradient)
            if len(sizes) == 1:
                return None  # lambda = 1: the upstream gradient is dz itself (bit for bit the IQN update)
            return self._body_upstream(output_gradient, sizes, result)

        handle = layer_output.register_hook(on_output_gradient)
        try:
            group_losses.sum().backward()
        finally:
            handle.remove()
        result = answer["result"]
        if result.status == "no_valid_groups":
            return result
        if self.body_grad_scale != 1.0:
            for parameter in self._body_parameters():
                if parameter.grad is not None:
                    parameter.grad.mul_(self.body_grad_scale)
        if len(sizes) > 1:
            assign_flat_gradient(output_parameters, self._substituted_gradient(result))
        elif self.qp_eta != AUTO_ETA and self.qp_eta != 1.0:
            # One group: lambda = 1 and G^T lambda is exactly the gradient the backward pass just wrote
            for parameter in output_parameters:
                parameter.grad.mul_(self.qp_eta)
        return result

    def _body_upstream(self, output_gradient: th.Tensor, sizes: list[int], result: SimplexQPResult) -> th.Tensor:
        """The body's upstream gradient: group j's rows of dz times lambda_j (gradient of ``sum_j lambda_j f_j``), or
        times ``b_j / sum b`` (gradient of the mean loss over the usable groups' transitions)."""
        device, dtype = output_gradient.device, output_gradient.dtype
        if self.body_loss == "weighted":
            used = th.as_tensor(result.weights > 0, device=device)
            body_weights = th.as_tensor(result.weights, dtype=dtype, device=device)
        else:  # the mean over all sampled transitions of the usable groups
            used = th.as_tensor(result.active, device=device)
            counts = th.where(used, th.as_tensor(sizes, dtype=dtype, device=device), th.zeros((), dtype=dtype, device=device))
            body_weights = counts / counts.sum()
        all_used = bool(used.all())
        if len(set(sizes)) == 1:  # equal group sizes: weight a (J, b, ...) view of dz
            grouped_shape = (len(sizes), sizes[0], *output_gradient.shape[1:])
            weight_shape = (len(sizes),) + (1,) * (output_gradient.ndim)
            upstream = output_gradient.view(grouped_shape) * body_weights.view(weight_shape)
            if not all_used:  # rows of dropped groups may hold NaN; 0 * NaN would spread it
                upstream = th.where(used.view(weight_shape), upstream, th.zeros_like(upstream))
            return upstream.view_as(output_gradient)
        repeats = th.as_tensor(sizes, device=device)
        row_shape = (-1,) + (1,) * (output_gradient.ndim - 1)
        upstream = output_gradient * th.repeat_interleave(body_weights, repeats).view(row_shape)
        if not all_used:
            upstream = th.where(th.repeat_interleave(used, repeats).view(row_shape), upstream, th.zeros_like(upstream))
        return upstream

    # ------------------------------------------------------------------------------------------------------------------
    # SB3 plumbing
    # ------------------------------------------------------------------------------------------------------------------

    def learn(
        self: SelfDRIQN,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "DRIQN",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfDRIQN:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def load_replay_buffer(self, path: Any, truncate_last_traj: bool = True) -> None:
        super().load_replay_buffer(path, truncate_last_traj)
        grouping = getattr(self.replay_buffer, "grouping", None)
        if grouping is not None:  # the loaded buffer's grouper is the live one: model.save must store that one
            self.replay_buffer_kwargs["grouping"] = grouping

    def _excluded_save_params(self) -> list[str]:
        # rebuilt by _setup_model from the saved arguments
        return [
            *super()._excluded_save_params(),
            "qp_solver",
            "body_lr_schedule",
            "_diagnostics",
            "_seen_group_ids",
            "_last_group_gradients",
            "_last_qp_eta",
        ]
