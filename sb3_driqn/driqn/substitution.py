"""Gradient substitution of DRIQN: per-group gradients, and writing the robust direction into ``.grad``.

DRIQN replaces the gradient of the network's output layer by ``eta * G^T lambda``, where row j of G is the
gradient of group j's loss f_j with respect to that layer's parameters. The output layer is linear,
``z = W h + b``, and a sample's loss depends only on its own outputs, so one backward pass of ``sum_j f_j``
down to ``z`` gives ``dz`` for every sample, and the gradient of f_j is a sum over group j's rows:
``dW_j = sum_rows dz^T h``, ``db_j = sum_rows dz``. That gives all J gradients from one forward and one
backward over the concatenated batch (:func:`linear_group_gradients`). For the whole-network variant
(DRIQN-W) :func:`parameter_group_gradients` takes one autograd pass per group.

Flat gradient vectors follow the order of ``list(parameters)`` and each parameter's ``flatten()``;
for a linear layer that is ``[weight.flatten(), bias]``.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import torch as th
from torch import nn

__all__ = [
    "LayerRecord",
    "STEP_SIZE_OPTIMIZERS",
    "assign_flat_gradient",
    "capture_layer_io",
    "check_step_size_optimizer",
    "cut_dropped_group_rows",
    "linear_group_gradients",
    "optimizer_step_sizes",
    "parameter_group_gradients",
]


@dataclass
class LayerRecord:
    """Inputs and outputs of a module recorded by :func:`capture_layer_io` (one entry per forward call)."""

    inputs: list[th.Tensor] = field(default_factory=list)
    outputs: list[th.Tensor] = field(default_factory=list)

    def single(self) -> tuple[th.Tensor, th.Tensor]:
        """The input and output of the one forward call; raises if there was not exactly one."""
        if len(self.outputs) != 1:
            raise RuntimeError(
                f"expected exactly one forward call of the output layer during the loss; saw {len(self.outputs)}. "
                "The gradient substitution needs the loss to use the online network's output layer once."
            )
        return self.inputs[0], self.outputs[0]


@contextmanager
def capture_layer_io(layer: nn.Module) -> Iterator[LayerRecord]:
    """Record the input and the output of every differentiable forward call of ``layer`` inside the ``with`` block.

    Calls under ``torch.no_grad()`` (the online network choosing the target's next action, for instance) are not
    recorded: only a call whose output carries gradient can be substituted.

    :param layer: the module to watch (e.g. ``policy.output_layer``)
    """
    record = LayerRecord()

    def hook(module: nn.Module, inputs: tuple[th.Tensor, ...], output: th.Tensor) -> None:
        if not th.is_grad_enabled():
            return
        record.inputs.append(inputs[0])
        record.outputs.append(output)

    handle = layer.register_forward_hook(hook)
    try:
        yield record
    finally:
        handle.remove()


@contextmanager
def cut_dropped_group_rows(record: LayerRecord, kept: Sequence[bool], sizes: Sequence[int]) -> Iterator[None]:
    """Zero the output layer's upstream gradient on the rows of the groups not ``kept``, for the backward passes
    inside the ``with`` block.

    Weighting a dropped group's loss by 0 is not enough when that loss is NaN: ``0 * NaN`` is NaN, and the backward
    pass would carry it into every parameter. Cutting the group's rows at the output layer keeps the NaN out of the
    gradient, as the QP path does. With every group kept nothing is hooked, so the backward pass is unchanged.

    :param record: the output layer's recorded forward call (:func:`capture_layer_io`)
    :param kept: per group, whether its rows keep their gradient
    :param sizes: per group, its number of rows (the batch is the groups' rows in order)
    """
    if all(bool(flag) for flag in kept):
        yield
        return
    _, layer_output = record.single()
    device = layer_output.device
    rows = th.repeat_interleave(th.as_tensor(list(kept), device=device), th.as_tensor(list(sizes), device=device))
    rows = rows.view((-1,) + (1,) * (layer_output.ndim - 1))
    handle = layer_output.register_hook(lambda gradient: th.where(rows, gradient, th.zeros_like(gradient)))
    try:
        yield
    finally:
        handle.remove()


def linear_group_gradients(
    layer: nn.Linear, layer_input: th.Tensor, output_gradient: th.Tensor, group_sizes: Sequence[int]
) -> th.Tensor:
    """Per-group gradients of a linear layer's parameters from its input and the gradient at its output.

    The batch (first dimension) is the concatenation of the groups' samples in order; any further leading
    dimensions (e.g. the N quantile fractions of IQN) are summed over like the batch rows.

    :param layer: the linear layer (only its shape and whether it has a bias are used)
    :param layer_input: h, shape (batch, ..., in_features)
    :param output_gradient: d(sum_j f_j)/dz, shape (batch, ..., out_features)
    :param group_sizes: number of samples of each group; they sum to batch
    :return: G, shape (J, out_features * in_features [+ out_features]), rows ``[dW_j.flatten(), db_j]``
    """
    batch = layer_input.shape[0]
    if sum(group_sizes) != batch or output_gradient.shape[0] != batch:
        raise ValueError(
            f"group_sizes {list(group_sizes)} must sum to the batch size {batch} of layer_input "
            f"and output_gradient (got {output_gradient.shape[0]})"
        )
    in_features, out_features = layer.in_features, layer.out_features
    inputs = layer_input.detach().reshape(batch, -1, in_features)  # (batch, rows per sample, in)
    gradients = output_gradient.detach().reshape(batch, -1, out_features)  # (batch, rows per sample, out)
    n_groups = len(group_sizes)
    if len(set(group_sizes)) == 1:
        rows = group_sizes[0] * inputs.shape[1]
        grouped_inputs = inputs.reshape(n_groups, rows, in_features)
        grouped_gradients = gradients.reshape(n_groups, rows, out_features)
        weight = th.bmm(grouped_gradients.transpose(1, 2), grouped_inputs)  # (J, out, in)
        bias = grouped_gradients.sum(dim=1)  # (J, out)
    else:
        weight_rows, bias_rows = [], []
        for group_inputs, group_gradients in zip(th.split(inputs, list(group_sizes)), th.split(gradients, list(group_sizes))):
            flat_gradients = group_gradients.reshape(-1, out_features)
            weight_rows.append(flat_gradients.T @ group_inputs.reshape(-1, in_features))
            bias_rows.append(flat_gradients.sum(dim=0))
        weight, bias = th.stack(weight_rows), th.stack(bias_rows)
    if layer.bias is None:
        return weight.reshape(n_groups, -1)
    return th.cat((weight.reshape(n_groups, -1), bias), dim=1)


def parameter_group_gradients(group_losses: th.Tensor, parameters: Sequence[nn.Parameter]) -> th.Tensor:
    """Gradients of each group loss with respect to ``parameters`` (one autograd pass per group).

    :param group_losses: f, shape (J,), each depending on the parameters
    :param parameters: the parameters (all must take part in every loss)
    :return: G, shape (J, total number of parameter entries), in the order of ``parameters``
    """
    rows = []
    n_groups = group_losses.shape[0]
    for group in range(n_groups):
        gradients = th.autograd.grad(group_losses[group], parameters, retain_graph=True, allow_unused=True)
        rows.append(
            th.cat(
                [
                    (th.zeros_like(parameter) if gradient is None else gradient).reshape(-1)
                    for parameter, gradient in zip(parameters, gradients)
                ]
            )
        )
    return th.stack(rows)


def assign_flat_gradient(parameters: Iterable[nn.Parameter], flat_gradient: th.Tensor) -> None:
    """Write a flat vector into the ``.grad`` of ``parameters`` (replacing what was there).

    :param parameters: the parameters, in the order the vector was built
    :param flat_gradient: shape (total number of parameter entries,)
    """
    offset = 0
    for parameter in parameters:
        size = parameter.numel()
        piece = flat_gradient[offset : offset + size].reshape(parameter.shape).to(parameter.dtype)
        if parameter.grad is None:
            parameter.grad = piece.clone()
        else:
            parameter.grad.copy_(piece)
        offset += size
    if offset != flat_gradient.numel():
        raise ValueError(f"the gradient vector has {flat_gradient.numel()} entries; the parameters have {offset}")


#: Optimizers whose step per unit gradient :func:`optimizer_step_sizes` knows.
STEP_SIZE_OPTIMIZERS = (th.optim.Adam, th.optim.AdamW, th.optim.SGD, th.optim.RMSprop)


def check_step_size_optimizer(optimizer: th.optim.Optimizer) -> None:
    """Raise ``ValueError`` unless :func:`optimizer_step_sizes` knows ``optimizer``'s step."""
    if not isinstance(optimizer, STEP_SIZE_OPTIMIZERS):
        names = ", ".join(cls.__name__ for cls in STEP_SIZE_OPTIMIZERS)
        raise ValueError(
            f"qp_eta='auto' reads the step size from the optimizer; {type(optimizer).__name__} is not supported "
            f"(supported: {names}); pass a number as qp_eta"
        )


def optimizer_step_sizes(
    optimizer: th.optim.Optimizer, parameters: Sequence[nn.Parameter], incoming_gradient: th.Tensor
) -> th.Tensor:
    """The optimizer's next step per unit gradient, per coordinate of ``parameters`` (flat, in their order).

    The step the optimizer takes for a gradient ``g`` is about ``-D g`` with the diagonal ``D`` returned here,
    momentum left out (it carries earlier steps, not this one):

    - SGD: ``D = lr``;
    - Adam / AdamW: ``D = lr / (sqrt(v_hat) + eps)``, where ``v_hat`` is the second moment after this step's
      update, ``(beta2 v + (1 - beta2) g^2) / (1 - beta2^(t + 1))`` with ``g = incoming_gradient`` (so before the
      first step ``v_hat = g^2``: Adam's first step is ``lr`` per coordinate); with ``amsgrad`` the running maximum;
    - RMSprop: ``D = lr / (sqrt(alpha v + (1 - alpha) g^2) + eps)``.

    :param optimizer: the optimizer holding ``parameters``
    :param parameters: the parameters, in the order of the flat vectors
    :param incoming_gradient: the gradient the optimizer is about to see, flat (total number of entries,)
    :return: D, flat, float64
    """
    check_step_size_optimizer(optimizer)
    group_of = {id(parameter): group for group in optimizer.param_groups for parameter in group["params"]}
    pieces, offset = [], 0
    for parameter in parameters:
        group = group_of.get(id(parameter))
        if group is None:
            raise ValueError("a parameter of the substituted layer is not in the optimizer")
        size = parameter.numel()
        gradient = incoming_gradient[offset : offset + size].detach().to(th.float64).reshape(parameter.shape)
        offset += size
        lr = float(group["lr"])
        state = optimizer.state.get(parameter, {})
        if isinstance(optimizer, th.optim.SGD):
            step = th.full_like(gradient, lr)
        elif isinstance(optimizer, th.optim.RMSprop):
            alpha, eps = float(group["alpha"]), float(group["eps"])
            square_average = state.get("square_avg")
            second = (1 - alpha) * gradient.square()
            if square_average is not None:
                second = second + alpha * square_average.to(th.float64)
            step = lr / (second.sqrt() + eps)
        else:  # Adam, AdamW
            beta2, eps = float(group["betas"][1]), float(group["eps"])
            steps_done = float(state["step"]) if "step" in state else 0.0
            second = (1 - beta2) * gradient.square()
            if "exp_avg_sq" in state:
                second = second + beta2 * state["exp_avg_sq"].to(th.float64)
            if group.get("amsgrad") and "max_exp_avg_sq" in state:
                second = th.maximum(second, state["max_exp_avg_sq"].to(th.float64))
            second_hat = second / (1 - beta2 ** (steps_done + 1))
            step = lr / (second_hat.sqrt() + eps)
        pieces.append(step.reshape(-1))
    if offset != incoming_gradient.numel():
        raise ValueError(f"incoming_gradient has {incoming_gradient.numel()} entries; the parameters have {offset}")
    return th.cat(pieces)
