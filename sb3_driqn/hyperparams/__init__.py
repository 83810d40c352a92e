"""The packaged hyperparameter files (rl-baselines3-zoo's YAML format) and a reader that turns an entry into
constructor arguments without rl_zoo3.

``dqn.yml``, ``iqn.yml`` and ``driqn.yml`` hold one entry per environment id: the navigation entries and
CartPole-v1. Two presets of them ship (:data:`HYPERPARAM_PRESETS`): ``"default"``, these files, the product's
defaults, which ``sb3-driqn train`` reads; and ``"paper"``, the files in ``paper/``, the original hyperparameters
(METHOD section 3) that the reproduction (``sb3-driqn reproduce``) always reads and ``train --preset paper`` asks
for. A run records which it used (``run_config.json``'s ``hyperparams_preset``). rl_zoo3 reads them as they are through
``python -m sb3_driqn.zoo`` (see :mod:`sb3_driqn.zoo`); :func:`model_arguments` applies the same conversions
as rl_zoo3 does (``policy_kwargs`` and ``replay_buffer_kwargs`` strings evaluated, ``lin_<x>`` learning-rate
schedules, ``train_freq`` lists as tuples) so that ``sb3-driqn train`` and the sweeps use the same files.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "ALGORITHMS",
    "DEFAULT_PRESET",
    "HYPERPARAMS_DIR",
    "HYPERPARAM_PRESETS",
    "PAPER_PRESET",
    "RECORDED_PRESET_BEFORE_SPLIT",
    "ModelArguments",
    "check_frame_stack",
    "check_n_envs",
    "check_preset",
    "evaluation_namespace",
    "frame_history_policy_kwargs",
    "hyperparams_path",
    "integer_hyperparameters",
    "load_hyperparams",
    "model_arguments",
]

HYPERPARAMS_DIR = Path(__file__).resolve().parent
#: The algorithms that have a packaged file.
#: ``driqn-qp-only``: the control of the DRO study (DRIQN whose only difference from IQN is the QP).
ALGORITHMS = ("dqn", "iqn", "driqn", "driqn-qp-only")
# Keys rl_zoo3 consumes itself instead of passing them to the model.
_ZOO_KEYS = ("n_timesteps", "policy", "env_kwargs", "n_envs", "normalize", "frame_stack", "env_wrapper", "callback")


#: The product's defaults: the files of this folder (``sb3-driqn train`` without ``--preset``).
DEFAULT_PRESET = "default"
#: The reproduction's hyperparameters, the paper's: the files of ``paper/``, never edited.
PAPER_PRESET = "paper"
#: The presets of packaged files, and the folder of each (relative to :data:`HYPERPARAMS_DIR`).
HYPERPARAM_PRESETS = {DEFAULT_PRESET: ".", PAPER_PRESET: "paper"}
#: The preset of a run whose ``run_config.json`` names none: it was written before the two presets split, when the
#: packaged files held what ``paper/`` holds now.
RECORDED_PRESET_BEFORE_SPLIT = PAPER_PRESET


def check_preset(preset: Any) -> str:
    """``preset`` if it names a packaged preset (:data:`HYPERPARAM_PRESETS`), else a ``ValueError`` naming them."""
    if not isinstance(preset, str) or preset not in HYPERPARAM_PRESETS:
        raise ValueError(
            f"hyperparameter preset {preset!r} is not known; choose one of {sorted(HYPERPARAM_PRESETS)} "
            f"({DEFAULT_PRESET!r}: the product's defaults, {PAPER_PRESET!r}: the paper's, for the reproduction)"
        )
    return preset


def hyperparams_path(algo: str, preset: str = DEFAULT_PRESET) -> Path:
    """The packaged YAML file of ``algo`` (``"dqn"``, ``"iqn"``, ``"driqn"`` or ``"driqn-qp-only"``) in ``preset``
    (``"default"``: the product's defaults; ``"paper"``: the reproduction's)."""
    if algo not in ALGORITHMS:
        raise ValueError(f"algo={algo!r} has no packaged hyperparameter file; choose one of {list(ALGORITHMS)}")
    return (HYPERPARAMS_DIR / HYPERPARAM_PRESETS[check_preset(preset)] / f"{algo}.yml").resolve()


def load_hyperparams(
    algo: str, env_id: str, path: str | os.PathLike | None = None, preset: str = DEFAULT_PRESET
) -> dict[str, Any]:
    """The raw entry of ``env_id`` (a copy), as rl_zoo3 would read it.

    :param algo: the algorithm, to find the packaged file
    :param env_id: the environment id (the entry's key; for ``module:EnvId``, that key or else ``EnvId``'s); a
        ``default`` entry is used when there is one and ``env_id`` is missing, as rl_zoo3 does
    :param path: another YAML file in the same format instead of the packaged one
    :param preset: which packaged files (:data:`HYPERPARAM_PRESETS`) when no ``path`` is given
    :raises ValueError: no entry for ``env_id``, or the file is not a mapping of entries
    """
    check_preset(preset)
    path = Path(path) if path is not None else hyperparams_path(algo, preset)
    if not path.is_file():
        raise ValueError(f"hyperparameter file {path} does not exist")
    try:
        entries = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        # one line (PyYAML's own text quotes the offending lines with a caret under them)
        problem = getattr(error, "problem", None) or str(error).splitlines()[0]
        mark = getattr(error, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ValueError(f"hyperparameter file {path} is not valid YAML: {problem}{where}") from error
    if not isinstance(entries, Mapping):
        raise ValueError(f"hyperparameter file {path} must map environment ids to hyperparameters")
    bare_id = env_id.rpartition(":")[2]  # module:EnvId (gymnasium.make's form): the entry of EnvId, as rl_zoo3 reads it
    if env_id in entries:
        entry = entries[env_id]
    elif bare_id in entries:
        entry = entries[bare_id]
    elif "default" in entries:
        entry = entries["default"]
    else:
        raise ValueError(f"no hyperparameters for env {env_id!r} in {path}; entries: {sorted(entries)}")
    if not isinstance(entry, Mapping):
        raise ValueError(f"entry {env_id!r} of {path} must be a mapping of hyperparameters")
    _check_env_kwargs(entry.get("env_kwargs"), f"in the entry {env_id!r} of {path}")
    return copy.deepcopy(dict(entry))


def _check_env_kwargs(value: Any, where: str) -> None:
    """``env_kwargs`` must be a mapping (or empty): ``env_kwargs: 5`` would fail deep in the environment's creation."""
    if value is not None and not isinstance(value, Mapping):
        raise ValueError(
            f"env_kwargs={value!r} {where} must be a mapping of keyword arguments of the environment "
            "(e.g. env_kwargs: {level: 0.4})"
        )


