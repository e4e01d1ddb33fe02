"""Mirror symmetry of the set-up, which mirror augmentation (`runs.AUGMENTS`) relies on: a scene reflected across
the shelf's centre plane (`scenes.mirror`) is the original seen, judged and simulated from the mirrored viewpoints,
with camera x negated."""

import jax.numpy as jnp
import numpy as np
import pytest

from data_gen.rollout import CpuRollouts
from gp3jax.perception import pointcloud, sensing, states
from gp3jax.training import runs
from gp3jax.world import oracle, scenes
from gp3jax.world.geometry import PAPER_ANGLES, footprint

K = len(PAPER_ANGLES)


@pytest.fixture(scope="module")
def scene3():
    return scenes.sample(3, 1)


def test_mirror_reflects_positions_and_footprints_and_undoes_itself(scene3):
    m = scenes.mirror(scene3)
    assert [o.x for o in m.objects] == [-o.x for o in scene3.objects]
    for o, r in zip(scene3.objects, m.objects):
        fp, fr = footprint(o, scene3.sides), footprint(r, scene3.sides)
        reflected = fp * np.array([-1.0, 1.0])
        # The same vertex set, in another order.
        gap = np.linalg.norm(reflected[:, None] - fr[None], axis=-1).min(axis=1)
        assert gap.max() < 1e-9, o
    back = scenes.mirror(m)
    for o, b in zip(scene3.objects, back.objects):
        assert b.x == o.x and np.isclose(np.cos(b.yaw - o.yaw), 1.0)
    assert m.target == scene3.target and m.meta["mirrored"]


@pytest.mark.parametrize("scenario", scenes.SCENARIOS)
def test_oracle_answers_of_a_mirrored_scene_are_the_viewpoints_reversed(scenario):
    for seed in (0, 1):
        s = scenes.sample(scenario, seed)
        table = oracle.pair_table(s, PAPER_ANGLES)
        assert np.array_equal(oracle.pair_table(scenes.mirror(s), PAPER_ANGLES)[..., ::-1], table)
        assert 0 < table.mean() < 1  # both answers occur, so the equality says something


def test_mirrored_scene_is_seen_as_the_mirrored_images(scene3):
    obs = sensing.observe(scene3, width=32, height=32)
    obs_m = sensing.observe(scenes.mirror(scene3), width=32, height=32)
    for k in range(K):
        np.testing.assert_array_equal(obs_m.ids[K - 1 - k], obs.ids[k][:, ::-1])
        np.testing.assert_allclose(obs_m.depth[K - 1 - k], obs.depth[k][:, ::-1], atol=1e-6)
    assert (obs.ids >= 0).any()


def _valid_points(points, valid):
    return np.asarray(points)[np.asarray(valid)]


def test_mirrored_states_are_the_states_of_the_mirrored_scene(scene3):
    """Every pixel kept (the cloud holds more points than the images have), so the two clouds are the same point
    sets: ψ's state of the mirrored scene from viewpoint K-1-k is ψ's state from k with camera x negated, and φ's
    state is the front-view state with x negated."""
    shelf = scene3.shelf
    size = 24
    clouds = [pointcloud.cloud_from_observation(sensing.observe(s, width=size, height=size), shelf,
                                                num_points=K * size * size + 8)
              for s in (scene3, scenes.mirror(scene3))]
    vq = runs.viewpoint_transforms(shelf)
    removed = jnp.zeros(16, bool)
    t, i = scene3.target, (scene3.target + 1) % scene3.num_objects
    for k in (0, 2, 3):
        a = _valid_points(*states.prehensile_state(clouds[0], removed, t, i, vq[k]))
        b = _valid_points(*states.prehensile_state(clouds[1], removed, t, i, vq[K - 1 - k]))
        a = np.asarray(runs.mirrored(jnp.asarray(a)[None], np.array([True]))[0])
        assert len(a) == len(b) > 500
        d = np.linalg.norm(a[:, None, :3] - b[None, :, :3], axis=-1) + 10.0 * (a[:, None, 3] != b[None, :, 3])
        assert d.min(axis=1).max() < 1e-4 and d.min(axis=0).max() < 1e-4
    a = _valid_points(*states.conditioned_state(clouds[0], removed, t, i)) * np.array([-1.0, 1, 1, 1])
    b = _valid_points(*states.conditioned_state(clouds[1], removed, t, i))
    d = np.linalg.norm(a[:, None, :3] - b[None, :, :3], axis=-1)
    assert d.min(axis=1).max() < 1e-4 and d.min(axis=0).max() < 1e-4


def test_simulator_labels_of_a_mirrored_scene_are_the_viewpoints_reversed():
    """Rollouts that collide push objects chaotically, so a few labels may differ, as they do between
    simulator backends; nearly all agree."""
    s = scenes.sample(2, 0)
    pairs = [(j, k) for j in (s.target, 0, 3, 6) for k in (0, 2, 5)]
    here = CpuRollouts(s).run_all(pairs)
    there = CpuRollouts(scenes.mirror(s)).run_all([(j, K - 1 - k) for j, k in pairs])
    a = np.stack([r.labels for r in here])
    b = np.stack([r.labels for r in there])
    assert 0 < a.mean() < 1
    assert (a == b).mean() >= 0.97


def test_mirror_augmentation_needs_symmetric_viewpoints():
    sensing.check_mirror_symmetric(sensing.PAPER_VIEWPOINTS)
    sensing.check_mirror_symmetric(sensing.REAL_VIEWPOINTS)
    with pytest.raises(ValueError, match="symmetric about a front view"):
        sensing.check_mirror_symmetric(sensing.Viewpoints((0.0, 10.0, 20.0)))
    with pytest.raises(ValueError, match="symmetric about a front view"):
        sensing.check_mirror_symmetric(sensing.Viewpoints((-15.0, -5.0, 5.0, 15.0)))
