"""Scenario samplers: random shelf scenes of the paper's three scenarios (VI-A), reproducible from a seed.

Scenario 1: cylinders and square pillars, graspable from any direction.
Scenario 2: scenario 1 plus rectangular cylinders with one side wider than the gripper opening (graspable only
            across their short side).
Scenario 3: scenario 2 plus one large object that cannot be grasped at all (unseen in training).
Scenario 4: household objects, robosuite's six meshes (`gp3jax.world.meshes`) at random scales and yaw: two or
            three cereal boxes (wider than the gripper opening across their broad side, like scenario 2's
            rectangular cylinders), the rest milk cartons, cans, bottles, loaves of bread and lemons; the target is
            an object that fits between the fingers from every direction, occluded as in scenario 2.

Every scene has its target partly visible from the front viewpoint and not graspable at the start: from no
viewpoint is the straight approach to it free of other objects and the shelf walls.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Sequence

import numpy as np

from gp3jax.types import MESH_NAMES, MESH_SCALES, OBJECT_KINDS, ObjectSpec, SceneSpec, ShelfSpec
from gp3jax.world import oracle
from gp3jax.world.geometry import (PAPER_ANGLES, REAL_ANGLES, ROBOTIQ_2F85, GripperSpec, footprint, footprint_vertices,
                                   polygon_area, polygon_diameter, separation, viewpoint_xy, wall_polygons)
from gp3jax.world.meshes import mesh_object

SCENARIOS = (1, 2, 3)
"""The paper's scenarios, those the planners are trained and evaluated on."""
MESH_SCENARIO = 4
"""The scenario of household mesh objects (no trained networks or Table I for it yet)."""
ALL_SCENARIOS = SCENARIOS + (MESH_SCENARIO,)
"""Every scenario `sample` makes."""
TARGET_KINDS = ("cylinder", "square")
"""Prism kinds that may be the target: graspable from any direction."""
SCENE_KINDS = OBJECT_KINDS[:4] + MESH_NAMES
"""What `sample(kinds=...)` takes: a prism kind, or a mesh's name for a mesh object of that mesh."""


@dataclass(frozen=True)
class SizeRanges:
    """Uniform ranges (metres) of the random object dimensions."""

    cylinder_radius: tuple[float, float] = (0.025, 0.036)
    square_side: tuple[float, float] = (0.040, 0.055)
    rect_short: tuple[float, float] = (0.040, 0.060)
    rect_long: tuple[float, float] = (0.095, 0.120)
    large_side: tuple[float, float] = (0.110, 0.150)
    large_radius: tuple[float, float] = (0.055, 0.070)
    height: tuple[float, float] = (0.12, 0.22)
    large_height: tuple[float, float] = (0.18, 0.25)


SIZES = SizeRanges()
RECT_YAW = np.deg2rad(55.0)


def default_kinds(scenario: int, num_objects: int, rng: np.random.Generator) -> list[str]:
    """The object kinds of a scenario: index 0.. in placement order (largest first)."""
    if scenario not in ALL_SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}: expected one of {ALL_SCENARIOS}")
    kinds: list[str] = []
    if scenario == MESH_SCENARIO:
        kinds = ["cereal"] * int(rng.integers(2, 4))
        if len(kinds) > num_objects:
            raise ValueError(f"scenario 4 needs at least {len(kinds)} objects, got num_objects={num_objects}")
        others = [m for m in MESH_NAMES if m != "cereal"]
        return kinds + [str(k) for k in rng.choice(others, size=num_objects - len(kinds))]
    if scenario == 3:
        kinds.append("large")
    if scenario >= 2:
        kinds += ["rect"] * int(rng.integers(3, 5))
    if len(kinds) > num_objects:
        raise ValueError(f"scenario {scenario} needs at least {len(kinds)} objects, got num_objects={num_objects}")
    kinds += [str(k) for k in rng.choice(["cylinder", "square"], size=num_objects - len(kinds))]
    return kinds