#: Hyperparameters that are integers: ``1e3`` (which YAML reads as a string) and ``1000.0`` are read as 1000, as
#: ``--timesteps 1e3`` is; a value with a fraction is refused, naming the key. Strings that are not numbers are left
#: to the algorithm's own check (DRIQN's ``group_batch_size: split``).
INTEGER_HYPERPARAMETERS = (
    "buffer_size",
    "learning_starts",
    "batch_size",
    "train_freq",
    "gradient_steps",
    "target_update_interval",
    "n_steps",
    "n_quantiles",
    "n_target_quantiles",
    "n_policy_quantiles",
    "n_cosines",
    "stats_window_size",
    "max_consecutive_nonfinite",
    "group_batch_size",
    "n_groups",
)


def _as_integer(key: str, value: Any) -> Any:
    """``value`` of the integer hyperparameter ``key`` as an ``int`` when it is an integral number or numeric text."""
    if isinstance(value, bool) or isinstance(value, int):
        return value
    if isinstance(value, str):
        try:
            number = float(value)
        except ValueError:
            return value
    elif isinstance(value, float):
        number = value
    else:
        return value
    if not number.is_integer():
        raise ValueError(f"hyperparameter {key}={value!r} must be an integer (e.g. {key}:1000 or {key}:1e3)")
    return int(number)


def integer_hyperparameters(entry: Mapping[str, Any]) -> dict[str, Any]:
    """``entry`` with the values of :data:`INTEGER_HYPERPARAMETERS` read as integers (``train_freq``'s count too).

    :raises ValueError: a value with a fraction (``learning_starts: 2.5``), naming the key
    """
    converted = dict(entry)
    for key in INTEGER_HYPERPARAMETERS:
        if key not in converted:
            continue
        value = converted[key]
        if key == "train_freq" and isinstance(value, list | tuple) and value:
            converted[key] = type(value)([_as_integer(key, value[0]), *value[1:]])
        else:
            converted[key] = _as_integer(key, value)
    return converted


