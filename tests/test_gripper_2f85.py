"""robosuite's 2F-85 measured from its MuJoCo model: the preshape opens the pads to the object's width plus the
margin (and the joint target gives that opening in MuJoCo), the measured footprint covers every collision geom's
top view, and an object wider than the full opening is neither planned as graspable nor accepted by the
preshape."""

import mujoco
import numpy as np
import pytest

from gp3jax.execution import gripper_2f85 as g85
from gp3jax.types import ObjectSpec, SceneSpec, ShelfSpec
from gp3jax.world import oracle
from gp3jax.world.geometry import ROBOTIQ_2F85, corridor_half_width

WIDTHS = (0.02, 0.03, 0.045, 0.06, 0.07, 0.08)


@pytest.fixture(scope="module")
def gripper():
    return g85.load()


def _pad_faces_gap(g):
    """Gap (m) between the pads' inner faces, from the pad boxes' corners as MuJoCo places them."""
    corners = np.stack(np.meshgrid([-1, 1], [-1, 1], [-1, 1]), -1).reshape(-1, 3)
    y = [(g.data.geom_xpos[p] + (corners * g.model.geom_size[p]) @ g.data.geom_xmat[p].reshape(3, 3).T)[:, 1]
         for p in g.pads]
    left, right = sorted(y, key=lambda v: v.mean())
    return float(right.min() - left.max())


def test_preshape_is_width_plus_margin_and_its_target_opens_that_far(gripper):
    om = g85.opening_map()
    assert 0.084 < om.max_opening < 0.087 and om.min_opening < 0.002
    for w in WIDTHS:
        opening = g85.preshape_opening(w)
        assert opening == pytest.approx(min(w + g85.PRESHAPE_MARGIN, om.max_opening), abs=1e-12)
        assert om.min_opening <= opening <= om.max_opening
        target = g85.preshape_targets(w)
        assert target.shape == (2,) and np.all((target >= 0) & (target <= g85.DRIVER_RANGE[1]))
        gripper.pose(float(target[0]))
        assert _pad_faces_gap(gripper) == pytest.approx(opening, abs=1e-3)
        # The linkage keeps the pads parallel to the closing axis' normal plane.
        for p in gripper.pads:
            assert abs(abs(gripper.data.geom_xmat[p].reshape(3, 3)[1, 1]) - 1.0) < 1e-9
    # A smaller margin opens less, never past the full opening.
    assert g85.preshape_opening(0.04, margin=0.005) == pytest.approx(0.045)
    assert g85.preshape_opening(0.08) == pytest.approx(om.max_opening)
    gripper.pose(0.0)


def test_footprint_covers_every_collision_geom_in_the_top_view(gripper):
    m, d = gripper.model, gripper.data
    collide = np.zeros(6, np.uint8)
    collide[0] = 1  # robosuite's collision geoms are group 0, its visual ones group 1
    assert set(m.geom_group[gripper.collision_geoms]) == {0}
    for w in WIDTHS:
        fp = g85.footprint(w)
        assert fp.opening == pytest.approx(g85.preshape_opening(w), abs=1e-5)
        assert fp.half_width > fp.opening / 2 + ROBOTIQ_2F85.finger  # wider than the paper's footprint
        gripper.pose(fp.angle)
        v = gripper.collision_vertices()
        assert np.abs(v[:, 1]).max() <= fp.half_width + 1e-12
        assert v[:, 2].max() <= fp.grasp_depth + fp.reach + 1e-12
        # Independently of the vertices: rays along the approach just outside the corridor's sides, and across
        # it just past its far end, miss every collision geom; just inside the side some hit.
        hits_inside = 0
        geomid = np.zeros(1, np.int32)
        for x in np.linspace(-0.03, 0.03, 31):
            for side in (-1.0, 1.0):
                for dy, want_miss in ((1e-4, True), (-2e-3, False)):
                    dist = mujoco.mj_ray(m, d, np.array([x, side * (fp.half_width + dy), -0.5]),
                                         np.array([0.0, 0.0, 1.0]), collide, 1, -1, geomid)
                    if want_miss:
                        assert dist < 0, (w, x, side, m.geom(geomid[0]).name)
                    else:
                        hits_inside += dist >= 0
            dist = mujoco.mj_ray(m, d, np.array([x, -0.5, fp.grasp_depth + fp.reach + 1e-4]),
                                 np.array([0.0, 1.0, 0.0]), collide, 1, -1, geomid)
            assert dist < 0, (w, x, m.geom(geomid[0]).name)
        assert hits_inside > 0
        # The oracle's corridor with the measured spec is exactly this footprint.
        spec = g85.footprint_spec(w)
        assert float(corridor_half_width(np.array(w), spec)) == pytest.approx(fp.half_width, abs=1e-12)
        assert spec.overshoot == pytest.approx(fp.reach)
    # One spec for several widths covers each of them.
    spec = g85.footprint_spec(np.array(WIDTHS))
    for w in WIDTHS:
        assert float(corridor_half_width(np.array(w), spec)) >= g85.footprint(w).half_width - 1e-12
    assert ROBOTIQ_2F85 == type(ROBOTIQ_2F85)()  # the paper's default footprint is untouched
    gripper.pose(0.0)


