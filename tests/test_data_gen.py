"""Data generation: rollout labels vs the oracle, CPU vs MJX, resumable atomic shards, the reader, bad input."""

import argparse
import importlib.util
import json
import os

import numpy as np
import pytest

from data_gen import GENERATOR_VERSION, generate, mjx_backend, reader, shards
from data_gen.cli import add_generate_parser
from data_gen.rollout import CpuRollouts
from data_gen.samples import SceneConfig
from gp3jax.execution.grasp_world import build_rollout_spec, compile_rollout_model
from gp3jax.types import ObjectSpec, SceneSpec, ShelfSpec
from gp3jax.world import oracle, scenes

TINY = SceneConfig(num_points=128, pairs_per_scene=2, min_objects=6, max_objects=6)


@pytest.fixture(scope="module")
def boxes():
    """Three square pillars: 0 at the back centre, 1 straight in front of it, 2 off to the right."""
    objs = (ObjectSpec("square", 0.0, 0.25, 0.0, (0.05, 0.05), 0.16),
            ObjectSpec("square", 0.0, 0.10, 0.3, (0.05, 0.05), 0.15),
            ObjectSpec("square", 0.2, 0.12, 0.0, (0.045, 0.045), 0.14))
    return SceneSpec(shelf=ShelfSpec(), objects=objs, target=0, scenario=1, seed=0)


def test_free_approach_all_ones_blocked_labels_blocker(boxes):
    table = oracle.pair_table(boxes)
    free, blocked = CpuRollouts(boxes).run_all([(1, 3), (0, 3)])
    assert table[1, :, 3].all() and not table[0, 1, 3]
    assert free.labels.tolist() == [1, 1, 1] and free.held and not free.hit_shelf
    assert blocked.labels.tolist() == [1, 0, 1]  # j itself graspable (solo), blocker disturbed, object 2 not
    assert blocked.touched_gripper[1] and not blocked.held


def test_cpu_labels_agree_with_oracle():
    scene = scenes.sample(2, 4, num_objects=8)
    table = oracle.pair_table(scene)
    pairs = [(j, k) for j in range(scene.num_objects) for k in (1, 3, 5)]
    results = CpuRollouts(scene).run_all(pairs)
    agree = np.mean([(r.labels == table[r.target, :, r.viewpoint]).mean() for r in results])
    assert agree >= 0.93, agree
    assert all(r.labels.dtype == np.int8 and r.labels.shape == (8,) for r in results)


@pytest.mark.mjx
@pytest.mark.slow
def test_cpu_and_mjx_give_the_same_labels(boxes):
    pairs = [(0, 3), (1, 3)]
    cpu = CpuRollouts(boxes).run_all(pairs)
    mjx = mjx_backend.MjxRollouts(batch_size=4).run(boxes, pairs)
    for a, b in zip(cpu, mjx):
        assert a.labels.tolist() == b.labels.tolist()
        np.testing.assert_allclose(a.displacement[[2]], b.displacement[[2]], atol=2e-3)


def test_mjx_refuses_cylinder_primitives(boxes):
    spec = build_rollout_spec(boxes)
    geom = next(g for g in spec.geoms if g.name == "object_2")
    geom.type = mujoco_cylinder()
    geom.size = [0.02, 0.07, 0]
    rm = compile_rollout_model(spec, boxes)
    with pytest.raises(ValueError, match="object_2.*cylinder"):
        mjx_backend.check_mjx_geoms(rm.model)
    if importlib.util.find_spec("warp") is None:  # without the [warp] extra, Warp is refused by name
        with pytest.raises(RuntimeError, match="warp"):
            mjx_backend.MjxRollouts(impl="warp")
    with pytest.raises(ValueError, match="implementation"):
        mjx_backend.MjxRollouts(impl="cuda")


def mujoco_cylinder():
    import mujoco

    return mujoco.mjtGeom.mjGEOM_CYLINDER


def shard_arrays(folder):
    m = shards.read_manifest(folder)
    return m, [shards.load_shard(os.path.join(folder, s["file"])) for s in m["shards"]]


