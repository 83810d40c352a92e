"""A short learning sanity run: DRIQN and IQN on a noisy navigation preset, with lambda logged over time.

Trains ``--algorithms`` (DRIQN and IQN) for ``--steps`` environment steps with each of ``--seeds`` on
``--env`` (``usv_nav/MarineNavNoisy-Level0.6-v0``: gaussian and poisson noise, J = 2 groups) with the packaged
hyperparameters of each algorithm for that environment (``sb3_driqn/hyperparams/iqn.yml`` and ``driqn.yml``: the
original network ``NavigationPolicy`` and the original hyper-parameters, as ``sb3-driqn train`` uses them) except
those a short run cannot afford (``learning_starts``, ``target_update_interval``, ``buffer_size``; see
``SHORT_RUN_OVERRIDES``). The results under ``benchmarks/results/driqn_learning`` were made when this script still
wrote the IQN values out itself and left DRIQN at its defaults of the time (cvxpy backend); their ``summary.json``
records the hyperparameters each was made with. Per run it writes the SB3 logger
CSV (``progress.csv``: lambda per group, group losses, counts, solver time, ...), the outcome of every training
episode, and a greedy evaluation on ``--eval-episodes`` fixed seeds at the end. ``--plot`` draws the lambda curves
and the training success rate into ``docs/figures/driqn_lambda.png`` and ``docs/figures/driqn_learning.png``.

This is a sanity check of the machinery, not a result: the paper trains 1.5e6 steps with 9 seeds.

Usage: ``python benchmarks/bench_driqn_learning.py [--steps 60000] [--seeds 0 1]``, then ``--plot`` (only plots).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
import usv_nav  # noqa: F401  (registers the environments)
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure

if not __package__:  # run as ``python benchmarks/bench_driqn_learning.py``: the repository root, for ``benchmarks``
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks import _harness as harness  # noqa: E402
from sb3_driqn import DRIQN, IQN  # noqa: E402
from sb3_driqn.common.io import atomic_write_json  # noqa: E402
from sb3_driqn.experiments.plots import read_progress  # noqa: E402
from sb3_driqn.hyperparams import load_hyperparams  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "driqn_learning"
FIGURES = ROOT / "docs" / "figures"
#: what a short run cannot afford of the packaged entries (original: learning_starts 10,000, target update 10,000,
#: buffer 1e6; the buffer is sized to the run, at least 10,000, in ``train_one``)
SHORT_RUN_OVERRIDES = dict(learning_starts=2_000, target_update_interval=2_000)


class EpisodeOutcomes(BaseCallback):
    """Record the outcome, return, length and noise group of every finished training episode."""

    def __init__(self):
        super().__init__()
        self.episodes: list[dict] = []
        self._returns: dict[int, float] = {}

    def _on_step(self) -> bool:
        rewards, dones, infos = self.locals["rewards"], self.locals["dones"], self.locals["infos"]
        for index, (reward, done, info) in enumerate(zip(rewards, dones, infos)):
            self._returns[index] = self._returns.get(index, 0.0) + float(reward)
            if done:
                self.episodes.append(
                    {
                        "timestep": int(self.num_timesteps),
                        "outcome": info.get("outcome", "unknown"),
                        "return": self._returns.pop(index),
                        "length": int(info.get("episode", {}).get("l", 0)) if isinstance(info.get("episode"), dict) else None,
                        "noise_group": info.get("noise_group"),
                    }
                )
        return True


def evaluate(model, env_id: str, episodes: int, seed: int) -> dict:
    env = gym.make(env_id)
    outcomes = []
    for episode in range(episodes):
        observation, info = env.reset(seed=10_000 + seed * 1_000 + episode)
        done = False
        while not done:
            action, _ = model.predict(observation, deterministic=True)
            observation, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        outcomes.append(info["outcome"])
    return {name: outcomes.count(name) / episodes for name in ("success", "collision", "timeout")}


def train_one(algorithm: str, seed: int, args) -> dict:
    run_dir = args.output / f"{algorithm}_seed{seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    model_class = DRIQN if algorithm == "DRIQN" else IQN
    packaged = harness.packaged_arguments(
        algorithm.lower(), args.env, {**SHORT_RUN_OVERRIDES, "buffer_size": max(args.steps, 10_000)}
    )
    model = model_class(packaged.policy, args.env, seed=seed, device="cpu", **packaged.kwargs)
    model.set_logger(configure(str(run_dir), ["csv"]))
    callback = EpisodeOutcomes()
    started = time.time()
    model.learn(args.steps, callback=callback, log_interval=1)
    wall = time.time() - started
    evaluation = evaluate(model, args.env, args.eval_episodes, seed)
    episodes = callback.episodes
    last = episodes[len(episodes) * 4 // 5 :]
    summary = {
        "algorithm": algorithm,
        "seed": seed,
        "steps": args.steps,
        "wall_time_s": wall,
        "episodes": len(episodes),
        "training_outcomes_last_fifth": {
            name: (sum(e["outcome"] == name for e in last) / len(last)) if last else None
            for name in ("success", "collision", "timeout")
        },
        "greedy_evaluation": evaluation,
        "qp_fallbacks": getattr(model, "n_qp_fallbacks", None),
        "group_counts": model.replay_buffer.group_counts().tolist() if algorithm == "DRIQN" else None,
    }
    atomic_write_json(run_dir / "episodes.json", episodes)
    atomic_write_json(run_dir / "summary.json", summary)
    print(summary, flush=True)
    return summary


def _rolling(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over up to ``window`` values (shorter at the start)."""
    cumulative = np.concatenate([[0.0], np.cumsum(values)])
    counts = np.minimum(np.arange(1, len(values) + 1), window)
    return (cumulative[1:] - cumulative[np.arange(1, len(values) + 1) - counts]) / counts


