"""Longest-first sweeps (issue 37): the cost model of measured wall times, the start order, and the CLI's --order."""

import json
from pathlib import Path

import pytest

from sb3_driqn.cli import main
from sb3_driqn.experiments.presets import build_units, get_preset
from sb3_driqn.experiments.scheduling import (
    DEFAULT_PLANNER_SECONDS,
    DEFAULT_SECONDS_PER_STEP,
    CostModel,
    longest_first,
    order_units,
    packaged_cost_model,
    simulated_makespan,
    start_order,
)
from sb3_driqn.experiments.sweep import SweepUnit


def unit(method: str, algo: str, seed: int = 0, steps: int = 1000, conditions=("gaussian", "poisson")) -> SweepUnit:
    config = {"method": method, "algo": algo, "setting": {"conditions": list(conditions), "level": 0.6}, "seed": seed}
    trained = algo not in ("apf", "bug")
    return SweepUnit(f"{method}/s/seed_{seed}", {**config, "trained": trained, "total_timesteps": steps if trained else 0})


def finished(root: Path, item: SweepUnit, elapsed: float | list[float], started: float = 1.0) -> Path:
    run_dir = root / item.run_id
    run_dir.mkdir(parents=True)
    times = elapsed if isinstance(elapsed, list) else [elapsed]
    attempts = [{"attempt": i + 1, "state": "failed", "elapsed_s": t} for i, t in enumerate(times[:-1])]
    status = {"state": "done", "attempt": len(times), "started": started, "elapsed_s": times[-1], "attempts": attempts}
    (run_dir / "status.json").write_text(json.dumps(status))
    (run_dir / "unit.json").write_text(json.dumps(item.to_json()))
    return run_dir


def test_the_cost_model_is_the_median_time_per_step_of_finished_runs(tmp_path):
    finished(tmp_path, unit("IQN", "iqn", 0), 2.0)
    finished(tmp_path, unit("IQN", "iqn", 1), [1.0, 3.0])  # every attempt counts: 4 s
    finished(tmp_path, unit("IQN", "iqn", 2), 9.0)
    finished(tmp_path, unit("APF", "apf", 0), 5.0)
    finished(tmp_path / "copy", unit("IQN", "iqn", 2), 9.0)  # the same run copied elsewhere counts once
    old = finished(tmp_path, unit("DQN", "dqn", 0), 7.0)
    (old / "status.json").write_text(json.dumps({"state": "done", "attempt": 2, "started": 1.0, "elapsed_s": 7.0}))
    model = CostModel.from_results(tmp_path)
    assert model.seconds_per_step["method=IQN,groups=2"] == pytest.approx(4.0 / 1000)
    assert model.runs["method=IQN"] == 3 and "method=DQN" not in model.seconds_per_step, "a 0.1.0 retry's total is unknown"
    assert model.predict(unit("IQN", "iqn", steps=10_000)) == pytest.approx(40.0)
    assert model.predict(unit("APF", "apf")) == 5.0
    # fallbacks: the method at another number of groups, then the algorithm's weight, then the defaults
    assert model.predict(unit("IQN", "iqn", conditions=("gaussian",) * 4)) == pytest.approx(4.0)
    assert model.predict(unit("DQN", "dqn", steps=1000)) == pytest.approx(0.6 * DEFAULT_SECONDS_PER_STEP * 1000)
    assert model.predict(unit("BA", "bug")) == DEFAULT_PLANNER_SECONDS
    assert CostModel.from_json(json.loads(json.dumps(model.to_json()))) == model
    newer = model.updated(CostModel({"method=IQN,groups=2": 1.0}))
    assert newer.predict(unit("IQN", "iqn")) == 1000.0 and newer.planner_seconds == model.planner_seconds


def test_longest_first_starts_the_expensive_runs_first_and_shortens_the_parallel_sweep():
    model = CostModel({"method=DRIQN": 3.0, "method=IQN": 2.0, "method=DQN": 1.0}, {"method=APF": 500.0})
    units = [
        unit(m, a, seed) for seed in (0, 1) for m, a in (("APF", "apf"), ("DQN", "dqn"), ("IQN", "iqn"), ("DRIQN", "driqn"))
    ]
    units = [item for item in units if item.config["trained"] or item.config["seed"] == 0]
    ordered = longest_first(units, model)
    assert [item.run_id for item in ordered] == [
        "DRIQN/s/seed_0", "DRIQN/s/seed_1", "IQN/s/seed_0", "IQN/s/seed_1", "DQN/s/seed_0", "DQN/s/seed_1", "APF/s/seed_0",
    ]  # fmt: skip
    costs = {item.run_id: model.predict(item) for item in units}
    seed_major = simulated_makespan([costs[item.run_id] for item in units], 2)
    lpt = simulated_makespan([costs[item.run_id] for item in ordered], 2)
    assert (seed_major, lpt) == (7000.0, 6500.0)  # by hand: the last DRIQN run starts at 4000 s in seed-major order
    assert order_units(units, "seed-major") == units
    with pytest.raises(ValueError, match="order='random' is not one of"):
        order_units(units, "random")
    with pytest.raises(ValueError, match="workers=0 must be a positive integer"):
        simulated_makespan([1.0], 0)


def test_a_sweep_starts_longest_first_in_parallel_and_seed_major_alone(tmp_path):
    units = build_units([1], get_preset("paper").with_overrides(total_timesteps=500_000, n_seeds=2), levels=[0.6])
    assert start_order(units, tmp_path, None, parallel=False) == units
    parallel = start_order(units, tmp_path, None, parallel=True)
    assert [item.config["method"] for item in parallel[:2]] == ["DRIQN", "DRIQN"] and parallel[-1].config["method"] in (
        "APF",
        "BA",
    )
    # the runs finished in the sweep's own directory update the packaged model
    finished(tmp_path / "runs", units[0], 1e6)  # APF, made very slow here
    assert start_order(units, tmp_path, None, parallel=True)[0].run_id == units[0].run_id
    # the packaged model, measured on the committed runs: DRIQN > IQN > DQN per step
    packaged = packaged_cost_model()
    driqn, iqn, dqn = (packaged.predict(next(i for i in units if i.config["method"] == m)) for m in ("DRIQN", "IQN", "DQN"))
    assert driqn > iqn > dqn > 0


def test_reproduce_dry_run_lists_the_runs_in_their_start_order(tmp_path, capsys):
    arguments = ["reproduce", "--table", "1", "--levels", "0.6", "--preset", "quick", "--dry-run", "--output", str(tmp_path)]
    assert main([*arguments, "--workers", "2"]) == 0
    listed = [line.split()[1] for line in capsys.readouterr().out.splitlines()[:-1]]
    assert listed[:2] == ["DRIQN/gaussian+poisson-0.6/seed_0", "DRIQN/gaussian+poisson-0.6/seed_1"]
    assert main([*arguments, "--workers", "2", "--order", "seed-major"]) == 0
    listed = [line.split()[1] for line in capsys.readouterr().out.splitlines()[:-1]]
    assert listed[0] == "APF/gaussian+poisson-0.6/seed_0"
