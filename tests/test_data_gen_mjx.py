"""MJX batches of rollouts from many scenes: same labels as CPU MuJoCo, structure checks, generate wiring.

The MJX part compiles one tiny structure (three boxes, batch width 4) once for the whole module (and shares it
with tests/test_data_gen.py's CPU-vs-MJX test through the process-wide cache): about 45 s on a 2-core CPU."""

import os

import numpy as np
import pytest

from data_gen import generate, mjx_backend, mjx_structure, mjx_warp, shards
from data_gen.rollout import CpuRollouts
from data_gen.samples import SceneConfig
from gp3jax.types import ObjectSpec, SceneSpec, ShelfSpec
from gp3jax.world import scenes

pytestmark = pytest.mark.mjx

TINY = SceneConfig(num_points=128, pairs_per_scene=2, min_objects=6, max_objects=6)


def three_boxes(dx: float, side: float, seed: int) -> SceneSpec:
    """Object 0 at the back, 1 in front of it (a blocker from the front viewpoint), 2 off to the right."""
    objs = (ObjectSpec("square", dx, 0.25, 0.0, (side, side), 0.16),
            ObjectSpec("square", dx, 0.10, 0.3, (0.05, 0.05), 0.15),
            ObjectSpec("square", 0.2, 0.12, 0.0, (0.045, 0.045), 0.14))
    return SceneSpec(shelf=ShelfSpec(), objects=objs, target=0, scenario=1, seed=seed)


def round_scene(seed: int) -> SceneSpec:
    """A box at the back and two cylinders in front (`three_boxes` with round blockers)."""
    objs = (ObjectSpec("square", 0.0, 0.25, 0.0, (0.05, 0.05), 0.16),
            ObjectSpec("cylinder", 0.0, 0.10, 0.3, (0.03, 0.03), 0.15, round=True),
            ObjectSpec("cylinder", 0.2, 0.12, 0.0, (0.035, 0.035), 0.14, round=True))
    return SceneSpec(shelf=ShelfSpec(), objects=objs, target=0, scenario=1, seed=seed)


@pytest.fixture(scope="module")
def sim():
    return mjx_backend.MjxRollouts(batch_size=4)


@pytest.mark.slow
def test_two_scenes_in_one_batch_match_cpu(sim):
    a, b = three_boxes(0.0, 0.05, 1), three_boxes(-0.05, 0.045, 2)
    jobs = [(a, 0, 3), (a, 1, 3), (b, 0, 3), (b, 1, 3)]
    got = sim.run_batch(jobs)
    for (scene, j, k), m in zip(jobs, got):
        c = CpuRollouts(scene).run(j, k)
        assert (m.target, m.viewpoint) == (j, k)
        assert m.labels.tolist() == c.labels.tolist() and m.labels.dtype == np.int8
        assert m.held == c.held and m.hit_shelf == c.hit_shelf
        np.testing.assert_allclose(m.displacement[2], c.displacement[2], atol=2e-3)
    assert got[0].labels.tolist() == [1, 0, 1] and got[1].held  # blocked from the front; the blocker comes out
    assert sim.cpu_fallbacks == 0


def test_structure_mismatch_and_bad_jobs_are_refused(sim):
    a = three_boxes(0.0, 0.05, 1)
    wa = sim.prepare(a)
    two = SceneSpec(shelf=ShelfSpec(), objects=a.objects[:2], target=0, scenario=1, seed=3)
    other = mjx_structure.build_mjx_rollout_model(two)
    with pytest.raises(ValueError, match="structure"):
        sim.structure(wa.key).check(other.model, "the two-box scene")
    with pytest.raises(ValueError, match="slot"):
        sim.run_batch([(a, 3, 0)])
    with pytest.raises(ValueError, match="viewpoint"):
        sim.run_batch([(a, 0, 7)])
    with pytest.raises(ValueError, match="batch_size"):
        mjx_backend.MjxRollouts(batch_size=0)


def test_solo_world_is_the_target_alone_at_its_settled_pose(sim):
    w = sim.prepare(three_boxes(0.0, 0.05, 1))
    solo = sim.prepare_solo(w, int(w.slots[0]))
    assert solo.key == ("box", 1, 0, 0) and solo.cpu.rm.num_objects == 1
    assert solo.cpu.rm.scene.objects == (w.cpu.rm.scene.objects[w.slots[0]],)
    a, b = w.cpu.rm.object_qpos[w.slots[0]], solo.cpu.rm.object_qpos[0]
    np.testing.assert_array_equal(solo.cpu.qpos0[b:b + 7], w.cpu.qpos0[a:a + 7])
    np.testing.assert_array_equal(solo.cpu.xpos0, w.cpu.xpos0[[w.slots[0]]])


