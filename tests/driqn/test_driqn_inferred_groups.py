"""DRIQN without labels: ``DRIQN(grouping=EpisodeGrouper(...), group_key=None)`` groups each finished episode from
its observations; the grouping survives save/load and checkpoints; bad episodes do not stop training."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from sklearn.metrics import adjusted_rand_score

from sb3_driqn import DRIQN
from sb3_driqn.common.buffers import GroupedReplayBuffer
from sb3_driqn.common.checkpoint import TrainingCheckpointCallback, load_checkpoint, resume_training
from sb3_driqn.common.grouping import EpisodeGrouper
from sb3_driqn.common.inferred_groups import InferredGroupReplayBuffer


class DropoutCartPole(gym.Wrapper):
    """CartPole whose episodes are clean (group 0) or have readings dropping to exactly 0 (group 1, p = 0.4 per
    value and step). ``label`` writes the true group into ``info["noise_group"]`` (for comparison only)."""

    def __init__(self, label: bool = False, max_steps: int | None = None, constant: bool = False):
        super().__init__(gym.make("CartPole-v1"))
        self.label, self.max_steps, self.constant = label, max_steps, constant
        self.group, self.steps = 0, 0

    def _observe(self, observation, info):
        if self.constant:
            observation = np.ones_like(observation)
        elif self.group == 1:
            rng = self.env.unwrapped.np_random
            observation = np.where(rng.random(observation.shape) < 0.4, 0.0, observation)
        if self.label:
            info["noise_group"] = self.group
        return observation.astype(np.float32), info

    def reset(self, **kwargs):
        observation, info = self.env.reset(**kwargs)
        self.group, self.steps = int(self.env.unwrapped.np_random.integers(2)), 0
        return self._observe(observation, info)

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        if self.max_steps is not None and self.steps >= self.max_steps:
            truncated = True
        observation, info = self._observe(observation, info)
        return observation, reward, terminated, truncated, info


SMALL = dict(
    policy_kwargs=dict(net_arch=[16]),
    n_quantiles=4,
    n_target_quantiles=4,
    n_policy_quantiles=4,
    n_cosines=4,
    batch_size=8,
    buffer_size=1_000,
    learning_starts=60,
    train_freq=4,
    target_update_interval=50,
    max_grad_norm=10.0,
)


def grouper(**kwargs) -> EpisodeGrouper:
    return EpisodeGrouper(**{"max_groups": 3, "min_episodes": 6, "refit_interval": 10, **kwargs})


def make_model(label: bool = False, seed: int = 0, env_kwargs: dict | None = None, **kwargs) -> DRIQN:
    arguments = {**SMALL, "seed": seed, "grouping": grouper(), "group_key": "noise_group" if label else None, **kwargs}
    return DRIQN("MlpPolicy", DropoutCartPole(label=label, **(env_kwargs or {})), **arguments)


def test_driqn_finds_the_groups_without_labels():
    model = make_model(label=True)  # the labels are only recorded for the comparison, never used
    model.learn(400)
    buffer = model.replay_buffer
    assert isinstance(buffer, InferredGroupReplayBuffer) and buffer.grouping.is_fitted
    summary = buffer.grouping_summary()
    assert summary["groups"] == [0, 1] and summary["adjusted_rand_index"] == 1.0
    assert model._n_updates > 0
    buffer.check_consistency()
    batches = buffer.sample_groups(4)
    assert sorted(batches) == [0, 1]


def test_the_same_run_without_labels_gives_the_same_groups():
    labelled = make_model(label=True)
    labelled.learn(300)
    unlabelled = make_model(label=False)  # built after the first run: seeding resets the global generators
    unlabelled.learn(300)
    assert unlabelled.replay_buffer.reference_key is None
    assert np.array_equal(labelled.replay_buffer.group_ids, unlabelled.replay_buffer.group_ids)
    assert unlabelled.replay_buffer.grouping_summary()["adjusted_rand_index"] is None


def test_grouping_given_as_keyword_arguments():
    model = DRIQN("MlpPolicy", DropoutCartPole(), grouping={"n_groups": 2, "min_episodes": 4}, group_key=None, **SMALL)
    assert isinstance(model.replay_buffer, InferredGroupReplayBuffer)
    assert model.replay_buffer.grouping.n_groups == 2 and model.replay_buffer.grouping.min_episodes == 4


def test_one_group_until_the_first_fit():
    model = make_model(grouping=grouper(min_episodes=500, max_history=500))
    model.learn(300)
    assert not model.replay_buffer.grouping.is_fitted and model.replay_buffer.n_groups == 1
    assert model._n_updates > 0


def test_too_short_and_constant_episodes_do_not_stop_training():
    with pytest.warns(UserWarning, match="too short"):
        model = make_model(env_kwargs={"max_steps": 1})  # every episode: 2 observations, below min_length=3
        model.learn(200)
    assert model.replay_buffer.grouping.n_unusable_episodes == model.replay_buffer.n_finished_episodes > 100
    assert model._n_updates > 0
    constant = make_model(env_kwargs={"constant": True})
    constant.learn(250)
    assert constant.replay_buffer.grouping.is_fitted and constant.replay_buffer.grouping.group_ids == [0]


def test_save_and_load_keep_the_grouping(tmp_path):
    model = make_model(label=True)
    model.learn(400)
    model.save(tmp_path / "model.zip")
    loaded = DRIQN.load(tmp_path / "model.zip", env=DropoutCartPole(label=True))
    original, restored = model.replay_buffer.grouping, loaded.replay_buffer.grouping
    assert isinstance(loaded.replay_buffer, InferredGroupReplayBuffer) and restored is not original
    assert restored.n_fits == original.n_fits and restored.n_episodes_seen == original.n_episodes_seen
    rng = np.random.default_rng(0)
    probes = [np.where(rng.random((20, 4)) < 0.4 * (i % 2), 0.0, rng.normal(size=(20, 4))) for i in range(6)]
    assert np.array_equal(restored.predict(probes), original.predict(probes))
    # after loading a replay buffer, the model's own copy follows the loaded buffer's grouper
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert loaded.replay_buffer_kwargs["grouping"] is loaded.replay_buffer.grouping


class StopAt(Exception):
    pass


def test_checkpoint_resume_continues_exactly_with_the_same_groups(tmp_path):
    from stable_baselines3.common.callbacks import BaseCallback

    class Interrupt(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps >= 300:
                raise StopAt
            return True

    th.set_num_threads(1)
    straight = make_model(label=True)
    straight.learn(400)
    interrupted = make_model(label=True)
    with pytest.raises(StopAt):
        interrupted.learn(400, callback=[TrainingCheckpointCallback(200, tmp_path), Interrupt()])
    checkpoint = load_checkpoint(tmp_path)
    assert checkpoint.model.replay_buffer.grouping.n_episodes_seen > 0
    resumed = resume_training(tmp_path, 400)
    for name, value in straight.policy.state_dict().items():
        assert th.equal(value, resumed.policy.state_dict()[name]), name
    assert np.array_equal(straight.replay_buffer.group_ids, resumed.replay_buffer.group_ids)
    assert straight.replay_buffer.grouping.n_fits == resumed.replay_buffer.grouping.n_fits
    assert straight.replay_buffer.grouping_summary() == resumed.replay_buffer.grouping_summary()


@pytest.mark.filterwarnings("ignore:DRIQN.learn. the run ends")
def test_inferred_groups_match_the_oracle_groups_of_labelled_driqn():
    collect_only = {"learning_starts": 10_000}  # the same random actions, so the same episodes in both buffers
    inferred = make_model(label=True, **collect_only)
    oracle = DRIQN("MlpPolicy", DropoutCartPole(label=True), seed=0, **{**SMALL, **collect_only})
    inferred.learn(400)
    oracle.learn(400)
    assert type(oracle.replay_buffer) is GroupedReplayBuffer
    stored = min(inferred.replay_buffer.pos, oracle.replay_buffer.pos)
    np.testing.assert_array_equal(inferred.replay_buffer.observations[:stored], oracle.replay_buffer.observations[:stored])
    # finished episodes: the inferred groups are the oracle's up to a renaming
    grouped = inferred.replay_buffer.group_ids[:stored, 0] >= 0
    assert (
        adjusted_rand_score(
            oracle.replay_buffer.group_ids[:stored, 0][grouped], inferred.replay_buffer.group_ids[:stored, 0][grouped]
        )
        == 1.0
    )


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"group_key": None}, "group_key=None must be a non-empty string \\(an info key\\); None only with a grouping"),
        ({"grouping": "bic"}, "grouping='bic' must be None \\(labels from info\\), an EpisodeGrouper or a dict"),
        ({"grouping": {"n_groups": 0}}, "n_groups=0 must be None \\(chosen by BIC\\)"),
        (
            {"grouping": EpisodeGrouper(), "replay_buffer_class": GroupedReplayBuffer},
            "must be None or an InferredGroupReplayBuffer subclass with grouping",
        ),
        (
            {"grouping": EpisodeGrouper(), "optimize_memory_usage": True},
            "optimize_memory_usage=True is not supported by InferredGroupReplayBuffer",
        ),
    ],
)
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DRIQN("MlpPolicy", DropoutCartPole(), **{**SMALL, **kwargs})


def test_two_envs_side_by_side_group_each_of_their_episodes_whole(tmp_path):
    """Two CartPoles with episodes of their own lengths (at most 9 steps in one, 13 in the other): each finished
    episode's transitions join one group, in the env that ran it, while the other env's episode is still in
    progress (not sampleable); the inferred groups match the true ones; the pair resumes exactly from a checkpoint."""
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv

    class Record(BaseCallback):
        def __init__(self):
            super().__init__()
            self.rows: list[tuple[int, list[bool]]] = []

        def _on_step(self) -> bool:
            self.rows.append((int(self.model.replay_buffer.pos), [bool(done) for done in self.locals["dones"]]))
            return True

    class Interrupt(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps >= 300:
                raise StopAt
            return True

    def build() -> DRIQN:
        env = DummyVecEnv([lambda steps=steps: DropoutCartPole(label=True, max_steps=steps) for steps in (9, 13)])
        return DRIQN("MlpPolicy", env, **{**SMALL, "seed": 2, "grouping": grouper(), "group_key": "noise_group"})

    th.set_num_threads(1)
    model = build()
    record = Record()
    model.learn(400, callback=record)
    buffer = model.replay_buffer
    assert isinstance(buffer, InferredGroupReplayBuffer) and buffer.n_envs == 2 and buffer.grouping.is_fitted
    assert buffer.grouping_summary()["adjusted_rand_index"] == 1.0
    for env_index in range(2):
        episode: list[int] = []
        for row, dones in record.rows:
            episode.append(row)
            if dones[env_index]:  # a finished episode: all its transitions in one group
                groups = np.unique(buffer.group_ids[episode, env_index])
                assert len(groups) == 1 and groups[0] >= 0, (env_index, episode, groups)
                episode = []
        assert np.all(buffer.group_ids[episode, env_index] == -1), "the episode in progress is sampleable"
    buffer.check_consistency()
    assert model._n_updates > 0

    interrupted = build()
    with pytest.raises(StopAt):
        interrupted.learn(400, callback=[TrainingCheckpointCallback(200, tmp_path), Interrupt()])
    resumed = resume_training(tmp_path, 400)
    for name, value in model.policy.state_dict().items():
        assert th.equal(value, resumed.policy.state_dict()[name]), name
    assert np.array_equal(buffer.group_ids, resumed.replay_buffer.group_ids)
    assert buffer.grouping_summary() == resumed.replay_buffer.grouping_summary()
