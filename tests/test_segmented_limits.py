"""A robot's limits on the moves reach GP3 on depth segmentation: the executor's table over true objects is mapped
through the segments' owners, and the episode hands it to the segmenting planner."""

import numpy as np

from gp3jax.evaluation import episode
from gp3jax.planning.config import PlannerConfig
from gp3jax.planning.planner import PlanResult
from gp3jax.planning.segmented_planner import SegmentingPlanner, segment_allowed
from gp3jax.world import scenes
from gp3jax.world.geometry import REAL_ANGLES


def test_the_table_is_mapped_through_the_owners():
    rng = np.random.default_rng(0)
    allowed = rng.random((4, 4, 3)) > 0.4
    owners = np.array([2, 0, -1, 2])  # segments 0 and 3 are parts of object 2, segment 2 is shelf
    got = segment_allowed(allowed, owners)
    assert got.shape == (4, 4, 3) and got.dtype == bool
    for a in range(4):
        for b in range(4):
            if owners[a] < 0 or owners[b] < 0:
                assert got[a, b].all()
            else:
                np.testing.assert_array_equal(got[a, b], allowed[owners[a], owners[b]])
    np.testing.assert_array_equal(got[0, 3], allowed[2, 2])  # two parts of one object: its own move


class _Recorder:
    """A network planner's stand-in that records what it is given and grasps the target from viewpoint 1."""

    needs_scene = False
    takes_allowed = True

    def __init__(self, angles, slots=16):
        self.angles = tuple(angles)
        self.config = PlannerConfig(num_slots=slots, cloud_samples=1)
        self.given = []

    def plan(self, cloud, target, seed=0, allowed=None):
        self.given.append(allowed)
        return PlanResult(objects=[], views=[], target_view=1, found=True, value=1.0, stats={})


class _Limited:
    """The kinematic executor on a robot whose allowed-move table is `table` (and which counts its calls)."""

    def __init__(self, table):
        self.table, self.calls = table, 0

    def __call__(self, scene, present, obj, view, angles):
        return episode.kinematic_executor(scene, present, obj, view, angles)

    def allowed_moves(self, present, angles):
        self.calls += 1
        return self.table


def test_the_episode_gives_the_segmenting_planner_the_robots_limits():
    scene = scenes.real_setting(1, 3)
    inner = _Recorder(REAL_ANGLES)
    seg = SegmentingPlanner(inner, scene, num_points=128)
    assert seg.takes_allowed
    n, k = scene.num_objects, len(REAL_ANGLES)
    table = np.ones((n, n, k), bool)
    table[scene.target, :, 0] = False  # the arm cannot take the target from the first viewpoint
    table[(scene.target + 1) % n, scene.target, 2] = False
    executor = _Limited(table)
    episode.run_episode(scene, seg, executor=executor, max_moves=1, num_points=128)
    assert executor.calls == 1 and inner.given[0] is not None
    owners = np.array(seg.last["owners"])
    np.testing.assert_array_equal(inner.given[0], segment_allowed(table, owners))
    t = seg.last["target_segment"]
    assert not inner.given[0][t, owners >= 0, 0].any()  # the target's segment keeps the target's limit
    episode.run_episode(scene, seg, executor=_Limited(table), max_moves=1, num_points=128, robot_limits=False)
    assert inner.given[-1] is None
