"""robosuite's Robotiq 2F-85, measured from its MuJoCo model: the finger joint targets of a wanted opening, the
preshape an object needs, and the top-view footprint the open gripper really sweeps.

Everything is computed on the gripper alone (`model.gripper_spec`, its root `robotiq_85_adapter_link` at the
origin) with `mujoco.mj_forward`, in the gripper base frame: z from the wrist toward the finger tips (the approach
direction), y the closing axis, x completes the frame (down when the approach is horizontal). The top view of a
horizontal approach is the (y, z) plane.

The real 2F-85 is a pair of parallelogram linkages driven by one motor: per side the inner knuckle turns with the
outer knuckle and the inner finger turns back by the same angle, so the pads stay parallel (`LINKAGE`). robosuite
couples those joints only by soft tendons, under which the passive joints wander; `couple_linkage` replaces the
tendons by the linkage's joint equalities. A posture is then fixed by the driver angle q (rad, 0 fully open ..
0.8 closed), applied to both drivers `finger_joint` (left) and `right_outer_knuckle_joint` (right).

Units: metres and radians throughout.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import mujoco
import numpy as np

from gp3jax.world import model as world_mod
from gp3jax.world.geometry import ROBOTIQ_2F85, GripperSpec

DRIVERS = ("finger_joint", "right_outer_knuckle_joint")
"""The two actuated joints (left, right); robosuite's position actuators `finger_1`, `finger_2` drive them."""
LINKAGE = {
    "left_inner_knuckle_joint": ("finger_joint", 1.0),
    "left_inner_finger_joint": ("finger_joint", -1.0),
    "right_inner_knuckle_joint": ("right_outer_knuckle_joint", 1.0),
    "right_inner_finger_joint": ("right_outer_knuckle_joint", -1.0),
}
"""Passive joint -> (driver, coefficient): passive angle = coefficient * driver angle (the parallelogram)."""
DRIVER_RANGE = (0.0, 0.8)
"""rad: the drivers' joint and actuator range in robosuite's XML (0 fully open)."""
PADS = ("left_fingerpad_collision", "right_fingerpad_collision")
PRESHAPE_MARGIN = ROBOTIQ_2F85.preshape
"""m: the pads open this much wider than the object (the oracle's preshape)."""


LINKAGE_SOLREF = (0.004, 1.0)
"""Time constant (s) and damping ratio of the linkage's joint equalities: stiff enough (at a 2 ms step) that the
pads stay parallel while they squeeze an object."""


def out_of_collisions(geom_name: str) -> bool:
    """Whether a 2F-85 collision geom is left out of collisions: the inner knuckles. robosuite couples them by a
    soft tendon only, so at full opening they hang straight into the gap between the fingers (up to the pads'
    depth); on the real 2F-85 they are linkage bars inside the fingers' envelope."""
    return geom_name.endswith("inner_knuckle_collision")


def couple_linkage(spec: mujoco.MjSpec, prefix: str = "") -> None:
    """Make the 2F-85 in `spec` move as its linkage: drop robosuite's coupling tendons and add a joint equality
    per passive joint (`LINKAGE`, `LINKAGE_SOLREF`). prefix: the name prefix the gripper was attached with (e.g.
    "gripper/")."""
    for tendon in list(spec.tendons):
        if tendon.name in (f"{prefix}finger1_12_cpl", f"{prefix}finger2_12_cpl"):
            spec.delete(tendon)
    for passive, (driver, coef) in LINKAGE.items():
        eq = spec.add_equality(name=f"{prefix}{passive}_linkage", type=mujoco.mjtEq.mjEQ_JOINT,
                               objtype=mujoco.mjtObj.mjOBJ_JOINT, name1=f"{prefix}{passive}",
                               name2=f"{prefix}{driver}")
        eq.data = np.array([0.0, coef, 0, 0, 0, 0, 0, 0, 0, 0, 0], float)
        eq.solref = list(LINKAGE_SOLREF)


def linkage_posture(angle: float) -> dict[str, float]:
    """Joint name -> angle (rad) of all six finger joints at driver angle `angle` (rad, within DRIVER_RANGE)."""
    angle = float(angle)
    if not np.isfinite(angle) or not DRIVER_RANGE[0] - 1e-9 <= angle <= DRIVER_RANGE[1] + 1e-9:
        raise ValueError(f"driver angle {angle} rad is outside the 2F-85's range {DRIVER_RANGE}")
    posture = {d: angle for d in DRIVERS}
    posture.update({p: coef * angle for p, (_, coef) in LINKAGE.items()})
    return posture


