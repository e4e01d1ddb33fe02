"""The physical executor on hand-built scenes: it runs exactly `grasp_world.plan_approach`'s motion, a free
approach takes the object out without collisions, a blocked one counts the blocker, and the world keeps pushes
between moves (the next move is planned for the pushed pose)."""

import numpy as np
import pytest

from data_gen.rollout import CpuRollouts
from gp3jax.execution import gripper_2f85
from gp3jax.execution.grasp_world import GRASP_DEPTH, SQUEEZE, build_rollout_model, plan_approach
from gp3jax.execution.physical import PhysicalExecutor
from gp3jax.types import ObjectSpec, SceneSpec, ShelfSpec
from gp3jax.world import model as world_mod, oracle
from gp3jax.world.geometry import footprint, grip_width, narrowest_width

FRONT = 3  # index of the 0-degree viewpoint


def _scene(x0: float = 0.0) -> SceneSpec:
    # Object 0 at x0 in front of object 2 on the straight 0-degree line; object 1 well off to the side.
    objs = (ObjectSpec("cylinder", x0, 0.15, 0.0, (0.03, 0.03), 0.15, round=True),
            ObjectSpec("square", 0.2, 0.15, 0.3, (0.05, 0.05), 0.15),
            ObjectSpec("cylinder", 0.0, 0.28, 0.0, (0.03, 0.03), 0.15, round=True))
    return SceneSpec(ShelfSpec(), objs, target=2)


def test_motion_is_the_labelled_rollout():
    scene = _scene()
    ex = PhysicalExecutor(scene)
    now = ex.current_scene()  # the settled poses, within a millimetre of the spec's
    out = ex(scene, np.ones(3, bool), 0, FRONT)
    rm = build_rollout_model(scene)
    plan = plan_approach(rm, 0, FRONT, scene=now)
    np.testing.assert_array_equal(ex.last_mocap, plan.mocap_pos)
    np.testing.assert_array_equal(ex.last_ctrl, plan.ctrl)
    np.testing.assert_array_equal(ex.last_plan.mocap_quat, plan.mocap_quat)
    labelled = plan_approach(rm, 0, FRONT)  # what data generation runs, from the spec's poses
    assert labelled.num_steps == plan.num_steps
    np.testing.assert_allclose(ex.last_mocap, labelled.mocap_pos, atol=1e-3)
    np.testing.assert_allclose(ex.last_ctrl, labelled.ctrl, atol=1e-9)
    assert ex.world.model.opt.timestep == rm.model.opt.timestep
    # Same world, same motion: data generation's rollout sees the same outcome.
    rollout = CpuRollouts(scene).simulate(0, FRONT)
    assert out.grasped == rollout["held"]
    assert not rollout["touched_gripper"][1:].any()


def test_free_approach_takes_the_object_out():
    scene = _scene()
    table = oracle.pair_table(scene)
    assert table[0, :, FRONT].all() and not table[2, 0, FRONT]  # the geometry the test relies on
    ex = PhysicalExecutor(scene)
    free = ex(scene, np.ones(3, bool), 0, FRONT)
    assert free.grasped and free.collided == ()
    assert ex.records[0].touched == () and max(ex.records[0].displacement[1:]) < 0.01
    assert ex.world.object_positions()[0, 2] < world_mod.RELOCATED_AT[2] + 1.0  # taken away
    # With 0 gone the target's approach is free too.
    out = ex(scene, np.array([False, True, True]), 2, FRONT)
    assert out.grasped and out.collided == ()
    assert not ex.records[-1].unstable


def test_blocked_approach_counts_the_blocker():
    scene = _scene()
    ex = PhysicalExecutor(scene)
    blocked = ex(scene, np.ones(3, bool), 2, FRONT)
    assert 0 in blocked.collided and 1 not in blocked.collided
    assert 0 in ex.records[0].touched and ex.records[0].displacement[0] > 0.01
    # The gripper ran into the blocker head on: a finger collision (and a failed grasp, if the target stayed).
    rec = ex.records[0]
    causes = dict(zip(rec.collided, rec.causes))
    assert causes[0] == "finger" and len(rec.causes) == len(rec.collided)
    assert causes.get(2, "grasp") == "grasp" and rec.to_dict()["causes"] == list(rec.causes)


def test_collision_causes_follow_their_precedence():
    from gp3jax.execution.physical import collision_causes

    hit = np.array([True, False, False, False, False])
    none = np.zeros(5, bool)
    by_carried = np.array([False, True, False, False, False])
    # Object 0 touched by the arm and a finger: the arm; 1 by the carried object; 3 moved untouched: pushed; the
    # moved object 4 stayed: a failed grasp.
    assert collision_causes(4, False, (0, 1, 3, 4), hit, hit, by_carried) == ("arm", "carried", "pushed", "grasp")
    assert collision_causes(4, True, (0,), None, hit, none) == ("finger",)


