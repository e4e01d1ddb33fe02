"""MJX's Warp implementation on Warp's CPU device: scenario 1, 2 and 3 worlds (round objects as cylinder
primitives) give CPU MuJoCo's labels, worlds past their constraint rows are re-run on CPU, and a Warp `generate`
run killed mid-shard resumes to the samples of an uninterrupted one.

Skipped where warp-lang is not installed (`pip install -e '.[warp]'`). Warp's CPU device steps a small batch at
a fixed cost a step, whatever its width, so the tests put all their worlds in few calls of short approaches (the
targets near the shelf front) of 3-object worlds (no padding): the scenario scenes and the generated ones share
one structure and one compiled step (module fixture).
Warp compiles its kernels on a first use, minutes on a CPU, then loads them from its disk cache."""

import os

import numpy as np
import pytest

from data_gen import generate, mjx_backend, mjx_warp, shards
from data_gen.rollout import CpuRollouts
from data_gen.samples import SceneConfig
from gp3jax.execution.grasp_world import build_rollout_model
from gp3jax.types import ObjectSpec, SceneSpec, ShelfSpec

pytestmark = [pytest.mark.mjx, pytest.mark.slow,
              pytest.mark.skipif(not mjx_warp.warp_available(),
                                 reason="warp-lang is not installed: pip install -e '.[warp]'")]


def scenario_scene(scenario: int) -> SceneSpec:
    """Three objects: object 0, of the scenario's own kind (a square pillar, a rectangular cylinder, a large
    box), at the back behind cylinder 1 (a blocker from the front viewpoint), cylinder 2 off to the right near the
    front. Every scene has one box and two cylinders: one structure, that of `RESUME_SEED`'s scenes."""
    back = {1: ObjectSpec("square", 0.0, 0.2, 0.0, (0.05, 0.05), 0.16),
            2: ObjectSpec("rect", 0.0, 0.2, 0.1, (0.05, 0.1), 0.16),
            3: ObjectSpec("large", 0.0, 0.2, 0.0, (0.1, 0.1), 0.2)}[scenario]
    objs = (back, ObjectSpec("cylinder", 0.0, 0.07, 0.3, (0.03, 0.03), 0.15, round=True),
            ObjectSpec("cylinder", 0.2, 0.08, 0.0, (0.025, 0.025), 0.14, round=True))
    return SceneSpec(shelf=ShelfSpec(), objects=objs, target=0, scenario=scenario, seed=scenario)


def cpu_twin(scene: SceneSpec) -> CpuRollouts:
    """CPU MuJoCo rollouts of the scene with the Warp batch's primitives (cylinders)."""
    return CpuRollouts(scene, rm=build_rollout_model(scene, round_geom="cylinder"))


JOBS = [(0, 3), (1, 3), (2, 3)]  # blocked from the front; the cylinder in front; the object on the right


@pytest.fixture(scope="module")
def sim():
    return mjx_backend.MjxRollouts(impl="warp", batch_size=16, structure_bin=1)


@pytest.fixture(scope="module")
def batch(sim):
    """The Warp rollouts of JOBS in the three scenario scenes, in one call."""
    scenes = [scenario_scene(s) for s in (1, 2, 3)]
    jobs = [(sc, j, k) for sc in scenes for j, k in JOBS]
    return jobs, sim.run_batch(jobs)


def test_scenario_scenes_share_one_cylinder_structure(sim):
    keys = {sim.prepare(scenario_scene(s)).key for s in (1, 2, 3)}
    assert keys == {("cylinder", 1, 2, 0)}


def test_scenarios_1_2_3_give_cpu_mujoco_labels(sim, batch):
    jobs, got = batch
    for (scene, j, k), m in zip(jobs, got):
        c = cpu_twin(scene).run(j, k)
        assert (m.target, m.viewpoint) == (j, k)
        assert m.labels.tolist() == c.labels.tolist(), (scene.scenario, j, k)
        assert m.held == c.held and m.hit_shelf == c.hit_shelf
    assert [got[i].labels[1] for i in (0, 3, 6)] == [0, 0, 0]  # the gripper ran into the blocker each time
    assert sim.cpu_fallbacks == 0


def test_a_cylinder_is_stepped_on_the_warp_path(batch):
    """The cylinder in front, grasped and carried out, as CPU MuJoCo carries it; the one behind it pushed."""
    jobs, got = batch
    for (scene, j, k), m in zip(jobs, got):
        if j != 1:
            continue
        c = cpu_twin(scene).run(j, k)
        assert m.held and c.held
        assert m.displacement[1] > 0.05  # out of the shelf with the gripper
        np.testing.assert_allclose(m.displacement[1], c.displacement[1], atol=0.01)
    blocked = [m for (_, j, _), m in zip(jobs, got) if j == 0]
    assert all(m.touched_gripper[1] for m in blocked)


