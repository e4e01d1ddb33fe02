"""The executors by name (`EXECUTORS`), each with its factory and default gripper, for the evaluation harness, its
workers, the viewer and the command line: "physical" (CPU MuJoCo pick-and-place with a floating gripper,
`physical.PhysicalExecutor`), "kinematic" (by geometry alone, `episode.kinematic_executor`) and "robosuite" (the
UR5e of robosuite's LateralShelf environment with its gripper, `arm.ArmExecutor`).

Light to import (no JAX, MuJoCo or robosuite): the harness reads the names before anything runs; a factory loads
its executor's modules when it is called.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

if TYPE_CHECKING:
    from gp3jax.types import SceneSpec


@dataclass(frozen=True)
class ExecutorSpec:
    """One executor name: make(scene, gripper, seed) -> the executor of one episode (`episode.Executor`);
    gripper: the gripper it carries by default, None for one that simulates none (the run's gripper setting
    is then not read)."""

    make: Callable[[SceneSpec, str | None, int], Any]
    gripper: str | None


def _physical(scene: SceneSpec, gripper: str | None, seed: int) -> Any:
    # MuJoCo loads only when an episode runs: the harness imports this module for the names alone.
    from gp3jax.execution.physical import PhysicalExecutor

    return PhysicalExecutor(scene, gripper=gripper or EXECUTORS["physical"].gripper)


def _kinematic(scene: SceneSpec, gripper: str | None, seed: int) -> Any:
    # The episode's modules load only when an episode runs: the harness imports this module for the names alone.
    from gp3jax.evaluation.episode import kinematic_executor

    return kinematic_executor


def _robosuite(scene: SceneSpec, gripper: str | None, seed: int) -> Any:
    # robosuite loads only for the arm's runs.
    from gp3jax.execution.arm import ArmExecutor

    return ArmExecutor(scene, gripper=gripper or EXECUTORS["robosuite"].gripper, seed=seed)


EXECUTORS: dict[str, ExecutorSpec] = {
    "physical": ExecutorSpec(make=_physical, gripper="box"),
    "kinematic": ExecutorSpec(make=_kinematic, gripper=None),
    "robosuite": ExecutorSpec(make=_robosuite, gripper="robotiq"),
}
"""Executor name -> its `ExecutorSpec`."""


def executor_spec(name: str) -> ExecutorSpec:
    """The spec of executor `name`; ValueError naming the known executors for any other name."""
    try:
        return EXECUTORS[name]
    except KeyError:
        raise ValueError(f"unknown executor {name!r}: expected one of {', '.join(EXECUTORS)}") from None


def make_executor(name: str, scene: SceneSpec, gripper: str | None = None, seed: int = 0) -> Any:
    """Executor `name` for one episode of `scene`, carrying `gripper` (None: its default) with robosuite's
    `seed` (ValueError for an unknown name)."""
    return executor_spec(name).make(scene, gripper, seed)
