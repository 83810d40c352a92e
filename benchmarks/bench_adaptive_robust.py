"""The noise-robust adaptive strategy ("adaptive_robust") against the paper's rule ("adaptive") and greedy.

Two measurements, both written to one JSON file that is rewritten (atomically) after every finished unit, so that
re-running the same command resumes where it stopped:

1. ``eta``: the CVaR level along APF rollouts of the paper preset (the planner acts on clean observations; the
   noise changes what the agent sees, not the dynamics, so one rollout serves every condition), for the clean
   observation and the same observation under gaussian and poisson noise at ``--level``, with the paper's rule
   (:func:`~sb3_driqn.common.risk.adaptive_cvar`) and the robust rule
   (:func:`~sb3_driqn.common.risk.robust_adaptive_cvar`). ``abs_error_vs_clean`` is the mean of
   ``|eta(noisy) - eta_paper(clean)|``: how far a rule under noise is from what the paper's rule would say without
   noise; ``near`` restricts it to steps with an obstacle within 5 m (paper's clean eta < 0.5).
2. ``sr``: success rate on the paired held-out protocol (``evaluate_navigation(..., noise_groups="all")``: each of
   the ``--heldout-scenarios`` scenarios of the held-out suite, seed 90_210_357, under every noise condition of the
   model's training environment) of greedy, adaptive and adaptive_robust, for the shipped IQN and DRIQN models and,
   with ``--seeds``, the final models of each ``--runs-dir`` (default: the IQN runs of Table 1 at 0.6). Per unit it
   keeps the per-episode successes, so the strategies are compared pair by pair (same scenario, same condition,
   same noise); per method and noise setting over its seeds (a method folder of a sweep at two levels gives two
   entries) it reports the mean SR and worst-condition SR, their Student-t intervals and the paired differences
   (sign-flip p-value). With ``--clean`` the shipped models
   are also evaluated on the same held-out scenarios with clean observations (label suffix ``@clean``), the control
   that says whether the robust rule costs anything where the paper's rule is not fooled.

The robust rule's constants (the robot radius 0.8 m and the two-adjacent-beam confirmation) come from the
environment's geometry and were chosen on the APF rollouts of part 1, never on the held-out suite.

Usage: ``nice -n 10 python benchmarks/bench_adaptive_robust.py [--episodes 30] [--level 0.6]
[--heldout-scenarios 100] [--models iqn driqn] [--clean] [--seeds]
[--runs-dir results/table1-level0.6-5e5/runs/IQN ...]
[--output benchmarks/results/adaptive_robust.json]``
"""

from __future__ import annotations

import argparse
import datetime
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

STRATEGIES = ("greedy", "adaptive", "adaptive_robust")
HELDOUT_SUITE_SEED = 90_210_357


def eta_along_apf_rollouts(episodes: int, level: float) -> dict[str, Any]:
    """Part 1: eta per step of APF rollouts, clean vs noisy observation, paper rule vs robust rule."""
    import usv_nav
    from usv_nav.noise import make_noise_condition
    from usv_nav.planners import make_planner

    from sb3_driqn.common.risk import adaptive_cvar, robust_adaptive_cvar

    conditions = ("gaussian", "poisson")
    env = usv_nav.MarineNavEnv()
    planner = make_planner("apf")
    noisy = {name: make_noise_condition(name, usv_nav.MarineNavEnv(), level=level) for name in conditions}
    for index, wrapper in enumerate(noisy.values()):
        wrapper.reset(seed=1000 + index)
    observations: dict[str, list[np.ndarray]] = {"clean": [], **{name: [] for name in conditions}}
    for episode in range(episodes):
        observation, _ = env.reset(seed=episode)
        done = False
        while not done:
            observations["clean"].append(observation)
            for name, wrapper in noisy.items():
                observations[name].append(wrapper.observation(observation))
            action, _ = planner.predict(observation)
            observation, _, terminated, truncated, _ = env.step(int(action))
            done = terminated or truncated
    batches = {name: np.asarray(values) for name, values in observations.items()}
    reference = adaptive_cvar(batches["clean"]).astype(np.float64)
    near = reference < 0.5

    def describe(eta: np.ndarray) -> dict[str, float]:
        eta = eta.astype(np.float64)
        error = np.abs(eta - reference)
        return {
            "mean": float(eta.mean()),
            "median": float(np.median(eta)),
            "share_eta_1": float(np.mean(eta >= 1.0)),
            "share_below_0.2": float(np.mean(eta < 0.2)),
            "abs_error_vs_clean": float(error.mean()),
            "abs_error_vs_clean_near": float(error[near].mean()) if near.any() else float("nan"),
            "bias_vs_clean_near": float((eta - reference)[near].mean()) if near.any() else float("nan"),
        }

    rules = {"adaptive": adaptive_cvar, "adaptive_robust": robust_adaptive_cvar}
    # the design choice of the robust rule, made on these rollouts: each of its three parts on or off
    variants = {}
    for along in (False, True):
        for floor in (0.0, 0.8):
            for run in (1, 2, 3):
                name = f"{'along' if along else 'norm'}_floor{floor}_run{run}"
                variants[name] = {key: describe(variant_eta(batch, along, floor, run)) for key, batch in batches.items()}
    for batch in batches.values():  # the shipped rule is the variant along / 0.8 m / 2 beams
        np.testing.assert_allclose(robust_adaptive_cvar(batch), variant_eta(batch, True, 0.8, 2), atol=1e-6)
    return {
        "what": "CVaR level eta per step, APF rollouts of the paper preset; observation clean or noisy",
        "level": level,
        "episodes": episodes,
        "steps": int(reference.size),
        "steps_near": int(near.sum()),
        "eta": {
            rule: {name: describe(function(batch)) for name, batch in batches.items()} for rule, function in rules.items()
        },
        "variants": variants,
    }


