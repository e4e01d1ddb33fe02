"""The UR5e arm executor of the robosuite LateralShelf environment: reach, relocations with robosuite's 2F-85 and
with the box gripper against the floating box gripper, and bad input. CPU MuJoCo only (no rendering)."""

from __future__ import annotations

import numpy as np
import pytest

from gp3jax.execution.grasp_world import plan_approach
from gp3jax.execution.physical import PhysicalExecutor
from gp3jax.world import oracle, scenes
from gp3jax.world.geometry import PAPER_ANGLES

pytestmark = [pytest.mark.robosuite, pytest.mark.slow]

robosuite_env = pytest.importorskip("gp3jax.execution.robosuite_env")
if robosuite_env.version_problem() is not None:
    pytest.skip(robosuite_env.version_problem(), allow_module_level=True)

from gp3jax.execution.arm import IK_TOL, ArmExecutor  # noqa: E402
from gp3jax.execution.robosuite_env import quat_to_mat  # noqa: E402


@pytest.fixture(scope="module")
def scene():
    return scenes.sample(2, 0)


@pytest.fixture(scope="module")
def arm(scene):
    return ArmExecutor(scene)


CLEAR_MOVE = (4, 6)
"""Scene 2/0: object 4 from the +30 deg viewpoint, an approach the oracle finds clear of every object and the 2F-85's
wider fingers clear too."""


def test_arm_starts_at_ready_and_reaches_every_approach_line(arm, scene) -> None:
    pos, rot = arm._ready_pose()
    now, now_rot = arm._hand_shelf()
    assert np.linalg.norm(now - pos) < 0.005
    assert np.abs(now_rot - rot).max() < 0.02
    q_ready = arm._q_goal.copy()
    for j in range(scene.num_objects):
        for k in range(len(PAPER_ANGLES)):
            try:
                plan = plan_approach(arm.rm, j, k)
            except ValueError:
                continue
            line_rot = quat_to_mat(plan.mocap_quat)
            path = arm.hand_path(plan)
            q = q_ready
            for a in np.linspace(0.0, 1.0, 8):  # READY to the line's start, then along the line
                q, ep, er = arm.ik(pos + a * (path[0] - pos), (1 - a) * rot + a * line_rot if a in (0, 1) else
                                   line_rot, q)
            for p in path[::10]:
                q, ep, er = arm.ik(p, line_rot, q)
                assert ep < IK_TOL and er < IK_TOL, f"object {j}, view {k}: IK misses {p} by {ep:.4f} m"


def test_the_ready_posture_is_solved_once_and_the_rotation_error_is_the_columns_cross_products(arm) -> None:
    from gp3jax.execution import arm as arm_execute

    # A second executor of another scene takes the posture solved for the first: same mount, same ready pose.
    solved = len(arm_execute._READY_POSTURES)
    again = ArmExecutor(scenes.sample(1, 3))
    assert len(arm_execute._READY_POSTURES) == solved
    np.testing.assert_array_equal(again._q_goal, arm._q_goal)
    pos, rot = arm._ready_pose()
    q = arm._solve_ready(pos, rot, np.asarray(arm.env.robots[0].init_qpos, np.float64))
    np.testing.assert_allclose(q, arm._q_goal, atol=1e-9)
    rng = np.random.default_rng(1)
    for _ in range(5):
        a, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        b, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        ref = 0.5 * sum(np.cross(a[:, i], b[:, i]) for i in range(3))
        np.testing.assert_allclose(arm_execute._rotation_error(a, b), ref, atol=1e-12)


def test_arm_relocates_a_clear_object(arm, scene) -> None:
    j, k = CLEAR_MOVE
    present = np.ones(scene.num_objects, bool)
    assert oracle.prehensile_views(oracle.pair_table(scene), present)[j, k]
    before = arm.object_positions()
    out = arm(scene, present, j, k)
    assert out.grasped and out.collided == ()
    assert arm.reached[-1] and arm.tracking[-1] < 0.005
    assert arm.records[-1].steps > 100
    after = arm.object_positions()
    others = np.arange(scene.num_objects) != j
    assert np.linalg.norm(after[others, :2] - before[others, :2], axis=-1).max() < 0.01
    # The object is gone from the shelf, and from the world the planner observes.
    assert arm.current_scene().objects[j].x > 5.0
    assert arm.world.object_positions()[j, 2] < -1.0
    assert np.allclose(arm.world.object_positions()[others], after[others], atol=1e-6)
    # A second move of the same object has nothing left to do.
    again = arm(scene, ~np.eye(scene.num_objects, dtype=bool)[j], j, k)
    assert again.grasped and again.collided == () and arm.records[-1].steps == 0


def test_arm_rejects_bad_moves(arm, scene) -> None:
    with pytest.raises(ValueError, match="another scene"):
        arm(scenes.sample(2, 1), np.ones(12, bool), 0, 0)
    with pytest.raises(ValueError, match="outside"):
        arm(scene, np.ones(scene.num_objects, bool), scene.num_objects, 0)
    with pytest.raises(ValueError, match="outside"):
        arm(scene, np.ones(scene.num_objects, bool), 0, 7)
    with pytest.raises(ValueError, match="no frames"):
        arm.save_frames("/nonexistent/strip.png")


