"""A run directory: the names of its files, its recorded configuration, and the finished runs of a sweep directory.

Files of a run directory (besides the sweep's ``unit.json``, ``status.json``, ``result.json``, ``done``):
``model.zip`` (trained methods), ``evaluations.*`` (the evaluation history written by the callback),
``final_evaluation.json`` (per strategy: the summary and every episode with its trajectory), ``progress.csv``
(SB3's training log: losses; for DRIQN the QP weights lambda and the per-group losses), ``run_config.json`` (the
arguments of the run, read by ``--resume``), ``checkpoints/`` while it trains; with a held-out suite
``heldout_evaluation.json`` (every held-out scenario under every noise condition) and
``heldout_sonar_reliance.json`` (every held-out scenario with clean observations and with the sonar blanked) and
``heldout_sonar_under_noise.json`` (the held-out grid again, each episode's noise with the sonar blanked on top).
These names are those of every run directory written so far: runs made by earlier versions load and resume.
"""

from __future__ import annotations

import warnings
from collections.abc import Collection
from pathlib import Path
from typing import Any

from sb3_driqn.common.io import read_json
from sb3_driqn.experiments.presets import NoiseSetting
from sb3_driqn.experiments.sweep import RunFileError, RunFileWarning, read_run_result, read_unit_file

__all__ = [
    "CHECKPOINT_DIR",
    "FINAL_EVALUATION_FILE",
    "HELDOUT_EVALUATION_FILE",
    "HELDOUT_SONAR_FILE",
    "HELDOUT_SONAR_NOISE_FILE",
    "MODEL_FILE",
    "PROGRESS_FILE",
    "RUN_CONFIG_FILE",
    "RUN_FILE_PATTERNS",
    "finished_runs",
    "read_run_config",
    "run_files",
]

MODEL_FILE = "model.zip"
FINAL_EVALUATION_FILE = "final_evaluation.json"
#: Where a training run keeps its checkpoints, and the file that records how it was started (for ``--resume``).
CHECKPOINT_DIR = "checkpoints"
RUN_CONFIG_FILE = "run_config.json"
#: The training log (SB3's logger in CSV): losses, exploration rate, for DRIQN lambda and the group losses.
PROGRESS_FILE = "progress.csv"
HELDOUT_EVALUATION_FILE = "heldout_evaluation.json"
#: The sonar-reliance diagnostic of the final model on the held-out suite (clean observations, sonar blanked).
HELDOUT_SONAR_FILE = "heldout_sonar_reliance.json"
#: The sonar reliance under noise: the held-out grid again, with the sonar blanked on top of each episode's noise.
HELDOUT_SONAR_NOISE_FILE = "heldout_sonar_under_noise.json"


#: The names (glob patterns) of the files a training run (or a sweep's run) writes into its directory: a directory
#: holding any of them holds a run, which ``sb3-driqn train`` does not overwrite without ``--overwrite``.
RUN_FILE_PATTERNS = (
    RUN_CONFIG_FILE,
    MODEL_FILE,
    CHECKPOINT_DIR,
    PROGRESS_FILE,
    "progress-until-*.csv",
    "train_summary.json",
    FINAL_EVALUATION_FILE,
    HELDOUT_EVALUATION_FILE,
    HELDOUT_SONAR_FILE,
    "best_heldout_*.json",
    "evaluations.npz",
    "evaluations.csv",
    "eval_scenarios.json",
    "best_model.zip",
    "best_model.json",
    "unit.json",
    "status.json",
    "result.json",
    "error.txt",
    "done",
)


def run_files(run_dir: Path) -> list[Path]:
    """The files and folders of a run in ``run_dir`` (:data:`RUN_FILE_PATTERNS`; nothing else), sorted; empty
    when ``run_dir`` holds no run or does not exist."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return []
    return sorted({path for pattern in RUN_FILE_PATTERNS for path in run_dir.glob(pattern)})


def read_run_config(run_dir: Path) -> dict[str, Any]:
    """The ``run_config.json`` of ``run_dir`` (empty when it has none).

    :raises ValueError: the file is there but is not readable JSON
    """
    path = Path(run_dir) / RUN_CONFIG_FILE
    return read_json(path) if path.is_file() else {}


def _reproduction_record(result: Any) -> None:
    """The check :func:`finished_runs` gives :func:`~sb3_driqn.experiments.sweep.read_run_result`."""
    if not isinstance(result, dict) or "method" not in result or "setting" not in result:
        raise ValueError("holds no reproduction record (an object with 'method' and 'setting')")


def finished_runs(
    results_dir: Path,
    setting: NoiseSetting | None = None,
    methods: Collection[str] | None = None,
) -> list[tuple[Path, dict[str, Any], dict[str, Any]]]:
    """``(run directory, unit config, result)`` of every finished run under ``results_dir`` (of ``setting`` and of
    ``methods`` alone when they are given), in the order of their paths.

    A run whose files are damaged (:func:`~sb3_driqn.experiments.sweep.read_run_result`) is left out with a
    :class:`~sb3_driqn.experiments.sweep.RunFileWarning` naming the file, never silently (the report's page lists
    such runs from :func:`~sb3_driqn.experiments.sweep.load_results`'s ``skipped``).
    """
    runs = []
    for marker in sorted(Path(results_dir).rglob("done")):
        run_dir = marker.parent
        try:
            result = read_run_result(run_dir, validate=_reproduction_record)
            unit = read_unit_file(run_dir)  # validated (read_run_result checked it too)
        except RunFileError as error:
            warnings.warn(f"run left out: {error}", RunFileWarning, stacklevel=2)
            continue
        if methods is not None and result["method"] not in methods:
            continue
        if setting is None or NoiseSetting.from_json(result["setting"]) == setting:
            runs.append((run_dir, unit["config"], result))
    return runs
