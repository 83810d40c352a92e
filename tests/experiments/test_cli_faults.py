"""Faults and small surprises on the command line (issue 36, items 6 and 7 of Why): a full disk, a sweep stopped by
SIGTERM, temporary files left by a killed ``report``, integer hyperparameters written ``1e3``, an ``evaluate
--output`` that cannot be written, SB3's DQN with ``train_freq:0``."""

from __future__ import annotations

import errno
import os
import signal
import time
from pathlib import Path

import pytest
from cli_runner import run_cli

import sb3_driqn.common.io as sb3_io
from sb3_driqn.cli import main
from sb3_driqn.common.io import atomic_output_path, remove_stale_temporaries
from sb3_driqn.experiments.sweep import SweepTerminated
from sb3_driqn.hyperparams import load_hyperparams, model_arguments

CARTPOLE = (
    "train",
    "--algo",
    "iqn",
    "--env",
    "CartPole-v1",
    "--timesteps",
    "32",
    "--checkpoint-freq",
    "0",
    "--hyperparams",
    "learning_starts:16",
    "buffer_size:100",
    "batch_size:8",
    "--no-progress",
)


def full_disk_text_writer(path, text, *, encoding="utf-8", make_parents=True):
    """``atomic_write_text`` on a full disk: the write into the temporary file fails with ENOSPC (no file named)."""
    with atomic_output_path(path, make_parents=make_parents) as temporary:
        temporary.write_bytes(b"")
        raise OSError(errno.ENOSPC, "No space left on device")


def test_a_full_disk_during_train_gives_one_line_naming_the_file(tmp_path, monkeypatch):
    monkeypatch.setattr(sb3_io, "atomic_write_text", full_disk_text_writer)
    status, _, err = run_cli(*CARTPOLE, "--output", str(tmp_path / "run"))
    assert status == 2
    assert err.strip().splitlines() == [
        f"sb3-driqn train: error: no space left on device while writing {tmp_path / 'run' / 'run_config.json'} (the "
        "files written before are intact); free some space"
    ]
    assert not [path for path in (tmp_path / "run").iterdir() if ".tmp" in path.name]  # no temporary file left


@pytest.mark.parametrize("command", ["report", "reproduce"])
def test_a_full_disk_during_report_and_reproduce_gives_one_line(tmp_path, monkeypatch, command):
    import sb3_driqn.experiments.report as report
    import sb3_driqn.experiments.reproduce as reproduce

    target = tmp_path / "results" / "figures" / "fig.pdf"

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(target))

    monkeypatch.setattr(report, "write_report", full)
    monkeypatch.setattr(reproduce, "reproduce", full)
    (tmp_path / "results" / "runs").mkdir(parents=True)
    argv = ["report", str(tmp_path / "results")] if command == "report" else ["reproduce", "--output", str(tmp_path / "r")]
    status, _, err = run_cli(*argv)
    assert status == 2
    assert err.strip().splitlines() == [
        f"sb3-driqn {command}: error: no space left on device while writing {target} (the files written before are "
        "intact); free some space"
    ]


def test_other_os_errors_are_not_taken_for_a_full_disk(tmp_path, monkeypatch):
    import sb3_driqn.experiments.reproduce as reproduce

    def denied(*args, **kwargs):
        raise OSError(errno.EIO, "Input/output error", "somewhere")

    monkeypatch.setattr(reproduce, "reproduce", denied)
    with pytest.raises(OSError, match="Input/output error"):
        main(["reproduce", "--output", str(tmp_path / "r")])


def test_a_sweep_stopped_by_sigterm_exits_130_saying_the_same_command_resumes(tmp_path, monkeypatch):
    import sb3_driqn.experiments.reproduce as reproduce

    def terminated(*args, **kwargs):
        raise SweepTerminated(signal.SIGTERM)

    monkeypatch.setattr(reproduce, "reproduce", terminated)
    status, _, err = run_cli("reproduce", "--output", str(tmp_path / "r"))
    assert status == 130
    assert err.strip().splitlines() == [
        "sb3-driqn reproduce: stopped by SIGTERM; the finished runs are kept and the unfinished ones resume with the "
        "same command"
    ]