def _wide_scene(side: float) -> SceneSpec:
    objs = (ObjectSpec("square", 0.0, 0.10, 0.0, (side, side), 0.15),
            ObjectSpec("cylinder", 0.2, 0.25, 0.0, (0.025, 0.025), 0.15, round=True))
    return SceneSpec(ShelfSpec(), objs, target=0)


def test_object_wider_than_the_full_opening_is_never_graspable():
    full = g85.opening_map().max_opening
    for spec in (ROBOTIQ_2F85, g85.footprint_spec(np.array(WIDTHS))):
        for side in (full + 0.002, 0.1):
            table = oracle.pair_table(_wide_scene(side), gripper=spec)
            assert not table[0, 0].any()  # from no viewpoint, at any yaw the width is >= side
            assert oracle.min_relocations(table, target=0) == (None, [])
        # The same scene with a narrow front object is graspable: the test above is not vacuous.
        assert oracle.pair_table(_wide_scene(0.04), gripper=spec)[0, 0].any()
    for side in (full + 0.002, 0.1):
        with pytest.raises(ValueError, match=rf"{side:.4f} m wide.*at most {full:.4f} m"):
            g85.preshape_opening(side)
        with pytest.raises(ValueError, match="widest graspable object"):
            g85.preshape_targets(side)
    # Within the grip margin of the full opening the object does not fit either (the oracle's test).
    with pytest.raises(ValueError, match="cannot be grasped"):
        g85.preshape_opening(full - ROBOTIQ_2F85.grip_margin / 2)


def test_bad_input():
    om = g85.opening_map()
    for w in (0.0, -0.01, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="width"):
            g85.preshape_opening(w)
    with pytest.raises(ValueError, match="margins"):
        g85.preshape_opening(0.04, margin=-0.01)
    with pytest.raises(ValueError, match="outside the 2F-85's range"):
        om.joint_target(om.max_opening + 0.001)
    with pytest.raises(ValueError, match="outside the 2F-85's range"):
        g85.linkage_posture(1.0)
    with pytest.raises(ValueError, match="widths"):
        g85.footprint_spec(np.zeros((0,)))


def test_planning_spec_covers_the_measured_footprint_between_its_samples():
    spec = g85.planning_spec()
    assert g85.gripper_spec("robotiq") is spec and g85.gripper_spec("box") == ROBOTIQ_2F85
    rng = np.random.default_rng(0)
    for w in rng.uniform(0.01, 0.08, 12):
        half = float(corridor_half_width(np.array(w), spec))
        assert half >= g85.footprint(w).half_width - 1e-9
        assert half <= g85.footprint(w).half_width + 0.002  # the table is close, not just conservative
    # Much wider than the thin-finger corridor at every width.
    for w in WIDTHS:
        assert corridor_half_width(np.array(w), spec) > corridor_half_width(np.array(w), ROBOTIQ_2F85) + 0.015
    with pytest.raises(ValueError, match="unknown gripper"):
        g85.gripper_spec("parallel")


def test_the_oracle_planner_plans_for_the_gripper_it_is_given():
    from gp3jax.planning.config import PlannerConfig, SearchConfig
    from gp3jax.planning.planner import Planner

    # A neighbour in front of the target, 0.08 m to its side: clear of the thin fingers from straight ahead, not
    # of the 2F-85's.
    objs = (ObjectSpec("cylinder", 0.0, 0.20, 0.0, (0.02, 0.02), 0.15, round=True),
            ObjectSpec("cylinder", 0.08, 0.10, 0.0, (0.02, 0.02), 0.15, round=True))
    scene = SceneSpec(ShelfSpec(), objs, target=0)
    cfg = PlannerConfig(num_slots=4, search=SearchConfig(num_simulations=8))
    free = {}
    for name in ("box", "robotiq"):
        spec = g85.gripper_spec(name)
        table = oracle.pair_table(scene, gripper=spec)
        free[name] = set(np.flatnonzero(table[0, 0] & table[0, 1]).tolist())
        plan = Planner.with_oracle(cfg, gripper=spec).plan(None, 0, scene=scene)
        assert plan.found and plan.objects == []
        assert plan.target_view in free[name]
    assert 3 in free["box"] and 3 not in free["robotiq"] and free["robotiq"]


