"""NavigationEvalCallback on tiny training runs: files, logger keys, best model, stopping, corrupt files, resume."""

import csv
import os

import numpy as np
import pytest
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import StopTrainingOnNoModelImprovement, StopTrainingOnRewardThreshold
from stable_baselines3.common.logger import configure
from usv_nav import make_eval_suite
from usv_nav.env import MarineNavEnv

from sb3_driqn.navigation.callbacks import EvaluationFileError, EvaluationHistory, NavigationEvalCallback, load_evaluations

EVAL_STEPS = 25  # short evaluation episodes keep the tests fast


@pytest.fixture(scope="module")
def scenarios():
    return make_eval_suite(2, seed=7)


def tiny_dqn(log_folder, seed=0):
    model = DQN("MlpPolicy", MarineNavEnv(), learning_starts=50, buffer_size=500, policy_kwargs={"net_arch": [16]}, seed=seed)
    model.set_logger(configure(str(log_folder), ["csv"]))
    return model


def read_csv(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def test_tiny_dqn_run_writes_and_logs_every_metric(tmp_path, scenarios):
    model = tiny_dqn(tmp_path / "log")
    callback = NavigationEvalCallback(
        scenarios=scenarios,
        eval_freq=100,
        log_path=tmp_path,
        best_model_save_path=tmp_path,
        max_episode_steps=EVAL_STEPS,
        verbose=0,
    )
    model.learn(300, callback=callback)
    assert callback.strategies == ["greedy"]  # DQN has no CVaR

    history = load_evaluations(tmp_path / "evaluations.npz")
    assert history.timesteps == [100, 200, 300] and history.strategies == ["greedy"]
    assert history.scenario_ids == [scenario.name for scenario in scenarios]
    with np.load(tmp_path / "evaluations.npz") as data:
        assert data["greedy_outcomes"].shape == (3, 2) and data["results"].shape == (3, 2)
        np.testing.assert_array_equal(data["greedy_lengths"] <= EVAL_STEPS, True)

    rows = read_csv(tmp_path / "evaluations.csv")
    assert [row["timesteps"] for row in rows] == ["100", "200", "300"]
    for row, sr in zip(rows, history.metric("greedy", "SR")):
        assert float(row["SR"]) == sr
        assert (row["AT"] == "n/a") == (row["n_success"] == "0")

    progress = read_csv(tmp_path / "log" / "progress.csv")
    logged = [row for row in progress if row.get("eval/greedy/SR")]
    assert len(logged) == 3
    for key in ("eval/greedy/SR", "eval/greedy/CR", "eval/greedy/TR", "eval/greedy/FCR", "eval/greedy/mean_ep_length"):
        assert key in progress[0]
    assert [float(row["eval/greedy/FCR"]) for row in logged] == pytest.approx(list(history.metric("greedy", "FCR")))

    assert (tmp_path / "best_model.zip").is_file() and (tmp_path / "best_model.json").is_file()
    assert (tmp_path / "eval_scenarios.json").is_file()
    best = DQN.load(tmp_path / "best_model.zip")
    assert best.action_space == model.action_space
    assert not [name for name in os.listdir(tmp_path) if ".tmp" in name]


def test_iqn_gets_greedy_and_adaptive_with_noise_and_several_envs(tmp_path, scenarios):
    from sb3_driqn import IQN

    model = IQN("MlpPolicy", MarineNavEnv(), learning_starts=50, buffer_size=500, seed=0)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    callback = NavigationEvalCallback(
        scenarios=scenarios,
        eval_freq=100,
        n_eval_envs=2,
        noise={"conditions": ["gaussian", "poisson"], "level": 0.6},
        log_path=tmp_path,
        max_episode_steps=EVAL_STEPS,
        verbose=0,
    )
    model.learn(100, callback=callback)
    assert callback.strategies == ["greedy", "adaptive"]
    progress = read_csv(tmp_path / "progress.csv")
    assert "eval/adaptive/SR" in progress[0] and "eval/greedy/CR" in progress[0]
    history = load_evaluations(tmp_path / "evaluations.npz")
    with np.load(tmp_path / "evaluations.npz") as data:
        np.testing.assert_array_equal(data["adaptive_noise_groups"], [[0, 1]])
    assert history.strategies == ["greedy", "adaptive"]


def test_batched_periodic_evaluation_gives_the_outcomes_of_one_scenario_at_a_time(tmp_path):
    from sb3_driqn.pretrained import load_pretrained

    suite = make_eval_suite(4, seed=3)
    model = load_pretrained("iqn")  # a trained model: episodes end at different steps
    noise = {"conditions": ["gaussian", "poisson"], "level": 0.6}
    evaluations = {}
    for n_eval_envs in (1, None):
        callback = NavigationEvalCallback(
            scenarios=suite, noise=noise, n_eval_envs=n_eval_envs, max_episode_steps=60, verbose=0
        )
        callback.init_callback(model)
        calls = []
        original = model.predict

        def counting_predict(observation, *args, calls=calls, original=original, **kwargs):
            calls.append(len(observation))
            return original(observation, *args, **kwargs)

        model.predict = counting_predict
        try:
            evaluations[n_eval_envs] = callback.evaluate()
        finally:
            del model.predict
        if n_eval_envs is None:
            assert calls[0] == len(suite), "one predict for every scenario still running"
        else:
            assert set(calls) == {1}
    for strategy in ("greedy", "adaptive"):
        one, batched = evaluations[1][strategy], evaluations[None][strategy]
        assert [e.to_dict() for e in one.episodes] == [e.to_dict() for e in batched.episodes]
    assert len({episode.length for episode in evaluations[1]["greedy"].episodes}) > 1, "episodes of different lengths"
    grid = NavigationEvalCallback(scenarios=suite, noise=noise, noise_groups="all", max_episode_steps=5, verbose=0)
    grid.init_callback(model)
    assert grid.history.scenario_ids == [f"{scenario.name}/{group}" for scenario in suite for group in (0, 1)]
    assert len(grid.evaluate()["greedy"].episodes) == 8


def test_stopping_callbacks(tmp_path, scenarios):
    model = tiny_dqn(tmp_path)
    no_improvement = StopTrainingOnNoModelImprovement(max_no_improvement_evals=1, min_evals=0)
    callback = NavigationEvalCallback(
        scenarios=scenarios,
        eval_freq=100,
        best_metric="TR",
        tie_break_metric=None,
        callback_after_eval=no_improvement,
        max_episode_steps=EVAL_STEPS,
        verbose=0,
    )
    model.learn(1000, callback=callback)
    # an untrained DQN times out everywhere: no improvement after the first evaluation; SB3's callback stops
    # once the count of evaluations without improvement exceeds max_no_improvement_evals = 1, at the third
    assert len(callback.history) == 3 and model.num_timesteps == 300
    assert callback.best_mean_reward == -1.0  # the score of TR = 1.0 (lower is better)

    model = tiny_dqn(tmp_path)
    threshold = StopTrainingOnRewardThreshold(reward_threshold=-2.0)
    callback = NavigationEvalCallback(
        scenarios=scenarios, eval_freq=100, callback_on_new_best=threshold, max_episode_steps=EVAL_STEPS, verbose=0
    )
    model.learn(1000, callback=callback)
    assert model.num_timesteps == 100  # the first best score (SR = 0) already exceeds the threshold


def test_corrupt_file_interrupted_save_and_resume(tmp_path, scenarios, monkeypatch):
    model = tiny_dqn(tmp_path / "log")
    kwargs = {"scenarios": scenarios, "eval_freq": 100, "log_path": tmp_path, "max_episode_steps": EVAL_STEPS, "verbose": 0}
    model.learn(200, callback=NavigationEvalCallback(**kwargs))
    before_npz = (tmp_path / "evaluations.npz").read_bytes()
    before_csv = (tmp_path / "evaluations.csv").read_bytes()

    # an evaluation interrupted while its files are written leaves the previous files whole
    real_replace = os.replace

    def interrupted_replace(source, target):
        if str(target).endswith(("evaluations.npz", "evaluations.csv")):
            raise KeyboardInterrupt
        return real_replace(source, target)

    monkeypatch.setattr(os, "replace", interrupted_replace)
    with pytest.raises(KeyboardInterrupt):
        model.learn(100, callback=NavigationEvalCallback(resume=True, **kwargs), reset_num_timesteps=False)
    monkeypatch.undo()
    assert model.num_timesteps == 300, "the interruption happened while saving the evaluation at 300"
    assert (tmp_path / "evaluations.npz").read_bytes() == before_npz
    assert (tmp_path / "evaluations.csv").read_bytes() == before_csv
    assert not [name for name in os.listdir(tmp_path) if ".tmp" in name]

    # resume appends to the history
    model.num_timesteps = 200
    model.learn(200, callback=NavigationEvalCallback(resume=True, **kwargs), reset_num_timesteps=False)
    assert load_evaluations(tmp_path / "evaluations.npz").timesteps == [100, 200, 300, 400]
    assert len(read_csv(tmp_path / "evaluations.csv")) == 4

    # resuming from an earlier checkpoint drops the later evaluations
    model.num_timesteps = 100
    model.learn(100, callback=NavigationEvalCallback(resume=True, **kwargs), reset_num_timesteps=False)
    assert load_evaluations(tmp_path / "evaluations.npz").timesteps == [100, 200]

    (tmp_path / "evaluations.npz").write_bytes(b"not an npz file")
    with pytest.raises(EvaluationFileError, match="not a readable evaluations file"):
        load_evaluations(tmp_path / "evaluations.npz")
    with pytest.raises(EvaluationFileError):
        model.learn(100, callback=NavigationEvalCallback(resume=True, **kwargs), reset_num_timesteps=False)
    np.savez(tmp_path / "other.npz", timesteps=np.arange(3))
    with pytest.raises(EvaluationFileError, match="missing array"):
        load_evaluations(tmp_path / "other.npz")
    with pytest.raises(FileNotFoundError):
        load_evaluations(tmp_path / "absent.npz")


def test_bad_arguments(scenarios, tmp_path):
    with pytest.raises(ValueError, match="scenarios is empty"):
        NavigationEvalCallback(scenarios=[])
    with pytest.raises(ValueError, match="best_metric"):
        NavigationEvalCallback(scenarios=scenarios, best_metric="reward")
    with pytest.raises(ValueError, match="n_eval_envs"):
        NavigationEvalCallback(scenarios=scenarios, n_eval_envs=0)
    model = tiny_dqn(tmp_path)
    with pytest.raises(ValueError, match="no risk-aware action selection"):
        model.learn(10, callback=NavigationEvalCallback(scenarios=scenarios, strategies=["adaptive"], verbose=0))
    with pytest.raises(ValueError, match="best_strategy"):
        model.learn(10, callback=NavigationEvalCallback(scenarios=scenarios, best_strategy="adaptive", verbose=0))
    with pytest.raises(ValueError, match="strategies is empty"):
        EvaluationHistory([], ["a"])
