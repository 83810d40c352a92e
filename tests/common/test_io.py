"""Atomic writes: the target is replaced whole or not at all."""

import csv
import json
import os

import numpy as np
import pytest

from sb3_driqn.common.io import (
    atomic_output_path,
    atomic_save_npz,
    atomic_write_bytes,
    atomic_write_csv,
    atomic_write_json,
    atomic_write_text,
)


def leftover_temporaries(directory):
    return [name for name in os.listdir(directory) if ".tmp" in name]


def test_text_and_bytes_round_trip_and_create_parents(tmp_path):
    target = tmp_path / "a" / "b" / "file.txt"
    atomic_write_text(target, "héllo\n")
    assert target.read_text(encoding="utf-8") == "héllo\n"
    atomic_write_bytes(target, b"\x00\x01")
    assert target.read_bytes() == b"\x00\x01"
    assert leftover_temporaries(target.parent) == []


def test_result_has_an_ordinary_file_mode(tmp_path):
    target = tmp_path / "mode.txt"
    atomic_write_text(target, "x")
    assert target.stat().st_mode & 0o044, "file must be readable by others like an ordinary open() result"


def test_json_converts_numpy_and_keeps_old_file_when_unserialisable(tmp_path):
    target = tmp_path / "r.json"
    atomic_write_json(target, {"x": np.float32(1.5), "n": np.int64(3), "a": np.arange(3), "t": (1, 2)})
    assert json.loads(target.read_text()) == {"x": 1.5, "n": 3, "a": [0, 1, 2], "t": [1, 2]}
    with pytest.raises(TypeError):
        atomic_write_json(target, {"bad": object()})
    assert json.loads(target.read_text())["n"] == 3
    assert leftover_temporaries(tmp_path) == []


def test_interrupted_write_leaves_previous_file_and_no_temporary(tmp_path):
    target = tmp_path / "model.zip"
    target.write_bytes(b"old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_output_path(target) as temporary:
            assert temporary.parent == tmp_path and temporary.suffix == ".zip"
            temporary.write_bytes(b"half")
            raise KeyboardInterrupt
    assert target.read_bytes() == b"old"
    assert leftover_temporaries(tmp_path) == []


def test_npz_is_written_at_the_exact_path(tmp_path):
    target = tmp_path / "evaluations.npz"
    atomic_save_npz(target, timesteps=np.array([1, 2]), results=np.ones((2, 3)))
    with np.load(target) as data:
        np.testing.assert_array_equal(data["timesteps"], [1, 2])
        assert data["results"].shape == (2, 3)
    atomic_save_npz(target, compressed=True, timesteps=np.array([5]))
    with np.load(target) as data:
        assert list(data.keys()) == ["timesteps"]
    with pytest.raises(ValueError, match="at least one array"):
        atomic_save_npz(tmp_path / "empty.npz")


def test_csv_from_dicts_and_from_sequences(tmp_path):
    target = tmp_path / "e.csv"
    atomic_write_csv(target, [{"step": 1, "SR": 0.5}, {"step": 2, "SR": np.float64(0.25), "CR": 0.1}])
    with open(target, newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert rows == [{"step": "1", "SR": "0.5", "CR": ""}, {"step": "2", "SR": "0.25", "CR": "0.1"}]
    atomic_write_csv(target, [[1, 2], [3, 4]], fieldnames=["a", "b"])
    assert target.read_text() == "a,b\n1,2\n3,4\n"
    with pytest.raises(ValueError, match="not a mix"):
        atomic_write_csv(target, [{"a": 1}, [2]])
    assert target.read_text() == "a,b\n1,2\n3,4\n"
