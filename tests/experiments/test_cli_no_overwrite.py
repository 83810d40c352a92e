"""No silent overwrite (issue 36, item 3): ``train`` refuses a directory that holds a run unless ``--resume`` or
``--overwrite``, the default ``--output`` names the noise and the level, ``--resume`` refuses a checkpoint of
another run and arguments that contradict the run, and an interrupted ``train`` says truthfully how it continues."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cli_runner import run_cli

from sb3_driqn.cli import _default_train_output, _interrupted_message, build_parser
from sb3_driqn.common.checkpoint import checkpoint_summary
from sb3_driqn.experiments.training import hyperparameters_sha256, run_identity

ROOT = Path(__file__).resolve().parents[2]
FIXTURE = ROOT / "tests" / "fixtures" / "run-before-issue32"
#: a CartPole run of a few seconds, with a checkpoint of its end
TINY = (
    "--algo",
    "iqn",
    "--env",
    "CartPole-v1",
    "--timesteps",
    "64",
    "--checkpoint-freq",
    "32",
    "--keep-checkpoints",
    "--hyperparams",
    "learning_starts:16",
    "buffer_size:200",
    "batch_size:8",
    "policy_kwargs:{net_arch: [8]}",
    "--no-progress",
)


def default_output(*argv: str) -> str:
    args = build_parser().parse_args(["train", *argv])
    return str(_default_train_output(args, "driqn" if args.algo.startswith("driqn") else args.algo))


def test_the_default_output_names_the_noise_and_the_level():
    assert default_output("--algo", "iqn") == "runs/train/iqn-usv_nav-MarineNavNoisy-v0-gaussian+poisson-0.6-seed0"
    assert default_output("--algo", "iqn", "--level", "0.2") == (
        "runs/train/iqn-usv_nav-MarineNavNoisy-v0-gaussian+poisson-0.2-seed0"
    )
    assert default_output("--algo", "driqn-w", "--noise", "gaussian,occlusion", "--level", "0.4", "--seed", "3") == (
        "runs/train/driqn-w-usv_nav-MarineNavNoisy-v0-gaussian+occlusion-0.4-seed3"
    )
    # the id fixes the noise: its registered arguments name it
    assert default_output("--algo", "iqn", "--env", "usv_nav/MarineNavNoisy-Level0.4-v0") == (
        "runs/train/iqn-usv_nav-MarineNavNoisy-Level0.4-v0-gaussian+poisson-0.4-seed0"
    )
    # the paper's hyperparameters are another setting: another directory
    assert default_output("--algo", "iqn", "--preset", "paper") == (
        "runs/train/iqn-usv_nav-MarineNavNoisy-v0-gaussian+poisson-0.6-paper-seed0"
    )
    # environments without a noise argument keep the short name
    assert default_output("--algo", "iqn", "--env", "CartPole-v1") == "runs/train/iqn-CartPole-v1-seed0"
    assert default_output("--algo", "dqn", "--env", "usv_nav/MarineNav-v0") == "runs/train/dqn-usv_nav-MarineNav-v0-seed0"


def test_a_directory_holding_a_run_is_refused_and_overwrite_starts_anew(tmp_path):
    run = tmp_path / "run"
    run.mkdir()  # an empty directory is fine
    assert run_cli("train", *TINY, "--output", str(run))[0] == 0
    (run / "notes.txt").write_text("mine")
    before = {path.name: path.stat().st_mtime_ns for path in run.iterdir()}

    status, _, err = run_cli("train", *TINY, "--seed", "1", "--output", str(run))
    assert status == 2 and len(err.strip().splitlines()) == 1
    # the first four of its files, by name (a CartPole run also has its final evaluation of the return)
    assert f"{run} already holds a run (checkpoints/, final_evaluation.json, model.zip, progress.csv and 2 more)" in err
    assert f"`sb3-driqn train --resume {run}`" in err and "--overwrite" in err
    assert {path.name: path.stat().st_mtime_ns for path in run.iterdir()} == before  # nothing touched

    status, out, _ = run_cli("train", *TINY, "--seed", "1", "--overwrite", "--output", str(run))
    assert status == 0 and f"--overwrite: deleted the earlier run's files in {run}" in out
    assert json.loads((run / "run_config.json").read_text())["seed"] == 1
    assert (run / "notes.txt").read_text() == "mine"  # not a file of the run: left alone


def test_overwrite_and_resume_exclude_each_other(tmp_path):
    status, _, err = run_cli("train", "--resume", str(tmp_path), "--overwrite")
    assert status == 2 and "--overwrite starts a run anew and --resume" in err


def test_the_run_identity_is_in_run_config_and_in_every_checkpoint(tmp_path):
    run = tmp_path / "run"
    assert run_cli("train", *TINY, "--output", str(run))[0] == 0
    config = json.loads((run / "run_config.json").read_text())
    identity = config["run_identity"]
    assert identity == run_identity(config)
    assert identity["seed"] == 0 and identity["algo"] == "iqn" and identity["env_id"] == "CartPole-v1"
    assert checkpoint_summary(run / "checkpoints")["run_identity"] == identity
    # the hash changes with a hyperparameter, not with the step budget
    overrides = config["overrides"]
    assert identity["hyperparams_sha256"] == hyperparameters_sha256("iqn", "CartPole-v1", None, overrides)
    assert identity["hyperparams_sha256"] != hyperparameters_sha256("iqn", "CartPole-v1", None, {**overrides, "gamma": 0.9})
    assert identity["hyperparams_sha256"] == hyperparameters_sha256(
        "iqn", "CartPole-v1", None, {**overrides, "n_timesteps": 10}
    )


def test_resume_refuses_a_checkpoint_of_another_run(tmp_path):
    run = tmp_path / "run"
    assert run_cli("train", *TINY, "--output", str(run))[0] == 0
    # a new run (seed 7, other hyperparameters) recorded itself, then died before its first checkpoint
    config = json.loads((run / "run_config.json").read_text())
    config["seed"] = 7
    config["overrides"]["batch_size"] = 16
    config["run_identity"] = run_identity(config)
    (run / "run_config.json").write_text(json.dumps(config))
    status, _, err = run_cli("train", "--resume", str(run), "--timesteps", "96")
    assert status == 2 and len(err.strip().splitlines()) == 1
    assert "describe different runs (seed 0 in the checkpoint, 7 in run_config.json; hyperparameters' SHA-256" in err


def test_resume_refuses_arguments_that_contradict_the_run(tmp_path):
    run = tmp_path / "run"
    shutil.copytree(FIXTURE, run)  # DRIQN on the USV, seed 3, level 0.4
    status, _, err = run_cli(
        "train", "--resume", str(run), "--timesteps", "300", "--env", "CartPole-v1", "--seed", "5", "--algo", "iqn"
    )
    assert status == 2 and len(err.strip().splitlines()) == 1
    assert (
        f"--resume {run} continues the run as its run_config.json records it, and these arguments differ from it: "
        "--env CartPole-v1 (the run's: usv_nav/MarineNavNoisy-v0); --seed 5 (the run's: 3); --algo iqn (the run's: driqn)"
    ) in err
    status, _, err = run_cli(
        "train", "--resume", str(run), "--timesteps", "300", "--level", "0.6", "--hyperparams", "n_cosines:8", "gamma:0.5"
    )
    assert status == 2 and "--level 0.6 (the run's: 0.4); --hyperparams gamma:0.5 (the run's: None)" in err
    assert "n_cosines" not in err  # agrees with the run


def test_the_old_fixture_resumes_with_arguments_that_agree(tmp_path):
    run = tmp_path / "run"
    shutil.copytree(FIXTURE, run)  # written before run identities: resumes without one
    status, out, err = run_cli("train", "--resume", str(run), "--timesteps", "300", "--seed", "3", "--algo", "driqn")
    assert status == 0, err
    assert "resuming" in out and "from the checkpoint at 200 steps" in out


def test_the_interrupt_message_tells_how_the_run_continues(tmp_path):
    run = tmp_path / "run"
    assert run_cli("train", *TINY, "--output", str(run))[0] == 0
    args = build_parser().parse_args(["train", "--algo", "iqn"])
    args.run_dir = run
    steps = checkpoint_summary(run / "checkpoints")["num_timesteps"]
    assert _interrupted_message(args) == (
        f"sb3-driqn train: interrupted; continue the run from its last checkpoint ({steps} steps) with "
        f"`sb3-driqn train --resume {run}`"
    )
    shutil.rmtree(run / "checkpoints")
    assert "interrupted before the run's first checkpoint" in _interrupted_message(args)
    assert "--overwrite" in _interrupted_message(args)


def test_sigterm_during_train_stops_it_with_the_resume_command(tmp_path):
    run = tmp_path / "run"
    arguments = [*TINY]
    arguments[arguments.index("64")] = "200000"
    process = subprocess.Popen(
        [sys.executable, "-m", "sb3_driqn.cli", "train", *arguments, "--output", str(run)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        deadline = time.monotonic() + 120
        while not (run / "checkpoints" / "latest").is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        process.send_signal(signal.SIGTERM)
        _, err = process.communicate(timeout=120)
    finally:
        process.kill()
    assert process.returncode == 130, err
    assert err.strip().splitlines()[-1].startswith("sb3-driqn train: interrupted; continue the run from its last checkpoint")
    assert err.strip().endswith(f"`sb3-driqn train --resume {run}`")


@pytest.mark.parametrize("given", [["--eval-freq", "5"], ["--output", "elsewhere"], ["--strategies", "adaptive"]])
def test_other_options_given_with_resume_must_agree(tmp_path, given):
    run = tmp_path / "run"
    shutil.copytree(FIXTURE, run)
    status, _, err = run_cli("train", "--resume", str(run), "--timesteps", "300", *given)
    assert status == 2 and given[0] in err and "differ from it" in err


def test_resume_refuses_a_run_config_that_lost_its_arguments(tmp_path):
    run = tmp_path / "run"
    assert run_cli("train", *TINY, "--output", str(run))[0] == 0
    (run / "run_config.json").write_text("{}")
    status, _, err = run_cli("train", "--resume", str(run), "--timesteps", "400")
    assert status == 2 and err.strip().splitlines() == [
        f"sb3-driqn train: error: {run / 'run_config.json'} is damaged: it lacks algo, env_id, total_timesteps, so it "
        "does not say how the run was started; the run cannot be resumed from it"
    ]
