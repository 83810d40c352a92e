"""OrphanGuard (issue 36): what a process started is ended when it is killed with SIGKILL, and left alone when it
releases the guard; a reused PID is never taken for a descendant."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from sb3_driqn.common.orphan_guard import descendants

pytestmark = pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="the guard reads /proc (Linux)")

# a parent that starts the guard, then a child that starts a grandchild which detaches (its own session), as Ray's
# agents do; it prints the two PIDs and waits to be killed (or releases the guard and ends them itself when told)
PARENT = textwrap.dedent(
    """
    import subprocess, sys, time
    from sb3_driqn.common.orphan_guard import OrphanGuard

    guard = OrphanGuard.start(poll_s=0.2, grace_s=1.0)
    child = subprocess.Popen([sys.executable, "-c",
        "import subprocess, sys, time\\n"
        "g = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(300)'], start_new_session=True)\\n"
        "print(g.pid, flush=True)\\n"
        "time.sleep(300)"], stdout=subprocess.PIPE, text=True)
    grandchild = int(child.stdout.readline())
    print(child.pid, grandchild, flush=True)
    if sys.argv[1] == "release":
        time.sleep(1.0)  # the guard has seen them
        guard.release()
        print("released", flush=True)
    time.sleep(300)
    """
)


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as stream:
            return stream.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def start_parent(mode: str):
    process = subprocess.Popen([sys.executable, "-c", PARENT, mode], stdout=subprocess.PIPE, text=True)
    child, grandchild = (int(value) for value in process.stdout.readline().split())
    return process, child, grandchild


def test_the_descendants_of_a_sigkilled_process_are_ended():
    process, child, grandchild = start_parent("keep")
    try:
        time.sleep(1.0)  # one poll of the guard at least
        assert {child, grandchild} <= set(descendants(process.pid))
        process.send_signal(signal.SIGKILL)
        process.wait()
        deadline = time.time() + 30
        while (alive(child) or alive(grandchild)) and time.time() < deadline:
            time.sleep(0.1)
        assert not alive(child) and not alive(grandchild), "the orphans outlived the killed parent by 30 s"
    finally:
        for pid in (child, grandchild):
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_a_released_guard_ends_nothing():
    process, child, grandchild = start_parent("release")
    try:
        assert process.stdout.readline().strip() == "released"
        process.send_signal(signal.SIGKILL)
        process.wait()
        time.sleep(2.0)  # longer than the guard's poll and grace
        assert alive(child) and alive(grandchild), "a released guard must not end anything"
    finally:
        for pid in (child, grandchild):
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
