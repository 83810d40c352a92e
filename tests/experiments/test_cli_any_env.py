"""The command line on any Gymnasium environment (issue 38): --gym-packages and module:EnvId ids, SB3's own
evaluation (mean and std of the return) during and after training off the navigation task, evaluate --model on such
a run, and the outputs that misled: one-line usage errors, --cvar rows, the resumed run's summary, progress.csv
beside TensorBoard, label-free DRIQN groups from the command line."""

from __future__ import annotations

import csv
import json
import textwrap

import numpy as np
import pytest

from sb3_driqn.cli import main

ENV_MODULE = textwrap.dedent(
    '''
    """A tiny task of a user's own: walk right to the goal in a few steps."""
    import gymnasium as gym
    import numpy as np
    from gymnasium import spaces


    class Reach(gym.Env):
        observation_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        action_space = spaces.Discrete(2)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.position, self.steps = 0, 0
            return self._observation(), {}

        def _observation(self):
            return np.array([self.position / 5, self.steps / 20], dtype=np.float32)

        def step(self, action):
            self.position += 1 if action == 1 else -1
            self.steps += 1
            terminated = self.position >= 5
            return self._observation(), 1.0 if terminated else -0.1, terminated, self.steps >= 20, {}


    gym.register("ReachH38-v0", entry_point=Reach)
    '''
)
ENTRY = "{policy: MlpPolicy, learning_starts: 50, buffer_size: 1000, train_freq: 16, gradient_steps: 2, batch_size: 16}"
SMALL_IQN = ["policy_kwargs:{net_arch: [16]}", "n_quantiles:4", "n_target_quantiles:4", "n_policy_quantiles:4", "n_cosines:8"]


