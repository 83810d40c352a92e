"""The wheel and the sdist are whole: built from this checkout, checked by twine, and holding the package data
that the code reads at run time (hyperparameter files, shipped models and their manifest, the paper's results).

``make wheel-check`` goes further (a fresh venv, the wheel installed outside the repository, the CLI run from it);
this test is the part that fits the suite.
"""

from __future__ import annotations

import concurrent.futures
import fcntl
import hashlib
import subprocess
import sys
import tarfile
import tempfile
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def package_data() -> list[str]:
    """The files the code reads from the installed package, as paths inside it."""
    hyperparams = ROOT / "sb3_driqn" / "hyperparams"
    data = [f"sb3_driqn/{path.relative_to(hyperparams.parent)}" for path in sorted(hyperparams.glob("**/*.yml"))]
    assert any(path.startswith("sb3_driqn/hyperparams/paper/") for path in data), "the paper preset is package data"
    data += [f"sb3_driqn/models/{path.name}" for path in sorted((ROOT / "sb3_driqn" / "models").iterdir())]
    data += ["sb3_driqn/data/paper_results.json", "sb3_driqn/data/run_costs.json"]
    return data


#: One build at a time in this checkout: setuptools writes ``build/`` and ``*.egg-info`` into the source tree, and
#: under ``pytest -n 2`` this module's tests may run in both workers, each building in its own fixture.
BUILD_LOCK = Path(tempfile.gettempdir()) / f"sb3-driqn-build-{hashlib.sha256(str(ROOT).encode()).hexdigest()[:16]}.lock"


def build_distributions(outdir: Path) -> subprocess.CompletedProcess:
    """``python -m build`` of this checkout into ``outdir`` (``--no-isolation``: this environment's setuptools,
    without fetching a build environment), holding :data:`BUILD_LOCK` while it runs."""
    with open(BUILD_LOCK, "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        return subprocess.run(
            [sys.executable, "-m", "build", "--no-isolation", "--sdist", "--wheel", "--outdir", str(outdir), str(ROOT)],
            capture_output=True,
            text=True,
        )


def _failed(built: subprocess.CompletedProcess) -> str:
    return f"python -m build failed ({built.returncode}):\n{built.stdout[-3000:]}\n{built.stderr[-5000:]}"


@pytest.fixture(scope="module")
def distributions(tmp_path_factory) -> dict[str, Path]:
    outdir = tmp_path_factory.mktemp("dist")
    built = build_distributions(outdir)
    if built.returncode != 0:  # the build's own words, not only its exit status
        pytest.fail(_failed(built))
    (wheel,) = outdir.glob("*.whl")
    (sdist,) = outdir.glob("*.tar.gz")
    return {"wheel": wheel, "sdist": sdist}


def test_two_builds_at_once_both_succeed(tmp_path):
    """What ``pytest -n 2`` does when it gives this module's tests to both workers: two builds of the checkout
    started together. Without the lock they share ``build/`` and the ``egg-info`` and one of them can fail (it did,
    in CI)."""
    outdirs = [tmp_path / "a", tmp_path / "b"]
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        results = list(pool.map(build_distributions, outdirs))
    for built, outdir in zip(results, outdirs, strict=True):
        assert built.returncode == 0, _failed(built)
        assert len(list(outdir.glob("*.whl"))) == 1 and len(list(outdir.glob("*.tar.gz"))) == 1


def test_twine_check_passes(distributions):
    result = subprocess.run(
        [sys.executable, "-m", "twine", "check", "--strict", str(distributions["wheel"]), str(distributions["sdist"])],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.count("PASSED") == 2


def test_the_wheel_holds_the_packages_and_their_data(distributions):
    names = set(zipfile.ZipFile(distributions["wheel"]).namelist())
    missing = [path for path in package_data() if path not in names]
    assert not missing, f"not in the wheel: {missing}"
    modules = ("sb3_driqn/iqn/iqn.py", "sb3_driqn/driqn/driqn.py", "sb3_driqn/navigation/evaluation.py", "sb3_driqn/cli.py")
    for module in (*modules, "usv_nav/env.py", "usv_nav/noise.py", "usv_nav/history.py"):
        assert module in names
    assert not any(name.startswith(("tests/", "benchmarks/", "results/")) for name in names)
    entry_points = next(name for name in names if name.endswith(".dist-info/entry_points.txt"))
    assert "sb3-driqn = sb3_driqn.cli:main" in zipfile.ZipFile(distributions["wheel"]).read(entry_points).decode()


def test_the_sdist_holds_the_sources_and_their_data(distributions):
    with tarfile.open(distributions["sdist"]) as archive:
        names = {name.split("/", 1)[1] for name in archive.getnames() if "/" in name}
    missing = [path for path in (*package_data(), "pyproject.toml", "README.md", "envs/usv_nav/env.py") if path not in names]
    assert not missing, f"not in the sdist: {missing}"
