"""The packaged hyperparameter files: contents (METHOD section 3), zoo format, conversion to constructor arguments."""

import gymnasium as gym
import pytest
import usv_nav  # noqa: F401  (registers the environment ids)
import yaml
from stable_baselines3.common.utils import LinearSchedule

from sb3_driqn.hyperparams import ALGORITHMS, hyperparams_path, load_hyperparams, model_arguments

NAVIGATION_IDS = (
    "usv_nav/MarineNavNoisy-v0",
    "usv_nav/MarineNavNoisy-Level0.6-v0",
    "usv_nav/MarineNavNoisy-Level0.4-v0",
    "usv_nav/MarineNavNoisy-Level0.2-v0",
    "usv_nav/MarineNavNoisy-FourTypes0.5-v0",
    "usv_nav/MarineNavNoisy-RareHard-v0",
)
# METHOD.md section 3, "Original hyper-parameters".
ORIGINAL = {
    "learning_rate": 1e-4,
    "batch_size": 32,
    "buffer_size": 1_000_000,
    "gamma": 0.99,
    "train_freq": 4,
    "learning_starts": 10_000,
    "target_update_interval": 10_000,
    "tau": 1.0,
    "exploration_initial_eps": 1.0,
    "exploration_final_eps": 0.05,
    "exploration_fraction": 0.1,
    "max_grad_norm": 0.5,
}


@pytest.mark.parametrize("preset", ["default", "paper"])
@pytest.mark.parametrize("algo", ALGORITHMS)
def test_files_are_zoo_yaml_with_navigation_and_cartpole_entries(algo, preset):
    entries = yaml.safe_load(hyperparams_path(algo, preset).read_text())
    for env_id in (*NAVIGATION_IDS, "CartPole-v1"):
        assert env_id in entries, f"{algo}.yml lacks {env_id}"
        entry = entries[env_id]
        assert isinstance(entry["policy"], str) and float(entry["n_timesteps"]) > 0
        # rl_zoo3 evaluates these strings itself: they must be strings, not YAML mappings
        for key in ("policy_kwargs", "replay_buffer_kwargs", "replay_buffer_class"):
            assert key not in entry or isinstance(entry[key], str)


@pytest.mark.parametrize("algo", ALGORITHMS)
@pytest.mark.parametrize("env_id", NAVIGATION_IDS)
def test_navigation_entries_hold_the_original_hyperparameters(algo, env_id):
    entry = load_hyperparams(algo, env_id, preset="paper")  # the paper preset, which the reproduction reads
    assert float(entry["n_timesteps"]) == 1.5e6
    assert {key: entry[key] for key in ORIGINAL} == ORIGINAL
    if algo != "dqn":
        assert entry["policy"] == "NavigationPolicy"
        assert (entry["n_quantiles"], entry["n_target_quantiles"], entry["n_policy_quantiles"]) == (8, 8, 32)
        assert (entry["n_cosines"], entry["huber_kappa"]) == (64, 1.0)
    if env_id == "usv_nav/MarineNavNoisy-v0":
        assert entry["env_kwargs"] == {"noise": ["gaussian", "poisson"], "level": 0.6}
    else:
        assert entry["env_kwargs"] == {}, "the id fixes the noise"


def test_dqn_has_the_same_network_width_as_iqn():
    from sb3_driqn.common.torch_layers import NavigationFeaturesExtractor

    arguments = model_arguments(load_hyperparams("dqn", "usv_nav/MarineNavNoisy-v0"))
    assert arguments.kwargs["policy_kwargs"] == {"features_extractor_class": NavigationFeaturesExtractor, "net_arch": [64, 64]}
    assert arguments.n_timesteps == 1_500_000 and arguments.env_kwargs["level"] == 0.6
    assert "n_timesteps" not in arguments.kwargs and "env_kwargs" not in arguments.kwargs


def test_conversion_builds_working_models_on_the_navigation_env():
    from stable_baselines3 import DQN

    from sb3_driqn.iqn import IQN

    env = gym.make("usv_nav/MarineNav-v0")
    overrides = {"buffer_size": 1000, "learning_starts": 10}
    for algo, algorithm in (("dqn", DQN), ("iqn", IQN)):
        arguments = model_arguments(load_hyperparams(algo, "usv_nav/MarineNav-v0"), overrides)
        model = algorithm(arguments.policy, env, **arguments.kwargs)
        assert model.buffer_size == 1000 and model.learning_starts == 10 and model.batch_size == 32
        assert model.exploration_fraction == 0.1 and model.max_grad_norm == 0.5
        layer_sizes = [p.shape for n, p in model.policy.named_parameters() if n.endswith("weight")]
        assert (64, 208) in layer_sizes and (9, 64) in layer_sizes, layer_sizes


