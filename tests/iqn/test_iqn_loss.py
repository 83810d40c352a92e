"""The quantile Huber loss against a direct element-by-element computation of the METHOD formula, and the IQN
target (a* from the target network's mean over K fractions, then N' target quantiles at a*)."""

import itertools

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from sb3_driqn import IQN
from sb3_driqn.iqn import quantile_huber_loss


def loop_loss(current, target, fractions, kappa):
    """rho_ij = |tau_i - 1{delta_ij < 0}| * Huber_kappa(delta_ij) / kappa, summed over i, mean over j, per sample."""
    batch, n = current.shape
    n_target = target.shape[1]
    per_sample = np.zeros(batch)
    for b in range(batch):
        total = 0.0
        for i, j in itertools.product(range(n), range(n_target)):
            delta = float(target[b, j] - current[b, i])
            if kappa == 0:
                huber_over_kappa = abs(delta)
            elif abs(delta) <= kappa:
                huber_over_kappa = 0.5 * delta**2 / kappa
            else:
                huber_over_kappa = kappa * (abs(delta) - 0.5 * kappa) / kappa
            indicator = 1.0 if delta < 0 else 0.0
            total += abs(float(fractions[b, i]) - indicator) * huber_over_kappa
        per_sample[b] = total / n_target
    return per_sample


@pytest.mark.parametrize("kappa", [1.0, 0.3, 2.5, 0.0])
@pytest.mark.parametrize("shape", [(5, 3, 4), (4, 4, 4), (3, 6, 2), (1, 1, 1)])
def test_loss_matches_elementwise_formula(kappa, shape):
    batch, n, n_target = shape  # (4, 4, 4) is the B == N == N' broadcasting trap
    generator = th.Generator().manual_seed(hash((kappa, shape)) % 2**31)
    current = th.randn(batch, n, generator=generator, dtype=th.float64) * 2
    target = th.randn(batch, n_target, generator=generator, dtype=th.float64) * 2
    fractions = th.rand(batch, n, generator=generator, dtype=th.float64)
    expected = loop_loss(current.numpy(), target.numpy(), fractions.numpy(), kappa)
    per_sample = quantile_huber_loss(current, target, fractions, kappa=kappa, reduction="none")
    assert per_sample.shape == (batch,)
    np.testing.assert_allclose(per_sample.numpy(), expected, rtol=1e-12, atol=1e-12)
    mean = quantile_huber_loss(current, target, fractions, kappa=kappa)
    assert mean.ndim == 0
    np.testing.assert_allclose(mean.item(), expected.mean(), rtol=1e-12)


def test_loss_uses_the_fractions_given():
    current = th.zeros(2, 3)
    target = th.ones(2, 3)  # every delta = +1: weight tau_i
    low = quantile_huber_loss(current, target, th.full((2, 3), 0.1))
    high = quantile_huber_loss(current, target, th.full((2, 3), 0.9))
    # Huber_1(1) = 0.5, summed over 3 current quantiles
    assert low.item() == pytest.approx(3 * 0.1 * 0.5)
    assert high.item() == pytest.approx(3 * 0.9 * 0.5)


def test_loss_gradient_flows_to_current_only():
    current = th.randn(4, 3, requires_grad=True)
    target = th.randn(4, 5, requires_grad=True)
    quantile_huber_loss(current, target.detach(), th.rand(4, 3)).backward()
    assert current.grad is not None and th.any(current.grad != 0)


@pytest.mark.parametrize(
    "current_shape, target_shape, fraction_shape",
    [((4, 3), (4, 3), (4, 3, 1)), ((4, 3), (5, 3), (4, 3)), ((4, 3, 1), (4, 3), (4, 3)), ((4, 3), (4, 3), (3, 4))],
)
def test_loss_rejects_bad_shapes(current_shape, target_shape, fraction_shape):
    with pytest.raises(ValueError, match="expected|batch sizes"):
        quantile_huber_loss(th.zeros(current_shape), th.zeros(target_shape), th.zeros(fraction_shape))


