"""Table 2's exploratory numbers (sb3_driqn.experiments.analysis.table2_exploratory) on a made-up DRIQN run: each
group's loss and QP weight over training and its second half, how often a group had the highest loss, and the late
greedy evaluations."""

import csv

import pytest

from sb3_driqn.experiments.analysis.table2_exploratory import group_statistics, late_training


def write_csv(path, rows):
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def test_group_statistics_of_a_training_log(tmp_path):
    # four dumps; group 1 has the highest loss in the last three; the second half is after 200 steps
    losses = [(2.0, 1.0), (1.0, 3.0), (1.0, 3.0), (1.0, 5.0)]
    write_csv(
        tmp_path / "progress.csv",
        [
            {
                "time/total_timesteps": 100 * (step + 1),
                "train/group_loss_0": first,
                "train/group_loss_1": second,
                "train/lambda_0": 0.5 - 0.1 * step,
                "train/lambda_1": 0.5 + 0.1 * step,
            }
            for step, (first, second) in enumerate(losses)
        ],
    )
    found = group_statistics(tmp_path, ["gaussian", "poisson"])
    assert found["poisson"]["loss"] == pytest.approx(3.0) and found["poisson"]["loss_second_half"] == pytest.approx(4.0)
    assert found["gaussian"]["lambda_second_half"] == pytest.approx(0.25)
    assert found["poisson"]["highest_loss_share"] == pytest.approx(0.75)
    assert found["gaussian"]["highest_loss_share"] == pytest.approx(0.25)


def test_late_training_reads_the_greedy_evaluations_in_step_order(tmp_path):
    rows = [{"timesteps": 50_000 * step, "strategy": "greedy", "SR": 0.1 * (step % 5)} for step in range(12, 0, -1)]
    rows += [{"timesteps": 100_000, "strategy": "adaptive", "SR": 1.0}]
    write_csv(tmp_path / "evaluations.csv", rows)
    found = late_training(tmp_path)
    assert found["max_sr"] == pytest.approx(0.4), "the adaptive rows are left out"
    assert found["mean_sr_200k_300k"] == pytest.approx((0.4 + 0.0 + 0.1) / 3)  # steps 200k, 250k, 300k
