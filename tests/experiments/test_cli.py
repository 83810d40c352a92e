"""The sb3-driqn command: each subcommand end to end on tiny budgets, and the one-line errors."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sb3_driqn.cli import main, parse_assignments

TINY = ["learning_starts:100", "buffer_size:2000", "target_update_interval:200"]


@pytest.fixture(scope="module")
def trained_dqn(tmp_path_factory):
    output = tmp_path_factory.mktemp("train") / "dqn"
    arguments = ["train", "--algo", "dqn", "--env", "usv_nav/MarineNavNoisy-v0", "--level", "0.2", "--timesteps", "300"]
    arguments += ["--hyperparams", *TINY, "--eval-freq", "150", "--eval-scenarios", "2", "--output", str(output)]
    assert main([*arguments, "--no-progress"]) == 0
    return output


def test_train_writes_the_run(trained_dqn):
    summary = json.loads((trained_dqn / "train_summary.json").read_text())
    assert summary["env_kwargs"] == {"level": 0.2} and summary["total_timesteps"] == 300
    assert (trained_dqn / "model.zip").is_file() and (trained_dqn / "evaluations.npz").is_file()
    assert set(summary["final"]) == {"greedy"}


def test_train_driqn_w_prints_a_summary_with_the_qp_counts(tmp_path, capsys):
    arguments = ["train", "--algo", "driqn-w", "--env", "usv_nav/MarineNavNoisy-v0", "--timesteps", "200"]
    arguments += ["--eval-freq", "0", "--eval-scenarios", "2", "--hyperparams", *TINY, "--output", str(tmp_path)]
    assert main([*arguments, "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "== DRIQN-W on usv_nav/MarineNavNoisy-v0 (seed 0) ==" in printed and "trained 200 steps" in printed
    assert "QP solver: gradient_steps 25, fallbacks 0, backend exact" in printed  # one step every 4 after step 100
    rows = [line.split()[:2] for line in printed.splitlines()]
    assert ["DRIQN-W", "Greedy"] in rows and ["DRIQN-W", "Adaptive"] in rows, "plain-text table rows"
    from sb3_driqn.experiments.models import load_model

    assert load_model(tmp_path / "model.zip").substitution == "whole_network"


def test_train_driqn_with_inferred_groups_from_the_command_line(tmp_path, capsys):
    from sb3_driqn.common.inferred_groups import InferredGroupReplayBuffer
    from sb3_driqn.experiments.models import load_model

    arguments = ["train", "--algo", "driqn", "--env", "usv_nav/MarineNavNoisy-FourTypes0.5-v0", "--timesteps", "200"]
    arguments += ["--eval-freq", "0", "--eval-scenarios", "2", "--no-progress", "--hyperparams", *TINY, "grouping:{}"]
    # the packaged file's labelled buffer cannot infer groups: a one-line error that names the fix
    assert main([*arguments, "--output", str(tmp_path / "labelled")]) == 2
    assert "replay_buffer_class:InferredGroupReplayBuffer" in capsys.readouterr().err
    arguments += ["replay_buffer_class:InferredGroupReplayBuffer"]
    assert main([*arguments, "--output", str(tmp_path / "inferred")]) == 0
    model = load_model(tmp_path / "inferred" / "model.zip")
    assert model.replay_buffer_class is InferredGroupReplayBuffer
    assert model.replay_buffer_kwargs["reference_key"] == "noise_group", "the labels are kept for diagnostics only"


def test_evaluate_a_model_and_a_planner(trained_dqn, tmp_path, capsys):
    output = tmp_path / "evaluation.json"
    common = ["--env", "usv_nav/MarineNavNoisy-v0", "--level", "0.2", "--eval-scenarios", "2", "--no-progress"]
    assert main(["evaluate", "--model", str(trained_dqn / "model.zip"), *common, "--output", str(output)]) == 0
    printed = capsys.readouterr().out
    assert "DQN on usv_nav/MarineNavNoisy-v0 level=0.2: 2 scenarios, 4 episodes" in printed
    assert any(line.split()[:2] == ["DQN", "Greedy"] for line in printed.splitlines()) and "**" not in printed
    assert "SR worst ↑" in printed and "SR gaussian ↑" in printed
    written = json.loads(output.read_text())["greedy"]
    assert len(written["episodes"]) == 4 and written["noise_groups"] == "all", "every scenario under both conditions"
    assert written["summary"]["SR_worst"] == min(written["summary"]["SR_by_condition"].values())
    assert main(["evaluate", "--planner", "bug", *common, "--noise-groups", "round_robin"]) == 0
    printed = capsys.readouterr().out
    assert "2 scenarios, 2 episodes" in printed and any(line.split()[:2] == ["BA", "-"] for line in printed.splitlines())
    assert main(["evaluate", "--planner", "apf", "--strategy", "adaptive", *common]) == 2
    assert "has no risk-aware action selection" in capsys.readouterr().err


def test_evaluate_runs_torch_on_one_thread_unless_told(monkeypatch, capsys):
    import torch

    threads = []
    monkeypatch.setattr(torch, "set_num_threads", threads.append)
    common = ["--eval-scenarios", "1", "--no-progress", "--level", "0.2"]
    assert main(["evaluate", "--planner", "apf", *common]) == 0
    assert main(["evaluate", "--planner", "apf", *common, "--threads", "2"]) == 0
    assert threads == [1, 2]
    with pytest.raises(SystemExit):
        main(["evaluate", "--planner", "apf", "--threads", "0"])
    assert "'0' must be a positive integer" in capsys.readouterr().err


def test_reproduce_then_table_and_plot(tmp_path, capsys):
    output = tmp_path / "results"
    arguments = ["reproduce", "--table", "1", "--methods", "APF", "BA", "--levels", "0.4", "--eval-scenarios", "3"]
    arguments += ["--output", str(output)]
    assert main([*arguments, "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "Table 1" in printed and "2 finished now" in printed and "| APF |" not in printed, "plain text, not markdown"
    assert {line.split()[0] for line in printed.splitlines() if line.split()[1:2] == ["-"]} >= {"APF", "BA"}
    assert (output / "tables/table1.md").is_file() and (output / "figures/trajectories_gaussian+poisson-0.4.png").is_file()
    # The same command again: nothing is re-run.
    assert main([*arguments, "--no-progress", "--no-figures"]) == 0
    assert "0 finished now, 2 already done" in capsys.readouterr().out

    assert main(["table", str(output), "--table", "1", "2", "--format", "latex"]) == 0
    captured = capsys.readouterr()
    assert r"\begin{tabular}" in captured.out and "table 2: no finished runs" in captured.err
    assert main(["table", str(output), "--table", "1"]) == 0
    printed = capsys.readouterr().out
    assert "| APF |" not in printed and "**" not in printed and printed.count("\nMethod ") == 1, "plain text by default"
    assert main(["plot", str(output), "--output", str(tmp_path / "figures")]) == 0
    assert (tmp_path / "figures/trajectories_gaussian+poisson-0.4.pdf").is_file()


def test_mistakes_give_one_line_errors(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["reproduce", "--preset", "full"])
    assert exit_info.value.code == 2
    assert "invalid choice: 'full' (choose from 'paper', 'quick')" in capsys.readouterr().err

    assert main(["evaluate", "--model", str(tmp_path / "missing.zip")]) == 2
    assert "missing.zip does not exist" in capsys.readouterr().err

    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["reproduce", "--methods", "APF", "--output", str(blocker / "out")]) == 2
    assert "cannot be created" in capsys.readouterr().err
    if os.geteuid() != 0:
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        assert main(["train", "--algo", "dqn", "--output", str(locked)]) == 2
        assert "not a writable directory" in capsys.readouterr().err

    assert main(["train", "--algo", "iqn", "--env", "usv_nav/MarineNav-v9", "--output", str(tmp_path / "x")]) == 2
    assert "is not a registered Gymnasium id; did you mean 'usv_nav/MarineNav-v0'?" in capsys.readouterr().err
    assert main(["train", "--algo", "iqn", "--hyperparams", "learning_starts", "--output", str(tmp_path / "x")]) == 2
    assert "--hyperparams 'learning_starts' must be written key:value" in capsys.readouterr().err
    assert main(["reproduce", "--methods", "PPO", "--output", str(tmp_path / "y")]) == 2
    assert "method='PPO' is not a known method" in capsys.readouterr().err
    assert main(["table", str(tmp_path / "nothing")]) == 2
    assert f"results directory {tmp_path / 'nothing'} does not exist" in capsys.readouterr().err


def test_assignments_are_read_as_yaml():
    assert parse_assignments(["level:0.4", "noise:[gaussian, occlusion]", "name:abc", "flag:true"], "x") == {
        "level": 0.4,
        "noise": ["gaussian", "occlusion"],
        "name": "abc",
        "flag": True,
    }


def test_installed_entry_point_and_module_run():
    executable = Path(sys.executable).with_name("sb3-driqn")
    command = [str(executable)] if executable.exists() else [sys.executable, "-m", "sb3_driqn"]
    result = subprocess.run([*command, "--version"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and result.stdout.startswith("sb3-driqn ")


def test_train_warns_when_no_gradient_step_is_made_and_resume_extends_a_finished_run(tmp_path, capsys):
    arguments = ["train", "--algo", "iqn", "--timesteps", "120", "--eval-freq", "0", "--eval-scenarios", "2"]
    arguments += ["--hyperparams", "buffer_size:1000", "--output", str(tmp_path), "--no-progress"]
    assert main(arguments) == 0
    captured = capsys.readouterr()
    assert "warning: learning_starts=10000: the run ends at 120 steps, so no gradient step will be made" in captured.err
    assert "UserWarning" not in captured.err, "IQN.learn's own warning is not repeated"
    assert "numerical guard: 0 of 0 gradient steps" in captured.out

    assert main(["train", "--resume", str(tmp_path), "--no-progress"]) == 2
    assert "has finished at 120 steps (its model is model.zip); give --timesteps larger than 120" in capsys.readouterr().err
    assert main(["train", "--resume", str(tmp_path), "--timesteps", "200", "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert "extending the finished run in" in captured.out and "from 120 to 200 steps, from its model.zip" in captured.out
    assert "the replay buffer is new (no gradient step before it holds learning_starts=10000" in captured.out
    assert "warning: the new replay buffer is refilled until step 10120: the run ends at 200 steps" in captured.err
    assert "extended the finished run from 120 steps (its model.zip)" in captured.out
    assert json.loads((tmp_path / "train_summary.json").read_text())["total_timesteps"] == 200


def test_evaluate_defaults_to_the_environment_the_model_was_trained_on(trained_dqn, tmp_path, capsys):
    common = ["--eval-scenarios", "1", "--no-progress"]
    assert main(["evaluate", "--model", str(trained_dqn), *common]) == 0  # a run directory: its model.zip
    printed = capsys.readouterr().out
    trained = f"usv_nav/MarineNavNoisy-v0 level=0.2, from {trained_dqn / 'run_config.json'}"
    assert f"environment: the one the model was trained on ({trained})" in printed
    assert "DQN on usv_nav/MarineNavNoisy-v0 level=0.2: 1 scenarios" in printed

    assert main(["evaluate", "--model", str(trained_dqn / "model.zip"), "--noise", "gaussian", *common]) == 0
    printed = capsys.readouterr().out
    assert f"environment: changed by --noise/--level/--env-kwargs; the model was trained on {trained}" in printed
    assert "on usv_nav/MarineNavNoisy-v0 level=0.2, noise=['gaussian']: 1 scenarios" in printed

    assert main(["evaluate", "--model", str(trained_dqn), "--env", "usv_nav/MarineNav-v0", *common]) == 0
    assert f"environment: as given; the model was trained on {trained}" in capsys.readouterr().out

    alone = tmp_path / "alone.zip"
    alone.write_bytes((trained_dqn / "model.zip").read_bytes())
    assert main(["evaluate", "--model", str(alone), *common]) == 0
    printed = capsys.readouterr().out
    assert "environment: the default usv_nav/MarineNavNoisy-v0: nothing beside the model says" in printed
    assert main(["evaluate", "--model", str(tmp_path), *common]) == 2
    assert f"directory {tmp_path} has no model.zip (it is not the directory of a finished run)" in capsys.readouterr().err


def test_reproduce_dry_run_lists_the_study_units_and_their_state(tmp_path, capsys):
    output = tmp_path / "study"
    arguments = ["reproduce", "--study", "dro-rare-hard", "--preset", "paper", "--seeds", "2", "--timesteps", "500000"]
    assert main([*arguments, "--output", str(output), "--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    listed = [line.split()[1] for line in lines[:-1]]
    arms = ("IQN", "DRIQN", "DRIQN-auto", "DRIQN-QP-only", "IQN-balanced")
    assert listed == [f"{m}/rare-hard/seed_{s}" for s in (0, 1) for m in arms]  # seed-major
    assert all(line.split()[0] == "new" for line in lines[:-1]) and '"weights": [0.85, 0.15]' in lines[0]
    assert lines[-1].endswith("10 runs under " + str(output / "runs") + ": 10 new (dry run: nothing was run)")
    assert not output.exists(), "a dry run writes nothing"
    # a run directory made for another configuration is reported as the conflict the sweep would refuse
    (output / "runs/IQN/rare-hard/seed_0").mkdir(parents=True)
    (output / "runs/IQN/rare-hard/seed_0/unit.json").write_text(json.dumps({"run_id": "IQN/rare-hard/seed_0", "config": {}}))
    assert main([*arguments, "--output", str(output), "--dry-run", "--methods", "IQN"]) == 0
    assert capsys.readouterr().out.splitlines()[0].split()[:2] == ["conflict", "IQN/rare-hard/seed_0"]
    assert main(["reproduce", "--study", "dro-gp0.6", "--table", "1", "--dry-run"]) == 2
    assert "give --table or --study, not both" in capsys.readouterr().err
    assert main(["reproduce", "--study", "dro-gp0.6", "--levels", "0.4", "--dry-run"]) == 2
    assert "cannot change the setting of a study" in capsys.readouterr().err
    assert main(["reproduce", "--table", "1", "--methods", "DRIQN-auto", "--dry-run"]) == 2
    assert "no runs: the methods ['DRIQN-auto'] are not in 1" in capsys.readouterr().err


def test_the_stability_screen_refuses_a_heldout_suite(tmp_path, capsys):
    arguments = ["reproduce", "--study", "stability-screen", "--preset", "paper", "--seeds", "3", "--dry-run"]
    assert main([*arguments, "--output", str(tmp_path / "screen")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[:2] == ["new", "IQN-double/gaussian+poisson-0.4/seed_0"] and len(lines) == 12 + 1
    assert main([*arguments, "--heldout-seed", "90210357"]) == 2
    error = capsys.readouterr().err
    assert "study stability-screen evaluates its final models on its own grid (100 scenarios from seed 47110733)" in error
    assert "drop --heldout-seed" in error


def test_train_n_envs_keeps_the_gradient_steps_per_environment_step_and_resume_keeps_the_envs(tmp_path, capsys):
    """``--n-envs 2``: two envs side by side, ``gradient_steps`` doubled per round of ``train_freq`` calls, so the
    run makes the gradient steps of the run of one env; recorded with the run (its identity included), kept by
    ``--resume`` and extended with as many envs; ``--resume --n-envs 3`` is refused."""
    common = ["train", "--algo", "iqn", "--timesteps", "320", "--eval-freq", "160", "--eval-scenarios", "2"]
    common += ["--strategies", "greedy", "--hyperparams", "learning_starts:64", "buffer_size:1000", "--no-progress"]
    assert main([*common, "--output", str(tmp_path / "one")]) == 0
    assert main([*common, "--n-envs", "2", "--output", str(tmp_path / "two")]) == 0
    one = json.loads((tmp_path / "one" / "train_summary.json").read_text())
    two = json.loads((tmp_path / "two" / "train_summary.json").read_text())
    assert (one["n_envs"], two["n_envs"]) == (1, 2)
    assert one["guard"]["gradient_steps"] == two["guard"]["gradient_steps"] == (320 - 64) // 4
    assert (one["hyperparams"]["gradient_steps"], two["hyperparams"]["gradient_steps"]) == ("1", "2")
    config = json.loads((tmp_path / "two" / "run_config.json").read_text())
    assert config["overrides"]["n_envs"] == 2 and config["run_identity"]["n_envs"] == 2
    assert "n_envs" not in json.loads((tmp_path / "one" / "run_config.json").read_text())["run_identity"]
    assert (
        config["run_identity"]["hyperparams_sha256"]
        == json.loads((tmp_path / "one" / "run_config.json").read_text())["run_identity"]["hyperparams_sha256"]
    ), "n_envs is compared on its own, not through the hash"
    capsys.readouterr()

    assert main(["train", "--resume", str(tmp_path / "two"), "--n-envs", "3", "--timesteps", "400", "--no-progress"]) == 2
    assert "differ from it: --n-envs 3 (the run's: 2)" in capsys.readouterr().err
    assert main(["train", "--resume", str(tmp_path / "two"), "--n-envs", "2", "--timesteps", "400", "--no-progress"]) == 0
    extended = json.loads((tmp_path / "two" / "train_summary.json").read_text())
    assert extended["extended_from"] == 320 and extended["n_envs"] == 2
    assert extended["guard"]["gradient_steps"] == 64 + (400 - 320 - 64) // 4  # as one env: after the refill


def test_reproduce_n_envs_gives_units_of_their_own(tmp_path, capsys, monkeypatch):
    """``reproduce --n-envs 2``: the learned units carry ``n_envs`` (a directory of the one-env unit is a
    ``conflict`` in ``--dry-run``), the planners' do not, and the sweep is called with it."""
    from sb3_driqn.cli import CommandError
    from sb3_driqn.experiments import reproduce as reproduce_module
    from sb3_driqn.experiments.presets import build_units, get_preset

    arguments = ["reproduce", "--table", "1", "--methods", "APF", "IQN", "--levels", "0.6", "--preset", "quick"]
    arguments += ["--seeds", "1", "--output", str(tmp_path)]
    (iqn,) = build_units([1], get_preset("quick").with_overrides(n_seeds=1), methods=["IQN"], levels=[0.6])
    run_dir = tmp_path / "runs" / iqn.run_id
    run_dir.mkdir(parents=True)
    (run_dir / "unit.json").write_text(json.dumps(iqn.to_json()))
    capsys.readouterr()
    assert main([*arguments, "--dry-run"]) == 0
    states = {line.split()[1]: line.split()[0] for line in capsys.readouterr().out.splitlines()[:-1]}
    assert states == {iqn.run_id: "unfinished", "APF/gaussian+poisson-0.6/seed_0": "new"}
    assert main([*arguments, "--dry-run", "--n-envs", "2"]) == 0
    states = {line.split()[1]: line.split()[0] for line in capsys.readouterr().out.splitlines()[:-1]}
    assert states == {iqn.run_id: "conflict", "APF/gaussian+poisson-0.6/seed_0": "new"}

    called = {}

    def record(*args, **kwargs):
        called.update(kwargs)
        raise CommandError("stopped here")

    monkeypatch.setattr(reproduce_module, "reproduce", record)
    assert main([*arguments, "--n-envs", "2", "--no-progress"]) == 2
    assert called["n_envs"] == 2
    assert main([*arguments, "--no-progress"]) == 2
    assert called["n_envs"] == 1
