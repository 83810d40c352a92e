"""Checkpoints of a whole training run, written atomically, and training resumed from them.

A checkpoint is a directory holding everything the next training step depends on, so that a run killed at any
moment continues from its last checkpoint as if it had never stopped (on CPU, with the same seed, the same library
versions and the same number of torch threads, bit for bit: see ``docs/checkpointing.md``):

``model.zip``
    the model as ``model.save`` writes it: parameters, optimizer state (Adam moments and step counts of every
    parameter group), the counters ``num_timesteps``, ``_n_updates``, ``_n_calls``, ``_episode_num``, the
    learning-rate and exploration schedules and their position ``_current_progress_remaining``, the last
    observation and episode-start flags of every environment, the episode statistics buffers.
``replay_buffer.pkl``
    the replay buffer (a :class:`~sb3_driqn.common.buffers.GroupedReplayBuffer` keeps its group ids and index
    arrays).
``env.pkl``
    the training ``VecEnv`` pickled whole with cloudpickle: every environment in the middle of its episode (robot
    state, scenario, step count), its ``np_random``, the noise mixture's seed sequence and episode generators, the
    ``Monitor`` statistics, the ``DummyVecEnv`` buffers and pending seeds.
``rng.pkl``
    the random states: Python's ``random``, NumPy's global generator (replay sampling, epsilon-greedy), torch's
    CPU (and CUDA) generators (quantile fractions), the model's ``action_space`` generator (warm-up actions).
``state.pkl``
    model state that ``model.save`` leaves out but that training reads: DRIQN's QP solver (its previous weights
    warm-start the next solve and are its fallback).
``evaluations.npz``, ``evaluation_state.json``
    the state of the run's callbacks that keep one (:class:`CheckpointState`): the evaluation history of the
    :class:`~sb3_driqn.navigation.callbacks.NavigationEvalCallback` (when there is one).
``checkpoint.json``
    the manifest: format version, algorithm, counters, the number of training environments (``n_envs``), why it
    was written, and the size and SHA-256 of every file; written last.

Atomicity: a checkpoint is written into a hidden temporary directory next to the others, every file is flushed to
disk, then the directory is renamed to ``checkpoint_<num_timesteps>`` (one atomic rename) and the pointer file
``latest`` is replaced atomically; only then are older checkpoints removed. At every moment the save directory
holds at least one complete checkpoint (after the first), and a half-written one is never taken for a complete one.

:class:`TrainingCheckpointCallback` saves periodically, at the start of a rollout (the point of SB3's loop where the
previous gradient steps are done and the next environment step is not), so that resuming re-enters the loop at
exactly the same place. :func:`load_checkpoint` rebuilds the model with its environment, buffer and random states;
:func:`resume_training` continues ``learn`` to a total number of steps.
"""

from __future__ import annotations

import json
import os
import pickle
import random
import re
import shutil
import time
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, EventCallback

from sb3_driqn.common.guards import attach_final_saver, attached_final_saver, detach_final_saver
from sb3_driqn.common.io import atomic_write_text, fsync_directory, sha256_file

__all__ = [
    "CHECKPOINT_FORMAT_VERSION",
    "Checkpoint",
    "CheckpointError",
    "TrainingCheckpointCallback",
    "checkpoint_summary",
    "find_checkpoint",
    "list_checkpoints",
    "load_checkpoint",
    "resume_training",
    "save_checkpoint",
]

CHECKPOINT_FORMAT_VERSION = 1
MANIFEST_FILE = "checkpoint.json"
LATEST_FILE = "latest"
MODEL_FILE = "model.zip"
REPLAY_BUFFER_FILE = "replay_buffer.pkl"
ENV_FILE = "env.pkl"
RNG_FILE = "rng.pkl"
STATE_FILE = "state.pkl"
CHECKPOINT_PREFIX = "checkpoint_"
_INCOMPLETE_PREFIX = ".incomplete-"
_CHECKPOINT_NAME = re.compile(r"^checkpoint_(\d+)(?:_([a-z_]+))?$")

#: Attributes that ``model.save`` excludes but that training reads; saved in ``state.pkl`` and put back on load.
RESTORED_ATTRIBUTES = ("qp_solver",)


