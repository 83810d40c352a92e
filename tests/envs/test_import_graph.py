"""The modules of usv_nav import each other without a circle, and each imports alone.

The one name that moved up the graph, ``usv_nav.scenario.make_eval_suite`` (now ``usv_nav.suite``), stays reachable
through a deprecated alias that ``scenario`` resolves by name when the attribute is read, not by an import statement.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest
import usv_nav

PACKAGE = Path(usv_nav.__file__).resolve().parent
MODULES = sorted(path.stem for path in PACKAGE.glob("*.py") if path.stem != "__init__")


def imported_modules(module: str) -> set[str]:
    """The ``usv_nav`` modules that ``module`` names in an import statement anywhere (top level, inside functions,
    under ``TYPE_CHECKING``): a lazy import is still an edge of the graph."""
    tree = ast.parse((PACKAGE / f"{module}.py").read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module is not None and node.level == 0:
            names = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
        else:
            continue
        for name in names:
            parts = name.split(".")
            # the package root imports every module: importing it from inside would hide a circle
            assert not (parts[0] == "usv_nav" and len(parts) == 2 and parts[1] not in MODULES), f"{module}: {name}"
            if parts[0] == "usv_nav" and len(parts) > 1 and parts[1] in MODULES:
                found.add(parts[1])
    found.discard(module)
    return found


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, str] = {}
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = "open"
        path.append(node)
        for target in sorted(graph[node]):
            if state.get(target) == "open":
                return path[path.index(target) :] + [target]
            if target not in state:
                cycle = visit(target)
                if cycle:
                    return cycle
        state[node] = "done"
        path.pop()
        return None

    for node in sorted(graph):
        if node not in state:
            cycle = visit(node)
            if cycle:
                return cycle
    return None


def test_the_import_graph_has_no_cycle():
    graph = {module: imported_modules(module) for module in MODULES}
    assert {"env", "scenario", "core", "render", "suite", "map_config"} <= set(graph)
    assert graph["suite"] >= {"env", "scenario"} and "env" in graph["suite"]  # the walker sees the edges
    assert find_cycle(graph) is None, f"import cycle: {' -> '.join(find_cycle(graph))}"
    # the layers the package docstring names
    assert "env" not in graph["scenario"] | graph["render"] | graph["core"]
    assert graph["map_config"] <= {"_arguments"}


def test_the_cycle_finder_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


@pytest.mark.parametrize("module", MODULES)
def test_each_module_imports_alone(module):
    """A fresh interpreter imports ``usv_nav.<module>`` (after the package's ``__init__``) without an error."""
    code = f"import importlib; importlib.import_module('usv_nav.{module}')"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
