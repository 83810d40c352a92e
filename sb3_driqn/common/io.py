"""Atomic file writes: every result, table and checkpoint the package writes goes through these helpers; and the
small file and value helpers the package needs in several places (SHA-256 of a file, reading JSON with an error that
names the file, the integer check of argument validation).

A file is first written to a temporary file in the same directory, flushed and synced, then moved over the
target with :func:`os.replace` (atomic on POSIX and Windows). A crash or an interruption mid-way leaves either
the previous file or the new one, never a truncated mix; the temporary file is removed on failure.
"""

from __future__ import annotations

import csv
import errno
import hashlib
import io
import json
import os
import re
import tempfile
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "atomic_output_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "atomic_save_npz",
    "atomic_write_csv",
    "fsync_directory",
    "remove_stale_temporaries",
    "is_integer",
    "read_json",
    "sha256_file",
    "to_jsonable",
]

PathLike = str | os.PathLike

# Files made by mkstemp are private (0600); the result gets the mode an ordinary open() would give it.
_UMASK = os.umask(0o022)
os.umask(_UMASK)


def fsync_directory(directory: Path) -> None:
    """Make a rename in ``directory`` durable where the platform allows it (best effort: not possible on Windows)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def sha256_file(path: PathLike) -> str:
    """The SHA-256 of the file ``path`` (hex), read in blocks of 1 MiB."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def read_json(path: PathLike) -> Any:
    """The contents of the JSON file ``path``.

    :raises ValueError: the file cannot be read or is not JSON (the message names the file and the cause)
    """
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as error:
        raise ValueError(f"{path} is not readable JSON ({type(error).__name__}: {error})") from error


def is_integer(value: Any) -> bool:
    """Whether ``value`` is an integer (Python or NumPy), booleans excluded."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


@contextmanager
def atomic_output_path(path: PathLike, *, make_parents: bool = True) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; when the block succeeds, move it over ``path`` atomically.

    For writers that insist on a file name (``model.save``, ``torch.save``, ``matplotlib savefig``). The
    temporary name keeps the target's suffix (``.zip``, ``.png``, ...) so that writers which add or check a
    suffix behave as they would on the target. If the block raises, the temporary file is deleted and the
    target is left as it was.

    :param path: the file to (re)place
    :param make_parents: create the parent directory when missing
    """
    target = Path(path)
    if target.name == "":
        raise ValueError(f"path={str(path)!r} names no file")
    if make_parents:
        target.parent.mkdir(parents=True, exist_ok=True)
    descriptor, temporary_name = tempfile.mkstemp(
        dir=target.parent, prefix=f".{target.name}.", suffix=f".tmp{''.join(target.suffixes[-1:])}"
    )
    os.close(descriptor)
    temporary = Path(temporary_name)
    try:
        yield temporary
        if not temporary.exists():
            raise FileNotFoundError(f"nothing was written to the temporary file {temporary} for {target}")
        with open(temporary, "rb+") as handle:
            os.fsync(handle.fileno())
        mode = target.stat().st_mode & 0o777 if target.exists() else 0o666 & ~_UMASK
        os.chmod(temporary, mode)
        os.replace(temporary, target)
        fsync_directory(target.parent)
    except OSError as error:
        temporary.unlink(missing_ok=True)
        if error.errno == errno.ENOSPC and error.filename in (None, str(temporary), temporary):
            # a full disk: name the file meant, not the temporary one (the target is left as it was)
            raise OSError(errno.ENOSPC, error.strerror or os.strerror(errno.ENOSPC), str(target)) from error
        raise
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


#: The names :func:`atomic_output_path` gives its temporary files: ``.<target name>.<8 random characters>.tmp<suffix>``.
_TEMPORARY_NAME = re.compile(r"^\.(?P<target>.+)\.[A-Za-z0-9_]{8}\.tmp(\.[^./]+)?$")


def remove_stale_temporaries(directory: PathLike, *, older_than_s: float = 0.0) -> list[Path]:
    """Delete the temporary files that :func:`atomic_output_path` left in ``directory`` when its process was killed
    (SIGKILL leaves no chance to clean up): hidden files named ``.<name>.<random>.tmp<suffix>``; nothing else.

    Call it only while no other process writes into ``directory`` (hold its lock,
    :func:`sb3_driqn.common.dirlock.lock_directory`), or with an ``older_than_s`` that no write takes: a live
    writer's temporary file has the same name.

    :param directory: the folder (not searched recursively)
    :param older_than_s: only files last modified this many seconds ago or earlier
    :return: the files deleted
    """
    removed = []
    folder = Path(directory)
    if not folder.is_dir():
        return removed
    now = time.time()
    for path in sorted(folder.iterdir()):
        if not _TEMPORARY_NAME.match(path.name) or not path.is_file() or path.is_symlink():
            continue
        try:
            if now - path.stat().st_mtime < older_than_s:
                continue
            path.unlink()
        except FileNotFoundError:  # its writer finished (or cleaned up) meanwhile
            continue
        removed.append(path)
    return removed


