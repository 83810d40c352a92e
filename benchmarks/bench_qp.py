"""Speed and accuracy of the simplex QP backends (cvxpy + Clarabel, Clarabel's API, exact) at J = 2, 4, 8.

Speed: ``SimplexQPSolver.solve(G, f)`` as DRIQN calls it (G a float32 torch tensor of shape (J, d) with d = 585,
the output layer of the navigation network; the time includes forming P = G G^T in float64, normalising, solving,
checking and the direction), on ``--problems`` random problems (independent, correlated and partly colinear
gradient rows), the backends interleaved on each problem so that load changes hit all alike. Reported: median,
quartiles and 95th percentile of the time per call, and the ratio to the exact backend (median over problems).

Accuracy: on the same problems and on the hard cases of the tests (colinear, identical rows, zero gradients,
gradients of size 1e-6 and 1e3, losses around 1e4), the largest relative difference of ``G^T lambda`` from the
exact backend (divided by the largest row norm of G) and the largest objective gap (divided by the
normalisation scale). Results go to ``benchmarks/results/qp.json``.

Usage: ``python benchmarks/bench_qp.py [--problems 300]``
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch as th

from sb3_driqn.common.io import atomic_write_json
from sb3_driqn.common.qp import QP_BACKENDS, SimplexQPSolver, normalize_simplex_qp

RESULTS = Path(__file__).resolve().parent / "results" / "qp.json"
DIMENSION = 64 * 9 + 9


def random_problem(rng: np.random.Generator, n_groups: int, dimension: int) -> tuple[np.ndarray, np.ndarray]:
    kind = rng.integers(3)
    if kind == 0:  # independent rows
        gradients = rng.standard_normal((n_groups, dimension))
    elif kind == 1:  # correlated rows: a shared component plus group-specific parts (typical of per-group losses)
        gradients = rng.standard_normal(dimension) + 0.3 * rng.standard_normal((n_groups, dimension))
    else:  # some rows colinear
        gradients = rng.standard_normal((n_groups, dimension))
        gradients[n_groups // 2 :] = rng.uniform(0.2, 2.0, size=(n_groups - n_groups // 2, 1)) * gradients[0]
    scale = 10.0 ** rng.uniform(-3, 1)
    losses = 10.0 ** rng.uniform(-1, 1) * (1.0 + 0.2 * rng.standard_normal(n_groups))
    return (scale * gradients).astype(np.float32), losses


def hard_cases(rng: np.random.Generator, n_groups: int) -> list[tuple[np.ndarray, np.ndarray]]:
    direction = rng.standard_normal(40)
    cases = [
        (np.outer(rng.uniform(-2, 2, n_groups), direction), rng.standard_normal(n_groups)),
        (np.tile(direction, (n_groups, 1)), rng.standard_normal(n_groups)),
        (np.zeros((n_groups, 40)), rng.standard_normal(n_groups)),
        (1e-6 * rng.standard_normal((n_groups, 40)), 1e-6 * rng.standard_normal(n_groups)),
        (1e3 * rng.standard_normal((n_groups, 40)), 1e3 * rng.standard_normal(n_groups)),
        (rng.standard_normal((n_groups, 40)), 1e4 + rng.standard_normal(n_groups)),
        (rng.standard_normal((n_groups, 2)), rng.standard_normal(n_groups)),
    ]
    return cases


def centred_objective(weights: np.ndarray, gram: np.ndarray, losses: np.ndarray) -> float:
    return float(0.5 * weights @ gram @ weights - weights @ (losses - losses.mean()))


def accuracy(solvers: dict[str, SimplexQPSolver], problems: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, dict]:
    worst = {
        name: {"direction_relative": 0.0, "objective_relative": 0.0, "fallbacks": 0} for name in solvers if name != "exact"
    }
    for gradients, losses in problems:
        gradients64 = np.asarray(gradients, dtype=np.float64)
        gram = gradients64 @ gradients64.T
        _, _, scale = normalize_simplex_qp(gram, losses)
        reference = solvers["exact"].solve(gradients64, losses).weights
        row_scale = max(float(np.linalg.norm(gradients64, axis=1).max()), np.finfo(float).tiny)
        for name, solver in solvers.items():
            if name == "exact":
                continue
            result = solver.solve(gradients64, losses)
            difference = float(np.linalg.norm(gradients64.T @ (result.weights - reference)) / row_scale)
            gap = abs(centred_objective(result.weights, gram, losses) - centred_objective(reference, gram, losses))
            gap = gap / scale if scale > 0 else gap
            worst[name]["direction_relative"] = max(worst[name]["direction_relative"], difference)
            worst[name]["objective_relative"] = max(worst[name]["objective_relative"], gap)
            worst[name]["fallbacks"] += int(result.fallback)
    return worst


def run(n_groups: int, n_problems: int, seed: int) -> dict:
    rng = np.random.default_rng(seed + n_groups)
    solvers = {name: SimplexQPSolver(name) for name in QP_BACKENDS}
    problems = [random_problem(rng, n_groups, DIMENSION) for _ in range(n_problems)]
    for solver in solvers.values():  # warm-up: cvxpy compiles the problem on the first solve
        for gradients, losses in problems[:5]:
            solver.solve(th.as_tensor(gradients), losses)
    times: dict[str, list[float]] = {name: [] for name in solvers}
    names = list(solvers)
    for index, (gradients, losses) in enumerate(problems):
        tensor = th.as_tensor(gradients)
        order = names[index % len(names) :] + names[: index % len(names)]
        for name in order:
            start = time.perf_counter()
            solvers[name].solve(tensor, losses)
            times[name].append(time.perf_counter() - start)
    ratios = {
        name: statistics.median(np.asarray(times[name]) / np.asarray(times["exact"])) for name in names if name != "exact"
    }
    accuracy_problems = [(g.astype(np.float64), f) for g, f in problems[:100]] + hard_cases(rng, n_groups)
    return {
        "n_groups": n_groups,
        "dimension": DIMENSION,
        "problems": n_problems,
        "time_per_call_us": {
            name: {
                "median": 1e6 * statistics.median(values),
                "q25": 1e6 * float(np.percentile(values, 25)),
                "q75": 1e6 * float(np.percentile(values, 75)),
                "p95": 1e6 * float(np.percentile(values, 95)),
            }
            for name, values in times.items()
        },
        "median_ratio_to_exact": ratios,
        "fallbacks_during_timing": {name: solver.n_fallbacks for name, solver in solvers.items()},
        "accuracy_vs_exact": accuracy({name: SimplexQPSolver(name) for name in QP_BACKENDS}, accuracy_problems),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--problems", type=int, default=300)
    parser.add_argument("--groups", type=int, nargs="+", default=[2, 4, 8])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    th.set_num_threads(1)
    started = time.time()
    results = [run(n_groups, args.problems, args.seed) for n_groups in args.groups]
    report = {
        "benchmark": "SimplexQPSolver.solve time per call and accuracy per backend",
        "torch_threads": 1,
        "cpu_count": os.cpu_count(),
        "load_average_at_end": os.getloadavg(),
        "platform": platform.platform(),
        "wall_time_s": time.time() - started,
        "results": results,
    }
    atomic_write_json(args.output, report)
    for result in results:
        medians = {name: round(value["median"], 1) for name, value in result["time_per_call_us"].items()}
        print(f"J={result['n_groups']}: median us {medians}; accuracy {result['accuracy_vs_exact']}")


if __name__ == "__main__":
    main()
