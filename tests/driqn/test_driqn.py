"""Tests of DRIQN: gradient substitution against an independent computation, the J = 1 reduction to IQN,
learning-rate groups, logging, save/load and resumed training, failure handling."""

from __future__ import annotations

import csv

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from sb3_driqn import DRIQN, IQN
from sb3_driqn.common.buffers import GroupedReplayBuffer
from sb3_driqn.common.qp import solve_simplex_qp


class GroupedCartPole(gym.Wrapper):
    """CartPole whose episodes belong to one of ``n_groups`` groups (observation offset per group)."""

    def __init__(self, n_groups: int = 2, label: bool = True):
        super().__init__(gym.make("CartPole-v1"))
        self.n_groups, self.label, self.group = n_groups, label, 0

    def _observe(self, observation, info):
        if self.label:
            info["noise_group"] = self.group
        return (observation + 0.3 * self.group).astype(np.float32), info

    def reset(self, **kwargs):
        observation, info = self.env.reset(**kwargs)
        self.group = int(self.env.unwrapped.np_random.integers(self.n_groups))
        return self._observe(observation, info)

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        observation, info = self._observe(observation, info)
        return observation, reward, terminated, truncated, info


SMALL = dict(policy_kwargs=dict(net_arch=[16, 16]), n_quantiles=4, n_target_quantiles=4, n_policy_quantiles=8, n_cosines=8)


def make_model(n_groups=3, seed=0, **kwargs) -> DRIQN:
    arguments = dict(learning_starts=10_000, batch_size=8, buffer_size=2_000, max_grad_norm=None, seed=seed, **SMALL)
    arguments.update(kwargs)
    return DRIQN("MlpPolicy", GroupedCartPole(n_groups), **arguments)


def filled_model(steps=300, **kwargs) -> DRIQN:
    model = make_model(**kwargs)
    model.learn(steps)  # learning_starts > steps: only collects transitions
    return model


def _concatenate(batches) -> ReplayBufferSamples:
    return ReplayBufferSamples(*[None if parts[0] is None else th.cat(parts) for parts in zip(*batches.values())])


def _step_and_independent_expectation(model: DRIQN, group_batch_size: int):
    """Run one DRIQN gradient step (without the optimizer update) and recompute what the gradients must be."""
    np_state, th_state = np.random.get_state(), th.random.get_rng_state()
    model.policy.optimizer.step = lambda *args, **kwargs: None  # keep parameters fixed
    model.policy.set_training_mode(True)
    group_ids, _, _, result, stepped = model._gradient_step(group_batch_size)
    assert stepped
    actual = [parameter.grad.clone() for parameter in model.quantile_net.parameters()]

    np.random.set_state(np_state)
    th.random.set_rng_state(th_state)
    batches = model.replay_buffer.sample_groups(group_batch_size)
    assert list(batches) == group_ids
    per_sample = model._compute_quantile_loss(_concatenate(batches), reduction="none")  # the same random fractions
    sizes = [batch.rewards.shape[0] for batch in batches.values()]
    group_losses = th.stack([chunk.mean() for chunk in th.split(per_sample, sizes)])
    output_parameters = list(model.policy.output_layer.parameters())
    output_ids = {id(parameter) for parameter in output_parameters}
    all_parameters = list(model.quantile_net.parameters())
    substituted = output_parameters if model.substitution == "output_layer" else all_parameters
    rows = []
    for group in range(len(sizes)):  # J separate autograd passes
        gradients = th.autograd.grad(group_losses[group], substituted, retain_graph=True)
        rows.append(th.cat([gradient.reshape(-1) for gradient in gradients]))
    gradient_matrix = th.stack(rows).double()
    reference = solve_simplex_qp(
        gradient_matrix.numpy(), group_losses.detach().double().numpy(), eta=model.qp_eta, backend="exact"
    )
    np.testing.assert_allclose(result.weights, reference.weights, atol=1e-5)
    substituted_gradient = (model.qp_eta * gradient_matrix.T @ th.as_tensor(reference.weights)).float()
    expected = {}
    offset = 0
    for parameter in substituted:
        expected[id(parameter)] = substituted_gradient[offset : offset + parameter.numel()].reshape(parameter.shape)
        offset += parameter.numel()
    if model.substitution == "output_layer":
        weights = th.as_tensor(reference.weights, dtype=th.float32)
        body_loss = (weights * group_losses).sum() if model.body_loss == "weighted" else per_sample.mean()
        body = [parameter for parameter in all_parameters if id(parameter) not in output_ids]
        for parameter, gradient in zip(body, th.autograd.grad(body_loss, body)):
            expected[id(parameter)] = model.body_grad_scale * gradient
    return actual, [expected[id(parameter)] for parameter in all_parameters], result


