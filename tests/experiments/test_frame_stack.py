"""Observation history as a first-class option (issue 34): ``frame_stack`` in the hyperparameters, ``--frame-stack``
in the commands, the units of the sweeps, the environments of every evaluation, the record of a saved model and its
refusal of another history, resuming mid-episode, the groups of the replay buffers, and the sonar reliance under
the same noise."""

from __future__ import annotations

import dataclasses
import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import usv_nav  # noqa: F401
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv
from usv_nav.history import FrameHistory, frame_history_of

from sb3_driqn.cli import main
from sb3_driqn.experiments.models import load_model, make_env_factory, model_frame_stack
from sb3_driqn.experiments.presets import (
    METHODS,
    PERCEPTION_STUDY_METHODS,
    build_units,
    frame_stack_variant,
    get_preset,
    get_table,
)
from sb3_driqn.experiments.protocol import (
    noisy_sonar_blanked_env_factory,
    reevaluate_sonar_under_noise,
    sonar_reliance_under_noise,
    sonar_under_noise_of,
)
from sb3_driqn.experiments.rundir import HELDOUT_SONAR_NOISE_FILE
from sb3_driqn.experiments.sweep import run_sweep
from sb3_driqn.experiments.training import execute_run, train_and_evaluate
from sb3_driqn.hyperparams import load_hyperparams, model_arguments
from sb3_driqn.iqn.iqn import read_model_data
from sb3_driqn.navigation.evaluation import evaluate_navigation
from sb3_driqn.navigation.suites import evaluation_suite

ENV_ID = "usv_nav/MarineNavNoisy-v0"
TINY = {"learning_starts": 100, "buffer_size": 2_000, "target_update_interval": 200}


# -- the hyperparameter ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("algo", ["dqn", "iqn", "driqn"])
def test_frame_stack_is_read_and_tells_the_navigation_extractor_its_frames(algo):
    entry = load_hyperparams(algo, ENV_ID)
    plain = model_arguments(entry)
    assert plain.frame_stack == 1 and "frame_stack" not in plain.kwargs
    stacked = model_arguments({**entry, "frame_stack": 4})
    assert stacked.frame_stack == 4 and "frame_stack" not in stacked.kwargs
    assert stacked.kwargs["policy_kwargs"]["features_extractor_kwargs"] == {"n_frames": 4}
    # the rest of the policy's arguments is the entry's
    assert {key: value for key, value in stacked.kwargs["policy_kwargs"].items() if key != "features_extractor_kwargs"} == {
        key: value for key, value in plain.kwargs["policy_kwargs"].items()
    }
    # an MLP over the whole stacked vector needs nothing
    cartpole = model_arguments(load_hyperparams(algo, "CartPole-v1"), {"frame_stack": 4})
    assert cartpole.frame_stack == 4 and "features_extractor_kwargs" not in cartpole.kwargs["policy_kwargs"]


@pytest.mark.parametrize("value", [0, -1, 2.5, "x", True])
def test_bad_frame_stack_values_are_refused_in_one_line(value):
    with pytest.raises(ValueError, match=r"hyperparameter frame_stack=.* must be a positive integer"):
        model_arguments(load_hyperparams("iqn", ENV_ID), {"frame_stack": value})


def test_n_frames_that_contradict_frame_stack_are_refused():
    entry = {**load_hyperparams("iqn", ENV_ID), "frame_stack": 4}
    with pytest.raises(ValueError, match="n_frames=2 contradicts frame_stack=4"):
        model_arguments(entry, {"policy_kwargs": {"features_extractor_kwargs": {"n_frames": 2}}})


@pytest.mark.parametrize("command", ["train", "evaluate", "reproduce"])
@pytest.mark.parametrize("value", ["0", "-1", "2.5", "x"])
def test_bad_frame_stack_arguments_end_with_one_line(command, value, capsys):
    arguments = {"train": ["--algo", "iqn"], "evaluate": ["--planner", "apf"], "reproduce": ["--dry-run"]}[command]
    with pytest.raises(SystemExit) as exit_info:
        main([command, *arguments, "--frame-stack", value])
    assert exit_info.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert "argument --frame-stack" in error and ("must be a positive integer" in error or "is not a number" in error), error


