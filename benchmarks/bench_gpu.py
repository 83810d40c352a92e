"""The GPU path, measured (issue 37): gradient-step time of IQN and DRIQN on the navigation network over a grid of
batch sizes and quantile counts, ``learn()`` throughput, and the largest batch x N whose step stays under 2 ms.

One short script, a few minutes on a GPU (``--device cuda``, the default); ``--device cpu`` runs the same
measurements on the CPU (``--quick`` for a smoke run). Paper hyperparameters otherwise (the packaged
``usv_nav/MarineNavNoisy-Level0.6-v0`` entries of ``iqn.yml`` and ``driqn.yml``: NavigationPolicy 208-64-64-9,
K = 32, clip 0.5).

- ``grad``: milliseconds per gradient step, median over blocks of ``--gradient-steps`` steps (each block ends with
  ``torch.cuda.synchronize()``), the buffers filled with the same random navigation transitions: IQN at batch B with
  N = N' in ``--quantiles``; DRIQN (exact QP, 2 groups, B / 2 per group, so the same B transitions) at the same N.
- ``learn``: env steps per second of ``learn()`` after ``learning_starts`` (IQN and DRIQN, paper settings, N = 8).
- ``under_2ms``: per algorithm, the largest B x N of the grid whose median step is under 2 ms.

    python benchmarks/bench_gpu.py --device cuda --output benchmarks/results/gpu.json
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th

RESULTS = Path(__file__).resolve().parent / "results" / "gpu.json"
ENV_ID = "usv_nav/MarineNavNoisy-Level0.6-v0"


def synchronize(device: str) -> None:
    if device.startswith("cuda"):
        th.cuda.synchronize()


def build(algo: str, device: str, batch_size: int, quantiles: int, learning_starts: int, seed: int = 0):
    import usv_nav  # noqa: F401  (registers the environments)
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_driqn import DRIQN, IQN
    from sb3_driqn.hyperparams import load_hyperparams, model_arguments

    env = DummyVecEnv([lambda: Monitor(gym.make(ENV_ID))])
    arguments = model_arguments(load_hyperparams(algo, ENV_ID))
    kwargs = dict(arguments.kwargs)
    kwargs.update(
        batch_size=batch_size,
        learning_starts=learning_starts,
        n_quantiles=quantiles,
        n_target_quantiles=quantiles,
        buffer_size=max(learning_starts, 10_000),
        seed=seed,
        device=device,
    )
    if algo == "driqn":
        kwargs.update(qp_backend="exact", group_batch_size="split")
    cls = DRIQN if algo == "driqn" else IQN
    model = cls(arguments.policy, env, **kwargs)
    model.set_logger(configure(None, []))
    return model


def time_gradient_step(model, device: str, batch_size: int, gradient_steps: int, blocks: int) -> float:
    model.train(gradient_steps=5, batch_size=batch_size)  # warm-up (kernels, allocator)
    times = []
    for _ in range(blocks):
        synchronize(device)
        start = time.perf_counter()
        model.train(gradient_steps=gradient_steps, batch_size=batch_size)
        synchronize(device)
        times.append((time.perf_counter() - start) / gradient_steps)
    return 1e3 * float(np.median(times))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[32, 64, 128, 256, 512, 1024, 2048])
    parser.add_argument("--quantiles", type=int, nargs="+", default=[8, 32, 64])
    parser.add_argument("--gradient-steps", type=int, default=50)
    parser.add_argument("--blocks", type=int, default=5)
    parser.add_argument("--learn-steps", type=int, default=20_000)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--quick", action="store_true", help="a smoke run: two batch sizes, one N, short learn")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    if args.device.startswith("cuda") and not th.cuda.is_available():
        print("error: --device cuda but no CUDA device is available (use --device cpu for the CPU)", file=sys.stderr)
        return 2
    if args.quick:
        args.batch_sizes, args.quantiles, args.learn_steps, args.blocks, args.gradient_steps = [32, 64], [8], 3000, 2, 10
    th.set_num_threads(args.threads)
    from sb3_driqn.common.io import atomic_write_json

    # the buffer fills run exactly to learning_starts, on purpose
    warnings.filterwarnings("ignore", message=".*no gradient step will be made.*")

    started = time.time()
    grad = []
    fill = 2_000
    for quantiles in args.quantiles:
        for batch_size in args.batch_sizes:
            row = {"batch_size": batch_size, "quantiles": quantiles}
            for algo in ("iqn", "driqn"):
                model = build(algo, args.device, batch_size, quantiles, learning_starts=fill)
                model.learn(fill)  # fills the buffer with random-policy transitions, no gradient step yet
                row[f"{algo}_ms"] = time_gradient_step(model, args.device, batch_size, args.gradient_steps, args.blocks)
                del model
            row["driqn_over_iqn"] = row["driqn_ms"] / row["iqn_ms"]
            grad.append(row)
            print(row, flush=True)
    learn = {}
    for algo in ("iqn", "driqn"):
        model = build(algo, args.device, 32, 8, learning_starts=2_000)
        model.learn(2_000)
        synchronize(args.device)
        start = time.perf_counter()
        model.learn(args.learn_steps, reset_num_timesteps=False)
        synchronize(args.device)
        learn[algo] = {"steps": args.learn_steps, "steps_per_s": args.learn_steps / (time.perf_counter() - start)}
        print(algo, learn[algo], flush=True)
    under = {}
    for algo in ("iqn", "driqn"):
        fits = [row for row in grad if row[f"{algo}_ms"] < 2.0]
        best = max(fits, key=lambda row: row["batch_size"] * row["quantiles"], default=None)
        under[algo] = None if best is None else {**best, "batch_x_quantiles": best["batch_size"] * best["quantiles"]}
    device_name = th.cuda.get_device_name(0) if args.device.startswith("cuda") else platform.processor() or "cpu"
    atomic_write_json(
        args.output,
        {
            "benchmark": "bench_gpu.py",
            "device": args.device,
            "device_name": device_name,
            "torch": th.__version__,
            "threads": args.threads,
            "host": os.uname().nodename,
            "wall_s": time.time() - started,
            "grad": grad,
            "learn": learn,
            "under_2ms": under,
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