@pytest.mark.parametrize(
    "options",
    [
        dict(),
        dict(body_loss="mean", body_grad_scale=0.5, qp_eta=2.0),
        dict(qp_backend="clarabel", body_grad_scale=0.0),
        dict(substitution="whole_network", qp_backend="cvxpy"),
    ],
)
def test_gradients_after_a_step_equal_an_independent_computation(options):
    model = filled_model(**{"qp_backend": "exact", **options})
    assert model.replay_buffer.n_groups == 3 and np.all(model.replay_buffer.group_counts() > 0)
    actual, expected, result = _step_and_independent_expectation(model, group_batch_size=16)
    assert len(result.weights) == 3
    for got, want in zip(actual, expected):
        assert th.allclose(got, want, rtol=1e-4, atol=1e-6), (got - want).abs().max()


def test_output_layer_gradient_is_g_transpose_lambda_not_the_mean_gradient():
    model = filled_model(qp_backend="exact", body_loss="mean")
    actual, expected, result = _step_and_independent_expectation(model, group_batch_size=16)
    weight_gradient = model.policy.output_layer.weight.grad
    # the mean-loss gradient of the output layer differs from eta * G^T lambda unless lambda is uniform
    assert not np.allclose(result.weights, 1 / 3, atol=1e-3)
    np.random.seed(0)
    th.manual_seed(0)
    batches = model.replay_buffer.sample_groups(16)
    model.policy.optimizer.zero_grad()
    model._compute_quantile_loss(_concatenate(batches)).backward()
    assert not th.allclose(model.policy.output_layer.weight.grad, weight_gradient, atol=1e-4)


def test_with_one_group_driqn_equals_iqn_exactly():
    arguments = dict(learning_starts=50, batch_size=8, train_freq=1, target_update_interval=100, seed=3, **SMALL)
    iqn = IQN("MlpPolicy", GroupedCartPole(1), **arguments)
    iqn.learn(200)
    driqn = DRIQN("MlpPolicy", GroupedCartPole(1), **arguments)  # the default body rate follows learning_rate
    driqn.learn(200)
    assert driqn._n_updates == iqn._n_updates == 150
    for iqn_parameter, driqn_parameter in zip(iqn.policy.parameters(), driqn.policy.parameters()):
        assert th.equal(iqn_parameter, driqn_parameter)
    # ... and differs as soon as the body has its own schedule (the paper's decay)
    driqn = DRIQN("MlpPolicy", GroupedCartPole(1), body_learning_rate="paper_decay", **arguments)
    driqn.learn(200)
    assert not all(th.equal(a, b) for a, b in zip(iqn.policy.parameters(), driqn.policy.parameters()))


