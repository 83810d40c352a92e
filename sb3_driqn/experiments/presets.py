"""The paper's experiment grid as data: methods, noise settings, tables and the ``paper`` / ``quick`` protocols.

A :class:`ProtocolPreset` fixes the training budget, the seeds and the evaluation suite (METHOD section 6:
1.5e6 steps, 9 seeds, an evaluation every 10,000 steps on 15 fixed scenarios with their noise). A
:class:`TableSpec` says which methods, strategies, noise settings and columns make one of the paper's three
tables. :func:`build_units` turns tables and a preset into the :class:`~sb3_driqn.experiments.sweep.SweepUnit`
run units of a sweep, one per (method, noise setting, seed); runs that several tables share (DRIQN at
gaussian+poisson 0.6 is in Tables 1 and 3) appear once.

The planners (APF, BA) are not trained and are deterministic given the scenario and its noise, which the
evaluation suite fixes: they get one run per noise setting (seed 0), not one per seed.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from usv_nav.noise import NOISY_ENV_PRESETS

from sb3_driqn.experiments.sweep import SweepUnit
from sb3_driqn.hyperparams import check_n_envs
from sb3_driqn.navigation.strategies import DEFAULT_RISK_STRATEGIES, PLANNER_LABELS
from sb3_driqn.navigation.suites import DEFAULT_HELDOUT_SUITE_SEED, DRO_PILOT_SUITE_SEED, STABILITY_SCREEN_SUITE_SEED

__all__ = [
    "MAIN_CONDITIONS",
    "FOUR_CONDITIONS",
    "STRATEGIES",
    "METHODS",
    "PRESETS",
    "TABLES",
    "STUDIES",
    "RARE_HARD",
    "RARE_HARD_ENV_ID",
    "DRO_STUDY_METHODS",
    "INFERRED_GROUPS_STUDY_METHODS",
    "RARE_HARD_STUDY_METHODS",
    "STABILITY_SCREEN_METHODS",
    "STABILITY_CONFIRM_METHODS",
    "PERCEPTION_STUDY_METHODS",
    "PERCEPTION_STABLE_STUDY_METHODS",
    "N_ENVS_CHECK_METHODS",
    "DRO_PILOT_SETTINGS",
    "DRO_PILOT_METHODS",
    "DRO_PILOT_SUITE",
    "NoiseSetting",
    "choose_setting",
    "MethodSpec",
    "TableSpec",
    "ProtocolPreset",
    "frame_stack_variant",
    "get_method",
    "get_preset",
    "get_table",
    "build_units",
    "run_id",
]

#: Noise conditions of the main tables (1 and 3): J = 2 groups.
MAIN_CONDITIONS = ("gaussian", "poisson")
#: Noise conditions of the four-type table (2): J = 4 groups.
FOUR_CONDITIONS = ("gaussian", "poisson", "salt_and_pepper", "occlusion")
#: Action-selection strategies of the risk-aware models (METHOD section 3): the protocol's default ones.
STRATEGIES = DEFAULT_RISK_STRATEGIES
#: The noisy navigation environment all settings use (noise and level as keyword arguments).
NOISY_ENV_ID = "usv_nav/MarineNavNoisy-v0"


def _per_condition(value: Any, n_conditions: int, argument: str) -> tuple[Any, ...] | None:
    """``value`` as a tuple with one entry per condition, or ``None`` for a single value (not a list)."""
    if isinstance(value, (list, tuple)):
        if len(value) != n_conditions:
            raise ValueError(
                f"{argument}={list(value)!r} has {len(value)} entries for {n_conditions} conditions; give one value "
                "or one per condition"
            )
        return tuple(value)
    return None


@dataclass(frozen=True)
class NoiseSetting:
    """Observation noise of an experiment: the conditions drawn per episode (one noise group each) and the level.

    The paper's settings are the conditions at one level, drawn uniformly, noise on every value. Setting 2 of the
    DRO study (:data:`RARE_HARD`) also has a level, a weight and an empty-beam rule per condition.

    :param conditions: noise condition names of :mod:`usv_nav.noise`, one group per condition
    :param level: the noise intensity (variance level): one for all conditions, or one per condition
    :param weights: the conditions' probabilities per episode (normalised by :class:`usv_nav.noise.NoiseMixture`);
        ``None``: uniform
    :param corrupt_empty_beams: whether the empty sonar beams are corrupted too: one bool, or one per condition
    :param tag: the setting's directory name instead of the one made from its numbers (:attr:`name`)
    """

    conditions: tuple[str, ...]
    level: float | tuple[float, ...]
    weights: tuple[float, ...] | None = None
    corrupt_empty_beams: bool | tuple[bool, ...] = True
    tag: str | None = None

    def __post_init__(self) -> None:
        if not self.conditions:
            raise ValueError("conditions must name at least one noise condition")
        object.__setattr__(self, "conditions", tuple(str(condition) for condition in self.conditions))
        n_conditions = len(self.conditions)

        def number(value: Any, argument: str) -> float:
            try:
                result = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"{argument}={value!r} must be a number >= 0") from None
            if not 0.0 <= result < float("inf"):
                raise ValueError(f"{argument}={value!r} must be a finite number >= 0")
            return result

        levels = _per_condition(self.level, n_conditions, "level")
        if levels is None:
            object.__setattr__(self, "level", number(self.level, "level"))
        else:
            levels = tuple(number(value, "level") for value in levels)
            # one level for every condition is the paper's form (same name, same JSON)
            object.__setattr__(self, "level", levels[0] if len(set(levels)) == 1 else levels)
        if self.weights is not None:
            weights = _per_condition(self.weights, n_conditions, "weights")
            if weights is None:
                raise ValueError(f"weights={self.weights!r} must be a list of one weight per condition (or None)")
            weights = tuple(number(value, "weights") for value in weights)
            if not sum(weights) > 0.0:
                raise ValueError(f"weights={list(weights)!r} must sum to a positive number")
            object.__setattr__(self, "weights", weights)
        beams = _per_condition(self.corrupt_empty_beams, n_conditions, "corrupt_empty_beams")
        for value in (self.corrupt_empty_beams,) if beams is None else beams:
            if not isinstance(value, bool):
                raise ValueError(f"corrupt_empty_beams={self.corrupt_empty_beams!r} must be True/False (or one per condition)")
        if beams is not None:
            object.__setattr__(self, "corrupt_empty_beams", beams[0] if len(set(beams)) == 1 else beams)
        if self.tag is not None and (not isinstance(self.tag, str) or not self.tag or "/" in self.tag):
            raise ValueError(f"tag={self.tag!r} must be a non-empty directory name (no '/') or None")

    @property
    def levels(self) -> tuple[float, ...]:
        """The level of each condition."""
        return self.level if isinstance(self.level, tuple) else (self.level,) * self.n_groups

    @property
    def is_uniform(self) -> bool:
        """Whether this is a setting of the paper's form: one level, uniform weights, every value corrupted."""
        return not isinstance(self.level, tuple) and self.weights is None and self.corrupt_empty_beams is True

    @property
    def name(self) -> str:
        """Directory-friendly name, e.g. ``gaussian+poisson-0.6`` (the :attr:`tag` when there is one)."""
        if self.tag is not None:
            return self.tag
        levels = self.level if isinstance(self.level, tuple) else (self.level,)
        name = f"{'+'.join(self.conditions)}-{'+'.join(f'{level:g}' for level in levels)}"
        if self.weights is not None:
            name += "-w" + "+".join(f"{weight:g}" for weight in self.weights)
        if self.corrupt_empty_beams is not True:
            beams = self.corrupt_empty_beams if isinstance(self.corrupt_empty_beams, tuple) else (False,)
            name += "-empty" + "+".join(str(int(value)) for value in beams)
        return name

    @property
    def label(self) -> str:
        """Human-readable name, e.g. ``gaussian+poisson at 0.6``."""
        if self.is_uniform:
            return f"{' + '.join(self.conditions)} at {self.level:g}"
        total = None if self.weights is None else sum(self.weights)
        beams = (
            self.corrupt_empty_beams
            if isinstance(self.corrupt_empty_beams, tuple)
            else (self.corrupt_empty_beams,) * self.n_groups
        )
        parts = []
        for index, (condition, level) in enumerate(zip(self.conditions, self.levels)):
            details = [] if beams[index] else ["real returns only"]
            if total is not None:
                details.append(f"p {self.weights[index] / total:.2g}")
            parts.append(f"{condition} {level:g}" + (f" ({', '.join(details)})" if details else ""))
        return " + ".join(parts)

    @property
    def env_id(self) -> str:
        return NOISY_ENV_ID

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``gymnasium.make(env_id, ...)`` (and of ``usv_nav.make_noisy_env``)."""
        kwargs: dict[str, Any] = {"noise": list(self.conditions), "level": _json_value(self.level)}
        if self.weights is not None:
            kwargs["weights"] = list(self.weights)
        if self.corrupt_empty_beams is not True:
            kwargs["corrupt_empty_beams"] = _json_value(self.corrupt_empty_beams)
        return kwargs

    @property
    def n_groups(self) -> int:
        return len(self.conditions)

    def to_json(self) -> dict[str, Any]:
        """The setting as JSON; a setting of the paper's form gives only ``conditions`` and ``level``, as always."""
        data: dict[str, Any] = {"conditions": list(self.conditions), "level": _json_value(self.level)}
        if self.weights is not None:
            data["weights"] = list(self.weights)
        if self.corrupt_empty_beams is not True:
            data["corrupt_empty_beams"] = _json_value(self.corrupt_empty_beams)
        if self.tag is not None:
            data["tag"] = self.tag
        return data

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> NoiseSetting:
        level = data["level"]
        weights = data.get("weights")
        return cls(
            tuple(data["conditions"]),
            tuple(float(value) for value in level) if isinstance(level, list | tuple) else float(level),
            weights=None if weights is None else tuple(float(value) for value in weights),
            corrupt_empty_beams=_tuple_if_list(data.get("corrupt_empty_beams", True)),
            tag=data.get("tag"),
        )

    @classmethod
    def parse(cls, text: str) -> NoiseSetting:
        """Parse ``"gaussian+poisson-0.6"`` (the :attr:`name` format) or ``"gaussian+poisson:0.6"``."""
        separator = ":" if ":" in text else "-"
        conditions, _, level = text.rpartition(separator)
        try:
            return cls(tuple(part for part in conditions.split("+") if part), float(level))
        except ValueError as error:
            raise ValueError(
                f"noise setting {text!r} is not of the form 'gaussian+poisson-0.6' (conditions joined by '+', "
                f"then the level): {error}"
            ) from error