def atomic_write_bytes(path: PathLike, data: bytes, *, make_parents: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically and return the path.

    :param path: the target file
    :param data: the bytes to write
    :param make_parents: create the parent directory when missing
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise TypeError(f"data must be bytes, got {type(data).__name__}")
    with atomic_output_path(path, make_parents=make_parents) as temporary:
        with open(temporary, "wb") as handle:
            handle.write(data)
            handle.flush()
    return Path(path)


def atomic_write_text(path: PathLike, text: str, *, encoding: str = "utf-8", make_parents: bool = True) -> Path:
    """Write ``text`` to ``path`` atomically and return the path.

    :param path: the target file
    :param text: the text to write
    :param encoding: text encoding
    :param make_parents: create the parent directory when missing
    """
    if not isinstance(text, str):
        raise TypeError(f"text must be str, got {type(text).__name__}")
    return atomic_write_bytes(path, text.encode(encoding), make_parents=make_parents)


def to_jsonable(value: Any) -> Any:
    """Convert numpy scalars/arrays, paths, tuples and sets (recursively) into plain JSON types."""
    if isinstance(value, Mapping):
        return {str(key): to_jsonable(item) for key, item in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [to_jsonable(item) for item in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return value


def atomic_write_json(
    path: PathLike, obj: Any, *, indent: int | None = 2, sort_keys: bool = False, make_parents: bool = True
) -> Path:
    """Serialise ``obj`` as JSON (numpy values converted) and write it atomically.

    The object is serialised completely before anything touches the disk, so an unserialisable value raises
    ``TypeError`` and leaves the existing file intact.

    :param path: the target file
    :param obj: the object to serialise
    :param indent: JSON indentation (``None`` for one line)
    :param sort_keys: sort dictionary keys
    :param make_parents: create the parent directory when missing
    """
    text = json.dumps(to_jsonable(obj), indent=indent, sort_keys=sort_keys, allow_nan=True)
    return atomic_write_text(path, text + "\n", make_parents=make_parents)


def atomic_save_npz(path: PathLike, *, compressed: bool = False, make_parents: bool = True, **arrays: Any) -> Path:
    """Save arrays into an ``.npz`` archive atomically (like :func:`numpy.savez`, never a half-written file).

    :param path: the target file (written exactly there: no ``.npz`` suffix is added)
    :param compressed: use :func:`numpy.savez_compressed`
    :param make_parents: create the parent directory when missing
    :param arrays: the arrays, by name
    """
    if not arrays:
        raise ValueError("atomic_save_npz needs at least one array (got none)")
    buffer = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buffer, **arrays)
    return atomic_write_bytes(path, buffer.getvalue(), make_parents=make_parents)


def atomic_write_csv(
    path: PathLike,
    rows: Iterable[Mapping[str, Any]] | Iterable[Sequence[Any]],
    *,
    fieldnames: Sequence[str] | None = None,
    make_parents: bool = True,
) -> Path:
    """Write a CSV file atomically, from dictionaries (header = ``fieldnames`` or the keys seen) or from sequences.

    With dictionaries, ``fieldnames`` defaults to the keys in order of first appearance over all rows; missing
    values are written empty. With sequences, ``fieldnames`` (if given) is written as the header row.

    :param path: the target file
    :param rows: the rows, all dictionaries or all sequences
    :param fieldnames: the column names
    :param make_parents: create the parent directory when missing
    """
    rows = list(rows)
    buffer = io.StringIO()
    if rows and all(isinstance(row, Mapping) for row in rows):
        if fieldnames is None:
            seen: dict[str, None] = {}
            for row in rows:
                for key in row:
                    seen.setdefault(str(key), None)
            fieldnames = list(seen)
        writer = csv.DictWriter(buffer, fieldnames=list(fieldnames), extrasaction="raise", lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({str(key): to_jsonable(value) for key, value in row.items()})
    elif any(isinstance(row, Mapping) for row in rows):
        raise ValueError("rows must be all dictionaries or all sequences, not a mix")
    else:
        writer = csv.writer(buffer, lineterminator="\n")
        if fieldnames is not None:
            writer.writerow(list(fieldnames))
        for row in rows:
            writer.writerow([to_jsonable(value) for value in row])
    return atomic_write_text(path, buffer.getvalue(), make_parents=make_parents)
