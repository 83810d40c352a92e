"""Issue 14 candidates: IQN variants on the benchmark of ``bench_iqn_vs_qrdqn.py`` (same settings, callback, seeds).

Each variant changes one thing of ``IQN("MlpPolicy", env)`` under rl-zoo's QR-DQN settings, so that its 5-seed
result can be set beside the default IQN and QR-DQN entries of ``benchmarks/results/iqn_vs_qrdqn.json``:

- ``cosine_he``: the fraction embedding's linear layer gets He (Kaiming) uniform weights for a ReLU layer and zero
  biases, instead of torch's default (a bound 1 / sqrt(fan_in) on weights and biases). At initialisation the mean
  |psi(tau)| rises from about 0.17 to about 0.4, so the layer after the product ``phi * psi`` sees inputs about 2.5
  instead of 5.9 times smaller than QR-DQN's second layer does (``bench_iqn_activation_scale.py``).
- ``n32``: N = N' = 32 sampled fractions in the loss (K = 32 stays), toward the 64 of Dopamine's IQN configurations;
  about twice the time per gradient step here.
- ``no_clip``: ``max_grad_norm=None``, sb3-contrib QR-DQN's default (and Dopamine's and tianshou's: no clipping),
  where IQN's default is DQN's 10. The rl-zoo entries leave it unset, so each algorithm runs with its own default.

Results go to ``benchmarks/results/iqn_candidates.json`` (one entry per variant, environment and seed, rewritten
atomically after each run; a rerun skips the entries already there with the same settings).

The summary compares each variant with the default IQN and with QR-DQN (``comparisons``: Welch's difference of the
final return and of the AUC), over all seeds, and for a variant with a registered confirmatory test
(``CONFIRMATORY_SEEDS``) over those seeds alone. ``registered_decisions`` applies the rule registered for making a
variant the generic default (``DEFAULT_RULES``: n32 on Acrobot-v1, seeds 0-4): ``agree`` is true or false once every
seed of the rule has run for the variant and the default IQN, ``None`` before. ``cheaper_default_decisions`` applies
the rule registered for a cheaper default (issue 37: ``n16``, N = N' = 16, against the stored n32 runs and QR-DQN on
CartPole-v1 seeds 0-9 and Acrobot-v1 seeds 0-4; ``CHEAPER_RULES``).

The variants and their registered test were run against the default of the time, N = N' = 8. The rule agreed, so
N = N' = 32 is the default now (``docs/iqn.md``): the stored entries keep the settings they ran with, and the
``n32`` variant is what ``IQN("MlpPolicy", env)`` builds today.

Usage: ``python benchmarks/bench_iqn_candidates.py --variants cosine_he [--envs CartPole-v1] [--seeds 0 1 2 3 4]
[--output FILE] [--reference benchmarks/results/iqn_vs_qrdqn.json] [--checkpoints]``; ``--summary-only`` (no
``--variants`` needed) rewrites the summary, the comparisons and the figure from the stored runs. Processes may share
one ``--output`` (for example one per core, each with its own ``--seeds``): each adds its runs under a file lock,
re-reading the file first. ``--checkpoints`` makes every run resumable (see ``bench_iqn_vs_qrdqn.py``).
"""

from __future__ import annotations

import argparse
import fcntl
import json
import shutil
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from torch import nn

if not __package__:  # run as ``python benchmarks/<script>.py``: the repository root, so that ``benchmarks`` imports
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks import _harness as harness  # noqa: E402
from sb3_driqn.common.io import atomic_write_json  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "iqn_candidates.json"

#: variant -> seeds of a confirmatory test registered before they ran (docs/iqn.md: n32 on fresh seeds 5-9)
CONFIRMATORY_SEEDS: dict[str, tuple[int, ...]] = {"n32": (5, 6, 7, 8, 9)}

#: The rule that makes a variant the generic default once CartPole supported it (docs/iqn.md, fixed on 2026-12-15
#: before any Acrobot run of n32 had finished): variant, environment, seeds.
DEFAULT_RULES: dict[str, tuple[str, tuple[int, ...]]] = {"n32": ("Acrobot-v1", (0, 1, 2, 3, 4))}
DEFAULT_RULE_TEXT = (
    "over the seeds, the variant's mean AUC is above the default IQN's, and neither Welch 95% interval of variant - "
    "default (AUC, final return) lies entirely below 0"
)


