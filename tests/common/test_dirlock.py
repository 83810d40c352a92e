"""Directory locks: one writer per directory, the holder named, stale locks taken over, with real processes."""

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time

import pytest

from sb3_driqn.common import dirlock
from sb3_driqn.common.dirlock import (
    LOCK_FILE_NAME,
    DirectoryLock,
    DirectoryLockedError,
    StaleLockWarning,
    lock_directory,
    read_lock_holder,
)

# The module alone, loaded from its file: a process that imports the package (and torch) takes seconds to start.
LOAD_DIRLOCK = textwrap.dedent(
    f"""
    import importlib.util, sys
    spec = importlib.util.spec_from_file_location("dirlock", {dirlock.__file__!r})
    dirlock = importlib.util.module_from_spec(spec)
    sys.modules["dirlock"] = dirlock
    spec.loader.exec_module(dirlock)
    """
)
HOLDER_SCRIPT = LOAD_DIRLOCK + textwrap.dedent(
    """
    import time
    from pathlib import Path
    from dirlock import lock_directory

    with lock_directory(sys.argv[1]):
        Path(sys.argv[2]).touch()
        time.sleep(float(sys.argv[3]))
    """
)


def start_holder(tmp_path, directory, seconds=120.0):
    """A second process that takes the lock on ``directory`` and keeps it for ``seconds``."""
    ready = tmp_path / f"holding-{time.monotonic_ns()}"
    process = subprocess.Popen(
        [sys.executable, "-c", HOLDER_SCRIPT, str(directory), str(ready), str(seconds)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    deadline = time.time() + 60
    while not ready.exists():
        assert process.poll() is None and time.time() < deadline, process.communicate()
        time.sleep(0.05)
    return process


def test_a_second_process_is_refused_with_one_line_naming_the_holder(tmp_path):
    target = tmp_path / "out"
    holder = start_holder(tmp_path, target)
    try:
        with pytest.raises(DirectoryLockedError) as caught:
            DirectoryLock(target).acquire()
        message = str(caught.value)
        assert "\n" not in message
        assert f"pid {holder.pid} on host {socket.gethostname()}" in message
        assert str(target) in message and LOCK_FILE_NAME in message
        assert caught.value.holder.pid == holder.pid
        assert isinstance(caught.value, ValueError), "the CLI reports ValueErrors as one line"
        recorded = read_lock_holder(target)
        assert recorded.pid == holder.pid and recorded.host == socket.gethostname()
        assert abs(recorded.started - time.time()) < 120
        stored = json.loads((target / LOCK_FILE_NAME).read_text())
        assert set(stored) >= {"pid", "host", "started", "started_utc", "command"}
    finally:
        holder.kill()
        holder.wait()


def test_the_lock_is_free_again_once_the_holder_ends(tmp_path):
    target = tmp_path / "out"
    holder = start_holder(tmp_path, target, seconds=0.5)
    assert holder.wait(timeout=60) == 0
    assert not (target / LOCK_FILE_NAME).exists(), "a released lock leaves no file behind"
    with warnings_as_errors():
        with lock_directory(target) as lock:
            assert lock.locked and read_lock_holder(target).pid == os.getpid()
    assert not (target / LOCK_FILE_NAME).exists()


def test_a_killed_holders_stale_lock_is_taken_over_with_a_warning(tmp_path):
    target = tmp_path / "out"
    holder = start_holder(tmp_path, target)
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    assert read_lock_holder(target).pid == holder.pid, "SIGKILL leaves the lock file (but not the kernel lock)"
    with pytest.warns(StaleLockWarning, match=f"stale lock .* left by pid {holder.pid} on host .*dead"):
        lock = DirectoryLock(target).acquire()
    try:
        assert read_lock_holder(target).pid == os.getpid()
        # and the new holder refuses a second process in turn
        probe = subprocess.run(
            [sys.executable, "-c", LOAD_DIRLOCK + f"dirlock.DirectoryLock({str(target)!r}).acquire()"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert probe.returncode != 0 and f"DirectoryLockedError: directory {target} is in use" in probe.stderr
        assert f"pid {os.getpid()}" in probe.stderr
    finally:
        lock.release()


def test_a_lock_file_naming_a_live_process_but_unlocked_is_stale_too(tmp_path):
    # the kernel's lock decides, not the PID (which may have been reused by an unrelated process)
    target = tmp_path / "out"
    target.mkdir()
    record = {"pid": os.getppid(), "host": socket.gethostname(), "started": 1.0, "command": "old"}
    (target / LOCK_FILE_NAME).write_text(json.dumps(record))
    with pytest.warns(StaleLockWarning, match=f"left by pid {os.getppid()} .*gone"):
        with lock_directory(target):
            assert read_lock_holder(target).pid == os.getpid()


def test_the_lock_is_reentrant_within_a_process(tmp_path):
    with lock_directory(tmp_path) as outer:
        with lock_directory(tmp_path / ".") as inner:  # the same directory, spelled differently
            assert inner.locked
        assert (tmp_path / LOCK_FILE_NAME).exists(), "the inner release must not free the outer lock"
        assert outer.locked
    assert not (tmp_path / LOCK_FILE_NAME).exists()
    lock = DirectoryLock(tmp_path).acquire()
    with pytest.raises(RuntimeError, match="already held"):
        lock.acquire()
    lock.release()
    lock.release()  # a second release does nothing


def test_damaged_or_empty_lock_files_do_not_block(tmp_path):
    (tmp_path / LOCK_FILE_NAME).write_text("{not json")
    assert read_lock_holder(tmp_path) is None
    with warnings_as_errors(), lock_directory(tmp_path):
        assert read_lock_holder(tmp_path).pid == os.getpid()


def test_an_unwritable_place_is_a_clear_error(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.raises(ValueError, match="cannot be created"):
        DirectoryLock(blocker / "sub").acquire()
    if os.geteuid() != 0:  # root can write anywhere
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        with pytest.raises(ValueError, match="lock file .* cannot be opened"):
            DirectoryLock(locked).acquire()


def test_a_release_between_open_and_flock_is_retried_on_the_new_file(tmp_path, monkeypatch):
    # Another writer removes the file we opened before we lock it: the lock must be taken on the file at the path,
    # not on the removed one (else two writers would each hold "the" lock).
    real_flock = dirlock.fcntl.flock
    calls = []

    def flock_after_a_release(fd, operation):
        calls.append(fd)
        if len(calls) == 1:
            os.unlink(tmp_path / LOCK_FILE_NAME)
        return real_flock(fd, operation)

    monkeypatch.setattr(dirlock.fcntl, "flock", flock_after_a_release)
    with lock_directory(tmp_path):
        assert len(calls) == 2
        stat_of_path = os.stat(tmp_path / LOCK_FILE_NAME)
        held = dirlock._HELD[os.path.realpath(tmp_path)]
        assert (os.fstat(held.fd).st_ino, os.fstat(held.fd).st_dev) == (stat_of_path.st_ino, stat_of_path.st_dev)


class warnings_as_errors:
    """No warning at all inside the block (a fresh lock must not warn about staleness)."""

    def __enter__(self):
        import warnings

        self._catcher = warnings.catch_warnings()
        self._catcher.__enter__()
        warnings.simplefilter("error")

    def __exit__(self, *exc_info):
        self._catcher.__exit__(*exc_info)
