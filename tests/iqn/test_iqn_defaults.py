"""IQN's defaults (issue 14): Stable-Baselines3 DQN's for any Discrete task, while the packaged navigation
hyperparameter files keep building the original navigation agent, setting by setting."""

import inspect

import gymnasium as gym
import pytest
import usv_nav  # noqa: F401  (registers the navigation environments)
from stable_baselines3 import DQN

from sb3_driqn import DRIQN, IQN
from sb3_driqn.hyperparams import load_hyperparams, model_arguments

SHARED_WITH_DQN = (
    "learning_rate",
    "buffer_size",
    "learning_starts",
    "batch_size",
    "tau",
    "gamma",
    "train_freq",
    "gradient_steps",
    "target_update_interval",
    "exploration_fraction",
    "exploration_initial_eps",
    "exploration_final_eps",
    "max_grad_norm",
)


def _defaults(cls):
    return {name: p.default for name, p in inspect.signature(cls.__init__).parameters.items() if name in SHARED_WITH_DQN}


def test_defaults_are_dqn_defaults():
    assert _defaults(IQN) == _defaults(DQN)
    assert _defaults(IQN)["max_grad_norm"] == 10  # the navigation agent's 0.5 lives in the hyperparameter files


@pytest.mark.parametrize("cls", [IQN, DRIQN])
def test_generic_fraction_counts_are_the_registered_winner(cls):
    """N = N' = 32 for generic tasks (won the registered CartPole and Acrobot test of docs/iqn.md), K = 32."""
    model = cls("MlpPolicy", "CartPole-v1", buffer_size=100, device="cpu")
    assert (model.n_quantiles, model.n_target_quantiles, model.n_policy_quantiles, model.n_cosines) == (32, 32, 32, 64)


@pytest.mark.parametrize("algo", ["iqn", "driqn"])
def test_navigation_files_still_build_the_original_agent(algo):
    arguments = model_arguments(load_hyperparams(algo, "usv_nav/MarineNavNoisy-v0"), {"buffer_size": 100})
    env = gym.make("usv_nav/MarineNavNoisy-v0", **arguments.env_kwargs)
    model = (IQN if algo == "iqn" else DRIQN)(arguments.policy, env, **arguments.kwargs)
    assert (model.learning_starts, model.max_grad_norm, model.learning_rate, model.batch_size) == (10_000, 0.5, 1e-4, 32)
    assert (model.target_update_interval, model.exploration_fraction, model.exploration_final_eps) == (10_000, 0.1, 0.05)
    assert (model.n_quantiles, model.n_target_quantiles, model.n_policy_quantiles, model.n_cosines) == (8, 8, 32, 64)
    # the original network: encoders 2/2/22 -> 16/16/176, cosine 64 -> 208, hidden 208 -> 64 -> 64, output 64 -> 9
    shapes = {name: tuple(p.shape) for name, p in model.quantile_net.named_parameters() if name.endswith("weight")}
    assert shapes == {
        "features_extractor.velocity_encoder.weight": (16, 2),
        "features_extractor.goal_encoder.weight": (16, 2),
        "features_extractor.sonar_encoder.weight": (176, 22),
        "cosine_embedding.linear.weight": (208, 64),
        "hidden_net.0.weight": (64, 208),
        "hidden_net.2.weight": (64, 64),
        "output_layer.weight": (9, 64),
    }
    assert model.policy.optimizer.defaults["eps"] == 1e-8  # torch's Adam default, as before


def test_an_mlp_policy_of_the_old_layout_loads_with_the_recipe_of_the_error(tmp_path):
    # Before issue 14 the default MlpPolicy (net_arch [64, 64]) was obs -> 64 -> x psi -> 64 -> 64 -> output: the
    # layout that net_arch [64, 64, 64] builds now (same parameter names and shapes)
    old = IQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(net_arch=[64, 64, 64]), seed=0)
    old.save(tmp_path / "old.zip")
    with pytest.raises(ValueError, match=r"custom_objects=\{'policy_kwargs': \{'net_arch': \[64, 64, 64\]\}\}"):
        IQN.load(tmp_path / "old.zip", custom_objects={"policy_kwargs": {}})  # as an old file: default net_arch
    loaded = IQN.load(tmp_path / "old.zip", custom_objects={"policy_kwargs": {"net_arch": [64, 64, 64]}})
    observation = old.observation_space.sample()
    assert loaded.predict(observation, deterministic=True)[0] == old.predict(observation, deterministic=True)[0]
