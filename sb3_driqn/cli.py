"""The ``sb3-driqn`` command: train, evaluate, reproduce the paper's tables, plot and tabulate results.

::

    sb3-driqn train --algo driqn --env usv_nav/MarineNavNoisy-v0 --level 0.4 --timesteps 200000 --output runs/d
    sb3-driqn train --resume runs/d     # after a crash: continue from the last checkpoint
    sb3-driqn train --resume runs/d --timesteps 400000   # extend a finished run to 400,000 steps
    sb3-driqn evaluate --model runs/train/driqn/model.zip --strategy both
    sb3-driqn evaluate --planner apf --noise gaussian,poisson --level 0.6
    sb3-driqn evaluate --pretrained driqn       # a shipped model, under the noise it was trained with
    sb3-driqn reproduce --table 1 --preset quick --workers 2 --output results/quick
    sb3-driqn table results/quick --table 1 --format latex
    sb3-driqn plot results/quick
    sb3-driqn report results/quick --output docs/results.md   # the results page: tables, CIs, figures

Every long command shows a progress bar (``--no-progress`` turns them off). Mistakes in the arguments (an
unknown preset, a missing model file, an output directory that cannot be written...) end with a one-line
message and exit status 2; ``--debug`` shows the full traceback instead. See ``docs/cli.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import inspect
import json
import os
import re
import shutil
import signal
import sys
import tempfile
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import usv_nav
from tqdm.auto import tqdm
from usv_nav.planners import make_planner

from sb3_driqn import __version__
from sb3_driqn.common.checkpoint import checkpoint_summary, list_checkpoints
from sb3_driqn.common.dirlock import lock_directory
from sb3_driqn.common.io import atomic_write_json
from sb3_driqn.experiments.models import (
    check_frame_history,
    import_gym_packages,
    is_navigation_env_id,
    load_model,
    make_env_factory,
    model_file,
    model_frame_stack,
    trained_environment,
    training_budget,
)
from sb3_driqn.experiments.presets import PRESETS, STUDIES, TABLES, build_units, get_preset, get_table
from sb3_driqn.experiments.return_evaluation import return_evaluation
from sb3_driqn.experiments.rundir import CHECKPOINT_DIR, RUN_CONFIG_FILE, run_files
from sb3_driqn.experiments.scheduling import ORDERS, start_order
from sb3_driqn.experiments.sweep import BACKENDS, SweepTerminated, ensure_writable_directory, unit_state
from sb3_driqn.experiments.tables import results_table
from sb3_driqn.experiments.training import plan_resume, recorded_preset, resume_run, run_n_envs, train_and_evaluate
from sb3_driqn.hyperparams import DEFAULT_PRESET, HYPERPARAM_PRESETS
from sb3_driqn.navigation.evaluation import evaluate_navigation
from sb3_driqn.navigation.metrics import METRIC_NAMES, WORST_SR, condition_sr_column, summary_value
from sb3_driqn.navigation.strategies import PLANNER_LABELS, default_strategies
from sb3_driqn.navigation.suites import evaluation_suite
from sb3_driqn.pretrained import available_models, load_pretrained

__all__ = ["build_parser", "main", "parse_assignments"]

DEFAULT_ENV_ID = "usv_nav/MarineNavNoisy-v0"
# --algo names: the algorithms plus DRIQN-W, which is DRIQN with whole-network gradient substitution.
ALGO_CHOICES = ("dqn", "iqn", "driqn", "driqn-w", "driqn-qp-only")
_DRIQN_W_OVERRIDES = {"substitution": "whole_network"}
#: driqn-qp-only: DRIQN whose only difference from IQN is the QP (sb3_driqn.driqn.QP_ONLY_CONTROL)
_DRIQN_QP_ONLY_OVERRIDES = {"body_learning_rate": "learning_rate", "group_batch_size": "split"}


class CommandError(Exception):
    """A mistake of the user (bad argument, missing file): reported in one line, exit status 2."""


class OneLineErrorParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose usage errors are one line on standard error (``<prog>: error: <message> (see
    <prog> --help)``), exit status 2, as docs/cli.md promises, instead of argparse's usage block first. Every
    subcommand's parser is one too (``add_subparsers`` makes them of the parent's class)."""

    def error(self, message: str) -> Any:  # noqa: D102 - argparse's hook
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def parse_assignments(items: Sequence[str] | None, what: str) -> dict[str, Any]:
    """``["level:0.4", "noise:[gaussian, occlusion]"]`` -> ``{"level": 0.4, "noise": ["gaussian", "occlusion"]}``.

    Values are read as YAML (numbers, booleans, lists, mappings; anything else stays a string).
    """
    import yaml

    result: dict[str, Any] = {}
    for item in items or ():
        key, separator, text = item.partition(":")
        if not separator or not key:
            raise CommandError(f"{what} {item!r} must be written key:value (e.g. level:0.4)")
        try:
            result[key] = yaml.safe_load(text) if text.strip() else None
        except yaml.YAMLError as error:
            raise CommandError(f"{what} {item!r}: the value is not valid YAML ({error})") from error
    return result