def test_step_options_are_checked_and_leave_the_cpu_model_alone():
    opts = mjx_structure.StepOptions(iterations=8, ls_iterations=4, tolerance=1e-6, max_geom_pairs=12,
                                     max_contact_points=20)
    rm = mjx_structure.build_mjx_rollout_model(three_boxes(0.0, 0.05, 1), opts)
    m = opts.solver_model(rm.model)
    assert (m.opt.iterations, m.opt.ls_iterations, m.opt.tolerance) == (8, 4, 1e-6)
    assert (rm.model.opt.iterations, rm.model.opt.tolerance) == (100, 1e-8)
    assert mjx_structure.StepOptions().solver_model(rm.model) is rm.model
    assert rm.model.numeric("max_geom_pairs").data.tolist() == [12.0]
    assert rm.model.numeric("max_contact_points").data.tolist() == [20.0]
    for bad in (dict(iterations=0), dict(ls_iterations=-1), dict(max_geom_pairs=2.5), dict(iterations=True)):
        with pytest.raises(ValueError, match="positive integer"):
            mjx_structure.StepOptions(**bad)
    for bad in (0.0, 1.5, "1e-6"):
        with pytest.raises(ValueError, match="tolerance"):
            mjx_structure.StepOptions(tolerance=bad)
    with pytest.raises(TypeError, match="StepOptions"):
        mjx_backend.MjxRollouts(options={"iterations": 8})


def test_cylinder_primitive_is_refused():
    a = three_boxes(0.0, 0.05, 1)
    rm = mjx_structure.build_mjx_rollout_model(a)
    rm.model.geom_type[rm.object_geom[2]] = int(mjx_structure.mujoco.mjtGeom.mjGEOM_CYLINDER)
    with pytest.raises(ValueError, match="object_2.*cylinder"):
        mjx_structure.check_mjx_geoms(rm.model)


def test_missing_warp_lang_is_named_with_its_install_command(tmp_path, monkeypatch):
    """Without warp-lang (its import simulated missing), asking for Warp fails before anything is written, with
    the install command; 'auto' takes the JAX implementation."""
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "warp" else real(name, *a))
    with pytest.raises(RuntimeError, match=r"warp-lang.*pip install -e '\.\[warp\]'"):
        mjx_backend.MjxRollouts(impl="warp")
    out = str(tmp_path / "run")
    with pytest.raises(RuntimeError, match=r"pip install -e '\.\[warp\]'"):
        generate.generate("prehensile", 1, out, backend="mjx", cfg=TINY, progress=False,
                          mjx_options={"impl": "warp"})
    assert not os.path.exists(os.path.join(out, shards.MANIFEST))
    assert mjx_backend.resolve_impl("auto") == "jax" and mjx_backend.MjxRollouts(impl="auto").impl == "jax"
    with pytest.raises(ValueError, match="unknown MJX implementation"):
        mjx_backend.MjxRollouts(impl="cuda")


def test_warp_takes_boxes_and_cylinders_not_prisms():
    mjx_warp.check_structure(("box", 12, 0, 0))
    mjx_warp.check_structure(("cylinder", 8, 4, 0))
    with pytest.raises(ValueError, match="prism meshes"):
        mjx_warp.check_structure(("mesh", 8, 4, 16))
    rm = mjx_structure.build_mjx_rollout_model(round_scene(1), round_geom="cylinder")
    types = rm.model.geom_type[rm.object_geom].tolist()
    assert types.count(int(mjx_structure.mujoco.mjtGeom.mjGEOM_CYLINDER)) == 2
    np.testing.assert_allclose(rm.model.geom_size[rm.object_geom[1], :2], [0.03, 0.075])  # radius, half-height
    canon, _ = mjx_structure.canonical_scene(round_scene(1))
    assert mjx_structure.structure_key(canon, "cylinder") == ("cylinder", 1, 2, 0)
    assert mjx_structure.structure_key(canon) == ("mesh", 1, 2, canon.sides)


@pytest.mark.parametrize("argv, message", [
    (["--impl", "warp", "--mix", "boxes", "--variants", "default", "collision"], "collision"),
    (["--variants", "iterations=-1"], "iterations"),
])
def test_mjx_profile_refuses_what_it_cannot_run(argv, message, capsys):
    from benchmarks import mjx_profile

    with pytest.raises(SystemExit):
        mjx_profile.main(argv)
    assert message in capsys.readouterr().err


