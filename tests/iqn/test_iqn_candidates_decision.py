"""The rule registered for making N = N' = 32 IQN's generic default (docs/iqn.md; ``registered_decisions`` of
benchmarks/bench_iqn_candidates.py), on made-up runs: undecided until every seed has run, then the rule as written."""

from __future__ import annotations

import pytest

from benchmarks import _harness as harness
from benchmarks import bench_iqn_candidates as candidates


def _variant_runs(aucs, finals, seeds=(0, 1, 2, 3, 4)):
    return {
        f"n32/Acrobot-v1/seed{seed}": dict(
            settings=dict(variant="n32", base=dict(env_id="Acrobot-v1")), seed=seed, auc=auc, final_eval_return=final
        )
        for seed, auc, final in zip(seeds, aucs, finals)
    }


def _default_runs(aucs, finals):
    return {
        f"IQN/Acrobot-v1/seed{seed}": dict(
            settings=dict(env_id="Acrobot-v1", algorithm="IQN"), seed=seed, auc=auc, final_eval_return=final
        )
        for seed, (auc, final) in enumerate(zip(aucs, finals))
    }


DEFAULT = _default_runs([-150, -140, -160, -145, -155], [-72, -70, -75, -74, -71])


def test_undecided_until_every_seed_of_the_rule_has_run():
    decision = candidates.registered_decisions(_variant_runs([-130] * 4, [-70] * 4, seeds=(0, 1, 2, 3)), DEFAULT)["n32"]
    assert decision["agree"] is None and decision["seeds_run"] == [[0, 1, 2, 3], [0, 1, 2, 3, 4]]


@pytest.mark.parametrize(
    "aucs, finals, agree",
    [
        ([-130, -125, -135, -128, -132], [-71, -69, -74, -73, -70], True),  # higher AUC, level final
        ([-151, -141, -161, -146, -156], [-71, -69, -74, -73, -70], False),  # mean AUC not above the default's
        ([-130, -125, -135, -128, -132], [-90, -91, -92, -89, -93], False),  # final interval entirely below 0
    ],
)
def test_the_rule_as_registered(aucs, finals, agree):
    decision = candidates.registered_decisions(_variant_runs(aucs, finals), DEFAULT)["n32"]
    assert decision["agree"] is agree
    assert decision["mean_auc_above_default"] is (sum(aucs) / 5 > sum(r["auc"] for r in DEFAULT.values()) / 5)
    assert "entirely below 0" in decision["rule"] and decision["seeds"] == [0, 1, 2, 3, 4]


def test_the_figure_names_the_fractions_of_the_iqn_runs_it_draws():
    """The default N changed in issue 14, so IQN's curve says which N and N' its stored runs had."""
    runs = [dict(settings=dict(defaults=dict(n_quantiles="8", n_target_quantiles="8"))) for _ in range(3)]
    assert harness.series_label("IQN", runs) == "IQN, N = 8, N' = 8"
    mixed = [*runs, dict(settings=dict(defaults=dict(n_quantiles="32", n_target_quantiles="32")))]
    assert harness.series_label("IQN", mixed) == "IQN", "runs of different N get no single label"
    assert harness.series_label("QRDQN", runs) == "QRDQN"


def _runs(name, env_id, aucs, finals, seeds):
    if name == "QRDQN":
        settings = dict(env_id=env_id, algorithm="QRDQN")
    else:
        settings = dict(variant=name, base=dict(env_id=env_id))
    return {
        f"{name}/{env_id}/seed{seed}": dict(settings=settings, seed=seed, auc=auc, final_eval_return=final)
        for seed, auc, final in zip(seeds, aucs, finals)
    }


CARTPOLE_SEEDS, ACROBOT_SEEDS = tuple(range(10)), (0, 1, 2, 3, 4)
N32 = {
    **_runs("n32", "CartPole-v1", [280 + 5 * k for k in range(10)], [450 - 4 * k for k in range(10)], CARTPOLE_SEEDS),
    **_runs("n32", "Acrobot-v1", [-120, -118, -125, -122, -119], [-71, -72, -70, -73, -71], ACROBOT_SEEDS),
}
QRDQN_RUNS = {
    **_runs("QRDQN", "CartPole-v1", [275 + 6 * k for k in range(10)], [449 - 4 * k for k in range(10)], CARTPOLE_SEEDS),
    **_runs("QRDQN", "Acrobot-v1", [-125, -121, -128, -124, -122], [-72, -71, -73, -72, -70], ACROBOT_SEEDS),
}


def _n16(cartpole_shift=0.0, acrobot_final_shift=0.0, seeds=CARTPOLE_SEEDS):
    return {
        **_runs(
            "n16", "CartPole-v1", [283 + 5 * k + cartpole_shift for k in range(10)], [452 - 4 * k for k in range(10)], seeds
        ),
        **_runs(
            "n16",
            "Acrobot-v1",
            [-121, -117, -124, -123, -118],
            [f + acrobot_final_shift for f in (-70, -72, -71, -72, -71)],
            ACROBOT_SEEDS,
        ),
    }


def test_the_cheaper_default_is_undecided_until_every_environment_has_every_seed():
    decision = candidates.cheaper_default_decisions({**N32, **_n16(seeds=CARTPOLE_SEEDS[:9])}, QRDQN_RUNS)["n16"]
    assert decision["passes"] is None
    assert decision["environments"]["CartPole-v1"]["passes"] is None
    assert decision["environments"]["Acrobot-v1"]["passes"] is True


@pytest.mark.parametrize(
    "cartpole_shift, acrobot_final_shift, passes",
    [
        (0.0, 0.0, True),  # level with n32 and QR-DQN everywhere
        (-20.0, 0.0, False),  # CartPole's mean AUC more than 5% below n32's (and its interval below 0)
        (0.0, -15.0, False),  # Acrobot's final return entirely below n32's and QR-DQN's
    ],
)
def test_the_cheaper_default_rule_as_registered(cartpole_shift, acrobot_final_shift, passes):
    decision = candidates.cheaper_default_decisions({**N32, **_n16(cartpole_shift, acrobot_final_shift)}, QRDQN_RUNS)
    assert decision["n16"]["passes"] is passes
    assert "5%" in decision["n16"]["rule"]
