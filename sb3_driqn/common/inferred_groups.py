"""A grouped replay buffer whose groups are inferred from the observations (no ``info`` label needed).

:class:`InferredGroupReplayBuffer` is a :class:`~sb3_driqn.common.buffers.GroupedReplayBuffer` that ignores
``info["noise_group"]``. The transitions of an episode in progress are stored but not sampleable; when the episode
ends, its observations go to an :class:`~sb3_driqn.common.grouping.EpisodeGrouper`, which returns the episode's
group, and all of the episode's transitions join that group. When the grouper refits (on its schedule), every
episode still in the buffer is given its group under the new fit, so the buffer's groups always follow the
latest clustering. Before the first fit, every episode is in group 0 (DRIQN then trains as IQN would); before
the first episode ends, sampling draws from the transitions of the episodes in progress, as one group.

The grouper, the episodes in progress and every stored episode's signature are part of the buffer, so they are
saved with it (``save_replay_buffer``, and therefore in training checkpoints) and a resumed run continues with
the same groups. ``docs/grouping.md`` is the manual.

With an observation history (``n_frames`` observations side by side, oldest first: ``usv_nav.history.FrameHistory``
or SB3's ``VecFrameStack`` on flat observations), the signature reads the newest frame only: the older frames are
the same readings shifted in time, plus the zero padding before an episode's first frame, which would add "zeros"
and "repeats" that depend on the episode's length, not on its noise. :func:`observation_frames` tells the number
of frames of an environment (DRIQN passes it on).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from sb3_driqn.common.buffers import GroupedReplayBuffer
from sb3_driqn.common.grouping import EpisodeGrouper, NoiseSignature

__all__ = ["InferredGroupReplayBuffer", "observation_frames"]

# The base class reads group ids from infos under this key; this buffer never does (it overrides the reading).
_UNUSED_GROUP_KEY = "__inferred_noise_group__"


def observation_frames(env: Any) -> int:
    """How many frames the observations of ``env`` hold side by side: the ``n_frames`` of an observation history
    wrapper (``usv_nav.history.FrameHistory``), the ``n_stack`` of SB3's ``VecFrameStack``, else 1.

    :param env: a Gymnasium environment, a vector environment, or anything else (``None``, an id: 1)
    """
    from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecFrameStack

    if isinstance(env, VecEnv):
        current = env
        while isinstance(current, VecEnvWrapper):
            if isinstance(current, VecFrameStack):
                return int(current.stacked_obs.n_stack)
            current = current.venv
        has_attr = getattr(env, "has_attr", None)
        if has_attr is not None and not has_attr("n_frames"):
            return 1
        try:
            frames = env.get_attr("n_frames", indices=[0])[0]
        except AttributeError:
            return 1
        return int(frames) if isinstance(frames, int | np.integer) else 1
    get_wrapper_attr = getattr(env, "get_wrapper_attr", None)
    if get_wrapper_attr is None:
        return 1
    try:
        frames = get_wrapper_attr("n_frames")
    except AttributeError:
        return 1
    return int(frames) if isinstance(frames, int | np.integer) else 1


class InferredGroupReplayBuffer(GroupedReplayBuffer):
    """
    Replay buffer that groups each finished episode's transitions by the noise inferred from its observations.

    :param buffer_size: Max number of transitions in the buffer (over all envs, as in SB3)
    :param observation_space: Observation space (a ``Box``; observations of any shape are flattened for the
        signature)
    :param action_space: Action space
    :param device: PyTorch device of the sampled tensors
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: must be ``False`` (an episode's transitions are regrouped after it is stored)
    :param handle_timeout_termination: treat ``TimeLimit.truncated`` as not done (as SB3)
    :param grouping: the :class:`~sb3_driqn.common.grouping.EpisodeGrouper` (default: ``EpisodeGrouper()``, the
        number of groups chosen by BIC). With the default signature and no bounds of its own, the finite bounds of
        ``observation_space`` are given to it.
    :param reference_key: an ``info`` key holding true group labels (e.g. ``"noise_group"``), recorded per episode
        for diagnostics only (:meth:`grouping_summary`); never used for grouping. ``None``: record nothing
    :param group_key: unused (DRIQN passes its ``group_key``; the groups here come from the observations)
    :param n_groups: unused (the grouper's ``n_groups`` decides)
    :param unlabeled_group: unused
    :param n_frames: how many frames an observation holds side by side (oldest first); the signature reads the
        newest (the last ``1 / n_frames`` of the flattened observation) and the bounds given to it are that frame's
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: Any = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        grouping: EpisodeGrouper | None = None,
        reference_key: str | None = None,
        group_key: str | None = None,
        n_groups: int | None = None,
        unlabeled_group: int = 0,
        n_frames: int = 1,
    ):
        if not isinstance(observation_space, spaces.Box):
            raise ValueError(
                f"InferredGroupReplayBuffer needs a Box observation space (the noise signature reads numbers), "
                f"got {observation_space}"
            )
        if optimize_memory_usage:
            raise ValueError(
                "optimize_memory_usage=True is not supported by InferredGroupReplayBuffer (a transition's group is "
                "known only once its episode ends); pass optimize_memory_usage=False"
            )
        if grouping is None:
            grouping = EpisodeGrouper()
        if not isinstance(grouping, EpisodeGrouper):
            raise ValueError(f"grouping={grouping!r} must be an EpisodeGrouper (sb3_driqn.common.grouping)")
        if reference_key is not None and (not isinstance(reference_key, str) or not reference_key):
            raise ValueError(f"reference_key={reference_key!r} must be None or a non-empty string (an info key)")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=False,
            handle_timeout_termination=handle_timeout_termination,
            group_key=_UNUSED_GROUP_KEY,
            n_groups=None,
        )
        size = int(np.prod(observation_space.shape))
        if isinstance(n_frames, bool) or not isinstance(n_frames, int | np.integer) or n_frames < 1 or size % n_frames:
            raise ValueError(
                f"n_frames={n_frames!r} must be a positive integer that divides the observation's {size} values "
                "(the frames of an observation history)"
            )
        self.n_frames = int(n_frames)
        #: the newest frame's values in the flattened observation: what the signature reads
        self.frame_slice = slice(size - size // self.n_frames, size)
        signature = grouping.signature
        if isinstance(signature, NoiseSignature) and signature.low is None:
            low = np.asarray(observation_space.low, dtype=np.float64).reshape(-1)[self.frame_slice]
            high = np.asarray(observation_space.high, dtype=np.float64).reshape(-1)[self.frame_slice]
            if np.any(np.isfinite(low) | np.isfinite(high)):
                grouping.signature = signature.with_bounds(low, high)
        self.grouping = grouping
        self.reference_key = reference_key
        self._reset_episodes()

    def _reset_episodes(self) -> None:
        # Episode serial of every slot (-1: empty); the signature, group and reference label of every finished
        # episode that still has a transition in the buffer; the observations of each env's episode in progress.
        self.slot_episodes = np.full((self.buffer_size, self.n_envs), -1, dtype=np.int64)
        self._live_slots: dict[int, int] = {}
        self._episode_signatures: dict[int, np.ndarray | None] = {}
        self._episode_groups: dict[int, int] = {}
        self._episode_references: dict[int, int | None] = {}
        self._pending_serials = [-1] * self.n_envs
        self._pending_slots: list[list[int]] = [[] for _ in range(self.n_envs)]
        self._pending_observations: list[list[np.ndarray]] = [[] for _ in range(self.n_envs)]
        self._pending_last: list[np.ndarray | None] = [None] * self.n_envs
        self._next_serial = 0
        self._seen_fits = self.grouping.n_fits
        #: Finished episodes (all of them, also those no longer in the buffer) and the ones without a signature.
        self.n_finished_episodes = 0
        self.n_regroupings = 0
        self._recent: list[tuple[int, int | None]] = []  # (serial, reference label) of the last finished episodes

    # ------------------------------------------------------------------------------------------------------------------
    # Adding
    # ------------------------------------------------------------------------------------------------------------------

    def _read_group_ids(self, infos: list[dict[str, Any]]) -> list[int]:
        if len(infos) != self.n_envs:
            raise ValueError(f"got {len(infos)} infos for n_envs={self.n_envs}; pass one info dict per environment")
        return [-1] * self.n_envs  # not sampleable until the episode ends

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        observations = np.asarray(obs, dtype=np.float64).reshape(self.n_envs, -1)
        next_observations = np.asarray(next_obs, dtype=np.float64).reshape(self.n_envs, -1)
        for env_index in range(self.n_envs):
            last = self._pending_last[env_index]
            if last is not None and not np.array_equal(last, observations[env_index], equal_nan=True):
                # The env started a new episode without a done (e.g. a new env after loading): close the old one.
                self._finish_episode(env_index, None)
        time_index = self.pos
        for env_index in range(self.n_envs):
            self._forget_slot(time_index, env_index)
        super().add(obs, next_obs, action, reward, done, infos)
        dones = np.asarray(done).reshape(-1)
        for env_index in range(self.n_envs):
            if self._pending_serials[env_index] < 0:
                self._pending_serials[env_index] = self._next_serial
                self._next_serial += 1
            self.slot_episodes[time_index, env_index] = self._pending_serials[env_index]
            self._pending_slots[env_index].append(time_index)
            self._pending_observations[env_index].append(observations[env_index].copy())
            self._pending_last[env_index] = next_observations[env_index].copy()
            if dones[env_index]:
                info = infos[env_index] if infos[env_index] is not None else {}
                self._finish_episode(env_index, info)

    def _forget_slot(self, time_index: int, env_index: int) -> None:
        """The slot is about to be overwritten: its episode loses a transition (and is dropped at zero)."""
        serial = int(self.slot_episodes[time_index, env_index])
        if serial < 0 or serial not in self._live_slots:
            return
        self.slot_episodes[time_index, env_index] = -1
        self._live_slots[serial] -= 1
        if self._live_slots[serial] == 0:
            for table in (self._live_slots, self._episode_signatures, self._episode_groups, self._episode_references):
                table.pop(serial, None)

    def _finish_episode(self, env_index: int, info: dict[str, Any] | None) -> None:
        """Group the episode in progress of ``env_index`` and make its transitions sampleable."""
        serial = self._pending_serials[env_index]
        if serial < 0:
            return
        observations = self._pending_observations[env_index]
        if self._pending_last[env_index] is not None:
            observations = [*observations, self._pending_last[env_index]]  # the last (terminal) observation
        # a buffer pickled before the history existed has no frame_slice: the whole observation, as then
        group, signature = self.grouping.observe(np.stack(observations)[:, getattr(self, "frame_slice", slice(None))])
        reference = None
        if self.reference_key is not None and info is not None and info.get(self.reference_key) is not None:
            reference = int(info[self.reference_key])
        time_indices = np.unique(np.asarray(self._pending_slots[env_index], dtype=np.int64))
        # an episode longer than the buffer overwrote its own first transitions
        time_indices = time_indices[self.slot_episodes[time_indices, env_index] == serial]
        self._pending_serials[env_index] = -1
        self._pending_slots[env_index] = []
        self._pending_observations[env_index] = []
        self._pending_last[env_index] = None
        self.n_finished_episodes += 1
        if len(time_indices) > 0:
            self._live_slots[serial] = len(time_indices)
            self._episode_signatures[serial] = signature
            self._episode_references[serial] = reference
            self._recent.append((serial, reference))
            del self._recent[: -self.grouping.max_history]
        if self.grouping.n_fits != self._seen_fits:  # the grouper refitted: regroup the whole buffer
            self._seen_fits = self.grouping.n_fits
            self._regroup()
        elif len(time_indices) > 0:
            if group + 1 > self.n_groups:
                self._grow(group + 1)
            self._episode_groups[serial] = group
            for time_index in time_indices.tolist():
                self._assign(time_index, env_index, group)

    def _regroup(self) -> None:
        """Give every finished episode in the buffer its group under the grouper's latest fit."""
        serials = list(self._episode_signatures)
        with_signature = [serial for serial in serials if self._episode_signatures[serial] is not None]
        new_groups = {serial: self.grouping.fallback_group for serial in serials}
        if with_signature:
            predicted = self.grouping.predict_signatures(np.stack([self._episode_signatures[s] for s in with_signature]))
            new_groups.update(zip(with_signature, predicted.tolist()))
        self._episode_groups = new_groups
        self.n_regroupings += 1
        if not new_groups:
            return
        if max(new_groups.values()) + 1 > self.n_groups:
            self._grow(max(new_groups.values()) + 1)
        # The new group of every slot of a finished episode (episodes in progress are not in new_groups and stay
        # unsampleable); only the slots whose group changes move.
        keys = np.array(sorted(new_groups), dtype=np.int64)
        values = np.array([new_groups[key] for key in keys.tolist()], dtype=np.int64)
        flat_serials = self.slot_episodes.reshape(-1)
        positions = np.minimum(np.searchsorted(keys, flat_serials), len(keys) - 1)
        finished = (flat_serials >= 0) & (keys[positions] == flat_serials)
        targets = values[positions]
        moving = np.flatnonzero(finished & (self.group_ids.reshape(-1).astype(np.int64) != targets))
        for flat_index, group in zip(moving.tolist(), targets[moving].tolist()):
            time_index, env_index = divmod(flat_index, self.n_envs)
            self._assign(time_index, env_index, group)

    def reset(self) -> None:
        """Empty the buffer (the grouper keeps what it has learned)."""
        super().reset()
        self._reset_episodes()

    # ------------------------------------------------------------------------------------------------------------------
    # Sampling
    # ------------------------------------------------------------------------------------------------------------------

    def _n_stored(self) -> int:
        return (self.buffer_size if self.full else self.pos) * self.n_envs

    def _n_grouped(self) -> int:
        return int(self._starts[-1])

    def _non_empty_groups(self, batch_size_per_group: int) -> list[int]:
        if self._n_grouped() == 0 and self._n_stored() > 0:
            if not (isinstance(batch_size_per_group, int | np.integer) and batch_size_per_group >= 1):
                raise ValueError(f"batch_size_per_group={batch_size_per_group!r} must be a positive integer")
            return [0]  # no episode has ended yet: the episodes in progress, as one group (see sample)
        return super()._non_empty_groups(batch_size_per_group)

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        """Uniform sample over the transitions of finished episodes (before the first one ends: over all)."""
        grouped, stored = self._n_grouped(), self._n_stored()
        if grouped == stored or grouped == 0:
            return super().sample(batch_size, env=env)
        picks = np.random.randint(0, grouped, size=batch_size)
        time_indices, env_indices = np.divmod(self._order[picks].astype(np.int64), self.n_envs)
        return self._samples_at(time_indices, env_indices, env)

    # ------------------------------------------------------------------------------------------------------------------
    # Introspection
    # ------------------------------------------------------------------------------------------------------------------

    def episode_groups(self) -> dict[int, int]:
        """Group of every finished episode still in the buffer (episode serial -> group id)."""
        return dict(self._episode_groups)

    def grouping_summary(self) -> dict[str, Any]:
        """Counts for logs and reports: episodes, fits, groups, and the agreement with ``reference_key`` labels.

        ``adjusted_rand_index`` compares the current groups of the most recent finished episodes still in the
        buffer (up to the grouper's ``max_history``) with their reference labels (``None`` without references).
        """
        summary: dict[str, Any] = {
            "finished_episodes": self.n_finished_episodes,
            "episodes_in_buffer": len(self._episode_groups),
            "unusable_episodes": self.grouping.n_unusable_episodes,
            "fits": self.grouping.n_fits,
            "regroupings": self.n_regroupings,
            "groups": self.grouping.group_ids,
            "transitions_per_group": self.group_counts().tolist(),
            "adjusted_rand_index": None,
        }
        pairs = [
            (self._episode_groups[serial], reference)
            for serial, reference in self._recent
            if reference is not None and serial in self._episode_groups
        ]
        if len(pairs) >= 2:
            from sklearn.metrics import adjusted_rand_score

            inferred, references = zip(*pairs)
            summary["adjusted_rand_index"] = float(adjusted_rand_score(references, inferred))
            summary["episodes_compared"] = len(pairs)
        return summary

    def check_consistency(self) -> None:
        """The base class's checks, plus: every grouped slot belongs to a finished episode of that group."""
        super().check_consistency()
        pending = {serial for serial in self._pending_serials if serial >= 0}
        for (time_index, env_index), group in np.ndenumerate(self.group_ids):
            serial = int(self.slot_episodes[time_index, env_index])
            if group >= 0:
                assert serial >= 0 and serial not in pending, f"slot {(time_index, env_index)} is grouped but pending"
                assert self._episode_groups[serial] == group, f"slot {(time_index, env_index)} is in the wrong group"
            elif serial >= 0 and serial not in pending:
                raise AssertionError(f"slot {(time_index, env_index)} of finished episode {serial} is not grouped")
        counts: dict[int, int] = {}
        for serial in self.slot_episodes[self.slot_episodes >= 0].tolist():
            counts[serial] = counts.get(serial, 0) + 1
        for serial, count in self._live_slots.items():
            assert counts.get(serial) == count, f"episode {serial}: {counts.get(serial)} slots, recorded {count}"
