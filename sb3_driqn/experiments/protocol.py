"""The evaluations of the protocol, after training: the final evaluation on the suite, the held-out grid (every
held-out scenario under every noise condition), the sonar-reliance diagnostics, the planners' evaluation, and the
held-out evaluation of each run's best checkpoint (evaluation only: a finished sweep can be re-evaluated).

Sonar reliance is measured two ways. Under the same noise (the primary, :func:`sonar_reliance_under_noise`): the
held-out grid once more with the sonar blanked on top of each episode's noise (the same scenarios, conditions and
noise streams), so that for each condition the drop is the SR under that condition minus the SR under the same
condition without the sonar; the worst is the smallest drop over the conditions (the condition where the sonar
matters least). Clean against blanked (the secondary, :func:`sonar_reliance_summary`): clean observations are off
the training distribution of an agent trained under noise, so that number is confounded; it is kept under its name.
Models trained on an observation history (``frame_stack``) are evaluated with the same history everywhere.

Each evaluation writes its file of the run directory (:mod:`sb3_driqn.experiments.rundir`) atomically and returns
the summaries per strategy (planners have one, stored under ``"none"``).
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
from tqdm.auto import tqdm
from usv_nav.noise import BASE_ENV_ID, SonarBlankedNoise
from usv_nav.planners import make_planner

from sb3_driqn.common.io import atomic_write_json
from sb3_driqn.experiments.models import PLANNERS, check_env_id, load_model, make_env_factory, model_frame_stack
from sb3_driqn.experiments.presets import NoiseSetting, get_method
from sb3_driqn.experiments.rundir import (
    FINAL_EVALUATION_FILE,
    HELDOUT_EVALUATION_FILE,
    HELDOUT_SONAR_FILE,
    HELDOUT_SONAR_NOISE_FILE,
    MODEL_FILE,
    finished_runs,
)
from sb3_driqn.navigation.callbacks import NavigationEvalCallback
from sb3_driqn.navigation.evaluation import SONAR_RELIANCE_NOISE, evaluate_navigation, start_value_diagnostics
from sb3_driqn.navigation.suites import DEFAULT_EVAL_SUITE_SEED, DEFAULT_HELDOUT_SUITE_SEED, evaluation_suite

__all__ = [
    "BEST_HELDOUT_FILE",
    "BEST_HELDOUT_SONAR_FILE",
    "HELDOUT_NOISE_GROUPS",
    "best_checkpoint_heldout",
    "best_heldout_records",
    "evaluate_best_checkpoints",
    "evaluate_planner",
    "final_and_heldout",
    "final_evaluation",
    "heldout_evaluation_of",
    "heldout_sonar_reliance",
    "is_current_heldout_file",
    "navigation_callback",
    "noisy_sonar_blanked_env_factory",
    "reevaluate_heldout",
    "reevaluate_sonar_under_noise",
    "sonar_reliance_env_factory",
    "sonar_reliance_summary",
    "sonar_reliance_under_noise",
    "sonar_under_noise_of",
    "write_evaluations",
]

#: How the held-out evaluations assign the noise: every scenario under every condition (the paired grid).
HELDOUT_NOISE_GROUPS = "all"
#: Per trained run: its best checkpoint (``best_model.zip``, chosen on the evaluation suite) on the held-out suite.
BEST_HELDOUT_FILE = "best_heldout_evaluation.json"
#: Per trained run: the sonar-reliance diagnostic of its best checkpoint on the held-out suite.
BEST_HELDOUT_SONAR_FILE = "best_heldout_sonar_reliance.json"


def final_evaluation(
    policy: Any,
    strategies: Sequence[str],
    env_factory: Callable[[], Any],
    n_eval_scenarios: int,
    eval_suite_seed: int,
    n_envs: int | None,
    noise_groups: str = "round_robin",
    return_trajectories: bool = True,
) -> dict[str, Any]:
    """Evaluate ``policy`` on the suite for each strategy (``noise_groups="all"``: every scenario under every
    condition), keeping trajectories unless told not to."""
    scenarios = evaluation_suite(n_eval_scenarios, seed=eval_suite_seed)
    return {
        strategy: evaluate_navigation(
            policy,
            scenarios,
            strategy=strategy,
            seed=eval_suite_seed,
            n_envs=n_envs,
            return_trajectories=return_trajectories,
            noise_groups=noise_groups,
            env_factory=env_factory,
        )
        for strategy in strategies
    }


def sonar_reliance_env_factory(
    env_id: str, env_kwargs: Mapping[str, Any] | None = None, frame_stack: int = 1
) -> Callable[[], Any]:
    """The environment of the clean-vs-blanked sonar-reliance diagnostic for a run on ``env_id``: the same
    simulator, under the conditions ``none`` (clean) and ``sonar_blanked`` (every beam "no reflection") instead of
    the run's noise.

    :param env_id: the run's Gymnasium id (a ``usv_nav/MarineNavNoisy-*`` id or a simulator id)
    :param env_kwargs: the run's environment arguments (its noise options are replaced)
    :param frame_stack: the run's observation history (frames)
    """
    check_env_id(env_id)
    kwargs = dict(env_kwargs or {})
    spec = gym.spec(env_id)
    entry_point = spec.entry_point if isinstance(spec.entry_point, str) else getattr(spec.entry_point, "__name__", "")
    noise_options = ("noise", "level", "weights", "channels", "corrupt_empty_beams", "base_env_id")
    if str(entry_point).endswith("make_noisy_env"):
        noisy_id, base_env_id = env_id, kwargs.get("base_env_id", spec.kwargs.get("base_env_id", BASE_ENV_ID))
        kwargs = {key: value for key, value in kwargs.items() if key not in noise_options}
    else:
        noisy_id, base_env_id = "usv_nav/MarineNavNoisy-v0", env_id
    conditions = list(SONAR_RELIANCE_NOISE["conditions"])
    return make_env_factory(
        noisy_id,
        {**kwargs, "noise": conditions, "weights": None, "channels": None, "base_env_id": base_env_id},
        frame_stack,
    )


def noisy_sonar_blanked_env_factory(
    env_id: str, env_kwargs: Mapping[str, Any] | None = None, frame_stack: int = 1
) -> Callable[[], Any]:
    """The environment of the sonar reliance under noise: the run's own environment (its noise mixture, conditions
    and levels), with every sonar beam then read as "no reflection" ``(0, 0)`` (velocity and goal keep the episode's
    noise), inside the run's observation history. Reset with the seeds and conditions of the held-out grid, its
    episodes are the grid's, noise streams included, but for the sonar.

    :param env_id: the run's Gymnasium id
    :param env_kwargs: the run's environment arguments (kept as they are)
    :param frame_stack: the run's observation history (frames)
    """
    return make_env_factory(env_id, env_kwargs, frame_stack, inner_wrapper=SonarBlankedNoise)


def heldout_sonar_reliance(
    policy: Any,
    strategies: Sequence[str],
    sonar_env_factory: Callable[[], Any],
    n_heldout_scenarios: int,
    heldout_suite_seed: int,
    n_envs: int | None = None,
) -> dict[str, Any]:
    """The sonar-reliance diagnostic on the held-out suite, per strategy: every scenario with clean observations and
    with the sonar blanked (:func:`~sb3_driqn.navigation.evaluation.sonar_reliance`); the evaluations."""
    return final_evaluation(
        policy,
        strategies,
        sonar_env_factory,
        n_heldout_scenarios,
        heldout_suite_seed,
        n_envs,
        noise_groups="all",
        return_trajectories=False,
    )


def sonar_reliance_summary(evaluation: Any) -> dict[str, float]:
    """``{"SR_clean", "SR_blanked", "SR_drop"}`` of a sonar-reliance evaluation (an evaluation or its ``to_dict``)."""
    summary = evaluation["summary"] if isinstance(evaluation, Mapping) else evaluation.summary
    by_condition = summary.get("SR_by_condition") or {}
    if set(by_condition) != {"none", "sonar_blanked"}:
        raise ValueError(f"not a sonar-reliance evaluation: its conditions are {sorted(by_condition)}")
    clean, blanked = float(by_condition["none"]), float(by_condition["sonar_blanked"])
    return {"SR_clean": clean, "SR_blanked": blanked, "SR_drop": clean - blanked}


def sonar_reliance_under_noise(noisy: Any, blanked: Any, clean_reliance: Mapping[str, float] | None = None) -> dict[str, Any]:
    """The sonar reliance under the same noise, from the held-out grid and the same grid with the sonar blanked.

    :param noisy: the held-out grid's evaluation (an evaluation or its ``to_dict``)
    :param blanked: the same grid with the sonar blanked (:func:`noisy_sonar_blanked_env_factory`)
    :param clean_reliance: the clean-vs-blanked numbers of :func:`sonar_reliance_summary`, kept as the named
        secondary ``SR_drop_clean_vs_blanked`` (``None``: left out)
    :return: per condition ``SR_by_condition`` (noisy), ``SR_blanked_by_condition`` and ``SR_drop_by_condition``
        (noisy minus blanked); ``SR_drop_worst``, the smallest drop, with its ``worst_condition``; ``SR_drop``, the
        drop over the whole grid; ``SR_worst`` and ``SR_worst_blanked``, the worst-condition SRs of either
    :raises ValueError: the two evaluations are not of the same grid (other conditions or episode counts)
    """
    noisy_summary = noisy["summary"] if isinstance(noisy, Mapping) else noisy.summary
    blanked_summary = blanked["summary"] if isinstance(blanked, Mapping) else blanked.summary
    by_condition = dict(noisy_summary.get("SR_by_condition") or {"none": noisy_summary["SR"]})
    blanked_by_condition = dict(blanked_summary.get("SR_by_condition") or {"none": blanked_summary["SR"]})
    if set(by_condition) != set(blanked_by_condition) or noisy_summary["n_episodes"] != blanked_summary["n_episodes"]:
        raise ValueError(
            f"not the same grid: conditions {sorted(by_condition)} ({noisy_summary['n_episodes']} episodes) against "
            f"{sorted(blanked_by_condition)} ({blanked_summary['n_episodes']} episodes) with the sonar blanked"
        )
    drops = {condition: float(by_condition[condition]) - float(blanked_by_condition[condition]) for condition in by_condition}
    worst = min(drops, key=drops.get)
    result: dict[str, Any] = {
        "SR_by_condition": {condition: float(value) for condition, value in by_condition.items()},
        "SR_blanked_by_condition": {condition: float(value) for condition, value in blanked_by_condition.items()},
        "SR_drop_by_condition": drops,
        "SR_drop_worst": drops[worst],
        "worst_condition": worst,
        "SR": float(noisy_summary["SR"]),
        "SR_blanked": float(blanked_summary["SR"]),
        "SR_drop": float(noisy_summary["SR"]) - float(blanked_summary["SR"]),
        "SR_worst": float(noisy_summary["SR_worst"]),
        "SR_worst_blanked": float(blanked_summary["SR_worst"]),
    }
    if clean_reliance is not None:
        result["SR_drop_clean_vs_blanked"] = float(clean_reliance["SR_drop"])
    return result


def write_evaluations(path: Path, evaluations: Mapping[str, Any], trajectories: bool = True) -> None:
    atomic_write_json(
        path,
        {strategy: evaluation.to_dict(include_trajectories=trajectories) for strategy, evaluation in evaluations.items()},
        indent=None,
    )


def final_and_heldout(
    policy: Any,
    strategies: Sequence[str],
    env_factory: Callable[[], Any],
    output_dir: Path,
    n_eval_scenarios: int,
    eval_suite_seed: int,
    n_heldout_scenarios: int,
    heldout_suite_seed: int,
    n_envs: int | None,
    summary_key: Callable[[str], str] = str,
    sonar_env_factory: Callable[[], Any] | None = None,
    noisy_blanked_env_factory: Callable[[], Any] | None = None,
) -> dict[str, Any]:
    """Final evaluation on the suite (with trajectories) and, if asked, on the held-out suite (every scenario under
    every noise condition, :data:`HELDOUT_NOISE_GROUPS`) with the sonar-reliance diagnostics there: clean vs blanked
    when ``sonar_env_factory`` is given (``heldout_sonar_reliance.json``, ``record["heldout_sonar"]``), under the
    same noise when ``noisy_blanked_env_factory`` is (``heldout_sonar_under_noise.json``,
    ``record["heldout_sonar_noise"]``); files and summaries."""
    record: dict[str, Any] = {}
    evaluations = final_evaluation(policy, strategies, env_factory, n_eval_scenarios, eval_suite_seed, n_envs)
    write_evaluations(output_dir / FINAL_EVALUATION_FILE, evaluations)
    record["final"] = {summary_key(strategy): evaluation.summary for strategy, evaluation in evaluations.items()}
    if n_heldout_scenarios > 0:
        heldout = final_evaluation(
            policy,
            strategies,
            env_factory,
            n_heldout_scenarios,
            heldout_suite_seed,
            n_envs,
            noise_groups=HELDOUT_NOISE_GROUPS,
            return_trajectories=False,
        )
        write_evaluations(output_dir / HELDOUT_EVALUATION_FILE, heldout, trajectories=False)
        record["heldout"] = {summary_key(strategy): evaluation.summary for strategy, evaluation in heldout.items()}
        # what the final model predicted at the held-out start states against what it realised (issue 33's end
        # value bias); a planner has no values
        values = {
            summary_key(strategy): start_value_diagnostics(policy, evaluation) for strategy, evaluation in heldout.items()
        }
        if any(value is not None for value in values.values()):
            record["heldout_values"] = values
        if sonar_env_factory is not None:
            sonar = heldout_sonar_reliance(
                policy, strategies, sonar_env_factory, n_heldout_scenarios, heldout_suite_seed, n_envs
            )
            write_evaluations(output_dir / HELDOUT_SONAR_FILE, sonar, trajectories=False)
            record["heldout_sonar"] = {
                summary_key(strategy): sonar_reliance_summary(evaluation) for strategy, evaluation in sonar.items()
            }
        if noisy_blanked_env_factory is not None:
            blanked = heldout_sonar_reliance(
                policy, strategies, noisy_blanked_env_factory, n_heldout_scenarios, heldout_suite_seed, n_envs
            )
            write_evaluations(output_dir / HELDOUT_SONAR_NOISE_FILE, blanked, trajectories=False)
            clean = record.get("heldout_sonar", {})
            record["heldout_sonar_noise"] = {
                summary_key(strategy): sonar_reliance_under_noise(
                    heldout[strategy], evaluation, clean.get(summary_key(strategy))
                )
                for strategy, evaluation in blanked.items()
            }
    return record


def evaluate_planner(
    planner: str,
    output_dir: str | os.PathLike,
    *,
    env_id: str = "usv_nav/MarineNavNoisy-v0",
    env_kwargs: Mapping[str, Any] | None = None,
    n_eval_scenarios: int = 15,
    eval_suite_seed: int = DEFAULT_EVAL_SUITE_SEED,
    n_heldout_scenarios: int = 0,
    heldout_suite_seed: int = DEFAULT_HELDOUT_SUITE_SEED,
    n_envs: int | None = None,
) -> dict[str, Any]:
    """Evaluate the APF or Bug planner on the suite (and the held-out suite when ``n_heldout_scenarios > 0``:
    every scenario under every condition, and the sonar-reliance diagnostic); write ``final_evaluation.json`` (and
    ``heldout_evaluation.json``, ``heldout_sonar_reliance.json``); return the result record. ``n_envs``:
    environments side by side (``None``: one per episode)."""
    if planner not in PLANNERS:
        raise ValueError(f"planner={planner!r} is not a planner; choose one of {list(PLANNERS)}")
    output_dir = Path(output_dir)
    started = time.time()
    record = final_and_heldout(
        make_planner(planner),
        ["greedy"],
        make_env_factory(env_id, env_kwargs),
        output_dir,
        n_eval_scenarios,
        eval_suite_seed,
        n_heldout_scenarios,
        heldout_suite_seed,
        n_envs,
        summary_key=lambda strategy: "none",  # planners have no strategy: their summary is stored under "none"
        sonar_env_factory=sonar_reliance_env_factory(env_id, env_kwargs) if n_heldout_scenarios > 0 else None,
        noisy_blanked_env_factory=noisy_sonar_blanked_env_factory(env_id, env_kwargs) if n_heldout_scenarios > 0 else None,
    )
    return {**record, "wall_time_s": time.time() - started}


def navigation_callback(
    output_dir: Path,
    env_factory: Callable[[], Any],
    strategies: Sequence[str],
    eval_freq: int,
    n_eval_scenarios: int,
    eval_suite_seed: int,
    n_envs: int | None,
    verbose: int,
) -> NavigationEvalCallback:
    """The periodic evaluation of a training run: every ``eval_freq`` steps on the suite of ``n_eval_scenarios``
    scenarios from ``eval_suite_seed``, for each strategy; its history, ``best_model.zip`` and the suite's
    scenarios go into ``output_dir``."""
    return NavigationEvalCallback(
        scenarios=evaluation_suite(n_eval_scenarios, seed=eval_suite_seed),
        suite_seed=eval_suite_seed,
        strategies=list(strategies),
        eval_freq=eval_freq,
        n_eval_envs=n_envs,
        log_path=output_dir,
        best_model_save_path=output_dir,
        env_factory=env_factory,
        verbose=verbose,
    )


def is_current_heldout_file(path: Path) -> bool:
    """Whether ``path`` holds held-out evaluations of the current protocol: every strategy's evaluation put every
    scenario under every noise condition (``"noise_groups": "all"``; files of the earlier round-robin protocol
    have no such entry)."""
    if not path.is_file():
        return False
    try:
        evaluations = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return (
        isinstance(evaluations, dict)
        and bool(evaluations)
        and all(
            isinstance(evaluation, dict) and evaluation.get("noise_groups") == "all" for evaluation in evaluations.values()
        )
    )


def evaluate_best_checkpoints(runs_dir: str | os.PathLike, n_envs: int | None = None, progress: bool = False) -> list[Path]:
    """Evaluate every finished run's best checkpoint on its held-out suite (each strategy), once.

    The best checkpoint is the one :class:`~sb3_driqn.navigation.callbacks.NavigationEvalCallback` kept for the highest
    score on the evaluation suite, so it is selected without the held-out suite; its held-out score is what a
    user of that checkpoint can expect. Writes ``best_heldout_evaluation.json`` (every held-out scenario under every
    noise condition; summaries and episodes without trajectories) and ``best_heldout_sonar_reliance.json`` (clean
    and sonar blanked) beside ``best_model.zip``; runs whose files are of the current protocol are skipped.

    :return: the files written now
    """
    todo = [
        (run_dir, config, result)
        for run_dir, config, result in finished_runs(Path(runs_dir))
        if (run_dir / "best_model.zip").is_file()
        and not (is_current_heldout_file(run_dir / BEST_HELDOUT_FILE) and (run_dir / BEST_HELDOUT_SONAR_FILE).is_file())
        and int(config.get("n_heldout_scenarios", 0)) > 0
    ]
    written = []
    for run_dir, config, result in tqdm(todo, desc="best checkpoints", disable=not progress, file=sys.stderr):
        written += heldout_evaluation_of(run_dir, config, result, "best", n_envs)
    return written


def best_checkpoint_heldout(
    run_dir: Path, config: dict[str, Any], result: dict[str, Any], n_envs: int | None = None
) -> dict[str, dict[str, Any]]:
    """The summaries per strategy of one run's best checkpoint on its held-out suite: read from
    ``best_heldout_evaluation.json``, or evaluated (with the sonar-reliance diagnostic) and written there when it
    is missing or of the earlier protocol.

    :param run_dir: the run's directory (with ``best_model.zip``)
    :param config: the run's unit configuration (``n_heldout_scenarios``, ``heldout_suite_seed``, ``strategies``)
    :param result: the run's ``result.json`` record (``method``, ``setting``)
    :param n_envs: environments stepped side by side (``None``: one per episode)
    """
    path = run_dir / BEST_HELDOUT_FILE
    if not is_current_heldout_file(path):
        heldout_evaluation_of(run_dir, config, result, "best", n_envs)
    return {strategy: evaluation["summary"] for strategy, evaluation in json.loads(path.read_text()).items()}


def heldout_evaluation_of(
    run_dir: Path, config: dict[str, Any], result: dict[str, Any], which: str, n_envs: int | None
) -> list[Path]:
    """Evaluate one policy of a run on its held-out suite under the current protocol, where its files are missing or
    of the earlier protocol: the grid (every scenario under every condition) and the sonar-reliance diagnostic.

    :param which: ``"final"`` (the final model, or the planner: ``heldout_evaluation.json`` and
        ``heldout_sonar_reliance.json``, and the run's ``result.json`` gets the new ``heldout`` and
        ``heldout_sonar`` summaries) or ``"best"`` (``best_model.zip``: ``best_heldout_evaluation.json`` and
        ``best_heldout_sonar_reliance.json``)
    :return: the files written
    """
    method = get_method(result["method"])
    setting = NoiseSetting.from_json(result["setting"])
    env_id, env_kwargs = result.get("env_id", setting.env_id), result.get("env_kwargs", setting.env_kwargs)
    n_scenarios, suite_seed = int(config["n_heldout_scenarios"]), int(config["heldout_suite_seed"])
    if which == "final":
        grid_path, sonar_path = run_dir / HELDOUT_EVALUATION_FILE, run_dir / HELDOUT_SONAR_FILE
    elif which == "best":
        grid_path, sonar_path = run_dir / BEST_HELDOUT_FILE, run_dir / BEST_HELDOUT_SONAR_FILE
    else:
        raise ValueError(f"which={which!r} must be 'final' or 'best'")
    todo_grid, todo_sonar = not is_current_heldout_file(grid_path), not sonar_path.is_file()
    if not (todo_grid or todo_sonar):
        return []
    policy, strategies, frame_stack = _run_policy(run_dir, config, method, which)
    written = []
    if todo_grid:
        evaluations = final_evaluation(
            policy,
            strategies,
            make_env_factory(env_id, env_kwargs, frame_stack),
            n_scenarios,
            suite_seed,
            n_envs,
            noise_groups=HELDOUT_NOISE_GROUPS,
            return_trajectories=False,
        )
        write_evaluations(grid_path, evaluations, trajectories=False)
        written.append(grid_path)
    if todo_sonar:
        sonar = heldout_sonar_reliance(
            policy, strategies, sonar_reliance_env_factory(env_id, env_kwargs, frame_stack), n_scenarios, suite_seed, n_envs
        )
        write_evaluations(sonar_path, sonar, trajectories=False)
        written.append(sonar_path)
    if which == "final":
        key = (lambda strategy: "none") if not method.trained else str
        grid = json.loads(grid_path.read_text())
        reliance = json.loads(sonar_path.read_text())
        updated = {
            **result,
            "heldout": {key(strategy): evaluation["summary"] for strategy, evaluation in grid.items()},
            "heldout_sonar": {key(strategy): sonar_reliance_summary(evaluation) for strategy, evaluation in reliance.items()},
        }
        atomic_write_json(run_dir / "result.json", updated)
        written.append(run_dir / "result.json")
    return written


def _run_policy(run_dir: Path, config: Mapping[str, Any], method: Any, which: str) -> tuple[Any, list[str], int]:
    """``(policy, strategies, frame_stack)`` of one run's final model (or planner) or best checkpoint: the model's
    own history (the frames it recorded), so that its evaluations rebuild it."""
    if not method.trained:
        return make_planner(method.algo), ["greedy"], 1
    policy = load_model(run_dir / (MODEL_FILE if which == "final" else "best_model.zip"), algo=method.algo)
    return policy, list(config.get("strategies") or ["greedy"]), model_frame_stack(policy)


def sonar_under_noise_of(
    run_dir: Path, config: dict[str, Any], result: dict[str, Any], n_envs: int | None = None, overwrite: bool = False
) -> list[Path]:
    """Evaluate one finished run's final model (or planner) for the sonar reliance under noise, evaluation only:
    its held-out grid once more with the sonar blanked (``heldout_sonar_under_noise.json``), and its
    ``result.json`` gets ``heldout_sonar_noise`` (:func:`sonar_reliance_under_noise`, against the run's
    ``heldout_evaluation.json``, with the clean-vs-blanked drop of ``heldout_sonar_reliance.json`` when it has one).

    :param run_dir: the run's directory (with ``heldout_evaluation.json`` of the current protocol)
    :param config: the run's unit configuration (``n_heldout_scenarios``, ``heldout_suite_seed``, ``strategies``)
    :param result: the run's ``result.json`` record
    :param n_envs: environments stepped side by side (``None``: one per episode)
    :param overwrite: evaluate again when the file is already there (default: only ``result.json`` is completed)
    :return: the files written
    :raises ValueError: the run has no held-out grid of the current protocol to compare with
    """
    grid_path, path = run_dir / HELDOUT_EVALUATION_FILE, run_dir / HELDOUT_SONAR_NOISE_FILE
    if not is_current_heldout_file(grid_path):
        raise ValueError(
            f"{run_dir} has no {HELDOUT_EVALUATION_FILE} of the current protocol (every scenario under every "
            "condition); re-evaluate it first (python -m sb3_driqn.experiments.report reevaluate)"
        )
    method = get_method(result["method"])
    grid = json.loads(grid_path.read_text())
    written = []
    if overwrite or not path.is_file():
        setting = NoiseSetting.from_json(result["setting"])
        env_id, env_kwargs = result.get("env_id", setting.env_id), result.get("env_kwargs", setting.env_kwargs)
        policy, strategies, frame_stack = _run_policy(run_dir, config, method, "final")
        blanked = heldout_sonar_reliance(
            policy,
            strategies,
            noisy_sonar_blanked_env_factory(env_id, env_kwargs, frame_stack),
            int(config["n_heldout_scenarios"]),
            int(config["heldout_suite_seed"]),
            n_envs,
        )
        write_evaluations(path, blanked, trajectories=False)
        written.append(path)
    evaluations = json.loads(path.read_text())
    clean = {}
    if (run_dir / HELDOUT_SONAR_FILE).is_file():
        clean = {
            strategy: sonar_reliance_summary(evaluation)
            for strategy, evaluation in json.loads((run_dir / HELDOUT_SONAR_FILE).read_text()).items()
        }
    key = (lambda strategy: "none") if not method.trained else str
    updated = {
        **result,
        "heldout_sonar_noise": {
            key(strategy): sonar_reliance_under_noise(grid[strategy], evaluation, clean.get(strategy))
            for strategy, evaluation in evaluations.items()
        },
    }
    if updated != result:
        atomic_write_json(run_dir / "result.json", updated)
        written.append(run_dir / "result.json")
    return written


def reevaluate_sonar_under_noise(runs_dir: str | os.PathLike, n_envs: int | None = None, log: Any = None) -> list[Path]:
    """The sonar reliance under noise of every finished run of a sweep that has a held-out grid (evaluation only,
    no training; resumable: runs that have the file are only completed in ``result.json``), with
    :func:`sonar_under_noise_of`. Runs without a held-out grid of the current protocol are skipped (and logged).

    :param runs_dir: ``<reproduce output>/runs``
    :param n_envs: environments stepped side by side (``None``: one per episode)
    :param log: called with one line of text per run evaluated or skipped (e.g. ``print``); ``None``: silent
    :return: the files written
    """
    written: list[Path] = []
    for run_dir, config, result in finished_runs(Path(runs_dir)):
        if int(config.get("n_heldout_scenarios", 0)) <= 0:
            continue
        name = run_dir.relative_to(Path(runs_dir))
        if not is_current_heldout_file(run_dir / HELDOUT_EVALUATION_FILE):
            if log is not None:
                log(f"{name}: skipped (no {HELDOUT_EVALUATION_FILE} of the current protocol)")
            continue
        started = time.perf_counter()
        files = sonar_under_noise_of(run_dir, config, result, n_envs)
        written += files
        if log is not None and files:
            log(f"{name}: {len(files)} files in {time.perf_counter() - started:.0f} s")
    return written


def reevaluate_heldout(runs_dir: str | os.PathLike, n_envs: int | None = None, log: Any = None) -> list[Path]:
    """Re-evaluate every finished run of a sweep on its held-out suite under the current protocol, evaluation only
    (no training): the final model (or the planner) and the best checkpoint, each on the grid of every held-out
    scenario under every noise condition and in the sonar-reliance diagnostic. Resumable: what is already of the
    current protocol is skipped, and every file is written atomically as soon as it is done.

    :param runs_dir: ``<reproduce output>/runs``
    :param n_envs: environments stepped side by side (``None``: one per episode, every episode in flight)
    :param log: called with one line of text per unit done (e.g. ``print``); ``None``: silent
    :return: the files written
    """
    written: list[Path] = []
    for run_dir, config, result in finished_runs(Path(runs_dir)):
        if int(config.get("n_heldout_scenarios", 0)) <= 0:
            continue
        units = ["final"] + (["best"] if (run_dir / "best_model.zip").is_file() else [])
        for which in units:
            started = time.perf_counter()
            files = heldout_evaluation_of(run_dir, config, result, which, n_envs)
            if which == "final" and files:
                result = json.loads((run_dir / "result.json").read_text())
            written += files
            if log is not None and files:
                elapsed = time.perf_counter() - started
                log(f"{run_dir.relative_to(Path(runs_dir))} {which}: {len(files)} files in {elapsed:.0f} s")
    return written


def best_heldout_records(
    runs_dir: Path, setting: NoiseSetting | None = None, methods: Collection[str] | None = None
) -> dict[str, Any]:
    """Run records whose ``"best"`` entry holds the summaries of ``best_heldout_evaluation.json`` and whose
    ``"best_sonar"`` entry the sonar reliance of ``best_heldout_sonar_reliance.json`` (planners, which have no
    checkpoints: their held-out entries); empty when no trained run has the file. Only the runs of ``setting``
    and of ``methods`` when they are given."""
    runs = finished_runs(runs_dir, setting, methods)
    records = {}
    for run_dir, _, result in runs:
        if (run_dir / BEST_HELDOUT_FILE).is_file():
            evaluations = json.loads((run_dir / BEST_HELDOUT_FILE).read_text())
            record = {**result, "best": {strategy: evaluation["summary"] for strategy, evaluation in evaluations.items()}}
            if (run_dir / BEST_HELDOUT_SONAR_FILE).is_file():
                sonar = json.loads((run_dir / BEST_HELDOUT_SONAR_FILE).read_text())
                record["best_sonar"] = {strategy: sonar_reliance_summary(evaluation) for strategy, evaluation in sonar.items()}
            records[str(run_dir.relative_to(runs_dir))] = record
    if records:
        for run_dir, _, result in runs:
            if not (run_dir / "best_model.zip").is_file() and result.get("heldout"):
                record = {**result, "best": result["heldout"]}
                if result.get("heldout_sonar"):
                    record["best_sonar"] = result["heldout_sonar"]
                records[str(run_dir.relative_to(runs_dir))] = record
    return records
