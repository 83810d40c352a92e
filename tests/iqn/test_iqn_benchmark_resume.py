"""The learning benchmark's checkpointed runs (benchmarks/bench_iqn_vs_qrdqn.py ``--checkpoints``): a run killed
after a checkpoint and started again gives the result of an uninterrupted run."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from benchmarks import _harness as harness

TINY = dict(total_timesteps=1_200, eval_freq=300, checkpoint_freq=400)


class Killed(Exception):
    """Stands for the process being killed in the middle of a run."""


def _model(seed: int = 3):
    model = harness.make_model("IQN", "CartPole-v1", seed)
    model.learning_starts = 100  # the zoo's 1000 would leave nothing to train in TINY's steps
    model.gradient_steps = 16  # the zoo's 128 per round of 256 steps: 8x the time, and nothing more to resume
    return model


def _result_without_time(result: dict) -> dict:
    return {key: value for key, value in result.items() if key not in ("wall_seconds", "resumed_at")}


@pytest.mark.slow
def test_killed_run_resumes_to_the_uninterrupted_result(tmp_path, monkeypatch):
    th.set_num_threads(1)
    settings = {"name": "tiny"}
    uninterrupted = harness.train_with_evaluation(_model(), "CartPole-v1", 3, **TINY)

    original_on_step = harness.PeriodicEvaluation._on_step

    def killed_at_1100(self):
        if self.num_timesteps == 1_100:
            raise Killed
        return original_on_step(self)

    run_dir = tmp_path / "run"
    monkeypatch.setattr(harness.PeriodicEvaluation, "_on_step", killed_at_1100)
    with pytest.raises(Killed):
        harness.train_with_evaluation(_model(), "CartPole-v1", 3, checkpoint_dir=run_dir, run_settings=settings, **TINY)
    monkeypatch.setattr(harness.PeriodicEvaluation, "_on_step", original_on_step)
    # CartPole's train_freq is 256: the checkpoints fall on rollout starts, the last before the kill at 1024 steps
    assert [path.name for path in run_dir.glob("evaluation_*.pkl")] == ["evaluation_1024.pkl"]

    resumed = harness.train_with_evaluation(_model(), "CartPole-v1", 3, checkpoint_dir=run_dir, run_settings=settings, **TINY)
    assert resumed["resumed_at"] == [1024]
    assert _result_without_time(resumed) == _result_without_time(uninterrupted)
    assert resumed["steps"] == [300, 600, 900, 1200]
    assert resumed["wall_seconds"] > 0


def test_a_checkpoint_of_other_settings_is_not_resumed(tmp_path):
    th.set_num_threads(1)
    run_dir = tmp_path / "run"
    short = dict(total_timesteps=500, eval_freq=250, checkpoint_freq=200)
    first = harness.train_with_evaluation(_model(), "CartPole-v1", 3, checkpoint_dir=run_dir, run_settings={"a": 1}, **short)
    assert "resumed_at" not in first
    # the checkpoint at 256 steps is on disk (no final one); other settings start afresh, the same ones resume
    other = harness.train_with_evaluation(_model(), "CartPole-v1", 3, checkpoint_dir=run_dir, run_settings={"a": 2}, **short)
    assert "resumed_at" not in other
    again = harness.train_with_evaluation(_model(), "CartPole-v1", 3, checkpoint_dir=run_dir, run_settings={"a": 2}, **short)
    assert again["resumed_at"] == [256]
    assert np.allclose(again["eval_return"], other["eval_return"])
