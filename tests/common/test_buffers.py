"""Tests of the grouped replay buffer: alignment of ids, per-group sampling, circular overwrite, pickling, memory."""

from __future__ import annotations

import io
import warnings

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl

from sb3_driqn.common.buffers import GroupedReplayBuffer

OBS_SPACE = spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float32)
ACTION_SPACE = spaces.Discrete(9)


def make_buffer(buffer_size=20, n_envs=1, **kwargs) -> GroupedReplayBuffer:
    return GroupedReplayBuffer(buffer_size, OBS_SPACE, ACTION_SPACE, device="cpu", n_envs=n_envs, **kwargs)


def add_step(buffer, step: int, groups: list[int | None], truncated: list[bool] | None = None, done: list[bool] | None = None):
    """One vectorised step whose observation encodes (step, env) and whose reward is the group id."""
    n_envs = len(groups)
    obs = np.array([[step, env, 0.0] for env in range(n_envs)], dtype=np.float32)
    next_obs = obs + np.array([1.0, 0.0, 0.0], dtype=np.float32)  # the observation of the next step
    actions = np.array([(step + env) % 9 for env in range(n_envs)])
    rewards = np.array([float(group) if isinstance(group, int | float) else -1.0 for group in groups], dtype=np.float32)
    dones = np.array(done if done is not None else [False] * n_envs, dtype=np.float32)
    infos = []
    for env, group in enumerate(groups):
        info = {} if group is None else {"noise_group": group}
        if truncated is not None and truncated[env]:
            info["TimeLimit.truncated"] = True
        infos.append(info)
    buffer.add(obs, next_obs, actions, rewards, dones, infos)


def brute_force_members(buffer: GroupedReplayBuffer, group: int) -> set[int]:
    return set(np.flatnonzero(buffer.group_ids.reshape(-1) == group).tolist())


# ----------------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n_envs", [1, 3])
def test_group_ids_stay_aligned_with_transitions(n_envs):
    rng = np.random.default_rng(0)
    buffer = make_buffer(buffer_size=60, n_envs=n_envs, n_groups=3)
    for step in range(15):
        add_step(buffer, step, [int(g) for g in rng.integers(0, 3, size=n_envs)])
    buffer.check_consistency()
    np.random.seed(1)
    batches = buffer.sample_groups(64)
    assert set(batches) == {g for g in range(3) if buffer.group_counts()[g] > 0}
    for group, batch in batches.items():
        assert batch.observations.shape == (64, 3)
        # reward encodes the group; the observation encodes (step, env) whose stored id must be the group
        assert th.all(batch.rewards == group)
        steps = batch.observations[:, 0].long().numpy()
        envs = batch.observations[:, 1].long().numpy()
        assert np.all(buffer.group_ids[steps, envs] == group)
        assert th.allclose(batch.next_observations, batch.observations + th.tensor([1.0, 0.0, 0.0]))
        assert th.all(batch.actions.squeeze(1) == th.as_tensor((steps + envs) % 9))
    samples, ids = buffer.sample_with_group_ids(50)
    assert np.array_equal(ids, samples.rewards.squeeze(1).long().numpy())


def test_each_group_is_sampled_uniformly_from_its_own_transitions():
    buffer = make_buffer(buffer_size=40, n_envs=2)
    for step in range(20):
        add_step(buffer, step, [step % 2, 1])  # group 0: 10 slots, group 1: 30 slots
    np.random.seed(3)
    seen = {0: [], 1: []}
    for _ in range(100):
        for group, batch in buffer.sample_groups(60).items():
            seen[group].append(batch.observations[:, :2].numpy())
    for group, count in ((0, 10), (1, 30)):
        pairs = np.concatenate(seen[group])
        keys, frequencies = np.unique(pairs[:, 0] * 2 + pairs[:, 1], return_counts=True)
        assert len(keys) == count == buffer.group_counts()[group]
        expected = len(pairs) / count
        assert np.all(np.abs(frequencies - expected) < 5 * np.sqrt(expected))  # loose: 5 standard deviations


