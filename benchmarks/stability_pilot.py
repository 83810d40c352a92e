"""Pilot runs for the stable-learning issue (issue 33): which single change turns IQN's value drift off?

This is the script the pilots of ``results/stability-pilot/`` were run with (round 3, first session; there it
imported the same functions from their 0.1.0 homes). It predates the package's own ``next_action`` and
``advantage_learning`` options, ``train/grad_norm`` and ``eval/value_bias``, and so computes its target variants
and diagnostics itself (``PilotIQN``: the paper's target, operation for operation, with the variants); later
pilots can run as ``sb3-driqn train`` with ``--hyperparams next_action:online`` and the like, which also
checkpoint and resume.

Exploratory, unregistered: one seed per arm, to choose the arms of the registered screen
(``results/stability-screen/PREREGISTRATION.md``). Each run trains one agent on the navigation task at level 0.4
(gaussian + poisson) with the packaged navigation hyperparameters and ONE change, and every ``--eval-freq`` steps
evaluates the greedy policy on a pilot suite of its own (``--suite-seed``, never the held-out or the screening
suite), every scenario under both conditions. At each evaluation it records:

- the success rate (SR) and the worst-condition SR;
- the value bias: the predicted value of the start state (the value of the greedy action: the mean over the K
  evenly spaced fractions for IQN, ``max_a Q`` for DQN) minus the realised discounted return of the episode,
  averaged over episodes;
- the action gap at the start states (best minus second-best action value);
- since the last evaluation: the mean of the current quantiles in the loss (IQN's ``train/quantile_mean``, DQN's
  mean Q of the taken actions), the mean loss, and the mean gradient norm before clipping.

    python benchmarks/stability_pilot.py --arm control --seed 100 --timesteps 400000 --output results/stability-pilot

Arms (one change each against ``control``, the packaged IQN navigation entry):
``dqn`` (SB3's DQN, same settings), ``double`` (the target's next action from the online network),
``even_k`` (from K evenly spaced fractions of the target network), ``soft_target`` (Polyak, tau = 0.005 every
environment step), ``target_2k`` (hard update every 2,000 steps), ``reward_0.1`` (rewards scaled by 0.1 in the
loss; values reported back in reward units), ``lr_decay`` (learning rate 1e-4 -> 1e-6 linearly), ``n32``
(N = N' = 32), ``adv_learning`` (advantage learning, Bellemare et al. 2016, alpha 0.9: the target is lowered by
alpha times the target network's gap between the best action and the taken one), ``adam_eps`` (Adam eps
0.01 / 32), ``gamma_0.98``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
import usv_nav
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback

from sb3_driqn import IQN
from sb3_driqn.common.guards import guarded_gradient_check
from sb3_driqn.common.io import atomic_write_csv, atomic_write_json
from sb3_driqn.common.risk import evenly_spaced_fractions
from sb3_driqn.experiments.models import make_env_factory
from sb3_driqn.hyperparams import load_hyperparams, model_arguments
from sb3_driqn.navigation.evaluation import evaluate_navigation, evaluation_episodes

ENV_ID = "usv_nav/MarineNavNoisy-Level0.4-v0"
ARMS = (
    "control",
    "dqn",
    "double",
    "even_k",
    "soft_target",
    "target_2k",
    "reward_0.1",
    "lr_decay",
    "n32",
    "adv_learning",
    "adam_eps",
    "gamma_0.98",
)


class PilotIQN(IQN):
    """IQN with the pilot's target variants; with the defaults, the loss is IQN's, operation for operation."""

    def __init__(
        self, *args: Any, target_action: str = "target", reward_scale: float = 1.0, advantage_alpha: float = 0.0, **kwargs: Any
    ):
        self.target_action = target_action
        self.reward_scale = reward_scale
        self.advantage_alpha = advantage_alpha
        self.diagnostics = {"quantile_sum": 0.0, "loss_sum": 0.0, "grad_norm_sum": 0.0, "steps": 0}
        super().__init__(*args, **kwargs)

    def _compute_quantile_loss(self, replay_data: Any, reduction: str = "mean") -> th.Tensor:
        batch_size = replay_data.rewards.shape[0]
        n_quantiles, n_policy_quantiles, n_target_quantiles = (
            self.n_quantiles,
            self.n_policy_quantiles,
            self.n_target_quantiles,
        )
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        fractions = th.rand(batch_size, n_quantiles + n_policy_quantiles + n_target_quantiles, device=self.device)
        current_fractions = fractions[:, :n_quantiles]
        next_fractions = fractions[:, n_quantiles:]
        rewards = replay_data.rewards * self.reward_scale if self.reward_scale != 1.0 else replay_data.rewards
        with th.no_grad():
            target_net = self.quantile_net_target
            next_features = target_net.extract_features(replay_data.next_observations, target_net.features_extractor)
            if self.target_action == "target":
                next_quantiles = target_net.quantiles_from_features(next_features, next_fractions)
                next_actions = next_quantiles[:, :n_policy_quantiles].mean(dim=1).argmax(dim=1)
                next_quantiles = next_quantiles[:, n_policy_quantiles:]
            else:
                target_fractions = next_fractions[:, n_policy_quantiles:]
                next_quantiles = target_net.quantiles_from_features(next_features, target_fractions)
                if self.target_action == "online":
                    chooser = self.quantile_net
                    choice_features = chooser.extract_features(replay_data.next_observations, chooser.features_extractor)
                    choice_fractions = next_fractions[:, :n_policy_quantiles]
                else:  # "even"
                    chooser, choice_features = target_net, next_features
                    choice_fractions = evenly_spaced_fractions(n_policy_quantiles, batch_size, device=self.device)
                next_actions = chooser.quantiles_from_features(choice_features, choice_fractions).mean(dim=1).argmax(dim=1)
            index = next_actions.view(batch_size, 1, 1).expand(batch_size, n_target_quantiles, 1)
            next_quantiles = next_quantiles.gather(dim=2, index=index).squeeze(dim=2)
            target_quantiles = rewards + (1 - replay_data.dones) * discounts * next_quantiles
            if self.advantage_alpha > 0:
                values = target_net.q_values(replay_data.observations)  # (batch, n_actions), evenly spaced fractions
                taken = values.gather(1, replay_data.actions.long().view(batch_size, 1))
                target_quantiles = target_quantiles - self.advantage_alpha * (values.max(dim=1, keepdim=True).values - taken)

        current_quantiles = self.quantile_net(replay_data.observations, current_fractions)
        actions = replay_data.actions.long().view(batch_size, 1, 1).expand(batch_size, n_quantiles, 1)
        current_quantiles = current_quantiles.gather(dim=2, index=actions).squeeze(dim=2)
        self._last_current_quantiles = current_quantiles.detach()
        from sb3_driqn.iqn.iqn import quantile_huber_loss

        return quantile_huber_loss(current_quantiles, target_quantiles, current_fractions, self.huber_kappa, reduction)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        parameters = list(self.policy.parameters())
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            loss = self._compute_quantile_loss(replay_data)
            self.policy.optimizer.zero_grad()
            loss.backward()
            grad_norm = th.linalg.vector_norm(th.stack([p.grad.norm() for p in parameters if p.grad is not None]))
            if not guarded_gradient_check(self, parameters, self.max_grad_norm, loss=loss, optimizer=self.policy.optimizer):
                continue
            self.policy.optimizer.step()
            self.diagnostics["quantile_sum"] += float(self._last_current_quantiles.mean()) / self.reward_scale
            self.diagnostics["loss_sum"] += float(loss.detach())
            self.diagnostics["grad_norm_sum"] += float(grad_norm)
            self.diagnostics["steps"] += 1
        self._n_updates += gradient_steps


class PilotDQN(DQN):
    """SB3's DQN with the same diagnostics (mean Q of the taken actions, loss, gradient norm before clipping)."""

    def __init__(self, *args: Any, **kwargs: Any):
        self.diagnostics = {"quantile_sum": 0.0, "loss_sum": 0.0, "grad_norm_sum": 0.0, "steps": 0}
        super().__init__(*args, **kwargs)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
            with th.no_grad():
                next_q_values = self.q_net_target(replay_data.next_observations).max(dim=1).values.reshape(-1, 1)
                target_q_values = replay_data.rewards + (1 - replay_data.dones) * discounts * next_q_values
            current_q_values = th.gather(self.q_net(replay_data.observations), dim=1, index=replay_data.actions.long())
            loss = th.nn.functional.smooth_l1_loss(current_q_values, target_q_values)
            self.policy.optimizer.zero_grad()
            loss.backward()
            grad_norm = th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
            self.diagnostics["quantile_sum"] += float(current_q_values.detach().mean())
            self.diagnostics["loss_sum"] += float(loss.detach())
            self.diagnostics["grad_norm_sum"] += float(grad_norm)
            self.diagnostics["steps"] += 1
        self._n_updates += gradient_steps