def test_pushes_persist_and_moves_follow_them():
    scene = _scene(0.06)  # the target's fingers clip object 0 and shove it deeper into the shelf
    assert not oracle.pair_table(scene)[2, 0, FRONT]
    ex = PhysicalExecutor(scene)
    out = ex(scene, np.ones(3, bool), 2, FRONT)
    assert out.collided == (0,) and out.grasped
    pushed = ex.world.object_positions()[0]
    assert np.linalg.norm(pushed[:2] - [0.06, 0.15]) > 0.05 and 0 < pushed[1] < scene.shelf.depth
    now = ex.current_scene().objects[0]
    np.testing.assert_allclose([now.x, now.y], pushed[:2])
    # The next move of object 0 approaches where it is now, not where the scene put it.
    again = ex(scene, np.array([True, True, False]), 0, FRONT)
    np.testing.assert_allclose(ex.last_plan.grasp_xy, pushed[:2])
    assert again.grasped and again.collided == ()


def test_bad_moves():
    scene = _scene()
    ex = PhysicalExecutor(scene)
    with pytest.raises(ValueError, match="outside"):
        ex(scene, np.ones(3, bool), 5, FRONT)
    with pytest.raises(ValueError, match="another scene"):
        ex(_scene(0.1), np.ones(3, bool), 0, FRONT)
    with pytest.raises(ValueError, match="unknown gripper"):
        PhysicalExecutor(scene, gripper="hand")


def test_robotiq_option_runs_the_same_grasp_point_motion():
    scene = _scene()
    ex = PhysicalExecutor(scene, gripper="robotiq")
    now = ex.current_scene()
    out = ex(scene, np.ones(3, bool), 0, FRONT)
    assert out.grasped and out.collided == ()
    box = plan_approach(build_rollout_model(scene, timestep=ex.world.model.opt.timestep), 0, FRONT, scene=now)
    plan = ex.last_plan
    np.testing.assert_allclose(plan.direction, box.direction, atol=1e-12)
    # The grasp point runs along the box gripper's line and stops at the object's centre, as the box's does.
    grasp = ex.last_mocap[:, :2] + ex.last_grasp_depth * plan.direction
    rel = grasp - box.grasp_xy
    off_line = rel[:, 0] * box.direction[1] - rel[:, 1] * box.direction[0]
    np.testing.assert_allclose(off_line, 0.0, atol=1e-9)
    np.testing.assert_allclose(grasp[plan.close_step], box.grasp_xy, atol=1e-9)
    np.testing.assert_allclose(box.mocap_pos[box.close_step, :2] + GRASP_DEPTH * box.direction, box.grasp_xy,
                               atol=1e-9)
    # The fingers start at the preshape of the object's width (driver targets set directly), then close on it.
    width = float(grip_width(footprint(now.objects[0], scene.sides), plan.direction))
    np.testing.assert_allclose(ex.last_ctrl[0], gripper_2f85.preshape_targets(width), atol=1e-12)
    om = gripper_2f85.opening_map()
    narrowest = float(narrowest_width(footprint(now.objects[0], scene.sides)))
    assert narrowest < width  # the 20-gon is met vertex to vertex
    np.testing.assert_allclose(ex.last_ctrl[-1], om.joint_target(narrowest - SQUEEZE))
    assert ex.last_grasp_depth == pytest.approx(om.pad_depth(om.joint_target(width)))


def test_the_2f85_holds_a_box_met_corner_first():
    # A square 25 degrees off the approach is 0.064 m across the fingers but 0.05 m at its narrowest: the closing
    # pads turn it until a face lies on them, and it comes out held only because they squeeze inside 0.05 m.
    objs = (ObjectSpec("square", 0.0, 0.15, np.radians(25), (0.05, 0.05), 0.15),)
    scene = SceneSpec(ShelfSpec(), objs, target=0)
    ex = PhysicalExecutor(scene, gripper="robotiq")
    out = ex(scene, np.ones(1, bool), 0, FRONT)
    poly = footprint(objs[0], scene.sides)
    assert float(grip_width(poly, ex.last_plan.direction)) > 0.06
    om = gripper_2f85.opening_map()
    np.testing.assert_allclose(ex.last_ctrl[-1], om.joint_target(0.05 - SQUEEZE), atol=1e-9)
    assert out.grasped and out.collided == ()


def test_an_episode_whose_target_no_viewpoint_sees_ends_unsolved_without_planning():
    import dataclasses
    from types import SimpleNamespace

    from gp3jax.evaluation.episode import run_episode

    scene = _scene()
    # The target stands outside the shelf, behind the back board: no camera sees it.
    hidden = dataclasses.replace(scene.objects[0], y=scene.shelf.depth + 0.3)
    scene = dataclasses.replace(scene, objects=(hidden,) + scene.objects[1:], target=0)

    class NeverPlans:
        angles = (-10.0, 0.0, 10.0)
        needs_scene = False
        config = SimpleNamespace(num_slots=4, cloud_samples=1)

        def plan(self, *args, **kwargs):
            raise AssertionError("planned for a target nobody sees")

    result = run_episode(scene, NeverPlans(), num_points=128)
    assert not result.success and result.reason == "target not seen" and result.moves == []