def test_interrupted_run_resumes_to_the_same_samples(tmp_path):
    full, part = str(tmp_path / "full"), str(tmp_path / "part")
    generate.generate("prehensile", 3, full, seed=5, shard_size=1, cfg=TINY, progress=False)

    def crash(index):
        if index == 0:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        generate.generate("prehensile", 3, part, seed=5, shard_size=1, cfg=TINY, progress=False, after_shard=crash)
    assert shards.read_manifest(part)["counts"]["shards"] == 1
    generate.generate("prehensile", 3, part, seed=5, shard_size=1, cfg=TINY, progress=False, max_shards=1)
    m = generate.generate("prehensile", 3, part, seed=5, shard_size=1, cfg=TINY, progress=False)
    assert m["counts"]["complete"] and m["counts"]["shards"] == 3
    (mf, a), (mp, b) = shard_arrays(full), shard_arrays(part)
    assert mf["counts"] == mp["counts"] and mf["label_stats"] == mp["label_stats"]
    assert len(a) == len(b) == 3
    for x, y in zip(a, b):
        assert x.keys() == y.keys()
        for k in x:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)
    assert sum(len(x["target"]) for x in a) == mf["counts"]["samples"] == 6
    # Same command again: nothing to do, nothing duplicated.
    again = generate.generate("prehensile", 3, part, seed=5, shard_size=1, cfg=TINY, progress=False)
    assert again["counts"] == mp["counts"]
    with pytest.raises(ValueError, match="another configuration"):
        generate.generate("prehensile", 3, part, seed=6, shard_size=1, cfg=TINY, progress=False)


@pytest.mark.subprocess
@pytest.mark.slow
def test_worker_pool_writes_the_serial_run_shards(tmp_path):
    # Workers run ahead into the next shards; what lands must still be the serial run's shards, whole and in
    # order, also when the run stops after a shard and resumes.
    serial, pooled = str(tmp_path / "serial"), str(tmp_path / "pooled")
    generate.generate("prehensile", 4, serial, seed=7, shard_size=1, cfg=TINY, progress=False)
    generate.generate("prehensile", 4, pooled, seed=7, shard_size=1, cfg=TINY, progress=False, workers=2,
                      max_shards=1)
    assert shards.read_manifest(pooled)["counts"]["shards"] == 1
    generate.generate("prehensile", 4, pooled, seed=7, shard_size=1, cfg=TINY, progress=False, workers=2)
    (ms, a), (mp, b) = shard_arrays(serial), shard_arrays(pooled)
    assert ms["counts"] == mp["counts"] and [s["index"] for s in mp["shards"]] == [0, 1, 2, 3]
    for x, y in zip(a, b):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)


def test_shard_writes_are_atomic(tmp_path, monkeypatch):
    path = str(tmp_path / "shard_00000.npz")

    def broken(f, **arrays):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", broken)
    with pytest.raises(OSError):
        shards.write_shard(path, {"a": np.zeros(3)})
    assert os.listdir(tmp_path) == []
    monkeypatch.undo()
    (tmp_path / "shard_00001.npz.x.tmp").write_bytes(b"left by a crash")
    assert shards.remove_stale_temporaries(str(tmp_path))
    assert os.listdir(tmp_path) == []


def test_reader_batches_and_refuses_other_versions(tmp_path):
    out = str(tmp_path / "psi")
    generate.generate("prehensile", 2, out, seed=1, shard_size=1, cfg=TINY, progress=False)
    r = reader.ShardReader(out, "prehensile", batch_size=3, seed=0)
    it = iter(r)
    for _ in range(3):  # 4 samples: batches wrap across epochs, always full
        b = next(it)
        assert b["xyz"].shape == (3, 128, 3) and b["xyz"].dtype == np.float32
        assert b["obj"].shape == (3, 128) and b["valid"].shape == (3, 128)
        assert b["labels"].shape == (3, TINY.num_slots) and b["labels"].dtype == np.int8
        assert (b["labels"][:, 6:] == -1).all() and set(np.unique(b["labels"][:, :6])) <= {0, 1}
    bad = dict(shards.load_shard(os.path.join(out, "shard_00001.npz")))
    bad["version"] = np.array("gp3-datagen-0")
    shards.write_shard(os.path.join(out, "shard_00001.npz"), bad)
    with pytest.raises(ValueError, match="shard_00001.npz.*gp3-datagen-0"):
        reader.ShardReader(out, "prehensile", batch_size=2)
    with pytest.raises(ValueError, match="fewer than one batch"):
        reader.ShardReader([os.path.join(out, "shard_00000.npz")], "prehensile", batch_size=99)


