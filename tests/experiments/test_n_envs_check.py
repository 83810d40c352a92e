"""The n_envs learning check of issue 37 item 1: its pre-registered analysis (sb3_driqn.experiments.analysis.
n_envs_check) on made-up runs, and the registration's commands."""

import json
import re
from pathlib import Path

import pytest

from sb3_driqn.experiments.analysis import n_envs_check as check

ROOT = Path(__file__).resolve().parents[2]
SETTING = "gaussian+poisson-0.6"


def write_run(runs: Path, method: str, seed: int, n_envs: int, final: float, best: float | None, speed: float) -> None:
    run_dir = runs / method / SETTING / f"seed_{seed}"
    run_dir.mkdir(parents=True)
    config = {"method": method, "seed": seed, **({"n_envs": n_envs} if n_envs > 1 else {})}
    (run_dir / "unit.json").write_text(json.dumps({"run_id": f"{method}/{SETTING}/seed_{seed}", "config": config}))
    record = {
        "method": method,
        "seed": seed,
        "setting": {"conditions": ["gaussian", "poisson"], "level": 0.6},
        "heldout": {"greedy": {"SR": final}},
        "steps_per_second": speed,
    }
    (run_dir / "result.json").write_text(json.dumps(record))
    if best is not None:  # a best checkpoint already evaluated on the grid, in the current protocol's format
        (run_dir / "best_model.zip").write_bytes(b"")
        (run_dir / "best_heldout_evaluation.json").write_text(
            json.dumps({"greedy": {"noise_groups": "all", "summary": {"SR": best}}})
        )
    (run_dir / "done").write_text("")


def make_check(tmp_path: Path, *, four_final=(0.90, 0.92, 0.94, 0.91, 0.93), method="IQN-soft") -> tuple[Path, Path]:
    results, one = tmp_path / "check", tmp_path / "confirm" / "runs"
    for index, seed in enumerate(range(1000, 1005)):
        write_run(results / "n4" / "runs", method, seed, 4, four_final[index], 0.9 + 0.01 * index, 700.0)
        write_run(one, method, seed, 1, 0.91 + 0.005 * index, 0.905 + 0.01 * index, 500.0)
    return results, one


def test_the_same_learning_needs_both_intervals_within_the_margin(tmp_path):
    results, one = make_check(tmp_path)
    analysis = check.analyze(results, one_env_runs=one, evaluate_best=False)
    assert analysis["arm"] == "IQN-soft" and analysis["same"]
    assert analysis["comparisons"]["SR_final"]["mean"] == pytest.approx(0.92 - 0.92)
    assert analysis["steps_per_second_mean"] == {"4": 700.0, "1": 500.0}
    assert "Same learning shown (both intervals within ±0.1): yes." in check.markdown_tables(analysis)
    # a wide spread on one side: the interval leaves ±0.10, so the same learning is not shown
    wide_results, wide_one = make_check(tmp_path / "wide", four_final=(0.5, 1.0, 0.6, 1.0, 0.55))
    wide = check.analyze(wide_results, one_env_runs=wide_one, evaluate_best=False)
    assert not wide["same"] and "not shown to be the same" in check.sentences(wide)[0]


def test_a_missing_best_evaluation_decides_nothing_and_wrong_runs_are_refused(tmp_path, capsys):
    results, one = make_check(tmp_path)
    (one / "IQN-soft" / SETTING / "seed_1000/best_heldout_evaluation.json").unlink()
    analysis = check.analyze(results, one_env_runs=one, evaluate_best=False)
    assert analysis["comparisons"]["SR_best"] is None and not analysis["same"]
    write_run(results / "n4" / "runs", "IQN-soft", 1005, 1, 0.9, 0.9, 500.0)  # a one-environment run among the 4s
    with pytest.raises(ValueError, match=r"seeds \[1005\] have the wrong n_envs"):
        check.analyze(results, one_env_runs=one, evaluate_best=False)
    mixed, one_mixed = make_check(tmp_path / "mixed")
    write_run(mixed / "n4" / "runs", "IQN", 1000, 4, 0.9, 0.9, 700.0)
    with pytest.raises(ValueError, match="one arm"):
        check.analyze(mixed, one_env_runs=one_mixed, evaluate_best=False)
    short, one_short = make_check(tmp_path / "short")
    (one_short / "IQN-soft" / SETTING / "seed_1004/done").unlink()
    assert check.main([str(short), "--one", str(one_short), "--no-evaluate"]) == 2
    assert "5 with 4 environments, 4 with one" in capsys.readouterr().err
    assert not (short / "analysis.json").exists()


def test_the_registration_names_both_variants_and_the_analysis():
    registration = (ROOT / "results/n-envs-check/PREREGISTRATION.md").read_text()
    assert "sb3_driqn/experiments/analysis/n_envs_check.py" in registration
    commands = re.findall(r"sb3-driqn reproduce --study n-envs-gp0.6 --methods (\S+)[^`]*?--n-envs (\d)", registration)
    assert ("IQN-soft", "4") in commands and ("IQN", "4") in commands and ("IQN", "1") in commands
    assert check.ONE_ENV_RUNS["IQN-soft"] == Path("results/stability-confirm/runs")
