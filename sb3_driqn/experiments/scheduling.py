"""Which run of a sweep to start first: a cost model per method from measured wall times, and longest-first order.

With several workers, a sweep ends when its last run ends. Started in the tables' order (seed-major), a long run
that comes last keeps one worker busy while the others idle; started longest first (the LPT rule), the short runs
fill the gaps at the end. :class:`CostModel` predicts a unit's wall time from the finished runs' ``status.json``
(every attempt's time, :func:`~sb3_driqn.experiments.sweep.total_elapsed`) and ``unit.json``: seconds per training
step per method and number of noise groups, falling back to the method, then the algorithm, then a default; a
planner's run (no training) costs its measured evaluation time.

The package ships the model measured on the committed results (``sb3_driqn/data/run_costs.json``, rebuilt with
``python -m sb3_driqn.experiments.scheduling results``); :func:`~sb3_driqn.experiments.reproduce.reproduce` adds the
runs already finished in its own output directory, so a sweep resumed on another machine learns that machine's
times. Only the order depends on the model: what a run computes never does.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from sb3_driqn.common.io import atomic_write_json
from sb3_driqn.experiments.sweep import SweepUnit, read_status_file, read_unit_file, total_elapsed

__all__ = [
    "ORDERS",
    "CostModel",
    "longest_first",
    "order_units",
    "packaged_cost_model",
    "simulated_makespan",
    "start_order",
    "sweep_cost_model",
]

#: The orders a sweep can start its units in.
ORDERS = ("longest-first", "seed-major")
#: The packaged cost model (measured on the committed results; see :func:`main`).
COST_FILE = "run_costs.json"
#: Seconds per training step when nothing is known of a method or its algorithm (IQN on the navigation task here).
DEFAULT_SECONDS_PER_STEP = 2.5e-3
#: Relative cost of the algorithms when only the algorithm is unknown to the model (IQN = 1; from Table 1).
ALGORITHM_WEIGHTS = {"dqn": 0.6, "iqn": 1.0, "driqn": 1.6}
#: Seconds of a planner's run (evaluation only) when none was measured.
DEFAULT_PLANNER_SECONDS = 60.0


def _groups(config: Mapping[str, Any]) -> int | None:
    setting = config.get("setting")
    conditions = setting.get("conditions") if isinstance(setting, Mapping) else None
    return len(conditions) if isinstance(conditions, list) else None


def _keys(config: Mapping[str, Any]) -> list[str]:
    """The model's keys for a unit, most specific first."""
    method, algo, groups = config.get("method"), config.get("algo"), _groups(config)
    keys = []
    if method is not None and groups is not None:
        keys.append(f"method={method},groups={groups}")
    if method is not None:
        keys.append(f"method={method}")
    if algo is not None:
        keys.append(f"algo={algo}")
    return keys


