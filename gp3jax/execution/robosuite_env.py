"""A robosuite environment of gp3jax's lateral-access shelf scenes: a UR5e with a Robotiq 2F-85 in front of the shelf.

Importing this module registers `LateralShelf` with robosuite, so that
`robosuite.make("LateralShelf", robots="UR5e", scenario=2, seed=0, ...)` builds the scene of
`gp3jax.world.scenes.sample(2, 0)`.

Frames and units (metres, radians):

* **Shelf frame**: gp3jax's world frame (see `gp3jax.types`): origin on the shelf floor at the middle of the front
  edge, x right, y into the shelf, z up.
* **robosuite world frame**: the arena's frame, z up; the robot base stands at `ROBOT_BASE_XY` and faces +x.
* `shelf_to_world` (a 4 x 4 homogeneous matrix) maps shelf-frame points to the robosuite world: the shelf opens
  towards the robot, so shelf +y (into the shelf) is world +x and shelf +x (right, seen from the robot) is world -y.

Cameras: `robot0_eye_in_hand` (the arm camera), one fixed camera `view_<k>` per viewpoint of `viewpoints`, at the
poses `gp3jax.perception.sensing` uses, and `shelf_overview` (OVERVIEW_CAMERA), which shows the arm at work. Instance
segmentation values are robosuite instance ids + 1 (0 = arena and shelf); `LateralShelf.slot_of_instance` maps
them to gp3jax object slots (-1 = not an object).
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections import OrderedDict
from typing import Any

import mujoco
import numpy as np
import robosuite
from robosuite import macros
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import EmptyArena
from robosuite.models.grippers import GripperModel, Robotiq85Gripper, register_gripper
from robosuite.models.objects import BoxObject, CylinderObject, MujocoObject, MujocoXMLObject
from robosuite.models.tasks import ManipulationTask
from robosuite.utils.mjcf_utils import find_elements, new_geom
from robosuite.utils.observables import Observable, sensor

from gp3jax.execution import grasp_world, gripper_2f85
from gp3jax.perception.sensing import FOV_DEG, IMAGE_SIZE, PAPER_VIEWPOINTS, Viewpoints
from gp3jax.types import ObjectSpec, SceneSpec
from gp3jax.world import meshes
from gp3jax.world import scenes
from gp3jax.world.geometry import FINGER_HALF_HEIGHT, ROBOTIQ_2F85
from gp3jax.world.model import OBJECT_DENSITY

ROBOT_BASE_XY = np.array([-0.6, 0.0])
"""World (x, y) of the robot base: robosuite's own placement of a UR5e in an empty arena."""
SHELF_FRONT_DISTANCE = 0.50
"""Metres from the robot base to the shelf's front edge along world +x. Nearer, the approach lines' starts in front
of the shelf come too close to the UR5e's shoulder axis for its wrist; at 0.50 m its inverse kinematics reaches
every point of every approach line of the three scenarios, the back wall included (checked in tests)."""
SHELF_FLOOR_ABOVE_BASE = 0.05
"""Metres the shelf floor lies above the robot base. With the shoulder this low the forearm reaches the back of
the shelf under its top board; 5 cm lower the forearm hits the board's front edge on deep reaches."""
OVERVIEW_CAMERA = "shelf_overview"
"""A fixed camera above and to the right of the robot looking into the shelf: the arm's work in one picture."""
SUPPORTED_MUJOCO = ((3, 0), (3, 10))
"""robosuite 1.5.x compiles and renders with MuJoCo [3.0, 3.10) only."""


def version_problem() -> str | None:
    """Why the installed robosuite / MuJoCo pair cannot work together, or None when it can."""
    rs = tuple(int(p) for p in robosuite.__version__.split(".")[:2])
    mj = tuple(int(p) for p in mujoco.__version__.split(".")[:2])
    if rs != (1, 5):
        return f"robosuite {robosuite.__version__} is installed; LateralShelf is written for robosuite 1.5.x"
    lo, hi = SUPPORTED_MUJOCO
    if not lo <= mj < hi:
        return (f"robosuite {robosuite.__version__} needs mujoco >= {lo[0]}.{lo[1]} and < {hi[0]}.{hi[1]}, "
                f"but mujoco {mujoco.__version__} is installed")
    return None


