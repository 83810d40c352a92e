"""Numerical guards of the training loops: a gradient step with a non-finite loss or gradient is skipped.

IQN and DRIQN call :func:`guarded_gradient_check` between ``loss.backward()`` (or DRIQN's gradient substitution) and
``optimizer.step()``. It clips the gradients as before (``max_grad_norm``) and looks at the loss and the total
gradient norm (one device synchronisation per step). When either is NaN or infinite, the optimizer step is skipped:
the parameters and the optimizer state (Adam's moments and step count) stay as they were, the gradients are
cleared, and the step is counted on the model (``n_skipped_steps``, logged as ``train/skipped_steps``). Training
goes on. After ``max_consecutive_nonfinite`` skipped steps in a row, :func:`guarded_gradient_check` writes a final
checkpoint (through the run's :class:`~sb3_driqn.common.checkpoint.TrainingCheckpointCallback` when there is one,
else the model alone to :func:`emergency_save_path`) and raises :class:`NonFiniteTrainingError`.

A finite gradient whose total L2 norm overflows (beyond about 3e38 in float32) counts as non-finite too: clipping it
would multiply every gradient by zero and the step would be meaningless anyway.
"""

from __future__ import annotations

import os
import tempfile
import warnings
import weakref
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

__all__ = [
    "DEFAULT_MAX_CONSECUTIVE_NONFINITE",
    "EMERGENCY_DIR_VARIABLE",
    "NonFiniteTrainingError",
    "attach_final_saver",
    "attached_final_saver",
    "detach_final_saver",
    "check_max_consecutive_nonfinite",
    "emergency_save_path",
    "guarded_gradient_check",
    "record_finite_step",
    "record_nonfinite_step",
]

#: Default number of consecutive skipped gradient steps after which training stops.
DEFAULT_MAX_CONSECUTIVE_NONFINITE = 10
#: Environment variable naming the folder of emergency saves (default: the system's temporary folder).
EMERGENCY_DIR_VARIABLE = "SB3_DRIQN_EMERGENCY_DIR"

# The object that writes the final checkpoint of the ``learn`` call running on a model (the run's
# TrainingCheckpointCallback attaches itself): the guards save through it without knowing the checkpoint module. A weak
# mapping, so that nothing of it ends up in ``model.save``'s data.
_FINAL_SAVERS: weakref.WeakKeyDictionary[Any, Any] = weakref.WeakKeyDictionary()
# The models that have warned of their first skipped step (once per model and process; kept out of the model's own
# attributes so that nothing of it is saved)
_WARNED: weakref.WeakSet[Any] = weakref.WeakSet()


def attach_final_saver(model: Any, saver: Any) -> None:
    """Make ``saver`` (with ``save(reason) -> Path`` and ``last_checkpoint``) write the final checkpoint of
    ``model`` when training stops on non-finite steps, until :func:`detach_final_saver`."""
    _FINAL_SAVERS[model] = saver


def detach_final_saver(model: Any, saver: Any) -> None:
    """Undo :func:`attach_final_saver` (only if ``saver`` is still the attached one)."""
    if _FINAL_SAVERS.get(model) is saver:
        del _FINAL_SAVERS[model]


def attached_final_saver(model: Any) -> Any:
    """The saver attached to ``model`` (``None`` when its ``learn`` has no checkpoint callback)."""
    return _FINAL_SAVERS.get(model)


class NonFiniteTrainingError(FloatingPointError):
    """Training stopped because too many consecutive gradient steps had a non-finite loss or gradient.

    :param message: what happened and what to do
    :param checkpoint_path: where the last finite state was saved (``None`` if saving failed)
    :param skipped_steps: gradient steps skipped over the whole run
    :param consecutive_steps: skipped steps in the final streak
    """

    def __init__(
        self, message: str, *, checkpoint_path: Path | None = None, skipped_steps: int = 0, consecutive_steps: int = 0
    ) -> None:
        super().__init__(message)
        self.checkpoint_path = checkpoint_path
        self.skipped_steps = skipped_steps
        self.consecutive_steps = consecutive_steps


