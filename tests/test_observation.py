"""Observation files, depth-only segmentation and planning from an observation."""

import dataclasses
import json
from types import SimpleNamespace

import jax
import numpy as np
import pytest

from gp3jax.evaluation import episode
from gp3jax.nets import prehensile, priority
from gp3jax.perception import observation_file, pointcloud, segmentation, sensing
from gp3jax.perception.observation_fields import ObservationFileError, mat_to_quat
from gp3jax.perception.segmentation_edges import EdgeConfig, link_cuts
from gp3jax.planning import observed_plan, planner
from gp3jax.planning.config import PlannerConfig, SearchConfig
from gp3jax.world import scenes
from tiny_nets import TINY


@pytest.fixture(scope="module")
def scene_obs():
    scene = scenes.sample(1, 7)
    return scene, sensing.observe(scene, noise=sensing.DepthNoise(), seed=7)


@pytest.fixture(scope="module")
def entries(scene_obs):
    scene, obs = scene_obs
    return observation_file.arrays_of(obs, scene.shelf, masks=obs.ids, target=scene.target)


@pytest.fixture(scope="module")
def tiny_planner():
    nets = (prehensile.init(jax.random.key(2), TINY), TINY), (priority.init(jax.random.key(1), TINY), TINY)
    cfg = PlannerConfig(search=SearchConfig(num_simulations=4), cloud_samples=1, psi_pieces=None,
                        psi_veto=None, fallback_thresholds=())
    return planner.Planner(*nets, config=cfg)


def _error(d: dict) -> ObservationFileError:
    with pytest.raises(ObservationFileError) as e:
        observation_file.validate(d)
    return e.value


def test_a_saved_file_loads_back_as_it_was_written(tmp_path, scene_obs):
    scene, obs = scene_obs
    path = observation_file.save(str(tmp_path / "o.npz"), obs, scene.shelf, masks=obs.ids, target=scene.target)
    got = observation_file.load(path)
    np.testing.assert_array_equal(np.isnan(got.depth), np.isnan(obs.depth))
    np.testing.assert_array_equal(got.masks, obs.ids)
    np.testing.assert_allclose(got.cam_pos, obs.cam_pos)
    np.testing.assert_allclose(got.angles, obs.angles)
    assert got.shelf == dataclasses.replace(scene.shelf, wall=got.shelf.wall) and got.target == scene.target
    assert got.intrinsics[0] == obs.intrinsics and got.shared_intrinsics


def test_4x4_poses_a_shelf_pose_and_zero_depth_read_as_the_same_observation(entries):
    base = observation_file.validate(entries)
    d = dict(entries)
    shelf_pose = np.eye(4)
    shelf_pose[:3, :3] = segmentation._quat_mat(np.array([np.cos(0.1), 0, 0, np.sin(0.1)]))
    shelf_pose[:3, 3] = [0.3, -1.0, 0.8]  # the cameras given in a base frame the shelf stands in
    mats = np.stack([np.eye(4)] * len(d["cam_pos"]))
    for k, (p, q) in enumerate(zip(d.pop("cam_pos"), d.pop("cam_quat"))):
        mats[k, :3, :3] = shelf_pose[:3, :3] @ segmentation._quat_mat(q)
        mats[k, :3, 3] = shelf_pose[:3, :3] @ p + shelf_pose[:3, 3]
    d.update(cam_to_shelf=mats, shelf_pose=shelf_pose, depth=np.nan_to_num(d["depth"], nan=0.0))
    del d["angles"]  # derived from the camera positions
    got = observation_file.validate(d)
    np.testing.assert_allclose(got.cam_pos, base.cam_pos, atol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(got.cam_quat * base.cam_quat, -1)), 1.0, atol=1e-9)
    np.testing.assert_allclose(got.angles, base.angles, atol=1e-6)
    np.testing.assert_array_equal(np.isnan(got.depth), np.isnan(base.depth))


@pytest.mark.parametrize("change, field", [
    (lambda d: d.pop("shelf_size"), "shelf_size"),
    (lambda d: d.pop("cam_quat"), "cam_quat"),
    (lambda d: d.update(cam_pos=d["cam_pos"][:, :2]), "cam_pos"),
    (lambda d: d.update(masks=d["masks"][:, :10]), "masks"),
    (lambda d: d.update(depth=d["depth"][0]), "depth"),
    (lambda d: d.update(depth=np.full_like(d["depth"], np.nan)), "depth"),
    (lambda d: d.update(cam_quat=d["cam_quat"] * 1.1), "cam_quat"),
    (lambda d: d.update(intrinsics=np.eye(4)), "intrinsics"),
    (lambda d: d.update(shelf_pose=2 * np.eye(4)), "shelf_pose"),
])
def test_each_bad_field_is_one_clear_error_naming_it(entries, change, field):
    d = dict(entries)
    change(d)
    e = _error(d)
    assert e.field == field and f"'{field}'" in str(e)


