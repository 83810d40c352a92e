"""The shared code of the learning benchmarks: hyperparameters, one run with periodic evaluation, checkpointed
resumption, the results files and their statistics and figure.

``bench_iqn_vs_qrdqn.py`` (IQN against sb3-contrib's QR-DQN) and the studies built on its runs
(``bench_iqn_candidates.py``, ``bench_iqn_grad_norm.py``, ``bench_iqn_action_noise.py``,
``bench_iqn_activation_scale.py``) import this module as ``benchmarks._harness``; so do their tests (pytest runs
from the repository root, ``python -m pytest``). A script run as ``python benchmarks/<script>.py`` has no package
(``__package__`` is empty) and first puts the repository root on ``sys.path``, so that ``benchmarks`` is found by
its name there too and every importer shares one module.

The hyperparameters are not restated here where the package ships them: CartPole-v1's are read from the packaged
``sb3_driqn/hyperparams/iqn.yml`` (:func:`sb3_driqn.hyperparams.load_hyperparams`, :func:`model_arguments`),
which holds rl-baselines3-zoo's tuned QR-DQN entry; Acrobot-v1 has no packaged entry, so its zoo values and
QR-DQN's own ``n_quantiles`` stay written out below. :func:`packaged_arguments` gives the navigation benchmarks
the packaged entry of an algorithm.
"""

from __future__ import annotations

import inspect
import json
import os
import pickle
import shutil
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cloudpickle
import numpy as np
from sb3_contrib import QRDQN
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

import sb3_driqn
from sb3_driqn import IQN
from sb3_driqn.common.checkpoint import (
    CheckpointError,
    TrainingCheckpointCallback,
    checkpoint_summary,
    find_checkpoint,
    resume_training,
)
from sb3_driqn.common.io import atomic_output_path, atomic_write_bytes, atomic_write_json
from sb3_driqn.hyperparams import ModelArguments, load_hyperparams, model_arguments

BENCHMARKS = Path(__file__).resolve().parent
RESULTS_DIR = BENCHMARKS / "results"
#: the results of ``bench_iqn_vs_qrdqn.py``: the default IQN and QR-DQN runs the other studies compare with
IQN_VS_QRDQN_RESULTS = RESULTS_DIR / "iqn_vs_qrdqn.json"
ALGORITHMS = ("IQN", "QRDQN")


def packaged_arguments(algo: str, env_id: str, overrides: Mapping[str, Any] | None = None) -> ModelArguments:
    """The packaged hyperparameters of ``algo`` (``"iqn"``, ``"driqn"``, ...) for ``env_id``, as constructor
    arguments (``sb3_driqn/hyperparams/<algo>.yml``, converted as ``sb3-driqn train`` converts them).

    :param algo: the algorithm of the packaged file
    :param env_id: the entry
    :param overrides: values replacing the entry's (what a short benchmark cannot afford)
    """
    return model_arguments(load_hyperparams(algo, env_id), overrides)


def _zoo_entry_from_package(env_id: str, n_quantiles: int) -> dict[str, Any]:
    """A packaged ``iqn.yml`` entry in the benchmark's flat form: ``n_timesteps``, the constructor arguments,
    ``net_arch`` (from ``policy_kwargs``) and QR-DQN's ``n_quantiles``."""
    arguments = packaged_arguments("iqn", env_id)
    kwargs = dict(arguments.kwargs)
    policy_kwargs = kwargs.pop("policy_kwargs")
    if set(policy_kwargs) != {"net_arch"}:
        raise ValueError(f"iqn.yml's {env_id} policy_kwargs {policy_kwargs}: the benchmark expects net_arch alone")
    return dict(n_timesteps=arguments.n_timesteps, **kwargs, net_arch=list(policy_kwargs["net_arch"]), n_quantiles=n_quantiles)