@dataclass
class Gripper2F85:
    """The 2F-85 alone, compiled, base frame = world frame. collision_geoms: ids of the geoms that collide
    (contype or conaffinity set in robosuite's XML), inner knuckles included; pads: the two pad geoms."""

    model: mujoco.MjModel
    data: mujoco.MjData
    joint_qpos: dict[str, int]
    collision_geoms: np.ndarray
    pads: np.ndarray

    def pose(self, angle: float) -> None:
        """Put the fingers at driver angle `angle` (rad) by the linkage and run mj_forward."""
        for name, q in linkage_posture(angle).items():
            self.data.qpos[self.joint_qpos[name]] = q
        mujoco.mj_forward(self.model, self.data)

    def pad_opening(self) -> float:
        """Distance (m) between the pads' inner faces across the closing axis, in the current posture."""
        y = self.data.geom_xpos[self.pads, 1]
        half = self.model.geom_size[self.pads, 1]  # pad half-thickness along its own y, parallel to the base's
        return float(abs(y[0] - y[1]) - half.sum())

    def pad_depth(self) -> float:
        """Depth (m) along the approach of the pads' midpoint, the grasp point, in the current posture."""
        return float(self.data.geom_xpos[self.pads, 2].mean())

    def collision_vertices(self) -> np.ndarray:
        """Vertices [V, 3] (base frame) of every collision geom in the current posture: mesh vertices and box
        corners. The convex hulls MuJoCo collides lie inside their vertices' hull."""
        m, d = self.model, self.data
        out = []
        for g in self.collision_geoms:
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
                mesh = m.geom_dataid[g]
                local = m.mesh_vert[m.mesh_vertadr[mesh]:m.mesh_vertadr[mesh] + m.mesh_vertnum[mesh]]
            elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
                local = np.stack(np.meshgrid([-1, 1], [-1, 1], [-1, 1]), -1).reshape(-1, 3) * m.geom_size[g]
            else:
                raise NotImplementedError(f"collision geom {m.geom(g).name} of type {m.geom_type[g]}")
            out.append(d.geom_xpos[g] + local @ d.geom_xmat[g].reshape(3, 3).T)
        return np.concatenate(out)


@functools.lru_cache(maxsize=1)
def load() -> Gripper2F85:
    """The 2F-85 alone (robosuite's XML, `couple_linkage`d, no gravity), at rest fully open. Cached per process."""
    spec = world_mod.gripper_spec()
    spec.option.gravity = [0, 0, 0]
    couple_linkage(spec)
    model = spec.compile()
    data = mujoco.MjData(model)
    names = DRIVERS + tuple(LINKAGE)
    joint_qpos = {n: int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)]) for n in names}
    collide = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    pads = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, p) for p in PADS])
    g = Gripper2F85(model=model, data=data, joint_qpos=joint_qpos, collision_geoms=np.flatnonzero(collide),
                    pads=pads)
    g.pose(0.0)
    return g


@dataclass(frozen=True)
class OpeningMap:
    """Pad opening (m, inner faces) against driver angle (rad), sampled with mj_forward: angles [S] increasing,
    openings [S] decreasing; pad_depths [S]: the grasp point's depth (m) along the approach at each angle."""

    angles: np.ndarray
    openings: np.ndarray
    pad_depths: np.ndarray

    @property
    def max_opening(self) -> float:
        """m: the pads fully open."""
        return float(self.openings[0])

    @property
    def min_opening(self) -> float:
        """m: the pads fully closed."""
        return float(self.openings[-1])

    def joint_target(self, opening: float) -> float:
        """Driver angle (rad) that puts the pads `opening` metres apart (linear interpolation of the samples);
        ValueError outside [min_opening, max_opening]."""
        opening = float(opening)
        if not np.isfinite(opening) or not self.min_opening <= opening <= self.max_opening:
            raise ValueError(f"a pad opening of {opening} m is outside the 2F-85's range "
                             f"[{self.min_opening:.4f}, {self.max_opening:.4f}] m")
        return float(np.interp(opening, self.openings[::-1], self.angles[::-1]))

    def joint_targets(self, opening: float) -> np.ndarray:
        """Targets [2] (rad) of the drivers (`DRIVERS`: left, right) for a pad opening (m)."""
        return np.full(len(DRIVERS), self.joint_target(opening))

    def pad_depth(self, angle: float) -> float:
        """Grasp-point depth (m) along the approach at driver angle `angle` (rad)."""
        return float(np.interp(angle, self.angles, self.pad_depths))


