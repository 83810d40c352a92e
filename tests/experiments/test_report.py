"""The results page of a sweep (``sb3-driqn report``) and the export of its best checkpoints as shipped models."""

import dataclasses
import json
import os
import re
import shutil

import numpy as np
import pytest
from scipy import stats

from sb3_driqn.cli import main as cli_main
from sb3_driqn.experiments.export import export_best_models
from sb3_driqn.experiments.presets import build_units, get_preset
from sb3_driqn.experiments.report import BEST_HELDOUT_FILE, evaluate_best_checkpoints, sr_intervals, write_report
from sb3_driqn.experiments.sweep import cpu_model, load_results, run_sweep
from sb3_driqn.experiments.training import execute_run
from sb3_driqn.pretrained import available_models, load_pretrained, pretrained_path

TINY = {"learning_starts": 100, "buffer_size": 2_000, "target_update_interval": 200}


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """APF, DQN (2 seeds) and DRIQN (1 seed) at level 0.6, 400 steps, a 2-scenario suite and held-out suite."""
    root = tmp_path_factory.mktemp("sweep")
    preset = get_preset("quick").with_overrides(n_seeds=2, total_timesteps=400, eval_freq=200, n_eval_scenarios=2)
    preset = dataclasses.replace(
        preset, n_heldout_scenarios=2, hyperparam_overrides={algo: dict(TINY) for algo in ("dqn", "iqn", "driqn")}
    )
    units = build_units([1], preset, methods=["APF", "DQN", "DRIQN"], levels=[0.6])
    units = [unit for unit in units if not unit.run_id.startswith("DRIQN") or unit.run_id.endswith("seed_0")]
    summary = run_sweep(units, execute_run, root / "runs", progress=False)
    assert summary.complete, summary.format()
    return root


def test_the_page_has_both_suites_the_paper_the_intervals_and_the_figures(sweep, tmp_path):
    written = evaluate_best_checkpoints(sweep / "runs")
    assert sorted(path.parent.name for path in written if path.name == BEST_HELDOUT_FILE) == ["seed_0", "seed_0", "seed_1"]
    assert len(written) == 6, "DQN 0, 1 and DRIQN 0: the grid and the sonar-reliance files"
    assert evaluate_best_checkpoints(sweep / "runs") == [], "done once"
    best = json.loads((sweep / "runs/DRIQN/gaussian+poisson-0.6/seed_0" / BEST_HELDOUT_FILE).read_text())
    assert set(best) == {"greedy", "adaptive"} and best["greedy"]["summary"]["n_episodes"] == 4, "2 scenarios x 2"
    notes = tmp_path / "notes.md"
    notes.write_text("## Discussion\n\nHand-written text.\n")
    summary = tmp_path / "summary.md"
    summary.write_text("In short: a tiny sweep.\n")
    page = write_report(
        sweep, tmp_path / "docs/results.md", tmp_path / "docs/figures", notes=notes, summary=summary, command="sb3-driqn x"
    )
    text = page.read_text()
    assert text.startswith("# Results\n\nIn short: a tiny sweep.\n")
    # the suite's size is the runs' own (reproduce --eval-scenarios 2), not the presets' 15
    assert "The 2-scenario suite of the periodic evaluations" in text and "15-scenario" not in text
    for heading in (
        "## Final models on the evaluation suite",
        "## Final models on the held-out suite",
        "## Best checkpoints on the held-out suite",
        "## The paper's Table 1 at level 0.6",
        "## Success rate with 95% t-intervals",
        "## Success rate by noise condition (held-out suite)",
        "## Sonar reliance (held-out suite)",
        "## Paired comparisons over seeds",
        "## Discussion",
        "## How the runs were made",
    ):
        assert heading in text, heading
    assert text.index("## Discussion") < text.index("## Figures")
    assert "Runs: APF 1, DQN 2, DRIQN 1." in text and "sb3-driqn x" in text and "torch " in text
    assert "each method's own changes: DQN: paper (2 runs); DRIQN: paper (1 run)." in text, "the reproduction's preset"
    machine = f"{os.uname().nodename} ({cpu_model()})"
    assert f"Runs made on: {machine}: 4 runs (" in text and "This page was written on: " in text
    results = load_results(sweep / "runs")
    srs = [results[f"DQN/gaussian+poisson-0.6/seed_{seed}"]["final"]["greedy"]["SR"] for seed in (0, 1)]
    row = next(line for line in text.splitlines() if line.startswith("| DQN-greedy |"))
    assert f"| {' '.join(f'{value:.2f}' for value in srs)} | {np.mean(srs):.2f} [" in row
    assert row.rstrip().endswith("| 0.04 |"), "the paper's DQN SR at 0.6"
    assert row.count("[") == 5, "suite, held-out, worst-condition, sonar drop and best-checkpoint intervals"
    low, high = stats.t.interval(0.95, df=1, loc=np.mean(srs), scale=stats.sem(srs)) if srs[0] != srs[1] else (srs[0],) * 2
    assert f"{np.mean(srs):.2f} [{low:.2f}, {high:.2f}]" in row, "the Student-t interval over the 2 seeds"
    assert "With 5 seeds" not in text and "over 1 to 2 seeds per learned row" in text, "the seed count is the sweep's"
    assert "population std" not in text and "sample std over seeds (ddof = 1)" in text
    assert "do not overlap" not in text and "95% CI" not in text
    assert "DRIQN-greedy \u2212 DQN-greedy: " in text and "(1 paired seed)" in text
    sonar_table = text[text.index("## Sonar reliance") : text.index("## Paired comparisons")]
    assert "| DQN-greedy | final models |" in sonar_table and "| DRIQN-adaptive | best checkpoints |" in sonar_table
    conditions = text[text.index("## Success rate by noise condition") : text.index("## Sonar reliance")]
    assert "| gaussian | poisson | worst condition |" in conditions
    best_table = text[text.index("## Best checkpoints") : text.index("## The paper's")]
    assert "| APF |" in best_table and "| DRIQN | Adaptive |" in best_table
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert len(links) == 3 and all((page.parent / link).is_file() for link in links)
    assert any("driqn_group_weights" in link for link in links)


