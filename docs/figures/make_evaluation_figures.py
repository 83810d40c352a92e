"""Figures and numbers of docs/evaluation.md, made by the package's own evaluation and plotting code.

    python docs/figures/make_evaluation_figures.py trajectories     # planner_trajectories.png/.pdf (seconds)
    python docs/figures/make_evaluation_figures.py planners         # planners_random200.json (minutes)
    python docs/figures/make_evaluation_figures.py learning-curves  # learning_curves_demo.png/.pdf (tens of minutes)

``planners`` runs APF and Bug on the 200 recorded random scenarios of the original simulator
(``../shared/reference/lin2023/random200_scenarios.json``) without noise and under Gaussian noise on all 26
values or only on beams that hit something, and stores our rates next to the original's. ``learning-curves`` is a
small demonstration of the learning-curve figure (IQN and DQN, 3 seeds, 20,000 steps each, on the noise-free paper
preset): it shows the pipeline, it is not a result of the paper's protocol (1.5e6 steps, 9 seeds).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REFERENCE = HERE.parents[1].parent / "shared" / "reference" / "lin2023"


def trajectories() -> None:
    from sb3_driqn.experiments.plots import _documentation_figure

    for path in _documentation_figure(HERE):
        print(path)


def planners() -> None:
    from usv_nav.planners import APFPlanner, BugPlanner

    from sb3_driqn.common.io import atomic_write_json
    from sb3_driqn.navigation.evaluation import evaluate_navigation

    scenarios = list(json.loads((REFERENCE / "random200_scenarios.json").read_text()).values())
    original = json.loads((REFERENCE / "summary_random200.json").read_text())
    env_kwargs = {"velocity_bound": 100.0}  # some recorded scenarios carry up to 8 cores
    results = {}
    settings = [("APF", 0.0, True), ("BA", 0.0, True)]
    settings += [
        (name, level, empty) for level in (0.2, 0.4, 0.6) for name, empty in (("APF", True), ("APF", False), ("BA", True))
    ]
    for name, level, corrupt_empty_beams in settings:
        planner = APFPlanner() if name == "APF" else BugPlanner()
        noise = (
            None if level == 0.0 else {"conditions": ["gaussian"], "level": level, "corrupt_empty_beams": corrupt_empty_beams}
        )
        started = time.perf_counter()
        result = evaluate_navigation(planner, scenarios, env_kwargs=env_kwargs, noise=noise, seed=0)
        key = f"{name}{'' if corrupt_empty_beams else '_masked'}|{level}"
        reference = original.get(key)
        results[key] = {
            "ours": {metric: result.summary[metric] for metric in ("SR", "CR", "TR", "AT", "AE")},
            "original": None
            if reference is None
            else {"SR": reference["success"], "CR": reference["collision"], "TR": reference["timeout"]},
            "seconds": round(time.perf_counter() - started, 1),
        }
        print(key, results[key], flush=True)
    atomic_write_json(HERE / "planners_random200.json", results)


def learning_curves(timesteps: int = 20_000, seeds: tuple[int, ...] = (0, 1, 2)) -> None:
    import torch
    from stable_baselines3 import DQN
    from usv_nav import MarineNavEnv, make_eval_suite

    from sb3_driqn import IQN
    from sb3_driqn.experiments.plots import plot_learning_curves, save_figure
    from sb3_driqn.navigation.callbacks import NavigationEvalCallback

    torch.set_num_threads(1)
    scenarios = make_eval_suite(5, seed=0)
    common = {
        "learning_rate": 5e-4,
        "buffer_size": 50_000,
        "learning_starts": 1_000,
        "batch_size": 32,
        "train_freq": 4,
        "target_update_interval": 1_000,
        "exploration_fraction": 0.1,
        "exploration_final_eps": 0.05,
    }
    runs: dict[str, list] = {"IQN": [], "DQN": []}
    folder = Path("runs") / "docs_learning_curves"
    for seed in seeds:
        for name, algorithm in (("IQN", IQN), ("DQN", DQN)):
            policy_kwargs = {"net_arch": [64, 64]}
            model = algorithm("MlpPolicy", MarineNavEnv(), seed=seed, policy_kwargs=policy_kwargs, **common)
            callback = NavigationEvalCallback(
                scenarios=scenarios,
                eval_freq=1_000,
                n_eval_envs=5,
                max_episode_steps=300,
                log_path=folder / f"{name}-seed{seed}",
                verbose=0,
            )
            started = time.perf_counter()
            model.learn(timesteps, callback=callback)
            print(f"{name} seed {seed}: {time.perf_counter() - started:.0f} s", flush=True)
            runs[name].append(callback.history)
    figure = plot_learning_curves(runs, span=5, title="demo: 5 scenarios, 3 seeds, 20k steps, no noise")
    for path in save_figure(figure, HERE / "learning_curves_demo"):
        print(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("what", choices=["trajectories", "planners", "learning-curves"])
    what = parser.parse_args().what
    {"trajectories": trajectories, "planners": planners, "learning-curves": learning_curves}[what]()


if __name__ == "__main__":
    main()
