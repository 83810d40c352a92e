"""Sparse group ids (1000, 1001, 1002) get dense log columns (``train/lambda_0..2``, not one per id up to 1002), with
the map logged (``train/group_label_<k>``); DRIQN's grouping modes by name (``"labels"``, ``"auto"``, a number)."""

from __future__ import annotations

import csv

import pytest
from stable_baselines3.common.logger import configure

from sb3_driqn import DRIQN
from sb3_driqn.common.inferred_groups import InferredGroupReplayBuffer
from sb3_driqn.driqn.driqn import dense_group_labels, resolve_grouping
from tests.driqn.test_driqn import SMALL, GroupedCartPole


class OffsetIds(GroupedCartPole):
    """GroupedCartPole whose ``info["noise_group"]`` is the group plus 1000."""

    def _observe(self, observation, info):
        observation, info = super()._observe(observation, info)
        info["noise_group"] = 1000 + self.group
        return observation, info


def test_sparse_group_ids_get_dense_columns_and_the_map(tmp_path):
    model = DRIQN(
        "MlpPolicy", OffsetIds(3), learning_starts=100, batch_size=8, buffer_size=2_000, train_freq=2, seed=0, **SMALL
    )
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(600, log_interval=1)
    with open(tmp_path / "progress.csv") as handle:
        rows = list(csv.DictReader(handle))
    columns = set(rows[-1])
    assert sorted(column for column in columns if column.startswith("train/lambda_") and column[13:].isdigit()) == [
        f"train/lambda_{index}" for index in range(3)
    ]
    assert not any(column.startswith("train/group_count_10") for column in columns)
    last = [row for row in rows if row["train/lambda_0"]][-1]
    assert [int(float(last[f"train/group_label_{index}"])) for index in range(3)] == [1000, 1001, 1002]
    assert sum(float(last[f"train/lambda_{index}"]) for index in range(3)) == pytest.approx(1.0, abs=1e-6)
    assert sum(int(float(last[f"train/group_count_{index}"])) for index in range(3)) > 0
    assert model.group_labels == [1000, 1001, 1002]


def test_ids_zero_to_j_minus_one_keep_their_columns_and_log_no_map():
    assert dense_group_labels(None, 3, {0, 1, 2}) == [0, 1, 2]
    assert dense_group_labels(4, 4, {1}) == [0, 1, 2, 3]  # a fixed n_groups: every id has its column
    assert dense_group_labels(None, 1003, {1000, 1002, 1001}) == [1000, 1001, 1002]
    assert dense_group_labels(None, 0, set()) == []


@pytest.mark.parametrize(
    ("grouping", "expected"), [(None, None), ("labels", None), ("auto", None), (3, 3), ({"n_groups": 2}, 2)]
)
def test_grouping_modes_by_name(grouping, expected):
    grouper = resolve_grouping(grouping)
    if grouping in (None, "labels"):
        assert grouper is None
    else:
        assert grouper.n_groups == expected


@pytest.mark.parametrize("grouping", ["kmeans", 0, -2, True, 2.5, ["auto"]])
def test_a_bad_grouping_names_the_modes(grouping):
    with pytest.raises(ValueError, match="grouping=.*'labels'.*'auto'|positive integer"):
        resolve_grouping(grouping)


def test_driqn_with_grouping_auto_infers_the_groups():
    model = DRIQN("MlpPolicy", GroupedCartPole(2, label=False), grouping="auto", group_key=None, buffer_size=500, **SMALL)
    assert isinstance(model.replay_buffer, InferredGroupReplayBuffer) and model.replay_buffer.grouping.n_groups is None