@pytest.mark.parametrize("optimize_memory_usage", [False, True])
@pytest.mark.parametrize("n_envs", [1, 2])
def test_circular_overwrite_keeps_indices_consistent(optimize_memory_usage, n_envs):
    rng = np.random.default_rng(5)
    buffer = make_buffer(
        buffer_size=8 * n_envs,
        n_envs=n_envs,
        optimize_memory_usage=optimize_memory_usage,
        handle_timeout_termination=not optimize_memory_usage,
    )
    for step in range(41):
        add_step(buffer, step, [int(g) for g in rng.integers(0, 4, size=n_envs)])
        buffer.check_consistency()
        for group in range(buffer.n_groups):
            assert set(buffer.group_slots(group).tolist()) == brute_force_members(buffer, group)
    assert buffer.full
    stored = buffer.group_counts().sum()
    assert stored == (7 * n_envs if optimize_memory_usage else 8 * n_envs)
    np.random.seed(0)
    for group, batch in buffer.sample_groups(200).items():
        steps = batch.observations[:, 0].long().numpy()
        assert np.all(steps >= 41 - 8 + (1 if optimize_memory_usage else 0))  # only live transitions
        assert th.all(batch.rewards == group)
        # next observation is that of the same transition (in the memory-optimised variant: the next slot)
        assert th.allclose(batch.next_observations, batch.observations + th.tensor([1.0, 0.0, 0.0]))


def test_single_group_sampling_draws_exactly_like_sb3_replay_buffer():
    grouped = make_buffer(buffer_size=30, n_envs=2)
    plain = ReplayBuffer(30, OBS_SPACE, ACTION_SPACE, device="cpu", n_envs=2)
    for step in range(25):  # overwrites
        add_step(grouped, step, [0, 0])
        obs = np.array([[step, env, 0.0] for env in range(2)], dtype=np.float32)
        next_obs = obs + np.array([1.0, 0.0, 0.0], dtype=np.float32)
        plain.add(obs, next_obs, np.array([step % 9, (step + 1) % 9]), np.zeros(2), np.zeros(2), [{}, {}])
    np.random.seed(42)
    from_groups = grouped.sample_groups(16)[0]
    state_after_groups = np.random.get_state()[1].copy()
    np.random.seed(42)
    from_plain = plain.sample(16)
    assert np.array_equal(np.random.get_state()[1], state_after_groups)  # same random numbers consumed
    assert th.equal(from_groups.observations, from_plain.observations)
    assert th.equal(from_groups.actions, from_plain.actions)
    np.random.seed(7)
    a = grouped.sample(16)
    np.random.seed(7)
    b = plain.sample(16)
    assert th.equal(a.observations, b.observations) and th.equal(a.next_observations, b.next_observations)


def test_number_of_groups_grows_on_first_sight():
    buffer = make_buffer()
    assert buffer.n_groups == 0
    add_step(buffer, 0, [3])
    assert buffer.n_groups == 4 and list(buffer.group_counts()) == [0, 0, 0, 1]
    add_step(buffer, 1, [1])
    assert list(buffer.group_counts()) == [0, 1, 0, 1]
    assert set(buffer.sample_groups(4)) == {1, 3}
    buffer.check_consistency()
    big = make_buffer(buffer_size=4)
    add_step(big, 0, [200])  # beyond int8: the id array widens
    assert big.group_ids.dtype == np.int16 and big.n_groups == 201
    big.check_consistency()


def test_unlabeled_transitions_go_to_one_group_with_one_warning():
    buffer = make_buffer(unlabeled_group=1, n_groups=2)
    with pytest.warns(UserWarning, match="unlabeled"):
        add_step(buffer, 0, [None])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        add_step(buffer, 1, [None])
        add_step(buffer, 2, [0])
    assert list(buffer.group_counts()) == [1, 2]
    buffer.check_consistency()


@pytest.mark.parametrize(
    "group, message",
    [
        (-1, "must be >= 0"),
        (2, "is unknown: n_groups=2"),
        (1.0, "must be an integer"),
        ("a", "must be an integer"),
        (True, "must be an integer"),
    ],
)
def test_bad_group_ids_raise_and_leave_the_buffer_unchanged(group, message):
    buffer = make_buffer(n_groups=2)
    add_step(buffer, 0, [1])
    with pytest.raises(ValueError, match=message):
        add_step(buffer, 1, [group])
    assert buffer.pos == 1 and list(buffer.group_counts()) == [0, 1]


def test_invalid_arguments():
    with pytest.raises(ValueError, match="n_groups=0"):
        make_buffer(n_groups=0)
    with pytest.raises(ValueError, match="group_key"):
        make_buffer(group_key="")
    with pytest.raises(ValueError, match="unlabeled_group=3"):
        make_buffer(n_groups=2, unlabeled_group=3)
    with pytest.raises(ValueError, match="Dict"):
        GroupedReplayBuffer(10, spaces.Dict({"a": OBS_SPACE}), ACTION_SPACE)
    buffer = make_buffer(n_envs=2)
    with pytest.raises(ValueError, match="one info dict per environment"):
        buffer.add(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(2), np.zeros(2), np.zeros(2), [{}])
    with pytest.raises(ValueError, match="no transition yet"):
        buffer.sample_groups(4)
    add_step(buffer, 0, [0, 1])
    with pytest.raises(ValueError, match="batch_size_per_group=0"):
        buffer.sample_groups(0)


