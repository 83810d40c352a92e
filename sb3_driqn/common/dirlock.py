"""Exclusive directory locks: one writer per output directory.

Two processes writing the same run directory interleave their logs and mix one run's model with another's
summary. :class:`DirectoryLock` (or the :func:`lock_directory` context manager) takes an exclusive lock on a
directory through a lock file in it, :data:`LOCK_FILE_NAME`, that records the holder: its PID, host name, start
time and command line. A second writer is refused with :class:`DirectoryLockedError`, whose one-line message
names the holder.

How the lock is held, and why: the lock file is opened and locked with ``fcntl.flock(LOCK_EX | LOCK_NB)``, and
kept open for as long as the lock is held. The kernel drops such a lock when its holder ends, however it ends
(SIGKILL and out-of-memory kills included), so a lock can never outlive its process and a reused PID can never
keep a dead holder's lock alive, which is what a bare ``O_CREAT | O_EXCL`` file with a PID check gets wrong. A
lock file that is still there but no longer locked is a stale lock: its holder died before removing it. It is
taken over with a :class:`StaleLockWarning` that names the dead holder. The file is removed on release, and a
process that locks a file that has just been removed (another writer released it between our ``open`` and our
``flock``) tries again on the new file. On platforms without ``fcntl`` (Windows), the lock file is created with
``O_CREAT | O_EXCL`` instead, and a lock file whose PID is dead on this host is taken over as stale.

Within one process the lock is re-entrant: nested holders of the same directory (a command that locks its output
directory and calls a function that locks it again) are one writer; the file is released when the outermost
holder releases it. Locks are advisory: they keep out the writers that take them (``train``, ``reproduce``,
``report``), not other programs.

Limits: a lock on a network file system holds across machines only where the file system passes ``flock`` on
(Linux NFSv4 does); child processes started with ``spawn`` (a sweep's workers) do not hold their parent's lock.
"""

from __future__ import annotations

import errno
import json
import os
import socket
import sys
import threading
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

try:  # POSIX
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "LOCK_FILE_NAME",
    "DirectoryLock",
    "DirectoryLockedError",
    "LockHolder",
    "StaleLockWarning",
    "lock_directory",
    "read_lock_holder",
]

#: The lock file's name inside the locked directory.
LOCK_FILE_NAME = ".sb3-driqn.lock"
#: Characters of the holder's command line kept in the lock file.
_COMMAND_CHARS = 300
#: Attempts to lock a file that another writer removes between our open and our flock (a release in between).
_ATTEMPTS = 20


@dataclass(frozen=True)
class LockHolder:
    """Who holds (or held) a directory lock, as recorded in its lock file.

    :param pid: the holder's process id
    :param host: the holder's host name
    :param started: when it took the lock (seconds since the epoch)
    :param command: its command line (shortened)
    """

    pid: int
    host: str
    started: float
    command: str = ""

    @classmethod
    def of_this_process(cls) -> LockHolder:
        """The record of the current process."""
        command = " ".join([Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "python", *sys.argv[1:]])
        return cls(os.getpid(), socket.gethostname(), time.time(), command[:_COMMAND_CHARS])

    @classmethod
    def from_json(cls, data: Any) -> LockHolder | None:
        """The holder stored in a lock file, or ``None`` when the file does not hold one (empty, damaged)."""
        if not isinstance(data, dict):
            return None
        pid, host, started = data.get("pid"), data.get("host"), data.get("started")
        if not isinstance(pid, int) or isinstance(pid, bool) or not isinstance(host, str):
            return None
        if not isinstance(started, int | float) or isinstance(started, bool):
            return None
        command = data.get("command")
        return cls(pid, host, float(started), command if isinstance(command, str) else "")

    def to_json(self) -> dict[str, Any]:
        """The record written to the lock file."""
        return {
            "pid": self.pid,
            "host": self.host,
            "started": self.started,
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(self.started)),
            "command": self.command,
        }

    def describe(self) -> str:
        """``pid 123 on host h since 2026-12-22 02:50:00 UTC (sb3-driqn reproduce ...)``."""
        since = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(self.started))
        return f"pid {self.pid} on host {self.host} since {since}" + (f" ({self.command})" if self.command else "")

    def is_dead_here(self) -> bool:
        """The holder ran on this host and its PID no longer exists."""
        return self.host == socket.gethostname() and not _pid_alive(self.pid)


