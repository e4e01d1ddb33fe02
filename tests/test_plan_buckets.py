"""`Planner.plan_batch` pads a batch to its bucket (`planner.batch_bucket`) with copies of a real scene: each scene
plans as it does alone, the fallback ladder's scenes included, and every batch size of a bucket runs one compiled
program. Tiny networks on 128-point clouds of three samplings, 3 simulations: a few programs to compile."""

import jax
import numpy as np
import pytest
from tiny_nets import TINY

from gp3jax.nets import prehensile, priority
from gp3jax.perception import pointcloud, sensing
from gp3jax.planning import planner
from gp3jax.planning.config import PlannerConfig, SearchConfig
from gp3jax.world import scenes

SCENES = ((1, 3), (2, 4), (2, 7), (1, 6))
"""(scenario, seed) of the scenes planned; with `unsure_planner`'s ψ the third plans at the first search, the first,
second and fourth at the mean of the samplings and the fourth below the threshold (`test_fallback_rungs`)."""


def _plan(r: planner.PlanResult) -> tuple:
    return r.objects, r.views, r.target_view, r.found, r.threshold, r.pessimism


@pytest.fixture(scope="module")
def unsure_planner():
    """Tiny ψ and φ, ψ's last layer scaled and shifted so that its scores spread about the threshold: scenes plan
    at different rungs of the fallback ladder."""
    psi = prehensile.init(jax.random.key(0), TINY)
    last = sorted(psi["head"])[-1]
    w, b = psi["head"][last]["w"], psi["head"][last]["b"]
    psi = {**psi, "head": {**psi["head"], last: {"w": 8.0 * w, "b": 8.0 * (b + 1.35)}}}
    cfg = PlannerConfig(search=SearchConfig(num_simulations=3, max_depth=4))
    return planner.Planner((psi, TINY), (priority.init(jax.random.key(1), TINY), TINY), cfg)


@pytest.fixture(scope="module")
def clouds_targets():
    clouds, targets = [], []
    for scenario, seed in SCENES:
        spec = scenes.sample(scenario, seed)
        clouds.append(pointcloud.cloud_from_observation(sensing.observe(spec), spec.shelf, num_points=128,
                                                        num_slots=12, samples=3))
        targets.append(spec.target)
    return clouds, targets


@pytest.fixture(scope="module")
def alone(unsure_planner, clouds_targets):
    return [_plan(unsure_planner.plan(c, t)) for c, t in zip(*clouds_targets)]


def test_batch_buckets():
    assert [planner.batch_bucket(b) for b in (1, 2, 3, 4, 5, 17, 200, 256, 1024, 1025, 3000)] == \
        [1, 2, 4, 4, 8, 32, 256, 256, 1024, 2048, 3072]
    # Over devices: each device's share is bucketed, so the batch divides evenly.
    assert [planner.batch_bucket(b, 2) for b in (1, 3, 5, 17)] == [2, 4, 8, 32]
    assert [planner.batch_bucket(b, 3) for b in (1, 4, 7)] == [3, 6, 12]
    with pytest.raises(ValueError, match="at least one scene"):
        planner.batch_bucket(0)


@pytest.mark.slow
def test_fallback_rungs(unsure_planner, alone):
    """The scenes this module plans need the ladder to different depths: the tests below mix them."""
    first, mean, lower = unsure_planner.config.ladder(3)[:3]
    assert [p[4:] for p in alone] == [mean, mean, first, lower]
    assert all(p[3] for p in alone)


@pytest.mark.slow
def test_a_batch_of_3_padded_to_4_plans_each_scene_as_alone(unsure_planner, clouds_targets, alone):
    """Three scenes that need the ladder run padded to 4 with copies of the last, at every search: the second
    search takes all three (bucket 4), the third the last alone."""
    clouds, targets = clouds_targets
    pick = [0, 1, 3]
    batch = unsure_planner.plan_batch([clouds[k] for k in pick], [targets[k] for k in pick])
    assert [_plan(r) for r in batch] == [alone[k] for k in pick]


@pytest.mark.slow
def test_a_batch_mixing_fallback_scenes_plans_each_as_alone_and_compiles_nothing(unsure_planner, clouds_targets,
                                                                                   alone):
    """After a batch of 3 (bucket 4), one of 4 plans each scene as alone, one at the first search, two at the
    second, one at the third, and compiles no program: its first and second searches are bucket 4 again, its third
    the single-scene program."""
    clouds, targets = clouds_targets
    unsure_planner.plan_batch([clouds[k] for k in (0, 1, 3)], [targets[k] for k in (0, 1, 3)])
    compiled = unsure_planner.compiled_programs()
    pick = [2, 0, 3, 1]
    batch = unsure_planner.plan_batch([clouds[k] for k in pick], [targets[k] for k in pick])
    assert [_plan(r) for r in batch] == [alone[k] for k in pick]
    assert compiled > 0 and unsure_planner.compiled_programs() == compiled


@pytest.mark.slow
def test_allowed_moves_in_a_padded_batch(unsure_planner, clouds_targets, alone):
    """A robot's `allowed` table of one scene of a padded batch limits that scene's plan as it limits it alone."""
    clouds, targets = clouds_targets
    obj, view = alone[3][0][0], alone[3][1][0]
    allowed = np.ones((12, 12, 7), bool)
    allowed[obj, :, view] = False  # the move the scene plans first
    limited = _plan(unsure_planner.plan(clouds[3], targets[3], allowed=allowed))
    assert (limited[0][:1], limited[1][:1]) != ([obj], [view])
    batch = unsure_planner.plan_batch([clouds[k] for k in (0, 1, 3)], [targets[k] for k in (0, 1, 3)],
                                      allowed=[None, None, allowed])
    assert [_plan(r) for r in batch] == [alone[0], alone[1], limited]
