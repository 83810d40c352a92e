"""The wheel and the sdist are whole: built from this checkout, checked by twine, and holding the package data
that the code reads at run time (hyperparameter files, shipped models and their manifest, the paper's results).

``make wheel-check`` goes further (a fresh venv, the wheel installed outside the repository, the CLI run from it);
this test is the part that fits the suite.
"""

from __future__ import annotations

import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def package_data() -> list[str]:
    """The files the code reads from the installed package, as paths inside it."""
    data = [f"sb3_driqn/hyperparams/{path.name}" for path in sorted((ROOT / "sb3_driqn" / "hyperparams").glob("*.yml"))]
    data += [f"sb3_driqn/models/{path.name}" for path in sorted((ROOT / "sb3_driqn" / "models").iterdir())]
    data += ["sb3_driqn/data/paper_results.json", "sb3_driqn/data/run_costs.json"]
    return data


@pytest.fixture(scope="module")
def distributions(tmp_path_factory) -> dict[str, Path]:
    outdir = tmp_path_factory.mktemp("dist")
    # --no-isolation: build with this environment's setuptools, without fetching a build environment
    subprocess.run(
        [sys.executable, "-m", "build", "--no-isolation", "--sdist", "--wheel", "--outdir", str(outdir), str(ROOT)],
        check=True,
        capture_output=True,
        text=True,
    )
    (wheel,) = outdir.glob("*.whl")
    (sdist,) = outdir.glob("*.tar.gz")
    return {"wheel": wheel, "sdist": sdist}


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
