"""Resumable sweeps: many independent run units, each in its own directory, on a local process pool or on Ray.

A *run unit* (:class:`SweepUnit`) is one cell of an experiment grid, typically one (method, setting, seed)
triple. It has a ``run_id`` (a relative path such as ``DRIQN/gaussian+poisson-0.6/seed_2``, which is also its
directory under the sweep's output directory) and a JSON-serialisable ``config`` that the run function reads.
:func:`run_sweep` executes a run function on every unit and keeps, per run directory:

``unit.json``
    the unit (run id and config), written before the run starts; a later sweep into the same directory with a
    different config for the same run id is refused instead of silently mixing results.
``status.json``
    ``state`` (``running``, ``done`` or ``failed``), the attempt number, start/end time and duration.
``result.json``
    what the run function returned (a JSON-serialisable mapping, or ``null``).
``done``
    the completion marker, written last: a run is finished if and only if this file exists. It records when the
    run finished and the shape of its result (``null``, or an object and its top-level keys), so that a
    ``result.json`` damaged or emptied afterwards is told from a run that returned nothing.
``error.txt``
    the traceback of the last failed attempt (earlier ones are kept as ``error.attempt<k>.txt``).

Every file is written atomically (:mod:`sb3_driqn.common.io`), so a crash or a Ctrl-C loses at most the runs
that were in progress. A worker process of the local pool that dies fails its own run; the other runs in flight,
which Python's process pool fails with it, are run again once. Re-running the same sweep skips finished runs and
starts the others again (unfinished runs from the beginning, or from whatever checkpoint the run function finds in
its directory: :func:`~sb3_driqn.experiments.runner.execute_run` continues a training run from its last
checkpoint).
A run that raises is reported (traceback file, its last lines in the ``sweep.json`` summary, console) and does
not stop the other runs.

Every file read back is validated. A damaged one (truncated, emptied, ``null`` where an object belongs, a result
deleted while ``done`` exists) raises :class:`RunFileError`, one line naming the file and what is wrong.
:func:`run_sweep` runs such a unit again, with a :class:`RunFileWarning` that names the file (kept beside as
``<name>.damaged``); :func:`load_results` leaves it out and lists it in its ``skipped`` attribute;
:func:`read_run_result` reads one finished run's result or raises.

One writer per directory: :func:`run_sweep` holds :func:`~sb3_driqn.common.dirlock.lock_directory` on its output
directory, so a second sweep into it is refused (:class:`~sb3_driqn.common.dirlock.DirectoryLockedError`, naming
the holder) instead of running every unit a second time.

Workers die with their sweep. SIGTERM and SIGHUP (a ``kill``, a closed terminal) stop the sweep as Ctrl-C does:
it stops its workers, writes ``sweep.json`` and raises :class:`SweepTerminated` (a ``KeyboardInterrupt``). When the
sweep process dies without running any code (SIGKILL), each worker of the local pool ends by itself: the kernel's
parent-death signal (Linux) sends it SIGTERM, and on every platform a watchdog thread in it notices that its parent
changed and ends it. The runs they held stay unfinished and are resumed by the next sweep. With Ray, a local
instance that the sweep started is shut down on SIGTERM and SIGHUP; see :func:`_run_on_ray` for SIGKILL.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import signal
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path, PurePosixPath
from typing import Any

from sb3_driqn.common.dirlock import lock_directory
from sb3_driqn.common.io import atomic_write_json, atomic_write_text, to_jsonable
from sb3_driqn.common.orphan_guard import OrphanGuard, descendants, end_processes

__all__ = [
    "BACKENDS",
    "SweepUnit",
    "SweepSummary",
    "RunOutcome",
    "RunFileError",
    "RunFileWarning",
    "LoadedResults",
    "SweepTerminated",
    "run_sweep",
    "run_unit",
    "unit_state",
    "read_run_result",
    "read_unit_file",
    "read_status_file",
    "read_done_marker",
    "load_results",
    "previous_attempts",
    "total_elapsed",
    "remove_run",
    "ensure_writable_directory",
]

BACKENDS = ("local", "ray")
DONE_MARKER = "done"
UNIT_FILE = "unit.json"
STATUS_FILE = "status.json"
RESULT_FILE = "result.json"
ERROR_FILE = "error.txt"
SUMMARY_FILE = "sweep.json"
#: Lines of each failed run's traceback copied into ``sweep.json``.
TRACEBACK_LINES_IN_SUMMARY = 40
#: Suffix of a damaged run file set aside before its run is redone (``result.json.damaged``).
DAMAGED_SUFFIX = ".damaged"
RUN_STATES = ("running", "done", "failed")
#: Signals that stop a sweep as Ctrl-C does (where the platform has them).
TERMINATION_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))
#: How often a pool worker's watchdog checks that its parent is still the sweep process (seconds).
PARENT_WATCH_INTERVAL_S = 0.5
#: How long an orphaned worker gives its run to end on SIGTERM before it exits regardless (seconds).
ORPHAN_GRACE_S = 10.0
#: How often a local Ray instance is started before the sweep gives up. Ray waits a fixed 30 s for its raylet to
#: register (``ray/_private/node.py``), which a machine busy with other work can exceed; that failure, and only that,
#: is tried again, after ending what the failed start left running.
RAY_START_ATTEMPTS = 3
RAY_START_TIMEOUT_MESSAGE = "timed out during startup"

RunFunction = Callable[["SweepUnit", Path], Mapping[str, Any] | None]
ResultValidator = Callable[[Any], None]


class RunFileError(ValueError):
    """A file of a run directory is missing, unreadable, or does not hold what the sweep wrote there.

    The message is one line: the file, then what is wrong with it.

    :param path: the file
    :param problem: what is wrong (``"is not valid JSON (...)"``, ``"holds null, ..."``)
    """

    def __init__(self, path: str | os.PathLike, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class RunFileWarning(UserWarning):
    """A damaged run file was found: its run is redone (:func:`run_sweep`) or left out (:func:`load_results`)."""


class SweepTerminated(KeyboardInterrupt):
    """The sweep process got SIGTERM or SIGHUP and stopped as on Ctrl-C: its workers are stopped, the runs they held
    stay unfinished (the same command resumes them), and ``sweep.json`` says ``interrupted``.

    :param signum: the signal received
    """

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(f"the sweep received {signal.Signals(signum).name}")


@dataclass(frozen=True)
class SweepUnit:
    """One run of a sweep.

    :param run_id: relative POSIX path of the run's directory under the sweep's output directory; unique in a
        sweep (e.g. ``"DQN/gaussian+poisson-0.6/seed_0"``)
    :param config: JSON-serialisable parameters the run function reads (method, noise setting, seed, budget...)
    """

    run_id: str
    config: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        path = PurePosixPath(self.run_id)
        if not self.run_id or path.is_absolute() or any(part in ("", ".", "..") for part in self.run_id.split("/")):
            raise ValueError(
                f"run_id={self.run_id!r} must be a non-empty relative path without '.', '..' or empty parts "
                "(e.g. 'DRIQN/gaussian+poisson-0.6/seed_0')"
            )
        try:
            json.dumps(to_jsonable(self.config))
        except (TypeError, ValueError) as error:
            raise ValueError(f"config of run {self.run_id!r} must be JSON-serialisable: {error}") from error

    def to_json(self) -> dict[str, Any]:
        """The unit as stored in ``unit.json``."""
        return {"run_id": self.run_id, "config": to_jsonable(self.config)}


@dataclass
class RunOutcome:
    """What happened to one unit in this sweep.

    :param run_id: the unit's run id
    :param status: ``"done"`` (finished now), ``"skipped"`` (already finished before), ``"failed"`` or
        ``"not_run"`` (the sweep was interrupted before it finished)
    :param elapsed_s: duration of this attempt in seconds (0 when skipped)
    :param error: one-line description of the failure
    :param traceback_path: the traceback file of a failed run
    :param result: what the run function returned (or the stored result of a skipped run)
    :param traceback: the traceback text of a failed run (also in ``traceback_path``)
    """

    run_id: str
    status: str
    elapsed_s: float = 0.0
    error: str | None = None
    traceback_path: str | None = None
    result: Any = None
    traceback: str | None = None


@dataclass
class SweepSummary:
    """The result of :func:`run_sweep`, also written to ``<output_dir>/sweep.json``.

    :param output_dir: the sweep's output directory
    :param outcomes: one :class:`RunOutcome` per unit, in the order of the units
    :param interrupted: the sweep was stopped (Ctrl-C, SIGTERM, SIGHUP) before every run finished
    :param elapsed_s: wall time of this invocation
    """

    output_dir: Path
    outcomes: list[RunOutcome]
    interrupted: bool = False
    elapsed_s: float = 0.0

    def by_status(self, status: str) -> list[RunOutcome]:
        """The outcomes with the given status."""
        return [outcome for outcome in self.outcomes if outcome.status == status]

    @property
    def failed(self) -> list[RunOutcome]:
        """The runs that raised."""
        return self.by_status("failed")

    @property
    def complete(self) -> bool:
        """Every unit has a result (finished now or before)."""
        return all(outcome.status in ("done", "skipped") for outcome in self.outcomes)

    def results(self) -> dict[str, Any]:
        """``run_id -> result`` of the finished runs."""
        return {o.run_id: o.result for o in self.outcomes if o.status in ("done", "skipped")}

    def to_json(self) -> dict[str, Any]:
        """The summary as stored in ``sweep.json`` (results are left in the run directories)."""
        counts = {status: len(self.by_status(status)) for status in ("done", "skipped", "failed", "not_run")}
        return {
            "output_dir": str(self.output_dir),
            "total": len(self.outcomes),
            **counts,
            "complete": self.complete,
            "interrupted": self.interrupted,
            "elapsed_s": round(self.elapsed_s, 3),
            "failures": [
                {
                    "run_id": o.run_id,
                    "error": o.error,
                    "traceback": o.traceback_path,
                    # the end of the traceback, where the error is (the whole text is in the run's error.txt)
                    "traceback_text": _tail(o.traceback, TRACEBACK_LINES_IN_SUMMARY),
                    "elapsed_s": round(o.elapsed_s, 3),
                }
                for o in self.failed
            ],
            "runs": [{"run_id": o.run_id, "status": o.status, "elapsed_s": round(o.elapsed_s, 3)} for o in self.outcomes],
        }

    def format(self) -> str:
        """A few human-readable lines: counts, then one line per failure with its traceback file."""
        summary = self.to_json()
        lines = [
            f"sweep {self.output_dir}: {summary['total']} runs, {summary['done']} finished now, "
            f"{summary['skipped']} already done, {summary['failed']} failed, {summary['not_run']} not run"
            + (" (interrupted)" if self.interrupted else "")
            + f", {self.elapsed_s:.1f} s"
        ]
        for outcome in self.failed:
            lines.append(f"  FAILED {outcome.run_id}: {outcome.error}  (traceback: {outcome.traceback_path})")
        if not self.complete:
            lines.append("  re-run the same command to retry the failed and unfinished runs (finished runs are skipped)")
        return "\n".join(lines)


def _tail(text: str | None, lines: int) -> str | None:
    if text is None:
        return None
    kept = text.rstrip("\n").splitlines()[-lines:]
    return "\n".join(kept) + "\n"


def unit_state(run_dir: str | os.PathLike) -> str:
    """State of a run directory: ``"done"``, ``"failed"`` (last attempt raised), ``"unfinished"`` or ``"new"``."""
    run_dir = Path(run_dir)
    if (run_dir / DONE_MARKER).is_file():
        return "done"
    if (run_dir / ERROR_FILE).is_file():
        return "failed"
    if (run_dir / UNIT_FILE).is_file():
        return "unfinished"
    return "new"


def _describe_json(value: Any) -> str:
    """``null``, ``an empty list``, ``a number``...: what a JSON file holds, for error messages."""
    if value is None:
        return "null"
    if isinstance(value, dict):
        return "an empty object" if not value else "an object"
    if isinstance(value, list):
        return "an empty list" if not value else "a list"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int | float):
        return "a number"
    return "a string"


def _load_json(path: Path) -> Any:
    """The JSON in ``path``, or :class:`RunFileError` naming the file (missing, unreadable, empty, truncated)."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RunFileError(path, "is missing") from None
    except UnicodeDecodeError:
        raise RunFileError(path, "is not UTF-8 text (damaged)") from None
    except OSError as error:
        raise RunFileError(path, f"cannot be read: {error.strerror or error}") from None
    if not text.strip():
        raise RunFileError(path, "is empty (truncated?)")
    try:
        return json.loads(text)
    except json.JSONDecodeError as error:
        raise RunFileError(
            path, f"is not valid JSON ({error.msg} at line {error.lineno} column {error.colno}); it may be truncated"
        ) from None