@pytest.fixture()
def user_env(tmp_path, monkeypatch):
    """A package ``reach_h38`` registering ``ReachH38-v0`` and a hyperparameter file with its entry."""
    (tmp_path / "reach_h38.py").write_text(ENV_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    hyperparams = tmp_path / "reach.yml"
    hyperparams.write_text(f"ReachH38-v0: {ENTRY}\n")
    return hyperparams


def train_reach(output, hyperparams, *extra):
    arguments = ["train", "--algo", "iqn", "--timesteps", "400", "--eval-freq", "200", "--eval-scenarios", "3"]
    arguments += ["--hyperparams-file", str(hyperparams), "--checkpoint-freq", "0", "--no-progress", "--output", str(output)]
    return main([*arguments, "--hyperparams", *SMALL_IQN, *extra])


@pytest.mark.parametrize("how", ["gym-packages", "module:EnvId"])
def test_a_users_own_env_trains_with_sb3s_evaluation_and_evaluates(user_env, tmp_path, capsys, how):
    env = (
        ["--env", "ReachH38-v0", "--gym-packages", "reach_h38"]
        if how == "gym-packages"
        else ["--env", "reach_h38:ReachH38-v0"]
    )
    run = tmp_path / "run"
    assert train_reach(run, user_env, *env) == 0
    printed = capsys.readouterr().out
    assert "final evaluation (greedy episodes, SB3's evaluate_policy)" in printed and "mean return" in printed
    config = json.loads((run / "run_config.json").read_text())
    assert config["strategies"] == ["greedy"], "no adaptive strategy (they read the simulator's sonar)"
    assert config["n_eval_scenarios"] is None and config["n_eval_episodes"] == 3
    assert config["gym_packages"] == (["reach_h38"] if how == "gym-packages" else [])
    with np.load(run / "evaluations.npz") as arrays:  # EvalCallback's layout
        assert list(arrays["timesteps"]) == [200, 400]
        assert arrays["results"].shape == arrays["ep_lengths"].shape == (2, 3)
        assert list(arrays["strategies"]) == ["greedy"]
    with open(run / "evaluations.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert [row["timestep"] for row in rows] == ["200", "400"] and {"mean_reward", "std_reward"} <= set(rows[0])
    final = json.loads((run / "final_evaluation.json").read_text())
    assert set(final) == {"greedy"} and len(final["greedy"]["episodes"]) == 3
    summary = json.loads((run / "train_summary.json").read_text())
    assert summary["evaluation"] == "return" and set(summary["final"]["greedy"]) >= {"mean_reward", "std_reward"}

    assert main(["evaluate", "--model", str(run), "--eval-scenarios", "2", *env[2:]]) == 0
    printed = capsys.readouterr().out
    assert "IQN-greedy" in printed and "2 episodes" in printed

    # extending the finished run continues its evaluations and imports the recorded packages again
    assert main(["train", "--resume", str(run), "--timesteps", "600", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "trained 200 steps (steps 400 to 600)" in printed, "the segment's steps over the segment's time"
    with np.load(run / "evaluations.npz") as arrays:
        assert list(arrays["timesteps"]) == [200, 400, 600]


def test_a_package_that_does_not_import_and_an_unknown_module_are_one_line_errors(tmp_path, capsys):
    assert (
        main(
            ["train", "--algo", "iqn", "--env", "CartPole-v1", "--gym-packages", "no_such_pkg_h38", "--output", str(tmp_path)]
        )
        == 2
    )
    assert "--gym-packages no_such_pkg_h38: cannot be imported" in capsys.readouterr().err
    assert main(["train", "--algo", "iqn", "--env", "no_such_pkg_h38:Foo-v0", "--output", str(tmp_path)]) == 2
    assert "env='no_such_pkg_h38:Foo-v0': module no_such_pkg_h38: cannot be imported" in capsys.readouterr().err


def test_adaptive_strategies_and_planners_are_refused_off_the_navigation_task(tmp_path, capsys):
    arguments = ["train", "--algo", "iqn", "--env", "CartPole-v1", "--strategies", "adaptive", "--output", str(tmp_path)]
    assert main(arguments) == 2
    assert "need the navigation simulator's sonar" in capsys.readouterr().err
    assert main(["evaluate", "--planner", "apf", "--env", "CartPole-v1"]) == 2
    assert "the planners steer the navigation simulator" in capsys.readouterr().err


def test_tensorboard_log_keeps_progress_csv(tmp_path):
    arguments = ["train", "--algo", "iqn", "--env", "CartPole-v1", "--timesteps", "300", "--eval-freq", "0"]
    arguments += ["--tensorboard-log", str(tmp_path / "tb"), "--output", str(tmp_path / "run"), "--no-progress"]
    arguments += ["--hyperparams", "learning_starts:100", "train_freq:50", "gradient_steps:1", *SMALL_IQN]
    assert main(arguments) == 0
    assert (tmp_path / "run" / "progress.csv").stat().st_size > 0
    runs = list((tmp_path / "tb").iterdir())
    assert [run.name for run in runs] == ["IQN_1"] and any(path.name.startswith("events.out") for path in runs[0].iterdir())
    # evaluate --model on a CartPole run: the mean return (it was "episode of scenario eval_14 terminated with outcome
    # 'running'" before)
    assert main(["evaluate", "--model", str(tmp_path / "run"), "--eval-scenarios", "2", "--no-progress"]) == 0


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["train", "--algo", "bogus"], "sb3-driqn train: error: argument --algo: invalid choice: 'bogus'"),
        (["evaluate"], "sb3-driqn evaluate: error: one of the arguments --model --planner --pretrained is required"),
        (["train", "--algo", "driqn", "--grouping", "kmeans"], "sb3-driqn train: error: argument --grouping: 'kmeans'"),
        (["nope"], "sb3-driqn: error: argument COMMAND: invalid choice: 'nope'"),
    ],
)
def test_usage_errors_are_one_line_with_a_hint(capsys, arguments, message):
    with pytest.raises(SystemExit) as raised:
        main(arguments)
    assert raised.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(message), err
    assert err.rstrip().endswith(
        f"(see {' '.join(['sb3-driqn', *arguments[:1]]) if arguments[0] != 'nope' else 'sb3-driqn'} --help)"
    )


def test_cvar_rows_are_labelled_by_their_level_and_refused_with_a_strategy(capsys):
    assert main(["evaluate", "--pretrained", "iqn", "--cvar", "0.3", "--eval-scenarios", "1", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    rows = [line.split()[:3] for line in printed.splitlines()]
    assert ["IQN", "CVaR", "0.3"] in rows and "Greedy" not in printed and "Adaptive" not in printed
    assert main(["evaluate", "--pretrained", "iqn", "--cvar", "0.3", "--strategy", "adaptive"]) == 2
    assert "give --cvar or --strategy, not both" in capsys.readouterr().err


def test_driqn_grouping_auto_from_the_command_line(tmp_path, capsys):
    from sb3_driqn.common.inferred_groups import InferredGroupReplayBuffer
    from sb3_driqn.experiments.models import load_model

    arguments = ["train", "--algo", "driqn", "--env", "usv_nav/MarineNavNoisy-FourTypes0.5-v0", "--timesteps", "200"]
    arguments += ["--eval-freq", "0", "--eval-scenarios", "1", "--no-progress", "--checkpoint-freq", "0"]
    arguments += ["--hyperparams", "learning_starts:100", "buffer_size:2000", "--grouping", "auto"]
    assert main([*arguments, "--grouping-kwargs", "min_episodes:4", "--output", str(tmp_path / "auto")]) == 0
    model = load_model(tmp_path / "auto" / "model.zip")
    assert model.replay_buffer_class is InferredGroupReplayBuffer
    assert model.replay_buffer_kwargs["grouping"].n_groups is None and model.replay_buffer_kwargs["grouping"].min_episodes == 4
    config = json.loads((tmp_path / "auto" / "run_config.json").read_text())
    assert config["overrides"]["grouping"] == {"min_episodes": 4} and config["overrides"]["replay_buffer_class"] is None
    assert main([*arguments[:-2], "--grouping", "3", "--output", str(tmp_path / "three")]) == 0
    assert load_model(tmp_path / "three" / "model.zip").replay_buffer_kwargs["grouping"].n_groups == 3
    capsys.readouterr()
    assert main(["train", "--algo", "iqn", "--grouping", "auto", "--output", str(tmp_path / "iqn")]) == 2
    assert "--grouping is an argument of DRIQN" in capsys.readouterr().err


def test_a_checkpointed_run_off_the_navigation_task_resumes_its_evaluation_history(user_env, tmp_path, capsys):
    run = tmp_path / "run"
    env = ["--env", "reach_h38:ReachH38-v0"]
    arguments = ["train", "--algo", "iqn", "--timesteps", "400", "--eval-freq", "200", "--eval-scenarios", "2", *env]
    arguments += ["--hyperparams-file", str(user_env), "--checkpoint-freq", "200", "--keep-checkpoints", "--no-progress"]
    assert main([*arguments, "--output", str(run), "--hyperparams", *SMALL_IQN]) == 0
    assert main(["train", "--resume", str(run), "--timesteps", "600", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "resuming" in printed and "trained 200 steps (steps 400 to 600)" in printed
    with np.load(run / "evaluations.npz") as arrays:
        assert list(arrays["timesteps"]) == [200, 400, 600] and arrays["results"].shape == (3, 2)


def test_the_return_evaluation_with_three_training_envs_keeps_its_grid(user_env, tmp_path):
    """Three envs add 3 steps a call, so ``num_timesteps`` skips most multiples of ``--eval-freq 200``: the return
    evaluation runs when the count passes one (at 201, 402), not only at the multiples of 600 it lands on."""
    run = tmp_path / "run"
    assert train_reach(run, user_env, "--env", "reach_h38:ReachH38-v0", "--n-envs", "3") == 0
    with np.load(run / "evaluations.npz") as arrays:
        assert list(arrays["timesteps"]) == [201, 402]
    assert json.loads((run / "train_summary.json").read_text())["n_envs"] == 3


def test_n_envs_in_the_yaml_entry_trains_that_many_envs_and_is_kept_by_resume(user_env, tmp_path, capsys):
    """rl-zoo's ``n_envs: 2`` in the user's YAML entry: two training envs, the entry's ``gradient_steps: 2`` doubled
    per round of ``train_freq`` calls; recorded in the run's identity, and ``--resume --n-envs 1`` is refused."""
    from sb3_driqn.experiments.models import load_model

    entry = ENTRY.replace("{policy: MlpPolicy,", "{policy: MlpPolicy, n_envs: 2,")
    user_env.write_text(f"ReachH38-v0: {entry}\n")
    run = tmp_path / "run"
    env = ["--env", "reach_h38:ReachH38-v0"]
    arguments = ["train", "--algo", "iqn", "--timesteps", "400", "--eval-freq", "0", "--eval-scenarios", "2", *env]
    arguments += ["--hyperparams-file", str(user_env), "--checkpoint-freq", "200", "--no-progress", "--output", str(run)]
    assert main([*arguments, "--hyperparams", *SMALL_IQN]) == 0
    summary = json.loads((run / "train_summary.json").read_text())
    assert summary["n_envs"] == 2 and summary["hyperparams"]["gradient_steps"] == "4"
    assert json.loads((run / "run_config.json").read_text())["run_identity"]["n_envs"] == 2
    model = load_model(run / "model.zip")
    assert (model.n_envs, model.gradient_steps) == (2, 4)
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--n-envs", "1", "--timesteps", "600", "--no-progress"]) == 2
    assert "--n-envs 1 (the run's: 2)" in capsys.readouterr().err