def test_the_data_generator_labels_with_the_2f85_where_it_differs_from_the_box_gripper():
    from data_gen.rollout import CpuRollouts
    from data_gen.samples import SceneConfig
    from gp3jax.execution.grasp_world import SQUEEZE

    # As in the planner test: straight ahead, the 2F-85's outer finger sweeps the front neighbour, the box's not.
    objs = (ObjectSpec("cylinder", 0.0, 0.20, 0.0, (0.02, 0.02), 0.15, round=True),
            ObjectSpec("cylinder", 0.08, 0.10, 0.0, (0.02, 0.02), 0.15, round=True))
    scene = SceneSpec(ShelfSpec(), objs, target=0)
    box, robotiq = CpuRollouts(scene, hand="box"), CpuRollouts(scene, hand="robotiq")
    assert robotiq.rm.hand == "robotiq" and robotiq.rm.model.opt.timestep == pytest.approx(0.002)
    a, b = box.run(0, 3), robotiq.run(0, 3)
    assert a.held and b.held  # both take the target out
    assert a.labels.tolist() == [1, 1] and b.labels.tolist() == [1, 0]
    assert b.touched_gripper[1] and not a.touched_gripper[1]
    # The labels agree with the oracle of each gripper's footprint.
    assert oracle.pair_table(scene, gripper=g85.gripper_spec("robotiq"))[0, 1, 3] == bool(b.labels[1])
    # The 2F-85's fingers start at the preshape of the target's width (0.04 m across its 20-gon's vertices) and
    # close SQUEEZE inside its narrowest width (across two edges).
    from gp3jax.execution.grasp_world import plan_approach

    plan = plan_approach(robotiq.rm, 0, 3)
    np.testing.assert_allclose(plan.ctrl[0], g85.preshape_targets(0.04), atol=1e-9)
    narrowest = 0.04 * np.cos(np.pi / scene.sides)
    np.testing.assert_allclose(plan.ctrl[-1], g85.opening_map().joint_targets(narrowest - SQUEEZE), atol=1e-9)
    np.testing.assert_allclose(robotiq.rm.finger_pose(plan.ctrl[0])[:2], plan.ctrl[0])
    assert len(robotiq.rm.finger_qpos) == 6
    with pytest.raises(ValueError, match="unknown gripper"):
        SceneConfig(gripper="parallel")
    assert "gripper" not in SceneConfig().to_dict() and SceneConfig(gripper="robotiq").to_dict()["gripper"] == "robotiq"
    # 2F-85 manifests name the grasp rule; labels of an older rule are not read as this one's.
    assert SceneConfig.from_dict(SceneConfig(gripper="robotiq").to_dict()) == SceneConfig(gripper="robotiq")
    assert SceneConfig.from_dict(SceneConfig().to_dict()) == SceneConfig()
    old = {k: v for k, v in SceneConfig(gripper="robotiq").to_dict().items() if k != "grasp"}
    with pytest.raises(ValueError, match="grasp rule"):
        SceneConfig.from_dict(old)


def test_mjx_rollouts_of_the_2f85_build_its_worlds_and_start_at_its_preshape():
    """The MJX path's worlds and inputs (no stepping here: on these CPUs one 2F-85 structure compiles for minutes;
    docs/robot_arm.md gives the measured CPU-vs-MJX comparison)."""
    from data_gen import mjx_backend, mjx_structure
    from data_gen.mjx_backend import RolloutJob
    from data_gen.samples import SceneConfig
    from gp3jax.execution.grasp_world import plan_approach

    objs = (ObjectSpec("square", 0.0, 0.25, 0.0, (0.05, 0.05), 0.16),
            ObjectSpec("square", 0.08, 0.13, 0.0, (0.04, 0.04), 0.15))
    scene = SceneSpec(ShelfSpec(), objs, target=0, scenario=1, seed=1)
    sim = mjx_backend.MjxRollouts(batch_size=4, hand="robotiq", structure_bin=1)
    world = sim.prepare(scene)
    assert world.key[-1] == "robotiq" and world.key[:-1] == mjx_structure.structure_key(world.cpu.rm.scene)
    rm = world.cpu.rm
    assert rm.hand == "robotiq" and len(rm.finger_qpos) == 6 and rm.model.opt.timestep == pytest.approx(0.002)
    j = int(world.slots[0])
    plan = plan_approach(rm, j, 3)
    qpos, pos, quat, ctrl = sim._inputs([world], [RolloutJob(0, j, 3)], [plan])
    np.testing.assert_allclose(qpos[0, rm.finger_qpos], rm.finger_pose(plan.ctrl[0]))
    np.testing.assert_allclose(ctrl[0, :plan.num_steps], plan.ctrl)
    assert sim.host_settings()["hand"] == "robotiq"
    with pytest.raises(ValueError, match="labels with the 'box' gripper"):
        mjx_backend.scene_records(sim, 0, [0], SceneConfig(num_points=64, pairs_per_scene=1, min_objects=2,
                                                               max_objects=2))
    with pytest.raises(ValueError, match="unknown gripper"):
        mjx_backend.MjxRollouts(hand="suction")
