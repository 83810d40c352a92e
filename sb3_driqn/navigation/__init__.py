"""The paper's navigation task protocol, on top of the :mod:`usv_nav` simulator: the scenario suites and their seeds
(:mod:`~sb3_driqn.navigation.suites`), the action-selection strategies and which ones a method is evaluated with
(:mod:`~sb3_driqn.navigation.strategies`), the evaluation of a policy on a suite
(:mod:`~sb3_driqn.navigation.evaluation`), the periodic evaluation during training
(:mod:`~sb3_driqn.navigation.callbacks`) and the metrics SR, CR, TR, FCR, AT, AE (:mod:`~sb3_driqn.navigation.metrics`).

``sb3_driqn.common`` and the algorithms know nothing of it: IQN on CartPole imports none of this.
"""

from sb3_driqn.navigation.callbacks import EvaluationHistory, NavigationEvalCallback, load_evaluations
from sb3_driqn.navigation.evaluation import NavigationEvaluation, evaluate_navigation, sonar_reliance
from sb3_driqn.navigation.metrics import METRIC_NAMES, summarize_episodes
from sb3_driqn.navigation.strategies import PLANNER_LABELS, STRATEGIES, default_strategies, resolve_strategy
from sb3_driqn.navigation.suites import DEFAULT_EVAL_SUITE_SEED, DEFAULT_HELDOUT_SUITE_SEED, evaluation_suite, heldout_suite

__all__ = [
    "DEFAULT_EVAL_SUITE_SEED",
    "DEFAULT_HELDOUT_SUITE_SEED",
    "METRIC_NAMES",
    "PLANNER_LABELS",
    "STRATEGIES",
    "EvaluationHistory",
    "NavigationEvalCallback",
    "NavigationEvaluation",
    "default_strategies",
    "evaluate_navigation",
    "evaluation_suite",
    "heldout_suite",
    "load_evaluations",
    "resolve_strategy",
    "sonar_reliance",
    "summarize_episodes",
]
