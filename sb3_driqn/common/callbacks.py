"""Deprecated: moved to :mod:`sb3_driqn.navigation.callbacks` (the navigation protocol left ``sb3_driqn.common``, which is
algorithm-generic); this path forwards its names, with one DeprecationWarning, until it is removed."""

from sb3_driqn.common.deprecation import forward_moved_names

__getattr__, __dir__ = forward_moved_names(__name__, ["sb3_driqn.navigation.callbacks"])
