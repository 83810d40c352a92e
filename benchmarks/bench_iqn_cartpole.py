"""Learning benchmark: IQN against sb3-contrib's QR-DQN on CartPole-v1 with the rl-zoo QR-DQN hyper-parameters.

Both algorithms get the tuned rl-zoo settings of QR-DQN for CartPole-v1 (lr 2.3e-3, batch 64, buffer 1e5,
learning_starts 1000, target update every 10 steps, train_freq 256 with 128 gradient steps, exploration 16% down
to 0.04, net_arch [256, 256]; QR-DQN: 10 quantiles). IQN uses its own defaults for what the zoo file does not set
(N = N' = 8, K = 32, 64 cosines, kappa 1, max_grad_norm 0.5, and its MlpPolicy's learned state embedding of width
net_arch[0] = 256 before the product with the fraction embedding). Every ``--eval-freq`` steps each run is evaluated
on ``--eval-episodes`` episodes (deterministic actions, a separate environment). Results go to
``benchmarks/results/iqn_cartpole.json`` (rewritten atomically after every run, so a partial run keeps what it
finished).

Usage: ``python benchmarks/bench_iqn_cartpole.py [--seeds 0 1 2] [--timesteps 50000] [--algorithms IQN QRDQN]``
(``--keep-existing`` keeps the runs already in the output file for the algorithm/seed pairs not scheduled now).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch as th
from sb3_contrib import QRDQN
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_driqn import IQN
from sb3_driqn.common.io import atomic_write_json

RESULTS = Path(__file__).resolve().parent / "results" / "iqn_cartpole.json"

ZOO_QRDQN_CARTPOLE = dict(
    learning_rate=2.3e-3,
    batch_size=64,
    buffer_size=100_000,
    learning_starts=1000,
    gamma=0.99,
    target_update_interval=10,
    train_freq=256,
    gradient_steps=128,
    exploration_fraction=0.16,
    exploration_final_eps=0.04,
)


def make_model(algorithm: str, seed: int):
    env = make_vec_env("CartPole-v1", n_envs=1, seed=seed)
    if algorithm == "QRDQN":
        qrdqn_policy = dict(net_arch=[256, 256], n_quantiles=10)
        return QRDQN("MlpPolicy", env, policy_kwargs=qrdqn_policy, seed=seed, **ZOO_QRDQN_CARTPOLE)
    if algorithm == "IQN":
        return IQN("MlpPolicy", env, policy_kwargs=dict(net_arch=[256, 256]), seed=seed, **ZOO_QRDQN_CARTPOLE)
    raise ValueError(f"algorithm={algorithm!r}; allowed: 'IQN', 'QRDQN'")


class PeriodicEvaluation(BaseCallback):
    """Evaluate the model every ``eval_freq`` environment steps and keep (step, mean return) pairs."""

    def __init__(self, eval_env, eval_freq: int, eval_episodes: int):
        super().__init__()
        self.eval_env = eval_env
        self.eval_freq = eval_freq
        self.eval_episodes = eval_episodes
        self.steps: list[int] = []
        self.returns: list[float] = []

    def _on_step(self) -> bool:
        if self.num_timesteps % self.eval_freq == 0:
            mean_return, _ = evaluate_policy(self.model, self.eval_env, n_eval_episodes=self.eval_episodes, deterministic=True)
            self.steps.append(int(self.num_timesteps))
            self.returns.append(float(mean_return))
        return True


def run(algorithm: str, seed: int, timesteps: int, eval_freq: int, eval_episodes: int) -> dict:
    model = make_model(algorithm, seed)
    eval_env = make_vec_env("CartPole-v1", n_envs=1, seed=10_000 + seed)
    evaluation = PeriodicEvaluation(eval_env, eval_freq, eval_episodes)
    start = time.perf_counter()
    # One learn() call, so that the exploration schedule and train_freq behave as in rl-zoo
    model.learn(total_timesteps=timesteps, callback=evaluation)
    steps, returns = evaluation.steps, evaluation.returns
    for step, mean_return in zip(steps, returns):
        print(f"{algorithm} seed {seed} step {step}: eval return {mean_return:.1f}", flush=True)
    return dict(
        algorithm=algorithm,
        seed=seed,
        steps=steps,
        eval_return=returns,
        final_eval_return=returns[-1],
        best_eval_return=max(returns),
        wall_seconds=time.perf_counter() - start,
        gradient_steps=int(model._n_updates),
    )


def summarise(runs: list[dict]) -> dict:
    summary = {}
    for algorithm in sorted({r["algorithm"] for r in runs}):
        mine = [r for r in runs if r["algorithm"] == algorithm]
        curves = np.array([r["eval_return"] for r in mine if len(r["eval_return"]) == len(mine[0]["eval_return"])])
        summary[algorithm] = dict(
            seeds=[r["seed"] for r in mine],
            steps=mine[0]["steps"],
            mean_eval_return=curves.mean(axis=0).round(2).tolist(),
            std_eval_return=curves.std(axis=0).round(2).tolist(),
            final_eval_return_per_seed=[r["final_eval_return"] for r in mine],
            best_eval_return_per_seed=[r["best_eval_return"] for r in mine],
            mean_final_eval_return=float(np.mean([r["final_eval_return"] for r in mine])),
            seeds_reaching_475=int(sum(r["best_eval_return"] >= 475 for r in mine)),
            mean_wall_seconds=float(np.mean([r["wall_seconds"] for r in mine])),
        )
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--timesteps", type=int, default=50_000)
    parser.add_argument("--eval-freq", type=int, default=2500)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--algorithms", nargs="+", default=["IQN", "QRDQN"])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--output", type=Path, default=RESULTS)
    parser.add_argument(
        "--keep-existing", action="store_true", help="keep the runs already in --output for pairs not scheduled now"
    )
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    runs: list[dict] = []
    scheduled = {(algorithm, seed) for algorithm in args.algorithms for seed in args.seeds}
    if args.keep_existing and args.output.exists():
        # Resume: keep the finished runs of other (algorithm, seed) pairs, rerun the scheduled ones
        previous = json.loads(args.output.read_text())["runs"]
        runs = [r for r in previous if (r["algorithm"], r["seed"]) not in scheduled]
    for seed in args.seeds:
        for algorithm in args.algorithms:
            runs.append(run(algorithm, seed, args.timesteps, args.eval_freq, args.eval_episodes))
            atomic_write_json(
                args.output,
                dict(
                    benchmark="IQN vs QR-DQN on CartPole-v1, rl-zoo QR-DQN hyper-parameters",
                    hyperparameters=dict(ZOO_QRDQN_CARTPOLE, net_arch=[256, 256], qrdqn_n_quantiles=10),
                    eval=dict(freq=args.eval_freq, episodes=args.eval_episodes, deterministic=True),
                    conditions=dict(
                        torch_threads=args.threads,
                        cpu_count=os.cpu_count(),
                        platform=platform.platform(),
                        torch=th.__version__,
                        load_average=os.getloadavg(),
                        note="shared machine: other jobs ran at the same time; wall times are indicative only",
                    ),
                    summary=summarise(runs),
                    runs=runs,
                ),
            )
    print(f"results written to {args.output}")


if __name__ == "__main__":
    main()
