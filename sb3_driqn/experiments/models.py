"""Models and environments of the experiments: the algorithms by ``--algo`` name, building a model from the packaged
hyperparameter files, loading a saved one (its algorithm read from the file), and the environment factories.
"""

from __future__ import annotations

import difflib
import importlib
import inspect
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import usv_nav  # noqa: F401  (registers the usv_nav ids)
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from usv_nav.history import FrameHistory, frame_history_of

from sb3_driqn.common.io import read_json
from sb3_driqn.dqn import DQN
from sb3_driqn.driqn import DRIQN
from sb3_driqn.experiments.rundir import CHECKPOINT_DIR, MODEL_FILE, RUN_CONFIG_FILE
from sb3_driqn.hyperparams import DEFAULT_PRESET, ModelArguments, check_frame_stack, load_hyperparams, model_arguments
from sb3_driqn.iqn import IQN
from sb3_driqn.iqn.iqn import check_training_schedule, read_model_data

__all__ = [
    "PLANNERS",
    "TRAINABLE_ALGOS",
    "algorithm_class",
    "build_model",
    "build_model_from_arguments",
    "check_env_id",
    "default_learning_starts",
    "check_frame_history",
    "detect_algorithm",
    "import_gym_packages",
    "env_frame_stack",
    "first_env",
    "is_navigation_env",
    "is_navigation_env_id",
    "load_model",
    "per_environment_schedule",
    "make_env_factory",
    "make_training_env",
    "model_file",
    "model_frame_stack",
    "resolve_hyperparameters",
    "trained_environment",
    "training_budget",
]

#: Learning algorithms by ``--algo`` name.
TRAINABLE_ALGOS = ("dqn", "iqn", "driqn")
#: Planners by ``--planner`` name.
PLANNERS = ("apf", "bug")
_ALGORITHMS = {"dqn": DQN, "iqn": IQN, "driqn": DRIQN}


def algorithm_class(algo: str) -> type:
    """The class of ``algo`` (``"dqn"``, ``"iqn"``, ``"driqn"``)."""
    if algo in _ALGORITHMS:
        return _ALGORITHMS[algo]
    raise ValueError(f"algo={algo!r} is not a learning algorithm; choose one of {list(TRAINABLE_ALGOS)}")


def detect_algorithm(path: str | os.PathLike) -> str:
    """Which of our algorithms saved the model file ``path`` (from the parameters stored in the zip).

    :raises FileNotFoundError: no such file
    :raises ValueError: not a Stable-Baselines3 model file, or a model of another algorithm
    """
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


def load_model(
    path: str | os.PathLike, algo: str | None = None, env: Any = None, device: str = "cpu", frame_stack: int | None = None
) -> Any:
    """Load a saved DQN, IQN or DRIQN model (``algo`` detected from the file when ``None``).

    A model trained on an observation history records its number of frames (:func:`model_frame_stack`); it is
    refused, in one line, with an ``env`` (or a ``frame_stack``) of another history.

    :param frame_stack: the number of frames the caller will evaluate it with (``None``: not checked)
    :raises FileNotFoundError: no such file
    :raises ValueError: a file that is not a model of these algorithms, or a history that is not the model's
    """
    detected = detect_algorithm(path)
    if algo is not None and algo != detected:
        article = "an" if detected.upper()[0] in "AEFHILMNORSX" else "a"  # initialisms: "an IQN", "a DQN"
        raise ValueError(
            f"model file {path} holds {article} {detected.upper()} model, not {algo.upper()}; use --algo {detected}"
        )
    recorded = model_frame_stack(read_model_data(path))
    if frame_stack is not None:
        check_frame_history(recorded, check_frame_stack(frame_stack), f"model {path}")
    if env is not None:
        check_frame_history(recorded, env_frame_stack(env), f"model {path}")
    return algorithm_class(detected).load(path, env=env, device=device)


def model_frame_stack(model: Any) -> int:
    """The number of frames a model's observations hold: what it recorded (``frame_stack``, saved with it by
    :func:`build_model_from_arguments`), else the ``n_frames`` of its navigation features extractor, else 1.

    :param model: a model, or its saved data (:func:`~sb3_driqn.iqn.iqn.read_model_data`)
    """
    data = model if isinstance(model, Mapping) else vars(model)
    if data.get("frame_stack") is not None:
        return check_frame_stack(data["frame_stack"], "the model's recorded frame_stack")
    policy_kwargs = data.get("policy_kwargs")
    extractor_kwargs = policy_kwargs.get("features_extractor_kwargs") if isinstance(policy_kwargs, Mapping) else None
    if isinstance(extractor_kwargs, Mapping) and extractor_kwargs.get("n_frames") is not None:
        return check_frame_stack(extractor_kwargs["n_frames"], "the model's n_frames")
    return 1


