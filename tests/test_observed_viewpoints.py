"""An observation file's own cameras: the planner's viewpoints, the approach poses and the viewer's frusta and
cloud follow them where they stand off the default arc; views outside the networks' angles are refused."""

import jax
import numpy as np
import pytest

from gp3jax.nets import prehensile, priority
from gp3jax.perception import observation_file as observation, pointcloud, sensing
from gp3jax.perception.observation_fields import ObservationFileError
from gp3jax.perception.observed_viewpoints import PosedViewpoints, viewpoints_of
from gp3jax.planning import observed_plan, planner
from gp3jax.planning.config import PlannerConfig, SearchConfig
from gp3jax.planning.planner import PlanResult
from gp3jax.world import scenes
from gp3jax.world.geometry import REAL_ANGLES, viewpoint_xy
from tiny_nets import TINY

MOVED = sensing.Viewpoints(REAL_ANGLES, radius=0.42, height=0.31, look_height=0.1)  # not the default arc


@pytest.fixture(scope="module")
def scene():
    return scenes.real_setting(1, 3)


@pytest.fixture(scope="module")
def moved(scene, tmp_path_factory):
    """A file whose cameras stand 0.42 m out and 0.31 m high (the default: 0.5 m, 0.25 m), and its path."""
    obs = sensing.observe(scene, MOVED, width=48, height=36)
    path = str(tmp_path_factory.mktemp("moved") / "o.npz")
    observation.save(path, obs, scene.shelf, masks=obs.ids, target=scene.target)
    return observation.load(path), path


@pytest.fixture(scope="module")
def posed(moved):
    """Tiny networks planning from the moved file's cameras (one planner: its search compiles once)."""
    return _tiny(viewpoints_of(moved[0]), moved[0].shelf)


def _tiny(viewpoints, shelf):
    nets = (prehensile.init(jax.random.key(2), TINY), TINY), (priority.init(jax.random.key(1), TINY), TINY)
    # A low pass mark: the untrained networks' scores pass, so that there is a plan to check the moves of.
    cfg = PlannerConfig(search=SearchConfig(num_simulations=4, threshold=0.05), cloud_samples=1,
                                psi_pieces=None,
                                psi_veto=None, fallback_thresholds=())
    return planner.Planner(*nets, config=cfg, viewpoints=viewpoints, shelf=shelf)


def test_a_file_on_the_default_arc_keeps_the_default_viewpoints(scene):
    obs = sensing.observe(scene, sensing.REAL_VIEWPOINTS, width=32, height=24)
    got = viewpoints_of(observation.validate(observation.arrays_of(obs, scene.shelf)))
    assert got == sensing.REAL_VIEWPOINTS


def test_the_planner_takes_the_files_camera_poses(moved):
    obs, _ = moved
    vp = viewpoints_of(obs)
    assert isinstance(vp, PosedViewpoints) and vp.front_index == 2
    np.testing.assert_allclose(vp.poses()[0], obs.cam_pos)
    p = _tiny(vp, obs.shelf)
    poses = np.concatenate([obs.cam_pos, obs.cam_quat], -1).astype(np.float32)
    np.testing.assert_allclose(np.asarray(p._views), obs.cam_pos[:, :2], atol=1e-6)
    np.testing.assert_allclose(np.asarray(p._front), poses[2], atol=1e-6)
    np.testing.assert_allclose(np.asarray(p._vq), np.asarray(pointcloud.viewpoint_transforms(poses, 2)), atol=1e-5)
    default = _tiny(sensing.Viewpoints(REAL_ANGLES), obs.shelf)  # the arc the file's cameras are not on
    with pytest.raises(ObservationFileError, match="'cam_pos'.* stand elsewhere than the planner's viewpoints"):
        observed_plan.plan_observation(obs, obs.target, default, num_points=128)


