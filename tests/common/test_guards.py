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


# ----------------------------------------------------------------------------------------------------------------------
# In the training loops of IQN and DRIQN
# ----------------------------------------------------------------------------------------------------------------------


class PoisonedLoss:
    """Makes the loss of chosen gradient steps (1-based calls of the loss) NaN."""

    poisoned: frozenset[int] | range = frozenset()

    def _compute_quantile_loss(self, replay_data, reduction="mean"):
        loss = super()._compute_quantile_loss(replay_data, reduction)
        self.loss_calls = getattr(self, "loss_calls", 0) + 1
        return loss * float("nan") if self.loss_calls in self.poisoned else loss


def poisoned_model(algo: str, poisoned, **kwargs):
    import gymnasium as gym
    import usv_nav  # noqa: F401

    from sb3_driqn import DRIQN, IQN

    base = DRIQN if algo == "DRIQN" else IQN
    cls = type(f"Poisoned{algo}", (PoisonedLoss, base), {"poisoned": poisoned})
    arguments = dict(
        learning_starts=20,
        train_freq=4,
        batch_size=8,
        buffer_size=500,
        policy_kwargs=dict(net_arch=[8]),
        n_quantiles=4,
        n_target_quantiles=4,
        n_policy_quantiles=4,
        n_cosines=4,
        seed=0,
    )
    arguments.update(kwargs)
    return cls("MlpPolicy", gym.make("usv_nav/MarineNavNoisy-v0", max_episode_steps=30), **arguments)


@pytest.mark.parametrize("algo", ["IQN", "DRIQN"])
def test_training_skips_the_bad_steps_leaves_the_parameters_and_logs_the_count(algo):
    from stable_baselines3.common.logger import Logger

    model = poisoned_model(algo, frozenset({3, 5}))
    model.set_logger(Logger(folder=None, output_formats=[]))
    stepped, unchanged_over_skips = [], []
    train = model.train

    def checked_train(gradient_steps, batch_size):
        before = copy.deepcopy(model.policy.state_dict())
        adam = copy.deepcopy(model.policy.optimizer.state_dict()["state"])
        skipped = getattr(model, "n_skipped_steps", 0)
        train(gradient_steps, batch_size)
        if model.n_skipped_steps > skipped:
            after = model.policy.state_dict()
            same = all(th.equal(before[name], after[name]) for name in before)
            same &= all(
                th.equal(value, model.policy.optimizer.state_dict()["state"][key][name])
                for key, state in adam.items()
                for name, value in state.items()
            )
            unchanged_over_skips.append(same)
        stepped.append(model.n_skipped_steps)
        assert model.logger.name_to_value["train/skipped_steps"] == model.n_skipped_steps

    model.train = checked_train
    model.learn(60)
    assert model._n_updates == 10 and model.n_skipped_steps == 2 and model._consecutive_nonfinite_steps == 0
    assert unchanged_over_skips == [True, True]
    assert stepped == [0, 0, 1, 1, 2, 2, 2, 2, 2, 2]
    assert all(th.isfinite(value).all() for value in model.policy.state_dict().values())


@pytest.mark.parametrize("algo", ["IQN", "DRIQN"])
def test_a_streak_stops_training_after_a_final_checkpoint(algo, tmp_path):
    from sb3_driqn.common.checkpoint import TrainingCheckpointCallback, find_checkpoint, list_checkpoints

    model = poisoned_model(algo, range(4, 10_000), max_consecutive_nonfinite=3)
    callback = TrainingCheckpointCallback(24, tmp_path)
    with pytest.raises(NonFiniteTrainingError, match="3 consecutive gradient steps had a non-finite") as raised:
        model.learn(200, callback=callback)
    assert model.n_skipped_steps == 3 and model.num_timesteps == 44  # updates at 24, 28, 32 fine, 36, 40, 44 bad
    names = [path.name for path in list_checkpoints(tmp_path)]
    assert names == ["checkpoint_000000000024", "checkpoint_000000000044_nonfinite"]
    assert raised.value.checkpoint_path == tmp_path / "checkpoint_000000000044_nonfinite"
    assert find_checkpoint(tmp_path).name == "checkpoint_000000000024"  # latest: the last regular one
    assert "the last regular checkpoint is" in str(raised.value)


def test_the_cli_reports_a_diverged_run_on_one_line_and_keeps_its_checkpoints(tmp_path, monkeypatch, capsys):
    from sb3_driqn.cli import main
    from sb3_driqn.common.checkpoint import list_checkpoints
    from sb3_driqn.iqn import IQN

    compute = IQN._compute_quantile_loss

    def diverges_after_80_steps(self, replay_data, reduction="mean"):
        loss = compute(self, replay_data, reduction)
        return loss * float("nan") if self.num_timesteps > 80 else loss

    monkeypatch.setattr(IQN, "_compute_quantile_loss", diverges_after_80_steps)
    arguments = ["train", "--algo", "iqn", "--timesteps", "400", "--eval-freq", "0", "--checkpoint-freq", "40"]
    arguments += ["--hyperparams", "learning_starts:20", "buffer_size:500", "max_consecutive_nonfinite:5"]
    assert main([*arguments, "--output", str(tmp_path), "--no-progress"]) == 1
    error = capsys.readouterr().err.strip()
    assert error.startswith("sb3-driqn train: error: training stopped at 100 steps: 5 consecutive gradient steps")
    assert len(error.splitlines()) == 1
    names = [path.name for path in list_checkpoints(tmp_path / "checkpoints")]
    assert names == ["checkpoint_000000000080", "checkpoint_000000000100_nonfinite"]
