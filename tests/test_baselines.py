"""Baselines on hand-built scenes: cylinder estimates, the VFH histogram's free/blocked answers and the blocker
choice of [5] and ROTS, and the ψ angle choice."""

import numpy as np
import pytest

from gp3jax.evaluation import episode
from gp3jax.perception import pointcloud, sensing
from gp3jax.planning.baselines import BaselinePlanner, OraclePsi, psi_view, rots, vfh
from gp3jax.planning.baselines.estimate import Cylinders, estimate_cylinders
from gp3jax.types import ObjectSpec, SceneSpec, ShelfSpec
from gp3jax.world.geometry import PAPER_ANGLES, viewpoint_xy

SHELF = ShelfSpec()
VIEWS = viewpoint_xy(SHELF, PAPER_ANGLES)
# The target (0) behind one cylinder (1), a box off to the side (2).
BLOCKED = (ObjectSpec("cylinder", 0.0, 0.28, 0.0, (0.03, 0.03), 0.15, round=True),
           ObjectSpec("cylinder", 0.0, 0.15, 0.0, (0.03, 0.03), 0.15, round=True),
           ObjectSpec("square", 0.2, 0.2, 0.3, (0.05, 0.05), 0.15))


def _cyl(rows):
    c = np.array([[x, y] for x, y, _ in rows], float)
    return Cylinders(centre=c, radius=np.array([r for *_, r in rows]), seen=np.ones(len(rows), bool),
                     points=np.full(len(rows), 50))


def _wall():
    """A target at the back behind a row of five cylinders covering every approach, plus a far object."""
    rows = [(0.0, 0.30, 0.03)] + [(x, 0.12, 0.03) for x in (-0.16, -0.08, 0.0, 0.08, 0.16)] + [(0.22, 0.08, 0.03)]
    return _cyl(rows)


def test_histogram_free_and_blocked():
    cyl = _wall()
    present = np.ones(7, bool)
    far = vfh.histogram(cyl, 6, present, VIEWS, SHELF)
    assert far.free.any()
    h = vfh.histogram(cyl, 0, present, VIEWS, SHELF)
    assert not h.free.any()
    # Only the row blocks the target; the far object never covers its approach.
    assert not h.covers[:, 6].any() and h.covers[:, 1:6].any(0).sum() >= 3
    alone = present.copy()
    alone[1:6] = False
    assert vfh.histogram(cyl, 0, alone, VIEWS, SHELF).free.any()


def test_lee_relocates_the_blocker_of_the_best_direction():
    cyl = _wall()
    present = np.ones(7, bool)
    chain = vfh.relocation_chain(cyl, 0, present, VIEWS, SHELF)
    assert chain[-1][0] == 0
    first, k = chain[0]
    assert first in range(1, 6)
    h = vfh.histogram(cyl, 0, present, VIEWS, SHELF)
    assert h.covers[chain[-1][1], first] or len(chain) > 2


def test_rots_finds_a_minimal_removal_set():
    cyl = _wall()
    moves, expansions, _ = rots.search(cyl, 0, np.ones(7, bool), VIEWS, SHELF)
    assert moves is not None and moves[-1][0] == 0
    removed = [m for m, _ in moves[:-1]]
    now = np.ones(7, bool)
    now[removed] = False
    assert vfh.reachable(cyl, 0, now, VIEWS, SHELF)
    # Every relocation was reachable when made, and no shorter such sequence exists (breadth-first check).
    now = np.ones(7, bool)
    for m, _ in moves[:-1]:
        assert vfh.reachable(cyl, m, now, VIEWS, SHELF)
        now[m] = False
    frontier = [np.ones(7, bool)]
    for _ in range(len(removed)):
        assert not any(vfh.reachable(cyl, 0, f, VIEWS, SHELF) for f in frontier)
        nxt = []
        for f in frontier:
            for i in np.flatnonzero(f):
                if i != 0 and vfh.reachable(cyl, int(i), f, VIEWS, SHELF):
                    g = f.copy()
                    g[i] = False
                    nxt.append(g)
        frontier = nxt


