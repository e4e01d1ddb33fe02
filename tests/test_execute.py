"""The physical executor on hand-built scenes: a free approach takes the object out without collisions, a blocked
one counts the blocker, and the world keeps pushes between moves."""

import numpy as np
import pytest

from gp3jax import oracle
from gp3jax.execute import PhysicalExecutor
from gp3jax.types import ObjectSpec, SceneSpec, ShelfSpec


def _scene() -> SceneSpec:
    # Object 0 in front of object 2 on the straight 0-degree line; object 1 well off to the side.
    objs = (ObjectSpec("cylinder", 0.0, 0.15, 0.0, (0.03, 0.03), 0.15, round=True),
            ObjectSpec("square", 0.2, 0.15, 0.3, (0.05, 0.05), 0.15),
            ObjectSpec("cylinder", 0.0, 0.28, 0.0, (0.03, 0.03), 0.15, round=True))
    return SceneSpec(ShelfSpec(), objs, target=2)


FRONT = 3  # index of the 0-degree viewpoint


@pytest.mark.parametrize("gripper", ["robotiq", "box"])
def test_free_then_blocked(gripper):
    scene = _scene()
    table = oracle.pair_table(scene)
    assert table[0, :, FRONT].all() and not table[2, 0, FRONT]  # the geometry the test relies on
    ex = PhysicalExecutor(scene, gripper=gripper)
    free = ex(scene, np.ones(3, bool), 0, FRONT)
    assert free.grasped and free.collided == ()
    assert max(ex.records[0].displacement[1:]) < 0.01
    # With 0 gone the target's approach is free too.
    out = ex(scene, np.array([False, True, True]), 2, FRONT)
    assert out.grasped and out.collided == ()
    # A fresh episode: the target straight through object 0 is a counted collision with 0, which stays pushed.
    ex = PhysicalExecutor(scene, gripper=gripper)
    blocked = ex(scene, np.ones(3, bool), 2, FRONT)
    assert 0 in blocked.collided
    assert ex.records[0].displacement[0] > 0.01
    pushed = ex.world.object_positions()[0].copy()
    assert np.linalg.norm(pushed[:2] - [0.0, 0.15]) > 0.01


def test_bad_moves():
    scene = _scene()
    ex = PhysicalExecutor(scene, gripper="box")
    with pytest.raises(ValueError, match="outside"):
        ex(scene, np.ones(3, bool), 5, FRONT)
    with pytest.raises(ValueError, match="unknown gripper"):
        PhysicalExecutor(scene, gripper="hand")
