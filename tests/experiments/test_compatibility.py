"""Run directories written before the restructuring of issue 32 (commit 6f4c0f2) still load, and
resume to the numbers that code gave (``tests/fixtures/run-before-issue32/README.md`` says how the run was made)."""

import shutil
from pathlib import Path

import pytest

from sb3_driqn.experiments.models import load_model
from sb3_driqn.experiments.training import plan_resume, resume_run
from sb3_driqn.navigation.callbacks import load_evaluations

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "run-before-issue32"


@pytest.fixture
def old_run(tmp_path):
    run = tmp_path / "run"
    shutil.copytree(FIXTURE, run)
    return run


def test_a_model_and_evaluation_history_made_before_issue_32_load(old_run):
    model = load_model(old_run / "model.zip")
    assert type(model).__name__ == "DRIQN" and model.num_timesteps == 200
    history = load_evaluations(old_run / "evaluations.npz")
    assert history.timesteps == [100, 200] and history.strategies == ["greedy"]


def test_a_run_made_before_issue_32_resumes_from_its_checkpoint_to_the_same_numbers(old_run):
    plan = plan_resume(old_run, total_timesteps=300)
    assert (plan.mode, plan.from_timesteps) == ("checkpoint", 200)
    record = resume_run(old_run, total_timesteps=300)
    assert record["resumed_from"] == 200 and record["total_timesteps"] == 300
    assert record["final"]["greedy"]["FCR"] == pytest.approx(-198.29631485861455, abs=1e-9)
    assert load_evaluations(old_run / "evaluations.npz").timesteps == [100, 200, 300]


def test_a_finished_run_made_before_issue_32_extends_from_its_model(old_run):
    shutil.rmtree(old_run / "checkpoints")
    assert plan_resume(old_run, total_timesteps=300).mode == "model"
    record = resume_run(old_run, total_timesteps=300)
    assert record["extended_from"] == 200
    assert record["final"]["greedy"]["FCR"] == pytest.approx(-198.73431927789957, abs=1e-9)
