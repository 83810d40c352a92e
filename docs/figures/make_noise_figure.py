"""Draw docs/figures/noise_sonar_scans.png and docs/figures/noise_distributions.png.

One sonar scan of the paper preset (the first scan with 4 to 8 hits out of 11 beams met when driving straight ahead from
the scenarios of seeds 0, 1, ...), clean and under each noise condition, plus the laws of the additive gaussian and
poisson noise. Everything is seeded, so a rerun draws the same pictures (byte for byte with one matplotlib version):

    .venv/bin/python docs/figures/make_noise_figure.py [--output-dir docs/figures]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from usv_nav.env import MarineNavEnv  # noqa: E402
from usv_nav.noise import make_noise_condition  # noqa: E402

from sb3_driqn.common.io import atomic_output_path  # noqa: E402

LEVEL = 0.6
NOISE_SEED = 2024
# (title, condition, level, corrupt_empty_beams); occlusion is drawn at level 1 so that the picture shows one
PANELS = [
    ("none", "none", LEVEL, True),
    (f"gaussian, s = {LEVEL}", "gaussian", LEVEL, True),
    (f"gaussian, s = {LEVEL},\ncorrupt_empty_beams=False", "gaussian", LEVEL, False),
    (f"poisson (additive), s = {LEVEL}", "poisson", LEVEL, True),
    (f"poisson_shot, s = {LEVEL}", "poisson_shot", LEVEL, True),
    (f"salt_and_pepper, s = {LEVEL}", "salt_and_pepper", LEVEL, True),
    ("occlusion, s = 1.0", "occlusion", 1.0, True),
]


def find_scan(env: MarineNavEnv, min_hits: int = 4, max_hits: int = 8) -> tuple[int, int, np.ndarray]:
    """The first (seed, step) where driving straight ahead (action 4) gives a scan with min_hits..max_hits hits."""
    for seed in range(1_000):
        observation, _ = env.reset(seed=seed)
        for step in range(300):
            hits = int(np.sum(np.any(observation[4:].reshape(-1, 2) != 0.0, axis=1)))
            if min_hits <= hits <= max_hits:
                return seed, step, observation
            observation, _, terminated, truncated, _ = env.step(4)
            if terminated or truncated:
                break
    raise RuntimeError("no scan with that many hits in 1,000 seeds")


def save_figure(figure: plt.Figure, path: Path) -> None:
    """Write atomically (sb3_driqn.common.io: a temporary file in the same folder, then os.replace)."""
    with atomic_output_path(path) as temporary:
        figure.savefig(temporary, dpi=110, metadata={"Software": None})


def draw_scans(output_dir: Path) -> Path:
    env = MarineNavEnv()
    seed, step, clean = find_scan(env)
    sonar_range = env.sonar_range
    beams_clean = clean[4:].reshape(-1, 2)
    empty = np.all(beams_clean == 0.0, axis=1)
    angles = np.deg2rad(np.linspace(-60.0, 60.0, len(beams_clean)))
    figure, axes = plt.subplots(2, 4, figsize=(14, 7.4))
    for axis, (title, condition, level, corrupt_empty_beams) in zip(axes.ravel(), PANELS):
        wrapper = make_noise_condition(condition, env, level=level, corrupt_empty_beams=corrupt_empty_beams)
        noise_seed = NOISE_SEED
        corrupted = wrapper.corrupt(clean, np.random.default_rng(noise_seed))
        while condition == "occlusion" and np.array_equal(corrupted, clean):  # show a run that hides a hit
            noise_seed += 1
            corrupted = wrapper.corrupt(clean, np.random.default_rng(noise_seed))
        beams = corrupted[4:].reshape(-1, 2)
        if condition == "occlusion":  # the hits the occluded run hides: their beams drawn in red
            for beam in np.flatnonzero(np.all(beams == 0.0, axis=1) & ~empty):
                axis.plot(*np.c_[[0.0, 0.0], beams_clean[beam]], color="tab:red", lw=2.0, zorder=1)
                axis.annotate("hidden", beams_clean[beam], textcoords="offset points", xytext=(4, -12), fontsize=8)
        for angle in angles:
            axis.plot([0, sonar_range * np.cos(angle)], [0, sonar_range * np.sin(angle)], color="0.85", lw=0.8, zorder=0)
        arc = np.linspace(angles[0], angles[-1], 100)
        axis.plot(sonar_range * np.cos(arc), sonar_range * np.sin(arc), color="0.7", lw=0.8, ls="--")
        axis.add_patch(plt.Circle((0, 0), 0.8, color="tab:green", alpha=0.5))
        axis.scatter(*beams_clean[~empty].T, s=45, facecolors="none", edgecolors="tab:blue", label="clean hit", zorder=3)
        for (x0, y0), (x1, y1) in zip(beams_clean, beams):
            if (x0, y0) != (x1, y1):
                axis.plot([x0, x1], [y0, y1], color="tab:red", lw=0.7, alpha=0.6, zorder=2)
        changed = np.any(beams != beams_clean, axis=1) & np.any(beams != 0.0, axis=1)
        axis.scatter(*beams[changed].T, s=30, marker="x", color="tab:red", label="corrupted", zorder=4)
        axis.set_title(title, fontsize=10)
        axis.set_xlim(-10.5, 10.5)
        axis.set_ylim(-10.5, 10.5)
        axis.set_aspect("equal")
        axis.tick_params(labelsize=8)
    legend_axis = axes.ravel()[-1]
    legend_axis.axis("off")
    handles, labels = axes.ravel()[1].get_legend_handles_labels()
    legend_axis.legend(handles, labels, loc="center", fontsize=10)
    legend_axis.text(
        0.5,
        0.2,
        f"Paper preset, seed {seed}, step {step} of\nstraight driving: {int((~empty).sum())} of {len(empty)} beams hit.\n"
        "Robot frame (m), robot (green) at the\norigin facing +x. An empty beam reads\n(0, 0): noise on it draws a "
        "phantom\nobstacle next to the robot.",
        ha="center",
        va="center",
        fontsize=9,
        transform=legend_axis.transAxes,
    )
    figure.suptitle("One sonar scan, clean and under each noise condition", fontsize=13)
    figure.tight_layout()
    path = output_dir / "noise_sonar_scans.png"
    save_figure(figure, path)
    plt.close(figure)
    return path


def draw_distributions(output_dir: Path) -> Path:
    rng = np.random.default_rng(NOISE_SEED)
    n = 200_000
    gaussian = rng.normal(0.0, np.sqrt(LEVEL), n)
    poisson = rng.poisson(LEVEL, n) - LEVEL
    figure, axis = plt.subplots(figsize=(6.4, 3.8))
    bins = np.linspace(-3.5, 4.5, 161)
    axis.hist(gaussian, bins=bins, density=True, alpha=0.6, label=f"gaussian: Normal(0, {LEVEL}) (density)")
    values, counts = np.unique(poisson, return_counts=True)
    axis.bar(values, counts / n, width=0.08, color="tab:orange", label=f"poisson: Poisson({LEVEL}) - {LEVEL} (probability)")
    axis.set_xlabel("added noise e (m or m/s)")
    axis.set_title(f"The two conditions of the main tables at s = {LEVEL}: same mean 0 and variance s", fontsize=10)
    axis.legend(fontsize=8)
    figure.tight_layout()
    path = output_dir / "noise_distributions.png"
    save_figure(figure, path)
    plt.close(figure)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output-dir", type=Path, default=Path(__file__).resolve().parent)
    arguments = parser.parse_args()
    for path in (draw_scans(arguments.output_dir), draw_distributions(arguments.output_dir)):
        print(path)


if __name__ == "__main__":
    main()