@runtime_checkable
class CheckpointState(Protocol):
    """A callback whose state goes into the training checkpoints and comes back on resume (the state hook).

    :class:`~sb3_driqn.navigation.callbacks.NavigationEvalCallback` keeps its evaluation history so; any callback
    with these three methods is found among ``learn``'s callbacks, and this module knows nothing else of it.
    """

    def save_checkpoint_state(self, directory: Path) -> dict[str, Any] | None:
        """Write the state's files into the checkpoint ``directory``; return the manifest's ``"evaluation"`` entry."""

    def checkpoint_state_files(self) -> tuple[str, ...]:
        """The names of the files :meth:`save_checkpoint_state` writes (checked by SHA-256 like the others)."""

    def restore_checkpoint_state(self, directory: Path) -> None:
        """Continue from the state saved in the checkpoint ``directory`` at the next ``learn``."""


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: missing, incomplete, corrupt, or written by another version or algorithm."""


# ----------------------------------------------------------------------------------------------------------------------
# Small helpers
# ----------------------------------------------------------------------------------------------------------------------


def _fsync_file(path: Path) -> None:
    with open(path, "rb+") as handle:
        os.fsync(handle.fileno())


def _write_pickle(path: Path, obj: Any, use_cloudpickle: bool = False) -> None:
    with open(path, "wb") as handle:
        if use_cloudpickle:
            import cloudpickle

            cloudpickle.dump(obj, handle, protocol=pickle.HIGHEST_PROTOCOL)
        else:
            pickle.dump(obj, handle, protocol=pickle.HIGHEST_PROTOCOL)


def _read_pickle(path: Path) -> Any:
    with open(path, "rb") as handle:
        return pickle.load(handle)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def _checkpoint_name(num_timesteps: int, reason: str) -> str:
    name = f"{CHECKPOINT_PREFIX}{int(num_timesteps):012d}"
    return name if reason in ("periodic", "final") else f"{name}_{reason}"


def _vec_env_state(env: Any) -> Any:
    """The training VecEnv as an object that pickles completely (a ``VecNormalize`` drops its venv otherwise)."""
    from stable_baselines3.common.vec_env import VecNormalize

    if isinstance(env, VecNormalize):
        return _FullVecNormalize(env)
    return env


@dataclass
class _FullVecNormalize:
    """Pickles a ``VecNormalize`` with everything (its ``__getstate__`` leaves out ``venv`` and ``returns``)."""

    env: Any

    def __reduce__(self) -> tuple[Any, ...]:
        state = {key: value for key, value in self.env.__dict__.items() if key != "class_attributes"}
        return (_rebuild_vec_normalize, (type(self.env), state))


def _rebuild_vec_normalize(cls: type, state: dict[str, Any]) -> Any:
    import inspect

    env = cls.__new__(cls)
    env.__dict__.update(state)
    env.class_attributes = dict(inspect.getmembers(cls))  # what VecEnvWrapper.__init__ sets
    return _FullVecNormalize(env)


def _unwrap_env_state(env: Any) -> Any:
    return env.env if isinstance(env, _FullVecNormalize) else env


# ----------------------------------------------------------------------------------------------------------------------
# Random states
# ----------------------------------------------------------------------------------------------------------------------


def capture_rng_state(model: Any) -> dict[str, Any]:
    """The random states training draws from: Python, NumPy's global generator, torch (CPU, CUDA), the action space."""
    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": th.get_rng_state(),
        "torch_cuda": th.cuda.get_rng_state_all() if th.cuda.is_available() and th.cuda.is_initialized() else None,
        "action_space": None,
    }
    action_space = getattr(model, "action_space", None)
    if action_space is not None and getattr(action_space, "_np_random", None) is not None:
        state["action_space"] = action_space._np_random.bit_generator.state
    return state


def restore_rng_state(model: Any, state: Mapping[str, Any]) -> None:
    """Put back the random states of :func:`capture_rng_state`."""
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    th.set_rng_state(state["torch"])
    if state.get("torch_cuda") is not None and th.cuda.is_available():
        th.cuda.set_rng_state_all(state["torch_cuda"])
    if state.get("action_space") is not None and getattr(model, "action_space", None) is not None:
        model.action_space.np_random.bit_generator.state = state["action_space"]