def test_quaternion_error_says_unit_norm(entries):
    e = _error(dict(entries, cam_quat=entries["cam_quat"] * 1.1))
    assert "unit norm" in str(e) and "view 0" in str(e)


def test_targets_by_index_pixel_and_point(entries):
    obs = observation_file.validate(entries)
    labels = observed_plan.label(obs)
    assert labels.source == "masks"
    t = int(entries["target"])
    slot = observed_plan.resolve_target(t, labels)
    assert labels.slot_ids[slot] == t
    k, r, c = (int(x[0]) for x in np.nonzero(obs.masks == t))
    assert observed_plan.resolve_target(f"pixel:{k},{r},{c}", labels) == slot
    point = ",".join(str(x) for x in labels.points[k, r, c])
    assert observed_plan.resolve_target(f"point:{point}", labels) == slot
    with pytest.raises(ValueError, match="no object with mask id 99"):
        observed_plan.resolve_target(99, labels)


def test_a_target_pixel_on_the_background_is_a_clear_error(entries):
    obs = observation_file.validate(entries)
    labels = observed_plan.label(obs)
    k, r, c = (int(x[0]) for x in np.nonzero(labels.slots < 0))
    with pytest.raises(ValueError, match=r"target pixel .* not on an object"):
        observed_plan.resolve_target(f"pixel:{k},{r},{c}", labels)
    with pytest.raises(ValueError, match="expected pixel:VIEW,ROW,COL"):
        observed_plan.parse_target("pixel:1,2")


def test_more_objects_than_planner_slots_is_a_clear_error(entries):
    obs = observation_file.validate(entries)
    small = SimpleNamespace(config=SimpleNamespace(num_slots=4, cloud_samples=1), angles=tuple(obs.angles))
    with pytest.raises(ObservationFileError, match=r"'masks'.* 12 mask ids but the planner has 4 object slots"):
        observed_plan.plan_observation(obs, int(entries["target"]), small)


def test_depth_segmentation_finds_the_objects_of_a_noisy_scene(scene_obs):
    scene, obs = scene_obs
    seg = segmentation.segment(obs.depth, obs.intrinsics, obs.cam_pos, obs.cam_quat, scene.shelf)
    m = segmentation.match(seg.labels, obs.ids, scene.num_objects, min_true_pixels=30)
    assert m["recall"] >= 0.9 and m["precision"] >= 0.75 and m["point_accuracy"] > 0.9
    assert seg.labels.shape == obs.depth.shape and np.all(np.diff(seg.centroids[:, 0]) >= 0)


def test_the_fitted_box_absorbs_a_shelf_pose_error(scene_obs):
    scene, obs = scene_obs
    rot = segmentation._quat_mat(np.array([np.cos(np.radians(0.75)), np.sin(np.radians(0.75)), 0, 0]))
    quat = np.stack([mat_to_quat(rot @ segmentation._quat_mat(q)) for q in obs.cam_quat])
    pos = obs.cam_pos @ rot.T + np.array([0.002, -0.003, 0.003])  # 1.5 degrees about x, a few millimetres
    seg = segmentation.segment(obs.depth, obs.intrinsics, pos, quat, scene.shelf)
    m = segmentation.match(seg.labels, obs.ids, scene.num_objects, min_true_pixels=30)
    assert m["recall"] >= 0.9 and m["precision"] >= 0.75


def _touching_pair(gap: float, heights: tuple[float, float]) -> "scenes.SceneSpec":
    """Two 5 cm square pillars at different yaws, `gap` metres apart (their footprints' distance)."""
    from gp3jax.world.geometry import footprints, separation
    from gp3jax.types import ObjectSpec, SceneSpec, ShelfSpec

    a = ObjectSpec("square", -0.035, 0.15, 0.3, (0.05, 0.05), heights[0])
    lo, hi = a.x, 0.10
    for _ in range(60):  # B's x by bisection on the gap
        b = ObjectSpec("square", (lo + hi) / 2, 0.16, -0.4, (0.05, 0.05), heights[1])
        p = footprints((a, b), 20)
        lo, hi = (b.x, hi) if separation(p[0][None], p[1][None])[0] < gap else (lo, b.x)
    assert abs(float(separation(p[0][None], p[1][None])[0]) - gap) < 1e-4
    return SceneSpec(shelf=ShelfSpec(), objects=(a, b), target=0)


