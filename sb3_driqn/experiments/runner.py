"""Deprecated: ``runner`` was split into :mod:`~sb3_driqn.experiments.rundir` (a run directory's files,
``finished_runs``), :mod:`~sb3_driqn.experiments.models` (algorithms, models, environments),
:mod:`~sb3_driqn.experiments.training` (``train_and_evaluate``, ``resume_run``, ``execute_run``),
:mod:`~sb3_driqn.experiments.protocol` (the final, held-out and sonar evaluations, planners) and
:mod:`~sb3_driqn.experiments.reproduce` (``reproduce``, tables, figures); this path forwards their names, with one
DeprecationWarning, until it is removed."""

from sb3_driqn.common.deprecation import forward_moved_names

__getattr__, __dir__ = forward_moved_names(
    __name__,
    [
        "sb3_driqn.experiments.training",
        "sb3_driqn.experiments.models",
        "sb3_driqn.experiments.protocol",
        "sb3_driqn.experiments.reproduce",
        "sb3_driqn.experiments.rundir",
    ],
    renamed={
        "_finished_runs": "sb3_driqn.experiments.rundir:finished_runs",
        "_read_json_file": "sb3_driqn.common.io:read_json",
        "_default_learning_starts": "sb3_driqn.experiments.models:default_learning_starts",
        "_is_navigation_env": "sb3_driqn.experiments.models:is_navigation_env",
        "_training_logger": "sb3_driqn.experiments.training:training_logger",
        "_final_evaluation": "sb3_driqn.experiments.protocol:final_evaluation",
        "_write_evaluations": "sb3_driqn.experiments.protocol:write_evaluations",
        "_final_and_heldout": "sb3_driqn.experiments.protocol:final_and_heldout",
        "_navigation_callback": "sb3_driqn.experiments.protocol:navigation_callback",
    },
)