_RENDER_PROBE = (
    "import mujoco\n"
    "m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size=\".1\"/></worldbody></mujoco>')\n"
    "r = mujoco.Renderer(m, 8, 8)\n"
    "r.update_scene(mujoco.MjData(m))\n"
    "assert r.render().shape == (8, 8, 3)\n"
    "print('ok')\n"
)


def rendering_problem() -> str | None:
    """Why offscreen rendering with this MUJOCO_GL (egl, osmesa, ...) fails here, or None when it works. Probed in
    a subprocess, as a broken GL can abort the interpreter."""
    gl = os.environ.get("MUJOCO_GL", "(unset)")
    try:
        res = subprocess.run([sys.executable, "-c", _RENDER_PROBE], capture_output=True, text=True, timeout=60,
                             env={**os.environ})
    except subprocess.TimeoutExpired:
        return f"MUJOCO_GL={gl}: the render probe timed out"
    if "ok" not in res.stdout:
        last = (res.stderr.strip().splitlines() or ["no message"])[-1]
        return f"MUJOCO_GL={gl} cannot render offscreen ({last[-200:]})"
    return None


def _yaw_rot(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def mat_to_quat(rot: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rot, np.float64).ravel())
    return q


def quat_to_mat(quat: np.ndarray) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(quat, np.float64))
    return m.reshape(3, 3)


def real_depth(sim: Any, buffer: np.ndarray) -> np.ndarray:
    """MuJoCo's normalised [0, 1] depth buffer to metres along the optical axis.

    The same mapping as robosuite's `camera_utils.get_real_depth_map`, which cannot be imported without h5py
    (a dependency of that module only)."""
    extent = sim.model.stat.extent
    near, far = sim.model.vis.map.znear * extent, sim.model.vis.map.zfar * extent
    return near / (1.0 - np.asarray(buffer, np.float64) * (1.0 - near / far))


# OpenCV camera axes (x right, y down, z forward) to MuJoCo's (x right, y up, looking along -z).
_CV_TO_MJ_CAMERA = np.diag([1.0, -1.0, -1.0])