def env_frame_stack(env: Any) -> int:
    """The number of frames an environment's observations hold (its :class:`~usv_nav.history.FrameHistory`'s, or
    1); a vector environment answers for its first environment."""
    if isinstance(env, VecEnv):
        has_attr = getattr(env, "has_attr", None)
        if has_attr is not None and not has_attr("n_frames"):
            return 1
        try:
            return int(env.get_attr("n_frames", indices=[0])[0])
        except AttributeError:
            return 1
    return frame_history_of(env) if isinstance(env, gym.Env) else 1


def check_frame_history(recorded: int, given: int, what: str = "the model") -> None:
    """``ValueError`` in one line when a model of ``recorded`` frames meets an environment of ``given`` frames."""
    if recorded == given:
        return
    frames = "one frame (no history)" if recorded == 1 else f"a history of {recorded} frames"
    raise ValueError(
        f"{what} was trained on {frames} (frame_stack={recorded}) but the environment gives {given} frame(s): "
        f"evaluate it with --frame-stack {recorded} (in Python: usv_nav.history.FrameHistory(env, {recorded}))"
    )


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
                record = read_json(folder / name) if (folder / name).is_file() else None
            except ValueError:
                record = None
            if isinstance(record, Mapping) and isinstance(record.get("env_id"), str):
                return record["env_id"], dict(record.get("env_kwargs") or {}), folder / name
    manifest = path.parent / "models.json"
    if manifest.is_file():
        try:
            entries = read_json(manifest).get("models", {})
        except (ValueError, AttributeError):
            entries = {}
        for entry in entries.values() if isinstance(entries, Mapping) else ():
            if isinstance(entry, Mapping) and entry.get("file") == path.name and isinstance(entry.get("env_id"), str):
                return entry["env_id"], dict(entry.get("env_kwargs") or {}), manifest
    return None


def import_gym_packages(packages: Sequence[str] | None, what: str = "--gym-packages") -> None:
    """Import each of ``packages`` (modules that register Gymnasium ids when imported, as rl-zoo's
    ``--gym-packages``), before an environment is made.

    :raises ValueError: a package that cannot be imported (naming it and the import error)
    """
    for package in packages or ():
        try:
            importlib.import_module(package)
        except Exception as error:  # an ImportError, or the package's own error while registering
            raise ValueError(f"{what} {package}: cannot be imported ({type(error).__name__}: {error})") from error


def check_env_id(env_id: str) -> None:
    """``ValueError`` (with the closest registered id) when ``env_id`` is not registered (``usv_nav`` ids included).

    ``module:EnvId`` (as ``gymnasium.make`` accepts it) imports ``module`` first, which registers ``EnvId``.
    """
    if not isinstance(env_id, str) or not env_id:
        raise ValueError(f"env={env_id!r} must be a Gymnasium id")
    module, separator, name = env_id.rpartition(":")
    if separator:
        if not module or not name:
            raise ValueError(f"env={env_id!r}: write module:EnvId (e.g. noisyreach:NoisyReach-v0)")
        import_gym_packages([module], what=f"env={env_id!r}: module")
        env_id = name
    if env_id not in gym.registry:
        close = difflib.get_close_matches(env_id, list(gym.registry), n=1)
        if close:
            hint = f"; did you mean {close[0]!r}?"
        elif separator:
            hint = f" (importing {module} did not register it)"
        else:  # a user's own environment: its package registers it when imported
            hint = "; import the package that registers it (--gym-packages PKG, or --env module:EnvId)"
        raise ValueError(f"env={env_id!r} is not a registered Gymnasium id{hint}")


def is_navigation_env_id(env_id: str, env_kwargs: Mapping[str, Any] | None = None) -> bool:
    """Whether ``env_id`` (with ``env_kwargs``) makes the navigation simulator (:func:`is_navigation_env`); the
    environment is made once to tell."""
    env = make_env_factory(env_id, env_kwargs)()
    try:
        return is_navigation_env(env)
    finally:
        env.close()