def test_priority_transitions(tmp_path):
    out = str(tmp_path / "phi")
    m = generate.generate("priority", 1, out, seed=2, shard_size=1, cfg=TINY, progress=False)
    z = shards.load_shard(os.path.join(out, "shard_00000.npz"), "priority")
    t = len(z["target"])
    assert t == m["counts"]["samples"] >= 1
    assert np.isin(z["reward"], np.float32([1.0, -TINY.penalty])).all()
    assert (z["chosen"] != z["target"]).all()
    assert z["done"][-1] or z["reward"][-1] == 1.0 or t == 8  # an episode ends at failure or success
    assert (z["next_removed"].sum(1) >= z["removed"].sum(1)).all()
    assert z["next_cloud"].max() < len(z["cloud_xyz"])
    b = next(iter(reader.ShardReader(out, "priority", batch_size=1)))
    assert b["next_xyz"].shape == (1, 128, 3)


@pytest.mark.parametrize("kwargs, message", [
    (dict(kind="psi"), "unknown kind"),
    (dict(num_scenes=0), "must be positive"),
    (dict(backend="gpu"), "unknown backend"),
    (dict(kind="priority", backend="mjx"), "cpu backend only"),
    (dict(workers=0), "workers"),
    (dict(backend="mjx", mjx_options={"impl": "cuda"}), "unknown MJX implementation"),
])
def test_bad_arguments(tmp_path, kwargs, message):
    args = dict(kind="prehensile", num_scenes=1, out=str(tmp_path), cfg=TINY, progress=False) | kwargs
    with pytest.raises(ValueError, match=message):
        generate.generate(**args)
    assert not os.path.exists(os.path.join(tmp_path, shards.MANIFEST))


def test_cli_parser_registers_generate(tmp_path):
    parser = argparse.ArgumentParser(prog="gp3")
    add_generate_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["generate", "--kind", "priority", "--scenes", "1", "--out", str(tmp_path),
                              "--num-points", "128"])
    assert (args.kind, args.scenes, args.backend, args.workers) == ("priority", 1, "cpu", 1)
    with pytest.raises(SystemExit):
        parser.parse_args(["generate", "--kind", "unknown", "--scenes", "1", "--out", str(tmp_path)])
    manifest = json.dumps(GENERATOR_VERSION)
    assert "gp3-datagen" in manifest


def test_processes_share_one_run_under_one_manifest(tmp_path):
    alone, shared = str(tmp_path / "alone"), str(tmp_path / "shared")
    one = generate.generate("prehensile", 3, alone, seed=5, shard_size=1, cfg=TINY, progress=False)
    second = generate.generate("prehensile", 3, shared, seed=5, shard_size=1, cfg=TINY, progress=False,
                               process=(1, 2))
    assert [e["index"] for e in second["shards"]] == [1] and not second["counts"]["complete"]
    assert not os.path.exists(os.path.join(shared, shards.MANIFEST))  # each process writes only its part
    first = generate.generate("prehensile", 3, shared, seed=5, shard_size=1, cfg=TINY, progress=False,
                              process=(0, 2))
    assert first["counts"]["complete"] and first["counts"] == one["counts"]
    assert first["label_stats"] == one["label_stats"] and first["shards"] == one["shards"]
    with open(os.path.join(shared, shards.MANIFEST)) as f:  # the last one to finish wrote the merged manifest
        assert json.load(f)["shards"] == one["shards"]
    (_, a), (_, b) = shard_arrays(alone), shard_arrays(shared)
    assert len(a) == len(b) == 3
    for x, y in zip(a, b):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)
    with open(os.path.join(shared, shards.part_name(1, 2))) as f:
        stray = json.load(f)
    stray["seed"] = 6
    with open(os.path.join(shared, shards.part_name(1, 3)), "w") as f:
        json.dump(stray, f)
    with pytest.raises(ValueError, match="part-001-of-003.json describes another run"):
        shards.read_manifest(shared)
    with pytest.raises(ValueError, match="process"):
        generate.generate("prehensile", 3, shared, cfg=TINY, progress=False, process=(2, 2))


