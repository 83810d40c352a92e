"""Run the experiments: train one method (or evaluate one planner) and write its files; collect runs into tables.

:func:`train_and_evaluate` is one training run as ``sb3-driqn train`` does it: build the environment and the
model from the packaged hyperparameter files, train with :class:`~sb3_driqn.navigation.callbacks.NavigationEvalCallback`
(an evaluation on the fixed suite every ``eval_freq`` steps, for each strategy), save the model and a final
evaluation (with trajectories). :func:`execute_run` runs one :class:`~sb3_driqn.experiments.sweep.SweepUnit`
of :func:`~sb3_driqn.experiments.presets.build_units` in its directory, and is the run function of the
reproduction sweeps; :func:`collect_table` turns the finished runs into the rows of a paper table, and
:func:`reproduce` does everything: sweep, tables (markdown and LaTeX), figures.

Files of a run directory (besides the sweep's ``unit.json``, ``status.json``, ``result.json``, ``done``):
``model.zip`` (trained methods), ``evaluations.*`` (the evaluation history written by the callback),
``final_evaluation.json`` (per strategy: the summary and every episode with its trajectory), ``progress.csv``
(SB3's training log: losses; for DRIQN the QP weights lambda and the per-group losses); with a held-out suite
``heldout_evaluation.json`` (every held-out scenario under every noise condition) and
``heldout_sonar_reliance.json`` (every held-out scenario with clean observations and with the sonar blanked).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from sb3_driqn.common.io import atomic_output_path, atomic_write_json, atomic_write_text
from sb3_driqn.experiments.presets import (
    METHODS,
    NoiseSetting,
    ProtocolPreset,
    TableSpec,
    build_units,
    get_method,
    get_table,
)
from sb3_driqn.experiments.sweep import SweepSummary, SweepUnit, load_results, run_sweep

__all__ = [
    "TRAINABLE_ALGOS",
    "PLANNERS",
    "ReproductionResult",
    "algorithm_class",
    "build_model",
    "check_env_id",
    "collect_table",
    "detect_algorithm",
    "evaluate_planner",
    "execute_run",
    "load_model",
    "make_env_factory",
    "model_file",
    "render_tables",
    "reproduce",
    "sonar_reliance_env_factory",
    "row_summaries",
    "ResumePlan",
    "plan_resume",
    "resume_run",
    "train_and_evaluate",
    "trained_environment",
    "training_budget",
]

#: Learning algorithms by ``--algo`` name.
TRAINABLE_ALGOS = ("dqn", "iqn", "driqn")
#: Planners by ``--planner`` name.
PLANNERS = ("apf", "bug")
METHOD_ORDER = tuple(METHODS)
MODEL_FILE = "model.zip"
FINAL_EVALUATION_FILE = "final_evaluation.json"
#: Where a training run keeps its checkpoints, and the file that records how it was started (for ``--resume``).
CHECKPOINT_DIR = "checkpoints"
RUN_CONFIG_FILE = "run_config.json"
#: The training log (SB3's logger in CSV): losses, exploration rate, for DRIQN lambda and the group losses.
PROGRESS_FILE = "progress.csv"
DEFAULT_CHECKPOINT_FREQ = 50_000
HELDOUT_EVALUATION_FILE = "heldout_evaluation.json"
#: The sonar-reliance diagnostic of the final model on the held-out suite (clean observations, sonar blanked).
HELDOUT_SONAR_FILE = "heldout_sonar_reliance.json"
#: How the held-out evaluations assign the noise: every scenario under every condition (the paired grid).
HELDOUT_NOISE_GROUPS = "all"
#: Where table cells come from: the final evaluation on the suite, or the one on the held-out suite.
TABLE_SOURCES = ("final", "heldout")


def algorithm_class(algo: str) -> type:
    """The class of ``algo`` (``"dqn"``, ``"iqn"``, ``"driqn"``)."""
    if algo == "dqn":
        from stable_baselines3 import DQN

        return DQN
    if algo == "iqn":
        from sb3_driqn.iqn import IQN

        return IQN
    if algo == "driqn":
        from sb3_driqn.driqn import DRIQN

        return DRIQN
    raise ValueError(f"algo={algo!r} is not a learning algorithm; choose one of {list(TRAINABLE_ALGOS)}")


def detect_algorithm(path: str | os.PathLike) -> str:
    """Which of our algorithms saved the model file ``path`` (from the parameters stored in the zip).

    :raises FileNotFoundError: no such file
    :raises ValueError: not a Stable-Baselines3 model file, or a model of another algorithm
    """
    from sb3_driqn.iqn.iqn import read_model_data

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model file {path} does not exist")
    data = read_model_data(path)
    policy_module = str(data.get("policy_class", {}).get("__module__", ""))
    if "qp_backend" in data or "substitution" in data:
        return "driqn"
    if "n_cosines" in data or policy_module.startswith("sb3_driqn.iqn"):
        return "iqn"
    if policy_module.startswith("stable_baselines3.dqn"):
        return "dqn"
    raise ValueError(
        f"{path} holds a model of another algorithm (policy {policy_module or 'unknown'}); "
        f"sb3-driqn loads {list(TRAINABLE_ALGOS)}"
    )


def load_model(path: str | os.PathLike, algo: str | None = None, env: Any = None, device: str = "cpu") -> Any:
    """Load a saved DQN, IQN or DRIQN model (``algo`` detected from the file when ``None``).

    :raises FileNotFoundError: no such file
    :raises ValueError: a file that is not a model of these algorithms
    """
    detected = detect_algorithm(path)
    if algo is not None and algo != detected:
        article = "an" if detected.upper()[0] in "AEFHILMNORSX" else "a"  # initialisms: "an IQN", "a DQN"
        raise ValueError(
            f"model file {path} holds {article} {detected.upper()} model, not {algo.upper()}; use --algo {detected}"
        )
    return algorithm_class(detected).load(path, env=env, device=device)


def model_file(path: str | os.PathLike) -> Path:
    """The model file meant by ``path``: the file itself, or a run directory's ``model.zip``.

    :raises FileNotFoundError: no such file, or a directory without ``model.zip``
    """
    path = Path(path)
    if not path.is_dir():
        if not path.is_file():
            raise FileNotFoundError(f"model file {path} does not exist")
        return path
    if (path / MODEL_FILE).is_file():
        return path / MODEL_FILE
    if not (path / RUN_CONFIG_FILE).is_file():
        raise FileNotFoundError(f"directory {path} has no {MODEL_FILE} (it is not the directory of a finished run)")
    best = " (its best checkpoint so far is best_model.zip)" if (path / "best_model.zip").is_file() else ""
    raise FileNotFoundError(f"run directory {path} has no {MODEL_FILE}: the run has not finished{best}")


def trained_environment(path: str | os.PathLike) -> tuple[str, dict[str, Any], Path] | None:
    """``(env_id, env_kwargs, source)``: the environment the model file ``path`` was trained on, read from its run
    directory (``run_config.json`` or ``train_summary.json`` beside it, or above a ``checkpoints/`` folder) or
    from a ``models.json`` manifest beside it (the shipped models); ``None`` when none of them says.
    """
    path = Path(path)
    folders = [path.parent]
    for parent in path.parents:
        if parent.name == CHECKPOINT_DIR:  # checkpoints/checkpoint_<steps>/model.zip
            folders.append(parent.parent)
            break
    for folder in folders:
        for name in (RUN_CONFIG_FILE, "train_summary.json"):
            try:
                record = _read_json_file(folder / name) if (folder / name).is_file() else None
            except ValueError:
                record = None
            if isinstance(record, Mapping) and isinstance(record.get("env_id"), str):
                return record["env_id"], dict(record.get("env_kwargs") or {}), folder / name
    manifest = path.parent / "models.json"
    if manifest.is_file():
        try:
            entries = _read_json_file(manifest).get("models", {})
        except (ValueError, AttributeError):
            entries = {}
        for entry in entries.values() if isinstance(entries, Mapping) else ():
            if isinstance(entry, Mapping) and entry.get("file") == path.name and isinstance(entry.get("env_id"), str):
                return entry["env_id"], dict(entry.get("env_kwargs") or {}), manifest
    return None


def check_env_id(env_id: str) -> None:
    """``ValueError`` (with the closest registered id) when ``env_id`` is not registered (``usv_nav`` ids included)."""
    import gymnasium as gym
    import usv_nav  # noqa: F401

    if env_id not in gym.registry:
        import difflib

        close = difflib.get_close_matches(env_id, list(gym.registry), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ValueError(f"env={env_id!r} is not a registered Gymnasium id{hint}")


def make_env_factory(env_id: str, env_kwargs: Mapping[str, Any] | None = None) -> Callable[[], Any]:
    """A function building ``gymnasium.make(env_id, **env_kwargs)`` (``usv_nav`` imported so its ids exist)."""
    import gymnasium as gym

    check_env_id(env_id)
    env_kwargs = dict(env_kwargs or {})

    def factory() -> Any:
        try:
            return gym.make(env_id, **env_kwargs)
        except TypeError as error:  # an unknown keyword: say which, not where deep in gymnasium it surfaced
            message = str(error).split(" was raised from the environment creator")[0]
            raise ValueError(f"env_kwargs {env_kwargs} are not accepted by {env_id}: {message}") from error

    return factory


def _is_navigation_env(env: Any) -> bool:
    return isinstance(getattr(env.unwrapped, "observation_channels", None), Mapping)


def build_model(
    algo: str,
    env: Any,
    *,
    env_id: str,
    hyperparams_file: str | os.PathLike | None = None,
    overrides: Mapping[str, Any] | None = None,
    seed: int | None = None,
    tensorboard_log: str | None = None,
    verbose: int = 0,
    device: str = "cpu",
) -> tuple[Any, dict[str, Any]]:
    """The model of ``algo`` for ``env`` with the hyperparameters of ``env_id``'s entry (plus ``overrides``).

    :return: the model and the constructor arguments it got (for the record)
    """
    from sb3_driqn.hyperparams import load_hyperparams, model_arguments

    entry = load_hyperparams(algo, env_id, hyperparams_file)
    arguments = model_arguments(entry, overrides)
    kwargs = {**arguments.kwargs, "seed": seed, "tensorboard_log": tensorboard_log, "verbose": verbose, "device": device}
    try:
        model = algorithm_class(algo)(arguments.policy, env, **kwargs)
    except TypeError as error:  # an unknown hyperparameter name
        raise ValueError(f"hyperparameters for {algo.upper()} on {env_id} are not accepted: {error}") from error
    return model, {"policy": arguments.policy, **kwargs}


def _final_evaluation(
    policy: Any,
    strategies: Sequence[str],
    env_factory: Callable[[], Any],
    n_eval_scenarios: int,
    eval_suite_seed: int,
    n_envs: int | None,
    noise_groups: str = "round_robin",
    return_trajectories: bool = True,
) -> dict[str, Any]:
    """Evaluate ``policy`` on the suite for each strategy (``noise_groups="all"``: every scenario under every
    condition), keeping trajectories unless told not to."""
    import usv_nav

    from sb3_driqn.navigation.evaluation import evaluate_navigation

    scenarios = usv_nav.make_eval_suite(n_eval_scenarios, seed=eval_suite_seed)
    return {
        strategy: evaluate_navigation(
            policy,
            scenarios,
            strategy=strategy,
            seed=eval_suite_seed,
            n_envs=n_envs,
            return_trajectories=return_trajectories,
            noise_groups=noise_groups,
            env_factory=env_factory,
        )
        for strategy in strategies
    }


def sonar_reliance_env_factory(env_id: str, env_kwargs: Mapping[str, Any] | None = None) -> Callable[[], Any]:
    """The environment of the sonar-reliance diagnostic for a run on ``env_id``: the same simulator, under the
    conditions ``none`` (clean) and ``sonar_blanked`` (every beam "no reflection") instead of the run's noise.

    :param env_id: the run's Gymnasium id (a ``usv_nav/MarineNavNoisy-*`` id or a simulator id)
    :param env_kwargs: the run's environment arguments (its noise options are replaced)
    """
    import gymnasium as gym
    from usv_nav.noise import BASE_ENV_ID

    from sb3_driqn.navigation.evaluation import SONAR_RELIANCE_NOISE

    check_env_id(env_id)
    kwargs = dict(env_kwargs or {})
    spec = gym.spec(env_id)
    entry_point = spec.entry_point if isinstance(spec.entry_point, str) else getattr(spec.entry_point, "__name__", "")
    noise_options = ("noise", "level", "weights", "channels", "corrupt_empty_beams", "base_env_id")
    if str(entry_point).endswith("make_noisy_env"):
        noisy_id, base_env_id = env_id, kwargs.get("base_env_id", spec.kwargs.get("base_env_id", BASE_ENV_ID))
        kwargs = {key: value for key, value in kwargs.items() if key not in noise_options}
    else:
        noisy_id, base_env_id = "usv_nav/MarineNavNoisy-v0", env_id
    conditions = list(SONAR_RELIANCE_NOISE["conditions"])
    return make_env_factory(
        noisy_id, {**kwargs, "noise": conditions, "weights": None, "channels": None, "base_env_id": base_env_id}
    )


def heldout_sonar_reliance(
    policy: Any,
    strategies: Sequence[str],
    sonar_env_factory: Callable[[], Any],
    n_heldout_scenarios: int,
    heldout_suite_seed: int,
    n_envs: int | None = None,
) -> dict[str, Any]:
    """The sonar-reliance diagnostic on the held-out suite, per strategy: every scenario with clean observations and
    with the sonar blanked (:func:`~sb3_driqn.navigation.evaluation.sonar_reliance`); the evaluations."""
    return _final_evaluation(
        policy,
        strategies,
        sonar_env_factory,
        n_heldout_scenarios,
        heldout_suite_seed,
        n_envs,
        noise_groups="all",
        return_trajectories=False,
    )


def sonar_reliance_summary(evaluation: Any) -> dict[str, float]:
    """``{"SR_clean", "SR_blanked", "SR_drop"}`` of a sonar-reliance evaluation (an evaluation or its ``to_dict``)."""
    summary = evaluation["summary"] if isinstance(evaluation, Mapping) else evaluation.summary
    by_condition = summary.get("SR_by_condition") or {}
    if set(by_condition) != {"none", "sonar_blanked"}:
        raise ValueError(f"not a sonar-reliance evaluation: its conditions are {sorted(by_condition)}")
    clean, blanked = float(by_condition["none"]), float(by_condition["sonar_blanked"])
    return {"SR_clean": clean, "SR_blanked": blanked, "SR_drop": clean - blanked}


def _write_evaluations(path: Path, evaluations: Mapping[str, Any], trajectories: bool = True) -> None:
    atomic_write_json(
        path,
        {strategy: evaluation.to_dict(include_trajectories=trajectories) for strategy, evaluation in evaluations.items()},
        indent=None,
    )


def _final_and_heldout(
    policy: Any,
    strategies: Sequence[str],
    env_factory: Callable[[], Any],
    output_dir: Path,
    n_eval_scenarios: int,
    eval_suite_seed: int,
    n_heldout_scenarios: int,
    heldout_suite_seed: int,
    n_envs: int | None,
    summary_key: Callable[[str], str] = str,
    sonar_env_factory: Callable[[], Any] | None = None,
) -> dict[str, Any]:
    """Final evaluation on the suite (with trajectories) and, if asked, on the held-out suite (every scenario under
    every noise condition, :data:`HELDOUT_NOISE_GROUPS`) with the sonar-reliance diagnostic there (when
    ``sonar_env_factory`` is given); files and summaries."""
    record: dict[str, Any] = {}
    evaluations = _final_evaluation(policy, strategies, env_factory, n_eval_scenarios, eval_suite_seed, n_envs)
    _write_evaluations(output_dir / FINAL_EVALUATION_FILE, evaluations)
    record["final"] = {summary_key(strategy): evaluation.summary for strategy, evaluation in evaluations.items()}
    if n_heldout_scenarios > 0:
        heldout = _final_evaluation(
            policy,
            strategies,
            env_factory,
            n_heldout_scenarios,
            heldout_suite_seed,
            n_envs,
            noise_groups=HELDOUT_NOISE_GROUPS,
            return_trajectories=False,
        )
        _write_evaluations(output_dir / HELDOUT_EVALUATION_FILE, heldout, trajectories=False)
        record["heldout"] = {summary_key(strategy): evaluation.summary for strategy, evaluation in heldout.items()}
        if sonar_env_factory is not None:
            sonar = heldout_sonar_reliance(
                policy, strategies, sonar_env_factory, n_heldout_scenarios, heldout_suite_seed, n_envs
            )
            _write_evaluations(output_dir / HELDOUT_SONAR_FILE, sonar, trajectories=False)
            record["heldout_sonar"] = {
                summary_key(strategy): sonar_reliance_summary(evaluation) for strategy, evaluation in sonar.items()
            }
    return record


def evaluate_planner(
    planner: str,
    output_dir: str | os.PathLike,
    *,
    env_id: str = "usv_nav/MarineNavNoisy-v0",
    env_kwargs: Mapping[str, Any] | None = None,
    n_eval_scenarios: int = 15,
    eval_suite_seed: int = 20_240_601,
    n_heldout_scenarios: int = 0,
    heldout_suite_seed: int = 90_210_357,
    n_envs: int | None = None,
) -> dict[str, Any]:
    """Evaluate the APF or Bug planner on the suite (and the held-out suite when ``n_heldout_scenarios > 0``:
    every scenario under every condition, and the sonar-reliance diagnostic); write ``final_evaluation.json`` (and
    ``heldout_evaluation.json``, ``heldout_sonar_reliance.json``); return the result record. ``n_envs``:
    environments side by side (``None``: one per episode)."""
    from usv_nav.planners import make_planner

    if planner not in PLANNERS:
        raise ValueError(f"planner={planner!r} is not a planner; choose one of {list(PLANNERS)}")
    output_dir = Path(output_dir)
    started = time.time()
    record = _final_and_heldout(
        make_planner(planner),
        ["greedy"],
        make_env_factory(env_id, env_kwargs),
        output_dir,
        n_eval_scenarios,
        eval_suite_seed,
        n_heldout_scenarios,
        heldout_suite_seed,
        n_envs,
        summary_key=lambda strategy: "none",  # planners have no strategy: their summary is stored under "none"
        sonar_env_factory=sonar_reliance_env_factory(env_id, env_kwargs) if n_heldout_scenarios > 0 else None,
    )
    return {**record, "wall_time_s": time.time() - started}


def _guard_statistics(model: Any) -> dict[str, Any]:
    """The numerical guard's count: gradient steps skipped for a non-finite loss or gradient."""
    return {"skipped_steps": int(getattr(model, "n_skipped_steps", 0)), "gradient_steps": int(model._n_updates)}


