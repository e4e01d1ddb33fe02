"""Multi-view depth sensing by ray casting: the arm-mounted camera at each viewpoint of an arc in front of the shelf.

No OpenGL: every pixel is one ray through its centre, cast with MuJoCo's `mj_multiRay`, so depth follows an exact
pinhole model and each hit names its geom, which `World.geom_object` maps back to an object slot. Only the
object and shelf geom groups are seen; the gripper never is.
"""

from __future__ import annotations

from dataclasses import dataclass
import mujoco
import numpy as np

from gp3jax.types import Intrinsics, Observation, SceneSpec, ShelfSpec
from gp3jax.world import model as world_mod
from gp3jax.world.geometry import PAPER_ANGLES, REAL_ANGLES, VIEW_RADIUS, pixel_rays, viewpoint_xy

IMAGE_SIZE = 128
FOV_DEG = 75.0
MAX_RANGE = 3.0  # metres: nothing of interest is farther


@dataclass(frozen=True)
class Viewpoints:
    """Camera viewpoints on an arc about the shelf's floor centre, all looking at one point of the shelf.

    angles:      degrees, 0 = straight in front, positive to the right (+x).
    radius:      arc radius in the top view (metres).
    height:      camera height above the shelf floor (metres).
    look_height: height of the looked-at point above the floor centre (metres).
    """

    angles: tuple[float, ...] = PAPER_ANGLES
    radius: float = VIEW_RADIUS
    height: float = 0.25
    look_height: float = 0.06

    def __post_init__(self) -> None:
        if len(self.angles) == 0:
            raise ValueError("at least one viewpoint angle is needed")
        if any(abs(a) >= 90 for a in self.angles):
            raise ValueError(f"viewpoint angles must lie in (-90, 90) degrees, got {self.angles}")

    @property
    def front_index(self) -> int:
        """The viewpoint closest to straight ahead: the front view that clouds are expressed in."""
        return int(np.argmin(np.abs(np.asarray(self.angles))))

    def poses(self, shelf: ShelfSpec) -> tuple[np.ndarray, np.ndarray]:
        """Camera positions [K, 3] and camera-to-world quaternions [K, 4] (w, x, y, z), OpenCV axes."""
        xy = viewpoint_xy(shelf, self.angles, self.radius)
        pos = np.c_[xy, np.full(len(xy), self.height)]
        target = np.array([0.0, shelf.depth / 2, self.look_height])
        quats = []
        for p in pos:
            z = target - p
            z /= np.linalg.norm(z)
            x = np.cross(z, [0.0, 0.0, 1.0])
            x /= np.linalg.norm(x)
            y = np.cross(z, x)
            q = np.zeros(4)
            mujoco.mju_mat2Quat(q, np.stack([x, y, z], axis=1).ravel())
            quats.append(q)
        return pos, np.array(quats)


PAPER_VIEWPOINTS = Viewpoints(PAPER_ANGLES)
"""Seven viewpoints 10 degrees apart from -30 to +30 degrees (paper VI-A)."""
REAL_VIEWPOINTS = Viewpoints(REAL_ANGLES)
"""Five viewpoints from -20 to +20 degrees (paper VI-C, the real-robot set-up)."""


def check_mirror_symmetric(viewpoints: Viewpoints) -> None:
    """Raise ValueError unless the viewpoints are their own mirror image across the shelf's centre plane, which
    mirror augmentation and ψ's mirrored reading need: angles symmetric about 0 (viewpoint k mirrors to K - 1 - k)
    and the front view at 0 degrees (the front-view frame is its own mirror image, camera x negated)."""
    a = np.sort(np.asarray(viewpoints.angles, np.float64))
    if not np.allclose(a, -a[::-1], atol=1e-9) or not np.isclose(viewpoints.angles[viewpoints.front_index], 0.0):
        raise ValueError(f"mirroring needs viewpoint angles symmetric about a front view at 0 degrees, "
                         f"got {tuple(viewpoints.angles)}")


