"""Training throughput with several environments per step: ``n_envs = 1`` against ``n_envs = 4``, side by side.

What is measured is what ``sb3-driqn train --algo ALGO --n-envs N`` runs (``train_and_evaluate``: the packaged entry of
the algorithm, ``--algo iqn`` (the default), ``driqn`` or ``dqn``, for ``usv_nav/MarineNavNoisy-Level0.6-v0``, the
paper's hyperparameters, ``gradient_steps`` scaled by ``N`` so that every setting makes the same gradient steps per
environment step; the periodic evaluation off, no checkpoint), as environment steps per second of wall time from the
first step at ``learning_starts`` to the end of ``learn`` (the warm-up of random actions and the final evaluation are
not in the rate; the final evaluation runs on 2 scenarios only). Every run is a fresh subprocess with 1 torch thread;
the settings alternate within each pair (``1, 4`` then ``4, 1``, ...) so that a change of the machine's load hits both
alike, and each pair gives the ratio ``steps/s at 4 / steps/s at 1``; the summary is the median of the ratios. The load
average is recorded before and after every run.

Usage: ``python benchmarks/bench_n_envs.py [--algo iqn] [--pairs 3] [--steps 20000] [--learning-starts 2000]
[--note TEXT]``; ``--quick`` (one pair of 300 steps after 100, for the tests) writes nothing unless ``--output`` is
given. Results go to ``benchmarks/results/n_envs_speed.json`` for IQN and ``n_envs_speed_<algo>.json`` for the others
(written atomically).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from statistics import median
from typing import Any

if not __package__:  # run as ``python benchmarks/bench_n_envs.py``: the repository root, so that ``benchmarks`` imports
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks import _harness as harness  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results" / "n_envs_speed.json"
ALGORITHMS = ("iqn", "driqn", "dqn")
ENV_ID = "usv_nav/MarineNavNoisy-Level0.6-v0"
SETTINGS = (1, 4)


# ----------------------------------------------------------------------------------------------------------------------
# Worker side: one run in this process, printed as one JSON line
# ----------------------------------------------------------------------------------------------------------------------


def results_path(algo: str) -> Path:
    """The default results file of ``algo`` (IQN keeps the file it had before ``--algo``)."""
    return RESULTS if algo == "iqn" else RESULTS.with_name(f"n_envs_speed_{algo}.json")


def work(algo: str, n_envs: int, steps: int, learning_starts: int, seed: int) -> dict[str, Any]:
    """One ``train_and_evaluate`` run of ``algo`` with ``n_envs`` environments; the clock starts at
    ``learning_starts``."""
    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_driqn.experiments import training

    class Clock(BaseCallback):
        start: float | None = None
        start_steps = 0

        def _on_step(self) -> bool:
            if self.start is None and self.num_timesteps >= learning_starts:
                self.start, self.start_steps = time.perf_counter(), self.num_timesteps
            return True

        def _on_training_end(self) -> None:
            self.end, self.end_steps = time.perf_counter(), self.num_timesteps

    clock = Clock()
    start_run = training._start_run

    def with_clock(*arguments: Any, **kwargs: Any) -> list[Any]:  # the run's own callbacks, then the clock
        return [*start_run(*arguments, **kwargs), clock]

    training._start_run = with_clock
    with tempfile.TemporaryDirectory() as directory:
        started = time.perf_counter()
        record = training.train_and_evaluate(
            algo,
            directory,
            env_id=ENV_ID,
            seed=seed,
            total_timesteps=learning_starts + steps,
            overrides={"learning_starts": learning_starts},
            eval_freq=0,
            n_eval_scenarios=2,
            checkpoint_freq=0,
            n_envs=n_envs,
        )
        wall = time.perf_counter() - started
    measured = clock.end_steps - clock.start_steps
    return {
        "n_envs": n_envs,
        "steps_per_s": measured / (clock.end - clock.start),
        "measured_steps": measured,
        "gradient_steps": record["guard"]["gradient_steps"],
        "gradient_steps_per_env_step_after_learning_starts": record["guard"]["gradient_steps"] / measured,
        "learn_wall_s": clock.end - clock.start,
        "train_and_evaluate_wall_s": wall,
    }


# ----------------------------------------------------------------------------------------------------------------------
# Driver side
# ----------------------------------------------------------------------------------------------------------------------


def _run(n_envs: int, arguments: argparse.Namespace) -> dict[str, Any]:
    command = [sys.executable, str(Path(__file__).resolve()), "--worker", "--algo", arguments.algo, "--n-envs", str(n_envs)]
    command += ["--steps", str(arguments.steps), "--learning-starts", str(arguments.learning_starts)]
    command += ["--seed", str(arguments.seed)]
    environment = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    load_before = list(os.getloadavg())
    completed = subprocess.run(command, capture_output=True, text=True, env=environment, cwd=ROOT, check=False)
    if completed.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed:\n{completed.stderr[-3000:]}")
    result = json.loads(completed.stdout.strip().splitlines()[-1])
    return {**result, "load_average_before": load_before, "load_average_after": list(os.getloadavg())}


def _plain(value: Any) -> Any:
    """``value`` as it goes into the results file: JSON scalars as they are, anything else (``policy_kwargs``, a
    buffer class) as its ``repr``."""
    return value if value is None or isinstance(value, (bool, int, float, str)) else repr(value)


def other_processes(min_cpu: float = 5.0) -> list[str]:
    """What else runs on the machine: ``nice %cpu command`` of every other process above ``min_cpu`` percent of a
    core (``ps``'s average over the process's life), for the record of the conditions."""
    completed = subprocess.run(["ps", "-eo", "pid=,ni=,pcpu=,args="], capture_output=True, text=True, check=False)
    rows = []
    for line in completed.stdout.splitlines():
        pid, nice, cpu, command = (line.split(None, 3) + [""])[:4]
        if int(pid) != os.getpid() and float(cpu) >= min_cpu:
            rows.append(f"nice {nice} {float(cpu):.0f}% {command[:160]}")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", default="iqn", choices=ALGORITHMS, help="the algorithm (its packaged entry)")
    parser.add_argument("--pairs", type=int, default=3, help="pairs of runs (n_envs 1 and 4, alternating order)")
    parser.add_argument("--steps", type=int, default=20_000, help="measured env steps after learning_starts")
    parser.add_argument("--learning-starts", type=int, default=2_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--note", default="", help="what else ran on the machine (stored with the results)")
    parser.add_argument("--quick", action="store_true", help="one pair of 300 steps after 100 (a smoke test)")
    parser.add_argument(
        "--output",
        type=Path,
        default=None,
        help=f"results file (default {RESULTS.relative_to(ROOT)}, or n_envs_speed_<algo>.json)",
    )
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--n-envs", type=int, default=1, help=argparse.SUPPRESS)
    arguments = parser.parse_args()
    if arguments.worker:
        import torch as th

        th.set_num_threads(1)
        print(json.dumps(work(arguments.algo, arguments.n_envs, arguments.steps, arguments.learning_starts, arguments.seed)))
        return
    if arguments.quick:
        arguments.pairs, arguments.steps, arguments.learning_starts = 1, 300, 100
    if arguments.pairs < 1 or arguments.steps < 1 or arguments.learning_starts < 0:
        parser.error("--pairs and --steps must be positive, --learning-starts non-negative")
    output = arguments.output if arguments.output is not None else (None if arguments.quick else results_path(arguments.algo))

    started = time.time()
    load_at_start = list(os.getloadavg())
    processes_at_start = other_processes()
    pairs: list[dict[str, Any]] = []
    for index in range(arguments.pairs):
        order = SETTINGS if index % 2 == 0 else SETTINGS[::-1]
        runs = {n_envs: _run(n_envs, arguments) for n_envs in order}
        ratio = runs[SETTINGS[1]]["steps_per_s"] / runs[SETTINGS[0]]["steps_per_s"]
        pairs.append({"order": list(order), "runs": {str(n): runs[n] for n in SETTINGS}, "ratio_4_over_1": ratio})
        rates = ", ".join(f"n_envs={n}: {runs[n]['steps_per_s']:.0f} steps/s" for n in order)
        print(f"pair {index + 1}/{arguments.pairs}: {rates}; ratio {ratio:.3f}", flush=True)

    packaged = harness.packaged_arguments(arguments.algo, ENV_ID).kwargs
    result = {
        "benchmark": f"end-to-end env steps/s of train_and_evaluate (sb3-driqn train), {arguments.algo.upper()}, "
        "n_envs 1 vs 4, interleaved",
        "algo": arguments.algo,
        "env_id": ENV_ID,
        "hyperparameters": {key: _plain(value) for key, value in packaged.items()}
        | {"learning_starts": arguments.learning_starts},
        "gradient_steps_per_round": {str(n): packaged.get("gradient_steps", 1) * n for n in SETTINGS},
        "measured_steps_after_learning_starts": arguments.steps,
        "periodic_evaluation": "off (eval_freq=0); final evaluation on 2 scenarios, outside the timed part",
        "vec_env": "DummyVecEnv",
        "torch_threads": 1,
        "pairs": arguments.pairs,
        "summary": {
            "median_ratio_4_over_1": median(pair["ratio_4_over_1"] for pair in pairs),
            "ratios_4_over_1": [pair["ratio_4_over_1"] for pair in pairs],
            "median_steps_per_s": {str(n): median(pair["runs"][str(n)]["steps_per_s"] for pair in pairs) for n in SETTINGS},
        },
        "per_pair": pairs,
        "note": arguments.note,
        "platform": platform.platform(),
        "processor": platform.processor(),
        "cpu_count": os.cpu_count(),
        "load_average_at_start": load_at_start,
        "load_average_at_end": list(os.getloadavg()),
        "other_processes_at_start": processes_at_start,
        "other_processes_at_end": other_processes(),
        "wall_time_s": time.time() - started,
    }
    if output is not None:
        from sb3_driqn.common.io import atomic_write_json

        atomic_write_json(output, result)
    print(json.dumps(result["summary"], indent=2))


if __name__ == "__main__":
    main()