#: rl-baselines3-zoo ``hyperparams/qrdqn.yml`` (read at commit 22e3ff2450fd92033f7f032915e1f64894a09584), both
#: entries marked "Tuned" there; ``n_quantiles`` is QR-DQN's only (its ``policy_kwargs``). CartPole-v1's entry is
#: the packaged ``iqn.yml``'s (the same numbers); the stored ``settings`` of the results files compare equal to it.
ZOO_QRDQN: dict[str, dict[str, Any]] = {
    "CartPole-v1": _zoo_entry_from_package("CartPole-v1", n_quantiles=10),
    "Acrobot-v1": dict(
        n_timesteps=100_000,
        learning_rate=6.3e-4,
        batch_size=128,
        buffer_size=50_000,
        learning_starts=0,
        gamma=0.99,
        target_update_interval=250,
        train_freq=4,
        gradient_steps=-1,
        exploration_fraction=0.12,
        exploration_final_eps=0.1,
        net_arch=[256, 256],
        n_quantiles=25,
    ),
}
EVAL_FREQ = {"CartPole-v1": 2500, "Acrobot-v1": 5000}
EVAL_EPISODES = 10


def settings(algorithm: str, env_id: str) -> dict[str, Any]:
    """Everything that defines a run apart from its seed, the network included (stored with each entry; an entry
    whose settings differ from these is run again)."""
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm={algorithm!r}; allowed: {ALGORITHMS}")
    if env_id not in ZOO_QRDQN:
        raise ValueError(f"env_id={env_id!r}; allowed: {sorted(ZOO_QRDQN)}")
    cls = IQN if algorithm == "IQN" else QRDQN
    zoo_set = set(ZOO_QRDQN[env_id]) - ({"n_quantiles"} if algorithm == "IQN" else set())
    # The algorithm's own defaults for what the zoo entry leaves unset (so that changed IQN defaults rerun the entry)
    defaults = {
        name: repr(parameter.default)
        for name, parameter in inspect.signature(cls.__init__).parameters.items()
        if parameter.default is not inspect.Parameter.empty and name not in zoo_set and not name.startswith("_")
    }
    model = make_model(algorithm, env_id, seed=0)
    optimizer = model.policy.optimizer
    return dict(
        algorithm=algorithm,
        env_id=env_id,
        hyperparameters=ZOO_QRDQN[env_id],
        defaults=defaults,
        # set by the algorithm rather than by a signature default (QR-DQN's and IQN's Adam eps = 0.01 / batch size)
        optimizer=dict(name=type(optimizer).__name__, eps=optimizer.defaults.get("eps")),
        network=str(model.policy.quantile_net),
        eval_freq=EVAL_FREQ[env_id],
        eval_episodes=EVAL_EPISODES,
        sb3_driqn=sb3_driqn.__version__,
    )


def make_model(algorithm: str, env_id: str, seed: int, **iqn_arguments: Any) -> Any:
    """The model of one run; ``iqn_arguments`` change IQN's (the variants of ``bench_iqn_candidates.py``)."""
    zoo = dict(ZOO_QRDQN[env_id])
    zoo.pop("n_timesteps")
    net_arch, n_quantiles = zoo.pop("net_arch"), zoo.pop("n_quantiles")
    env = make_vec_env(env_id, n_envs=1, seed=seed)
    if algorithm == "QRDQN":
        return QRDQN("MlpPolicy", env, policy_kwargs=dict(net_arch=net_arch, n_quantiles=n_quantiles), seed=seed, **zoo)
    return IQN("MlpPolicy", env, policy_kwargs=dict(net_arch=net_arch), seed=seed, **{**zoo, **iqn_arguments})


class PeriodicEvaluation(BaseCallback):
    """Evaluate every ``eval_freq`` environment steps on deterministic episodes; keep (step, mean return)."""

    def __init__(self, eval_env: Any, eval_freq: int, eval_episodes: int):
        super().__init__()
        self.eval_env = eval_env
        self.eval_freq = eval_freq
        self.eval_episodes = eval_episodes
        self.steps: list[int] = []
        self.returns: list[float] = []

    def _on_step(self) -> bool:
        if self.num_timesteps % self.eval_freq == 0:
            mean_return, _ = evaluate_policy(self.model, self.eval_env, n_eval_episodes=self.eval_episodes, deterministic=True)
            self.steps.append(int(self.num_timesteps))
            self.returns.append(float(mean_return))
        return True


