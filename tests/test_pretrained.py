"""The models shipped in the package: manifest, files, loading, and that they reproduce their recorded scores."""

import numpy as np
import pytest

from sb3_driqn.cli import main as cli_main
from sb3_driqn.pretrained import MODELS_DIR, available_models, load_pretrained, pretrained_path

EXPECTED = {"dqn": "DQN", "iqn": "IQN", "driqn": "DRIQN"}


def test_the_manifest_names_three_small_models_with_their_provenance():
    models = available_models()
    assert set(models) == set(EXPECTED)
    for name, entry in models.items():
        assert entry["method"] == EXPECTED[name] and entry["algo"] == name
        assert entry["command"].startswith("sb3-driqn reproduce") and entry["hyperparams"]["learning_rate"]
        assert entry["env_kwargs"] == {"noise": ["gaussian", "poisson"], "level": 0.6}
        assert 0 < entry["checkpoint_timesteps"] <= entry["total_timesteps"] == 500_000
        assert entry["heldout"]["n_scenarios"] >= 100 and entry["heldout"]["seed"] != entry["suite"]["seed"]
        assert pretrained_path(name).stat().st_size < 1_000_000, "shipped zips stay small"
    assert {path.name for path in MODELS_DIR.iterdir()} == {"models.json", *(e["file"] for e in models.values())}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_a_shipped_model_loads_on_cpu_and_acts(name):
    import gymnasium as gym
    import usv_nav  # noqa: F401  (registers the ids)

    entry = available_models()[name]
    model = load_pretrained(name)
    assert type(model).__name__ == EXPECTED[name] and model.device.type == "cpu"
    env = gym.make(entry["env_id"], **entry["env_kwargs"])
    observation, _ = env.reset(seed=0)
    action, _ = model.predict(observation, deterministic=True)
    assert env.action_space.contains(int(action))
    assert model.observation_space == env.observation_space


def test_the_shipped_iqn_reproduces_its_recorded_suite_score():
    """The manifest's suite summary was measured during training; evaluating the file again gives it exactly."""
    import usv_nav

    from sb3_driqn.experiments.models import make_env_factory
    from sb3_driqn.navigation.evaluation import evaluate_navigation

    entry = available_models()["iqn"]
    suite = entry["suite"]
    evaluation = evaluate_navigation(
        load_pretrained("iqn"),
        usv_nav.make_eval_suite(suite["n_scenarios"], seed=suite["seed"]),
        strategy=suite["strategy"],
        seed=suite["seed"],
        n_envs=5,
        env_factory=make_env_factory(entry["env_id"], entry["env_kwargs"]),
    )
    for metric, value in suite["summary"].items():
        if value is None:
            assert evaluation.summary[metric] is None
        else:
            assert evaluation.summary[metric] == pytest.approx(value, rel=1e-9), metric


def test_evaluate_pretrained_uses_the_training_noise(capsys):
    assert cli_main(["evaluate", "--pretrained", "dqn", "--eval-scenarios", "1", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "DQN on usv_nav/MarineNavNoisy-v0 noise=['gaussian', 'poisson'], level=0.6: 1 scenarios" in out
    assert any(line.split()[:2] == ["DQN", "Greedy"] for line in out.splitlines()), "a plain-text table row"


def test_a_tampered_model_file_is_refused(tmp_path):
    import json
    import shutil

    folder = tmp_path / "models"
    shutil.copytree(MODELS_DIR, folder)
    entry = json.loads((folder / "models.json").read_text())["models"]["dqn"]
    (folder / entry["file"]).write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="does not match its SHA-256"):
        load_pretrained("dqn", models_dir=folder)
    (folder / "models.json").unlink()
    with pytest.raises(FileNotFoundError, match="no shipped models"):
        available_models(folder)
    assert np.isfinite(available_models()["dqn"]["suite"]["summary"]["SR"])
