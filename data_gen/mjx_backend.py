"""The approach rollouts of `rollout` batched with MJX: thousands of (scene, j, k) rollouts from many scenes
stepped at once.

Scenes are grouped by structure (`mjx_structure`): one compiled MJX step per structure, with per-world Model
leaves for sizes and poses, so one batch holds rollouts of many scenes. Each world is simulated in canonical
object order (boxes first) and its results mapped back to the scene's slots. The motion is
`rollout.plan_approach`, the labels `rollout.labels_from_outcome`, the settled start state CPU MuJoCo's on the
same rollout world: both backends label the same way.

Shapes are kept few so that compilations stay few: trajectories are padded to `max_steps` (stepping runs a
loop to the longest trajectory of the batch and stops each world at its own end), batches to a power of two
up to `batch_size` (the padding repeats the last rollout). Compiled steps are cached per (structure, batch
width) for the life of the process.

`impl="warp"` selects MJX's Warp implementation; it needs the `warp` and `mujoco_warp` packages and raises
RuntimeError here when they are missing.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from data_gen import samples
from data_gen.mjx_structure import (UNSUPPORTED, WorldLeaves, build_mjx_rollout_model, canonical_scene,
                                    check_mjx_geoms, structure_key)
from data_gen.rollout import (ApproachPlan, CpuRollouts, RolloutResult, held_at_end, labels_from_outcome,
                              plan_approach, solo_park, tilt_of)
from data_gen.samples import SceneConfig
from gp3jax import sensing
from gp3jax.types import SceneSpec

__all__ = ["MjxRollouts", "scene_records", "build_mjx_rollout_model", "check_mjx_geoms", "UNSUPPORTED"]
IMPLS = ("jax", "warp")
MAX_STEPS = 1024
"""Trajectory capacity (steps); the longest 12-object rollout plans take about 700. Longer plans grow it."""
MIN_WIDTH = 8


def _load_impl(impl: str) -> None:
    if impl not in IMPLS:
        raise ValueError(f"unknown MJX implementation {impl!r}: expected one of {IMPLS}")
    if impl == "warp":
        import importlib.util

        missing = [m for m in ("warp", "mujoco_warp") if importlib.util.find_spec(m) is None]
        if missing:
            raise RuntimeError(f"MJX impl 'warp' needs the packages {missing}, which are not installed: "
                               "install warp-lang and mujoco-warp, or use impl='jax'")


