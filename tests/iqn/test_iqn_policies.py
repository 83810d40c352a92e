"""The implicit quantile network: shapes, the cosine embedding, the hooks DRIQN uses (quantile_net(obs, taus),
output_layer), and the original navigation network with the authors' pretrained weights."""

import math

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_driqn import IQN
from sb3_driqn.common.torch_layers import CosineEmbedding, NavigationFeaturesExtractor, StateEmbeddingExtractor
from sb3_driqn.iqn import NavigationPolicy, load_original_iqn_weights
from sb3_driqn.iqn.policies import ORIGINAL_IQN_KEY_MAP


class NavigationLikeEnv:
    """Just the spaces of the navigation environment (26 observations, 9 actions), for building policies."""

    observation_space = spaces.Box(-np.inf, np.inf, shape=(26,), dtype=np.float32)
    action_space = spaces.Discrete(9)


def _navigation_model(**kwargs):
    import gymnasium as gym

    class SpacesOnly(gym.Env):
        observation_space = NavigationLikeEnv.observation_space
        action_space = NavigationLikeEnv.action_space

        def reset(self, seed=None, options=None):
            super().reset(seed=seed)
            return np.zeros(26, dtype=np.float32), {}

        def step(self, action):
            return np.zeros(26, dtype=np.float32), 0.0, True, False, {}

    return IQN("NavigationPolicy", SpacesOnly(), buffer_size=100, seed=0, **kwargs)


def test_quantile_net_shapes_and_output_layer():
    model = IQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(net_arch=[32, 16]), seed=0)
    observations = th.randn(5, 4)
    fractions = th.rand(5, 7)
    quantiles = model.quantile_net(observations, fractions)
    assert quantiles.shape == (5, 7, 2)
    output_layer = model.policy.output_layer
    assert isinstance(output_layer, th.nn.Linear) and output_layer is model.quantile_net.output_layer
    assert (output_layer.in_features, output_layer.out_features) == (16, 2)
    # The output layer is the last operation: quantiles = output_layer(quantile_features)
    features = model.quantile_net.extract_features(observations, model.quantile_net.features_extractor)
    th.testing.assert_close(quantiles, output_layer(model.quantile_net.quantile_features(features, fractions)))
    # Every parameter of the output layer is optimised by the policy optimizer
    optimised = {id(p) for group in model.policy.optimizer.param_groups for p in group["params"]}
    assert all(id(p) in optimised for p in output_layer.parameters())
    with pytest.raises(ValueError, match="fractions"):
        model.quantile_net(observations, th.rand(4, 7))


def test_quantiles_depend_on_the_fraction_of_each_row():
    model = IQN("MlpPolicy", "CartPole-v1", buffer_size=100, seed=0)
    observation = th.randn(1, 4).expand(3, 4)
    fractions = th.tensor([[0.1, 0.9], [0.9, 0.1], [0.1, 0.9]])
    quantiles = model.quantile_net(observation, fractions)
    th.testing.assert_close(quantiles[0], quantiles[2])
    th.testing.assert_close(quantiles[0, 0], quantiles[1, 1])
    assert not th.allclose(quantiles[0, 0], quantiles[0, 1])


@pytest.mark.parametrize("start", [0, 1])
def test_cosine_embedding_indices(start):
    embedding = CosineEmbedding(n_cosines=4, embedding_dim=3, cosine_index_start=start)
    with th.no_grad():
        embedding.linear.weight.copy_(th.eye(3, 4))
        embedding.linear.bias.zero_()
    tau = 0.3
    out = embedding(th.tensor([[tau]]))
    expected = [max(0.0, math.cos(math.pi * (start + i) * tau)) for i in range(3)]
    np.testing.assert_allclose(out.detach().reshape(-1).numpy(), expected, rtol=1e-6)
    assert "frequencies" not in embedding.state_dict()
    with pytest.raises(ValueError, match="cosine_index_start"):
        CosineEmbedding(4, 3, cosine_index_start=2)