def test_temporaries_of_other_processes_are_left_alone(tmp_path):
    for name in ("shard_00001.npz.a.tmp", "shard_00002.npz.b.tmp", "manifest.part-000-of-002.json.c.tmp",
                 "manifest.part-001-of-002.json.d.tmp"):
        (tmp_path / name).write_bytes(b"x")
    removed = sorted(os.path.basename(p) for p in shards.remove_stale_temporaries(str(tmp_path), (0, 2)))
    assert removed == ["manifest.part-000-of-002.json.c.tmp", "shard_00002.npz.b.tmp"]


@pytest.mark.parametrize("batch", [4, 64, 4096])
def test_mjx_chunks_cover_every_rollout_with_little_padding(batch):
    sim = mjx_backend.MjxRollouts(batch_size=batch)
    rungs = sim._rungs()
    assert rungs[0] == batch and len(rungs) <= 4 and all(w >= min(batch, mjx_backend.MIN_WIDTH) for w in rungs)
    for count in (1, 3, 7, 84, 168, 840, 1008, 1996, 3868, 7644, 20000):
        sizes = sim._chunk_sizes(count)
        widths = [sim._width(s) for s in sizes]
        assert sum(sizes) == count and all(0 < s <= w <= batch for s, w in zip(sizes, widths))
        assert set(widths) <= set(rungs)
        if count >= rungs[-1]:  # only a call narrower than the narrowest rung pads more than an eighth
            assert sum(widths) - count <= sum(w for w in widths) / 8 + rungs[-1], (count, sizes, widths)


def test_segment_schedule_narrows_as_the_shortest_worlds_end():
    """A Warp call of worlds sorted by trajectory length steps its last w_i worlds from the step at which every
    world before them has ended; empty segments are left out."""
    from data_gen import mjx_warp

    steps = np.array([10, 20, 30, 40, 50, 60, 70, 80])
    assert mjx_warp.segment_schedule(steps, 8, levels=3, min_width=2) == [(8, 0, 40), (4, 40, 60), (2, 60, 80)]
    assert mjx_warp.segment_schedule(steps, 8, levels=1) == [(8, 0, 80)]
    assert mjx_warp.segment_schedule(np.full(8, 5), 8, levels=3, min_width=2) == [(8, 0, 5)]
    assert mjx_warp.segment_schedule(steps, 8, levels=4, min_width=4) == [(8, 0, 40), (4, 40, 80)]


def test_generate_throughput_reads_the_steady_state_from_the_run_stats():
    """The command's benchmark takes start-up, steady-state rate and device-busy fraction from the calls that
    `gp3 generate` records in generate_stats.json."""
    from benchmarks.generate_throughput import steady_state

    calls = [{"scenes": 10, "rollouts": 600, "seconds": 30.0, "end": 40.0, "device_seconds": 5.0, "world_steps": 100,
              "compile_seconds": 20.0, "trajectory_steps": 90},
             {"scenes": 10, "rollouts": 700, "seconds": 8.0, "end": 50.0, "device_seconds": 13.0, "world_steps": 300,
              "compile_seconds": 20.0, "trajectory_steps": 270}]
    stats = {"seconds": 55.0, "first_batch_seconds": 40.0, "compile_seconds": 20.0, "device_seconds": 13.0,
             "world_steps": 300, "useful_world_step_fraction": 0.9, "cpu_fallbacks": 0, "batch_size": 64,
             "impl": "warp", "compact": True, "calls": calls, "rollouts": 1300}
    row = steady_state(stats, wall=60.0)
    assert row["start_up_seconds"] == 45.0  # 5 s of interpreter start before generate's clock, then the first call
    assert row["steady_rollouts_per_hour"] == 700 / 10.0 * 3600
    assert row["steady_device_busy_fraction"] == 0.8 and abs(row["steady_host_fraction"] - 0.2) < 1e-12
    assert row["steady_world_steps_per_device_second"] == 200 / 8.0
