"""``python -m sb3_driqn.demo`` (what ``make demo`` runs): the shipped models and the planners, under noise.

Evaluates the DQN, IQN and DRIQN models shipped in the package (:mod:`sb3_driqn.pretrained`: the best
checkpoints of the reduced reproduction of the paper's Table 1 in ``docs/results.md``) and the APF and Bug
planners on the paper's 15-scenario suite, every scenario under every noise condition the models were trained
with (gaussian and poisson at level 0.6: 30 episodes per row, the same noisy episodes for every row), and prints
the table in the paper's layout with the SR per condition and the worst-condition SR, then the paper's own row
values, as plain text with a legend. It trains nothing and takes well under a minute. The shipped models were
chosen on this very suite (the best checkpoint of each run, the best of 5 seeds), so their numbers here are
optimistic; ``docs/results.md`` has their held-out scores. The training demo is
``sb3-driqn reproduce --table 1 --preset quick --levels 0.6``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm
from usv_nav.planners import make_planner

from sb3_driqn.cli import _positive_int
from sb3_driqn.common.io import atomic_write_json
from sb3_driqn.experiments.models import make_env_factory, model_frame_stack
from sb3_driqn.experiments.presets import get_preset
from sb3_driqn.experiments.tables import paper_table1_column, results_table, table_legend
from sb3_driqn.navigation.evaluation import evaluate_navigation
from sb3_driqn.navigation.metrics import WORST_SR, condition_sr_column, summary_value
from sb3_driqn.navigation.strategies import PLANNER_LABELS
from sb3_driqn.navigation.suites import evaluation_suite
from sb3_driqn.pretrained import available_models, load_pretrained

__all__ = ["main", "run_demo"]

#: Rows of the demo table in the paper's order: (row name, shipped model or planner, strategy).
DEMO_ROWS = (
    (PLANNER_LABELS["apf"], "apf", "greedy"),
    (PLANNER_LABELS["bug"], "bug", "greedy"),
    ("DQN-greedy", "dqn", "greedy"),
    ("IQN-greedy", "iqn", "greedy"),
    ("IQN-adaptive", "iqn", "adaptive"),
    ("DRIQN-greedy", "driqn", "greedy"),
    ("DRIQN-adaptive", "driqn", "adaptive"),
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m sb3_driqn.demo", description=__doc__.split("\n\n")[0])
    parser.add_argument("--level", type=float, help="noise level of the evaluation (default: the models' training level)")
    parser.add_argument("--eval-scenarios", type=int, default=15, help="scenarios in the suite (default 15)")
    parser.add_argument("--output", type=Path, help="also write the summaries to this JSON file")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--threads", type=_positive_int, default=1, help="torch threads (default 1)")
    return parser


def run_demo(level: float | None = None, n_scenarios: int = 15, progress: bool = True) -> dict[str, Any]:
    """Evaluate the demo rows; returns ``{"rows": {row: summary}, "env_id", "env_kwargs", "suite_seed", "models"}``."""
    if isinstance(n_scenarios, bool) or not isinstance(n_scenarios, int) or n_scenarios < 1:
        raise ValueError(f"n_scenarios={n_scenarios!r} must be a positive integer")
    models = available_models()
    first = models[DEMO_ROWS[2][1]]
    env_id, env_kwargs = first["env_id"], dict(first["env_kwargs"])
    if level is not None:
        env_kwargs["level"] = float(level)
    env_factory = make_env_factory(env_id, env_kwargs)
    env_factory().close()  # a bad level fails here, before any evaluation
    suite_seed = get_preset("paper").eval_suite_seed
    scenarios = evaluation_suite(n_scenarios, seed=suite_seed)
    policies: dict[str, Any] = {}
    summaries: dict[str, Any] = {}
    for row, source, strategy in tqdm(DEMO_ROWS, desc="demo", unit="row", disable=not progress, file=sys.stderr):
        if source not in policies:
            policies[source] = make_planner(source) if source in PLANNER_LABELS else load_pretrained(source)
        # a shipped model trained on an observation history is evaluated with the same history
        frames = 1 if source in PLANNER_LABELS else model_frame_stack(policies[source])
        evaluation = evaluate_navigation(
            policies[source],
            scenarios,
            strategy=strategy,
            seed=suite_seed,
            n_envs=None,
            noise_groups="all",
            env_factory=env_factory if frames == 1 else make_env_factory(env_id, env_kwargs, frames),
        )
        summaries[row] = evaluation.summary
    return {"rows": summaries, "env_id": env_id, "env_kwargs": env_kwargs, "suite_seed": suite_seed, "models": models}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo; returns 0 on success, 2 for a bad argument."""
    args = build_parser().parse_args(argv)
    # One torch thread: the networks are small, and on a busy machine the threads of one forward pass wait on each
    # other (the demo took 110 s instead of 8 with torch's 2 threads beside two other CPU-bound processes).
    torch.set_num_threads(args.threads)

    started = time.time()
    try:
        result = run_demo(args.level, args.eval_scenarios, progress=not args.no_progress)
    except (ValueError, FileNotFoundError) as error:
        print(f"demo: error: {error}", file=sys.stderr)
        return 2
    kwargs = result["env_kwargs"]
    models = result["models"]
    conditions = list(kwargs.get("noise", []))
    print(
        f"sb3-driqn demo: the shipped models and the planners on the {args.eval_scenarios}-scenario suite "
        f"(seed {result['suite_seed']}), noise {' + '.join(conditions)} at level {kwargs.get('level')}: every "
        f"scenario under each of the {len(conditions)} conditions ({args.eval_scenarios * len(conditions)} episodes per row)"
    )
    for name in ("dqn", "iqn", "driqn"):
        entry = models[name]
        print(
            f"  {entry['method']}: {entry['file']} (seed {entry['seed']}, checkpoint at {entry['checkpoint_timesteps']:,} "
            f"of {entry['total_timesteps']:,} steps)"
        )
    columns = ("SR", *(condition_sr_column(condition) for condition in conditions), WORST_SR, "CR", "TR", "FCR", "AT", "AE")
    rows = {row: {column: summary_value(summary, column) for column in columns} for row, summary in result["rows"].items()}
    print()
    print(results_table(rows, columns=columns, show_std=False, fmt="text"))
    paper = paper_table1_column(kwargs.get("level", 0.6))
    if paper is not None:
        print(f"The paper's Table 1 at level {kwargs.get('level')} (1.5e6 steps, mean of 9 seeds; no per-condition SR):\n")
        print(results_table({row: paper[row] for row, _, _ in DEMO_ROWS if row in paper}, show_std=False, fmt="text"))
    print(table_legend(columns, text=True).replace("; mean ± std over seeds", ""), end="")
    print("In the paper's table, n/a also marks what the paper does not give (the planners' FCR).")
    print(
        "\nThese models were selected on this suite, so the numbers above are optimistic; docs/results.md has the "
        "5-seed table and the held-out scores."
    )
    if args.output is not None:
        atomic_write_json(args.output, {key: value for key, value in result.items() if key != "models"})
        print(f"written: {args.output}")
    print(f"wall time: {time.time() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