def test_navigation_features_extractor():
    extractor = NavigationFeaturesExtractor(NavigationLikeEnv.observation_space)
    assert extractor.features_dim == 208
    observation = th.randn(3, 26)
    expected = th.cat(
        (
            observation[:, 0:2] @ extractor.velocity_encoder.weight.T + extractor.velocity_encoder.bias,
            observation[:, 2:4] @ extractor.goal_encoder.weight.T + extractor.goal_encoder.bias,
            observation[:, 4:26] @ extractor.sonar_encoder.weight.T + extractor.sonar_encoder.bias,
        ),
        dim=1,
    )
    th.testing.assert_close(extractor(observation), expected)
    relu = NavigationFeaturesExtractor(NavigationLikeEnv.observation_space, activation_fn=th.nn.ReLU)
    assert th.all(relu(observation) >= 0)
    with pytest.raises(ValueError, match="flat Box"):
        NavigationFeaturesExtractor(spaces.Box(0, 1, shape=(4, 4)))
    with pytest.raises(ValueError, match="goal_slice"):
        NavigationFeaturesExtractor(spaces.Box(0, 1, shape=(6,)), goal_slice=slice(9, 12), sonar_slice=slice(4, 6))


def test_navigation_policy_is_the_original_architecture():
    model = _navigation_model()
    assert isinstance(model.policy, NavigationPolicy)
    network = model.quantile_net
    shapes = {key: tuple(value.shape) for key, value in network.state_dict().items()}
    assert shapes == {
        "features_extractor.velocity_encoder.weight": (16, 2),
        "features_extractor.velocity_encoder.bias": (16,),
        "features_extractor.goal_encoder.weight": (16, 2),
        "features_extractor.goal_encoder.bias": (16,),
        "features_extractor.sonar_encoder.weight": (176, 22),
        "features_extractor.sonar_encoder.bias": (176,),
        "cosine_embedding.linear.weight": (208, 64),
        "cosine_embedding.linear.bias": (208,),
        "hidden_net.0.weight": (64, 208),
        "hidden_net.0.bias": (64,),
        "hidden_net.2.weight": (64, 64),
        "hidden_net.2.bias": (64,),
        "output_layer.weight": (9, 64),
        "output_layer.bias": (9,),
    }


def _reference_quantiles(state_dict, observation, fractions):
    """The original forward pass written out from the state dict's tensors."""

    def linear(name, x):
        return x @ state_dict[f"{name}.weight"].T + state_dict[f"{name}.bias"]

    features = th.cat(
        (
            linear("velocity_encoder", observation[:, 0:2]),
            linear("goal_encoder", observation[:, 2:4]),
            linear("sensor_encoder", observation[:, 4:26]),
        ),
        dim=1,
    )
    cosines = th.cos(fractions.unsqueeze(-1) * (math.pi * th.arange(64, dtype=th.float32)))
    embedded = features.unsqueeze(1) * th.relu(linear("cos_embedding", cosines))
    hidden = th.relu(linear("hidden_layer_2", th.relu(linear("hidden_layer", embedded))))
    return linear("output_layer", hidden)


def test_load_original_weights(lin2023):
    path = lin2023 / "iqn_seed3_network_params.pth"
    if not path.exists():
        pytest.skip(f"{path} not found")
    state_dict = th.load(path, map_location="cpu", weights_only=True)
    model = _navigation_model()
    load_original_iqn_weights(model.policy, path)
    generator = th.Generator().manual_seed(0)
    observation = th.cat((th.randn(6, 4, generator=generator) * 5, th.randn(6, 22, generator=generator) * 4), dim=1)
    fractions = th.rand(6, 8, generator=generator)
    with th.no_grad():
        ours = model.quantile_net(observation, fractions)
        target = model.quantile_net_target(observation, fractions)
    expected = _reference_quantiles(state_dict, observation, fractions)
    th.testing.assert_close(ours, expected, rtol=1e-5, atol=1e-5)
    th.testing.assert_close(target, expected, rtol=1e-5, atol=1e-5)
    # predict ranks actions by the mean over the K = 32 evenly spaced fractions
    taus = (th.arange(32, dtype=th.float32) + 0.5) / 32
    expected_actions = _reference_quantiles(state_dict, observation, taus.expand(6, 32)).mean(dim=1).argmax(dim=1)
    actions, _ = model.predict(observation.numpy(), deterministic=True, cvar=1.0)
    np.testing.assert_array_equal(actions, expected_actions.numpy())