def test_the_bootstrap_is_a_named_option_never_called_a_95_percent_interval(sweep, tmp_path):
    page = write_report(sweep, tmp_path / "page.md", tmp_path / "figures", interval="bootstrap")
    text = page.read_text()
    assert "## Success rate with percentile bootstrap intervals" in text and "not a 95% confidence interval" in text
    assert "[bootstrap interval]" in text and "95% t-interval" not in text
    with pytest.raises(ValueError, match="interval='normal' is not an interval"):
        write_report(sweep, tmp_path / "page.md", tmp_path / "figures", interval="normal")


def test_paired_comparison_of_two_rows_over_seeds():
    from sb3_driqn.experiments.report import comparison_sentence, paired_comparison

    def record(method, seed, sr, strategy="greedy"):
        return {"method": method, "seed": seed, "heldout": {strategy: {"SR": sr, "SR_worst": sr - 0.1}}}

    driqn = [0.10, 0.53, 0.57, 0.36, 0.53]
    iqn = [0.48, 0.80, 0.70, 0.60, 0.70]
    results = {f"DRIQN/{seed}": record("DRIQN", seed, value) for seed, value in enumerate(driqn)}
    results.update({f"IQN/{seed}": record("IQN", seed, value) for seed, value in enumerate(iqn)})
    comparison = paired_comparison(results, "DRIQN-greedy", "IQN-greedy")
    assert comparison["n"] == 5 and comparison["mean"] == pytest.approx(np.mean(driqn) - np.mean(iqn))
    assert comparison["p_value"] == 2 / 32, "every seed has DRIQN below IQN: the smallest exact p for 5 pairs"
    assert comparison_sentence(results, "DRIQN-greedy", "IQN-greedy", metric="SR_worst").startswith(
        "DRIQN-greedy \u2212 IQN-greedy: \u22120.24 [\u22120.36, \u22120.12], p = 0.062"
    )
    with pytest.raises(ValueError, match="row 'DQN-greedy' has no SR"):
        paired_comparison(results, "DQN-greedy", "IQN-greedy")


