"""The layering of docs/architecture.md, checked on the import statements (parsed with ast, nothing is imported):
``sb3_driqn/common/`` and ``sb3_driqn/iqn/`` are algorithm-generic (no simulator, no navigation protocol, no
experiments), and the simulator ``envs/usv_nav`` needs neither torch nor Stable-Baselines3."""

import ast
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]

#: Folder -> top-level packages (or dotted prefixes) its modules must never import.
FORBIDDEN = {
    "sb3_driqn/common": ("usv_nav", "sb3_driqn.navigation", "sb3_driqn.experiments"),
    "sb3_driqn/iqn": ("usv_nav", "sb3_driqn.navigation", "sb3_driqn.experiments"),
    "sb3_driqn/driqn": ("usv_nav", "sb3_driqn.navigation", "sb3_driqn.experiments"),
    "sb3_driqn/dqn": ("usv_nav", "sb3_driqn.navigation", "sb3_driqn.experiments"),
    "sb3_driqn/navigation": ("sb3_driqn.experiments",),
    "envs/usv_nav": ("torch", "stable_baselines3", "sb3_driqn"),
}
#: The deprecated old paths in ``common/`` forward names by string (importlib) and hold nothing else.
SHIMS = ("sb3_driqn/common/callbacks.py", "sb3_driqn/common/evaluation.py", "sb3_driqn/common/metrics.py")


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """``(line, module)`` of every import statement of ``path``, at any depth (inside functions too)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
    return found


def violations(folder: str) -> list[str]:
    forbidden = FORBIDDEN[folder]
    return [
        f"{path.relative_to(REPO_ROOT)}:{line} imports {module}"
        for path in sorted((REPO_ROOT / folder).rglob("*.py"))
        for line, module in imported_modules(path)
        if any(module == prefix or module.startswith(prefix + ".") for prefix in forbidden)
    ]


@pytest.mark.parametrize("folder", sorted(FORBIDDEN))
def test_a_folder_imports_nothing_of_the_layers_it_must_not_know(folder):
    assert violations(folder) == []


def test_the_checker_sees_imports_inside_functions(tmp_path):
    module = tmp_path / "m.py"
    module.write_text("import os\n\ndef f():\n    from usv_nav.env import MarineNavEnv\n    import torch as th\n")
    assert imported_modules(module) == [(1, "os"), (4, "usv_nav.env"), (5, "torch")]


@pytest.mark.parametrize("shim", SHIMS)
def test_the_deprecated_modules_of_common_only_forward_names(shim):
    tree = ast.parse((REPO_ROOT / shim).read_text())
    statements = [type(node).__name__ for node in tree.body]
    assert statements == ["Expr", "ImportFrom", "Assign"], f"{shim} should hold only its docstring and the forwarding"
    assert [module for _, module in imported_modules(REPO_ROOT / shim)] == ["sb3_driqn.common.deprecation"]


def test_importing_common_and_the_algorithms_loads_no_simulator_and_no_protocol():
    import subprocess
    import sys

    code = (
        "import sys, sb3_driqn, sb3_driqn.dqn, sb3_driqn.common.checkpoint, sb3_driqn.common.guards\n"
        "import sb3_driqn.common.buffers\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'usv_nav' or m.startswith(('sb3_driqn.navigation', "
        "'sb3_driqn.experiments'))))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO_ROOT, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"
