"""`python -m sb3_driqn.demo` (what `make demo` runs): the shipped models and the planners, printed as Table 1."""

import json
import subprocess
import sys


def test_demo_evaluates_the_shipped_models_and_the_planners(tmp_path):
    command = [sys.executable, "-m", "sb3_driqn.demo", "--eval-scenarios", "2", "--no-progress"]
    command += ["--output", str(tmp_path / "demo.json")]
    result = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    out = result.stdout
    assert "noise gaussian + poisson at level 0.6" in out and "(4 episodes per row)" in out
    assert "**" not in out and "<u>" not in out and "| APF |" not in out, "plain text on the terminal, no markdown"
    for row in (("APF", "-"), ("BA", "-"), ("DQN", "Greedy"), ("IQN", "Greedy"), ("IQN", "Adaptive"), ("DRIQN", "Adaptive")):
        assert sum(line.split()[:2] == list(row) for line in out.splitlines()) == 2, f"{row} in our table and the paper's"
    header = next(line for line in out.splitlines() if line.startswith("Method"))
    assert "SR gaussian ↑" in header and "SR poisson ↑" in header and "SR worst ↑" in header
    assert "The paper's Table 1 at level 0.6" in out and "Improvement (%)" in out
    for explained in ("Improvement (%): per column", "in seconds", "n/a: undefined"):
        assert explained in out
    written = json.loads((tmp_path / "demo.json").read_text())
    assert written["env_kwargs"] == {"noise": ["gaussian", "poisson"], "level": 0.6}
    assert {row: summary["n_episodes"] for row, summary in written["rows"].items()} == {
        row: 4 for row in ("APF", "BA", "DQN-greedy", "IQN-greedy", "IQN-adaptive", "DRIQN-greedy", "DRIQN-adaptive")
    }, "every scenario under both conditions"
    for summary in written["rows"].values():
        assert summary["SR_worst"] == min(summary["SR_by_condition"].values())


def test_demo_refuses_a_negative_level():
    result = subprocess.run(
        [sys.executable, "-m", "sb3_driqn.demo", "--level", "-1", "--no-progress"], capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 2 and "demo: error:" in result.stderr and "level" in result.stderr


def test_demo_runs_torch_on_one_thread_unless_told_and_refuses_zero(monkeypatch, capsys):
    """The networks are small: torch's default of a thread per core only makes the forward passes wait on each
    other on a busy machine (the demo took 110 s instead of 8 on 2 cores beside two CPU-bound processes)."""
    import pytest
    import torch

    from sb3_driqn import demo

    threads = []
    monkeypatch.setattr(torch, "set_num_threads", threads.append)

    def stop(*args, **kwargs):
        raise ValueError("stopped before the evaluation")

    monkeypatch.setattr(demo, "run_demo", stop)
    assert demo.main(["--no-progress"]) == 2 and demo.main(["--no-progress", "--threads", "3"]) == 2
    assert threads == [1, 3]
    with pytest.raises(SystemExit) as exit_info:
        demo.main(["--threads", "0"])
    assert exit_info.value.code == 2 and "'0' must be a positive integer" in capsys.readouterr().err