def run(algorithm: str, env_id: str, seed: int, checkpoint_dir: Path | None = None) -> dict[str, Any]:
    """Train one model and return its results entry (checkpointed in ``checkpoint_dir``, resumed from it if there)."""
    model = make_model(algorithm, env_id, seed)
    run_settings = settings(algorithm, env_id)
    return dict(
        settings=run_settings,
        source=source_state(),
        seed=seed,
        **train_with_evaluation(model, env_id, seed, checkpoint_dir=checkpoint_dir, run_settings=run_settings),
        load_average_at_end=list(os.getloadavg()),
    )


#: environment steps between the checkpoints of a run (``--checkpoints``): a killed run loses at most this many
CHECKPOINT_FREQ = 10_000
#: where ``--checkpoints`` keeps the checkpoints of unfinished runs (one directory per run, removed once it is recorded)
CHECKPOINTS = Path(__file__).resolve().parent / "results" / "checkpoints"
CHECKPOINTS_HELP = (
    f"checkpoint each run every {CHECKPOINT_FREQ} steps under benchmarks/results/checkpoints/, and resume an "
    "interrupted run from there (same result as an uninterrupted run)"
)


class EvaluationCheckpoint(TrainingCheckpointCallback):
    """A training checkpoint that also keeps the benchmark's :class:`PeriodicEvaluation`: its steps and returns, its
    evaluation environment (pickled, so that the next evaluation episodes are the same ones) and the wall time so far.

    Before each checkpoint ``checkpoint_<t>`` the evaluation goes atomically into ``evaluation_<t>.pkl`` beside the
    checkpoints' directory, so a checkpoint on disk always has its evaluation (an evaluation file without a checkpoint,
    left by a kill between the two writes, is never read).
    """

    def __init__(self, save_freq: int, run_dir: Path, evaluation: PeriodicEvaluation, wall_seconds_before: float):
        super().__init__(save_freq, run_dir / "checkpoints", keep_last=1, save_on_training_end=False)
        self.run_dir = run_dir
        self.evaluation = evaluation
        self.wall_seconds_before = wall_seconds_before
        self.resumed_at: list[int] = []
        self.started = time.perf_counter()

    def wall_seconds(self) -> float:
        return self.wall_seconds_before + time.perf_counter() - self.started

    def save(self, reason: str = "periodic", update_latest: bool | None = None) -> Path:
        steps = int(self.model.num_timesteps)
        state = dict(
            steps=list(self.evaluation.steps),
            returns=list(self.evaluation.returns),
            eval_env=self.evaluation.eval_env,
            wall_seconds=self.wall_seconds(),
            resumed_at=list(self.resumed_at),
        )
        atomic_write_bytes(self.run_dir / f"evaluation_{steps}.pkl", cloudpickle.dumps(state))
        path = super().save(reason, update_latest)
        for old in self.run_dir.glob("evaluation_*.pkl"):
            if old.name != f"evaluation_{steps}.pkl":
                old.unlink(missing_ok=True)
        return path


def resumable(run_dir: Path, run_settings: dict[str, Any]) -> tuple[Path, int, dict[str, Any]] | None:
    """The latest checkpoint of ``run_dir``, its step count and its evaluation state, if the run there has
    ``run_settings``."""
    try:
        stored = json.loads((run_dir / "run.json").read_text())
        checkpoint = find_checkpoint(run_dir / "checkpoints")
        steps = int(checkpoint_summary(checkpoint)["num_timesteps"])
        with open(run_dir / f"evaluation_{steps}.pkl", "rb") as handle:
            state = pickle.load(handle)
    except (OSError, ValueError, KeyError, CheckpointError, pickle.UnpicklingError, EOFError):
        return None
    return (checkpoint, steps, state) if stored == json.loads(json.dumps(run_settings)) else None


