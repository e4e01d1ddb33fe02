"""The viewpoints of an observation file: GP3 observes and approaches from where the file's cameras stood.

A simulated file's cameras stand on the default arc (`sensing.Viewpoints`: 0.5 m about the shelf's floor centre,
0.25 m high, looking at a point 6 cm above the floor centre); a robot's need not. `viewpoints_of(obs)` gives
the default `sensing.Viewpoints` where the file's cameras stand there (so that a simulated file plans as before),
else `PosedViewpoints` at the file's own poses, which a `planner.Planner` takes in place of `sensing.Viewpoints`:
ψ then reads the cloud through the file's front-view-to-viewpoint transforms, pruning measures from the file's
camera positions, and `observed_plan` starts every approach from the camera position of its view.

The shipped ψ learned viewpoints at -30..+30 degrees (`TRAINED_ANGLES`): a view outside them is refused.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gp3jax.perception import sensing
from gp3jax.perception.observation_fields import ObservationFileError
from gp3jax.perception.observation_file import ShelfObservation
from gp3jax.types import ShelfSpec

TRAINED_ANGLES = (-30.0, 30.0)  # degrees: the viewpoint angles ψ and φ were trained on
ANGLE_SLACK = 0.5  # degrees beyond TRAINED_ANGLES still served
POSITION_TOL = 1e-3  # m: cameras this close to the default viewpoints' stand on them
ROTATION_TOL = 1e-3  # rad


@dataclass(frozen=True)
class PosedViewpoints:
    """Viewpoints at given camera poses: angles [K] (degrees), positions [K, 3] and camera-to-shelf quaternions
    [K, 4] (w, x, y, z; OpenCV axes), in the shelf frame. Stands in for `sensing.Viewpoints` (`angles`,
    `front_index`, `poses`)."""

    angles: tuple[float, ...]
    positions: tuple[tuple[float, ...], ...]
    quats: tuple[tuple[float, ...], ...]

    def __post_init__(self) -> None:
        k = len(self.angles)
        if k == 0 or np.shape(self.positions) != (k, 3) or np.shape(self.quats) != (k, 4):
            raise ValueError(f"PosedViewpoints needs K angles, [K, 3] positions and [K, 4] quaternions, got "
                             f"{k}, {np.shape(self.positions)} and {np.shape(self.quats)}")

    @classmethod
    def of(cls, angles, positions, quats) -> "PosedViewpoints":
        return cls(tuple(float(a) for a in angles), tuple(tuple(float(x) for x in p) for p in positions),
                   tuple(tuple(float(x) for x in q) for q in quats))

    @property
    def front_index(self) -> int:
        """The viewpoint closest to straight ahead: the front view that clouds are expressed in."""
        return int(np.argmin(np.abs(np.asarray(self.angles))))

    def poses(self, shelf: ShelfSpec | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Camera positions [K, 3] and camera-to-shelf quaternions [K, 4] (the shelf is not needed: the poses are
        given)."""
        return np.array(self.positions, np.float64), np.array(self.quats, np.float64)


def check_trained(angles, flag: str | None = None) -> None:
    """ObservationFileError (a ValueError naming `flag` where given) for views outside the angles the shipped
    networks know."""
    a = np.asarray(angles, np.float64)
    lo, hi = TRAINED_ANGLES
    out = np.flatnonzero((a < lo - ANGLE_SLACK) | (a > hi + ANGLE_SLACK))
    if out.size:
        views = ", ".join(f"view {k} at {a[k]:+.1f}" for k in out)
        why = (f"{views} degrees: the shipped networks learned viewpoints at {lo:+.0f}..{hi:+.0f} degrees only and "
               "cannot judge grasps from there")
        if flag is not None:
            raise ValueError(f"{flag}: {why}; choose angles within that range")
        raise ObservationFileError("angles", why + "; leave such views out of the file")


def on_default_arc(obs: ShelfObservation) -> bool:
    """Whether the file's cameras stand where `sensing.Viewpoints(obs.angles)` puts them."""

    pos, quat = sensing.Viewpoints(tuple(float(a) for a in obs.angles)).poses(obs.shelf)
    dots = np.clip(np.abs(np.sum(quat * obs.cam_quat, axis=-1)), 0.0, 1.0)
    return bool(np.abs(pos - obs.cam_pos).max() <= POSITION_TOL and (2 * np.arccos(dots)).max() <= ROTATION_TOL)


def viewpoints_of(obs: ShelfObservation, trained: bool = True):
    """The viewpoints GP3 plans an observation from: `sensing.Viewpoints(obs.angles)` where the file's cameras
    stand on the default arc, else `PosedViewpoints` at the file's poses. trained: refuse views outside the
    networks' `TRAINED_ANGLES` (`check_trained`)."""

    if trained:
        check_trained(obs.angles)
    if on_default_arc(obs):
        return sensing.Viewpoints(tuple(float(a) for a in obs.angles))
    return PosedViewpoints.of(obs.angles, obs.cam_pos, obs.cam_quat)
