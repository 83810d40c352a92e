"""The documentation site builds with warnings as errors, and the CLI reference covers every option."""

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_site_builds_strictly(tmp_path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings")
    pytest.importorskip("material")
    mkdocs = shutil.which("mkdocs", path=str(Path(sys.executable).parent))
    command = [mkdocs] if mkdocs else [sys.executable, "-m", "mkdocs"]
    result = subprocess.run(
        [*command, "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env={**__import__("os").environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-6000:]
    api = (tmp_path / "site" / "api" / "index.html").read_text()
    assert "group_batch_size" in api and "solve_simplex_qp" in api, "API reference generated from the docstrings"
    assert (tmp_path / "site" / "cli" / "index.html").is_file()


def test_cli_reference_mentions_every_option():
    from sb3_driqn.cli import build_parser

    reference = (REPO_ROOT / "docs" / "cli.md").read_text()
    parser = build_parser()
    subcommands = next(action for action in parser._actions if isinstance(action, argparse._SubParsersAction))
    missing = []
    for name, subparser in subcommands.choices.items():
        assert f"## `sb3-driqn {name}`" in reference, f"no section for {name}"
        for action in subparser._actions:
            for option in action.option_strings:
                if option.startswith("--") and option != "--help" and f"`{option}" not in reference:
                    missing.append(f"{name} {option}")
    assert not missing, f"docs/cli.md does not mention {missing}"