def evaluation_namespace() -> dict[str, Any]:
    """The names the YAML strings may use (what :mod:`sb3_driqn.zoo` also adds to rl_zoo3's namespace)."""
    import torch as th
    from torch import nn

    from sb3_driqn.common.torch_layers import NavigationFeaturesExtractor

    namespace: dict[str, Any] = {"dict": dict, "list": list, "tuple": tuple, "nn": nn, "th": th}
    namespace["NavigationFeaturesExtractor"] = NavigationFeaturesExtractor
    try:
        from sb3_driqn.common.buffers import GroupedReplayBuffer
    except ImportError:  # the grouped buffer arrives with DRIQN
        pass
    else:
        namespace["GroupedReplayBuffer"] = GroupedReplayBuffer
        from sb3_driqn.common.inferred_groups import InferredGroupReplayBuffer

        namespace["InferredGroupReplayBuffer"] = InferredGroupReplayBuffer  # DRIQN with grouping={...}: no labels
    return namespace


def _evaluate(key: str, text: str) -> Any:
    try:
        return eval(text, {"__builtins__": {}}, evaluation_namespace())  # noqa: S307 - the zoo format is Python text
    except Exception as error:
        raise ValueError(f"hyperparameter {key}={text!r} could not be evaluated: {type(error).__name__}: {error}") from error


def _schedule(key: str, value: Any) -> Any:
    if key == "body_learning_rate" and value in ("learning_rate", "paper_decay"):
        return value  # DRIQN's own names: the body follows the learning_rate schedule, or the paper's decay
    if isinstance(value, str):
        kind, _, initial = value.partition("_")
        if kind != "lin":
            raise ValueError(f"{key}={value!r}: a schedule string must be 'lin_<initial value>', e.g. 'lin_1e-4'")
        from stable_baselines3.common.utils import LinearSchedule

        return LinearSchedule(float(initial), 0.0, 1.0)
    return value


@dataclass
class ModelArguments:
    """An entry converted for ``Algorithm(policy, env, **kwargs)``.

    :param policy: the policy name or class
    :param kwargs: the other constructor arguments
    :param n_timesteps: the training budget of the entry
    :param env_kwargs: keyword arguments of the environment
    :param frame_stack: how many observations the policy sees side by side (the entry's ``frame_stack``, 1 without
        it): the environment is wrapped in :class:`usv_nav.history.FrameHistory` of that many frames
    :param n_envs: how many environments are stepped side by side (the entry's ``n_envs``, rl_zoo3's key; 1
        without it): ``kwargs`` are those of one environment (``gradient_steps`` per ``train_freq`` steps of each
        environment); :func:`~sb3_driqn.experiments.models.build_model_from_arguments` scales them for the
        environments together
    """

    policy: Any
    kwargs: dict[str, Any] = field(default_factory=dict)
    n_timesteps: int = 0
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    frame_stack: int = 1
    n_envs: int = 1


def check_frame_stack(value: Any, what: str = "frame_stack") -> int:
    """``value`` as a number of frames (a positive integer; ``None``: 1, no history).

    :param value: the value given (a hyperparameter entry's ``frame_stack``, ``--frame-stack``)
    :param what: how the message names it
    :raises ValueError: anything but a positive integer (``0``, ``-1``, ``2.5``, ``"x"``, ``True``)
    """
    if value is None:
        return 1
    import numpy as np

    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(
            f"{what}={value!r} must be a positive integer: the number of observations the policy sees side by side "
            "(1: the current one only, e.g. 4)"
        )
    return int(value)


def check_n_envs(value: Any, what: str = "n_envs") -> int:
    """``value`` as a number of training environments stepped side by side (a positive integer; ``None``: 1).

    :param value: the value given (a hyperparameter entry's ``n_envs``, ``--n-envs``, ``train_and_evaluate``'s)
    :param what: how the message names it
    :raises ValueError: anything but a positive integer (``0``, ``-1``, ``2.5``, ``"4"``, ``True``)
    """
    if value is None:
        return 1
    import numpy as np

    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(
            f"{what}={value!r} must be a positive integer: the number of training environments stepped side by side "
            "(e.g. 4; 1: a single environment)"
        )
    return int(value)


def _uses_navigation_extractor(policy: Any, policy_kwargs: Mapping[str, Any]) -> bool:
    """Whether the policy's features extractor is :class:`~sb3_driqn.common.torch_layers.NavigationFeaturesExtractor`
    (given, or the default of ``NavigationPolicy``), which must be told how many frames an observation holds."""
    from sb3_driqn.common.torch_layers import NavigationFeaturesExtractor

    extractor = policy_kwargs.get("features_extractor_class")
    if extractor is None:
        name = policy if isinstance(policy, str) else getattr(policy, "__name__", "")
        return name == "NavigationPolicy"
    return isinstance(extractor, type) and issubclass(extractor, NavigationFeaturesExtractor)


