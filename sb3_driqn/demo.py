"""``python -m sb3_driqn.demo`` (what ``make demo`` runs): a quick reproduction of the paper's Table 1 at one noise level.

Trains DQN, IQN and DRIQN (``quick`` preset: 30,000 steps, 2 seeds, an evaluation every 10,000 steps on the
paper's 15-scenario suite), evaluates the APF and Bug planners on the same suite under the same noise
(gaussian + poisson at 0.6), then prints the table (mean +- std over seeds, in the paper's layout) and writes
it with the learning-curve and trajectory figures under ``runs/demo``. It is the same code path as
``sb3-driqn reproduce --table 1 --preset quick --levels 0.6``; with 30,000 steps instead of 1.5e6 the learned
policies are far from the paper's, and the table says what this budget gives, nothing more. Re-running the
command reuses the runs already finished (delete the output directory to start over).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

__all__ = ["main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m sb3_driqn.demo", description=__doc__.split("\n\n")[0])
    parser.add_argument("--output", type=Path, default=Path("runs/demo"), help="output directory (default runs/demo)")
    parser.add_argument("--level", type=float, default=0.6, help="noise level of gaussian + poisson (default 0.6)")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), help="parallel runs (default 2)")
    parser.add_argument("--timesteps", type=int, help="training steps per run (default: the quick preset's 30,000)")
    parser.add_argument("--eval-freq", type=int, help="evaluation interval in steps (default: the quick preset's 10,000)")
    parser.add_argument("--seeds", type=int, help="seeds per method (default: the quick preset's 2)")
    parser.add_argument("--eval-scenarios", type=int, help="scenarios in the evaluation suite (default 15)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo; returns 0 when every run finished."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    args = build_parser().parse_args(argv)
    from sb3_driqn.experiments.presets import get_preset
    from sb3_driqn.experiments.runner import reproduce
    from sb3_driqn.experiments.sweep import ensure_writable_directory

    preset = get_preset("quick").with_overrides(
        n_seeds=args.seeds, total_timesteps=args.timesteps, eval_freq=args.eval_freq, n_eval_scenarios=args.eval_scenarios
    )
    try:
        ensure_writable_directory(args.output)
    except ValueError as error:
        print(f"demo: error: {error}", file=sys.stderr)
        return 2
    print(
        f"sb3-driqn demo: Table 1 at noise level {args.level:g} (gaussian + poisson): APF, BA, DQN, IQN, DRIQN; "
        f"{preset.total_timesteps} training steps x {preset.n_seeds} seeds, {preset.n_eval_scenarios} evaluation "
        f"scenarios, {args.workers} worker(s). Output: {args.output}",
        flush=True,
    )
    started = time.time()
    result = reproduce([1], preset, args.output, levels=[args.level], workers=args.workers, progress=not args.no_progress)
    print()
    if 1 in result.tables:
        print(result.tables[1]["markdown"])
    print(result.sweep.format())
    for figure in result.figures:
        if figure.suffix == ".png":
            print(f"figure: {figure}")
    print(f"tables: {args.output / 'tables'}   wall time: {time.time() - started:.0f} s")
    print(
        "This is a short training budget (the paper trains 1.5e6 steps with 9 seeds): "
        "`sb3-driqn reproduce --preset paper` runs the full protocol."
    )
    return 0 if result.sweep.complete else 1


if __name__ == "__main__":
    sys.exit(main())