def make_env_factory(
    env_id: str,
    env_kwargs: Mapping[str, Any] | None = None,
    frame_stack: int = 1,
    inner_wrapper: Callable[[Any], Any] | None = None,
) -> Callable[[], Any]:
    """A function building ``gymnasium.make(env_id, **env_kwargs)`` (``usv_nav`` imported so its ids exist),
    wrapped in :class:`~usv_nav.history.FrameHistory` of ``frame_stack`` frames when that is more than 1.

    :param inner_wrapper: applied to the environment before the history (each frame goes through it), e.g. the
        sonar blanking of :func:`~sb3_driqn.experiments.protocol.noisy_sonar_blanked_env_factory`
    """
    check_env_id(env_id)
    env_kwargs = dict(env_kwargs or {})
    frame_stack = check_frame_stack(frame_stack)

    def factory() -> Any:
        try:
            env = gym.make(env_id, **env_kwargs)
        except TypeError as error:  # an unknown keyword: say which, not where deep in gymnasium it surfaced
            message = str(error).split(" was raised from the environment creator")[0]
            raise ValueError(f"env_kwargs {env_kwargs} are not accepted by {env_id}: {message}") from error
        if inner_wrapper is not None:
            env = inner_wrapper(env)
        return FrameHistory(env, frame_stack) if frame_stack > 1 else env

    return factory


def make_training_env(env_factory: Callable[[], Any], n_envs: int = 1) -> Any:
    """The training environment of a run: one ``Monitor``-wrapped environment of ``env_factory`` (SB3 puts it in a
    ``DummyVecEnv`` of one), or, for ``n_envs > 1``, a ``DummyVecEnv`` of ``n_envs`` of them, stepped one after
    the other in this process (one batched ``predict`` for all of them per step). A ``DummyVecEnv``, not a
    ``SubprocVecEnv``: the checkpoints pickle the training environments whole, mid-episode, and on a machine of a
    few cores a simulator step is cheap next to the network's forward pass (``benchmarks/bench_n_envs.py``).
    SB3 seeds environment ``i`` with ``seed + i``."""
    from sb3_driqn.hyperparams import check_n_envs

    n_envs = check_n_envs(n_envs)
    if n_envs == 1:
        return Monitor(env_factory())
    return DummyVecEnv([lambda: Monitor(env_factory()) for _ in range(n_envs)])


def per_environment_schedule(kwargs: Mapping[str, Any], n_envs: int) -> dict[str, Any]:
    """The constructor arguments that keep, with ``n_envs`` environments stepped side by side, the learning of one
    environment: the same number of gradient steps per environment step (update-to-data ratio).

    SB3 counts ``train_freq`` in calls of ``env.step`` (each gives ``n_envs`` transitions) and makes
    ``gradient_steps`` gradient steps per training round; the hyperparameter files give both for one environment.
    So a positive ``gradient_steps`` is multiplied by ``n_envs`` (``-1``, as many gradient steps as transitions
    collected, already scales). Everything else is already counted in environment steps (``learning_starts``,
    ``buffer_size``, the exploration and learning-rate schedules, ``num_timesteps``) or divided by ``n_envs``
    where it is counted in calls (``target_update_interval``: IQN and DRIQN update the target network whenever the
    environment-step count passes a multiple of it; SB3's DQN every ``target_update_interval // n_envs`` calls).

    :raises ValueError: ``train_freq`` counted in episodes with ``n_envs > 1`` (SB3 collects by steps then)
    """
    kwargs = dict(kwargs)
    if n_envs == 1:
        return kwargs
    train_freq = kwargs.get("train_freq", 4)
    if isinstance(train_freq, list | tuple) and len(train_freq) == 2 and train_freq[1] != "step":
        raise ValueError(
            f"train_freq={tuple(train_freq)!r} counts episodes, which SB3 allows with one environment only; with "
            f"n_envs={n_envs} give train_freq in steps (e.g. train_freq:4)"
        )
    gradient_steps = kwargs.get("gradient_steps", 1)
    if isinstance(gradient_steps, int | np.integer) and not isinstance(gradient_steps, bool) and gradient_steps > 0:
        kwargs["gradient_steps"] = int(gradient_steps) * n_envs
    return kwargs


def first_env(env: Any) -> Any:
    """The first environment of a vector environment of this process (a ``DummyVecEnv``), else ``env`` itself."""
    return env.envs[0] if isinstance(env, DummyVecEnv) else env


