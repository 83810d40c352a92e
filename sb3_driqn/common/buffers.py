"""A replay buffer partitioned into groups (DRIQN's noise subgroups), with independent sampling per group.

Every transition carries a small integer group id, read from ``infos[i][group_key]`` (``"noise_group"`` by
default: the index of the episode's noise condition that ``usv_nav.noise.NoiseMixture`` reports) when the
transition is added. ``GroupedReplayBuffer.sample_groups(batch_size)`` then draws one mini-batch per non-empty
group, each uniformly from that group's transitions, in time proportional to the batch size: the buffer keeps
the flat slot indices sorted by group in one permutation array (one segment per group, then a segment of empty
slots) with the inverse permutation, and moves a slot between segments by O(J) swaps when it is (over)written.

Transitions without a label go to ``unlabeled_group`` (0 by default) and trigger one warning; negative, unknown
(``>= n_groups`` when ``n_groups`` is given) or non-integer ids raise ``ValueError``. With ``n_groups=None`` the
number of groups grows to the largest id seen plus one. ``sample`` itself is SB3's, with the same random draws.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.type_aliases import DictReplayBufferSamples, ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from sb3_driqn.common.io import is_integer

__all__ = ["GroupedDictReplayBuffer", "GroupedReplayBuffer"]

_MAX_GROUPS = int(np.iinfo(np.int16).max)


class GroupedReplayBuffer(ReplayBuffer):
    """
    Replay buffer whose transitions carry a group id, with independent uniform sampling per group.

    :param buffer_size: Max number of transitions in the buffer (over all envs, as in SB3)
    :param observation_space: Observation space (a ``Dict`` space needs :class:`GroupedDictReplayBuffer`)
    :param action_space: Action space
    :param device: PyTorch device of the sampled tensors
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: SB3's memory-efficient variant (observations and next observations share
        one array); the slot whose observation was just overwritten leaves its group until it is rewritten
    :param handle_timeout_termination: treat ``TimeLimit.truncated`` as not done (as SB3)
    :param group_key: the ``info`` key that holds the group id of a transition
    :param n_groups: number of groups J (ids ``0..J-1``); ``None`` grows it on first sight of a new id
    :param unlabeled_group: the group of transitions whose ``info`` has no ``group_key`` (a warning is emitted
        the first time)
    """

    group_ids: np.ndarray

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: Any = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        group_key: str = "noise_group",
        n_groups: int | None = None,
        unlabeled_group: int = 0,
    ):
        if isinstance(observation_space, spaces.Dict) and not isinstance(self, DictReplayBuffer):
            raise ValueError(
                f"{type(self).__name__} does not support Dict observation spaces; use GroupedDictReplayBuffer "
                "(DRIQN picks it for a Dict space) or flatten the observation"
            )
        if not isinstance(group_key, str) or not group_key:
            raise ValueError(f"group_key={group_key!r} must be a non-empty string (an info key)")
        if n_groups is not None and not (is_integer(n_groups) and 1 <= n_groups <= _MAX_GROUPS):
            raise ValueError(f"n_groups={n_groups!r} must be None (grow on first sight) or an integer in [1, {_MAX_GROUPS}]")
        if not (is_integer(unlabeled_group) and 0 <= unlabeled_group < (n_groups or _MAX_GROUPS)):
            raise ValueError(f"unlabeled_group={unlabeled_group!r} must be an integer in [0, {(n_groups or _MAX_GROUPS) - 1}]")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
        )
        if optimize_memory_usage and self.buffer_size < 2:
            raise ValueError(f"optimize_memory_usage=True needs buffer_size >= 2 * n_envs; got buffer_size={buffer_size}")
        self.group_key = group_key
        self.fixed_n_groups = None if n_groups is None else int(n_groups)
        self.unlabeled_group = int(unlabeled_group)
        self._warned_unlabeled = False
        self._reset_groups(0 if n_groups is None else int(n_groups))

    # ------------------------------------------------------------------------------------------------------------------
    # Index structures
    # ------------------------------------------------------------------------------------------------------------------

    def _reset_groups(self, n_groups: int) -> None:
        capacity = self.buffer_size * self.n_envs
        index_dtype = np.int32 if capacity < np.iinfo(np.int32).max else np.int64
        id_dtype = np.int8 if n_groups <= np.iinfo(np.int8).max else np.int16
        # -1 marks an empty slot
        self.group_ids = np.full((self.buffer_size, self.n_envs), -1, dtype=id_dtype)
        # Slots (flat index t * n_envs + e) sorted by group: group j is _order[_starts[j]:_starts[j + 1]], the
        # empty slots are _order[_starts[J]:]. _position is the inverse permutation.
        self._order = np.arange(capacity, dtype=index_dtype)
        self._position = np.arange(capacity, dtype=index_dtype)
        self._starts = [0] * (n_groups + 1)

    @property
    def n_groups(self) -> int:
        """The number of groups J (ids 0..J-1), including groups without transitions."""
        return len(self._starts) - 1

    def group_counts(self) -> np.ndarray:
        """Number of (sampleable) transitions per group, shape (J,)."""
        return np.diff(np.asarray(self._starts, dtype=np.int64))

    def _grow(self, n_groups: int) -> None:
        if n_groups > _MAX_GROUPS:
            raise ValueError(f"group id {n_groups - 1} is too large: at most {_MAX_GROUPS} groups are supported")
        end_of_groups = self._starts[-1]
        self._starts.extend([end_of_groups] * (n_groups - self.n_groups))
        if n_groups > np.iinfo(self.group_ids.dtype).max:
            self.group_ids = self.group_ids.astype(np.int16)

    def _swap(self, first: int, second: int) -> None:
        order, position = self._order, self._position
        slot_a, slot_b = int(order[first]), int(order[second])
        order[first], order[second] = slot_b, slot_a
        position[slot_b], position[slot_a] = first, second

    def _move(self, slot: int, source: int, target: int) -> None:
        """Move a flat slot from segment ``source`` to segment ``target`` (segment J = empty slots): O(|a - b|)."""
        starts = self._starts
        if source < target:
            for segment in range(source, target):  # to the end of this segment, then shift the boundary left
                last = starts[segment + 1] - 1
                self._swap(int(self._position[slot]), last)
                starts[segment + 1] = last
        else:
            for segment in range(source, target, -1):  # to the start of this segment, then shift the boundary right
                first = starts[segment]
                self._swap(int(self._position[slot]), first)
                starts[segment] = first + 1

    def _assign(self, time_index: int, env_index: int, group: int) -> None:
        """Put the slot (time_index, env_index) into ``group`` (``-1``: empty)."""
        empty_segment = self.n_groups
        old = int(self.group_ids[time_index, env_index])
        source = empty_segment if old < 0 else old
        target = empty_segment if group < 0 else group
        if source != target:
            self._move(time_index * self.n_envs + env_index, source, target)
        self.group_ids[time_index, env_index] = group

    # ------------------------------------------------------------------------------------------------------------------
    # Adding
    # ------------------------------------------------------------------------------------------------------------------

    def _read_group_ids(self, infos: list[dict[str, Any]]) -> list[int]:
        if len(infos) != self.n_envs:
            raise ValueError(f"got {len(infos)} infos for n_envs={self.n_envs}; pass one info dict per environment")
        ids = []
        for env_index, info in enumerate(infos):
            value = info.get(self.group_key) if info is not None else None
            if value is None:
                if not self._warned_unlabeled:
                    self._warned_unlabeled = True
                    warnings.warn(
                        f"transition without info[{self.group_key!r}]: unlabeled transitions go to group "
                        f"{self.unlabeled_group} (GroupedReplayBuffer(unlabeled_group=...)); warning only once",
                        UserWarning,
                        stacklevel=3,
                    )
                ids.append(self.unlabeled_group)
                continue
            if not is_integer(value):
                raise ValueError(
                    f"info[{self.group_key!r}]={value!r} (env {env_index}) must be an integer group id, "
                    f"not {type(value).__name__}"
                )
            value = int(value)
            if value < 0:
                raise ValueError(f"info[{self.group_key!r}]={value} (env {env_index}) must be >= 0")
            if self.fixed_n_groups is not None and value >= self.fixed_n_groups:
                raise ValueError(
                    f"info[{self.group_key!r}]={value} (env {env_index}) is unknown: n_groups={self.fixed_n_groups} "
                    f"allows ids 0..{self.fixed_n_groups - 1}"
                )
            ids.append(value)
        return ids

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        ids = self._read_group_ids(infos)  # validate before anything is written
        needed = max(ids) + 1
        if needed > self.n_groups:
            self._grow(needed)
        time_index = self.pos
        super().add(obs, next_obs, action, reward, done, infos)
        for env_index, group in enumerate(ids):
            self._assign(time_index, env_index, group)
        if self.optimize_memory_usage:
            # The observation of slot pos (the oldest transition once full) was just overwritten by next_obs:
            # that transition is invalid until rewritten (SB3's sample skips it the same way).
            for env_index in range(self.n_envs):
                if self.group_ids[self.pos, env_index] >= 0:
                    self._assign(self.pos, env_index, -1)

    def reset(self) -> None:
        super().reset()
        self._reset_groups(self.n_groups)

    # ------------------------------------------------------------------------------------------------------------------
    # Sampling
    # ------------------------------------------------------------------------------------------------------------------

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> ReplayBufferSamples:
        # Same random draw as SB3's ReplayBuffer._get_samples, so IQN samples identically from either buffer.
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        return self._samples_at(batch_inds, env_indices, env)

    def _samples_at(
        self, batch_inds: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None = None
    ) -> ReplayBufferSamples:
        """The transitions at (time index, env index) pairs, as SB3's ``ReplayBuffer._get_samples`` builds them."""
        if self.optimize_memory_usage:
            next_obs = self.observations[(batch_inds + 1) % self.buffer_size, env_indices, :]
        else:
            next_obs = self.next_observations[batch_inds, env_indices, :]
        data = (
            self._normalize_obs(self.observations[batch_inds, env_indices, :], env),
            self.actions[batch_inds, env_indices, :],
            self._normalize_obs(next_obs, env),
            # Only use dones that are not due to timeouts
            (self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])).reshape(-1, 1),
            self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env),
        )
        return ReplayBufferSamples(*tuple(map(self.to_torch, data)))

    def sample_with_group_ids(
        self, batch_size: int, env: VecNormalize | None = None
    ) -> tuple[ReplayBufferSamples, np.ndarray]:
        """Uniform sample over all transitions (as ``sample``) together with each transition's group id.

        :param batch_size: number of transitions
        :param env: VecNormalize wrapper to normalise observations and rewards, if any
        :return: the samples and their group ids, shape (batch_size,)
        """
        if self.optimize_memory_usage and self.full:
            batch_inds = (np.random.randint(1, self.buffer_size, size=batch_size) + self.pos) % self.buffer_size
        else:
            batch_inds = np.random.randint(0, self.buffer_size if self.full else self.pos, size=batch_size)
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        return self._samples_at(batch_inds, env_indices, env), self.group_ids[batch_inds, env_indices].astype(np.int64)

    def _non_empty_groups(self, batch_size_per_group: int) -> list[int]:
        if not (is_integer(batch_size_per_group) and batch_size_per_group >= 1):
            raise ValueError(f"batch_size_per_group={batch_size_per_group!r} must be a positive integer")
        starts = self._starts
        non_empty = [group for group in range(self.n_groups) if starts[group + 1] > starts[group]]
        if not non_empty:
            raise ValueError("the replay buffer holds no transition yet; add some before sampling")
        return non_empty

    def _group_indices(self, groups: list[int], batch_size: int | list[int]) -> tuple[np.ndarray, np.ndarray]:
        """(time indices, env indices) of ``batch_size`` transitions (one number for every group, or one per group)
        drawn uniformly from each group, groups one after the other (one random draw for all groups): O(J * batch)."""
        starts = np.asarray(self._starts, dtype=np.int64)
        groups_array = np.asarray(groups, dtype=np.int64)
        low = np.repeat(starts[groups_array], batch_size)
        high = np.repeat(starts[groups_array + 1], batch_size)
        picks = np.random.randint(low, high)
        return np.divmod(self._order[picks].astype(np.int64), self.n_envs)

    def sample_groups(self, batch_size_per_group: int, env: VecNormalize | None = None) -> dict[int, ReplayBufferSamples]:
        """One mini-batch per non-empty group, each drawn uniformly (with replacement) from that group.

        With a single non-empty group this is exactly ``sample(batch_size_per_group)`` (same random draws).

        :param batch_size_per_group: number of transitions of each group's mini-batch
        :param env: VecNormalize wrapper to normalise observations and rewards, if any
        :return: ``{group id: samples}`` in increasing group id
        """
        non_empty = self._non_empty_groups(batch_size_per_group)
        if len(non_empty) == 1:
            return {non_empty[0]: self.sample(batch_size_per_group, env=env)}
        batch_inds, env_indices = self._group_indices(non_empty, batch_size_per_group)
        return {
            group: self._samples_at(batch_inds[rows], env_indices[rows], env)
            for group, rows in zip(non_empty, np.split(np.arange(len(batch_inds)), len(non_empty)))
        }

    def sample_groups_concatenated(
        self, batch_size_per_group: int, env: VecNormalize | None = None
    ) -> tuple[list[int], list[int], ReplayBufferSamples]:
        """The mini-batches of :meth:`sample_groups` (same random draws) as one batch, groups in increasing id.

        :param batch_size_per_group: number of transitions of each group's mini-batch
        :param env: VecNormalize wrapper to normalise observations and rewards, if any
        :return: the group ids, the number of samples of each, and the concatenated samples
        """
        non_empty = self._non_empty_groups(batch_size_per_group)
        if len(non_empty) == 1:
            return non_empty, [batch_size_per_group], self.sample(batch_size_per_group, env=env)
        batch_inds, env_indices = self._group_indices(non_empty, batch_size_per_group)
        return non_empty, [batch_size_per_group] * len(non_empty), self._samples_at(batch_inds, env_indices, env)

    def sample_groups_split(
        self, batch_size: int, env: VecNormalize | None = None
    ) -> tuple[list[int], list[int], ReplayBufferSamples]:
        """``batch_size`` transitions in all, split as evenly as possible over the non-empty groups (the first
        ``batch_size % J`` groups get one more; every group at least one), concatenated in increasing group id.

        With a single non-empty group this is exactly ``sample(batch_size)`` (same random draws).

        :param batch_size: number of transitions in all
        :param env: VecNormalize wrapper to normalise observations and rewards, if any
        :return: the group ids, the number of samples of each, and the concatenated samples
        """
        non_empty = self._non_empty_groups(batch_size)
        if len(non_empty) == 1:
            return non_empty, [batch_size], self.sample(batch_size, env=env)
        base, extra = divmod(batch_size, len(non_empty))
        sizes = [max(1, base + (1 if position < extra else 0)) for position in range(len(non_empty))]
        batch_inds, env_indices = self._group_indices(non_empty, sizes)
        return non_empty, sizes, self._samples_at(batch_inds, env_indices, env)

    # ------------------------------------------------------------------------------------------------------------------
    # Introspection
    # ------------------------------------------------------------------------------------------------------------------

    def group_slots(self, group: int) -> np.ndarray:
        """Flat slot indices (``time_index * n_envs + env_index``) of a group's transitions, in no particular order."""
        if not (is_integer(group) and 0 <= group < self.n_groups):
            raise ValueError(f"group={group!r} must be an integer in [0, {self.n_groups - 1}]")
        return self._order[self._starts[group] : self._starts[group + 1]].astype(np.int64)

    def check_consistency(self) -> None:
        """Raise ``AssertionError`` if the index structures disagree with ``group_ids`` (for tests and debugging)."""
        capacity = self.buffer_size * self.n_envs
        assert np.array_equal(self._position[self._order], np.arange(capacity)), "order/position are not inverse"
        assert self._starts[0] == 0 and all(a <= b for a, b in zip(self._starts, self._starts[1:])), "bad boundaries"
        flat_ids = self.group_ids.reshape(-1)
        for group in range(self.n_groups):
            members = self._order[self._starts[group] : self._starts[group + 1]]
            assert np.all(flat_ids[members] == group), f"group {group} holds slots of another group"
        assert np.all(flat_ids[self._order[self._starts[-1] :]] == -1), "empty segment holds labelled slots"
        assert self.group_counts().sum() == np.count_nonzero(flat_ids >= 0)