def test_depth_edges_cut_steps_and_creases_but_not_planes_or_ridges():
    q = np.concatenate([2.0 + 0.01 * np.arange(15),   # inverse depth: a slanted plane,
                        2.14 - 0.06 * np.arange(15),  # a convex ridge (nearest at its start, pixel 15),
                        1.30 + 0.06 * np.arange(15),  # a concave crease (farthest, between pixels 29 and 30)
                        np.full(15, 2.6)])            # and a step nearer, between pixels 44 and 45
    cut = link_cuts(np.broadcast_to(1.0 / q, (1, 6, 60)).copy(), EdgeConfig(), axis=2)
    assert cut.shape == (1, 6, 59) and (cut == cut[:, :1]).all()  # every row alike
    got = set(np.flatnonzero(cut[0, 0]).tolist())
    assert {29, 44} <= got <= {28, 29, 30, 44}  # links i | i + 1
    columns = np.broadcast_to((1.0 / q)[:, None], (1, 60, 6)).copy()  # the same down every column
    assert not link_cuts(columns, EdgeConfig(), axis=2).any()
    assert set(np.flatnonzero(link_cuts(columns, EdgeConfig(), axis=1)[0, :, 0]).tolist()) == got


@pytest.mark.parametrize("gap", [0.0, 0.002])
def test_two_touching_boxes_become_two_segments(gap):
    scene = _touching_pair(gap, (0.16, 0.16))  # equal heights: only the views' edges tell them apart
    obs = sensing.observe(scene, noise=sensing.DepthNoise(), seed=3)
    seg = segmentation.segment(obs.depth, obs.intrinsics, obs.cam_pos, obs.cam_quat, scene.shelf)
    m = segmentation.match(seg.labels, obs.ids, 2)
    assert seg.num_segments == 2 and m["tp"] == 2 and m["iou_best"].min() > 0.7
    plain = segmentation.SegmentConfig(height_step=0.0, edges=None)  # the top view alone joins them
    assert segmentation.segment(obs.depth, obs.intrinsics, obs.cam_pos, obs.cam_quat, scene.shelf,
                                plain).num_segments == 1


def test_touching_objects_of_different_heights_part_in_the_top_view():
    scene = _touching_pair(0.001, (0.15, 0.18))
    obs = sensing.observe(scene, noise=sensing.DepthNoise(), seed=4)
    pts, ok = segmentation.shelf_points(obs.depth, obs.intrinsics, obs.cam_pos, obs.cam_quat)
    on = ok & (obs.ids >= 0)  # the objects' points, as a cloud without views

    def clusters(cfg: segmentation.SegmentConfig) -> list[np.ndarray]:
        lab = segmentation.cluster(pts[on], cfg)
        return [lab == c for c in range(lab.max() + 1) if (lab == c).sum() >= 30]

    parts = clusters(segmentation.SegmentConfig())
    assert len(parts) == 2
    for part in parts:  # each cluster is one object's
        assert np.bincount(obs.ids[on][part]).max() >= 0.95 * part.sum()
    assert len(clusters(segmentation.SegmentConfig(height_step=0.0))) == 1


def test_scores_of_a_perfect_and_a_merged_segmentation():
    truth = np.array([[0, 0, 1, 1, 1, -1, 2]])
    perfect = segmentation.match(truth, truth, 3)
    assert perfect["precision"] == perfect["recall"] == perfect["point_accuracy"] == 1.0
    merged = segmentation.match(np.array([[0, 0, 0, 0, 0, -1, 1]]), truth, 3)  # objects 0 and 1 as one segment
    assert merged["tp"] == 2 and merged["recall"] == pytest.approx(2 / 3) and merged["precision"] == 1.0
    assert list(merged["matched"]) == [1, 2] and merged["point_accuracy"] == pytest.approx(4 / 6)


