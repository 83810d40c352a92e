"""Periodic evaluation during training on a fixed navigation suite: :class:`NavigationEvalCallback`.

Used like Stable-Baselines3's ``EvalCallback``: every ``eval_freq`` environment steps the model is evaluated
with :func:`~sb3_driqn.navigation.evaluation.evaluate_navigation` on the same scenarios (15 by default, drawn once
from ``suite_seed``), with the same seeds and the same noise each time, for every strategy (greedy and
adaptive for IQN-family models, greedy otherwise). The episodes are batched: one environment per scenario by
default, so each step makes one ``predict`` for all the scenarios still running (the outcomes are those of an
evaluation one scenario at a time). Every metric is logged to the SB3 logger
(``eval/<strategy>/<metric>``, so TensorBoard shows it), appended to ``evaluations.npz`` and ``evaluations.csv``
(both rewritten atomically: an interruption leaves the previous files whole), and the best model by a chosen
metric is saved (atomically) to ``best_model.zip``. ``callback_on_new_best`` and ``callback_after_eval`` work
as in ``EvalCallback``; ``best_mean_reward`` holds the best score (the metric, negated for lower-is-better
metrics) so that ``StopTrainingOnRewardThreshold`` and ``StopTrainingOnNoModelImprovement`` work unchanged.

The evaluation history (:class:`EvaluationHistory`) can be loaded back (:func:`load_evaluations`) to plot
learning curves or to resume training (``resume=True``).
"""

from __future__ import annotations

import copy
import json
import math
import os
import time
import zipfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, EventCallback
from usv_nav.scenario import save_scenarios

from sb3_driqn.common.io import atomic_output_path, atomic_save_npz, atomic_write_csv, atomic_write_json
from sb3_driqn.navigation.evaluation import (
    VALUE_DIAGNOSTICS,
    NavigationEvaluation,
    evaluate_navigation,
    make_evaluation_env,
    start_value_diagnostics,
    wrapper_attribute,
)
from sb3_driqn.navigation.metrics import HIGHER_IS_BETTER, METRIC_NAMES, OUTCOMES, format_metric, metric_score
from sb3_driqn.navigation.strategies import default_strategies, resolve_strategy
from sb3_driqn.navigation.suites import evaluation_suite

__all__ = [
    "EVALUATIONS_FORMAT_VERSION",
    "EvaluationFileError",
    "EvaluationHistory",
    "NavigationEvalCallback",
    "load_evaluations",
]

EVALUATIONS_FORMAT_VERSION = 1
#: The files of the evaluation history in a training checkpoint (the names checkpoints have always had).
CHECKPOINT_EVALUATIONS_FILE = "evaluations.npz"
CHECKPOINT_EVALUATION_STATE_FILE = "evaluation_state.json"
_PER_EPISODE_FIELDS = ("outcomes", "lengths", "returns", "energies", "times", "noise_groups")


class EvaluationFileError(ValueError):
    """An evaluations file that cannot be read back (corrupt, truncated, or not written by this callback)."""