@functools.lru_cache(maxsize=4)
def opening_map(samples: int = 161) -> OpeningMap:
    """Sample the driver over DRIVER_RANGE at `samples` angles (cached). The opening falls monotonically over
    the range (checked)."""
    if samples < 2:
        raise ValueError(f"need at least 2 samples, got {samples}")
    g = load()
    angles = np.linspace(*DRIVER_RANGE, samples)
    openings, depths = [], []
    for a in angles:
        g.pose(a)
        openings.append(g.pad_opening())
        depths.append(g.pad_depth())
    g.pose(0.0)
    openings = np.array(openings)
    if not (np.diff(openings) < 0).all():
        raise RuntimeError("the 2F-85's pad opening does not fall monotonically with its driver angle")
    return OpeningMap(angles=angles, openings=openings, pad_depths=np.array(depths))


def fits(width: float, grip_margin: float = ROBOTIQ_2F85.grip_margin) -> bool:
    """Whether an object `width` metres wide across the fingers fits the 2F-85: width <= full opening -
    grip_margin (the oracle's test, `oracle.pair_table`)."""
    return float(width) <= opening_map().max_opening - grip_margin


def preshape_opening(width: float, margin: float = PRESHAPE_MARGIN,
                     grip_margin: float = ROBOTIQ_2F85.grip_margin) -> float:
    """Pad opening (m) to approach an object `width` metres wide across the fingers (`geometry.grip_width` at the
    approach direction): width + margin, at most the 2F-85's full opening.

    ValueError when the object does not fit: width > full opening - grip_margin (the oracle's test,
    `oracle.pair_table`), or a width or margin that is not a finite non-negative number (width > 0)."""
    width, margin = float(width), float(margin)
    if not np.isfinite(width) or width <= 0:
        raise ValueError(f"object width must be a positive number of metres, got {width}")
    if not np.isfinite(margin) or margin < 0 or not np.isfinite(grip_margin) or grip_margin < 0:
        raise ValueError(f"margins must be non-negative metres, got margin {margin}, grip_margin {grip_margin}")
    full = opening_map().max_opening
    if not fits(width, grip_margin):
        raise ValueError(f"an object {width:.4f} m wide cannot be grasped by the 2F-85: its pads open at most "
                         f"{full:.4f} m and need {grip_margin:.4f} m of clearance, so the widest graspable "
                         f"object is {full - grip_margin:.4f} m")
    return min(width + margin, full)


def preshape_targets(width: float, margin: float = PRESHAPE_MARGIN,
                     grip_margin: float = ROBOTIQ_2F85.grip_margin) -> np.ndarray:
    """Driver joint targets [2] (rad, `DRIVERS`) of the preshape around an object `width` metres wide."""
    return opening_map().joint_targets(preshape_opening(width, margin, grip_margin))


@dataclass(frozen=True)
class Footprint:
    """What the 2F-85 sweeps in the top view at one preshape (metres; angle in rad).

    opening: pad opening; angle: driver angle; grasp_depth: depth of the pads' midpoint (the grasp point) from
    the base; half_width: largest |y| of any collision geom (the corridor's half-width about the closing axis's
    centre line); reach: how far the farthest collision geom reaches past the grasp point along the approach;
    outside_pad: half_width - opening / 2, the gripper's extent outside a pad. The floating executor centres the
    object where the closing pads meet it, a few millimetres deeper than the grasp point here, so `reach` is an
    upper bound of how far the tips pass the object's centre on the approach."""

    opening: float
    angle: float
    grasp_depth: float
    half_width: float
    reach: float

    @property
    def outside_pad(self) -> float:
        return self.half_width - self.opening / 2


def footprint_at_opening(opening: float) -> Footprint:
    """The measured top-view footprint with the pads `opening` metres apart."""
    angle = opening_map().joint_target(opening)
    g = load()
    g.pose(angle)
    v = g.collision_vertices()
    fp = Footprint(opening=g.pad_opening(), angle=angle, grasp_depth=g.pad_depth(),
                   half_width=float(np.abs(v[:, 1]).max()), reach=float(v[:, 2].max() - g.pad_depth()))
    g.pose(0.0)
    return fp


def footprint(width: float, margin: float = PRESHAPE_MARGIN,
              grip_margin: float = ROBOTIQ_2F85.grip_margin) -> Footprint:
    """The measured footprint of the preshape around an object `width` metres wide (`preshape_opening`)."""
    return footprint_at_opening(preshape_opening(width, margin, grip_margin))


