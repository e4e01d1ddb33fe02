import mujoco
import numpy as np
import pytest

from gp3jax.perception import sensing
from gp3jax.types import Intrinsics, ObjectSpec, SceneSpec, ShelfSpec
from gp3jax.world import model as world_model


def one_box_scene(y: float = 0.15, side: float = 0.06, height: float = 0.2) -> SceneSpec:
    box = ObjectSpec("square", 0.0, y, 0.0, (side, side), height)
    return SceneSpec(shelf=ShelfSpec(), objects=(box,), target=0)


def test_depth_of_known_box_is_exact():
    """Every pixel that the pinhole model says lands on the box's front face has that depth to within 1 mm."""
    side, y, height = 0.06, 0.15, 0.2
    scene = one_box_scene(y, side, height)
    vp = sensing.Viewpoints((0.0, 20.0))
    obs = sensing.observe(scene, vp)
    from gp3jax.world.geometry import pixel_rays

    rays = pixel_rays(obs.intrinsics).reshape(-1, 3).astype(np.float64)
    checked = 0
    for k in range(2):
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, obs.cam_quat[k])
        d = rays @ rot.reshape(3, 3).T  # world directions with unit camera-z
        t = (y - side / 2 - obs.cam_pos[k, 1]) / d[:, 1]
        hit = obs.cam_pos[k] + t[:, None] * d
        on_face = (np.abs(hit[:, 0]) < side / 2 - 0.002) & (hit[:, 2] > 0.002) & (hit[:, 2] < height - 0.002)
        depth = obs.depth[k].ravel()
        assert (obs.ids[k].ravel()[on_face] == 0).all()
        assert np.abs(depth[on_face] - t[on_face]).max() < 1e-3
        checked += on_face.sum()
    assert checked > 200


def test_ids_map_to_objects_and_gripper_is_never_seen(scene2):
    w = world_model.build(scene2, gripper=True)
    # Park the gripper right in front of the front camera: rays must pass through it.
    pos, _ = sensing.PAPER_VIEWPOINTS.poses(scene2.shelf)
    mount = w.model.body("gripper_mount").mocapid[0]
    w.data.mocap_pos[mount] = pos[3] + np.array([0.0, 0.08, -0.02])
    obs_with = sensing.observe(w)
    obs_without = sensing.observe(scene2)
    np.testing.assert_array_equal(obs_with.ids, obs_without.ids)
    seen = set(np.unique(obs_without.ids)) - {-1}
    assert seen <= set(range(scene2.num_objects))
    assert scene2.target in seen
    assert obs_without.depth.shape == (7, 128, 128)
    assert np.isnan(obs_without.depth[obs_without.ids >= 0]).sum() == 0


def test_viewpoints_look_at_the_shelf():
    pos, quat = sensing.PAPER_VIEWPOINTS.poses(ShelfSpec())
    assert np.allclose(sensing.PAPER_VIEWPOINTS.angles, np.arange(-30, 31, 10))
    centre = np.array([0.0, 0.175, sensing.PAPER_VIEWPOINTS.look_height])
    for p, q in zip(pos, quat):
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, q)
        z = rot.reshape(3, 3)[:, 2]
        assert np.allclose(z, (centre - p) / np.linalg.norm(centre - p), atol=1e-6)
        assert p[1] < 0  # in front of the opening
    assert Intrinsics.from_fov(128, 128, 75.0).fx == pytest.approx(64 / np.tan(np.deg2rad(37.5)))


def test_depth_noise_is_seeded_and_scaled(scene2):
    clean = sensing.observe(scene2)
    a = sensing.observe(scene2, noise=sensing.DepthNoise(dropout=0.05), seed=1)
    b = sensing.observe(scene2, noise=sensing.DepthNoise(dropout=0.05), seed=1)
    np.testing.assert_array_equal(a.depth, b.depth)
    both = np.isfinite(a.depth) & np.isfinite(clean.depth)
    err = np.abs(a.depth - clean.depth)[both]
    assert 0.0005 < err.mean() < 0.005
    lost = np.isnan(a.depth) & np.isfinite(clean.depth)
    assert 0.03 < lost.sum() / np.isfinite(clean.depth).sum() < 0.07
    assert (a.ids[np.isnan(a.depth)] == -1).all()


@pytest.mark.mjx
@pytest.mark.filterwarnings("ignore:Mesh .* has a coplanar face")
def test_mjx_accepts_the_world(scene2):
    from mujoco import mjx

    w = world_model.build(scene2, gripper=True)
    types = {int(t) for t in w.model.geom_type[w.geom_object >= 0]}
    assert types <= {int(mujoco.mjtGeom.mjGEOM_BOX), int(mujoco.mjtGeom.mjGEOM_MESH)}
    m = mjx.put_model(w.model)
    assert m.ngeom == w.model.ngeom


def test_world_bad_input(scene2):
    from dataclasses import replace

    with pytest.raises(ValueError, match="target"):
        world_model.build(replace(scene2, target=99))
    with pytest.raises(TypeError, match="SceneSpec or a World"):
        sensing.observe("scene.json")
    with pytest.raises(ValueError, match="angles"):
        sensing.Viewpoints((0.0, 95.0))
