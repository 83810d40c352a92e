"""How much the random fractions move IQN's greedy action: a diagnostic for issue 14 (IQN vs QR-DQN on CartPole).

IQN picks the target's next action, and acts during training, by ``argmax_a`` of the mean of ``Z_tau(s, a)`` over
K = 32 fractions drawn at random. QR-DQN's argmax uses its fixed quantiles. If the random draw often changed the
argmax, IQN's targets and behaviour would be noisier than QR-DQN's, which could slow its learning. This script
trains IQN on CartPole-v1 with the benchmark's settings (``bench_iqn_vs_qrdqn.py``: rl-zoo's QR-DQN hyperparameters,
IQN's defaults), then, on 4,096 next states of its replay buffer, compares the target network's argmax over K random
fractions (20 draws) with the argmax over the K evenly spaced fractions ``(k + 0.5) / K``.

Reported: the share of states whose argmax changes (the flip rate), the median gap between the two actions' values,
the mean value, and the median spread (std over the fractions) of the quantiles. Results go to
``benchmarks/results/iqn_action_noise.json``.

Usage: ``python benchmarks/bench_iqn_action_noise.py [--steps 30000] [--seed 3]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch as th

if not __package__:  # run as ``python benchmarks/<script>.py``: the repository root, so that ``benchmarks`` imports
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks import _harness as harness  # noqa: E402
from sb3_driqn.common.io import atomic_write_json  # noqa: E402
from sb3_driqn.iqn.policies import evenly_spaced_fractions  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "iqn_action_noise.json"


def measure(steps: int, seed: int, n_states: int = 4096, draws: int = 20) -> dict:
    th.manual_seed(seed)
    model = harness.make_model("IQN", "CartPole-v1", seed=seed)
    start = time.perf_counter()
    model.learn(steps)
    train_seconds = time.perf_counter() - start
    buffer = model.replay_buffer
    size = buffer.buffer_size if buffer.full else buffer.pos
    indices = np.random.default_rng(0).integers(0, size, n_states)
    observations = th.as_tensor(buffer.next_observations[indices, 0]).float()
    network = model.quantile_net_target
    n_fractions = model.n_policy_quantiles
    with th.no_grad():
        features = network.extract_features(observations, network.features_extractor)
        even = network.quantiles_from_features(features, evenly_spaced_fractions(n_fractions, n_states))
        even_values = even.mean(dim=1)
        even_actions = even_values.argmax(dim=1)
        flips = [
            float(
                (
                    network.quantiles_from_features(features, th.rand(n_states, n_fractions)).mean(dim=1).argmax(dim=1)
                    != even_actions
                )
                .float()
                .mean()
            )
            for _ in range(draws)
        ]
    gap = (even_values.max(dim=1).values - even_values.min(dim=1).values).median()
    return dict(
        env_id="CartPole-v1",
        seed=seed,
        training_steps=steps,
        train_seconds=round(train_seconds, 1),
        n_states=n_states,
        draws=draws,
        n_policy_quantiles=n_fractions,
        flip_rate_mean=float(np.mean(flips)),
        flip_rate_max=float(np.max(flips)),
        action_value_gap_median=float(gap),
        value_mean=float(even_values.mean()),
        quantile_spread_median=float(even.std(dim=1).median()),
        settings=harness.settings("IQN", "CartPole-v1"),
        source=harness.source_state(),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=30_000, help="training steps before the measurement")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    result = measure(args.steps, args.seed)
    atomic_write_json(args.output, result)
    print({key: value for key, value in result.items() if key not in ("settings", "source")})
    print(f"results in {args.output}")


if __name__ == "__main__":
    main()
