"""Why the adaptive strategy collapses under the main tables' noise: its CVaR level eta on clean vs noisy sonar.

The adaptive strategy acts on CVaR at ``eta = min(1, d_min / 10 m)``, with ``d_min`` the nearest sonar reflection
(:func:`sb3_driqn.common.risk.adaptive_cvar`). Under the default noise every one of the 26 observation values is
corrupted, the empty beams' ``(0, 0)`` included, so an empty beam reads as a point about ``sqrt(2 s)`` metres
away. This script drives the paper-preset environment with the APF planner on clean observations and computes,
at every step, eta of the clean observation and of the same observation under each noise condition (the noise
changes what the agent sees, not the dynamics, so one rollout serves both). Results go to a JSON file.

Usage: ``python benchmarks/bench_adaptive_eta.py [--episodes 30] [--level 0.6]
[--output benchmarks/results/adaptive_eta.json]``
"""

from __future__ import annotations

import argparse
import datetime
import platform
import sys
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=30, help="APF episodes (default 30)")
    parser.add_argument("--level", type=float, default=0.6, help="noise level (default 0.6)")
    parser.add_argument("--output", type=Path, default=Path("benchmarks/results/adaptive_eta.json"))
    args = parser.parse_args(argv)

    import usv_nav
    from usv_nav.noise import make_noise_condition
    from usv_nav.planners import make_planner

    from sb3_driqn.common.io import atomic_write_json
    from sb3_driqn.common.risk import adaptive_cvar

    conditions = ("gaussian", "poisson")
    env = usv_nav.MarineNavEnv()
    planner = make_planner("apf")
    # one wrapper per condition, used only for its observation transform
    noisy = {name: make_noise_condition(name, usv_nav.MarineNavEnv(), level=args.level) for name in conditions}
    for index, wrapper in enumerate(noisy.values()):
        wrapper.reset(seed=1000 + index)
    etas: dict[str, list[float]] = {"clean": [], **{name: [] for name in conditions}}
    for episode in range(args.episodes):
        observation, _ = env.reset(seed=episode)
        done = False
        while not done:
            etas["clean"].append(float(adaptive_cvar(observation)))
            for name, wrapper in noisy.items():
                etas[name].append(float(adaptive_cvar(wrapper.observation(observation))))
            action, _ = planner.predict(observation)
            observation, _, terminated, truncated, _ = env.step(int(action))
            done = terminated or truncated

    def describe(values: list[float]) -> dict[str, float]:
        array = np.asarray(values)
        return {
            "mean": float(array.mean()),
            "median": float(np.median(array)),
            "share_eta_1": float(np.mean(array >= 1.0)),
            "share_below_0.2": float(np.mean(array < 0.2)),
        }

    result = {
        "what": "adaptive CVaR level eta per step, APF rollouts of the paper preset, clean vs noisy observation",
        "level": args.level,
        "episodes": args.episodes,
        "steps": len(etas["clean"]),
        "eta": {name: describe(values) for name, values in etas.items()},
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": platform.platform(),
        "python": sys.version.split()[0],
    }
    atomic_write_json(args.output, result)
    for name, summary in result["eta"].items():
        print(f"{name:>9}: " + ", ".join(f"{key} {value:.3f}" for key, value in summary.items()))
    print(f"{result['steps']} steps; written: {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
