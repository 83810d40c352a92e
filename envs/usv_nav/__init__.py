"""usv_nav: the marine (USV) navigation simulator of Lin et al. 2023 as a Gymnasium environment.

Depends on numpy, gymnasium and matplotlib only (never on Stable-Baselines3 or torch). The modules import each
other in one direction only (no circle): ``map_config`` (the map geometry) <- ``core`` (physics, placement rules)
<- ``scenario`` (scenarios, files, generation) <- ``render`` (drawing) and ``env`` (``MarineNavEnv``, which imports
``render`` when it renders) <- ``suite`` (evaluation suites, drawn by the environment); ``noise`` and ``planners``
stand on gymnasium alone.
"""

import gymnasium

from usv_nav.env import MarineNavEnv
from usv_nav.map_config import MapConfig
from usv_nav.scenario import (
    Obstacle,
    Scenario,
    ScenarioError,
    VortexCore,
    generate_scenario,
    load_scenarios,
    save_scenarios,
)
from usv_nav.suite import make_eval_suite

__version__ = "0.2.0"

__all__ = [
    "MapConfig",
    "MarineNavEnv",
    "Obstacle",
    "Scenario",
    "ScenarioError",
    "VortexCore",
    "generate_scenario",
    "load_scenarios",
    "make_eval_suite",
    "save_scenarios",
    "plot_scenario",
]


def plot_scenario(*args, **kwargs):
    """Draw a scenario with trajectories; see :func:`usv_nav.render.plot_scenario` (imports matplotlib on first use)."""
    from usv_nav.render import plot_scenario as _plot_scenario

    return _plot_scenario(*args, **kwargs)


def _register(env_id: str, **kwargs) -> None:
    if env_id not in gymnasium.registry:
        gymnasium.register(id=env_id, entry_point="usv_nav.env:MarineNavEnv", kwargs=kwargs)


# paper preset (DRIQN paper): 4 cores, 6 obstacles, start and goal more than 30 m apart
_register("usv_nav/MarineNav-v0", num_cores=4, num_obstacles=6, min_start_goal_distance=30.0)
# the original simulator's default: 8 cores, 5 obstacles, 25 m
_register("usv_nav/MarineNavOriginal-v0", num_cores=8, num_obstacles=5, min_start_goal_distance=25.0)

# observational noise (usv_nav.noise): the condition wrappers, the per-episode mixture and the noisy presets
from usv_nav.noise import (  # noqa: E402
    NOISE_CONDITIONS,
    NOISY_ENV_PRESETS,
    DeadSectorNoise,
    GaussianNoise,
    NoiseMixture,
    NoNoise,
    ObservationNoise,
    OcclusionNoise,
    PersistentOcclusionNoise,
    PoissonNoise,
    PoissonShotNoise,
    SaltAndPepperBurstNoise,
    SaltAndPepperNoise,
    make_noisy_env,
    register_noise_condition,
    register_noisy_envs,
)

__all__ += [
    "NOISE_CONDITIONS",
    "NOISY_ENV_PRESETS",
    "DeadSectorNoise",
    "GaussianNoise",
    "NoiseMixture",
    "NoNoise",
    "ObservationNoise",
    "OcclusionNoise",
    "PersistentOcclusionNoise",
    "PoissonNoise",
    "PoissonShotNoise",
    "SaltAndPepperBurstNoise",
    "SaltAndPepperNoise",
    "make_noisy_env",
    "register_noise_condition",
    "register_noisy_envs",
]
register_noisy_envs()
