"""benchmarks/: the scripts share benchmarks/_harness.py by its package name, read the packaged hyperparameters,
and the committed results keep the settings they were made with."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks import _harness as harness
from sb3_driqn.hyperparams import load_hyperparams, model_arguments

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = ROOT / "benchmarks"
SCRIPTS = sorted(BENCHMARKS.glob("bench_*.py"))
#: the scripts that use the harness (each must also run as ``python benchmarks/<script>.py``)
HARNESS_USERS = (
    "bench_iqn_vs_qrdqn",
    "bench_iqn_candidates",
    "bench_iqn_grad_norm",
    "bench_iqn_action_noise",
    "bench_iqn_activation_scale",
    "bench_training",
    "bench_driqn_learning",
    "bench_iqn_cost",
    "bench_n_envs",
)


def test_cartpole_hyperparameters_are_the_packaged_ones():
    packaged = model_arguments(load_hyperparams("iqn", "CartPole-v1"))
    entry = dict(harness.ZOO_QRDQN["CartPole-v1"])
    assert entry.pop("n_timesteps") == packaged.n_timesteps == 50_000
    assert entry.pop("net_arch") == packaged.kwargs["policy_kwargs"]["net_arch"]
    assert entry.pop("n_quantiles") == 10  # QR-DQN's own, not in iqn.yml
    assert entry == {key: value for key, value in packaged.kwargs.items() if key != "policy_kwargs"}


def test_the_committed_results_keep_their_settings():
    """A rerun skips the stored entries whose settings are the benchmark's: reading the YAML changed none of them."""
    comparison = json.loads((BENCHMARKS / "results" / "iqn_vs_qrdqn.json").read_text())
    assert comparison["rl_zoo_hyperparameters"] == json.loads(json.dumps(harness.ZOO_QRDQN))
    for key, run in comparison["runs"].items():
        assert run["settings"]["hyperparameters"] == harness.ZOO_QRDQN[run["settings"]["env_id"]], key
    candidates = json.loads((BENCHMARKS / "results" / "iqn_candidates.json").read_text())
    for key, run in candidates["runs"].items():
        base = run["settings"]["base"]
        assert base["hyperparameters"] == harness.ZOO_QRDQN[base["env_id"]], key


def test_packaged_arguments_apply_overrides():
    arguments = harness.packaged_arguments("driqn", "usv_nav/MarineNavNoisy-Level0.6-v0", {"learning_starts": 7})
    assert arguments.policy == "NavigationPolicy" and arguments.kwargs["learning_starts"] == 7
    assert arguments.kwargs["qp_backend"] == "exact" and arguments.kwargs["policy_kwargs"]["net_arch"] == [64, 64]
    with pytest.raises(ValueError, match="no hyperparameters for env 'Nowhere-v0'"):
        harness.packaged_arguments("iqn", "Nowhere-v0")


def _imports(path: Path) -> list[str]:
    names = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names += [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
    return names


def test_scripts_and_tests_import_benchmarks_by_the_package_name_only():
    """No script or test loads another script as a top-level module through ``sys.path`` (one module each)."""
    script_names = {path.stem for path in SCRIPTS} | {"_harness"}
    for path in [*SCRIPTS, *sorted((ROOT / "tests").rglob("test_*.py"))]:
        bare = [name for name in _imports(path) if name.split(".")[0] in script_names]
        assert not bare, f"{path.relative_to(ROOT)} imports {bare} as top-level modules; use benchmarks.<name>"
        if path.parent == BENCHMARKS and "sys.path.insert" in path.read_text():
            # the one sys.path change allowed: the repository root, when run as a script (no package)
            assert "if not __package__:" in path.read_text() and "parents[1]" in path.read_text(), path.name
    for name in HARNESS_USERS:
        assert "benchmarks._harness" in _imports(BENCHMARKS / f"{name}.py"), name


@pytest.mark.parametrize("name", [name for name in HARNESS_USERS if name != "bench_iqn_activation_scale"])
def test_scripts_still_run_as_scripts(name, tmp_path):
    """``python benchmarks/<script>.py --help`` from another folder, without the repository on PYTHONPATH."""
    environment = {key: value for key, value in os.environ.items() if key != "PYTHONPATH"}
    environment["PYTHONPATH"] = str(ROOT / "envs")  # usv_nav of this checkout (the scripts find the rest themselves)
    result = subprocess.run(
        [sys.executable, str(BENCHMARKS / f"{name}.py"), "--help"],
        cwd=tmp_path,
        env=environment,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert "usage:" in result.stdout


def test_bench_n_envs_quick_writes_a_pair_side_by_side(tmp_path):
    """``bench_n_envs.py --quick``: one pair (n_envs 1 and 4) of short ``train_and_evaluate`` runs in subprocesses,
    the ratio of the pair and the load averages in the results file; both settings make the same gradient steps
    per environment step (the file is checked for its contents, not for any speed)."""
    output = tmp_path / "n_envs_speed.json"
    environment = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "envs")]))
    result = subprocess.run(
        [sys.executable, str(BENCHMARKS / "bench_n_envs.py"), "--quick", "--output", str(output)],
        cwd=ROOT,
        env=environment,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    stored = json.loads(output.read_text())
    (pair,) = stored["per_pair"]
    assert pair["order"] == [1, 4] and set(pair["runs"]) == {"1", "4"}
    one, four = pair["runs"]["1"], pair["runs"]["4"]
    assert pair["ratio_4_over_1"] == four["steps_per_s"] / one["steps_per_s"] == stored["summary"]["median_ratio_4_over_1"]
    assert one["measured_steps"] == four["measured_steps"] == 300
    assert abs(one["gradient_steps"] - four["gradient_steps"]) <= 4  # 75 and 76: one round's boundary
    assert stored["gradient_steps_per_round"] == {"1": 1, "4": 4}
    assert len(stored["load_average_at_start"]) == 3 and len(one["load_average_before"]) == 3
    assert isinstance(stored["other_processes_at_start"], list) and isinstance(stored["other_processes_at_end"], list)
