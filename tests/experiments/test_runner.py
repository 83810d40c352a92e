"""The run functions: one training run with its files, planner runs, tables and figures from a results directory."""

import dataclasses
import json
import zipfile

import numpy as np
import pytest

from sb3_driqn.experiments.models import detect_algorithm, load_model
from sb3_driqn.experiments.presets import NoiseSetting, build_units, get_preset, get_table
from sb3_driqn.experiments.reproduce import collect_table, render_tables, write_figures
from sb3_driqn.experiments.sweep import load_results, run_sweep
from sb3_driqn.experiments.training import execute_run, train_and_evaluate
from sb3_driqn.navigation.callbacks import load_evaluations

TINY = {"learning_starts": 100, "buffer_size": 2_000, "target_update_interval": 200}


def tiny_preset(**changes):
    preset = get_preset("quick").with_overrides(n_seeds=2, total_timesteps=400, eval_freq=200, n_eval_scenarios=3)
    changes.setdefault("hyperparam_overrides", {algo: dict(TINY) for algo in ("dqn", "iqn", "driqn")})
    return dataclasses.replace(preset, **changes)


def test_training_run_writes_model_history_and_final_evaluation(tmp_path):
    record = train_and_evaluate(
        "iqn",
        tmp_path,
        env_kwargs={"noise": ["gaussian", "poisson"], "level": 0.4},
        seed=1,
        total_timesteps=400,
        overrides=TINY,
        eval_freq=200,
        n_eval_scenarios=3,
    )
    assert record["total_timesteps"] == 400 and record["env_kwargs"]["level"] == 0.4
    assert set(record["final"]) == {"greedy", "adaptive"}
    assert record["final"]["greedy"]["n_episodes"] == 3
    history = load_evaluations(tmp_path / "evaluations.npz")
    assert history.timesteps == [200, 400] and history.strategies == ["greedy", "adaptive"]
    final = json.loads((tmp_path / "final_evaluation.json").read_text())
    episode = final["adaptive"]["episodes"][0]
    assert episode["noise_condition"] in ("gaussian", "poisson") and np.asarray(episode["trajectory"]).shape[1] == 2
    assert detect_algorithm(tmp_path / "model.zip") == "iqn"
    model = load_model(tmp_path / "model.zip")
    assert model.num_timesteps == 400 and model.learning_starts == 100 and model.batch_size == 32
    with pytest.raises(ValueError, match="holds an IQN model, not DQN; use --algo iqn"):
        load_model(tmp_path / "model.zip", algo="dqn")


def test_a_driqn_run_logs_lambda_and_group_losses_to_progress_csv(tmp_path):
    import csv

    train_and_evaluate(
        "driqn",
        tmp_path,
        env_kwargs={"noise": ["gaussian", "poisson"], "level": 0.6},
        seed=0,
        total_timesteps=300,
        overrides=TINY,
        eval_freq=0,
        n_eval_scenarios=2,
        strategies=["greedy"],
    )
    rows = list(csv.DictReader((tmp_path / "progress.csv").open()))
    assert rows, "progress.csv has no rows"
    last = rows[-1]
    weights = [float(last["train/lambda_0"]), float(last["train/lambda_1"])]
    # each is the mean over the gradient steps whose batch had that group (early on the buffer may hold one)
    assert all(0.0 <= weight <= 1.0 for weight in weights)
    assert np.isfinite(float(last["train/group_loss_0"])) and np.isfinite(float(last["train/group_loss_1"]))
    assert int(last["time/total_timesteps"]) == 300


def test_model_files_that_are_not_ours_are_refused(tmp_path):
    from stable_baselines3 import PPO

    with pytest.raises(FileNotFoundError, match="does not exist"):
        detect_algorithm(tmp_path / "missing.zip")
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(b"PK\x03\x04 only the beginning")
    with pytest.raises(ValueError, match="is not a Stable-Baselines3 model file"):
        detect_algorithm(truncated)
    no_data = tmp_path / "no_data.zip"
    with zipfile.ZipFile(no_data, "w") as archive:
        archive.writestr("other", "x")
    with pytest.raises(ValueError, match="is not a Stable-Baselines3 model file"):
        load_model(no_data)
    PPO("MlpPolicy", "CartPole-v1", n_steps=16, batch_size=16).save(tmp_path / "ppo.zip")
    with pytest.raises(ValueError, match="holds a model of another algorithm"):
        load_model(tmp_path / "ppo.zip")


