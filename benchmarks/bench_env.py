"""Speed of the usv_nav simulator: steps/s and reset time, plus plain-float vs numpy variants of the hot loop.

Measures (paper preset: 4 cores, 6 obstacles) the median and spread over ``--repeats`` repeats of
``--steps`` random actions each (every repeat reseeds; episodes that end are reset inside the timed
loop, as in a training loop), for the raw ``MarineNavEnv`` and for ``gymnasium.make`` (which adds the
``PassiveEnvChecker`` and ``OrderEnforcing`` wrappers); the time of ``reset()`` (random scenario);
and, on the same states, the two implementations of the two hot spots: the flow integration of one
action (10 sub-steps x cores) and one sonar scan (beams x obstacles), in plain Python floats (what the
env uses) and vectorised with numpy. Results go to a JSON file (written atomically).

The reference: the original simulator runs 452 steps/s (range 339-572) and resets in 0.98 ms on
these machines (``../shared/reference/lin2023/README.md``). The machine is shared, so numbers are
noisy: compare the ratios measured side by side in one run.

Usage: ``python benchmarks/bench_env.py [--output benchmarks/results/bench_env.json] [--repeats 10]``
"""

from __future__ import annotations

import argparse
import datetime
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import usv_nav
import usv_nav.env as env_module
from usv_nav import MarineNavEnv
from usv_nav.core import TWO_PI, advance_robot, sonar_scan, sonar_scan_numpy
from usv_nav.scenario import atomic_write_json

DEFAULT_OUTPUT = Path(__file__).resolve().parent / "results" / "bench_env.json"
ORIGINAL_STEPS_PER_SECOND = 452.0
ORIGINAL_RESET_MS = 0.98


def summary(values: list[float]) -> dict[str, float]:
    return {
        "median": statistics.median(values),
        "min": min(values),
        "max": max(values),
        "stdev": statistics.stdev(values) if len(values) > 1 else 0.0,
    }


def time_steps(make_env: Callable[[], gym.Env], repeats: int, steps: int) -> list[float]:
    """Steps per second of each repeat: ``steps`` random actions after ``reset(seed=repeat)``."""
    env = make_env()
    env.reset(seed=0)
    for _ in range(200):  # warm-up
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    rates = []
    for repeat in range(repeats):
        actions = np.random.default_rng(repeat).integers(0, env.action_space.n, steps).tolist()
        env.reset(seed=repeat)
        step = env.step
        reset = env.reset
        start = time.perf_counter()
        for action in actions:
            _, _, terminated, truncated, _ = step(action)
            if terminated or truncated:
                reset()
        rates.append(steps / (time.perf_counter() - start))
    env.close()
    return rates


def time_resets(repeats: int, resets: int) -> list[float]:
    """Milliseconds per random-scenario ``reset()``: one value per repeat of ``resets`` resets."""
    env = MarineNavEnv()
    env.reset(seed=0)
    times = []
    for repeat in range(repeats):
        env.reset(seed=1000 + repeat)
        start = time.perf_counter()
        for _ in range(resets):
            env.reset()
        times.append((time.perf_counter() - start) / resets * 1e3)
    return times


def advance_robot_numpy(
    x, y, theta, speed, acceleration, angular_velocity, cores, core_radius, dt, n_substeps, drag, max_speed
):
    """The same integration as :func:`usv_nav.core.advance_robot`, the flow vectorised over cores with numpy."""
    core_array = np.asarray([(cx, cy, gamma) for cx, cy, _, gamma in cores], dtype=np.float64).reshape(-1, 3)
    sign = np.asarray([1.0 if clockwise else -1.0 for _, _, clockwise, _ in cores])
    centres_x, centres_y, gammas = core_array[:, 0], core_array[:, 1], core_array[:, 2]
    inner = gammas / (TWO_PI * core_radius * core_radius)
    velocity_x = velocity_y = 0.0
    for _ in range(n_substeps):
        dx = centres_x - x
        dy = centres_y - y
        distance = np.sqrt(dx * dx + dy * dy)
        core_speed = np.where(distance <= core_radius, inner * distance, gammas / (TWO_PI * distance))
        flow_x = float(np.sum(-sign * dy / distance * core_speed))
        flow_y = float(np.sum(sign * dx / distance * core_speed))
        velocity_x = speed * math.cos(theta) + flow_x
        velocity_y = speed * math.sin(theta) + flow_y
        x += velocity_x * dt
        y += velocity_y * dt
        speed = min(max(speed + (acceleration - drag * speed) * dt, 0.0), max_speed)
        theta = (theta + angular_velocity * dt) % TWO_PI
    return x, y, theta, speed, velocity_x, velocity_y