def random_object(kind: str, rng: np.random.Generator, sizes: SizeRanges = SIZES) -> ObjectSpec:
    """An object of `kind` (a prism kind, or a mesh name: SCENE_KINDS) with random dimensions and yaw, placed at
    the origin. A mesh object's scale is uniform in MESH_SCALES of its mesh, its yaw uniform in [-pi, pi)."""
    yaw = float(rng.uniform(-np.pi, np.pi))
    if kind in MESH_NAMES:
        return mesh_object(kind, float(rng.uniform(*MESH_SCALES[kind])), yaw=yaw)
    h = float(rng.uniform(*sizes.height))
    if kind == "cylinder":
        r = float(rng.uniform(*sizes.cylinder_radius))
        return ObjectSpec(kind, 0.0, 0.0, yaw, (r, r), h, round=True)
    if kind == "square":
        s = float(rng.uniform(*sizes.square_side))
        return ObjectSpec(kind, 0.0, 0.0, yaw, (s, s), h)
    if kind == "rect":
        # Long side (local y) within RECT_YAW of the depth axis: graspable from some of the front viewpoints,
        # or, past about 40 degrees, from none.
        yaw = float(rng.uniform(-RECT_YAW, RECT_YAW))
        return ObjectSpec(kind, 0.0, 0.0, yaw, (float(rng.uniform(*sizes.rect_short)),
                                               float(rng.uniform(*sizes.rect_long))), h)
    if kind == "large":
        h = float(rng.uniform(*sizes.large_height))
        if rng.random() < 0.5:
            r = float(rng.uniform(*sizes.large_radius))
            return ObjectSpec(kind, 0.0, 0.0, yaw, (r, r), h, round=True)
        return ObjectSpec(kind, 0.0, 0.0, yaw, (float(rng.uniform(*sizes.large_side)),
                                               float(rng.uniform(*sizes.large_side))), h)
    raise ValueError(f"unknown object kind {kind!r}: expected one of {SCENE_KINDS}")


MAX_FILL = 0.5
"""Random sequential placement jams well before the floor is covered: scenes whose objects, each grown by half
the minimum gap, would cover more than this fraction of the floor are refused at once."""


def footprint_area(obj: ObjectSpec, gap: float = 0.0) -> float:
    """Area (m^2) of the footprint grown by gap / 2 on every side."""
    if obj.is_mesh:
        poly = footprint(obj)
        perimeter = float(np.linalg.norm(np.roll(poly, -1, 0) - poly, axis=-1).sum())
        return polygon_area(poly) + perimeter * gap / 2 + np.pi * (gap / 2) ** 2
    if obj.round:
        return float(np.pi * (obj.size[0] + gap / 2) ** 2)
    return float((obj.size[0] + gap) * (obj.size[1] + gap))


def visible_fraction(
    objects: Sequence[ObjectSpec], j: int, eye_xy: np.ndarray, sides: int = 20, samples: int = 24
) -> float:
    """Fraction of the camera-facing outline of object j seen from `eye_xy` in the top view.

    Lines of sight are blocked by any other footprint (a lower bound on what the raised 3-D camera sees)."""
    poly = footprint(objects[j], sides)
    centre = np.array([objects[j].x, objects[j].y])
    t = np.linspace(0, 1, samples, endpoint=False)
    nxt = np.roll(poly, -1, 0)
    pts = (poly[:, None] * (1 - t[None, :, None]) + nxt[:, None] * t[None, :, None]).reshape(-1, 2)
    facing = (pts - centre) @ (eye_xy - centre) > 0
    pts = pts[facing]
    if len(pts) == 0:
        return 0.0
    v = footprint_vertices(objects, sides)
    others = np.stack([footprint(o, sides, pad_to=v) for k, o in enumerate(objects) if k != j])
    # Pull each sample point slightly toward the eye so that j's own outline does not block it.
    pull = pts + 1e-4 * (eye_xy - pts) / np.linalg.norm(eye_xy - pts, axis=-1, keepdims=True)
    segs = np.stack([np.broadcast_to(eye_xy, pull.shape), pull, pull, np.broadcast_to(eye_xy, pull.shape)], 1)
    blocked = (separation(segs[:, None], others[None]) <= 0.0).any(-1)
    return float(np.mean(~blocked))


