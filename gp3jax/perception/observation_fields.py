"""What an observation file holds and how the reader refuses one: its field names, the one error every refusal
raises, and the pose conversions both the reader (`observation_file`) and its checks (`observation_checks`) use."""

from __future__ import annotations

import mujoco
import numpy as np

from gp3jax.types import ShelfSpec

REQUIRED = ("depth", "intrinsics", "shelf_size")
KNOWN = REQUIRED + ("cam_to_shelf", "cam_pos", "cam_quat", "masks", "shelf_pose", "angles", "target")


class ObservationFileError(ValueError):
    """An observation file that cannot be used; `field` names the entry at fault."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"observation field '{field}': {message}")
        self.field = field


def mat_to_quat(rot: np.ndarray) -> np.ndarray:
    """Rotation [3, 3] -> unit quaternion (w, x, y, z), w >= 0."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rot, np.float64).ravel())
    return q * (1.0 if q[0] >= 0 else -1.0)


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> rotation [3, 3]."""
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, np.float64))
    return m.reshape(3, 3)


def derived_angles(cam_pos: np.ndarray, shelf: ShelfSpec) -> np.ndarray:
    """Viewpoint angles [K] (degrees, 0 straight in front, positive to the right) of camera positions [K, 3] in
    the shelf frame, about the floor centre, as `geometry.viewpoint_xy` places them."""
    return np.degrees(np.arctan2(cam_pos[:, 0], shelf.depth / 2 - cam_pos[:, 1]))