def box_gripper_xml() -> str:
    """MJCF of `BoxGripper`: `grasp_world.add_box_gripper`'s palm and two sliding fingers (same sizes, masses,
    friction and finger servo), its root at the back of the palm. Root frame: z = approach, y = closing axis."""
    g, t = ROBOTIQ_2F85, ROBOTIQ_2F85.finger
    palm, half_h = grasp_world.PALM_DEPTH, FINGER_HALF_HEIGHT
    finger_len = grasp_world.GRASP_DEPTH + g.overshoot
    contact = (f'friction="1.5 0.01 0.001" solref="{grasp_world.GRIPPER_SOLREF[0]} {grasp_world.GRIPPER_SOLREF[1]}" '
               'rgba="0.3 0.3 0.3 1" group="0"')
    fingers, actuators = [], []
    for side, sign in (("left", 1.0), ("right", -1.0)):
        fingers.append(
            f'<body name="{side}_finger" pos="0 {sign * (g.opening / 2 + t / 2):.6f} {palm + finger_len / 2:.6f}">'
            f'<inertial pos="0 0 0" mass="{grasp_world.FINGER_MASS}" diaginertia="1e-4 1e-4 1e-4"/>'
            f'<joint name="{side}_finger_joint" type="slide" axis="0 {-sign:g} 0" range="0 {g.opening / 2:.6f}" '
            f'damping="50" limited="true"/>'
            f'<geom name="{side}_finger_collision" type="box" size="{half_h} {t / 2:.6f} {finger_len / 2:.6f}" '
            f'{contact}/></body>')
        actuators.append(
            f'<position name="{side}_finger" joint="{side}_finger_joint" kp="{grasp_world.FINGER_KP}" '
            f'ctrllimited="true" ctrlrange="0 {g.opening / 2:.6f}" forcelimited="true" '
            f'forcerange="{-grasp_world.GRIP_FORCE} {grasp_world.GRIP_FORCE}"/>')
    grip = palm + grasp_world.GRASP_DEPTH
    return f"""<mujoco model="box_gripper">
  <actuator>{"".join(actuators)}</actuator>
  <contact>
    <exclude body1="box_hand" body2="left_finger"/><exclude body1="box_hand" body2="right_finger"/>
    <exclude body1="left_finger" body2="right_finger"/>
  </contact>
  <worldbody>
    <body name="box_hand" pos="0 0 0">
      <site name="ft_frame" pos="0 0 0" size="0.01" rgba="1 0 0 0" type="sphere" group="1"/>
      <inertial pos="0 0 {palm / 2}" mass="0.2" diaginertia="1e-4 1e-4 1e-4"/>
      <geom name="palm_collision" type="box" size="{half_h} {grasp_world.PALM_HALF_WIDTH} {palm / 2}"
            pos="0 0 {palm / 2}" {contact}/>
      <body name="eef" pos="0 0 {grip:.6f}">
        <site name="grip_site" pos="0 0 0" size="0.01" rgba="1 0 0 0" type="sphere" group="1"/>
        <site name="ee" pos="0 0 0" size="0.01" rgba="0 0 1 0" type="sphere" group="1"/>
        <site name="ee_x" pos="0.1 0 0" size="0.005 .1" quat="0.707105 0 0.707108 0" rgba="1 0 0 0" type="cylinder" group="1"/>
        <site name="ee_y" pos="0 0.1 0" size="0.005 .1" quat="0.707105 0.707108 0 0" rgba="0 1 0 0" type="cylinder" group="1"/>
        <site name="ee_z" pos="0 0 0.1" size="0.005 .1" quat="1 0 0 0" rgba="0 0 1 0" type="cylinder" group="1"/>
        <site name="grip_site_cylinder" pos="0 0 0" size="0.005 10" rgba="0 1 0 0" type="cylinder" group="1"/>
      </body>
      {"".join(fingers)}
    </body>
  </worldbody>
  <sensor><force name="force_ee" site="ft_frame"/><torque name="torque_ee" site="ft_frame"/></sensor>
</mujoco>
"""


@functools.lru_cache(maxsize=1)
def _box_gripper_file() -> str:
    """`box_gripper_xml()` written once per process to a temporary file (robosuite loads grippers from files)."""
    path = os.path.join(tempfile.gettempdir(), f"gp3jax_box_gripper_{os.getpid()}.xml")
    with open(path, "w") as f:
        f.write(box_gripper_xml())
    return path


def hull_object_xml(obj: ObjectSpec, rgba: list[float]) -> str:
    """robosuite's object XML of a mesh object (`gp3jax.world.meshes`): its hull, inline, as in gp3jax's world."""
    hull = meshes.hull_mesh(obj)
    vert = " ".join(f"{v:.7g}" for v in hull.vertices.ravel())
    face = " ".join(str(int(f)) for f in hull.faces.ravel())
    h = obj.height / 2
    return f"""<mujoco model="{obj.mesh}_hull">
  <asset><mesh name="hull_mesh" vertex="{vert}" face="{face}"/></asset>
  <worldbody>
    <body>
      <body name="object">
        <geom pos="0 0 0" mesh="hull_mesh" type="mesh" density="{OBJECT_DENSITY:g}" group="0"
              rgba="{' '.join(f'{c:g}' for c in rgba)}"/>
      </body>
      <site rgba="0 0 0 0" size="0.005" pos="0 0 {-h:.6g}" name="bottom_site"/>
      <site rgba="0 0 0 0" size="0.005" pos="0 0 {h:.6g}" name="top_site"/>
      <site rgba="0 0 0 0" size="0.005" pos="{obj.size[0] / 2:.6g} {obj.size[1] / 2:.6g} 0"
            name="horizontal_radius_site"/>
    </body>
  </worldbody>
</mujoco>
"""