def _json_value(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def _tuple_if_list(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


def choose_setting(settings: Iterable[NoiseSetting], where: Any, level: float | None = None) -> NoiseSetting:
    """The one noise setting of ``settings`` (those of a directory's runs) that a page or an export covers: the only
    one, or the uniform one at ``level``.

    :param settings: the settings found
    :param where: what holds them, for the error messages (a directory)
    :param level: the noise level to choose, for runs at several levels (``reproduce --levels 0.6 0.4``)
    :raises ValueError: several settings and no ``level``, or not exactly one uniform setting at ``level``
    """
    found = sorted(set(settings), key=lambda setting: setting.name)
    if level is None:
        if len(found) == 1:
            return found[0]
        raise ValueError(
            f"{where} holds runs of {len(found)} noise settings ({', '.join(s.name for s in found)}); a page or an "
            "export covers one: pass level= (--level) to choose it"
        )
    chosen = [setting for setting in found if setting.is_uniform and _close(setting.level, level)]
    if len(chosen) != 1:
        reason = "no" if not chosen else f"{len(chosen)}"
        raise ValueError(
            f"level={level:g}: {reason} noise settings of {where} at that level (found: {', '.join(s.name for s in found)})"
        )
    return chosen[0]


def _close(a: float, b: float) -> bool:
    """``numpy.isclose``'s test (the levels of runs read back from JSON)."""
    return abs(float(a) - float(b)) <= 1e-8 + 1e-5 * abs(float(b))


@dataclass(frozen=True)
class MethodSpec:
    """A row family of the tables: a planner or a learning algorithm with fixed extra arguments.

    :param name: the name in the tables (``"DRIQN-W"``)
    :param algo: ``"apf"``, ``"bug"`` (planners), ``"dqn"``, ``"iqn"`` or ``"driqn"``
    :param strategies: the strategies it is evaluated with (``None`` for methods without one)
    :param algo_kwargs: constructor arguments that define the method on top of the algorithm's hyperparameters
    :param description: one line for listings
    :param frame_stack: how many observations the policy sees side by side (``usv_nav.history.FrameHistory``);
        more than 1 puts ``frame_stack`` into the units' config (a method of one frame has none, as always)
    """

    name: str
    algo: str
    strategies: tuple[str | None, ...]
    algo_kwargs: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""
    frame_stack: int = 1

    def __post_init__(self) -> None:
        if isinstance(self.frame_stack, bool) or not isinstance(self.frame_stack, int) or self.frame_stack < 1:
            raise ValueError(f"frame_stack={self.frame_stack!r} of method {self.name!r} must be a positive integer")
        if self.frame_stack > 1 and not self.trained:
            raise ValueError(f"method {self.name!r}: a planner reads the current observation, it has no frame_stack")

    @property
    def trained(self) -> bool:
        """Whether the method learns (planners do not)."""
        return self.algo not in ("apf", "bug")

    @property
    def supports_cvar(self) -> bool:
        return self.algo in ("iqn", "driqn")


#: The QP-only control's arguments (``sb3_driqn.driqn.QP_ONLY_CONTROL``, repeated here so that presets need no torch;
#: a test checks that the two agree): IQN's learning rate for the body, IQN's batch split over the groups.
_QP_ONLY = {"body_learning_rate": "learning_rate", "group_batch_size": "split"}

#: The methods of the paper, by table name.
METHODS: dict[str, MethodSpec] = {
    spec.name: spec
    for spec in (
        MethodSpec(PLANNER_LABELS["apf"], "apf", (None,), description="artificial potential field planner"),
        MethodSpec(PLANNER_LABELS["bug"], "bug", (None,), description="Bug algorithm planner"),
        MethodSpec("DQN", "dqn", ("greedy",), description="Stable-Baselines3 DQN"),
        MethodSpec("IQN", "iqn", STRATEGIES, description="implicit quantile network"),
        MethodSpec("DRIQN", "driqn", STRATEGIES, description="DRIQN, output-layer gradient substitution"),
        MethodSpec(
            "DRIQN-W",
            "driqn",
            STRATEGIES,
            algo_kwargs={"substitution": "whole_network"},
            description="DRIQN with whole-network gradient substitution (ablation)",
        ),
        MethodSpec(
            "DRIQN-auto",
            "driqn",
            STRATEGIES,
            algo_kwargs={"qp_eta": "auto"},
            description="DRIQN with the QP's step scale eta tied to the optimizer's step (qp_eta='auto')",
        ),
        MethodSpec(
            "DRIQN-QP-only",
            "driqn",
            STRATEGIES,
            algo_kwargs=dict(_QP_ONLY),
            description="control: DRIQN whose only difference from IQN is the QP (IQN's learning rate and batch)",
        ),
        MethodSpec(
            "DRIQN-inferred",
            "driqn",
            STRATEGIES,
            # the buffer DRIQN picks for a grouping (the navigation entries name the labelled one); the simulator's
            # labels stay the buffer's reference, compared with the inferred groups and never used for training
            algo_kwargs={"grouping": "auto", "replay_buffer_class": None},
            description="DRIQN with label-free groups, inferred from each episode's observations (grouping='auto')",
        ),
        MethodSpec(
            "IQN-balanced",
            "driqn",
            STRATEGIES,
            algo_kwargs={**_QP_ONLY, "substitution": "none"},
            description="control: IQN with group-balanced batches (the QP-only control without the QP)",
        ),
        MethodSpec(
            "DRIQN-QP-only-auto",
            "driqn",
            STRATEGIES,
            algo_kwargs={**_QP_ONLY, "qp_eta": "auto"},
            description="the control with qp_eta='auto'",
        ),
        # not DRIQN: Sagawa et al.'s (2020) online group DRO on the same group-balanced batches as IQN-balanced and
        # DRIQN-QP-only, so that the three differ only in the group weights (batch shares, QP, online q)
        MethodSpec(
            "IQN-GroupDRO",
            "driqn",
            STRATEGIES,
            algo_kwargs={**_QP_ONLY, "group_weights": "online", "group_weights_step_size": 0.01},
            description="not DRIQN: IQN trained with Sagawa et al.'s (2020) online group DRO weights on group-balanced "
            "batches (group_weights='online', eta_q 0.01; no QP)",
        ),
        # the arms of the stability screen (issue 33): IQN with one change each, greedy only (the screen asks whether
        # the final greedy policy holds, not how the risk-aware strategies act)
        MethodSpec(
            "IQN-double",
            "iqn",
            ("greedy",),
            algo_kwargs={"next_action": "online"},
            description="IQN whose target takes the next action from the online network (double Q-learning)",
        ),
        MethodSpec(
            "IQN-even",
            "iqn",
            ("greedy",),
            algo_kwargs={"next_action": "evenly_spaced"},
            description="IQN whose target takes the next action from K evenly spaced fractions (not random ones)",
        ),
        MethodSpec(
            "IQN-AL",
            "iqn",
            ("greedy",),
            algo_kwargs={"advantage_learning": 0.9},
            description="IQN with the advantage-learning operator, alpha 0.9 (widens the action gap)",
        ),
        MethodSpec(
            "IQN-soft",
            "iqn",
            ("greedy",),
            algo_kwargs={"tau": 0.005, "target_update_interval": 4},
            description="IQN with a soft (Polyak) target update, tau 0.005 at every gradient step",
        ),
        # the stability confirmation (issue 33): the screen's chosen change (IQN-soft) on DRIQN too
        MethodSpec(
            "DRIQN-soft",
            "driqn",
            ("greedy",),
            algo_kwargs={"tau": 0.005, "target_update_interval": 4},
            description="DRIQN with a soft (Polyak) target update, tau 0.005 at every gradient step",
        ),
        # observation history (issue 34): the last 4 observations, one shared per-frame encoder
        MethodSpec("DQN-k4", "dqn", ("greedy",), description="DQN on the last 4 observations", frame_stack=4),
        MethodSpec("IQN-k4", "iqn", STRATEGIES, description="IQN on the last 4 observations", frame_stack=4),
        MethodSpec("DRIQN-k4", "driqn", STRATEGIES, description="DRIQN on the last 4 observations", frame_stack=4),
        MethodSpec(
            "IQN-soft-k4",
            "iqn",
            ("greedy",),
            algo_kwargs={"tau": 0.005, "target_update_interval": 4},
            description="IQN-soft on the last 4 observations",
            frame_stack=4,
        ),
    )
}


def frame_stack_variant(name: str, frame_stack: int) -> str:
    """The method that is ``name`` on ``frame_stack`` observations (``sb3-driqn reproduce --frame-stack``): ``name``
    itself for one frame or a planner, else the registered ``<name>-k<frame_stack>``.

    :raises ValueError: no such method is registered
    """
    method = get_method(name)
    if frame_stack == method.frame_stack or not method.trained:
        return name
    variant = METHODS.get(f"{name}-k{frame_stack}")
    if variant is None or variant.frame_stack != frame_stack or method.frame_stack != 1:
        with_history = [spec.name for spec in METHODS.values() if spec.frame_stack > 1]
        raise ValueError(
            f"frame_stack={frame_stack}: method {name!r} has no registered {frame_stack}-frame variant "
            f"({name}-k{frame_stack}); the methods with a history are {with_history} (add a MethodSpec with "
            "frame_stack to sb3_driqn.experiments.presets.METHODS)"
        )
    return variant.name


@dataclass(frozen=True)
class TableSpec:
    """One of the paper's tables: which runs it needs and how it is laid out.

    :param number: 1, 2 or 3
    :param title: the paper's caption, shortened
    :param settings: the noise settings, one column group each (Table 1: three levels)
    :param rows: ``(method, strategy)`` pairs in the paper's order (``strategy`` is ``None`` for planners), the
        paper's rows and then ours (:attr:`paper_rows`)
    :param columns: the metrics shown
    :param paper_key: the table's key in ``paper_results.json`` (``""``: no paper counterpart)
    :param key: the name of a study's table (:data:`STUDIES`), ``None`` for the paper's tables
    :param extra_rows: how many of the last ``rows`` the paper does not have (Table 2's adaptive rows)
    :param final_suite: ``(n_scenarios, seed)`` of a study's own grid for the final models, which then replaces the
        held-out suite of the preset (the stability screen chooses among its arms, so it must never see the
        held-out suite); ``None``: the preset's held-out suite
    :param frame_stack: the observation history of its learned rows (:meth:`with_frame_stack`; 1: as defined)
    """

    number: int
    title: str
    settings: tuple[NoiseSetting, ...]
    rows: tuple[tuple[str, str | None], ...]
    columns: tuple[str, ...]
    paper_key: str
    key: str | None = None
    extra_rows: int = 0
    final_suite: tuple[int, int] | None = None
    frame_stack: int = 1

    @property
    def stem(self) -> str:
        """The file name of the rendered table, without suffix: ``table1``, or the study's key (``-k<frames>`` for
        :meth:`with_frame_stack`)."""
        stem = f"table{self.number}" if self.key is None else self.key
        return stem if self.frame_stack == 1 else f"{stem}-k{self.frame_stack}"

    @property
    def caption_name(self) -> str:
        """How a caption names the table: ``Table 1``, or ``Study dro-rare-hard``."""
        name = f"Table {self.number}" if self.key is None else f"Study {self.key}"
        return name if self.frame_stack == 1 else f"{name} ({self.frame_stack} frames)"

    def with_frame_stack(self, frame_stack: int) -> TableSpec:
        """The same table with its learned methods on ``frame_stack`` observations (their registered variants,
        :func:`frame_stack_variant`); the planners stay. ``frame_stack=1``: the table itself."""
        if frame_stack == 1:
            return self
        rows = tuple((frame_stack_variant(method, frame_stack), strategy) for method, strategy in self.rows)
        return replace(self, rows=rows, frame_stack=frame_stack)

    @property
    def methods(self) -> tuple[str, ...]:
        """The distinct methods of the rows, in order."""
        return tuple(dict.fromkeys(method for method, _ in self.rows))

    def strategies_of(self, method: str) -> tuple[str | None, ...]:
        return tuple(strategy for name, strategy in self.rows if name == method)

    @property
    def paper_rows(self) -> tuple[tuple[str, str | None], ...]:
        """The rows the paper's table has (all of :attr:`rows` but the :attr:`extra_rows`)."""
        return self.rows[: len(self.rows) - self.extra_rows]

    def row_label(self, method: str, strategy: str | None) -> str:
        """The row's name in our tables: ``"IQN-greedy"``, or the method alone for a planner and in a table of one
        strategy (``"DRIQN"`` in a greedy-only table)."""
        return _row_label(self.rows, method, strategy)

    def paper_label(self, method: str, strategy: str | None) -> str | None:
        """The row's key in ``paper_results.json`` (``"DQN"`` in Table 2, whose rows are all greedy); ``None`` for a
        row the paper does not have."""
        if (method, strategy) not in self.paper_rows:
            return None
        return _row_label(self.paper_rows, method, strategy)

    def with_levels(self, levels: Sequence[float]) -> TableSpec:
        """The same table restricted or extended to other noise levels (same conditions)."""
        conditions = self.settings[0].conditions
        return replace(self, settings=tuple(NoiseSetting(conditions, level) for level in levels))


def _row_label(rows: Sequence[tuple[str, str | None]], method: str, strategy: str | None) -> str:
    if strategy is None or len({s for _, s in rows if s is not None}) == 1:
        return method
    return f"{method}-{strategy}"


def _main_settings(levels: Iterable[float]) -> tuple[NoiseSetting, ...]:
    return tuple(NoiseSetting(MAIN_CONDITIONS, level) for level in levels)


#: The paper's three tables (contents checked against ``reference/paper_results.json``).
TABLES: dict[int, TableSpec] = {
    1: TableSpec(
        1,
        "Overall performance by noise level (gaussian + poisson)",
        _main_settings((0.6, 0.4, 0.2)),
        (
            ("APF", None),
            ("BA", None),
            ("DQN", "greedy"),
            ("IQN", "greedy"),
            ("IQN", "adaptive"),
            ("DRIQN", "greedy"),
            ("DRIQN", "adaptive"),
        ),
        ("SR", "CR", "TR", "FCR", "AT", "AE"),
        "table1_overall_by_noise_level",
    ),
    2: TableSpec(
        2,
        "Multi-noise robustness: four noise types at level 0.5 (the paper's rows are greedy; the adaptive rows are ours)",
        (NoiseSetting(FOUR_CONDITIONS, 0.5),),
        (
            ("APF", None),
            ("BA", None),
            ("DQN", "greedy"),
            ("IQN", "greedy"),
            ("DRIQN", "greedy"),
            ("IQN", "adaptive"),
            ("DRIQN", "adaptive"),
        ),
        ("SR", "CR", "TR", "FCR", "AT", "AE"),
        "table2_four_noise_types_greedy",
        extra_rows=2,
    ),
    3: TableSpec(
        3,
        "Gradient substitution: output layer (DRIQN) vs whole network (DRIQN-W), gaussian + poisson at 0.6",
        _main_settings((0.6,)),
        (("DRIQN", "greedy"), ("DRIQN", "adaptive"), ("DRIQN-W", "greedy"), ("DRIQN-W", "adaptive")),
        ("SR", "CR", "AT"),
        "table3_gradient_substitution_noise_0.6",
    ),
}


#: Setting 2 of the DRO study (issue 16): a common condition that leaves the sonar useful (gaussian 0.6 on real
#: returns only, 85% of the episodes) and a rare, much harsher one (additive poisson at 5 on every value, empty beams
#: included: phantom returns, 15%); the numbers are those of the registered ``usv_nav/MarineNavNoisy-RareHard-v0``,
#: chosen by ``benchmarks/bench_dro_setting_pilot.py`` (``benchmarks/results/dro_setting_pilot.json``).
RARE_HARD_ENV_ID = "usv_nav/MarineNavNoisy-RareHard-v0"
RARE_HARD = NoiseSetting(
    tuple(NOISY_ENV_PRESETS[RARE_HARD_ENV_ID]["noise"]),
    tuple(NOISY_ENV_PRESETS[RARE_HARD_ENV_ID]["level"]),
    weights=tuple(NOISY_ENV_PRESETS[RARE_HARD_ENV_ID]["weights"]),
    corrupt_empty_beams=tuple(NOISY_ENV_PRESETS[RARE_HARD_ENV_ID]["corrupt_empty_beams"]),
    tag="rare-hard",
)
#: The arms of the DRO study: IQN, DRIQN at its defaults, DRIQN with qp_eta='auto', and the QP-only control.
DRO_STUDY_METHODS = ("IQN", "DRIQN", "DRIQN-auto", "DRIQN-QP-only")
#: Setting 2's arms: the four above and IQN with group-balanced batches, which separates the QP from the balanced
#: sampling every DRIQN-family arm does (amendment 1 of its pre-registration, made before its first run).
RARE_HARD_STUDY_METHODS = (*DRO_STUDY_METHODS, "IQN-balanced")


#: The arms of the label-free study: IQN and DRIQN of Table 2's setting (the same runs) and DRIQN-inferred.
INFERRED_GROUPS_STUDY_METHODS = ("IQN", "DRIQN", "DRIQN-inferred")

#: The arms of the perception study (issue 34): IQN on one frame (Table 1's IQN), IQN and DQN on the last 4 frames.
PERCEPTION_STUDY_METHODS = ("IQN", "IQN-k4", "DQN-k4")
#: The arm of the n_envs learning check (issue 37 item 1, ``results/n-envs-check/PREREGISTRATION.md``), run with
#: ``--n-envs 4`` (and 1) and ``--methods``: IQN-soft if the stability confirmation adopts it, else IQN.
N_ENVS_CHECK_METHODS = ("IQN", "IQN-soft")
#: The same arms on the stable settings (the soft target update), which the perception study's registration
#: (``results/perception-study/PREREGISTRATION.md``) runs if the stability confirmation adopts them.
PERCEPTION_STABLE_STUDY_METHODS = ("IQN-soft", "IQN-soft-k4", "DQN-k4")

#: The new arms of the stability screen (issue 33; its control is Table 1's IQN at 0.4, reused, not a unit here).
STABILITY_SCREEN_METHODS = ("IQN-double", "IQN-even", "IQN-AL", "IQN-soft")
#: The screen's own grid: 100 scenarios from a seed that no other suite uses, each under both conditions.
STABILITY_SCREEN_SUITE = (100, STABILITY_SCREEN_SUITE_SEED)
#: The arms of the stability confirmation (issue 33, ``results/stability-confirm/PREREGISTRATION.md``): the screen's
#: choice on IQN and on DRIQN, and DQN as the packaged reference that does not fall.
STABILITY_CONFIRM_METHODS = ("IQN-soft", "DRIQN-soft", "DQN")

#: The candidate settings of the DRO setting pilot (issue 35 item 1, ``results/dro-study-3/PILOT.md``), C1 to C4 in
#: this order: gaussian 0.6 (Table 1's condition and level) beside a condition that a 4-frame history cannot average
#: away, so that one group may stay harder for an agent trained on the mixture. C1: a dark sonar sector of
#: round(0.4 * 11) = 4 of the 11 beams for a whole episode; C2: saturated 3-beam bursts in half of the steps (mean
#: length 8); C3: 3-beam occlusions that start with probability 0.2 per free step and last 10 steps; C4: a rare sensor
#: failure (a dark sector of 7 beams in 15% of the episodes). Equal weights but for C4.
DRO_PILOT_SETTINGS = (
    NoiseSetting(("gaussian", "dead_sector"), (0.6, 0.4), tag="gauss0.6+dead0.4"),
    NoiseSetting(("gaussian", "salt_and_pepper_burst"), (0.6, 0.5), tag="gauss0.6+burst0.5"),
    NoiseSetting(("gaussian", "persistent_occlusion"), (0.6, 0.2), tag="gauss0.6+pocc0.2"),
    NoiseSetting(("gaussian", "dead_sector"), 0.6, weights=(0.85, 0.15), tag="gauss0.6+rare-dead0.6"),
)
#: The learners the pilot may run (one, with ``reproduce --methods``): the one the stability confirmation and the
#: perception study adopt, IQN-soft-k4 if both adopt their change, else IQN-k4, IQN-soft or IQN.
DRO_PILOT_METHODS = ("IQN-soft-k4", "IQN-k4", "IQN-soft", "IQN")
#: The pilot's own grid: 100 scenarios from a seed that no other suite uses, each under both conditions of a setting.
DRO_PILOT_SUITE = (100, DRO_PILOT_SUITE_SEED)


def _study(
    key: str,
    title: str,
    setting: NoiseSetting | tuple[NoiseSetting, ...],
    methods: tuple[str, ...] = DRO_STUDY_METHODS,
    final_suite: tuple[int, int] | None = None,
) -> TableSpec:
    """A study's table: its arms' rows on one noise setting, or on several (one page per level, as Table 1's)."""
    rows = tuple((method, strategy) for method in methods for strategy in METHODS[method].strategies)
    settings = setting if isinstance(setting, tuple) else (setting,)
    return TableSpec(0, title, settings, rows, TABLES[1].columns, "", key=key, final_suite=final_suite)


#: The studies beyond the paper, by name: ``sb3-driqn reproduce --study <name>`` runs their arms on their setting.
#: Their units are those of the paper's tables for the same method and setting (setting 1's IQN and DRIQN runs are
#: those of Table 1 at 0.6).
STUDIES: dict[str, TableSpec] = {
    spec.key: spec
    for spec in (
        _study(
            "dro-gp0.6",
            "DRO study, setting 1: gaussian + poisson at 0.6 (equally frequent, equally hard)",
            NoiseSetting(MAIN_CONDITIONS, 0.6),
        ),
        _study(
            "dro-rare-hard",
            f"DRO study, setting 2: one rare, hard condition ({RARE_HARD.label})",
            RARE_HARD,
            RARE_HARD_STUDY_METHODS,
        ),
        _study(
            "inferred-groups",
            "Label-free groups: DRIQN with the simulator's labels and with inferred groups, four noise types at 0.5",
            NoiseSetting(FOUR_CONDITIONS, 0.5),
            INFERRED_GROUPS_STUDY_METHODS,
        ),
        _study(
            "stability-screen",
            "Stability screen: IQN with one change per arm, gaussian + poisson at 0.4, on the screening grid",
            NoiseSetting(MAIN_CONDITIONS, 0.4),
            STABILITY_SCREEN_METHODS,
            final_suite=STABILITY_SCREEN_SUITE,
        ),
        _study(
            "stability-confirm",
            "Stability confirmation: the soft target update on IQN and DRIQN, DQN beside, gaussian + poisson at 0.6 "
            "and 0.4, on the held-out grid",
            (NoiseSetting(MAIN_CONDITIONS, 0.6), NoiseSetting(MAIN_CONDITIONS, 0.4)),
            STABILITY_CONFIRM_METHODS,
        ),
        _study(
            "perception-gp0.6",
            "Perception study: one frame against the last 4, gaussian + poisson at 0.6, on the held-out grid",
            NoiseSetting(MAIN_CONDITIONS, 0.6),
            PERCEPTION_STUDY_METHODS,
        ),
        _study(
            "perception-four0.5",
            "Perception study: one frame against the last 4, four noise types at 0.5, on the held-out grid",
            NoiseSetting(FOUR_CONDITIONS, 0.5),
            PERCEPTION_STUDY_METHODS,
        ),
        _study(
            "n-envs-gp0.6",
            "Learning check of n_envs: IQN (stable or paper settings) on 1 and on 4 environments, gaussian + poisson "
            "at 0.6, on the held-out grid",
            NoiseSetting(MAIN_CONDITIONS, 0.6),
            N_ENVS_CHECK_METHODS,
        ),
        _study(
            "perception-stable-gp0.6",
            "Perception study on the stable settings: one frame against the last 4, gaussian + poisson at 0.6, on the "
            "held-out grid",
            NoiseSetting(MAIN_CONDITIONS, 0.6),
            PERCEPTION_STABLE_STUDY_METHODS,
        ),
        _study(
            "perception-stable-four0.5",
            "Perception study on the stable settings: one frame against the last 4, four noise types at 0.5, on the "
            "held-out grid",
            NoiseSetting(FOUR_CONDITIONS, 0.5),
            PERCEPTION_STABLE_STUDY_METHODS,
        ),
        _study(
            "dro-pilot",
            "DRO setting pilot: one learner on four candidate noise mixtures (gaussian 0.6 beside noise a 4-frame "
            "history cannot average away), on the pilot's grid",
            DRO_PILOT_SETTINGS,
            DRO_PILOT_METHODS,
            final_suite=DRO_PILOT_SUITE,
        ),
    )
}


@dataclass(frozen=True)
class ProtocolPreset:
    """Training and evaluation protocol shared by every run of a reproduction.

    :param name: ``"paper"`` or ``"quick"`` (or your own)
    :param total_timesteps: training steps per run
    :param n_seeds: number of training seeds (``first_seed .. first_seed + n_seeds - 1``)
    :param eval_freq: evaluate every this many training steps
    :param n_eval_scenarios: size of the fixed evaluation suite
    :param eval_suite_seed: seed the suite's scenarios (and their noise) are drawn from
    :param n_heldout_scenarios: if > 0, each final model is also evaluated on a held-out suite of this size
        (drawn from ``heldout_suite_seed``, which neither training nor the periodic evaluations use)
    :param heldout_suite_seed: seed of the held-out suite and its noise
    :param hyperparam_overrides: per algorithm (``"dqn"``, ``"iqn"``, ``"driqn"``), values replacing those of
        the packaged hyperparameter files (e.g. a shorter warm-up for short runs); empty for the paper preset
    :param description: one line for listings
    :param first_seed: the first training seed (a confirmatory study takes seeds no earlier run used)
    """

    name: str
    total_timesteps: int
    n_seeds: int
    eval_freq: int
    n_eval_scenarios: int = 15
    eval_suite_seed: int = 20_240_601
    n_heldout_scenarios: int = 0
    heldout_suite_seed: int = 90_210_357
    hyperparam_overrides: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    description: str = ""
    first_seed: int = 0

    def __post_init__(self) -> None:
        for argument in ("total_timesteps", "n_seeds", "eval_freq", "n_eval_scenarios"):
            value = getattr(self, argument)
            if int(value) != value or value < 1:
                raise ValueError(f"{argument}={value!r} must be a positive integer (preset {self.name!r})")
        if isinstance(self.first_seed, bool) or int(self.first_seed) != self.first_seed or self.first_seed < 0:
            raise ValueError(f"first_seed={self.first_seed!r} must be a non-negative integer")
        if int(self.n_heldout_scenarios) != self.n_heldout_scenarios or self.n_heldout_scenarios < 0:
            raise ValueError(f"n_heldout_scenarios={self.n_heldout_scenarios!r} must be a non-negative integer")
        if self.heldout_suite_seed == self.eval_suite_seed:
            raise ValueError(f"heldout_suite_seed={self.heldout_suite_seed!r} must differ from eval_suite_seed")

    @property
    def seeds(self) -> tuple[int, ...]:
        return tuple(range(int(self.first_seed), int(self.first_seed) + self.n_seeds))

    def with_overrides(
        self,
        *,
        n_seeds: int | None = None,
        total_timesteps: int | None = None,
        eval_freq: int | None = None,
        n_eval_scenarios: int | None = None,
        n_heldout_scenarios: int | None = None,
        heldout_suite_seed: int | None = None,
        first_seed: int | None = None,
    ) -> ProtocolPreset:
        """A copy with some fields replaced (``None`` keeps the preset's value)."""
        changes = {
            key: value
            for key, value in {
                "n_seeds": n_seeds,
                "total_timesteps": total_timesteps,
                "eval_freq": eval_freq,
                "n_eval_scenarios": n_eval_scenarios,
                "n_heldout_scenarios": n_heldout_scenarios,
                "heldout_suite_seed": heldout_suite_seed,
                "first_seed": first_seed,
            }.items()
            if value is not None
        }
        return replace(self, **changes)


# Short runs keep the paper's hyperparameters except the ones expressed in absolute steps, which would otherwise
# exceed the whole budget (learning starts 10,000; hard target update every 10,000; a 1e6 buffer).
_SHORT_RUN_OVERRIDES = {"learning_starts": 1_000, "target_update_interval": 1_000, "buffer_size": 100_000}

#: The protocols. ``paper``: METHOD section 6. ``quick``: the same grid and evaluation suite in minutes.
PRESETS: dict[str, ProtocolPreset] = {
    "paper": ProtocolPreset(
        "paper",
        total_timesteps=1_500_000,
        n_seeds=9,
        eval_freq=10_000,
        description="the paper's protocol: 1.5e6 steps, 9 seeds, evaluation every 10,000 steps on 15 scenarios",
    ),
    "quick": ProtocolPreset(
        "quick",
        total_timesteps=30_000,
        n_seeds=2,
        eval_freq=10_000,
        hyperparam_overrides={algo: dict(_SHORT_RUN_OVERRIDES) for algo in ("dqn", "iqn", "driqn")},
        description="the paper's grid in minutes: 30,000 steps, 2 seeds, same 15-scenario evaluation suite",
    ),
}


def get_preset(name: str) -> ProtocolPreset:
    """The preset of that name; ``ValueError`` listing the known ones otherwise."""
    if name not in PRESETS:
        raise ValueError(f"preset={name!r} is not a known preset; choose one of {sorted(PRESETS)}")
    return PRESETS[name]


def get_table(number: int | str) -> TableSpec:
    """Table 1, 2 or 3, or a study of :data:`STUDIES` by name; ``ValueError`` otherwise."""
    if isinstance(number, str) and number in STUDIES:
        return STUDIES[number]
    try:
        key = int(number)
    except (TypeError, ValueError):
        key = -1
    if key not in TABLES:
        raise ValueError(
            f"table={number!r} is not one of the paper's tables; choose one of {sorted(TABLES)} "
            f"(or a study: {sorted(STUDIES)})"
        )
    return TABLES[key]


def get_method(name: str) -> MethodSpec:
    """The method of that table name (``"DRIQN-W"``); ``ValueError`` listing the known ones otherwise."""
    if name not in METHODS:
        raise ValueError(f"method={name!r} is not a known method; choose one of {list(METHODS)}")
    return METHODS[name]


def run_id(method: str, setting: NoiseSetting, seed: int) -> str:
    """The run's directory relative to the sweep's output directory: ``<method>/<setting>/seed_<seed>``."""
    return f"{method}/{setting.name}/seed_{seed}"


def _final_suite(spec: TableSpec, preset: ProtocolPreset) -> tuple[int, int]:
    """``(n_scenarios, seed)`` of the grid the final models of ``spec`` are evaluated on: the study's own grid if it
    has one, else the preset's held-out suite."""
    if spec.final_suite is None:
        return preset.n_heldout_scenarios, preset.heldout_suite_seed
    n_scenarios, seed = spec.final_suite
    if preset.n_heldout_scenarios not in (0, n_scenarios) or preset.heldout_suite_seed not in (
        DEFAULT_HELDOUT_SUITE_SEED,
        seed,
    ):
        raise ValueError(
            f"{spec.caption_name} evaluates its final models on its own grid ({n_scenarios} scenarios from seed {seed}), "
            f"not on a held-out suite of {preset.n_heldout_scenarios} from seed {preset.heldout_suite_seed}; "
            "drop the held-out suite arguments"
        )
    return n_scenarios, seed


def build_units(
    tables: Iterable[int | str | TableSpec],
    preset: ProtocolPreset,
    *,
    methods: Iterable[str] | None = None,
    levels: Sequence[float] | None = None,
    frame_stack: int = 1,
    n_envs: int = 1,
) -> list[SweepUnit]:
    """The run units the given tables need under ``preset``, without duplicates.

    Each unit's config holds everything the run needs and nothing else (so that changing the budget of a
    reproduction is detected as a different run, see :mod:`sb3_driqn.experiments.sweep`): the method, its
    algorithm and extra arguments, the noise setting, the seed, the training budget, the evaluation protocol,
    the strategies to evaluate, and the preset's hyperparameter overrides for that algorithm.

    :param tables: table numbers, study names (:data:`STUDIES`) or specs
    :param preset: the protocol
    :param methods: keep only these methods (default: all of the tables')
    :param levels: replace the noise levels of the tables' settings (Table 1 and 3; Table 2 keeps 0.5 unless
        given explicitly); not for a study, whose setting is part of its definition
    :param frame_stack: the learned methods on this many observations (their registered variants,
        :meth:`TableSpec.with_frame_stack`; ``methods`` may name them or their one-frame originals); a unit of a
        method with a history has ``frame_stack`` in its config, one of one frame has none (as always)
    :param n_envs: training environments stepped side by side in each learned method's run (the same learning per
        environment step, see :func:`~sb3_driqn.experiments.training.train_and_evaluate`); more than 1 puts
        ``n_envs`` into the units' config (a different run from one of one environment), 1 puts nothing (as always)
    """
    n_envs = check_n_envs(n_envs)
    specs = [table if isinstance(table, TableSpec) else get_table(table) for table in tables]
    if not specs:
        raise ValueError("tables must name at least one table (1, 2 or 3)")
    specs = [spec.with_frame_stack(frame_stack) for spec in specs]
    wanted = None if methods is None else set(methods)
    if wanted is not None:
        for name in wanted:
            get_method(name)
        if frame_stack != 1:
            wanted = {name if get_method(name).frame_stack > 1 else frame_stack_variant(name, frame_stack) for name in wanted}
    if levels is not None:
        studies = [spec.key for spec in specs if spec.key is not None]
        if studies:
            raise ValueError(f"levels={list(levels)!r} cannot change the setting of a study ({studies}); drop levels")
        specs = [spec.with_levels(levels) for spec in specs]

    units: dict[str, SweepUnit] = {}
    for spec in specs:
        n_heldout, heldout_seed = _final_suite(spec, preset)
        for setting in spec.settings:
            methods_here = [get_method(name) for name in spec.methods if wanted is None or name in wanted]
            # seed-major (every method's seed 0, then every method's seed 1, ...): a sweep cut short leaves
            # complete pairs of seeds to compare rather than whole methods missing
            pairs = [
                (method, seed if method.trained else 0)
                for seed in preset.seeds
                for method in methods_here
                if method.trained or seed == preset.seeds[0]
            ]
            for method, seed in pairs:
                identifier = run_id(method.name, setting, seed)
                history = {"frame_stack": method.frame_stack} if method.frame_stack > 1 else {}
                if n_envs > 1 and method.trained:
                    history["n_envs"] = n_envs
                units[identifier] = SweepUnit(
                    identifier,
                    {
                        **history,
                        "method": method.name,
                        "algo": method.algo,
                        "algo_kwargs": dict(method.algo_kwargs),
                        "setting": setting.to_json(),
                        "seed": seed,
                        "trained": method.trained,
                        "total_timesteps": preset.total_timesteps if method.trained else 0,
                        "eval_freq": preset.eval_freq,
                        "n_eval_scenarios": preset.n_eval_scenarios,
                        "eval_suite_seed": preset.eval_suite_seed,
                        "n_heldout_scenarios": n_heldout,
                        "heldout_suite_seed": heldout_seed,
                        # every strategy the method has, so that any table can reuse the run
                        "strategies": list(method.strategies),
                        "hyperparam_overrides": dict(preset.hyperparam_overrides.get(method.algo, {})),
                    },
                )
    return list(units.values())
