"""gp3jax: GP3 (grasp planning for occluded objects on a lateral-access shelf) with point-cloud MCTS in JAX.

The public API, what the README and the docs use; everything else is imported from its one home in the stage
packages, which follow the pipeline (docs/pipeline.md):

    world/        scenes, geometry, the MuJoCo model of a scene, the geometric oracle
    perception/   depth views, merged clouds, observation files, segmentation, network states, pictures
    nets/         the PointNet++ networks ψ and φ and their weight files
    execution/    grippers, the physical executor, the UR5e of robosuite
    planning/     the planner's settings, the tree search and its scoring, the GP3 planner, the baselines
    evaluation/   the closed loop and Table I
    training/     train steps, training runs, ψ against simulator labels
    viewer/       `gp3 view`
    runtime/      compilation cache, devices, several hosts, provenance of results

    from gp3jax import Planner, pointcloud, run_episode, scenes, sensing

The names below are loaded on first use (PEP 562), so that `import gp3jax.<anything>` stays as light as that
module: a command's --help, `planning.config` and data-generation workers load no planner or JAX they do not use.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_HOMES = {
    # stage modules
    "scenes": "gp3jax.world.scenes",
    "sensing": "gp3jax.perception.sensing",
    "pointcloud": "gp3jax.perception.pointcloud",
    "observation_file": "gp3jax.perception.observation_file",
    "observed_plan": "gp3jax.planning.observed_plan",
    # names
    "Cloud": "gp3jax.types",
    "Observation": "gp3jax.types",
    "SceneSpec": "gp3jax.types",
    "PlannerConfig": "gp3jax.planning.config",
    "SearchConfig": "gp3jax.planning.config",
    "Planner": "gp3jax.planning.planner",
    "PlanResult": "gp3jax.planning.planner",
    "load_weights": "gp3jax.planning.planner",
    "EpisodeResult": "gp3jax.evaluation.episode",
    "run_episode": "gp3jax.evaluation.episode",
}

__all__ = ["Cloud", "EpisodeResult", "Observation", "PlanResult", "Planner", "PlannerConfig", "SceneSpec",
           "SearchConfig", "load_weights", "observation_file", "observed_plan", "pointcloud", "run_episode", "scenes",
           "sensing"]
assert sorted(__all__) == sorted(_HOMES)

if TYPE_CHECKING:  # what static tools see; at run time `__getattr__` loads each on first use
    from gp3jax.evaluation.episode import EpisodeResult, run_episode
    from gp3jax.perception import observation_file, pointcloud, sensing
    from gp3jax.planning import observed_plan
    from gp3jax.planning.config import PlannerConfig, SearchConfig
    from gp3jax.planning.planner import Planner, PlanResult, load_weights
    from gp3jax.types import Cloud, Observation, SceneSpec
    from gp3jax.world import scenes


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module = importlib.import_module(home)
    value = module if home.rsplit(".", 1)[1] == name else getattr(module, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