def check_max_consecutive_nonfinite(value: Any) -> int | None:
    """Validate the ``max_consecutive_nonfinite`` argument of IQN/DRIQN (a positive integer, or ``None``: never stop)."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(
            f"max_consecutive_nonfinite={value!r} must be a positive integer (consecutive skipped gradient steps "
            "before training stops) or None (never stop)"
        )
    return int(value)


def emergency_save_path(model: Any) -> Path:
    """Where the model goes when training stops on non-finite steps and the run has no checkpoint callback:
    ``$SB3_DRIQN_EMERGENCY_DIR`` (default: the system's temporary folder) /
    ``sb3_driqn_<Algorithm>_nonfinite_<pid>_<num_timesteps>.zip``."""
    folder = Path(os.environ.get(EMERGENCY_DIR_VARIABLE) or tempfile.gettempdir())
    return folder / f"sb3_driqn_{type(model).__name__}_nonfinite_{os.getpid()}_{int(model.num_timesteps)}.zip"


def _counters(model: Any) -> tuple[int, int]:
    return int(getattr(model, "n_skipped_steps", 0)), int(getattr(model, "_consecutive_nonfinite_steps", 0))


def record_finite_step(model: Any) -> None:
    """A gradient step went through: the streak of non-finite steps ends."""
    model._consecutive_nonfinite_steps = 0


def _final_checkpoint(model: Any) -> tuple[Path | None, str]:
    callback = attached_final_saver(model)
    try:
        if callback is not None:
            path = callback.save("nonfinite")
            previous = callback.last_checkpoint
            also = f"; the last regular checkpoint is {previous}" if previous is not None else ""
            return path, f"the last finite state is saved in the checkpoint {path}{also}"
        path = emergency_save_path(model)
        path.parent.mkdir(parents=True, exist_ok=True)
        model.save(path)
        return path, (
            f"no checkpoint callback was given: the model (its last finite parameters) is saved to {path} "
            f"(set {EMERGENCY_DIR_VARIABLE} to choose the folder)"
        )
    except Exception as error:  # the error about the training must not be hidden by one about saving
        return None, f"saving the last finite state failed ({type(error).__name__}: {error})"


def record_nonfinite_step(model: Any, what: str = "loss or gradient") -> None:
    """Count a skipped gradient step; after ``model.max_consecutive_nonfinite`` in a row, save and raise.

    :param model: the IQN/DRIQN model (its ``n_skipped_steps`` and ``_consecutive_nonfinite_steps`` are updated)
    :param what: what was not finite, for the message
    :raises NonFiniteTrainingError: when the streak reaches ``max_consecutive_nonfinite``
    """
    skipped, consecutive = _counters(model)
    model.n_skipped_steps = skipped + 1
    model._consecutive_nonfinite_steps = consecutive + 1
    limit = getattr(model, "max_consecutive_nonfinite", DEFAULT_MAX_CONSECUTIVE_NONFINITE)
    if limit is None or model._consecutive_nonfinite_steps < limit:
        _warn_first_skip(model, what)
        return
    path, saved = _final_checkpoint(model)
    raise NonFiniteTrainingError(
        f"training stopped at {int(model.num_timesteps)} steps: {model._consecutive_nonfinite_steps} consecutive "
        f"gradient steps had a non-finite {what} (NaN or inf) and were skipped ({model.n_skipped_steps} skipped in "
        f"all); {saved}. Lower the learning rate, set max_grad_norm, check the rewards and observations for NaN or "
        "huge values, or raise max_consecutive_nonfinite",
        checkpoint_path=path,
        skipped_steps=model.n_skipped_steps,
        consecutive_steps=model._consecutive_nonfinite_steps,
    )


def _warn_first_skip(model: Any, what: str) -> None:
    """Say it (once per model) when a gradient step is first skipped: training goes on, but a run that skips many
    steps (NaN rewards, say) learns from fewer than it seems to."""
    try:
        if model in _WARNED:
            return
        _WARNED.add(model)
    except TypeError:  # an object that takes no weak reference: warn every time rather than never
        pass
    warnings.warn(
        f"{type(model).__name__}: the gradient step at {int(getattr(model, 'num_timesteps', 0))} steps had a "
        f"non-finite {what} (NaN or inf) and was skipped; training goes on and skips such steps, counted in "
        "n_skipped_steps (logged as train/skipped_steps; this warning is not repeated). Check the rewards and "
        "observations for NaN or huge values",
        UserWarning,
        stacklevel=2,
    )


def _total_norm(parameters: Iterable[th.nn.Parameter]) -> th.Tensor:
    gradients = [parameter.grad for parameter in parameters if parameter.grad is not None]
    if not gradients:
        return th.zeros(())
    return th.linalg.vector_norm(th.stack([th.linalg.vector_norm(gradient) for gradient in gradients]))


def _foreach_supported(parameters: list[th.nn.Parameter]) -> bool | None:
    """True when every gradient is a dense CPU or CUDA tensor (torch's foreach kernels take them); else ``None``
    (torch decides, as ``clip_grad_norm_`` does by default)."""
    for parameter in parameters:
        gradient = parameter.grad
        if gradient is not None and (gradient.is_sparse or gradient.device.type not in ("cpu", "cuda")):
            return None
    return True


def guarded_gradient_check(
    model: Any,
    parameters: Iterable[th.nn.Parameter],
    max_grad_norm: float | None,
    loss: th.Tensor | float | None = None,
    optimizer: th.optim.Optimizer | None = None,
) -> bool:
    """Clip the gradients (``max_grad_norm``) and decide whether the optimizer may step.

    Call it after the gradients are in ``.grad`` and before ``optimizer.step()``; step only when it returns True.
    With finite values it does exactly what ``clip_grad_norm_(parameters, max_grad_norm)`` did before. The total
    gradient norm before clipping is left in ``model._last_gradient_norm`` (a 0-d tensor).

    :param model: the model whose counters are updated
    :param parameters: the parameters whose gradients are checked (and clipped)
    :param max_grad_norm: clip the total gradient norm to this (``None``: no clipping, the norm is still checked)
    :param loss: the loss of the step (checked too; ``None`` to check the gradients only)
    :param optimizer: its gradients are cleared when the step is skipped
    :return: True when the loss and the gradients are finite
    :raises NonFiniteTrainingError: after ``model.max_consecutive_nonfinite`` non-finite steps in a row
    """
    parameters = parameters if isinstance(parameters, list) else list(parameters)
    if max_grad_norm is not None:
        # foreach: the same norms and the same scaling as the per-tensor loop (bit for bit), in fewer kernel calls
        total_norm = th.nn.utils.clip_grad_norm_(parameters, max_grad_norm, foreach=_foreach_supported(parameters))
    else:
        total_norm = _total_norm(parameters)
    # the norm before clipping, for the train/grad_norm diagnostic (a tensor: no synchronisation here)
    model._last_gradient_norm = total_norm.detach()
    finite = bool(th.isfinite(total_norm))
    if finite and isinstance(loss, th.Tensor):
        finite = bool(th.isfinite(loss.detach()).all())
    elif finite and loss is not None and not isinstance(loss, th.Tensor):
        finite = bool(np.isfinite(loss))
    if finite:
        record_finite_step(model)
        return True
    if optimizer is not None:
        optimizer.zero_grad()
    record_nonfinite_step(model)
    return False