def is_navigation_env(env: Any) -> bool:
    """Whether ``env`` is the navigation simulator (its observation has named channels): it gets the navigation
    evaluations; other environments (CartPole) are trained without them. A ``DummyVecEnv`` answers for its first."""
    return isinstance(getattr(first_env(env).unwrapped, "observation_channels", None), Mapping)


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
    hyperparams_preset: str = DEFAULT_PRESET,
) -> tuple[Any, dict[str, Any]]:
    """The model of ``algo`` for ``env`` with the hyperparameters of ``env_id``'s entry (plus ``overrides``).

    :param algo: ``"dqn"``, ``"iqn"`` or ``"driqn"``
    :param env: the training environment
    :param env_id: the Gymnasium id whose hyperparameter entry is used
    :param hyperparams_file: another YAML file in the zoo format instead of the packaged one
    :param overrides: hyperparameters replacing the entry's
    :param seed: the model's seed
    :param tensorboard_log: TensorBoard directory
    :param verbose: SB3 verbosity
    :param device: the torch device
    :param hyperparams_preset: which packaged files without ``hyperparams_file``: ``"default"`` (the product's
        defaults) or ``"paper"`` (the reproduction's; :data:`~sb3_driqn.hyperparams.HYPERPARAM_PRESETS`)
    :return: the model and the constructor arguments it got (for the record)
    """
    arguments = resolve_hyperparameters(algo, env_id, hyperparams_file, overrides, hyperparams_preset)
    return build_model_from_arguments(algo, env, arguments, env_id, seed, tensorboard_log, verbose, device)


def build_model_from_arguments(
    algo: str,
    env: Any,
    arguments: ModelArguments,
    env_id: str,
    seed: int | None = None,
    tensorboard_log: str | None = None,
    verbose: int = 0,
    device: str = "cpu",
) -> tuple[Any, dict[str, Any]]:
    """The model of ``algo`` for ``env`` from hyperparameters already resolved (:func:`resolve_hyperparameters`).

    :return: the model and the constructor arguments it got (for the record)
    """
    kwargs = per_environment_schedule(arguments.kwargs, arguments.n_envs)
    kwargs = {**kwargs, "seed": seed, "tensorboard_log": tensorboard_log, "verbose": verbose, "device": device}
    if algo == "dqn":  # SB3's DQN takes a zero train_freq unchecked and fails with an AssertionError in learn
        check_training_schedule(kwargs.get("train_freq", 4), kwargs.get("gradient_steps", 1))
    check_frame_history(arguments.frame_stack, env_frame_stack(env), f"frame_stack={arguments.frame_stack}: the model")
    given_envs = env.num_envs if isinstance(env, VecEnv) else 1
    if given_envs != arguments.n_envs:
        raise ValueError(
            f"n_envs={arguments.n_envs}: the hyperparameters are for {arguments.n_envs} environment(s) but the "
            f"environment given has {given_envs} (make it with make_training_env(factory, {arguments.n_envs}))"
        )
    try:
        model = algorithm_class(algo)(arguments.policy, env, **kwargs)
    except TypeError as error:  # an unknown hyperparameter name
        raise ValueError(f"hyperparameters for {algo.upper()} on {env_id} are not accepted: {error}") from error
    # saved with the model (SB3 saves its attributes): a loaded model says what history it needs
    model.frame_stack = arguments.frame_stack
    return model, {"policy": arguments.policy, **kwargs}


def resolve_hyperparameters(
    algo: str,
    env_id: str,
    hyperparams_file: str | os.PathLike | None = None,
    overrides: Mapping[str, Any] | None = None,
    hyperparams_preset: str = DEFAULT_PRESET,
) -> ModelArguments:
    """The constructor arguments of ``algo`` on ``env_id``: the entry of the packaged hyperparameter file of
    ``hyperparams_preset`` (or of ``hyperparams_file``) with ``overrides``."""
    return model_arguments(load_hyperparams(algo, env_id, hyperparams_file, hyperparams_preset), overrides)


def default_learning_starts(algo: str) -> int:
    """The constructor's default ``learning_starts`` of ``algo`` (DRIQN passes it on to IQN through ``**kwargs``)."""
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
    hyperparams_preset: str = DEFAULT_PRESET,
) -> tuple[int, int]:
    """``(total_timesteps, learning_starts)`` of a :func:`train_and_evaluate` run with these arguments (the
    hyperparameter entry's values, with ``overrides``; ``learning_starts`` defaults to the algorithm's), so that a
    caller can tell before training whether any gradient step will be made (only after ``learning_starts`` steps)."""
    check_env_id(env_id)
    arguments = resolve_hyperparameters(algo, env_id, hyperparams_file, overrides, hyperparams_preset)
    total = int(total_timesteps if total_timesteps is not None else arguments.n_timesteps)
    return total, int(arguments.kwargs.get("learning_starts", default_learning_starts(algo)))
