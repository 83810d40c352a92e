"""Learning benchmark: IQN against sb3-contrib's QR-DQN on CartPole-v1 and Acrobot-v1, rl-zoo's QR-DQN settings.

Each environment gets rl-baselines3-zoo's tuned QR-DQN hyperparameters (``hyperparams/qrdqn.yml``), the same numbers
for both algorithms, including ``net_arch=[256, 256]``: for QR-DQN obs -> 256 -> 256 -> quantiles, for IQN's
``MlpPolicy`` obs -> 256 (the state embedding phi) -> x psi(tau) -> 256 -> quantiles, the same depth and widths.
QR-DQN keeps its zoo ``n_quantiles`` (10 on CartPole, 25 on Acrobot); IQN keeps its own N, N', K and every other IQN
default (``IQN("MlpPolicy", env)``), so the benchmark also checks those defaults. Each entry stores the defaults it
ran with: the IQN rows of ``benchmarks/results/iqn_vs_qrdqn.json`` were made at N = N' = 8, the default until issue
14's test made it 32 (``bench_iqn_candidates.py``'s ``n32`` rows), so a rerun now reruns them at 32. Every
``eval_freq`` environment steps a run is evaluated on 10 deterministic episodes of a separate environment (seed
10,000 + seed).

Reported per (algorithm, environment): the final evaluation (the one at the last step) and the area under the
learning curve (AUC: the mean of all evaluations, i.e. the area under the evaluation curve divided by its length),
each as the mean over seeds and the worst seed, and ``IQN_minus_QRDQN``: the difference of the means with its Welch
95% t-interval and p-value (the runs of the two algorithms are independent, not paired).

Results go to ``benchmarks/results/iqn_vs_qrdqn.json``: one entry per (algorithm, environment, seed), the file
rewritten atomically as each run finishes. A rerun skips the entries already there with the same settings, so an
interrupted benchmark resumes where it stopped (``--force`` reruns them). ``--plot-only`` redraws the figure
(``iqn_vs_qrdqn.png``: mean evaluation return against steps, with the band between the worst and the best seed).

Usage: ``python benchmarks/bench_iqn_vs_qrdqn.py [--envs CartPole-v1 Acrobot-v1] [--algorithms IQN QRDQN]
[--seeds 0 1 2 3 4] [--threads 1] [--force] [--plot-only] [--checkpoints] [--output FILE] [--merge FILE ...]``. Two
processes can share the machine's two cores, each with its own ``--output``; ``--merge`` then joins their entries into
one file. ``--checkpoints`` checkpoints every run (``CHECKPOINT_FREQ`` steps) so that a killed benchmark, started
again with the same arguments, resumes its unfinished run where the last checkpoint left it, with the result an
uninterrupted run would have had.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import pickle
import platform
import shutil
import time
from pathlib import Path
from typing import Any

import cloudpickle
import numpy as np
import sb3_contrib
import stable_baselines3
import torch as th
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

RESULTS = Path(__file__).resolve().parent / "results" / "iqn_vs_qrdqn.json"
ALGORITHMS = ("IQN", "QRDQN")

#: rl-baselines3-zoo ``hyperparams/qrdqn.yml`` (read at commit 22e3ff2450fd92033f7f032915e1f64894a09584), both
#: entries marked "Tuned" there; ``n_quantiles`` is QR-DQN's only (its ``policy_kwargs``).
ZOO_QRDQN: dict[str, dict[str, Any]] = {
    "CartPole-v1": dict(
        n_timesteps=50_000,
        learning_rate=2.3e-3,
        batch_size=64,
        buffer_size=100_000,
        learning_starts=1000,
        gamma=0.99,
        target_update_interval=10,
        train_freq=256,
        gradient_steps=128,
        exploration_fraction=0.16,
        exploration_final_eps=0.04,
        net_arch=[256, 256],
        n_quantiles=10,
    ),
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


def _resumable(run_dir: Path, run_settings: dict[str, Any]) -> tuple[Path, int, dict[str, Any]] | None:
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
        found = _resumable(checkpoint_dir, identity)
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


def summarise(runs: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per environment and algorithm: final evaluation and AUC, mean over seeds and worst seed."""
    summary: dict[str, dict[str, Any]] = {}
    for env_id in ZOO_QRDQN:
        for algorithm in ALGORITHMS:
            mine = runs_of(runs, algorithm, env_id)
            if not mine:
                continue
            summary.setdefault(env_id, {})[algorithm] = dict(
                **seed_statistics(mine),
                mean_wall_seconds=round(float(np.mean([r["wall_seconds"] for r in mine])), 1),
            )
        rows = summary.get(env_id, {})
        if "IQN" in rows and "QRDQN" in rows:
            rows["IQN_minus_QRDQN"] = {
                metric: welch_difference(rows["IQN"][f"{metric}_per_seed"], rows["QRDQN"][f"{metric}_per_seed"])
                for metric in ("final", "auc")
            }
    return summary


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


