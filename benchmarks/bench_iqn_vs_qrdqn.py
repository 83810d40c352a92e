"""Learning benchmark: IQN against sb3-contrib's QR-DQN on CartPole-v1 and Acrobot-v1, rl-zoo's QR-DQN settings.

Each environment gets rl-baselines3-zoo's tuned QR-DQN hyperparameters (``hyperparams/qrdqn.yml``), the same numbers
for both algorithms, including ``net_arch=[256, 256]``: for QR-DQN obs -> 256 -> 256 -> quantiles, for IQN's
``MlpPolicy`` obs -> 256 (the state embedding phi) -> x psi(tau) -> 256 -> quantiles, the same depth and widths.
QR-DQN keeps its zoo ``n_quantiles`` (10 on CartPole, 25 on Acrobot); IQN keeps its own N, N', K and every other IQN
default (``IQN("MlpPolicy", env)``), so the benchmark also checks those defaults. Each entry stores the defaults it
ran with: the IQN rows of ``benchmarks/results/iqn_vs_qrdqn.json`` were made at N = N' = 8, the default until issue
14's test made it 32 (``bench_iqn_candidates.py``'s ``n32`` rows), so a rerun now reruns them at 32. Every
``eval_freq`` environment steps a run is evaluated on 10 deterministic episodes of a separate environment (seed
10,000 + seed).

Reported per (algorithm, environment): the final evaluation (the one at the last step) and the area under the
learning curve (AUC: the mean of all evaluations, i.e. the area under the evaluation curve divided by its length),
each as the mean over seeds and the worst seed, and ``IQN_minus_QRDQN``: the difference of the means with its Welch
95% t-interval and p-value (the runs of the two algorithms are independent, not paired).

Results go to ``benchmarks/results/iqn_vs_qrdqn.json``: one entry per (algorithm, environment, seed), the file
rewritten atomically as each run finishes. A rerun skips the entries already there with the same settings, so an
interrupted benchmark resumes where it stopped (``--force`` reruns them). ``--plot-only`` redraws the figure
(``iqn_vs_qrdqn.png``: mean evaluation return against steps, with the band between the worst and the best seed).

Usage: ``python benchmarks/bench_iqn_vs_qrdqn.py [--envs CartPole-v1 Acrobot-v1] [--algorithms IQN QRDQN]
[--seeds 0 1 2 3 4] [--threads 1] [--force] [--plot-only] [--checkpoints] [--output FILE] [--merge FILE ...]``. Two
processes can share the machine's two cores, each with its own ``--output``; ``--merge`` then joins their entries into
one file. ``--checkpoints`` checkpoints every run (``CHECKPOINT_FREQ`` steps) so that a killed benchmark, started
again with the same arguments, resumes its unfinished run where the last checkpoint left it, with the result an
uninterrupted run would have had.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
from pathlib import Path
from typing import Any

if not __package__:  # run as ``python benchmarks/bench_iqn_vs_qrdqn.py``: the repository root, for ``benchmarks``
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import sb3_contrib  # noqa: E402
import stable_baselines3  # noqa: E402
import torch as th  # noqa: E402

from benchmarks._harness import (  # noqa: E402
    ALGORITHMS,
    CHECKPOINTS_HELP,
    IQN_VS_QRDQN_RESULTS,
    ZOO_QRDQN,
    checkpoint_dir_of,
    entry_key,
    load_runs,
    plot,
    run,
    runs_of,
    seed_statistics,
    settings,
    welch_difference,
)
from sb3_driqn.common.io import atomic_write_json  # noqa: E402

RESULTS = IQN_VS_QRDQN_RESULTS


def summarise(runs: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per environment and algorithm: final evaluation and AUC, mean over seeds and worst seed."""
    summary: dict[str, dict[str, Any]] = {}
    for env_id in ZOO_QRDQN:
        for algorithm in ALGORITHMS:
            mine = runs_of(runs, algorithm, env_id)
            if not mine:
                continue
            summary.setdefault(env_id, {})[algorithm] = dict(
                **seed_statistics(mine),
                mean_wall_seconds=round(float(np.mean([r["wall_seconds"] for r in mine])), 1),
            )
        rows = summary.get(env_id, {})
        if "IQN" in rows and "QRDQN" in rows:
            rows["IQN_minus_QRDQN"] = {
                metric: welch_difference(rows["IQN"][f"{metric}_per_seed"], rows["QRDQN"][f"{metric}_per_seed"])
                for metric in ("final", "auc")
            }
    return summary


def write(path: Path, runs: dict[str, dict[str, Any]], threads: int) -> None:
    atomic_write_json(
        path,
        dict(
            benchmark="IQN vs QR-DQN (sb3-contrib) on CartPole-v1 and Acrobot-v1, rl-zoo QR-DQN hyperparameters",
            rl_zoo_hyperparameters=ZOO_QRDQN,
            auc="mean of the evaluation returns at every eval_freq steps (area under the curve / its length)",
            conditions=dict(
                torch_threads=threads,
                cpu_count=os.cpu_count(),
                platform=platform.platform(),
                torch=th.__version__,
                stable_baselines3=stable_baselines3.__version__,
                sb3_contrib=sb3_contrib.__version__,
                note=(
                    "runs made one or two at a time (two processes on the 2 cores) on a machine shared with other "
                    "jobs; wall times are indicative"
                ),
            ),
            summary=summarise(runs),
            runs=dict(sorted(runs.items())),
        ),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", nargs="+", default=list(ZOO_QRDQN), choices=list(ZOO_QRDQN))
    parser.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS), choices=list(ALGORITHMS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--output", type=Path, default=RESULTS)
    parser.add_argument("--force", action="store_true", help="rerun entries already in --output")
    parser.add_argument("--plot-only", action="store_true", help="only redraw the figure from --output")
    parser.add_argument("--checkpoints", action="store_true", help=CHECKPOINTS_HELP)
    parser.add_argument(
        "--merge",
        type=Path,
        nargs="+",
        default=[],
        help="results files of runs made in parallel (each with its own --output): their entries join --output's",
    )
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    runs = load_runs(args.output)
    for other in args.merge:
        runs.update(json.loads(other.read_text())["runs"])
    figure_path = args.output.with_suffix(".png")
    if not args.plot_only:
        for env_id in args.envs:
            for seed in args.seeds:
                for algorithm in args.algorithms:
                    key = entry_key(algorithm, env_id, seed)
                    checkpoint_dir = checkpoint_dir_of(key, args.checkpoints)
                    if not args.force and key in runs and runs[key]["settings"] == settings(algorithm, env_id):
                        print(f"{key}: already in {args.output}, skipped", flush=True)
                        continue
                    runs[key] = run(algorithm, env_id, seed, checkpoint_dir)
                    entry = runs[key]
                    print(
                        f"{key}: final {entry['final_eval_return']:.1f}, AUC {entry['auc']:.1f}, "
                        f"{entry['wall_seconds']:.0f} s",
                        flush=True,
                    )
                    write(args.output, runs, args.threads)
                    if checkpoint_dir is not None:
                        shutil.rmtree(checkpoint_dir, ignore_errors=True)  # recorded: the checkpoints are done with
                    plot(runs, figure_path)
    write(args.output, runs, args.threads)
    plot(runs, figure_path)
    print(json.dumps(summarise(runs), indent=1))
    print(f"results in {args.output}, figure {figure_path}")


if __name__ == "__main__":
    main()
