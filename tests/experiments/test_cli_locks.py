"""One writer per directory on the command line: ``train`` (new and ``--resume``) and ``report`` refuse a directory
that another process holds, with one line naming the holder, and leave it as it was."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from sb3_driqn.common.dirlock import LOCK_FILE_NAME

ROOT = Path(__file__).resolve().parents[2]
CLI = [sys.executable, "-m", "sb3_driqn.cli"]


@pytest.fixture
def held(tmp_path):
    """A directory whose lock another process holds (for 120 s at most), with a file in it."""
    directory = tmp_path / "held"
    directory.mkdir()
    (directory / "keep.txt").write_text("untouched")
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from sb3_driqn.common.dirlock import lock_directory\n"
            f"with lock_directory({str(directory)!r}):\n    print('locked', flush=True); time.sleep(120)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout.readline().strip() == "locked"
    yield directory, holder.pid
    holder.kill()
    holder.wait()


def refused(arguments, pid):
    started = time.monotonic()
    result = subprocess.run([*CLI, *arguments], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert result.returncode != 0, result.stdout
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "in use by another writer" in lines[0] and f"pid {pid}" in lines[0], result.stderr
    return time.monotonic() - started


def test_train_into_a_held_directory_is_refused(held):
    directory, pid = held
    refused(["train", "--algo", "iqn", "--env", "CartPole-v1", "--timesteps", "64", "--output", str(directory)], pid)
    assert sorted(path.name for path in directory.iterdir()) == sorted([LOCK_FILE_NAME, "keep.txt"])


def test_train_resume_of_a_held_directory_is_refused(held):
    directory, pid = held
    refused(["train", "--resume", str(directory)], pid)
    assert (directory / "keep.txt").read_text() == "untouched"


def test_report_into_held_figures_is_refused(held, tmp_path):
    directory, pid = held
    page = tmp_path / "page.md"
    refused(["report", str(ROOT / "results" / "table2-level0.5-5e5"), "--output", str(page), "--figures", str(directory)], pid)
    assert not page.exists()