def test_stale_temporaries_of_atomic_writes_are_removed_and_nothing_else(tmp_path):
    stale = tmp_path / ".learning_curves.pdf.ab12cd_3.tmp.pdf"
    fresh = tmp_path / ".trajectories.pdf.zz99yy88.tmp.pdf"
    others = [tmp_path / "learning_curves.pdf", tmp_path / ".hidden", tmp_path / ".sb3-driqn.lock", tmp_path / "a.tmp"]
    for path in [stale, fresh, *others]:
        path.write_text("x")
    old = time.time() - 3600
    os.utime(stale, (old, old))
    assert remove_stale_temporaries(tmp_path, older_than_s=60) == [stale]
    assert fresh.exists() and all(path.exists() for path in others)
    assert remove_stale_temporaries(tmp_path) == [fresh]


def test_report_removes_the_temporaries_a_killed_report_left(tmp_path, monkeypatch):
    import sb3_driqn.experiments.report as report

    figures = tmp_path / "results" / "figures"
    figures.mkdir(parents=True)
    (tmp_path / "results" / "runs").mkdir()
    left = figures / ".learning_curves.pdf.k3j4h5g6.tmp.pdf"  # what SIGKILL during savefig leaves
    left.write_bytes(b"%PDF-1.4 half")
    old = time.time() - 3600
    os.utime(left, (old, old))

    def page(results, page, figures, **kwargs):
        return Path(page)

    monkeypatch.setattr(report, "write_report", page)
    status, out, _ = run_cli("report", str(tmp_path / "results"))
    assert status == 0 and not left.exists()
    assert f"removed 1 temporary file(s) left in {figures} by an interrupted writer" in out


def test_integer_hyperparameters_written_with_an_exponent_are_integers():
    entry = load_hyperparams("iqn", "CartPole-v1")
    arguments = model_arguments(entry, {"buffer_size": "1e3", "learning_starts": "1e2", "batch_size": 16.0})
    assert arguments.kwargs["buffer_size"] == 1000 and isinstance(arguments.kwargs["buffer_size"], int)
    assert arguments.kwargs["learning_starts"] == 100 and arguments.kwargs["batch_size"] == 16
    assert model_arguments(entry, {"train_freq": ["4.0", "step"]}).kwargs["train_freq"] == (4, "step")
    assert (
        model_arguments(load_hyperparams("driqn", "CartPole-v1"), {"group_batch_size": "split"}).kwargs["group_batch_size"]
        == "split"
    )
    with pytest.raises(ValueError, match=r"hyperparameter buffer_size='2\.5' must be an integer"):
        model_arguments(entry, {"buffer_size": "2.5"})


def test_cli_reads_1e3_as_an_integer(tmp_path):
    status, _, err = run_cli(*CARTPOLE, "--hyperparams", "buffer_size:1e3", "learning_starts:1e1", "--output", str(tmp_path))
    assert status == 0, err
    import json

    hyperparams = json.loads((tmp_path / "run_config.json").read_text())["hyperparams"]
    assert (hyperparams["buffer_size"], hyperparams["learning_starts"]) == ("1000", "10")


def test_dqn_train_freq_zero_is_a_one_line_error(tmp_path):
    status, _, err = run_cli(
        "train", "--algo", "dqn", "--env", "CartPole-v1", "--hyperparams", "train_freq:0", "--output", str(tmp_path)
    )
    assert status == 2 and err.strip().splitlines() == [
        "sb3-driqn train: error: train_freq=0 must be a positive integer (environment steps between training rounds) "
        "or a pair (n, 'step') or (n, 'episode') with n >= 1"
    ]


def test_evaluate_output_is_checked_before_the_evaluation(tmp_path, monkeypatch):
    import sb3_driqn.cli as cli

    def must_not_run(*args, **kwargs):
        raise AssertionError("the evaluation started")

    monkeypatch.setattr(cli, "evaluate_navigation", must_not_run)
    status, _, err = run_cli("evaluate", "--planner", "apf", "--output", str(tmp_path))
    assert status == 2 and "is a directory; give a file name" in err
    blocker = tmp_path / "file"
    blocker.write_text("")
    status, _, err = run_cli("evaluate", "--planner", "apf", "--output", str(blocker / "e.json"))
    assert status == 2 and "cannot be created" in err


def test_the_nan_guard_warns_once_per_model():
    import warnings

    from sb3_driqn.common.guards import record_nonfinite_step

    class Model:
        num_timesteps = 7
        max_consecutive_nonfinite = None

    model = Model()
    with warnings.catch_warnings(record=True) as given:
        warnings.simplefilter("always")
        for _ in range(5):
            record_nonfinite_step(model)
    assert len(given) == 1 and "the gradient step at 7 steps had a non-finite loss or gradient" in str(given[0].message)
    assert model.n_skipped_steps == 5