class HullObject(MujocoXMLObject):
    """A mesh object of a SceneSpec as a robosuite object: its convex hull, from a temporary XML file (robosuite
    loads objects from files)."""

    def __init__(self, name: str, obj: ObjectSpec, rgba: list[float]) -> None:
        with tempfile.NamedTemporaryFile("w", suffix=".xml", prefix=f"gp3jax_{obj.mesh}_", delete=False) as f:
            f.write(hull_object_xml(obj, rgba))
        try:
            super().__init__(f.name, name=name, joints="default", obj_type="all", duplicate_collision_geoms=True)
        finally:
            os.unlink(f.name)


class AbsoluteFingerTarget:
    """A robosuite gripper whose one action in [-1, 1] is the absolute target of both its finger actuators,
    linear over their range (robosuite's own grippers step a target up and down per action instead)."""

    def format_action(self, action: np.ndarray) -> np.ndarray:
        assert len(action) == 1
        self.current_action = np.clip(np.repeat(np.asarray(action, np.float64), 2), -1.0, 1.0)
        return self.current_action

    @property
    def dof(self) -> int:
        return 1


@register_gripper
class BoxGripper(AbsoluteFingerTarget, GripperModel):
    """The box gripper of `gp3jax.execution.grasp_world` (the top view the oracle and the ψ labels assume) as a robosuite
    gripper: `gripper_types="BoxGripper"`. One action in [-1, 1]: -1 fully open, +1 fully closed, linear in the
    finger travel in between (so a preshape is a single action value)."""

    def __init__(self, idn: int | str = 0) -> None:
        super().__init__(_box_gripper_file(), idn=idn)

    @property
    def init_qpos(self) -> np.ndarray:
        return np.zeros(2)

    @property
    def _important_geoms(self) -> dict[str, list[str]]:
        return {"left_finger": ["left_finger_collision"], "right_finger": ["right_finger_collision"],
                "left_fingerpad": ["left_finger_collision"], "right_fingerpad": ["right_finger_collision"]}


@register_gripper
class Robotiq85Preshaped(AbsoluteFingerTarget, Robotiq85Gripper):
    """robosuite's 2F-85 as the floating executor and the data generator hold it (`grasp_world.add_robotiq_gripper`):
    `gripper_types="Robotiq85Preshaped"`. Its fingers move as the real linkage (joint equalities of
    `gripper_2f85.LINKAGE` in place of robosuite's soft coupling tendons), its inner knuckles take no part in
    collisions, and its one action in [-1, 1] is the absolute driver target, linear over the actuators' range
    (-1 fully open at 0 rad, +1 closed at 0.8 rad; `action_for`), so a preshape is one action value instead of
    robosuite's steps of 0.2."""

    def __init__(self, idn: int | str = 0) -> None:
        super().__init__(idn=idn)
        pre = self.naming_prefix
        for tendon in list(self.root.iter("tendon")):
            for fixed in list(tendon):
                tendon.remove(fixed)
        equality = self.root.find("equality")
        for passive, (driver, coef) in gripper_2f85.LINKAGE.items():
            equality.append(ET.Element("joint", {
                "name": f"{pre}{passive}_linkage", "joint1": f"{pre}{passive}", "joint2": f"{pre}{driver}",
                "polycoef": f"0 {coef} 0 0 0", "solref": " ".join(str(v) for v in gripper_2f85.LINKAGE_SOLREF)}))
        for geom in self.root.iter("geom"):
            if gripper_2f85.out_of_collisions(geom.get("name") or ""):
                geom.set("contype", "0")
                geom.set("conaffinity", "0")

    @staticmethod
    def action_for(angle: float) -> float:
        """The action (in [-1, 1]) whose target is driver angle `angle` (rad, `gripper_2f85.DRIVER_RANGE`)."""
        lo, hi = gripper_2f85.DRIVER_RANGE
        return float(np.clip(2.0 * (angle - lo) / (hi - lo) - 1.0, -1.0, 1.0))

    @property
    def init_qpos(self) -> np.ndarray:
        return np.zeros(6)  # fully open: every linkage joint at 0