def _cosine_he(model: Any) -> None:
    """He-uniform weights (ReLU gain) and zero biases for the fraction embedding; the target net gets a copy."""
    linear = model.policy.quantile_net.cosine_embedding.linear
    with th.no_grad():
        nn.init.kaiming_uniform_(linear.weight, nonlinearity="relu")
        linear.bias.zero_()
    model.policy.quantile_net_target.load_state_dict(model.policy.quantile_net.state_dict())


#: variant -> (extra IQN arguments, change made to the built model before learning, description)
VARIANTS: dict[str, tuple[dict[str, Any], Callable[[Any], None] | None, str]] = {
    "cosine_he": ({}, _cosine_he, "He-uniform weights, zero biases in the fraction embedding's linear layer"),
    "n32": (dict(n_quantiles=32, n_target_quantiles=32), None, "N = N' = 32 (K = 32)"),
    "n16": (dict(n_quantiles=16, n_target_quantiles=16), None, "N = N' = 16 (K = 32): a cheaper generic default"),
    "no_clip": (dict(max_grad_norm=None), None, "max_grad_norm=None (no gradient clipping): QR-DQN's default"),
}


def variant_settings(variant: str, env_id: str) -> dict[str, Any]:
    extra, _, description = VARIANTS[variant]
    return dict(variant=variant, description=description, extra_arguments=extra, base=harness.settings("IQN", env_id))


def make_variant(variant: str, env_id: str, seed: int) -> Any:
    extra, change, _ = VARIANTS[variant]
    model = harness.make_model("IQN", env_id, seed, **extra)
    if change is not None:
        change(model)
    return model


def run(variant: str, env_id: str, seed: int, checkpoint_dir: Path | None = None) -> dict[str, Any]:
    """Train one variant run and return its results entry (checkpointed in ``checkpoint_dir``, resumed from it)."""
    model = make_variant(variant, env_id, seed)
    run_settings = variant_settings(variant, env_id)
    return dict(
        settings=run_settings,
        source=harness.source_state(),
        seed=seed,
        **harness.train_with_evaluation(model, env_id, seed, checkpoint_dir=checkpoint_dir, run_settings=run_settings),
    )


