"""Household mesh objects: their hulls, the MuJoCo world, depth ids and the oracle's footprint agree; scenario 4;
the oracle's verdicts against CPU MuJoCo approach rollouts; bad mesh parameters."""

import mujoco
import numpy as np
import pytest

from data_gen.rollout import CpuRollouts
from gp3jax.perception import pointcloud, sensing
from gp3jax.types import MESH_NAMES, MESH_SCALES, ObjectSpec, SceneSpec, ShelfSpec
from gp3jax.world import geometry, meshes, model, oracle, scenes
from gp3jax.world.meshes import mesh_object

TOL = 0.002  # m


def _outside(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """How far (m) each point [P, 2] lies outside a convex CCW polygon [V, 2] (<= 0 inside)."""
    normal, _ = geometry._edge_normals(poly)
    return np.einsum("pvd,vd->pv", points[:, None] - poly[None], normal).max(-1)


@pytest.fixture(scope="module")
def six():
    """One object of every mesh, mid-range scale, odd yaws, spread over the shelf."""
    xs = np.linspace(-0.22, 0.22, 6)
    objs = tuple(mesh_object(n, float(np.mean(MESH_SCALES[n])), float(x), 0.12 + 0.1 * (i % 2), 0.4 + 0.9 * i)
                 for i, (n, x) in enumerate(zip(MESH_NAMES, xs)))
    return SceneSpec(shelf=ShelfSpec(), objects=objs, target=0, scenario=4)


def test_hulls_are_small_and_outlines_convex():
    for name in MESH_NAMES:
        verts, faces = meshes.unit_hull(name)
        assert 4 <= len(verts) <= meshes.HULL_VERTICES and faces.max() < len(verts)
        np.testing.assert_allclose(verts.min(0), -verts.max(0), atol=1e-9)  # centred on its bounding box
        out = meshes.convex_outline(verts[:, :2])
        e = np.roll(out, -1, 0) - out
        assert (e[:, 0] * np.roll(e, -1, 0)[:, 1] - e[:, 1] * np.roll(e, -1, 0)[:, 0] > 0).all()  # CCW, convex
        assert _outside(verts[:, :2], out).max() <= 1e-9


def test_slabs_of_a_hull():
    bottle = mesh_object("bottle", 1.0, 0.1, 0.2, 0.7)
    full = geometry.band_footprint(bottle, -1.0, 1.0)
    assert geometry.polygon_area(full) == pytest.approx(geometry.polygon_area(geometry.footprint(bottle)), rel=1e-9)
    neck = geometry.band_footprint(bottle, 0.9 * bottle.height, bottle.height)
    assert geometry.polygon_area(neck) < 0.5 * geometry.polygon_area(full)
    assert _outside(neck, geometry.footprint(bottle)).max() <= 1e-9
    assert geometry.band_footprint(bottle, bottle.height + 0.01, 1.0) is None
    square = ObjectSpec("square", 0.0, 0.1, 0.3, (0.05, 0.05), 0.15)
    np.testing.assert_array_equal(geometry.band_footprint(square, 0.1, 0.2), geometry.footprint(square))


def test_world_hull_and_footprint_agree(six):
    w = model.build(six)
    for k, o in enumerate(six.objects):
        g = mujoco.mj_name2id(w.model, mujoco.mjtObj.mjOBJ_GEOM, f"object_{k}")
        m = w.model.geom_dataid[g]
        v = w.model.mesh_vert[w.model.mesh_vertadr[m]:w.model.mesh_vertadr[m] + w.model.mesh_vertnum[m]]
        world = v @ w.data.geom_xmat[g].reshape(3, 3).T + w.data.geom_xpos[g]
        poly = geometry.footprint(o)
        assert np.abs(_outside(world[:, :2], poly)).min() < 1e-6 and _outside(world[:, :2], poly).max() < 1e-6
        assert world[:, 2].min() == pytest.approx(0.0, abs=1e-6) and world[:, 2].max() == pytest.approx(o.height)
    mujoco.mj_forward(w.model, w.data)
    assert not any(w.geom_object[c.geom[0]] >= 0 and w.geom_object[c.geom[1]] >= 0 and c.dist < 0
                   for c in w.data.contact[:w.data.ncon])


def test_depth_ids_lie_in_the_footprint_prisms(six):
    obs = sensing.observe(six, sensing.Viewpoints((-30.0, 0.0, 30.0)), width=48, height=48)
    rays = geometry.pixel_rays(obs.intrinsics)
    seen = set()
    for k in range(len(obs.angles)):
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, obs.cam_quat[k])
        pts = (rays * obs.depth[k][..., None]) @ rot.reshape(3, 3).T + obs.cam_pos[k]
        for j, o in enumerate(six.objects):
            p = pts[obs.ids[k] == j]
            seen |= {j} if len(p) else set()
            if len(p):
                assert _outside(p[:, :2], geometry.footprint(o)).max() <= TOL
                assert p[:, 2].min() >= -TOL and p[:, 2].max() <= o.height + TOL
    assert seen == set(range(six.num_objects))
    cloud = pointcloud.cloud_from_observation(obs, six.shelf, num_points=256)
    counts = np.bincount(np.asarray(cloud.obj)[np.asarray(cloud.valid)] + 1, minlength=7)
    assert (counts[1:] > 0).all()