def test_conversion_follows_the_zoo_rules():
    entry = {
        "n_timesteps": "1e4",
        "policy": "MlpPolicy",
        "learning_rate": "lin_1e-3",
        "train_freq": [1, "episode"],
        "policy_kwargs": "dict(net_arch=[32], activation_fn=nn.Tanh)",
        "env_kwargs": {"level": 0.2},
    }
    arguments = model_arguments(entry, {"policy_kwargs": {"net_arch": [8]}, "gamma": 0.9})
    assert arguments.n_timesteps == 10_000 and arguments.env_kwargs == {"level": 0.2}
    assert arguments.kwargs["train_freq"] == (1, "episode") and arguments.kwargs["gamma"] == 0.9
    assert arguments.kwargs["policy_kwargs"]["net_arch"] == [8]
    assert arguments.kwargs["policy_kwargs"]["activation_fn"].__name__ == "Tanh"
    schedule = arguments.kwargs["learning_rate"]
    assert (
        isinstance(schedule, LinearSchedule) and schedule(1.0) == pytest.approx(1e-3) and schedule(0.5) == pytest.approx(5e-4)
    )


def test_bad_entries_are_refused_with_clear_messages(tmp_path):
    with pytest.raises(ValueError, match="algo='ppo' has no packaged hyperparameter file"):
        hyperparams_path("ppo")
    with pytest.raises(ValueError, match="no hyperparameters for env 'Pong-v5'"):
        load_hyperparams("iqn", "Pong-v5")
    with pytest.raises(ValueError, match="does not exist"):
        load_hyperparams("iqn", "CartPole-v1", tmp_path / "missing.yml")
    broken = tmp_path / "broken.yml"
    broken.write_text("CartPole-v1: [unclosed\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        load_hyperparams("iqn", "CartPole-v1", broken)
    with pytest.raises(ValueError, match="policy_kwargs='dict\\(net_arch=\\[64\\], foo=bar\\)' could not be evaluated"):
        model_arguments({"policy_kwargs": "dict(net_arch=[64], foo=bar)"})
    with pytest.raises(ValueError, match="could not be evaluated"):
        model_arguments({"policy_kwargs": "__import__('os').system('true')"})
    with pytest.raises(ValueError, match="need rl_zoo3"):
        model_arguments({"normalize": True})
    with pytest.raises(ValueError, match="'lin_<initial value>'"):
        model_arguments({"learning_rate": "cosine_1e-3"})


@pytest.mark.parametrize(("grouping", "n_groups"), [("auto", None), (4, 4), ("{n_groups: 2, min_episodes: 6}", 2)])
def test_a_yaml_grouping_key_gives_driqn_label_free_groups(tmp_path, grouping, n_groups):
    """``grouping:`` with ``group_key: null`` in a zoo-format file (what rl_zoo3 passes on as it is, too)."""
    from sb3_driqn.common.inferred_groups import InferredGroupReplayBuffer
    from sb3_driqn.experiments.models import build_model

    path = tmp_path / "driqn.yml"
    path.write_text(
        "CartPole-v1:\n  policy: MlpPolicy\n  buffer_size: 1000\n  policy_kwargs: 'dict(net_arch=[16])'\n"
        f"  grouping: {grouping}\n  group_key: null\n"
    )
    model, recorded = build_model("driqn", gym.make("CartPole-v1"), env_id="CartPole-v1", hyperparams_file=path)
    assert isinstance(model.replay_buffer, InferredGroupReplayBuffer) and model.replay_buffer.reference_key is None
    assert model.replay_buffer.grouping.n_groups == n_groups and recorded["group_key"] is None


def test_a_module_env_id_reads_the_entry_of_its_bare_id(tmp_path):
    path = tmp_path / "iqn.yml"
    path.write_text("Reach-v0:\n  learning_starts: 7\nmypkg:Other-v0:\n  learning_starts: 9\n")
    assert load_hyperparams("iqn", "mypkg:Reach-v0", path) == {"learning_starts": 7}, "rl_zoo3 reads EnvId's entry"
    assert load_hyperparams("iqn", "mypkg:Other-v0", path) == {"learning_starts": 9}, "the full id's entry first"
