"""Atomic file output for ``usv_nav`` (private): a temporary file in the target's folder, then ``os.replace``.

``usv_nav`` must not depend on ``sb3_driqn``, so it keeps this small helper of its own (the algorithms package has
``sb3_driqn.common.io``). A crash or an exception mid-way leaves either the old file or the new one, never a
half-written file, and no temporary file behind.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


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
