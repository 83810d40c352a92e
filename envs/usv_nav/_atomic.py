"""Atomic file output for ``usv_nav`` (private): a temporary file in the target's folder, then ``os.replace``.

``usv_nav`` must not depend on ``sb3_driqn``, so it keeps this small helper of its own (the algorithms package has
``sb3_driqn.common.io``), with the same argument order: ``atomic_write_json(path, obj)``. A crash or an exception
mid-way leaves either the old file or the new one, never a half-written file, and no temporary file behind.
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def default_file_mode() -> int:
    """The mode ``open()`` would give a new file (``mkstemp`` makes it private): 0o666 minus the umask."""
    umask = os.umask(0o022)
    os.umask(umask)
    return 0o666 & ~umask


@contextmanager
def atomic_output_path(path: str | os.PathLike[str], *, prefix: str, suffix: str) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; when the block succeeds, move it over ``path`` atomically.

    The folder of ``path`` is created if missing. The temporary file exists (empty, with the mode ``open()`` would
    give it) when the block starts; if the block raises, it is deleted and ``path`` is left as it was.

    :param path: the file to (re)place
    :param prefix: start of the temporary file's name
    :param suffix: end of the temporary file's name (writers such as ``savefig`` may read the format from it)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=prefix, suffix=suffix, dir=path.parent)
    os.close(handle)
    try:
        os.chmod(temporary, default_file_mode())
        yield Path(temporary)
        os.replace(temporary, path)
    except BaseException:
        try:
            os.unlink(temporary)
        except FileNotFoundError:
            pass
        raise


def atomic_write_json(path: str | os.PathLike[str], obj: Any, indent: int | None = 1) -> Path:
    """Write ``obj`` as JSON to ``path`` atomically (NaN and infinities refused: they are not JSON).

    The argument order is ``sb3_driqn.common.io.atomic_write_json``'s. The old order of ``usv_nav``,
    ``atomic_write_json(data, path)``, still works for one release with a ``DeprecationWarning``: it is recognised
    when the second argument is a path (``str``/``os.PathLike``) and the first is not.

    :param path: the file to write (its folder is created if missing)
    :param obj: what to write (JSON-serialisable)
    :param indent: ``json.dump``'s indent
    :return: the path written
    """
    if not isinstance(path, (str, os.PathLike)) and isinstance(obj, (str, os.PathLike)):
        warnings.warn(
            "usv_nav's atomic_write_json(data, path) is deprecated: pass atomic_write_json(path, data), the order of "
            "sb3_driqn.common.io.atomic_write_json",
            DeprecationWarning,
            stacklevel=2,
        )
        path, obj = obj, path
    path = Path(path)
    with atomic_output_path(path, prefix=f".{path.name}.", suffix=".tmp") as temporary:
        with open(temporary, "w", encoding="utf-8") as file:
            json.dump(obj, file, indent=indent, allow_nan=False)
            file.write("\n")
    return path
