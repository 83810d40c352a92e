"""The DRO step's scale (qp_eta, "auto"), its diagnostics, and the driqn-qp-only control (issue 16)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import usv_nav  # noqa: F401  (registers the environments)
from stable_baselines3.common.logger import configure

from sb3_driqn import DRIQN
from sb3_driqn.common.qp import SimplexQPSolver
from sb3_driqn.driqn.driqn import AUTO_ETA, QP_ONLY_CONTROL
from sb3_driqn.driqn.substitution import optimizer_step_sizes


def _problem(seed: int = 0, n_groups: int = 3, dimension: int = 20):
    rng = np.random.default_rng(seed)
    gradients = rng.normal(size=(n_groups, dimension))
    losses = rng.uniform(0.5, 2.0, size=n_groups)
    return gradients, losses


@pytest.mark.parametrize("seed", range(5))
def test_a_tiny_eta_puts_lambda_on_the_highest_loss_group(seed):
    gradients, losses = _problem(seed)
    weights = SimplexQPSolver("exact", eta=1e-9).solve(gradients, losses).weights
    assert weights[np.argmax(losses)] == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("seed", range(5))
def test_a_huge_eta_gives_the_minimum_norm_point(seed):
    gradients, losses = _problem(seed)
    weights = SimplexQPSolver("exact", eta=1e9).solve(gradients, losses).weights
    # the minimum-norm point of the convex hull of the rows, independent of the losses
    reference = SimplexQPSolver("exact", eta=1.0).solve(gradients, np.zeros_like(losses)).weights
    assert np.linalg.norm(weights @ gradients - reference @ gradients) < 1e-6 * np.linalg.norm(gradients)


@pytest.mark.parametrize("seed", range(5))
def test_lambda_moves_monotonically_from_the_worst_group_to_the_minimum_norm_point(seed):
    gradients, losses = _problem(seed, n_groups=2)
    worst = int(np.argmax(losses))
    weights_on_worst = [
        SimplexQPSolver("exact", eta=eta).solve(gradients, losses).weights[worst] for eta in np.logspace(-6, 6, 49)
    ]
    assert weights_on_worst[0] == pytest.approx(1.0)
    assert all(later <= earlier + 1e-12 for earlier, later in zip(weights_on_worst, weights_on_worst[1:]))
    assert weights_on_worst[-1] < 1.0


def test_adam_step_sizes_match_a_hand_computation():
    layer = th.nn.Linear(3, 2)
    optimizer = th.optim.Adam(layer.parameters(), lr=0.01, betas=(0.9, 0.99), eps=1e-6)
    parameters = list(layer.parameters())
    incoming = th.arange(1.0, 9.0) / 10  # 6 weights + 2 biases
    # before any step: v_hat = g^2, so the step per unit gradient is lr / (|g| + eps)
    expected = 0.01 / (incoming.double().abs() + 1e-6)
    assert th.allclose(optimizer_step_sizes(optimizer, parameters, incoming), expected)
    # after two steps with known gradients
    history = [th.full((8,), 0.5), th.linspace(-1.0, 1.0, 8)]
    for gradient in history:
        optimizer.zero_grad()
        layer.weight.grad = gradient[:6].reshape(2, 3).clone()
        layer.bias.grad = gradient[6:].clone()
        optimizer.step()
    second_moment = th.zeros(8, dtype=th.float64)
    for gradient in history:
        second_moment = 0.99 * second_moment + 0.01 * gradient.double() ** 2
    second_moment = 0.99 * second_moment + 0.01 * incoming.double() ** 2  # this step's update
    expected = 0.01 / ((second_moment / (1 - 0.99**3)).sqrt() + 1e-6)
    assert th.allclose(optimizer_step_sizes(optimizer, parameters, incoming), expected, rtol=1e-5)


def test_sgd_step_size_is_the_learning_rate():
    layer = th.nn.Linear(3, 2)
    optimizer = th.optim.SGD(layer.parameters(), lr=0.05, momentum=0.9)
    sizes = optimizer_step_sizes(optimizer, list(layer.parameters()), th.ones(8))
    assert th.equal(sizes, th.full((8,), 0.05, dtype=th.float64))


def _driqn(**kwargs) -> DRIQN:
    arguments = dict(
        learning_starts=200,
        batch_size=16,
        buffer_size=2_000,
        train_freq=4,
        target_update_interval=500,
        policy_kwargs=dict(net_arch=[16, 16]),
        seed=1,
    )
    arguments.update(kwargs)
    # short episodes: both noise groups show up within a few hundred steps
    return DRIQN("MlpPolicy", gym.make("usv_nav/MarineNavNoisy-Level0.6-v0", max_episode_steps=50), **arguments)


def test_auto_eta_is_the_mass_weighted_adam_step_and_the_gradient_is_g_transpose_lambda():
    model = _driqn(qp_eta=AUTO_ETA)
    model.set_logger(configure(None, []))
    model.learn(400)
    parameters = model._output_parameters()
    gradients = th.randn(2, sum(parameter.numel() for parameter in parameters), dtype=th.float32)
    step_sizes = optimizer_step_sizes(model.policy.optimizer, parameters, gradients.mean(dim=0))
    mass = gradients.double().pow(2).sum(dim=0)
    assert model._step_scale(parameters, gradients) == pytest.approx(float((step_sizes * mass).sum() / mass.sum()))
    result = model._solve(parameters, gradients, np.array([1.0, 1.2]))
    assert model.qp_solver.eta == model._last_qp_eta < 1e-2  # Adam at lr 1e-4: far below the paper's eta = 1
    written = model._substituted_gradient(result)
    assert th.allclose(written, th.as_tensor(result.weights, dtype=th.float32) @ gradients, atol=1e-6)


def test_numeric_eta_still_writes_eta_times_g_transpose_lambda():
    model = _driqn(qp_eta=0.5)
    parameters = model._output_parameters()
    gradients = th.randn(2, sum(parameter.numel() for parameter in parameters))
    result = model._solve(parameters, gradients, np.array([1.0, 1.2]))
    expected = 0.5 * (th.as_tensor(result.weights, dtype=th.float32) @ gradients)
    assert th.allclose(model._substituted_gradient(result), expected, atol=1e-6)


def test_diagnostics_are_logged_and_lambda_means_sum_to_one():
    model = _driqn(qp_eta=AUTO_ETA)
    logger = configure(None, [])
    model.set_logger(logger)
    seen = []
    original_dump = logger.dump

    def dump(step=0):
        seen.append(dict(logger.name_to_value))
        original_dump(step)

    logger.dump = dump
    model.learn(900, log_interval=1)
    assert seen, "the logger never dumped"
    two_groups = []
    for values in seen:
        if "train/lambda_0" not in values:
            continue
        lambdas = [values[key] for key in values if key.startswith("train/lambda_") and key[len("train/lambda_") :].isdigit()]
        assert sum(lambdas) == pytest.approx(1.0, abs=1e-9)
        assert 0.0 <= values["train/lambda_entropy"] <= np.log(2) + 1e-9
        assert 0.5 - 1e-9 <= values["train/lambda_max"] <= 1.0 + 1e-9
        assert 0.0 <= values["train/lambda_max_ge_0.9"] <= 1.0
        assert values["train/qp_eta"] > 0
        if "train/qp_loss_share" in values:  # windows with steps that sampled both groups
            two_groups.append(values)
            assert 0.0 <= values["train/qp_loss_share"] <= 1.0
            assert -1.0 <= values["train/group_grad_cosine"] <= 1.0
            assert values["train/highest_loss_group"] in (0, 1)
            assert 0.0 <= values["train/highest_loss_group_weight"] <= 1.0
    assert two_groups, "no logged window had both groups"


def test_split_batches_add_up_to_the_batch_size():
    model = _driqn(group_batch_size="split")
    model.set_logger(configure(None, []))
    model.learn(300)
    buffer = model.replay_buffer
    for batch_size, expected in ((16, [8, 8]), (33, [17, 16])):
        groups, sizes, samples = buffer.sample_groups_split(batch_size)
        assert groups == [0, 1] and sizes == expected and samples.rewards.shape[0] == batch_size


def test_the_qp_only_control_follows_iqns_learning_rate_and_batch():
    model = _driqn(learning_rate=3e-4, **QP_ONLY_CONTROL)
    model.set_logger(configure(None, []))
    model.learn(300)
    rates = {group["name"]: group["lr"] for group in model.policy.optimizer.param_groups}
    assert rates == {"body": 3e-4, "output_layer": 3e-4}
    group_ids, _, _, _, stepped = model._gradient_step(model.batch_size)
    assert stepped and group_ids == [0, 1]


def test_auto_eta_and_split_survive_save_and_load(tmp_path):
    model = _driqn(qp_eta=AUTO_ETA, group_batch_size="split")
    model.set_logger(configure(None, []))
    model.learn(300)
    model.save(tmp_path / "model.zip")
    loaded = DRIQN.load(tmp_path / "model.zip", env=gym.make("usv_nav/MarineNavNoisy-Level0.6-v0"))
    assert loaded.qp_eta == AUTO_ETA and loaded.group_batch_size == "split"
    loaded.set_logger(configure(None, []))
    loaded.learn(100, reset_num_timesteps=False)


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        ({"qp_eta": "fast"}, "qp_eta"),
        ({"qp_eta": 0.0}, "qp_eta"),
        ({"qp_eta": True}, "qp_eta"),
        ({"group_batch_size": "half"}, "group_batch_size"),
        ({"group_batch_size": 0}, "group_batch_size"),
        ({"qp_eta": "auto", "policy_kwargs": dict(optimizer_class=th.optim.Adagrad)}, "Adagrad"),
    ],
)
def test_bad_arguments_name_what_to_fix(arguments, message):
    with pytest.raises(ValueError, match=message):
        _driqn(**arguments)


def test_the_control_is_the_same_everywhere():
    from sb3_driqn.cli import _DRIQN_QP_ONLY_OVERRIDES
    from sb3_driqn.experiments.presets import METHODS
    from sb3_driqn.hyperparams import load_hyperparams

    assert _DRIQN_QP_ONLY_OVERRIDES == QP_ONLY_CONTROL
    assert dict(METHODS["DRIQN-QP-only"].algo_kwargs) == QP_ONLY_CONTROL
    for env_id in ("usv_nav/MarineNavNoisy-v0", "CartPole-v1"):
        control, driqn = load_hyperparams("driqn-qp-only", env_id), load_hyperparams("driqn", env_id)
        assert {key: control[key] for key in QP_ONLY_CONTROL} == QP_ONLY_CONTROL

        def without_control(entry):
            return {key: value for key, value in entry.items() if key not in QP_ONLY_CONTROL}

        assert without_control(control) == without_control(driqn)


def test_no_substitution_takes_the_mean_loss_gradient_of_the_balanced_batch():
    """``substitution="none"`` (the IQN-balanced control): no QP; the gradient is that of IQN's loss over the
    split batch, and lambda is each group's share of it."""
    model = _driqn(substitution="none", group_batch_size="split", body_learning_rate="learning_rate", max_grad_norm=1e6)
    model.set_logger(configure(None, []))
    model.learn(400)
    assert model.logger.name_to_value["train/lambda_0"] == pytest.approx(0.5)
    numpy_state, torch_state = np.random.get_state(), th.get_rng_state()
    captured: dict[str, list[th.Tensor]] = {}
    parameters = [parameter for parameter in model.quantile_net.parameters()]
    model.policy.optimizer.step = lambda *args, **kwargs: captured.setdefault("grads", [p.grad.clone() for p in parameters])
    group_ids, _, _, result, stepped = model._gradient_step(model.batch_size)
    assert stepped and group_ids == [0, 1] and result.backend == "none" and result.weights.tolist() == [0.5, 0.5]
    np.random.set_state(numpy_state)
    th.set_rng_state(torch_state)
    _, sizes, replay_data = model.replay_buffer.sample_groups_split(model.batch_size)
    assert sizes == [8, 8]
    model.policy.optimizer.zero_grad()
    model._compute_quantile_loss(replay_data).backward()
    for written, expected in zip(captured["grads"], (parameter.grad for parameter in parameters), strict=True):
        assert th.allclose(written, expected, atol=1e-6, rtol=1e-5)


