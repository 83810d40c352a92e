"""Numerical guards: non-finite gradient steps are skipped and counted; a streak of them stops training with a
final checkpoint; IQN and DRIQN log the count."""

from __future__ import annotations

import copy
import types

import numpy as np
import pytest
import torch as th

from sb3_driqn.common.guards import (
    EMERGENCY_DIR_VARIABLE,
    NonFiniteTrainingError,
    check_max_consecutive_nonfinite,
    emergency_save_path,
    guarded_gradient_check,
)


def toy(limit=3):
    layer = th.nn.Linear(3, 2)
    optimizer = th.optim.Adam(layer.parameters(), lr=0.1)
    model = types.SimpleNamespace(max_consecutive_nonfinite=limit, num_timesteps=7)
    return layer, optimizer, model


def one_step(layer, optimizer, model, scale=1.0, max_grad_norm=0.5):
    optimizer.zero_grad()
    loss = (layer(th.ones(1, 3)) * scale).sum()
    loss.backward()
    if guarded_gradient_check(model, layer.parameters(), max_grad_norm, loss=loss, optimizer=optimizer):
        optimizer.step()
        return True
    return False


@pytest.mark.parametrize("max_grad_norm", [0.5, None])
@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_a_non_finite_step_changes_nothing_and_is_counted(max_grad_norm, bad):
    layer, optimizer, model = toy()
    assert one_step(layer, optimizer, model, max_grad_norm=max_grad_norm)
    parameters = copy.deepcopy(layer.state_dict())
    optimizer_state = copy.deepcopy(optimizer.state_dict())
    assert not one_step(layer, optimizer, model, scale=bad, max_grad_norm=max_grad_norm)
    for name, value in layer.state_dict().items():
        assert th.equal(value, parameters[name])
    assert all(parameter.grad is None or not parameter.grad.any() for parameter in layer.parameters())
    for key, state in optimizer.state_dict()["state"].items():
        for name, value in state.items():
            assert th.equal(value, optimizer_state["state"][key][name])
    assert model.n_skipped_steps == 1 and model._consecutive_nonfinite_steps == 1
    assert one_step(layer, optimizer, model, max_grad_norm=max_grad_norm)  # training goes on
    assert model.n_skipped_steps == 1 and model._consecutive_nonfinite_steps == 0


def test_finite_steps_are_exactly_clip_grad_norm():
    layer, optimizer, model = toy()
    reference = copy.deepcopy(layer)
    reference_optimizer = th.optim.Adam(reference.parameters(), lr=0.1)
    for scale in (1.0, 5.0, -3.0):
        assert one_step(layer, optimizer, model, scale=scale)
        reference_optimizer.zero_grad()
        (reference(th.ones(1, 3)) * scale).sum().backward()
        th.nn.utils.clip_grad_norm_(reference.parameters(), 0.5)
        reference_optimizer.step()
    for name, value in layer.state_dict().items():
        assert th.equal(value, reference.state_dict()[name])


def test_overflowing_gradient_norm_counts_as_non_finite():
    layer, optimizer, model = toy()
    assert not one_step(layer, optimizer, model, scale=1e30, max_grad_norm=None)  # |g|^2 overflows float32


def test_a_streak_stops_with_a_clear_error_and_an_emergency_save(tmp_path, monkeypatch):
    from stable_baselines3 import DQN

    monkeypatch.setenv(EMERGENCY_DIR_VARIABLE, str(tmp_path))
    model = DQN("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=[4]), buffer_size=100)
    model.max_consecutive_nonfinite = 2
    loss = th.tensor(float("nan"))
    parameters = list(model.policy.parameters())
    assert not guarded_gradient_check(model, parameters, 0.5, loss=loss)
    with pytest.raises(NonFiniteTrainingError, match="2 consecutive gradient steps had a non-finite") as raised:
        guarded_gradient_check(model, parameters, 0.5, loss=loss)
    assert raised.value.checkpoint_path == emergency_save_path(model) and raised.value.checkpoint_path.is_file()
    assert raised.value.skipped_steps == 2 and str(tmp_path) in str(raised.value)
    assert isinstance(raised.value, FloatingPointError)


def test_no_limit_never_stops():
    layer, optimizer, model = toy(limit=None)
    for _ in range(30):
        assert not one_step(layer, optimizer, model, scale=float("nan"))
    assert model.n_skipped_steps == 30


@pytest.mark.parametrize("value", [0, -1, 2.5, True, "10"])
def test_bad_limits_are_refused(value):
    with pytest.raises(ValueError, match="max_consecutive_nonfinite=.* must be a positive integer"):
        check_max_consecutive_nonfinite(value)


def test_good_limits():
    assert check_max_consecutive_nonfinite(None) is None
    assert check_max_consecutive_nonfinite(np.int64(4)) == 4