def test_learning_rate_groups_follow_their_schedules():
    model = make_model(learning_starts=20, learning_rate=3e-4)
    names = [group["name"] for group in model.policy.optimizer.param_groups]
    assert names == ["body", "output_layer"]
    body, output = model.policy.optimizer.param_groups
    assert {id(p) for p in output["params"]} == {id(p) for p in model.policy.output_layer.parameters()}
    assert len(body["params"]) + len(output["params"]) == len(list(model.quantile_net.parameters()))
    model.learn(200)
    # the default: learning_rate sets the whole network's rate, as in QR-DQN
    assert output["lr"] == pytest.approx(3e-4) and body["lr"] == pytest.approx(3e-4)
    for paper in ("paper_decay", None):  # None: the default of models saved before 0.2.0
        decayed = make_model(learning_starts=20, learning_rate=3e-4, body_learning_rate=paper)
        decayed.learn(200)
        progress = decayed._current_progress_remaining
        body, output = decayed.policy.optimizer.param_groups
        assert output["lr"] == pytest.approx(3e-4)
        assert body["lr"] == pytest.approx(1e-6 + (1e-4 - 1e-6) * progress, rel=1e-6)
    constant = make_model(learning_starts=20, body_learning_rate=5e-5)
    constant.learn(100)
    assert constant.policy.optimizer.param_groups[0]["lr"] == pytest.approx(5e-5)
    scheduled = make_model(learning_starts=20, body_learning_rate=lambda remaining: 1e-3 * remaining)
    scheduled.learn(100)
    assert scheduled.policy.optimizer.param_groups[0]["lr"] == pytest.approx(1e-3 * scheduled._current_progress_remaining)


def test_training_logs_lambda_losses_counts_solver_time_and_fallbacks(tmp_path):
    model = make_model(n_groups=3, learning_starts=100, train_freq=2, qp_backend="clarabel")
    model.set_logger(configure(str(tmp_path), ["csv", "tensorboard"]))
    model.learn(600, log_interval=1)
    with open(tmp_path / "progress.csv") as handle:
        rows = list(csv.DictReader(handle))
    columns = set(rows[-1])
    for name in ("lambda", "group_loss", "group_count"):
        assert {f"train/{name}_{group}" for group in range(3)} <= columns
    assert {"train/qp_solve_time_ms", "train/qp_fallbacks", "train/dro_loss", "train/body_learning_rate"} <= columns
    last = [row for row in rows if row["train/lambda_0"]][-1]
    weights = [float(last[f"train/lambda_{group}"]) for group in range(3)]
    assert sum(weights) == pytest.approx(1.0, abs=1e-6) and min(weights) >= 0
    counts = [int(float(last[f"train/group_count_{group}"])) for group in range(3)]
    assert 0 < sum(counts) <= 600
    assert float(last["train/qp_fallbacks"]) == 0
    assert any(path.name.startswith("events.out.tfevents") for path in tmp_path.iterdir())


def test_save_load_with_buffer_and_resume(tmp_path):
    model = make_model(learning_starts=50, qp_backend="exact", body_grad_scale=0.5, group_batch_size=4)
    model.learn(300)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    observations = np.stack([model.env.observation_space.sample() for _ in range(5)])

    loaded = DRIQN.load(tmp_path / "model.zip", env=GroupedCartPole(3))
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert isinstance(loaded.replay_buffer, GroupedReplayBuffer)
    assert np.array_equal(loaded.replay_buffer.group_ids, model.replay_buffer.group_ids)
    loaded.replay_buffer.check_consistency()
    assert (loaded.body_grad_scale, loaded.group_batch_size, loaded.qp_backend) == (0.5, 4, "exact")
    assert [group["name"] for group in loaded.policy.optimizer.param_groups] == ["body", "output_layer"]
    for a, b in zip(model.policy.state_dict().values(), loaded.policy.state_dict().values()):
        assert th.equal(a, b)
    assert np.array_equal(
        model.predict(observations, deterministic=True)[0], loaded.predict(observations, deterministic=True)[0]
    )
    updates = loaded._n_updates
    loaded.learn(200, reset_num_timesteps=False)
    assert loaded.num_timesteps == 500 and loaded._n_updates > updates
    assert loaded.replay_buffer.group_counts().sum() == 500
    before = [p.clone() for p in model.policy.parameters()]
    assert not all(th.equal(a, b) for a, b in zip(before, loaded.policy.parameters()))