def test_sweep_of_table_units_gives_tables_and_figures(tmp_path):
    preset = tiny_preset(n_heldout_scenarios=2)
    units = build_units([1], preset, methods=["APF", "DQN"], levels=[0.6])
    assert [u.run_id for u in units] == [
        "APF/gaussian+poisson-0.6/seed_0",
        "DQN/gaussian+poisson-0.6/seed_0",
        "DQN/gaussian+poisson-0.6/seed_1",
    ]
    summary = run_sweep(units, execute_run, tmp_path / "runs", progress=False)
    assert summary.complete, summary.format()
    results = load_results(tmp_path / "runs")
    dqn = results["DQN/gaussian+poisson-0.6/seed_1"]
    assert (dqn["method"], dqn["seed"], dqn["total_timesteps"]) == ("DQN", 1, 400)
    assert set(dqn["final"]) == {"greedy"} and set(results["APF/gaussian+poisson-0.6/seed_0"]["final"]) == {"none"}

    rows, levels, counts = collect_table(get_table(1), results)
    assert levels == ["0.6"], "levels without any run are left out"
    assert set(rows) == {"APF", "DQN-greedy"}
    assert counts == {"APF": {"0.6": 1}, "DQN-greedy": {"0.6": 2}}
    srs = [results[f"DQN/gaussian+poisson-0.6/seed_{seed}"]["final"]["greedy"]["SR"] for seed in (0, 1)]
    assert rows["DQN-greedy"]["SR"]["0.6"]["mean"] == pytest.approx(np.mean(srs))
    assert rows["DQN-greedy"]["SR"]["0.6"]["std"] == pytest.approx(np.std(srs, ddof=1))  # sample std over seeds

    texts = render_tables([1, 2], tmp_path / "runs", tmp_path / "tables")
    assert set(texts) == {1}, "Table 2 has no finished run"
    assert "| APF |" in texts[1]["markdown"] and "Improvement" not in texts[1]["markdown"]  # no DRIQN row yet
    assert (tmp_path / "tables/table1.tex").read_text().startswith(r"\begin{table*}")
    with pytest.raises(ValueError, match="no finished runs for table 3"):
        render_tables([3], tmp_path / "runs")
    assert "**" not in texts[1]["text"] and "<u>" not in texts[1]["text"] and "APF " in texts[1]["text"]

    # the held-out suite: every scenario under every condition, its own summaries, files and tables
    heldout_file = json.loads((tmp_path / "runs/DQN/gaussian+poisson-0.6/seed_1/heldout_evaluation.json").read_text())
    assert dqn["heldout"]["greedy"]["n_episodes"] == 4 and "trajectory" not in json.dumps(heldout_file)
    assert heldout_file["greedy"]["noise_groups"] == "all"
    assert {(e["scenario_id"], e["noise_condition"]) for e in heldout_file["greedy"]["episodes"]} == {
        (f"eval_{index}", condition) for index in (0, 1) for condition in ("gaussian", "poisson")
    }
    assert set(dqn["heldout"]["greedy"]["SR_by_condition"]) == {"gaussian", "poisson"}
    # the end value bias: the final model's predicted start values against the realised returns, per strategy
    values = dqn["heldout_values"]["greedy"]
    realised = np.mean([e["discounted_return"] for e in heldout_file["greedy"]["episodes"]])
    assert values["value_bias"] == pytest.approx(values["start_value"] - realised)
    assert values["action_gap"] >= 0.0
    assert "heldout_values" not in results["APF/gaussian+poisson-0.6/seed_0"], "a planner has no values"
    sonar = dqn["heldout_sonar"]["greedy"]
    assert sonar["SR_drop"] == pytest.approx(sonar["SR_clean"] - sonar["SR_blanked"])
    sonar_file = json.loads((tmp_path / "runs/DQN/gaussian+poisson-0.6/seed_1/heldout_sonar_reliance.json").read_text())
    assert {e["noise_condition"] for e in sonar_file["greedy"]["episodes"]} == {"none", "sonar_blanked"}
    assert set(results["APF/gaussian+poisson-0.6/seed_0"]["heldout_sonar"]) == {"none"}
    heldout_rows, _, _ = collect_table(get_table(1), results, source="heldout")
    assert heldout_rows["APF"]["SR"]["0.6"]["mean"] == results["APF/gaussian+poisson-0.6/seed_0"]["heldout"]["none"]["SR"]
    heldout = render_tables([1], tmp_path / "runs", tmp_path / "tables", source="heldout")
    assert "held-out suite" in heldout[1]["markdown"] and (tmp_path / "tables/table1_heldout.tex").is_file()
    assert "Worst-condition SR" in heldout[1]["markdown"] and "SR gaussian" in heldout[1]["markdown"]
    worst = [
        min(results[f"DQN/gaussian+poisson-0.6/seed_{seed}"]["heldout"]["greedy"]["SR_by_condition"].values())
        for seed in (0, 1)
    ]
    assert heldout_rows["DQN-greedy"]["SR_worst"]["0.6"]["mean"] == pytest.approx(np.mean(worst))
    with pytest.raises(ValueError, match="source='best' is not a table source"):
        collect_table(get_table(1), results, source="best")

    figures = write_figures(tmp_path / "runs", tmp_path / "figures")
    names = sorted(path.name for path in figures)
    assert names == [
        "learning_curves_gaussian+poisson-0.6.pdf",
        "learning_curves_gaussian+poisson-0.6.png",
        "trajectories_gaussian+poisson-0.6.pdf",
        "trajectories_gaussian+poisson-0.6.png",
    ]
    assert all(path.stat().st_size > 1000 for path in figures)