def plot(args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    FIGURES.mkdir(parents=True, exist_ok=True)
    runs = sorted(path for path in args.output.iterdir() if path.is_dir()) if args.output.is_dir() else []
    driqn_runs = [run for run in runs if run.name.startswith("DRIQN") and (run / "progress.csv").exists()]
    if driqn_runs:
        figure, axes = plt.subplots(1, 2, figsize=(11, 3.8))
        statistics = {}
        for color, run in zip(("tab:blue", "tab:orange", "tab:green", "tab:red"), driqn_runs):
            try:
                progress = read_progress(run / "progress.csv")
            except ValueError:  # no rows logged yet
                continue
            if "train/lambda_0" not in progress:
                continue
            valid = ~np.isnan(progress["train/lambda_0"])
            steps = progress["time/total_timesteps"][valid]
            weight = progress["train/lambda_0"][valid]
            losses = [progress[f"train/group_loss_{group}"][valid] for group in (0, 1)]
            axes[0].plot(steps, weight, color=color, lw=0.4, alpha=0.25)
            axes[0].plot(steps, _rolling(weight, args.smoothing), color=color, lw=1.6, label=f"{run.name}")
            for group, style in ((0, "-"), (1, "--")):
                axes[1].plot(
                    steps,
                    _rolling(losses[group], args.smoothing),
                    color=color,
                    ls=style,
                    lw=1.2,
                    label=f"{run.name} f_{group}",
                )
            statistics[run.name] = {
                "logged_windows": int(valid.sum()),
                "mean_lambda_0": float(weight.mean()),
                "std_lambda_0_between_windows": float(weight.std()),
                "share_of_windows_all_weight_on_one_group": float(np.mean((weight <= 1e-3) | (weight >= 1 - 1e-3))),
                "mean_group_loss": [float(values.mean()) for values in losses],
                "correlation_lambda_0_with_f0_minus_f1": float(np.corrcoef(weight, losses[0] - losses[1])[0, 1]),
            }
        axes[0].axhline(0.5, color="grey", lw=0.6, ls=":")
        axes[0].set(
            xlabel="environment steps",
            ylabel="lambda_0 (lambda_1 = 1 - lambda_0)",
            ylim=(-0.02, 1.02),
            title=f"weight of group 0 (gaussian); thin: per log window, thick: rolling mean of {args.smoothing}",
        )
        axes[1].set(
            xlabel="environment steps",
            ylabel="IQN loss (rolling mean)",
            title="per-group loss f_j (solid: 0 gaussian, dashed: 1 poisson)",
        )
        axes[0].title.set_fontsize(9)
        axes[1].title.set_fontsize(9)
        for axis in axes:
            axis.legend(fontsize=7)
        figure.tight_layout()
        figure.savefig(FIGURES / "driqn_lambda.png", dpi=120)
        plt.close(figure)
        atomic_write_json(args.output / "lambda_statistics.json", statistics)
        print(statistics)
    outcome_runs = [run for run in runs if (run / "episodes.json").exists()]
    if outcome_runs:
        import json

        figure, axis = plt.subplots(figsize=(6.5, 3.6))
        for run in outcome_runs:
            episodes = json.loads((run / "episodes.json").read_text())
            if len(episodes) < 5:
                continue
            success = np.array([episode["outcome"] == "success" for episode in episodes], dtype=float)
            window = max(5, len(episodes) // 20)
            rolling = np.convolve(success, np.ones(window) / window, mode="valid")
            steps = [episode["timestep"] for episode in episodes][window - 1 :]
            axis.plot(steps, rolling, label=run.name, lw=1.2, ls="-" if run.name.startswith("DRIQN") else "--")
        axis.set(
            xlabel="environment steps", ylabel="training success rate (rolling)", title="training episodes, noise level 0.6"
        )
        axis.legend(fontsize=8)
        figure.tight_layout()
        figure.savefig(FIGURES / "driqn_learning.png", dpi=120)
        plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=60_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--algorithms", nargs="+", default=["DRIQN", "IQN"])
    parser.add_argument("--env", default="usv_nav/MarineNavNoisy-Level0.6-v0")
    parser.add_argument("--eval-episodes", type=int, default=30)
    parser.add_argument("--output", type=Path, default=RESULTS)
    parser.add_argument("--plot", action="store_true", help="only draw the figures from existing results")
    parser.add_argument("--smoothing", type=int, default=100, help="log windows in the rolling means of the figures")
    args = parser.parse_args()
    if args.plot:
        plot(args)
        return
    th.set_num_threads(1)
    started = time.time()
    for seed in args.seeds:
        for algorithm in args.algorithms:
            train_one(algorithm, seed, args)
    # every run found in the output folder (several invocations, e.g. one per seed in parallel, share it)
    import json

    summaries = [json.loads(path.read_text()) for path in sorted(args.output.glob("*_seed*/summary.json"))]
    atomic_write_json(
        args.output / "summary.json",
        {
            "benchmark": "short learning sanity run, DRIQN vs IQN",
            "env": args.env,
            "hyperparameters": {
                "packaged": {algorithm: load_hyperparams(algorithm.lower(), args.env) for algorithm in args.algorithms},
                "overrides": {**SHORT_RUN_OVERRIDES, "buffer_size": f"max(steps, 10000) = {max(args.steps, 10_000)}"},
            },
            "runs": summaries,
            "cpu_count": os.cpu_count(),
            "load_average_at_end": os.getloadavg(),
            "platform": platform.platform(),
            "wall_time_s_of_this_invocation": time.time() - started,
        },
    )
    plot(args)


if __name__ == "__main__":
    main()
