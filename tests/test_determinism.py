"""Determinism on CPU: the same seed gives the same training curve for IQN and DRIQN, value for value.

Each run records, after every ``train()`` call, every numeric ``train/*`` value in the logger (loss, quantile
statistics, DRIQN's lambda, per-group losses and DRO loss, learning rates, skipped steps, fallbacks; not the
QP solve time, which is a wall-clock measurement), and the evaluation history of a NavigationEvalCallback.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import usv_nav
from stable_baselines3.common.callbacks import BaseCallback

from sb3_driqn import DRIQN, IQN
from sb3_driqn.navigation.callbacks import NavigationEvalCallback

TOTAL, EVAL_FREQ = 200, 50
SMALL = dict(
    policy_kwargs=dict(net_arch=[16]),
    n_quantiles=4,
    n_target_quantiles=4,
    n_policy_quantiles=8,
    n_cosines=8,
    learning_starts=40,
    buffer_size=1000,
    batch_size=8,
    train_freq=4,
    target_update_interval=40,
)
WALL_CLOCK_KEYS = ("train/qp_solve_time_ms",)


class TrainingCurve(BaseCallback):
    """The numeric ``train/*`` logger values after each ``train()`` call (read at the next rollout start)."""

    def __init__(self) -> None:
        super().__init__()
        self.updates: list[dict[str, float]] = []
        self._seen_updates = 0

    def _read(self) -> None:
        if self.model._n_updates == self._seen_updates:
            return
        self._seen_updates = self.model._n_updates
        values = self.model.logger.name_to_value
        self.updates.append(
            {
                key: float(value)
                for key, value in values.items()
                if key.startswith("train/") and key not in WALL_CLOCK_KEYS and isinstance(value, int | float | np.number)
            }
        )

    def _on_rollout_start(self) -> None:
        self._read()

    def _on_training_end(self) -> None:
        self._read()

    def _on_step(self) -> bool:
        return True


def run(algo: str, seed: int, tmp_path) -> tuple[list[dict[str, float]], dict[str, np.ndarray], dict[str, th.Tensor]]:
    th.set_num_threads(1)
    env = gym.make("usv_nav/MarineNavNoisy-v0", max_episode_steps=30)
    model = (DRIQN if algo == "driqn" else IQN)("MlpPolicy", env, seed=seed, **SMALL)
    curve = TrainingCurve()
    evaluation = NavigationEvalCallback(
        scenarios=usv_nav.make_eval_suite(2, seed=5),
        eval_freq=EVAL_FREQ,
        max_episode_steps=15,
        noise={"conditions": ["gaussian", "poisson"], "level": 0.6},
        verbose=0,
    )
    model.learn(TOTAL, callback=[curve, evaluation])
    return curve.updates, evaluation.history.to_arrays(), model.policy.state_dict()


@pytest.mark.parametrize("algo", ["iqn", "driqn"])
def test_same_seed_same_training_curve_and_evaluations(algo, tmp_path):
    first_curve, first_history, first_parameters = run(algo, 4, tmp_path)
    second_curve, second_history, second_parameters = run(algo, 4, tmp_path)
    assert len(first_curve) == (TOTAL - SMALL["learning_starts"]) // SMALL["train_freq"]
    assert "train/loss" in first_curve[0] and "train/skipped_steps" in first_curve[0]
    if algo == "driqn":
        assert {"train/lambda_0", "train/lambda_1", "train/dro_loss", "train/group_loss_1"} <= set(first_curve[-1])
    assert first_curve == second_curve  # every update, every key, exactly
    assert first_history.keys() == second_history.keys() and len(first_history["timesteps"]) == TOTAL // EVAL_FREQ
    for key, value in first_history.items():
        np.testing.assert_array_equal(value, second_history[key], err_msg=key)
    for name, value in first_parameters.items():
        assert th.equal(value, second_parameters[name]), name

    other_curve, _, _ = run(algo, 5, tmp_path)
    assert [update["train/loss"] for update in other_curve] != [update["train/loss"] for update in first_curve]