def advance_robot_naive(
    x, y, theta, speed, acceleration, angular_velocity, cores, core_radius, dt, n_substeps, drag, max_speed
):
    """Plain floats like :func:`usv_nav.core.advance_robot` but NOT bit-exact with the original: distances as
    ``sqrt(dx*dx + dy*dy)`` and cores summed in list order (shows what the exactness costs)."""
    sqrt, cos, sin = math.sqrt, math.cos, math.sin
    inner_scale = TWO_PI * core_radius * core_radius
    velocity_x = velocity_y = 0.0
    for _ in range(n_substeps):
        flow_x = flow_y = 0.0
        for core_x, core_y, clockwise, gamma in cores:
            dx = core_x - x
            dy = core_y - y
            distance = sqrt(dx * dx + dy * dy)
            if distance == 0.0:
                continue
            core_speed = gamma / inner_scale * distance if distance <= core_radius else gamma / (TWO_PI * distance)
            if clockwise:
                flow_x -= (dy / distance) * core_speed
                flow_y += (dx / distance) * core_speed
            else:
                flow_x += (dy / distance) * core_speed
                flow_y -= (dx / distance) * core_speed
        velocity_x = speed * cos(theta) + flow_x
        velocity_y = speed * sin(theta) + flow_y
        x += velocity_x * dt
        y += velocity_y * dt
        speed += (acceleration - drag * speed) * dt
        speed = 0.0 if speed < 0.0 else (max_speed if speed > max_speed else speed)
        theta += angular_velocity * dt
        while theta < 0.0:
            theta += TWO_PI
        while theta >= TWO_PI:
            theta -= TWO_PI
    return x, y, theta, speed, velocity_x, velocity_y


def sample_states(n: int) -> list[tuple]:
    """States along random paper-preset episodes: (x, y, theta, speed, cores, obstacles)."""
    env = MarineNavEnv()
    env.reset(seed=7)
    rng = np.random.default_rng(7)
    states = []
    while len(states) < n:
        state = env.robot_state
        states.append((state.x, state.y, state.theta, state.speed, env.cores, env.obstacles))
        _, _, terminated, truncated, _ = env.step(int(rng.integers(0, 9)))
        if terminated or truncated:
            env.reset()
    return states


def time_variants(n_states: int) -> dict[str, dict[str, float]]:
    """Microseconds per call of each hot-spot implementation, on the same states."""
    env = MarineNavEnv()
    states = sample_states(n_states)
    angles = env.beam_angles
    beam_cos = [math.cos(a) for a in angles]
    beam_sin = [math.sin(a) for a in angles]

    def flow_plain():
        for x, y, theta, speed, cores, _ in states:
            advance_robot(x, y, theta, speed, 0.4, 0.0, cores, 0.5, 0.1, 10, 0.2, 2.0)

    def flow_plain_not_bit_exact():
        for x, y, theta, speed, cores, _ in states:
            advance_robot_naive(x, y, theta, speed, 0.4, 0.0, cores, 0.5, 0.1, 10, 0.2, 2.0)

    def flow_numpy():
        for x, y, theta, speed, cores, _ in states:
            advance_robot_numpy(x, y, theta, speed, 0.4, 0.0, cores, 0.5, 0.1, 10, 0.2, 2.0)

    def sonar_plain():
        for x, y, theta, _, _, obstacles in states:
            sonar_scan(x, y, theta, obstacles, angles, 10.0, 1e-3, beam_cos, beam_sin)

    def sonar_numpy():
        for x, y, theta, _, _, obstacles in states:
            sonar_scan_numpy(x, y, theta, obstacles, angles, 10.0, 1e-3)

    results = {}
    for name, function in (
        ("flow_plain", flow_plain),
        ("flow_plain_not_bit_exact", flow_plain_not_bit_exact),
        ("flow_numpy", flow_numpy),
        ("sonar_plain", sonar_plain),
        ("sonar_numpy", sonar_numpy),
    ):
        per_call = []
        for _ in range(5):
            start = time.perf_counter()
            function()
            per_call.append((time.perf_counter() - start) / len(states) * 1e6)
        results[name] = summary(per_call)
    return results