def start_values(model: Any, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The value of the greedy action and the action gap (best minus second best) at each observation."""
    with th.no_grad():
        obs = th.as_tensor(observations, dtype=th.float32, device=model.device)
        if isinstance(model, IQN):
            values = model.policy.quantile_net.q_values(obs)
            values = values / getattr(model, "reward_scale", 1.0)
        else:
            values = model.q_net(obs)
        top = th.topk(values, 2, dim=1).values
    return top[:, 0].cpu().numpy(), (top[:, 0] - top[:, 1]).cpu().numpy()


class PilotEvaluation(BaseCallback):
    def __init__(self, factory: Any, scenarios: list, suite_seed: int, eval_freq: int, output: Path, gamma: float):
        super().__init__()
        self.factory, self.scenarios, self.suite_seed = factory, scenarios, suite_seed
        self.eval_freq, self.output, self.gamma = eval_freq, output, gamma
        env = factory()
        plan = evaluation_episodes(len(scenarios), int(env.get_wrapper_attr("n_groups")), "all", suite_seed)
        starts = []
        for index, group, reset_seed in plan:
            observation, _ = env.reset(seed=reset_seed, options={"scenario": scenarios[index], "noise_group": group})
            starts.append(observation)
        env.close()
        self.start_observations = np.stack(starts)
        self.groups = np.array([group for _, group, _ in plan])
        self.rows: list[dict[str, Any]] = []
        self.started = time.time()

    def _on_step(self) -> bool:
        if self.num_timesteps % self.eval_freq == 0:
            self.evaluate()
        return True

    def evaluate(self) -> None:
        model = self.model
        evaluation = evaluate_navigation(
            model,
            self.scenarios,
            env_factory=self.factory,
            noise_groups="all",
            seed=self.suite_seed,
            n_envs=None,
            gamma=self.gamma,
        )
        realised = np.array([episode.discounted_return for episode in evaluation.episodes])
        success = np.array([episode.outcome == "success" for episode in evaluation.episodes])
        timeouts = np.array([episode.outcome == "timeout" for episode in evaluation.episodes])
        predicted, gaps = start_values(model, self.start_observations)
        diagnostics = model.diagnostics
        steps = max(diagnostics["steps"], 1)
        row = {
            "timestep": self.num_timesteps,
            "wall_s": round(time.time() - self.started, 1),
            "SR": float(success.mean()),
            "SR_worst": float(min(success[self.groups == group].mean() for group in np.unique(self.groups))),
            "TR": float(timeouts.mean()),
            "value_bias": float((predicted - realised).mean()),
            "predicted_start_value": float(predicted.mean()),
            "realised_return": float(realised.mean()),
            "action_gap": float(gaps.mean()),
            "quantile_mean": diagnostics["quantile_sum"] / steps if diagnostics["steps"] else math.nan,
            "loss": diagnostics["loss_sum"] / steps if diagnostics["steps"] else math.nan,
            "grad_norm": diagnostics["grad_norm_sum"] / steps if diagnostics["steps"] else math.nan,
        }
        for key in ("quantile_sum", "loss_sum", "grad_norm_sum", "steps"):
            diagnostics[key] = 0 if key == "steps" else 0.0
        self.rows.append(row)
        atomic_write_csv(self.output / "evaluations.csv", self.rows)
        print(json.dumps(row), flush=True)


def build(arm: str, env: Any, seed: int, total_timesteps: int) -> Any:
    algo = "dqn" if arm == "dqn" else "iqn"
    # the pilots change one thing at a time from the paper's hyperparameters
    arguments = model_arguments(load_hyperparams(algo, ENV_ID, preset="paper"))
    kwargs = dict(arguments.kwargs)
    if arm == "dqn":
        return PilotDQN(arguments.policy, env, seed=seed, device="cpu", **kwargs)
    variant: dict[str, Any] = {}
    if arm == "double":
        variant["target_action"] = "online"
    elif arm == "even_k":
        variant["target_action"] = "even"
    elif arm == "soft_target":
        kwargs.update(tau=0.005, target_update_interval=1)
    elif arm == "target_2k":
        kwargs.update(target_update_interval=2000)
    elif arm == "reward_0.1":
        variant["reward_scale"] = 0.1
    elif arm == "lr_decay":
        start, end = float(kwargs["learning_rate"]), 1e-6
        kwargs["learning_rate"] = lambda progress_remaining: end + (start - end) * progress_remaining
    elif arm == "n32":
        kwargs.update(n_quantiles=32, n_target_quantiles=32)
    elif arm == "adv_learning":
        variant["advantage_alpha"] = 0.9
    elif arm == "adam_eps":
        policy_kwargs = dict(kwargs.get("policy_kwargs") or {})
        policy_kwargs["optimizer_kwargs"] = {**policy_kwargs.get("optimizer_kwargs", {}), "eps": 0.01 / 32}
        kwargs["policy_kwargs"] = policy_kwargs
    elif arm == "gamma_0.98":
        kwargs["gamma"] = 0.98
    elif arm != "control":
        raise ValueError(f"arm={arm!r}; allowed: {ARMS}")
    return PilotIQN(arguments.policy, env, seed=seed, device="cpu", **kwargs, **variant)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--arm", choices=ARMS, required=True)
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--timesteps", type=int, default=400_000)
    parser.add_argument("--eval-freq", type=int, default=25_000)
    parser.add_argument("--n-scenarios", type=int, default=30)
    parser.add_argument("--suite-seed", type=int, default=31_337_033)
    parser.add_argument("--output", type=Path, default=Path("results/stability-pilot"))
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    output = args.output / f"{args.arm}-seed{args.seed}"
    output.mkdir(parents=True, exist_ok=True)
    factory = make_env_factory(ENV_ID)
    env = factory()
    model = build(args.arm, env, args.seed, args.timesteps)
    scenarios = usv_nav.make_eval_suite(args.n_scenarios, seed=args.suite_seed)
    callback = PilotEvaluation(factory, scenarios, args.suite_seed, args.eval_freq, output, model.gamma)
    atomic_write_json(
        output / "config.json",
        {
            "arm": args.arm,
            "seed": args.seed,
            "env_id": ENV_ID,
            "timesteps": args.timesteps,
            "eval_freq": args.eval_freq,
            "n_scenarios": args.n_scenarios,
            "suite_seed": args.suite_seed,
            "host": os.uname().nodename,
        },
    )
    model.learn(args.timesteps, callback=callback)
    atomic_write_json(output / "done.json", {"wall_s": round(time.time() - callback.started, 1)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
