"""Every row of ``docs/errors.md``: a bad input and the exact error the user gets.

``BAD_INPUTS`` is the single source of the table: ``python tests/test_bad_inputs.py`` writes ``docs/errors.md``
from it, ``test_bad_input`` checks that each input really gives that exception with that message, and
``test_the_doc_is_the_table`` that the doc is exactly what the list renders, so doc and code cannot drift.
Messages are compared whole, with the temporary folder written ``<tmp>``.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
DOC = REPO_ROOT / "docs" / "errors.md"
FIXTURE_RUN = REPO_ROOT / "tests" / "fixtures" / "run-before-issue32"
NAVIGATION_ID = "usv_nav/MarineNavNoisy-v0"


@dataclass(frozen=True)
class BadInput:
    """One row: where, what the user wrote, the exception (or CLI exit status) and its exact message."""

    area: str
    given: str
    error: str
    message: str
    trigger: Callable[[Path], Any]


class CommandFailed(Exception):
    """What a failed ``sb3-driqn`` command shows: the exit status and the last line it printed on stderr."""


def cli(*argv: str) -> Callable[[Path], Any]:
    """A trigger running ``sb3-driqn <argv>`` (``{tmp}`` replaced by the temporary folder)."""

    def run(tmp: Path) -> None:
        from sb3_driqn.cli import main

        arguments = [argument.replace("{tmp}", str(tmp)) for argument in argv]
        stderr = io.StringIO()
        with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
            try:
                status = main(arguments)
            except SystemExit as exit_:  # argparse
                status = exit_.code
        if status != 0:
            lines = stderr.getvalue().strip().splitlines()
            raise CommandFailed(f"exit status {status}", lines[-1] if lines else "")

    return run


# -- inputs that need files ---------------------------------------------------------------------------------------------


def write(tmp: Path, name: str, text: str) -> Path:
    path = tmp / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def saved_model(tmp: Path, algo: str) -> Path:
    """A tiny saved model of ``algo`` ("iqn", "driqn", "ppo") on CartPole."""
    path = tmp / f"{algo}.zip"
    if algo == "ppo":
        from stable_baselines3 import PPO

        PPO("MlpPolicy", "CartPole-v1", n_steps=64, batch_size=64, policy_kwargs=dict(net_arch=[4])).save(path)
    else:
        from sb3_driqn import DRIQN, IQN

        (DRIQN if algo == "driqn" else IQN)("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=[4])).save(path)
    return path


def truncated_model(tmp: Path) -> Path:
    data = saved_model(tmp, "iqn").read_bytes()
    path = tmp / "truncated.zip"
    path.write_bytes(data[: len(data) // 2])
    return path


def navigation_env():
    import gymnasium as gym

    return gym.make(NAVIGATION_ID)


def make_env(**kwargs: Any) -> Callable[[Path], Any]:
    def run(tmp: Path) -> Any:
        from usv_nav import MarineNavEnv

        return MarineNavEnv(**kwargs)

    return run


def make_noisy(**kwargs: Any) -> Callable[[Path], Any]:
    def run(tmp: Path) -> Any:
        from usv_nav.noise import make_noisy_env

        return make_noisy_env(**kwargs)

    return run


def make_condition(condition: str, **kwargs: Any) -> Callable[[Path], Any]:
    def run(tmp: Path) -> Any:
        from usv_nav import MarineNavEnv
        from usv_nav.noise import NOISE_CONDITIONS

        return NOISE_CONDITIONS[condition](MarineNavEnv(), **kwargs)

    return run


def make_algorithm(algo: str, **kwargs: Any) -> Callable[[Path], Any]:
    def run(tmp: Path) -> Any:
        from sb3_driqn import DRIQN, IQN

        return (DRIQN if algo == "DRIQN" else IQN)("MlpPolicy", navigation_env(), **kwargs)

    return run


def step_with(action: Any) -> Callable[[Path], Any]:
    def run(tmp: Path) -> Any:
        from usv_nav import MarineNavEnv

        env = MarineNavEnv()
        env.reset(seed=0)
        return env.step(action)

    return run


def reset_noisy_with(options: dict) -> Callable[[Path], Any]:
    def run(tmp: Path) -> Any:
        env = navigation_env()
        return env.reset(seed=0, options=options)

    return run


def predict_with(**kwargs: Any) -> Callable[[Path], Any]:
    def run(tmp: Path) -> Any:
        from sb3_driqn import IQN

        env = navigation_env()
        model = IQN("MlpPolicy", env, policy_kwargs=dict(net_arch=[4]))
        return model.predict(env.observation_space.sample(), **kwargs)

    return run


def load_scenarios_from(name: str, text: str | bytes | None) -> Callable[[Path], Any]:
    def run(tmp: Path) -> Any:
        import usv_nav

        path = tmp / name
        if isinstance(text, bytes):
            path.write_bytes(text)
        elif text is not None:
            path.write_text(text)
        return usv_nav.load_scenarios(path)

    return run


def load_model_with(loader: str, make_file: Callable[[Path], Path]) -> Callable[[Path], Any]:
    def run(tmp: Path) -> Any:
        from sb3_driqn import DRIQN, IQN

        return {"IQN": IQN, "DRIQN": DRIQN}[loader].load(make_file(tmp))

    return run


def resume_from(make_dir: Callable[[Path], Path]) -> Callable[[Path], Any]:
    def run(tmp: Path) -> Any:
        from sb3_driqn.common.checkpoint import resume_training

        return resume_training(make_dir(tmp), 100)

    return run


def train_with(**kwargs: Any) -> Callable[[Path], Any]:
    def run(tmp: Path) -> Any:
        from sb3_driqn.experiments.training import train_and_evaluate

        return train_and_evaluate("iqn", tmp / "out", **kwargs)

    return run


def empty_dir(tmp: Path) -> Path:
    path = tmp / "run"
    path.mkdir()
    return path


def damaged_checkpoint(tmp: Path) -> Path:
    from sb3_driqn import IQN
    from sb3_driqn.common.checkpoint import save_checkpoint

    model = IQN("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=[4]), buffer_size=100)
    path = save_checkpoint(model, tmp / "checkpoints")
    with open(path / "model.zip", "r+b") as handle:
        handle.seek(10)
        handle.write(b"XXXX")
    return path


def learn_with_nan_rewards(tmp: Path) -> Any:
    """IQN on CartPole whose every reward is NaN: each gradient step is skipped (the guard warns once)."""
    import gymnasium as gym

    from sb3_driqn import IQN

    class NanReward(gym.RewardWrapper):
        def reward(self, reward: float) -> float:
            return float("nan")

    model = IQN(
        "MlpPolicy",
        NanReward(gym.make("CartPole-v1")),
        learning_starts=16,
        batch_size=8,
        buffer_size=100,
        train_freq=4,
        policy_kwargs=dict(net_arch=[4]),
        max_consecutive_nonfinite=None,
        seed=0,
    )
    return model.learn(40)


def copy_of_fixture_run(trigger: Callable[[Path], Any]) -> Callable[[Path], Any]:
    """``run/``: a copy of ``tests/fixtures/run-before-issue32`` (DRIQN on the USV, seed 3, level 0.4)."""

    def run(tmp: Path) -> Any:
        shutil.copytree(FIXTURE_RUN, tmp / "run")
        return trigger(tmp)

    return run


def finished_run(trigger: Callable[[Path], Any], overrides: dict[str, Any] | None = None) -> Callable[[Path], Any]:
    """``run/``: the run_config.json and a model.zip (its data entry only) of a run that finished at 200 steps
    (with these hyperparameter ``overrides`` recorded)."""

    def run(tmp: Path) -> Any:
        import zipfile

        config = {"algo": "iqn", "env_id": "usv_nav/MarineNavNoisy-v0", "total_timesteps": 200, "checkpoint_freq": 0}
        if overrides is not None:
            config["overrides"] = overrides
        write(tmp, "run/run_config.json", json.dumps(config))
        with zipfile.ZipFile(tmp / "run" / "model.zip", "w") as archive:
            archive.writestr("data", json.dumps({"num_timesteps": 200}))
        return trigger(tmp)

    return run


def with_files(files: dict[str, str], trigger: Callable[[Path], Any]) -> Callable[[Path], Any]:
    def run(tmp: Path) -> Any:
        for name, text in files.items():
            write(tmp, name, text)
        return trigger(tmp)

    return run


def with_model(algo: str, trigger: Callable[[Path], Any]) -> Callable[[Path], Any]:
    def run(tmp: Path) -> Any:
        saved_model(tmp, algo)
        return trigger(tmp)

    return run


def with_truncated_model(trigger: Callable[[Path], Any]) -> Callable[[Path], Any]:
    def run(tmp: Path) -> Any:
        truncated_model(tmp)
        return trigger(tmp)

    return run


TRAIN = ("train", "--algo", "iqn", "--output", "{tmp}/out", "--no-progress")
KNOWN_CONDITIONS = (
    "['dead_sector', 'gaussian', 'none', 'occlusion', 'persistent_occlusion', 'poisson', 'poisson_shot', "
    "'salt_and_pepper', 'salt_and_pepper_burst', 'sonar_blanked']"
)

BAD_INPUTS: list[BadInput] = [
    # -- environment ---------------------------------------------------------------------------------------------------
    BadInput(
        "environment",
        "`MarineNavEnv(num_obstacles=-1)`",
        "ValueError",
        "num_obstacles=-1 must be an integer >= 0",
        make_env(num_obstacles=-1),
    ),
    BadInput(
        "environment",
        "`MarineNavEnv(sonar_range=float('nan'))`",
        "ValueError",
        "sonar_range=nan must be finite",
        make_env(sonar_range=float("nan")),
    ),
    BadInput(
        "environment",
        "`MarineNavEnv(max_episode_steps=0)`",
        "ValueError",
        "max_episode_steps=0 must be an integer >= 1",
        make_env(max_episode_steps=0),
    ),
    BadInput(
        "environment",
        "`MarineNavEnv(accelerations=[1e-311, -1.0])` (a negligible maximum)",
        "ValueError",
        "accelerations=[1e-311, -1.0]: the largest magnitude divided by the maximum (an action's energy) overflows; "
        "use a maximum that is not negligibly small",
        make_env(accelerations=[1e-311, -1.0]),
    ),
    BadInput(
        "environment",
        "`sb3-driqn train --algo iqn --env-kwargs num_obstacle:3` (a typo)",
        "exit status 2",
        "sb3-driqn train: error: env_kwargs {'num_obstacle': 3} are not accepted by usv_nav/MarineNavNoisy-v0: "
        "MarineNavEnv.__init__() got an unexpected keyword argument 'num_obstacle'",
        cli(*TRAIN, "--env-kwargs", "num_obstacle:3", "--timesteps", "10"),
    ),
    BadInput(
        "environment",
        "`env.step(9)` (9 actions: 0..8)",
        "ValueError",
        "action=9 is not in the action space: use an integer in [0, 8]",
        step_with(9),
    ),
    BadInput(
        "environment",
        "`env.reset(options={'scenario': {'start': [0, 0]}})`",
        "ScenarioError (a ValueError)",
        "reset(options={'scenario': ...}): missing field 'goal'",
        lambda tmp: make_env()(tmp).reset(options={"scenario": {"start": [0, 0]}}),
    ),
    BadInput(
        "environment",
        "`env.reset(options={'scenario': s})` with a core of circulation `1e300`",
        "ScenarioError (a ValueError)",
        "reset(options={'scenario': ...}): field 'cores[0]'.gamma must be at most 1e+06 in magnitude, got 1e+300",
        lambda tmp: make_env()(tmp).reset(
            options={
                "scenario": {
                    "start": [5, 5],
                    "goal": [45, 45],
                    "cores": [{"x": 20, "y": 20, "clockwise": True, "gamma": 1e300}],
                    "obstacles": [],
                    "initial_heading": 0.0,
                    "initial_speed": 1.0,
                }
            }
        ),
    ),
    # -- noise ---------------------------------------------------------------------------------------------------------
    BadInput(
        "noise",
        "`make_noisy_env(noise=['fog'])` (or `--noise fog`)",
        "ValueError",
        f"unknown noise condition 'fog'; the known conditions are {KNOWN_CONDITIONS} "
        "(add one with usv_nav.noise.register_noise_condition)",
        make_noisy(noise=["fog"]),
    ),
    BadInput(
        "noise",
        "`make_noisy_env(level=-0.5)`",
        "ValueError",
        "level=-0.5 for noise condition 'gaussian' must be a finite number >= 0 (the noise variance, e.g. 0.6, 0.4 or 0.2)",
        make_noisy(level=-0.5),
    ),
    BadInput(
        "noise",
        "`gym.make('usv_nav/MarineNavNoisy-v0', level='high')`",
        "ValueError",
        "level='high' for noise condition 'gaussian' must be a number (the noise variance, e.g. 0.6, 0.4 or 0.2)",
        lambda tmp: __import__("gymnasium").make(NAVIGATION_ID, level="high"),
    ),
    BadInput(
        "noise",
        "`make_noisy_env(weights=[1.0])` (two conditions)",
        "ValueError",
        "weights=[1.0] has 1 entries but there are 2 conditions ['gaussian', 'poisson']; give one weight per condition "
        "(or None for uniform)",
        make_noisy(weights=[1.0]),
    ),
    BadInput(
        "noise",
        "`make_noisy_env(channels=['lidar'])`",
        "ValueError",
        "unknown channel(s) ['lidar'] in channels=['lidar']; the channels are ['goal', 'sonar', 'velocity']",
        make_noisy(channels=["lidar"]),
    ),
    BadInput(
        "noise",
        "`make_noisy_env(noise=[])`",
        "ValueError",
        f"the list of noise conditions is empty; give at least one of {KNOWN_CONDITIONS} (['none'] for a noise-free episode)",
        make_noisy(noise=[]),
    ),
    BadInput(
        "noise",
        "`env.reset(options={'noise_group': 5})` (two conditions)",
        "ValueError",
        "options['noise_group']=5 is out of range; it must be in [0, 1], the index of one of ['gaussian', 'poisson']",
        reset_noisy_with({"noise_group": 5}),
    ),
    BadInput(
        "noise",
        "`make_noisy_env(noise=['salt_and_pepper_burst'], level=0.95)`",
        "ValueError",
        "level=0.95 for noise condition 'salt_and_pepper_burst' must be at most 0.888889 with burst_length=8 (the "
        "long-run share of steps in a burst; each burst is followed by at least one clean step)",
        make_noisy(noise=["salt_and_pepper_burst"], level=0.95),
    ),
    BadInput(
        "noise",
        "`SaltAndPepperBurstNoise(MarineNavEnv(), burst_length=0.5)`",
        "ValueError",
        "burst_length=0.5 for noise condition 'salt_and_pepper_burst' must be a finite number >= 1 (the mean number of "
        "steps of a burst)",
        make_condition("salt_and_pepper_burst", burst_length=0.5),
    ),
    BadInput(
        "noise",
        "`PersistentOcclusionNoise(MarineNavEnv(), duration=0)`",
        "ValueError",
        "duration=0 for noise condition 'persistent_occlusion' must be an integer >= 1 (the number of consecutive steps "
        "an occlusion lasts)",
        make_condition("persistent_occlusion", duration=0),
    ),
    # -- algorithm arguments -------------------------------------------------------------------------------------------
    BadInput(
        "algorithm",
        "`IQN('MlpPolicy', env, n_quantiles=0)`",
        "ValueError",
        "n_quantiles=0 must be a positive integer",
        make_algorithm("IQN", n_quantiles=0),
    ),
    BadInput(
        "algorithm",
        "`IQN('MlpPolicy', 'Pendulum-v1')` (continuous actions)",
        "ValueError",
        "IQN needs a Discrete action space (one quantile head per action); the environment has Box(-2.0, 2.0, (1,), float32)",
        lambda tmp: __import__("sb3_driqn").IQN("MlpPolicy", "Pendulum-v1"),
    ),
    BadInput(
        "algorithm",
        "`IQN('MlpPolicy', env, learning_rate='fast')`",
        "ValueError",
        "learning_rate='fast' must be a number >= 0 or a schedule (a function of the progress remaining, 1 -> 0)",
        make_algorithm("IQN", learning_rate="fast"),
    ),
    BadInput(
        "algorithm",
        "`IQN('MlpPolicy', env, gamma=1.5)`",
        "ValueError",
        "gamma=1.5 must be in [0, 1]",
        make_algorithm("IQN", gamma=1.5),
    ),
    BadInput(
        "algorithm",
        "`DRIQN('MlpPolicy', env, max_consecutive_nonfinite=0)`",
        "ValueError",
        "max_consecutive_nonfinite=0 must be a positive integer (consecutive skipped gradient steps before training "
        "stops) or None (never stop)",
        make_algorithm("DRIQN", max_consecutive_nonfinite=0),
    ),
    BadInput(
        "algorithm",
        "`IQN('MlpPolicy', env, huber_kappa=-1)`",
        "ValueError",
        "huber_kappa=-1 must be >= 0 (0: plain quantile regression loss)",
        make_algorithm("IQN", huber_kappa=-1),
    ),
    BadInput(
        "algorithm",
        "`IQN('MlpPolicy', env, strategy='cautious')`",
        "ValueError",
        "strategy='cautious' is not a risk strategy; allowed: 'greedy', 'adaptive', 'adaptive_robust'",
        make_algorithm("IQN", strategy="cautious"),
    ),
    BadInput(
        "algorithm",
        "`model.predict(observation, cvar=1.5)`",
        "ValueError",
        "cvar=1.5 is not a CVaR level; allowed: values in (0, 1] (1 = risk-neutral)",
        predict_with(cvar=1.5),
    ),
    BadInput(
        "algorithm",
        "`DRIQN('MlpPolicy', env, substitution='everything')`",
        "ValueError",
        "substitution='everything' is not supported; choose one of ('output_layer', 'whole_network', 'none')",
        make_algorithm("DRIQN", substitution="everything"),
    ),
    BadInput(
        "algorithm",
        "`DRIQN('MlpPolicy', env, qp_backend='gurobi')`",
        "ValueError",
        "qp_backend='gurobi' is not supported; choose one of ('cvxpy', 'clarabel', 'exact')",
        make_algorithm("DRIQN", qp_backend="gurobi"),
    ),
    BadInput(
        "algorithm",
        "`DRIQN('MlpPolicy', env, buffer_size=1000, group_batch_size=5000)`",
        "ValueError",
        "group_batch_size=5000 is larger than the replay buffer (buffer_size=1000): every group's mini-batch would "
        "repeat transitions; lower group_batch_size or raise buffer_size",
        make_algorithm("DRIQN", buffer_size=1000, group_batch_size=5000),
    ),
    BadInput(
        "algorithm",
        "`DRIQN('MlpPolicy', env, group_weights='sagawa')`",
        "ValueError",
        "group_weights='sagawa' is not supported; choose one of ('qp', 'online') (the QP's weights, or Sagawa et al.'s "
        "online group DRO weights)",
        make_algorithm("DRIQN", group_weights="sagawa"),
    ),
    BadInput(
        "algorithm",
        "`DRIQN('MlpPolicy', env, group_weights='online', group_weights_step_size=0)`",
        "ValueError",
        "group_weights_step_size=0 must be a finite number > 0 (eta_q of the online group weights; Sagawa et al.'s "
        "default 0.01)",
        make_algorithm("DRIQN", group_weights="online", group_weights_step_size=0),
    ),
    BadInput(
        "algorithm",
        "`DRIQN('MlpPolicy', env, group_weights_step_size=0.1)` (without `group_weights='online'`)",
        "ValueError",
        "group_weights_step_size=0.1 is used only by group_weights='online' (here group_weights='qp', whose weights "
        "come from the QP); drop it or set group_weights='online'",
        make_algorithm("DRIQN", group_weights_step_size=0.1),
    ),
    BadInput(
        "algorithm",
        "`DRIQN('MlpPolicy', env, group_weights='online', substitution='whole_network')`",
        "ValueError",
        "substitution='whole_network' contradicts group_weights='online' (no QP, no substitution: every parameter "
        "follows the gradient of sum_g q_g L_g); leave substitution at its default 'output_layer' or use "
        "group_weights='qp'",
        make_algorithm("DRIQN", group_weights="online", substitution="whole_network"),
    ),
    BadInput(
        "algorithm",
        "`IQN('MlpPolicy', env, train_freq=0)` (or `--hyperparams train_freq:0`)",
        "ValueError",
        "train_freq=0 must be a positive integer (environment steps between training rounds) or a pair (n, 'step') or "
        "(n, 'episode') with n >= 1",
        make_algorithm("IQN", train_freq=0),
    ),
    BadInput(
        "algorithm",
        "`IQN('MlpPolicy', env, gradient_steps=0)`",
        "UserWarning",
        "gradient_steps=0: no gradient step will be made, the model stays untrained; use a positive number of gradient "
        "steps per training round, or -1 (as many as the environment steps collected)",
        make_algorithm("IQN", gradient_steps=0),
    ),
    BadInput(
        "algorithm",
        "`IQN('MlpPolicy', env, gradient_steps=-2)`",
        "ValueError",
        "gradient_steps=-2 must be an integer >= 0, or -1 (as many gradient steps as environment steps collected in the "
        "training round)",
        make_algorithm("IQN", gradient_steps=-2),
    ),
    BadInput(
        "algorithm",
        "`IQN('MlpPolicy', env, buffer_size=10)` (batch_size 32)",
        "ValueError",
        "batch_size=32 is larger than the replay buffer (buffer_size=10): every mini-batch would repeat transitions; "
        "lower batch_size or raise buffer_size",
        make_algorithm("IQN", buffer_size=10),
    ),
    BadInput(
        "algorithm",
        "`model.learn(40)` on an environment whose rewards are NaN (Python API)",
        "UserWarning",
        "IQN: the gradient step at 20 steps had a non-finite loss or gradient (NaN or inf) and was skipped; training "
        "goes on and skips such steps, counted in n_skipped_steps (logged as train/skipped_steps; this warning is not "
        "repeated). Check the rewards and observations for NaN or huge values",
        learn_with_nan_rewards,
    ),
    # -- YAML hyperparameter files -------------------------------------------------------------------------------------
    BadInput(
        "YAML file",
        "`--hyperparams-file bad.yml` with `a: [1, 2` (not YAML)",
        "exit status 2",
        "sb3-driqn train: error: hyperparameter file <tmp>/bad.yml is not valid YAML: expected ',' or ']', but got "
        "'<stream end>' at line 2, column 1",
        with_files({"bad.yml": "a: [1, 2\n"}, cli(*TRAIN, "--hyperparams-file", "{tmp}/bad.yml")),
    ),
    BadInput(
        "YAML file",
        "`--hyperparams-file typo.yml` with `n_quantile: 8`",
        "exit status 2",
        "sb3-driqn train: error: hyperparameters for IQN on usv_nav/MarineNavNoisy-v0 are not accepted: "
        "IQN.__init__() got an unexpected keyword argument 'n_quantile'",
        with_files(
            {"typo.yml": f"{NAVIGATION_ID}:\n  n_timesteps: 100\n  n_quantile: 8\n"},
            cli(*TRAIN, "--hyperparams-file", "{tmp}/typo.yml"),
        ),
    ),
    BadInput(
        "YAML file",
        "`--hyperparams-file other.yml` without an entry for the env",
        "exit status 2",
        "sb3-driqn train: error: no hyperparameters for env 'usv_nav/MarineNavNoisy-v0' in <tmp>/other.yml; "
        "entries: ['CartPole-v1']",
        with_files({"other.yml": "CartPole-v1:\n  n_timesteps: 100\n"}, cli(*TRAIN, "--hyperparams-file", "{tmp}/other.yml")),
    ),
    BadInput(
        "YAML file",
        "`--preset stable` (not a packaged preset)",
        "exit status 2",
        "sb3-driqn train: error: argument --preset: invalid choice: 'stable' (choose from 'default', 'paper') (see "
        "sb3-driqn train --help)",
        cli(*TRAIN, "--preset", "stable"),
    ),
    BadInput(
        "YAML file",
        "`--preset paper` with `--hyperparams-file mine.yml`",
        "exit status 2",
        "sb3-driqn train: error: --preset paper chooses packaged hyperparameters and --hyperparams-file <tmp>/mine.yml "
        "replaces them; give one (the paper's file is sb3_driqn/hyperparams/paper/<algo>.yml)",
        with_files(
            {"mine.yml": "CartPole-v1:\n  n_timesteps: 100\n"},
            cli(*TRAIN, "--preset", "paper", "--hyperparams-file", "{tmp}/mine.yml"),
        ),
    ),
    BadInput(
        "YAML file",
        '`policy_kwargs: "dict(net_arch=[64,"` in a YAML file',
        "exit status 2",
        "sb3-driqn train: error: hyperparameter policy_kwargs='dict(net_arch=[64,' could not be evaluated: "
        "SyntaxError: '[' was never closed (<string>, line 1)",
        with_files(
            {"pk.yml": f'{NAVIGATION_ID}:\n  policy_kwargs: "dict(net_arch=[64,"\n'},
            cli(*TRAIN, "--hyperparams-file", "{tmp}/pk.yml"),
        ),
    ),
    BadInput(
        "YAML file",
        "`learning_rate: fast` in a YAML file",
        "exit status 2",
        "sb3-driqn train: error: learning_rate='fast': a schedule string must be 'lin_<initial value>', e.g. 'lin_1e-4'",
        with_files(
            {"lr.yml": f"{NAVIGATION_ID}:\n  learning_rate: fast\n"}, cli(*TRAIN, "--hyperparams-file", "{tmp}/lr.yml")
        ),
    ),
    BadInput(
        "YAML file",
        "`env_kwargs: 5` in a YAML file",
        "exit status 2",
        "sb3-driqn train: error: env_kwargs=5 in the entry 'usv_nav/MarineNavNoisy-v0' of <tmp>/ek.yml must be a "
        "mapping of keyword arguments of the environment (e.g. env_kwargs: {level: 0.4})",
        with_files({"ek.yml": f"{NAVIGATION_ID}:\n  env_kwargs: 5\n"}, cli(*TRAIN, "--hyperparams-file", "{tmp}/ek.yml")),
    ),
    # -- CLI arguments -------------------------------------------------------------------------------------------------
    BadInput(
        "CLI",
        "`sb3-driqn train --algo iqn --hyperparams train_freq:0`",
        "exit status 2",
        "sb3-driqn train: error: train_freq=0 must be a positive integer (environment steps between training rounds) "
        "or a pair (n, 'step') or (n, 'episode') with n >= 1",
        cli(*TRAIN, "--hyperparams", "train_freq:0"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --algo iqn --hyperparams learning_starts:2.5` (`learning_starts:1e2` and "
        "`buffer_size:1e3` are read as 100 and 1000)",
        "exit status 2",
        "sb3-driqn train: error: hyperparameter learning_starts=2.5 must be an integer (e.g. learning_starts:1000 or "
        "learning_starts:1e3)",
        cli(*TRAIN, "--hyperparams", "learning_starts:2.5"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --algo iqn --n-envs 0` (or `-1`, `2.5`)",
        "exit status 2",
        "sb3-driqn train: error: argument --n-envs: '0' must be a positive integer (see sb3-driqn train --help)",
        cli(*TRAIN, "--n-envs", "0"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --algo iqn --hyperparams n_envs:true` (or `n_envs:0`, `n_envs:2.5` in a YAML file)",
        "exit status 2",
        "sb3-driqn train: error: hyperparameter n_envs=True must be a positive integer: the number of training "
        "environments stepped side by side (e.g. 4; 1: a single environment)",
        cli(*TRAIN, "--hyperparams", "n_envs:true"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --algo iqn --n-envs 2 --hyperparams n_envs:4`",
        "exit status 2",
        "sb3-driqn train: error: --n-envs 2 contradicts --hyperparams n_envs:4; give one",
        cli(*TRAIN, "--n-envs", "2", "--hyperparams", "n_envs:4"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --algo iqn --n-envs 2 --hyperparams 'train_freq:[1, episode]'`",
        "exit status 2",
        "sb3-driqn train: error: train_freq=(1, 'episode') counts episodes, which SB3 allows with one environment "
        "only; with n_envs=2 give train_freq in steps (e.g. train_freq:4)",
        cli(*TRAIN, "--n-envs", "2", "--hyperparams", "train_freq:[1, episode]"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --resume run --n-envs 3 --timesteps 300` (a run of `--n-envs 2`)",
        "exit status 2",
        "sb3-driqn train: error: --resume <tmp>/run continues the run as its run_config.json records it, and these "
        "arguments differ from it: --n-envs 3 (the run's: 2); drop them (only --timesteps may be given, to set a new "
        "total) or train a new run into another --output",
        finished_run(cli("train", "--resume", "{tmp}/run", "--n-envs", "3", "--timesteps", "300"), overrides={"n_envs": 2}),
    ),
    BadInput(
        "training",
        "`train_and_evaluate('iqn', out, n_envs=True)` (or `0`, `2.5`)",
        "ValueError",
        "n_envs=True must be a positive integer: the number of training environments stepped side by side (e.g. 4; 1: "
        "a single environment)",
        train_with(n_envs=True),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --algo iqn --output out` where `out` holds an earlier run",
        "exit status 2",
        "sb3-driqn train: error: <tmp>/out already holds a run (run_config.json): continue it with `sb3-driqn train "
        "--resume <tmp>/out`, start anew there with --overwrite (its files are deleted), or give another --output",
        with_files({"out/run_config.json": "{}"}, cli(*TRAIN)),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --resume run --env CartPole-v1 --seed 5 --algo iqn` (a DRIQN run on the USV, seed 3)",
        "exit status 2",
        "sb3-driqn train: error: --resume <tmp>/run continues the run as its run_config.json records it, and these "
        "arguments differ from it: --env CartPole-v1 (the run's: usv_nav/MarineNavNoisy-v0); --seed 5 (the run's: 3); "
        "--algo iqn (the run's: driqn); drop them (only --timesteps may be given, to set a new total) or train a new "
        "run into another --output",
        copy_of_fixture_run(
            cli("train", "--resume", "{tmp}/run", "--timesteps", "300", "--env", "CartPole-v1", "--seed", "5", "--algo", "iqn")
        ),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --resume run` whose `run_config.json` holds `null`",
        "exit status 2",
        "sb3-driqn train: error: <tmp>/run/run_config.json is damaged: it holds null, not the arguments of the run (a "
        "JSON object); the run cannot be resumed from it",
        with_files({"run/run_config.json": "null"}, cli("train", "--resume", "{tmp}/run")),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --resume run --overwrite`",
        "exit status 2",
        "sb3-driqn train: error: --overwrite starts a run anew and --resume <tmp>/run continues one: give one of them",
        cli("train", "--resume", "{tmp}/run", "--overwrite"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn evaluate --planner apf --output dir` (an existing directory)",
        "exit status 2",
        "sb3-driqn evaluate: error: --output <tmp> is a directory; give a file name (e.g. <tmp>/evaluation.json)",
        cli("evaluate", "--planner", "apf", "--output", "{tmp}"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn evaluate --planner apf --output file.txt/e.json` (below a file)",
        "exit status 2",
        "sb3-driqn evaluate: error: output directory <tmp>/file.txt cannot be created: File exists",
        with_files({"file.txt": "x"}, cli("evaluate", "--planner", "apf", "--output", "{tmp}/file.txt/e.json")),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --algo ppo`",
        "exit status 2",
        "sb3-driqn train: error: argument --algo: invalid choice: 'ppo' (choose from 'dqn', 'iqn', 'driqn', 'driqn-w', "
        "'driqn-qp-only') (see sb3-driqn train --help)",
        cli("train", "--algo", "ppo"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --algo iqn --timesteps 0`",
        "exit status 2",
        "sb3-driqn train: error: argument --timesteps: '0' must be a positive integer (see sb3-driqn train --help)",
        cli(*TRAIN, "--timesteps", "0"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --algo iqn --env usv_nav/MarineNav-v9`",
        "exit status 2",
        "sb3-driqn train: error: env='usv_nav/MarineNav-v9' is not a registered Gymnasium id; did you mean "
        "'usv_nav/MarineNav-v0'?",
        cli(*TRAIN, "--env", "usv_nav/MarineNav-v9"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --algo iqn --hyperparams learning_starts`",
        "exit status 2",
        "sb3-driqn train: error: --hyperparams 'learning_starts' must be written key:value (e.g. level:0.4)",
        cli(*TRAIN, "--hyperparams", "learning_starts"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn reproduce --preset huge`",
        "exit status 2",
        "sb3-driqn reproduce: error: argument --preset: invalid choice: 'huge' (choose from 'paper', 'quick') (see "
        "sb3-driqn reproduce --help)",
        cli("reproduce", "--preset", "huge"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn evaluate --model missing.zip`",
        "exit status 2",
        "sb3-driqn evaluate: error: model file <tmp>/missing.zip does not exist",
        cli("evaluate", "--model", "{tmp}/missing.zip"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train` (neither `--algo` nor `--resume`)",
        "exit status 2",
        "sb3-driqn train: error: --algo is required (or --resume DIR to continue a run)",
        cli("train", "--output", "{tmp}/out"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --resume missing`",
        "exit status 2",
        "sb3-driqn train: error: run directory <tmp>/missing does not exist",
        cli("train", "--resume", "{tmp}/missing"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --resume somewhere` (not a training run's folder)",
        "exit status 2",
        "sb3-driqn train: error: <tmp>/somewhere is not a run directory of `sb3-driqn train` (it has no run_config.json)",
        lambda tmp: (tmp / "somewhere").mkdir() or cli("train", "--resume", "{tmp}/somewhere")(tmp),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --resume run` (a run without a checkpoint yet)",
        "exit status 2",
        "sb3-driqn train: error: <tmp>/run has no checkpoint to resume from and no model.zip to extend; checkpoints "
        "are written every 50000 steps into <tmp>/run/checkpoints",
        with_files({"run/run_config.json": json.dumps({"checkpoint_freq": 50000})}, cli("train", "--resume", "{tmp}/run")),
    ),
    # -- model files ---------------------------------------------------------------------------------------------------
    BadInput(
        "model file",
        "`sb3-driqn evaluate --model ppo.zip` (a PPO model)",
        "exit status 2",
        "sb3-driqn evaluate: error: <tmp>/ppo.zip holds a model of another algorithm (policy "
        "stable_baselines3.common.policies); sb3-driqn loads ['dqn', 'iqn', 'driqn']",
        with_model("ppo", cli("evaluate", "--model", "{tmp}/ppo.zip")),
    ),
    BadInput(
        "model file",
        "`sb3-driqn evaluate --model iqn.zip --algo driqn`",
        "exit status 2",
        "sb3-driqn evaluate: error: model file <tmp>/iqn.zip holds an IQN model, not DRIQN; use --algo iqn",
        with_model("iqn", cli("evaluate", "--model", "{tmp}/iqn.zip", "--algo", "driqn")),
    ),
    BadInput(
        "model file",
        "`IQN.load('truncated.zip')` (the first half of a model file)",
        "ValueError",
        "<tmp>/truncated.zip is not a Stable-Baselines3 model file (not a readable zip archive: File is not a zip file); "
        "it may be truncated or damaged",
        load_model_with("IQN", truncated_model),
    ),
    BadInput(
        "model file",
        "`IQN.load('ppo.zip')` (a PPO model)",
        "ValueError",
        "<tmp>/ppo.zip holds a model of another algorithm (policy from stable_baselines3.common.policies), not an IQN "
        "or DRIQN model; load it with the class that saved it",
        load_model_with("IQN", lambda tmp: saved_model(tmp, "ppo")),
    ),
    BadInput(
        "model file",
        "`DRIQN.load('iqn.zip')` (an IQN model)",
        "ValueError",
        "<tmp>/iqn.zip holds an IQN model, not a DRIQN one; load it with IQN.load",
        load_model_with("DRIQN", lambda tmp: saved_model(tmp, "iqn")),
    ),
    BadInput(
        "model file",
        "`IQN.load('missing.zip')`",
        "FileNotFoundError",
        "model file <tmp>/missing.zip does not exist",
        load_model_with("IQN", lambda tmp: tmp / "missing.zip"),
    ),
    BadInput(
        "model file",
        "`sb3-driqn evaluate --model truncated.zip`",
        "exit status 2",
        "sb3-driqn evaluate: error: <tmp>/truncated.zip is not a Stable-Baselines3 model file (not a readable zip "
        "archive: File is not a zip file); it may be truncated or damaged",
        with_truncated_model(cli("evaluate", "--model", "{tmp}/truncated.zip")),
    ),
    # -- scenario files ------------------------------------------------------------------------------------------------
    BadInput(
        "scenario file",
        "`usv_nav.load_scenarios('bad.json')` with text that is not JSON",
        "ScenarioError (a ValueError)",
        "<tmp>/bad.json: not valid JSON (Expecting property name enclosed in double quotes at line 1, column 2)",
        load_scenarios_from("bad.json", "{not json"),
    ),
    BadInput(
        "scenario file",
        "`usv_nav.load_scenarios('list.json')` with a scenario lacking its goal",
        "ScenarioError (a ValueError)",
        "<tmp>/list.json: [0]: missing field 'goal'",
        load_scenarios_from("list.json", json.dumps([{"start": [1, 2]}])),
    ),
    BadInput(
        "scenario file",
        "`usv_nav.load_scenarios('missing.json')`",
        "FileNotFoundError",
        "scenario file <tmp>/missing.json does not exist",
        load_scenarios_from("missing.json", None),
    ),
    BadInput(
        "scenario file",
        "`usv_nav.load_scenarios('binary.json')` with bytes that are not text",
        "ScenarioError (a ValueError)",
        "<tmp>/binary.json: not a JSON text file (byte 0 is not UTF-8)",
        load_scenarios_from("binary.json", b"\xff\xfe\x00binary"),
    ),
    BadInput(
        "scenario file",
        "`sb3-driqn evaluate --planner apf --scenario-file bad.json`",
        "exit status 2",
        "sb3-driqn evaluate: error: <tmp>/bad.json: not valid JSON (Expecting property name enclosed in double quotes "
        "at line 1, column 2)",
        with_files({"bad.json": "{not json"}, cli("evaluate", "--planner", "apf", "--scenario-file", "{tmp}/bad.json")),
    ),
    # -- checkpoints ---------------------------------------------------------------------------------------------------
    BadInput(
        "checkpoint",
        "`resume_training('run', 100)` on a folder without checkpoints",
        "CheckpointError (a ValueError)",
        "no complete checkpoint under <tmp>/run (expected checkpoint_<steps>/ directories)",
        resume_from(empty_dir),
    ),
    BadInput(
        "checkpoint",
        "`resume_training(checkpoint, 100)` after a byte of `model.zip` changed",
        "CheckpointError (a ValueError)",
        "checkpoint file <tmp>/checkpoints/checkpoint_000000000000/model.zip does not match its SHA-256 in the manifest: "
        "the file is damaged",
        resume_from(damaged_checkpoint),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --resume run` (a run that finished at 200 steps, without a larger `--timesteps`)",
        "exit status 2",
        "sb3-driqn train: error: the run in <tmp>/run has finished at 200 steps (its model is model.zip); give "
        "--timesteps larger than 200 to extend it",
        finished_run(cli("train", "--resume", "{tmp}/run", "--timesteps", "150")),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn evaluate --model dir` (a folder without `model.zip`)",
        "exit status 2",
        "sb3-driqn evaluate: error: directory <tmp> has no model.zip (it is not the directory of a finished run)",
        cli("evaluate", "--model", "{tmp}"),
    ),
    # -- label-free DRIQN groups and a user's own environment (issue 38) --------------------------------------------
    BadInput(
        "algorithm",
        "`DRIQN('MlpPolicy', env, grouping='kmeans')`",
        "ValueError",
        "grouping='kmeans' must be None (labels from info), an EpisodeGrouper or a dict of its arguments, "
        "'labels' (the same as None), 'auto' (groups inferred from the observations, their number chosen by "
        "BIC) or a positive integer (that many inferred groups)",
        make_algorithm("DRIQN", grouping="kmeans"),
    ),
    BadInput(
        "algorithm",
        "`DRIQN('MlpPolicy', env, grouping=0)`",
        "ValueError",
        "grouping=0: a number of inferred groups must be a positive integer",
        make_algorithm("DRIQN", grouping=0),
    ),
    BadInput(
        "algorithm",
        "`DRIQN('MlpPolicy', env, grouping='labels', group_key=None)`",
        "ValueError",
        "group_key=None must be a non-empty string (an info key); None only with a grouping (inferred groups: "
        "grouping='auto', a number of groups or an EpisodeGrouper)",
        make_algorithm("DRIQN", grouping="labels", group_key=None),
    ),
    BadInput(
        "YAML file",
        "`grouping: kmeans` in a DRIQN file",
        "exit status 2",
        "sb3-driqn train: error: grouping='kmeans' must be None (labels from info), an EpisodeGrouper or a "
        "dict of its arguments, 'labels' (the same as None), 'auto' (groups inferred from the observations, "
        "their number chosen by BIC) or a positive integer (that many inferred groups)",
        with_files(
            {"g.yml": f"{NAVIGATION_ID}:\n  n_timesteps: 100\n  grouping: kmeans\n  group_key: null\n"},
            cli("train", "--algo", "driqn", "--output", "{tmp}/out", "--no-progress", "--hyperparams-file", "{tmp}/g.yml"),
        ),
    ),
    BadInput(
        "YAML file",
        "`grouping: auto` with `replay_buffer_class: GroupedReplayBuffer`",
        "exit status 2",
        "sb3-driqn train: error: replay_buffer_class=<class 'sb3_driqn.common.buffers.GroupedReplayBuffer'> "
        "must be None or an InferredGroupReplayBuffer subclass with grouping (the groups come from the "
        "observations); in a hyperparameter file or --hyperparams: "
        "replay_buffer_class:InferredGroupReplayBuffer",
        with_files(
            {"g.yml": f"{NAVIGATION_ID}:\n  n_timesteps: 100\n  grouping: auto\n  replay_buffer_class: GroupedReplayBuffer\n"},
            cli("train", "--algo", "driqn", "--output", "{tmp}/out", "--no-progress", "--hyperparams-file", "{tmp}/g.yml"),
        ),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --algo driqn --grouping kmeans`",
        "exit status 2",
        "sb3-driqn train: error: argument --grouping: 'kmeans' is not a grouping: use labels, auto or a "
        "positive number of groups (see sb3-driqn train --help)",
        cli("train", "--algo", "driqn", "--grouping", "kmeans"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --algo iqn --grouping auto`",
        "exit status 2",
        "sb3-driqn train: error: --grouping is an argument of DRIQN (--algo driqn, driqn-w or driqn-qp-only), not iqn",
        cli(*TRAIN, "--grouping", "auto"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --algo driqn --grouping labels --grouping-kwargs n_groups:2`",
        "exit status 2",
        "sb3-driqn train: error: --grouping-kwargs needs --grouping auto or a number of groups (labels need no grouper)",
        cli("train", "--algo", "driqn", "--output", "{tmp}/out", "--grouping", "labels", "--grouping-kwargs", "n_groups:2"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --algo driqn --grouping 3 --grouping-kwargs n_groups:2`",
        "exit status 2",
        "sb3-driqn train: error: give the number of groups once: --grouping 3 or --grouping-kwargs n_groups:N",
        cli("train", "--algo", "driqn", "--output", "{tmp}/out", "--grouping", "3", "--grouping-kwargs", "n_groups:2"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --algo iqn --gym-packages no_such_package`",
        "exit status 2",
        "sb3-driqn train: error: --gym-packages no_such_package: cannot be imported (ModuleNotFoundError: No "
        "module named 'no_such_package')",
        cli(*TRAIN, "--env", "CartPole-v1", "--gym-packages", "no_such_package"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --algo iqn --env no_such_module:Reach-v0`",
        "exit status 2",
        "sb3-driqn train: error: env='no_such_module:Reach-v0': module no_such_module: cannot be imported "
        "(ModuleNotFoundError: No module named 'no_such_module')",
        cli(*TRAIN, "--env", "no_such_module:Reach-v0"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --algo iqn --env QuxReachTask-v7` (registered by no imported package)",
        "exit status 2",
        "sb3-driqn train: error: env='QuxReachTask-v7' is not a registered Gymnasium id; import the package "
        "that registers it (--gym-packages PKG, or --env module:EnvId)",
        cli(*TRAIN, "--env", "QuxReachTask-v7"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn train --algo iqn --env CartPole-v1 --strategies adaptive`",
        "exit status 2",
        "sb3-driqn train: error: strategies ['adaptive'] need the navigation simulator's sonar; CartPole-v1 "
        "is evaluated greedily (strategies ['greedy'])",
        cli(*TRAIN, "--env", "CartPole-v1", "--strategies", "adaptive"),
    ),
    BadInput(
        "CLI",
        "`sb3-driqn evaluate --pretrained iqn --cvar 0.3 --strategy adaptive`",
        "exit status 2",
        "sb3-driqn evaluate: error: give --cvar or --strategy, not both: a fixed CVaR level (--cvar 0.3) "
        "replaces the strategy",
        cli("evaluate", "--pretrained", "iqn", "--cvar", "0.3", "--strategy", "adaptive"),
    ),
]


def normalise(text: str, tmp: Path) -> str:
    return text.replace(str(tmp), "<tmp>")


def observed_error(row: BadInput, tmp: Path) -> tuple[str, str]:
    """The (error, message) the user gets for ``row``: an exception, a failed command, or else the first
    ``UserWarning`` given (``"no error"`` when there is none)."""
    try:
        with warnings.catch_warnings(record=True) as given:
            warnings.simplefilter("always")
            row.trigger(tmp)
    except CommandFailed as failure:
        status, line = failure.args
        return status, normalise(line, tmp)
    except Exception as error:
        name = type(error).__name__
        if name not in ("ValueError", "FileNotFoundError") and isinstance(error, ValueError):
            name = f"{name} (a ValueError)"
        return name, normalise(str(error), tmp)
    for warning in given:
        if issubclass(warning.category, UserWarning):
            return warning.category.__name__, normalise(str(warning.message), tmp)
    return "no error", ""


@pytest.mark.parametrize("row", BAD_INPUTS, ids=[f"{row.area}:{row.given}" for row in BAD_INPUTS])
def test_bad_input(row: BadInput, tmp_path: Path) -> None:
    error, message = observed_error(row, tmp_path)
    assert (error, message) == (row.error, row.message)


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _code(text: str) -> str:
    """A code span (delimited by two backticks, padded, when the text holds one)."""
    return f"`` {_cell(text)} ``" if "`" in text else f"`{_cell(text)}`"


def render_doc(rows: list[BadInput]) -> str:
    """The text of ``docs/errors.md``."""
    lines = [
        "# Errors: what a bad input gives",
        "",
        "Each row is a mistake a user can make and the exact error that comes back (`<tmp>` is the folder the",
        "files were in). Every error names the argument or file, the value, and what is allowed, so the message",
        "says what to fix. The command line prints one line, `sb3-driqn <command>: error: ...`, and exits with",
        "status 2 (`--debug` shows the traceback instead). A row whose error is `UserWarning` is a warning: the",
        "work goes on, and the message says what it will (not) do. A full disk while `train`, `report` or",
        "`reproduce` writes gives `no space left on device while writing <file> ...` and status 2; SIGTERM or SIGHUP",
        "during `reproduce` gives `stopped by SIGTERM; the finished runs are kept and the unfinished ones resume with",
        "the same command` and status 130, Ctrl-C or SIGTERM during `train` a line that says how the run continues",
        "(`sb3-driqn train --resume DIR`) and status 130 (tested in `tests/experiments/test_cli_faults.py` and",
        "`tests/experiments/test_cli_no_overwrite.py`).",
        "",
        "The table is generated from the list `BAD_INPUTS` in `tests/test_bad_inputs.py`, whose test runs every row",
        "and compares the error and the message, so this page cannot drift from the code",
        "(`python tests/test_bad_inputs.py` rewrites it).",
        "",
        "| # | area | bad input | error | message |",
        "|---|---|---|---|---|",
    ]
    for number, row in enumerate(rows, start=1):
        lines.append(f"| {number} | {row.area} | {_cell(row.given)} | {row.error} | {_code(row.message)} |")
    return "\n".join(lines) + "\n"


def test_the_doc_is_the_table() -> None:
    assert len(BAD_INPUTS) >= 20
    assert {row.area for row in BAD_INPUTS} >= {
        "environment",
        "noise",
        "algorithm",
        "YAML file",
        "CLI",
        "model file",
        "scenario file",
    }
    assert DOC.read_text() == render_doc(BAD_INPUTS), "docs/errors.md is stale: run python tests/test_bad_inputs.py"


if __name__ == "__main__":
    DOC.write_text(render_doc(BAD_INPUTS))
    print(f"wrote {DOC} ({len(BAD_INPUTS)} rows)", file=sys.stderr)
