"""`python -m sb3_driqn.demo` (what `make demo` runs), on a tiny budget: the table is printed, figures written."""

import subprocess
import sys

import pytest


@pytest.mark.slow
def test_demo_runs_table_1_end_to_end(tmp_path):
    command = [sys.executable, "-m", "sb3_driqn.demo", "--output", str(tmp_path), "--timesteps", "150", "--eval-freq", "100"]
    command += ["--seeds", "1", "--eval-scenarios", "1", "--workers", "1", "--no-progress"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    out = result.stdout
    assert "Table 1: Overall performance by noise level" in out
    for row in ("| APF |", "| BA |", "| DQN | Greedy |", "| IQN | Greedy |", "| IQN | Adaptive |", "| DRIQN | Adaptive |"):
        assert row in out, row
    assert "Improvement (%)" in out
    assert "5 runs, 5 finished now" in out
    assert (tmp_path / "figures" / "learning_curves_gaussian+poisson-0.6.png").is_file()
    assert (tmp_path / "figures" / "trajectories_gaussian+poisson-0.6.png").is_file()
    assert (tmp_path / "tables" / "table1.tex").is_file()
