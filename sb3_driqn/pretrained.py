"""Trained models shipped inside the package: DQN, IQN and DRIQN on the USV navigation task under noise.

::

    from sb3_driqn.pretrained import available_models, load_pretrained

    model = load_pretrained("driqn")              # a DRIQN model, on the CPU
    print(available_models()["driqn"]["command"])  # the command that trained it

    sb3-driqn evaluate --pretrained driqn --strategy both   # on the 15-scenario suite, with the model's noise

The files live in ``sb3_driqn/models/``: one zip per model, saved by SB3's ``save`` (the best checkpoint of a
training run, as chosen by :class:`~sb3_driqn.navigation.callbacks.NavigationEvalCallback`), and ``models.json``,
the manifest: per model its file and SHA-256, the environment and noise it was trained under, its
hyperparameters, the sweep command and run it comes from, and its scores (on the suite that chose it, and on a
held-out suite it never saw). :func:`export_best_models` writes that folder from a results directory of
``sb3-driqn reproduce``: per method the run whose best checkpoint scored highest on the evaluation suite (never
the held-out suite), which it then evaluates on the held-out suite.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = ["MODELS_DIR", "MANIFEST_FILE", "available_models", "pretrained_path", "load_pretrained", "export_best_models"]

#: The folder of the shipped models.
MODELS_DIR = Path(__file__).resolve().parent / "models"
MANIFEST_FILE = "models.json"


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _read_manifest(models_dir: Path) -> dict[str, Any]:
    path = models_dir / MANIFEST_FILE
    if not path.is_file():
        raise FileNotFoundError(
            f"no shipped models: {path} is missing (an install without the package data?); reinstall sb3-driqn "
            "or pass a model file with --model"
        )
    try:
        manifest = json.loads(path.read_text())
    except ValueError as error:
        raise ValueError(f"{path} is not valid JSON ({error}); reinstall sb3-driqn") from error
    if not isinstance(manifest, dict) or not isinstance(manifest.get("models"), dict):
        raise ValueError(f"{path} has no 'models' mapping; reinstall sb3-driqn")
    return manifest


def available_models(models_dir: str | os.PathLike | None = None) -> dict[str, dict[str, Any]]:
    """The manifest entries of the shipped models, by name (``"dqn"``, ``"iqn"``, ``"driqn"``)."""
    return dict(_read_manifest(Path(models_dir) if models_dir is not None else MODELS_DIR)["models"])


def pretrained_path(name: str, models_dir: str | os.PathLike | None = None, verify: bool = True) -> Path:
    """The zip file of the shipped model ``name``, checked against the manifest's SHA-256 when ``verify``.

    :raises ValueError: for an unknown name or a file that does not match the manifest
    :raises FileNotFoundError: when the file is missing
    """
    folder = Path(models_dir) if models_dir is not None else MODELS_DIR
    models = available_models(folder)
    if name not in models:
        raise ValueError(f"no shipped model named {name!r}; choose one of {sorted(models)}")
    path = folder / models[name]["file"]
    if not path.is_file():
        raise FileNotFoundError(f"shipped model {name!r}: {path} is missing; reinstall sb3-driqn")
    if verify and _sha256(path) != models[name]["sha256"]:
        raise ValueError(f"shipped model {name!r}: {path} does not match its SHA-256 in {MANIFEST_FILE}; reinstall sb3-driqn")
    return path


def load_pretrained(name: str, env: Any = None, device: str = "cpu", models_dir: str | os.PathLike | None = None) -> Any:
    """Load the shipped model ``name`` (its algorithm is read from the manifest) on ``device``."""
    from sb3_driqn.experiments.runner import load_model

    path = pretrained_path(name, models_dir)
    return load_model(path, algo=available_models(models_dir)[name]["algo"], env=env, device=device)


def _selection_key(best: Mapping[str, Any], seed: int) -> tuple:
    """Order of best checkpoints: higher SR, then lower CR, then higher FCR; the lower seed wins a tie."""
    summary = best["summary"]

    def number(metric: str, default: float) -> float:
        value = summary.get(metric)
        return default if value is None else float(value)

    return (number("SR", 0.0), -number("CR", 1.0), number("FCR", -1e300), -seed)


def export_best_models(
    runs_dir: str | os.PathLike,
    output_dir: str | os.PathLike = MODELS_DIR,
    *,
    methods: Sequence[str] = ("DQN", "IQN", "DRIQN"),
    command: str = "",
    heldout: bool = True,
    n_envs: int = 5,
) -> dict[str, dict[str, Any]]:
    """Copy, per method, the best checkpoint of a sweep into ``output_dir`` and write its manifest.

    Among the finished runs of ``method`` under ``runs_dir`` (one noise setting: the first method's), the run whose
    ``best_model.json`` scores highest on the evaluation suite is chosen (:func:`_selection_key`); its
    ``best_model.zip`` is copied as ``<algo>_<setting>.zip`` and evaluated on the run's held-out suite (each
    strategy), so the manifest has a score the selection never saw
    (:func:`~sb3_driqn.experiments.report.best_checkpoint_heldout`: the run's ``best_heldout_evaluation.json``,
    made when missing).

    :param runs_dir: ``<reproduce output>/runs``
    :param output_dir: the models folder (default: the package's)
    :param methods: the methods to export
    :param command: the sweep command, stored in the manifest
    :param heldout: add the checkpoint's scores on the run's held-out suite (when the run has one)
    :param n_envs: environments stepped side by side in the evaluation
    :return: the manifest entries written
    """
    from sb3_driqn.common.io import atomic_output_path, atomic_write_json
    from sb3_driqn.experiments.presets import get_method
    from sb3_driqn.experiments.report import best_checkpoint_heldout
    from sb3_driqn.experiments.runner import _finished_runs

    runs_dir, output_dir = Path(runs_dir), Path(output_dir)
    finished = _finished_runs(runs_dir)
    entries: dict[str, dict[str, Any]] = {}
    setting = None
    for method in methods:
        candidates = []
        for run_dir, config, result in finished:
            if result["method"] != method or not (run_dir / "best_model.json").is_file():
                continue
            if setting is None:
                setting = result["setting"]
            if result["setting"] != setting:
                continue
            best = json.loads((run_dir / "best_model.json").read_text())
            candidates.append((_selection_key(best, int(result["seed"])), run_dir, config, result, best))
        if not candidates:
            raise ValueError(f"no finished {method} run with a best_model.json under {runs_dir}; run the sweep first")
        _, run_dir, config, result, best = max(candidates, key=lambda candidate: candidate[0])
        algo = get_method(method).algo
        run_config = json.loads((run_dir / "run_config.json").read_text())
        name = f"{algo}_{'+'.join(setting['conditions'])}-{setting['level']:g}".replace("+", "_")
        output_dir.mkdir(parents=True, exist_ok=True)
        with atomic_output_path(output_dir / f"{name}.zip") as temporary:
            shutil.copyfile(run_dir / "best_model.zip", temporary)
        entry: dict[str, Any] = {
            "file": f"{name}.zip",
            "sha256": _sha256(output_dir / f"{name}.zip"),
            "algo": algo,
            "method": method,
            "env_id": result["env_id"],
            "env_kwargs": result["env_kwargs"],
            "seed": int(result["seed"]),
            "total_timesteps": int(result["total_timesteps"]),
            "checkpoint_timesteps": int(best["timesteps"]),
            "selected_by": (
                f"highest {best['metric']} ({best['strategy']}) among the best checkpoints of {len(candidates)} seed(s) "
                f"on the {config['n_eval_scenarios']}-scenario evaluation suite (seed {config['eval_suite_seed']})"
            ),
            "suite": {
                "seed": int(config["eval_suite_seed"]),
                "n_scenarios": int(config["n_eval_scenarios"]),
                "strategy": best["strategy"],
                "summary": best["summary"],
            },
            "hyperparams": run_config.get("hyperparams", {}),
            "command": command,
            "source_run": str(run_dir.relative_to(runs_dir)),
        }
        if heldout and int(config.get("n_heldout_scenarios", 0)) > 0:
            entry["heldout"] = {
                "seed": int(config["heldout_suite_seed"]),
                "n_scenarios": int(config["n_heldout_scenarios"]),
                "summaries": best_checkpoint_heldout(run_dir, config, result, n_envs),
            }
        entries[algo] = entry
    atomic_write_json(
        output_dir / MANIFEST_FILE,
        {
            "description": "Best checkpoints of a sb3-driqn reproduction sweep; see docs/results.md",
            "models": entries,
        },
    )
    return entries