def test_a_run_with_bad_hyperparameters_fails_alone(tmp_path):
    preset = tiny_preset(hyperparam_overrides={"dqn": {**TINY, "no_such_argument": 1}})
    units = build_units([1], preset, methods=["APF", "DQN"], levels=[0.2])[:2]
    summary = run_sweep(units, execute_run, tmp_path, progress=False)
    assert [o.status for o in summary.outcomes] == ["done", "failed"]
    assert "no_such_argument" in summary.failed[0].error
    assert NoiseSetting.from_json(load_results(tmp_path)["APF/gaussian+poisson-0.2/seed_0"]["setting"]).level == 0.2


def test_a_finished_run_is_extended_from_its_model_with_a_new_replay_buffer(tmp_path):
    from sb3_driqn.experiments.training import plan_resume, resume_run

    common = {"overrides": TINY, "eval_freq": 100, "n_eval_scenarios": 2, "strategies": ["greedy"], "seed": 3}
    first = train_and_evaluate("iqn", tmp_path, total_timesteps=200, **common)
    assert first["extended_from"] is None and first["guard"]["gradient_steps"] == 25  # every 4 steps after 100
    with pytest.raises(ValueError, match="has finished at 200 steps .*give --timesteps larger than 200 to extend it"):
        plan_resume(tmp_path)
    plan = plan_resume(tmp_path, total_timesteps=400)
    assert (plan.mode, plan.from_timesteps, plan.total_timesteps) == ("model", 200, 400)
    assert plan.first_gradient_step_after == 300  # the new buffer is refilled with learning_starts=100 steps first

    record = resume_run(tmp_path, total_timesteps=400)
    assert record["extended_from"] == 200 and record["total_timesteps"] == 400
    assert record["guard"]["gradient_steps"] == 50  # 25 before, 25 between steps 300 and 400
    model = load_model(tmp_path / "model.zip")
    assert model.num_timesteps == 400 and model.learning_starts == 100, "model.zip keeps the run's learning_starts"
    adam_steps = {int(state["step"]) for state in model.policy.optimizer.state_dict()["state"].values()}
    assert adam_steps == {50}, "the optimizer state was restored, not started anew"
    assert load_evaluations(tmp_path / "evaluations.npz").timesteps == [100, 200, 300, 400]
    assert json.loads((tmp_path / "run_config.json").read_text())["total_timesteps"] == 400
    assert (tmp_path / "progress-until-200.csv").is_file() and (tmp_path / "progress.csv").is_file()
    with pytest.raises(ValueError, match="does not extend the run .* finished at 400 steps"):
        train_and_evaluate("iqn", tmp_path, total_timesteps=300, extend=True, **common)


def test_a_run_that_kept_its_checkpoints_is_extended_exactly_from_its_end(tmp_path):
    from sb3_driqn.common.checkpoint import load_checkpoint
    from sb3_driqn.experiments.training import plan_resume, resume_run

    common = {"overrides": TINY, "eval_freq": 0, "n_eval_scenarios": 2, "strategies": ["greedy"], "checkpoint_freq": 120}
    train_and_evaluate("iqn", tmp_path, total_timesteps=200, keep_checkpoints=True, **common)
    assert load_checkpoint(tmp_path / "checkpoints").num_timesteps == 200, "a checkpoint of the end is kept"
    plan = plan_resume(tmp_path, total_timesteps=320)
    assert (plan.mode, plan.from_timesteps, plan.first_gradient_step_after) == ("checkpoint", 200, 100)
    record = resume_run(tmp_path, total_timesteps=320)
    assert record["resumed_from"] == 200 and record["extended_from"] is None
    assert record["guard"]["gradient_steps"] == 55  # no refill: (320 - 100) / 4
    end = load_checkpoint(tmp_path / "checkpoints")
    assert end.num_timesteps == 320 and end.model.replay_buffer.pos == 320, "the replay buffer went on"


