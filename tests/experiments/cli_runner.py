"""``run_cli``: ``sb3-driqn`` in this process, its exit status and what it printed (shared by the CLI tests)."""

from __future__ import annotations

import contextlib
import io

from sb3_driqn.cli import main


def run_cli(*argv: str) -> tuple[int, str, str]:
    """``(exit status, stdout, stderr)`` of ``sb3-driqn *argv``."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(list(argv))
    return status, out.getvalue(), err.getvalue()