def read_unit_file(run_dir: str | os.PathLike) -> dict[str, Any]:
    """The validated ``unit.json`` of a run directory: an object with a ``run_id`` string and a ``config`` object.

    :param run_dir: the run directory
    :raises RunFileError: the file is missing or damaged
    """
    path = Path(run_dir) / UNIT_FILE
    stored = _load_json(path)
    if not isinstance(stored, dict) or not isinstance(stored.get("run_id"), str) or not isinstance(stored.get("config"), dict):
        raise RunFileError(
            path, f"holds {_describe_json(stored)}, not a run unit (an object with a 'run_id' string and a 'config' object)"
        )
    return stored


def read_status_file(run_dir: str | os.PathLike) -> dict[str, Any] | None:
    """The validated ``status.json`` of a run directory (``None`` when there is none yet).

    :param run_dir: the run directory
    :raises RunFileError: the file is damaged (not an object, an unknown ``state``, an ``attempt`` that is not a
        positive integer)
    """
    path = Path(run_dir) / STATUS_FILE
    if not path.exists():
        return None
    status = _load_json(path)
    if not isinstance(status, dict):
        raise RunFileError(path, f"holds {_describe_json(status)}, not a run status (an object)")
    if status.get("state") not in RUN_STATES:
        raise RunFileError(path, f"has state {status.get('state')!r}, not one of {RUN_STATES}")
    attempt = status.get("attempt")
    if not isinstance(attempt, int) or isinstance(attempt, bool) or attempt < 1:
        raise RunFileError(path, f"has attempt {attempt!r}, not a positive integer")
    return status


