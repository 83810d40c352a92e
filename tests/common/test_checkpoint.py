"""Checkpoint and resume: a run killed with SIGKILL and resumed ends exactly where an uninterrupted run ends.

The recipe below (a tiny IQN or DRIQN on the noisy navigation env, with a NavigationEvalCallback on a 2-scenario
suite) is executed both in a real subprocess, which kills itself with SIGKILL a little after its checkpoint at
``HALF`` steps (after one more evaluation has reached the disk), and in this process for the uninterrupted run.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch as th

from sb3_driqn.common.checkpoint import (
    CheckpointError,
    TrainingCheckpointCallback,
    find_checkpoint,
    list_checkpoints,
    load_checkpoint,
    resume_training,
    save_checkpoint,
)
from sb3_driqn.navigation.callbacks import load_evaluations

TOTAL, HALF, EVAL_FREQ = 320, 160, 40
KILL_AT = HALF + EVAL_FREQ + 4  # one evaluation after the checkpoint is on disk when the process dies

RECIPE = textwrap.dedent(
    f"""
    import gymnasium as gym
    import torch as th
    import usv_nav
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_driqn import DRIQN, IQN
    from sb3_driqn.navigation.callbacks import NavigationEvalCallback

    th.set_num_threads(1)
    TOTAL, HALF, EVAL_FREQ = {TOTAL}, {HALF}, {EVAL_FREQ}
    SMALL = dict(
        policy_kwargs=dict(net_arch=[16]), n_quantiles=4, n_target_quantiles=4, n_policy_quantiles=8, n_cosines=8,
        learning_starts=48, buffer_size=1000, batch_size=8, train_freq=4, target_update_interval=40, seed=3,
    )


    def build_model(algo):
        env = DummyVecEnv([lambda: Monitor(gym.make("usv_nav/MarineNavNoisy-v0", max_episode_steps=30))])
        if algo == "driqn":
            return DRIQN("MlpPolicy", env, **SMALL)  # qp_backend="cvxpy"
        return IQN("MlpPolicy", env, **SMALL)


    def build_eval(log_path):
        return NavigationEvalCallback(
            scenarios=usv_nav.make_eval_suite(2, seed=11), eval_freq=EVAL_FREQ, max_episode_steps=15,
            noise={{"conditions": ["gaussian", "poisson"], "level": 0.6}}, log_path=log_path, verbose=0,
        )
    """
)

CHILD = RECIPE + textwrap.dedent(
    f"""
    import os, signal, sys
    from stable_baselines3.common.callbacks import BaseCallback
    from sb3_driqn.common.checkpoint import TrainingCheckpointCallback


    class KillSelf(BaseCallback):
        def _on_step(self):
            if self.num_timesteps == {KILL_AT}:
                os.kill(os.getpid(), signal.SIGKILL)
            return True


    algo, root = sys.argv[1], sys.argv[2]
    model = build_model(algo)
    evaluation = build_eval(root + "/eval")
    checkpoints = TrainingCheckpointCallback(HALF, root + "/checkpoints")
    model.learn(TOTAL, callback=[evaluation, checkpoints, KillSelf()])
    raise SystemExit("the process should have been killed")
    """
)


def name(num_timesteps: int) -> str:
    return f"checkpoint_{num_timesteps:012d}"


def recipe() -> dict:
    namespace: dict = {}
    exec(RECIPE, namespace)  # noqa: S102 - the same code the child runs
    return namespace


def assert_same_parameters(first, second) -> None:
    first_state, second_state = first.policy.state_dict(), second.policy.state_dict()
    assert first_state.keys() == second_state.keys()
    for name in first_state:
        assert th.equal(first_state[name], second_state[name]), f"{name} differs"
    first_optimizer, second_optimizer = first.policy.optimizer.state_dict(), second.policy.optimizer.state_dict()
    for key, state in first_optimizer["state"].items():
        for name, value in state.items():
            assert th.equal(value, second_optimizer["state"][key][name]), f"optimizer state {key}/{name} differs"


def assert_same_history(first, second) -> None:
    assert first.timesteps == second.timesteps
    first_arrays, second_arrays = first.to_arrays(), second.to_arrays()
    for key, value in first_arrays.items():
        np.testing.assert_array_equal(value, second_arrays[key], err_msg=key)


@pytest.mark.parametrize("algo", ["iqn", "driqn"])
def test_sigkilled_run_resumes_exactly_like_an_uninterrupted_run(tmp_path, algo):
    root = tmp_path / "killed"
    environment = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    child = subprocess.run(
        [sys.executable, "-c", CHILD, algo, str(root)], env=environment, capture_output=True, text=True, timeout=300
    )
    assert child.returncode == -signal.SIGKILL, child.stderr[-3000:]
    # what the dead process left: one complete checkpoint at HALF, and an evaluation made after it
    assert [path.name for path in list_checkpoints(root / "checkpoints")] == [name(HALF)]
    assert find_checkpoint(root / "checkpoints").name == name(HALF)
    on_disk = load_evaluations(root / "eval" / "evaluations.npz")
    assert on_disk.timesteps == list(range(EVAL_FREQ, HALF + EVAL_FREQ + 1, EVAL_FREQ))

    steps = recipe()
    straight = steps["build_model"](algo)
    straight_evaluation = steps["build_eval"](tmp_path / "straight")
    straight.learn(TOTAL, callback=straight_evaluation)

    resumed = resume_training(root / "checkpoints", TOTAL, callback=steps["build_eval"](root / "eval"))
    assert resumed.num_timesteps == straight.num_timesteps == TOTAL
    assert resumed._n_updates == straight._n_updates and resumed._n_calls == straight._n_calls
    assert resumed._episode_num == straight._episode_num
    assert resumed.exploration_rate == straight.exploration_rate
    assert_same_parameters(straight, resumed)  # online and target networks, Adam moments
    np.testing.assert_array_equal(straight.replay_buffer.observations, resumed.replay_buffer.observations)
    if algo == "driqn":
        np.testing.assert_array_equal(straight.replay_buffer.group_ids, resumed.replay_buffer.group_ids)
        assert resumed.n_qp_fallbacks == straight.n_qp_fallbacks

    # evaluation history: every multiple of EVAL_FREQ exactly once, the same values as the uninterrupted run
    history = load_evaluations(root / "eval" / "evaluations.npz")
    assert history.timesteps == list(range(EVAL_FREQ, TOTAL + 1, EVAL_FREQ))
    assert_same_history(load_evaluations(tmp_path / "straight" / "evaluations.npz"), history)
    # the resumed run went on checkpointing into the same directory
    assert find_checkpoint(root / "checkpoints").name == name(TOTAL)


# ----------------------------------------------------------------------------------------------------------------------
# Files, rotation, damage
# ----------------------------------------------------------------------------------------------------------------------


def tiny_cartpole_iqn(n_envs: int = 1, normalize: bool = False, seed: int = 0):
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from sb3_driqn import IQN

    env = make_vec_env("CartPole-v1", n_envs=n_envs, seed=seed)
    if normalize:
        env = VecNormalize(env)
    return IQN(
        "MlpPolicy",
        env,
        learning_starts=30,
        buffer_size=500,
        batch_size=8,
        train_freq=2,
        target_update_interval=20,
        n_quantiles=4,
        n_target_quantiles=4,
        n_policy_quantiles=4,
        n_cosines=4,
        policy_kwargs=dict(net_arch=[8]),
        seed=seed,
    )


class StopAt(Exception):
    pass


def interrupt_at(step: int):
    from stable_baselines3.common.callbacks import BaseCallback

    class Interrupt(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps >= step:
                raise StopAt
            return True

    return Interrupt()


def test_several_envs_with_vec_normalize_resume_exactly(tmp_path):
    straight = tiny_cartpole_iqn(n_envs=2, normalize=True)
    straight.learn(120)
    interrupted = tiny_cartpole_iqn(n_envs=2, normalize=True)
    with pytest.raises(StopAt):
        interrupted.learn(120, callback=[TrainingCheckpointCallback(60, tmp_path), interrupt_at(90)])
    resumed = resume_training(tmp_path, 120)
    assert_same_parameters(straight, resumed)
    np.testing.assert_array_equal(straight.get_env().obs_rms.mean, resumed.get_env().obs_rms.mean)
    np.testing.assert_array_equal(straight.get_env().returns, resumed.get_env().returns)


def test_rotation_pointer_and_manifest(tmp_path):
    model = tiny_cartpole_iqn()
    callback = TrainingCheckpointCallback(20, tmp_path, keep_last=2)
    model.learn(70, callback=callback)
    names = [path.name for path in list_checkpoints(tmp_path)]
    assert names == [name(60), name(70)]  # periodic 20, 40, 60 (two kept) and final 70
    assert (tmp_path / "latest").read_text().strip() == name(70)
    checkpoint = load_checkpoint(tmp_path)
    assert checkpoint.num_timesteps == 70 and checkpoint.manifest["reason"] == "final"
    assert checkpoint.manifest["exact_resume"] and checkpoint.settings["save_freq"] == 20
    assert set(checkpoint.manifest["files"]) == {"model.zip", "replay_buffer.pkl", "env.pkl", "rng.pkl", "state.pkl"}
    assert checkpoint.model.replay_buffer.pos == model.replay_buffer.pos
    # the pointer names a missing directory: the newest complete regular checkpoint is used
    (tmp_path / "latest").write_text(name(999) + "\n")
    assert find_checkpoint(tmp_path).name == name(70)


def test_a_failed_write_keeps_the_previous_checkpoint_and_leftovers_are_cleaned(tmp_path, monkeypatch):
    from sb3_driqn.common import checkpoint as checkpoint_module

    model = tiny_cartpole_iqn()
    model.learn(40)
    first = save_checkpoint(model, tmp_path)
    model.learn(20, reset_num_timesteps=False)
    original = checkpoint_module._write_checkpoint_files

    def dies_half_way(model, directory, *args):
        model.save(directory / "model.zip")
        raise OSError("disk full")

    monkeypatch.setattr(checkpoint_module, "_write_checkpoint_files", dies_half_way)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(model, tmp_path)
    assert list_checkpoints(tmp_path) == [first] and find_checkpoint(tmp_path) == first
    assert not [path for path in tmp_path.iterdir() if path.name.startswith(".incomplete")]

    # a writer killed mid-way leaves a temporary directory: never read, removed by the next save
    leftover = tmp_path / ".incomplete-checkpoint_000000060-999999999"
    leftover.mkdir()
    (leftover / "model.zip").write_bytes(b"partial")
    assert find_checkpoint(tmp_path) == first
    monkeypatch.setattr(checkpoint_module, "_write_checkpoint_files", original)
    second = save_checkpoint(model, tmp_path)
    assert not leftover.exists() and list_checkpoints(tmp_path) == [second]


def test_damaged_or_missing_checkpoints_give_clear_errors(tmp_path):
    model = tiny_cartpole_iqn()
    model.learn(40)
    path = save_checkpoint(model, tmp_path / "run")
    with open(path / "replay_buffer.pkl", "r+b") as handle:  # same size, other bytes
        handle.seek(100)
        handle.write(b"\x00\x01\x02\x03")
    with pytest.raises(CheckpointError, match="does not match its SHA-256"):
        load_checkpoint(path)
    with open(path / "replay_buffer.pkl", "ab") as handle:
        handle.write(b"more")
    with pytest.raises(CheckpointError, match="has .* bytes, the manifest says"):
        load_checkpoint(path, verify=False)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match="no complete checkpoint"):
        load_checkpoint(tmp_path / "empty")
    with pytest.raises(ValueError, match="save_freq=0 must be a positive integer"):
        TrainingCheckpointCallback(0, tmp_path)
    with pytest.raises(ValueError, match="total_timesteps=0 must be a positive integer"):
        resume_training(tmp_path / "run", 0)


def test_no_final_checkpoint_after_a_stop_in_the_middle_of_a_rollout(tmp_path):
    from stable_baselines3.common.callbacks import BaseCallback

    class StopAt35(BaseCallback):
        def _on_step(self) -> bool:
            return self.num_timesteps < 35

    model = tiny_cartpole_iqn()
    model.learn(100, callback=[TrainingCheckpointCallback(20, tmp_path), StopAt35()])
    assert [path.name for path in list_checkpoints(tmp_path)] == [name(20)]


def test_resume_without_the_evaluation_callback_warns_and_a_finished_run_returns_at_once(tmp_path):
    steps = recipe()
    model = steps["build_model"]("iqn")
    evaluation = steps["build_eval"](tmp_path / "eval")
    model.learn(EVAL_FREQ, callback=[evaluation, TrainingCheckpointCallback(EVAL_FREQ, tmp_path / "checkpoints")])
    with pytest.warns(UserWarning, match="no NavigationEvalCallback was given"):
        resumed = resume_training(tmp_path / "checkpoints", EVAL_FREQ)
    assert resumed.num_timesteps == EVAL_FREQ
    checkpoint = load_checkpoint(tmp_path / "checkpoints")
    assert load_evaluations(checkpoint.path / "evaluations.npz").timesteps == [EVAL_FREQ]
    assert checkpoint.manifest["evaluation"]["log_path"] == str(Path(tmp_path / "eval"))


def test_a_new_run_in_the_same_directory_removes_the_stale_checkpoints_of_more_steps(tmp_path):
    tiny_cartpole_iqn().learn(60, callback=TrainingCheckpointCallback(60, tmp_path))
    assert [path.name for path in list_checkpoints(tmp_path)] == [name(60)]
    tiny_cartpole_iqn(seed=1).learn(20, callback=TrainingCheckpointCallback(20, tmp_path))
    assert [path.name for path in list_checkpoints(tmp_path)] == [name(20)]
    assert load_checkpoint(tmp_path).num_timesteps == 20


# ----------------------------------------------------------------------------------------------------------------------
# sb3-driqn train --resume, and sweeps resuming their unfinished runs
# ----------------------------------------------------------------------------------------------------------------------

CLI_TRAIN = [
    "train",
    "--algo",
    "driqn",
    "--timesteps",
    "300",
    "--eval-freq",
    "100",
    "--eval-scenarios",
    "2",
    "--checkpoint-freq",
    "160",  # a multiple of train_freq (4): checkpoints are taken at rollout starts
    "--hyperparams",
    "learning_starts:60",
    "buffer_size:1000",
    "target_update_interval:100",
    "policy_kwargs:{net_arch: [16]}",
    "--no-progress",
]

KILL_AFTER_FIRST_CHECKPOINT = textwrap.dedent(
    """
    import os, signal, sys
    from sb3_driqn.common import checkpoint

    save = checkpoint.TrainingCheckpointCallback.save

    def save_then_die(self, *args, **kwargs):
        save(self, *args, **kwargs)
        os.kill(os.getpid(), signal.SIGKILL)

    checkpoint.TrainingCheckpointCallback.save = save_then_die
    from sb3_driqn.cli import main

    sys.exit(main(sys.argv[1:]))
    """
)


def test_cli_train_killed_then_resumed_gives_the_uninterrupted_model(tmp_path, capsys):
    from sb3_driqn import DRIQN
    from sb3_driqn.cli import main

    killed = tmp_path / "killed"
    environment = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    child = subprocess.run(
        [sys.executable, "-c", KILL_AFTER_FIRST_CHECKPOINT, *CLI_TRAIN, "--output", str(killed)],
        env=environment,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert child.returncode == -signal.SIGKILL, child.stderr[-3000:]
    assert find_checkpoint(killed / "checkpoints").name == name(160) and not (killed / "model.zip").exists()

    assert main(["train", "--resume", str(killed), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "resumed from the checkpoint at 160 steps" in printed
    assert "QP solver: gradient_steps 60, fallbacks 0, backend exact" in printed
    assert "numerical guard: 0 of 60 gradient steps skipped" in printed
    assert main([*CLI_TRAIN, "--output", str(tmp_path / "straight")]) == 0

    resumed, straight = DRIQN.load(killed / "model.zip"), DRIQN.load(tmp_path / "straight" / "model.zip")
    assert_same_parameters(straight, resumed)
    assert_same_history(
        load_evaluations(tmp_path / "straight" / "evaluations.npz"), load_evaluations(killed / "evaluations.npz")
    )
    assert not (killed / "checkpoints").exists()  # a finished run keeps model.zip, not the checkpoint

    assert main(["train", "--resume", str(killed), "--no-progress"]) == 2
    assert "has finished at 300 steps (its model is model.zip); give --timesteps larger than 300" in capsys.readouterr().err


def test_a_sweep_resumes_its_unfinished_training_run_from_the_checkpoint(tmp_path, monkeypatch):
    from sb3_driqn.common import checkpoint as checkpoint_module
    from sb3_driqn.experiments.sweep import SweepUnit, run_sweep, unit_state
    from sb3_driqn.experiments.training import execute_run

    config = {
        "method": "IQN",
        "setting": {"conditions": ["gaussian", "poisson"], "level": 0.6},
        "seed": 0,
        "total_timesteps": 240,
        "eval_freq": 80,
        "n_eval_scenarios": 2,
        "eval_suite_seed": 3,
        "strategies": ["greedy"],
        "hyperparam_overrides": {"learning_starts": 60, "buffer_size": 1000, "policy_kwargs": {"net_arch": [16]}},
        "checkpoint_freq": 120,
    }
    unit = SweepUnit("IQN/gaussian+poisson-0.6/seed_0", config)
    save = checkpoint_module.TrainingCheckpointCallback.save

    def save_then_interrupt(self, *args, **kwargs):
        save(self, *args, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(checkpoint_module.TrainingCheckpointCallback, "save", save_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        run_sweep([unit], execute_run, tmp_path, progress=False)
    run_dir = tmp_path / unit.run_id
    assert unit_state(run_dir) == "unfinished" and find_checkpoint(run_dir / "checkpoints").name == name(120)

    monkeypatch.setattr(checkpoint_module.TrainingCheckpointCallback, "save", save)
    summary = run_sweep([unit], execute_run, tmp_path, progress=False)
    assert [outcome.status for outcome in summary.outcomes] == ["done"]
    assert summary.results()[unit.run_id]["resumed_from"] == 120
    assert load_evaluations(run_dir / "evaluations.npz").timesteps == [80, 160, 240]


SMALL_NET = {"net_arch": [16]}


def test_a_run_of_two_envs_interrupted_mid_episode_resumes_exactly_and_refuses_another_n_envs(tmp_path, monkeypatch):
    """``train_and_evaluate(n_envs=2)`` stopped right after its checkpoint (both navigation episodes in progress)
    and resumed ends with the parameters, buffer and evaluations of the uninterrupted run; a resume with another
    ``n_envs`` is refused in one line before anything is trained."""
    from sb3_driqn import IQN
    from sb3_driqn.common import checkpoint as checkpoint_module
    from sb3_driqn.experiments.training import train_and_evaluate

    th.set_num_threads(1)
    arguments = dict(
        total_timesteps=320,
        overrides={"learning_starts": 64, "buffer_size": 1000, "target_update_interval": 100, "policy_kwargs": SMALL_NET},
        eval_freq=80,
        n_eval_scenarios=2,
        strategies=["greedy"],
        checkpoint_freq=160,
        n_envs=2,
    )
    straight = train_and_evaluate("iqn", tmp_path / "straight", **arguments)
    save = checkpoint_module.TrainingCheckpointCallback.save

    def save_then_interrupt(self, *args, **kwargs):
        save(self, *args, **kwargs)
        episode_steps = [len(rewards) for rewards in self.model.get_env().get_attr("rewards")]  # Monitor's
        assert self.model.num_timesteps == 160 and min(episode_steps) > 0, episode_steps  # mid-episode, both envs
        raise KeyboardInterrupt

    monkeypatch.setattr(checkpoint_module.TrainingCheckpointCallback, "save", save_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        train_and_evaluate("iqn", tmp_path / "killed", **arguments)
    monkeypatch.setattr(checkpoint_module.TrainingCheckpointCallback, "save", save)
    with pytest.raises(ValueError, match=r"^n_envs=3: the checkpoint .* is of a run of n_envs=2 \(its training"):
        train_and_evaluate("iqn", tmp_path / "killed", resume=True, **{**arguments, "n_envs": 3})
    resumed = train_and_evaluate("iqn", tmp_path / "killed", resume=True, **arguments)
    assert resumed["resumed_from"] == 160 and resumed["n_envs"] == straight["n_envs"] == 2
    assert resumed["guard"] == straight["guard"] and straight["guard"]["gradient_steps"] == 64  # (320 - 64) / 4
    assert_same_parameters(IQN.load(tmp_path / "straight" / "model.zip"), IQN.load(tmp_path / "killed" / "model.zip"))
    assert_same_history(
        load_evaluations(tmp_path / "straight" / "evaluations.npz"), load_evaluations(tmp_path / "killed" / "evaluations.npz")
    )
    assert load_evaluations(tmp_path / "killed" / "evaluations.npz").timesteps == [80, 160, 240, 320]