def test_sr_by_condition_splits_the_held_out_episodes_by_their_noise(sweep):
    from sb3_driqn.experiments.report import sr_by_condition
    from sb3_driqn.navigation.metrics import summarize_episodes

    found = sr_by_condition(sweep / "runs")
    assert list(found) == ["APF", "DQN-greedy", "DRIQN-greedy", "DRIQN-adaptive"]
    heldout = json.loads((sweep / "runs/DRIQN/gaussian+poisson-0.6/seed_0/heldout_evaluation.json").read_text())
    episodes = heldout["greedy"]["episodes"]
    assert [(episode["scenario_id"], episode["noise_condition"]) for episode in episodes] == [
        (scenario, condition) for scenario in ("eval_0", "eval_1") for condition in ("gaussian", "poisson")
    ], "every held-out scenario under every condition"
    for condition, values in found["DRIQN-greedy"].items():
        chosen = [episode for episode in episodes if episode["noise_condition"] == condition]
        assert values == [summarize_episodes(chosen)["SR"]]
    assert len(found["DQN-greedy"]["gaussian"]) == 2, "one value per seed"


def test_sr_intervals_contain_the_mean_and_are_undefined_for_one_run(sweep):
    intervals = sr_intervals(load_results(sweep / "runs"), "heldout")
    assert set(intervals) == {"APF", "DQN-greedy", "DRIQN-greedy", "DRIQN-adaptive"}
    assert intervals["DQN-greedy"]["n"] == 2 and intervals["DQN-greedy"]["seeds"] == [0, 1]
    assert intervals["DQN-greedy"]["low"] <= intervals["DQN-greedy"]["mean"] <= intervals["DQN-greedy"]["high"]
    assert np.isnan(intervals["APF"]["low"]) and np.isnan(intervals["APF"]["high"]), "no t-interval from one run"
    bootstrap = sr_intervals(load_results(sweep / "runs"), "heldout", interval="bootstrap")
    assert bootstrap["APF"]["low"] == bootstrap["APF"]["high"] == bootstrap["APF"]["values"][0]
    worst = sr_intervals(load_results(sweep / "runs"), "heldout", metric="SR_worst")
    assert all(worst[label]["mean"] <= intervals[label]["mean"] for label in intervals)


def test_export_keeps_the_seed_with_the_best_suite_score_and_its_held_out_score(sweep, tmp_path):
    runs = sweep / "runs"
    scores = {}
    for seed in (0, 1):
        best = json.loads((runs / f"DQN/gaussian+poisson-0.6/seed_{seed}/best_model.json").read_text())
        scores[seed] = (best["summary"]["SR"], -best["summary"]["CR"], best["summary"]["FCR"], -seed)
    expected = max(scores, key=scores.get)
    evaluate_best_checkpoints(runs)  # the export takes the held-out scores from these files
    entries = export_best_models(runs, tmp_path / "models", methods=("DQN", "DRIQN"), command="sb3-driqn reproduce ...")
    assert set(entries) == {"dqn", "driqn"} and entries["dqn"]["seed"] == expected
    assert entries["dqn"]["command"] == "sb3-driqn reproduce ..." and entries["dqn"]["env_kwargs"]["level"] == 0.6
    assert set(entries["driqn"]["heldout"]["summaries"]) == {"greedy", "adaptive"}
    assert entries["dqn"]["heldout"]["n_scenarios"] == 2
    reused = json.loads((runs / entries["driqn"]["source_run"] / BEST_HELDOUT_FILE).read_text())
    assert entries["driqn"]["heldout"]["summaries"] == {key: value["summary"] for key, value in reused.items()}
    assert available_models(tmp_path / "models") == json.loads(json.dumps(entries))
    model = load_pretrained("driqn", models_dir=tmp_path / "models")
    assert type(model).__name__ == "DRIQN" and model.num_timesteps == entries["driqn"]["checkpoint_timesteps"]

    with pytest.raises(ValueError, match="no shipped model named 'ppo'"):
        pretrained_path("ppo", tmp_path / "models")
    path = pretrained_path("dqn", tmp_path / "models")
    path.write_bytes(path.read_bytes() + b"x")
    with pytest.raises(ValueError, match="does not match its SHA-256"):
        pretrained_path("dqn", tmp_path / "models")
    with pytest.raises(ValueError, match="no finished run of IQN"):
        export_best_models(runs, tmp_path / "other", methods=("IQN",))


