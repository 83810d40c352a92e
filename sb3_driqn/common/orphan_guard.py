"""End what a process started when it dies without ending it itself (SIGKILL, the out-of-memory killer).

A process killed with SIGKILL runs no code: whatever it started keeps running, re-parented to PID 1. Children that
set a parent-death signal die with it, but not the processes a library starts on its own terms (Ray's dashboard
and runtime-env agents, which rename themselves and outlive a killed driver). :class:`OrphanGuard` starts a small
watcher process that notes, about once a second, every descendant of the guarded process (its PID and start time,
so that a reused PID is never taken for it), and waits on a pipe from it. When the pipe closes without a
:meth:`~OrphanGuard.release` (the guarded process died), the watcher sends SIGTERM to the descendants it saw that
are still alive, then SIGKILL to those left after a grace period.

A process started less than one polling interval before the guarded one dies may be missed. Linux only (it reads
``/proc``); elsewhere :meth:`OrphanGuard.start` returns ``None`` and nothing is guarded.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["OrphanGuard", "descendants", "end_processes"]

#: What the guarded process writes before closing the pipe when it has ended its descendants itself.
RELEASE = b"release\n"


def _stat(pid: int) -> tuple[int, int] | None:
    """``(parent pid, start time in clock ticks)`` of ``pid``, or ``None`` if it is gone (a zombie, ended and waiting
    for its parent to read its status, counts as gone)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # the command name is in parentheses and may hold spaces: the fields after its last ")" are fixed
    fields = text[text.rindex(")") + 2 :].split()
    if fields[0] == "Z":
        return None
    return int(fields[1]), int(fields[19])


def descendants(root: int) -> dict[int, int]:
    """Every live descendant of ``root``: PID -> start time (clock ticks since boot)."""
    parents: dict[int, int] = {}
    starts: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            stat = _stat(int(entry))
            if stat is not None:
                parents[int(entry)], starts[int(entry)] = stat
    children: dict[int, list[int]] = {}
    for pid, parent in parents.items():
        children.setdefault(parent, []).append(pid)
    found: dict[int, int] = {}
    stack = list(children.get(root, []))
    while stack:
        pid = stack.pop()
        if pid not in found:
            found[pid] = starts[pid]
            stack.extend(children.get(pid, []))
    return found


def end_processes(seen: dict[int, int], grace_s: float = 3.0) -> None:
    """SIGTERM to the processes of ``seen`` (PID -> start time, as :func:`descendants` gives them) that are still
    alive with the same start time, then SIGKILL to those left after ``grace_s`` seconds."""

    def alive() -> list[int]:
        return [pid for pid, start in seen.items() if pid != os.getpid() and (_stat(pid) or (0, None))[1] == start]

    for sig, wait in ((signal.SIGTERM, grace_s), (signal.SIGKILL, 0.0)):
        for pid in alive():
            try:
                os.kill(pid, sig)
            except OSError:  # gone in between, or not ours to signal
                pass
        deadline = time.monotonic() + wait
        while alive() and time.monotonic() < deadline:
            time.sleep(0.1)


def _watch(root: int, poll_s: float, grace_s: float) -> int:
    """The watcher's loop (run in its own process by :class:`OrphanGuard`): a first look, then "ready" on standard
    output, then a look every ``poll_s`` seconds until the pipe on standard input says release or closes."""
    seen: dict[int, int] = descendants(root)
    sys.stdout.write("ready\n")
    sys.stdout.flush()
    stdin = sys.stdin.buffer
    while True:
        seen.update(descendants(root))
        readable, _, _ = select.select([stdin], [], [], poll_s)
        if readable:
            data = os.read(stdin.fileno(), 64)
            if data.startswith(RELEASE):
                return 0
            if not data:  # the pipe closed: the guarded process is gone
                end_processes(seen, grace_s)
                return 0


class OrphanGuard:
    """A watcher that ends the descendants of this process if it dies without :meth:`release`.

    Use :meth:`start` (``None`` where it cannot work), then :meth:`release` once the descendants have been ended
    properly (e.g. after ``ray.shutdown()``); also a context manager.
    """

    def __init__(self, process: subprocess.Popen) -> None:
        self.process = process

    @classmethod
    def start(cls, poll_s: float = 1.0, grace_s: float = 3.0) -> OrphanGuard | None:
        """Start the watcher for this process; ``None`` without ``/proc``."""
        if not Path("/proc/self/stat").is_file():
            return None
        # run as a file, not as a module of the package: the watcher imports the standard library only (fast)
        process = subprocess.Popen(
            [sys.executable, "-S", str(Path(__file__).resolve()), str(os.getpid()), str(poll_s), str(grace_s)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            start_new_session=True,  # not in the terminal's process group: a Ctrl-C there must not end it first
        )
        # wait until it has looked once, so that what is started from now on is seen within poll_s
        if process.stdout is None or process.stdout.readline() != b"ready\n":
            process.kill()
            raise RuntimeError("the orphan guard did not start")
        return cls(process)

    def release(self) -> None:
        """Stop the watcher without ending anything."""
        if self.process.stdin is not None and not self.process.stdin.closed:
            try:
                self.process.stdin.write(RELEASE)
                self.process.stdin.close()
            except OSError:  # the watcher is gone already
                pass
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()

    def __enter__(self) -> OrphanGuard:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.release()


if __name__ == "__main__":
    sys.exit(_watch(int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])))