def test_scene_json_round_trip(six):
    again = SceneSpec.from_json(six.to_json())
    assert again.objects == six.objects
    assert "mesh" not in scenes.sample(1, 0).objects[0].to_dict()  # prism scenes' files are unchanged


@pytest.mark.parametrize("seed", [0, 1])
def test_scenario_4_sample(seed):
    spec = scenes.sample(4, seed)
    assert spec.num_objects == 12 and spec.scenario == 4 and all(o.is_mesh for o in spec.objects)
    assert 2 <= [o.mesh for o in spec.objects].count("cereal") <= 3
    assert scenes.target_candidate(spec.objects[spec.target])
    polys = geometry.footprints(spec.objects, spec.sides)
    gap = geometry.separation(polys[:, None], polys[None])
    assert gap[~np.eye(12, dtype=bool)].min() >= 0.01 - 1e-9
    w = model.build(spec)
    mujoco.mj_forward(w.model, w.data)
    assert not any(w.geom_object[c.geom[0]] >= 0 and w.geom_object[c.geom[1]] >= 0 and c.dist < 0
                   for c in w.data.contact[:w.data.ncon])
    table = oracle.pair_table(spec)
    assert not oracle.prehensile_views(table, np.ones(12, bool))[spec.target].any()
    assert spec.meta["min_relocations"] >= 1
    assert scenes.visible_fraction(spec.objects, spec.target, geometry.viewpoint_xy(spec.shelf, [0.0])[0]) >= 0.25
    assert scenes.sample(4, seed) == spec


def test_mesh_kinds_override():
    spec = scenes.sample(1, 3, kinds=["milk", "can", "cereal", "lemon", "cylinder", "square"])
    assert sorted(o.mesh or o.kind for o in spec.objects) == sorted(["milk", "can", "cereal", "lemon", "cylinder",
                                                                     "square"])


def test_oracle_matches_cpu_rollouts():
    """A tall carton behind a lemon that its approach passes over, a short can behind a lemon that it does not, and
    a bottle carried out over a lemon straight in front of it: the oracle's verdicts are the rollouts' labels."""
    objs = (mesh_object("milk", 1.25, 0.0, 0.25), mesh_object("lemon", 1.0, 0.055, 0.12),
            mesh_object("can", 1.0, -0.2, 0.25), mesh_object("lemon", 1.0, -0.15, 0.12),
            mesh_object("bottle", 1.0, 0.2, 0.2), mesh_object("lemon", 1.0, 0.2, 0.08))
    spec = SceneSpec(shelf=ShelfSpec(), objects=objs, target=0, scenario=4)
    table = oracle.pair_table(spec)
    assert oracle.passed_over(spec)[0, [1, 3, 5]].all() and not oracle.passed_over(spec)[2].any()
    results = CpuRollouts(spec).run_all([(0, 3), (2, 3), (4, 3)])
    assert [r.labels.tolist() for r in results] == [table[j, :, 3].astype(int).tolist() for j in (0, 2, 4)]
    assert [r.labels.tolist() for r in results] == [[1] * 6, [1, 1, 1, 0, 1, 1], [1, 1, 1, 1, 1, 0]]


