"""Speed benchmark: time per gradient step of IQN against sb3-contrib's QR-DQN at the same width and batch size.

Both models get the same network width, batch size and number of quantiles (IQN: N = N' = ``--quantiles``,
K = ``--policy-quantiles``; QR-DQN: ``--quantiles``), and replay buffers filled with the same random CartPole-v1
transitions. ``train(gradient_steps=G)`` is then timed in rounds that alternate between the two algorithms (so
that a change of machine load hits both alike); the reported ratio is the median over rounds of
IQN time / QR-DQN time. Results go to ``benchmarks/results/iqn_step.json``.

Usage: ``python benchmarks/bench_iqn_step.py [--rounds 30] [--gradient-steps 50]``
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch as th
from sb3_contrib import QRDQN
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

from sb3_driqn import IQN
from sb3_driqn.common.io import atomic_write_json

RESULTS = Path(__file__).resolve().parent / "results" / "iqn_step.json"


def filled_models(width: int, batch_size: int, quantiles: int, policy_quantiles: int, transitions: int, seed: int):
    common = dict(buffer_size=transitions, batch_size=batch_size, learning_starts=transitions, seed=seed)
    iqn = IQN(
        "MlpPolicy",
        make_vec_env("CartPole-v1", n_envs=1, seed=seed),
        n_quantiles=quantiles,
        n_target_quantiles=quantiles,
        n_policy_quantiles=policy_quantiles,
        max_grad_norm=10.0,
        policy_kwargs=dict(net_arch=[width, width]),
        **common,
    )
    qrdqn = QRDQN(
        "MlpPolicy",
        make_vec_env("CartPole-v1", n_envs=1, seed=seed),
        max_grad_norm=10.0,
        policy_kwargs=dict(net_arch=[width, width], n_quantiles=quantiles),
        **common,
    )
    # The same random transitions in both buffers
    iqn.learn(total_timesteps=transitions)
    qrdqn.replay_buffer = iqn.replay_buffer
    for model in (iqn, qrdqn):
        model.set_logger(configure(None, []))
    return iqn, qrdqn


def time_train(model, gradient_steps: int, batch_size: int) -> float:
    start = time.perf_counter()
    model.train(gradient_steps=gradient_steps, batch_size=batch_size)
    return (time.perf_counter() - start) / gradient_steps


def measure(width: int, batch_size: int, quantiles: int, policy_quantiles: int, rounds: int, gradient_steps: int) -> dict:
    iqn, qrdqn = filled_models(width, batch_size, quantiles, policy_quantiles, transitions=2000, seed=0)
    for model in (iqn, qrdqn):  # warm-up
        time_train(model, 10, batch_size)
    iqn_times, qrdqn_times = [], []
    for round_index in range(rounds):
        # Alternate which one goes first, so that neither always follows the other
        order = [(iqn, iqn_times), (qrdqn, qrdqn_times)]
        for model, times in order if round_index % 2 == 0 else order[::-1]:
            times.append(time_train(model, gradient_steps, batch_size))
    ratios = np.array(iqn_times) / np.array(qrdqn_times)
    result = dict(
        width=width,
        batch_size=batch_size,
        quantiles=quantiles,
        iqn_policy_quantiles=policy_quantiles,
        iqn_ms_per_step_median=1e3 * float(np.median(iqn_times)),
        qrdqn_ms_per_step_median=1e3 * float(np.median(qrdqn_times)),
        ratio_median=float(np.median(ratios)),
        ratio_quartiles=[float(np.quantile(ratios, 0.25)), float(np.quantile(ratios, 0.75))],
    )
    print(
        f"width {width} batch {batch_size} N {quantiles} K {policy_quantiles}: IQN {result['iqn_ms_per_step_median']:.3f} ms, "
        f"QR-DQN {result['qrdqn_ms_per_step_median']:.3f} ms, ratio {result['ratio_median']:.3f} "
        f"(quartiles {result['ratio_quartiles'][0]:.3f}-{result['ratio_quartiles'][1]:.3f})",
        flush=True,
    )
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--gradient-steps", type=int, default=50)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    load_before = os.getloadavg()
    configurations = [
        dict(width=64, batch_size=32, quantiles=8, policy_quantiles=32),  # the navigation defaults
        dict(width=256, batch_size=64, quantiles=8, policy_quantiles=32),  # CartPole rl-zoo width and batch
        # where the time goes: the K fractions that pick a* in the target dominate at K = 32
        dict(width=64, batch_size=32, quantiles=8, policy_quantiles=8),
        dict(width=64, batch_size=32, quantiles=8, policy_quantiles=1),
    ]
    results = [measure(rounds=args.rounds, gradient_steps=args.gradient_steps, **config) for config in configurations]
    atomic_write_json(
        args.output,
        dict(
            benchmark="time per gradient step, IQN / QR-DQN, interleaved rounds",
            rounds=args.rounds,
            gradient_steps_per_round=args.gradient_steps,
            results=results,
            conditions=dict(
                torch_threads=args.threads,
                cpu_count=os.cpu_count(),
                platform=platform.platform(),
                torch=th.__version__,
                load_average_before=load_before,
                load_average_after=os.getloadavg(),
                note="shared machine with other jobs running; absolute times are noisy, the interleaved ratio less so",
            ),
        ),
    )
    print(f"results written to {args.output}")


if __name__ == "__main__":
    main()