def frame_history_policy_kwargs(policy: Any, policy_kwargs: Mapping[str, Any] | None, frame_stack: int) -> dict[str, Any]:
    """``policy_kwargs`` for observations of ``frame_stack`` frames: with the navigation features extractor, its
    ``n_frames`` (one shared per-frame encoder, see ``NavigationFeaturesExtractor``); other policies (an MLP over
    the whole stacked vector) need nothing.

    :raises ValueError: the entry sets ``features_extractor_kwargs`` ``n_frames`` to another number
    """
    policy_kwargs = dict(policy_kwargs or {})
    if frame_stack == 1 and "n_frames" not in (policy_kwargs.get("features_extractor_kwargs") or {}):
        return policy_kwargs
    if not _uses_navigation_extractor(policy, policy_kwargs):
        return policy_kwargs
    extractor_kwargs = dict(policy_kwargs.get("features_extractor_kwargs") or {})
    given = extractor_kwargs.get("n_frames", frame_stack)
    if given != frame_stack:
        raise ValueError(
            f"policy_kwargs features_extractor_kwargs n_frames={given!r} contradicts frame_stack={frame_stack}: "
            "drop n_frames (it follows frame_stack)"
        )
    extractor_kwargs["n_frames"] = frame_stack
    return {**policy_kwargs, "features_extractor_kwargs": extractor_kwargs}


def model_arguments(hyperparams: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> ModelArguments:
    """Convert one entry (as :func:`load_hyperparams` returns it) into constructor arguments.

    :param hyperparams: the entry
    :param overrides: values replacing those of the entry (already Python values, or zoo-style strings for
        ``policy_kwargs``/``replay_buffer_kwargs``/``replay_buffer_class``); ``policy_kwargs`` given as a mapping
        is merged into the entry's
    :raises ValueError: for keys rl_zoo3 handles that this reader cannot (``normalize``, ``env_wrapper``,
        ``callback``), strings that do not evaluate, or a ``frame_stack`` or ``n_envs`` that is not a positive
        integer. ``n_envs: n`` (rl_zoo3's key) is read into :attr:`ModelArguments.n_envs`: the caller steps ``n``
        environments side by side (a ``DummyVecEnv``). ``frame_stack: k`` (rl_zoo3's key) is read: the caller wraps
        the environment in :class:`usv_nav.history.FrameHistory` (``k`` frames, bounds tiled frame by frame;
        rl_zoo3's ``VecFrameStack`` lays the values out the same way) and the navigation features extractor gets
        ``n_frames=k``
    """
    entry = copy.deepcopy(dict(hyperparams))
    overrides = dict(overrides or {})
    for key in ("policy_kwargs", "replay_buffer_kwargs", "replay_buffer_class"):
        if isinstance(entry.get(key), str):
            entry[key] = _evaluate(key, entry[key])
        if isinstance(overrides.get(key), str):
            overrides[key] = _evaluate(key, overrides[key])
    if isinstance(overrides.get("policy_kwargs"), Mapping) and isinstance(entry.get("policy_kwargs"), Mapping):
        overrides["policy_kwargs"] = {**entry["policy_kwargs"], **overrides["policy_kwargs"]}
    entry.update(overrides)
    _check_env_kwargs(entry.get("env_kwargs"), "in --hyperparams" if "env_kwargs" in overrides else "in the hyperparameters")
    entry = integer_hyperparameters(entry)
    frame_stack = check_frame_stack(entry.get("frame_stack"), "hyperparameter frame_stack")
    n_envs = check_n_envs(entry.get("n_envs"), "hyperparameter n_envs")
    unsupported = [key for key in ("normalize", "env_wrapper", "callback") if entry.get(key)]
    if unsupported:
        raise ValueError(f"hyperparameters {unsupported} need rl_zoo3: run them with `python -m sb3_driqn.zoo train`")
    for key in ("learning_rate", "body_learning_rate"):
        if key in entry:
            entry[key] = _schedule(key, entry[key])
    if isinstance(entry.get("train_freq"), list):
        entry["train_freq"] = tuple(entry["train_freq"])
    policy = entry.get("policy", "MlpPolicy")
    n_timesteps = int(float(entry.get("n_timesteps", 0)))
    env_kwargs = dict(entry.get("env_kwargs") or {})
    kwargs = {key: value for key, value in entry.items() if key not in _ZOO_KEYS}
    if frame_stack > 1:  # one frame: the entry's policy_kwargs as they are (the runs made so far)
        policy_kwargs = frame_history_policy_kwargs(policy, kwargs.get("policy_kwargs"), frame_stack)
        if policy_kwargs:
            kwargs["policy_kwargs"] = policy_kwargs
    return ModelArguments(policy, kwargs, n_timesteps, env_kwargs, frame_stack, n_envs)
