"""Exploratory benchmark: how the navigation policy combines the frames of an observation history (issue 34).

``NavigationFeaturesExtractor(n_frames=k)`` encodes every frame with the same encoders and combines the frames'
features either side by side (``"concat"``: k x 208 features, the first hidden layer sees each frame apart, so
motion and persistence across frames stay visible) or by their mean (``"mean"``: 208 features; with the linear
encoders of the original network that is the encoding of the frames' average, so the noise averages out but what
changed between frames is lost). This script measures, for IQN's ``NavigationPolicy`` with the paper's
hyperparameters:

- the size of the network and the time per gradient step (replay buffers filled with the same transitions of the
  noisy environment; rounds alternating between the variants, median over rounds), for one frame and for
  ``--frames`` frames combined each way;
- optionally (``--train-steps N``, default 0: not run), a short training of each combination on
  ``usv_nav/MarineNavNoisy-v0`` at level 0.6 (one seed each, ``learning_starts`` 1,000, target update every 1,000)
  and its greedy SR on a small held-out grid (``--eval-scenarios`` scenarios under both conditions). One seed and a
  short budget: exploratory, never a result.

Results go to ``benchmarks/results/frame_combination.json``. Time it on an idle machine (one torch thread): under
load the per-step times say nothing.

Usage: ``python benchmarks/bench_frame_combination.py [--rounds 10] [--gradient-steps 50] [--train-steps 20000]``
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
import warnings
from pathlib import Path

if not __package__:  # run as a script: the repository root, for the sb3_driqn of this checkout
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch as th
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor

from sb3_driqn import IQN
from sb3_driqn.common.io import atomic_write_json
from sb3_driqn.experiments.models import make_env_factory
from sb3_driqn.hyperparams import load_hyperparams, model_arguments
from sb3_driqn.navigation.evaluation import evaluate_navigation
from sb3_driqn.navigation.suites import DEFAULT_HELDOUT_SUITE_SEED, evaluation_suite

RESULTS = Path(__file__).resolve().parent / "results" / "frame_combination.json"
ENV_ID = "usv_nav/MarineNavNoisy-v0"
ENV_KWARGS = {"noise": ["gaussian", "poisson"], "level": 0.6}


def build(frames: int, combination: str, seed: int, overrides: dict | None = None) -> IQN:
    """IQN with the paper's navigation hyperparameters (the preset its measurement was made with) on ``frames``
    frames combined by ``combination``."""
    arguments = model_arguments(load_hyperparams("iqn", ENV_ID, preset="paper"), {**(overrides or {}), "frame_stack": frames})
    kwargs = dict(arguments.kwargs)
    if frames > 1:
        policy_kwargs = dict(kwargs["policy_kwargs"])
        policy_kwargs["features_extractor_kwargs"] = {
            **policy_kwargs["features_extractor_kwargs"],
            "frame_combination": combination,
        }
        kwargs["policy_kwargs"] = policy_kwargs
    env = Monitor(make_env_factory(ENV_ID, ENV_KWARGS, frames)())
    return IQN(arguments.policy, env, **{**kwargs, "seed": seed, "device": "cpu"})


def variants(frames: int) -> list[tuple[str, int, str]]:
    return [
        ("one frame", 1, "concat"),
        (f"{frames} frames, concat", frames, "concat"),
        (f"{frames} frames, mean", frames, "mean"),
    ]


def measure_speed(frames: int, rounds: int, gradient_steps: int) -> dict:
    models = {}
    for name, k, combination in variants(frames):
        model = build(k, combination, seed=0, overrides={"learning_starts": 1_001, "buffer_size": 2_000})
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # no gradient step: only the buffer is filled
            model.learn(1_000)  # random transitions of the noisy environment
        model.set_logger(configure(None, []))
        model.train(gradient_steps=10, batch_size=model.batch_size)  # warm-up
        models[name] = model
    times: dict[str, list[float]] = {name: [] for name in models}
    for round_index in range(rounds):
        names = list(models) if round_index % 2 == 0 else list(models)[::-1]
        for name in names:
            started = time.perf_counter()
            models[name].train(gradient_steps=gradient_steps, batch_size=models[name].batch_size)
            times[name].append((time.perf_counter() - started) / gradient_steps)
    return {
        name: {
            "parameters": int(sum(parameter.numel() for parameter in model.policy.quantile_net.parameters())),
            "features": int(model.policy.quantile_net.features_extractor.features_dim),
            "ms_per_gradient_step_median": 1000 * float(np.median(times[name])),
        }
        for name, model in models.items()
    }


def short_training(frames: int, steps: int, n_scenarios: int, seed: int) -> dict:
    results = {}
    overrides = {"learning_starts": 1_000, "target_update_interval": 1_000, "buffer_size": 100_000}
    scenarios = evaluation_suite(n_scenarios, seed=DEFAULT_HELDOUT_SUITE_SEED)
    for name, k, combination in variants(frames):
        started = time.perf_counter()
        model = build(k, combination, seed, overrides)
        model.learn(steps)
        evaluation = evaluate_navigation(
            model,
            scenarios,
            seed=DEFAULT_HELDOUT_SUITE_SEED,
            n_envs=None,
            noise_groups="all",
            env_factory=make_env_factory(ENV_ID, ENV_KWARGS, k),
        )
        summary = evaluation.summary
        results[name] = {
            "SR": summary["SR"],
            "SR_by_condition": summary["SR_by_condition"],
            "SR_worst": summary["SR_worst"],
            "train_and_eval_s": time.perf_counter() - started,
        }
    return results


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=4, help="frames of the history (default 4)")
    parser.add_argument("--rounds", type=int, default=10, help="timing rounds (default 10)")
    parser.add_argument("--gradient-steps", type=int, default=50, help="gradient steps per round (default 50)")
    parser.add_argument("--train-steps", type=int, default=0, help="steps of the short training (default 0: none)")
    parser.add_argument("--eval-scenarios", type=int, default=25, help="held-out scenarios of the short training")
    parser.add_argument("--seed", type=int, default=0, help="seed of the short training")
    parser.add_argument("--output", type=Path, default=RESULTS, help="results file")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    result = {
        "description": "frame combination of NavigationFeaturesExtractor (issue 34): size, speed, short training",
        "machine": {
            "python": platform.python_version(),
            "torch": th.__version__,
            "cpus": os.cpu_count(),
            "load_average_1_5_15_min_at_start": list(os.getloadavg()),  # the times mean little under load
        },
        "settings": vars(args) | {"output": args.output.name},
        "speed": measure_speed(args.frames, args.rounds, args.gradient_steps),
    }
    if args.train_steps > 0:
        result["short_training"] = short_training(args.frames, args.train_steps, args.eval_scenarios, args.seed)
    atomic_write_json(args.output, result)
    print(result)
    return result


if __name__ == "__main__":
    main()