def read_done_marker(run_dir: str | os.PathLike) -> dict[str, Any]:
    """The validated ``done`` marker of a run directory.

    Markers written before they recorded the result's shape hold the finishing time alone, or nothing (the file's
    existence was the whole marker); they are read as ``{"finished": time or None}``, and a result under such a
    marker is checked for its type only.

    :param run_dir: the run directory
    :return: ``finished`` and, for markers that record it, ``result_type`` (``"object"`` or ``"null"``) and
        ``result_keys`` (the result's top-level keys)
    :raises RunFileError: the marker is missing (the run did not finish) or damaged
    """
    path = Path(run_dir) / DONE_MARKER
    if not path.is_file():
        raise RunFileError(path, "is missing: the run has not finished")
    try:
        if path.stat().st_size == 0:
            return {"finished": None}  # an older marker: an empty file
    except OSError as error:
        raise RunFileError(path, f"cannot be read: {error.strerror or error}") from None
    marker = _load_json(path)
    if isinstance(marker, int | float) and not isinstance(marker, bool):
        return {"finished": float(marker)}
    if (
        isinstance(marker, dict)
        and isinstance(marker.get("finished"), int | float)
        and marker.get("result_type") in ("object", "null")
        and isinstance(marker.get("result_keys"), list)
        and all(isinstance(key, str) for key in marker["result_keys"])
    ):
        return marker
    raise RunFileError(
        path,
        f"holds {_describe_json(marker)}, not a completion marker (an object with 'finished', 'result_type', 'result_keys')",
    )


def _done_marker(result: Mapping[str, Any] | None) -> dict[str, Any]:
    return {
        "finished": time.time(),
        "result_type": "null" if result is None else "object",
        "result_keys": [] if result is None else sorted(result),
    }


def read_run_result(run_dir: str | os.PathLike, *, validate: ResultValidator | None = None) -> Any:
    """The result of a finished run, read safely: its ``done`` marker, ``unit.json`` and ``result.json`` are checked.

    For table and report code: a damaged run raises one line naming the file, to be listed as skipped, instead of
    a traceback or a silent omission.

    :param run_dir: the run directory
    :param validate: ``validate(result)`` raises ``ValueError`` for a result the caller cannot use (e.g. a record
        without its ``method``); its message becomes the :class:`RunFileError`'s
    :return: the contents of ``result.json`` (an object, or ``None`` for a run function that returned nothing)
    :raises RunFileError: the run is not finished, or one of those files is missing or damaged
    """
    run_dir = Path(run_dir)
    marker = read_done_marker(run_dir)
    read_unit_file(run_dir)
    path = run_dir / RESULT_FILE
    if not path.exists():
        raise RunFileError(path, "is missing, although the run's done marker says that it finished")
    result = _load_json(path)
    if result is not None and not isinstance(result, dict):
        raise RunFileError(path, f"holds {_describe_json(result)}, not a run result (an object, or null)")
    expected = marker.get("result_type")
    if expected == "null" and result is not None:
        raise RunFileError(path, "holds an object, but the run returned null (according to its done marker)")
    if expected == "object":
        if result is None:
            raise RunFileError(path, "holds null, but the run returned an object (according to its done marker)")
        missing = [key for key in marker["result_keys"] if key not in result]
        if missing:
            shown = ", ".join(map(repr, missing[:5])) + (f" and {len(missing) - 5} more" if len(missing) > 5 else "")
            raise RunFileError(
                path, f"holds {_describe_json(result)} without the keys {shown} that the run returned (damaged or edited)"
            )
    if validate is not None:
        try:
            validate(result)
        except ValueError as error:
            raise RunFileError(path, str(error)) from error
    return result


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :mod:`platform` says: recorded in each run's status, since
    two machines can share a host name."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


#: What each entry of ``status.json["attempts"]`` keeps of an earlier attempt.
ATTEMPT_FIELDS = ("attempt", "state", "started", "finished", "elapsed_s", "host", "cpu", "pid")