def test_estimates_and_planner_on_a_scene():
    scene = SceneSpec(SHELF, BLOCKED, target=0)
    cloud = pointcloud.cloud_from_observation(sensing.observe(scene), SHELF, num_points=1024, seed=0, num_slots=12)
    cyl = estimate_cylinders(cloud, SHELF, sensing.PAPER_VIEWPOINTS, 12)
    assert cyl.seen[:3].all() and not cyl.seen[3:].any()
    truth = np.array([[o.x, o.y] for o in BLOCKED])
    assert np.abs(cyl.centre[:3] - truth).max() < 0.015
    assert abs(cyl.radius[0] - 0.03) < 0.008
    for method in ("lee", "rots"):
        plan = BaselinePlanner(method, SHELF).plan(cloud, 0)
        assert plan.found and plan.objects[:1] == [1]
        # After the blocker is gone the target is free: an empty plan with a target view.
        plan = BaselinePlanner(method, SHELF).plan(cloud, 0, removed=np.array([False, True, False]))
        assert plan.found and plan.objects == [] and plan.target_view >= 0


def test_psi_view_picks_a_free_viewpoint():
    scores = np.ones((3, 3, 7), np.float32)
    scores[0, 1, :5] = 0.0  # object 1 blocks object 0 from viewpoints 0..4
    scores[0, 0, 6] = 0.0  # object 0 cannot be grasped from viewpoint 6
    assert psi_view(scores, np.ones(3, bool), 0) == 5
    assert psi_view(scores, np.array([True, False, True]), 0) in range(6)


def test_bad_baseline_input():
    with pytest.raises(ValueError, match="unknown baseline"):
        BaselinePlanner("astar")
    with pytest.raises(ValueError, match="cloud"):
        BaselinePlanner("lee").plan(None, 0)


def test_baselines_run_in_run_episode():
    from gp3jax.world import scenes

    scene = scenes.sample(2, 3, num_objects=6)
    for psi in (None, OraclePsi(scene)):
        result = episode.run_episode(scene, BaselinePlanner("rots", scene.shelf, psi=psi), max_moves=6)
        assert result.pick_and_places >= 1 and result.reason


def test_psi_view_without_a_free_viewpoint_takes_the_fewest_predicted_touches():
    from gp3jax.planning.baselines import psi_view

    scores = np.ones((3, 3, 4), np.float32)  # [j, i, k]
    scores[0, 1, :] = 0.0  # object 1 blocks object 0 from every viewpoint
    scores[0, 2, [0, 1, 3]] = 0.0  # object 2 blocks it too, except from viewpoint 2
    present = np.ones(3, bool)
    assert psi_view(scores, present, 0) == 2
    scores[0, 1, 3] = 1.0  # now viewpoint 3 has one blocker as well: the larger worst-case score decides
    scores[0, 2, 3] = 0.4
    assert psi_view(scores, present, 0) == 3


@pytest.mark.slow
def test_network_psi_scores_only_the_rows_asked_for_and_equal_the_full_table():
    import jax

    from gp3jax.nets import prehensile
    from gp3jax.planning.baselines import NetworkPsi
    from tiny_nets import TINY

    scene = SceneSpec(SHELF, BLOCKED, target=0)
    cloud = pointcloud.cloud_from_observation(sensing.observe(scene), SHELF, num_points=256, seed=0, num_slots=12)
    psi = NetworkPsi((prehensile.init(jax.random.key(0), TINY), TINY), sensing.PAPER_VIEWPOINTS, SHELF, 12)
    removed = np.zeros(3, bool)
    full = psi(cloud, removed)
    some = psi(cloud, removed, rows=[1, 0, 1])
    assert full.shape == some.shape == (12, 12, 7) and np.isfinite(full).all()
    np.testing.assert_allclose(some[[0, 1]], full[[0, 1]], rtol=1e-5, atol=1e-6)
    assert np.isnan(some[2:]).all()
    plan = BaselinePlanner("lee", SHELF, psi=psi).plan(cloud, 0)
    assert plan.found and plan.objects[:1] == [1] and 0 <= plan.views[0] < 7
