"""CVaR levels: the adaptive strategy of Lin et al. (eta = min(1, d_min / 10)), validation and fraction distortion."""

import numpy as np
import pytest
import torch as th

from sb3_driqn.common.risk import (
    adaptive_cvar,
    check_cvar,
    check_strategy,
    cvar_distorted_fractions,
    evenly_spaced_fractions,
)


def _observation(points):
    """A 26-value navigation observation whose 11 sonar beams read ``points`` (others: no reflection)."""
    observation = np.zeros(26, dtype=np.float32)
    observation[:4] = [0.5, -0.2, 20.0, 3.0]  # velocity and goal must not count as obstacles
    for beam, (x, y) in points.items():
        observation[4 + 2 * beam : 6 + 2 * beam] = (x, y)
    return observation


def test_nothing_seen_is_risk_neutral():
    assert adaptive_cvar(_observation({})) == 1.0


def test_nearest_reflection_sets_the_level():
    observation = _observation({0: (6.0, 8.0), 3: (3.0, 4.0), 10: (9.0, 0.0)})  # distances 10, 5, 9
    assert adaptive_cvar(observation) == pytest.approx(0.5)
    assert adaptive_cvar(observation, sonar_range=20.0) == pytest.approx(0.25)


def test_level_is_capped_at_one():
    assert adaptive_cvar(_observation({5: (12.0, 0.0)})) == 1.0


def test_batch_of_observations():
    batch = np.stack([_observation({}), _observation({1: (0.0, 2.0)}), _observation({2: (-1.0, 0.0), 4: (0.0, 0.5)})])
    levels = adaptive_cvar(batch)
    assert levels.shape == (3,)
    np.testing.assert_allclose(levels, [1.0, 0.2, 0.05], rtol=1e-6)


def test_custom_sonar_slice():
    observation = np.array([3.0, 4.0, 0.0, 0.0, 1.0, 1.0])
    assert adaptive_cvar(observation, sonar_slice=slice(0, 4)) == pytest.approx(0.5)


@pytest.mark.parametrize(
    "observation, kwargs, match",
    [
        (np.zeros(26), dict(sonar_slice=slice(4, 7)), "even"),
        (np.zeros(26), dict(sonar_slice=slice(30, None)), "even"),
        (np.zeros((2, 3, 26)), {}, "shape"),
        (np.zeros(26), dict(sonar_range=0.0), "sonar_range"),
    ],
)
def test_bad_input(observation, kwargs, match):
    with pytest.raises(ValueError, match=match):
        adaptive_cvar(observation, **kwargs)


def test_check_cvar_and_strategy():
    assert check_cvar(0.25) == 0.25
    np.testing.assert_array_equal(check_cvar([0.5, 1.0]), [0.5, 1.0])
    for bad in (0.0, -0.1, 1.01, float("nan"), [0.5, 0.0]):
        with pytest.raises(ValueError, match="cvar"):
            check_cvar(bad)
    assert check_strategy("adaptive") == "adaptive"
    with pytest.raises(ValueError, match="greedy"):
        check_strategy("optimistic")


def test_fractions():
    fractions = evenly_spaced_fractions(4, batch_size=2)
    th.testing.assert_close(fractions, th.tensor([[0.125, 0.375, 0.625, 0.875]] * 2))
    th.testing.assert_close(cvar_distorted_fractions(fractions, 0.5), fractions * 0.5)
    per_row = cvar_distorted_fractions(fractions, th.tensor([1.0, 0.2]))
    th.testing.assert_close(per_row[0], fractions[0])
    th.testing.assert_close(per_row[1], fractions[1] * 0.2)