def test_solver_failure_falls_back_and_training_continues():
    model = make_model(learning_starts=50, qp_backend="cvxpy")

    class Broken:
        def solve(self, gram, losses):
            raise RuntimeError("solver crashed")

    model.qp_solver._problem = lambda n_groups: Broken()
    before = [p.clone() for p in model.policy.parameters()]
    with pytest.warns(RuntimeWarning, match="fallback"):
        model.learn(200)
    assert model.n_qp_fallbacks == model._n_updates > 0
    assert model.qp_solver.fallback_reasons["error:RuntimeError"] == model._n_updates
    assert not all(th.equal(a, b) for a, b in zip(before, model.policy.parameters()))


def test_groups_without_data_are_left_out():
    model = filled_model(n_groups=3)
    # relabel everything stored as group 2 so that groups 0 and 1 are empty... by refilling a fresh buffer
    buffer = GroupedReplayBuffer(100, model.observation_space, model.action_space, device="cpu", n_groups=3)
    for step in range(40):
        group = 0 if step % 2 else 2
        buffer.add(np.zeros((1, 4)), np.zeros((1, 4)), np.array([step % 2]), np.ones(1), np.zeros(1), [{"noise_group": group}])
    model.replay_buffer = buffer
    group_ids, losses, _, result, _ = model._gradient_step(8)
    assert group_ids == [0, 2] and len(result.weights) == 2 and result.weights.sum() == pytest.approx(1.0)


def test_default_buffer_and_argument_validation():
    model = make_model()
    assert type(model.replay_buffer) is GroupedReplayBuffer
    assert model.replay_buffer.group_key == "noise_group"
    with pytest.raises(ValueError, match="qp_backend='mosek'"):
        make_model(qp_backend="mosek")
    with pytest.raises(ValueError, match="substitution='all'"):
        make_model(substitution="all")
    with pytest.raises(ValueError, match="body_loss='max'"):
        make_model(body_loss="max")
    with pytest.raises(ValueError, match="body_grad_scale=-1"):
        make_model(body_grad_scale=-1)
    with pytest.raises(ValueError, match="qp_eta=0"):
        make_model(qp_eta=0)
    with pytest.raises(ValueError, match="group_batch_size=0"):
        make_model(group_batch_size=0)
    with pytest.raises(ValueError, match="body_learning_rate=.fast.: use a float, a schedule, .learning_rate."):
        make_model(body_learning_rate="fast")
    with pytest.raises(ValueError, match="n_steps=3"):
        make_model(n_steps=3)
    with pytest.raises(ValueError, match="GroupedReplayBuffer"):
        make_model(replay_buffer_class=ReplayBuffer)
    with pytest.raises(ValueError, match="n_groups=0"):
        DRIQN("MlpPolicy", GroupedCartPole(2), n_groups=0)


def test_unlabeled_environment_trains_as_one_group():
    model = DRIQN("MlpPolicy", GroupedCartPole(2, label=False), learning_starts=30, batch_size=8, **SMALL)
    with pytest.warns(UserWarning, match="unlabeled"):
        model.learn(100)
    assert list(model.replay_buffer.group_counts()) == [100]


def test_navigation_noise_groups_reach_the_buffer():
    usv_nav = pytest.importorskip("usv_nav")
    env_id = "usv_nav/MarineNavNoisy-Level0.6-v0"
    if env_id not in gym.registry:
        pytest.skip(f"{env_id} is not registered")
    del usv_nav
    model = DRIQN(
        "NavigationPolicy",
        env_id,
        learning_starts=100,
        batch_size=8,
        buffer_size=1_000,
        n_quantiles=4,
        n_target_quantiles=4,
        seed=1,
    )
    model.learn(400)
    counts = model.replay_buffer.group_counts()
    assert counts.sum() == 400 and model.replay_buffer.n_groups <= 2
    assert model._n_updates > 0


