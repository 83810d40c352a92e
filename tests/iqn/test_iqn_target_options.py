"""IQN's target options for the stable-learning study: the next action from the online network (double Q), from
the evenly spaced fractions, and the advantage-learning operator, each against a direct computation."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from sb3_driqn import DRIQN, IQN
from sb3_driqn.common.risk import evenly_spaced_fractions
from sb3_driqn.iqn import quantile_huber_loss

N, K, N_TARGET, BATCH = 5, 9, 7, 12


def make_model(**kwargs):
    model = IQN(
        "MlpPolicy",
        "CartPole-v1",
        n_quantiles=N,
        n_target_quantiles=N_TARGET,
        n_policy_quantiles=K,
        gamma=0.9,
        buffer_size=100,
        policy_kwargs=dict(net_arch=[16]),
        seed=3,
        **kwargs,
    )
    with th.no_grad():  # online and target networks differ, so that the wrong one would show
        for parameter in model.quantile_net_target.parameters():
            parameter.add_(0.5 * th.randn_like(parameter))
    return model


def batch(seed=0):
    rng = np.random.default_rng(seed)
    as_tensor = lambda array: th.as_tensor(array, dtype=th.float32)  # noqa: E731
    return ReplayBufferSamples(
        observations=as_tensor(rng.normal(size=(BATCH, 4))),
        actions=th.as_tensor(rng.integers(0, 2, size=(BATCH, 1))),
        next_observations=as_tensor(rng.normal(size=(BATCH, 4))),
        dones=as_tensor(rng.integers(0, 2, size=(BATCH, 1))),
        rewards=as_tensor(rng.normal(size=(BATCH, 1))),
        discounts=None,
    )


def direct_loss(model, data, next_action="target", alpha=0.0):
    th.manual_seed(7)
    current_fractions, policy_fractions, target_fractions = th.rand(BATCH, N + K + N_TARGET).split([N, K, N_TARGET], dim=1)
    rows = th.arange(BATCH)
    with th.no_grad():
        if next_action == "target":
            chooser = model.quantile_net_target(data.next_observations, policy_fractions)
        elif next_action == "online":
            chooser = model.quantile_net(data.next_observations, policy_fractions)
        else:
            chooser = model.quantile_net_target(data.next_observations, evenly_spaced_fractions(K, BATCH))
        a_star = chooser.mean(dim=1).argmax(dim=1)
        next_quantiles = model.quantile_net_target(data.next_observations, target_fractions)[rows, :, a_star]
        target = data.rewards + 0.9 * (1 - data.dones) * next_quantiles
        values = model.quantile_net_target(data.observations, evenly_spaced_fractions(K, BATCH)).mean(dim=1)
        gap = values.max(dim=1).values - values[rows, data.actions.flatten()]
        target = target - alpha * gap.view(BATCH, 1)
    current = model.quantile_net(data.observations, current_fractions)[rows, :, data.actions.flatten()]
    return quantile_huber_loss(current, target, current_fractions, reduction="none"), a_star


@pytest.mark.parametrize("next_action", ["target", "online", "evenly_spaced"])
@pytest.mark.parametrize("alpha", [0.0, 0.9])
def test_the_loss_matches_a_direct_computation(next_action, alpha):
    model = make_model(next_action=next_action, advantage_learning=alpha)
    data = batch()
    th.manual_seed(7)
    loss = model._compute_quantile_loss(data, reduction="none")
    expected, _ = direct_loss(model, data, next_action, alpha)
    th.testing.assert_close(loss, expected, rtol=1e-5, atol=1e-6)


def test_the_options_change_the_target():
    data = batch(1)
    _, target_choice = direct_loss(make_model(), data, "target")
    _, online_choice = direct_loss(make_model(), data, "online")
    assert th.any(target_choice != online_choice)  # the online network picks other next actions on this batch
    plain, _ = direct_loss(make_model(), data, "target", 0.0)
    advantage, _ = direct_loss(make_model(), data, "target", 0.9)
    assert not th.allclose(plain, advantage)


def test_the_default_is_the_papers_target_bit_for_bit():
    model, data = make_model(), batch(2)
    th.manual_seed(7)
    default = model._compute_quantile_loss(data, reduction="none")
    expected, _ = direct_loss(model, data)
    assert model.next_action == "target" and model.advantage_learning == 0.0
    th.testing.assert_close(default, expected, rtol=0, atol=0)


@pytest.mark.filterwarnings("ignore:transition without info")
@pytest.mark.parametrize("algo", [IQN, DRIQN])
def test_the_options_train_save_and_load(algo, tmp_path):
    model = algo("MlpPolicy", "CartPole-v1", next_action="online", advantage_learning=0.5, learning_starts=50, seed=0)
    model.learn(120)
    model.save(tmp_path / "model.zip")
    loaded = algo.load(tmp_path / "model.zip")
    assert loaded.next_action == "online" and loaded.advantage_learning == 0.5


def test_models_saved_before_the_options_load_with_the_papers_target():
    from pathlib import Path

    from sb3_driqn import DRIQN

    # a model saved at 6f4c0f2, before next_action and advantage_learning existed (a DRIQN: an IQN subclass)
    fixture = Path(__file__).resolve().parents[1] / "fixtures" / "run-before-issue32" / "model.zip"
    model = DRIQN.load(fixture)
    assert model.next_action == "target" and model.advantage_learning == 0.0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"next_action": "double"}, "next_action='double'; allowed: 'target', 'online', 'evenly_spaced'"),
        ({"advantage_learning": 1.0}, r"advantage_learning=1.0 must be a number in \[0, 1\)"),
        ({"advantage_learning": -0.1}, r"advantage_learning=-0.1 must be a number in \[0, 1\)"),
        ({"advantage_learning": "0.5"}, r"advantage_learning='0.5' must be a number"),
    ],
)
def test_bad_values_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        IQN("MlpPolicy", "CartPole-v1", **kwargs)