def _integer_at_least(text: str, minimum: int, description: str) -> int:
    """``text`` as an integer >= ``minimum`` (``"1e3"`` and ``"5.0"`` are accepted, ``"2.5"`` is not), for argparse."""
    try:
        value = int(float(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if value < minimum or value != float(text):
        raise argparse.ArgumentTypeError(f"{text!r} must be a {description}")
    return value


def _positive_int(text: str) -> int:
    return _integer_at_least(text, 1, "positive integer")


def _non_negative_int(text: str) -> int:
    return _integer_at_least(text, 0, "non-negative integer")


def _grouping_mode(text: str) -> str | int:
    """``--grouping``: ``labels``, ``auto`` or a positive number of groups, for argparse."""
    if text in ("labels", "auto"):
        return text
    try:
        value = _integer_at_least(text, 1, "positive integer")
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a grouping: use labels, auto or a positive number of groups"
        ) from None
    return value


def _add_env_arguments(parser: argparse.ArgumentParser, env_default: str | None = DEFAULT_ENV_ID, env_help: str = "") -> None:
    group = parser.add_argument_group("environment")
    group.add_argument("--env", default=env_default, help=f"Gymnasium id ({env_help or f'default {DEFAULT_ENV_ID}'})")
    group.add_argument("--noise", help="noise conditions of the episode mixture, comma-separated (e.g. gaussian,poisson)")
    group.add_argument("--level", type=float, help="noise level (variance), e.g. 0.6")
    group.add_argument("--env-kwargs", nargs="+", metavar="KEY:VALUE", help="more keyword arguments of the environment")
    group.add_argument(
        "--gym-packages",
        nargs="+",
        default=[],
        metavar="PKG",
        help="packages to import before the environment is made (they register its id), as rl-zoo's; --env also "
        "takes module:EnvId, as gymnasium.make does",
    )


def _add_frame_stack_argument(parser: argparse.ArgumentParser, default_help: str) -> None:
    parser.add_argument(
        "--frame-stack",
        type=_positive_int,
        metavar="K",
        help=f"the policy sees the last K observations (usv_nav.history.FrameHistory; 1: the current one) {default_help}",
    )


def _add_n_envs_argument(parser: argparse.ArgumentParser, default_help: str) -> None:
    parser.add_argument(
        "--n-envs",
        type=_positive_int,
        metavar="N",
        help="training environments stepped side by side (a DummyVecEnv, one batched predict per step), with the "
        f"learning per environment step of one (gradient_steps x N per round) {default_help}",
    )


def _add_suite_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("evaluation suite")
    group.add_argument("--eval-scenarios", type=_positive_int, default=15, help="scenarios in the suite (default 15)")
    group.add_argument("--suite-seed", type=_non_negative_int, default=None, help="seed of the suite (default: the presets')")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``sb3-driqn`` (also used to document the commands): one function per subcommand."""
    parser = OneLineErrorParser(
        prog="sb3-driqn", description="Train, evaluate and compare IQN, DRIQN, DQN and planners; reproduce the paper."
    )
    parser.add_argument("--debug", action="store_true", help="show full tracebacks instead of one-line errors")
    parser.add_argument("--version", action="version", version=f"sb3-driqn {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add_command in (
        _add_train_command,
        _add_evaluate_command,
        _add_reproduce_command,
        _add_plot_command,
        _add_report_command,
        _add_table_command,
    ):
        add_command(commands)
    return parser


def _add_train_command(commands: Any) -> None:
    """``sb3-driqn train``."""
    train = commands.add_parser("train", help="train DQN, IQN, DRIQN, DRIQN-W or the QP-only control on an environment")
    train.add_argument(
        "--algo",
        choices=ALGO_CHOICES,
        help=(
            "algorithm (driqn-w: whole-network substitution; driqn-qp-only: the control whose only difference "
            "from IQN is the QP); required unless --resume"
        ),
    )
    train.add_argument(
        "--resume",
        type=Path,
        metavar="DIR",
        help="continue the run in DIR (an --output of an earlier train) from its last checkpoint, or extend a "
        "finished run to a larger --timesteps; its arguments are reused (other arguments that differ from them are "
        "refused), --timesteps sets the new total",
    )
    train.add_argument(
        "--overwrite",
        action="store_true",
        help="start anew in an --output that holds an earlier run, deleting that run's files (without it, such a "
        "directory is refused)",
    )
    _add_env_arguments(train)
    train.add_argument("--seed", type=_non_negative_int, default=0, help="training seed (default 0)")
    _add_frame_stack_argument(train, "(default: the hyperparameter file's frame_stack, else 1); recorded with the run")
    _add_n_envs_argument(train, "(default: the hyperparameter file's n_envs, else 1); recorded with the run")
    train.add_argument("--timesteps", type=_positive_int, help="training steps (default: the hyperparameter file's)")
    train.add_argument("--hyperparams-file", type=Path, help="YAML file in rl-zoo format (default: the packaged one)")
    train.add_argument(
        "--preset",
        dest="hyperparams_preset",
        choices=sorted(HYPERPARAM_PRESETS),
        default=DEFAULT_PRESET,
        help="which packaged hyperparameters: default (the product's defaults, sb3_driqn/hyperparams/) or paper (the "
        "paper's, which reproduce uses, sb3_driqn/hyperparams/paper/); recorded with the run (default: default)",
    )
    train.add_argument(
        "--hyperparams", nargs="+", metavar="KEY:VALUE", help="override hyperparameters, e.g. learning_starts:1000"
    )
    train.add_argument(
        "--grouping",
        type=_grouping_mode,
        metavar="MODE",
        help="DRIQN's noise groups: labels (from info[group_key], the default), auto (inferred from the episodes' "
        "observations, their number chosen by BIC) or a number N (N inferred groups); see docs/grouping.md",
    )
    train.add_argument(
        "--grouping-kwargs", nargs="+", metavar="KEY:VALUE", help="EpisodeGrouper arguments with --grouping auto or N"
    )
    train.add_argument("--eval-freq", type=_non_negative_int, default=10_000, help="evaluate every N steps (0: never)")
    _add_suite_arguments(train)
    train.add_argument(
        "--strategies", nargs="+", choices=("greedy", "adaptive", "adaptive_robust"), help="strategies to evaluate"
    )
    train.add_argument("--tensorboard-log", type=Path, help="TensorBoard directory")
    train.add_argument(
        "--output",
        type=Path,
        help="output directory (default runs/train/<algo>-<env>-<noise>-<level>-seed<seed>, the noise conditions "
        "joined by +, on an environment that takes noise; else runs/train/<algo>-<env>-seed<seed>)",
    )
    train.add_argument("--threads", type=_positive_int, default=1, help="torch threads (default 1)")
    train.add_argument("--verbose", type=int, default=0, choices=(0, 1, 2), help="SB3 verbosity (default 0)")
    train.add_argument(
        "--checkpoint-freq",
        type=_non_negative_int,
        default=50_000,
        help="full checkpoint (model, replay buffer, envs, random states) every N steps into <output>/checkpoints "
        "(default 50000; 0: none)",
    )
    train.add_argument(
        "--keep-checkpoints",
        action="store_true",
        help="write a checkpoint at the end too and keep it: --resume then extends the run exactly (default: delete)",
    )
    train.add_argument("--no-progress", action="store_true", help="no progress bar")


def _add_evaluate_command(commands: Any) -> None:
    """``sb3-driqn evaluate``."""
    evaluate = commands.add_parser("evaluate", help="evaluate a saved model or a planner on a scenario suite")
    source = evaluate.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--model", type=Path, help="a model.zip saved by DQN, IQN or DRIQN, or a run directory (its model.zip)"
    )
    source.add_argument("--planner", choices=("apf", "bug"), help="a planner instead of a model")
    source.add_argument(
        "--pretrained",
        choices=("dqn", "iqn", "driqn"),
        help="a model shipped with the package (default environment: the noise it was trained under)",
    )
    evaluate.add_argument("--algo", choices=("dqn", "iqn", "driqn"), help="expected algorithm (default: read from the file)")
    _add_frame_stack_argument(evaluate, "(default: the model's own, recorded with it; a model is refused another)")
    _add_env_arguments(
        evaluate,
        env_default=None,
        env_help=f"default: the one the model was trained on, read from its run directory; else {DEFAULT_ENV_ID}",
    )
    _add_suite_arguments(evaluate)
    evaluate.add_argument("--scenario-file", type=Path, help="a JSON file of scenarios (instead of a drawn suite)")
    evaluate.add_argument(
        "--strategy",
        choices=("greedy", "adaptive", "adaptive_robust", "both"),
        default=None,
        help="action selection (default: both for IQN/DRIQN, greedy otherwise)",
    )
    evaluate.add_argument("--cvar", type=float, help="a fixed CVaR level in (0, 1] (IQN/DRIQN)")
    evaluate.add_argument(
        "--noise-groups",
        choices=("all", "round_robin", "random"),
        default="all",
        help="noise conditions per scenario: all (default: every scenario under every condition, the same noisy "
        "episodes for every method), round_robin (scenario i under condition i mod J, as the periodic evaluation) "
        "or random",
    )
    evaluate.add_argument("--output", type=Path, help="write the summaries and episodes to this JSON file")
    evaluate.add_argument("--no-progress", action="store_true", help="no progress bar")
    evaluate.add_argument(
        "--threads",
        type=_positive_int,
        default=1,
        help="torch threads (default 1: the networks are small, and more "
        "threads only wait on each other when the machine is busy)",
    )


def _add_reproduce_command(commands: Any) -> None:
    """``sb3-driqn reproduce``."""
    reproduce = commands.add_parser(
        "reproduce", help="run the paper's tables or a study (resumable sweep), write tables and figures"
    )
    reproduce.add_argument("--table", type=int, nargs="+", choices=sorted(TABLES), help="tables (default 1)")
    reproduce.add_argument(
        "--study", choices=sorted(STUDIES), help="a study instead of the paper's tables: its arms on its noise setting"
    )
    reproduce.add_argument("--preset", default="quick", choices=sorted(PRESETS), help="protocol (default quick)")
    reproduce.add_argument("--seeds", type=_positive_int, help="number of seeds (default: the preset's)")
    reproduce.add_argument("--timesteps", type=_positive_int, help="training steps per run (default: the preset's)")
    reproduce.add_argument("--eval-freq", type=_positive_int, help="evaluation interval (default: the preset's)")
    reproduce.add_argument(
        "--eval-scenarios", type=_positive_int, help="scenarios in the evaluation suite (default: the preset's, 15)"
    )
    reproduce.add_argument(
        "--heldout-scenarios", type=_non_negative_int, help="also evaluate each final model on a held-out suite of N"
    )
    reproduce.add_argument("--heldout-seed", type=_non_negative_int, help="seed of the held-out suite")
    reproduce.add_argument("--levels", type=float, nargs="+", help="noise levels instead of the table's")
    reproduce.add_argument("--methods", nargs="+", help="only these methods (APF BA DQN IQN DRIQN DRIQN-W DRIQN-inferred ...)")
    _add_frame_stack_argument(
        reproduce, "for the learned methods: their registered variants (IQN-k4...), units and tables of their own"
    )
    _add_n_envs_argument(reproduce, "in every learned run (default 1; units of their own: use another --output)")
    reproduce.add_argument(
        "--dry-run", action="store_true", help="list the runs (and which are finished) without running anything"
    )
    reproduce.add_argument(
        "--first-seed",
        type=_non_negative_int,
        help="the first training seed (default 0): seeds N .. N + --seeds - 1, fresh seeds for a confirmatory study",
    )
    reproduce.add_argument("--workers", type=_positive_int, default=1, help="parallel runs, local backend (default 1)")
    reproduce.add_argument(
        "--order",
        choices=ORDERS,
        help="the order the runs start in (default: longest-first, by a cost model of measured wall times, when runs go "
        "in parallel; seed-major, which leaves complete seeds when a sweep is cut short, when they go one by one)",
    )
    reproduce.add_argument("--backend", choices=BACKENDS, default="local", help="local process pool or Ray")
    reproduce.add_argument("--ray-address", help="address of a running Ray cluster (default: start Ray locally)")
    reproduce.add_argument("--cpus-per-run", type=float, default=1.0, help="CPUs Ray reserves per run (default 1)")
    reproduce.add_argument("--output", type=Path, help="output directory (default results/<preset>)")
    reproduce.add_argument("--no-figures", action="store_true", help="skip the figures")
    reproduce.add_argument("--no-progress", action="store_true", help="no progress bar")


def _add_plot_command(commands: Any) -> None:
    """``sb3-driqn plot``."""
    plot = commands.add_parser("plot", help="learning curves and trajectories from a results directory")
    plot.add_argument("results", type=Path, help="a directory written by `sb3-driqn reproduce` (or its runs/)")
    plot.add_argument("--output", type=Path, help="figure directory (default <results>/figures)")
    plot.add_argument("--no-progress", action="store_true", help="no progress bar")


def _add_report_command(commands: Any) -> None:
    """``sb3-driqn report``."""
    report = commands.add_parser("report", help="the results page (markdown) of a reproduce output directory")
    report.add_argument("results", type=Path, help="output directory of `sb3-driqn reproduce`")
    report.add_argument("--output", type=Path, help="the page (default <results>/results.md)")
    report.add_argument("--figures", type=Path, help="figure directory (default: figures/ beside the page)")
    report.add_argument("--paper", type=Path, help="paper_results.json (default: the copy in the package)")
    report.add_argument("--notes", type=Path, help="a markdown file with the discussion, placed after the tables")
    report.add_argument("--summary", type=Path, help="a markdown file placed under the title (the findings in short)")
    report.add_argument("--command", dest="sweep_command", help="the command that ran the sweep, shown on the page")
    report.add_argument("--title", default="Results", help="the page title")
    report.add_argument(
        "--table",
        default="1",
        help=f"the table the runs make: 1, 2, 3, or a study's name ({', '.join(sorted(STUDIES))}); default 1",
    )
    report.add_argument(
        "--level",
        type=float,
        help="the noise level the page covers, for a directory with runs at several levels (reproduce --levels)",
    )


def _add_table_command(commands: Any) -> None:
    """``sb3-driqn table``."""
    table = commands.add_parser("table", help="the paper-style tables from a results directory")
    table.add_argument("results", type=Path, help="a directory written by `sb3-driqn reproduce` (or its runs/)")
    table.add_argument("--table", type=int, nargs="+", default=sorted(TABLES), choices=sorted(TABLES), help="tables")
    table.add_argument(
        "--format",
        choices=("text", "markdown", "latex"),
        default="text",
        help="printed format (default text: plain aligned columns; --output writes markdown and LaTeX files)",
    )
    table.add_argument(
        "--source",
        choices=("final", "heldout"),
        default="final",
        help="final evaluation on the suite (default) or on the held-out suite",
    )
    table.add_argument("--output", type=Path, help="also write table<N>.md and .tex here")


# -- helpers ------------------------------------------------------------------------------------------------------------


def _env_kwargs(args: argparse.Namespace) -> dict[str, Any] | None:
    """Environment keyword arguments from --noise/--level/--env-kwargs (``None`` when none was given)."""
    kwargs = parse_assignments(args.env_kwargs, "--env-kwargs")
    if args.noise is not None:
        kwargs["noise"] = [name.strip() for name in args.noise.split(",") if name.strip()]
    if args.level is not None:
        kwargs["level"] = args.level
    return kwargs or None


def _frame_stack_overrides(args: argparse.Namespace, overrides: dict[str, Any]) -> dict[str, Any]:
    """``train``: ``--frame-stack K`` as the hyperparameter ``frame_stack`` (rl_zoo3's key; recorded with the
    run's overrides, so that ``--resume`` rebuilds the history)."""
    if args.frame_stack is None:
        return overrides
    if overrides.get("frame_stack", args.frame_stack) != args.frame_stack:
        raise CommandError(
            f"--frame-stack {args.frame_stack} contradicts --hyperparams frame_stack:{overrides['frame_stack']}; give one"
        )
    return {**overrides, "frame_stack": args.frame_stack}


def _n_envs_overrides(args: argparse.Namespace, overrides: dict[str, Any]) -> dict[str, Any]:
    """``train``: ``--n-envs N`` as the hyperparameter ``n_envs`` (rl_zoo3's key; recorded with the run's overrides,
    so that ``--resume`` steps as many environments)."""
    if args.n_envs is None:
        return overrides
    if overrides.get("n_envs", args.n_envs) != args.n_envs:
        raise CommandError(f"--n-envs {args.n_envs} contradicts --hyperparams n_envs:{overrides['n_envs']}; give one")
    return {**overrides, "n_envs": args.n_envs}


def _evaluation_frame_stack(args: argparse.Namespace, policy: Any) -> int:
    """``evaluate``: the frames of the evaluation environment: the model's own (recorded with it), checked against
    ``--frame-stack``; a planner reads the current observation."""
    if args.planner is not None:
        if args.frame_stack not in (None, 1):
            raise CommandError(f"--frame-stack {args.frame_stack}: a planner reads the current observation only")
        return 1
    recorded = model_frame_stack(policy)
    if args.frame_stack is not None:
        try:
            check_frame_history(recorded, args.frame_stack, f"model {args.model or args.pretrained}")
        except ValueError as error:
            raise CommandError(str(error)) from None
    return recorded


def _writable_directory(path: Path) -> Path:

    try:
        return ensure_writable_directory(path)
    except ValueError as error:
        raise CommandError(str(error)) from error


def _results_runs_dir(results: Path) -> Path:
    if not results.is_dir():
        raise CommandError(f"results directory {results} does not exist")
    runs = results / "runs"
    return runs if runs.is_dir() else results


def _metrics_table(summaries: dict[str, dict[str, Any]], name: str, by_condition: bool = False) -> str:

    # on the grid (every scenario under every condition) the SR per condition and the worst-condition SR follow the
    # SR column; with one condition per scenario they would only compare different scenarios
    conditions = list(dict.fromkeys(key for summary in summaries.values() for key in summary.get("SR_by_condition") or {}))
    conditions = conditions if by_condition else []
    columns = tuple(METRIC_NAMES)
    if conditions:
        columns = ("SR", *(condition_sr_column(condition) for condition in conditions), WORST_SR, *METRIC_NAMES[1:])
    rows = {}
    for strategy, summary in summaries.items():
        label = name if strategy == "none" else f"{name}-{strategy}"
        rows[label] = {metric: summary_value(summary, metric) for metric in columns}
    return results_table(rows, columns=columns, improvement=False, show_std=False, fmt="text")


def _return_table(summaries: dict[str, dict[str, Any]], name: str) -> str:
    """The mean and std of the return per strategy (the evaluation off the navigation task)."""
    rows = [f"{'':<24} {'mean return':>12} {'std':>10} {'mean length':>12} {'episodes':>9}"]
    for strategy, summary in summaries.items():
        rows.append(
            f"{name + '-' + strategy:<24} {summary['mean_reward']:>12.2f} {summary['std_reward']:>10.2f} "
            f"{summary['mean_ep_length']:>12.1f} {summary['n_episodes']:>9d}"
        )
    return "\n".join(rows)


def _print(text: str = "") -> None:
    print(text, flush=True)


# -- commands -----------------------------------------------------------------------------------------------------------


def _warn_no_gradient_step(total_timesteps: int, first_gradient_step_after: int, what: str) -> bool:
    """Print a warning (stderr) when training ends before its first gradient step; return whether it did."""
    if total_timesteps > first_gradient_step_after:
        return False
    print(
        f"sb3-driqn train: warning: {what}: the run ends at {total_timesteps} steps, so no gradient step will be made "
        "and the model stays untrained; give a larger --timesteps or a smaller learning_starts "
        "(--hyperparams learning_starts:N)",
        file=sys.stderr,
        flush=True,
    )
    return True


@contextlib.contextmanager
def _said_once(warned: bool) -> Iterator[None]:
    """Leave out IQN.learn's own no-gradient-step warning when the CLI has already said it."""

    with warnings.catch_warnings():
        if warned:
            warnings.filterwarnings("ignore", message=r".*no gradient step will be made")
        yield


def _resume(args: argparse.Namespace) -> int:

    if args.overwrite:
        raise CommandError(f"--overwrite starts a run anew and --resume {args.resume} continues one: give one of them")
    plan = plan_resume(args.resume, total_timesteps=args.timesteps)
    _refuse_conflicting_resume_arguments(args, plan.config)
    if plan.mode == "model":
        learning_starts = plan.first_gradient_step_after - plan.from_timesteps
        _print(
            f"extending the finished run in {args.resume} from {plan.from_timesteps} to {plan.total_timesteps} steps, "
            f"from its model.zip: network weights, optimizer state, step and update counters and the evaluation "
            f"history are restored; the replay buffer is new (no gradient step before it holds learning_starts="
            f"{learning_starts} transitions) and the environments start new episodes "
            "(--keep-checkpoints keeps a checkpoint of the end, from which a run continues exactly)"
        )
        what = f"the new replay buffer is refilled until step {plan.first_gradient_step_after}"
    else:
        _print(f"resuming {args.resume} from the checkpoint at {plan.from_timesteps} steps, to {plan.total_timesteps}")
        what = f"learning_starts={plan.first_gradient_step_after}"
    with _said_once(_warn_no_gradient_step(plan.total_timesteps, plan.first_gradient_step_after, what)):
        record = resume_run(args.resume, total_timesteps=args.timesteps, progress_bar=not args.no_progress)
    atomic_write_json(args.resume / "train_summary.json", record)
    name = _recorded_algo_name(record["algo"], record.get("hyperparams", {})).upper().replace("-ONLY", "-only")
    _print(_train_summary(name, record, args.resume))
    return 0


def _recorded_algo_name(algo: str, hyperparams: dict[str, Any]) -> str:
    """The ``--algo`` name of a recorded run: ``driqn-w`` and ``driqn-qp-only`` are DRIQN with their overrides."""
    if algo == "driqn" and "whole_network" in str(hyperparams.get("substitution", "")):
        return "driqn-w"
    if algo == "driqn" and hyperparams.get("group_batch_size") == "split":
        return "driqn-qp-only"
    return algo


#: ``train`` options that ``--resume`` takes besides the directory (--timesteps sets the new total); every other
#: option given with it must agree with the run's ``run_config.json``.
_RESUME_OPTIONS = {"resume", "timesteps", "no_progress"}
#: ``train`` option (dest) -> the key of ``run_config.json`` that holds it
_RECORDED_AS = {
    "env": "env_id",
    "seed": "seed",
    "eval_freq": "eval_freq",
    "eval_scenarios": "n_eval_scenarios",
    "suite_seed": "eval_suite_seed",
    "strategies": "strategies",
    "threads": "num_threads",
    "verbose": "verbose",
    "checkpoint_freq": "checkpoint_freq",
    "keep_checkpoints": "keep_checkpoints",
}


def _given_train_options(argv: Sequence[str]) -> dict[str, Any]:
    """The options of ``sb3-driqn train`` written on the command line ``argv`` (not their defaults), by dest."""
    if not argv:  # _train called without main's record of the command line: nothing to compare
        return {}
    parser = build_parser()
    subcommands = next(action for action in parser._actions if isinstance(action, argparse._SubParsersAction))
    for action in subcommands.choices["train"]._actions:
        action.default = argparse.SUPPRESS
    given = vars(parser.parse_args(list(argv)))
    return {dest: value for dest, value in given.items() if dest not in ("command", "debug")}


def _refuse_conflicting_resume_arguments(args: argparse.Namespace, config: dict[str, Any]) -> None:
    """``train --resume DIR`` continues the run as its ``run_config.json`` records it: an option given with it that
    says otherwise (another --seed, --env, --algo, noise, hyperparameter...) is refused, in one line naming each,
    rather than silently ignored. Options that agree with the record are accepted."""
    given = _given_train_options(getattr(args, "argv", None) or [])
    recorded_kwargs = dict(config.get("env_kwargs") or {})
    recorded_overrides = dict(config.get("overrides") or {})
    conflicts = []

    def differs(flag: str, value: Any, recorded: Any) -> None:
        if json.dumps(value, default=str) != json.dumps(recorded, default=str):
            shown = ",".join(map(str, value)) if isinstance(value, list) else value
            conflicts.append(f"{flag}{'' if flag.endswith(':') else ' '}{shown} (the run's: {recorded})")

    for dest, value in given.items():
        flag = "--" + dest.replace("_", "-")
        if dest in _RESUME_OPTIONS:
            continue
        if dest == "algo":
            differs(flag, value, _recorded_algo_name(config.get("algo", ""), recorded_overrides))
        elif dest == "noise":
            differs(flag, [name.strip() for name in value.split(",") if name.strip()], recorded_kwargs.get("noise"))
        elif dest == "level":
            differs(flag, value, recorded_kwargs.get("level"))
        elif dest == "n_envs":  # the environments of a checkpoint are saved in it
            differs(flag, value, run_n_envs(config))
        elif dest == "env_kwargs":
            for key, item in parse_assignments(value, flag).items():
                differs(f"{flag} {key}:", item, recorded_kwargs.get(key))
        elif dest == "hyperparams":
            for key, item in parse_assignments(value, flag).items():
                differs(f"{flag} {key}:", item, recorded_overrides.get(key))
        elif dest in ("hyperparams_file", "tensorboard_log"):
            differs(flag, str(value), config.get(dest))
        elif dest == "hyperparams_preset":
            differs("--preset", value, recorded_preset(config))
        elif dest == "output":
            if Path(value).resolve() != Path(args.resume).resolve():
                conflicts.append(f"{flag} {value} (the run is in {args.resume})")
        elif dest in _RECORDED_AS or dest in config:
            differs(flag, value, config.get(_RECORDED_AS.get(dest, dest)))
        else:
            conflicts.append(f"{flag} (not recorded in the run's {RUN_CONFIG_FILE})")
    if conflicts:
        raise CommandError(
            f"--resume {args.resume} continues the run as its {RUN_CONFIG_FILE} records it, and these arguments "
            f"differ from it: {'; '.join(conflicts)}; drop them (only --timesteps may be given, to set a new total) or "
            "train a new run into another --output"
        )


def _default_train_output(args: argparse.Namespace, algo: str) -> Path:
    """``runs/train/<algo>-<env>[-<noise>-<level>][-paper]-seed<seed>``: the noise conditions (joined by ``+``)
    and the level are in the name on an environment that takes them, and ``paper`` with ``--preset paper``, so that
    runs of different settings never share a directory. The name keeps letters, digits and ``.+=-_`` only (``/``
    of the id becomes ``-``)."""
    parts = [args.algo, args.env.replace("/", "-")]
    noise_setting = _noise_and_level(algo, args)
    if noise_setting is not None:
        parts.extend(noise_setting)
    if getattr(args, "hyperparams_preset", DEFAULT_PRESET) != DEFAULT_PRESET:
        parts.append(args.hyperparams_preset)
    parts.append(f"seed{args.seed}")
    return Path("runs") / "train" / re.sub(r"[^A-Za-z0-9.+=_-]", "_", "-".join(parts))


def _noise_and_level(algo: str, args: argparse.Namespace) -> tuple[str, str] | None:
    """``(noise, level)`` as the default output name writes them (``"gaussian+poisson"``, ``"0.6"``), of the
    environment the run will use (the arguments, else the hyperparameter entry's ``env_kwargs``, else the id's
    registered ones, else the environment's defaults); ``None`` for an environment without a ``noise`` argument."""
    import gymnasium as gym
    from gymnasium.envs.registration import load_env_creator

    from sb3_driqn.hyperparams import load_hyperparams

    try:
        spec = gym.spec(args.env)
        creator = load_env_creator(spec.entry_point) if isinstance(spec.entry_point, str) else spec.entry_point
        parameters = inspect.signature(creator).parameters
    except Exception:  # an id gymnasium cannot resolve is reported by the training itself, with its own message
        return None
    if "noise" not in parameters:
        return None
    given = _env_kwargs(args)
    if given is None:
        given = dict(load_hyperparams(algo, args.env, args.hyperparams_file, args.hyperparams_preset).get("env_kwargs") or {})
    chosen = {**spec.kwargs, **given}
    defaults = {name: parameter.default for name, parameter in parameters.items()}
    noise = chosen.get("noise", defaults.get("noise"))
    level = chosen.get("level", defaults.get("level"))
    return _name_part(noise), _name_part(level)


def _name_part(value: Any) -> str:
    """A noise setting in a directory name: numbers as ``%g``, lists joined by ``+``, classes by their name (a bad
    value is named as it is; the environment refuses it with its own message)."""
    if isinstance(value, list | tuple):
        return "+".join(_name_part(item) for item in value)
    if isinstance(value, float | int) and not isinstance(value, bool):
        return f"{value:g}"
    return str(getattr(value, "__name__", value))


def _make_room_for_new_run(output: Path, overwrite: bool) -> None:
    """A new run's ``output`` must not hold an earlier run (its files would be overwritten, its checkpoint deleted
    as stale): refused in one line, unless ``--overwrite``, which deletes that run's files (those of
    :data:`~sb3_driqn.experiments.rundir.RUN_FILE_PATTERNS` only; other files are left) before the new run starts.
    An empty directory, or one with other files only, is used as it is. Called with the directory locked."""
    existing = run_files(output)
    if not existing:
        return
    names = ", ".join(path.name + ("/" if path.is_dir() else "") for path in existing[:4])
    names += f" and {len(existing) - 4} more" if len(existing) > 4 else ""
    if not overwrite:
        raise CommandError(
            f"{output} already holds a run ({names}): continue it with `sb3-driqn train --resume {output}`, start "
            "anew there with --overwrite (its files are deleted), or give another --output"
        )
    for path in existing:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)
    _print(f"--overwrite: deleted the earlier run's files in {output} ({names})")


def _interrupted_message(args: argparse.Namespace) -> str:
    """What an interrupted command (Ctrl-C, SIGTERM) says: for ``train``, how its run continues, truthfully (from
    its last checkpoint with ``--resume``, or not at all before the first checkpoint)."""
    run_dir = getattr(args, "run_dir", None)
    if args.command != "train" or run_dir is None:
        return f"sb3-driqn {args.command}: interrupted (finished runs are kept; run the same command to resume)"
    try:
        steps = (
            int(checkpoint_summary(run_dir / CHECKPOINT_DIR)["num_timesteps"])
            if list_checkpoints(run_dir / CHECKPOINT_DIR)
            else None
        )
    except ValueError:
        steps = None
    if steps is not None:
        return (
            f"sb3-driqn train: interrupted; continue the run from its last checkpoint ({steps} steps) with "
            f"`sb3-driqn train --resume {run_dir}`"
        )
    return (
        f"sb3-driqn train: interrupted before the run's first checkpoint (every --checkpoint-freq steps): nothing "
        f"to resume in {run_dir}; start it again with the same command and --overwrite"
    )


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """While training, SIGTERM (``kill``) stops the run as Ctrl-C does: the interrupt message says how it continues
    (the default action would end the process without a word)."""

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)

    try:
        previous = signal.signal(signal.SIGTERM, interrupt)
    except ValueError:  # not the main thread: leave the signal alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _writable_output_file(path: Path, option: str = "--output") -> None:
    """Fail now, not after the work, when the file ``path`` cannot be written: a directory of that name, or a
    folder where no file can be created (probed with a temporary file: permissions alone do not say it, e.g. as
    root or on a read-only mount)."""
    if path.is_dir():
        raise CommandError(f"{option} {path} is a directory; give a file name (e.g. {path / 'evaluation.json'})")
    folder = _writable_directory(path.parent if str(path.parent) else Path("."))
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=f".{path.name}.", suffix=".probe"):
            pass
    except OSError as error:
        raise CommandError(f"{option} {path} cannot be written: {error.strerror or error} in {folder}") from None