def _series_label(algorithm: str, mine: list[dict[str, Any]]) -> str:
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
            series[_series_label(algorithm, mine)] = mine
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


def write(path: Path, runs: dict[str, dict[str, Any]], threads: int) -> None:
    atomic_write_json(
        path,
        dict(
            benchmark="IQN vs QR-DQN (sb3-contrib) on CartPole-v1 and Acrobot-v1, rl-zoo QR-DQN hyperparameters",
            rl_zoo_hyperparameters=ZOO_QRDQN,
            auc="mean of the evaluation returns at every eval_freq steps (area under the curve / its length)",
            conditions=dict(
                torch_threads=threads,
                cpu_count=os.cpu_count(),
                platform=platform.platform(),
                torch=th.__version__,
                stable_baselines3=stable_baselines3.__version__,
                sb3_contrib=sb3_contrib.__version__,
                note=(
                    "runs made one or two at a time (two processes on the 2 cores) on a machine shared with other "
                    "jobs; wall times are indicative"
                ),
            ),
            summary=summarise(runs),
            runs=dict(sorted(runs.items())),
        ),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", nargs="+", default=list(ZOO_QRDQN), choices=list(ZOO_QRDQN))
    parser.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS), choices=list(ALGORITHMS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--output", type=Path, default=RESULTS)
    parser.add_argument("--force", action="store_true", help="rerun entries already in --output")
    parser.add_argument("--plot-only", action="store_true", help="only redraw the figure from --output")
    parser.add_argument("--checkpoints", action="store_true", help=CHECKPOINTS_HELP)
    parser.add_argument(
        "--merge",
        type=Path,
        nargs="+",
        default=[],
        help="results files of runs made in parallel (each with its own --output): their entries join --output's",
    )
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    runs = load_runs(args.output)
    for other in args.merge:
        runs.update(json.loads(other.read_text())["runs"])
    figure_path = args.output.with_suffix(".png")
    if not args.plot_only:
        for env_id in args.envs:
            for seed in args.seeds:
                for algorithm in args.algorithms:
                    key = entry_key(algorithm, env_id, seed)
                    checkpoint_dir = checkpoint_dir_of(key, args.checkpoints)
                    if not args.force and key in runs and runs[key]["settings"] == settings(algorithm, env_id):
                        print(f"{key}: already in {args.output}, skipped", flush=True)
                        continue
                    runs[key] = run(algorithm, env_id, seed, checkpoint_dir)
                    entry = runs[key]
                    print(
                        f"{key}: final {entry['final_eval_return']:.1f}, AUC {entry['auc']:.1f}, "
                        f"{entry['wall_seconds']:.0f} s",
                        flush=True,
                    )
                    write(args.output, runs, args.threads)
                    if checkpoint_dir is not None:
                        shutil.rmtree(checkpoint_dir, ignore_errors=True)  # recorded: the checkpoints are done with
                    plot(runs, figure_path)
    write(args.output, runs, args.threads)
    plot(runs, figure_path)
    print(json.dumps(summarise(runs), indent=1))
    print(f"results in {args.output}, figure {figure_path}")


if __name__ == "__main__":
    main()