def previous_attempts(status: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Every attempt a run's ``status.json`` records, the one it describes last: its ``attempts`` list (written since
    0.2.0) plus its own fields. A status written before 0.2.0 describes only its last attempt; an attempt still
    ``running`` in it was lost (its process died without a word) and is recorded so, with no end time."""
    if not status:
        return []
    earlier = [dict(entry) for entry in status.get("attempts", []) if isinstance(entry, Mapping)]
    last = {key: status[key] for key in ATTEMPT_FIELDS if key in status}
    if last.get("state") == "running":
        last["state"] = "lost"
    return [*earlier, last]


def total_elapsed(status: Mapping[str, Any]) -> float | None:
    """The wall time of all of a finished run's attempts, in seconds (``None`` when an attempt's time is unknown or
    only estimated, e.g. a lost one, or a status written before 0.2.0 for a run that took more than one attempt)."""
    attempts = previous_attempts(status)
    if not attempts or int(status.get("attempt", 1)) != len(attempts):
        return None
    if any(entry.get("state") == "lost" for entry in attempts):
        return None  # its end is at best estimated, and the next attempt redid the work after its last checkpoint
    times = [entry.get("elapsed_s") for entry in attempts]
    if any(not isinstance(value, int | float) for value in times):
        return None
    return float(sum(times))


def _with_lost_attempt_time(attempts: list[dict[str, Any]], run_dir: Path) -> list[dict[str, Any]]:
    """The attempts, the last one's end estimated when it was lost (its process died without a word): the time of
    the newest file it wrote in ``run_dir`` (its training log, evaluations and checkpoints are written as it goes),
    recorded as ``last_seen`` with ``elapsed_s`` up to it and ``elapsed_estimated: true``."""
    if not attempts or attempts[-1].get("state") != "lost" or "elapsed_s" in attempts[-1]:
        return attempts
    started = attempts[-1].get("started")
    if not isinstance(started, int | float):
        return attempts
    times = []
    for path in run_dir.rglob("*"):
        if path.name in (STATUS_FILE, UNIT_FILE):  # written by this attempt's start and by the new one
            continue
        try:
            if path.is_file():
                times.append(path.stat().st_mtime)
        except OSError:  # gone meanwhile (a rotated checkpoint): it says nothing of the end
            continue
    last_seen = max((value for value in times if value >= started), default=None)
    if last_seen is None:
        return attempts
    estimate = {"last_seen": last_seen, "elapsed_s": last_seen - started, "elapsed_estimated": True}
    return [*attempts[:-1], {**attempts[-1], **estimate}]


def _read_status(run_dir: Path) -> dict[str, Any]:
    """The run's status, or ``{}`` (none yet, or damaged: then with a warning, and the attempt count starts again)."""
    try:
        return read_status_file(run_dir) or {}
    except RunFileError as error:
        warnings.warn(f"{error}; it is ignored (the attempt count starts again)", RunFileWarning, stacklevel=2)
        return {}


class LoadedResults(dict):
    """``run_id -> result`` of the finished runs, as :func:`load_results` returns it (a ``dict``), plus ``skipped``:
    the finished runs left out because a file of theirs is damaged, ``run directory -> one-line reason``."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.skipped: dict[str, str] = {}


def load_results(output_dir: str | os.PathLike, *, validate: ResultValidator | None = None) -> LoadedResults:
    """``run_id -> result`` for every finished run under ``output_dir`` (the contents of their ``result.json``).

    A finished run whose files are damaged (see :func:`read_run_result`) is not dropped in silence: it is left out
    with a :class:`RunFileWarning`, and listed in the returned mapping's ``skipped`` attribute, for the caller to
    show. So is a second run directory that claims a run id already read, and one whose ``unit.json`` names a run
    id that is not its own path.

    :param output_dir: the sweep's output directory (or a directory above it)
    :param validate: checks each result as in :func:`read_run_result`
    """
    output_dir = Path(output_dir)
    results = LoadedResults()
    where: dict[str, Path] = {}
    for marker in sorted(output_dir.rglob(DONE_MARKER)):
        run_dir = marker.parent
        if not marker.is_file():
            continue
        try:
            result = read_run_result(run_dir, validate=validate)
            run_id = read_unit_file(run_dir)["run_id"]
            if not run_dir.as_posix().endswith("/" + run_id) and run_dir.as_posix() != run_id:
                raise RunFileError(run_dir / UNIT_FILE, f"names run {run_id!r}, which is not this directory's path")
            if run_id in where:
                raise RunFileError(run_dir / UNIT_FILE, f"names run {run_id!r}, which {where[run_id]} holds already")
        except RunFileError as error:
            results.skipped[str(run_dir)] = str(error)
            warnings.warn(f"{error}; this run is left out", RunFileWarning, stacklevel=2)
            continue
        where[run_id] = run_dir
        results[run_id] = result
    return results


def _check_unit_file(unit: SweepUnit, run_dir: Path) -> None:
    """Refuse to reuse a run directory that was made for a different configuration (a damaged ``unit.json`` is
    left to :func:`_damaged_file`)."""
    if not (run_dir / UNIT_FILE).exists():
        return
    try:
        stored = read_unit_file(run_dir)
    except RunFileError:
        return
    expected = json.loads(json.dumps(unit.to_json()))
    if stored != expected:
        differing = sorted(
            key
            for key in set(stored["config"]) | set(expected["config"])
            if stored["config"].get(key) != expected["config"].get(key)
        )
        raise ValueError(
            f"run directory {run_dir} was made for a different configuration of run {unit.run_id!r} "
            f"(differs in {differing or 'run_id'}); use another output directory or delete that run directory"
        )


def _damaged_file(run_dir: Path, validate: ResultValidator | None) -> RunFileError | None:
    """What is damaged in a run directory that :func:`run_sweep` is about to skip or (re)start, if anything."""
    if (run_dir / UNIT_FILE).exists():
        try:
            read_unit_file(run_dir)
        except RunFileError as error:
            return error
    if (run_dir / DONE_MARKER).exists():
        try:
            read_run_result(run_dir, validate=validate)
        except RunFileError as error:
            return error
    return None


def _set_aside(run_dir: Path, error: RunFileError) -> str:
    """Make a run with a damaged file unfinished, so that it runs again; the damaged file is kept beside.

    The ``done`` marker goes first: a crash in between leaves an unfinished run, never a finished one without its
    files.
    """
    done = run_dir / DONE_MARKER
    if error.path.name == DONE_MARKER and done.is_file():
        kept = done.with_name(DONE_MARKER + DAMAGED_SUFFIX)
        done.replace(kept)
        return f"the damaged file is kept as {kept.name}"
    done.unlink(missing_ok=True)
    if error.path.is_file():
        kept = error.path.with_name(error.path.name + DAMAGED_SUFFIX)
        error.path.replace(kept)
        return f"the damaged file is kept as {kept.name}"
    return "its done marker is removed"


def run_unit(run_function: RunFunction, unit: SweepUnit, run_dir: str | os.PathLike) -> RunOutcome:
    """Execute one unit in ``run_dir`` and record the outcome there (never raises for errors of the run itself).

    Writes ``unit.json`` and ``status.json`` first, then on success ``result.json`` and the ``done`` marker; on
    an exception the traceback goes to ``error.txt`` and the outcome says ``failed``. ``KeyboardInterrupt`` and
    ``SystemExit`` are not caught: the run stays unfinished and is restarted by the next sweep.

    :param run_function: ``run_function(unit, run_dir) -> mapping | None``; picklable (module-level) for the
        process-pool and Ray backends
    :param unit: the unit to run
    :param run_dir: its directory (created if needed)
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    previous = _read_status(run_dir)
    attempt = int(previous.get("attempt", 0)) + 1
    old_error = run_dir / ERROR_FILE
    if old_error.is_file():
        old_error.replace(run_dir / f"error.attempt{previous.get('attempt', attempt - 1)}.txt")
    atomic_write_json(run_dir / UNIT_FILE, unit.to_json())
    started = time.time()
    status = {
        "state": "running",
        "attempt": attempt,
        "started": started,
        "host": os.uname().nodename,
        "cpu": cpu_model(),
        "pid": os.getpid(),
        "attempts": _with_lost_attempt_time(previous_attempts(previous), run_dir),
    }
    atomic_write_json(run_dir / STATUS_FILE, status)
    try:
        result = run_function(unit, run_dir)
        result = to_jsonable(dict(result)) if result is not None else None
        atomic_write_json(run_dir / RESULT_FILE, result)
    except Exception as error:  # report and go on: one bad run must not stop the sweep
        elapsed = time.time() - started
        text = traceback.format_exc()
        error_path = atomic_write_text(run_dir / ERROR_FILE, text)
        atomic_write_json(run_dir / STATUS_FILE, {**status, "state": "failed", "finished": time.time(), "elapsed_s": elapsed})
        message = f"{type(error).__name__}: {error}".splitlines()[0] if str(error) else type(error).__name__
        return RunOutcome(unit.run_id, "failed", elapsed, message, str(error_path), traceback=text)
    elapsed = time.time() - started
    atomic_write_json(run_dir / STATUS_FILE, {**status, "state": "done", "finished": time.time(), "elapsed_s": elapsed})
    atomic_write_json(run_dir / DONE_MARKER, _done_marker(result))
    return RunOutcome(unit.run_id, "done", elapsed, result=result)