def _train(args: argparse.Namespace) -> int:
    if args.resume is not None and args.frame_stack is not None:
        raise CommandError("--frame-stack cannot change a resumed run: its history is recorded in its run_config.json")
    if args.resume is not None:
        # one writer per run directory: a second train --resume of it is refused with one line naming the holder
        with lock_directory(args.resume) if args.resume.is_dir() else contextlib.nullcontext():
            args.run_dir = args.resume
            with _sigterm_as_interrupt():
                return _resume(args)
    if args.algo is None:
        raise CommandError("--algo is required (or --resume DIR to continue a run)")
    algo = "driqn" if args.algo in ("driqn-w", "driqn-qp-only") else args.algo
    overrides = _frame_stack_overrides(args, parse_assignments(args.hyperparams, "--hyperparams"))
    overrides = _n_envs_overrides(args, overrides)
    if args.algo == "driqn-w":
        overrides = {**_DRIQN_W_OVERRIDES, **overrides}
    if args.algo == "driqn-qp-only":
        overrides = {**_DRIQN_QP_ONLY_OVERRIDES, **overrides}
    overrides = {**_grouping_overrides(args), **overrides}
    import_gym_packages(args.gym_packages)
    if args.hyperparams_file is not None and not args.hyperparams_file.is_file():
        raise CommandError(f"hyperparameter file {args.hyperparams_file} does not exist")
    if args.hyperparams_file is not None and args.hyperparams_preset != DEFAULT_PRESET:
        raise CommandError(
            f"--preset {args.hyperparams_preset} chooses packaged hyperparameters and --hyperparams-file "
            f"{args.hyperparams_file} replaces them; give one (the paper's file is sb3_driqn/hyperparams/paper/<algo>.yml)"
        )
    output = args.output or _default_train_output(args, algo)
    _writable_directory(output)
    if args.tensorboard_log is not None:
        _writable_directory(args.tensorboard_log)

    suite_seed = args.suite_seed if args.suite_seed is not None else get_preset("paper").eval_suite_seed
    with lock_directory(output):  # one writer per run directory, refused before anything else is said
        _make_room_for_new_run(output, args.overwrite)
        args.run_dir = output
        total, learning_starts = training_budget(
            algo,
            args.env,
            total_timesteps=args.timesteps,
            hyperparams_file=args.hyperparams_file,
            overrides=overrides,
            hyperparams_preset=args.hyperparams_preset,
        )
        warned = _warn_no_gradient_step(total, learning_starts, f"learning_starts={learning_starts}")
        with _said_once(warned), _sigterm_as_interrupt():
            record = _train_new(args, algo, output, overrides, suite_seed)
        atomic_write_json(output / "train_summary.json", record)
    _print(_train_summary(args.algo.upper(), record, output))
    return 0


