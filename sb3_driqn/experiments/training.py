"""One training run's life: train it, resume it from its last checkpoint, or extend a finished run, from one resolved
:class:`RunSpec`; then save the model and make the final evaluations (:mod:`sb3_driqn.experiments.protocol`).

:func:`train_and_evaluate` is one training run as ``sb3-driqn train`` does it: build the environment and the model
from the packaged hyperparameter files, train with :class:`~sb3_driqn.navigation.callbacks.NavigationEvalCallback`
(an evaluation on the fixed suite every ``eval_freq`` steps, for each strategy), save the model and a final
evaluation (with trajectories). Its arguments are resolved once into a :class:`RunSpec` (the hyperparameter entry
read and converted once), and each of the three ways a run goes (fresh, resumed from a checkpoint, extended from its
``model.zip``) is one function. :func:`execute_run` runs one :class:`~sb3_driqn.experiments.sweep.SweepUnit` of
:func:`~sb3_driqn.experiments.presets.build_units` in its directory: the run function of the reproduction sweeps.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch as th
from stable_baselines3.common.logger import Logger, make_output_format
from stable_baselines3.common.utils import get_latest_run_id

from sb3_driqn.common.checkpoint import TrainingCheckpointCallback, checkpoint_summary, list_checkpoints, resume_training
from sb3_driqn.common.io import atomic_output_path, atomic_write_json, read_json, to_jsonable
from sb3_driqn.experiments.models import (
    TRAINABLE_ALGOS,
    algorithm_class,
    build_model_from_arguments,
    check_env_id,
    default_learning_starts,
    import_gym_packages,
    is_navigation_env,
    is_navigation_env_id,
    load_model,
    make_env_factory,
    make_training_env,
    per_environment_schedule,
    resolve_hyperparameters,
    training_budget,
)
from sb3_driqn.experiments.presets import NoiseSetting, get_method
from sb3_driqn.experiments.protocol import (
    evaluate_planner,
    final_and_heldout,
    navigation_callback,
    noisy_sonar_blanked_env_factory,
    sonar_reliance_env_factory,
)
from sb3_driqn.experiments.return_evaluation import RETURN_STRATEGIES, ReturnEvalCallback, return_evaluation
from sb3_driqn.experiments.rundir import (
    CHECKPOINT_DIR,
    FINAL_EVALUATION_FILE,
    MODEL_FILE,
    PROGRESS_FILE,
    RUN_CONFIG_FILE,
    read_run_config,
)
from sb3_driqn.experiments.sweep import SweepUnit
from sb3_driqn.hyperparams import (
    DEFAULT_PRESET,
    PAPER_PRESET,
    RECORDED_PRESET_BEFORE_SPLIT,
    ModelArguments,
    check_n_envs,
    check_preset,
    load_hyperparams,
)
from sb3_driqn.iqn.iqn import read_model_data
from sb3_driqn.navigation.callbacks import NavigationEvalCallback
from sb3_driqn.navigation.strategies import default_strategies
from sb3_driqn.navigation.suites import DEFAULT_EVAL_SUITE_SEED, DEFAULT_HELDOUT_SUITE_SEED

__all__ = [
    "DEFAULT_CHECKPOINT_FREQ",
    "ResumePlan",
    "RunSpec",
    "execute_run",
    "plan_resume",
    "recorded_preset",
    "resolve_run_spec",
    "resume_run",
    "run_identity",
    "run_n_envs",
    "train_and_evaluate",
    "training_logger",
]

DEFAULT_CHECKPOINT_FREQ = 50_000


@dataclass(frozen=True)
class RunSpec:
    """One training run, resolved: the arguments of :func:`train_and_evaluate` with the hyperparameter entry read and
    converted once (``arguments``), the step budget and ``learning_starts`` it gives, and the strategies evaluated.

    :param config: the arguments as ``run_config.json`` records them (``sb3-driqn train --resume`` reads them back)
    :param arguments: the model's constructor arguments (the entry with the overrides)
    :param learning_starts: no gradient step before this many steps (the entry's, else the algorithm's default)
    :param identity: what makes the run this run (:func:`run_identity`), recorded in ``run_config.json`` and in
        every checkpoint so that ``--resume`` can tell a checkpoint of another run
    """

    config: dict[str, Any]
    arguments: ModelArguments
    learning_starts: int
    identity: dict[str, Any] | None = None

    def __getattr__(self, name: str) -> Any:
        # the recorded arguments read as attributes: spec.algo, spec.total_timesteps, ...
        config = self.__dict__.get("config", {})
        if name in config:
            return config[name]
        raise AttributeError(f"RunSpec has no attribute {name!r}")


def resolve_run_spec(
    algo: str,
    *,
    env_id: str,
    env_kwargs: Mapping[str, Any] | None,
    seed: int,
    total_timesteps: int | None,
    hyperparams_file: str | os.PathLike | None,
    overrides: Mapping[str, Any] | None,
    eval_freq: int,
    n_eval_scenarios: int,
    eval_suite_seed: int,
    n_heldout_scenarios: int,
    heldout_suite_seed: int,
    strategies: Sequence[str] | None,
    tensorboard_log: str | None,
    num_threads: int | None,
    eval_n_envs: int | None,
    verbose: int,
    checkpoint_freq: int,
    keep_checkpoints: bool,
    gym_packages: Sequence[str] | None = None,
    n_eval_episodes: int | None = None,
    n_envs: int | None = None,
    hyperparams_preset: str = DEFAULT_PRESET,
) -> RunSpec:
    """Validate the arguments of :func:`train_and_evaluate` and resolve them into a :class:`RunSpec`.

    :raises ValueError: an unknown algorithm or environment, a non-positive budget, a bad ``checkpoint_freq``,
        a navigation-only option (adaptive strategies, a held-out suite) on another environment, a bad ``n_envs``
        or one that contradicts the ``overrides``
    """
    if algo not in TRAINABLE_ALGOS:
        raise ValueError(f"algo={algo!r} is not a learning algorithm; choose one of {list(TRAINABLE_ALGOS)}")
    overrides = _n_envs_overrides(n_envs, overrides)
    import_gym_packages(gym_packages)
    check_env_id(env_id)
    arguments = resolve_hyperparameters(algo, env_id, hyperparams_file, overrides, check_preset(hyperparams_preset))
    total_timesteps = int(total_timesteps if total_timesteps is not None else arguments.n_timesteps)
    if total_timesteps < 1:
        raise ValueError(f"total_timesteps={total_timesteps!r} must be a positive integer")
    if isinstance(checkpoint_freq, bool) or not isinstance(checkpoint_freq, int) or checkpoint_freq < 0:
        raise ValueError(f"checkpoint_freq={checkpoint_freq!r} must be a non-negative integer (0: no checkpoints)")
    config = {
        "algo": algo,
        "env_id": env_id,
        "env_kwargs": dict(arguments.env_kwargs if env_kwargs is None else env_kwargs),
        "seed": seed,
        "total_timesteps": total_timesteps,
        "hyperparams_file": None if hyperparams_file is None else str(hyperparams_file),
        # the packaged files' preset, by name (unused when hyperparams_file is given)
        "hyperparams_preset": hyperparams_preset,
        "overrides": dict(overrides or {}),
        "eval_freq": eval_freq,
        "n_eval_scenarios": n_eval_scenarios,
        "eval_suite_seed": eval_suite_seed,
        "n_heldout_scenarios": n_heldout_scenarios,
        "heldout_suite_seed": heldout_suite_seed,
        "strategies": default_strategies(algorithm_class(algo), strategies),
        "gym_packages": list(gym_packages or []),
        "n_eval_episodes": None,
        "tensorboard_log": tensorboard_log,
        "num_threads": num_threads,
        "eval_n_envs": eval_n_envs,
        "verbose": verbose,
        "checkpoint_freq": checkpoint_freq,
        "keep_checkpoints": keep_checkpoints,
    }
    if not is_navigation_env_id(env_id, config["env_kwargs"]):
        config.update(_return_evaluation_config(env_id, config, strategies, n_eval_episodes))
    elif isinstance(n_eval_scenarios, bool) or not isinstance(n_eval_scenarios, int) or n_eval_scenarios < 1:
        raise ValueError(f"n_eval_scenarios={n_eval_scenarios!r} must be a positive integer (the suite's scenarios)")
    per_environment_schedule(arguments.kwargs, arguments.n_envs)  # refused now, before anything is written
    learning_starts = int(arguments.kwargs.get("learning_starts", default_learning_starts(algo)))
    return RunSpec(config, arguments, learning_starts, run_identity(config))


def _n_envs_overrides(n_envs: int | None, overrides: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """``train_and_evaluate(n_envs=...)`` as the hyperparameter ``n_envs`` (rl_zoo3's key), recorded with the
    run's overrides so that a resumed run steps as many environments. ``None``: the entry's (1 without one)."""
    if n_envs is None:
        return None if overrides is None else dict(overrides)
    n_envs = check_n_envs(n_envs)
    overrides = dict(overrides or {})
    if "n_envs" in overrides and overrides["n_envs"] != n_envs:
        raise ValueError(f"n_envs={n_envs} contradicts the hyperparameter override n_envs={overrides['n_envs']!r}; give one")
    overrides["n_envs"] = n_envs
    return overrides


#: The entry's keys that do not change what a run is: the step budget (``--resume --timesteps`` sets a new total)
#: and the environment's keyword arguments (compared on their own); ``n_envs`` is compared on its own too, so
#: that the hash of a run of one environment is the same with or without ``n_envs: 1`` written.
_NOT_HASHED = ("n_timesteps", "env_kwargs", "n_envs")


def hyperparameters_sha256(
    algo: str,
    env_id: str,
    hyperparams_file: str | os.PathLike | None,
    overrides: Mapping[str, Any] | None,
    hyperparams_preset: str = DEFAULT_PRESET,
) -> str:
    """The SHA-256 of the canonical JSON (sorted keys, no spaces) of the hyperparameter entry of ``algo`` on
    ``env_id`` as read from its file (``hyperparams_file``, else the packaged one of ``hyperparams_preset``), with
    ``overrides`` applied, without ``n_timesteps`` and ``env_kwargs``."""
    entry = {**load_hyperparams(algo, env_id, hyperparams_file, hyperparams_preset), **dict(overrides or {})}
    entry = {key: value for key, value in entry.items() if key not in _NOT_HASHED}
    text = json.dumps(to_jsonable(entry), sort_keys=True, separators=(",", ":"), default=repr)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def run_identity(config: Mapping[str, Any]) -> dict[str, Any]:
    """What makes a run this run, from its recorded arguments (``run_config.json``): the algorithm, the environment
    (id and keyword arguments: the noise and its level), the seed, the number of training environments stepped
    side by side (``n_envs``, written when more than 1: an identity without it is of one environment, as every
    run before ``n_envs`` was) and the hyperparameters' hash (:func:`hyperparameters_sha256`). Written into
    ``run_config.json`` and into every checkpoint's manifest as ``"run_identity"``; ``--resume`` refuses a
    directory where the two differ."""
    identity = {
        "algo": config["algo"],
        "env_id": config["env_id"],
        "env_kwargs": dict(config.get("env_kwargs") or {}),
        "seed": config["seed"],
        "hyperparams_sha256": hyperparameters_sha256(
            config["algo"],
            config["env_id"],
            config.get("hyperparams_file"),
            config.get("overrides"),
            recorded_preset(config),
        ),
    }
    n_envs = run_n_envs(config)
    if n_envs > 1:
        identity["n_envs"] = n_envs
    return to_jsonable(identity)


def recorded_preset(config: Mapping[str, Any]) -> str:
    """The hyperparameter preset of a run from its recorded arguments (``run_config.json``): its
    ``hyperparams_preset``, or for a run written before the presets split, which records none,
    :data:`~sb3_driqn.hyperparams.RECORDED_PRESET_BEFORE_SPLIT` (the paper's: what the packaged files held then).

    :raises ValueError: a recorded name that is not a packaged preset
    """
    return check_preset(config.get("hyperparams_preset", RECORDED_PRESET_BEFORE_SPLIT))


def run_n_envs(config: Mapping[str, Any]) -> int:
    """The number of training environments of a run from its recorded arguments: the ``n_envs`` of its
    hyperparameter entry with its overrides (1 without one)."""
    entry = {**load_hyperparams(config["algo"], config["env_id"], config.get("hyperparams_file"), recorded_preset(config))}
    entry.update(config.get("overrides") or {})
    return check_n_envs(entry.get("n_envs"), "hyperparameter n_envs")


_IDENTITY_LABELS = {
    "algo": "algorithm",
    "env_id": "env id",
    "env_kwargs": "env kwargs (noise, level)",
    "seed": "seed",
    "n_envs": "n_envs (training environments)",
    "hyperparams_sha256": "hyperparameters' SHA-256",
}


def check_run_identity(output_dir: Path, recorded: Mapping[str, Any] | None, checkpoint: Mapping[str, Any]) -> None:
    """Refuse to resume ``output_dir`` when its checkpoint was written by another run than the one
    ``run_config.json`` describes (a new run started in the directory, then stopped before its first checkpoint).

    :param recorded: the ``run_identity`` of ``run_config.json`` (``None``: a run of an earlier version, which had
        none: nothing is compared)
    :param checkpoint: the checkpoint's manifest (:func:`~sb3_driqn.common.checkpoint.checkpoint_summary`); one
        written by an earlier version has no ``run_identity`` and is not compared either
    :raises ValueError: one line naming what differs
    """
    written = checkpoint.get("run_identity")
    if not isinstance(recorded, Mapping) or not isinstance(written, Mapping):
        return
    # an identity without n_envs is of one environment
    written, recorded = {"n_envs": 1, **written}, {"n_envs": 1, **recorded}
    differences = [
        f"{label} {written[key]!r} in the checkpoint, {recorded[key]!r} in {RUN_CONFIG_FILE}"
        for key, label in _IDENTITY_LABELS.items()
        if key in written and key in recorded and written[key] != recorded[key]
    ]
    if differences:
        raise ValueError(
            f"{output_dir}: the checkpoint {checkpoint.get('path')} and {RUN_CONFIG_FILE} describe different runs "
            f"({'; '.join(differences)}): another run was started in this directory after the checkpoint; resume "
            "cannot tell which one to continue (start anew with `sb3-driqn train ... --overwrite`)"
        )


def _return_evaluation_config(
    env_id: str, config: Mapping[str, Any], strategies: Sequence[str] | None, n_eval_episodes: int | None
) -> dict[str, Any]:
    """The evaluation arguments of a run on an environment other than the navigation simulator: greedy episodes
    (``n_eval_episodes``, default ``n_eval_scenarios``) seeded from ``eval_suite_seed``; no scenarios, no held-out
    suite, no adaptive strategy (they read the simulator's sonar)."""
    other = [strategy for strategy in strategies or () if strategy not in RETURN_STRATEGIES]
    if other:
        raise ValueError(
            f"strategies {other} need the navigation simulator's sonar; {env_id} is evaluated greedily (strategies "
            f"{list(RETURN_STRATEGIES)})"
        )
    if config["n_heldout_scenarios"]:
        raise ValueError(f"a held-out suite (n_heldout_scenarios={config['n_heldout_scenarios']}) is for the navigation task")
    episodes = n_eval_episodes if n_eval_episodes is not None else config["n_eval_scenarios"]
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"n_eval_episodes={episodes!r} must be a positive integer (episodes per evaluation)")
    return {"strategies": list(RETURN_STRATEGIES), "n_eval_scenarios": None, "n_eval_episodes": episodes}


def train_and_evaluate(
    algo: str,
    output_dir: str | os.PathLike,
    *,
    env_id: str = "usv_nav/MarineNavNoisy-v0",
    env_kwargs: Mapping[str, Any] | None = None,
    seed: int = 0,
    total_timesteps: int | None = None,
    hyperparams_file: str | os.PathLike | None = None,
    overrides: Mapping[str, Any] | None = None,
    eval_freq: int = 10_000,
    n_eval_scenarios: int | None = 15,
    eval_suite_seed: int = DEFAULT_EVAL_SUITE_SEED,
    n_heldout_scenarios: int = 0,
    heldout_suite_seed: int = DEFAULT_HELDOUT_SUITE_SEED,
    strategies: Sequence[str] | None = None,
    tensorboard_log: str | None = None,
    progress_bar: bool = False,
    num_threads: int | None = 1,
    eval_n_envs: int | None = None,
    verbose: int = 0,
    checkpoint_freq: int = DEFAULT_CHECKPOINT_FREQ,
    keep_checkpoints: bool = False,
    resume: bool = False,
    extend: bool = False,
    gym_packages: Sequence[str] | None = None,
    n_eval_episodes: int | None = None,
    n_envs: int | None = None,
    hyperparams_preset: str = DEFAULT_PRESET,
) -> dict[str, Any]:
    """Train one model, evaluating it during training, then save it and evaluate it once more.

    Every ``checkpoint_freq`` steps a full checkpoint (model, optimizer, replay buffer, environments mid-episode,
    random states, evaluation history; :mod:`sb3_driqn.common.checkpoint`) replaces the previous one in
    ``output_dir/checkpoints``. With ``resume=True`` a run that has a checkpoint there continues from it (to the
    same result as an uninterrupted run, on CPU) instead of starting again; sweeps resume their unfinished runs so.
    With ``extend=True`` a finished run continues from its ``model.zip`` to a larger ``total_timesteps`` (see
    :func:`resume_run`). The arguments are recorded in ``run_config.json`` (``sb3-driqn train --resume`` reads them).

    On a navigation environment the evaluations run on the fixed suite (``n_eval_scenarios`` scenarios from
    ``eval_suite_seed``, with the environment's noise) through
    :class:`~sb3_driqn.navigation.callbacks.NavigationEvalCallback`; on any other environment (CartPole, a user's
    own) by SB3's measure, the mean and standard deviation of the return over ``n_eval_episodes`` greedy episodes
    seeded from ``eval_suite_seed`` (:mod:`sb3_driqn.experiments.return_evaluation`), in the same files.

    :param algo: ``"dqn"``, ``"iqn"`` or ``"driqn"``
    :param output_dir: where ``model.zip``, the evaluation history and ``final_evaluation.json`` go
    :param env_id: the Gymnasium id (its hyperparameter entry is used)
    :param env_kwargs: keyword arguments of the environment (default: the entry's ``env_kwargs``)
    :param seed: the training seed
    :param total_timesteps: training steps (default: the entry's ``n_timesteps``)
    :param hyperparams_file: another YAML file in the zoo format instead of the packaged one
    :param overrides: hyperparameters replacing the entry's
    :param hyperparams_preset: which packaged files without ``hyperparams_file``: ``"default"`` (the product's
        defaults) or ``"paper"`` (the reproduction's, which the reproduction sweeps use), recorded by name
    :param eval_freq: evaluate every this many steps (0: only the final evaluation)
    :param n_eval_scenarios: size of the evaluation suite (on another environment: the default ``n_eval_episodes``)
    :param eval_suite_seed: the suite's seed
    :param n_heldout_scenarios: if > 0, also evaluate the final model on a held-out suite of this size, every
        scenario under every noise condition (``heldout_evaluation.json``, ``record["heldout"]``), and its sonar
        reliance there (clean vs sonar blanked: ``heldout_sonar_reliance.json``, ``record["heldout_sonar"]``)
    :param heldout_suite_seed: the held-out suite's seed
    :param strategies: strategies to evaluate (default: both for IQN/DRIQN, greedy for DQN)
    :param tensorboard_log: TensorBoard directory (``None``: no TensorBoard)
    :param progress_bar: show SB3's training progress bar
    :param num_threads: torch threads (``None``: leave torch's default)
    :param eval_n_envs: environments stepped side by side during evaluations (one batched ``predict`` per step for
        the episodes in flight; ``None``: one per episode)
    :param verbose: SB3 verbosity
    :param checkpoint_freq: steps between checkpoints (0: none)
    :param keep_checkpoints: write a checkpoint at the end of training too and keep it, so that the finished run
        can be continued exactly (default: delete the checkpoints at the end, a finished run has its ``model.zip``;
        a checkpoint holds the whole replay buffer)
    :param resume: continue from the checkpoint in ``output_dir/checkpoints`` if there is one
    :param extend: continue the finished run in ``output_dir`` from its ``model.zip`` (no checkpoint needed): the
        network weights, optimizer state and counters are restored; the replay buffer starts empty and no gradient
        step is made before it holds ``learning_starts`` new transitions; the environments start new episodes
        (seeded from ``seed`` plus the steps done); the evaluation history is continued
    :param gym_packages: modules imported before the environment is made (they register its id), recorded for
        ``--resume``
    :param n_eval_episodes: episodes per evaluation on an environment other than the navigation simulator
        (default: ``n_eval_scenarios``); unused on the navigation task
    :param n_envs: training environments stepped side by side (a ``DummyVecEnv``: one batched ``predict`` per
        step for all of them), the hyperparameter ``n_envs`` (rl_zoo3's key; ``None``: the entry's, else 1). The
        learning per environment step stays that of one environment: the entry's ``gradient_steps`` (per
        ``train_freq`` steps of each environment) is multiplied by ``n_envs``
        (:func:`~sb3_driqn.experiments.models.per_environment_schedule`); every other count is of environment
        steps. Part of the run's identity: a checkpoint of another ``n_envs`` is not resumed
    :return: a JSON-ready record: final summaries per strategy, timings, QP statistics (DRIQN), skipped steps
    """
    spec = resolve_run_spec(
        algo,
        env_id=env_id,
        env_kwargs=env_kwargs,
        seed=seed,
        total_timesteps=total_timesteps,
        hyperparams_file=hyperparams_file,
        overrides=overrides,
        eval_freq=eval_freq,
        n_eval_scenarios=n_eval_scenarios,
        eval_suite_seed=eval_suite_seed,
        n_heldout_scenarios=n_heldout_scenarios,
        heldout_suite_seed=heldout_suite_seed,
        strategies=strategies,
        tensorboard_log=tensorboard_log,
        num_threads=num_threads,
        eval_n_envs=eval_n_envs,
        verbose=verbose,
        checkpoint_freq=checkpoint_freq,
        keep_checkpoints=keep_checkpoints,
        gym_packages=gym_packages,
        n_eval_episodes=n_eval_episodes,
        n_envs=n_envs,
        hyperparams_preset=hyperparams_preset,
    )
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    if num_threads is not None:
        th.set_num_threads(int(num_threads))
    if resume and not extend and list_checkpoints(output_dir / CHECKPOINT_DIR):
        return _resume_from_checkpoint(spec, output_dir, progress_bar)
    if extend:
        return _extend_finished_run(spec, output_dir, progress_bar)
    return _train_new_run(spec, output_dir, progress_bar)


def _train_new_run(spec: RunSpec, output_dir: Path, progress_bar: bool) -> dict[str, Any]:
    """A run from its first step: a new model from the spec's hyperparameters."""
    env = make_training_env(_env_factory(spec), spec.arguments.n_envs)
    model, constructor_arguments = build_model_from_arguments(
        spec.algo,
        env,
        spec.arguments,
        spec.env_id,
        seed=spec.seed,
        tensorboard_log=spec.tensorboard_log,
        verbose=spec.verbose,
    )
    hyperparams = {key: repr(value) for key, value in constructor_arguments.items()}
    callbacks = _start_run(spec, output_dir, env, hyperparams)
    started = time.time()
    logger = training_logger(output_dir, spec.verbose, spec.tensorboard_log, None, _tb_log_name(spec))
    if logger is not None:
        model.set_logger(logger)
    model.learn(spec.total_timesteps, callback=callbacks or None, progress_bar=progress_bar)
    return _finish_run(spec, output_dir, model, env, hyperparams, started, resumed_from=None, extended_from=None)


def _check_checkpoint_hyperparameters(spec: RunSpec, output_dir: Path, manifest: Mapping[str, Any]) -> None:
    """Refuse to resume a checkpoint whose hyperparameters' hash is not that of the run's entry as this version
    reads it (its file, or its packaged preset, changed since the run started): the run would go on recorded under
    hyperparameters it was not trained with. A checkpoint of an earlier version, without an identity, is not
    compared."""
    written = manifest.get("run_identity")
    if not isinstance(written, Mapping) or spec.identity is None or "hyperparams_sha256" not in written:
        return
    if written["hyperparams_sha256"] != spec.identity["hyperparams_sha256"]:
        source = spec.config["hyperparams_file"] or f"the packaged preset {spec.config['hyperparams_preset']!r}"
        raise ValueError(
            f"{output_dir}: the checkpoint's hyperparameters' SHA-256 {written['hyperparams_sha256'][:12]}... is not "
            f"that of the run's entry in {source} as this version reads it ({spec.identity['hyperparams_sha256'][:12]}"
            "...): the hyperparameters changed since the run started; resume it with the version that started it, "
            "or start it anew (`sb3-driqn train ... --overwrite`)"
        )


def _resume_from_checkpoint(spec: RunSpec, output_dir: Path, progress_bar: bool) -> dict[str, Any]:
    """An unfinished run from its last checkpoint: model, buffer, environments and random states come from it."""
    checkpoint_dir = output_dir / CHECKPOINT_DIR
    manifest = checkpoint_summary(checkpoint_dir)
    _check_checkpoint_n_envs(spec, manifest)
    _check_checkpoint_hyperparameters(spec, output_dir, manifest)
    env = _env_factory(spec)()  # only to tell its kind: the checkpoint has the training envs
    hyperparams = read_run_config(output_dir).get("hyperparams", {})
    callbacks = _start_run(spec, output_dir, env, hyperparams)
    started = time.time()
    resumed_from = int(manifest["num_timesteps"])
    model = resume_training(
        checkpoint_dir,
        spec.total_timesteps,
        callback=callbacks,
        device="cpu",
        progress_bar=progress_bar,
        keep_checkpointing=False,
        logger=training_logger(output_dir, spec.verbose, spec.tensorboard_log, resumed_from, _tb_log_name(spec)),
    )
    return _finish_run(spec, output_dir, model, env, hyperparams, started, resumed_from=resumed_from, extended_from=None)


def _check_checkpoint_n_envs(spec: RunSpec, manifest: Mapping[str, Any]) -> None:
    """A checkpoint holds its training environments: resumed with another ``n_envs`` it would go on with its own
    number of them under the other schedule. Refused in one line (a checkpoint written before the manifest had
    ``n_envs`` is of one environment: more were refused then)."""
    written = int(manifest.get("n_envs", 1))
    if written != spec.arguments.n_envs:
        raise ValueError(
            f"n_envs={spec.arguments.n_envs}: the checkpoint {manifest.get('path')} is of a run of n_envs={written} "
            f"(its training environments are saved in it); resume it with n_envs={written}, or start a new run in "
            "another output directory"
        )


def _extend_finished_run(spec: RunSpec, output_dir: Path, progress_bar: bool) -> dict[str, Any]:
    """A finished run continued from its ``model.zip`` to a larger total (a new replay buffer, new episodes)."""
    if not (output_dir / MODEL_FILE).is_file():
        raise ValueError(f"extend=True: {output_dir} has no {MODEL_FILE} to continue (the run has not finished)")
    saved_envs = int(read_model_data(output_dir / MODEL_FILE).get("n_envs", 1))
    if saved_envs != spec.arguments.n_envs:
        raise ValueError(
            f"n_envs={spec.arguments.n_envs}: the finished run in {output_dir} was trained with n_envs={saved_envs} "
            f"(its gradient steps per training round are set for that many); extend it with n_envs={saved_envs}"
        )
    env = make_training_env(_env_factory(spec), spec.arguments.n_envs)
    model = load_model(output_dir / MODEL_FILE, spec.algo, env=env)
    extended_from = int(model.num_timesteps)
    if spec.total_timesteps <= extended_from:
        raise ValueError(
            f"total_timesteps={spec.total_timesteps} does not extend the run in {output_dir}, which has finished at "
            f"{extended_from} steps; give a larger total (--timesteps)"
        )
    model.verbose, model.tensorboard_log = spec.verbose, spec.tensorboard_log
    # new episodes and exploration draws, not a replay of the run's first ones
    model.set_random_seed(spec.seed + extended_from)
    # the replay buffer starts empty: refill it before the first gradient step, as the run did at its start
    model.learning_starts = extended_from + spec.learning_starts
    hyperparams = read_run_config(output_dir).get("hyperparams", {})
    callbacks = _start_run(spec, output_dir, env, hyperparams)
    for callback in callbacks:
        if isinstance(callback, NavigationEvalCallback | ReturnEvalCallback):  # continue evaluations.npz
            callback.resume = True
    started = time.time()
    logger = training_logger(output_dir, spec.verbose, spec.tensorboard_log, extended_from, _tb_log_name(spec))
    if logger is not None:
        model.set_logger(logger)
    model.learn(
        spec.total_timesteps - extended_from, callback=callbacks or None, progress_bar=progress_bar, reset_num_timesteps=False
    )
    return _finish_run(spec, output_dir, model, env, hyperparams, started, resumed_from=None, extended_from=extended_from)


def _start_run(spec: RunSpec, output_dir: Path, env: Any, hyperparams: Mapping[str, Any]) -> list[Any]:
    """Record the run's arguments in ``run_config.json`` and build its callbacks: the periodic evaluation (on a
    navigation environment with ``eval_freq > 0``) and the checkpoints (``checkpoint_freq > 0``)."""
    record = {
        **spec.config,
        "frame_stack": spec.arguments.frame_stack,
        "n_envs": spec.arguments.n_envs,
        "hyperparams": dict(hyperparams),
    }
    if spec.identity is not None:
        record["run_identity"] = spec.identity
    atomic_write_json(output_dir / RUN_CONFIG_FILE, to_jsonable(record))
    callbacks: list[Any] = []
    if is_navigation_env(env) and spec.eval_freq > 0:
        env_factory = _env_factory(spec)
        callbacks.append(
            navigation_callback(
                output_dir,
                env_factory,
                spec.strategies,
                spec.eval_freq,
                spec.n_eval_scenarios,
                spec.eval_suite_seed,
                spec.eval_n_envs,
                spec.verbose,
            )
        )
    elif spec.eval_freq > 0:  # any other environment: SB3's measure, the mean return of greedy episodes
        callbacks.append(
            ReturnEvalCallback(
                _env_factory(spec),
                spec.eval_freq,
                int(spec.n_eval_episodes or spec.n_eval_scenarios or 1),
                spec.eval_suite_seed,
                log_path=output_dir,
                verbose=spec.verbose,
            )
        )
    if spec.checkpoint_freq > 0:
        # a checkpoint at the end only when it is kept (to continue the finished run exactly); model.zip is written then
        callbacks.append(
            TrainingCheckpointCallback(
                spec.checkpoint_freq,
                output_dir / CHECKPOINT_DIR,
                save_on_training_end=spec.keep_checkpoints,
                run_identity=spec.identity,
            )
        )
    return callbacks


def _finish_run(
    spec: RunSpec,
    output_dir: Path,
    model: Any,
    env: Any,
    hyperparams: Mapping[str, Any],
    started: float,
    *,
    resumed_from: int | None,
    extended_from: int | None,
) -> dict[str, Any]:
    """Save ``model.zip``, make the final (and held-out) evaluations, drop the checkpoints unless kept; the record."""
    train_time = time.time() - started
    model.learning_starts = spec.learning_starts  # an extension waited longer; model.zip keeps the run's setting
    # SB3 dumps every log_interval episodes: write the steps since the last dump too (dump_logs in recent SB3,
    # _dump_logs in older releases)
    (getattr(model, "dump_logs", None) or model._dump_logs)()
    with atomic_output_path(output_dir / MODEL_FILE) as temporary:
        model.save(temporary)
    steps_done = max(spec.total_timesteps - (resumed_from or extended_from or 0), 0)
    record: dict[str, Any] = {
        "algo": spec.algo,
        "env_id": spec.env_id,
        "env_kwargs": spec.env_kwargs,
        "seed": spec.seed,
        "total_timesteps": spec.total_timesteps,
        "resumed_from": resumed_from,
        "extended_from": extended_from,
        "learning_starts": spec.learning_starts,
        "frame_stack": spec.arguments.frame_stack,
        "n_envs": spec.arguments.n_envs,
        "train_time_s": train_time,
        "steps_per_second": steps_done / train_time if train_time > 0 and steps_done > 0 else None,
        "hyperparams": dict(hyperparams),
        "model": str(output_dir / MODEL_FILE),
        "qp": _qp_statistics(model),
        "guard": _guard_statistics(model),
    }
    if is_navigation_env(env):
        heldout = spec.n_heldout_scenarios > 0
        record.update(
            final_and_heldout(
                model,
                spec.strategies,
                _env_factory(spec),
                output_dir,
                spec.n_eval_scenarios,
                spec.eval_suite_seed,
                spec.n_heldout_scenarios,
                spec.heldout_suite_seed,
                spec.eval_n_envs,
                sonar_env_factory=(
                    sonar_reliance_env_factory(spec.env_id, spec.env_kwargs, spec.arguments.frame_stack) if heldout else None
                ),
                noisy_blanked_env_factory=(
                    noisy_sonar_blanked_env_factory(spec.env_id, spec.env_kwargs, spec.arguments.frame_stack)
                    if heldout
                    else None
                ),
            )
        )
    else:
        record.update(_final_return_evaluation(spec, model, output_dir))
    env.close()
    checkpoint_dir = output_dir / CHECKPOINT_DIR
    if not spec.keep_checkpoints and checkpoint_dir.is_dir():
        shutil.rmtree(checkpoint_dir, ignore_errors=True)
    return record


def _final_return_evaluation(spec: RunSpec, model: Any, output_dir: Path) -> dict[str, Any]:
    """The final evaluation off the navigation task: ``final_evaluation.json`` (every episode's return and length)
    and ``record["final"]`` (mean and std of the return per strategy); ``record["evaluation"] = "return"``."""
    episodes = int(spec.n_eval_episodes or spec.n_eval_scenarios or 1)
    evaluations = return_evaluation(model, _env_factory(spec), episodes, spec.eval_suite_seed)
    atomic_write_json(output_dir / FINAL_EVALUATION_FILE, evaluations)
    return {"evaluation": "return", "final": {strategy: value["summary"] for strategy, value in evaluations.items()}}


def _tb_log_name(spec: RunSpec) -> str:
    return algorithm_class(spec.algo).__name__


def _env_factory(spec: RunSpec) -> Any:
    """The run's environment: its id and arguments, with the history of its hyperparameters (``frame_stack``)."""
    return make_env_factory(spec.env_id, spec.env_kwargs, spec.arguments.frame_stack)


def _guard_statistics(model: Any) -> dict[str, Any]:
    """The numerical guard's count: gradient steps skipped for a non-finite loss or gradient."""
    return {"skipped_steps": int(getattr(model, "n_skipped_steps", 0)), "gradient_steps": int(model._n_updates)}


def _qp_statistics(model: Any) -> dict[str, Any] | None:
    """DRIQN's QP counts (gradient steps and solver fallbacks); ``None`` for other models."""
    if not hasattr(model, "n_qp_fallbacks"):
        return None
    return {"gradient_steps": int(model._n_updates), "fallbacks": int(model.n_qp_fallbacks), "backend": model.qp_backend}


@dataclass(frozen=True)
class ResumePlan:
    """How :func:`resume_run` continues a run directory.

    :param mode: ``"checkpoint"`` (exactly, from the last checkpoint: model, replay buffer, environments, random
        states) or ``"model"`` (a finished run without a checkpoint, from its ``model.zip``)
    :param from_timesteps: the steps done so far (of the checkpoint, or of the finished model)
    :param total_timesteps: the total the run will have
    :param first_gradient_step_after: no gradient step is made until this many steps (``learning_starts``; for
        ``"model"``, ``from_timesteps`` plus ``learning_starts``: the new replay buffer is refilled first)
    :param config: the arguments of :func:`train_and_evaluate` (from ``run_config.json``)
    """

    mode: str
    from_timesteps: int
    total_timesteps: int
    first_gradient_step_after: int
    config: dict[str, Any]


def plan_resume(output_dir: str | os.PathLike, *, total_timesteps: int | None = None) -> ResumePlan:
    """What :func:`resume_run` will do in ``output_dir`` (nothing is trained or written).

    :raises ValueError: not a run directory, nothing to resume from, or a finished run and no larger
        ``total_timesteps``
    """
    output_dir = Path(output_dir)
    if not output_dir.is_dir():
        raise ValueError(f"run directory {output_dir} does not exist")
    config_path = output_dir / RUN_CONFIG_FILE
    if not config_path.is_file():
        raise ValueError(f"{output_dir} is not a run directory of `sb3-driqn train` (it has no {RUN_CONFIG_FILE})")
    config = read_json(config_path)
    if not isinstance(config, dict):
        raise ValueError(
            f"{config_path} is damaged: it holds {type(config).__name__ if config is not None else 'null'}, not the "
            "arguments of the run (a JSON object); the run cannot be resumed from it"
        )
    config.pop("hyperparams", None)
    # a run written before the presets split records none: it used what the paper preset holds now
    config["hyperparams_preset"] = recorded_preset(config)
    import_gym_packages(config.get("gym_packages"))  # the packages that register the run's environment id
    recorded_identity = config.pop("run_identity", None)
    config.pop("frame_stack", None)  # a record: the history is the hyperparameters' (overrides, file)
    config.pop("n_envs", None)  # a record too: the number of environments is the hyperparameters' (overrides, file)
    has_checkpoint = bool(list_checkpoints(output_dir / CHECKPOINT_DIR))
    manifest = checkpoint_summary(output_dir / CHECKPOINT_DIR) if has_checkpoint else None
    if manifest is not None:
        check_run_identity(output_dir, recorded_identity, manifest)
    checkpoint_steps = int(manifest["num_timesteps"]) if manifest is not None else None
    model_path = output_dir / MODEL_FILE
    finished_steps = int(read_model_data(model_path).get("num_timesteps", 0)) if model_path.is_file() else None
    if checkpoint_steps is None and finished_steps is None:
        raise ValueError(
            f"{output_dir} has no checkpoint to resume from and no {MODEL_FILE} to extend; checkpoints are written "
            f"every {config.get('checkpoint_freq')} steps into {output_dir / CHECKPOINT_DIR}"
        )
    missing = [key for key in ("algo", "env_id", "total_timesteps") if key not in config]
    if missing:
        raise ValueError(
            f"{config_path} is damaged: it lacks {', '.join(missing)}, so it does not say how the run was started; "
            "the run cannot be resumed from it"
        )
    total = int(total_timesteps if total_timesteps is not None else config["total_timesteps"])
    _, learning_starts = training_budget(
        config["algo"],
        config["env_id"],
        total_timesteps=total,
        hyperparams_file=config.get("hyperparams_file"),
        overrides=config.get("overrides"),
        hyperparams_preset=config["hyperparams_preset"],
    )
    config["total_timesteps"] = total
    if finished_steps is not None and (checkpoint_steps is None or checkpoint_steps <= finished_steps):
        if total <= finished_steps:  # a checkpoint newer than model.zip is an interrupted extension: resume that
            raise ValueError(
                f"the run in {output_dir} has finished at {finished_steps} steps (its model is {MODEL_FILE}); give "
                f"--timesteps larger than {finished_steps} to extend it"
            )
        if checkpoint_steps != finished_steps:  # no checkpoint of the end (--keep-checkpoints writes one)
            return ResumePlan("model", finished_steps, total, finished_steps + learning_starts, config)
    return ResumePlan("checkpoint", int(checkpoint_steps), total, learning_starts, config)


def resume_run(
    output_dir: str | os.PathLike, *, total_timesteps: int | None = None, progress_bar: bool = False
) -> dict[str, Any]:
    """Continue a run of :func:`train_and_evaluate` (``sb3-driqn train --resume``).

    An unfinished run (killed, interrupted) continues from its last checkpoint, exactly as if it had not stopped.
    A finished run is extended to a larger ``total_timesteps``: exactly from the checkpoint written at its end when
    it was trained with ``keep_checkpoints=True``, else from its ``model.zip`` (network weights, optimizer state,
    counters and evaluation history restored; a new replay buffer, refilled with ``learning_starts`` steps before
    the first gradient step; new episodes). In both cases the schedules (learning rate, exploration) are those of a
    run of the new total. :func:`plan_resume` says which, before anything runs.

    :param output_dir: the run's directory (with ``run_config.json``, and ``checkpoints/`` or ``model.zip``)
    :param total_timesteps: a new total number of steps (default: the run's; required to extend a finished run)
    :param progress_bar: show SB3's progress bar
    :raises ValueError: not a run directory, nothing to resume from, or a finished run and no larger total
    """
    plan = plan_resume(output_dir, total_timesteps=total_timesteps)
    return train_and_evaluate(
        output_dir=Path(output_dir),
        progress_bar=progress_bar,
        resume=plan.mode == "checkpoint",
        extend=plan.mode == "model",
        **plan.config,
    )


def training_logger(
    output_dir: Path, verbose: int, tensorboard_log: str | None, resumed_from: int | None, tb_log_name: str = "run"
) -> Any:
    """SB3's logger writing the training log (``train/*``, ``rollout/*``: for DRIQN the lambda and the per-group
    losses) to ``output_dir/progress.csv``, to stdout if ``verbose``, and with ``tensorboard_log`` to a new
    ``<tensorboard_log>/<tb_log_name>_<n>`` folder as SB3 names them (the CSV is written then too, so that an
    extended run keeps its earlier log). A resumed run moves the interrupted process's file (its rows up to the interruption,
    some of them past the checkpoint it resumes from) to ``progress-until-<steps>.csv``, ``<steps>`` being the
    checkpoint's step count, since SB3's CSV writer starts its file anew. A run resumed from the same checkpoint
    twice (its previous attempt stopped before the next checkpoint) already has that file, which holds its log up
    to the checkpoint: it is kept, and the previous attempt's rows, all after the checkpoint and redone now, go to
    ``progress-until-<steps>.retry<n>.csv``, which :func:`~sb3_driqn.experiments.plots.read_run_progress` skips."""
    progress = output_dir / PROGRESS_FILE
    if resumed_from is not None and progress.is_file():
        target = output_dir / f"progress-until-{resumed_from}.csv"
        retry = 0
        while target.exists():  # never overwrite an earlier segment: it may be the only log of those steps
            retry += 1
            target = output_dir / f"progress-until-{resumed_from}.retry{retry}.csv"
        os.replace(progress, target)
    formats = [make_output_format("csv", str(output_dir))]
    if verbose:
        formats.append(make_output_format("stdout", str(output_dir)))
    if tensorboard_log is not None:
        run = f"{tb_log_name}_{get_latest_run_id(tensorboard_log, tb_log_name) + 1}"
        formats.append(make_output_format("tensorboard", os.path.join(tensorboard_log, run)))
    return Logger(folder=str(output_dir), output_formats=formats)


def execute_run(unit: SweepUnit, run_dir: Path) -> dict[str, Any]:
    """The run function of reproduction sweeps: one unit of :func:`~sb3_driqn.experiments.presets.build_units`.

    :param unit: the unit (its config says method, noise setting, seed, budget and evaluation protocol)
    :param run_dir: its directory
    :return: the record stored as the run's ``result.json``: method, setting, seed and ``final`` (the summary
        per strategy of the final evaluation; key ``"none"`` for planners)
    """
    config = unit.config
    method = get_method(config["method"])
    setting = NoiseSetting.from_json(config["setting"])
    common = {
        "env_id": setting.env_id,
        "env_kwargs": setting.env_kwargs,
        "n_eval_scenarios": int(config["n_eval_scenarios"]),
        "eval_suite_seed": int(config["eval_suite_seed"]),
        "n_heldout_scenarios": int(config.get("n_heldout_scenarios", 0)),
        "heldout_suite_seed": int(config.get("heldout_suite_seed", DEFAULT_HELDOUT_SUITE_SEED)),
    }
    if not method.trained:
        record = evaluate_planner(method.algo, run_dir, **common)
    else:
        overrides = {**config.get("hyperparam_overrides", {}), **config.get("algo_kwargs", {})}
        if "frame_stack" in config:  # the units of a history (a method's frame_stack, reproduce --frame-stack)
            overrides["frame_stack"] = int(config["frame_stack"])
        if "n_envs" in config:  # reproduce --n-envs: training environments side by side
            overrides["n_envs"] = int(config["n_envs"])
        record = train_and_evaluate(
            method.algo,
            run_dir,
            hyperparams_preset=PAPER_PRESET,  # the reproduction's methods are the paper's entries plus their changes
            seed=int(config["seed"]),
            total_timesteps=int(config["total_timesteps"]),
            overrides=overrides,
            eval_freq=int(config["eval_freq"]),
            strategies=[strategy for strategy in config["strategies"] if strategy is not None],
            checkpoint_freq=int(config.get("checkpoint_freq", DEFAULT_CHECKPOINT_FREQ)),
            resume=True,  # an unfinished run of an earlier sweep continues from its checkpoint
            **common,
        )
    return {"method": method.name, "setting": setting.to_json(), "seed": int(config["seed"]), **record}