def train_with_evaluation(
    model: Any,
    env_id: str,
    seed: int,
    *,
    checkpoint_dir: Path | None = None,
    run_settings: dict[str, Any] | None = None,
    total_timesteps: int | None = None,
    eval_freq: int | None = None,
    checkpoint_freq: int = CHECKPOINT_FREQ,
) -> dict[str, Any]:
    """Train ``model`` for the zoo entry's steps with the periodic evaluation; its evaluation steps and returns, the
    final evaluation, the AUC and the wall time.

    With ``checkpoint_dir`` the run is checkpointed every ``checkpoint_freq`` steps (model, replay buffer, training and
    evaluation environments, random states, evaluation history: :mod:`sb3_driqn.common.checkpoint`). If that directory
    already holds a checkpoint of a run with the same ``run_settings`` and seed, training resumes from it instead of
    starting ``model`` (built afresh by the caller, then unused), and the result is the same as that of an
    uninterrupted run; its wall time is the sum of the segments', and ``resumed_at`` lists the steps it resumed at.
    ``total_timesteps`` and ``eval_freq`` override the zoo entry's (for tests).
    """
    total = ZOO_QRDQN[env_id]["n_timesteps"] if total_timesteps is None else total_timesteps
    frequency = EVAL_FREQ[env_id] if eval_freq is None else eval_freq
    evaluation = PeriodicEvaluation(make_vec_env(env_id, n_envs=1, seed=10_000 + seed), frequency, EVAL_EPISODES)
    start = time.perf_counter()
    if checkpoint_dir is None:
        # One learn() call, so that the exploration schedule and train_freq behave as in rl-zoo
        model.learn(total_timesteps=total, callback=evaluation)
        wall_seconds, resumed_at = time.perf_counter() - start, []
    else:
        identity = dict(settings=run_settings, seed=seed, total_timesteps=total, eval_freq=frequency)
        found = resumable(checkpoint_dir, identity)
        wall_before, resumed_at = 0.0, []
        if found is None:
            shutil.rmtree(checkpoint_dir, ignore_errors=True)
            atomic_write_json(checkpoint_dir / "run.json", identity)
        else:
            _, steps, state = found
            evaluation.eval_env.close()
            evaluation.eval_env = state["eval_env"]
            evaluation.steps, evaluation.returns = state["steps"], state["returns"]
            wall_before = float(state["wall_seconds"])
            resumed_at = [*state.get("resumed_at", []), steps]
        saver = EvaluationCheckpoint(checkpoint_freq, checkpoint_dir, evaluation, wall_before)
        saver.resumed_at = resumed_at
        if found is None:
            model.learn(total_timesteps=total, callback=[evaluation, saver])
        else:
            model = resume_training(found[0], total, callback=[evaluation, saver])
        wall_seconds = saver.wall_seconds()
    returns = evaluation.returns
    return dict(
        steps=evaluation.steps,
        eval_return=returns,
        final_eval_return=returns[-1],
        auc=float(np.mean(returns)),
        wall_seconds=wall_seconds,
        **({"resumed_at": resumed_at} if resumed_at else {}),
        gradient_steps=int(model._n_updates),
    )


def entry_key(algorithm: str, env_id: str, seed: int) -> str:
    return f"{algorithm}/{env_id}/seed{seed}"


def checkpoint_dir_of(key: str, enabled: bool) -> Path | None:
    """The checkpoint directory of the run ``key`` under :data:`CHECKPOINTS` (``None`` when not ``enabled``)."""
    return CHECKPOINTS / key.replace("/", "+") if enabled else None


def load_runs(path: Path) -> dict[str, dict[str, Any]]:
    """The ``runs`` of a results file; none if it does not exist yet."""
    return json.loads(path.read_text())["runs"] if path.exists() else {}


def runs_of(runs: dict[str, dict[str, Any]], algorithm: str, env_id: str) -> list[dict[str, Any]]:
    """The entries of ``algorithm`` on ``env_id``, sorted by seed."""
    mine = (r for r in runs.values() if r["settings"]["env_id"] == env_id and r["settings"]["algorithm"] == algorithm)
    return sorted(mine, key=lambda r: r["seed"])


def seed_statistics(entries: list[dict[str, Any]]) -> dict[str, Any]:
    """The final evaluation and the AUC of runs sorted by seed: mean, worst seed and each seed's."""
    finals = np.array([entry["final_eval_return"] for entry in entries])
    aucs = np.array([entry["auc"] for entry in entries])
    return dict(
        seeds=[entry["seed"] for entry in entries],
        final_mean=round(float(finals.mean()), 2),
        final_worst=round(float(finals.min()), 2),
        final_per_seed=finals.round(2).tolist(),
        auc_mean=round(float(aucs.mean()), 2),
        auc_worst=round(float(aucs.min()), 2),
        auc_per_seed=aucs.round(2).tolist(),
    )


