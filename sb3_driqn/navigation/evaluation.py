"""Evaluation of any navigation policy on a fixed scenario suite, with the same seeds and the same noise for all.

:func:`evaluate_navigation` runs the episodes of a suite. Without noise, each scenario once. Under noise, either
every scenario under EVERY noise condition (``noise_groups="all"``, the paired scenario x condition grid of the
held-out evaluations: per-condition results are not confounded with the scenarios), or each scenario once under one
fixed condition (round-robin over the conditions by default, :func:`assign_noise_groups`; the periodic evaluation
during training keeps this cheaper assignment). The condition is forced through
``reset(options={"noise_group": k})`` and the reset seed is derived from the suite seed, the scenario and, on the
grid, the condition (:func:`scenario_seed`, :func:`pair_seed`). Since the noise has its own generator seeded from
the reset seed, every method sees exactly the same scenarios and the same noise, whatever ``n_envs`` is. The policy
is anything with Stable-Baselines3's ``predict(observation, state, episode_start, deterministic)``: an SB3 model
(DQN), an IQN/DRIQN model (risk strategy passed when the model has ``supports_cvar = True``), a planner of
:mod:`usv_nav.planners`, or an SB3 policy object.

The result holds one :class:`~sb3_driqn.navigation.metrics.EpisodeRecord` per episode and the summary SR, CR, TR,
FCR, AT, AE of :func:`~sb3_driqn.navigation.metrics.summarize_episodes`, with the SR per condition and the
worst-condition SR ``SR_worst``. :data:`SONAR_RELIANCE_NOISE` is the diagnostic grid of clean observations and a
blanked sonar (:func:`sonar_reliance`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from usv_nav.history import frame_history_of

from sb3_driqn.common.value_diagnostics import greedy_values, has_q_function, value_bias
from sb3_driqn.navigation.metrics import (
    EpisodeRecord,
    discounted_return,
    summarize_by_noise_group,
    summarize_episodes,
)
from sb3_driqn.navigation.strategies import STRATEGIES, resolve_strategy
from sb3_driqn.navigation.suites import (
    NOISE_GROUP_ASSIGNMENTS,
    assign_noise_groups,
    evaluation_episodes,
    pair_seed,
    scenario_seed,
)

__all__ = [
    "NOISE_GROUP_ASSIGNMENTS",
    "SONAR_RELIANCE_NOISE",
    "STRATEGIES",
    "VALUE_DIAGNOSTICS",
    "NavigationEvaluation",
    "assign_noise_groups",
    "evaluate_navigation",
    "evaluation_episodes",
    "make_evaluation_env",
    "wrapper_attribute",
    "noise_kwargs",
    "pair_seed",
    "resolve_strategy",
    "scenario_seed",
    "sonar_reliance",
    "start_value_diagnostics",
]

#: The noise of the sonar-reliance diagnostic: clean observations and a blanked sonar (every beam "no reflection").
SONAR_RELIANCE_NOISE: dict[str, Any] = {"conditions": ("none", "sonar_blanked")}

_NOISE_KEYS = ("noise", "conditions", "level", "weights", "channels", "corrupt_empty_beams", "base_env_id")


def noise_kwargs(noise: None | str | Sequence[str] | Mapping[str, Any]) -> dict[str, Any] | None:
    """Normalise a noise specification into keyword arguments of :func:`usv_nav.noise.make_noisy_env`.

    ``None`` means no noise wrapper; a condition name or a list of names sets the conditions; a mapping may hold
    ``conditions`` (or ``noise``), ``level``, ``weights``, ``channels``, ``corrupt_empty_beams``, ``base_env_id``.
    """
    if noise is None:
        return None
    if isinstance(noise, str):
        return {"noise": (noise,)}
    if isinstance(noise, Mapping):
        unknown = set(noise) - set(_NOISE_KEYS)
        if unknown:
            raise ValueError(f"noise has unknown keys {sorted(unknown)}; allowed: {list(_NOISE_KEYS)}")
        if "noise" in noise and "conditions" in noise:
            raise ValueError("noise: give the conditions as 'conditions' or as 'noise', not both")
        kwargs = dict(noise)
        if "conditions" in kwargs:
            kwargs["noise"] = kwargs.pop("conditions")
        if isinstance(kwargs.get("noise"), str):
            kwargs["noise"] = (kwargs["noise"],)
        return kwargs
    if isinstance(noise, Sequence):
        return {"noise": tuple(noise)}
    raise ValueError(f"noise={noise!r} must be None, a condition name, a list of names or a mapping of noise options")


def make_evaluation_env(env_kwargs: Mapping[str, Any] | None = None, noise: Any = None) -> gym.Env:
    """The environment :func:`evaluate_navigation` uses: ``MarineNavEnv(**env_kwargs)``, wrapped in the noise mixture
    when ``noise`` is given (see :func:`noise_kwargs`)."""
    from usv_nav.env import MarineNavEnv

    env_kwargs = dict(env_kwargs or {})
    kwargs = noise_kwargs(noise)
    if kwargs is None:
        return MarineNavEnv(**env_kwargs)
    from usv_nav.noise import make_noisy_env

    overlap = set(env_kwargs) & set(kwargs)
    if overlap:
        raise ValueError(f"keys {sorted(overlap)} appear in both env_kwargs and noise")
    return make_noisy_env(**kwargs, **env_kwargs)


def wrapper_attribute(env: gym.Env, name: str, default: Any = None) -> Any:
    """An attribute of the env or of any of its wrappers (``default`` when none has it)."""
    current = env
    while current is not None:
        if name in vars(current) or hasattr(type(current), name):
            return getattr(current, name)
        current = getattr(current, "env", None)
    return default


def _action_duration(env: gym.Env) -> float:
    """Seconds per action (``dt * N`` = 1 s in the paper's simulator)."""
    unwrapped = env.unwrapped
    for name in ("action_duration", "time_per_action"):
        if hasattr(unwrapped, name):
            return float(getattr(unwrapped, name))
    dt = getattr(unwrapped, "dt", None)
    substeps = getattr(unwrapped, "n_substeps", getattr(unwrapped, "N", None))
    if dt is not None and substeps is not None:
        return float(dt) * float(substeps)
    return 1.0


def _check_policy(policy: Any, env: gym.Env) -> None:
    if not callable(getattr(policy, "predict", None)):
        raise TypeError(f"policy {type(policy).__name__} has no predict(observation, state, episode_start, deterministic)")
    action_space = getattr(policy, "action_space", None)
    if action_space is not None and action_space != env.action_space:
        raise ValueError(
            f"the policy's action space {action_space} does not match the environment's {env.action_space}; "
            "evaluate a model trained on this environment"
        )
    recorded = getattr(policy, "frame_stack", None)  # what a model trained on an observation history recorded
    if isinstance(recorded, int | np.integer) and int(recorded) != frame_history_of(env):
        frames = "one frame (no history)" if recorded == 1 else f"a history of {int(recorded)} frames"
        raise ValueError(
            f"the policy was trained on {frames} (frame_stack={int(recorded)}) but the environment gives "
            f"{frame_history_of(env)} frame(s): build the environment with usv_nav.history.FrameHistory(env, "
            f"{int(recorded)}) (sb3-driqn evaluate: --frame-stack {int(recorded)})"
        )
    observation_space = getattr(policy, "observation_space", None)
    shape = getattr(observation_space, "shape", None)
    if shape is not None and tuple(shape) != tuple(env.observation_space.shape):
        raise ValueError(
            f"the policy's observation shape {tuple(shape)} does not match the environment's "
            f"{tuple(env.observation_space.shape)}"
        )


@dataclass
class NavigationEvaluation:
    """The result of :func:`evaluate_navigation`.

    :param episodes: one record per episode, in the order of :func:`evaluation_episodes` (scenario-major)
    :param summary: SR, CR, TR, FCR, AT, AE (``None`` where undefined), n_episodes, n_success, mean_length, and
        ``SR_worst``, ``worst_condition``, ``SR_by_condition`` (see :func:`~sb3_driqn.navigation.metrics.summarize_episodes`)
    :param strategy: the strategy used
    :param cvar: the fixed CVaR level, if one was given
    :param seed: the suite seed
    :param noise: the noise options (``None`` without noise)
    :param noise_groups: the noise group of every episode (``None`` entries without noise)
    :param noise_assignment: how the conditions were assigned: ``"all"`` (the grid), ``"round_robin"``,
        ``"random"``, ``"explicit"`` (a list), or ``None`` without noise
    :param start_observations: the first observation of every episode, in the order of ``episodes`` (what the
        value diagnostics read; not part of :meth:`to_dict`)
    """

    episodes: list[EpisodeRecord]
    summary: dict[str, Any]
    strategy: str
    cvar: float | None = None
    seed: int = 0
    noise: dict[str, Any] | None = None
    noise_groups: list[int | None] = field(default_factory=list)
    noise_assignment: str | None = None
    start_observations: list[Any] = field(default_factory=list, repr=False)

    @property
    def summary_by_noise_group(self) -> dict[int | None, dict[str, Any]]:
        """The summary per noise group."""
        return summarize_by_noise_group(self.episodes)

    def to_dict(self, include_trajectories: bool = False) -> dict[str, Any]:
        """Plain-type dictionary (JSON-ready)."""
        return {
            "strategy": self.strategy,
            "cvar": self.cvar,
            "seed": self.seed,
            "noise": self.noise,
            "noise_groups": self.noise_assignment,
            "summary": dict(self.summary),
            "episodes": [episode.to_dict(include_trajectory=include_trajectories) for episode in self.episodes],
        }


class _Episode:
    """Book-keeping of one running episode."""

    def __init__(self, index: int, scenario_id: int | str, seed: int, observation: np.ndarray, info: dict, record: bool):
        self.index = index
        self.scenario_id = scenario_id
        self.seed = seed
        self.observation = observation
        self.rewards: list[float] = []
        self.energy = 0.0
        self.noise_group = info.get("noise_group")
        self.noise_condition = info.get("noise_condition")
        self.positions: list[tuple[float, float]] | None = [_position(info)] if record else None
        self.actions: list[int] | None = [] if record else None


def _position(info: Mapping[str, Any]) -> tuple[float, float]:
    state = info.get("state")
    if not isinstance(state, Mapping):
        return (float("nan"), float("nan"))
    return (float(state["x"]), float(state["y"]))


def _scenario_id(scenario: Any, index: int) -> int | str:
    name = getattr(scenario, "name", None)
    if name is None and isinstance(scenario, Mapping):
        name = scenario.get("name")
    return index if name is None else str(name)


def _check_evaluation_arguments(
    scenarios: list[Any],
    n_envs: int | None,
    noise_groups: str | Sequence[int],
    max_episode_steps: int | None,
    env_factory: Callable[[], gym.Env] | None,
    env_kwargs: Mapping[str, Any] | None,
    noise: Any,
) -> None:
    """The argument checks of :func:`evaluate_navigation` (a ``ValueError`` naming the argument)."""
    if not scenarios:
        raise ValueError("scenarios is empty: give at least one scenario (e.g. usv_nav.make_eval_suite(15, seed=0))")
    if n_envs is not None and (isinstance(n_envs, bool) or not isinstance(n_envs, int | np.integer) or n_envs < 1):
        raise ValueError(f"n_envs={n_envs!r} must be a positive integer or None (one environment per episode)")
    if isinstance(noise_groups, str) and noise_groups not in NOISE_GROUP_ASSIGNMENTS:
        raise ValueError(
            f"noise_groups={noise_groups!r} is not an assignment; allowed: {NOISE_GROUP_ASSIGNMENTS} or a list of ints"
        )
    if max_episode_steps is not None and (not isinstance(max_episode_steps, int | np.integer) or max_episode_steps < 1):
        raise ValueError(f"max_episode_steps={max_episode_steps!r} must be a positive integer or None")
    if env_factory is not None and (env_kwargs or noise is not None):
        raise ValueError("give either env_factory or env_kwargs/noise, not both")


def _step_episode(env: gym.Env, episode: _Episode, action: int, max_episode_steps: int | None) -> tuple[bool, bool, dict]:
    """One step of an episode in flight: ``(ended, terminated, info)`` (``ended`` also when cut at
    ``max_episode_steps``)."""
    observation, reward, terminated, truncated, info = env.step(action)
    episode.observation = observation
    episode.rewards.append(float(reward))
    episode.energy += float(info.get("energy", np.nan))
    if episode.positions is not None:
        episode.positions.append(_position(info))
        episode.actions.append(action)
    cut = max_episode_steps is not None and len(episode.rewards) >= max_episode_steps
    return bool(terminated or truncated or cut), bool(terminated), info


def _episode_record(
    episode: _Episode, info: Mapping[str, Any], terminated: bool, gamma: float, duration: float
) -> EpisodeRecord:
    """The record of an episode that has just ended (an episode cut while running is a timeout)."""
    outcome = str(info.get("outcome", "running"))
    if outcome == "running":
        if terminated:
            raise RuntimeError(f"episode of scenario {episode.scenario_id} terminated with outcome 'running'")
        outcome = "timeout"
    return EpisodeRecord(
        scenario_id=episode.scenario_id,
        outcome=outcome,
        length=len(episode.rewards),
        discounted_return=discounted_return(episode.rewards, gamma),
        total_reward=float(np.sum(episode.rewards)),
        time=len(episode.rewards) * duration,
        energy=episode.energy,
        noise_group=None if episode.noise_group is None else int(episode.noise_group),
        noise_condition=episode.noise_condition,
        seed=episode.seed,
        trajectory=None if episode.positions is None else np.asarray(episode.positions, dtype=np.float64),
        actions=None if episode.actions is None else np.asarray(episode.actions, dtype=np.int64),
    )


def evaluate_navigation(
    policy: Any,
    scenarios: Sequence[Any],
    env_kwargs: Mapping[str, Any] | None = None,
    noise: None | str | Sequence[str] | Mapping[str, Any] = None,
    strategy: str = "greedy",
    cvar: float | None = None,
    seed: int = 0,
    n_envs: int | None = 1,
    return_trajectories: bool = False,
    noise_groups: str | Sequence[int] = "round_robin",
    gamma: float = 0.99,
    max_episode_steps: int | None = None,
    deterministic: bool = True,
    env_factory: Callable[[], gym.Env] | None = None,
) -> NavigationEvaluation:
    """Run the episodes of a suite (every scenario once, or under every noise condition) and summarise.

    :param policy: anything with SB3's ``predict`` (SB3 model, IQN/DRIQN, planner, SB3 policy); IQN-family
        models get ``strategy``/``cvar`` through ``predict`` (detected by ``supports_cvar``), others must be
        evaluated with ``strategy="greedy"``
    :param scenarios: the suite: :class:`usv_nav.Scenario` objects, dicts in our JSON format or original entries
    :param env_kwargs: arguments of :class:`usv_nav.MarineNavEnv` (the suite must have been made with the same)
    :param noise: ``None`` (clean observations), a condition name, a list of names, or a mapping of noise
        options (``conditions``, ``level``, ``weights``, ``channels``, ``corrupt_empty_beams``)
    :param strategy: ``"greedy"``, ``"adaptive"`` or ``"adaptive_robust"``
    :param cvar: a fixed CVaR level in (0, 1] (overrides the strategy's), IQN-family models only
    :param seed: the suite seed; scenario ``i`` is reset with :func:`scenario_seed` ``(seed, i)`` (on the grid,
        with :func:`pair_seed` ``(seed, i, k)`` under condition ``k``)
    :param n_envs: number of environments stepped side by side (one batched ``predict`` per step for all the
        episodes in flight; ``None``: one environment per episode); the result does not depend on it
    :param return_trajectories: keep the positions and actions of every episode in the records
    :param noise_groups: ``"all"`` (every scenario under every condition: ``n_scenarios * J`` episodes, the
        protocol of held-out evaluations), or one condition per scenario: ``"round_robin"`` (the default, what the
        periodic evaluation uses), ``"random"`` or an explicit list (see :func:`assign_noise_groups`)
    :param gamma: the discount of the FCR
    :param max_episode_steps: cut episodes earlier than the environment does (counted as timeouts)
    :param deterministic: passed to ``predict`` (the paper evaluates deterministic policies)
    :param env_factory: builds the environment instead of ``env_kwargs``/``noise`` (e.g. to add wrappers); it
        must accept ``reset(options={"scenario": ...})`` (and ``"noise_group"`` when noisy)
    :return: the per-episode records and the summary
    """
    scenarios = list(scenarios)
    _check_evaluation_arguments(scenarios, n_envs, noise_groups, max_episode_steps, env_factory, env_kwargs, noise)
    predict_kwargs = resolve_strategy(policy, strategy, cvar)
    scenario_seed(seed, 0)  # a bad seed fails before any environment is built
    noise_options = noise_kwargs(noise)

    def build() -> gym.Env:
        return env_factory() if env_factory is not None else make_evaluation_env(env_kwargs, noise)

    envs: list[gym.Env] = []
    try:
        envs.append(build())
        _check_policy(policy, envs[0])
        n_groups = wrapper_attribute(envs[0], "n_groups")
        plan = evaluation_episodes(len(scenarios), None if n_groups is None else int(n_groups), noise_groups, seed)
        groups: list[int | None] = [group for _, group, _ in plan]
        envs.extend(build() for _ in range(min(len(plan) if n_envs is None else int(n_envs), len(plan)) - 1))
        duration = _action_duration(envs[0])

        records: list[EpisodeRecord | None] = [None] * len(plan)
        start_observations: list[Any] = [None] * len(plan)
        pending = deque(range(len(plan)))
        running: dict[int, _Episode] = {}

        def start(env_index: int) -> None:
            position = pending.popleft()
            index, group, reset_seed = plan[position]
            options: dict[str, Any] = {"scenario": scenarios[index]}
            if group is not None:
                options["noise_group"] = group
            observation, info = envs[env_index].reset(seed=reset_seed, options=options)
            start_observations[position] = observation
            running[env_index] = _Episode(
                position, _scenario_id(scenarios[index], index), reset_seed, observation, info, return_trajectories
            )

        for env_index in range(len(envs)):
            start(env_index)
        while running:
            env_indices = sorted(running)
            observations = np.stack([running[env_index].observation for env_index in env_indices])
            actions, _ = policy.predict(
                observations, state=None, episode_start=None, deterministic=deterministic, **predict_kwargs
            )
            actions = np.asarray(actions).reshape(len(env_indices), -1)[:, 0]
            for env_index, action in zip(env_indices, actions):
                episode = running[env_index]
                ended, terminated, info = _step_episode(envs[env_index], episode, int(action), max_episode_steps)
                if not ended:
                    continue
                records[episode.index] = _episode_record(episode, info, terminated, gamma, duration)
                del running[env_index]
                if pending:
                    start(env_index)
    finally:
        for env in envs:
            env.close()

    episodes = [record for record in records if record is not None]
    if n_groups is None:
        assignment = None
    else:
        assignment = noise_groups if isinstance(noise_groups, str) else "explicit"
    return NavigationEvaluation(
        episodes=episodes,
        summary=summarize_episodes(episodes),
        strategy=strategy,
        cvar=cvar,
        seed=int(seed),
        noise=noise_options,
        noise_groups=groups,
        noise_assignment=assignment,
        start_observations=[observation for observation, record in zip(start_observations, records) if record is not None],
    )


#: The value diagnostics of an evaluation (:func:`start_value_diagnostics`), logged as ``eval/<name>``.
VALUE_DIAGNOSTICS = ("value_bias", "start_value", "action_gap")


def start_value_diagnostics(model: Any, evaluation: NavigationEvaluation) -> dict[str, float] | None:
    """What the model predicted at the start of the evaluation's episodes against what it then realised.

    ``start_value``: the mean over episodes of the value of the greedy action at the first observation (the
    risk-neutral value: the mean over the K evenly spaced fractions for IQN and DRIQN, ``max_a Q`` for DQN);
    ``value_bias``: the mean of that value minus the episode's discounted return (positive: the model expects
    more than it gets); ``action_gap``: the mean gap between the best and the second-best action value there.

    :param model: the evaluated model
    :param evaluation: its evaluation (with ``start_observations``)
    :return: the three numbers, or ``None`` for a policy without a Q-function (a planner)
    """
    observations = evaluation.start_observations
    if not has_q_function(model) or not observations or len(observations) != len(evaluation.episodes):
        return None
    if isinstance(observations[0], Mapping):
        batch: Any = {key: np.stack([observation[key] for observation in observations]) for key in observations[0]}
    else:
        batch = np.stack(observations)
    values, gaps = greedy_values(model, batch)
    realised = [episode.discounted_return for episode in evaluation.episodes]
    return {
        "value_bias": value_bias(values, realised),
        "start_value": float(np.mean(values)),
        "action_gap": float(np.mean(gaps)),
    }


def sonar_reliance(
    policy: Any,
    scenarios: Sequence[Any],
    env_kwargs: Mapping[str, Any] | None = None,
    strategy: str = "greedy",
    seed: int = 0,
    n_envs: int | None = None,
    env_factory: Callable[[], gym.Env] | None = None,
    **kwargs: Any,
) -> tuple[dict[str, Any], NavigationEvaluation]:
    """How much a policy relies on its sonar: its SR with clean observations and with the sonar blanked (every beam
    reads "no reflection" ``(0, 0)``, the other channels clean), on every scenario of the suite under both.

    A policy whose SR barely drops without its sonar navigates blind, so a robustness result on sonar noise says
    little about it.

    :param policy: as for :func:`evaluate_navigation`
    :param scenarios: the suite
    :param env_kwargs: arguments of :class:`usv_nav.MarineNavEnv` (no noise keys: the noise is
        :data:`SONAR_RELIANCE_NOISE`)
    :param strategy: the strategy
    :param seed: the suite seed
    :param n_envs: environments side by side (``None``: one per episode)
    :param env_factory: builds the environment instead of ``env_kwargs``; its noise mixture must have the conditions
        ``none`` and ``sonar_blanked``, in this order
    :param kwargs: more arguments of :func:`evaluate_navigation` (``gamma``, ``max_episode_steps``, ``cvar``...)
    :return: ``({"SR_clean", "SR_blanked", "SR_drop"}, the evaluation)``; ``SR_drop = SR_clean - SR_blanked``
    """
    evaluation = evaluate_navigation(
        policy,
        scenarios,
        env_kwargs=None if env_factory is not None else env_kwargs,
        noise=None if env_factory is not None else dict(SONAR_RELIANCE_NOISE),
        strategy=strategy,
        seed=seed,
        n_envs=n_envs,
        noise_groups="all",
        env_factory=env_factory,
        **kwargs,
    )
    by_condition = evaluation.summary.get("SR_by_condition") or {}
    if set(by_condition) != {"none", "sonar_blanked"}:
        raise ValueError(
            f"the sonar-reliance evaluation needs the conditions ['none', 'sonar_blanked'], got {sorted(by_condition)}; "
            "build env_factory with usv_nav.noise.make_noisy_env(noise=['none', 'sonar_blanked'])"
        )
    clean, blanked = float(by_condition["none"]), float(by_condition["sonar_blanked"])
    return {"SR_clean": clean, "SR_blanked": blanked, "SR_drop": clean - blanked}, evaluation