def test_several_environments_label_their_own_transitions():
    from stable_baselines3.common.vec_env import DummyVecEnv

    env = DummyVecEnv([lambda: GroupedCartPole(2), lambda: GroupedCartPole(2)])
    model = DRIQN("MlpPolicy", env, learning_starts=40, batch_size=8, buffer_size=400, seed=4, **SMALL)
    model.learn(200)
    buffer = model.replay_buffer
    assert buffer.n_envs == 2 and buffer.group_counts().sum() == 200
    buffer.check_consistency()
    assert set(np.unique(buffer.group_ids[: buffer.pos])) <= {0, 1}
    assert model._n_updates > 0 and model.logger.name_to_value["train/qp_fallbacks"] == 0


def poison_first_rows(model, count: int) -> dict[str, int]:
    """Make the per-sample loss of the first ``count`` rows of every batch NaN (with 8 samples per group, 8 rows are
    the first group); the returned ``{"count": n}`` changes how many rows from the next step on."""
    original = model._compute_quantile_loss
    bad_rows = {"count": count}

    def with_bad_rows(replay_data, reduction="mean"):
        per_sample = original(replay_data, reduction)
        poison = th.ones_like(per_sample)
        poison[: bad_rows["count"]] = float("nan")
        return per_sample * poison

    model._compute_quantile_loss = with_bad_rows
    return bad_rows


def test_non_finite_groups_are_dropped_and_all_non_finite_steps_are_skipped():
    model = filled_model(n_groups=3, qp_backend="exact", max_grad_norm=0.5)
    bad_rows = poison_first_rows(model, 8)  # the first group (8 samples each) becomes NaN
    before = [p.clone() for p in model.policy.parameters()]
    group_ids, losses, _, result, stepped = model._gradient_step(8)
    assert stepped and np.isnan(losses[0]) and result.weights[0] == 0 and result.weights[1:].sum() == pytest.approx(1)
    assert all(th.isfinite(p).all() for p in model.policy.parameters())
    assert not all(th.equal(a, b) for a, b in zip(before, model.policy.parameters()))

    bad_rows["count"] = 24  # every group
    before = [p.clone() for p in model.policy.parameters()]
    with pytest.warns(RuntimeWarning, match="no_valid_groups"):
        _, _, _, result, stepped = model._gradient_step(8)
    assert not stepped and result.status == "no_valid_groups" and model.n_skipped_steps == 1
    assert all(th.equal(a, b) for a, b in zip(before, model.policy.parameters()))


def test_the_mean_loss_control_drops_a_nan_group_instead_of_skipping_the_step():
    """``substitution="none"`` (IQN-balanced): a group whose loss is NaN gets weight 0 and its rows are cut at the
    output layer, so the step is taken on the other groups; before, ``0 * NaN`` reached every gradient and the step
    was skipped. The step equals the mean-loss step over the other groups' rows alone."""
    model = filled_model(n_groups=3, substitution="none", max_grad_norm=0.5)
    model.policy.optimizer.step = lambda *args, **kwargs: None  # compare the gradients the step would apply
    bad_rows = poison_first_rows(model, 8)  # the first group (8 samples each) becomes NaN
    np_state, th_state = np.random.get_state(), th.random.get_rng_state()
    _, losses, _, result, stepped = model._gradient_step(8)
    assert stepped and np.isnan(losses[0]) and model.n_skipped_steps == 0
    assert result.weights[0] == 0 and result.weights[1:] == pytest.approx([0.5, 0.5])
    actual = [parameter.grad.clone() for parameter in model.quantile_net.parameters()]
    assert all(th.isfinite(gradient).all() for gradient in actual)

    bad_rows["count"] = 0
    np.random.set_state(np_state)
    th.random.set_rng_state(th_state)
    batches = model.replay_buffer.sample_groups(8)
    per_sample = model._compute_quantile_loss(_concatenate(batches), reduction="none")  # the same random fractions
    model.policy.optimizer.zero_grad()
    per_sample[8:].mean().backward()
    th.nn.utils.clip_grad_norm_(model.quantile_net.parameters(), 0.5)
    for gradient, parameter in zip(actual, model.quantile_net.parameters()):
        assert th.allclose(gradient, parameter.grad, atol=1e-6)