def test_approaches_start_at_the_files_cameras(moved):
    obs, _ = moved
    labels = observed_plan.label(obs)
    target = observed_plan.resolve_target(obs.target, labels)
    other = int(np.flatnonzero(np.arange(labels.num_objects) != target)[0])
    plan = PlanResult(objects=[other], views=[0], target_view=4, found=True, value=1.0, stats={})
    moves = observed_plan._moves(plan, target, labels, obs.angles, obs.shelf, 0.5, view_xy=obs.cam_pos[:, :2])
    assert [m["view"] for m in moves] == [0, 4]
    for m in moves:
        cam = obs.cam_pos[m["view"], :2]
        a = m["approach"]
        start, d = np.array(a["start"][:2]), np.array(a["direction"][:2])
        want = np.array(m["centroid"][:2]) - cam
        np.testing.assert_allclose(d, want / np.linalg.norm(want), atol=1e-4)
        assert abs(np.cross(np.r_[start - cam, 0], np.r_[d, 0])[2]) < 1e-4 and start[1] < 0  # on the camera's line, in front of the shelf
        arc = viewpoint_xy(obs.shelf, [m["angle"]])[0]  # where the default arc would have started it
        off = np.array(m["centroid"][:2]) - arc
        assert np.linalg.norm(d - off / np.linalg.norm(off)) > 1e-3


@pytest.mark.slow  # compiles a search (tiny networks)
def test_a_plan_on_moved_cameras_starts_from_them(moved, posed):
    obs, _ = moved
    result = observed_plan.plan_observation(obs, obs.target, posed, num_points=128)
    assert result.plan.found and result.moves
    for m in result.moves:
        cam = obs.cam_pos[m["view"], :2]
        want = np.array(m["centroid"][:2]) - cam
        np.testing.assert_allclose(m["approach"]["direction"][:2], want / np.linalg.norm(want), atol=1e-4)


def test_views_outside_the_trained_angles_are_refused(scene):
    obs = sensing.observe(scene, sensing.Viewpoints((-40.0, 0.0, 40.0)), width=32, height=24)
    f = observation.validate(observation.arrays_of(obs, scene.shelf))
    with pytest.raises(ObservationFileError, match=r"'angles': view 0 at -40.0, view 2 at \+40.0 degrees.*"
                                                   r"-30\.\.\+30"):
        viewpoints_of(f)
    with pytest.raises(ObservationFileError, match="learned viewpoints"):
        observed_plan.planner_for(f)  # before any weights are read


@pytest.mark.slow  # compiles a search (tiny networks)
def test_the_viewer_draws_the_files_cameras_and_its_cloud_where_the_points_are(moved, posed):
    from scipy.spatial import cKDTree

    from gp3jax.viewer import sources
    from gp3jax.viewer.scene import corridor

    obs, path = moved
    vs = sources.from_observation_file(path, num_points=128, planner=posed)
    drawn = vs.to_dict()["cameras"]
    np.testing.assert_allclose([c["position"] for c in drawn], obs.cam_pos, atol=1e-4)
    np.testing.assert_allclose(np.abs(np.sum(np.array([c["wxyz"] for c in drawn]) * obs.cam_quat, -1)), 1.0,
                               atol=1e-3)
    np.testing.assert_allclose([c["fov"] for c in drawn], 2 * np.arctan(18 / obs.intrinsics[0].fy), atol=1e-4)
    f = vs.frames[0]
    labels = observed_plan.label(obs)
    # Every drawn point is one of the file's points (the default front camera drew them 2 to 4 cm off).
    file_pts = labels.points[labels.returned]
    gap, _ = cKDTree(file_pts).query(f.cloud_xyz)
    assert len(f.cloud_xyz) > 50 and gap.max() < 1e-3
    want, _ = corridor(vs.scene, f.obj, f.view, vs.angles, view_xy=obs.cam_pos[f.view, :2])
    np.testing.assert_allclose(f.corridor, want)