def test_cli_refusals_name_the_problem(tmp_path, capsys):
    assert main(["evaluate", "--planner", "apf", "--frame-stack", "4"]) == 2
    assert "a planner reads the current observation only" in capsys.readouterr().err
    assert main(["train", "--resume", str(tmp_path), "--frame-stack", "4"]) == 2
    assert "--frame-stack cannot change a resumed run" in capsys.readouterr().err
    arguments = ["train", "--algo", "iqn", "--frame-stack", "4", "--hyperparams", "frame_stack:2", "--output", str(tmp_path)]
    assert main(arguments) == 2
    assert "--frame-stack 4 contradicts --hyperparams frame_stack:2" in capsys.readouterr().err


# -- the units of the sweeps -----------------------------------------------------------------------------------------


def test_methods_with_a_history_are_units_of_their_own_and_the_others_keep_their_config():
    preset = get_preset("paper").with_overrides(n_seeds=1, n_heldout_scenarios=100)
    units = {unit.run_id: unit for unit in build_units(["perception-gp0.6"], preset)}
    assert get_table("perception-gp0.6").methods == PERCEPTION_STUDY_METHODS == ("IQN", "IQN-k4", "DQN-k4")
    plain, stacked = units["IQN/gaussian+poisson-0.6/seed_0"], units["IQN-k4/gaussian+poisson-0.6/seed_0"]
    assert "frame_stack" not in plain.config, "units of one frame are those of the runs made so far"
    assert stacked.config["frame_stack"] == 4 and stacked.config["algo"] == "iqn"
    assert {key: value for key, value in stacked.config.items() if key not in ("frame_stack", "method")} == {
        key: value for key, value in plain.config.items() if key != "method"
    }
    assert units["DQN-k4/gaussian+poisson-0.6/seed_0"].config["strategies"] == ["greedy"]
    assert get_table("perception-four0.5").settings[0].conditions == ("gaussian", "poisson", "salt_and_pepper", "occlusion")


def test_reproduce_frame_stack_maps_the_learned_methods_to_their_registered_variants():
    preset = get_preset("quick").with_overrides(n_seeds=1)
    methods = {unit.config["method"] for unit in build_units([1], preset, frame_stack=4)}
    assert methods == {"APF", "BA", "DQN-k4", "IQN-k4", "DRIQN-k4"}
    only = build_units([1], preset, methods=["IQN"], frame_stack=4, levels=[0.6])
    assert [unit.run_id for unit in only] == ["IQN-k4/gaussian+poisson-0.6/seed_0"] and only[0].config["frame_stack"] == 4
    assert get_table(1).with_frame_stack(4).stem == "table1-k4" and get_table(1).with_frame_stack(1) is get_table(1)
    assert frame_stack_variant("APF", 4) == "APF" and frame_stack_variant("IQN-k4", 4) == "IQN-k4"
    message = r"frame_stack=8: method 'DQN' has no registered 8-frame variant \(DQN-k8\); the methods with a history"
    with pytest.raises(ValueError, match=message):
        build_units([1], preset, frame_stack=8)
    with pytest.raises(ValueError, match="method 'DRIQN-W' has no registered 4-frame variant"):
        build_units([3], preset, frame_stack=4)
    with pytest.raises(ValueError, match="a planner reads the current observation"):
        dataclasses.replace(METHODS["APF"], frame_stack=4)


# -- a model saved with k frames --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def stacked_run(tmp_path_factory):
    """A DQN-k4 unit run by the sweep (execute_run), with a held-out grid of 2 scenarios."""
    preset = get_preset("quick").with_overrides(
        n_seeds=1, total_timesteps=300, eval_freq=150, n_eval_scenarios=2, n_heldout_scenarios=2
    )
    preset = dataclasses.replace(preset, hyperparam_overrides={"dqn": dict(TINY)})
    (unit,) = build_units(["perception-gp0.6"], preset, methods=["DQN-k4"])
    runs = tmp_path_factory.mktemp("sweep") / "runs"
    summary = run_sweep([unit], execute_run, runs, progress=False)
    assert summary.complete, summary.format()
    return runs, runs / unit.run_id, unit


