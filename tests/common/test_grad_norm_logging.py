"""``train/grad_norm``: the total gradient norm before clipping, logged by IQN, DRIQN and sb3_driqn's DQN."""

from __future__ import annotations

import types

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import Logger

from sb3_driqn import DRIQN, IQN
from sb3_driqn.common.guards import guarded_gradient_check
from sb3_driqn.dqn import DQN


def test_the_norm_left_on_the_model_is_the_one_before_clipping():
    parameter = th.nn.Parameter(th.zeros(2))
    parameter.grad = th.tensor([3.0, 4.0])
    model = types.SimpleNamespace()
    assert guarded_gradient_check(model, [parameter], max_grad_norm=1.0)
    assert float(model._last_gradient_norm) == pytest.approx(5.0)
    assert float(parameter.grad.norm()) == pytest.approx(1.0, rel=1e-5)  # and the gradient was clipped
    parameter.grad = th.tensor([6.0, 8.0])
    assert guarded_gradient_check(model, [parameter], max_grad_norm=None)
    assert float(model._last_gradient_norm) == pytest.approx(10.0)


class RecordingLogger(Logger):
    def __init__(self):
        super().__init__(folder=None, output_formats=[])
        self.history: dict[str, list[float]] = {}

    def record(self, key, value, exclude=None):
        self.history.setdefault(key, []).append(value)
        super().record(key, value, exclude)


@pytest.mark.filterwarnings("ignore:transition without info")
@pytest.mark.parametrize("algo", [IQN, DRIQN, DQN])
def test_iqn_driqn_and_dqn_log_the_gradient_norm_before_clipping(algo):
    kwargs = {"group_key": "unused"} if algo is DRIQN else {}
    model = algo("MlpPolicy", "CartPole-v1", learning_starts=50, train_freq=4, max_grad_norm=1e-3, seed=0, **kwargs)
    logger = RecordingLogger()
    model.set_logger(logger)
    model.learn(200)
    norms = np.array(logger.history["train/grad_norm"])
    assert len(norms) > 10 and np.all(np.isfinite(norms))
    assert np.all(norms > 1e-3)  # before clipping: far above max_grad_norm, which every step was clipped to
    assert len(norms) == len(logger.history["train/loss"]), "one per training round"
    if algo is not DQN:  # DQN's recorder lives in train() only
        assert "_last_gradient_norm" in model._excluded_save_params()
