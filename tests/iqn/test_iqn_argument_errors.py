"""Arguments that QR-DQN and actor-critic users write out of habit get an error that says what to write instead."""

from __future__ import annotations

import pytest

from sb3_driqn import DRIQN, IQN


@pytest.mark.parametrize("algo", [IQN, DRIQN])
@pytest.mark.parametrize("name", ["n_quantiles", "n_target_quantiles"])
def test_n_quantiles_in_policy_kwargs_names_the_algorithm_argument(algo, name):
    with pytest.raises(
        ValueError, match=rf"{name} is an argument of {algo.__name__} itself.*{algo.__name__}\(\.\.\., {name}=50\)"
    ):
        algo("MlpPolicy", "CartPole-v1", policy_kwargs={name: 50})


@pytest.mark.parametrize("net_arch", [dict(pi=[64], vf=[64]), [64, "64"], [64, 0], [True], 64])
def test_a_net_arch_that_is_not_a_list_of_widths_is_refused(net_arch):
    with pytest.raises(ValueError, match="must be a list of layer widths, e.g. \\[64, 64\\]"):
        IQN("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=net_arch))


def test_valid_net_archs_still_build():
    for net_arch in ([64], (32, 32), [16, 16, 16]):
        model = IQN("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=net_arch))
        assert model.policy.net_arch == net_arch