def _record_lost_worker(unit: SweepUnit, run_dir: Path, description: str, elapsed: float) -> RunOutcome:
    """A worker died without reporting (killed, out of memory, segfault): write what we know in its directory."""
    error_path = atomic_write_text(run_dir / ERROR_FILE, description + "\n")
    status = _read_status(run_dir)
    atomic_write_json(run_dir / STATUS_FILE, {**status, "state": "failed", "finished": time.time(), "elapsed_s": elapsed})
    return RunOutcome(
        unit.run_id, "failed", elapsed, description.strip().splitlines()[-1], str(error_path), traceback=description
    )


def _progress_bar(total: int, enabled: bool, description: str):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=description, unit="run", disable=not enabled, dynamic_ncols=True, file=sys.stderr)


def run_sweep(
    units: Iterable[SweepUnit],
    run_function: RunFunction,
    output_dir: str | os.PathLike,
    *,
    backend: str = "local",
    workers: int = 1,
    ray_address: str | None = None,
    num_cpus_per_run: float = 1.0,
    ray_init_kwargs: Mapping[str, Any] | None = None,
    progress: bool = True,
    description: str = "sweep",
    validate_result: ResultValidator | None = None,
) -> SweepSummary:
    """Run every unit not finished yet; skip the finished ones; report failures without stopping.

    The output directory is locked for the sweep (one writer per directory). A unit whose files are damaged is run
    again, with a :class:`RunFileWarning` naming the file. SIGTERM and SIGHUP stop the sweep as Ctrl-C does.

    :param units: the units (run ids must be unique)
    :param run_function: ``run_function(unit, run_dir) -> mapping | None``; module-level (picklable) for
        ``workers > 1`` and for Ray. Exceptions it raises are recorded as failures of that run.
    :param output_dir: the sweep's directory; each unit runs in ``output_dir / unit.run_id``
    :param backend: ``"local"`` (this machine; a process pool when ``workers > 1``) or ``"ray"`` (one Ray task
        per run; the output directory must be on a file system the Ray workers share)
    :param workers: number of parallel worker processes for the local backend (1: run in this process)
    :param ray_address: address of an existing Ray cluster (``"auto"``, ``"ray://host:10001"``); ``None``
        starts a local Ray instance (unless Ray is already initialised in this process)
    :param num_cpus_per_run: CPUs Ray reserves for each run task
    :param ray_init_kwargs: extra keyword arguments for ``ray.init`` (e.g. ``num_cpus``, ``include_dashboard``)
    :param progress: show a progress bar over runs
    :param description: the progress bar's label
    :param validate_result: ``validate_result(result)`` raises ``ValueError`` for a stored result the caller
        cannot use: such a finished run counts as damaged and runs again (see :func:`read_run_result`)
    :return: the summary, also written to ``output_dir/sweep.json``
    :raises ValueError: for an unknown backend, ``workers < 1``, duplicate run ids, an unwritable output
        directory, or a run directory that holds a run of a different configuration
    :raises ~sb3_driqn.common.dirlock.DirectoryLockedError: another process is writing into ``output_dir`` (a
        ``ValueError`` whose one-line message names it)
    :raises KeyboardInterrupt: after writing the summary, when interrupted (:class:`SweepTerminated` for SIGTERM
        and SIGHUP)
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend={backend!r} is not one of {BACKENDS}")
    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers={workers!r} must be a positive integer")
    if num_cpus_per_run <= 0:
        raise ValueError(f"num_cpus_per_run={num_cpus_per_run!r} must be positive")
    units = list(units)
    seen: set[str] = set()
    for unit in units:
        if not isinstance(unit, SweepUnit):
            raise ValueError(f"units must be SweepUnit instances, got {type(unit).__name__}")
        if unit.run_id in seen:
            raise ValueError(f"run_id={unit.run_id!r} appears twice in the sweep; run ids must be unique")
        seen.add(unit.run_id)
    output_dir = Path(output_dir)
    ensure_writable_directory(output_dir)
    with lock_directory(output_dir):  # one writer per directory: a second sweep into it is refused here
        return _sweep_locked_directory(
            units,
            run_function,
            output_dir,
            backend=backend,
            workers=int(workers),
            ray_options=(ray_address, num_cpus_per_run, dict(ray_init_kwargs or {})),
            validate_result=validate_result,
            progress=progress,
            description=description,
        )


def _sweep_locked_directory(
    units: Sequence[SweepUnit],
    run_function: RunFunction,
    output_dir: Path,
    *,
    backend: str,
    workers: int,
    ray_options: tuple[str | None, float, dict[str, Any]],
    validate_result: ResultValidator | None,
    progress: bool,
    description: str,
) -> SweepSummary:
    """:func:`run_sweep` once the output directory is locked."""
    started = time.time()
    outcomes: dict[str, RunOutcome] = {}
    pending: list[SweepUnit] = []
    for unit in units:
        run_dir = output_dir / unit.run_id
        _check_unit_file(unit, run_dir)
        damaged = _damaged_file(run_dir, validate_result)
        if damaged is not None:
            kept = _set_aside(run_dir, damaged)
            warnings.warn(f"{damaged}; run {unit.run_id!r} is run again ({kept})", RunFileWarning, stacklevel=3)
        if unit_state(run_dir) == "done":
            outcomes[unit.run_id] = RunOutcome(unit.run_id, "skipped", result=read_run_result(run_dir))
        else:
            pending.append(unit)

    interrupted = False
    bar = _progress_bar(len(pending), progress and bool(pending), description)

    def record(outcome: RunOutcome) -> None:
        outcomes[outcome.run_id] = outcome
        bar.update(1)
        failures = sum(o.status == "failed" for o in outcomes.values())
        if failures:
            bar.set_postfix(failed=failures)
        if outcome.status == "failed":
            bar.write(f"run {outcome.run_id} failed: {outcome.error} (traceback in {outcome.traceback_path})")

    stop_signals = _TerminationSignals()
    try:
        stop_signals.install()
        if not pending:
            pass
        elif backend == "ray":
            _run_on_ray(pending, run_function, output_dir, *ray_options, record, stop_signals)
        elif workers == 1:
            for unit in pending:
                record(run_unit(run_function, unit, output_dir / unit.run_id))
        else:
            _run_on_process_pool(pending, run_function, output_dir, workers, record)
    except KeyboardInterrupt as error:  # Ctrl-C, or SweepTerminated (SIGTERM, SIGHUP)
        interrupted = True
        if stop_signals.received is not None and not isinstance(error, SweepTerminated):
            # Ray's wait turns any exception of a signal handler into a plain KeyboardInterrupt: say which signal
            raise SweepTerminated(stop_signals.received) from error
        raise
    finally:
        try:
            bar.close()
            ordered = [outcomes.get(unit.run_id, RunOutcome(unit.run_id, "not_run")) for unit in units]
            summary = SweepSummary(output_dir, ordered, interrupted=interrupted, elapsed_s=time.time() - started)
            atomic_write_json(output_dir / SUMMARY_FILE, summary.to_json())
        finally:
            stop_signals.restore()
    return summary


class _TerminationSignals:
    """While installed, SIGTERM and SIGHUP raise :class:`SweepTerminated` in the main thread, so that the sweep stops
    its workers and writes its summary as on Ctrl-C. A second such signal ends the process at once, as the signal's
    default does (the workers then end by themselves, see :func:`_init_worker`).

    Only signals left at their default are taken: a handler of the caller's, or ``SIG_IGN`` (``nohup``), is kept.
    Signal handlers can only be set in the main thread; elsewhere nothing is installed.
    """

    def __init__(self) -> None:
        self._previous: dict[int, Any] = {}
        #: the signal received, if any
        self.received: int | None = None

    def install(self) -> None:
        """Take the signals that are at their default; again (re-install) those taken before and replaced since
        (``ray.init`` sets its own SIGTERM handler)."""
        if threading.current_thread() is not threading.main_thread():
            return
        for signum in TERMINATION_SIGNALS:
            current = signal.getsignal(signum)
            if signum in self._previous:
                if current != self._handle:
                    signal.signal(signum, self._handle)
            elif current == signal.SIG_DFL:
                self._previous[signum] = current
                signal.signal(signum, self._handle)

    def restore(self) -> None:
        """Put back the handlers found by :meth:`install`."""
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous.clear()

    def _handle(self, signum: int, frame: Any) -> None:
        if self.received is not None:  # stopping takes too long for the sender: die now, as without the handler
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        self.received = signum
        raise SweepTerminated(signum)


def ensure_writable_directory(output_dir: str | os.PathLike) -> Path:
    """Create ``output_dir`` if needed and check that files can be written there (``ValueError`` otherwise)."""
    output_dir = Path(output_dir)
    try:
        output_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ValueError(f"output directory {output_dir} cannot be created: {error.strerror or error}") from error
    if not output_dir.is_dir() or not os.access(output_dir, os.W_OK | os.X_OK):
        raise ValueError(f"output directory {output_dir} is not a writable directory; choose another one")
    return output_dir


def _run_on_process_pool(
    pending: Sequence[SweepUnit],
    run_function: RunFunction,
    output_dir: Path,
    workers: int,
    record: Callable[[RunOutcome], None],
) -> None:
    """Run on a pool of ``workers`` processes; a worker that dies fails only the run it held.

    When a worker process dies (killed, out of memory, a crash in native code), Python's pool breaks: it
    terminates its other workers and fails every future with them. The runs that had not started are resubmitted
    to a new pool. Of the runs that were in flight, the one whose worker died by itself (its exit code is not
    the pool's SIGTERM) is recorded as failed, with its exit code or signal; the others, collateral losses, are
    run again once in the new pool. When the worker that died cannot be told (it was killed with SIGTERM too, or
    the pool keeps no exit codes), each run that was in flight is run again once on its own, in a pool of one
    worker, so that a run that dies again is the one that dies. A run lost a second time is recorded as failed.
    """
    queue = list(pending)
    alone: list[SweepUnit] = []  # to run again one at a time: lost with a pool whose dead worker is unknown
    retried: set[str] = set()  # runs already given their one retry after a collateral loss
    while queue or alone:
        batch = queue if queue else [alone.pop(0)]
        # spawn, not fork: the parent may hold torch/OpenMP thread pools, which a forked child can deadlock on.
        executor = ProcessPoolExecutor(
            max_workers=min(workers, len(batch)),
            mp_context=get_context("spawn"),
            initializer=_init_worker,
            initargs=(os.getpid(),),
        )
        round_started = time.time()
        futures: dict[Future, tuple[SweepUnit, float]] = {}
        not_started: list[SweepUnit] = []
        in_flight: list[tuple[SweepUnit, float, int | None]] = []  # lost with the pool: (unit, submitted, pid)
        try:
            for unit in batch:
                futures[executor.submit(run_unit, run_function, unit, output_dir / unit.run_id)] = (unit, time.time())
            _wake_pool_manager(executor)
            processes = getattr(executor, "_processes", None)  # pid -> Process (private: exit codes, when it has them)
            remaining = set(futures)
            while remaining:
                finished, remaining = wait(remaining, return_when=FIRST_COMPLETED)
                for future in finished:
                    unit, submitted = futures[future]
                    try:
                        record(future.result())
                    except BrokenProcessPool:
                        status = _read_status(output_dir / unit.run_id)
                        if status.get("state") == "running" and float(status.get("started", 0)) >= round_started:
                            pid = status.get("pid")
                            in_flight.append((unit, submitted, int(pid) if isinstance(pid, int) else None))
                        else:
                            not_started.append(unit)
                    except Exception as error:  # e.g. the result could not be pickled back
                        description = "".join(traceback.format_exception(type(error), error, error.__traceback__))
                        record(_record_lost_worker(unit, output_dir / unit.run_id, description, time.time() - submitted))
            processes = dict(processes or {})
        except BaseException:
            workers_now = dict(getattr(executor, "_processes", None) or {})  # shutdown() forgets them
            for future in futures:
                future.cancel()
            executor.shutdown(wait=False, cancel_futures=True)
            _terminate_pool_processes(workers_now)
            raise
        executor.shutdown(wait=True)  # joins the workers: their exit codes are final now
        exit_codes = {pid: process.exitcode for pid, process in processes.items()}
        died = {unit.run_id for unit, _, pid in in_flight if _died_by_itself(exit_codes.get(pid))}
        if not died and len(in_flight) == 1:  # the only run in flight is the one whose worker died
            died = {in_flight[0][0].run_id}
        retry: list[SweepUnit] = []
        for unit, submitted, pid in in_flight:
            if unit.run_id in died or unit.run_id in retried:
                how = _describe_exit(exit_codes.get(pid)) if unit.run_id in died else "lost a second time"
                description = f"worker process running {unit.run_id!r} (pid {pid}) died without a result: {how}"
                record(_record_lost_worker(unit, output_dir / unit.run_id, description, time.time() - submitted))
            else:  # lost because another worker died: run it again, once (alone when it is not known which died)
                retried.add(unit.run_id)
                (retry if died else alone).append(unit)
        if not_started and len(not_started) == len(batch):  # the pool broke before any run started: stop here
            for unit in not_started:
                description = f"the worker pool broke before run {unit.run_id!r} started (could the workers start?)"
                record(_record_lost_worker(unit, output_dir / unit.run_id, description, 0.0))
            not_started = []
        queue = retry + not_started  # (a batch from `alone` is taken only once the queue is empty)


def _init_worker(parent_pid: int) -> None:
    """Initializer of the pool's workers: each one ends when the sweep process ``parent_pid`` dies.

    A sweep that dies without running any code (SIGKILL, the out-of-memory killer) cannot stop its workers; left
    alone, they are re-parented and go on with their runs, then wait on the pool's pipe forever. Two guards: the
    kernel's parent-death signal (Linux ``prctl(PR_SET_PDEATHSIG)``; it fires when the thread that started the
    worker ends, and the pool starts its workers from the thread that runs the sweep), and, on every platform, a
    watchdog thread that ends the worker once its parent process is no longer ``parent_pid``. Both send SIGTERM
    (the run may stop in its own way); the watchdog then exits after :data:`ORPHAN_GRACE_S` regardless. The run
    stays unfinished, to be resumed by the next sweep.
    """
    _set_parent_death_signal(signal.SIGTERM)
    if os.getppid() != parent_pid:  # the parent died before the signal was set: nothing would send it now
        _end_orphan()
    threading.Thread(target=_watch_parent, args=(parent_pid,), name="sweep-parent-watchdog", daemon=True).start()


def _set_parent_death_signal(signum: int) -> bool:
    """Ask the kernel to send ``signum`` to this process when its parent ends (Linux); whether that was done."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1  # <linux/prctl.h>
        return libc.prctl(pr_set_pdeathsig, int(signum), 0, 0, 0) == 0
    except (OSError, AttributeError):  # no libc symbol: the watchdog still guards
        return False