class EvaluationHistory:
    """The evaluations of one training run: per evaluation and strategy, the summary and the per-episode values.

    Saved as ``.npz`` with the keys ``timesteps`` (E,), ``strategies`` (S,), ``scenario_ids`` (N,),
    ``format_version``, and per strategy ``s``: ``s_SR``, ``s_CR``, ``s_TR``, ``s_FCR``, ``s_AT``, ``s_AE`` (E,)
    (NaN where undefined), ``s_outcomes`` (E, N) (0 success, 1 collision, 2 timeout), ``s_lengths``,
    ``s_returns`` (discounted), ``s_energies``, ``s_times``, ``s_noise_groups`` (-1 without noise), and the value
    diagnostics ``s_value_bias``, ``s_start_value``, ``s_action_gap`` (E,) (NaN for a policy without a Q-function,
    and in files written before they existed). The keys
    ``results`` and ``ep_lengths`` (of the first strategy) follow SB3's ``EvalCallback`` file, so rl_zoo3's plot
    scripts read it too.

    :param strategies: the strategies evaluated
    :param scenario_ids: the ids of the scenarios of the suite
    """

    def __init__(self, strategies: Sequence[str], scenario_ids: Sequence[int | str]) -> None:
        if not strategies:
            raise ValueError("strategies is empty: give at least one strategy")
        self.strategies = [str(strategy) for strategy in strategies]
        self.scenario_ids = [str(scenario_id) for scenario_id in scenario_ids]
        self.timesteps: list[int] = []
        self.metrics: dict[str, dict[str, list[float]]] = {s: {m: [] for m in METRIC_NAMES} for s in self.strategies}
        #: value diagnostics per strategy and evaluation (see :func:`~sb3_driqn.navigation.evaluation.start_value_diagnostics`)
        self.values: dict[str, dict[str, list[float]]] = {s: {v: [] for v in VALUE_DIAGNOSTICS} for s in self.strategies}
        self.episodes: dict[str, dict[str, list[np.ndarray]]] = {
            s: {f: [] for f in _PER_EPISODE_FIELDS} for s in self.strategies
        }

    def __len__(self) -> int:
        return len(self.timesteps)

    def append(
        self,
        timestep: int,
        evaluations: Mapping[str, NavigationEvaluation],
        values: Mapping[str, Mapping[str, float] | None] | None = None,
    ) -> None:
        """Add one evaluation (all strategies) made at ``timestep``, with its value diagnostics per strategy
        (``None`` or missing: NaN)."""
        missing = set(self.strategies) - set(evaluations)
        if missing:
            raise ValueError(f"evaluation at {timestep} lacks strategies {sorted(missing)}")
        if self.timesteps and timestep < self.timesteps[-1]:
            raise ValueError(f"timestep {timestep} is earlier than the last evaluation ({self.timesteps[-1]})")
        for strategy in self.strategies:
            evaluation = evaluations[strategy]
            if len(evaluation.episodes) != len(self.scenario_ids):
                raise ValueError(
                    f"evaluation of {strategy!r} has {len(evaluation.episodes)} episodes "
                    f"for {len(self.scenario_ids)} scenarios"
                )
            for metric in METRIC_NAMES:
                value = evaluation.summary[metric]
                self.metrics[strategy][metric].append(math.nan if value is None else float(value))
            episodes = evaluation.episodes
            columns = self.episodes[strategy]
            columns["outcomes"].append(np.array([OUTCOMES.index(e.outcome) for e in episodes], dtype=np.int8))
            columns["lengths"].append(np.array([e.length for e in episodes], dtype=np.int64))
            columns["returns"].append(np.array([e.discounted_return for e in episodes], dtype=np.float64))
            columns["energies"].append(np.array([e.energy for e in episodes], dtype=np.float64))
            columns["times"].append(np.array([e.time for e in episodes], dtype=np.float64))
            columns["noise_groups"].append(
                np.array([-1 if e.noise_group is None else e.noise_group for e in episodes], dtype=np.int64)
            )
            diagnostics = (values or {}).get(strategy) or {}
            for name in VALUE_DIAGNOSTICS:
                self.values[strategy][name].append(float(diagnostics.get(name, math.nan)))
        self.timesteps.append(int(timestep))

    def truncate(self, max_timestep: int) -> None:
        """Drop the evaluations made after ``max_timestep`` (when resuming from an earlier checkpoint)."""
        keep = sum(1 for timestep in self.timesteps if timestep <= max_timestep)
        self.timesteps = self.timesteps[:keep]
        for strategy in self.strategies:
            for values in (*self.metrics[strategy].values(), *self.values[strategy].values()):
                del values[keep:]
            for values in self.episodes[strategy].values():
                del values[keep:]

    def metric(self, strategy: str, metric: str) -> np.ndarray:
        """The curve of one metric for one strategy, shape (E,) (NaN where undefined)."""
        if strategy not in self.metrics:
            raise ValueError(f"strategy={strategy!r} was not evaluated; available: {self.strategies}")
        if metric not in HIGHER_IS_BETTER:
            raise ValueError(f"metric={metric!r} is not a summary metric; allowed: {', '.join(METRIC_NAMES)}")
        return np.asarray(self.metrics[strategy][metric], dtype=np.float64)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The arrays saved in the ``.npz`` file."""
        n_scenarios = len(self.scenario_ids)
        arrays: dict[str, np.ndarray] = {
            "format_version": np.array(EVALUATIONS_FORMAT_VERSION),
            "timesteps": np.asarray(self.timesteps, dtype=np.int64),
            "strategies": np.asarray(self.strategies, dtype=str),
            "scenario_ids": np.asarray(self.scenario_ids, dtype=str),
        }
        for strategy in self.strategies:
            for metric in METRIC_NAMES:
                arrays[f"{strategy}_{metric}"] = self.metric(strategy, metric)
            for name in VALUE_DIAGNOSTICS:
                arrays[f"{strategy}_{name}"] = np.asarray(self.values[strategy][name], dtype=np.float64)
            for name, rows in self.episodes[strategy].items():
                dtype = np.int8 if name == "outcomes" else (np.int64 if name in ("lengths", "noise_groups") else np.float64)
                arrays[f"{strategy}_{name}"] = np.stack(rows) if rows else np.zeros((0, n_scenarios), dtype=dtype)
        first = self.strategies[0]
        arrays["results"] = arrays[f"{first}_returns"]
        arrays["ep_lengths"] = arrays[f"{first}_lengths"]
        return arrays

    def csv_rows(self) -> list[dict[str, Any]]:
        """One row per evaluation and strategy (``n/a`` for undefined AT/AE)."""
        rows = []
        for position, timestep in enumerate(self.timesteps):
            for strategy in self.strategies:
                row: dict[str, Any] = {"timesteps": timestep, "strategy": strategy}
                for metric in METRIC_NAMES:
                    value = self.metrics[strategy][metric][position]
                    row[metric] = "n/a" if math.isnan(value) else repr(float(value))
                outcomes = self.episodes[strategy]["outcomes"][position]
                row["n_episodes"] = int(outcomes.size)
                row["n_success"] = int(np.sum(outcomes == 0))
                row["mean_length"] = repr(float(np.mean(self.episodes[strategy]["lengths"][position])))
                for name in VALUE_DIAGNOSTICS:
                    value = self.values[strategy][name][position]
                    row[name] = "n/a" if math.isnan(value) else repr(value)
                rows.append(row)
        return rows

    def save(self, npz_path: str | os.PathLike, csv_path: str | os.PathLike | None = None) -> None:
        """Write the ``.npz`` (and the ``.csv``) atomically."""
        atomic_save_npz(npz_path, **self.to_arrays())
        if csv_path is not None:
            fieldnames = ["timesteps", "strategy", *METRIC_NAMES, "n_episodes", "n_success", "mean_length", *VALUE_DIAGNOSTICS]
            atomic_write_csv(csv_path, self.csv_rows(), fieldnames=fieldnames)

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], where: str = "evaluations") -> EvaluationHistory:
        """Rebuild a history from the saved arrays (raises :class:`EvaluationFileError` when inconsistent)."""
        try:
            version = int(arrays["format_version"])
            if version != EVALUATIONS_FORMAT_VERSION:
                raise EvaluationFileError(
                    f"{where}: format_version {version}, this version reads {EVALUATIONS_FORMAT_VERSION}"
                )
            history = cls([str(s) for s in arrays["strategies"]], [str(i) for i in arrays["scenario_ids"]])
            timesteps = np.asarray(arrays["timesteps"], dtype=np.int64)
            n_evaluations, n_scenarios = len(timesteps), len(history.scenario_ids)
            for strategy in history.strategies:
                for metric in METRIC_NAMES:
                    values = np.asarray(arrays[f"{strategy}_{metric}"], dtype=np.float64)
                    if values.shape != (n_evaluations,):
                        raise EvaluationFileError(
                            f"{where}: {strategy}_{metric} has shape {values.shape}, expected ({n_evaluations},)"
                        )
                    history.metrics[strategy][metric] = values.tolist()
                for name in VALUE_DIAGNOSTICS:  # absent from files written before the value diagnostics: NaN
                    key = f"{strategy}_{name}"
                    values = np.asarray(arrays[key], dtype=np.float64) if key in arrays else np.full(n_evaluations, np.nan)
                    if values.shape != (n_evaluations,):
                        raise EvaluationFileError(f"{where}: {key} has shape {values.shape}, expected ({n_evaluations},)")
                    history.values[strategy][name] = values.tolist()
                for name in _PER_EPISODE_FIELDS:
                    values = np.asarray(arrays[f"{strategy}_{name}"])
                    if values.shape != (n_evaluations, n_scenarios):
                        raise EvaluationFileError(
                            f"{where}: {strategy}_{name} has shape {values.shape}, expected ({n_evaluations}, {n_scenarios})"
                        )
                    history.episodes[strategy][name] = list(values)
            history.timesteps = timesteps.tolist()
        except KeyError as error:
            raise EvaluationFileError(
                f"{where}: missing array {error.args[0]!r}; not an evaluations file of this package"
            ) from None
        return history


def load_evaluations(path: str | os.PathLike) -> EvaluationHistory:
    """Read an ``evaluations.npz`` written by :class:`NavigationEvalCallback`.

    :raises FileNotFoundError: no such file
    :raises EvaluationFileError: the file is corrupt, truncated or of another format
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no evaluations file at {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
        raise EvaluationFileError(
            f"{path} is not a readable evaluations file ({type(error).__name__}: {error}); "
            "delete or move it, or start with resume=False"
        ) from error
    return EvaluationHistory.from_arrays(arrays, where=str(path))


class NavigationEvalCallback(EventCallback):
    """Evaluate the model every ``eval_freq`` steps on a fixed navigation suite, log, save, keep the best model.

    :param scenarios: the suite (``None``: :func:`~sb3_driqn.navigation.suites.evaluation_suite` of ``n_scenarios``,
        ``suite_seed`` and ``env_kwargs``)
    :param n_scenarios: size of the drawn suite (15 in the paper)
    :param suite_seed: seed the suite is drawn from
    :param eval_seed: seed of :func:`evaluate_navigation` (scenario reset seeds and noise); default ``suite_seed``
    :param env_kwargs: arguments of :class:`usv_nav.MarineNavEnv` for the evaluation env
    :param noise: noise of the evaluation env (see :func:`~sb3_driqn.navigation.evaluation.noise_kwargs`), ``None``
        for clean observations
    :param strategies: strategies to evaluate; ``None``: ``("greedy", "adaptive")`` for models with
        ``supports_cvar``, ``("greedy",)`` otherwise
    :param eval_freq: evaluate whenever ``num_timesteps`` passes a multiple of ``eval_freq`` (environment
        steps over all training envs, unlike ``EvalCallback``'s calls; <= 0 disables)
    :param n_eval_envs: environments stepped side by side during an evaluation (one batched ``predict`` per step
        for the episodes in flight); ``None`` (default): one per episode, every scenario at once. The results do
        not depend on it
    :param log_path: folder of ``evaluations.npz``, ``evaluations.csv`` and ``eval_scenarios.json`` (``None``: no files)
    :param best_model_save_path: folder of ``best_model.zip`` and ``best_model.json`` (``None``: not saved)
    :param best_metric: metric that decides the best model (``SR``, ``CR``, ``TR``, ``FCR``, ``AT``, ``AE``)
    :param best_strategy: strategy whose metric decides (``None``: the first strategy)
    :param tie_break_metric: metric that breaks ties of ``best_metric`` (``None``: a tie is no improvement)
    :param callback_on_new_best: called when a new best model is found (e.g. ``StopTrainingOnRewardThreshold``;
        the threshold applies to the score ``best_mean_reward``)
    :param callback_after_eval: called after every evaluation (e.g. ``StopTrainingOnNoModelImprovement``)
    :param gamma: discount of the FCR
    :param max_episode_steps: cut evaluation episodes earlier (timeouts); ``None``: the env's limit
    :param noise_groups: noise condition per scenario (``"round_robin"``, the default: a fixed condition per
        scenario, see :func:`~sb3_driqn.navigation.evaluation.assign_noise_groups`), or ``"all"``: every scenario under
        every condition (J times the episodes; the history then has one column per (scenario, condition) pair,
        named ``"<scenario>/<condition index>"``)
    :param deterministic: deterministic actions during evaluation
    :param resume: continue an existing ``evaluations.npz`` in ``log_path`` (evaluations after the model's
        ``num_timesteps`` are dropped; the best score is restored) instead of starting a new one
    :param env_factory: builds the evaluation env instead of ``env_kwargs``/``noise``
    :param verbose: 0 silent, 1 one line per evaluation and strategy
    """

    def __init__(
        self,
        scenarios: Sequence[Any] | None = None,
        n_scenarios: int = 15,
        suite_seed: int = 0,
        eval_seed: int | None = None,
        env_kwargs: Mapping[str, Any] | None = None,
        noise: Any = None,
        strategies: Sequence[str] | None = None,
        eval_freq: int = 10_000,
        n_eval_envs: int | None = None,
        log_path: str | os.PathLike | None = None,
        best_model_save_path: str | os.PathLike | None = None,
        best_metric: str = "SR",
        best_strategy: str | None = None,
        tie_break_metric: str | None = "FCR",
        callback_on_new_best: BaseCallback | None = None,
        callback_after_eval: BaseCallback | None = None,
        gamma: float = 0.99,
        max_episode_steps: int | None = None,
        noise_groups: str | Sequence[int] = "round_robin",
        deterministic: bool = True,
        resume: bool = False,
        env_factory: Callable[[], gym.Env] | None = None,
        verbose: int = 1,
    ) -> None:
        super().__init__(callback_after_eval, verbose=verbose)
        self.callback_on_new_best = callback_on_new_best
        if callback_on_new_best is not None:
            callback_on_new_best.parent = self
        for name, metric in (("best_metric", best_metric), ("tie_break_metric", tie_break_metric)):
            if metric is not None and metric not in HIGHER_IS_BETTER:
                raise ValueError(f"{name}={metric!r} is not a summary metric; allowed: {', '.join(METRIC_NAMES)}")
        if n_eval_envs is not None and (
            isinstance(n_eval_envs, bool) or not isinstance(n_eval_envs, int | np.integer) or n_eval_envs < 1
        ):
            raise ValueError(f"n_eval_envs={n_eval_envs!r} must be a positive integer or None (one per episode)")
        if isinstance(eval_freq, bool) or not isinstance(eval_freq, int | np.integer):
            raise ValueError(f"eval_freq={eval_freq!r} must be an integer (<= 0 disables evaluation)")
        if scenarios is None:
            scenarios = evaluation_suite(n_scenarios, seed=suite_seed, **dict(env_kwargs or {}))
        self.scenarios = list(scenarios)
        if not self.scenarios:
            raise ValueError("scenarios is empty: give at least one scenario, or None to draw n_scenarios")
        self.suite_seed = int(suite_seed)
        self.eval_seed = self.suite_seed if eval_seed is None else int(eval_seed)
        self.env_kwargs = dict(env_kwargs or {})
        self.noise = noise
        self.requested_strategies = None if strategies is None else list(strategies)
        self.strategies: list[str] = []
        self.eval_freq = int(eval_freq)
        self.n_eval_envs = None if n_eval_envs is None else int(n_eval_envs)
        self.log_path = None if log_path is None else Path(log_path)
        self.best_model_save_path = None if best_model_save_path is None else Path(best_model_save_path)
        self.best_metric = best_metric
        self.best_strategy = best_strategy
        self.tie_break_metric = tie_break_metric
        self.gamma = gamma
        self.max_episode_steps = max_episode_steps
        self.noise_groups = noise_groups
        self.deterministic = deterministic
        self.resume = resume
        self.env_factory = env_factory
        self.best_mean_reward = -math.inf
        self.last_mean_reward = -math.inf
        self.best_key: tuple[float, float] = (-math.inf, -math.inf)
        self.history: EvaluationHistory | None = None
        self.last_evaluations: dict[str, NavigationEvaluation] = {}
        self._next_evaluation = 0
        self._restored_history: EvaluationHistory | None = None

    # -- files -------------------------------------------------------------------------------------------------------
    @property
    def evaluations_path(self) -> Path | None:
        return None if self.log_path is None else self.log_path / "evaluations.npz"

    @property
    def csv_path(self) -> Path | None:
        return None if self.log_path is None else self.log_path / "evaluations.csv"

    def _scenario_ids(self) -> list[str]:
        """One id per evaluation episode: the scenario's, or ``"<scenario>/<condition index>"`` on the grid."""
        ids = []
        for index, scenario in enumerate(self.scenarios):
            name = getattr(scenario, "name", None)
            if name is None and isinstance(scenario, Mapping):
                name = scenario.get("name")
            ids.append(str(index if name is None else name))
        if not (isinstance(self.noise_groups, str) and self.noise_groups == "all"):
            return ids
        n_groups = self._n_noise_groups()
        if n_groups is None:
            return ids
        return [f"{scenario_id}/{group}" for scenario_id in ids for group in range(n_groups)]

    def _n_noise_groups(self) -> int | None:
        """The number of noise conditions of the evaluation environment (``None`` without noise)."""
        env = self.env_factory() if self.env_factory is not None else make_evaluation_env(self.env_kwargs, self.noise)
        try:
            n_groups = wrapper_attribute(env, "n_groups")
        finally:
            env.close()
        return None if n_groups is None else int(n_groups)

    def _init_callback(self) -> None:
        # BaseCallback refreshes num_timesteps only in on_step; a resumed model starts from its own count.
        self.num_timesteps = self.model.num_timesteps
        if self.requested_strategies is None:
            self.strategies = default_strategies(self.model)
        else:
            self.strategies = list(dict.fromkeys(self.requested_strategies))
            if not self.strategies:
                raise ValueError("strategies is empty: give at least one of 'greedy', 'adaptive' (or None)")
        for strategy in self.strategies:
            resolve_strategy(self.model, strategy)  # unknown names and CVaR strategies on DQN fail here, not mid-run
        if self.best_strategy is None:
            self.best_strategy = self.strategies[0]
        elif self.best_strategy not in self.strategies:
            raise ValueError(f"best_strategy={self.best_strategy!r} is not among the evaluated strategies {self.strategies}")

        self.history = EvaluationHistory(self.strategies, self._scenario_ids())
        if self.log_path is not None:
            self.log_path.mkdir(parents=True, exist_ok=True)
        if self.resume and self._restored_history is not None:
            self._resume_history(self._restored_history, where="the restored evaluation history")
            self._restored_history = None
            if self.log_path is not None:  # the files on disk may hold evaluations the interrupted run made later
                self.history.save(self.evaluations_path, self.csv_path)
        elif self.resume and self.log_path is not None and self.evaluations_path.exists():
            self._resume_history(load_evaluations(self.evaluations_path), where=str(self.evaluations_path))
        if self.log_path is not None:
            save_scenarios(self.scenarios, self.log_path / "eval_scenarios.json")
        if self.best_model_save_path is not None:
            self.best_model_save_path.mkdir(parents=True, exist_ok=True)
        if self.callback_on_new_best is not None:
            self.callback_on_new_best.init_callback(self.model)
        self._next_evaluation = self._following_evaluation(self.num_timesteps)

    def restore_history(self, history: EvaluationHistory) -> None:
        """Continue ``history`` (e.g. the one saved in a training checkpoint) instead of ``evaluations.npz``.

        Used at the next ``init_callback`` (``learn``): the history is truncated to the model's ``num_timesteps``,
        the best score is recomputed from it, and it is written to ``log_path`` at once. Sets ``resume=True``.

        :param history: the evaluations to continue (not modified)
        """
        if not isinstance(history, EvaluationHistory):
            raise ValueError(f"history must be an EvaluationHistory, got {type(history).__name__}")
        self._restored_history = copy.deepcopy(history)
        self.resume = True

    def _resume_history(self, loaded: EvaluationHistory, where: str) -> None:
        if loaded.scenario_ids != self.history.scenario_ids or loaded.strategies != self.history.strategies:
            raise EvaluationFileError(
                f"{where} was written for scenarios {loaded.scenario_ids} and strategies "
                f"{loaded.strategies}, not {self.history.scenario_ids} and {self.history.strategies}; use another log_path"
            )
        loaded.truncate(self.num_timesteps)
        self.history = loaded
        for position in range(len(loaded)):
            key = self._key(lambda metric, p=position: loaded.metrics[self.best_strategy][metric][p])
            if key > self.best_key:
                self.best_key = key
        self.best_mean_reward = self.best_key[0]
        if len(loaded):
            self.last_mean_reward = metric_score(self.best_metric, loaded.metrics[self.best_strategy][self.best_metric][-1])

    def _following_evaluation(self, timestep: int) -> int:
        return (timestep // self.eval_freq + 1) * self.eval_freq if self.eval_freq > 0 else math.inf

    def _key(self, value_of: Callable[[str], float | None]) -> tuple[float, float]:
        primary = metric_score(self.best_metric, value_of(self.best_metric))
        secondary = metric_score(self.tie_break_metric, value_of(self.tie_break_metric)) if self.tie_break_metric else 0.0
        return (primary, secondary)

    # -- evaluation ----------------------------------------------------------------------------------------------------
    def evaluate(self) -> dict[str, NavigationEvaluation]:
        """Evaluate the model now for every strategy (no logging, no files)."""
        return {
            strategy: evaluate_navigation(
                self.model,
                self.scenarios,
                env_kwargs=None if self.env_factory is not None else self.env_kwargs,
                noise=None if self.env_factory is not None else self.noise,
                strategy=strategy,
                seed=self.eval_seed,
                n_envs=self.n_eval_envs,
                noise_groups=self.noise_groups,
                gamma=self.gamma,
                max_episode_steps=self.max_episode_steps,
                deterministic=self.deterministic,
                env_factory=self.env_factory,
            )
            for strategy in self.strategies
        }

    def _on_step(self) -> bool:
        if self.num_timesteps < self._next_evaluation:
            return True
        self._next_evaluation = self._following_evaluation(self.num_timesteps)
        started = time.perf_counter()
        evaluations = self.evaluate()
        self.last_evaluations = evaluations
        values = {strategy: start_value_diagnostics(self.model, evaluation) for strategy, evaluation in evaluations.items()}
        self.history.append(self.num_timesteps, evaluations, values)
        if self.log_path is not None:
            self.history.save(self.evaluations_path, self.csv_path)

        reference = "greedy" if "greedy" in evaluations else self.strategies[0]  # the one logged as eval/value_bias
        for strategy, evaluation in evaluations.items():
            summary = evaluation.summary
            for metric in METRIC_NAMES:
                if summary[metric] is not None:  # AT/AE are undefined without a success: nothing to plot
                    self.logger.record(f"eval/{strategy}/{metric}", float(summary[metric]))
            self.logger.record(f"eval/{strategy}/mean_ep_length", float(summary["mean_length"]))
            for name, value in (values[strategy] or {}).items():
                self.logger.record(f"eval/{strategy}/{name}", value)
                if strategy == reference:
                    self.logger.record(f"eval/{name}", value)
            if self.verbose >= 1:
                print(
                    f"Eval num_timesteps={self.num_timesteps} {strategy}: "
                    + ", ".join(f"{metric}={format_metric(summary[metric])}" for metric in METRIC_NAMES)
                )
        self.logger.record("eval/time_s", time.perf_counter() - started)
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(self.num_timesteps)

        best_summary = evaluations[self.best_strategy].summary
        self.last_mean_reward = metric_score(self.best_metric, best_summary[self.best_metric])
        continue_training = True
        key = self._key(best_summary.get)
        if key > self.best_key:
            self.best_key = key
            self.best_mean_reward = key[0]
            if self.verbose >= 1:
                print(f"New best {self.best_strategy} {self.best_metric}: {format_metric(best_summary[self.best_metric])}")
            self._save_best_model(best_summary)
            if self.callback_on_new_best is not None:
                continue_training = self.callback_on_new_best.on_step()
        if self.callback is not None:
            continue_training = continue_training and self._on_event()
        return continue_training

    def _save_best_model(self, summary: Mapping[str, Any]) -> None:
        if self.best_model_save_path is None:
            return
        with atomic_output_path(self.best_model_save_path / "best_model.zip") as temporary:
            self.model.save(temporary)
        atomic_write_json(
            self.best_model_save_path / "best_model.json",
            {
                "timesteps": self.num_timesteps,
                "strategy": self.best_strategy,
                "metric": self.best_metric,
                "summary": {metric: summary[metric] for metric in METRIC_NAMES},
            },
        )

    # -- the state hook of training checkpoints (sb3_driqn.common.checkpoint.CheckpointState) -------------------------
    def save_checkpoint_state(self, directory: Path) -> dict[str, Any] | None:
        """Write the evaluation history into a checkpoint's ``directory``: ``evaluations.npz`` and
        ``evaluation_state.json`` (the manifest's ``"evaluation"`` entry, returned); nothing before ``learn``."""
        if self.history is None:
            return None
        state = {
            "log_path": None if self.log_path is None else str(self.log_path),
            "n_evaluations": len(self.history),
            "timesteps": list(self.history.timesteps),
            "best_key": list(self.best_key),
            "eval_freq": self.eval_freq,
        }
        self.history.save(Path(directory) / CHECKPOINT_EVALUATIONS_FILE)
        (Path(directory) / CHECKPOINT_EVALUATION_STATE_FILE).write_text(json.dumps(state) + "\n")
        return state

    def checkpoint_state_files(self) -> tuple[str, ...]:
        """The files :meth:`save_checkpoint_state` writes (their sizes and SHA-256 go into the manifest)."""
        return (CHECKPOINT_EVALUATIONS_FILE, CHECKPOINT_EVALUATION_STATE_FILE) if self.history is not None else ()

    def restore_checkpoint_state(self, directory: Path) -> None:
        """Continue the evaluation history of a checkpoint's ``directory`` at the next ``learn`` (``resume=True``)."""
        self.resume = True
        path = Path(directory) / CHECKPOINT_EVALUATIONS_FILE
        if path.is_file():
            self.restore_history(load_evaluations(path))

    def update_child_locals(self, locals_: dict[str, Any]) -> None:
        if self.callback is not None:
            self.callback.update_locals(locals_)
