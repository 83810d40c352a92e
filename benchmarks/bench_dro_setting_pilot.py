"""Pilot that chooses setting 2 of the DRO study (issue 16): one common condition that leaves the sonar useful and
one rare, much harsher condition.

Existing IQN models are evaluated (greedy) on a PILOT suite of its own seed, never the held-out suite of the study
(seed 90210357) nor the periodic-evaluation suite (seed 20240601), under candidate noise conditions and levels, one
condition at a time on the paired protocol (``noise_groups="all"``: every scenario under the condition, the noise
of each pair fixed by the suite seed), plus the sonar-reliance diagnostic (clean vs sonar blanked). The models:

- ``lin2023-noise-free``: the authors' pretrained IQN (``../shared/reference/lin2023/iqn_seed3_network_params.pth``),
  trained without noise; it USES its sonar. The selection rule reads only this model.
- ``shipped-iqn-0.6``: the shipped IQN (``sb3_driqn.pretrained.load_pretrained("iqn")``), trained under gaussian +
  poisson at 0.6 on every value; it barely uses its sonar (contrast only).

The selection rule, fixed before any number was measured (:func:`choose_setting`):

- common condition: gaussian at setting 1's level 0.6 on real returns only (``corrupt_empty_beams=False``), if the
  sonar still helps under it: its SR is at least ``SR_blanked + 0.15`` (clearly better than navigating blind);
  otherwise the gaussian candidate of highest level that passes that test.
- rare condition: a condition of another type (a distinct name, so that per-condition columns stay apart) that
  corrupts the empty beams too (phantom returns), whose SR drops clearly below the common one's
  (``SR <= SR_common - 0.3``) but stays at or above 0.2; among those, the one whose SR is nearest 0.35 (the middle
  of [0.2, 0.5]), the lower level on a tie.

Phase ``mixture`` then evaluates the chosen setting as registered (``usv_nav/MarineNavNoisy-RareHard-v0``: both
conditions on the paired grid) with both models, to check the registered mixture reproduces the single-condition
numbers, and draws episodes from it to check the weights. Results are written after every entry; a rerun skips
entries already in the file (same suite, same models).

CPU: one process, torch 1 thread, one environment per episode (a batched ``predict`` for all episodes in flight).
Run with ``nice -n 10``.

Usage: ``python benchmarks/bench_dro_setting_pilot.py [--scenarios 100] [--phase single mixture]
[--output benchmarks/results/dro_setting_pilot.json]``
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results" / "dro_setting_pilot.json"
PRETRAINED_WEIGHTS = ROOT.parent / "shared" / "reference" / "lin2023" / "iqn_seed3_network_params.pth"

#: The pilot suite's seed: differs from the periodic-evaluation suite (20240601), the held-out suite (90210357) and
#: every training seed of the study (0-4).
PILOT_SUITE_SEED = 27_182_818
PILOT_SCENARIOS = 100

#: The candidate conditions: (condition, level, corrupt_empty_beams). Occlusion and salt-and-pepper replace values
#: (a blanked run of beams, a value at a bound) instead of adding to them.
CANDIDATES: tuple[tuple[str, float, bool], ...] = (
    *(("gaussian", level, True) for level in (0.02, 0.05, 0.1, 0.2, 0.4, 0.6)),
    *(("gaussian", level, False) for level in (0.6, 2.0, 5.0)),
    *(("poisson", level, True) for level in (0.1, 0.2, 0.6, 1.0, 2.0, 5.0)),
    *(("poisson", level, False) for level in (0.6, 2.0, 5.0)),
    *(("salt_and_pepper", level, True) for level in (0.2, 0.5, 1.0, 2.0)),
    *(("occlusion", level, True) for level in (0.5, 1.0)),
)

#: The selection rule's thresholds (see the module docstring).
SONAR_HELPS_MARGIN = 0.15
CLEAR_DROP = 0.3
RARE_SR_FLOOR = 0.2
RARE_SR_TARGET = 0.35
DEFAULT_COMMON = ("gaussian", 0.6, False)
SELECTION_MODEL = "lin2023-noise-free"

#: The registered id of the chosen setting (phase "mixture").
SETTING2_ENV_ID = "usv_nav/MarineNavNoisy-RareHard-v0"


def candidate_key(condition: str, level: float, corrupt_empty_beams: bool) -> str:
    """The key of a candidate in the results: ``gaussian@0.6/real-returns-only`` or ``poisson@2/all-beams``."""
    beams = "all-beams" if corrupt_empty_beams else "real-returns-only"
    return f"{condition}@{level:g}/{beams}"


def load_models() -> dict[str, Any]:
    """The two IQN models of the pilot, on the CPU."""
    import gymnasium as gym

    from sb3_driqn import IQN
    from sb3_driqn.iqn.policies import load_original_iqn_weights
    from sb3_driqn.pretrained import load_pretrained

    if not PRETRAINED_WEIGHTS.is_file():
        raise FileNotFoundError(f"the authors' pretrained IQN weights are missing: {PRETRAINED_WEIGHTS}")
    noise_free = IQN("NavigationPolicy", gym.make("usv_nav/MarineNav-v0"), buffer_size=100, seed=0, device="cpu")
    load_original_iqn_weights(noise_free.policy, PRETRAINED_WEIGHTS)
    return {SELECTION_MODEL: noise_free, "shipped-iqn-0.6": load_pretrained("iqn")}


def _summary(evaluation: Any, seconds: float) -> dict[str, Any]:
    summary = evaluation.summary
    keep = ("SR", "CR", "TR", "n_episodes", "mean_length", "SR_by_condition", "SR_worst", "worst_condition")
    return {**{key: summary.get(key) for key in keep}, "wall_s": round(seconds, 2)}


def choose_setting(single: dict[str, dict[str, Any]], reliance: dict[str, Any]) -> dict[str, Any]:
    """Apply the selection rule to the sonar-using model's numbers.

    :param single: ``{candidate key: summary}`` of the selection model
    :param reliance: its sonar-reliance summary (``SR_clean``, ``SR_blanked``, ``SR_drop``)
    :return: the chosen common and rare conditions, with the numbers and the reason
    """
    blanked = float(reliance["SR_blanked"])
    candidates = [
        (condition, level, beams) for condition, level, beams in CANDIDATES if candidate_key(condition, level, beams) in single
    ]

    def sr(candidate: tuple[str, float, bool]) -> float:
        return float(single[candidate_key(*candidate)]["SR"])

    def sonar_helps(candidate: tuple[str, float, bool]) -> bool:
        return sr(candidate) >= blanked + SONAR_HELPS_MARGIN

    if DEFAULT_COMMON in candidates and sonar_helps(DEFAULT_COMMON):
        common = DEFAULT_COMMON
        common_reason = (
            f"setting 1's condition and level on real returns only: SR {sr(common):.2f} >= SR_blanked {blanked:.2f} "
            f"+ {SONAR_HELPS_MARGIN}"
        )
    else:
        passing = [c for c in candidates if c[0] == "gaussian" and sonar_helps(c)]
        if not passing:
            raise RuntimeError("no gaussian candidate leaves the sonar useful; widen CANDIDATES")
        common = max(passing, key=lambda c: (c[1], not c[2]))
        common_reason = f"the harshest gaussian candidate under which the sonar still helps (SR {sr(common):.2f})"
    rare_pool = [c for c in candidates if c[0] != common[0] and c[2] and RARE_SR_FLOOR <= sr(c) <= sr(common) - CLEAR_DROP]
    if not rare_pool:
        raise RuntimeError("no candidate is a clearly harsher rare condition with SR >= 0.2; widen CANDIDATES")
    rare = min(rare_pool, key=lambda c: (abs(sr(c) - RARE_SR_TARGET), c[1]))
    return {
        "model": SELECTION_MODEL,
        "rule": (
            f"common: {candidate_key(*DEFAULT_COMMON)} if SR >= SR_blanked + {SONAR_HELPS_MARGIN}, else the gaussian "
            f"candidate of highest level passing that test; rare: another condition type on all beams with "
            f"{RARE_SR_FLOOR} <= SR <= SR_common - {CLEAR_DROP}, SR nearest {RARE_SR_TARGET}, lower level on a tie"
        ),
        "common": {"condition": common[0], "level": common[1], "corrupt_empty_beams": common[2], "SR": sr(common)},
        "common_reason": common_reason,
        "rare": {"condition": rare[0], "level": rare[1], "corrupt_empty_beams": rare[2], "SR": sr(rare)},
        "rare_pool": {candidate_key(*c): sr(c) for c in rare_pool},
        "SR_clean": float(reliance["SR_clean"]),
        "SR_blanked": blanked,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", type=int, default=PILOT_SCENARIOS, help="pilot suite size (default 100)")
    parser.add_argument("--phase", nargs="+", choices=("single", "mixture"), default=["single", "mixture"])
    parser.add_argument("--mixture-draws", type=int, default=2000, help="episodes drawn to check the weights")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args(argv)

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    import usv_nav

    from sb3_driqn.common.io import atomic_write_json
    from sb3_driqn.navigation.evaluation import evaluate_navigation, sonar_reliance

    suite_id = {"seed": PILOT_SUITE_SEED, "n_scenarios": int(args.scenarios), "env_id": "usv_nav/MarineNav-v0"}
    results: dict[str, Any] = {}
    if args.output.is_file():
        results = json.loads(args.output.read_text())
        if results.get("suite") != suite_id:
            raise ValueError(f"{args.output} holds another pilot suite ({results.get('suite')}); use another --output")
    results.update(
        {
            "what": "setting-2 pilot of the DRO study (issue 16): greedy SR of existing IQN models under candidate "
            "noise conditions, one condition at a time, every scenario of the pilot suite under it",
            "suite": suite_id,
            "strategy": "greedy",
        }
    )
    results.setdefault("models", {})
    results.setdefault("sonar_reliance", {})
    results.setdefault("single", {})

    def save() -> None:
        results["date"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        results["machine"] = platform.platform()
        results["python"] = sys.version.split()[0]
        atomic_write_json(args.output, results)

    suite = usv_nav.make_eval_suite(int(args.scenarios), seed=PILOT_SUITE_SEED)
    models = load_models()
    results["models"] = {
        SELECTION_MODEL: {"source": str(PRETRAINED_WEIGHTS.relative_to(ROOT.parent)), "trained_under": "no noise"},
        "shipped-iqn-0.6": {"source": "sb3_driqn.pretrained.load_pretrained('iqn')", "trained_under": "gaussian+poisson-0.6"},
    }

    if "single" in args.phase:
        for name, model in models.items():
            if name not in results["sonar_reliance"]:
                started = time.perf_counter()
                reliance, evaluation = sonar_reliance(model, suite, seed=PILOT_SUITE_SEED, n_envs=None)
                results["sonar_reliance"][name] = {**reliance, **_summary(evaluation, time.perf_counter() - started)}
                save()
            print(f"{name:>20} sonar reliance: {results['sonar_reliance'][name]}", flush=True)
            done = results["single"].setdefault(name, {})
            for condition, level, beams in CANDIDATES:
                key = candidate_key(condition, level, beams)
                if key not in done:
                    started = time.perf_counter()
                    evaluation = evaluate_navigation(
                        model,
                        suite,
                        noise={"conditions": [condition], "level": level, "corrupt_empty_beams": beams},
                        seed=PILOT_SUITE_SEED,
                        n_envs=None,
                        noise_groups="all",
                    )
                    done[key] = _summary(evaluation, time.perf_counter() - started)
                    save()
                entry = done[key]
                print(f"{name:>20} {key:>36}: SR {entry['SR']:.2f} CR {entry['CR']:.2f} TR {entry['TR']:.2f}", flush=True)
        results["choice"] = choose_setting(results["single"][SELECTION_MODEL], results["sonar_reliance"][SELECTION_MODEL])
        save()
        print(json.dumps(results["choice"], indent=1))

    if "mixture" in args.phase:
        mixture_phase(results, models, suite, args, save)
    print(f"written: {args.output}")
    return 0


def mixture_phase(results: dict[str, Any], models: dict[str, Any], suite: list, args: argparse.Namespace, save) -> None:
    """The chosen setting as registered: both conditions on the paired grid, and the weights of its draws."""
    import gymnasium as gym
    import numpy as np

    from sb3_driqn.navigation.evaluation import evaluate_navigation

    if SETTING2_ENV_ID not in gym.registry:
        raise ValueError(f"{SETTING2_ENV_ID} is not registered (import usv_nav first, or register the setting)")
    spec_kwargs = dict(gym.spec(SETTING2_ENV_ID).kwargs)
    mixture = results.setdefault("mixture", {})
    mixture["env_id"] = SETTING2_ENV_ID
    mixture["env_kwargs"] = spec_kwargs
    mixture.setdefault("evaluations", {})
    for name, model in models.items():
        if name not in mixture["evaluations"]:
            started = time.perf_counter()
            evaluation = evaluate_navigation(
                model,
                suite,
                seed=PILOT_SUITE_SEED,
                n_envs=None,
                noise_groups="all",
                env_factory=lambda: gym.make(SETTING2_ENV_ID),
            )
            mixture["evaluations"][name] = _summary(evaluation, time.perf_counter() - started)
            save()
        print(f"{name:>20} {SETTING2_ENV_ID}: {mixture['evaluations'][name]}", flush=True)
    if "draws" not in mixture:
        env = gym.make(SETTING2_ENV_ID)
        groups = []
        _, info = env.reset(seed=PILOT_SUITE_SEED)
        groups.append(info["noise_group"])
        for _ in range(int(args.mixture_draws) - 1):
            _, info = env.reset()
            groups.append(info["noise_group"])
        env.close()
        counts = np.bincount(np.asarray(groups), minlength=len(spec_kwargs["noise"]))
        mixture["draws"] = {"episodes": len(groups), "share_per_group": (counts / counts.sum()).tolist()}
        save()
    print(f"draws: {mixture['draws']}")


if __name__ == "__main__":
    sys.exit(main())