def test_a_model_saved_with_the_old_default_keeps_the_paper_decay_after_loading(tmp_path):
    """Before 0.2.0 ``body_learning_rate=None`` was the default and meant the paper's decay: a saved model (and
    its checkpoints) must resume with it, while a new model's default follows ``learning_rate``."""
    old = make_model(learning_starts=20, learning_rate=3e-4, body_learning_rate=None)
    old.learn(100)
    old.save(tmp_path / "old.zip")
    loaded = DRIQN.load(tmp_path / "old.zip", env=GroupedCartPole(3))
    assert loaded.body_learning_rate is None
    loaded.learn(100, reset_num_timesteps=False)
    body, output = loaded.policy.optimizer.param_groups
    assert body["lr"] == pytest.approx(1e-6 + (1e-4 - 1e-6) * loaded._current_progress_remaining, rel=1e-6)
    assert output["lr"] == pytest.approx(3e-4)


def test_the_navigation_entries_keep_the_paper_decay_and_cartpole_follows_learning_rate():
    from sb3_driqn.hyperparams import load_hyperparams, model_arguments

    navigation = model_arguments(load_hyperparams("driqn", "usv_nav/MarineNavNoisy-Level0.6-v0")).kwargs
    assert navigation["body_learning_rate"] == "paper_decay"
    assert "body_learning_rate" not in model_arguments(load_hyperparams("driqn", "CartPole-v1")).kwargs


class SlotLabels(BaseCallback):
    """A callback recording, at every call of ``env.step``, the buffer row the transitions go to and each
    environment's ``info["noise_group"]`` (the callback runs before SB3 stores them)."""

    def __init__(self):
        super().__init__()
        self.rows: dict[int, list[int]] = {}

    def _on_step(self) -> bool:
        labels = [int(info["noise_group"]) for info in self.locals["infos"]]
        self.rows[int(self.model.replay_buffer.pos)] = labels
        return True


def test_each_navigation_env_files_its_transitions_under_its_own_episodes_group():
    """Three noisy navigation envs side by side (episodes of 25 steps, each drawing its noise condition): every
    transition is in the group of the episode its own env was running, also when the envs are in different
    groups at the same step and when one env starts an episode of another group while the others go on."""
    import usv_nav  # noqa: F401  (registers the ids)
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    def make():
        return Monitor(gym.make("usv_nav/MarineNavNoisy-v0", max_episode_steps=25, noise=["gaussian", "poisson"], level=0.6))

    env = DummyVecEnv([make, make, make])
    model = DRIQN("MlpPolicy", env, learning_starts=90, batch_size=8, buffer_size=900, train_freq=4, seed=5, **SMALL)
    recorder = SlotLabels()
    model.learn(300, callback=recorder)
    buffer = model.replay_buffer
    assert isinstance(buffer, GroupedReplayBuffer) and buffer.n_envs == 3 and buffer.pos == len(recorder.rows) == 100
    expected = np.array([recorder.rows[row] for row in range(buffer.pos)])
    np.testing.assert_array_equal(buffer.group_ids[: buffer.pos], expected)
    assert np.any(expected.min(axis=1) != expected.max(axis=1)), "no step had envs in different groups"
    changed = expected[1:] != expected[:-1]
    assert np.any(changed.any(axis=1) & ~changed.all(axis=1)), "no env changed group while another kept its own"
    buffer.check_consistency()
    assert model._n_updates > 0
