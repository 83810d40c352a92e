"""The authors' pretrained IQN weights, loaded into our NavigationPolicy, navigate our simulator as well as they
did the original one: evidence that the architecture (linear encoders, concatenation order, cosine indices 0..63)
is the original one. The 30 scenarios of the original eval_config.json; the pretrained IQN (greedy, random
fractions) reached the goal in 23 to 28 of them over 5 recorded runs. With ReLU encoders the same weights reach 23."""

import json

import numpy as np
import pytest

from sb3_driqn import IQN
from sb3_driqn.iqn import load_original_iqn_weights

usv_nav = pytest.importorskip("usv_nav")
gym = pytest.importorskip("gymnasium")


def test_pretrained_weights_navigate_the_recorded_scenarios(lin2023):
    weights = lin2023 / "iqn_seed3_network_params.pth"
    if not weights.exists() or not (lin2023 / "eval_config.json").exists():
        pytest.skip("pretrained weights or eval_config.json not found")
    scenarios = json.loads((lin2023 / "eval_config.json").read_text())
    recorded = json.loads((lin2023 / "eval_config_outcomes.json").read_text())
    recorded_goals = [
        sum(entry["outcome"] == "reach goal" for entry in recorded[run].values())
        for run in ["IQN_greedy"] + [f"IQN_greedy_run{index}" for index in range(2, 6)]
    ]
    env = gym.make("usv_nav/MarineNav-v0")
    model = IQN("NavigationPolicy", env, buffer_size=100, seed=0)
    load_original_iqn_weights(model.policy, weights)

    outcomes = {}
    for name, scenario in scenarios.items():
        observation, info = env.reset(options={"scenario": scenario})
        for _ in range(1000):
            action, _ = model.predict(observation, deterministic=True)
            observation, _, terminated, truncated, info = env.step(int(action))
            if terminated or truncated:
                break
        outcomes[name] = info["outcome"]
    goals = sum(outcome == "success" for outcome in outcomes.values())
    # Deterministic fractions: 28 of 30 with the faithful network (the recorded runs: 23..28, mean 26)
    assert goals >= int(np.mean(recorded_goals)), (goals, recorded_goals, outcomes)