@dataclass(frozen=True)
class DepthNoise:
    """Depth noise of a structured-light camera: Gaussian with std sigma0 + sigma2 * z^2 (z in metres), and
    each pixel independently lost (NaN, id -1) with probability `dropout`."""

    sigma0: float = 0.001
    sigma2: float = 0.0025
    dropout: float = 0.0

    def apply(self, depth: np.ndarray, ids: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        noisy = depth + rng.standard_normal(depth.shape) * (self.sigma0 + self.sigma2 * np.nan_to_num(depth) ** 2)
        lost = rng.random(depth.shape) < self.dropout
        noisy = np.where(lost, np.nan, np.maximum(noisy, 1e-3)).astype(np.float32)
        return noisy, np.where(lost | np.isnan(noisy), -1, ids).astype(np.int32)


def _as_world(spec_or_world: SceneSpec | world_mod.World) -> world_mod.World:
    if isinstance(spec_or_world, world_mod.World):
        return spec_or_world
    if isinstance(spec_or_world, SceneSpec):
        return world_mod.build(spec_or_world)
    raise TypeError(f"observe needs a SceneSpec or a World, got {type(spec_or_world).__name__}")


def cast(
    w: world_mod.World, cam_pos: np.ndarray, cam_quat: np.ndarray, intr: Intrinsics
) -> tuple[np.ndarray, np.ndarray]:
    """Depth [H, W] (metres along the optical axis, NaN = no hit) and object ids [H, W] from one camera pose."""
    rays = pixel_rays(intr).reshape(-1, 3).astype(np.float64)
    norm = np.linalg.norm(rays, axis=-1)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, cam_quat)
    vec = (rays / norm[:, None]) @ rot.reshape(3, 3).T
    n = len(vec)
    geomid = np.zeros(n, np.int32)
    dist = np.zeros(n, np.float64)
    mujoco.mj_multiRay(w.model, w.data, np.asarray(cam_pos, np.float64), vec.ravel(), world_mod.SENSED_GROUPS,
                       1, -1, geomid, dist, None, n, MAX_RANGE)
    hit = (geomid >= 0) & (dist >= 0)
    depth = np.where(hit, dist / norm, np.nan).astype(np.float32)
    ids = np.where(hit, w.geom_object[np.clip(geomid, 0, None)], -1).astype(np.int32)
    return depth.reshape(intr.height, intr.width), ids.reshape(intr.height, intr.width)


def observe(
    spec_or_world: SceneSpec | world_mod.World,
    viewpoints: Viewpoints = PAPER_VIEWPOINTS,
    width: int = IMAGE_SIZE,
    height: int = IMAGE_SIZE,
    fov_deg: float = FOV_DEG,
    noise: DepthNoise | None = None,
    seed: int = 0,
) -> Observation:
    """Depth and instance ids of the scene from every viewpoint (objects where the world has them now).

    Returns an Observation with depth [K, H, W] (metres along the optical axis, NaN where nothing is hit),
    ids [K, H, W] (object slot, -1 shelf or nothing), camera poses and the intrinsics of a `fov_deg` pinhole.
    """
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width} x {height}")
    if not 0 < fov_deg < 180:
        raise ValueError(f"field of view must be in (0, 180) degrees, got {fov_deg}")
    w = _as_world(spec_or_world)
    mujoco.mj_kinematics(w.model, w.data)
    intr = Intrinsics.from_fov(width, height, fov_deg)
    pos, quat = viewpoints.poses(w.scene.shelf)
    depth = np.empty((len(pos), height, width), np.float32)
    ids = np.empty((len(pos), height, width), np.int32)
    for k in range(len(pos)):
        depth[k], ids[k] = cast(w, pos[k], quat[k], intr)
    if noise is not None:
        depth, ids = noise.apply(depth, ids, np.random.default_rng(seed))
    return Observation(depth=depth, ids=ids, cam_pos=pos, cam_quat=quat,
                       angles=np.asarray(viewpoints.angles, np.float64), intrinsics=intr)