def test_the_largest_segments_fill_the_slots_and_the_target_always_keeps_one():
    labels = np.array([[0, 0, 0, 1, 2, 2, -1, 3, 3, 3, 3]])
    seg = segmentation.Segmentation(labels=labels, centroids=np.arange(12.0).reshape(4, 3),
                                    counts=np.array([3, 1, 2, 4]))
    two = segmentation.largest(seg, 2)
    assert two.labels.tolist() == [[0, 0, 0, -1, -1, -1, -1, 1, 1, 1, 1]]
    assert two.counts.tolist() == [3, 4] and two.centroids.tolist() == [[0, 1, 2], [9, 10, 11]]
    kept = segmentation.largest(seg, 2, keep=1)  # the target's segment stays however small
    assert kept.labels.tolist() == [[-1, -1, -1, 0, -1, -1, -1, 1, 1, 1, 1]] and kept.counts.tolist() == [1, 4]
    assert segmentation.largest(seg, 4) is seg
    with pytest.raises(ValueError, match="positive"):
        segmentation.largest(seg, 0)


def test_a_target_too_small_to_cluster_is_the_segment_of_its_pixels(scene_obs):
    from gp3jax.planning.segmented_planner import pointed_segment

    scene, obs = scene_obs
    seg = segmentation.segment(obs.depth, obs.intrinsics, obs.cam_pos, obs.cam_quat, scene.shelf)
    lost = seg.labels.copy()
    lost[obs.ids == scene.target] = -1  # as if its glimpse were too small to be a cluster
    blind = segmentation.Segmentation(labels=lost, centroids=seg.centroids, counts=seg.counts)
    got, t = pointed_segment(blind, obs, scene.target)
    assert t == seg.num_segments and got.num_segments == seg.num_segments + 1
    assert np.array_equal(got.labels == t, obs.ids == scene.target) and got.counts[t] > 0
    assert np.all(np.isfinite(got.centroids[t])) and 0 < got.centroids[t][1] < scene.shelf.depth
    assert pointed_segment(blind, obs, scene.num_objects + 5) == (blind, -1)  # an object no pixel shows
    # More segments than slots and the target in none: it gets its pixels' segment first, and keeps it.
    from gp3jax.planning.segmented_planner import fit_segments, target_segment

    slots = seg.num_segments - 2
    fit, t = fit_segments(blind, obs, scene.target, slots)
    assert fit.num_segments == slots and 0 <= t < slots
    assert t == target_segment(fit.labels, obs.ids, scene.target)
    assert np.array_equal(fit.labels == t, obs.ids == scene.target)
    assert fit_segments(seg, obs, scene.target, seg.num_segments + 3)[0] is seg  # room: nothing changes


@pytest.mark.slow  # compiles a search (tiny networks)
def test_a_file_plans_as_the_observation_in_memory(tmp_path, scene_obs, tiny_planner):
    scene, obs = scene_obs
    cloud = pointcloud.cloud_from_observation(obs, scene.shelf, num_points=128, num_slots=12, seed=3, samples=1)
    want = tiny_planner.plan(cloud, scene.target, seed=3)
    path = observation_file.save(str(tmp_path / "o.npz"), obs, scene.shelf, masks=obs.ids)
    got = observed_plan.plan_observation(observation_file.load(path), scene.target, tiny_planner, num_points=128, seed=3)
    assert (got.plan.objects, got.plan.views, got.plan.target_view, got.plan.found) == (
        want.objects, want.views, want.target_view, want.found)
    assert got.plan.value == pytest.approx(want.value)
    d = json.loads(json.dumps(got.to_dict(tiny_planner.angles)))
    if want.found:
        assert [m["object"] for m in d["moves"]] == want.objects + [scene.target]
        last = d["moves"][-1]
        assert last["is_target"] and np.isclose(np.linalg.norm(last["approach"]["direction"]), 1.0, atol=1e-4)
        assert 0 < last["approach"]["opening"] <= 0.085 and last["approach"]["start"][1] < 0


@pytest.mark.slow  # compiles a search unless the round trip test ran first
def test_the_closed_loop_plans_on_depth_segmentation(scene_obs, tiny_planner):
    from gp3jax.planning.segmented_planner import SegmentingPlanner

    scene, _ = scene_obs
    seg_planner = SegmentingPlanner(tiny_planner, scene, noise=sensing.DepthNoise(), num_points=128)
    result = episode.run_episode(scene, seg_planner, max_moves=2, num_points=128, noise=sensing.DepthNoise())
    assert result.pick_and_places <= 2 and seg_planner.last["segments"] >= 10
    assert all(0 <= o < scene.num_objects for o, _ in result.moves)
