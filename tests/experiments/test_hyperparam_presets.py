"""The two packaged hyperparameter presets (issue 33 item 5): ``default``, the product's defaults that ``train``
reads, and ``paper``, the reproduction's, which ``reproduce`` always reads and ``train --preset paper`` asks for.
A run records its preset by name; a run recorded before the split reads the paper's, and so resumes with the same
hyperparameters' hash as when it was written."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from cli_runner import run_cli

from sb3_driqn import hyperparams
from sb3_driqn.experiments.presets import build_units, get_preset
from sb3_driqn.experiments.training import execute_run, recorded_preset, run_identity
from sb3_driqn.hyperparams import ALGORITHMS, HYPERPARAM_PRESETS, check_preset, hyperparams_path, load_hyperparams

ROOT = Path(__file__).resolve().parents[2]
CARTPOLE = (
    "--algo",
    "iqn",
    "--env",
    "CartPole-v1",
    "--timesteps",
    "64",
    "--checkpoint-freq",
    "32",
    "--keep-checkpoints",
    "--hyperparams",
    "learning_starts:16",
    "buffer_size:200",
    "batch_size:8",
    "train_freq:16",
    "gradient_steps:2",
    "policy_kwargs:{net_arch: [8]}",
    "--no-progress",
)


@pytest.fixture
def changed_defaults(tmp_path, monkeypatch):
    """The product's defaults with every entry's ``gamma`` at 0.9 (the paper's is 0.99), so that a run shows
    which preset it read."""
    folder = tmp_path / "defaults"
    folder.mkdir()
    for algo in ALGORITHMS:
        entries = yaml.safe_load(hyperparams_path(algo).read_text())
        for entry in entries.values():
            entry["gamma"] = 0.9
        (folder / f"{algo}.yml").write_text(yaml.safe_dump(entries))
    monkeypatch.setitem(HYPERPARAM_PRESETS, "default", str(folder))  # an absolute folder replaces the relative one
    return folder


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_every_algorithm_has_both_presets_with_the_same_entries(algo):
    default, paper = (yaml.safe_load(hyperparams_path(algo, preset).read_text()) for preset in ("default", "paper"))
    assert hyperparams_path(algo, "paper").parent == hyperparams.HYPERPARAMS_DIR / "paper"
    assert sorted(default) == sorted(paper), "a user of either preset finds the same environment ids"


def test_an_unknown_preset_is_refused_naming_the_known_ones():
    with pytest.raises(ValueError, match=r"preset 'papr' is not known; choose one of \['default', 'paper'\]"):
        load_hyperparams("iqn", "CartPole-v1", preset="papr")
    with pytest.raises(ValueError, match="is not known"):
        check_preset(None)


def test_a_run_recorded_before_the_split_reads_the_paper_preset():
    assert recorded_preset({}) == "paper"
    assert recorded_preset({"hyperparams_preset": "default"}) == "default"
    with pytest.raises(ValueError, match="'stable' is not known"):
        recorded_preset({"hyperparams_preset": "stable"})


def test_the_paper_preset_still_describes_every_committed_run():
    """Every committed run that records its identity recomputes it from the paper preset (the runs record no
    preset: they were written before the split): the paper files were not edited under them."""
    checked = 0
    for path in sorted((ROOT / "results").glob("**/run_config.json")):
        config = json.loads(path.read_text())
        if "run_identity" not in config:
            continue  # written before run identities
        recorded = config.pop("run_identity")
        config.pop("hyperparams", None)
        assert run_identity(config) == recorded, f"{path.relative_to(ROOT)}: the paper preset changed under it"
        checked += 1
    assert checked >= 4, "the stability confirmation's committed units record their identities"


def test_train_reads_the_default_preset_and_preset_paper_the_papers(tmp_path, changed_defaults):
    assert run_cli("train", *CARTPOLE, "--output", str(tmp_path / "default"))[0] == 0
    assert run_cli("train", *CARTPOLE, "--preset", "paper", "--output", str(tmp_path / "paper"))[0] == 0
    default = json.loads((tmp_path / "default" / "run_config.json").read_text())
    paper = json.loads((tmp_path / "paper" / "run_config.json").read_text())
    assert default["hyperparams_preset"] == "default" and default["hyperparams"]["gamma"] == "0.9"
    assert paper["hyperparams_preset"] == "paper" and paper["hyperparams"]["gamma"] == "0.99"
    assert default["run_identity"]["hyperparams_sha256"] != paper["run_identity"]["hyperparams_sha256"]


def test_resume_keeps_the_recorded_preset_and_refuses_another(tmp_path, changed_defaults):
    run = tmp_path / "paper"
    assert run_cli("train", *CARTPOLE, "--preset", "paper", "--output", str(run))[0] == 0
    # the defaults differ from the paper's: a resume that read them would fail the identity check
    status, out, err = run_cli("train", "--resume", str(run), "--timesteps", "96")
    assert status == 0, err
    assert json.loads((run / "run_config.json").read_text())["hyperparams"]["gamma"] == "0.99"
    status, _, err = run_cli("train", "--resume", str(run), "--timesteps", "128", "--preset", "default")
    assert status == 2 and len(err.strip().splitlines()) == 1
    assert "--preset default (the run's: paper)" in err
    assert run_cli("train", "--resume", str(run), "--timesteps", "128", "--preset", "paper")[0] == 0


def test_a_run_recorded_without_a_preset_resumes_from_the_papers(tmp_path, changed_defaults):
    run = tmp_path / "old"
    assert run_cli("train", *CARTPOLE, "--preset", "paper", "--output", str(run))[0] == 0
    config = json.loads((run / "run_config.json").read_text())
    del config["hyperparams_preset"]  # as the runs written before the split
    (run / "run_config.json").write_text(json.dumps(config))
    status, _, err = run_cli("train", "--resume", str(run), "--timesteps", "96")
    assert status == 0, err


def test_a_damaged_recorded_preset_is_named(tmp_path):
    run = tmp_path / "run"
    assert run_cli("train", *CARTPOLE, "--output", str(run))[0] == 0
    config = json.loads((run / "run_config.json").read_text())
    config["hyperparams_preset"] = "stable"
    (run / "run_config.json").write_text(json.dumps(config))
    status, _, err = run_cli("train", "--resume", str(run), "--timesteps", "96")
    assert status == 2 and len(err.strip().splitlines()) == 1 and "preset 'stable' is not known" in err


def test_reproduce_units_read_the_paper_preset_whatever_the_defaults(tmp_path, changed_defaults):
    preset = get_preset("quick").with_overrides(n_seeds=1, total_timesteps=150, eval_freq=10_000, n_eval_scenarios=1)
    (unit,) = build_units([1], preset, methods=["IQN"], levels=[0.6])
    unit.config["hyperparam_overrides"] = {"learning_starts": 100, "buffer_size": 1000}
    execute_run(unit, tmp_path)
    config = json.loads((tmp_path / "run_config.json").read_text())
    assert config["hyperparams_preset"] == "paper"
    assert config["hyperparams"]["gamma"] == "0.99" and config["hyperparams"]["target_update_interval"] == "10000"


def test_resume_refuses_a_checkpoint_whose_hyperparameters_changed_under_it(tmp_path, changed_defaults, monkeypatch):
    run = tmp_path / "run"
    monkeypatch.setitem(HYPERPARAM_PRESETS, "default", ".")  # the packaged defaults while the run starts
    assert run_cli("train", *CARTPOLE, "--output", str(run))[0] == 0
    monkeypatch.setitem(HYPERPARAM_PRESETS, "default", str(changed_defaults))  # then the defaults change
    status, _, err = run_cli("train", "--resume", str(run), "--timesteps", "96")
    assert status == 2 and len(err.strip().splitlines()) == 1
    assert "the hyperparameters changed since the run started" in err and "packaged preset 'default'" in err