def test_timeouts_are_not_terminal_as_in_sb3():
    buffer = make_buffer(n_groups=2)
    add_step(buffer, 0, [0], truncated=[True], done=[True])  # time limit: bootstrap
    add_step(buffer, 1, [1], truncated=[False], done=[True])  # real termination
    batches = buffer.sample_groups(8)
    assert th.all(batches[0].dones == 0) and th.all(batches[1].dones == 1)
    no_timeouts = make_buffer(n_groups=2, handle_timeout_termination=False)
    add_step(no_timeouts, 0, [0], truncated=[True], done=[True])
    assert th.all(no_timeouts.sample_groups(4)[0].dones == 1)


def test_pickle_round_trip_keeps_ids_and_index_structures():
    rng = np.random.default_rng(9)
    buffer = make_buffer(buffer_size=12, n_envs=2)
    for step in range(17):
        add_step(buffer, step, [int(g) for g in rng.integers(0, 3, size=2)])
    stream = io.BytesIO()
    save_to_pkl(stream, buffer)  # what model.save_replay_buffer does
    stream.seek(0)
    restored = load_from_pkl(stream)
    assert isinstance(restored, GroupedReplayBuffer)
    assert np.array_equal(restored.group_ids, buffer.group_ids)
    assert list(restored.group_counts()) == list(buffer.group_counts())
    restored.check_consistency()
    np.random.seed(2)
    before = buffer.sample_groups(10)
    np.random.seed(2)
    after = restored.sample_groups(10)
    for group in before:
        assert th.equal(before[group].observations, after[group].observations)
    for step in range(17, 30):  # still works after loading, through more overwrites
        add_step(restored, step, [int(g) for g in rng.integers(0, 3, size=2)])
        restored.check_consistency()


def test_reset_and_extend():
    buffer = make_buffer(buffer_size=6, n_groups=2)
    for step in range(4):
        add_step(buffer, step, [step % 2])
    buffer.reset()
    assert buffer.size() == 0 and list(buffer.group_counts()) == [0, 0]
    buffer.check_consistency()
    obs = np.zeros((3, 1, 3), dtype=np.float32)
    buffer.extend(obs, obs, np.zeros((3, 1)), np.zeros((3, 1)), np.zeros((3, 1)), [[{"noise_group": 1}]] * 3)
    assert list(buffer.group_counts()) == [0, 3]


def _nbytes(buffer) -> int:
    return sum(value.nbytes for value in vars(buffer).values() if isinstance(value, np.ndarray))


@pytest.mark.parametrize("optimize_memory_usage", [False, True])
def test_memory_at_one_million_transitions_within_ten_percent_of_sb3(optimize_memory_usage):
    # np.zeros is lazily allocated, so this costs little real memory; nbytes counts the full arrays.
    observation_space = spaces.Box(-np.inf, np.inf, shape=(26,), dtype=np.float32)
    kwargs = dict(optimize_memory_usage=optimize_memory_usage, handle_timeout_termination=not optimize_memory_usage)
    plain = ReplayBuffer(1_000_000, observation_space, ACTION_SPACE, device="cpu", **kwargs)
    grouped = GroupedReplayBuffer(1_000_000, observation_space, ACTION_SPACE, device="cpu", **kwargs)
    overhead = _nbytes(grouped) / _nbytes(plain) - 1
    assert overhead <= 0.10, f"{overhead:.1%}"
    assert grouped.group_ids.dtype == np.int8


@pytest.mark.parametrize("n_groups", [1, 3])
def test_concatenated_sampling_equals_per_group_sampling(n_groups):
    buffer = make_buffer(buffer_size=30, n_envs=2)
    for step in range(20):
        add_step(buffer, step, [step % n_groups, (step + 1) % n_groups])
    np.random.seed(11)
    batches = buffer.sample_groups(7)
    np.random.seed(11)
    group_ids, sizes, concatenated = buffer.sample_groups_concatenated(7)
    assert group_ids == list(batches) and sizes == [7] * len(batches)
    for field, parts in zip(concatenated, zip(*batches.values())):
        if field is not None:
            assert th.equal(field, th.cat(parts))
