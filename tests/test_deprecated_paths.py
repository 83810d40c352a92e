"""The old import paths (issue 32 moved the navigation protocol out of ``sb3_driqn.common`` and split
``sb3_driqn.experiments.runner``) keep working for one release: they give the same objects, with one
DeprecationWarning naming the new home."""

import importlib
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]

#: (old module, name, new module) for names that users and the docs import.
MOVED = [
    ("sb3_driqn.common.metrics", "t_interval", "sb3_driqn.experiments.stats"),
    ("sb3_driqn.common.metrics", "paired_difference", "sb3_driqn.experiments.stats"),
    ("sb3_driqn.common.metrics", "summarize_episodes", "sb3_driqn.navigation.metrics"),
    ("sb3_driqn.common.evaluation", "evaluate_navigation", "sb3_driqn.navigation.evaluation"),
    ("sb3_driqn.common.evaluation", "scenario_seed", "sb3_driqn.navigation.suites"),
    ("sb3_driqn.common.callbacks", "NavigationEvalCallback", "sb3_driqn.navigation.callbacks"),
    ("sb3_driqn.common.callbacks", "load_evaluations", "sb3_driqn.navigation.callbacks"),
]


@pytest.mark.parametrize(("old", "name", "new"), MOVED)
def test_an_old_path_gives_the_same_object(old, name, new):
    # the warning comes once per old module (checked in a fresh interpreter below): here it may have come already
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        value = getattr(importlib.import_module(old), name)
    assert value is getattr(importlib.import_module(new), name)


def test_an_old_module_warns_once_naming_the_new_home_and_unknown_names_still_fail():
    code = (
        "import warnings\n"
        "warnings.simplefilter('always')\n"
        "with warnings.catch_warnings(record=True) as caught:\n"
        "    warnings.simplefilter('always')\n"
        "    from sb3_driqn.common.metrics import t_interval, format_metric\n"
        "    from sb3_driqn.common.metrics import bootstrap_ci\n"
        "print(len(caught), caught[0].category.__name__, caught[0].message)\n"
        "import sb3_driqn.common.metrics as m\n"
        "try:\n"
        "    m.no_such_name\n"
        "except AttributeError as error:\n"
        "    print('AttributeError', error)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO_ROOT, timeout=120)
    assert result.returncode == 0, result.stderr
    first, second = result.stdout.strip().splitlines()
    expected = "1 DeprecationWarning sb3_driqn.common.metrics moved: import t_interval from sb3_driqn.experiments.stats"
    assert first.startswith(expected)
    assert second.startswith("AttributeError module 'sb3_driqn.common.metrics' has no attribute 'no_such_name'")