def footprint_spec(widths: float | np.ndarray, margin: float = PRESHAPE_MARGIN,
                   grip_margin: float = ROBOTIQ_2F85.grip_margin,
                   clearance: float = ROBOTIQ_2F85.clearance) -> GripperSpec:
    """A `GripperSpec` of the real 2F-85 for objects of the given width(s) (m, scalar or [W]): opening = its full
    pad opening, preshape = margin, and finger / overshoot the largest `outside_pad` / `reach` measured at those
    widths' preshapes, so `geometry.corridor_half_width(w, spec)` and the approach corridor cover what it sweeps
    at each of them (exactly, for a single width). Give it to `oracle.pair_table(..., gripper=spec)`; the
    default `geometry.ROBOTIQ_2F85` is unchanged."""
    widths = np.atleast_1d(np.asarray(widths, float))
    if widths.ndim != 1 or len(widths) == 0:
        raise ValueError(f"widths must be a scalar or a non-empty 1-D array, got shape {widths.shape}")
    fps = [footprint(float(w), margin, grip_margin) for w in widths]
    full = opening_map().max_opening
    # corridor_half_width = min(w + margin, full) / 2 + finger: make it at least each measured half-width.
    finger = max(fp.half_width - min(float(w) + margin, full) / 2 for fp, w in zip(fps, widths))
    order = np.argsort(widths)
    return GripperSpec(opening=full, preshape=margin, finger=float(finger),
                       overshoot=float(max(fp.reach for fp in fps)), grip_margin=grip_margin, clearance=clearance,
                       half_widths=tuple((float(widths[i]), float(fps[i].half_width)) for i in order),
                       half_height=float("inf"))  # its linkage's height is not measured: it passes over nothing


PLANNING_WIDTHS = np.round(np.arange(0.0025, 0.0801, 0.0025), 4)
"""m: the object widths `planning_spec` measures the corridor at (every 2.5 mm up to the widest the 2F-85 takes)."""


@functools.lru_cache(maxsize=None)
def planning_spec() -> GripperSpec:
    """The 2F-85 as the oracle, the planners and the data generator see it: `footprint_spec(PLANNING_WIDTHS)`,
    its corridor the measured half-width at each sampled width (`GripperSpec.half_widths`). Cached."""
    return footprint_spec(PLANNING_WIDTHS)


GRIPPER_NAMES = ("box", "robotiq")
"""box: the thin-finger box gripper of `geometry.ROBOTIQ_2F85`; robotiq: robosuite's 2F-85 as measured here."""


def gripper_spec(name: str) -> GripperSpec:
    """The top-view footprint of a gripper by name (`GRIPPER_NAMES`)."""
    if name == "box":
        return ROBOTIQ_2F85
    if name == "robotiq":
        return planning_spec()
    raise ValueError(f"unknown gripper {name!r}: expected one of {GRIPPER_NAMES}")


def main() -> None:
    """Print the opening map's range and the footprint at a few object widths and fully open."""
    om = opening_map()
    print(f"2F-85 pad opening: {om.max_opening:.4f} m fully open (driver 0 rad) .. {om.min_opening:.4f} m closed "
          f"({DRIVER_RANGE[1]} rad)")
    print("object width  opening  driver rad  half-width  outside pad  reach past grasp point  (m)")
    for w in (0.03, 0.04, 0.05, 0.06, 0.07, 0.08):
        fp = footprint(w)
        print(f"{w:12.3f}  {fp.opening:7.4f}  {fp.angle:10.4f}  {fp.half_width:10.4f}  {fp.outside_pad:11.4f}  "
              f"{fp.reach:.4f}")
    fp = footprint_at_opening(om.max_opening)
    print(f"{'fully open':>12}  {fp.opening:7.4f}  {fp.angle:10.4f}  {fp.half_width:10.4f}  {fp.outside_pad:11.4f}  "
          f"{fp.reach:.4f}")
    spec = footprint_spec(np.linspace(0.02, 0.08, 13))
    print(f"footprint_spec(0.02 .. 0.08 m): opening {spec.opening:.4f}, finger {spec.finger:.4f}, "
          f"overshoot {spec.overshoot:.4f} (paper: {ROBOTIQ_2F85.finger}, {ROBOTIQ_2F85.overshoot})")


if __name__ == "__main__":
    main()