def _place(
    protos: list[ObjectSpec], shelf: ShelfSpec, rng: np.random.Generator, min_gap: float, sides: int, tries: int
) -> list[ObjectSpec] | None:
    """Rejection-sample positions for the objects in order; None when one cannot be placed."""
    placed: list[ObjectSpec] = []
    polys: list[np.ndarray] = []
    v = footprint_vertices(protos, sides)
    walls = wall_polygons(shelf)
    for proto in protos:
        for _ in range(tries):
            cand = replace(proto, x=float(rng.uniform(-shelf.width / 2, shelf.width / 2)),
                           y=float(rng.uniform(0.0, shelf.depth)))
            poly = footprint(cand, sides, pad_to=v)
            inside = (poly[:, 0].min() >= -shelf.width / 2 + min_gap and poly[:, 0].max() <= shelf.width / 2 - min_gap
                      and poly[:, 1].min() >= min_gap and poly[:, 1].max() <= shelf.depth - min_gap)
            if not inside or (separation(poly[None], walls) < min_gap).any():
                continue
            if polys and (separation(poly[None], np.stack(polys)) < min_gap).any():
                continue
            placed.append(cand)
            polys.append(poly)
            break
        else:
            return None
    return placed


def target_candidate(obj: ObjectSpec, gripper: GripperSpec = ROBOTIQ_2F85, sides: int = 20) -> bool:
    """Whether an object may be a scene's target: a cylinder or square pillar, or a mesh object that fits between
    the fingers from every direction."""
    if obj.is_mesh:
        return polygon_diameter(footprint(obj, sides)) <= gripper.opening - gripper.grip_margin
    return obj.kind in TARGET_KINDS


def sample(scenario: int, seed: int, **overrides: Any) -> SceneSpec:
    """A random scene of `scenario` (1, 2, 3 or 4), the same for the same seed and overrides.

    Overrides:
      shelf:        ShelfSpec, or width / depth / height (metres) to change the paper's 60 x 35 cm shelf.
      num_objects:  object count (default 12).
      kinds:        explicit list of object kinds (overrides the scenario's mix), e.g. ["cylinder"] * 8, or mesh
                    names for mesh objects (SCENE_KINDS), e.g. ["milk", "can", "cereal"].
      angles:       viewpoint angles (degrees) for the "not graspable at the start" check (default paper's 7).
      min_gap:      minimum distance between objects and to the walls (default 0.01 m).
      min_visible:  minimum visible fraction of the target's outline from the front (default 0.25).
      sizes:        SizeRanges.
      sides:        polygon sides of round objects (default 20).
      max_attempts: layouts to try before giving up (default 200).
      max_plan:     the target must be retrievable (by the geometric oracle) after at most this many
                    relocations (default 6; 0 accepts unsolvable scenes).

    Raises ValueError for an unknown scenario or override, a negative seed, or when no valid scene can be made.
    """
    if scenario not in ALL_SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}: expected one of {ALL_SCENARIOS}")
    if int(seed) != seed or seed < 0:
        raise ValueError(f"a scene seed must be a non-negative integer, got {seed!r}")
    known = {"shelf", "width", "depth", "height", "num_objects", "kinds", "angles", "min_gap", "min_visible",
             "sizes", "sides", "max_attempts", "max_plan", "gripper"}
    unknown = set(overrides) - known
    if unknown:
        raise ValueError(f"unknown scene overrides {sorted(unknown)}: expected some of {sorted(known)}")
    shelf = overrides.get("shelf", ShelfSpec())
    shelf = replace(shelf, **{k: float(overrides[k]) for k in ("width", "depth", "height") if k in overrides})
    if min(shelf.width, shelf.depth, shelf.height) <= 0:
        raise ValueError(f"shelf dimensions must be positive, got {shelf}")
    sizes: SizeRanges = overrides.get("sizes", SIZES)
    sides = int(overrides.get("sides", 20))
    min_gap = float(overrides.get("min_gap", 0.01))
    min_visible = float(overrides.get("min_visible", 0.25))
    max_attempts = int(overrides.get("max_attempts", 200))
    max_plan = int(overrides.get("max_plan", 6))
    gripper: GripperSpec = overrides.get("gripper", ROBOTIQ_2F85)
    angles = tuple(overrides.get("angles", PAPER_ANGLES))
    rng = np.random.default_rng([int(scenario), int(seed)])

    if "kinds" in overrides:
        kinds = [str(k) for k in overrides["kinds"]]
        bad = [k for k in kinds if k not in SCENE_KINDS]
        if bad:
            raise ValueError(f"unknown object kinds {bad}: expected some of {SCENE_KINDS}")
        if "num_objects" in overrides and int(overrides["num_objects"]) != len(kinds):
            raise ValueError(f"num_objects={overrides['num_objects']} but {len(kinds)} kinds were given")
    else:
        num_objects = int(overrides.get("num_objects", 12))
        if num_objects < 2:
            raise ValueError(f"a scene needs at least 2 objects (a target and a blocker), got {num_objects}")
        kinds = default_kinds(scenario, num_objects, rng)
    if not any(k in TARGET_KINDS or k in MESH_NAMES for k in kinds):
        raise ValueError("a scene needs at least one cylinder or square pillar (or a mesh object) to serve as the "
                         "target")

    front = viewpoint_xy(shelf, [0.0])[0]
    for attempt in range(max_attempts):
        protos = [random_object(k, rng, sizes) for k in kinds]
        area = sum(footprint_area(o, min_gap) for o in protos)
        if attempt == 0 and area > MAX_FILL * shelf.width * shelf.depth:
            raise ValueError(
                f"{len(kinds)} objects cover {area:.3f} m^2 with their gaps, more than fits on a "
                f"{shelf.width:.2f} x {shelf.depth:.2f} m shelf ({MAX_FILL * shelf.width * shelf.depth:.3f} m^2 "
                "at most)"
            )
        # Large objects first: they are the hardest to fit.
        order = np.argsort([-footprint_area(o) for o in protos], kind="stable")
        placed = _place([protos[i] for i in order], shelf, rng, min_gap, sides, tries=300)
        if placed is None:
            continue
        layout = SceneSpec(shelf=shelf, objects=tuple(placed), target=0, sides=sides)
        table = oracle.pair_table(layout, angles, gripper)
        graspable = oracle.prehensile_views(table, np.ones(len(placed), bool)).any(-1)
        candidates = [
            j for j, o in enumerate(placed)
            if target_candidate(o, gripper, sides) and not graspable[j]
            and visible_fraction(placed, j, front, sides) >= min_visible
        ]
        # The hardest retrievable candidate: the paper's targets sit deep behind several objects.
        depths = {j: (oracle.min_relocations(table, j, max_depth=max_plan)[0] if max_plan else 0) for j in candidates}
        solvable = [j for j, dep in depths.items() if dep is not None]
        if not solvable:
            continue
        deepest = max(depths[j] for j in solvable)
        target = int(rng.choice([j for j in solvable if depths[j] == deepest]))
        return SceneSpec(shelf=shelf, objects=tuple(placed), target=target, scenario=scenario, seed=int(seed),
                         sides=sides, meta={"attempts": attempt + 1, "angles": list(angles),
                                            "min_relocations": deepest})
    raise ValueError(
        f"could not sample a valid scene for scenario {scenario}, seed {seed} with {len(kinds)} objects on a "
        f"{shelf.width:.2f} x {shelf.depth:.2f} m shelf in {max_attempts} attempts (too many objects to place, "
        "or no occluded, visible and retrievable target)"
    )


