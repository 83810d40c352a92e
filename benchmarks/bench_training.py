"""Training throughput of IQN and DRIQN against the original training loop (Lin et al. 2023), side by side.

Every measurement runs in a fresh subprocess, and the rounds interleave the programs (original, ours, and
optionally an older checkout of ours) so that a change of machine load hits all of them alike; the results are
medians over rounds. Paper hyperparameters throughout, read from the packaged ``sb3_driqn/hyperparams/iqn.yml`` entry
of ``usv_nav/MarineNavNoisy-Level0.6-v0`` for IQN and DRIQN alike (the navigation network 208-64-64-9, batch 32,
N = N' = 8, K = 32, train every 4 steps, lr 1e-4, clip 0.5, target update 10,000; DRIQN at its own defaults beyond
them), 1 torch thread, on that environment.

- ``learn``: env steps per second of ``learn()`` after ``learning_starts`` (2,000, as ``bench_original.py``), no
  evaluation; IQN, and DRIQN at its defaults.
- ``train_eval``: what ``sb3-driqn train`` runs (``train_and_evaluate``: the periodic evaluation of 15 scenarios,
  greedy and adaptive, every 10,000 steps, checkpoints, the final evaluation), 30,000 steps, timed end to end; DQN,
  IQN and DRIQN one at a time, then two copies at once (two sweep workers); from the latter, the projected wall time
  of the paper's whole protocol on this machine (2 workers) and on 8 such nodes (16 workers).
- ``grad``: milliseconds per gradient step (median of blocks of 50): IQN at batch 32; IQN at batch 64 and DRIQN
  (``qp_backend="exact"``, 32 per group, 2 groups) over the same 64 transitions.
- ``profile``: shares of ``learn()`` (cProfile): ``train()``, action selection, environment stepping, the rest.

The original loop is ``../shared/reference/lin2023/original/bench_original.py`` (reference only: run as a separate
program, never imported). ``--baseline-tree DIR`` adds the same measurements of another checkout of this project
(e.g. ``git worktree add /tmp/base <commit>``), for before/after numbers.

Usage: ``python benchmarks/bench_training.py [--rounds 3] [--steps 20000] [--baseline-tree DIR]``; results go to
``benchmarks/results/training.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
import warnings
from pathlib import Path
from statistics import median
from typing import Any

if not __package__:  # run as ``python benchmarks/bench_training.py``: the repository root, so that ``benchmarks`` imports
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks import _harness as harness  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results" / "training.json"
ORIGINAL = ROOT.parent / "shared" / "reference" / "lin2023" / "original" / "bench_original.py"
ENV_ID = "usv_nav/MarineNavNoisy-Level0.6-v0"


def paper_arguments() -> dict[str, Any]:
    """The constructor arguments of the packaged IQN entry of :data:`ENV_ID` (``iqn.yml``), for IQN and DRIQN."""
    return harness.packaged_arguments("iqn", ENV_ID).kwargs


# ----------------------------------------------------------------------------------------------------------------------
# Worker side: one measurement in this process, printed as one JSON line
# ----------------------------------------------------------------------------------------------------------------------


def _model(algo: str, learning_starts: int, seed: int, **extra: Any):
    import gymnasium as gym
    import usv_nav  # noqa: F401  (registers the environments)

    from sb3_driqn import DRIQN, IQN

    cls = IQN if algo == "iqn" else DRIQN
    arguments = {**paper_arguments(), "learning_starts": learning_starts, "seed": seed, **extra}
    return cls("NavigationPolicy", gym.make(ENV_ID), **arguments)


def _steps_per_second_after(model, learning_starts: int, steps: int, callback=None) -> float:
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList

    class StartClock(BaseCallback):
        start = None

        def _on_step(self) -> bool:
            if self.start is None and self.num_timesteps >= learning_starts:
                self.start = time.perf_counter()
            return True

    clock = StartClock()
    model.learn(learning_starts + steps, callback=clock if callback is None else CallbackList([clock, callback]))
    return steps / (time.perf_counter() - clock.start)


def work_learn(algo: str, steps: int, learning_starts: int, seed: int) -> dict[str, Any]:
    return {"steps_per_s": _steps_per_second_after(_model(algo, learning_starts, seed), learning_starts, steps)}


def work_train_eval(algo: str, steps: int, learning_starts: int, seed: int) -> dict[str, Any]:
    """What ``sb3-driqn train`` runs (``train_and_evaluate``: periodic evaluation every 10,000 steps, checkpoints, the
    final evaluation), timed from start to end; ``learning_starts`` is the only override of the packaged entry."""
    import tempfile

    from sb3_driqn.experiments.training import train_and_evaluate

    with tempfile.TemporaryDirectory() as directory:
        start = time.perf_counter()
        train_and_evaluate(
            algo,
            directory,
            env_id=ENV_ID,
            seed=seed,
            total_timesteps=steps,
            overrides={"learning_starts": learning_starts},
            eval_freq=10_000,
        )
        wall = time.perf_counter() - start
    return {"steps_per_s": steps / wall, "wall_s": wall}


def work_grad(steps: int, seed: int) -> dict[str, Any]:
    from stable_baselines3.common.logger import configure

    # The same seed and random actions before learning starts: both buffers hold the same transitions.
    filled = 3_000
    iqn = _model("iqn", filled, seed, buffer_size=filled)
    driqn = _model("driqn", filled, seed, buffer_size=filled, qp_backend="exact")
    for model in (iqn, driqn):
        with warnings.catch_warnings():  # "no gradient step will be made": intended, the buffers are only filled
            warnings.simplefilter("ignore")
            model.learn(filled)
        model.set_logger(configure(None, []))
    programs = {
        "iqn_batch32": lambda: iqn.train(50, 32),
        "iqn_batch64": lambda: iqn.train(50, 64),
        "driqn_exact_2x32": lambda: driqn.train(50, 32),
    }
    times: dict[str, list[float]] = {name: [] for name in programs}
    for program in programs.values():  # warm-up
        program()
    for _ in range(max(1, steps // 50)):
        for name, program in programs.items():
            start = time.perf_counter()
            program()
            times[name].append((time.perf_counter() - start) / 50 * 1e3)
    result = {f"{name}_ms": median(values) for name, values in times.items()}
    result["driqn_over_iqn_same_transitions"] = [d / i for d, i in zip(times["driqn_exact_2x32"], times["iqn_batch64"])]
    result["driqn_over_iqn_same_transitions"] = median(result["driqn_over_iqn_same_transitions"])
    return result


def work_profile(algo: str, steps: int, learning_starts: int, seed: int) -> dict[str, Any]:
    import cProfile
    import pstats

    model = _model(algo, learning_starts, seed)
    model.learn(learning_starts)
    profiler = cProfile.Profile()
    profiler.enable()
    model.learn(steps, reset_num_timesteps=False)
    profiler.disable()
    stats = pstats.Stats(profiler).stats  # {(file, line, name): (cc, nc, tottime, cumtime, callers)}

    def cumulative(function: str, file_part: str) -> float:
        return sum(value[3] for key, value in stats.items() if key[2] == function and file_part in key[0])

    total = cumulative("learn", "off_policy_algorithm")
    parts = {
        "train": cumulative("train", "sb3_driqn"),
        "action_selection": cumulative("_sample_action", "off_policy_algorithm"),
        "environment": cumulative("step_wait", "dummy_vec_env"),
    }
    parts["rest"] = total - sum(parts.values())
    return {"profiled_seconds": total, "shares": {name: value / total for name, value in parts.items()}}


def worker(arguments: argparse.Namespace) -> None:
    import torch as th

    th.set_num_threads(1)
    if arguments.worker == "grad":
        result = work_grad(arguments.steps, arguments.seed)
    else:
        function = {"learn": work_learn, "train_eval": work_train_eval, "profile": work_profile}[arguments.worker]
        result = function(arguments.algo, arguments.steps, arguments.learning_starts, arguments.seed)
    print(json.dumps(result))


# ----------------------------------------------------------------------------------------------------------------------
# Driver side
# ----------------------------------------------------------------------------------------------------------------------


def _run(command: list[str], tree: Path | None = None) -> dict[str, Any]:
    environment = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    if tree is not None:  # another checkout of this project first on the path
        environment["PYTHONPATH"] = os.pathsep.join([str(tree), str(tree / "envs"), environment.get("PYTHONPATH", "")])
    completed = subprocess.run(command, capture_output=True, text=True, env=environment, cwd=tree or ROOT, check=False)
    if completed.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed:\n{completed.stderr[-3000:]}")
    return json.loads(completed.stdout.strip().splitlines()[-1])


def _ours(work: str, algo: str, arguments: argparse.Namespace, tree: Path | None = None, steps: int | None = None):
    command = [sys.executable, str(Path(__file__).resolve()), "--worker", work, "--algo", algo]
    command += ["--steps", str(steps or arguments.steps), "--learning-starts", str(arguments.learning_starts)]
    return _run(command, tree)


def _ours_pair(work: str, algo: str, arguments: argparse.Namespace, steps: int) -> list[dict[str, Any]]:
    """Two copies of the same measurement at once: the throughput of each of two sweep workers on this machine."""
    command = [sys.executable, str(Path(__file__).resolve()), "--worker", work, "--algo", algo]
    command += ["--steps", str(steps), "--learning-starts", str(arguments.learning_starts)]
    environment = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    processes = [
        subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=environment, cwd=ROOT)
        for _ in range(2)
    ]
    results = []
    for process in processes:
        stdout, stderr = process.communicate()
        if process.returncode != 0:
            raise RuntimeError(f"{' '.join(command)} failed:\n{stderr[-3000:]}")
        results.append(json.loads(stdout.strip().splitlines()[-1]))
    return results


def project_protocol(steps_per_s: dict[str, float], workers: int) -> dict[str, Any]:
    """Wall time of the paper's protocol (3 levels x 9 seeds x 1.5e6 steps of DQN, IQN and DRIQN, with the periodic
    evaluation; the planners only evaluate and are left out) on ``workers`` workers running at the measured rates,
    runs handed out longest first (the sweep's order does not matter much at 81 runs)."""
    durations = sorted((1.5e6 / steps_per_s[algo] for algo in ("dqn", "iqn", "driqn") for _ in range(3 * 9)), reverse=True)
    loads = [0.0] * workers
    for duration in durations:
        loads[loads.index(min(loads))] += duration
    return {"workers": workers, "runs": len(durations), "hours": max(loads) / 3600, "machine_hours": sum(durations) / 3600}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=20_000, help="measured env steps after learning_starts")
    parser.add_argument("--learning-starts", type=int, default=2_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--original", type=Path, default=ORIGINAL, help="bench_original.py of the original code")
    parser.add_argument("--baseline-tree", type=Path, default=None, help="another checkout of this project to compare")
    parser.add_argument("--output", type=Path, default=RESULTS)
    parser.add_argument("--skip", nargs="*", default=[], choices=["train_eval", "profile"], help="parts to leave out")
    parser.add_argument("--worker", choices=["learn", "train_eval", "grad", "profile"], help=argparse.SUPPRESS)
    parser.add_argument("--algo", choices=["dqn", "iqn", "driqn"], default="iqn", help=argparse.SUPPRESS)
    arguments = parser.parse_args()
    if arguments.worker:
        worker(arguments)
        return
    if arguments.rounds < 1 or arguments.steps < 1:
        parser.error("--rounds and --steps must be positive")

    trees: dict[str, Path | None] = {"ours": None}
    if arguments.baseline_tree is not None:
        trees["baseline"] = arguments.baseline_tree.resolve()
    rounds: list[dict[str, Any]] = []
    started = time.time()
    for index in range(arguments.rounds):
        entry: dict[str, Any] = {}
        if arguments.original.is_file():
            entry["original"] = _run(
                [sys.executable, str(arguments.original), "--steps", "5000", "--train-steps", str(arguments.steps)]
            )
        for name, tree in trees.items():
            entry[f"{name}_iqn_learn"] = _ours("learn", "iqn", arguments, tree)
            entry[f"{name}_driqn_learn"] = _ours("learn", "driqn", arguments, tree)
            entry[f"{name}_grad"] = _ours("grad", "iqn", arguments, tree, steps=1_000)
            if "train_eval" not in arguments.skip:
                for algo in ("dqn", "iqn", "driqn"):
                    entry[f"{name}_{algo}_train_eval"] = _ours("train_eval", algo, arguments, tree, steps=30_000)
        if "train_eval" not in arguments.skip:  # two workers at once, as the sweeps run here
            for algo in ("dqn", "iqn", "driqn"):
                pair = _ours_pair("train_eval", algo, arguments, steps=30_000)
                entry[f"pair_{algo}_train_eval"] = {"steps_per_s": sum(r["steps_per_s"] for r in pair) / 2, "each": pair}
        rounds.append(entry)
        print(f"round {index + 1}/{arguments.rounds}: {json.dumps(entry)}", flush=True)

    def med(key: str, field: str) -> float | None:
        values = [entry[key][field] for entry in rounds if key in entry]
        return median(values) if values else None

    summary: dict[str, Any] = {}
    original = med("original", "train_steps_per_s")
    original_grad = med("original", "grad_step_ms")
    summary["original_train_steps_per_s"] = original
    summary["original_grad_step_ms"] = original_grad
    for name in trees:
        iqn, driqn = med(f"{name}_iqn_learn", "steps_per_s"), med(f"{name}_driqn_learn", "steps_per_s")
        block = {
            "iqn_learn_steps_per_s": iqn,
            "driqn_learn_steps_per_s": driqn,
            "driqn_over_iqn_learn": driqn / iqn,
            "iqn_grad_step_ms": med(f"{name}_grad", "iqn_batch32_ms"),
            "iqn_batch64_grad_step_ms": med(f"{name}_grad", "iqn_batch64_ms"),
            "driqn_exact_grad_step_ms": med(f"{name}_grad", "driqn_exact_2x32_ms"),
            "driqn_over_iqn_grad_same_transitions": med(f"{name}_grad", "driqn_over_iqn_same_transitions"),
        }
        if original:
            block["iqn_over_original_learn"] = iqn / original
            block["iqn_grad_over_original"] = block["iqn_grad_step_ms"] / original_grad
        if "train_eval" not in arguments.skip:
            for algo in ("dqn", "iqn", "driqn"):
                block[f"{algo}_train_eval_steps_per_s"] = med(f"{name}_{algo}_train_eval", "steps_per_s")
            if original:
                block["iqn_train_eval_over_original"] = block["iqn_train_eval_steps_per_s"] / original
        summary[name] = block
    if "train_eval" not in arguments.skip:
        pair_rates = {algo: med(f"pair_{algo}_train_eval", "steps_per_s") for algo in ("dqn", "iqn", "driqn")}
        summary["two_workers_at_once_steps_per_s_each"] = pair_rates
        summary["projection_paper_protocol"] = {
            "this_machine_2_workers": project_protocol(pair_rates, 2),
            "ray_8_such_nodes_16_workers": project_protocol(pair_rates, 16),
        }
    profiles = {}
    if "profile" not in arguments.skip:
        for name, tree in trees.items():
            for algo in ("iqn", "driqn"):
                profiles[f"{name}_{algo}"] = _ours("profile", algo, arguments, tree, steps=12_000)

    from sb3_driqn.common.io import atomic_write_json

    result = {
        "benchmark": "training throughput, ours vs the original loop (interleaved rounds, medians)",
        "env_id": ENV_ID,
        "hyperparameters": {k: v for k, v in paper_arguments().items() if k != "policy_kwargs"}
        | {"policy_kwargs": repr(paper_arguments()["policy_kwargs"])},
        "learning_starts": arguments.learning_starts,
        "measured_steps": arguments.steps,
        "rounds": arguments.rounds,
        "torch_threads": 1,
        "summary": summary,
        "profiles": profiles,
        "per_round": rounds,
        "baseline_tree": str(arguments.baseline_tree) if arguments.baseline_tree else None,
        "platform": platform.platform(),
        "processor": platform.processor(),
        "cpu_count": os.cpu_count(),
        "load_average_at_end": list(os.getloadavg()),
        "wall_time_s": time.time() - started,
    }
    atomic_write_json(arguments.output, result)
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
