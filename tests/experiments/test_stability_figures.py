"""The before/after value-bias figure of docs/iqn.md (sb3_driqn.experiments.analysis.stability_figures), on made-up
run files."""

from pathlib import Path

import numpy as np
import pytest

from sb3_driqn.experiments.analysis import stability_figures as figures
from sb3_driqn.experiments.presets import STABILITY_CONFIRM_METHODS


def write_arm(confirm: Path, method: str, seeds=(1000, 1001)) -> None:
    for seed in seeds:
        run_dir = confirm / "runs" / method / "gaussian+poisson-0.4" / f"seed_{seed}"
        run_dir.mkdir(parents=True)
        rows = ["timesteps,strategy,SR,value_bias"]
        rows += [f"{step},greedy,0.5,{seed - 1000 + step / 1e5}" for step in range(10_000, 60_000, 10_000)]
        rows += ["20000,adaptive,0.5,99"]  # another strategy's row: not read
        (run_dir / "evaluations.csv").write_text("\n".join(rows) + "\n")
        (run_dir / "done").write_text("{}")


def write_pilot(pilot: Path) -> None:
    pilot.mkdir(parents=True)
    rows = ["timestep,wall_s,SR,value_bias"] + [f"{step},1.0,0.4,{step / 1e4}" for step in (50_000, 25_000)]
    (pilot / "evaluations.csv").write_text("\n".join(rows) + "\n")


def test_the_arms_are_read_per_run_and_the_pilot_in_step_order(tmp_path):
    write_arm(tmp_path / "confirm", "IQN-soft")
    runs = figures.arm_value_bias(tmp_path / "confirm", "IQN-soft")
    assert len(runs) == 2
    np.testing.assert_array_equal(runs[1][0], [10_000, 20_000, 30_000, 40_000, 50_000])
    np.testing.assert_allclose(runs[1][1], [1.1, 1.2, 1.3, 1.4, 1.5])
    write_pilot(tmp_path / "pilot")
    steps, values = figures.pilot_value_bias(tmp_path / "pilot")
    np.testing.assert_array_equal(steps, [25_000, 50_000])
    np.testing.assert_array_equal(values, [2.5, 5.0])


def test_the_figure_needs_every_arm_and_a_pilot_log(tmp_path, capsys):
    confirm, pilot = tmp_path / "confirm", tmp_path / "pilot"
    write_pilot(pilot)
    for method in STABILITY_CONFIRM_METHODS[:-1]:
        write_arm(confirm, method)
    out = tmp_path / "figure" / "value_bias"
    with pytest.raises(ValueError, match=f"no finished {STABILITY_CONFIRM_METHODS[-1]} run at level 0.4"):
        figures.value_bias_before_after(confirm, pilot, out)
    write_arm(confirm, STABILITY_CONFIRM_METHODS[-1])
    assert figures.main([str(confirm), str(pilot), "--output", str(out)]) == 0
    assert (out.with_name("value_bias.png")).is_file() and (out.with_name("value_bias.pdf")).is_file()
    (pilot / "evaluations.csv").write_text("timesteps,SR\n10000,0.5\n")
    assert figures.main([str(confirm), str(pilot), "--output", str(out)]) == 2
    assert "is not a stability-pilot log" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError, match="benchmarks/stability_pilot.py"):
        figures.pilot_value_bias(tmp_path / "nowhere")
