"""What the committed models believe near the goal: value, action gap and behaviour there (issue 33, exploratory).

For each model (final ``model.zip`` and ``best_model.zip`` of committed runs), greedy episodes on the pilot suite
(``--suite-seed``, the same as ``stability_pilot.py``; never the held-out suite), every scenario under both
conditions. Per episode: outcome, the predicted value of the start state against the realised discounted return.
Over the steps spent 2-10 m from the goal: their share of all steps, the mean greedy value, the mean action gap
(best minus second-best action value) and the share of steps on which the greedy action accelerates.

    python benchmarks/stability_near_goal.py results/table1-levels0.4-0.2-5e5/runs/IQN/gaussian+poisson-0.4/seed_* \
        --output results/stability-pilot/near_goal.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
import usv_nav

from sb3_driqn.common.io import atomic_write_json
from sb3_driqn.common.value_diagnostics import action_values
from sb3_driqn.experiments.models import load_model
from sb3_driqn.navigation.metrics import discounted_return
from sb3_driqn.navigation.suites import evaluation_episodes

ACCELERATE = (6, 7, 8)  # action index 3 * i_a + i_w with a = +0.4


def episodes(model, env_id: str, scenarios: list, suite_seed: int, gamma: float) -> dict:
    env = gym.make(env_id)
    plan = evaluation_episodes(len(scenarios), int(env.get_wrapper_attr("n_groups")), "all", suite_seed)
    outcomes, predicted, realised = [], [], []
    near_values, near_gaps, near_accelerate, near_steps, all_steps = [], [], [], 0, 0
    for index, group, reset_seed in plan:
        observation, info = env.reset(seed=reset_seed, options={"scenario": scenarios[index], "noise_group": group})
        rewards = []
        while True:
            values = action_values(model, observation[None])[0]
            action = int(np.argmax(values))
            if not rewards:
                predicted.append(float(values[action]))
            distance = float(info["distance_to_goal"])
            if 2.0 < distance <= 10.0:
                top = np.sort(values)[::-1]
                near_values.append(top[0])
                near_gaps.append(top[0] - top[1])
                near_accelerate.append(action in ACCELERATE)
                near_steps += 1
            all_steps += 1
            observation, reward, terminated, truncated, info = env.step(action)
            rewards.append(float(reward))
            if terminated or truncated:
                break
        outcomes.append(info["outcome"] if terminated else "timeout")
        realised.append(discounted_return(rewards, gamma))
    env.close()
    outcomes = np.array(outcomes)
    return {
        "SR": float(np.mean(outcomes == "success")),
        "CR": float(np.mean(outcomes == "collision")),
        "TR": float(np.mean(outcomes == "timeout")),
        "predicted_start_value": float(np.mean(predicted)),
        "realised_return": float(np.mean(realised)),
        "value_bias": float(np.mean(np.array(predicted) - np.array(realised))),
        "near_goal_step_share": near_steps / all_steps,
        "near_goal_value": float(np.mean(near_values)) if near_values else None,
        "near_goal_action_gap": float(np.mean(near_gaps)) if near_gaps else None,
        "near_goal_action_gap_median": float(np.median(near_gaps)) if near_gaps else None,
        "near_goal_accelerate_share": float(np.mean(near_accelerate)) if near_accelerate else None,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--env-id", default="usv_nav/MarineNavNoisy-Level0.4-v0")
    parser.add_argument("--n-scenarios", type=int, default=30)
    parser.add_argument("--suite-seed", type=int, default=31_337_033)
    parser.add_argument("--output", type=Path, required=True)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    scenarios = usv_nav.make_eval_suite(args.n_scenarios, seed=args.suite_seed)
    results = json.loads(args.output.read_text()) if args.output.exists() else {}
    for run in args.runs:
        for name in ("model.zip", "best_model.zip"):
            key = f"{run}/{name}"
            if key in results or not (run / name).exists():
                continue
            model = load_model(run / name)
            results[key] = episodes(model, args.env_id, scenarios, args.suite_seed, float(model.gamma))
            atomic_write_json(args.output, results)
            print(key, json.dumps(results[key]), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
