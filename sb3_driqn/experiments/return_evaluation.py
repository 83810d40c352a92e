"""The evaluation of a run on any Gymnasium environment that is not the navigation simulator: Stable-Baselines3's own
measure, the mean and standard deviation of the episode return over ``n`` episodes (``EvalCallback``'s).

:class:`ReturnEvalCallback` evaluates every ``eval_freq`` steps, greedily (the only strategy that applies off the
navigation task: the adaptive strategies read the simulator's sonar) with
:func:`stable_baselines3.common.evaluation.evaluate_policy`, on episodes seeded from one seed, so that every
evaluation sees the same episode starts. It writes the run's usual files: ``evaluations.npz`` in ``EvalCallback``'s
layout (``timesteps`` (E,), ``results`` and ``ep_lengths`` (E, n)) plus ``strategies``, ``evaluations.csv`` (one row
per evaluation) and ``best_model.zip``; its history goes into the training checkpoints (the state hook of
:mod:`sb3_driqn.common.checkpoint`). :func:`return_evaluation` is the final evaluation (``final_evaluation.json``).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import EventCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_driqn.common.io import atomic_output_path, atomic_save_npz, atomic_write_csv

__all__ = ["RETURN_STRATEGIES", "ReturnEvalCallback", "return_evaluation", "return_summary"]

#: The strategies that apply to a model on an environment other than the navigation simulator.
RETURN_STRATEGIES = ("greedy",)
_STATE_FILE = "return_evaluation_state.json"
_HISTORY_FILE = "evaluations.npz"


def return_summary(returns: Any, lengths: Any) -> dict[str, float]:
    """``mean_reward``, ``std_reward`` (as ``evaluate_policy``), ``mean_ep_length`` and ``n_episodes``."""
    returns, lengths = np.asarray(returns, dtype=float), np.asarray(lengths, dtype=float)
    return {
        "mean_reward": float(returns.mean()),
        "std_reward": float(returns.std()),
        "mean_ep_length": float(lengths.mean()),
        "n_episodes": int(returns.size),
    }


def return_evaluation(model: Any, env_factory: Callable[[], Any], n_episodes: int, seed: int) -> dict[str, Any]:
    """``{"greedy": {"summary": ..., "episodes": [{"return", "length"}, ...]}}``: ``n_episodes`` greedy episodes,
    seeded from ``seed``.

    :param model: an SB3 model
    :param env_factory: builds one evaluation environment
    :param n_episodes: episodes (>= 1)
    :param seed: the seed of the episodes
    """
    env = DummyVecEnv([lambda: Monitor(env_factory())])  # Monitor: the episodes' own returns, whatever the wrappers
    try:
        env.seed(seed)
        returns, lengths = evaluate_policy(
            model, env, n_eval_episodes=n_episodes, deterministic=True, return_episode_rewards=True
        )
    finally:
        env.close()
    episodes = [{"return": float(value), "length": int(length)} for value, length in zip(returns, lengths)]
    return {"greedy": {"summary": return_summary(returns, lengths), "episodes": episodes}}


class ReturnEvalCallback(EventCallback):
    """Every ``eval_freq`` steps, the mean return of ``n_episodes`` greedy episodes (``EvalCallback``'s measure).

    :param env_factory: builds the evaluation environment
    :param eval_freq: steps between evaluations (> 0): whenever the run's ``num_timesteps`` passes a multiple of it
        (with several training environments a step of them all adds ``n_envs``)
    :param n_episodes: episodes per evaluation
    :param seed: the seed of the evaluation episodes (the same starts at every evaluation)
    :param log_path: folder of ``evaluations.npz``, ``evaluations.csv`` and ``best_model.zip`` (``None``: no files)
    :param resume: continue the ``evaluations.npz`` in ``log_path`` (its evaluations after the model's step count
        are dropped), as a resumed or extended run does
    :param verbose: print each evaluation
    """

    def __init__(
        self,
        env_factory: Callable[[], Any],
        eval_freq: int,
        n_episodes: int,
        seed: int,
        log_path: str | Path | None = None,
        resume: bool = False,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose=verbose)
        if n_episodes < 1:
            raise ValueError(f"n_episodes={n_episodes!r} must be a positive integer")
        self.env_factory, self.eval_freq, self.n_episodes, self.seed = env_factory, int(eval_freq), int(n_episodes), seed
        self.log_path = None if log_path is None else Path(log_path)
        self.resume = resume
        self.timesteps: list[int] = []
        self.results: list[list[float]] = []
        self.ep_lengths: list[list[int]] = []
        self.best_mean_reward = -np.inf
        self._restored: dict[str, Any] | None = None

    def _load(self, arrays: Any, max_timestep: int) -> None:
        keep = [index for index, step in enumerate(arrays["timesteps"]) if int(step) <= max_timestep]
        self.timesteps = [int(arrays["timesteps"][index]) for index in keep]
        self.results = [[float(value) for value in arrays["results"][index]] for index in keep]
        self.ep_lengths = [[int(value) for value in arrays["ep_lengths"][index]] for index in keep]
        self.best_mean_reward = max((float(np.mean(row)) for row in self.results), default=-np.inf)

    def _init_callback(self) -> None:
        if self._restored is not None:
            self._load(self._restored, self.model.num_timesteps)
        elif self.resume and self.log_path is not None and (self.log_path / _HISTORY_FILE).is_file():
            with np.load(self.log_path / _HISTORY_FILE) as arrays:
                self._load({key: arrays[key] for key in ("timesteps", "results", "ep_lengths")}, self.model.num_timesteps)
        if self.log_path is not None:
            self.log_path.mkdir(parents=True, exist_ok=True)

    def _arrays(self) -> dict[str, np.ndarray]:
        return {
            "timesteps": np.asarray(self.timesteps, dtype=np.int64),
            "results": np.asarray(self.results, dtype=float).reshape(len(self.timesteps), self.n_episodes),
            "ep_lengths": np.asarray(self.ep_lengths, dtype=np.int64).reshape(len(self.timesteps), self.n_episodes),
            "strategies": np.asarray(RETURN_STRATEGIES),
        }

    def _save(self) -> None:
        if self.log_path is None:
            return
        atomic_save_npz(self.log_path / _HISTORY_FILE, **self._arrays())
        rows = [
            {"timestep": step, "strategy": "greedy", **return_summary(returns, lengths)}
            for step, returns, lengths in zip(self.timesteps, self.results, self.ep_lengths)
        ]
        fields = ["timestep", "strategy", "mean_reward", "std_reward", "mean_ep_length", "n_episodes"]
        atomic_write_csv(self.log_path / "evaluations.csv", rows, fieldnames=fields)

    def _on_step(self) -> bool:
        # when the run's step count passes a multiple of eval_freq (a call steps every training env: with one, at the
        # multiples themselves), so that a resumed run keeps the grid
        step = self.training_env.num_envs if self.training_env is not None else 1
        if self.eval_freq <= 0 or self.num_timesteps // self.eval_freq <= (self.num_timesteps - step) // self.eval_freq:
            return True
        evaluation = return_evaluation(self.model, self.env_factory, self.n_episodes, self.seed)["greedy"]
        summary = evaluation["summary"]
        self.timesteps.append(int(self.num_timesteps))
        self.results.append([episode["return"] for episode in evaluation["episodes"]])
        self.ep_lengths.append([episode["length"] for episode in evaluation["episodes"]])
        self.logger.record("eval/mean_reward", summary["mean_reward"])
        self.logger.record("eval/std_reward", summary["std_reward"])
        self.logger.record("eval/mean_ep_length", summary["mean_ep_length"])
        if self.verbose:
            print(
                f"Eval num_timesteps={self.num_timesteps}, episode_reward={summary['mean_reward']:.2f} "
                f"+/- {summary['std_reward']:.2f}"
            )
        if summary["mean_reward"] > self.best_mean_reward:
            self.best_mean_reward = summary["mean_reward"]
            if self.log_path is not None:
                with atomic_output_path(self.log_path / "best_model.zip") as temporary:
                    self.model.save(temporary)
        self._save()
        self.logger.dump(self.num_timesteps)
        return True

    # -- the state hook of training checkpoints (sb3_driqn.common.checkpoint.CheckpointState) -------------------------
    def save_checkpoint_state(self, directory: Path) -> dict[str, Any] | None:
        """Write the evaluation history into a checkpoint's ``directory``; the manifest's ``"evaluation"`` entry."""
        atomic_save_npz(Path(directory) / _HISTORY_FILE, **self._arrays())
        state = {"kind": "return", "n_evaluations": len(self.timesteps), "timesteps": list(self.timesteps)}
        (Path(directory) / _STATE_FILE).write_text(json.dumps(state) + "\n")
        return state

    def checkpoint_state_files(self) -> tuple[str, ...]:
        """The files :meth:`save_checkpoint_state` writes."""
        return (_HISTORY_FILE, _STATE_FILE)

    def restore_checkpoint_state(self, directory: Path) -> None:
        """Continue the checkpoint's evaluation history at the next ``learn``."""
        path = Path(directory) / _HISTORY_FILE
        if path.is_file():
            with np.load(path) as arrays:
                self._restored = {key: arrays[key] for key in ("timesteps", "results", "ep_lengths")}
