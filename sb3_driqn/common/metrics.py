"""Deprecated: the navigation metrics moved to :mod:`sb3_driqn.navigation.metrics` and the statistics over seeds
(``t_interval``, ``paired_difference``, ...) to :mod:`sb3_driqn.experiments.stats`; this path forwards their names,
with one DeprecationWarning, until it is removed."""

from sb3_driqn.common.deprecation import forward_moved_names

__getattr__, __dir__ = forward_moved_names(__name__, ["sb3_driqn.navigation.metrics", "sb3_driqn.experiments.stats"])
