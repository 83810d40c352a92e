"""Memory and speed of GroupedReplayBuffer against SB3's ReplayBuffer (26-float observations, Discrete(9)).

Memory at ``--size`` transitions (1e6 by default), for the default buffer and the ``optimize_memory_usage``
variant: (1) the bytes of every NumPy array the buffer holds (``nbytes``; what the buffer will use once full),
and (2) the resident memory measured after construction and after writing every array once (so that the
lazily allocated pages are really there), from ``/proc/self/statm``, each buffer in a fresh forked process. Speed: time per
``add`` (one env) and per ``sample`` / ``sample_groups`` at two buffer fill levels (1e4 and ``--size``), to
show that per-group sampling does not grow with the buffer. Results go to ``benchmarks/results/buffer_memory.json``.

Usage: ``python benchmarks/bench_buffer_memory.py [--size 1000000]``
"""

from __future__ import annotations

import argparse
import gc
import multiprocessing
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_driqn.common.buffers import GroupedReplayBuffer
from sb3_driqn.common.io import atomic_write_json

RESULTS = Path(__file__).resolve().parent / "results" / "buffer_memory.json"
OBSERVATION_SPACE = spaces.Box(-np.inf, np.inf, shape=(26,), dtype=np.float32)
ACTION_SPACE = spaces.Discrete(9)
PAGE = os.sysconf("SC_PAGE_SIZE")


def resident_bytes() -> int:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * PAGE


def array_bytes(buffer) -> dict[str, int]:
    return {name: int(value.nbytes) for name, value in vars(buffer).items() if isinstance(value, np.ndarray)}


def make(buffer_class, size: int, optimize_memory_usage: bool, **kwargs):
    return buffer_class(
        size,
        OBSERVATION_SPACE,
        ACTION_SPACE,
        device="cpu",
        optimize_memory_usage=optimize_memory_usage,
        handle_timeout_termination=not optimize_memory_usage,
        **kwargs,
    )


def measure_memory(buffer_class, size: int, optimize_memory_usage: bool) -> dict:
    """Measure in a fresh (forked) process, so that memory freed by an earlier buffer cannot be reused."""
    context = multiprocessing.get_context("fork")
    queue = context.Queue()
    process = context.Process(target=_measure_memory_child, args=(queue, buffer_class, size, optimize_memory_usage))
    process.start()
    result = queue.get()
    process.join()
    return result


def _measure_memory_child(queue, buffer_class, size: int, optimize_memory_usage: bool) -> None:
    queue.put(_measure_memory_here(buffer_class, size, optimize_memory_usage))


def _measure_memory_here(buffer_class, size: int, optimize_memory_usage: bool) -> dict:
    gc.collect()
    before = resident_bytes()
    buffer = make(buffer_class, size, optimize_memory_usage)
    after_construction = resident_bytes()
    for value in vars(buffer).values():
        if isinstance(value, np.ndarray):  # one write per page makes the lazily allocated pages resident
            flat = value.reshape(-1)
            stride = max(1, PAGE // value.itemsize)
            flat[::stride] = flat[::stride].copy()
    after_touch = resident_bytes()
    arrays = array_bytes(buffer)
    del buffer
    gc.collect()
    return {
        "array_bytes": arrays,
        "total_array_bytes": sum(arrays.values()),
        "resident_after_construction_bytes": after_construction - before,
        "resident_after_writing_bytes": after_touch - before,
    }


def fill(buffer, transitions: int, n_groups: int, rng: np.random.Generator) -> float:
    """Add transitions one by one; return the median time per add."""
    obs = rng.normal(size=(1, 26)).astype(np.float32)
    times = []
    for step in range(transitions):
        infos = [{"noise_group": step % n_groups}]
        start = time.perf_counter()
        buffer.add(obs, obs, np.array([step % 9]), np.array([1.0]), np.array([0.0]), infos)
        if step % 97 == 0:
            times.append(time.perf_counter() - start)
    return statistics.median(times)


def time_sampling(buffer, batch_size: int, repeats: int, grouped: bool) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        if grouped:
            buffer.sample_groups(batch_size)
        else:
            buffer.sample(batch_size)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=int, default=1_000_000)
    parser.add_argument("--groups", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    started = time.time()
    memory = {}
    for optimize_memory_usage in (False, True):
        variant = "optimize_memory_usage" if optimize_memory_usage else "default"
        plain = measure_memory(ReplayBuffer, args.size, optimize_memory_usage)
        grouped = measure_memory(GroupedReplayBuffer, args.size, optimize_memory_usage)
        memory[variant] = {
            "ReplayBuffer": plain,
            "GroupedReplayBuffer": grouped,
            "array_bytes_overhead": grouped["total_array_bytes"] / plain["total_array_bytes"] - 1,
            "resident_overhead_after_writing": grouped["resident_after_writing_bytes"] / plain["resident_after_writing_bytes"]
            - 1,
            "extra_bytes_per_transition": (grouped["total_array_bytes"] - plain["total_array_bytes"]) / args.size,
        }
        print(
            variant,
            f"overhead {memory[variant]['array_bytes_overhead']:.2%} (arrays),",
            f"{memory[variant]['resident_overhead_after_writing']:.2%} (resident)",
        )

    rng = np.random.default_rng(0)
    speed = {}
    for fill_level in (10_000, args.size):
        plain = make(ReplayBuffer, fill_level, False)
        grouped = make(GroupedReplayBuffer, fill_level, False)
        # one pass and a bit: circular overwrite included for the grouped buffer
        add_plain = fill(plain, fill_level, 1, rng)
        add_grouped = fill(grouped, fill_level + fill_level // 10, args.groups, rng)
        speed[str(fill_level)] = {
            "add_us": {"ReplayBuffer": 1e6 * add_plain, "GroupedReplayBuffer": 1e6 * add_grouped},
            "sample_us": {
                "ReplayBuffer.sample(B)": 1e6 * time_sampling(plain, args.batch_size, 200, grouped=False),
                "GroupedReplayBuffer.sample(B)": 1e6 * time_sampling(grouped, args.batch_size, 200, grouped=False),
                f"GroupedReplayBuffer.sample_groups(B), J={args.groups}": 1e6
                * time_sampling(grouped, args.batch_size, 200, grouped=True),
            },
        }
        print(fill_level, speed[str(fill_level)])
        del plain, grouped
        gc.collect()
    report = {
        "benchmark": "GroupedReplayBuffer vs ReplayBuffer: memory at full size, add and sample time",
        "size": args.size,
        "observation": "Box(26,) float32",
        "action": "Discrete(9)",
        "memory": memory,
        "speed": speed,
        "cpu_count": os.cpu_count(),
        "load_average_at_end": os.getloadavg(),
        "platform": platform.platform(),
        "wall_time_s": time.time() - started,
    }
    atomic_write_json(args.output, report)


if __name__ == "__main__":
    main()
