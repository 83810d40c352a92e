"""The scale of IQN's product ``phi(s) * psi(tau)`` at initialisation, against QR-DQN's first hidden layer (issue 14).

In IQN's ``MlpPolicy`` the layer after the product sees ``phi * psi``; in QR-DQN the same layer (the second of
``net_arch=[256, 256]``) sees the first layer's activations. Under Adam, whose steps are about the learning rate per
parameter, a layer whose inputs are k times smaller changes the function about k times less per step. This script
builds both networks with the settings of ``bench_iqn_vs_qrdqn.py`` on CartPole-v1 (5 seeds), feeds 2,000 states of
random-action episodes (N = 8 random fractions per state for IQN), and reports the mean absolute values of phi, psi,
their product and QR-DQN's first-layer activations. Results: ``benchmarks/results/iqn_activation_scale.json``.

Usage: ``python benchmarks/bench_iqn_activation_scale.py``
"""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th

if not __package__:  # run as ``python benchmarks/<script>.py``: the repository root, so that ``benchmarks`` imports
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks import _harness as harness  # noqa: E402
from sb3_driqn.common.io import atomic_write_json  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "iqn_activation_scale.json"


def random_states(n_states: int = 2000, seed: int = 0) -> th.Tensor:
    env = gym.make("CartPole-v1")
    env.action_space.seed(seed)
    observation, _ = env.reset(seed=seed)
    states = []
    while len(states) < n_states:
        observation, _, terminated, truncated, _ = env.step(env.action_space.sample())
        states.append(observation)
        if terminated or truncated:
            observation, _ = env.reset()
    return th.as_tensor(np.array(states), dtype=th.float32)


def main() -> None:
    th.set_num_threads(1)
    states = random_states()
    rows = []
    for seed in range(5):
        iqn = harness.make_model("IQN", "CartPole-v1", seed=seed).policy.quantile_net
        qrdqn = harness.make_model("QRDQN", "CartPole-v1", seed=seed).policy.quantile_net
        th.manual_seed(seed)
        with th.no_grad():
            phi = iqn.extract_features(states, iqn.features_extractor)
            psi = iqn.cosine_embedding(th.rand(len(states), 8))
            product = phi.unsqueeze(1) * psi
            first_layer = qrdqn.quantile_net[:2](states)  # Linear + ReLU: the input of QR-DQN's second layer
        rows.append(
            dict(
                seed=seed,
                phi=float(phi.abs().mean()),
                psi=float(psi.abs().mean()),
                product=float(product.abs().mean()),
                qrdqn_first_layer=float(first_layer.abs().mean()),
            )
        )
    means = {key: float(np.mean([row[key] for row in rows])) for key in ("phi", "psi", "product", "qrdqn_first_layer")}
    result = dict(
        description="mean |activation| at initialisation, CartPole-v1, 2,000 random-action states, 5 seeds",
        means=means,
        ratio_qrdqn_first_layer_to_product=means["qrdqn_first_layer"] / means["product"],
        per_seed=rows,
        settings=dict(iqn=harness.settings("IQN", "CartPole-v1"), qrdqn=harness.settings("QRDQN", "CartPole-v1")),
    )
    atomic_write_json(RESULTS, result)
    print(means, f"ratio {result['ratio_qrdqn_first_layer_to_product']:.2f}")
    print(f"results in {RESULTS}")


if __name__ == "__main__":
    main()
