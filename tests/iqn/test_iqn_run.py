"""IQN runs end to end (in the style of sb3-contrib's test_run.py): vector, image and dict observations, several
environments, n-step returns, logging, risk-aware prediction and argument validation."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

from sb3_driqn import IQN
from sb3_driqn.iqn import CnnPolicy, IQNPolicy, MultiInputPolicy
from sb3_driqn.iqn.iqn import default_adam_eps

FAST = dict(learning_starts=50, buffer_size=500, batch_size=16, train_freq=4, target_update_interval=50)


class TinyImageEnv(gym.Env):
    """36x36 single-channel images (the smallest NatureCNN accepts); reward 1 for action 1 on bright images."""

    metadata = {"render_modes": []}

    def __init__(self):
        self.observation_space = spaces.Box(0, 255, shape=(36, 36, 1), dtype=np.uint8)
        self.action_space = spaces.Discrete(2)
        self._bright = False
        self._steps = 0

    def _observation(self):
        return np.full((36, 36, 1), 200 if self._bright else 20, dtype=np.uint8)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self._steps = 0
        self._bright = bool(self.np_random.integers(2))
        return self._observation(), {}

    def step(self, action):
        reward = float(int(action) == int(self._bright))
        self._steps += 1
        self._bright = bool(self.np_random.integers(2))
        return self._observation(), reward, False, self._steps >= 20, {}


class TinyDictEnv(gym.Env):
    """Dict observations {"position": Box(2), "target": Box(2)}; 3 actions."""

    metadata = {"render_modes": []}

    def __init__(self):
        box = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Dict({"position": box, "target": box})
        self.action_space = spaces.Discrete(3)
        self._steps = 0

    def _observation(self):
        return {name: self.np_random.uniform(-1, 1, size=2).astype(np.float32) for name in ("position", "target")}

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self._steps = 0
        return self._observation(), {}

    def step(self, action):
        self._steps += 1
        return self._observation(), float(action == 1), self._steps >= 25, False, {}


def test_mlp_policy_cartpole_logs():
    model = IQN("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=[32]), seed=0, **FAST)
    model.set_logger(configure(None, ["csv"]))
    model.learn(total_timesteps=300)
    # The logger is dumped at the end of each episode; check the values recorded since then
    model.train(gradient_steps=2, batch_size=16)
    logged = model.logger.name_to_value
    for key in ("train/loss", "train/quantile_mean", "train/quantile_std", "train/n_updates", "train/learning_rate"):
        assert key in logged, key
    assert np.isfinite(logged["train/loss"]) and logged["train/loss"] >= 0
    assert logged["train/quantile_std"] >= 0
    assert model._n_updates == logged["train/n_updates"] > 2
    assert 0.0 < model.exploration_rate <= 1.0


def test_exploration_rate_is_logged():
    model = IQN("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=[8]), seed=0, **FAST)
    model.set_logger(configure(None, ["csv"]))
    model.learn(total_timesteps=60)
    assert model.logger.name_to_value["rollout/exploration_rate"] == pytest.approx(model.exploration_rate)


def test_several_envs_and_n_step_returns():
    env = make_vec_env("CartPole-v1", n_envs=3, seed=0)
    model = IQN("MlpPolicy", env, n_steps=3, policy_kwargs=dict(net_arch=[16]), seed=0, **FAST)
    model.learn(total_timesteps=240)
    assert model.num_timesteps >= 240 and model._n_updates > 0
    data = model.replay_buffer.sample(8)
    assert data.discounts is not None  # the n-step buffer provides per-sample discounts
    actions, _ = model.predict(env.reset(), deterministic=True)
    assert actions.shape == (3,)


def test_cnn_policy_on_images():
    model = IQN(
        "CnnPolicy",
        TinyImageEnv(),
        policy_kwargs=dict(net_arch=[16], features_extractor_kwargs=dict(features_dim=32)),
        seed=0,
        **FAST,
    )
    assert isinstance(model.policy, CnnPolicy)
    model.learn(total_timesteps=120)
    assert model._n_updates > 0
    # The episodes of this env only end by truncation: the targets must bootstrap through every one of them
    assert model.replay_buffer.timeouts[: model.replay_buffer.pos].sum() >= 5
    assert model.replay_buffer.sample(64).dones.sum() == 0
    observation, _ = TinyImageEnv().reset(seed=1)
    action, _ = model.predict(observation, deterministic=True)
    assert model.action_space.contains(int(action))


def test_cnn_default_net_arch():
    model = IQN("CnnPolicy", TinyImageEnv(), buffer_size=100, seed=0)
    assert model.policy.net_arch == [512]
    assert model.policy.output_layer.in_features == 512


def test_multi_input_policy_on_dict_observations():
    model = IQN("MultiInputPolicy", TinyDictEnv(), policy_kwargs=dict(net_arch=[16]), seed=0, **FAST)
    assert isinstance(model.policy, MultiInputPolicy)
    model.learn(total_timesteps=120)
    observation, _ = TinyDictEnv().reset(seed=2)
    action, _ = model.predict(observation, deterministic=True)
    assert model.action_space.contains(int(action))
    with pytest.raises(ValueError, match="adaptive"):
        model.predict(observation, strategy="adaptive")


def test_hyperparameters_reach_the_networks():
    model = IQN("MlpPolicy", "CartPole-v1", n_cosines=16, n_policy_quantiles=5, buffer_size=100, seed=0)
    assert model.policy.n_cosines == 16 and model.quantile_net.cosine_embedding.n_cosines == 16
    assert model.quantile_net.cosine_embedding.linear.in_features == 16
    assert model.quantile_net.n_policy_quantiles == 5
    assert isinstance(model.policy, IQNPolicy)


def test_optimizer_kwargs_and_policy_kwargs_are_left_alone():
    policy_kwargs = dict(net_arch=[8])
    model = IQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=policy_kwargs, seed=0)
    assert policy_kwargs == dict(net_arch=[8])  # the caller's dict is not modified
    assert model.policy_kwargs == dict(net_arch=[8])  # what is saved and compared by load: the caller's arguments
    # Adam's eps is QR-DQN's 0.01 / batch_size unless the caller sets one ...
    assert model.policy.optimizer.defaults["eps"] == pytest.approx(0.01 / 32) == pytest.approx(default_adam_eps(32))
    wide = IQN("MlpPolicy", "CartPole-v1", buffer_size=100, batch_size=64, seed=0)
    assert wide.policy.optimizer.defaults["eps"] == pytest.approx(0.01 / 64)
    custom = IQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(optimizer_kwargs=dict(eps=1e-3)), seed=0)
    assert custom.policy.optimizer.defaults["eps"] == 1e-3
    # ... and another optimizer gets no eps it did not ask for (unlike QRDQN, whose optimizer_kwargs are replaced)
    sgd = IQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(optimizer_class=th.optim.SGD), seed=0)
    assert "eps" not in sgd.policy.optimizer.defaults and sgd.policy.optimizer_kwargs == {}


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n_quantiles=0), "n_quantiles"),
        (dict(n_target_quantiles=-1), "n_target_quantiles"),
        (dict(n_policy_quantiles=0), "n_policy_quantiles"),
        (dict(n_cosines=0), "n_cosines"),
        (dict(huber_kappa=-0.5), "huber_kappa"),
        (dict(strategy="cautious"), "strategy"),
        (dict(cvar=0.0), "cvar"),
        (dict(cvar=1.5), "cvar"),
        (dict(policy_kwargs=dict(n_cosines=32)), "n_cosines"),
        (dict(policy_kwargs=dict(cosine_index_start=2)), "cosine_index_start"),
    ],
)
def test_bad_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        IQN("MlpPolicy", "CartPole-v1", buffer_size=100, **kwargs)


def test_predict_risk_arguments():
    model = IQN("MlpPolicy", "CartPole-v1", buffer_size=100, seed=0)
    observation, _ = model.env.envs[0].reset(seed=0)
    for kwargs in (dict(), dict(strategy="greedy"), dict(cvar=0.3), dict(cvar=np.array([0.5]))):
        action, _ = model.predict(observation, deterministic=True, **kwargs)
        assert model.action_space.contains(int(action))
    with pytest.raises(ValueError, match="cvar"):
        model.predict(observation, cvar=0.0)
    with pytest.raises(ValueError, match="2 levels for 1 observations"):
        model.predict(observation, cvar=[0.5, 0.6])
    with pytest.raises(ValueError, match="strategy"):
        model.predict(observation, strategy="neutral")
    assert IQN.supports_cvar is True


def test_cvar_changes_the_ranking():
    """A hand-built network whose action 0 is safe (constant quantiles) and action 1 risky (quantiles rising with tau)."""
    # net_arch [4, 4]: a state embedding of 4 units, then one hidden layer of 4 after the product
    model = IQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(net_arch=[4, 4]), seed=0)
    network = model.quantile_net
    with th.no_grad():
        for parameter in network.parameters():
            parameter.zero_()
        # phi(s) = flatten(obs) is ignored: bias-only paths. cos index 1 -> cos(pi * tau), decreasing in tau.
        network.cosine_embedding.linear.bias.fill_(1.0)
        network.cosine_embedding.linear.weight[:, 1] = -1.0  # relu(1 - cos(pi tau)) in [0, 2], rising with tau
        network.hidden_net[0].weight.fill_(0.0)
    observation = np.ones(4, dtype=np.float32)

    # Route the embedding to the output: use a features extractor that returns ones
    class Ones(th.nn.Module):
        def forward(self, obs):
            return th.ones(obs.shape[0], 4)

    network.features_extractor = Ones()
    with th.no_grad():
        network.hidden_net[0].weight.copy_(th.eye(4))
        network.output_layer.weight[1] = 1.0  # action 1: sum of the 4 rising units, in [0, 8]
        network.output_layer.bias[0] = 2.5  # action 0: 2.5 for every tau
    # Risk-neutral mean of action 1: 4 * mean(1 - cos(pi tau)) = 4 > 2.5; CVaR at 0.2: far below 2.5
    greedy, _ = model.predict(observation, deterministic=True, cvar=1.0)
    cautious, _ = model.predict(observation, deterministic=True, cvar=0.2)
    assert int(greedy) == 1 and int(cautious) == 0
    # The adaptive strategy with a reflection 1 m away (eta = 0.1) is cautious as well
    model.sonar_slice = slice(2, 4)
    near = np.array([0.0, 0.0, 1.0, 0.0], dtype=np.float32)
    far = np.array([0.0, 0.0, 0.0, 0.0], dtype=np.float32)  # no reflection: eta = 1
    assert int(model.predict(near, deterministic=True, strategy="adaptive")[0]) == 0
    assert int(model.predict(far, deterministic=True, strategy="adaptive")[0]) == 1
    # The model's default strategy and level can be changed
    model.strategy = "adaptive"
    assert int(model.predict(near, deterministic=True)[0]) == 0
    model.cvar = 0.2
    assert int(model.predict(far, deterministic=True)[0]) == 0
    # A batch of observations gets one level each
    batch = np.stack([near, far])
    model.cvar = None
    actions, _ = model.predict(batch, deterministic=True)
    np.testing.assert_array_equal(actions, [0, 1])
    np.testing.assert_allclose(model.risk_level(batch), [0.1, 1.0])


def test_deterministic_prediction_is_reproducible_and_sampled_is_not_constant():
    model = IQN("MlpPolicy", "CartPole-v1", buffer_size=100, policy_kwargs=dict(net_arch=[32]), seed=0)
    observations = np.random.default_rng(0).normal(size=(64, 4)).astype(np.float32)
    first, _ = model.predict(observations, deterministic=True)
    second, _ = model.predict(observations, deterministic=True)
    np.testing.assert_array_equal(first, second)
    obs_tensor = th.as_tensor(observations)
    with th.no_grad():
        q_a = model.quantile_net.q_values(obs_tensor, deterministic=False)
        q_b = model.quantile_net.q_values(obs_tensor, deterministic=False)
        q_det = model.quantile_net.q_values(obs_tensor, deterministic=True)
    assert not th.equal(q_a, q_b)  # sampled fractions
    th.testing.assert_close(q_det, model.quantile_net.q_values(obs_tensor, deterministic=True))


def test_sonar_settings_are_read_from_the_environment():
    class SonarEnv(TinyDictEnv):
        def __init__(self):
            super().__init__()
            self.observation_space = spaces.Box(-10, 10, shape=(8,), dtype=np.float32)
            self.observation_channels = {"velocity": slice(0, 2), "goal": slice(2, 4), "sonar": slice(4, 8)}
            self.sonar_range = 5.0

        def _observation(self):
            return np.zeros(8, dtype=np.float32)

    model = IQN("MlpPolicy", SonarEnv(), buffer_size=100)
    assert model.sonar_slice == slice(4, 8) and model.sonar_range == 5.0
    observation = np.array([0, 0, 0, 0, 1.0, 0, 0, 0], dtype=np.float32)
    assert float(model.risk_level(observation, strategy="adaptive")) == pytest.approx(0.2)
    plain = IQN("MlpPolicy", "CartPole-v1", buffer_size=100)
    assert plain.sonar_slice == slice(4, None) and plain.sonar_range == 10.0


def test_learn_warns_when_the_budget_leaves_no_gradient_step():
    model = IQN("MlpPolicy", "CartPole-v1", learning_starts=200, buffer_size=500, seed=0)
    with pytest.warns(UserWarning, match="ends at 100 steps, not past learning_starts=200: no gradient step"):
        model.learn(100)
    assert model._n_updates == 0
    with pytest.warns(UserWarning, match="ends at 200 steps"):  # counted from where a continued run is
        model.learn(100, reset_num_timesteps=False)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.learn(100, reset_num_timesteps=False)  # ends at 300: trains, no warning
    assert model._n_updates > 0


def test_a_model_saved_with_another_adam_eps_keeps_it_when_loaded(tmp_path):
    """Models saved before Adam's eps default changed (torch's 1e-8) resume with their own eps: the optimizer state
    restores it over the new default."""
    model = IQN("MlpPolicy", "CartPole-v1", buffer_size=100, seed=0)
    for group in model.policy.optimizer.param_groups:
        group["eps"] = 1e-8
    model.save(tmp_path / "old.zip")
    loaded = IQN.load(tmp_path / "old.zip")
    assert loaded.policy_kwargs == {} and [group["eps"] for group in loaded.policy.optimizer.param_groups] == [1e-8]


@pytest.mark.filterwarnings("ignore:The number of environments used is greater")
@pytest.mark.parametrize("n_envs, interval", [(1, 10), (3, 10), (4, 10), (12, 10)])
def test_target_network_is_updated_whenever_the_step_count_passes_a_multiple_of_the_interval(monkeypatch, n_envs, interval):
    """With ``n_envs`` envs a call of ``env.step`` is ``n_envs`` steps: the target network follows every
    ``target_update_interval`` environment steps, not ``target_update_interval // n_envs`` calls (3 envs and an
    interval of 10: 10 // 3 = 3 calls would be 9 steps)."""
    from sb3_driqn.iqn import iqn as iqn_module

    model = IQN("MlpPolicy", make_vec_env("CartPole-v1", n_envs=n_envs, seed=0), policy_kwargs=dict(net_arch=[8]), seed=0,
                **{**FAST, "target_update_interval": interval})  # fmt: skip
    updates_at: list[int] = []
    polyak = iqn_module.polyak_update

    def counting(params, target_params, tau):
        params = list(params)
        if params and params[0] is next(model.quantile_net.parameters()):
            updates_at.append(model._n_calls * n_envs)
        return polyak(params, target_params, tau)

    monkeypatch.setattr(iqn_module, "polyak_update", counting)
    calls = 60
    model.learn(calls * n_envs)
    assert model._n_calls == calls
    steps = np.arange(1, calls + 1) * n_envs
    expected = steps[steps // interval > (steps - n_envs) // interval].tolist()
    assert updates_at == expected
    assert len(updates_at) == min(calls * n_envs // interval, calls)


def test_each_env_of_a_batch_explores_on_its_own_coin():
    """``predict`` on a batch of observations (the training envs side by side) tosses one coin per observation:
    about a half of 400 explore at epsilon 0.5, not all or none of them as one coin for the batch would give."""
    model = IQN("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=[8]), seed=0, **FAST)
    observations = np.zeros((400, 4), dtype=np.float32)
    greedy, _ = model.predict(observations, deterministic=True)
    assert len(set(greedy.tolist())) == 1
    model.exploration_rate = 0.5
    np.random.seed(1)
    actions, _ = model.predict(observations)
    # a random action differs from the greedy one half of the time: 100 of 400 expected
    assert actions.shape == (400,) and 60 < int(np.sum(actions != greedy)) < 140
    model.exploration_rate = 0.0
    assert np.array_equal(model.predict(observations)[0], greedy)
    model.exploration_rate = 1.0
    assert 140 < int(np.sum(model.predict(observations)[0] != greedy)) < 260


class PreNEnvsIQN(IQN):
    """IQN with the ``_on_step`` and ``predict`` of before several environments per step (main at ce11769), kept
    here word for word as the reference of one environment."""

    def _on_step(self) -> None:
        self._n_calls += 1
        if self._n_calls % max(self.target_update_interval // self.n_envs, 1) == 0:
            iqn_polyak_update(self.quantile_net.parameters(), self.quantile_net_target.parameters(), self.tau)
            iqn_polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
        self.exploration_rate = self.exploration_schedule(self._current_progress_remaining)
        self.logger.record("rollout/exploration_rate", self.exploration_rate)

    def predict(self, observation, state=None, episode_start=None, deterministic=False, *, strategy=None, cvar=None):
        level = self.risk_level(observation, strategy=strategy, cvar=cvar)
        if not deterministic and np.random.rand() < self.exploration_rate:
            if self.policy.is_vectorized_observation(observation):
                if isinstance(observation, dict):
                    n_batch = observation[next(iter(observation.keys()))].shape[0]
                else:
                    n_batch = observation.shape[0]
                action = np.array([self.action_space.sample() for _ in range(n_batch)])
            else:
                action = np.array(self.action_space.sample())
        else:
            action, state = self.policy.predict(observation, state, episode_start, deterministic, cvar=level)
        return action, state


def iqn_polyak_update(*args):
    from stable_baselines3.common.utils import polyak_update

    return polyak_update(*args)


@pytest.mark.parametrize("env_kind", ["env", "vec_env_of_one"])
def test_one_env_trains_bit_for_bit_as_before_several_envs_per_step(env_kind):
    """With one environment the target updates (every ``target_update_interval`` calls) and the exploration (one
    coin, drawn before the forward pass) are those of before: the parameters, both networks, after a run that
    explores, updates the target several times and trains, are equal to the reference's bit for bit."""

    def trained(algorithm):
        th.manual_seed(0)
        env = gym.make("CartPole-v1") if env_kind == "env" else make_vec_env("CartPole-v1", n_envs=1, seed=3)
        model = algorithm("MlpPolicy", env, policy_kwargs=dict(net_arch=[16]), seed=3,
                          **{**FAST, "target_update_interval": 30, "exploration_fraction": 0.5})  # fmt: skip
        model.learn(600)
        return model

    th.set_num_threads(1)
    reference, model = trained(PreNEnvsIQN), trained(IQN)
    assert model._n_updates == reference._n_updates > 100 and model.n_envs == 1
    state, expected = model.policy.state_dict(), reference.policy.state_dict()
    assert state.keys() == expected.keys() and any("target" in name for name in state)
    for name, value in expected.items():
        assert th.equal(state[name], value), name
    assert model.num_timesteps == reference.num_timesteps and model._episode_num == reference._episode_num