def test_load_original_weights_rejects_other_networks():
    state_dict = {f"{old}.{part}": th.zeros(1) for old in ORIGINAL_IQN_KEY_MAP for part in ("weight", "bias")}
    mlp = IQN("MlpPolicy", "CartPole-v1", buffer_size=100, seed=0)
    with pytest.raises(ValueError, match="NavigationPolicy"):
        load_original_iqn_weights(mlp.policy, state_dict)
    model = _navigation_model()
    with pytest.raises(ValueError, match="shape mismatch"):
        load_original_iqn_weights(model.policy, state_dict)
    with pytest.raises(ValueError, match="missing keys"):
        load_original_iqn_weights(model.policy, {"head.weight": th.zeros(1)})


def _linear_shapes(module):
    return [(layer.in_features, layer.out_features) for layer in module.modules() if isinstance(layer, th.nn.Linear)]


def test_mlp_policy_learns_a_state_embedding():
    model = IQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(net_arch=[32, 16]), seed=0)
    extractor = model.quantile_net.features_extractor
    assert isinstance(extractor, StateEmbeddingExtractor)
    assert (extractor.linear.in_features, extractor.features_dim) == (4, 32)  # the first layer of net_arch
    assert model.quantile_net.cosine_embedding.linear.out_features == 32
    # the rest of net_arch comes after the product: obs -> 32 -> x psi(tau) -> 16 -> output
    assert _linear_shapes(model.quantile_net.hidden_net) == [(32, 16)]
    assert model.policy.net_arch == [32, 16] and model.quantile_net.net_arch == [16]
    observation = th.zeros(1, 4)  # a zero state must not hide the fraction from the layers after the product
    quantiles = model.quantile_net(observation, th.tensor([[0.05, 0.95]]))
    assert not th.allclose(quantiles[0, 0], quantiles[0, 1])
    # one layer: the embedding, then the output layer right after the product
    shallow = IQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(net_arch=[24]), seed=0)
    assert len(shallow.quantile_net.hidden_net) == 0 and shallow.policy.output_layer.in_features == 24
    same = dict(net_arch=[24, 8], features_extractor_kwargs=dict(features_dim=24))  # features_dim may repeat net_arch[0]
    repeated = IQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=same)
    assert repeated.quantile_net.features_extractor.features_dim == 24
    with pytest.raises(ValueError, match=r"features_dim.*net_arch\[0\]=64"):
        IQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=24)))
    with pytest.raises(ValueError, match=r"net_arch=\[\].*at least one layer"):
        IQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(net_arch=[]))
    with pytest.raises(ValueError, match="features_dim"):
        StateEmbeddingExtractor(spaces.Box(0, 1, shape=(3,)), features_dim=0)


@pytest.mark.parametrize("net_arch", [None, [256, 256], [32, 16, 8]])
def test_mlp_policy_has_the_layers_of_qrdqn_and_dqn_for_the_same_net_arch(net_arch):
    """The same net_arch gives IQN the depth and widths of QR-DQN's and DQN's networks (issue 14: IQN's MlpPolicy
    used to add the embedding in front of net_arch, one layer more, and learned less well)."""
    from sb3_contrib import QRDQN
    from stable_baselines3 import DQN

    policy_kwargs = {} if net_arch is None else dict(net_arch=net_arch)
    iqn = IQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=policy_kwargs).quantile_net
    qrdqn = QRDQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(policy_kwargs, n_quantiles=3)).quantile_net
    dqn = DQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=policy_kwargs).q_net
    # the state path of IQN (embedding, layers after the product, output layer), without the cosine embedding
    iqn_path = _linear_shapes(iqn.features_extractor) + _linear_shapes(iqn.hidden_net) + _linear_shapes(iqn.output_layer)
    assert iqn_path == _linear_shapes(dqn)
    assert iqn_path[:-1] == _linear_shapes(qrdqn)[:-1] and _linear_shapes(qrdqn)[-1] == (iqn_path[-1][0], 2 * 3)