def test_canonical_order_makes_structures_repeat():
    kinds = ["cylinder", "square", "cylinder", "square", "rect", "rect"]
    a = scenes.sample(2, 1, kinds=kinds, max_plan=0)
    b = scenes.sample(2, 2, kinds=kinds[::-1], max_plan=0)
    ca, perm = mjx_structure.canonical_scene(a)
    assert [o.round for o in ca.objects] == [False] * 4 + [True] * 2
    assert ca.objects[ca.target] == a.objects[a.target] and sorted(perm.tolist()) == list(range(6))
    assert mjx_structure.structure_key(a) == mjx_structure.structure_key(b)
    one_more_round = scenes.sample(2, 3, kinds=kinds[:-1] + ["cylinder"], max_plan=0)
    assert mjx_structure.structure_key(one_more_round) != mjx_structure.structure_key(a)


def test_padding_adds_parked_stand_ins_in_canonical_order():
    kinds = ["cylinder", "square", "rect", "cylinder", "square", "rect", "square"]
    scene = scenes.sample(2, 4, kinds=kinds, max_plan=0)
    canon, perm = mjx_structure.canonical_scene(scene)
    padded, slots = mjx_structure.padded_scene(canon, 4)
    assert [o.round for o in padded.objects] == [False] * 8 + [True] * 4  # 5 boxes -> 8, 2 rounds -> 4
    assert [padded.objects[c] for c in slots] == list(canon.objects)
    assert padded.objects[padded.target] == scene.objects[scene.target]
    stand_ins = [o for c, o in enumerate(padded.objects) if c not in slots]
    assert len(stand_ins) == 5 and all(o.x <= -3 for o in stand_ins)  # nowhere near the shelf or each other
    assert len({(o.x, o.y) for o in stand_ins}) == 5
    assert mjx_structure.structure_key(padded) == ("mesh", 8, 4, scene.sides)
    same, _ = mjx_structure.padded_scene(mjx_structure.canonical_scene(
        scenes.sample(2, 5, kinds=["square"] * 4 + ["rect"] * 2 + ["cylinder"], max_plan=0))[0], 4)
    assert mjx_structure.structure_key(same) == mjx_structure.structure_key(padded)  # 6 + 1 objects: same bins
    assert mjx_structure.padded_scene(canon, 1)[0] == canon
    with pytest.raises(ValueError, match="canonical"):
        mjx_structure.padded_scene(scene, 4)


PREPARED: list[int] = []


def _cpu_run_batch(self, jobs, prepared=None):
    """Stands in for MJX in the generate test: the CPU backend's results, so shards must match exactly. Records
    which of the jobs' scenes came with worlds made ahead."""
    PREPARED.append(sum(id(scene) in (prepared or {}) for scene in {id(s): s for s, _, _ in jobs}.values()))
    return [CpuRollouts(scene, self.angles).run(j, k) for scene, j, k in jobs]


@pytest.mark.slow
def test_generate_mjx_packs_shards_like_cpu(tmp_path, monkeypatch):
    PREPARED.clear()
    monkeypatch.setattr(mjx_backend.MjxRollouts, "run_batch", _cpu_run_batch)
    calls = []
    real = mjx_backend.scene_records
    monkeypatch.setattr(mjx_backend, "scene_records", lambda sim, seed, idx, cfg, **kw: calls.append(list(idx))
                        or real(sim, seed, idx, cfg, **kw))
    cpu, mjx = str(tmp_path / "cpu"), str(tmp_path / "mjx")
    generate.generate("prehensile", 3, cpu, seed=5, shard_size=1, cfg=TINY, progress=False)
    generate.generate("prehensile", 3, mjx, backend="mjx", seed=5, shard_size=1, cfg=TINY, progress=False,
                      mjx_scenes=2, max_shards=1)
    m = generate.generate("prehensile", 3, mjx, backend="mjx", seed=5, shard_size=1, cfg=TINY, progress=False,
                          mjx_scenes=2, workers=2)  # clouds made in worker processes
    assert calls == [[0], [1, 2]] and m["counts"]["complete"]  # resumed after shard 0, shards 1-2 in one call
    assert PREPARED == [0, 2]  # with workers, both scenes' worlds were made ahead in them
    for s in range(3):
        x = shards.load_shard(os.path.join(cpu, shards.shard_name(s)))
        y = shards.load_shard(os.path.join(mjx, shards.shard_name(s)))
        assert x.keys() == y.keys()
        for k in x:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)
    capped = {"options": mjx_structure.StepOptions(iterations=8)}
    assert generate.run_backend("mjx", capped) == "mjx[iterations=8]" and generate.run_backend("mjx", {}) == "mjx"
    with pytest.raises(ValueError, match="another configuration"):  # other step options: not the same run
        generate.generate("prehensile", 3, mjx, backend="mjx", seed=5, shard_size=1, cfg=TINY, progress=False,
                          mjx_options=capped)
    with pytest.raises(ValueError, match="mjx_scenes"):
        generate.generate("prehensile", 3, str(tmp_path / "bad"), backend="mjx", cfg=TINY, progress=False,
                          mjx_scenes=0)
