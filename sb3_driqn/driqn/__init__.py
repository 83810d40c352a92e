"""DRIQN: distributionally robust IQN (gradient substitution from the dual QP over noise groups); with
``group_weights="online"``, Sagawa et al.'s online group DRO on the same grouped batches instead (not DRIQN)."""

from sb3_driqn.driqn.driqn import (
    BODY_LOSSES,
    DRIQN,
    GROUP_WEIGHTS,
    NO_SUBSTITUTION,
    ONLINE_GROUP_WEIGHTS,
    PAPER_BODY_DECAY,
    SAME_AS_LEARNING_RATE,
    SUBSTITUTIONS,
    default_body_learning_rate,
)
from sb3_driqn.driqn.substitution import (
    assign_flat_gradient,
    capture_layer_io,
    linear_group_gradients,
    parameter_group_gradients,
)

__all__ = [
    "BODY_LOSSES",
    "DRIQN",
    "GROUP_WEIGHTS",
    "NO_SUBSTITUTION",
    "ONLINE_GROUP_WEIGHTS",
    "PAPER_BODY_DECAY",
    "SAME_AS_LEARNING_RATE",
    "SUBSTITUTIONS",
    "assign_flat_gradient",
    "capture_layer_io",
    "default_body_learning_rate",
    "linear_group_gradients",
    "parameter_group_gradients",
]
