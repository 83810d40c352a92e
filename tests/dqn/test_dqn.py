"""sb3_driqn's DQN: SB3's DQN, bit for bit, plus ``train/grad_norm`` (the gradient norm before clipping; its logging is
tested with IQN's and DRIQN's in tests/common/test_grad_norm_logging.py)."""

from __future__ import annotations

import pytest
import stable_baselines3
import torch as th

from sb3_driqn.common.gradient_norm import GradientNormRecorder
from sb3_driqn.dqn import DQN
from sb3_driqn.experiments.models import algorithm_class

TINY = dict(
    learning_starts=50, buffer_size=500, batch_size=16, train_freq=4, gradient_steps=2, policy_kwargs={"net_arch": [16]}
)


def test_the_recorder_gives_the_norm_before_clipping_once_per_step():
    weight = th.nn.Parameter(th.zeros(2))
    bias = th.nn.Parameter(th.zeros(1))
    frozen = th.nn.Parameter(th.ones(1), requires_grad=False)
    optimizer = th.optim.SGD([weight, bias], lr=0.1)
    with GradientNormRecorder([weight, bias, frozen], optimizer) as recorder:
        for scale in (1.0, 2.0):
            optimizer.zero_grad()
            (scale * (3 * weight[0] + 4 * bias[0])).backward()
            th.nn.utils.clip_grad_norm_([weight, bias], 1.0)
            optimizer.step()
        optimizer.zero_grad()
        (weight.sum() * 0 + 12 * bias[0]).backward()  # two backward passes before one step: the accumulated gradient
        (5 * bias[0]).backward()
        optimizer.step()
    assert recorder.norms == pytest.approx([5.0, 10.0, 17.0])
    optimizer.zero_grad()
    (weight.sum()).backward()
    optimizer.step()
    assert len(recorder.norms) == 3, "the hooks are removed on exit"


def test_dqn_trains_as_sb3s_dqn_bit_for_bit():
    ours = DQN("MlpPolicy", "CartPole-v1", seed=3, **TINY).learn(300)
    theirs = stable_baselines3.DQN("MlpPolicy", "CartPole-v1", seed=3, **TINY).learn(300)
    assert ours._n_updates == theirs._n_updates > 0
    for mine, reference in zip(ours.policy.state_dict().values(), theirs.policy.state_dict().values(), strict=True):
        assert th.equal(mine, reference)


def test_the_experiments_train_this_dqn_and_models_of_either_class_load_in_the_other(tmp_path):
    assert algorithm_class("dqn") is DQN
    stable_baselines3.DQN("MlpPolicy", "CartPole-v1", seed=0, **TINY).save(tmp_path / "sb3")
    DQN("MlpPolicy", "CartPole-v1", seed=0, **TINY).save(tmp_path / "ours")
    loaded = DQN.load(tmp_path / "sb3")
    assert isinstance(loaded, stable_baselines3.DQN) and loaded.batch_size == 16
    assert stable_baselines3.DQN.load(tmp_path / "ours").batch_size == 16
