"""The planners by name (`PLANNERS`), each with its factory and default config, for the evaluation harness, its
workers and the command line: "gp3" (GP3 on trained ψ/φ weights, `planner.Planner`), "gp3-oracle" (GP3's search on
the geometric oracle, `Planner.with_oracle`), "lee" and "rots" (the TAMP baselines on cylinder estimates,
`baselines.BaselinePlanner`) and "lee-psi", "rots-psi" (the same with ψ choosing the approach angle).

Light to import (no JAX): the harness reads the names and what each planner reads of a run before anything runs;
a factory loads its planner's modules when it is called.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

from gp3jax.planning.config import PlannerConfig

if TYPE_CHECKING:
    from gp3jax.types import SceneSpec
    from gp3jax.world.geometry import GripperSpec


@dataclass(frozen=True)
class PlannerRequest:
    """What a factory builds a planner from. scene: the episode's scene (its shelf; the oracle ψ of the -psi
    baselines reads its ground truth); angles: viewpoint angles (deg); num_slots: object slots; gripper: the
    footprint the oracle plans for; config: the planner's config (of its spec's `default_config` type); weights:
    folder of ψ/φ weight files; psi: the -psi baselines' ψ source ("oracle" or "network"); current: optional
    callable giving the scene as it is now (an executor's `current_scene`), for the oracle ψ."""

    scene: SceneSpec
    angles: tuple[float, ...]
    num_slots: int
    gripper: GripperSpec
    config: Any
    weights: str
    psi: str = "oracle"
    current: Callable[[], SceneSpec] | None = None


@dataclass(frozen=True)
class PlannerSpec:
    """One planner name: make(request) -> the planner; default_config() -> its default config (`PlannerConfig`
    for GP3's, `baselines.BaselineConfig` for the baselines'); search: it runs GP3's search (it reads the search
    settings); networks: it plans on the trained ψ/φ weights; psi_source: it takes the ψ source of the -psi
    baselines (`PlannerRequest.psi`)."""

    make: Callable[[PlannerRequest], Any]
    default_config: Callable[[], Any]
    search: bool = False
    networks: bool = False
    psi_source: bool = False


def load_nets(weights: str) -> tuple[Any, Any]:
    """ψ and φ (params, NetConfig) from the folder `weights` (`planner.load_weights`)."""
    # JAX loads only when a planner is built: the harness imports this module for the names alone.
    from gp3jax.planning.planner import load_weights

    return load_weights(weights)


def _gp3(request: PlannerRequest) -> Any:
    # JAX loads only when a planner is built: the harness imports this module for the names alone.
    from gp3jax.perception import sensing
    from gp3jax.planning.planner import Planner

    psi, phi = load_nets(request.weights)
    pc = dataclasses.replace(request.config, num_slots=request.num_slots, psi_pieces=request.config.piece_config)
    return Planner(psi, phi, pc, sensing.Viewpoints(request.angles), request.scene.shelf)


def _gp3_oracle(request: PlannerRequest) -> Any:
    # JAX loads only when a planner is built: the harness imports this module for the names alone.
    from gp3jax.planning.planner import Planner

    # The oracle's answers are exact: ψ pruning, the veto and pieces are the networks' alone.
    pc = dataclasses.replace(request.config, num_slots=request.num_slots, psi_prune=None, psi_veto=None,
                             psi_pieces=None)
    return Planner.with_oracle(pc, request.angles, request.gripper)


def _baseline_config() -> Any:
    # JAX loads only when a planner is built: the harness imports this module for the names alone.
    from gp3jax.planning.baselines import BaselineConfig

    return BaselineConfig()


def _baseline(method: str, with_psi: bool) -> Callable[[PlannerRequest], Any]:
    def make(request: PlannerRequest) -> Any:
        # JAX loads only when a planner is built: the harness imports this module for the names alone.
        from gp3jax.perception import sensing
        from gp3jax.planning import baselines

        psi = None
        if with_psi and request.psi == "oracle":
            psi = baselines.OraclePsi(request.scene, request.angles, request.num_slots, current=request.current,
                                      gripper=request.gripper)
        elif with_psi:
            psi = baselines.NetworkPsi(load_nets(request.weights)[0], sensing.Viewpoints(request.angles),
                                       request.scene.shelf, request.num_slots)
        config = dataclasses.replace(request.config, num_slots=request.num_slots)
        return baselines.BaselinePlanner(method, request.scene.shelf, request.angles, psi, config)

    return make


PLANNERS: dict[str, PlannerSpec] = {
    "gp3": PlannerSpec(make=_gp3, default_config=PlannerConfig, search=True, networks=True),
    "gp3-oracle": PlannerSpec(make=_gp3_oracle, default_config=PlannerConfig, search=True),
    "lee": PlannerSpec(make=_baseline("lee", False), default_config=_baseline_config),
    "rots": PlannerSpec(make=_baseline("rots", False), default_config=_baseline_config),
    "lee-psi": PlannerSpec(make=_baseline("lee", True), default_config=_baseline_config, psi_source=True),
    "rots-psi": PlannerSpec(make=_baseline("rots", True), default_config=_baseline_config, psi_source=True),
}
"""Planner name -> its `PlannerSpec`, in the order of Table I."""


def planner_spec(name: str) -> PlannerSpec:
    """The spec of planner `name`; ValueError naming the known planners for any other name."""
    try:
        return PLANNERS[name]
    except KeyError:
        raise ValueError(f"unknown planner {name!r}: expected one of {', '.join(PLANNERS)}") from None


def make_planner(name: str, request: PlannerRequest) -> Any:
    """Planner `name` built from `request` (ValueError for an unknown name)."""
    return planner_spec(name).make(request)