class DirectoryLockedError(ValueError):
    """Another writer holds the directory's lock. A ``ValueError``, as a bad choice of output directory is: the
    command-line interface reports it as one line.

    :param directory: the locked directory
    :param holder: the holder named by the lock file (``None`` when the file names none yet)
    :param lock_path: the lock file
    """

    def __init__(self, directory: Path, holder: LockHolder | None, lock_path: Path) -> None:
        self.directory = directory
        self.holder = holder
        self.lock_path = lock_path
        who = holder.describe() if holder is not None else "a process that has not written its name yet"
        super().__init__(
            f"directory {directory} is in use by another writer: {who}; wait for it to finish, stop it, or use "
            f"another directory (lock file {lock_path})"
        )


class StaleLockWarning(UserWarning):
    """A lock left by a writer that died was taken over."""


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    except OSError:
        return False
    return True


def _parse_holder(raw: bytes) -> LockHolder | None:
    try:
        return LockHolder.from_json(json.loads(raw.decode("utf-8")))
    except (UnicodeDecodeError, ValueError):
        return None


def read_lock_holder(directory: str | os.PathLike) -> LockHolder | None:
    """The holder recorded in ``directory``'s lock file, or ``None`` (no lock file, or it names no one).

    The record may be that of a dead holder (a stale lock): this only reads the file.

    :param directory: the directory
    """
    try:
        return _parse_holder((Path(directory) / LOCK_FILE_NAME).read_bytes())
    except OSError:
        return None


def _read_fd(fd: int) -> bytes:
    chunks = []
    offset = 0
    while True:
        chunk = os.pread(fd, 65536, offset)
        if not chunk:
            return b"".join(chunks)
        chunks.append(chunk)
        offset += len(chunk)


def _write_fd(fd: int, data: bytes) -> None:
    os.ftruncate(fd, 0)
    view = memoryview(data)
    offset = 0
    while offset < len(data):
        offset += os.pwrite(fd, view[offset:], offset)
    os.fsync(fd)


@dataclass
class _Held:
    fd: int
    count: int
    owner_pid: int  # a forked child inherits the registry: it does not hold the lock itself


# path of the locked directory -> the lock this process holds on it (re-entrant, see the module docstring)
_HELD: dict[str, _Held] = {}
_HELD_GUARD = threading.Lock()