def test_report_command_writes_the_page_and_refuses_missing_inputs(sweep, tmp_path, capsys):
    assert cli_main(["report", str(sweep), "--output", str(tmp_path / "page.md")]) == 0
    assert "page: " in capsys.readouterr().out and (tmp_path / "page.md").is_file()
    assert (tmp_path / "figures").is_dir()
    assert cli_main(["report", str(sweep), "--notes", str(tmp_path / "missing.md")]) == 2
    assert "--notes" in capsys.readouterr().err
    assert cli_main(["report", str(tmp_path / "nothing")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_a_study_page_has_its_arms_their_comparisons_with_iqn_and_their_qp_weights(tmp_path, capsys):
    """``write_report(table="dro-gp0.6")``: a study's rows (no paper column: the paper has no such table), every arm's
    greedy row against IQN's, and one QP-weights figure per DRIQN-family arm."""
    preset = get_preset("quick").with_overrides(n_seeds=1, total_timesteps=400, eval_freq=200, n_eval_scenarios=2)
    preset = dataclasses.replace(preset, n_heldout_scenarios=2, hyperparam_overrides={"iqn": TINY, "driqn": TINY})
    units = build_units(["dro-gp0.6"], preset, methods=["IQN", "DRIQN-QP-only"])
    assert run_sweep(units, execute_run, tmp_path / "study/runs", progress=False).complete
    page = write_report(tmp_path / "study", tmp_path / "page.md", tmp_path / "figures", table="dro-gp0.6")
    text = page.read_text()
    assert "## The paper's Table 1" not in text and "| DRIQN-QP-only | Greedy |" in text
    assert "- DRIQN-QP-only-greedy − IQN-greedy: " in text
    assert (tmp_path / "figures/driqn_qp_only_group_weights_gaussian+poisson-0.6.png").is_file()
    assert cli_main(["report", str(tmp_path / "study"), "--table", "dro-elsewhere", "--output", str(page)]) == 2
    assert "--table dro-elsewhere: " in capsys.readouterr().err


def test_resumed_runs_are_counted_but_left_out_of_the_run_times_and_the_machines_are_named(tmp_path):
    from sb3_driqn.experiments.report import _run_times
    from sb3_driqn.experiments.rundir import finished_runs

    runs = (
        ("a", "IQN", 800.0, None, {"host": "vm", "cpu": "AMD EPYC"}),
        ("b", "IQN", 200.0, 400_000, {"host": "vm"}),
        ("c", "DQN", 90.0, None, {"host": "vm", "cpu": "AMD EPYC"}),
    )
    for name, method, elapsed, resumed_from, machine in runs:
        run = tmp_path / name
        run.mkdir()
        (run / "status.json").write_text(json.dumps({"elapsed_s": elapsed} | machine))
        setting = {"conditions": ["gaussian", "poisson"], "level": 0.6}
        (run / "result.json").write_text(json.dumps({"method": method, "setting": setting, "resumed_from": resumed_from}))
        (run / "unit.json").write_text(json.dumps({"run_id": name, "config": {}}))  # as every sweep writes it
        (run / "done").write_text("")
    times, resumed, machines = _run_times(finished_runs(tmp_path))
    assert times == {"IQN": [800.0], "DQN": [90.0]} and resumed == {"IQN": 1}
    assert machines == {"vm": 1, "vm (AMD EPYC)": 2}, "a run without a recorded CPU shows its host alone"
    assert _run_times(finished_runs(tmp_path, methods=["DQN"]))[2] == {"vm (AMD EPYC)": 1}


def test_a_sweep_at_two_levels_gets_one_page_per_level(tmp_path, capsys):
    """``reproduce --levels 0.6 0.4`` leaves two noise settings in one directory: a page covers one, chosen with
    ``level=`` (``--level``), with that level's runs, table column, paper numbers and figures alone."""
    preset = get_preset("quick").with_overrides(n_seeds=1, total_timesteps=400, eval_freq=200, n_eval_scenarios=2)
    preset = dataclasses.replace(preset, hyperparam_overrides={"dqn": TINY})
    units = build_units([1], preset, methods=["APF", "DQN"], levels=[0.6, 0.4])
    assert run_sweep(units, execute_run, tmp_path / "levels/runs", progress=False).complete
    with pytest.raises(ValueError, match=r"2 noise settings \(gaussian\+poisson-0\.4, gaussian\+poisson-0\.6\).*--level"):
        write_report(tmp_path / "levels", tmp_path / "page.md", tmp_path / "figures")
    with pytest.raises(ValueError, match=r"level=0\.2: no noise settings"):
        write_report(tmp_path / "levels", tmp_path / "page.md", tmp_path / "figures", level=0.2)
    assert not (tmp_path / "page.md").exists()

    text = write_report(tmp_path / "levels", tmp_path / "page.md", tmp_path / "figures", level=0.4).read_text()
    assert "Noise: gaussian + poisson at 0.4. Runs: APF 1, DQN 1." in text
    assert "## The paper's Table 1 at level 0.4" in text and "level 0.6" not in text
    dqn_sr = load_results(tmp_path / "levels/runs")["DQN/gaussian+poisson-0.4/seed_0"]["final"]["greedy"]["SR"]
    suite = text[text.index("## Final models on the evaluation suite") : text.index("## The paper's Table 1")]
    assert "0.6" not in suite.split("\n| ", 1)[1], "one level's columns, not three"
    assert any(line.startswith("| DQN") and f"{dqn_sr:.2f}" in line for line in suite.splitlines())
    figures = sorted(path.name for path in (tmp_path / "figures").iterdir())
    assert "learning_curves_gaussian+poisson-0.4.png" in figures
    assert not any("0.6" in name for name in figures), figures

    # the export of such a directory names the level too, and takes that level's run
    with pytest.raises(ValueError, match=r"2 noise settings .*level="):
        export_best_models(tmp_path / "levels/runs", tmp_path / "models", methods=("DQN",), heldout=False)
    entries = export_best_models(tmp_path / "levels/runs", tmp_path / "models", methods=("DQN",), heldout=False, level=0.4)
    assert entries["dqn"]["source_run"] == "DQN/gaussian+poisson-0.4/seed_0" and entries["dqn"]["env_kwargs"]["level"] == 0.4
    assert entries["dqn"]["file"] == "dqn_gaussian_poisson-0.4.zip"
    with pytest.raises(ValueError, match=r"level=0\.2: no noise settings"):
        export_best_models(tmp_path / "levels/runs", tmp_path / "other", methods=("DQN",), level=0.2)

    assert cli_main(["report", str(tmp_path / "levels"), "--output", str(tmp_path / "p.md")]) == 2
    assert "--level" in capsys.readouterr().err and not (tmp_path / "p.md").exists()
    assert cli_main(["report", str(tmp_path / "levels"), "--level", "0.6", "--output", str(tmp_path / "p.md")]) == 0
    assert "Noise: gaussian + poisson at 0.6. Runs: APF 1, DQN 1." in (tmp_path / "p.md").read_text()


def test_tables_2_and_3_get_the_papers_numbers_under_our_row_labels_and_their_own_comparisons(tmp_path):
    """Table 2's page: its paper rows (all greedy: ``"DQN"`` there) under our labels, our adaptive rows in the
    tables but not in the paper's, the comparisons of its rows; Table 3 compares DRIQN-W with DRIQN, greedy and
    adaptive, beside the paper's four rows."""
    from sb3_driqn.experiments.presets import get_table
    from sb3_driqn.experiments.report import default_comparisons, paper_rows_for

    two, three = get_table(2), get_table(3)
    paper_two = paper_rows_for(two, two.settings[0])
    assert list(paper_two) == ["APF", "BA", "DQN-greedy", "IQN-greedy", "DRIQN-greedy"]
    assert paper_two["IQN-greedy"]["SR"] == 0.54
    assert paper_rows_for(two, dataclasses.replace(two.settings[0], level=0.4)) is None, "the paper has 0.5 alone"
    assert list(paper_rows_for(three, three.settings[0])) == [
        f"DRIQN{w}-{s}" for w in ("", "-W") for s in ("greedy", "adaptive")
    ]
    assert ("DRIQN-adaptive", "IQN-adaptive") in default_comparisons(two)
    assert default_comparisons(three) == (("DRIQN-W-greedy", "DRIQN-greedy"), ("DRIQN-W-adaptive", "DRIQN-adaptive"))

    preset = get_preset("quick").with_overrides(n_seeds=1, total_timesteps=400, eval_freq=200, n_eval_scenarios=2)
    preset = dataclasses.replace(preset, n_heldout_scenarios=1, hyperparam_overrides={"dqn": TINY, "iqn": TINY})
    units = build_units([2], preset, methods=["DQN", "IQN"])
    assert run_sweep(units, execute_run, tmp_path / "two/runs", progress=False).complete
    text = write_report(tmp_path / "two", tmp_path / "two.md", tmp_path / "figures", table=2).read_text()
    paper = text[text.index("## The paper's Table 2") :]
    paper = paper[: paper.index("\n## ")]
    assert "| IQN | Greedy | <u>0.54</u> |" in paper and "Adaptive" not in paper
    ours = text[: text.index("## The paper's Table 2")]
    assert "| IQN | Adaptive |" in ours and "| DQN | Greedy |" in ours
    assert "- IQN-greedy \u2212 DQN-greedy: " in text and "- IQN-greedy \u2212 IQN-adaptive: " in text
    by_condition = text[text.index("## Success rate by noise condition") :]
    for condition in two.settings[0].conditions:
        assert condition in by_condition.split("\n## ")[0], condition


def test_a_page_covers_its_tables_methods_alone_when_the_directory_holds_another_tables(sweep, tmp_path, monkeypatch):
    """Table 3's runs go beside Table 1's at 0.6 (one directory): the Table 3 page (DRIQN, DRIQN-W) counts, plots and
    times its own methods alone, and Table 1's page leaves DRIQN-W out; a directory without any of them is refused,
    naming them."""
    from sb3_driqn.experiments import plots

    both = tmp_path / "both"
    shutil.copytree(sweep / "runs", both / "runs")
    preset = get_preset("quick").with_overrides(n_seeds=1, total_timesteps=400, eval_freq=200, n_eval_scenarios=2)
    preset = dataclasses.replace(preset, n_heldout_scenarios=2, hyperparam_overrides={"driqn": dict(TINY)})
    assert run_sweep(build_units([3], preset, methods=["DRIQN-W"]), execute_run, both / "runs", progress=False).complete

    plotted = {}  # the methods (or rows) each figure was given
    curves, trajectories = plots.plot_learning_curves, plots.plot_trajectories
    monkeypatch.setattr(
        plots, "plot_learning_curves", lambda runs, **kwargs: plotted.update(curves=sorted(runs)) or curves(runs, **kwargs)
    )
    monkeypatch.setattr(
        plots,
        "plot_trajectories",
        lambda scenario, rows, **kwargs: plotted.update(rows=sorted(rows)) or trajectories(scenario, rows, **kwargs),
    )
    text = write_report(both, tmp_path / "table3.md", tmp_path / "figures", table=3).read_text()
    assert "Runs: DRIQN 1, DRIQN-W 1." in text
    assert plotted["curves"] == ["DRIQN", "DRIQN-W"]
    assert plotted["rows"] == ["DRIQN-W-adaptive", "DRIQN-W-greedy", "DRIQN-adaptive", "DRIQN-greedy"]
    times = text[text.index("## How the runs were made") :]
    assert "| DRIQN | 1 | 0 |" in times and "| DRIQN-W | 1 | 0 |" in times
    assert "| APF |" not in times and "| DQN |" not in times
    figures = sorted(path.name for path in (tmp_path / "figures").glob("*.png"))
    assert "driqn_w_group_weights_gaussian+poisson-0.6.png" in figures

    table1 = write_report(both, tmp_path / "table1.md", tmp_path / "figures1").read_text()
    assert "Runs: APF 1, DQN 2, DRIQN 1." in table1 and plotted["curves"] == ["DQN", "DRIQN"]
    assert not any("driqn_w" in path.name for path in (tmp_path / "figures1").iterdir())

    planners = tmp_path / "planners"
    shutil.copytree(sweep / "runs/APF", planners / "runs/APF")
    with pytest.raises(ValueError, match=r"no finished runs of Table 3's methods \(DRIQN, DRIQN-W\)"):
        write_report(planners, tmp_path / "none.md", tmp_path / "figures_none", table=3)
    assert not (tmp_path / "none.md").exists()


def test_a_damaged_run_is_named_on_the_page_and_left_out_of_the_tables(sweep, tmp_path):
    """A finished run whose result.json is damaged: a notice on the page names it, and the tables count the others."""
    import shutil
    import warnings

    from sb3_driqn.experiments.sweep import RunFileWarning

    copy = tmp_path / "copy"
    shutil.copytree(sweep, copy)
    damaged = copy / "runs" / "DQN" / "gaussian+poisson-0.6" / "seed_1" / "result.json"
    damaged.write_text(damaged.read_text()[:40])  # truncated
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        page = write_report(copy, tmp_path / "page.md", tmp_path / "figures").read_text()
    assert any(issubclass(warning.category, RunFileWarning) for warning in caught)
    assert "> **1 finished run(s) left out**" in page
    assert "`DQN/gaussian+poisson-0.6/seed_1`:" in page and "result.json" in page
    assert "Runs: APF 1, DQN 1, DRIQN 1" in page


def _sonar_noise_entry(gaussian: float, poisson: float, clean_drop: float) -> dict:
    drops = {"gaussian": gaussian, "poisson": poisson}
    return {
        "SR_drop_by_condition": drops,
        "SR_drop_worst": min(drops.values()),
        "worst_condition": min(drops, key=drops.get),
        "SR_drop": (gaussian + poisson) / 2,
        "SR_drop_clean_vs_blanked": clean_drop,
    }


def test_the_sonar_reliance_under_noise_has_a_section_per_condition_with_the_worst_drop(sweep, tmp_path):
    """Issue 34: the drop from each noise condition to the same condition with the sonar blanked, the worst of them
    (primary) and the clean-vs-blanked drop beside it (secondary), mean ± std over seeds; none without the record."""
    from sb3_driqn.experiments.report import _sonar_noise_section
    from sb3_driqn.navigation.metrics import summary_value

    entry = _sonar_noise_entry(0.16, 0.21, 0.02)
    assert summary_value(entry, "SR_drop[poisson]") == 0.21 and summary_value(entry, "SR_drop[rain]") is None
    assert summary_value({"SR_by_condition": {"gaussian": 0.5}}, "SR[gaussian]") == 0.5
    records = {
        f"IQN/gaussian+poisson-0.6/seed_{seed}": {
            "method": "IQN",
            "seed": seed,
            "heldout_sonar_noise": {"greedy": _sonar_noise_entry(*drops)},
        }
        for seed, drops in enumerate([(0.16, 0.22, 0.02), (0.30, 0.18, 0.10)])
    }
    records["APF/gaussian+poisson-0.6/seed_0"] = {"method": "APF", "seed": 0}  # no record: no row
    lines = _sonar_noise_section(records)
    assert lines[0] == "## Sonar reliance under the same noise (held-out suite)"
    header = next(line for line in lines if line.startswith("| Row"))
    assert header.split(" | ")[2:] == [
        "drop under gaussian",
        "drop under poisson",
        "worst drop (primary)",
        "drop over the grid",
        "clean − blanked (secondary) |",
    ]
    (row,) = [line for line in lines if line.startswith("| IQN")]
    cells = row.strip("| ").split(" | ")
    assert cells[1] == "2"  # two seeds
    assert cells[2].startswith("0.23 ± ") and cells[3].startswith("0.20 ± ")  # per condition
    assert cells[4].startswith("0.17 ± ")  # the worst drops, 0.16 and 0.18
    assert cells[6].startswith("0.06 ± ")
    assert _sonar_noise_section({"x": {"method": "IQN", "seed": 0}}) == []
    # the sweep's own runs record it (a held-out evaluation writes it), so their page has the section
    page = write_report(sweep, tmp_path / "results.md", tmp_path / "figures")
    records_have_it = any(
        json.loads(path.read_text()).get("heldout_sonar_noise") for path in (sweep / "runs").rglob("result.json")
    )
    assert ("## Sonar reliance under the same noise (held-out suite)" in page.read_text()) == records_have_it
