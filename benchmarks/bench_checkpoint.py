"""Size and time of a full training checkpoint (sb3_driqn.common.checkpoint) at the paper's buffer size.

DRIQN with the original network and a 1e6-transition replay buffer (SB3 allocates the whole buffer up front, and
the checkpoint stores it whole), after ``--steps`` environment steps. Measures ``save_checkpoint`` (write and fsync of
every file, SHA-256 of every file) and ``load_checkpoint`` (with SHA-256 verification), a few repetitions each.
Writes ``benchmarks/results/checkpoint.json``. Timings on a shared machine are noisy; the sizes are exact.

    python benchmarks/bench_checkpoint.py --steps 2000 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
import usv_nav  # noqa: F401

from sb3_driqn import DRIQN
from sb3_driqn.common.checkpoint import load_checkpoint, save_checkpoint


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--buffer-size", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--output", type=Path, default=Path(__file__).parent / "results" / "checkpoint.json")
    args = parser.parse_args()
    th.set_num_threads(1)

    model = DRIQN(
        "NavigationPolicy",
        gym.make("usv_nav/MarineNavNoisy-v0"),
        buffer_size=args.buffer_size,
        learning_starts=500,
        policy_kwargs=dict(net_arch=[64, 64]),
        seed=0,
    )
    model.learn(args.steps)
    folder = Path(tempfile.mkdtemp(prefix="bench_checkpoint_"))
    try:
        save_times, load_times = [], []
        for _ in range(args.repeats):
            started = time.perf_counter()
            path = save_checkpoint(model, folder)
            save_times.append(time.perf_counter() - started)
            started = time.perf_counter()
            load_checkpoint(folder)
            load_times.append(time.perf_counter() - started)
        sizes = {entry.name: entry.stat().st_size for entry in sorted(path.iterdir())}
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    result = {
        "algorithm": "DRIQN, NavigationPolicy (208-64-64-9), 2 noise groups",
        "buffer_size": args.buffer_size,
        "steps_trained": args.steps,
        "file_bytes": sizes,
        "total_megabytes": sum(sizes.values()) / 1e6,
        "save_seconds": save_times,
        "load_seconds_with_sha256": load_times,
        "save_seconds_median": float(np.median(save_times)),
        "load_seconds_median": float(np.median(load_times)),
        "torch_threads": th.get_num_threads(),
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
