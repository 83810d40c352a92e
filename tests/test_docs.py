"""The documentation site builds with warnings as errors, every link and image of the built site points at
something that exists, and the CLI reference covers every option."""

import argparse
import os
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urljoin, urlsplit

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
MKDOCS_PACKAGES = {"mkdocs": "mkdocs", "mkdocstrings": "mkdocstrings[python]", "material": "mkdocs-material"}


@pytest.fixture(scope="module")
def built_site(tmp_path_factory):
    """``(result of mkdocs build --strict, the site folder)``, built once for the tests of this module."""
    for module, package in MKDOCS_PACKAGES.items():
        pytest.importorskip(
            module, reason=f"{package} is not installed (pip install -e '.[docs]'): the documentation site is not built"
        )
    site = tmp_path_factory.mktemp("docs") / "site"
    mkdocs = shutil.which("mkdocs", path=str(Path(sys.executable).parent))
    command = [mkdocs] if mkdocs else [sys.executable, "-m", "mkdocs"]
    result = subprocess.run(
        [*command, "build", "--strict", "--site-dir", str(site)],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    return result, site


@pytest.mark.slow
def test_site_builds_strictly(built_site):
    result, site = built_site
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-6000:]
    api = (site / "api" / "index.html").read_text()
    assert "group_batch_size" in api and "solve_simplex_qp" in api, "API reference generated from the docstrings"
    assert (site / "cli" / "index.html").is_file()


class _References(HTMLParser):
    """The ``href``/``src`` of links, images and scripts of one page, and its element ids (link anchors)."""

    def __init__(self) -> None:
        super().__init__()
        self.references: list[str] = []
        self.ids: set[str] = set()

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        attributes = dict(attrs)
        if attributes.get("id"):
            self.ids.add(attributes["id"])
        for key in ("href", "src"):
            if tag in ("a", "img", "link", "script", "source") and attributes.get(key):
                self.references.append(attributes[key])


def broken_references(site: Path) -> list[str]:
    """Every internal link or image of the HTML pages under ``site`` whose file, or anchor, does not exist."""
    pages = {}
    for page in sorted(site.rglob("*.html")):
        parser = _References()
        parser.feed(page.read_text(errors="replace"))
        pages[page] = parser
    broken = []
    for page, parser in pages.items():
        base = "http://site/" + page.relative_to(site).as_posix()
        for reference in parser.references:
            if urlsplit(reference).scheme or reference.startswith("//"):
                continue  # another site: not checked here (no network)
            url = urlsplit(urljoin(base, reference))
            target = site / unquote(url.path).lstrip("/")
            if url.path.endswith("/"):
                target = target / "index.html"
            where = f"{page.relative_to(site)}: {reference}"
            if not target.exists():
                broken.append(f"{where} (no file {target.relative_to(site)})")
            elif url.fragment and target in pages and unquote(url.fragment) not in pages[target].ids:
                broken.append(f"{where} (no anchor #{url.fragment} in {target.relative_to(site)})")
    return broken


@pytest.mark.slow
def test_every_link_and_image_of_the_built_site_exists(built_site):
    result, site = built_site
    assert result.returncode == 0, result.stderr[-3000:]
    assert len(list(site.rglob("*.html"))) >= 10
    broken = broken_references(site)
    assert not broken, "broken links or images:\n" + "\n".join(broken)


def test_the_link_check_finds_missing_files_and_anchors(tmp_path):
    (tmp_path / "guide").mkdir()
    (tmp_path / "img.png").write_bytes(b"png")
    (tmp_path / "index.html").write_text(
        '<a href="guide/#setup">ok</a> <img src="img.png"> <a href="https://example.org/x">external</a> '
        '<a href="guide/#nowhere">bad anchor</a> <img src="figures/missing.png"> <a href="#top">top</a>'
        '<h1 id="top">T</h1>'
    )
    (tmp_path / "guide" / "index.html").write_text('<h2 id="setup">Setup</h2> <a href="../index.html">home</a>')
    assert broken_references(tmp_path) == [
        "index.html: guide/#nowhere (no anchor #nowhere in guide/index.html)",
        "index.html: figures/missing.png (no file figures/missing.png)",
    ]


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


def test_screenshots_cut_the_blank_between_a_short_page_and_its_footer(tmp_path):
    import runpy

    import numpy as np
    from PIL import Image

    screenshots = runpy.run_path(str(REPO_ROOT / "docs" / "take_screenshots.py"))
    page = np.full((1000, 200, 3), 255, dtype=np.uint8)
    page[20:120, 20:180] = 30  # content
    page[950:] = 40  # the footer at the bottom of the window
    path = tmp_path / "page.png"
    Image.fromarray(page).save(path)
    screenshots["trim_blank"](path)
    trimmed = np.asarray(Image.open(path))
    assert trimmed.shape[0] == 120 + 48 + 48 + 50, "content, a margin, a margin, the footer"
    assert (trimmed[-50:] == 40).all() and (trimmed[20:120, 20:180] == 30).all()
    with pytest.raises(SystemExit, match="no Chromium found"):
        screenshots["find_chromium"]("no-such-chromium-here")


def test_cli_reference_lists_every_strategy_choice():
    """``--strategy`` and ``--strategies`` rows of docs/cli.md name every choice (``adaptive_robust`` was missing)."""
    from sb3_driqn.cli import build_parser

    reference = (REPO_ROOT / "docs" / "cli.md").read_text()
    parser = build_parser()
    subcommands = next(action for action in parser._actions if isinstance(action, argparse._SubParsersAction))
    for name in ("train", "evaluate"):
        for action in subcommands.choices[name]._actions:
            if {"--strategy", "--strategies"} & set(action.option_strings):
                (option,) = action.option_strings
                rows = [line for line in reference.splitlines() if line.startswith(f"| `{option} ")]
                assert rows, f"no row for {name} {option}"
                assert all(choice in rows[0] for choice in action.choices), (rows[0], action.choices)
