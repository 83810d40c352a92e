"""Train DRIQN on the noisy USV navigation task with plain Stable-Baselines3 code, then plot what it learned.

What this shows, in the order a user writes it:

1. the environment: ``gymnasium.make("usv_nav/MarineNavNoisy-v0", level=...)`` draws one noise condition per
   episode (gaussian or poisson) and reports it as ``info["noise_group"]``;
2. the model: ``DRIQN("NavigationPolicy", env, ...)`` with the original navigation hyperparameters (the
   packaged ``sb3_driqn/hyperparams/driqn.yml`` holds the same values);
3. the evaluation: :class:`~sb3_driqn.navigation.callbacks.NavigationEvalCallback` evaluates greedy and adaptive
   action selection on a fixed 15-scenario suite every ``--eval-freq`` steps and writes ``evaluations.npz``;
4. the figures: the learning curves of that history and the trajectories of the final model on one scenario.

    python examples/train_driqn_sb3.py --timesteps 200000 --output runs/example_driqn

The default budget (100,000 steps) takes roughly 15-30 minutes on one CPU core; ``--timesteps 1500000``
is the paper's budget. torch runs on one thread (``--threads N`` for more): for networks this small one thread
is usually the fastest, and torch's default (every core) was about 10 times slower on a loaded machine.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import gymnasium as gym
import matplotlib
import torch

matplotlib.use("Agg")

import usv_nav  # noqa: E402  (registers the usv_nav/... ids)
from stable_baselines3.common.monitor import Monitor  # noqa: E402

from sb3_driqn import DRIQN  # noqa: E402
from sb3_driqn.experiments.plots import plot_learning_curves, plot_trajectories, save_figure  # noqa: E402
from sb3_driqn.navigation.callbacks import NavigationEvalCallback  # noqa: E402
from sb3_driqn.navigation.evaluation import evaluate_navigation  # noqa: E402


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timesteps", type=int, default=100_000, help="training steps (paper: 1,500,000)")
    parser.add_argument("--level", type=float, default=0.6, help="noise level of gaussian + poisson")
    parser.add_argument("--eval-freq", type=int, default=10_000, help="evaluate every N steps")
    parser.add_argument("--eval-scenarios", type=int, default=15, help="size of the evaluation suite")
    parser.add_argument("--learning-starts", type=int, default=10_000, help="random steps before learning")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1, as sb3-driqn train)")
    parser.add_argument("--output", type=Path, default=Path("runs/example_driqn"))
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    # 1. The noisy environment: one noise condition per episode, reported as info["noise_group"].
    env_kwargs = {"noise": ["gaussian", "poisson"], "level": args.level}
    env = Monitor(gym.make("usv_nav/MarineNavNoisy-v0", **env_kwargs))

    # 2. DRIQN with the original navigation hyperparameters (METHOD section 3 and 4).
    model = DRIQN(
        "NavigationPolicy",
        env,
        learning_rate=1e-4,
        buffer_size=min(1_000_000, max(args.timesteps, 1_000)),
        learning_starts=args.learning_starts,
        batch_size=32,  # per noise group
        train_freq=4,
        target_update_interval=10_000 if args.timesteps >= 100_000 else 1_000,
        exploration_fraction=0.1,
        exploration_final_eps=0.05,
        max_grad_norm=0.5,
        substitution="output_layer",  # "whole_network" is DRIQN-W
        policy_kwargs=dict(optimizer_kwargs=dict(eps=1e-8)),  # the original Adam eps (IQN: 0.01 / batch)
        seed=args.seed,
        verbose=0,
    )

    # 3. Periodic evaluation on a fixed suite, with the same noise for every evaluation.
    suite = usv_nav.make_eval_suite(args.eval_scenarios, seed=2024)
    evaluation_callback = NavigationEvalCallback(
        scenarios=suite,
        suite_seed=2024,
        noise={"conditions": env_kwargs["noise"], "level": args.level},
        eval_freq=args.eval_freq,
        n_eval_envs=5,
        log_path=args.output,
        best_model_save_path=args.output,
        verbose=1,
    )
    model.learn(args.timesteps, callback=evaluation_callback, progress_bar=False)
    model.save(args.output / "driqn_model.zip")
    print(f"QP fallbacks: {model.n_qp_fallbacks} over {model.qp_solver.n_calls} QP solves")

    # 4. Figures: learning curves of the history, then the final model's paths on the first scenario.
    if len(evaluation_callback.history):
        figure = plot_learning_curves({"DRIQN": [args.output / "evaluations.npz"]}, title="DRIQN learning curves")
        save_figure(figure, args.output / "learning_curves", formats=("png",))
    paths = {}
    for strategy in ("greedy", "adaptive"):
        result = evaluate_navigation(
            model,
            suite[:1],
            noise={"conditions": env_kwargs["noise"], "level": args.level},
            strategy=strategy,
            seed=2024,
            return_trajectories=True,
        )
        paths[f"DRIQN-{strategy}"] = result.episodes[0]
    figure = plot_trajectories(suite[0], paths, title="DRIQN on scenario 0")
    save_figure(figure, args.output / "trajectories", formats=("png",))
    print(f"model, evaluations and figures in {args.output}")


if __name__ == "__main__":
    main(sys.argv[1:])