@dataclass(frozen=True)
class CostModel:
    """Predicted wall time of sweep units.

    :param seconds_per_step: key -> median seconds per training step of the finished runs with that key
        (``method=IQN,groups=2``, ``method=IQN``, ``algo=iqn``)
    :param planner_seconds: key -> median seconds of an untrained method's run (``method=APF``)
    :param runs: key -> how many runs the median is of
    """

    seconds_per_step: Mapping[str, float] = field(default_factory=dict)
    planner_seconds: Mapping[str, float] = field(default_factory=dict)
    runs: Mapping[str, int] = field(default_factory=dict)

    def predict(self, unit: SweepUnit) -> float:
        """The unit's predicted wall time in seconds."""
        config = unit.config
        keys = _keys(config)
        steps = config.get("total_timesteps") or 0
        if not config.get("trained", True) or not steps:
            found = [self.planner_seconds[key] for key in keys if key in self.planner_seconds]
            return found[0] if found else DEFAULT_PLANNER_SECONDS
        found = [self.seconds_per_step[key] for key in keys if key in self.seconds_per_step]
        if found:
            return found[0] * steps
        weight = ALGORITHM_WEIGHTS.get(str(config.get("algo")), 1.0)
        return weight * DEFAULT_SECONDS_PER_STEP * steps

    @classmethod
    def from_runs(cls, run_dirs: Iterable[str | os.PathLike]) -> CostModel:
        """The model of these finished run directories (others, and runs whose total time is unknown, are left out;
        a run copied into several results directories counts once)."""
        samples: dict[str, list[float]] = {}
        planners: dict[str, list[float]] = {}
        seen: set[tuple[str, float]] = set()
        for run_dir in run_dirs:
            try:
                status = read_status_file(run_dir)
                unit = read_unit_file(run_dir)
            except (OSError, ValueError):
                continue
            if not status or status.get("state") != "done":
                continue
            elapsed = total_elapsed(status)
            identity = (str(unit.get("run_id")), float(status.get("started", math.nan)))
            if elapsed is None or identity in seen:
                continue
            seen.add(identity)
            config = unit.get("config", {})
            steps = config.get("total_timesteps") or 0
            target, value = (samples, elapsed / steps) if config.get("trained", True) and steps else (planners, elapsed)
            for key in _keys(config):
                target.setdefault(key, []).append(value)
        return cls(
            {key: float(np.median(values)) for key, values in samples.items()},
            {key: float(np.median(values)) for key, values in planners.items()},
            {key: len(values) for key, values in (*samples.items(), *planners.items())},
        )

    @classmethod
    def from_results(cls, root: str | os.PathLike) -> CostModel:
        """The model of every finished run under ``root`` (any depth: each directory with a ``status.json``)."""
        return cls.from_runs(path.parent for path in sorted(Path(root).rglob("status.json")))

    def updated(self, other: CostModel) -> CostModel:
        """This model with ``other``'s measurements taking precedence where it has them."""
        return CostModel(
            {**self.seconds_per_step, **other.seconds_per_step},
            {**self.planner_seconds, **other.planner_seconds},
            {**self.runs, **other.runs},
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "seconds_per_step": dict(sorted(self.seconds_per_step.items())),
            "planner_seconds": dict(sorted(self.planner_seconds.items())),
            "runs": dict(sorted(self.runs.items())),
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> CostModel:
        return cls(dict(data.get("seconds_per_step", {})), dict(data.get("planner_seconds", {})), dict(data.get("runs", {})))


def packaged_cost_model() -> CostModel:
    """The cost model shipped with the package (an empty model, so defaults, if the file is missing or damaged)."""
    try:
        data = json.loads(resources.files("sb3_driqn").joinpath("data", COST_FILE).read_text())
        return CostModel.from_json(data)
    except (OSError, ValueError, AttributeError):
        return CostModel()


def longest_first(units: Sequence[SweepUnit], model: CostModel) -> list[SweepUnit]:
    """``units`` by predicted wall time, longest first (ties keep their order)."""
    return sorted(units, key=lambda unit: -model.predict(unit))


def simulated_makespan(costs: Sequence[float], workers: int) -> float:
    """The wall time of running jobs of these ``costs`` in this order on ``workers`` workers, each job going to the
    first worker free (what a process pool does)."""
    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers={workers!r} must be a positive integer")
    free = [0.0] * int(workers)
    for cost in costs:
        index = int(np.argmin(free))
        free[index] += float(cost)
    return max(free)


def order_units(units: Sequence[SweepUnit], order: str, model: CostModel | None = None) -> list[SweepUnit]:
    """``units`` in the start order ``order`` (:data:`ORDERS`): ``"seed-major"`` keeps them as built (every method's
    seed 0, then seed 1, ...: a sweep cut short leaves complete seeds); ``"longest-first"`` sorts them by
    ``model`` (default: the packaged one), which shortens a parallel sweep."""
    if order not in ORDERS:
        raise ValueError(f"order={order!r} is not one of {ORDERS}")
    if order == "seed-major":
        return list(units)
    return longest_first(units, model if model is not None else packaged_cost_model())


def start_order(
    units: Sequence[SweepUnit], output_dir: str | os.PathLike, order: str | None, *, parallel: bool
) -> list[SweepUnit]:
    """The units in the order a sweep into ``output_dir`` starts them (``order=None``: longest first when ``parallel``,
    else seed-major; see :func:`~sb3_driqn.experiments.reproduce.reproduce`), longest first by the packaged cost
    model updated with the runs already finished in ``output_dir / "runs"``."""
    if order is None:
        order = "longest-first" if parallel else "seed-major"
    if order == "seed-major":
        return order_units(units, order)
    return order_units(units, order, sweep_cost_model(output_dir))


def sweep_cost_model(output_dir: str | os.PathLike) -> CostModel:
    """The packaged cost model, with the times of the runs already finished in ``output_dir / "runs"`` first."""
    runs = Path(output_dir) / "runs"
    model = packaged_cost_model()
    return model.updated(CostModel.from_results(runs)) if runs.is_dir() else model


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="rebuild the packaged cost model from the finished runs under a directory")
    parser.add_argument("results", type=Path, help="directory holding the runs (e.g. results)")
    parser.add_argument(
        "--output", type=Path, default=Path(__file__).parents[1] / "data" / COST_FILE, help="the model file to write"
    )
    args = parser.parse_args(argv)
    if not args.results.is_dir():
        print(f"error: {args.results} is not a directory", file=sys.stderr)
        return 2
    model = CostModel.from_results(args.results)
    atomic_write_json(args.output, model.to_json())
    print(f"{args.output}: {sum(model.runs.get(key, 0) for key in model.runs if key.startswith('algo='))} runs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