# ----------------------------------------------------------------------------------------------------------------------
# Saving
# ----------------------------------------------------------------------------------------------------------------------


def _find_callbacks(callback: Any, kind: type) -> Iterator[Any]:
    """Every callback of type ``kind`` in a callback tree (lists, event callbacks and their children)."""
    if callback is None:
        return
    if isinstance(callback, list | tuple):
        for item in callback:
            yield from _find_callbacks(item, kind)
        return
    if isinstance(callback, kind):
        yield callback
    if isinstance(callback, CallbackList):
        yield from _find_callbacks(callback.callbacks, kind)
    if isinstance(callback, EventCallback):
        yield from _find_callbacks(callback.callback, kind)
        yield from _find_callbacks(getattr(callback, "callback_on_new_best", None), kind)


def _clean_incomplete(save_path: Path) -> None:
    """Remove temporary directories left by writers that died (never those of a live process)."""
    for entry in save_path.glob(f"{_INCOMPLETE_PREFIX}*"):
        match = re.search(r"-(\d+)$", entry.name)
        if match and int(match.group(1)) != os.getpid() and _pid_alive(int(match.group(1))):
            continue
        shutil.rmtree(entry, ignore_errors=True)


def save_checkpoint(
    model: Any,
    save_path: str | os.PathLike,
    *,
    eval_callback: Any = None,
    save_replay_buffer: bool = True,
    save_env: bool = True,
    keep_last: int | None = 1,
    reason: str = "periodic",
    update_latest: bool = True,
    settings: Mapping[str, Any] | None = None,
    run_identity: Mapping[str, Any] | None = None,
) -> Path:
    """Write a checkpoint of ``model`` (and its training environment, buffer, random states) into ``save_path``.

    :param model: an SB3 off-policy model (IQN, DRIQN, DQN, ...) with its training environment set
    :param save_path: the directory of the run's checkpoints (created if needed)
    :param eval_callback: a :class:`~sb3_driqn.navigation.callbacks.NavigationEvalCallback` whose history is saved too
    :param save_replay_buffer: include the replay buffer (without it, a resumed run refills an empty buffer)
    :param save_env: include the pickled training environment (without it, a resumed run resets new envs)
    :param keep_last: how many periodic checkpoints to keep (older ones are deleted once the new one is complete);
        ``None`` keeps all
    :param reason: ``"periodic"``, ``"final"``, or another word that marks a special checkpoint (e.g.
        ``"nonfinite"``), kept apart from the rotation and named ``checkpoint_<t>_<reason>``
    :param update_latest: point ``latest`` to the new checkpoint
    :param settings: the checkpoint callback's settings, stored so that :func:`resume_training` keeps saving alike
    :param run_identity: what makes the run this run (seed, environment, algorithm, hyperparameters' hash; see
        :func:`sb3_driqn.experiments.training.run_identity`), stored as the manifest's ``"run_identity"`` so that a
        resume can tell a checkpoint of another run in the same directory (``None``: not stored)
    :return: the new checkpoint's directory
    """
    if keep_last is not None and (not isinstance(keep_last, int) or keep_last < 1):
        raise ValueError(f"keep_last={keep_last!r} must be a positive integer or None (keep every checkpoint)")
    if not re.fullmatch(r"[a-z_]+", reason):
        raise ValueError(f"reason={reason!r} must be a lower-case word (letters and underscores)")
    if getattr(model, "env", None) is None and save_env:
        raise ValueError("the model has no environment to save; set one (model.set_env) or pass save_env=False")
    save_path = Path(save_path)
    save_path.mkdir(parents=True, exist_ok=True)
    _clean_incomplete(save_path)
    name = _checkpoint_name(model.num_timesteps, reason)
    temporary = save_path / f"{_INCOMPLETE_PREFIX}{name}-{os.getpid()}"
    shutil.rmtree(temporary, ignore_errors=True)
    temporary.mkdir()
    try:
        files, callback_state = _write_checkpoint_files(model, temporary, eval_callback, save_replay_buffer, save_env)
        manifest = {
            "format_version": CHECKPOINT_FORMAT_VERSION,
            "algorithm": f"{type(model).__module__}.{type(model).__qualname__}",
            "num_timesteps": int(model.num_timesteps),
            "n_updates": int(getattr(model, "_n_updates", 0)),
            "episode_num": int(getattr(model, "_episode_num", 0)),
            "n_envs": int(getattr(model, "n_envs", 1)),
            "reason": reason,
            "created": time.time(),
            "exact_resume": reason in ("periodic", "final"),
            "has_replay_buffer": REPLAY_BUFFER_FILE in files,
            "has_env": ENV_FILE in files,
            "evaluation": callback_state,
            "settings": dict(settings or {}),
            **({"run_identity": dict(run_identity)} if run_identity is not None else {}),
            "versions": _versions(),
            "files": files,
        }
        (temporary / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2) + "\n")
        _fsync_file(temporary / MANIFEST_FILE)
        fsync_directory(temporary)
        final = save_path / name
        if final.exists():  # the same step saved again (e.g. a final save right after a periodic one)
            old = save_path / f"{_INCOMPLETE_PREFIX}old-{name}-{os.getpid()}"
            final.rename(old)
            temporary.rename(final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            temporary.rename(final)
        fsync_directory(save_path)
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        raise
    if update_latest:
        atomic_write_text(save_path / LATEST_FILE, name + "\n")
    if reason in ("periodic", "final"):
        regular = [path for path in list_checkpoints(save_path) if _is_regular(path) and path != final]
        # checkpoints of more steps than this one belong to a run that was abandoned (resumed from an earlier
        # checkpoint, or a new run in the same directory): they would be taken for the newest
        stale = [path for path in regular if _steps_of(path) > model.num_timesteps]
        older = [path for path in regular if _steps_of(path) <= model.num_timesteps]
        removed = stale + (older[: max(len(older) - (keep_last - 1), 0)] if keep_last is not None else [])
        for old_checkpoint in removed:
            shutil.rmtree(old_checkpoint, ignore_errors=True)
    return final


def _steps_of(path: Path) -> int:
    match = _CHECKPOINT_NAME.match(path.name)
    return int(match.group(1)) if match else -1


def _is_regular(path: Path) -> bool:
    match = _CHECKPOINT_NAME.match(path.name)
    return bool(match) and match.group(2) is None


def _versions() -> dict[str, str]:
    import gymnasium
    import stable_baselines3

    import sb3_driqn

    return {
        "sb3_driqn": sb3_driqn.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": th.__version__,
        "numpy": np.__version__,
        "gymnasium": gymnasium.__version__,
    }


def _write_checkpoint_files(
    model: Any, directory: Path, eval_callback: Any, save_replay_buffer: bool, save_env: bool
) -> tuple[dict[str, dict[str, Any]], dict[str, Any] | None]:
    model.save(directory / MODEL_FILE)
    written = [MODEL_FILE]
    if save_replay_buffer and getattr(model, "replay_buffer", None) is not None:
        with open(directory / REPLAY_BUFFER_FILE, "wb") as handle:
            model.save_replay_buffer(handle)
        written.append(REPLAY_BUFFER_FILE)
    if save_env:
        try:
            _write_pickle(directory / ENV_FILE, _vec_env_state(model.env), use_cloudpickle=True)
        except Exception as error:
            raise CheckpointError(
                f"the training environment {type(model.env).__name__} cannot be pickled ({type(error).__name__}: "
                f"{error}); use a DummyVecEnv of picklable envs, or save_env=False (a resumed run then starts new "
                "episodes and is not identical to an uninterrupted one)"
            ) from error
        written.append(ENV_FILE)
    _write_pickle(directory / RNG_FILE, capture_rng_state(model))
    written.append(RNG_FILE)
    state = {name: getattr(model, name) for name in RESTORED_ATTRIBUTES if hasattr(model, name)}
    _write_pickle(directory / STATE_FILE, state, use_cloudpickle=True)
    written.append(STATE_FILE)
    callback_state = None
    if eval_callback is not None:
        callback_state = eval_callback.save_checkpoint_state(directory)
        written += list(eval_callback.checkpoint_state_files())
    files = {}
    for name in written:
        path = directory / name
        _fsync_file(path)
        files[name] = {"size": path.stat().st_size, "sha256": sha256_file(path)}
    return files, callback_state


# ----------------------------------------------------------------------------------------------------------------------
# The callback
# ----------------------------------------------------------------------------------------------------------------------


class TrainingCheckpointCallback(BaseCallback):
    """Save a full training checkpoint every ``save_freq`` environment steps (and at the end of training).

    A checkpoint is taken at the start of the first rollout at or after each multiple of ``save_freq`` (total
    steps over all envs), where the gradient steps of the previous rollout are done and the next environment step
    has not started: resuming from it continues SB3's training loop at exactly that point. The evaluation history
    of a :class:`~sb3_driqn.navigation.callbacks.NavigationEvalCallback` (``eval_callback``, or the first one found
    among the callbacks given to ``learn``) goes into the checkpoint too. See :func:`save_checkpoint` for the files.

    :param save_freq: steps between checkpoints (> 0)
    :param save_path: directory of the checkpoints (``checkpoint_<num_timesteps>/`` and the pointer ``latest``)
    :param eval_callback: the evaluation callback whose history to save (``None``: found among ``learn``'s callbacks)
    :param save_replay_buffer: include the replay buffer
    :param save_env: include the training environment (pickled whole)
    :param keep_last: periodic checkpoints kept (older ones are deleted once a newer one is complete); ``None``: all
    :param save_on_training_end: also save when ``learn`` ends normally (not after a callback stopped it mid-rollout,
        where the environment is one step ahead of the stored transitions)
    :param verbose: 1 prints a line per checkpoint
    :param run_identity: stored in every manifest (see :func:`save_checkpoint`): what makes the run this run
    """

    def __init__(
        self,
        save_freq: int,
        save_path: str | os.PathLike,
        *,
        eval_callback: Any = None,
        save_replay_buffer: bool = True,
        save_env: bool = True,
        keep_last: int | None = 1,
        save_on_training_end: bool = True,
        verbose: int = 0,
        run_identity: Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__(verbose=verbose)
        if isinstance(save_freq, bool) or not isinstance(save_freq, int | np.integer) or save_freq < 1:
            raise ValueError(f"save_freq={save_freq!r} must be a positive integer (environment steps between checkpoints)")
        if keep_last is not None and (isinstance(keep_last, bool) or not isinstance(keep_last, int) or keep_last < 1):
            raise ValueError(f"keep_last={keep_last!r} must be a positive integer or None (keep every checkpoint)")
        self.save_freq = int(save_freq)
        self.save_path = Path(save_path)
        self.eval_callback = eval_callback
        self.save_replay_buffer = save_replay_buffer
        self.save_env = save_env
        self.keep_last = keep_last
        self.save_on_training_end = save_on_training_end
        self.run_identity = None if run_identity is None else dict(run_identity)
        self.last_checkpoint: Path | None = None
        self._next_save = self.save_freq
        self._at_rollout_boundary = True

    @property
    def settings(self) -> dict[str, Any]:
        """The arguments stored in each manifest (used by :func:`resume_training` to keep checkpointing alike)."""
        return {
            "save_freq": self.save_freq,
            "save_replay_buffer": self.save_replay_buffer,
            "save_env": self.save_env,
            "keep_last": self.keep_last,
            "save_on_training_end": self.save_on_training_end,
        }

    def _init_callback(self) -> None:
        self.save_path.mkdir(parents=True, exist_ok=True)
        self._next_save = (self.model.num_timesteps // self.save_freq + 1) * self.save_freq
        self._at_rollout_boundary = True
        attach_final_saver(self.model, self)

    def _on_training_start(self) -> None:
        if self.eval_callback is None:
            found = list(_find_callbacks(self.locals.get("callback"), CheckpointState))
            self.eval_callback = found[0] if found else None

    def _on_rollout_start(self) -> None:
        self._at_rollout_boundary = True
        if self.model.num_timesteps >= self._next_save:
            self.save("periodic")
            self._next_save = (self.model.num_timesteps // self.save_freq + 1) * self.save_freq

    def _on_step(self) -> bool:
        self._at_rollout_boundary = False
        return True

    def _on_rollout_end(self) -> None:
        # SB3 trains after on_rollout_end and before the next on_rollout_start or on_training_end
        self._at_rollout_boundary = True

    def _on_training_end(self) -> None:
        detach_final_saver(self.model, self)
        if not self.save_on_training_end:
            return
        if not self._at_rollout_boundary:
            if self.verbose >= 1:
                print("training was stopped in the middle of a rollout: no final checkpoint (the last one is kept)")
            return
        latest = self.last_checkpoint
        if latest is not None and latest.name == _checkpoint_name(self.model.num_timesteps, "periodic"):
            return  # nothing happened since
        self.save("final")

    def save(self, reason: str = "periodic", update_latest: bool | None = None) -> Path:
        """Write a checkpoint now and return its directory.

        :param reason: ``"periodic"``, ``"final"`` or a special word (``"nonfinite"``: kept apart, ``latest`` unchanged)
        :param update_latest: point ``latest`` to it (default: for periodic and final checkpoints)
        """
        regular = reason in ("periodic", "final")
        path = save_checkpoint(
            self.model,
            self.save_path,
            eval_callback=self.eval_callback,
            save_replay_buffer=self.save_replay_buffer,
            save_env=self.save_env,
            keep_last=self.keep_last,
            reason=reason,
            update_latest=regular if update_latest is None else update_latest,
            settings=self.settings,
            run_identity=self.run_identity,
        )
        if regular:
            self.last_checkpoint = path
        if self.verbose >= 1:
            print(f"checkpoint ({reason}) at {self.model.num_timesteps} steps: {path}")
        return path


def attached_checkpoint_callback(model: Any) -> TrainingCheckpointCallback | None:
    """The :class:`TrainingCheckpointCallback` of the ``learn`` call running on ``model`` (``None`` if there is none)."""
    saver = attached_final_saver(model)
    return saver if isinstance(saver, TrainingCheckpointCallback) else None


# ----------------------------------------------------------------------------------------------------------------------
# Loading
# ----------------------------------------------------------------------------------------------------------------------


def _read_manifest(directory: Path) -> dict[str, Any]:
    path = directory / MANIFEST_FILE
    if not path.is_file():
        raise CheckpointError(f"{directory} is not a complete checkpoint: {MANIFEST_FILE} is missing")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise CheckpointError(f"{path} is not readable ({type(error).__name__}: {error})") from error
    if not isinstance(manifest, dict) or "format_version" not in manifest:
        raise CheckpointError(f"{path} is not a checkpoint manifest of sb3-driqn")
    if manifest["format_version"] != CHECKPOINT_FORMAT_VERSION:
        raise CheckpointError(
            f"{directory} has checkpoint format {manifest['format_version']}; this version reads {CHECKPOINT_FORMAT_VERSION}"
        )
    return manifest


def list_checkpoints(save_path: str | os.PathLike) -> list[Path]:
    """The complete checkpoint directories under ``save_path``, oldest first (by steps, special ones after regular)."""
    save_path = Path(save_path)
    found = []
    for entry in save_path.iterdir() if save_path.is_dir() else ():
        match = _CHECKPOINT_NAME.match(entry.name)
        if match and entry.is_dir() and (entry / MANIFEST_FILE).is_file():
            found.append((int(match.group(1)), match.group(2) is not None, entry))
    return [entry for _, _, entry in sorted(found)]


def find_checkpoint(path: str | os.PathLike) -> Path:
    """The checkpoint directory meant by ``path``: a checkpoint itself, or a save directory (its ``latest``, else
    its newest complete regular checkpoint).

    :raises CheckpointError: nothing usable there
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint path {path} does not exist")
    if (path / MANIFEST_FILE).is_file():
        return path
    if not path.is_dir():
        raise CheckpointError(f"{path} is not a checkpoint directory")
    pointer = path / LATEST_FILE
    if pointer.is_file():
        candidate = path / pointer.read_text().strip()
        if candidate.name and (candidate / MANIFEST_FILE).is_file():
            return candidate
    regular = [entry for entry in list_checkpoints(path) if _is_regular(entry)]
    if regular:
        return regular[-1]
    for child in ("checkpoints",):  # a run directory of sb3-driqn train
        if (path / child).is_dir():
            return find_checkpoint(path / child)
    raise CheckpointError(f"no complete checkpoint under {path} (expected {CHECKPOINT_PREFIX}<steps>/ directories)")


def _verify_files(directory: Path, manifest: Mapping[str, Any], verify_hashes: bool) -> None:
    for name, entry in manifest.get("files", {}).items():
        path = directory / name
        if not path.is_file():
            raise CheckpointError(f"checkpoint {directory} is missing {name}")
        size = path.stat().st_size
        if size != entry["size"]:
            raise CheckpointError(
                f"checkpoint file {path} has {size} bytes, the manifest says {entry['size']}: the file is damaged"
            )
        if verify_hashes and sha256_file(path) != entry["sha256"]:
            raise CheckpointError(f"checkpoint file {path} does not match its SHA-256 in the manifest: the file is damaged")


def _algorithm_class(name: str) -> type:
    import importlib

    module_name, _, class_name = name.rpartition(".")
    try:
        return getattr(importlib.import_module(module_name), class_name)
    except (ImportError, AttributeError) as error:
        raise CheckpointError(f"the checkpoint was written by {name}, which cannot be imported: {error}") from error


@dataclass
class Checkpoint:
    """A loaded checkpoint.

    :param path: its directory
    :param manifest: the contents of ``checkpoint.json``
    :param model: the model, with environment, replay buffer and random states restored
    :param settings: the checkpoint callback's settings (``resume_training`` keeps saving alike)
    """

    path: Path
    manifest: dict[str, Any]
    model: Any
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def has_callback_state(self) -> bool:
        """Whether a callback's state (:class:`CheckpointState`: the evaluation history) was saved with it."""
        return self.manifest.get("evaluation") is not None

    @property
    def num_timesteps(self) -> int:
        return int(self.model.num_timesteps)


def load_checkpoint(
    path: str | os.PathLike,
    *,
    env: Any = None,
    device: str | th.device = "auto",
    custom_objects: Mapping[str, Any] | None = None,
    verify: bool = True,
    restore_rng: bool = True,
) -> Checkpoint:
    """Rebuild the model of a checkpoint with its training environment, replay buffer and random states.

    :param path: a checkpoint directory, or the save directory (its latest checkpoint is used)
    :param env: a training environment to use instead of the saved one (its episodes start anew: the resumed run
        is then not identical to an uninterrupted one); required when the checkpoint has no ``env.pkl``
    :param device: device of the model
    :param custom_objects: passed to ``load`` (objects to use instead of unpickling them)
    :param verify: check the size and SHA-256 of every file against the manifest
    :param restore_rng: put the random states back (leave ``True`` to resume a run)
    :raises CheckpointError: a missing, incomplete or damaged checkpoint
    """
    directory = find_checkpoint(path)
    manifest = _read_manifest(directory)
    _verify_files(directory, manifest, verify)
    algorithm = _algorithm_class(manifest["algorithm"])
    try:
        model = algorithm.load(directory / MODEL_FILE, env=None, device=device, custom_objects=custom_objects)
    except Exception as error:
        raise CheckpointError(
            f"the model of checkpoint {directory} cannot be loaded: {type(error).__name__}: {error}"
        ) from error
    if env is not None:
        model.set_env(env, force_reset=True)
    elif manifest.get("has_env"):
        training_env = _unwrap_env_state(_read_pickle(directory / ENV_FILE))
        model.set_env(training_env, force_reset=False)
    else:
        raise CheckpointError(f"checkpoint {directory} holds no environment (saved with save_env=False): pass env=...")
    if manifest.get("has_replay_buffer"):
        with open(directory / REPLAY_BUFFER_FILE, "rb") as handle:
            model.load_replay_buffer(handle)
        model.replay_buffer.device = model.device
    for name, value in _read_pickle(directory / STATE_FILE).items():
        setattr(model, name, value)
    if restore_rng:
        restore_rng_state(model, _read_pickle(directory / RNG_FILE))
    return Checkpoint(directory, manifest, model, dict(manifest.get("settings") or {}))


# ----------------------------------------------------------------------------------------------------------------------
# Resuming
# ----------------------------------------------------------------------------------------------------------------------


def resume_training(
    checkpoint_dir: str | os.PathLike,
    total_timesteps: int,
    *,
    callback: Any = None,
    env: Any = None,
    device: str | th.device = "auto",
    log_interval: int = 4,
    tb_log_name: str | None = None,
    progress_bar: bool = False,
    keep_checkpointing: bool = True,
    verify: bool = True,
    logger: Any = None,
) -> Any:
    """Load the latest checkpoint of a run and continue training until ``total_timesteps`` steps in all.

    ``total_timesteps`` is the run's total (as given to the first ``learn``), not the steps still to do, so the
    schedules (learning rate, exploration, DRIQN's body learning rate) continue exactly as in an uninterrupted run.
    Every :class:`~sb3_driqn.navigation.callbacks.NavigationEvalCallback` in ``callback`` continues the checkpoint's
    evaluation history (evaluations made after the checkpoint by the interrupted process are dropped and redone).
    Unless ``callback`` has a :class:`TrainingCheckpointCallback`, one is added that goes on saving into the same
    directory with the stored settings.

    :param checkpoint_dir: a save directory of :class:`TrainingCheckpointCallback` (or one checkpoint in it)
    :param total_timesteps: the run's total number of environment steps
    :param callback: callbacks of the continued ``learn`` (pass the same evaluation callback as the first time)
    :param env: a new training environment instead of the saved one (not identical to an uninterrupted run)
    :param device: device of the model
    :param log_interval: passed to ``learn``
    :param tb_log_name: passed to ``learn`` (default: the algorithm's)
    :param progress_bar: passed to ``learn``
    :param keep_checkpointing: add a checkpoint callback when ``callback`` has none
    :param verify: check the checkpoint files against their SHA-256
    :param logger: an SB3 ``Logger`` for the continued training (default: the one SB3 configures)
    :return: the trained model
    """
    if isinstance(total_timesteps, bool) or not isinstance(total_timesteps, int | np.integer) or total_timesteps < 1:
        raise ValueError(f"total_timesteps={total_timesteps!r} must be a positive integer (the run's total steps)")
    checkpoint = load_checkpoint(checkpoint_dir, env=env, device=device, verify=verify)
    model = checkpoint.model
    callbacks = list(callback) if isinstance(callback, list | tuple) else ([] if callback is None else [callback])
    eval_callbacks = list(_find_callbacks(callbacks, CheckpointState))
    for eval_callback in eval_callbacks:
        eval_callback.restore_checkpoint_state(checkpoint.path)
    if checkpoint.has_callback_state and not eval_callbacks:
        warnings.warn(
            f"checkpoint {checkpoint.path} holds an evaluation history, but no NavigationEvalCallback was given: "
            "pass the same evaluation callback as the first run to continue it",
            UserWarning,
            stacklevel=2,
        )
    if keep_checkpointing and not list(_find_callbacks(callbacks, TrainingCheckpointCallback)):
        settings = {**checkpoint.settings}
        save_freq = int(settings.pop("save_freq", 0)) or max(int(model.num_timesteps), 1)
        known = {"save_replay_buffer", "save_env", "keep_last", "save_on_training_end"}
        callbacks.append(
            TrainingCheckpointCallback(
                save_freq,
                checkpoint.path.parent,
                eval_callback=eval_callbacks[0] if eval_callbacks else None,
                run_identity=checkpoint.manifest.get("run_identity"),
                **{key: value for key, value in settings.items() if key in known},
            )
        )
    if logger is not None:
        model.set_logger(logger)
    remaining = int(total_timesteps) - int(model.num_timesteps)
    if remaining <= 0:
        return model
    learn_kwargs: dict[str, Any] = {"log_interval": log_interval, "progress_bar": progress_bar}
    if tb_log_name is not None:
        learn_kwargs["tb_log_name"] = tb_log_name
    model.learn(remaining, callback=CallbackList(callbacks) if callbacks else None, reset_num_timesteps=False, **learn_kwargs)
    return model


def checkpoint_summary(path: str | os.PathLike) -> dict[str, Any]:
    """The manifest of the checkpoint meant by ``path`` (see :func:`find_checkpoint`), without loading the model."""
    directory = find_checkpoint(path)
    return {"path": str(directory), **_read_manifest(directory)}