class GroupedDictReplayBuffer(GroupedReplayBuffer, DictReplayBuffer):
    """
    :class:`GroupedReplayBuffer` for ``Dict`` observation spaces: SB3's ``DictReplayBuffer`` stores the transitions
    (one array per key), the grouping and the per-group sampling are those of ``GroupedReplayBuffer``, with the
    same random draws (a flat and a dict model of the same data sample the same transitions).

    :param buffer_size: Max number of transitions in the buffer (over all envs, as in SB3)
    :param observation_space: Observation space (a ``Dict`` space)
    :param action_space: Action space
    :param device: PyTorch device of the sampled tensors
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: must be False (SB3's DictReplayBuffer has no memory-efficient variant)
    :param handle_timeout_termination: treat ``TimeLimit.truncated`` as not done (as SB3)
    :param group_key: the ``info`` key that holds the group id of a transition
    :param n_groups: number of groups J (ids ``0..J-1``); ``None`` grows it on first sight of a new id
    :param unlabeled_group: the group of transitions whose ``info`` has no ``group_key``
    """

    observations: dict[str, np.ndarray]  # type: ignore[assignment]
    next_observations: dict[str, np.ndarray]  # type: ignore[assignment]

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Space,
        device: Any = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        group_key: str = "noise_group",
        n_groups: int | None = None,
        unlabeled_group: int = 0,
    ):
        if not isinstance(observation_space, spaces.Dict):
            raise ValueError(
                f"GroupedDictReplayBuffer needs a Dict observation space, got {observation_space}; use GroupedReplayBuffer"
            )
        if optimize_memory_usage:
            raise ValueError(
                "optimize_memory_usage=True is not supported with Dict observations (SB3's DictReplayBuffer has no "
                "memory-efficient variant); pass optimize_memory_usage=False"
            )
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=False,
            handle_timeout_termination=handle_timeout_termination,
            group_key=group_key,
            n_groups=n_groups,
            unlabeled_group=unlabeled_group,
        )

    def _samples_at(  # type: ignore[override]
        self, batch_inds: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None = None
    ) -> DictReplayBufferSamples:
        """The transitions at (time index, env index) pairs, as SB3's ``DictReplayBuffer._get_samples`` builds them."""
        observations = self._normalize_obs(
            {key: obs[batch_inds, env_indices, :] for key, obs in self.observations.items()}, env
        )
        next_observations = self._normalize_obs(
            {key: obs[batch_inds, env_indices, :] for key, obs in self.next_observations.items()}, env
        )
        assert isinstance(observations, dict) and isinstance(next_observations, dict)
        return DictReplayBufferSamples(
            observations={key: self.to_torch(obs) for key, obs in observations.items()},
            actions=self.to_torch(self.actions[batch_inds, env_indices]),
            next_observations={key: self.to_torch(obs) for key, obs in next_observations.items()},
            # Only use dones that are not due to timeouts
            dones=self.to_torch(self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])).reshape(
                -1, 1
            ),
            rewards=self.to_torch(self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env)),
        )