def variant_eta(batch: np.ndarray, along: bool, floor: float, run: int) -> np.ndarray:
    """eta of a variant of the robust rule: range = norm of the point or its component along the beam; ranges below
    ``floor`` ignored; a beam counts when it lies in a run of ``run`` adjacent beams that all have a range."""
    from sb3_driqn.common.risk import SONAR_ANGLE

    points = batch[:, 4:].astype(np.float64).reshape(len(batch), -1, 2)
    angles = np.linspace(-SONAR_ANGLE / 2, SONAR_ANGLE / 2, points.shape[1])
    if along:
        ranges = points[..., 0] * np.cos(angles) + points[..., 1] * np.sin(angles)
    else:
        ranges = np.linalg.norm(points, axis=-1)
    possible = (ranges >= floor) & (ranges > 0.0)
    counted = np.zeros_like(possible)
    for start in range(points.shape[1] - run + 1):
        window = possible[:, start : start + run].all(axis=1)
        counted[:, start : start + run] |= window[:, None]
    distance = np.where(counted, ranges, np.inf).min(axis=1)
    return np.minimum(1.0, distance / 10.0)


def evaluate_unit(model: Any, env_id: str, env_kwargs: dict, strategy: str, n_scenarios: int) -> dict[str, Any]:
    """Part 2, one unit: one model and strategy on the paired held-out grid; summary and per-episode successes."""
    import usv_nav

    from sb3_driqn.experiments.models import make_env_factory
    from sb3_driqn.navigation.evaluation import evaluate_navigation

    scenarios = usv_nav.make_eval_suite(n_scenarios, seed=HELDOUT_SUITE_SEED)
    start = time.perf_counter()
    evaluation = evaluate_navigation(
        model,
        scenarios,
        strategy=strategy,
        seed=HELDOUT_SUITE_SEED,
        n_envs=None,
        noise_groups="all",
        env_factory=make_env_factory(env_id, env_kwargs),
    )
    return {
        "summary": evaluation.summary,
        "episodes": [
            [str(episode.scenario_id), episode.noise_condition, int(episode.outcome == "success")]
            for episode in evaluation.episodes
        ],
        "wall_s": time.perf_counter() - start,
    }


def paired_episodes(first: dict[str, Any], second: dict[str, Any]) -> dict[str, Any]:
    """Per-episode paired comparison of two units of the same model (same scenario and condition)."""
    from sb3_driqn.experiments.stats import sign_flip_p_value

    a = {(s, c): v for s, c, v in first["episodes"]}
    b = {(s, c): v for s, c, v in second["episodes"]}
    keys = sorted(set(a) & set(b))
    differences = np.array([a[key] - b[key] for key in keys], dtype=np.float64)
    return {
        "n": len(keys),
        "mean": float(differences.mean()),
        "first_only": int(np.sum(differences > 0)),
        "second_only": int(np.sum(differences < 0)),
        "p_value": sign_flip_p_value(differences) if np.any(differences != 0) else 1.0,
    }


def summarise(units: dict[str, dict[str, Any]], seed_labels: dict[str, list[str]]) -> dict[str, Any]:
    """SR tables: per model and strategy, paired comparisons; per method over its seeds (``seed_labels``: method ->
    unit labels), mean, t interval, paired differences."""
    out: dict[str, Any] = {"per_model": {}, "over_seeds": {}}
    models = sorted({key.split("|")[0] for key in units})
    for model in models:
        row = {s: units[f"{model}|{s}"]["summary"] for s in STRATEGIES if f"{model}|{s}" in units}
        entry: dict[str, Any] = {s: {k: row[s].get(k) for k in ("SR", "CR", "TR", "SR_by_condition", "SR_worst")} for s in row}
        pairs = {}
        for first, second in (("adaptive_robust", "adaptive"), ("adaptive_robust", "greedy"), ("adaptive", "greedy")):
            if first in row and second in row:
                pairs[f"{first} - {second}"] = paired_episodes(units[f"{model}|{first}"], units[f"{model}|{second}"])
        entry["paired_episodes"] = pairs
        out["per_model"][model] = entry
    for method, labels in seed_labels.items():
        complete = [m for m in labels if all(f"{m}|{s}" in units for s in STRATEGIES)]
        if len(complete) >= 2:
            out["over_seeds"][method] = _over_seeds(units, complete)
    return out


