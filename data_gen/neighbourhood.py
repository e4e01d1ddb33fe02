"""Which objects an approach rollout has to simulate, and when what it simulated is enough.

A rollout of (j, k) in a 12-object shelf moves a few objects: j, the ones in the gripper's corridor, and the ones
those push. The others stand still, yet a full-world step pays for all of them (every object-object pair is
collided every step, and the constraint solver's matrices grow with every free body). A *neighbourhood* rollout
simulates only

  core:       j and every object whose footprint comes within `corridor_margin` of the approach corridor
              (`geometry.approach_corridor`, the oracle's; the margin covers the box gripper's soft weld giving
              way sideways when it pushes);
  neighbours: every object within `contact_margin` of the set so far, `hops` times over,

from the full world's settled poses, and leaves the rest out (about a third of the objects stay, measured on
generated scenes). What the labels need from the left-out objects (`rollout.labels_from_outcome`):

  clean approach (the gripper touched no object but j): whether each object was disturbed, so the rollout must
      not have reached a left-out one: `escaped` checks that afterwards (the region each moved object swept,
      the convex hull of its footprints at start and end, against every left-out footprint), and a rollout that
      escaped is run again in the full world;
  colliding approach: only which objects the gripper touched, and a left-out object is out of its reach unless
      a pushed object drives it into the corridor. Pushes there are violent (objects slide 10-40 cm and topple),
      so an escape test would send most of them back to the full world; they are kept instead.

So a neighbourhood rollout is an approximation where a colliding approach's pushes would have met a left-out
object. `benchmarks/neighbourhood_check.py` measures what it changes against full worlds on CPU MuJoCo.

Top-view geometry (metres), numpy; footprints as `geometry.footprints` makes them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from data_gen.fields import parse_fields
from gp3jax.world.geometry import (PAPER_ANGLES, ROBOTIQ_2F85, VIEW_RADIUS, GripperSpec, approach_corridor,
                                   corridor_half_width, footprint, footprints, grip_width, separation, viewpoint_xy)
from gp3jax.types import SceneSpec

OUTCOME_PER_OBJECT = ("touched_gripper", "touched_target", "displacement")
"""Per-object outcome fields that are zero (False) for an object a rollout left out."""

MOVE_EPS = 0.002
"""m: an object that moved less than this in the top view (and did not tilt) pushed nothing new."""
TILT_EPS = np.deg2rad(3.0)
"""rad: an object that tilted more than this may lean on anything within its height: the check widens it."""


@dataclass(frozen=True)
class Neighbourhood:
    """What a neighbourhood rollout simulates (module docstring). Metres.

    corridor_margin: objects this close to the approach corridor are in the core;
    contact_margin:  objects this close to a simulated one are simulated too, `hops` times over;
    clearance:       a moved object that comes this close to a left-out one sends the rollout to the full world;
    bin:             box and round counts of a neighbourhood world are padded to multiples of this (with parked
                     stand-ins, `mjx_structure.padded_scene`): fewer compiled structures, more bodies stepped.
    """

    corridor_margin: float = 0.03
    contact_margin: float = 0.02
    hops: int = 1
    clearance: float = 0.003
    bin: int = 2

    def __post_init__(self) -> None:
        for name in ("corridor_margin", "contact_margin", "clearance"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise ValueError(f"Neighbourhood.{name} must be a finite distance >= 0 (m), got {value!r}")
        if not isinstance(self.hops, int) or self.hops < 0:
            raise ValueError(f"Neighbourhood.hops must be an integer >= 0, got {self.hops!r}")
        if not isinstance(self.bin, int) or self.bin < 1:
            raise ValueError(f"Neighbourhood.bin must be an integer >= 1, got {self.bin!r}")

    @staticmethod
    def parse(text: str) -> "Neighbourhood":
        """From comma-separated fields, 'corridor_margin=0.04,hops=2' ('' or 'default': the defaults)."""
        return Neighbourhood(**parse_fields(text, Neighbourhood, "neighbourhood",
                                            ("corridor_margin", "contact_margin", "clearance")))

    def describe(self) -> str:
        """The fields that differ from the default ('default' when none does): `parse`'s inverse."""
        default = Neighbourhood()
        diff = [f"{f.name}={getattr(self, f.name)}" for f in dataclasses.fields(self)
                if getattr(self, f.name) != getattr(default, f.name)]
        return ",".join(diff) if diff else "default"


def object_gaps(scene: SceneSpec) -> np.ndarray:
    """[N, N] (m): the separation of every two objects' footprints (negative where they overlap)."""
    polys = footprints(scene.objects, scene.sides)
    return separation(polys[:, None], polys[None, :])


def simulated_objects(scene: SceneSpec, j: int, k: int, hood: Neighbourhood = Neighbourhood(),
                      angles: Sequence[float] = PAPER_ANGLES, radius: float = VIEW_RADIUS,
                      gripper: GripperSpec = ROBOTIQ_2F85, gaps: np.ndarray | None = None) -> np.ndarray:
    """[N] bool: the objects a rollout of (j, k) simulates (module docstring), from the scene's footprints.
    gaps: the scene's `object_gaps`, when made already (most of the cost, the same for every (j, k))."""
    n = scene.num_objects
    if not 0 <= j < n:
        raise ValueError(f"object {j} is not a slot of a {n}-object scene")
    if not 0 <= k < len(angles):
        raise ValueError(f"viewpoint {k} is not one of the {len(angles)} viewpoints")
    polys = footprints(scene.objects, scene.sides)  # [N, V, 2]
    centre = np.array([scene.objects[j].x, scene.objects[j].y])
    view = viewpoint_xy(scene.shelf, [angles[k]], radius)[0]
    width = grip_width(polys[j], centre - view)
    cor = approach_corridor(view, centre, corridor_half_width(width, gripper), gripper)
    keep = separation(cor[None], polys) < hood.corridor_margin
    keep[j] = True
    if hood.hops:
        gaps = object_gaps(scene) if gaps is None else gaps
        for _ in range(hood.hops):
            keep = keep | (gaps[keep] < hood.contact_margin).any(axis=0)
    return keep