@contextmanager
def locked(path: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``<path>.lock`` (so that processes sharing one results file add to it in turn)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def grouped(runs: dict[str, dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """The runs by ``"<variant>/<env id>"`` (keys sorted), each list sorted by seed."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for entry in runs.values():
        groups.setdefault(f"{entry['settings']['variant']}/{entry['settings']['base']['env_id']}", []).append(entry)
    return {key: sorted(entries, key=lambda e: e["seed"]) for key, entries in sorted(groups.items())}


def summarise(runs: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Per variant and environment: :func:`benchmarks._harness.seed_statistics` of its runs."""
    return {key: harness.seed_statistics(entries) for key, entries in grouped(runs).items()}


def comparisons(runs: dict[str, dict[str, Any]], reference: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Per variant and environment, Welch's difference (:func:`benchmarks._harness.welch_difference`) of the final
    return and the AUC against the default IQN and against QR-DQN runs of ``reference`` (the entries of
    ``iqn_vs_qrdqn.json``): over every seed either side has, and over the variant's confirmatory seeds alone."""
    result: dict[str, Any] = {}
    for key, mine in grouped(runs).items():
        variant, env_id = key.split("/", 1)
        seed_sets = {"all seeds": None}
        if variant in CONFIRMATORY_SEEDS:
            seed_sets["confirmatory seeds " + ", ".join(map(str, CONFIRMATORY_SEEDS[variant]))] = CONFIRMATORY_SEEDS[variant]
        entry_result: dict[str, Any] = {}
        for algorithm in harness.ALGORITHMS:
            theirs = harness.runs_of(reference, algorithm, env_id)
            for label, seeds in seed_sets.items():
                first = [entry for entry in mine if seeds is None or entry["seed"] in seeds]
                second = [entry for entry in theirs if seeds is None or entry["seed"] in seeds]
                entry_result[f"{variant}_minus_{algorithm}, {label}"] = dict(
                    seeds=[sorted(entry["seed"] for entry in first), sorted(entry["seed"] for entry in second)],
                    final=harness.welch_difference(
                        [entry["final_eval_return"] for entry in first], [entry["final_eval_return"] for entry in second]
                    ),
                    auc=harness.welch_difference([entry["auc"] for entry in first], [entry["auc"] for entry in second]),
                )
        result[key] = entry_result
    return result


def registered_decisions(runs: dict[str, dict[str, Any]], reference: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Per variant of :data:`DEFAULT_RULES`: whether its runs and the default IQN's satisfy the registered rule
    (``agree``: ``None`` until both have every seed of the rule), with the numbers it reads."""
    decisions: dict[str, Any] = {}
    for variant, (env_id, seeds) in DEFAULT_RULES.items():
        mine = [entry for entry in grouped(runs).get(f"{variant}/{env_id}", []) if entry["seed"] in seeds]
        default = [entry for entry in harness.runs_of(reference, "IQN", env_id) if entry["seed"] in seeds]
        seeds_run = [sorted(entry["seed"] for entry in mine), sorted(entry["seed"] for entry in default)]
        decision: dict[str, Any] = dict(
            rule=DEFAULT_RULE_TEXT, env_id=env_id, seeds=list(seeds), seeds_run=seeds_run, agree=None
        )
        if seeds_run[0] == sorted(seeds) == seeds_run[1]:
            aucs = [[entry["auc"] for entry in side] for side in (mine, default)]
            auc = harness.welch_difference(*aucs)
            final = harness.welch_difference(*([entry["final_eval_return"] for entry in side] for side in (mine, default)))
            above = float(np.mean(aucs[0])) > float(np.mean(aucs[1]))
            decision.update(
                auc=auc,
                final=final,
                mean_auc_above_default=above,
                agree=bool(above and auc["interval"][1] >= 0 and final["interval"][1] >= 0),
            )
        decisions[variant] = decision
    return decisions


#: A cheaper generic default (issue 37 item 5), registered on 2026-12-22 before any of its runs (docs/iqn.md): the
#: variant, and per environment the seeds of its check against the stored n32 runs (the default today) and QR-DQN.
CHEAPER_RULES: dict[str, dict[str, tuple[int, ...]]] = {
    "n16": {"CartPole-v1": tuple(range(10)), "Acrobot-v1": (0, 1, 2, 3, 4)},
}
CHEAPER_REFERENCE_VARIANT = "n32"
CHEAPER_RULE_TEXT = (
    "on every environment, over its seeds: no Welch 95% interval of variant - n32 or of variant - QR-DQN (AUC, final "
    "return) lies entirely below 0, and the variant's mean AUC is at most 5% of |n32's mean AUC| below n32's"
)


def _cheaper_check(variant: str, sides: dict[str, list[dict[str, Any]]], seeds: tuple[int, ...]) -> dict[str, Any]:
    """The rule of :data:`CHEAPER_RULES` on one environment: ``sides`` holds the runs of the variant, of n32 and of
    QR-DQN on it."""
    sides = {name: [entry for entry in entries if entry["seed"] in seeds] for name, entries in sides.items()}
    check: dict[str, Any] = dict(
        seeds=list(seeds), seeds_run={name: sorted(entry["seed"] for entry in entries) for name, entries in sides.items()}
    )
    check["passes"] = None
    if any(seeds_run != sorted(seeds) for seeds_run in check["seeds_run"].values()):
        return check
    metrics = {"auc": "auc", "final": "final_eval_return"}
    values = {name: {label: [e[key] for e in entries] for label, key in metrics.items()} for name, entries in sides.items()}
    others = (CHEAPER_REFERENCE_VARIANT, "QRDQN")
    for other in others:
        for label in metrics:
            check[f"{label}_minus_{other}"] = harness.welch_difference(values[variant][label], values[other][label])
    mine, theirs = (float(np.mean(values[name]["auc"])) for name in (variant, CHEAPER_REFERENCE_VARIANT))
    check["mean_auc"] = {variant: round(mine, 2), CHEAPER_REFERENCE_VARIANT: round(theirs, 2)}
    no_deficit = all(check[f"{label}_minus_{other}"]["interval"][1] >= 0 for other in others for label in metrics)
    check["passes"] = bool(no_deficit and mine >= theirs - 0.05 * abs(theirs))
    return check


def cheaper_default_decisions(runs: dict[str, dict[str, Any]], reference: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Per variant of :data:`CHEAPER_RULES`: whether it may replace N = N' = 32 as the generic default (``passes``:
    ``None`` until every environment has every seed for the variant, n32 and QR-DQN), with the numbers it reads."""
    decisions: dict[str, Any] = {}
    by_key = grouped(runs)
    for variant, environments in CHEAPER_RULES.items():
        per_env = {
            env_id: _cheaper_check(
                variant,
                {
                    variant: by_key.get(f"{variant}/{env_id}", []),
                    CHEAPER_REFERENCE_VARIANT: by_key.get(f"{CHEAPER_REFERENCE_VARIANT}/{env_id}", []),
                    "QRDQN": harness.runs_of(reference, "QRDQN", env_id),
                },
                seeds,
            )
            for env_id, seeds in environments.items()
        }
        verdicts = [check["passes"] for check in per_env.values()]
        passes = None if any(verdict is None for verdict in verdicts) else all(verdicts)
        decisions[variant] = dict(rule=CHEAPER_RULE_TEXT, environments=per_env, passes=passes)
    return decisions


def extra_series(runs: dict[str, dict[str, Any]]) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """The variants' runs as extra curves of :func:`benchmarks._harness.plot`: env id -> "IQN <variant>" -> runs."""
    series: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for key, entries in grouped(runs).items():
        variant, env_id = key.split("/", 1)
        series.setdefault(env_id, {})[f"IQN {variant}"] = entries
    return series


def write(path: Path, runs: dict[str, dict[str, Any]], reference: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Write the results file (atomically) and return what was written."""
    results = dict(
        benchmark="IQN variants (issue 14 candidates), the settings of bench_iqn_vs_qrdqn.py",
        variants={name: description for name, (_, _, description) in VARIANTS.items()},
        confirmatory_seeds={name: list(seeds) for name, seeds in CONFIRMATORY_SEEDS.items()},
        summary=summarise(runs),
        comparisons=comparisons(runs, reference),
        registered_decisions=registered_decisions(runs, reference),
        cheaper_default_decisions=cheaper_default_decisions(runs, reference),
        runs=dict(sorted(runs.items())),
    )
    atomic_write_json(path, results)
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variants", nargs="+", default=[], choices=list(VARIANTS), help="variants to run")
    parser.add_argument("--envs", nargs="+", default=["CartPole-v1"], choices=list(harness.ZOO_QRDQN))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--output", type=Path, default=RESULTS)
    parser.add_argument(
        "--reference", type=Path, default=harness.IQN_VS_QRDQN_RESULTS, help="the default IQN and QR-DQN runs to compare with"
    )
    parser.add_argument("--summary-only", action="store_true", help="rewrite the summary and comparisons, run nothing")
    parser.add_argument("--checkpoints", action="store_true", help=harness.CHECKPOINTS_HELP)
    args = parser.parse_args()
    if not args.variants and not args.summary_only:
        parser.error("name the --variants to run, or pass --summary-only")
    th.set_num_threads(args.threads)
    for env_id in [] if args.summary_only else args.envs:
        for seed in args.seeds:
            for variant in args.variants:
                key = f"{variant}/{env_id}/seed{seed}"
                checkpoint_dir = harness.checkpoint_dir_of(key, args.checkpoints)
                stored = harness.load_runs(args.output).get(key)
                if stored is not None and stored["settings"] == variant_settings(variant, env_id):
                    print(f"{key}: already in {args.output}, skipped", flush=True)
                    continue
                entry = run(variant, env_id, seed, checkpoint_dir)
                print(
                    f"{key}: final {entry['final_eval_return']:.1f}, AUC {entry['auc']:.1f}, {entry['wall_seconds']:.0f} s",
                    flush=True,
                )
                with locked(args.output):  # re-read both files: another process may have added runs meanwhile
                    write(args.output, {**harness.load_runs(args.output), key: entry}, harness.load_runs(args.reference))
                if checkpoint_dir is not None:
                    shutil.rmtree(checkpoint_dir, ignore_errors=True)  # recorded: the checkpoints are done with
    with locked(args.output):
        runs = harness.load_runs(args.output)
        reference = harness.load_runs(args.reference)
        written = write(args.output, runs, reference)
    if reference:
        figure = harness.plot(reference, args.output.with_suffix(".png"), extra_series=extra_series(runs), bands=False)
        print(f"figure {figure}")
    keys = ("summary", "comparisons", "registered_decisions", "cheaper_default_decisions")
    print(json.dumps({key: written[key] for key in keys}, indent=1))


if __name__ == "__main__":
    main()