def test_worlds_past_their_constraint_rows_are_re_run_on_cpu(monkeypatch):
    """Warp drops constraint rows past a world's cap: with a cap of 4 rows every resting world passes it, so
    every world is flagged and rolled out again on CPU MuJoCo, which then gives CPU MuJoCo's labels."""
    monkeypatch.setattr(mjx_backend, "_STEPPERS", {})
    monkeypatch.setattr(mjx_warp, "row_budget", lambda n: 4)
    sim = mjx_backend.MjxRollouts(impl="warp", batch_size=2, structure_bin=1)
    scene = scenario_scene(1)
    jobs = [(scene, 1, 3), (scene, 2, 3)]
    for (_, j, k), m in zip(jobs, sim.run_batch(jobs)):
        assert m.labels.tolist() == cpu_twin(scene).run(j, k).labels.tolist()
    assert sim.cpu_fallbacks == len(jobs)


RESUME_CFG = SceneConfig(num_points=64, pairs_per_scene=1, min_objects=3, max_objects=3)
RESUME_SEED = 1
"""Two 3-object scenes (a box, two cylinders) whose one rollout each is short and clean: the scenario scenes'
structure and batch width, one compiled step for the module, few Warp steps."""


def test_generate_killed_mid_shard_resumes_to_the_uninterrupted_samples(tmp_path, monkeypatch):
    kwargs = dict(backend="mjx", seed=RESUME_SEED, shard_size=1, cfg=RESUME_CFG, progress=False, mjx_scenes=2,
                  mjx_options={"impl": "warp", "batch_size": 16, "structure_bin": 1})
    whole, cut = str(tmp_path / "whole"), str(tmp_path / "cut")
    m = generate.generate("prehensile", 2, whole, **kwargs)
    assert m["counts"]["complete"] and m["backend"] == "mjx[warp]"

    real = shards.write_shard

    def killed_writing(path, arrays):
        if path.endswith(shards.shard_name(1)):  # the process dies half-way through the second shard's file
            with open(path + ".1234.tmp", "wb") as f:
                f.write(b"partial")
            raise KeyboardInterrupt
        real(path, arrays)

    monkeypatch.setattr(shards, "write_shard", killed_writing)
    with pytest.raises(KeyboardInterrupt):
        generate.generate("prehensile", 2, cut, **kwargs)
    assert os.path.exists(os.path.join(cut, shards.shard_name(0)))
    assert not os.path.exists(os.path.join(cut, shards.shard_name(1)))
    monkeypatch.setattr(shards, "write_shard", real)
    m = generate.generate("prehensile", 2, cut, **kwargs)
    assert m["counts"]["complete"] and not [f for f in os.listdir(cut) if f.endswith(".tmp")]
    for s in range(2):
        x = shards.load_shard(os.path.join(whole, shards.shard_name(s)))
        y = shards.load_shard(os.path.join(cut, shards.shard_name(s)))
        assert x.keys() == y.keys()
        for k in x:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)


def test_compacted_calls_step_only_live_worlds_and_give_the_same_outcomes():
    """A call that narrows to its live worlds as its shortest rollouts end (`mjx_warp.segment_schedule`) gives
    every world the outcome of one loop over the whole width, in fewer world-steps."""
    scenes = [scenario_scene(s) for s in (1, 2, 3)]
    jobs = [(sc, j, k) for sc in scenes for j, k in JOBS + [(0, 0), (2, 6)]]
    out = {}
    for compact in (False, True):
        sim = mjx_backend.MjxRollouts(impl="warp", batch_size=16, structure_bin=1, compact=compact,
                                      segment_width=2)
        out[compact] = (sim.run_batch(jobs), sim.world_steps)
    (plain, plain_steps), (compacted, compacted_steps) = out[False], out[True]
    for a, b in zip(plain, compacted):
        assert np.array_equal(a.labels, b.labels)
        assert np.array_equal(a.touched, b.touched) and a.held == b.held and a.hit_shelf == b.hit_shelf
        np.testing.assert_allclose(a.displacement, b.displacement, atol=1e-5)
    assert compacted_steps < plain_steps  # world-steps stepped: the ended worlds were left behind


def test_the_2f85_rollouts_give_cpu_mujoco_labels_on_the_warp_path():
    """`gp3 generate --gripper robotiq` on Warp: robosuite's 2F-85 approaching the scenario scenes gives CPU
    MuJoCo's labels, held flags and shelf hits, with no world sent back to the CPU."""
    sim = mjx_backend.MjxRollouts(impl="warp", batch_size=16, structure_bin=1, hand="robotiq")
    jobs = [(scenario_scene(s), j, k) for s in (1, 2) for j, k in JOBS]
    got = sim.run_batch(jobs)
    for (scene, j, k), m in zip(jobs, got):
        c = CpuRollouts(scene, rm=build_rollout_model(scene, round_geom="cylinder", hand="robotiq")).run(j, k)
        assert (m.target, m.viewpoint) == (j, k)
        assert m.labels.tolist() == c.labels.tolist(), (scene.scenario, j, k)
        assert m.held == c.held and m.hit_shelf == c.hit_shelf
    assert sim.cpu_fallbacks == 0
