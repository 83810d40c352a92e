"""Tests of the gradient-substitution helpers: per-group gradients against separate autograd passes."""

from __future__ import annotations

import pytest
import torch as th
from torch import nn

from sb3_driqn.driqn.substitution import (
    assign_flat_gradient,
    capture_layer_io,
    linear_group_gradients,
    parameter_group_gradients,
)


def _network(bias: bool = True) -> tuple[nn.Sequential, nn.Linear]:
    th.manual_seed(0)
    output_layer = nn.Linear(6, 4, bias=bias)
    return nn.Sequential(nn.Linear(3, 6), nn.ReLU(), output_layer), output_layer


def _per_sample_losses(network: nn.Module, inputs: th.Tensor) -> th.Tensor:
    # (batch, N, 3) -> (batch, N, 4); a nonlinear per-sample loss of that sample's outputs only
    outputs = network(inputs)
    return (outputs.pow(2).sum(dim=2) + th.sin(outputs).sum(dim=2)).mean(dim=1)


@pytest.mark.parametrize("group_sizes", [[5, 5, 5], [3, 7, 1, 4], [9]])
@pytest.mark.parametrize("bias", [True, False])
def test_linear_group_gradients_equal_separate_autograd_calls(group_sizes, bias):
    network, output_layer = _network(bias)
    inputs = th.randn(sum(group_sizes), 8, 3)
    with capture_layer_io(output_layer) as record:
        per_sample = _per_sample_losses(network, inputs)
    group_losses = th.stack([chunk.mean() for chunk in th.split(per_sample, group_sizes)])
    layer_input, layer_output = record.single()
    (output_gradient,) = th.autograd.grad(group_losses.sum(), layer_output, retain_graph=True)
    fast = linear_group_gradients(output_layer, layer_input, output_gradient, group_sizes)

    parameters = list(output_layer.parameters())
    assert fast.shape == (len(group_sizes), sum(p.numel() for p in parameters))
    for group in range(len(group_sizes)):
        slow = th.autograd.grad(group_losses[group], parameters, retain_graph=True)
        expected = th.cat([gradient.reshape(-1) for gradient in slow])
        assert th.allclose(fast[group], expected, rtol=1e-5, atol=1e-6), (fast[group] - expected).abs().max()
    # the same rows from the generic helper
    assert th.allclose(parameter_group_gradients(group_losses, parameters), fast, rtol=1e-5, atol=1e-6)


def test_linear_group_gradients_rejects_mismatched_sizes():
    _, output_layer = _network()
    with pytest.raises(ValueError, match="must sum to the batch size"):
        linear_group_gradients(output_layer, th.zeros(4, 2, 6), th.zeros(4, 2, 4), [2, 1])


def test_parameter_group_gradients_over_the_whole_network():
    network, _ = _network()
    inputs = th.randn(6, 2, 3)
    per_sample = _per_sample_losses(network, inputs)
    group_losses = th.stack([per_sample[:2].mean(), per_sample[2:].mean()])
    parameters = list(network.parameters())
    gradients = parameter_group_gradients(group_losses, parameters)
    for group, rows in enumerate((slice(0, 2), slice(2, 6))):
        network.zero_grad()
        _per_sample_losses(network, inputs[rows]).mean().backward()
        expected = th.cat([parameter.grad.reshape(-1) for parameter in parameters])
        assert th.allclose(gradients[group], expected, atol=1e-6)


def test_assign_flat_gradient_round_trip_and_size_check():
    network, _ = _network()
    parameters = list(network.parameters())
    total = sum(parameter.numel() for parameter in parameters)
    flat = th.arange(total, dtype=th.float32)
    assign_flat_gradient(parameters, flat)
    assert th.equal(th.cat([parameter.grad.reshape(-1) for parameter in parameters]), flat)
    assign_flat_gradient(parameters, -flat)  # replaces, does not accumulate
    assert th.equal(parameters[0].grad.reshape(-1), -flat[: parameters[0].numel()])
    with pytest.raises(ValueError, match="entries"):
        assign_flat_gradient(parameters, th.zeros(total + 1))


def test_capture_layer_io_records_calls_and_removes_its_hook():
    network, output_layer = _network()
    with capture_layer_io(output_layer) as record:
        pass
    with pytest.raises(RuntimeError, match="exactly one forward call"):
        record.single()
    with capture_layer_io(output_layer) as record:
        network(th.zeros(1, 3))
        network(th.zeros(2, 3))
    assert len(record.outputs) == 2
    with pytest.raises(RuntimeError, match="saw 2"):
        record.single()
    network(th.zeros(1, 3))
    assert len(record.outputs) == 2  # hook gone after the block
    with capture_layer_io(output_layer) as record:
        with th.no_grad():  # e.g. the online network choosing the target's next action (double Q)
            network(th.zeros(4, 3))
        network(th.zeros(2, 3))
    assert record.single()[1].shape[0] == 2  # only the differentiable call
