"""``DRIQN(group_weights="online")``, Sagawa et al.'s (2020) online group DRO weights on DRIQN's grouped batches: the
weight update against an independent computation of the paper's rule, every parameter's gradient against the
gradient of ``sum_g q_g L_g``, the weights through save/load and an exact checkpoint resume, bad arguments, and the
leaf module :mod:`sb3_driqn.common.group_dro` alone."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import usv_nav  # noqa: F401  (registers the environments)
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_driqn import DRIQN
from sb3_driqn.common.checkpoint import TrainingCheckpointCallback, resume_training
from sb3_driqn.common.group_dro import initial_log_weights, online_group_weights_step
from tests.driqn.test_driqn import SMALL, GroupedCartPole, _concatenate, filled_model, make_model, poison_first_rows


def sagawa_update(weights: np.ndarray, losses: np.ndarray, step_size: float) -> np.ndarray:
    """Algorithm 1 of Sagawa et al. (2020), every group present: ``q_g <- q_g exp(eta_q L_g)``, then renormalised."""
    updated = weights * np.exp(step_size * losses)
    return updated / updated.sum()


# -- the rule alone ----------------------------------------------------------------------------------------------------


def test_the_update_is_sagawas_rule_step_after_step():
    rng = np.random.default_rng(0)
    log_weights = initial_log_weights(3)
    expected = np.full(3, 1 / 3)
    for _ in range(20):
        losses = rng.uniform(0.0, 5.0, size=3)
        step = online_group_weights_step(log_weights, [0, 1, 2], losses, 0.3)
        expected = sagawa_update(expected, losses, 0.3)
        np.testing.assert_allclose(step.group_weights, expected, rtol=1e-12)
        np.testing.assert_allclose(step.weights, expected, rtol=1e-12)  # every group present: the loss weights are q
        log_weights = step.log_weights
    assert not np.allclose(expected, 1 / 3, atol=0.05), "the losses moved the weights"


def test_an_absent_or_non_finite_group_keeps_its_weight_and_the_others_share_their_mass():
    weights = np.array([0.5, 0.3, 0.2])
    losses = np.array([1.0, 4.0])
    step = online_group_weights_step(np.log(weights), [0, 2], losses, 0.5)  # group 1 not in the step
    shared = sagawa_update(weights[[0, 2]] / 0.7, losses, 0.5)
    np.testing.assert_allclose(step.group_weights, [0.7 * shared[0], 0.3, 0.7 * shared[1]], rtol=1e-12)
    np.testing.assert_allclose(step.weights, shared, rtol=1e-12)
    nan_step = online_group_weights_step(np.log(weights), [0, 1, 2], np.array([1.0, np.nan, 4.0]), 0.5)
    np.testing.assert_allclose(nan_step.group_weights, step.group_weights, rtol=1e-12)
    assert nan_step.weights[1] == 0 and nan_step.active.tolist() == [True, False, True]
    none = online_group_weights_step(np.log(weights), [0, 1], np.array([np.nan, np.inf]), 0.5)
    assert not none.active.any() and none.weights.tolist() == [0, 0]


def test_groups_start_uniform_and_a_new_group_enters_at_one_over_j():
    step = online_group_weights_step(initial_log_weights(None), [0, 2], np.zeros(2), 0.1)
    assert step.group_weights.tolist() == pytest.approx([0.5, 0.0, 0.5])  # id 1 not seen: no weight yet
    known = np.array([np.log(0.8), -np.inf, np.log(0.2)])  # id 1 not known yet
    step = online_group_weights_step(known, [0, 1, 2, 3], np.zeros(4), 0.1)  # ids 1 and 3 enter
    np.testing.assert_allclose(step.group_weights, [0.8 * 2 / 4, 0.25, 0.2 * 2 / 4, 0.25], rtol=1e-12)


def test_a_long_losing_group_keeps_a_positive_weight_and_can_come_back():
    """1e5 steps of a loss gap of 1 at eta_q = 0.01 take q_1 to exp(-1000): 0.0 in float64 by the product rule, from
    where it could never come back; in log space it is exact and recovers when the gap turns."""
    log_weights = initial_log_weights(2)
    for _ in range(2):  # two rounds of 50,000 equal steps, as 2 x 50,000 steps of the rule
        log_weights = online_group_weights_step(log_weights, [0, 1], np.array([5e4, 0.0]), 0.01).log_weights
    assert log_weights[1] == pytest.approx(-1000.0, rel=1e-9) and np.exp(log_weights[1]) == 0.0
    log_weights = online_group_weights_step(log_weights, [0, 1], np.array([0.0, 1.5e5]), 0.01).log_weights
    np.testing.assert_allclose(np.exp(log_weights), sagawa_update(np.array([0.5, 0.5]), np.array([0.0, 5e4]), 0.01))


# -- the model ---------------------------------------------------------------------------------------------------------


def test_a_step_updates_q_by_the_rule_and_every_gradient_is_that_of_the_weighted_loss():
    model = filled_model(group_weights="online", group_weights_step_size=0.3, group_batch_size=16)
    model.group_log_weights = np.log(np.array([0.5, 0.2, 0.3]))  # a known state, not uniform
    before = model.online_group_weights.copy()
    numpy_state, torch_state = np.random.get_state(), th.get_rng_state()
    model.policy.optimizer.step = lambda *args, **kwargs: None  # keep the parameters fixed
    model.policy.set_training_mode(True)
    group_ids, group_losses_logged, _, result, stepped = model._gradient_step(16)
    assert stepped and group_ids == [0, 1, 2] and result.status == "online"
    gradients = [parameter.grad.clone() for parameter in model.quantile_net.parameters()]

    np.random.set_state(numpy_state)
    th.set_rng_state(torch_state)
    batches = model.replay_buffer.sample_groups(16)
    per_sample = model._compute_quantile_loss(_concatenate(batches), reduction="none")  # the same random fractions
    group_losses = th.stack([chunk.mean() for chunk in th.split(per_sample, [16, 16, 16])])
    losses = group_losses.detach().double().numpy()
    np.testing.assert_array_equal(losses, group_losses_logged)
    expected = sagawa_update(before, losses, 0.3)
    np.testing.assert_allclose(model.online_group_weights, expected, rtol=1e-12)
    np.testing.assert_allclose(result.weights, expected, rtol=1e-12)
    assert not np.allclose(expected, before, rtol=1e-3), "the step moved q"
    robust_loss = (th.as_tensor(expected, dtype=group_losses.dtype) * group_losses).sum()
    parameters = list(model.quantile_net.parameters())
    for got, want in zip(gradients, th.autograd.grad(robust_loss, parameters), strict=True):
        assert th.allclose(got, want, rtol=1e-5, atol=1e-7), (got - want).abs().max()


def test_training_logs_the_steps_weights_as_lambda_and_solves_no_qp(tmp_path):
    model = make_model(learning_starts=100, train_freq=2, group_weights="online", group_weights_step_size=0.5)
    model.qp_solver.solve = lambda *args: pytest.fail("group_weights='online' must not solve the QP")
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(400)
    values = model.logger.name_to_value
    weights = [values[f"train/lambda_{group}"] for group in range(3)]
    assert sum(weights) == pytest.approx(1.0) and min(weights) > 0
    assert values["train/qp_status"] == "online" and values["train/qp_fallbacks"] == 0
    assert model.online_group_weights.sum() == pytest.approx(1.0) and not np.allclose(model.online_group_weights, 1 / 3)


def test_a_non_finite_group_is_dropped_and_keeps_its_weight_and_a_skipped_step_keeps_q():
    model = filled_model(group_weights="online", max_grad_norm=0.5)
    model.group_log_weights = np.log(np.array([0.2, 0.3, 0.5]))
    bad_rows = poison_first_rows(model, 8)  # the first group (8 samples each) becomes NaN
    before = [p.clone() for p in model.policy.parameters()]
    _, losses, _, result, stepped = model._gradient_step(8)
    assert stepped and np.isnan(losses[0]) and result.weights[0] == 0
    np.testing.assert_allclose(result.weights[1:], sagawa_update(np.array([0.3, 0.5]) / 0.8, losses[1:], 0.01))
    assert model.online_group_weights[0] == pytest.approx(0.2, rel=1e-12)
    assert all(th.isfinite(p).all() for p in model.policy.parameters())
    assert not all(th.equal(a, b) for a, b in zip(before, model.policy.parameters()))

    bad_rows["count"] = 24  # every group: the step is skipped, q and the parameters stay
    weights, before = model.group_log_weights.copy(), [p.clone() for p in model.policy.parameters()]
    with pytest.warns(UserWarning, match="non-finite loss of every group"):
        _, _, _, result, stepped = model._gradient_step(8)
    assert not stepped and result.status == "no_valid_groups" and model.n_skipped_steps == 1
    np.testing.assert_array_equal(model.group_log_weights, weights)
    assert all(th.equal(a, b) for a, b in zip(before, model.policy.parameters()))


def test_the_weights_survive_save_and_load_and_the_next_step_starts_from_them(tmp_path):
    model = make_model(learning_starts=50, group_weights="online", group_weights_step_size=0.2)
    model.learn(300)
    assert not np.allclose(model.online_group_weights, 1 / 3, atol=1e-3)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = DRIQN.load(tmp_path / "model.zip", env=GroupedCartPole(3))
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert (loaded.group_weights, loaded.group_weights_step_size) == ("online", 0.2)
    np.testing.assert_array_equal(loaded.group_log_weights, model.group_log_weights)
    numpy_state, torch_state = np.random.get_state(), th.get_rng_state()
    model._gradient_step(8)
    np.random.set_state(numpy_state)
    th.set_rng_state(torch_state)
    loaded._gradient_step(8)
    np.testing.assert_array_equal(loaded.group_log_weights, model.group_log_weights)
    for a, b in zip(model.policy.state_dict().values(), loaded.policy.state_dict().values(), strict=True):
        assert th.equal(a, b)
    qp = make_model()
    qp.save(tmp_path / "qp.zip")
    assert DRIQN.load(tmp_path / "qp.zip").online_group_weights is None


class StopAt(Exception):
    pass


def _navigation_model() -> DRIQN:
    th.set_num_threads(1)
    env = DummyVecEnv([lambda: Monitor(gym.make("usv_nav/MarineNavNoisy-v0", max_episode_steps=30))])
    arguments = dict(learning_starts=48, buffer_size=1000, batch_size=8, train_freq=4, target_update_interval=40, seed=3)
    return DRIQN("MlpPolicy", env, group_weights="online", group_weights_step_size=0.5, **{**SMALL, **arguments})


def test_a_run_resumed_from_a_checkpoint_ends_with_the_same_weights_bit_for_bit(tmp_path):
    from stable_baselines3.common.callbacks import BaseCallback

    class Interrupt(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps >= 200:
                raise StopAt
            return True

    straight = _navigation_model()
    straight.learn(320)
    interrupted = _navigation_model()
    with pytest.raises(StopAt):
        interrupted.learn(320, callback=[TrainingCheckpointCallback(160, tmp_path), Interrupt()])
    resumed = resume_training(tmp_path, 320)
    assert resumed.num_timesteps == straight.num_timesteps == 320 and resumed._n_updates == straight._n_updates
    np.testing.assert_array_equal(resumed.group_log_weights, straight.group_log_weights)
    assert not np.allclose(straight.online_group_weights, 0.5, atol=1e-3), "the weights moved"
    for name, value in straight.policy.state_dict().items():
        assert th.equal(value, resumed.policy.state_dict()[name]), name
    first, second = straight.policy.optimizer.state_dict(), resumed.policy.optimizer.state_dict()
    for key, state in first["state"].items():
        for name, value in state.items():
            assert th.equal(value, second["state"][key][name]), f"optimizer state {key}/{name}"


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (dict(group_weights="sagawa"), r"group_weights='sagawa' is not supported; choose one of \('qp', 'online'\)"),
        (dict(group_weights="online", group_weights_step_size=0), "group_weights_step_size=0 must be a finite number > 0"),
        (dict(group_weights="online", group_weights_step_size=-0.1), "group_weights_step_size=-0.1 must be"),
        (dict(group_weights="online", group_weights_step_size=float("inf")), "group_weights_step_size=inf must be"),
        (dict(group_weights="online", group_weights_step_size=True), "group_weights_step_size=True must be"),
        (dict(group_weights_step_size=0.1), r"group_weights_step_size=0.1 is used only by group_weights='online'"),
        (dict(group_weights="online", substitution="whole_network"), "substitution='whole_network' contradicts"),
        (dict(group_weights="online", substitution="none"), "substitution='none' contradicts"),
        (dict(group_weights="online", body_loss="mean"), "body_loss='mean' contradicts group_weights='online'"),
        (dict(group_weights="online", body_grad_scale=0.5), "body_grad_scale=0.5 contradicts"),
        (dict(group_weights="online", qp_eta="auto"), "qp_eta='auto' contradicts"),
        (dict(group_weights="online", qp_eta=2.0), "qp_eta=2.0 contradicts"),
    ],
)
def test_bad_arguments_name_what_to_fix(arguments, message):
    with pytest.raises(ValueError, match=message):
        make_model(**arguments)


def test_the_defaults_that_online_needs_are_accepted_when_given():
    model = make_model(
        group_weights="online", substitution="output_layer", body_loss="weighted", body_grad_scale=1, qp_eta=1.0
    )
    assert model.online_group_weights.size == 0  # groups grown on first sight: none known before the first step
    assert (
        DRIQN("MlpPolicy", GroupedCartPole(2), n_groups=4, group_weights="online").online_group_weights.tolist() == [0.25] * 4
    )


def test_the_group_dro_arm_builds_on_the_navigation_entries_and_differs_from_the_controls_only_in_the_weights():
    from sb3_driqn.experiments.presets import METHODS
    from sb3_driqn.hyperparams import load_hyperparams, model_arguments

    arm = dict(METHODS["IQN-GroupDRO"].algo_kwargs)
    # the learning rates and the balanced batches of DRIQN-QP-only (and of IQN-balanced, which adds substitution="none")
    assert {key: value for key, value in arm.items() if not key.startswith("group_weights")} == dict(
        METHODS["DRIQN-QP-only"].algo_kwargs
    )
    assert (arm["group_weights"], arm["group_weights_step_size"]) == ("online", 0.01)
    arguments = model_arguments(load_hyperparams("driqn", "usv_nav/MarineNavNoisy-Level0.6-v0"), arm)
    kwargs = {**arguments.kwargs, "buffer_size": 1000, "learning_starts": 100}
    model = DRIQN(arguments.policy, gym.make("usv_nav/MarineNavNoisy-Level0.6-v0"), **kwargs)
    assert (model.group_weights, model.group_weights_step_size, model.group_batch_size) == ("online", 0.01, "split")
    assert model.body_learning_rate == "learning_rate" and model.online_group_weights.size == 0