def test_a_run_resumed_twice_from_one_checkpoint_keeps_its_earlier_log(tmp_path):
    """Interrupted, resumed from the checkpoint at 200, interrupted again before the next one, resumed from 200
    again: the log up to 200 must survive the second resume (it was once overwritten by the second attempt's)."""
    from sb3_driqn.experiments.plots import read_run_progress
    from sb3_driqn.experiments.training import training_logger

    def write(rows):
        lines = ["time/total_timesteps,train/loss", *(f"{step},{loss}" for step, loss in rows)]
        (tmp_path / "progress.csv").write_text("\n".join(lines) + "\n")

    write([(100, 1.0), (200, 2.0), (250, 9.0)])  # first attempt: logged past its checkpoint at 200
    training_logger(tmp_path, 0, None, resumed_from=200).close()
    write([(210, 8.0), (240, 8.0)])  # second attempt: interrupted before the next checkpoint
    training_logger(tmp_path, 0, None, resumed_from=200).close()
    write([(210, 3.0), (300, 4.0)])  # third attempt, to the end

    assert (tmp_path / "progress-until-200.csv").read_text().startswith("time/total_timesteps,train/loss\n100,")
    assert (tmp_path / "progress-until-200.retry1.csv").read_text().endswith("240,8.0\n")  # kept, not read
    log = read_run_progress(tmp_path)
    assert log["time/total_timesteps"].tolist() == [100, 200, 210, 300]
    assert log["train/loss"].tolist() == [1.0, 2.0, 3.0, 4.0]


def test_the_training_environment_is_read_beside_a_model_file(tmp_path):
    from sb3_driqn.experiments.models import model_file, trained_environment

    run = tmp_path / "run"
    (run / "checkpoints" / "checkpoint_100").mkdir(parents=True)
    (run / "run_config.json").write_text(json.dumps({"env_id": "usv_nav/MarineNavNoisy-Level0.2-v0", "env_kwargs": {}}))
    for path in (run / "model.zip", run / "checkpoints" / "checkpoint_100" / "model.zip"):
        assert trained_environment(path) == ("usv_nav/MarineNavNoisy-Level0.2-v0", {}, run / "run_config.json")
    shipped = tmp_path / "models"
    shipped.mkdir()
    entry = {"file": "iqn.zip", "env_id": "usv_nav/MarineNavNoisy-v0", "env_kwargs": {"level": 0.4}}
    (shipped / "models.json").write_text(json.dumps({"models": {"iqn": entry}}))
    assert trained_environment(shipped / "iqn.zip") == ("usv_nav/MarineNavNoisy-v0", {"level": 0.4}, shipped / "models.json")
    assert trained_environment(shipped / "other.zip") is None
    with pytest.raises(FileNotFoundError, match="run directory .* has no model.zip: the run has not finished"):
        model_file(run)
    (run / "model.zip").write_bytes(b"")
    assert model_file(run) == run / "model.zip"