def test_box_gripper_on_the_arm_does_what_the_floating_one_does(scene) -> None:
    # Scene 2/0's oracle plan: three blockers, then the target deep in the shelf (y = 0.29 m of 0.35 m), where
    # the forearm must pass under the shelf's top board.
    moves = [(4, 0), (11, 6), (2, 5), (scene.target, 0)]
    arm, floating = ArmExecutor(scene, gripper="box"), PhysicalExecutor(scene)
    present = np.ones(scene.num_objects, bool)
    for j, k in moves:
        out, want = arm(scene, present, j, k), floating(scene, present, j, k)
        assert (out.grasped, out.collided) == (want.grasped, want.collided) == (True, ()), (j, k)
        assert arm.reached[-1] and arm.tracking[-1] < 0.005
        present[j] = False
    assert np.allclose(arm.object_positions()[present, :2], floating.world.object_positions()[present, :2],
                       atol=0.005)


def test_2f85_on_the_arm_preshapes_its_fingers_and_moves_as_the_floating_one(scene) -> None:
    from gp3jax.execution import gripper_2f85

    arm, floating = ArmExecutor(scene, gripper="robotiq"), PhysicalExecutor(scene, gripper="robotiq")
    m, d = arm.env.sim.model._model, arm.env.sim.data._data
    drivers = [m.jnt_qposadr[m.joint(f"gripper0_right_{n}").id] for n in gripper_2f85.DRIVERS]
    # The preshape is one absolute action, and the fingers reach it: the driver angles of the object's preshape
    # (a narrow object: the pads partly open), then the closing ramp closes further.
    plans = [plan_approach(arm.rm, j, 3) for j in range(scene.num_objects)]
    plan = next(p for p in plans if 0.05 < p.ctrl[0, 0] < 0.6)
    hold, closing = arm._actions(plan)
    for _ in range(20):
        arm._step(arm._q_goal, hold, None, -1)
    np.testing.assert_allclose(d.qpos[drivers], plan.ctrl[0], atol=0.02)
    assert closing[0] == pytest.approx(hold) and closing[-1] > hold + 0.2
    j, k = CLEAR_MOVE  # the one approach of this scene clear for the 2F-85 (a wide object: fully open)
    present = np.ones(scene.num_objects, bool)
    out, want = arm(scene, present, j, k), floating(scene, present, j, k)
    assert (out.grasped, out.collided) == (want.grasped, want.collided) == (True, ())
    assert arm.reached[-1] and arm.tracking[-1] < 0.005


def test_unknown_gripper_is_a_clear_error(scene) -> None:
    with pytest.raises(ValueError, match="unknown gripper"):
        ArmExecutor(scene, gripper="suction")


def test_frames_of_a_move(scene, tmp_path) -> None:
    problem = robosuite_env.rendering_problem()
    if problem:
        pytest.skip(f"no offscreen rendering: {problem}")
    arm = ArmExecutor(scene, gripper="box", render_camera=robosuite_env.OVERVIEW_CAMERA, frame_every=20,
                      frame_size=64)
    arm(scene, np.ones(scene.num_objects, bool), *CLEAR_MOVE)
    assert len(arm.frames.images) >= 5
    first, last = arm.frames.images[0], arm.frames.images[-1]
    assert first.shape == (64, 64, 3) and np.abs(first.astype(int) - last.astype(int)).mean() > 1.0
    import matplotlib.image

    strip = matplotlib.image.imread(arm.save_frames(str(tmp_path / "strip.png"), columns=4))
    assert strip.shape[0] % 64 == 0 and strip.shape[1] == 4 * 64


def test_allowed_moves_keep_the_forearm_off_the_shelf_and_the_wrist_off_objects() -> None:
    from gp3jax.evaluation import worker
    from gp3jax.evaluation.harness import EvalConfig

    # Scenario 1, episode 43 of the UR5e's Table I: taking the target (6) from +30 deg pressed the forearm on the
    # shelf's side board (the hand left its line by 0.14 m, the grasp failed); from +20 deg it came out.
    cfg = EvalConfig(scenarios=(1,), episodes=1, planners=("gp3",), executor="robosuite", gripper="robotiq")
    scene = worker.make_scene(cfg, 1, 43)
    arm = ArmExecutor(scene, seed=43)
    n, k = scene.num_objects, len(PAPER_ANGLES)
    present = np.ones(n, bool)
    table = arm.allowed_moves(present, PAPER_ANGLES)
    assert table.shape == (n, n, k) and table.dtype == bool
    assert not table[6, 6, 6] and table[6, 6, 5]
    # Pairs: the arm's links pass objects the gripper's corridor misses, on some moves, never on all.
    pairs = ~table & ~np.eye(n, dtype=bool)[:, :, None]
    assert 0 < pairs.sum() < n * (n - 1) * k / 2
    present[6] = False
    assert arm.allowed_moves(present, PAPER_ANGLES)[6].all()  # no limits on an object that is gone
