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
held-out suite it never saw). :func:`sb3_driqn.experiments.export.export_best_models` writes that folder from a
results directory of ``sb3-driqn reproduce``; this module only loads.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from sb3_driqn.common.deprecation import forward_moved_names
from sb3_driqn.common.io import sha256_file

__all__ = ["MODELS_DIR", "MANIFEST_FILE", "available_models", "pretrained_path", "load_pretrained"]

#: The folder of the shipped models.
MODELS_DIR = Path(__file__).resolve().parent / "models"


MANIFEST_FILE = "models.json"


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
    if verify and sha256_file(path) != models[name]["sha256"]:
        raise ValueError(f"shipped model {name!r}: {path} does not match its SHA-256 in {MANIFEST_FILE}; reinstall sb3-driqn")
    return path


def load_pretrained(name: str, env: Any = None, device: str = "cpu", models_dir: str | os.PathLike | None = None) -> Any:
    """Load the shipped model ``name`` (its algorithm is read from the manifest) on ``device``."""
    from sb3_driqn.experiments.models import load_model  # the experiments import this module: not at the top

    path = pretrained_path(name, models_dir)
    return load_model(path, algo=available_models(models_dir)[name]["algo"], env=env, device=device)


# export_best_models moved to sb3_driqn.experiments.export (the package keeps loading only)
__getattr__, _ = forward_moved_names(__name__, ["sb3_driqn.experiments.export"])