def test_a_unit_with_a_history_trains_on_it_and_records_it(stacked_run):
    _, run_dir, _ = stacked_run
    result = json.loads((run_dir / "result.json").read_text())
    assert result["method"] == "DQN-k4" and result["frame_stack"] == 4
    assert json.loads((run_dir / "run_config.json").read_text())["frame_stack"] == 4
    data = read_model_data(run_dir / "model.zip")
    assert data["frame_stack"] == 4 and model_frame_stack(data) == 4
    assert data["policy_kwargs"]["features_extractor_kwargs"] == {"n_frames": 4}
    assert model_frame_stack(read_model_data(run_dir / "best_model.zip")) == 4
    # the evaluations were made with the history: they exist, for every file of the protocol
    for name in ("final_evaluation.json", "heldout_evaluation.json", "heldout_sonar_reliance.json", HELDOUT_SONAR_NOISE_FILE):
        assert (run_dir / name).is_file(), name
    assert set(result["heldout_sonar_noise"]["greedy"]["SR_drop_by_condition"]) == {"gaussian", "poisson"}


def test_a_saved_model_loads_with_its_history_and_refuses_another(stacked_run):
    _, run_dir, _ = stacked_run
    path = run_dir / "model.zip"
    model = load_model(path)
    assert model.frame_stack == 4 and model.observation_space.shape == (104,)
    assert model.q_net.features_extractor.n_frames == 4
    with_history = Monitor(make_env_factory(ENV_ID, {"level": 0.6}, 4)())
    assert frame_history_of(with_history) == 4
    reloaded = load_model(path, env=with_history)
    observation, _ = with_history.reset(seed=0)
    np.testing.assert_array_equal(model.predict(observation, deterministic=True)[0], reloaded.predict(observation)[0])
    message = r"model .*model.zip was trained on a history of 4 frames \(frame_stack=4\) but the environment gives 1"
    with pytest.raises(ValueError, match=message):
        load_model(path, env=gym.make(ENV_ID))
    with pytest.raises(ValueError, match=message.replace("gives 1", "gives 2")):
        load_model(path, env=make_env_factory(ENV_ID, None, 2)())
    with pytest.raises(ValueError, match="trained on a history of 4 frames"):
        load_model(path, frame_stack=1)
    with pytest.raises(ValueError, match=r"the policy was trained on a history of 4 frames .* gives 1 frame\(s\)"):
        evaluate_navigation(model, evaluation_suite(1, seed=0), noise="gaussian")


def test_the_trajectory_comparison_rebuilds_a_models_history(stacked_run):
    """compare_trajectories (the docs' figures) runs a 4-frame model with its history, beside a planner on one frame,
    on the same noise: its path is the one evaluate_navigation gives with an explicit FrameHistory."""
    from usv_nav.planners import APFPlanner

    from sb3_driqn.experiments.plots import compare_trajectories
    from sb3_driqn.navigation.evaluation import make_evaluation_env

    _, run_dir, _ = stacked_run
    model = load_model(run_dir / "model.zip")
    scenario = evaluation_suite(1, seed=0)[0]
    noise = {"conditions": ["gaussian"], "level": 0.6}
    _, evaluations = compare_trajectories({"k4": model, "APF": APFPlanner()}, scenario, noise=noise, seed=3)
    direct = evaluate_navigation(
        model,
        [scenario],
        seed=3,
        return_trajectories=True,
        env_factory=lambda: FrameHistory(make_evaluation_env(None, noise), 4),
    )
    np.testing.assert_array_equal(evaluations["k4"].episodes[0].trajectory, direct.episodes[0].trajectory)
    assert evaluations["APF"].episodes[0].trajectory.shape[1] == 2


