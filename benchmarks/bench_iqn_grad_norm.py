"""How often gradient clipping acts: the total gradient norm of every gradient step of IQN and QR-DQN.

The runs of ``bench_iqn_vs_qrdqn.py`` (rl-zoo's QR-DQN settings, ``make_model``) leave ``max_grad_norm`` to each
algorithm's default: IQN clips at 10 (SB3 DQN's default), sb3-contrib's QR-DQN does not clip. This script trains one
seed of each with a recorder around ``torch.nn.utils.clip_grad_norm_`` that notes the norm before clipping and then
clips as the algorithm would (QR-DQN is given ``max_grad_norm=inf``, which records without changing anything), and
reports the median norm and the share of steps above 10, overall and per quarter of the run.

Results go to ``benchmarks/results/iqn_grad_norm.json`` (rewritten atomically after each run).

Usage: ``python benchmarks/bench_iqn_grad_norm.py [--envs CartPole-v1] [--algorithms IQN QRDQN] [--steps N]
[--seed 0]`` (``--steps`` defaults to the zoo entry's ``n_timesteps``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

if not __package__:  # run as ``python benchmarks/<script>.py``: the repository root, so that ``benchmarks`` imports
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks import _harness as harness  # noqa: E402
from sb3_driqn.common.io import atomic_write_json  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "iqn_grad_norm.json"
THRESHOLD = 10.0


def record(algorithm: str, env_id: str, steps: int, seed: int) -> dict[str, Any]:
    norms: list[float] = []
    original = th.nn.utils.clip_grad_norm_

    def recorder(parameters: Any, max_norm: float, **kwargs: Any) -> th.Tensor:
        parameters = list(parameters)
        norms.append(float(original(parameters, float("inf"), **kwargs)))
        return original(parameters, max_norm, **kwargs)

    th.nn.utils.clip_grad_norm_ = recorder
    try:
        model = harness.make_model(algorithm, env_id, seed)
        if model.max_grad_norm is None:
            model.max_grad_norm = float("inf")  # call the recorder; clipping at inf changes nothing
        clip_at = model.max_grad_norm
        model.learn(total_timesteps=steps)
    finally:
        th.nn.utils.clip_grad_norm_ = original
    values = np.array(norms)
    quarters = np.array_split(values, 4)
    return dict(
        algorithm=algorithm,
        env_id=env_id,
        seed=seed,
        environment_steps=steps,
        gradient_steps=len(values),
        max_grad_norm=None if clip_at == float("inf") else clip_at,
        median_norm=round(float(np.median(values)), 3),
        share_above_10=round(float((values > THRESHOLD).mean()), 4),
        quarter_median_norm=[round(float(np.median(q)), 3) for q in quarters],
        quarter_share_above_10=[round(float((q > THRESHOLD).mean()), 4) for q in quarters],
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", nargs="+", default=["CartPole-v1"], choices=list(harness.ZOO_QRDQN))
    parser.add_argument("--algorithms", nargs="+", default=list(harness.ALGORITHMS), choices=list(harness.ALGORITHMS))
    parser.add_argument("--steps", type=int, default=None, help="environment steps (default: the zoo entry's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    th.set_num_threads(1)
    runs = json.loads(args.output.read_text())["runs"] if args.output.exists() else {}
    for env_id in args.envs:
        steps = args.steps or harness.ZOO_QRDQN[env_id]["n_timesteps"]
        for algorithm in args.algorithms:
            entry = record(algorithm, env_id, steps, args.seed)
            runs[f"{algorithm}/{env_id}/seed{args.seed}/{steps}"] = entry
            print(json.dumps(entry), flush=True)
            atomic_write_json(
                args.output,
                dict(
                    benchmark="total gradient norm per step, IQN and QR-DQN, rl-zoo QR-DQN settings",
                    threshold=THRESHOLD,
                    runs=dict(sorted(runs.items())),
                ),
            )


if __name__ == "__main__":
    main()
