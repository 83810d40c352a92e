"""Shared test fixtures: the reference data recorded from the original simulator lives in ../shared."""

import os
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_REFERENCE = REPO_ROOT.parent / "shared" / "reference"


@pytest.fixture(scope="session")
def shared_reference() -> Path:
    """Path of ``../shared/reference`` (skips the test when the folder is not there)."""
    if not SHARED_REFERENCE.is_dir():
        pytest.skip(f"reference data not found at {SHARED_REFERENCE}")
    return SHARED_REFERENCE


@pytest.fixture(scope="session")
def lin2023(shared_reference: Path) -> Path:
    """Path of the data recorded from the original simulator of Lin et al. 2023."""
    return shared_reference / "lin2023"
