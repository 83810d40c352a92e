"""Stable-Baselines3's ``DQN``, unchanged, that also logs ``train/grad_norm``: the mean over the round's gradient
steps of the total gradient norm before clipping, as IQN and DRIQN log it. The stable-learning diagnostics
(issue 33) compare the three on the same keys; SB3's ``DQN.train`` computes the norm inside ``clip_grad_norm_`` and
drops it, so :class:`~sb3_driqn.common.gradient_norm.GradientNormRecorder` reads it from the gradients instead. The
training is SB3's, bit for bit (the recorder only reads the gradients), and a model saved by either class loads in
the other.
"""

from __future__ import annotations

import numpy as np
import stable_baselines3

from sb3_driqn.common.gradient_norm import GradientNormRecorder

__all__ = ["DQN"]


class DQN(stable_baselines3.DQN):
    """:class:`stable_baselines3.DQN` with ``train/grad_norm`` logged after each training round (see the module)."""

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        with GradientNormRecorder(self.policy.parameters(), self.policy.optimizer) as recorder:
            super().train(gradient_steps, batch_size)
        if recorder.norms:
            self.logger.record("train/grad_norm", float(np.mean(recorder.norms)))
