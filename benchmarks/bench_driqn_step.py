"""Speed benchmark: time per gradient step of DRIQN (three QP backends) against IQN, side by side.

All models use the original navigation network (``NavigationPolicy``: 26 -> 208 -> 64 -> 64 -> 9) and the same
number of sampled transitions per gradient step: IQN one batch of B, DRIQN J groups of B / J. Their replay
buffers hold the same random transitions of the navigation observation space with random group labels
0..J-1. ``train(gradient_steps=G)`` is timed in rounds that cycle through the models in a rotating order (so
that a change of the machine's load hits all alike); per round the ratio model / IQN is taken, and the
reported ratio is the median over rounds, both of wall-clock time and of the process's CPU time (less
sensitive to other processes on a shared machine). One torch thread. Results go to
``benchmarks/results/driqn_step.json``.

Usage: ``python benchmarks/bench_driqn_step.py [--rounds 20] [--gradient-steps 20] [--batch-size 64]``, or
``--per-group-batch 32`` for the navigation files' setting (32 transitions per group, IQN sampling J x 32).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.logger import Logger

from sb3_driqn import DRIQN, IQN
from sb3_driqn.common.io import atomic_write_json

RESULTS = Path(__file__).resolve().parent / "results" / "driqn_step.json"
OBSERVATION_SPACE = spaces.Box(-np.inf, np.inf, shape=(26,), dtype=np.float32)
ACTION_SPACE = spaces.Discrete(9)


def _env():
    """Just enough of an environment for model construction (the buffers are filled directly)."""
    import gymnasium as gym

    class Env(gym.Env):
        observation_space = OBSERVATION_SPACE
        action_space = ACTION_SPACE

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return np.zeros(26, dtype=np.float32), {"noise_group": 0}

        def step(self, action):
            return np.zeros(26, dtype=np.float32), 0.0, False, False, {"noise_group": 0}

    return Env()


def fill(model, transitions: int, n_groups: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(transitions):
        obs = rng.normal(size=(1, 26)).astype(np.float32)
        next_obs = rng.normal(size=(1, 26)).astype(np.float32)
        infos = [{"noise_group": int(rng.integers(n_groups))}]
        model.replay_buffer.add(obs, next_obs, rng.integers(9, size=1), rng.normal(size=1), rng.random(1) < 0.01, infos)


def build_models(n_groups: int, batch_size: int, transitions: int, seed: int) -> dict[str, object]:
    common = dict(buffer_size=transitions, learning_starts=0, seed=seed, device="cpu")
    models: dict[str, object] = {"IQN": IQN("NavigationPolicy", _env(), batch_size=batch_size, **common)}
    for backend in ("exact", "clarabel", "cvxpy"):
        models[f"DRIQN-{backend}"] = DRIQN(
            "NavigationPolicy", _env(), batch_size=batch_size // n_groups, qp_backend=backend, n_groups=n_groups, **common
        )
    for name, model in models.items():
        fill(model, transitions, n_groups if name != "IQN" else 1, seed)
        model.set_logger(Logger(folder=None, output_formats=[]))
        model._current_progress_remaining = 1.0
    return models


def time_train(model, gradient_steps: int, batch_size: int) -> tuple[float, float]:
    """(wall-clock seconds, CPU seconds of this process) per gradient step."""
    start, start_cpu = time.perf_counter(), time.process_time()
    model.train(gradient_steps=gradient_steps, batch_size=batch_size)
    return (time.perf_counter() - start) / gradient_steps, (time.process_time() - start_cpu) / gradient_steps


def run(n_groups: int, args) -> dict:
    batch_size = args.batch_size if args.per_group_batch is None else args.per_group_batch * n_groups
    models = build_models(n_groups, batch_size, args.transitions, args.seed)
    names = list(models)
    for name in names:  # warm-up (cvxpy compiles its problem on the first solve)
        time_train(models[name], 5, batch_size if name == "IQN" else batch_size // n_groups)
    times: dict[str, list[float]] = {name: [] for name in names}
    cpu_times: dict[str, list[float]] = {name: [] for name in names}
    ratios: dict[str, list[float]] = {name: [] for name in names if name != "IQN"}
    cpu_ratios: dict[str, list[float]] = {name: [] for name in names if name != "IQN"}
    for round_index in range(args.rounds):
        order = names[round_index % len(names) :] + names[: round_index % len(names)]
        this_round = {}
        for name in order:
            batch = batch_size if name == "IQN" else batch_size // n_groups
            this_round[name] = time_train(models[name], args.gradient_steps, batch)
            times[name].append(this_round[name][0])
            cpu_times[name].append(this_round[name][1])
        for name in ratios:
            ratios[name].append(this_round[name][0] / this_round["IQN"][0])
            cpu_ratios[name].append(this_round[name][1] / this_round["IQN"][1])
    result = {
        "n_groups": n_groups,
        "transitions_per_step": batch_size,
        "per_group_batch": batch_size // n_groups,
        "median_step_ms": {name: 1e3 * statistics.median(values) for name, values in times.items()},
        "median_step_cpu_ms": {name: 1e3 * statistics.median(values) for name, values in cpu_times.items()},
        "median_ratio_to_iqn": {name: statistics.median(values) for name, values in ratios.items()},
        "median_cpu_ratio_to_iqn": {name: statistics.median(values) for name, values in cpu_ratios.items()},
        "ratio_quartiles": {
            name: [float(np.percentile(values, 25)), float(np.percentile(values, 75))] for name, values in ratios.items()
        },
        "cpu_ratio_quartiles": {
            name: [float(np.percentile(values, 25)), float(np.percentile(values, 75))] for name, values in cpu_ratios.items()
        },
        # mean over every timed and warm-up step (SB3 logger's running mean, never dumped here)
        "mean_qp_solve_ms": {name: models[name].logger.name_to_value["train/qp_solve_time_ms"] for name in ratios},
        "qp_fallbacks": {name: models[name].n_qp_fallbacks for name in ratios},
    }
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--gradient-steps", type=int, default=20)
    parser.add_argument(
        "--batch-size", type=int, default=64, help="transitions per gradient step (IQN batch; J * group batch)"
    )
    parser.add_argument(
        "--per-group-batch",
        type=int,
        default=None,
        help="transitions per group (DRIQN's batch_size, the paper's 32); IQN then samples J times as many",
    )
    parser.add_argument("--transitions", type=int, default=5_000)
    parser.add_argument("--groups", type=int, nargs="+", default=[2, 4])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    th.set_num_threads(1)
    started = time.time()
    results = [run(n_groups, args) for n_groups in args.groups]
    load = os.getloadavg()
    report = {
        "benchmark": "time per gradient step, DRIQN (QP backends) / IQN, same transitions per step, NavigationPolicy",
        "rounds": args.rounds,
        "gradient_steps_per_timing": args.gradient_steps,
        "torch_threads": 1,
        "cpu_count": os.cpu_count(),
        "load_average_at_end": load,
        "platform": platform.platform(),
        "wall_time_s": time.time() - started,
        "results": results,
    }
    atomic_write_json(args.output, report)
    for result in results:
        print(f"J={result['n_groups']}: step ms {result['median_step_ms']}")
        print(f"      ratio to IQN {result['median_ratio_to_iqn']}, CPU-time ratio {result['median_cpu_ratio_to_iqn']}")


if __name__ == "__main__":
    main()