def _qp_statistics(model: Any) -> dict[str, Any] | None:
    """DRIQN's QP counts (gradient steps and solver fallbacks); ``None`` for other models."""
    if not hasattr(model, "n_qp_fallbacks"):
        return None
    return {"gradient_steps": int(model._n_updates), "fallbacks": int(model.n_qp_fallbacks), "backend": model.qp_backend}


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
    n_eval_scenarios: int = 15,
    eval_suite_seed: int = 20_240_601,
    n_heldout_scenarios: int = 0,
    heldout_suite_seed: int = 90_210_357,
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
    :class:`~sb3_driqn.navigation.callbacks.NavigationEvalCallback`; on other environments (CartPole) no
    navigation evaluation is made.

    :param algo: ``"dqn"``, ``"iqn"`` or ``"driqn"``
    :param output_dir: where ``model.zip``, the evaluation history and ``final_evaluation.json`` go
    :param env_id: the Gymnasium id (its hyperparameter entry is used)
    :param env_kwargs: keyword arguments of the environment (default: the entry's ``env_kwargs``)
    :param seed: the training seed
    :param total_timesteps: training steps (default: the entry's ``n_timesteps``)
    :param hyperparams_file: another YAML file in the zoo format instead of the packaged one
    :param overrides: hyperparameters replacing the entry's
    :param eval_freq: evaluate every this many steps (0: only the final evaluation)
    :param n_eval_scenarios: size of the evaluation suite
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
    :return: a JSON-ready record: final summaries per strategy, timings, QP statistics (DRIQN), skipped steps
    """
    import shutil

    import torch as th
    from stable_baselines3.common.monitor import Monitor

    from sb3_driqn.common.checkpoint import (
        TrainingCheckpointCallback,
        checkpoint_summary,
        list_checkpoints,
        resume_training,
    )
    from sb3_driqn.common.io import to_jsonable
    from sb3_driqn.hyperparams import load_hyperparams, model_arguments

    if algo not in TRAINABLE_ALGOS:
        raise ValueError(f"algo={algo!r} is not a learning algorithm; choose one of {list(TRAINABLE_ALGOS)}")
    check_env_id(env_id)
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    if num_threads is not None:
        th.set_num_threads(int(num_threads))
    entry_arguments = model_arguments(load_hyperparams(algo, env_id, hyperparams_file), overrides)
    env_kwargs = dict(entry_arguments.env_kwargs if env_kwargs is None else env_kwargs)
    total_timesteps = int(total_timesteps if total_timesteps is not None else entry_arguments.n_timesteps)
    if total_timesteps < 1:
        raise ValueError(f"total_timesteps={total_timesteps!r} must be a positive integer")
    if isinstance(checkpoint_freq, bool) or not isinstance(checkpoint_freq, int) or checkpoint_freq < 0:
        raise ValueError(f"checkpoint_freq={checkpoint_freq!r} must be a non-negative integer (0: no checkpoints)")
    env_factory = make_env_factory(env_id, env_kwargs)
    checkpoint_dir = output_dir / CHECKPOINT_DIR
    resuming = resume and not extend and bool(list_checkpoints(checkpoint_dir))
    run_config_path = output_dir / RUN_CONFIG_FILE
    learning_starts = int(entry_arguments.kwargs.get("learning_starts", _default_learning_starts(algo)))
    extended_from = None
    if resuming:
        env = env_factory()  # only to tell what kind of environment it is; the checkpoint has the training envs
        hyperparams = _read_json_file(run_config_path).get("hyperparams", {}) if run_config_path.is_file() else {}
        model = None
    elif extend:
        if not (output_dir / MODEL_FILE).is_file():
            raise ValueError(f"extend=True: {output_dir} has no {MODEL_FILE} to continue (the run has not finished)")
        env = Monitor(env_factory())
        model = load_model(output_dir / MODEL_FILE, algo, env=env)
        extended_from = int(model.num_timesteps)
        if total_timesteps <= extended_from:
            raise ValueError(
                f"total_timesteps={total_timesteps} does not extend the run in {output_dir}, which has finished at "
                f"{extended_from} steps; give a larger total (--timesteps)"
            )
        model.verbose, model.tensorboard_log = verbose, tensorboard_log
        # new episodes and exploration draws, not a replay of the run's first ones
        model.set_random_seed(seed + extended_from)
        # the replay buffer starts empty: refill it before the first gradient step, as the run did at its start
        model.learning_starts = extended_from + learning_starts
        hyperparams = _read_json_file(run_config_path).get("hyperparams", {}) if run_config_path.is_file() else {}
    else:
        env = Monitor(env_factory())
        model, constructor_arguments = build_model(
            algo,
            env,
            env_id=env_id,
            hyperparams_file=hyperparams_file,
            overrides=overrides,
            seed=seed,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
        )
        hyperparams = {key: repr(value) for key, value in constructor_arguments.items()}
    supports_cvar = getattr(algorithm_class(algo), "supports_cvar", False)
    strategies = list(strategies or (("greedy", "adaptive") if supports_cvar else ("greedy",)))
    navigation = _is_navigation_env(env)
    run_config = {
        "algo": algo,
        "env_id": env_id,
        "env_kwargs": env_kwargs,
        "seed": seed,
        "total_timesteps": total_timesteps,
        "hyperparams_file": None if hyperparams_file is None else str(hyperparams_file),
        "overrides": dict(overrides or {}),
        "eval_freq": eval_freq,
        "n_eval_scenarios": n_eval_scenarios,
        "eval_suite_seed": eval_suite_seed,
        "n_heldout_scenarios": n_heldout_scenarios,
        "heldout_suite_seed": heldout_suite_seed,
        "strategies": strategies,
        "tensorboard_log": tensorboard_log,
        "num_threads": num_threads,
        "eval_n_envs": eval_n_envs,
        "verbose": verbose,
        "checkpoint_freq": checkpoint_freq,
        "keep_checkpoints": keep_checkpoints,
        "hyperparams": hyperparams,
    }
    atomic_write_json(run_config_path, to_jsonable(run_config))
    callbacks: list[Any] = []
    if navigation and eval_freq > 0:
        callbacks.append(
            _navigation_callback(
                output_dir, env_factory, strategies, eval_freq, n_eval_scenarios, eval_suite_seed, eval_n_envs, verbose
            )
        )
    if checkpoint_freq > 0:
        # a checkpoint at the end only when it is kept (to continue the finished run exactly); model.zip is written then
        callbacks.append(TrainingCheckpointCallback(checkpoint_freq, checkpoint_dir, save_on_training_end=keep_checkpoints))
    if extend:
        from sb3_driqn.navigation.callbacks import NavigationEvalCallback

        for callback in callbacks:
            if isinstance(callback, NavigationEvalCallback):  # continue evaluations.npz
                callback.resume = True

    started = time.time()
    if resuming:
        resumed_from = int(checkpoint_summary(checkpoint_dir)["num_timesteps"])
        model = resume_training(
            checkpoint_dir,
            total_timesteps,
            callback=callbacks,
            device="cpu",
            progress_bar=progress_bar,
            keep_checkpointing=False,
            logger=_training_logger(output_dir, verbose, tensorboard_log, resumed_from),
        )
    else:
        resumed_from = None
        logger = _training_logger(output_dir, verbose, tensorboard_log, extended_from)
        if logger is not None:
            model.set_logger(logger)
        if extended_from is None:
            model.learn(total_timesteps, callback=callbacks or None, progress_bar=progress_bar)
        else:
            model.learn(
                total_timesteps - extended_from,
                callback=callbacks or None,
                progress_bar=progress_bar,
                reset_num_timesteps=False,
            )
    train_time = time.time() - started
    model.learning_starts = learning_starts  # an extension waited longer; model.zip keeps the run's setting
    # SB3 dumps every log_interval episodes: write the steps since the last dump too (dump_logs in recent SB3,
    # _dump_logs in older releases)
    (getattr(model, "dump_logs", None) or model._dump_logs)()
    with atomic_output_path(output_dir / MODEL_FILE) as temporary:
        model.save(temporary)
    steps_done = max(total_timesteps - (resumed_from or extended_from or 0), 0)

    record: dict[str, Any] = {
        "algo": algo,
        "env_id": env_id,
        "env_kwargs": env_kwargs,
        "seed": seed,
        "total_timesteps": total_timesteps,
        "resumed_from": resumed_from,
        "extended_from": extended_from,
        "learning_starts": learning_starts,
        "train_time_s": train_time,
        "steps_per_second": steps_done / train_time if train_time > 0 and steps_done > 0 else None,
        "hyperparams": hyperparams,
        "model": str(output_dir / MODEL_FILE),
        "qp": _qp_statistics(model),
        "guard": _guard_statistics(model),
    }
    if navigation:
        record.update(
            _final_and_heldout(
                model,
                strategies,
                env_factory,
                output_dir,
                n_eval_scenarios,
                eval_suite_seed,
                n_heldout_scenarios,
                heldout_suite_seed,
                eval_n_envs,
                sonar_env_factory=sonar_reliance_env_factory(env_id, env_kwargs) if n_heldout_scenarios > 0 else None,
            )
        )
    env.close()
    if not keep_checkpoints and checkpoint_dir.is_dir():
        shutil.rmtree(checkpoint_dir, ignore_errors=True)
    return record


def _read_json_file(path: Path) -> Any:
    import json

    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise ValueError(f"{path} is not readable JSON ({type(error).__name__}: {error})") from error


def _default_learning_starts(algo: str) -> int:
    """The constructor's default (DRIQN passes it on to IQN through ``**kwargs``)."""
    import inspect

    for cls in algorithm_class(algo).__mro__:
        parameter = inspect.signature(cls.__init__).parameters.get("learning_starts")
        if parameter is not None and parameter.default is not inspect.Parameter.empty:
            return int(parameter.default)
    raise ValueError(f"{algo.upper()} has no learning_starts argument")


def training_budget(
    algo: str,
    env_id: str,
    *,
    total_timesteps: int | None = None,
    hyperparams_file: str | os.PathLike | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> tuple[int, int]:
    """``(total_timesteps, learning_starts)`` of a :func:`train_and_evaluate` run with these arguments (the
    hyperparameter entry's values, with ``overrides``; ``learning_starts`` defaults to the algorithm's), so that a
    caller can tell before training whether any gradient step will be made (only after ``learning_starts`` steps)."""
    from sb3_driqn.hyperparams import load_hyperparams, model_arguments

    check_env_id(env_id)
    arguments = model_arguments(load_hyperparams(algo, env_id, hyperparams_file), overrides)
    total = int(total_timesteps if total_timesteps is not None else arguments.n_timesteps)
    return total, int(arguments.kwargs.get("learning_starts", _default_learning_starts(algo)))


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
    from sb3_driqn.common.checkpoint import checkpoint_summary, list_checkpoints
    from sb3_driqn.iqn.iqn import read_model_data

    output_dir = Path(output_dir)
    if not output_dir.is_dir():
        raise ValueError(f"run directory {output_dir} does not exist")
    config_path = output_dir / RUN_CONFIG_FILE
    if not config_path.is_file():
        raise ValueError(f"{output_dir} is not a run directory of `sb3-driqn train` (it has no {RUN_CONFIG_FILE})")
    config = _read_json_file(config_path)
    config.pop("hyperparams", None)
    has_checkpoint = bool(list_checkpoints(output_dir / CHECKPOINT_DIR))
    checkpoint_steps = int(checkpoint_summary(output_dir / CHECKPOINT_DIR)["num_timesteps"]) if has_checkpoint else None
    model_path = output_dir / MODEL_FILE
    finished_steps = int(read_model_data(model_path).get("num_timesteps", 0)) if model_path.is_file() else None
    if checkpoint_steps is None and finished_steps is None:
        raise ValueError(
            f"{output_dir} has no checkpoint to resume from and no {MODEL_FILE} to extend; checkpoints are written "
            f"every {config.get('checkpoint_freq')} steps into {output_dir / CHECKPOINT_DIR}"
        )
    total = int(total_timesteps if total_timesteps is not None else config["total_timesteps"])
    _, learning_starts = training_budget(
        config["algo"],
        config["env_id"],
        total_timesteps=total,
        hyperparams_file=config.get("hyperparams_file"),
        overrides=config.get("overrides"),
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


def _training_logger(output_dir: Path, verbose: int, tensorboard_log: str | None, resumed_from: int | None) -> Any:
    """SB3's logger writing the training log (``train/*``, ``rollout/*``: for DRIQN the lambda and the per-group
    losses) to ``output_dir/progress.csv``, and to stdout if ``verbose``; ``None`` with ``tensorboard_log``, where
    SB3 configures its own. A resumed run moves the interrupted process's file (its rows up to the interruption,
    some of them past the checkpoint it resumes from) to ``progress-until-<steps>.csv``, ``<steps>`` being the
    checkpoint's step count, since SB3's CSV writer starts its file anew. A run resumed from the same checkpoint
    twice (its previous attempt stopped before the next checkpoint) already has that file, which holds its log up
    to the checkpoint: it is kept, and the previous attempt's rows, all after the checkpoint and redone now, go to
    ``progress-until-<steps>.retry<n>.csv``, which :func:`~sb3_driqn.experiments.plots.read_run_progress` skips."""
    from stable_baselines3.common.logger import configure

    if tensorboard_log is not None:
        return None
    progress = output_dir / PROGRESS_FILE
    if resumed_from is not None and progress.is_file():
        target = output_dir / f"progress-until-{resumed_from}.csv"
        retry = 0
        while target.exists():  # never overwrite an earlier segment: it may be the only log of those steps
            retry += 1
            target = output_dir / f"progress-until-{resumed_from}.retry{retry}.csv"
        os.replace(progress, target)
    return configure(str(output_dir), ["csv", "stdout"] if verbose else ["csv"])


def _navigation_callback(
    output_dir: Path,
    env_factory: Callable[[], Any],
    strategies: Sequence[str],
    eval_freq: int,
    n_eval_scenarios: int,
    eval_suite_seed: int,
    n_envs: int | None,
    verbose: int,
) -> Any:
    import usv_nav

    from sb3_driqn.navigation.callbacks import NavigationEvalCallback

    return NavigationEvalCallback(
        scenarios=usv_nav.make_eval_suite(n_eval_scenarios, seed=eval_suite_seed),
        suite_seed=eval_suite_seed,
        strategies=list(strategies),
        eval_freq=eval_freq,
        n_eval_envs=n_envs,
        log_path=output_dir,
        best_model_save_path=output_dir,
        env_factory=env_factory,
        verbose=verbose,
    )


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
        "heldout_suite_seed": int(config.get("heldout_suite_seed", 90_210_357)),
    }
    if not method.trained:
        record = evaluate_planner(method.algo, run_dir, **common)
    else:
        overrides = {**config.get("hyperparam_overrides", {}), **config.get("algo_kwargs", {})}
        record = train_and_evaluate(
            method.algo,
            run_dir,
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


def row_summaries(
    spec: TableSpec, results: Mapping[str, Mapping[str, Any]], source: str, setting: NoiseSetting | None = None
) -> dict[str, list[dict[str, Any]]]:
    """``{row label: [summary per run]}`` of the table's rows that have runs, in the order of ``results``.

    :param spec: the table
    :param results: the run records (``run_id -> result.json`` contents)
    :param source: which evaluation of a record (``"final"``, ``"heldout"``, or another key holding summaries)
    :param setting: only the runs of this noise setting (``None``: every run)
    """
    rows: dict[str, list[dict[str, Any]]] = {}
    for method, strategy in spec.rows:
        found = [
            record[source][strategy or "none"]
            for record in results.values()
            if record.get("method") == method
            and (setting is None or NoiseSetting.from_json(record["setting"]) == setting)
            and (strategy or "none") in (record.get(source) or {})
        ]
        if found:
            rows[spec.row_label(method, strategy)] = found
    return rows


def collect_table(
    spec: TableSpec,
    results: Mapping[str, Mapping[str, Any]],
    source: str = "final",
    columns: Sequence[str] | None = None,
) -> tuple[dict, list[str] | None, dict]:
    """The rows of table ``spec`` from finished run records (``run_id -> result.json`` contents).

    :param spec: the table
    :param results: the run records
    :param source: ``"final"`` (the final evaluation on the suite) or ``"heldout"`` (on the held-out suite)
    :param columns: the columns (default: :func:`table_columns`: the table's, and on the held-out suite the SR per
        condition and the worst-condition SR)
    :return: ``(rows, levels, counts)``: rows and levels for :func:`sb3_driqn.experiments.tables.results_table`
        (mean and std over seeds), and the number of seeds behind each (row, level) cell
    """
    from sb3_driqn.experiments.tables import rows_from_summaries

    if source not in TABLE_SOURCES:
        raise ValueError(f"source={source!r} is not a table source; choose one of {list(TABLE_SOURCES)}")
    with_levels = len(spec.settings) > 1
    summaries: dict[str, dict[str | None, list]] = {}
    counts: dict[str, dict[str | None, int]] = {}
    for label in (spec.row_label(method, strategy) for method, strategy in spec.rows):
        summaries[label] = {}
        counts[label] = {}
    for setting in spec.settings:
        level_key = f"{setting.level:g}" if with_levels else None
        found_by_row = row_summaries(spec, results, source, setting)
        for label in summaries:
            found = found_by_row.get(label, [])
            summaries[label][level_key] = found
            counts[label][level_key] = len(found)
    rows_with_data = {label: per_level for label, per_level in summaries.items() if any(per_level.values())}
    if not rows_with_data:
        what = "finished runs" if source == "final" else "finished runs with a held-out evaluation"
        table, command = (
            (f"table {spec.number}", f"--table {spec.number}") if spec.key is None else (spec.key, f"--study {spec.key}")
        )
        raise ValueError(f"no {what} for {table}; run `sb3-driqn reproduce {command}` first")
    # Levels without any run are left out; a row missing some of the other levels keeps undefined cells there.
    present = [level for level in summaries[next(iter(rows_with_data))] if any(p[level] for p in rows_with_data.values())]
    rows, _ = rows_from_summaries(
        {label: {level: found for level, found in per_level.items() if found} for label, per_level in rows_with_data.items()},
        table_columns(spec, source) if columns is None else columns,
    )
    if with_levels:
        for label, cells in rows.items():
            rows[label] = {column: {level: values.get(level) for level in present} for column, values in cells.items()}
    levels = present if with_levels else None
    counts = {label: {level: counts[label][level] for level in present} for label in rows_with_data}
    return rows, levels, counts


#: Tables that exist only to compare with one method: no such run, no table (Table 3 compares DRIQN with DRIQN-W).
_TABLE_SUBJECTS = {3: "DRIQN-W"}


def table_columns(spec: TableSpec, source: str = "final") -> tuple[str, ...]:
    """The columns of a table: the paper's (``spec.columns``); on the held-out suite, whose grid puts every scenario
    under every condition, the SR under each condition and the worst-condition SR follow the SR column."""
    from sb3_driqn.navigation.metrics import WORST_SR, condition_sr_column

    if source != "heldout" or "SR" not in spec.columns:
        return tuple(spec.columns)
    conditions = list(dict.fromkeys(condition for setting in spec.settings for condition in setting.conditions))
    extra = [condition_sr_column(condition) for condition in conditions] + [WORST_SR]
    position = list(spec.columns).index("SR") + 1
    return (*spec.columns[:position], *extra, *spec.columns[position:])


def render_tables(
    numbers: Sequence[int],
    results_dir: str | os.PathLike,
    output_dir: str | os.PathLike | None = None,
    source: str = "final",
    setting: NoiseSetting | None = None,
) -> dict[int, dict[str, str]]:
    """Render each table from the finished runs of a results directory, and write them to ``output_dir``.

    A table whose subject method has no run is left out (Table 3 without DRIQN-W runs). On the held-out suite the
    tables also have the SR per noise condition and the worst-condition SR (:func:`table_columns`).

    :param numbers: the tables (1, 2, 3)
    :param results_dir: the sweep directory (``<reproduce output>/runs``)
    :param output_dir: where ``table<N>.md`` and ``table<N>.tex`` go (``table<N>_heldout.*`` for the held-out
        source; ``None``: nothing written)
    :param source: ``"final"`` (the suite of the periodic evaluations) or ``"heldout"`` (the held-out suite)
    :param setting: the columns of this noise setting alone (one level of Table 1), from its runs; default: every
        setting of each table
    :return: ``{table number: {"markdown": text, "latex": text, "text": plain text for a terminal}}`` for the
        tables that have finished runs
    :raises ValueError: when no requested table has any finished run
    """
    from sb3_driqn.experiments.tables import results_table, shows_improvement, split_row_name, table_legend

    results = load_results(results_dir)
    texts: dict[int, dict[str, str]] = {}
    problems = []
    for number in numbers:
        spec = get_table(number)
        if setting is not None:
            spec = replace(spec, settings=(setting,))
        columns = table_columns(spec, source)
        try:
            rows, levels, counts = collect_table(spec, results, source, columns)
        except ValueError as error:
            problems.append(str(error))
            continue
        subject = _TABLE_SUBJECTS.get(spec.number)
        if subject is not None and not any(split_row_name(label)[0] == subject for label in rows):
            problems.append(f"no finished {subject} runs for table {spec.number} (it compares with {subject})")
            continue
        # the paper has the Improvement row in Table 1 only
        options = {"columns": columns, "levels": levels, "improvement": spec.number == 1}
        seeds = sorted({n for per_level in counts.values() for n in per_level.values() if n})
        suite = (
            ""
            if source == "final"
            else ", held-out suite (every scenario under every noise condition; worst-condition SR: the lowest of a run's "
            "per-condition SRs, averaged over seeds)"
        )
        caption = (
            f"{spec.caption_name}: {spec.title}{suite} (mean ± sample std over seeds, ddof = 1; runs per cell: "
            f"{', '.join(map(str, seeds))})"
        )
        with_improvement = shows_improvement(rows, options["improvement"])
        legend = table_legend(columns, improvement=with_improvement)
        markdown = f"{caption}\n\n" + results_table(rows, fmt="markdown", **options) + "\n" + legend
        latex_caption = caption.replace("±", r"$\pm$")
        latex = results_table(rows, fmt="latex", caption=latex_caption, label=f"tab:{spec.stem}", **options)
        text = (
            f"{caption}\n\n"
            + results_table(rows, fmt="text", **options)
            + "\n"
            + table_legend(columns, improvement=with_improvement, text=True)
        )
        texts[number] = {"markdown": markdown, "latex": latex, "text": text}
        if output_dir is not None:
            stem = spec.stem if source == "final" else f"{spec.stem}_heldout"
            atomic_write_text(Path(output_dir) / f"{stem}.md", markdown)
            atomic_write_text(Path(output_dir) / f"{stem}.tex", latex)
    if not texts:
        raise ValueError("; ".join(problems))
    return texts


@dataclass
class ReproductionResult:
    """What :func:`reproduce` produced.

    :param sweep: the sweep summary (finished, skipped, failed runs)
    :param tables: per table number, its ``markdown`` and ``latex`` text (tables without finished runs are missing)
    :param heldout_tables: the same from the held-out evaluations (empty without a held-out suite)
    :param figures: paths of the figures written
    :param output_dir: the output directory
    """

    sweep: SweepSummary
    tables: dict[int, dict[str, str]] = field(default_factory=dict)
    heldout_tables: dict[int, dict[str, str]] = field(default_factory=dict)
    figures: list[Path] = field(default_factory=list)
    output_dir: Path = Path(".")


def reproduce(
    tables: Sequence[int | str],
    preset: ProtocolPreset,
    output_dir: str | os.PathLike,
    *,
    methods: Sequence[str] | None = None,
    levels: Sequence[float] | None = None,
    backend: str = "local",
    workers: int = 1,
    ray_address: str | None = None,
    num_cpus_per_run: float = 1.0,
    progress: bool = True,
    figures: bool = True,
) -> ReproductionResult:
    """Run (or resume) the sweep of ``tables`` (paper table numbers, or study names of
    :data:`~sb3_driqn.experiments.presets.STUDIES`) under ``preset``, then write the tables and the figures.

    Layout of ``output_dir``: ``runs/<method>/<setting>/seed_<k>/`` (one directory per run, see
    :mod:`sb3_driqn.experiments.sweep`), ``runs/sweep.json``, ``tables/table<N>.{md,tex}``,
    ``figures/*.png``; with a held-out suite (``preset.n_heldout_scenarios > 0``) also
    ``tables/table<N>_heldout.{md,tex}``. Re-running the same call skips the finished runs.
    """
    output_dir = Path(output_dir)
    units = build_units(tables, preset, methods=methods, levels=levels)
    summary = run_sweep(
        units,
        execute_run,
        output_dir / "runs",
        backend=backend,
        workers=workers,
        ray_address=ray_address,
        num_cpus_per_run=num_cpus_per_run,
        progress=progress,
        description=f"reproduce ({preset.name})",
    )
    result = ReproductionResult(summary, output_dir=output_dir)
    try:
        result.tables = render_tables(tables, output_dir / "runs", output_dir / "tables")
    except ValueError:
        result.tables = {}
    if preset.n_heldout_scenarios > 0:
        try:
            result.heldout_tables = render_tables(tables, output_dir / "runs", output_dir / "tables", source="heldout")
        except ValueError:
            result.heldout_tables = {}
    if figures:
        result.figures = write_figures(output_dir / "runs", output_dir / "figures")
    return result


def _finished_runs(
    results_dir: Path, setting: NoiseSetting | None = None, methods: Collection[str] | None = None
) -> list[tuple[Path, dict[str, Any], dict[str, Any]]]:
    """``(run directory, unit config, result)`` of every finished run under ``results_dir`` (of ``setting`` and of
    ``methods`` alone when they are given)."""
    import json

    runs = []
    for marker in sorted(results_dir.rglob("done")):
        run_dir = marker.parent
        try:
            unit = json.loads((run_dir / "unit.json").read_text())
            result = json.loads((run_dir / "result.json").read_text())
        except (OSError, ValueError):
            continue
        if isinstance(result, dict) and "method" in result and "setting" in result:
            if methods is not None and result["method"] not in methods:
                continue
            if setting is None or NoiseSetting.from_json(result["setting"]) == setting:
                runs.append((run_dir, unit.get("config", {}), result))
    return runs


def write_figures(
    results_dir: str | os.PathLike,
    figures_dir: str | os.PathLike,
    *,
    scenario_index: int = 0,
    progress: bool = False,
    setting: NoiseSetting | None = None,
    methods: Collection[str] | None = None,
) -> list[Path]:
    """Per noise setting: the learning-curve figure (SR, CR, FCR; mean and std over seeds of the EMA-smoothed
    curves) of the trained methods, and the trajectories of every method and strategy on one scenario of the
    suite (seed 0 runs, final evaluation, with the scenario's noise). PNG and PDF, written atomically.

    :param results_dir: the sweep directory (``<reproduce output>/runs``)
    :param figures_dir: where the figures go
    :param scenario_index: which scenario of the suite the trajectory figure shows
    :param progress: show a progress bar over the figures
    :param setting: the figures of this noise setting alone (default: of every setting with runs)
    :param methods: the runs of these methods alone (default: of every method with runs), e.g. one table's
        methods when the directory also holds another table's
    :return: the paths written
    """
    import json
    import sys

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import usv_nav
    from tqdm.auto import tqdm

    from sb3_driqn.experiments import plots

    results_dir, figures_dir = Path(results_dir), Path(figures_dir)
    by_setting: dict[NoiseSetting, list[tuple[Path, dict[str, Any], dict[str, Any]]]] = {}
    for run in _finished_runs(results_dir, setting, methods):
        by_setting.setdefault(NoiseSetting.from_json(run[2]["setting"]), []).append(run)
    written: list[Path] = []
    for setting, runs in tqdm(
        sorted(by_setting.items(), key=lambda item: item[0].name), desc="figures", disable=not progress, file=sys.stderr
    ):
        curves: dict[str, list[Path]] = {}
        for run_dir, _, result in runs:
            if (run_dir / "evaluations.npz").is_file():
                curves.setdefault(result["method"], []).append(run_dir / "evaluations.npz")
        if curves:
            curves = {method: sorted(curves[method]) for method in METHOD_ORDER if method in curves}  # the tables' order
            figure = plots.plot_learning_curves(curves, title=f"Learning curves, {setting.label}")
            written += plots.save_figure(figure, figures_dir / f"learning_curves_{setting.name}")
            plt.close(figure)

        trajectories: dict[str, Any] = {}
        suite = None
        for run_dir, config, result in sorted(runs, key=lambda run: list(METHOD_ORDER).index(run[2]["method"])):
            if int(result.get("seed", 0)) != 0 or not (run_dir / FINAL_EVALUATION_FILE).is_file():
                continue
            if suite is None:
                suite = usv_nav.make_eval_suite(int(config["n_eval_scenarios"]), seed=int(config["eval_suite_seed"]))
            final = json.loads((run_dir / FINAL_EVALUATION_FILE).read_text())
            for strategy, evaluation in final.items():
                episode = evaluation["episodes"][scenario_index]
                label = result["method"] if strategy == "greedy" and len(final) == 1 else f"{result['method']}-{strategy}"
                trajectories[label] = episode["trajectory"]
                trajectories.setdefault("_outcomes", {})[label] = episode["outcome"]
        outcomes = trajectories.pop("_outcomes", {})
        if trajectories and suite is not None:
            figure = plots.plot_trajectories(
                suite[scenario_index],
                trajectories,
                outcomes=outcomes,
                title=f"Scenario {scenario_index} of the suite, {setting.label}",
            )
            written += plots.save_figure(figure, figures_dir / f"trajectories_{setting.name}")
            plt.close(figure)
    return written
