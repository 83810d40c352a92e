"""Starting a local Ray instance on a busy machine: Ray waits a fixed 30 s for its raylet, and a sweep whose start
timed out ends what that start left running and starts Ray again (issue 38: the Ray sweep test failed once so, when
two CPU-bound processes ran at a higher priority than the test)."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from sb3_driqn.experiments import sweep

TIMEOUT = (
    "The current node timed out during startup. This could happen because some of the raylet failed to startup or "
    "the GCS has become overloaded."
)


class FakeRay:
    """``ray.init`` that fails with ``errors`` in turn (then succeeds), and ``ray.shutdown``, counted."""

    def __init__(self, *errors, on_failure=None):
        self.errors, self.calls, self.shutdowns, self.on_failure = list(errors), 0, 0, on_failure

    def init(self, **kwargs):
        self.calls += 1
        if self.errors:
            if self.on_failure is not None:
                self.on_failure()
            raise self.errors.pop(0)

    def shutdown(self):
        self.shutdowns += 1


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the processes a start leaves are found in /proc")
def test_a_local_start_that_timed_out_is_cleaned_up_and_tried_again():
    leftovers: list[subprocess.Popen] = []

    def leave_a_process():  # what a start cut short leaves behind: a process of its own, still running
        leftovers.append(subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"]))

    ray = FakeRay(Exception(TIMEOUT), on_failure=leave_a_process)
    try:
        with pytest.warns(RuntimeWarning, match=r"did not start in time \(attempt 1 of 3"):
            sweep._start_ray(ray, None, {"num_cpus": 1})
        (leftover,) = leftovers
        deadline = time.monotonic() + 10
        while leftover.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert leftover.poll() is not None, "the failed start's process was ended before Ray was started again"
    finally:
        for process in leftovers:
            process.kill()
    assert ray.calls == 2 and ray.shutdowns == 1


def test_other_start_errors_and_the_last_timeout_are_raised_at_once():
    """Only Ray's startup timeout of a local instance is tried again, and only RAY_START_ATTEMPTS times."""

    other = FakeRay(ValueError("no such address"))
    with pytest.raises(ValueError, match="no such address"):
        sweep._start_ray(other, None, {})
    assert other.calls == 1
    remote = FakeRay(Exception(TIMEOUT))  # a cluster of someone else's: not ours to clean up and restart
    with pytest.raises(Exception, match="timed out during startup"):
        sweep._start_ray(remote, "ray://cluster:10001", {})
    assert remote.calls == 1 and remote.shutdowns == 0
    if sys.platform.startswith("linux"):
        local = FakeRay(*[Exception(TIMEOUT)] * sweep.RAY_START_ATTEMPTS)
        with pytest.warns(RuntimeWarning, match="did not start in time"):
            with pytest.raises(Exception, match="timed out during startup"):
                sweep._start_ray(local, None, {})
        assert local.calls == sweep.RAY_START_ATTEMPTS and local.shutdowns == sweep.RAY_START_ATTEMPTS - 1