def mirror(spec: SceneSpec) -> SceneSpec:
    """`spec` reflected across the shelf's centre plane x = 0 (every object's x and footprint mirrored).

    The shelf, the paper's viewpoint sets and the gripper are symmetric about that plane, so the mirrored scene
    seen and approached from viewpoint angle -a is the original seen and approached from a, with camera x
    negated: the exact relation that mirror augmentation of network states relies on. Mirroring twice gives the
    scene back (up to yaw wrapping). A mesh has no mirror image among the meshes: ValueError for mesh objects."""
    if any(o.is_mesh for o in spec.objects):
        raise ValueError("mirror: a scene of mesh objects cannot be mirrored (a mesh's mirror image is not a mesh)")

    def reflect(o: ObjectSpec) -> ObjectSpec:
        # A regular polygon's vertices sit at yaw + 2 pi k / sides: pi - yaw reflects them for any side count.
        # A rectangle is symmetric under a half turn, so -yaw reflects it and stays in the sampler's yaw range.
        yaw = float(np.angle(np.exp(1j * (np.pi - o.yaw)))) if o.round else -o.yaw
        return replace(o, x=-o.x, yaw=yaw)

    return replace(spec, objects=tuple(reflect(o) for o in spec.objects), meta={**spec.meta, "mirrored": True})


def real_setting(scenario: int = 2, seed: int = 0, **overrides: Any) -> SceneSpec:
    """The paper's real-robot set-up (Table II): a 40 x 28 cm shelf, 8 objects, five viewpoints -20..+20 deg."""
    overrides.setdefault("shelf", ShelfSpec(width=0.40, depth=0.28, height=0.30))
    overrides.setdefault("num_objects", 8)
    overrides.setdefault("angles", REAL_ANGLES)
    return sample(scenario, seed, **overrides)
