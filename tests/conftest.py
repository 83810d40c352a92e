"""Shared test fixtures: the reference data recorded from the original simulator lives in ../shared."""

import os
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

REPO_ROOT = Path(__file__).resolve().parents[1]
# SB3_DRIQN_SHARED_REFERENCE points elsewhere (a test runs the suite without it to check the skip messages)
SHARED_REFERENCE = Path(os.environ.get("SB3_DRIQN_SHARED_REFERENCE", REPO_ROOT.parent / "shared" / "reference"))


REFERENCE_FIXTURES = {
    "lin2023": "data recorded from the original simulator of Lin et al. (2023)",
    "shared_reference": "the paper's tables and the data recorded from the original code",
}


def what_the_test_checks(item: pytest.Item) -> str:
    """The first line of a test's docstring, else its name in words (``test_a_b`` -> ``a b``), with parameters."""
    function = getattr(item, "function", None)
    doc = (getattr(function, "__doc__", None) or "").strip()
    if doc:
        return doc.splitlines()[0].rstrip(".")
    name = getattr(function, "__name__", item.name).removeprefix("test_").replace("_", " ")
    callspec = getattr(item, "callspec", None)
    return f"{name} [{callspec.id}]" if callspec is not None else name


def pytest_runtest_setup(item: pytest.Item) -> None:
    """Skip a test that needs ``../shared/reference`` when it is absent, saying what the test checks."""
    needed = [what for fixture, what in REFERENCE_FIXTURES.items() if fixture in getattr(item, "fixturenames", ())]
    if needed and not SHARED_REFERENCE.is_dir():
        pytest.skip(
            f"not checked here: {what_the_test_checks(item)!r}; it compares with {needed[0]} in ../shared/reference, "
            f"which is not part of the repository (not found at {SHARED_REFERENCE})"
        )


@pytest.fixture(scope="session")
def shared_reference() -> Path:
    """Path of ``../shared/reference``: the paper's tables and the data recorded from the original simulator
    (tests that use it are skipped, with what they check, when it is not there: ``pytest_runtest_setup``)."""
    if not SHARED_REFERENCE.is_dir():
        pytest.skip(f"reference data not found at {SHARED_REFERENCE}")
    return SHARED_REFERENCE


@pytest.fixture(scope="session")
def lin2023(shared_reference: Path) -> Path:
    """Path of the data recorded from the original simulator of Lin et al. 2023."""
    return shared_reference / "lin2023"


#: Test folders whose tests train networks: they run torch on one thread (faster for these small networks, and two
#: xdist workers on two cores do not oversubscribe them).
ONE_THREAD_FOLDERS = frozenset({"iqn", "driqn", "peer"})


@pytest.fixture(autouse=True)
def one_thread(request: pytest.FixtureRequest):
    """torch on one thread for the tests under ``ONE_THREAD_FOLDERS`` (the previous setting is put back)."""
    if not ONE_THREAD_FOLDERS & set(request.node.path.parts):
        yield
        return
    import torch as th

    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)