def _cosines_from_rows(rows: np.ndarray) -> float:
    norms = np.linalg.norm(rows, axis=1)
    pairs = [(i, j) for i in range(len(rows)) for j in range(i + 1, len(rows)) if norms[i] > 0 and norms[j] > 0]
    return float(np.mean([rows[i] @ rows[j] / (norms[i] * norms[j]) for i, j in pairs]))


@pytest.mark.parametrize("nan_group", [None, 1])
def test_the_step_diagnostics_from_the_qps_gram_equal_those_from_the_gradients(nan_group):
    """The loss share and the mean cosine, taken from the QP's P (which the solve computed once), equal their
    definitions on the rows of G of the groups with a finite loss; a zero row enters no cosine."""
    from sb3_driqn.driqn.driqn import _StepDiagnostics

    gradients, losses = _problem(3, n_groups=4)
    gradients[2] = 0.0  # a group whose gradient vanished
    if nan_group is not None:
        losses[nan_group] = np.nan
    solver = SimplexQPSolver("exact", eta=0.7)
    result = solver.solve(th.as_tensor(gradients), losses)
    np.testing.assert_allclose(result.gram, gradients @ gradients.T, rtol=1e-12, atol=1e-12)
    diagnostics = _StepDiagnostics()
    diagnostics.add([0, 1, 2, 3], result.weights, losses, result.gram, 0.7)
    means = diagnostics.means([0, 1, 2, 3])
    valid = np.isfinite(losses)
    rows, weights = gradients[valid], result.weights[valid]
    loss_term = abs(weights @ (losses[valid] - losses[valid].mean()))
    quadratic_term = 0.5 * 0.7 * np.sum((weights @ rows) ** 2)
    assert means["qp_loss_share"] == pytest.approx(loss_term / (loss_term + quadratic_term), rel=1e-10)
    assert means["group_grad_cosine"] == pytest.approx(_cosines_from_rows(rows), rel=1e-10)
    assert means["qp_eta"] == 0.7


def test_the_step_diagnostics_without_a_qp_leave_out_the_gradient_terms():
    from sb3_driqn.driqn.driqn import _StepDiagnostics

    diagnostics = _StepDiagnostics()
    diagnostics.add([0, 1], np.array([0.5, 0.5]), np.array([1.0, 2.0]), None, float("nan"))
    means = diagnostics.means([0, 1])
    assert "qp_loss_share" not in means and "group_grad_cosine" not in means and "qp_eta" not in means
    assert means["lambda_0"] == means["lambda_1"] == 0.5 and means["highest_loss_group_weight"] == 0.5