def welch_difference(first: list[float], second: list[float], confidence: float = 0.95) -> dict[str, Any] | None:
    """Difference of the means ``first - second`` of two independent sets of runs (the runs of two algorithms are not
    paired: the same seed draws different random numbers in each), its Welch t-interval and two-sided p-value
    (``scipy.stats.ttest_ind(equal_var=False)``); ``None`` with fewer than two runs in either set."""
    from scipy import stats

    if len(first) < 2 or len(second) < 2:
        return None
    test = stats.ttest_ind(first, second, equal_var=False)
    interval = test.confidence_interval(confidence)
    return dict(
        difference=round(float(np.mean(first) - np.mean(second)), 2),
        interval=[round(float(interval.low), 2), round(float(interval.high), 2)],
        confidence=confidence,
        p_value=round(float(test.pvalue), 4),
        n=[len(first), len(second)],
    )


def series_label(algorithm: str, mine: list[dict[str, Any]]) -> str:
    """The legend of an algorithm's curve; IQN's names the N and N' its runs had (the default changed in issue 14)."""
    fractions = {
        (r["settings"].get("defaults", {}).get("n_quantiles"), r["settings"].get("defaults", {}).get("n_target_quantiles"))
        for r in mine
    }
    if algorithm != "IQN" or len(fractions) != 1:
        return algorithm
    ((n, n_target),) = fractions
    return algorithm if n is None or n_target is None else f"IQN, N = {n}, N' = {n_target}"


def plot(
    runs: dict[str, dict[str, Any]],
    path: Path,
    extra_series: dict[str, dict[str, list[dict[str, Any]]]] | None = None,
    bands: bool = True,
) -> Path:
    """Learning curves: mean over seeds, and the band between the worst and the best seed, one panel per env.
    ``extra_series`` (env id -> label -> runs) adds curves, e.g. the candidate variants of ``bench_iqn_candidates``;
    ``bands=False`` draws the means only."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    extra_series = extra_series or {}
    envs = [env_id for env_id in ZOO_QRDQN if any(r["settings"]["env_id"] == env_id for r in runs.values())]
    figure, axes = plt.subplots(1, max(len(envs), 1), figsize=(5.5 * max(len(envs), 1), 4), squeeze=False)
    for axis, env_id in zip(axes[0], envs):
        series = {}
        for algorithm in ALGORITHMS:
            mine = runs_of(runs, algorithm, env_id)
            series[series_label(algorithm, mine)] = mine
        series.update(extra_series.get(env_id, {}))
        for (label, mine), colour in zip(series.items(), ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")):
            if not mine:
                continue
            steps = np.array(mine[0]["steps"])
            curves = np.array([r["eval_return"] for r in mine if r["steps"] == mine[0]["steps"]])
            axis.plot(steps, curves.mean(axis=0), color=colour, label=f"{label} (mean of {len(curves)} seeds)")
            if bands:
                axis.fill_between(steps, curves.min(axis=0), curves.max(axis=0), color=colour, alpha=0.2, linewidth=0)
        axis.set_title(f"{env_id} (rl-zoo QR-DQN hyperparameters)")
        axis.set_xlabel("environment steps")
        axis.set_ylabel(f"evaluation return ({EVAL_EPISODES} deterministic episodes)")
        axis.grid(alpha=0.3)
        axis.legend(loc="best", title="band: worst to best seed" if bands else None)
    figure.tight_layout()
    with atomic_output_path(path) as temporary:
        figure.savefig(temporary, format="png", dpi=120)
    plt.close(figure)
    return path


def source_state() -> dict[str, Any]:
    """The git commit of the checkout and the files of the package that differ from it (uncommitted edits)."""
    import subprocess

    root = Path(__file__).resolve().parent.parent

    def git(*arguments: str) -> str:
        try:
            return subprocess.run(["git", *arguments], cwd=root, capture_output=True, text=True, check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return "unknown"

    return dict(commit=git("rev-parse", "HEAD"), uncommitted=git("status", "--porcelain", "--", "sb3_driqn").splitlines())
