"""The robosuite LateralShelf environment: construction, object poses, versions, and images against gp3jax.perception.sensing.

Rendering needs an offscreen OpenGL through MUJOCO_GL (unset: GLFW; egl or osmesa on headless machines); the image
tests skip, saying why, when the chosen one cannot render.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from gp3jax.perception import sensing

pytestmark = pytest.mark.robosuite


def test_robosuite_mujoco_versions_compatible() -> None:
    try:
        import robosuite
    except Exception as e:  # an incompatible MuJoCo can break robosuite's import itself
        pytest.fail(f"robosuite does not import with mujoco {mujoco.__version__}: {e!r}")
    from gp3jax.execution.robosuite_env import version_problem

    problem = version_problem()
    assert problem is None, problem
    assert robosuite.__version__.startswith("1.5.")


@pytest.fixture(scope="module")
def rs_env():
    robosuite = pytest.importorskip("robosuite")
    import gp3jax.execution.robosuite_env  # noqa: F401  (registers LateralShelf)

    if gp3jax.execution.robosuite_env.version_problem() is not None:
        pytest.skip(gp3jax.execution.robosuite_env.version_problem())
    problem = gp3jax.execution.robosuite_env.rendering_problem()
    kw = dict(use_camera_obs=False, has_offscreen_renderer=False) if problem else dict(
        use_camera_obs=True, has_offscreen_renderer=True, camera_depths=True, camera_segmentations="instance")
    env = robosuite.make("LateralShelf", robots="UR5e", scenario=2, seed=0, has_renderer=False, **kw)
    obs = env.reset()
    yield env, obs, problem
    env.close()


def test_env_builds_and_resets(rs_env) -> None:
    import gp3jax.execution.robosuite_env

    env, obs, _ = rs_env
    from gp3jax.world import scenes

    assert env.scene == scenes.sample(2, 0)
    assert env.robots[0].gripper["right"].__class__.__name__ == "Robotiq85Gripper"
    assert obs["object_pos"].shape == (3 * env.scene.num_objects,)
    assert not env._check_success()
    # shelf_to_world assumes the UR5e base height on its default mount.
    base = env.sim.data.body_xpos[env.sim.model.body_name2id("robot0_base")]
    assert env.shelf_to_world[2, 3] - base[2] == pytest.approx(gp3jax.execution.robosuite_env.SHELF_FLOOR_ABOVE_BASE, abs=1e-6)
    cam = env.sim.model.camera_name2id("robot0_eye_in_hand")
    assert env.sim.model.cam_fovy[cam] == pytest.approx(sensing.FOV_DEG)
    for name in env.viewpoint_cameras:
        assert env.sim.model.cam_fovy[env.sim.model.camera_name2id(name)] == pytest.approx(sensing.FOV_DEG)


def test_objects_at_scene_poses(rs_env) -> None:
    env, _, _ = rs_env
    want = np.array([[o.x, o.y, o.height / 2] for o in env.scene.objects])
    world = env.to_world(want)
    assert np.abs(env.sim.data.body_xpos[env.object_body_ids] - world).max() < 0.002
    # Yaw: each body's x axis is the object's local x axis mapped by shelf_to_world.
    rot = env.shelf_to_world[:3, :3]
    for k, o in enumerate(env.scene.objects):
        x_axis = env.sim.data.body_xmat[env.object_body_ids[k]].reshape(3, 3)[:, 0]
        assert np.allclose(x_axis, rot @ [np.cos(o.yaw), np.sin(o.yaw), 0.0], atol=1e-6)
    # The objects rest on the shelf floor: a few physics steps move none of them by 2 mm.
    for _ in range(50):
        env.sim.step()
    assert np.abs(env.object_positions() - want).max() < 0.002
    env.sim.forward()


def test_viewpoint_images_match_gp3jax_sensing(rs_env) -> None:
    env, obs, problem = rs_env
    if problem:
        pytest.skip(f"no offscreen rendering: {problem}")
    want = sensing.observe(env.scene)
    k = env.viewpoints.front_index
    depth, ids = env.depth_and_ids(obs, env.viewpoint_cameras[k])
    gd, gi = want.depth[k], want.ids[k]
    both = (ids >= 0) & (gi >= 0)
    # The robot hides part of the shelf from robosuite's cameras; gp3jax never sees it. Compare where both see
    # an object.
    assert both.sum() > 500
    assert np.mean(ids[both] == gi[both]) > 0.99
    # Away from silhouettes and grazing top faces (every 3 x 3 neighbour on the same object in both images),
    # where a sub-pixel difference changes depth by centimetres and the 20-gon differs from a true cylinder.
    same = np.where(both & (ids == gi), ids, -2)
    pad = np.pad(same, 1, constant_values=-3)
    interior = np.ones_like(both)
    for dv in range(3):
        for du in range(3):
            interior &= pad[dv:dv + same.shape[0], du:du + same.shape[1]] == same
    interior &= same >= 0
    err = np.abs(depth - gd)[interior]
    assert interior.sum() > 300
    assert np.median(err) < 0.001
    assert np.mean(err < 0.005) > 0.98, f"{np.mean(err >= 0.005):.3%} of interior pixels off by >= 5 mm"


def test_real_depth_matches_robosuite_helper(rs_env) -> None:
    env, obs, problem = rs_env
    if problem:
        pytest.skip(f"no offscreen rendering: {problem}")
    try:
        from robosuite.utils.camera_utils import get_real_depth_map
    except ImportError as e:  # robosuite's camera_utils needs h5py
        pytest.skip(f"robosuite.utils.camera_utils does not import: {e}")
    from gp3jax.execution.robosuite_env import real_depth

    buf = obs[f"{env.viewpoint_cameras[0]}_depth"][..., 0]
    assert np.allclose(real_depth(env.sim, buf), get_real_depth_map(env.sim, buf))