class DirectoryLock:
    """An exclusive lock on one directory, held from :meth:`acquire` to :meth:`release` (or over a ``with`` block).

    :param directory: the directory to lock (created, with its parents, when missing)
    """

    def __init__(self, directory: str | os.PathLike) -> None:
        self.directory = Path(directory)
        self.lock_path = self.directory / LOCK_FILE_NAME
        self._key: str | None = None

    @property
    def locked(self) -> bool:
        """This object holds the lock now."""
        return self._key is not None

    def acquire(self) -> DirectoryLock:
        """Take the lock, or raise :class:`DirectoryLockedError` naming the holder (never waits).

        :return: ``self``
        :raises DirectoryLockedError: another writer holds the lock
        :raises ValueError: the directory cannot be created or the lock file cannot be written there
        """
        if self._key is not None:
            raise RuntimeError(f"this DirectoryLock on {self.directory} is already held; release it first")
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise ValueError(f"directory {self.directory} cannot be created: {error.strerror or error}") from error
        key = os.path.realpath(self.directory)
        with _HELD_GUARD:
            held = _HELD.get(key)
            if held is not None and held.owner_pid != os.getpid():
                del _HELD[key]  # inherited through fork: the parent's lock, not ours
                held = None
            if held is not None:
                held.count += 1
            else:
                fd = self._lock_file() if fcntl is not None else self._create_exclusively()
                _HELD[key] = _Held(fd, 1, os.getpid())
        self._key = key
        return self

    def release(self) -> None:
        """Release the lock (the lock file is removed when the outermost holder in this process releases it)."""
        key, self._key = self._key, None
        if key is None:
            return
        with _HELD_GUARD:
            held = _HELD.get(key)
            if held is None or held.owner_pid != os.getpid():
                return
            held.count -= 1
            if held.count > 0:
                return
            del _HELD[key]
            try:
                # remove the file before unlocking it: a writer that opened it meanwhile sees that it is gone
                # (another inode at the path, or none) and tries again on a new file
                if fcntl is None or _same_file(held.fd, self.lock_path):
                    self.lock_path.unlink(missing_ok=True)
            except OSError:
                pass
            finally:
                os.close(held.fd)

    def __enter__(self) -> DirectoryLock:
        return self.acquire()

    def __exit__(self, *exc_info: object) -> None:
        self.release()

    def _lock_file(self) -> int:
        """flock the lock file (see the module docstring); returns its open descriptor."""
        for _ in range(_ATTEMPTS):
            try:
                fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
            except OSError as error:
                raise ValueError(
                    f"the lock file {self.lock_path} cannot be opened: {error.strerror or error}; is {self.directory} "
                    "writable?"
                ) from error
            try:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError as error:
                    if error.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                        raise
                    raise DirectoryLockedError(self.directory, self._holder_of(fd), self.lock_path) from None
                if _same_file(fd, self.lock_path):
                    previous = _parse_holder(_read_fd(fd))
                    if previous is not None:  # the file was not removed: its holder died holding it
                        self._warn_stale(previous)
                    _write_fd(fd, json.dumps(LockHolder.of_this_process().to_json()).encode("utf-8"))
                    return fd
            except BaseException:
                os.close(fd)
                raise
            os.close(fd)  # released and removed meanwhile: lock the file now at the path
        raise DirectoryLockedError(self.directory, read_lock_holder(self.directory), self.lock_path)

    def _holder_of(self, fd: int) -> LockHolder | None:
        # The holder writes its record just after locking: while the file is empty, or still names a dead holder
        # whose stale lock is being taken over, give it a moment.
        deadline = time.monotonic() + 1.0
        while True:
            holder = _parse_holder(_read_fd(fd))
            if (holder is not None and not holder.is_dead_here()) or time.monotonic() > deadline:
                return holder
            time.sleep(0.05)

    def _create_exclusively(self) -> int:  # pragma: no cover - platforms without fcntl
        """``O_CREAT | O_EXCL`` where flock is missing; a lock file of a PID dead on this host is stale."""
        for _ in range(_ATTEMPTS):
            try:
                fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                holder = read_lock_holder(self.directory)
                if holder is not None and holder.is_dead_here():
                    self._warn_stale(holder)
                    self.lock_path.unlink(missing_ok=True)
                    continue
                raise DirectoryLockedError(self.directory, holder, self.lock_path) from None
            except OSError as error:
                raise ValueError(f"the lock file {self.lock_path} cannot be created: {error.strerror or error}") from error
            _write_fd(fd, json.dumps(LockHolder.of_this_process().to_json()).encode("utf-8"))
            return fd
        raise DirectoryLockedError(self.directory, read_lock_holder(self.directory), self.lock_path)

    def _warn_stale(self, previous: LockHolder) -> None:
        state = "dead" if previous.is_dead_here() else "gone"
        warnings.warn(
            f"took over the stale lock of {self.directory}, left by {previous.describe()} (that process is {state}; "
            "its unfinished work there is resumed or redone)",
            StaleLockWarning,
            stacklevel=4,
        )


def _same_file(fd: int, path: Path) -> bool:
    try:
        at_path = os.stat(path)
    except OSError:
        return False
    mine = os.fstat(fd)
    return (mine.st_dev, mine.st_ino) == (at_path.st_dev, at_path.st_ino)


@contextmanager
def lock_directory(directory: str | os.PathLike) -> Iterator[DirectoryLock]:
    """Hold an exclusive lock on ``directory`` for the ``with`` block (``train``, ``reproduce``, ``report``).

    :param directory: the output directory (created when missing)
    :raises DirectoryLockedError: another writer holds it; the message names the holder
    """
    lock = DirectoryLock(directory).acquire()
    try:
        yield lock
    finally:
        lock.release()