def test_evaluate_model_rebuilds_the_history_and_refuses_another(stacked_run, tmp_path, capsys):
    _, run_dir, _ = stacked_run
    output = tmp_path / "evaluation.json"
    assert main(["evaluate", "--model", str(run_dir), "--eval-scenarios", "1", "--output", str(output), "--no-progress"]) == 0
    assert json.loads(output.read_text())["greedy"]["summary"]["n_episodes"] == 2  # 1 scenario x 2 conditions
    capsys.readouterr()
    assert main(["evaluate", "--model", str(run_dir), "--frame-stack", "1", "--eval-scenarios", "1"]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "was trained on a history of 4 frames (frame_stack=4)" in error[0], error


def test_the_sonar_reliance_under_noise_is_recomputed_for_a_finished_run(stacked_run, capsys):
    runs, run_dir, unit = stacked_run
    result = json.loads((run_dir / "result.json").read_text())
    original = result["heldout_sonar_noise"]
    # a run of an earlier version: no file, no entry; the recomputation is evaluation only and gives the same numbers
    (run_dir / HELDOUT_SONAR_NOISE_FILE).unlink()
    del result["heldout_sonar_noise"]
    (run_dir / "result.json").write_text(json.dumps(result))
    marker = json.loads((run_dir / "done").read_text())
    marker["result_keys"] = [key for key in marker["result_keys"] if key != "heldout_sonar_noise"]
    (run_dir / "done").write_text(json.dumps(marker))
    written = reevaluate_sonar_under_noise(runs)
    assert sorted(path.name for path in written) == sorted([HELDOUT_SONAR_NOISE_FILE, "result.json"])
    assert json.loads((run_dir / "result.json").read_text())["heldout_sonar_noise"] == original
    assert reevaluate_sonar_under_noise(runs) == [], "resumable: nothing left to do"
    assert sonar_under_noise_of(run_dir, unit.config, json.loads((run_dir / "result.json").read_text())) == []
    # the command line of the recomputation
    from sb3_driqn.experiments.report import main as report_main

    (run_dir / HELDOUT_SONAR_NOISE_FILE).unlink()
    assert report_main(["sonar-under-noise", str(runs)]) == 0
    assert "1 files written" in capsys.readouterr().out and (run_dir / HELDOUT_SONAR_NOISE_FILE).is_file()
    assert json.loads((run_dir / "result.json").read_text())["heldout_sonar_noise"] == original


# -- resuming mid-episode: the history is part of the checkpoint ------------------------------------------------------


def test_a_run_resumed_mid_episode_from_a_checkpoint_continues_its_history_exactly(tmp_path):
    from sb3_driqn import IQN
    from sb3_driqn.common.checkpoint import TrainingCheckpointCallback, load_checkpoint, resume_training

    def build():
        env = DummyVecEnv([lambda: Monitor(FrameHistory(gym.make(ENV_ID, max_episode_steps=30), 4))])
        small = dict(n_quantiles=4, n_target_quantiles=4, n_policy_quantiles=8, n_cosines=8, batch_size=8)
        policy_kwargs = dict(net_arch=[16], features_extractor_kwargs=dict(n_frames=4))
        return IQN("NavigationPolicy", env, learning_starts=40, policy_kwargs=policy_kwargs, seed=5, **small)

    th.set_num_threads(1)
    uninterrupted = build()
    uninterrupted.learn(200, callback=TrainingCheckpointCallback(112, tmp_path, save_on_training_end=False))
    checkpoint = load_checkpoint(tmp_path)
    history = checkpoint.model.env.envs[0].env  # Monitor(FrameHistory(...))
    assert isinstance(history, FrameHistory) and checkpoint.num_timesteps == 112
    assert np.any(history._frames[0] != 0), "the checkpoint is in the middle of an episode, with a full history"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # no evaluation callback to continue: said, and fine here
        resumed = resume_training(tmp_path, 200, device="cpu", keep_checkpointing=False)
    assert resumed.num_timesteps == 200
    for name, value in uninterrupted.policy.state_dict().items():
        assert th.equal(value, resumed.policy.state_dict()[name]), name
    np.testing.assert_array_equal(uninterrupted.replay_buffer.observations, resumed.replay_buffer.observations)


# -- the groups of the replay buffers ---------------------------------------------------------------------------------


class _LabelRecorder(gym.Wrapper):
    """Records ``info["noise_group"]`` of every step (what the episode's noise is, whatever the history)."""

    def __init__(self, env):
        super().__init__(env)
        self.labels: list[int] = []

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        self.labels.append(int(info["noise_group"]))
        return observation, reward, terminated, truncated, info


@pytest.mark.parametrize("algo", ["dqn", "iqn", "driqn"])
def test_labelled_groups_are_the_episodes_whatever_the_history(algo):
    from stable_baselines3 import DQN

    from sb3_driqn import DRIQN, IQN
    from sb3_driqn.common.buffers import GroupedReplayBuffer

    recorder = _LabelRecorder(FrameHistory(gym.make(ENV_ID, max_episode_steps=20), 4))
    env = DummyVecEnv([lambda: recorder])
    common = dict(learning_starts=10_000, buffer_size=500, seed=2)
    if algo == "driqn":
        model = DRIQN("NavigationPolicy", env, **common)
    else:  # the grouped buffer (labels from info) under DQN and IQN, as a hyperparameter file can ask
        model = {"dqn": DQN, "iqn": IQN}[algo]("MlpPolicy", env, replay_buffer_class=GroupedReplayBuffer, **common)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # no gradient step: the buffer alone is tested
        model.learn(150)
    stored = model.replay_buffer.group_ids[: model.replay_buffer.pos, 0]
    assert stored.tolist() == recorder.labels and set(recorder.labels) == {0, 1}


def test_inferred_groups_read_the_newest_frame_and_driqn_says_how_many_there_are():
    from sb3_driqn import DRIQN
    from sb3_driqn.common.grouping import EpisodeGrouper
    from sb3_driqn.common.inferred_groups import InferredGroupReplayBuffer, observation_frames

    env = FrameHistory(gym.make(ENV_ID, max_episode_steps=12), 4)
    base_space = env.env.observation_space
    stacked = InferredGroupReplayBuffer(200, env.observation_space, env.action_space, n_frames=4, grouping=EpisodeGrouper())
    single = InferredGroupReplayBuffer(200, base_space, env.action_space, grouping=EpisodeGrouper())
    for episode in range(3):
        observation, _ = env.reset(seed=episode)
        done = False
        while not done:
            next_observation, reward, terminated, truncated, info = env.step(episode % 9)
            done = terminated or truncated
            infos = [{**info, "TimeLimit.truncated": truncated and not terminated}]
            arguments = (np.array([reward]), np.array([done]), infos)
            stacked.add(observation[None], next_observation[None], np.array([[episode % 9]]), *arguments)
            single.add(observation[None, -26:], next_observation[None, -26:], np.array([[episode % 9]]), *arguments)
            observation = next_observation
    assert stacked.n_finished_episodes == 3 and set(stacked._episode_signatures) == set(single._episode_signatures)
    for serial, signature in stacked._episode_signatures.items():
        np.testing.assert_array_equal(signature, single._episode_signatures[serial])
    assert observation_frames(env) == 4 and observation_frames(gym.make(ENV_ID)) == 1
    model = DRIQN(
        "NavigationPolicy",
        DummyVecEnv([lambda: env]),
        grouping={},
        policy_kwargs=dict(features_extractor_kwargs=dict(n_frames=4)),
        learning_starts=10_000,
        buffer_size=100,
    )
    assert model.replay_buffer.n_frames == 4 and model.replay_buffer_kwargs["n_frames"] == 4
    with pytest.raises(ValueError, match="n_frames=3 must be a positive integer that divides the observation's 104"):
        InferredGroupReplayBuffer(10, env.observation_space, env.action_space, n_frames=3, grouping=EpisodeGrouper())


def test_iqn_tells_the_navigation_extractor_the_environments_frames():
    """Plain Python, no hyperparameter file: IQN (and DRIQN) on a FrameHistory environment read k from it."""
    from sb3_driqn import IQN

    model = IQN("NavigationPolicy", FrameHistory(gym.make(ENV_ID), 4), learning_starts=10)
    assert model.policy.quantile_net.features_extractor.n_frames == 4
    assert model.policy_kwargs == {"features_extractor_kwargs": {"n_frames": 4}}, "saved with the model: it loads so"
    plain = IQN("NavigationPolicy", gym.make(ENV_ID), learning_starts=10)
    assert plain.policy.quantile_net.features_extractor.n_frames == 1 and plain.policy_kwargs == {}
    mlp = IQN("MlpPolicy", FrameHistory(gym.make(ENV_ID), 4), learning_starts=10)
    assert mlp.policy_kwargs == {}, "an MLP over the stacked vector needs nothing"


# -- sonar reliance under the same noise ------------------------------------------------------------------------------


def test_the_blanked_environment_is_the_grids_episode_with_a_blank_sonar():
    noisy = make_env_factory(ENV_ID, {"level": 0.6}, 3)()
    blanked = noisy_sonar_blanked_env_factory(ENV_ID, {"level": 0.6}, 3)()
    scenario = evaluation_suite(1, seed=4)[0]
    for group in (0, 1):
        options = {"scenario": scenario, "noise_group": group}
        (first, info), (other, other_info) = noisy.reset(seed=9, options=options), blanked.reset(seed=9, options=options)
        assert info["noise_condition"] == other_info["noise_condition"]
        for action in (4, 2, 6):
            first, *_ = noisy.step(action)
            other, *_ = blanked.step(action)
        frames, blanked_frames = first.reshape(3, 26), other.reshape(3, 26)
        np.testing.assert_array_equal(blanked_frames[:, 4:], 0.0)  # every frame's sonar, "no reflection"
        np.testing.assert_array_equal(blanked_frames[:, :4], frames[:, :4])  # velocity and goal: the same noise
        assert np.any(frames[:, 4:] != 0.0)


def test_reliance_under_noise_is_the_drop_per_condition_and_the_smallest():
    def summary(by_condition):
        values = list(by_condition.values())
        worst = min(by_condition, key=by_condition.get)
        return {
            "summary": {
                "SR": float(np.mean(values)),
                "n_episodes": 20,
                "SR_by_condition": by_condition,
                "SR_worst": by_condition[worst],
            }
        }

    reliance = sonar_reliance_under_noise(
        summary({"gaussian": 0.9, "poisson": 0.8}), summary({"gaussian": 0.5, "poisson": 0.7}), {"SR_drop": 0.05}
    )
    assert reliance["SR_drop_by_condition"] == pytest.approx({"gaussian": 0.4, "poisson": 0.1})
    assert reliance["SR_drop_worst"] == pytest.approx(0.1) and reliance["worst_condition"] == "poisson"
    assert reliance["SR_drop"] == pytest.approx(0.25) and reliance["SR_drop_clean_vs_blanked"] == 0.05
    assert (reliance["SR_worst"], reliance["SR_worst_blanked"]) == (0.8, 0.5)
    with pytest.raises(ValueError, match="not the same grid"):
        sonar_reliance_under_noise(summary({"gaussian": 0.9}), summary({"gaussian": 0.5, "poisson": 0.7}))


def test_a_fresh_training_run_with_a_history_and_a_held_out_grid(tmp_path):
    """train_and_evaluate on IQN, k = 4: every evaluation of the protocol runs, with the sonar under noise."""
    record = train_and_evaluate(
        "iqn",
        tmp_path,
        env_kwargs={"level": 0.6},
        total_timesteps=200,
        overrides={**TINY, "frame_stack": 4},
        eval_freq=100,
        n_eval_scenarios=2,
        n_heldout_scenarios=2,
        strategies=["greedy", "adaptive"],
    )
    assert record["frame_stack"] == 4 and set(record["heldout_sonar_noise"]) == {"greedy", "adaptive"}
    model = load_model(tmp_path / "model.zip")
    assert model.sonar_slice == slice(78 + 4, 104), "the adaptive strategy reads the newest frame's sonar"


def test_a_planners_held_out_evaluation_has_the_reliance_under_noise(tmp_path):
    from sb3_driqn.experiments.protocol import evaluate_planner

    record = evaluate_planner("apf", tmp_path, env_kwargs={"level": 0.6}, n_eval_scenarios=1, n_heldout_scenarios=2)
    reliance = record["heldout_sonar_noise"]["none"]
    assert set(reliance["SR_blanked_by_condition"]) == {"gaussian", "poisson"}
    assert reliance["SR_by_condition"] == record["heldout"]["none"]["SR_by_condition"]
    assert reliance["SR_drop_clean_vs_blanked"] == record["heldout_sonar"]["none"]["SR_drop"]
    blanked = json.loads((tmp_path / HELDOUT_SONAR_NOISE_FILE).read_text())["greedy"]
    assert blanked["noise_groups"] == "all" and blanked["summary"]["n_episodes"] == 4


def test_cli_train_with_a_history_is_extended_with_the_same_history(tmp_path, capsys):
    tiny = ["learning_starts:100", "buffer_size:2000", "target_update_interval:200"]
    arguments = ["train", "--algo", "iqn", "--frame-stack", "4", "--timesteps", "200", "--eval-freq", "100"]
    arguments += ["--eval-scenarios", "1", "--strategies", "greedy", "--hyperparams", *tiny, "--output", str(tmp_path)]
    assert main([*arguments, "--no-progress"]) == 0
    assert json.loads((tmp_path / "run_config.json").read_text())["overrides"]["frame_stack"] == 4
    assert main(["train", "--resume", str(tmp_path), "--timesteps", "300", "--no-progress"]) == 0
    summary = json.loads((tmp_path / "train_summary.json").read_text())
    assert summary["extended_from"] == 200 and summary["frame_stack"] == 4
    assert model_frame_stack(read_model_data(tmp_path / "model.zip")) == 4


def test_each_of_several_training_envs_keeps_its_own_history(tmp_path):
    """``frame_stack: 2`` with ``n_envs: 2``: every env is wrapped in its own history (the newest frame of a stored
    observation is the older frame of its next observation, in the same env; an episode after a reset starts with
    the zero padding), and a run of ``train_and_evaluate`` records both."""
    from sb3_driqn.experiments.models import build_model_from_arguments, make_training_env

    arguments = model_arguments(
        load_hyperparams("iqn", ENV_ID),
        {"frame_stack": 2, "n_envs": 2, "learning_starts": 60, "buffer_size": 1000, "policy_kwargs": {"net_arch": [16]}},
    )
    env = make_training_env(make_env_factory(ENV_ID, {"max_episode_steps": 30}, arguments.frame_stack), arguments.n_envs)
    model, _ = build_model_from_arguments("iqn", env, arguments, ENV_ID, seed=1)
    assert model.n_envs == 2 and model.policy.quantile_net.features_extractor.n_frames == 2
    model.learn(200)
    buffer = model.replay_buffer
    rows, width = buffer.pos, buffer.observations.shape[-1] // 2
    observations, next_observations = buffer.observations[:rows], buffer.next_observations[:rows]
    np.testing.assert_array_equal(next_observations[:, :, :width], observations[:, :, width:])
    assert not np.array_equal(observations[:, 0], observations[:, 1]), "the two envs run episodes of their own"
    dones = buffer.dones[: rows - 1].astype(bool)
    assert dones.any(), "no episode ended"
    assert np.all(observations[1:][dones][:, :width] == 0), "an episode after a reset starts with the padding"

    record = train_and_evaluate(
        "iqn", tmp_path, total_timesteps=160, overrides={"frame_stack": 2, "learning_starts": 60, "buffer_size": 1000},
        eval_freq=0, n_eval_scenarios=2, strategies=["greedy"], checkpoint_freq=0, n_envs=2,
    )  # fmt: skip
    assert (record["frame_stack"], record["n_envs"]) == (2, 2)
    assert model_frame_stack(load_model(tmp_path / "model.zip")) == 2