def test_a_study_table_is_rendered_under_its_own_name(tmp_path):
    from sb3_driqn.experiments.presets import RARE_HARD

    runs = tmp_path / "runs"
    for method, seed, sr in (("IQN", 0, 0.5), ("IQN", 1, 0.7), ("DRIQN-auto", 0, 0.6), ("DRIQN-auto", 1, 0.8)):
        summary = {"SR": sr, "CR": 1 - sr, "TR": 0.0, "FCR": 10 * sr, "AT": 30.0, "AE": 40.0}
        heldout = {**summary, "SR_by_condition": {"gaussian": sr, "poisson": sr - 0.2}, "SR_worst": sr - 0.2}
        run_dir = runs / method / RARE_HARD.name / f"seed_{seed}"
        run_dir.mkdir(parents=True)
        (run_dir / "unit.json").write_text(json.dumps({"run_id": f"{method}/{RARE_HARD.name}/seed_{seed}", "config": {}}))
        record = {"method": method, "setting": RARE_HARD.to_json(), "seed": seed}
        record |= {"final": {"greedy": summary, "adaptive": summary}, "heldout": {"greedy": heldout}}
        (run_dir / "result.json").write_text(json.dumps(record))
        (run_dir / "done").write_text("")
    texts = render_tables(["dro-rare-hard"], runs, tmp_path / "tables")
    text = texts["dro-rare-hard"]["text"]
    assert text.startswith("Study dro-rare-hard: DRO study, setting 2") and "Improvement" not in text
    assert {line.split()[0] for line in text.splitlines()[4:8]} == {"IQN", "DRIQN-auto"}
    assert (tmp_path / "tables/dro-rare-hard.md").is_file() and "tab:dro-rare-hard" in texts["dro-rare-hard"]["latex"]
    heldout = render_tables(["dro-rare-hard"], runs, tmp_path / "tables", source="heldout")["dro-rare-hard"]["text"]
    assert "SR poisson" in heldout and (tmp_path / "tables/dro-rare-hard_heldout.tex").is_file()
    rows, _, _ = collect_table(get_table("dro-rare-hard"), load_results(runs), source="heldout")
    assert rows["DRIQN-auto-greedy"]["SR_worst"]["mean"] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="no finished runs for dro-gp0.6; run `sb3-driqn reproduce --study dro-gp0.6`"):
        render_tables(["dro-gp0.6"], runs)


def test_n_envs_1_given_or_not_is_the_same_run_bit_for_bit(tmp_path):
    """``train_and_evaluate(n_envs=1)`` is the run made without ``n_envs`` (as every run before it): DRIQN's
    parameters, both networks, and its evaluation history are equal bit for bit, and the run identity is the same
    (so the runs of before resume)."""
    import torch as th

    th.set_num_threads(1)
    common = dict(total_timesteps=300, overrides=TINY, eval_freq=150, n_eval_scenarios=2, strategies=["greedy"], seed=2)
    without = train_and_evaluate("driqn", tmp_path / "without", **common)
    given = train_and_evaluate("driqn", tmp_path / "given", n_envs=1, **common)
    assert without["n_envs"] == given["n_envs"] == 1 and given["guard"] == without["guard"]
    state = load_model(tmp_path / "given" / "model.zip").policy.state_dict()
    expected = load_model(tmp_path / "without" / "model.zip").policy.state_dict()
    assert state.keys() == expected.keys() and any("target" in name for name in state)
    for name, value in expected.items():
        assert th.equal(state[name], value), name
    with (
        np.load(tmp_path / "given" / "evaluations.npz") as given_arrays,
        np.load(tmp_path / "without" / "evaluations.npz") as arrays,
    ):
        assert given_arrays.files == arrays.files and list(arrays["timesteps"]) == [150, 300]
        for key in arrays.files:
            same_nan = arrays[key].dtype.kind == "f"
            assert np.array_equal(given_arrays[key], arrays[key], equal_nan=same_nan), key
    identities = [json.loads((tmp_path / run / "run_config.json").read_text())["run_identity"] for run in ("given", "without")]
    assert identities[0] == identities[1] and "n_envs" not in identities[0]


def test_a_sweep_unit_of_n_envs_2_trains_two_envs_with_the_gradient_steps_of_one(tmp_path):
    """``reproduce --n-envs 2``'s units: ``execute_run`` trains on two envs, ``gradient_steps`` doubled per round."""
    preset = tiny_preset(n_seeds=1)
    (unit,) = build_units([1], preset, methods=["IQN"], levels=[0.6], n_envs=2)
    assert unit.config["n_envs"] == 2
    summary = run_sweep([unit], execute_run, tmp_path, progress=False)
    assert summary.complete, summary.format()
    run_dir = tmp_path / unit.run_id
    record = load_results(tmp_path)[unit.run_id]
    # rounds of 4 calls (8 steps) end at 104, 112, ..., 400, 2 gradient steps each; one env: 1 at 104, 108, ..., 400
    assert record["n_envs"] == 2 and record["guard"]["gradient_steps"] == 2 * len(range(104, 401, 8)) == 76
    assert abs(record["guard"]["gradient_steps"] - len(range(104, 401, 4))) <= 2, "the ratio of one env, to a round"
    assert json.loads((run_dir / "run_config.json").read_text())["run_identity"]["n_envs"] == 2
    model = load_model(run_dir / "model.zip")
    assert (model.n_envs, model.gradient_steps, model.num_timesteps) == (2, 2, 400)