def _train_new(
    args: argparse.Namespace, algo: str, output: Path, overrides: dict[str, Any], suite_seed: int
) -> dict[str, Any]:

    return train_and_evaluate(
        algo,
        output,
        env_id=args.env,
        env_kwargs=_env_kwargs(args),
        seed=args.seed,
        total_timesteps=args.timesteps,
        hyperparams_file=args.hyperparams_file,
        hyperparams_preset=args.hyperparams_preset,
        overrides=overrides,
        eval_freq=args.eval_freq,
        n_eval_scenarios=args.eval_scenarios,
        eval_suite_seed=suite_seed,
        strategies=args.strategies,
        tensorboard_log=None if args.tensorboard_log is None else str(args.tensorboard_log),
        progress_bar=not args.no_progress,
        num_threads=args.threads,
        verbose=args.verbose,
        checkpoint_freq=args.checkpoint_freq,
        keep_checkpoints=args.keep_checkpoints,
        gym_packages=args.gym_packages,
    )


def _grouping_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The hyperparameters of ``--grouping`` (and ``--grouping-kwargs``): for ``auto`` or N, DRIQN's ``grouping``
    and the buffer DRIQN picks for it (``replay_buffer_class`` None: the navigation entries name the labelled
    buffer); ``group_key`` stays the entry's, whose labels, where the environment gives them, are only compared
    with the inferred groups (``--hyperparams group_key:null`` drops them). ``--hyperparams`` still wins."""
    if args.grouping is None and not args.grouping_kwargs:
        return {}
    if args.algo not in ("driqn", "driqn-w", "driqn-qp-only"):
        raise CommandError(f"--grouping is an argument of DRIQN (--algo driqn, driqn-w or driqn-qp-only), not {args.algo}")
    kwargs = parse_assignments(args.grouping_kwargs, "--grouping-kwargs")
    if args.grouping in (None, "labels"):
        if kwargs:
            raise CommandError("--grouping-kwargs needs --grouping auto or a number of groups (labels need no grouper)")
        return {"grouping": None}
    if "n_groups" in kwargs and args.grouping != "auto":
        raise CommandError(f"give the number of groups once: --grouping {args.grouping} or --grouping-kwargs n_groups:N")
    grouping = {**kwargs, **({} if args.grouping == "auto" else {"n_groups": args.grouping})}
    return {"grouping": grouping, "replay_buffer_class": None}


def _train_summary(name: str, record: dict[str, Any], output: Path) -> str:
    # a resumed or extended run trained only the steps since its checkpoint or model.zip in this process's time
    started_at = record.get("resumed_from") if record.get("resumed_from") is not None else record.get("extended_from")
    steps = record["total_timesteps"] - (started_at or 0)
    segment = f" (steps {started_at} to {record['total_timesteps']})" if started_at is not None else ""
    lines = [
        "",
        f"== {name} on {record['env_id']} (seed {record['seed']}) ==",
        f"trained {steps} steps{segment} in {record['train_time_s']:.1f} s"
        + (f" ({record['steps_per_second']:.0f} steps/s)" if record.get("steps_per_second") else ""),
    ]
    if record.get("resumed_from") is not None:
        lines.append(f"resumed from the checkpoint at {record['resumed_from']} steps")
    if record.get("extended_from") is not None:
        lines.append(f"extended the finished run from {record['extended_from']} steps (its model.zip)")
    qp = record.get("qp")
    if qp:
        lines.append("QP solver: " + ", ".join(f"{key} {value}" for key, value in qp.items()))
    guard = record.get("guard")
    if guard:
        lines.append(
            f"numerical guard: {guard['skipped_steps']} of {guard['gradient_steps']} gradient steps skipped "
            "(non-finite loss or gradient)"
        )
    if record.get("final") and record.get("evaluation") == "return":
        lines.append("final evaluation (greedy episodes, SB3's evaluate_policy):")
        lines.append(_return_table(record["final"], name))
    elif record.get("final"):
        lines.append("final evaluation on the suite:")
        lines.append(_metrics_table(record["final"], name))
    lines.append(f"model: {record['model']}   files: {output}")
    return "\n".join(lines)


def _evaluate(args: argparse.Namespace) -> int:

    import torch as th

    th.set_num_threads(args.threads)
    if args.output is not None:
        _writable_output_file(args.output)
    import_gym_packages(args.gym_packages)
    trained_on = None  # (env_id, env_kwargs, where it was read)
    if args.planner is not None:
        policy, name = make_planner(args.planner), PLANNER_LABELS[args.planner]
    elif args.pretrained is not None:
        try:
            entry = available_models()[args.pretrained]
            policy = load_pretrained(args.pretrained)
        except (FileNotFoundError, KeyError, ValueError) as error:
            raise CommandError(str(error)) from error
        name = type(policy).__name__
        trained_on = entry["env_id"], dict(entry["env_kwargs"]), "the shipped models' manifest"
    else:
        try:
            path = model_file(args.model)
            policy = load_model(path, args.algo)
        except FileNotFoundError as error:
            raise CommandError(str(error)) from error
        name = type(policy).__name__
        found = trained_environment(path)
        if found is not None:
            trained_on = found[0], found[1], str(found[2])
            import_gym_packages(_recorded_gym_packages(found[2]), what=f"gym_packages of {found[2]}:")
    env_id, env_kwargs, environment_note = _evaluation_environment(args, trained_on)
    supports_cvar = getattr(policy, "supports_cvar", False)
    if args.cvar is not None and args.strategy is not None:
        raise CommandError(
            f"give --cvar or --strategy, not both: a fixed CVaR level (--cvar {args.cvar}) replaces the strategy"
        )
    strategies = default_strategies(policy, None if args.strategy in (None, "both") else [args.strategy])
    if not supports_cvar and (strategies != ["greedy"] or args.cvar is not None):
        raise CommandError(f"{name} has no risk-aware action selection: use --strategy greedy and no --cvar")
    if args.cvar is not None and not 0.0 < args.cvar <= 1.0:
        raise CommandError(f"--cvar {args.cvar}: a CVaR level must lie in (0, 1]")
    env_factory = make_env_factory(env_id, env_kwargs, _evaluation_frame_stack(args, policy))
    suite_seed = args.suite_seed if args.suite_seed is not None else get_preset("paper").eval_suite_seed
    if environment_note is not None:
        _print(f"environment: {environment_note}")
    if not is_navigation_env_id(env_id, env_kwargs):
        return _evaluate_returns(args, policy, name, env_id, env_kwargs, strategies, suite_seed)
    if args.scenario_file is not None:
        if not args.scenario_file.is_file():
            raise CommandError(f"scenario file {args.scenario_file} does not exist")
        scenarios = usv_nav.load_scenarios(args.scenario_file)
    else:
        scenarios = evaluation_suite(args.eval_scenarios, seed=suite_seed)
    # a fixed CVaR level replaces the strategy (IQN.predict): one evaluation, labelled by its level
    runs = {_cvar_label(args.cvar): "greedy"} if args.cvar is not None else {strategy: strategy for strategy in strategies}

    evaluations = {}
    for label, strategy in tqdm(runs.items(), desc="evaluate", unit="strategy", disable=args.no_progress, file=sys.stderr):
        evaluations[label] = evaluate_navigation(
            policy,
            scenarios,
            strategy=strategy,
            cvar=args.cvar,
            seed=suite_seed,
            n_envs=None,
            noise_groups=args.noise_groups,
            env_factory=env_factory,
        )
    summaries = {("none" if args.planner else strategy): evaluation.summary for strategy, evaluation in evaluations.items()}
    noise = "" if not env_kwargs else " " + ", ".join(f"{key}={value}" for key, value in env_kwargs.items())
    episodes = len(next(iter(evaluations.values())).episodes)
    _print(f"{name} on {env_id}{noise}: {len(scenarios)} scenarios, {episodes} episodes (suite seed {suite_seed})")
    _print(_metrics_table(summaries, name, by_condition=args.noise_groups == "all"))
    if args.output is not None:
        atomic_write_json(
            args.output,
            {strategy: evaluation.to_dict(include_trajectories=True) for strategy, evaluation in evaluations.items()},
        )
        _print(f"written: {args.output}")
    return 0


def _cvar_label(cvar: float) -> str:
    return f"cvar{cvar:g}"


def _recorded_gym_packages(record_path: str | Path) -> list[str]:
    """The ``gym_packages`` a run recorded in ``run_config.json`` (none for other records)."""
    try:
        record = json.loads(Path(record_path).read_text())
    except (OSError, ValueError):
        return []
    packages = record.get("gym_packages") if isinstance(record, dict) else None
    return [str(package) for package in packages] if isinstance(packages, list) else []


def _evaluate_returns(
    args: argparse.Namespace,
    policy: Any,
    name: str,
    env_id: str,
    env_kwargs: dict[str, Any] | None,
    strategies: list[str],
    seed: int,
) -> int:
    """``evaluate`` on an environment other than the navigation simulator: SB3's measure, the mean and std of the
    return over ``--eval-scenarios`` greedy episodes (or at a fixed ``--cvar``) seeded from ``--suite-seed``."""
    if args.planner is not None:
        raise CommandError(f"the planners steer the navigation simulator; {env_id} is another environment")
    if args.scenario_file is not None:
        raise CommandError(f"--scenario-file holds navigation scenarios; {env_id} is another environment")
    if strategies != ["greedy"] and args.strategy is not None:
        raise CommandError(
            f"--strategy {args.strategy} reads the navigation simulator's sonar; on {env_id} use greedy or a fixed --cvar"
        )
    label = "greedy" if args.cvar is None else _cvar_label(args.cvar)
    saved = getattr(policy, "cvar", None)
    if args.cvar is not None:
        policy.cvar = float(args.cvar)  # IQN.predict's default level
    try:
        evaluation = return_evaluation(policy, make_env_factory(env_id, env_kwargs), args.eval_scenarios, seed)["greedy"]
    finally:
        if args.cvar is not None:
            policy.cvar = saved
    _print(f"{name} on {_describe_environment(env_id, env_kwargs)}: {args.eval_scenarios} episodes (seed {seed})")
    _print(_return_table({label: evaluation["summary"]}, name))
    if args.output is not None:
        atomic_write_json(args.output, {label: evaluation})
        _print(f"written: {args.output}")
    return 0


def _describe_environment(env_id: str, env_kwargs: dict[str, Any] | None) -> str:
    return env_id + "".join(f" {key}={value}" for key, value in (env_kwargs or {}).items())


def _evaluation_environment(
    args: argparse.Namespace, trained_on: tuple[str, dict[str, Any], str] | None
) -> tuple[str, dict[str, Any] | None, str | None]:
    """``(env_id, env_kwargs, note)`` for ``evaluate``: the model's training environment unless the arguments
    change it (--noise/--level/--env-kwargs replace those keys only; another --env replaces everything); the note
    says which (``None`` for planners)."""
    given = _env_kwargs(args)
    if trained_on is None:
        env_id = args.env or DEFAULT_ENV_ID
        if args.model is None:  # a planner
            return env_id, given, None
        if args.env is None and given is None:
            return (
                env_id,
                given,
                (
                    f"the default {env_id}: nothing beside the model says what it was trained on "
                    "(no run_config.json); give --env, --noise, --level to choose"
                ),
            )
        return env_id, given, "as given (nothing beside the model says what it was trained on: no run_config.json)"
    trained_id, trained_kwargs, where = trained_on
    trained = f"{_describe_environment(trained_id, trained_kwargs)}, from {where}"
    if args.env is not None and args.env != trained_id:
        return args.env, given, f"as given; the model was trained on {trained}"
    env_kwargs = {**trained_kwargs, **(given or {})}
    if env_kwargs == trained_kwargs:
        return trained_id, env_kwargs or None, f"the one the model was trained on ({trained})"
    return trained_id, env_kwargs, f"changed by --noise/--level/--env-kwargs; the model was trained on {trained}"


def _reproduce(args: argparse.Namespace) -> int:
    from sb3_driqn.experiments.reproduce import reproduce  # matplotlib: imported by the commands that draw

    preset = get_preset(args.preset).with_overrides(
        n_seeds=args.seeds,
        first_seed=args.first_seed,
        total_timesteps=args.timesteps,
        eval_freq=args.eval_freq,
        n_eval_scenarios=args.eval_scenarios,
        n_heldout_scenarios=args.heldout_scenarios,
        heldout_suite_seed=args.heldout_seed,
    )
    output = args.output or Path("results") / preset.name
    if args.study is not None and args.table is not None:
        raise CommandError(f"give --table or --study, not both (--table {args.table}, --study {args.study})")
    tables = [args.study] if args.study is not None else (args.table or [1])
    if args.study is not None and STUDIES[args.study].final_suite is not None:
        given = [
            flag
            for flag, value in (("--heldout-scenarios", args.heldout_scenarios), ("--heldout-seed", args.heldout_seed))
            if value is not None
        ]
        if given:
            n_scenarios, seed = STUDIES[args.study].final_suite
            raise CommandError(
                f"study {args.study} evaluates its final models on its own grid ({n_scenarios} scenarios from seed {seed}); "
                f"drop {' and '.join(given)}"
            )
    if args.dry_run:
        return _list_units(tables, preset, output, args)
    _writable_directory(output)
    result = reproduce(
        tables,
        preset,
        output,
        methods=args.methods,
        levels=args.levels,
        backend=args.backend,
        workers=args.workers,
        ray_address=args.ray_address,
        num_cpus_per_run=args.cpus_per_run,
        progress=not args.no_progress,
        figures=not args.no_figures,
        order=args.order,
        frame_stack=args.frame_stack or 1,
        n_envs=args.n_envs or 1,
    )
    for number in sorted(result.tables):
        _print()
        _print(result.tables[number]["text"])
    for number in sorted(result.heldout_tables):
        _print()
        _print(result.heldout_tables[number]["text"])
    _print(result.sweep.format())
    if result.tables:
        _print(f"tables: {output / 'tables'}")
    for figure in result.figures:
        _print(f"figure: {figure}")
    return 0 if result.sweep.complete else 1


def _list_units(tables: list, preset: Any, output: Path, args: argparse.Namespace) -> int:
    """``reproduce --dry-run``: the runs of the sweep, one line each, with their state in ``output`` (``done``,
    ``failed``, ``unfinished``, ``new``, or ``conflict`` for a directory made for another configuration, which the
    sweep would refuse)."""

    units = build_units(
        tables, preset, methods=args.methods, levels=args.levels, frame_stack=args.frame_stack or 1, n_envs=args.n_envs or 1
    )
    if not units:
        raise CommandError(f"no runs: the methods {args.methods} are not in {', '.join(map(str, tables))}")
    # in the order the sweep would start them
    units = start_order(units, output, args.order, parallel=args.backend == "ray" or args.workers > 1)
    states: dict[str, int] = {}
    for unit in units:
        run_dir = output / "runs" / unit.run_id
        state = unit_state(run_dir)
        if state != "new" and (run_dir / "unit.json").is_file():
            if json.loads((run_dir / "unit.json").read_text()) != json.loads(json.dumps(unit.to_json())):
                state = "conflict"
        states[state] = states.get(state, 0) + 1
        config = unit.config
        budget = f"{config['total_timesteps']:>9,} steps" if config["trained"] else "  not trained"
        _print(f"{state:<10}  {unit.run_id:<44} {budget}  {json.dumps(config['setting'])}")
    counts = ", ".join(f"{count} {state}" for state, count in sorted(states.items()))
    _print(f"{len(units)} runs under {output / 'runs'}: {counts} (dry run: nothing was run)")
    return 0


def _plot(args: argparse.Namespace) -> int:
    from sb3_driqn.experiments.reproduce import write_figures  # matplotlib: imported by the commands that draw

    runs = _results_runs_dir(args.results)
    output = args.output or (args.results / "figures")
    _writable_directory(output)
    figures = write_figures(runs, output, progress=not args.no_progress)
    if not figures:
        raise CommandError(f"no finished runs with evaluations under {runs}")
    for figure in figures:
        _print(f"figure: {figure}")
    return 0


def _table(args: argparse.Namespace) -> int:
    from sb3_driqn.experiments.reproduce import render_tables  # matplotlib: imported by the commands that draw

    runs = _results_runs_dir(args.results)
    if args.output is not None:
        _writable_directory(args.output)
    texts = render_tables(args.table, runs, args.output, source=args.source)
    for number in sorted(texts):
        _print(texts[number][args.format])
    for number in sorted(set(args.table) - set(texts)):
        print(f"table {number}: no finished runs under {runs}", file=sys.stderr)
    return 0


def _report(args: argparse.Namespace) -> int:
    from sb3_driqn.experiments.report import write_report  # matplotlib: imported by the commands that draw

    _results_runs_dir(args.results)
    for path, option in ((args.paper, "--paper"), (args.notes, "--notes"), (args.summary, "--summary")):
        if path is not None and not path.is_file():
            raise CommandError(f"{option} {path} does not exist")
    page = args.output or (args.results / "results.md")
    figures = args.figures or (page.parent / "figures")
    _writable_directory(page.parent if str(page.parent) else Path("."))
    _writable_directory(figures)

    table: int | str = int(args.table) if args.table.isdigit() else args.table
    try:
        get_table(table)
    except ValueError as error:
        raise CommandError(f"--table {args.table}: {error}") from None
    with lock_directory(figures):  # one writer of a report's figures at a time
        _remove_stale_figure_temporaries(figures)
        written = write_report(
            args.results,
            page,
            figures,
            paper_results=args.paper,
            notes=args.notes,
            summary=args.summary,
            command=args.sweep_command,
            title=args.title,
            table=table,
            level=args.level,
        )
    _print(f"page: {written}")
    _print(f"figures: {figures}")
    return 0


#: A temporary figure file this old is not being written (a figure is saved in seconds): a report killed with
#: SIGKILL left it. ``reproduce`` writes its figures into the same folder without its lock, hence the margin.
_STALE_TEMPORARY_AGE_S = 60.0


def _remove_stale_figure_temporaries(figures: Path) -> None:
    """Delete the hidden temporary files (``.<figure>.<random>.tmp.pdf``) that a killed report left in ``figures``."""
    from sb3_driqn.common.io import remove_stale_temporaries

    removed = remove_stale_temporaries(figures, older_than_s=_STALE_TEMPORARY_AGE_S)
    if removed:
        _print(f"removed {len(removed)} temporary file(s) left in {figures} by an interrupted writer")


_COMMANDS = {
    "train": _train,
    "evaluate": _evaluate,
    "reproduce": _reproduce,
    "plot": _plot,
    "table": _table,
    "report": _report,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sb3-driqn``; returns the exit status (0 success, 1 runs failed or training diverged, 2 usage
    error)."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # which options were written (train --resume checks)
    try:
        return _COMMANDS[args.command](args)
    except (CommandError, ValueError, FileNotFoundError) as error:
        if args.debug:
            raise
        message = str(error) if str(error) else type(error).__name__
        print(f"sb3-driqn {args.command}: error: {message}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the output went to a pipe that closed early (`| head`): not an error of ours
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except SweepTerminated as error:  # SIGTERM or SIGHUP stopped a sweep, as Ctrl-C does
        print(
            f"sb3-driqn {args.command}: stopped by {signal.Signals(error.signum).name}; the finished runs are kept and "
            "the unfinished ones resume with the same command",
            file=sys.stderr,
        )
        return 130
    except KeyboardInterrupt:
        print(_interrupted_message(args), file=sys.stderr)
        return 130
    except FloatingPointError as error:  # sb3_driqn.common.guards.NonFiniteTrainingError: the run diverged
        if args.debug:
            raise
        print(f"sb3-driqn {args.command}: error: {error}", file=sys.stderr)
        return 1
    except OSError as error:
        if args.debug or error.errno != errno.ENOSPC:
            raise
        print(f"sb3-driqn {args.command}: error: {_no_space_message(error)}", file=sys.stderr)
        return 2


def _no_space_message(error: OSError) -> str:
    """A full disk, in one line naming the file (the data written before is safe: every write is atomic)."""
    path = error.filename if error.filename is not None else "a file (the system did not say which)"
    return f"no space left on device while writing {path} (the files written before are intact); free some space"


if __name__ == "__main__":
    sys.exit(main())