def time_numpy_env(repeats: int, steps: int) -> list[float]:
    """Steps/s of the env with both hot spots swapped for their numpy versions (restored afterwards)."""

    def sonar_numpy_as_list(x, y, theta, obstacles, relative, sonar_range, tolerance, _cos=None, _sin=None):
        points, nearest = sonar_scan_numpy(x, y, theta, obstacles, relative, sonar_range, tolerance)
        return points.tolist(), nearest

    def advance_numpy_with_substeps(*args):
        *arguments, substeps = args
        return advance_robot_numpy(*arguments)

    saved = env_module.advance_robot, env_module.sonar_scan
    env_module.advance_robot, env_module.sonar_scan = advance_numpy_with_substeps, sonar_numpy_as_list
    try:
        return time_steps(MarineNavEnv, repeats, steps)
    finally:
        env_module.advance_robot, env_module.sonar_scan = saved


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT, help="JSON file to write (default: %(default)s)")
    parser.add_argument("--repeats", type=int, default=10, help="repeats of each measurement (default: %(default)s)")
    parser.add_argument("--steps", type=int, default=2000, help="random steps per repeat (default: %(default)s)")
    parser.add_argument("--resets", type=int, default=200, help="resets per repeat (default: %(default)s)")
    parser.add_argument("--variant-states", type=int, default=400, help="states for the variant comparison")
    args = parser.parse_args(argv)
    for name in ("repeats", "steps", "resets", "variant_states"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')}={getattr(args, name)} must be >= 1")

    load_before = os.getloadavg() if hasattr(os, "getloadavg") else None
    raw = time_steps(MarineNavEnv, args.repeats, args.steps)
    made = time_steps(lambda: gym.make("usv_nav/MarineNav-v0"), args.repeats, args.steps)
    resets = time_resets(args.repeats, args.resets)
    variants = time_variants(args.variant_states)
    numpy_env = time_numpy_env(args.repeats, args.steps)
    load_after = os.getloadavg() if hasattr(os, "getloadavg") else None

    results = {
        "benchmark": "usv_nav MarineNavEnv, paper preset (4 cores, 6 obstacles, min start-goal 30 m)",
        "method": (
            f"median and spread over {args.repeats} repeats of {args.steps} random steps (reseeded per repeat, "
            f"episode ends reset inside the timed loop); reset: {args.repeats} x {args.resets} random resets; "
            f"variants: per-call time on {args.variant_states} states along random episodes, 5 repeats"
        ),
        "steps_per_second": {
            "raw_env": summary(raw),
            "gym_make": summary(made),
            "raw_env_numpy_variant": summary(numpy_env),
        },
        "reset_ms": summary(resets),
        "hot_spot_microseconds_per_call": variants,
        "speedup_plain_over_numpy": {
            "flow_one_action": variants["flow_numpy"]["median"] / variants["flow_plain"]["median"],
            "sonar_one_scan": variants["sonar_numpy"]["median"] / variants["sonar_plain"]["median"],
            "whole_step": statistics.median(raw) / statistics.median(numpy_env),
        },
        "cost_of_bit_exactness_flow": variants["flow_plain"]["median"] / variants["flow_plain_not_bit_exact"]["median"],
        "versus_original": {
            "original_steps_per_second": ORIGINAL_STEPS_PER_SECOND,
            "original_reset_ms": ORIGINAL_RESET_MS,
            "step_speedup": statistics.median(raw) / ORIGINAL_STEPS_PER_SECOND,
            "reset_speedup": ORIGINAL_RESET_MS / statistics.median(resets),
        },
        "conditions": {
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "python": sys.version.split()[0],
            "numpy": np.__version__,
            "gymnasium": gym.__version__,
            "usv_nav": usv_nav.__version__,
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "load_average_before": load_before,
            "load_average_after": load_after,
            "note": "shared machine: absolute numbers are noisy, ratios measured in the same run are more reliable",
        },
    }
    atomic_write_json(args.output, results)

    def line(label: str, values: dict[str, float], unit: str) -> str:
        return f"{label:<34} {values['median']:>10.1f} {unit}  (min {values['min']:.1f}, max {values['max']:.1f})"

    print(line("steps/s, raw MarineNavEnv", results["steps_per_second"]["raw_env"], "steps/s"))
    print(line("steps/s, gymnasium.make", results["steps_per_second"]["gym_make"], "steps/s"))
    print(line("steps/s, numpy hot loop (variant)", results["steps_per_second"]["raw_env_numpy_variant"], "steps/s"))
    reset_ms = results["reset_ms"]
    print(
        f"{'reset (random scenario)':<34} {reset_ms['median']:>10.4f} ms  (min {reset_ms['min']:.4f}, "
        f"max {reset_ms['max']:.4f})"
    )
    for name, values in variants.items():
        print(line(f"{name} (one call)", values, "us"))
    speedups = results["speedup_plain_over_numpy"]
    print(
        f"plain floats faster than numpy by: flow x{speedups['flow_one_action']:.1f}, "
        f"sonar x{speedups['sonar_one_scan']:.1f}, whole step x{speedups['whole_step']:.1f}; bit-exact flow costs "
        f"x{results['cost_of_bit_exactness_flow']:.2f} over naive floats"
    )
    print(
        f"versus the original ({ORIGINAL_STEPS_PER_SECOND:.0f} steps/s, {ORIGINAL_RESET_MS} ms reset): "
        f"x{results['versus_original']['step_speedup']:.0f} steps, x{results['versus_original']['reset_speedup']:.0f} reset"
    )
    print(f"load average before/after: {load_before} / {load_after}; written to {args.output}")
    return results


if __name__ == "__main__":
    main()
