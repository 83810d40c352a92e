"""The repository around the package: the Makefile's install step, .gitignore, the skip messages of tests that
need ``../shared``."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def make_dry_run(*arguments):
    if shutil.which("make") is None:
        pytest.skip("make is not installed: the Makefile's venv recipe is not checked")
    # -B: print the recipe even when .venv is up to date; -n: print, run nothing
    result = subprocess.run(["make", "-n", "-B", "venv", *arguments], cwd=REPO_ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return [line for line in result.stdout.splitlines() if "pip install torch" in line]


def test_make_venv_installs_plain_torch_unless_an_index_is_given():
    assert [line.split("python ", 1)[1].strip() for line in make_dry_run()] == ["-m pip install torch==2.13.0"]
    (line,) = make_dry_run("TORCH_INDEX=https://download.pytorch.org/whl/cpu")
    assert line.rstrip().endswith(
        "pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu --retries 1 --timeout 30"
    )


def test_default_output_folders_are_ignored_by_git():
    if shutil.which("git") is None or not (REPO_ROOT / ".git").exists():
        pytest.skip("not a git checkout: .gitignore is not checked")
    paths = ["logs/driqn/run.zip", "results/quick/sweep.json", "runs/train/x/model.zip"]
    result = subprocess.run(["git", "check-ignore", *paths], cwd=REPO_ROOT, capture_output=True, text=True)
    assert result.stdout.split() == paths
    kept = subprocess.run(["git", "check-ignore", "results/table1-level0.6-5e5/sweep.json"], cwd=REPO_ROOT)
    assert kept.returncode == 1, "the shipped results must stay tracked"


def test_tests_without_shared_reference_say_what_they_skip(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-rs",
            "-p",
            "no:xdist",
            "-p",
            "no:cacheprovider",
            "tests/experiments/test_presets.py",
        ],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "SB3_DRIQN_SHARED_REFERENCE": str(tmp_path / "absent")},
    )
    assert result.returncode == 0, result.stdout[-3000:]
    skipped = [line for line in result.stdout.splitlines() if line.startswith("SKIPPED")]
    assert skipped, result.stdout[-3000:]
    assert any("not checked here: 'paper preset is the protocol of method section 6'" in line for line in skipped)
    for line in skipped:
        assert "it compares with the paper's tables" in line and str(tmp_path / "absent") in line


def test_the_floors_check_installs_exactly_the_floors_of_pyproject():
    import re

    block = (REPO_ROOT / "pyproject.toml").read_text().split("\ndependencies = [", 1)[1].split("\n]", 1)[0]
    floors = {}
    for name, floor in re.findall(r'"([A-Za-z0-9_.-]+)>=([0-9.]+)"', block):
        floors[name.lower().replace("_", "-")] = floor
    pinned = {}
    for line in (REPO_ROOT / ".ci/floors.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, version = line.split("==")
            pinned[name.lower()] = version
    assert floors.pop("torch") == "2.3", "torch's floor is declared; the CI machine can only test its own 2.13.0"
    # every floor pinned exactly (a floor like 2.0 is pinned as its first release, 2.0.0)
    assert set(pinned) == set(floors)
    for name, floor in floors.items():
        parts = floor.split(".")
        assert pinned[name].split(".") == parts + ["0"] * (3 - len(parts)) or pinned[name] == floor, (name, floor)
    recipe = subprocess.run(["make", "-n", "floors-check"], cwd=REPO_ROOT, capture_output=True, text=True)
    assert (
        recipe.returncode == 0
        and "-r .ci/floors.txt" in recipe.stdout
        and "pip install --quiet torch==2.13.0" in recipe.stdout
    )
    assert "make floors-check" in (REPO_ROOT / ".ci/run").read_text()
