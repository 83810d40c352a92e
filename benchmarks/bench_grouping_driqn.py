"""DRIQN with inferred noise groups against DRIQN with the simulator's labels, on the four-type preset.

Both arms are ``train_and_evaluate("driqn", ...)`` on ``usv_nav/MarineNavNoisy-FourTypes0.5-v0`` with the packaged
hyperparameters and the same seeds; they differ only in where the groups come from:

``oracle``
    the grouped replay buffer reads ``info["noise_group"]`` (the default DRIQN)
``inferred``
    ``grouping={}`` (``EpisodeGrouper()`` defaults, number of groups by BIC): each finished episode is grouped from
    its observations (:class:`~sb3_driqn.common.inferred_groups.InferredGroupReplayBuffer`); ``info["noise_group"]``
    is recorded only to measure the agreement (never used for training)

Each final model is evaluated on the paired held-out protocol (``n_heldout_scenarios`` scenarios, each under every
noise condition: ``noise_groups="all"`` in ``evaluate_navigation``), greedy strategy. For the inferred arm the run
keeps its final checkpoint long enough to read the replay buffer's grouping summary (adjusted Rand index of the
groups of the episodes in the buffer against the true labels) and then deletes it. The runs go one after the other
in this process (seed 0 oracle, seed 0 inferred, seed 1 ...); after each, ``summary.json`` is rewritten with every
finished run and the paired comparison (inferred - oracle over seeds).

Usage: ``nice -n 10 python benchmarks/bench_grouping_driqn.py [--timesteps 100000] [--seeds 0 1 2]
[--output benchmarks/results/grouping_driqn]``
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import shutil
import sys
import time
from pathlib import Path

ENV_ID = "usv_nav/MarineNavNoisy-FourTypes0.5-v0"
ARMS = {
    "oracle": {},
    # replay_buffer_class: the YAML entry names GroupedReplayBuffer; None lets DRIQN pick the inferred buffer
    "inferred": {"grouping": {}, "group_key": "noise_group", "replay_buffer_class": None},
}
METRICS = ("SR", "SR_worst", "CR", "TR", "FCR")


def grouping_diagnostics(run_dir: Path) -> dict:
    """The replay buffer's grouping summary from the run's final checkpoint, then the checkpoint is removed."""
    from sb3_driqn.common.checkpoint import load_checkpoint

    checkpoints = run_dir / "checkpoints"
    checkpoint = load_checkpoint(checkpoints, verify=False, restore_rng=False)
    buffer = checkpoint.model.replay_buffer
    summary = buffer.grouping_summary()
    grouper = buffer.grouping
    summary["bic_by_number_of_groups"] = grouper.chosen_bic
    summary["episodes_seen_by_grouper"] = grouper.n_episodes_seen
    shutil.rmtree(checkpoints, ignore_errors=True)
    return summary


def comparison(runs: dict) -> dict:
    from sb3_driqn.experiments.stats import paired_difference

    result = {}
    for metric in METRICS:
        values = {arm: {seed: run["heldout"]["greedy"][metric] for seed, run in runs.get(arm, {}).items()} for arm in ARMS}
        entry = {arm: values[arm] for arm in ARMS}
        if len(set(values["oracle"]) & set(values["inferred"])) >= 2:
            entry["inferred_minus_oracle"] = paired_difference(values["inferred"], values["oracle"])
        result[metric] = entry
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timesteps", type=int, default=100_000, help="training steps per run (default 1e5)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--heldout-scenarios", type=int, default=100, help="held-out scenarios (x 4 conditions)")
    parser.add_argument("--output", type=Path, default=Path("benchmarks/results/grouping_driqn"))
    args = parser.parse_args(argv)

    import torch as th

    from sb3_driqn.common.io import atomic_write_json, to_jsonable
    from sb3_driqn.experiments.training import train_and_evaluate

    th.set_num_threads(1)
    summary_path = args.output / "summary.json"
    runs: dict = {arm: {} for arm in ARMS}
    if summary_path.is_file():  # continue an interrupted series: keep its finished runs
        runs.update(json.loads(summary_path.read_text()).get("runs", {}))
    started = time.perf_counter()
    for seed in args.seeds:
        for arm, overrides in ARMS.items():
            if str(seed) in runs[arm]:
                continue
            run_dir = args.output / arm / f"seed_{seed}"
            record = train_and_evaluate(
                "driqn",
                run_dir,
                env_id=ENV_ID,
                seed=seed,
                total_timesteps=args.timesteps,
                overrides=dict(overrides),
                eval_freq=0,
                n_heldout_scenarios=args.heldout_scenarios,
                strategies=["greedy"],
                num_threads=1,
                eval_n_envs=5,
                checkpoint_freq=args.timesteps if arm == "inferred" else 0,
                keep_checkpoints=arm == "inferred",
            )
            if arm == "inferred":
                record["grouping"] = grouping_diagnostics(run_dir)
            (run_dir / "model.zip").unlink(missing_ok=True)  # 0.6 MB each; the evaluations are what is compared
            runs[arm][str(seed)] = {
                key: record.get(key) for key in ("seed", "train_time_s", "steps_per_second", "final", "heldout", "grouping")
            }
            atomic_write_json(
                summary_path,
                to_jsonable(
                    {
                        "benchmark": "DRIQN, inferred noise groups vs oracle labels, four-type preset",
                        "env_id": ENV_ID,
                        "timesteps": args.timesteps,
                        "protocol": (
                            f"held-out suite of {args.heldout_scenarios} scenarios x every noise condition "
                            "(evaluate_navigation noise_groups='all', heldout_suite_seed 90210357), greedy strategy; "
                            "packaged DRIQN hyperparameters (driqn.yml), eval_freq 0"
                        ),
                        "arms": {arm: dict(value) for arm, value in ARMS.items()},
                        "runs": runs,
                        "comparison": comparison(runs),
                        "date": datetime.date.today().isoformat(),
                        "machine": platform.platform(),
                        "python": sys.version.split()[0],
                        "wall_seconds_this_process": time.perf_counter() - started,
                    }
                ),
            )
            heldout = record["heldout"]["greedy"]
            print(
                f"{arm} seed {seed}: held-out SR {heldout['SR']:.3f} worst {heldout['SR_worst']:.3f} "
                f"({record['train_time_s']:.0f} s training)",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