def test_oracle_agrees_with_cpu_rollouts_on_a_scenario_4_scene():
    spec = scenes.sample(4, 0, num_objects=6)
    table = oracle.pair_table(spec)
    results = CpuRollouts(spec).run_all([(j, k) for j in range(6) for k in (1, 5)])
    agree = np.mean([(r.labels == table[r.target, :, r.viewpoint]).mean() for r in results])
    assert agree >= 0.9, agree


@pytest.mark.parametrize("make, match", [
    (lambda: ObjectSpec("mesh", 0.0, 0.1, 0.0, (0.05, 0.05), 0.1, mesh="banana"), "ObjectSpec.mesh"),
    (lambda: ObjectSpec("mesh", 0.0, 0.1, 0.0, (0.05, 0.05), 0.1, mesh="milk", scale=0.0), "ObjectSpec.scale"),
    (lambda: ObjectSpec("mesh", 0.0, 0.1, 0.0, (0.05, 0.05), 0.1, mesh="milk", scale=-1.0), "ObjectSpec.scale"),
    (lambda: ObjectSpec("mesh", 0.0, 0.1, 0.0, (0.05, 0.05), 0.1, mesh="milk", scale=3.0), "ObjectSpec.scale"),
    (lambda: ObjectSpec("square", 0.0, 0.1, 0.0, (0.05, 0.05), 0.1, mesh="milk"), "ObjectSpec.mesh"),
    (lambda: mesh_object("banana", 1.0), "mesh"),
    (lambda: mesh_object("can", float("nan")), "scale"),
    (lambda: mesh_object("can", 0.5), r"scale=0.5 .*\[1.0, 1.5\]"),
    (lambda: geometry.footprint(ObjectSpec("mesh", 0.0, 0.1, 0.0, (0.05, 0.05), 0.1, mesh="can")), "height="),
    (lambda: scenes.sample(4, 0, kinds=["milk", "banana"]), "unknown object kinds"),
    (lambda: scenes.mirror(scenes.sample(4, 0, num_objects=4)), "mirror"),
])
def test_bad_mesh_parameters(make, match):
    with pytest.raises(ValueError, match=match):
        make()


@pytest.mark.robosuite
def test_robosuite_lateral_shelf_holds_mesh_objects(six):
    robosuite = pytest.importorskip("robosuite")
    from gp3jax.execution import robosuite_env  # robosuite's import is slow: only this test needs it

    if robosuite_env.version_problem() is not None:
        pytest.skip(robosuite_env.version_problem())
    env = robosuite.make("LateralShelf", robots="UR5e", scene=six, has_renderer=False, use_camera_obs=False,
                         has_offscreen_renderer=False)
    env.reset()
    start = env.object_positions()
    np.testing.assert_allclose(start, [[o.x, o.y, o.height / 2] for o in six.objects], atol=1e-9)
    for _ in range(10):
        env.step(np.zeros(env.action_dim))
    assert np.abs(env.object_positions() - start).max() < 0.002  # the hulls rest on the floor
    env.close()


def test_viewer_draws_the_hull(six):
    from gp3jax.viewer.scene import object_mesh  # the viewer stage: only this test needs it

    for o in six.objects:
        verts, faces = object_mesh(o)
        assert faces.max() < len(verts)
        assert _outside(verts[:, :2].astype(float), geometry.footprint(o)).max() <= 1e-6
        assert verts[:, 2].min() == pytest.approx(0.0, abs=1e-6)
        assert verts[:, 2].max() == pytest.approx(o.height, abs=1e-6)