def test_loss_rejects_bad_arguments():
    with pytest.raises(ValueError, match="kappa"):
        quantile_huber_loss(th.zeros(2, 2), th.zeros(2, 2), th.zeros(2, 2), kappa=-1.0)
    with pytest.raises(ValueError, match="reduction"):
        quantile_huber_loss(th.zeros(2, 2), th.zeros(2, 2), th.zeros(2, 2), reduction="sum")


def _batch(model, batch_size=6, discounts=None, seed=0):
    rng = np.random.default_rng(seed)
    obs_dim = model.observation_space.shape[0]
    as_tensor = lambda array: th.as_tensor(array, dtype=th.float32)  # noqa: E731
    return ReplayBufferSamples(
        observations=as_tensor(rng.normal(size=(batch_size, obs_dim))),
        actions=th.as_tensor(rng.integers(0, model.action_space.n, size=(batch_size, 1))),
        next_observations=as_tensor(rng.normal(size=(batch_size, obs_dim))),
        dones=as_tensor(rng.integers(0, 2, size=(batch_size, 1))),
        rewards=as_tensor(rng.normal(size=(batch_size, 1))),
        discounts=discounts,
    )


@pytest.fixture
def small_model():
    model = IQN(
        "MlpPolicy",
        "CartPole-v1",
        n_quantiles=5,
        n_target_quantiles=7,
        n_policy_quantiles=9,
        huber_kappa=0.7,
        gamma=0.9,
        buffer_size=100,
        policy_kwargs=dict(net_arch=[16]),
        seed=3,
    )
    # A target network that differs from the online one, so that using the wrong network would show
    with th.no_grad():
        for parameter in model.quantile_net_target.parameters():
            parameter.add_(0.3 * th.randn_like(parameter))
    return model


def test_compute_quantile_loss_matches_a_direct_computation(small_model):
    model = small_model
    data = _batch(model)
    th.manual_seed(123)
    per_sample = model._compute_quantile_loss(data, reduction="none")
    th.manual_seed(123)
    loss = model._compute_quantile_loss(data)
    assert per_sample.shape == (6,)
    assert loss.item() == pytest.approx(per_sample.mean().item(), rel=1e-6)

    # Direct computation, same random numbers in the documented order: N online, K policy, N' target fractions
    th.manual_seed(123)
    current_fractions, policy_fractions, target_fractions = th.rand(6, 5 + 9 + 7).split([5, 9, 7], dim=1)
    with th.no_grad():
        next_mean = model.quantile_net_target(data.next_observations, policy_fractions).mean(dim=1)  # (6, 2)
        next_action = next_mean.argmax(dim=1)
        next_quantiles = model.quantile_net_target(data.next_observations, target_fractions)  # (6, 7, 2)
        next_quantiles = next_quantiles[th.arange(6), :, next_action]  # (6, 7)
        target = data.rewards + 0.9 * (1 - data.dones) * next_quantiles
        current = model.quantile_net(data.observations, current_fractions)[th.arange(6), :, data.actions.flatten()]
    expected = loop_loss(current.double().numpy(), target.double().numpy(), current_fractions.double().numpy(), 0.7)
    np.testing.assert_allclose(per_sample.detach().numpy(), expected, rtol=1e-5, atol=1e-6)
    assert model._last_current_quantiles.shape == (6, 5)


def test_compute_quantile_loss_uses_replay_discounts(small_model):
    model = small_model
    gamma_column = th.full((6, 1), 0.9)
    losses = {}
    for name, discounts in (("none", None), ("gamma", gamma_column), ("zero", th.zeros(6, 1))):
        th.manual_seed(5)
        losses[name] = model._compute_quantile_loss(_batch(model, discounts=discounts), reduction="none")
    th.testing.assert_close(losses["none"], losses["gamma"])
    assert not th.allclose(losses["none"], losses["zero"])
    # With zero discount the target is the reward alone: compare with the loss of a batch where every step is terminal
    data = _batch(model)
    terminal = data._replace(dones=th.ones(6, 1))
    th.manual_seed(5)
    all_terminal = model._compute_quantile_loss(terminal, reduction="none")
    th.testing.assert_close(losses["zero"], all_terminal)


def test_compute_quantile_loss_rejects_bad_reduction(small_model):
    with pytest.raises(ValueError, match="reduction"):
        small_model._compute_quantile_loss(_batch(small_model), reduction="sum")