def _watch_parent(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(PARENT_WATCH_INTERVAL_S)
    _end_orphan()


def _end_orphan() -> None:
    """End this worker, whose sweep process is gone: SIGTERM first (as the parent-death signal), then exit."""
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(ORPHAN_GRACE_S)
    os._exit(128 + int(signal.SIGTERM))


def _wake_pool_manager(executor: ProcessPoolExecutor) -> None:
    """Make the pool's manager thread watch every worker it has now.

    CPython's ``submit`` wakes the manager thread *before* it spawns the worker for the new task, so the manager can
    start waiting without that worker's sentinel. A death of that worker is then noticed only at the manager's next
    event, e.g. another run's result hours later (measured in the tests: a worker dead for 60 s, noticed when the
    other run ended). Waking it once more after the last ``submit`` makes its next wait cover every worker. Private
    attributes (as for the exit codes); without them nothing is done.
    """
    wakeup = getattr(executor, "_executor_manager_thread_wakeup", None)
    lock = getattr(executor, "_shutdown_lock", None)
    if wakeup is None or lock is None:
        return
    with lock:  # as in submit
        wakeup.wakeup()


def _died_by_itself(exit_code: int | None) -> bool:
    """A worker that ended on its own (a crash, os._exit, SIGKILL from the OOM killer), not by the pool's SIGTERM."""
    return exit_code is not None and exit_code != -signal.SIGTERM


def _describe_exit(exit_code: int | None) -> str:
    if exit_code is None:
        return "the pool broke (the worker's exit code is unknown)"
    if exit_code < 0:
        try:
            name = signal.Signals(-exit_code).name
        except ValueError:
            name = f"signal {-exit_code}"
        hint = " (e.g. the out-of-memory killer)" if exit_code == -signal.SIGKILL else ""
        return f"killed by {name}{hint}"
    return f"exit code {exit_code}"


def _terminate_pool_processes(processes: Mapping[int, Any]) -> None:
    """Stop the pool's worker processes (``pid -> Process``; on Ctrl-C), which are ours: the runs they held stay
    unfinished. Taken from the pool before its ``shutdown``, which drops them: otherwise the workers go on with
    their runs, and then with the queued ones, and the interpreter's exit waits for them."""
    for process in list(processes.values()):
        if process.is_alive():
            process.terminate()
    for process in list(processes.values()):
        process.join(timeout=5)


def _import_ray():
    try:
        import ray
    except ImportError as error:  # pragma: no cover - depends on the installation
        raise ImportError("the Ray backend needs Ray: pip install 'sb3-driqn[ray]'") from error
    return ray


def _start_ray(ray: Any, ray_address: str | None, init_kwargs: Mapping[str, Any]) -> None:
    """``ray.init``; for a local instance (no ``ray_address``) whose start timed out (Ray's fixed wait for its
    raylet), the processes that start left behind are ended and the start is tried again, up to
    :data:`RAY_START_ATTEMPTS` times in all, with a warning each time. Any other error is raised at once."""
    before = descendants(os.getpid()) if ray_address is None and sys.platform.startswith("linux") else None
    for attempt in range(1, RAY_START_ATTEMPTS + 1):
        try:
            ray.init(address=ray_address, **init_kwargs)
            return
        except Exception as error:
            if before is None or RAY_START_TIMEOUT_MESSAGE not in str(error) or attempt == RAY_START_ATTEMPTS:
                raise
            ray.shutdown()
            end_processes({pid: start for pid, start in descendants(os.getpid()).items() if pid not in before})
            warnings.warn(
                f"the local Ray instance did not start in time (attempt {attempt} of {RAY_START_ATTEMPTS}: {error}); "
                "what it had started was ended, and Ray is started again",
                RuntimeWarning,
                stacklevel=2,
            )


def _run_on_ray(
    pending: Sequence[SweepUnit],
    run_function: RunFunction,
    output_dir: Path,
    ray_address: str | None,
    num_cpus_per_run: float,
    ray_init_kwargs: Mapping[str, Any],
    record: Callable[[RunOutcome], None],
    stop_signals: _TerminationSignals,
) -> None:
    """One Ray task per run.

    A Ray instance started here (no ``ray_address``, Ray not initialised yet) is shut down when the sweep ends,
    also on Ctrl-C, SIGTERM and SIGHUP: ``ray.init`` sets its own SIGTERM handler, which is replaced by the
    sweep's, so that both signals stop the sweep as Ctrl-C does; the tasks are cancelled and ``ray.shutdown()``
    stops the local cluster. When the driver (the sweep process) is killed with SIGKILL, no code of ours runs in it:
    Ray's own fate sharing ends the raylet and the GCS, and with them the task workers, but not its dashboard and
    runtime-env agents, which rename themselves and stay. For a local instance, an
    :class:`~sb3_driqn.common.orphan_guard.OrphanGuard` started before ``ray.init`` ends every process the driver
    started that outlives it; the runs they held stay unfinished. An existing cluster (``ray_address``) is not ours
    to stop: its tasks end with the driver's job as Ray decides.
    """
    ray = _import_ray()
    started_here = False
    guard = None
    if not ray.is_initialized():
        init_kwargs = {"include_dashboard": False, **ray_init_kwargs}
        guard = OrphanGuard.start() if ray_address is None else None
        try:
            _start_ray(ray, ray_address, init_kwargs)
        except BaseException:
            if guard is not None:
                guard.release()
            raise
        started_here = True
        stop_signals.install()  # take SIGTERM back from ray.init's handler
    # max_retries=0: a run that crashes its worker is reported, not silently retried by Ray.
    remote_run_unit = ray.remote(num_cpus=num_cpus_per_run, max_retries=0)(run_unit)
    references = {}
    try:
        for unit in pending:
            reference = remote_run_unit.remote(run_function, unit, str(output_dir / unit.run_id))
            references[reference] = (unit, time.time())
        remaining = list(references)
        while remaining:
            finished, remaining = ray.wait(remaining, num_returns=1)
            for reference in finished:
                unit, submitted = references[reference]
                try:
                    record(ray.get(reference))
                except Exception as error:  # worker crashed, node lost, or the task could not be deserialised
                    description = f"Ray task for {unit.run_id!r} ended without a result:\n{error}"
                    record(_record_lost_worker(unit, output_dir / unit.run_id, description, time.time() - submitted))
    except BaseException:
        for reference in references:
            try:
                ray.cancel(reference, force=True)
            except Exception:  # already finished or already gone
                pass
        raise
    finally:
        if started_here:
            ray.shutdown()
        if guard is not None:
            guard.release()


def remove_run(output_dir: str | os.PathLike, run_id: str) -> None:
    """Delete one run's directory so that the next sweep runs it again from scratch.

    :param output_dir: the sweep's output directory
    :param run_id: the run to forget
    """
    run_dir = Path(output_dir) / SweepUnit(run_id).run_id
    if run_dir.is_dir():
        shutil.rmtree(run_dir)