def _turn(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """z of the cross product (a - o) x (b - o): > 0 when o -> a -> b turns counter-clockwise."""
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def _hull(points: np.ndarray) -> np.ndarray:
    """Convex hull [H, 2] (counter-clockwise, monotone chain) of points [P, 2]."""
    pts = np.unique(np.round(points, 9), axis=0)
    if len(pts) < 3:
        return np.concatenate([pts, pts[-1:].repeat(3 - len(pts), 0)]) if len(pts) else np.zeros((3, 2))

    def half(seq: np.ndarray) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        for p in seq:
            while len(out) >= 2 and _turn(out[-2], out[-1], p) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


def _yaw(xquat: np.ndarray) -> float:
    """Heading (rad) of a body's x axis in the top view, from its quaternion (w, x, y, z)."""
    w, x, y, z = xquat
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def escaped(scene: SceneSpec, simulated: np.ndarray, start_xy: np.ndarray, start_xquat: np.ndarray,
            end_xy: np.ndarray, end_xquat: np.ndarray, tilt: np.ndarray,
            clearance: float = Neighbourhood().clearance) -> bool:
    """Whether a neighbourhood rollout may have reached an object it left out (module docstring).

    simulated [N] bool (`simulated_objects`); start_xy / end_xy [N, 2] (m) the objects' top-view centres at the
    start (settled) and the end, start_xquat / end_xquat [N, 4] their orientations (w, x, y, z); tilt [N] (rad)
    at the end. Only the simulated objects' rows are read. Footprints are the scene's, turned by the change of
    heading and moved to the centres."""
    out = ~np.asarray(simulated, bool)
    if not out.any():
        return False
    left = footprints([scene.objects[i] for i in np.flatnonzero(out)], scene.sides)  # [L, V, 2]
    for a in np.flatnonzero(simulated):
        obj = scene.objects[a]
        moved = np.linalg.norm(end_xy[a] - start_xy[a])
        if moved < MOVE_EPS and tilt[a] < TILT_EPS:
            continue
        start = footprint(dataclasses.replace(obj, x=float(start_xy[a, 0]), y=float(start_xy[a, 1])), scene.sides)
        turn = _yaw(end_xquat[a]) - _yaw(start_xquat[a])
        end = footprint(dataclasses.replace(obj, x=float(end_xy[a, 0]), y=float(end_xy[a, 1]), yaw=obj.yaw + turn),
                        scene.sides)
        swept = _hull(np.concatenate([start, end]))
        gap = separation(swept[None], left)
        # Closer than the clearance, and closer than it started: an object already touching a left-out one and
        # sliding along it does not count, one that moved into it does. A tilted object leans over by up to its
        # height, in any direction.
        pushed = (gap < clearance) & (gap < separation(start[None], left) - MOVE_EPS / 2)
        leaned = tilt[a] >= TILT_EPS and (gap < clearance + obj.height * np.sin(min(float(tilt[a]), np.pi / 2))).any()
        if pushed.any() or leaned:
            return True
    return False


def widen(scene: SceneSpec, target: int, start_xy: np.ndarray, start_xquat: np.ndarray, start_tilt: np.ndarray,
          members: np.ndarray, slots: np.ndarray, outcome: dict, clearance: float = Neighbourhood().clearance
          ) -> dict | None:
    """A neighbourhood world's rollout outcome in its full world's N slots, or None when the approach was clean
    and may have reached a left-out object (`escaped`): then only the full world can tell (module docstring).

    scene, start_xy [N, 2], start_xquat [N, 4], start_tilt [N]: the full world's objects at their settled start;
    target: j's slot there; members [S]: the full world's slots simulated, at the neighbourhood world's slots
    [S]; outcome: that world's (`CpuRollouts.simulate`'s fields, end poses included). Left-out objects are
    untouched and stay where they started."""
    n = scene.num_objects
    members, slots = np.asarray(members), np.asarray(slots)
    simulated = np.zeros(n, bool)
    simulated[members] = True
    end_xy, end_xquat, tilt = start_xy.copy(), start_xquat.copy(), start_tilt.copy()
    end_xy[members] = outcome["end_xy"][slots]
    end_xquat[members] = outcome["end_xquat"][slots]
    tilt[members] = outcome["tilt"][slots]
    collided = bool(np.asarray(outcome["touched_gripper"])[slots][members != target].any())
    if not collided and escaped(scene, simulated, start_xy, start_xquat, end_xy, end_xquat, tilt, clearance):
        return None
    wide = dict(held=outcome["held"], hit_shelf=outcome["hit_shelf"], tilt=tilt, end_xy=end_xy, end_xquat=end_xquat)
    for name in OUTCOME_PER_OBJECT:
        values = np.asarray(outcome[name])
        wide[name] = np.zeros(n, values.dtype)
        wide[name][members] = values[slots]
    return wide
