"""Wall time of a small parallel sweep started longest first against the seed-major order it had before (issue 37).

The sweep is Table 1's grid at level 0.6 (APF, BA, DQN, IQN, DRIQN; 2 seeds), shortened to ``--timesteps`` steps per
run and a 3-scenario evaluation suite, on ``--workers`` workers. The two orders run alternately (``--rounds`` times
each, seed-major first in odd rounds and second in even ones), each into a fresh directory, so that a change of load
hits both alike. Recorded per sweep: the wall time, the order, each run's own wall time (its ``status.json``), and
the makespan that :func:`sb3_driqn.experiments.scheduling.simulated_makespan` gives for the measured run times in
that order (what the order alone explains, without the pool's start-up).

    python benchmarks/bench_sweep_order.py --rounds 2 --output benchmarks/results/sweep_order.json

A short sweep says little about long ones: its runs' fixed costs (start-up, final evaluation) weigh more than at
5e5 steps, where the cost model's per-step times were measured.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from sb3_driqn.common.io import atomic_write_json
from sb3_driqn.experiments.presets import build_units, get_preset
from sb3_driqn.experiments.reproduce import reproduce
from sb3_driqn.experiments.scheduling import simulated_makespan, start_order
from sb3_driqn.experiments.sweep import cpu_model, read_status_file, total_elapsed

ORDERS = ("seed-major", "longest-first")


def one_sweep(order: str, timesteps: int, workers: int, directory: Path) -> dict:
    preset = get_preset("quick").with_overrides(total_timesteps=timesteps, eval_freq=timesteps // 2, n_eval_scenarios=3)
    units = start_order(build_units([1], preset, levels=[0.6]), directory, order, parallel=True)
    started = time.perf_counter()
    result = reproduce([1], preset, directory, levels=[0.6], workers=workers, progress=False, figures=False, order=order)
    wall = time.perf_counter() - started
    if not result.sweep.complete:
        raise RuntimeError(f"the {order} sweep did not complete: {result.sweep.format()}")
    runs = {unit.run_id: total_elapsed(read_status_file(directory / "runs" / unit.run_id)) for unit in units}
    return {
        "order": order,
        "wall_s": wall,
        "start_order": [unit.run_id for unit in units],
        "run_wall_s": runs,
        "simulated_makespan_s": simulated_makespan([runs[unit.run_id] for unit in units], workers),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timesteps", type=int, default=10_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--note", default="", help="what else ran on the machine")
    parser.add_argument("--output", type=Path, default=Path(__file__).resolve().parent / "results" / "sweep_order.json")
    args = parser.parse_args(argv)
    sweeps = []
    for round_index in range(args.rounds):
        orders = ORDERS if round_index % 2 == 0 else ORDERS[::-1]
        for order in orders:
            directory = Path(tempfile.mkdtemp(prefix=f"sweep-order-{order}-"))
            try:
                sweeps.append({"round": round_index, **one_sweep(order, args.timesteps, args.workers, directory)})
            finally:
                shutil.rmtree(directory, ignore_errors=True)
            print(f"round {round_index} {order}: {sweeps[-1]['wall_s']:.1f} s", flush=True)
    summary = {}
    for order in ORDERS:
        walls = [sweep["wall_s"] for sweep in sweeps if sweep["order"] == order]
        summary[order] = {"wall_s_mean": float(np.mean(walls)), "wall_s": walls}
    ratios = [
        next(s["wall_s"] for s in sweeps if s["round"] == r and s["order"] == "longest-first")
        / next(s["wall_s"] for s in sweeps if s["round"] == r and s["order"] == "seed-major")
        for r in range(args.rounds)
    ]
    atomic_write_json(
        args.output,
        {
            "benchmark": "bench_sweep_order.py",
            "host": os.uname().nodename,
            "cpu": cpu_model(),
            "timesteps": args.timesteps,
            "workers": args.workers,
            "note": args.note,
            "summary": summary,
            "longest_first_over_seed_major_per_round": ratios,
            "sweeps": sweeps,
        },
    )
    print(json.dumps({"summary": summary, "ratios": ratios}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
