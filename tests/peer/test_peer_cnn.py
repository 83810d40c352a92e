"""sb3-contrib's tests/test_cnn.py (its QRDQN cases) for IQN and DRIQN.

Adaptations: QRDQN's ``policy_kwargs["n_quantiles"]`` is IQN's ``n_quantiles``. ``test_feature_extractor_target_net``
seeds FakeImageEnv's observation space, checks the polyak update by its formula (see there), and stops learning by
replacing ``model.lr_schedule``, which DRIQN's body follows by default (since 0.2.0);
``test_driqn_paper_decay_body_schedule_is_its_own`` checks that the paper's body schedule does not.
"""

import os
from copy import deepcopy

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.envs import FakeImageEnv
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize, VecTransposeImage, is_vecenv_wrapped

from sb3_driqn import DRIQN, IQN

MODEL_LIST = [IQN, DRIQN]
EXTRA = {IQN: {}, DRIQN: {"qp_backend": "exact"}}


@pytest.mark.parametrize("model_class", MODEL_LIST)
def test_cnn(tmp_path, model_class):
    SAVE_NAME = "cnn_model.zip"
    # Fake grayscale with frameskip; lower resolution than Atari to check that the network handles it
    env = FakeImageEnv(screen_height=40, screen_width=40, n_channels=1, discrete=True)
    # Avoid memory error when using replay buffer; reduce the size of the features and the number of quantiles
    kwargs = dict(
        train_freq=4,
        buffer_size=250,
        n_quantiles=10,
        policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=8)),
    )
    model = model_class("CnnPolicy", env, **kwargs, **EXTRA[model_class]).learn(128)

    obs, _ = env.reset()
    # FakeImageEnv is channel last by default and should be wrapped
    assert is_vecenv_wrapped(model.get_env(), VecTransposeImage)

    # Test stochastic predict with channel last input
    model.exploration_rate = 0.9
    for _ in range(10):
        model.predict(obs, deterministic=False)

    action, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / SAVE_NAME)
    del model

    model = model_class.load(tmp_path / SAVE_NAME)
    # Check that the prediction is the same
    assert np.allclose(action, model.predict(obs, deterministic=True)[0])
    os.remove(str(tmp_path / SAVE_NAME))


def patch_qrdqn_names_(model):
    # Small hack to make the test work with QRDQN (and IQN, which names its networks the same)
    model.critic = model.quantile_net
    model.critic_target = model.quantile_net_target


def params_should_match(params, other_params):
    for param, other_param in zip(params, other_params, strict=True):
        assert th.allclose(param, other_param)


def params_should_differ(params, other_params):
    for param, other_param in zip(params, other_params, strict=True):
        assert not th.allclose(param, other_param)


@pytest.mark.parametrize("model_class", MODEL_LIST)
def test_feature_extractor_target_net(model_class):
    env = FakeImageEnv(screen_height=40, screen_width=40, n_channels=1, discrete=True)
    # Adaptation: FakeImageEnv draws its observations from an unseeded space; seed it so that the test is repeatable
    env.observation_space.seed(0)
    kwargs = dict(
        buffer_size=250,
        learning_starts=100,
        train_freq=4,
        n_quantiles=10,
        policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=8)),
        **EXTRA[model_class],
    )
    model = model_class("CnnPolicy", env, seed=0, **kwargs)
    patch_qrdqn_names_(model)

    # Critic and target should be equal at the begginning of training
    params_should_match(model.critic.parameters(), model.critic_target.parameters())
    model.learn(200)
    # Critic and target should differ
    params_should_differ(model.critic.parameters(), model.critic_target.parameters())

    # Re-initialize and collect some random data (without doing gradient steps)
    model = model_class("CnnPolicy", env, seed=0, **kwargs).learn(10)
    patch_qrdqn_names_(model)

    original_param = deepcopy(list(model.critic.parameters()))
    original_target_param = deepcopy(list(model.critic_target.parameters()))

    # Deactivate copy to target
    model.tau = 0.0
    model.train(gradient_steps=1)
    # Target should be the same
    params_should_match(original_target_param, model.critic_target.parameters())
    # not the same for critic net (updated by gradient descent)
    params_should_differ(original_param, model.critic.parameters())

    # Update the reference as it should not change in the next step
    original_param = deepcopy(list(model.critic.parameters()))

    # Deactivate learning rate
    model.lr_schedule = lambda _: 0.0
    # Re-activate polyak update
    model.tau = 0.01
    # Special case for QRDQN: target net is updated in the `collect_rollouts()` not the `train()` method
    model.target_update_interval = 1
    model._on_step()

    model.train(gradient_steps=1)
    # Target should have changed now (due to polyak update). Adaptation: sb3-contrib's allclose-based check can miss
    # a move of tau times one Adam step (IQN's Adam eps is QR-DQN's 0.01 / batch_size, so parameters with tiny
    # gradients barely move); check the polyak formula and an exact change instead
    target_after = model.critic_target.parameters()
    for before, online, after in zip(original_target_param, original_param, target_after, strict=True):
        assert th.allclose(after, (1 - model.tau) * before + model.tau * online, rtol=0, atol=1e-7)
        assert not th.equal(after, before)
    # Critic should be the same
    params_should_match(original_param, model.critic.parameters())


def test_driqn_paper_decay_body_schedule_is_its_own():
    """DRIQN's paper body schedule does not follow ``model.lr_schedule``: with the output layer at learning rate
    0 the body still moves, and the output layer does not."""
    env = FakeImageEnv(screen_height=40, screen_width=40, n_channels=1, discrete=True)
    model = DRIQN(
        "CnnPolicy",
        env,
        seed=0,
        buffer_size=250,
        learning_starts=100,
        n_quantiles=10,
        policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=8)),
        qp_backend="exact",
        body_learning_rate="paper_decay",
    ).learn(110)
    output_before = deepcopy(list(model.policy.output_layer.parameters()))
    body_before = deepcopy(model._body_parameters())
    model.lr_schedule = lambda _: 0.0
    model.train(gradient_steps=1)
    params_should_match(output_before, model.policy.output_layer.parameters())
    assert any(not th.allclose(before, after) for before, after in zip(body_before, model._body_parameters()))


@pytest.mark.parametrize("model_class", MODEL_LIST)
@pytest.mark.parametrize("normalize_images", [True, False])
def test_image_like_input(model_class, normalize_images):
    """
    Check that we can handle image-like input (3D tensor) when normalize_images=False
    """
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1, channel_first=True, discrete=True)
    vec_env = VecNormalize(DummyVecEnv([lambda: env]))
    # Reduce the size of the features; deactivate normalization
    kwargs = dict(
        policy_kwargs=dict(
            normalize_images=normalize_images,
            features_extractor_kwargs=dict(features_dim=8),
        ),
        seed=1,
        buffer_size=250,
        train_freq=4,
        **EXTRA[model_class],
    )
    if normalize_images:
        with pytest.raises(AssertionError):
            model_class("CnnPolicy", vec_env, **kwargs).learn(128)
    else:
        model_class("CnnPolicy", vec_env, **kwargs).learn(128)