class LateralShelf(ManipulationEnv):
    """A gp3jax shelf scene in robosuite: fixed shelf boards, free objects at the SceneSpec's poses on every reset.

    Args (beyond ManipulationEnv's):
        scenario, seed: the scene `gp3jax.world.scenes.sample(scenario, seed)`; `seed` also seeds robosuite.
        scene:          an explicit SceneSpec instead (scenario is then ignored).
        viewpoints:     gp3jax viewpoints; each becomes a fixed camera `view_<k>`.
        camera_fovy:    vertical field of view of every camera (degrees).

    `camera_names` defaults to the eye-in-hand camera and every viewpoint camera, all `IMAGE_SIZE` square.
    The task is retrieval of `scene.target`: success (reward 1) once it has been lifted 5 cm or pulled out of the
    shelf's front edge.
    """

    def __init__(
        self,
        robots: str | list[str] = "UR5e",
        scenario: int = 2,
        seed: int = 0,
        scene: SceneSpec | None = None,
        viewpoints: Viewpoints = PAPER_VIEWPOINTS,
        camera_fovy: float = FOV_DEG,
        gripper_types: str = "Robotiq85Gripper",
        camera_names: str | list[str] | None = None,
        camera_heights: int = IMAGE_SIZE,
        camera_widths: int = IMAGE_SIZE,
        use_object_obs: bool = True,
        reward_scale: float | None = 1.0,
        **kwargs: Any,
    ) -> None:
        self.scene = scene if scene is not None else scenes.sample(scenario, seed)
        self.viewpoints = viewpoints
        self.camera_fovy = float(camera_fovy)
        self.use_object_obs = use_object_obs
        self.reward_scale = reward_scale
        self.shelf_to_world = self._shelf_transform()
        self.viewpoint_cameras = [f"view_{k}" for k in range(len(viewpoints.angles))]
        if camera_names is None:
            camera_names = ["robot0_eye_in_hand", *self.viewpoint_cameras]
        super().__init__(robots=robots, gripper_types=gripper_types, seed=seed, camera_names=camera_names,
                         camera_heights=camera_heights, camera_widths=camera_widths, **kwargs)

    @staticmethod
    def _shelf_transform() -> np.ndarray:
        """shelf frame -> robosuite world, 4 x 4. The floor height follows the UR5e on its default mount."""
        base_z = 0.912  # world z of the UR5e base on robosuite's RethinkMount in an empty arena
        t = np.eye(4)
        t[:3, :3] = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        t[:3, 3] = [ROBOT_BASE_XY[0] + SHELF_FRONT_DISTANCE, ROBOT_BASE_XY[1], base_z + SHELF_FLOOR_ABOVE_BASE]
        return t

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """Shelf-frame points [..., 3] to robosuite world points [..., 3] (metres)."""
        p = np.asarray(points, np.float64)
        return p @ self.shelf_to_world[:3, :3].T + self.shelf_to_world[:3, 3]

    def to_shelf(self, points: np.ndarray) -> np.ndarray:
        """robosuite world points [..., 3] to shelf-frame points [..., 3] (metres)."""
        p = np.asarray(points, np.float64) - self.shelf_to_world[:3, 3]
        return p @ self.shelf_to_world[:3, :3]

    def object_poses_world(self) -> tuple[np.ndarray, np.ndarray]:
        """The SceneSpec's object poses in the robosuite world: centres [N, 3] and quaternions [N, 4] (w, x, y, z)."""
        rot = self.shelf_to_world[:3, :3]
        pos = self.to_world(np.array([[o.x, o.y, o.height / 2] for o in self.scene.objects]))
        quat = np.array([mat_to_quat(rot @ _yaw_rot(o.yaw)) for o in self.scene.objects])
        return pos, quat

    def camera_poses_world(self) -> tuple[np.ndarray, np.ndarray]:
        """Viewpoint camera positions [K, 3] and MuJoCo camera-to-world quaternions [K, 4] (w, x, y, z)."""
        pos, quat_cv = self.viewpoints.poses(self.scene.shelf)
        rot = self.shelf_to_world[:3, :3]
        quat = np.array([mat_to_quat(rot @ quat_to_mat(q) @ _CV_TO_MJ_CAMERA) for q in quat_cv])
        return self.to_world(pos), quat

    def _look_at(self, eye: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World position and MuJoCo camera quaternion of a camera at shelf-frame `eye` looking at `target`."""
        e, t = self.to_world(eye), self.to_world(target)
        f = (t - e) / np.linalg.norm(t - e)
        x = np.cross(f, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        z = -f  # MuJoCo cameras look along their -z, y up
        return e, mat_to_quat(np.stack([x, np.cross(z, x), z], axis=1))

    def _shelf_boards(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Board name -> (centre in the shelf frame, half sizes along the shelf axes), as gp3jax.world.model builds them."""
        s = self.scene.shelf
        w, d, h, t = s.width / 2, s.depth, s.height, s.wall
        return {
            "shelf_floor": (np.array([0, d / 2, -t / 2]), np.array([w + t, d / 2, t / 2])),
            "shelf_top": (np.array([0, d / 2, h + t / 2]), np.array([w + t, d / 2, t / 2])),
            "shelf_left": (np.array([-w - t / 2, d / 2, h / 2]), np.array([t / 2, d / 2, h / 2 + t])),
            "shelf_right": (np.array([w + t / 2, d / 2, h / 2]), np.array([t / 2, d / 2, h / 2 + t])),
            "shelf_back": (np.array([0, d + t / 2, h / 2]), np.array([w + t, t / 2, h / 2 + t])),
        }

    def _load_model(self) -> None:
        super()._load_model()
        robot = self.robots[0].robot_model
        robot.set_base_xpos([*ROBOT_BASE_XY, 0.0])
        cam = find_elements(root=robot.worldbody, tags="camera", attribs={"name": "robot0_eye_in_hand"},
                            return_first=True)
        if cam is not None:
            cam.set("fovy", f"{self.camera_fovy:g}")

        arena = EmptyArena()
        arena.set_origin([0, 0, 0])
        # The boards are static arena geoms, so instance segmentation reports them as background (0), like the
        # shelf's -1 in gp3jax.perception.sensing.
        rot = self.shelf_to_world[:3, :3]
        board_quat = mat_to_quat(rot)
        for name, (centre, half) in self._shelf_boards().items():
            arena.worldbody.append(new_geom(name=name, type="box", size=half, pos=self.to_world(centre),
                                            quat=board_quat, rgba=[0.75, 0.65, 0.5, 1], group=1,
                                            friction=[1.0, 0.005, 0.0001]))
        cam_pos, cam_quat = self.camera_poses_world()
        for name, p, q in zip(self.viewpoint_cameras, cam_pos, cam_quat):
            arena.set_camera(name, p, q, camera_attribs={"fovy": f"{self.camera_fovy:g}"})
        arena.set_camera(OVERVIEW_CAMERA, *self._look_at(np.array([0.55, -0.75, 0.75]), np.array([0.0, 0.0, 0.1])),
                         camera_attribs={"fovy": "60"})

        self.objects: list[MujocoObject] = []
        for k, o in enumerate(self.scene.objects):
            rgba = [0.2, 0.5, 0.9, 1] if o.kind != "large" else [0.5, 0.5, 0.5, 1]
            if k == self.scene.target:
                rgba = [0.9, 0.2, 0.2, 1]
            if o.is_mesh:
                obj = HullObject(f"object_{k}", o, rgba)
            elif o.round:
                # A true cylinder: gp3jax's 20-gon inscribed in it differs by at most 1.2 % of the radius.
                obj = CylinderObject(name=f"object_{k}", size=[o.size[0], o.height / 2], rgba=rgba,
                                     density=OBJECT_DENSITY)
            else:
                obj = BoxObject(name=f"object_{k}", size=[o.size[0] / 2, o.size[1] / 2, o.height / 2], rgba=rgba,
                                density=OBJECT_DENSITY)
            self.objects.append(obj)
        self.model = ManipulationTask(mujoco_arena=arena, mujoco_robots=[robot], mujoco_objects=self.objects)

    def _setup_references(self) -> None:
        super()._setup_references()
        self.object_body_ids = np.array([self.sim.model.body_name2id(o.root_body) for o in self.objects])
        names = list(self.model.instances_to_ids.keys())
        slot = {o.name: k for k, o in enumerate(self.objects)}
        # Segmentation values are instance index + 1, 0 for unmapped geoms.
        self.slot_of_instance = np.array([-1] + [slot.get(n, -1) for n in names], np.int32)

    def _setup_observables(self) -> OrderedDict:
        observables = super()._setup_observables()
        if self.use_object_obs:
            @sensor(modality="object")
            def object_pos(obs_cache: dict) -> np.ndarray:
                return np.array(self.sim.data.body_xpos[self.object_body_ids]).ravel()

            @sensor(modality="object")
            def object_quat(obs_cache: dict) -> np.ndarray:
                return np.array(self.sim.data.body_xquat[self.object_body_ids]).ravel()

            for s in (object_pos, object_quat):
                observables[s.__name__] = Observable(name=s.__name__, sensor=s, sampling_rate=self.control_freq)
        return observables

    def _reset_internal(self) -> None:
        super()._reset_internal()
        if not self.deterministic_reset:
            pos, quat = self.object_poses_world()
            for obj, p, q in zip(self.objects, pos, quat):
                self.sim.data.set_joint_qpos(obj.joints[0], np.concatenate([p, q]))
            self.sim.forward()

    def object_positions(self) -> np.ndarray:
        """Current object centres [N, 3] in the shelf frame (metres)."""
        return self.to_shelf(self.sim.data.body_xpos[self.object_body_ids])

    def reward(self, action: np.ndarray | None = None) -> float:
        """1 (times reward_scale) once the target is retrieved, else 0."""
        return float(self._check_success()) * (1.0 if self.reward_scale is None else self.reward_scale)

    def _check_success(self) -> bool:
        p = self.object_positions()[self.scene.target]
        o = self.scene.objects[self.scene.target]
        return bool(p[2] > o.height / 2 + 0.05 or p[1] < 0.0)

    def depth_and_ids(self, obs: dict[str, np.ndarray], camera: str) -> tuple[np.ndarray, np.ndarray]:
        """A camera's depth [H, W] (metres along the optical axis, NaN = nothing within the far plane) and object
        slots [H, W] (-1 = shelf, robot or nothing), rows top-down as in gp3jax.perception.sensing."""
        depth = real_depth(self.sim, obs[f"{camera}_depth"][..., 0]).astype(np.float32)
        depth[obs[f"{camera}_depth"][..., 0] >= 1.0] = np.nan
        ids = self.slot_of_instance[obs[f"{camera}_segmentation_instance"][..., 0]]
        if macros.IMAGE_CONVENTION == "opengl":
            depth, ids = depth[::-1], ids[::-1]
        return np.ascontiguousarray(depth), np.ascontiguousarray(ids)