def _over_seeds(units: dict[str, dict[str, Any]], complete: list[str]) -> dict[str, Any]:
    """One method at one noise setting over its seeds: per strategy the SR and the worst-condition SR per seed, their
    mean and Student-t interval; the paired differences of the strategies (``paired``: SR, ``paired_SR_worst``)."""
    from sb3_driqn.experiments.stats import paired_difference, t_interval

    over: dict[str, Any] = {"seeds": complete}
    pairs = (("adaptive_robust", "adaptive"), ("adaptive_robust", "greedy"), ("adaptive", "greedy"))
    for metric, key in (("SR", "paired"), ("SR_worst", "paired_SR_worst")):
        values_of = {s: {m: float(units[f"{m}|{s}"]["summary"][metric]) for m in complete} for s in STRATEGIES}
        over[metric] = {}
        for s in STRATEGIES:
            values = list(values_of[s].values())
            low, high = t_interval(values)
            over[metric][s] = {"per_seed": values_of[s], "mean": float(np.mean(values)), "t95": [low, high]}
        over[key] = {f"{a} - {b}": paired_difference(values_of[a], values_of[b]) for a, b in pairs}
    return over


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=30, help="APF episodes of part 1 (default 30)")
    parser.add_argument("--level", type=float, default=0.6, help="noise level of part 1 (default 0.6)")
    parser.add_argument("--heldout-scenarios", type=int, default=100, help="held-out scenarios (default 100)")
    parser.add_argument("--models", nargs="*", default=["iqn", "driqn"], help="shipped models (default iqn driqn)")
    parser.add_argument("--clean", action="store_true", help="also the shipped models on clean observations")
    parser.add_argument("--seeds", action="store_true", help="also the final models of each --runs-dir")
    parser.add_argument(
        "--runs-dir", type=Path, nargs="+", default=[Path("results/table1-level0.6-5e5/runs/IQN")], help="method folders"
    )
    parser.add_argument("--output", type=Path, default=Path("benchmarks/results/adaptive_robust.json"))
    args = parser.parse_args(argv)

    import json

    import torch as th

    from sb3_driqn.common.io import atomic_write_json

    th.set_num_threads(1)
    result: dict[str, Any] = json.loads(args.output.read_text()) if args.output.is_file() else {}
    if result.get("heldout_scenarios", args.heldout_scenarios) != args.heldout_scenarios:
        raise SystemExit(f"{args.output} holds a run with another --heldout-scenarios; use another --output")
    result.update(
        {
            "heldout_scenarios": args.heldout_scenarios,
            "heldout_suite_seed": HELDOUT_SUITE_SEED,
            "machine": platform.platform(),
            "python": sys.version.split()[0],
        }
    )
    units: dict[str, dict[str, Any]] = result.setdefault("units", {})

    def save() -> None:
        result["date"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        result["sr"] = summarise(units, seed_labels)
        atomic_write_json(args.output, result)

    seed_labels: dict[str, list[str]] = {}
    if "variants" not in result.get("eta_apf", {}):
        result["eta_apf"] = eta_along_apf_rollouts(args.episodes, args.level)
        save()
    for rule, rows in result["eta_apf"]["eta"].items():
        for name, row in rows.items():
            print(f"eta {rule:>15} {name:>8}: " + ", ".join(f"{k} {v:.3f}" for k, v in row.items()))

    from sb3_driqn.experiments.models import load_model
    from sb3_driqn.pretrained import available_models, pretrained_path

    jobs: list[tuple[str, Path, str, str, dict]] = []  # label, path, algo, env_id, env_kwargs
    manifest = available_models()
    for name in args.models:
        info = manifest[name]
        jobs.append((f"pretrained:{name}", pretrained_path(name), info["algo"], info["env_id"], info["env_kwargs"]))
    if args.clean:
        for name in args.models:
            info = manifest[name]
            clean = {**info["env_kwargs"], "noise": ["none"]}
            jobs.append((f"pretrained:{name}@clean", pretrained_path(name), info["algo"], info["env_id"], clean))
    if args.seeds:
        for runs_dir in args.runs_dir:
            for path in sorted(runs_dir.glob("*/seed_*/model.zip")):
                record = json.loads((path.parent / "result.json").read_text())
                setting = f"{runs_dir.name}:{path.parent.parent.name}"  # one method at one noise setting
                label = f"{setting}/{path.parent.name}"
                jobs.append((label, path, record["algo"], record["env_id"], record["env_kwargs"]))
                seed_labels.setdefault(setting, []).append(label)
    for label, path, algo, env_id, env_kwargs in jobs:
        model = None
        for strategy in STRATEGIES:
            key = f"{label}|{strategy}"
            if key in units:
                continue
            model = model or load_model(path, algo=algo, device="cpu")
            units[key] = evaluate_unit(model, env_id, env_kwargs, strategy, args.heldout_scenarios)
            units[key]["model"] = str(path)
            save()
            summary = units[key]["summary"]
            print(f"{key}: SR {summary['SR']:.3f} by condition {summary['SR_by_condition']} ({units[key]['wall_s']:.0f} s)")
    save()
    print(f"written: {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
