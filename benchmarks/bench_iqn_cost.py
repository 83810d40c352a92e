"""Speed benchmark: what an IQN gradient step costs a generic user, against QR-DQN, at rl-zoo's settings.

The models are those of the quality benchmark (``bench_iqn_vs_qrdqn.py``, built by
:func:`benchmarks._harness.make_model`): rl-zoo's tuned QR-DQN settings for the task (CartPole-v1: width 256, batch
64, 10 quantiles; Acrobot-v1: width 256, batch 128, 25 quantiles), IQN with the same network and batch and one of
several fraction counts:

- ``IQN N=32 K=32``: the generic default since issue 14 (N = N' = 32, K = 32);
- ``IQN N=16 K=32``: the cheaper candidate of issue 37 (``n16`` of ``bench_iqn_candidates.py``);
- ``IQN N=8 K=32``: the default before issue 14, and the navigation files' N;
- ``IQN N=32 K=8``: fewer fractions for the target's next action only.

Every model's buffer holds the same random-policy transitions of the task. ``train(gradient_steps=G)`` is timed in
rounds that cycle through the models in a rotating order, so that a change of the machine's load hits all alike;
per round each model's time is divided by QR-DQN's, and the median over rounds is reported, of wall-clock and of the
process's CPU time (the steadier of the two on a shared machine). One torch thread. Results go to
``benchmarks/results/iqn_cost.json`` with the load average before and after.

Usage: ``python benchmarks/bench_iqn_cost.py [--env CartPole-v1] [--rounds 20] [--gradient-steps 20] [--quick]``
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.logger import configure

if not __package__:  # run as ``python benchmarks/<script>.py``: the repository root, so that ``benchmarks`` imports
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks import _harness as harness  # noqa: E402
from sb3_driqn.common.io import atomic_write_json  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "iqn_cost.json"

#: label -> IQN arguments (QR-DQN has none: its quantiles are the zoo entry's)
CONFIGURATIONS: dict[str, dict[str, int] | None] = {
    "QR-DQN": None,
    "IQN N=32 K=32": dict(n_quantiles=32, n_target_quantiles=32, n_policy_quantiles=32),
    "IQN N=16 K=32": dict(n_quantiles=16, n_target_quantiles=16, n_policy_quantiles=32),
    "IQN N=8 K=32": dict(n_quantiles=8, n_target_quantiles=8, n_policy_quantiles=32),
    "IQN N=32 K=8": dict(n_quantiles=32, n_target_quantiles=32, n_policy_quantiles=8),
}


def build(env_id: str, transitions: int, seed: int) -> dict[str, Any]:
    """The models, their buffers filled with the same ``transitions`` random-policy transitions."""
    models = {
        label: harness.make_model("QRDQN" if arguments is None else "IQN", env_id, seed, **(arguments or {}))
        for label, arguments in CONFIGURATIONS.items()
    }
    filler = models["QR-DQN"]
    filler.learning_starts = transitions  # no gradient step while filling: random actions only
    filler.learn(total_timesteps=transitions)
    for model in models.values():
        model.replay_buffer = filler.replay_buffer
        model.set_logger(configure(None, []))
        model._current_progress_remaining = 1.0
    return models


def time_train(model: Any, gradient_steps: int) -> tuple[float, float]:
    """(wall-clock seconds, CPU seconds of this process) per gradient step."""
    start, start_cpu = time.perf_counter(), time.process_time()
    model.train(gradient_steps=gradient_steps, batch_size=model.batch_size)
    return (time.perf_counter() - start) / gradient_steps, (time.process_time() - start_cpu) / gradient_steps


def measure(env_id: str, rounds: int, gradient_steps: int, transitions: int, seed: int) -> dict[str, Any]:
    models = build(env_id, transitions, seed)
    names = list(models)
    for name in names:  # warm-up
        time_train(models[name], 5)
    wall: dict[str, list[float]] = {name: [] for name in names}
    cpu: dict[str, list[float]] = {name: [] for name in names}
    for round_index in range(rounds):
        shift = round_index % len(names)
        for name in names[shift:] + names[:shift]:
            seconds, cpu_seconds = time_train(models[name], gradient_steps)
            wall[name].append(seconds)
            cpu[name].append(cpu_seconds)

    def ratio(times: dict[str, list[float]], name: str) -> list[float]:
        return [mine / theirs for mine, theirs in zip(times[name], times["QR-DQN"])]

    zoo = harness.ZOO_QRDQN[env_id]
    return dict(
        env_id=env_id,
        width=zoo["net_arch"][0],
        batch_size=zoo["batch_size"],
        qrdqn_quantiles=zoo["n_quantiles"],
        configurations={label: arguments for label, arguments in CONFIGURATIONS.items()},
        median_step_ms={name: round(1e3 * statistics.median(wall[name]), 3) for name in names},
        median_step_cpu_ms={name: round(1e3 * statistics.median(cpu[name]), 3) for name in names},
        median_ratio_to_qrdqn={name: round(statistics.median(ratio(wall, name)), 3) for name in names[1:]},
        median_cpu_ratio_to_qrdqn={name: round(statistics.median(ratio(cpu, name)), 3) for name in names[1:]},
        cpu_ratio_quartiles={
            name: [round(float(q), 3) for q in np.percentile(ratio(cpu, name), [25, 75])] for name in names[1:]
        },
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", nargs="+", default=["CartPole-v1"], choices=list(harness.ZOO_QRDQN))
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--gradient-steps", type=int, default=20)
    parser.add_argument("--transitions", type=int, default=2_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--note", default="", help="what else ran on the machine meanwhile (stored with the results)")
    parser.add_argument("--quick", action="store_true", help="2 rounds of 2 steps (a smoke run)")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    if args.quick:
        args.rounds, args.gradient_steps, args.transitions = 2, 2, 300
    th.set_num_threads(1)
    load_before, started = os.getloadavg(), time.time()
    results = [measure(env_id, args.rounds, args.gradient_steps, args.transitions, args.seed) for env_id in args.env]
    report = dict(
        benchmark="time per gradient step of IQN at several N, K against QR-DQN, rl-zoo settings, interleaved rounds",
        rounds=args.rounds,
        gradient_steps_per_timing=args.gradient_steps,
        torch_threads=1,
        cpu_count=os.cpu_count(),
        platform=platform.platform(),
        torch=th.__version__,
        load_average_before=list(load_before),
        load_average_after=list(os.getloadavg()),
        wall_time_s=round(time.time() - started, 1),
        note=args.note,
        results=results,
    )
    atomic_write_json(args.output, report)
    for result in results:
        print(f"{result['env_id']}: CPU ms/step {result['median_step_cpu_ms']}")
        print(f"    CPU-time ratio to QR-DQN {result['median_cpu_ratio_to_qrdqn']}")


if __name__ == "__main__":
    main()
