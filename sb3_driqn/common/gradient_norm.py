"""The total gradient norm before clipping, read from outside a training loop that does not report it.

:class:`GradientNormRecorder` watches a set of parameters and an optimizer: every time a parameter's gradient is
accumulated (``Tensor.register_post_accumulate_grad_hook``) it notes the gradient's squared norm, and when the
optimizer steps (``Optimizer.register_step_pre_hook``) it adds them up into the total norm of that step. Gradient
clipping runs between the two, so the norm is the one before clipping, as ``clip_grad_norm_`` returns it. It only
reads the gradients: the training is the same with and without it. It knows nothing of RL.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import torch as th

__all__ = ["GradientNormRecorder"]


class GradientNormRecorder:
    """Record the total gradient norm (L2, over every watched parameter with a gradient) of each optimizer step.

    Use it as a context manager around the training code; the hooks are removed on exit::

        with GradientNormRecorder(model.policy.parameters(), model.policy.optimizer) as recorder:
            model.train(gradient_steps=4, batch_size=32)
        recorder.norms  # one float per optimizer step, before clipping

    :param parameters: the parameters whose gradients make the norm (those the training clips)
    :param optimizer: the optimizer whose steps close one norm each
    """

    def __init__(self, parameters: Iterable[th.nn.Parameter], optimizer: th.optim.Optimizer) -> None:
        self.parameters = [parameter for parameter in parameters if parameter.requires_grad]
        self.optimizer = optimizer
        #: the norm of each optimizer step, in order
        self.norms: list[float] = []
        self._squares: dict[int, th.Tensor] = {}
        self._handles: list[Any] = []

    def _note(self, parameter: th.Tensor) -> None:
        # the latest value wins: a gradient accumulated over two backward passes is counted once, in full
        if parameter.grad is not None:
            self._squares[id(parameter)] = parameter.grad.detach().pow(2).sum()

    def _close_step(self, optimizer: th.optim.Optimizer, args: Any, kwargs: Any) -> None:
        if self._squares:
            self.norms.append(float(th.stack(list(self._squares.values())).sum().sqrt()))
        self._squares.clear()

    def __enter__(self) -> GradientNormRecorder:
        self._handles = [parameter.register_post_accumulate_grad_hook(self._note) for parameter in self.parameters]
        self._handles.append(self.optimizer.register_step_pre_hook(self._close_step))
        return self

    def __exit__(self, *exc_info: Any) -> None:
        for handle in self._handles:
            handle.remove()
        self._handles = []
        self._squares.clear()
