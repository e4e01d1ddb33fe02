"""Neighbourhood rollouts: which objects a rollout simulates, when it must go back to the full world, and how its
outcome maps back (data_gen.neighbourhood); the MJX backend stepping them gives CPU MuJoCo's labels."""

import pickle

import numpy as np
import pytest

from data_gen import mjx_backend
from data_gen.neighbourhood import Neighbourhood, escaped, simulated_objects, widen
from data_gen.rollout import CpuRollouts
from gp3jax.types import ObjectSpec, SceneSpec, ShelfSpec

QUAT = np.array([1.0, 0.0, 0.0, 0.0])


def row_of_boxes() -> SceneSpec:
    """0 at the back centre, 1 in front of it (in the front approach's corridor), 2 just right of the corridor
    3 cm from 1, 3 far to the right, 4 at the back left, far from everything."""
    objs = (ObjectSpec("square", 0.0, 0.25, 0.0, (0.05, 0.05), 0.16),
            ObjectSpec("square", 0.0, 0.10, 0.0, (0.05, 0.05), 0.15),
            ObjectSpec("square", 0.08, 0.10, 0.0, (0.05, 0.05), 0.15),
            ObjectSpec("square", 0.25, 0.15, 0.0, (0.045, 0.045), 0.14),
            ObjectSpec("square", -0.25, 0.30, 0.0, (0.045, 0.045), 0.14))
    return SceneSpec(shelf=ShelfSpec(), objects=objs, target=0, scenario=1, seed=0)


def test_simulated_objects_are_the_corridor_and_its_neighbours():
    scene = row_of_boxes()
    front = 3  # 0 degrees
    assert simulated_objects(scene, 0, front).tolist() == [True, True, True, False, False]
    tight = Neighbourhood(hops=0, corridor_margin=0.0)
    assert simulated_objects(scene, 0, front, tight).tolist() == [True, True, False, False, False]
    hop = Neighbourhood(hops=1, corridor_margin=0.0, contact_margin=0.035)  # 2 is 3 cm from 1
    assert simulated_objects(scene, 0, front, hop).tolist() == [True, True, True, False, False]
    wide = simulated_objects(scene, 0, front, Neighbourhood(corridor_margin=0.5))
    assert wide.all()  # a wider margin only adds objects
    alone = simulated_objects(scene, 4, front, Neighbourhood(hops=0))
    assert alone.tolist() == [False, False, False, False, True]
    with pytest.raises(ValueError, match="slot"):
        simulated_objects(scene, 5, front)
    with pytest.raises(ValueError, match="viewpoint"):
        simulated_objects(scene, 0, 7)


def _poses(scene: SceneSpec) -> tuple[np.ndarray, np.ndarray]:
    return np.array([[o.x, o.y] for o in scene.objects]), np.tile(QUAT, (scene.num_objects, 1))


def test_escaped_when_a_simulated_object_moves_into_a_left_out_one():
    scene = row_of_boxes()
    keep = np.array([True, True, False, False, False])  # 2 is left out, 3 cm right of 1
    xy, quat = _poses(scene)
    tilt = np.zeros(5)
    assert not escaped(scene, keep, xy, quat, xy, quat, tilt)  # nothing moved
    for dx, out in ((0.03, True), (0.02, False), (-0.03, False)):  # into 2, short of it, away from it
        moved = xy.copy()
        moved[1] += [dx, 0.0]
        assert escaped(scene, keep, xy, quat, moved, quat, tilt) == out, dx
    turned = np.tile(np.array([np.cos(np.pi / 8), 0.0, 0.0, np.sin(np.pi / 8)]), (5, 1))  # 45 degrees
    moved = xy.copy()
    moved[1] += [0.02, 0.0]  # short of 2 as it was; turned 45 degrees a 5 cm square reaches 1 cm further
    assert escaped(scene, keep, xy, quat, moved, turned, tilt)
    assert not escaped(scene, keep, xy, quat, moved, quat, tilt)
    toppled = tilt.copy()
    toppled[1] = np.pi / 2  # falling over reaches as far as 1 is tall
    moved = xy.copy()
    moved[1] += [-0.003, 0.0]
    assert escaped(scene, keep, xy, quat, moved, quat, toppled)
    # Already touching a left-out object and sliding along it is not a push into it.
    side = SceneSpec(shelf=ShelfSpec(), objects=(ObjectSpec("square", 0.0, 0.10, 0.0, (0.05, 0.05), 0.15),
                                                 ObjectSpec("square", 0.05, 0.10, 0.0, (0.05, 0.05), 0.15)),
                     target=0, scenario=1, seed=0)
    sxy, squat = _poses(side)
    along = sxy.copy()
    along[0] += [0.0, 0.01]
    assert not escaped(side, np.array([True, False]), sxy, squat, along, squat, np.zeros(2))
    into = sxy.copy()
    into[0] += [0.004, 0.0]
    assert escaped(side, np.array([True, False]), sxy, squat, into, squat, np.zeros(2))


def _outcome(n: int, touched: list[int], moved: dict[int, tuple[float, float]], xy: np.ndarray) -> dict:
    end = xy.copy()
    for i, d in moved.items():
        end[i] += d
    t = np.zeros(n, bool)
    t[touched] = True
    return dict(touched_gripper=t, touched_target=np.zeros(n, bool),
                displacement=np.linalg.norm(end - xy, axis=-1), tilt=np.zeros(n), held=True, hit_shelf=False,
                end_xy=end, end_xquat=np.tile(QUAT, (n, 1)))


def test_widen_maps_back_and_keeps_colliding_approaches():
    scene = row_of_boxes()
    xy, quat = _poses(scene)
    members, slots = np.array([0, 1]), np.array([1, 0])  # the neighbourhood world holds 1 first, then 0
    sub_xy = xy[[1, 0]]
    clean = _outcome(2, [1], {}, sub_xy)  # slot 1 is j (object 0): touched by the gripper, nothing else
    wide = widen(scene, 0, xy, quat, np.zeros(5), members, slots, clean)
    assert wide["touched_gripper"].tolist() == [True, False, False, False, False]
    assert wide["displacement"].tolist() == [0.0] * 5 and wide["held"]
    np.testing.assert_allclose(wide["end_xy"], xy)
    into_2 = _outcome(2, [1], {0: (0.035, 0.0)}, sub_xy)  # clean, but 1 was pushed into left-out 2
    assert widen(scene, 0, xy, quat, np.zeros(5), members, slots, into_2) is None
    collided = _outcome(2, [0, 1], {0: (0.035, 0.0)}, sub_xy)  # the gripper hit 1: only the touched set counts
    wide = widen(scene, 0, xy, quat, np.zeros(5), members, slots, collided)
    assert wide["touched_gripper"].tolist() == [True, True, False, False, False]
    assert wide["displacement"][1] == pytest.approx(0.035) and wide["displacement"][2] == 0.0


def test_neighbourhood_options_are_checked_and_parsed():
    assert Neighbourhood.parse("default") == Neighbourhood()
    hood = Neighbourhood.parse("corridor_margin=0.05,hops=2,bin=4")
    assert (hood.corridor_margin, hood.hops, hood.bin) == (0.05, 2, 4)
    assert Neighbourhood.parse(hood.describe()) == hood and Neighbourhood().describe() == "default"
    for text in ("hops=-1", "bin=0", "corridor_margin=nan", "radius=2", "hops=two"):
        with pytest.raises(ValueError):
            Neighbourhood.parse(text)
    with pytest.raises(TypeError, match="Neighbourhood"):
        mjx_backend.MjxRollouts(neighbourhood={"hops": 1})


def test_prepare_subset_starts_from_the_full_worlds_settled_poses():
    sim = mjx_backend.MjxRollouts(batch_size=4, neighbourhood=Neighbourhood())
    full = sim.prepare(row_of_boxes())
    members = np.sort(full.slots[[0, 1, 2]])
    sub = sim.prepare_subset(full, members, bin_size=2)
    assert sub.cpu.rm.num_objects == 4 and sub.members.tolist() == members.tolist()  # 3 padded to 4
    for i, c in zip(sub.members, sub.slots):
        a, b = full.cpu.rm.object_qpos[i], sub.cpu.rm.object_qpos[c]
        np.testing.assert_array_equal(sub.cpu.qpos0[b:b + 7], full.cpu.qpos0[a:a + 7])
        np.testing.assert_array_equal(sub.cpu.xpos0[c], full.cpu.xpos0[i])
    with pytest.raises(ValueError, match="ascending"):
        sim.prepare_subset(full, members[::-1])
    # The neighbourhood world's CPU rollout of the front approach to 0 gives the full world's labels.
    j = int(full.slots[0])
    want = full.cpu.simulate(j, 3)
    got = full.cpu.widen(j, sub.members, sub.slots, sub.cpu.simulate(int(sub.slots[list(members).index(j)]), 3),
                         Neighbourhood().clearance)
    assert got is not None
    np.testing.assert_array_equal(got["touched_gripper"], want["touched_gripper"])
    assert got["held"] == want["held"]


@pytest.mark.mjx
@pytest.mark.slow
def test_mjx_neighbourhood_rollouts_give_cpu_labels(monkeypatch):
    """The front approach to 0 steps 0 and 1 alone (2 far right is left out): CPU MuJoCo's full-world labels."""
    objs = (ObjectSpec("square", 0.0, 0.25, 0.0, (0.05, 0.05), 0.16),
            ObjectSpec("square", 0.0, 0.10, 0.3, (0.05, 0.05), 0.15),
            ObjectSpec("square", 0.2, 0.12, 0.0, (0.045, 0.045), 0.14))
    scene = SceneSpec(shelf=ShelfSpec(), objects=objs, target=0, scenario=1, seed=0)
    sim = mjx_backend.MjxRollouts(batch_size=4, neighbourhood=Neighbourhood())
    pairs = [(0, 3), (1, 3)]
    got = sim.run(scene, pairs)
    want = CpuRollouts(scene).run_all(pairs)
    for a, b in zip(want, got):
        assert a.labels.tolist() == b.labels.tolist() and a.held == b.held
    assert got[0].labels.tolist() == [1, 0, 1] and not got[0].touched_gripper[2]
    assert sim.neighbourhood_rollouts == 2 and sim.escaped_rollouts == 0
    assert sim.bodies_stepped == 2 * 2  # two objects a rollout, against the full world's four (padded)
    # Worlds made ahead and pickled (as a worker process hands them over) give the same rollouts, and no world is
    # made again.
    ahead = pickle.loads(pickle.dumps(sim.prepare_scene(scene, pairs)))
    assert set(ahead.solos) == {0, 1} and len(ahead.subsets) == 2

    def refuse(*args, **kwargs):
        raise AssertionError("a world made ahead was made again")

    sim.prepare = sim.prepare_subset = sim.prepare_solo = refuse
    again = sim.run_batch([(scene, j, k) for j, k in pairs], prepared={id(scene): ahead})
    for a, b in zip(got, again):
        assert a.labels.tolist() == b.labels.tolist()
        np.testing.assert_allclose(a.displacement, b.displacement, atol=1e-9)
    # A process that meets a structure first in worlds made elsewhere registers it so that its own worlds fit.
    fresh = mjx_backend.MjxRollouts(batch_size=4, neighbourhood=Neighbourhood())
    monkeypatch.setattr(mjx_backend, "_STRUCTURES", {})
    fresh.run_batch([(scene, j, k) for j, k in pairs], prepared={id(scene): ahead})
    fresh.prepare(scene)


def test_neighbourhood_is_part_of_a_runs_identity():
    from data_gen import generate

    assert generate.run_backend("mjx", {"neighbourhood": Neighbourhood()}) == "mjx[neighbourhood(default)]"
    assert generate.run_backend("mjx", {"neighbourhood": None}) == "mjx"
    assert generate.run_backend("cpu", {"neighbourhood": Neighbourhood()}) == "cpu"
    from data_gen.mjx_structure import StepOptions

    both = {"options": StepOptions(iterations=8), "neighbourhood": Neighbourhood(hops=2)}
    assert generate.run_backend("mjx", both) == "mjx[iterations=8;neighbourhood(hops=2)]"


def test_scenes_with_large_objects_share_a_structure():
    """Large objects are grey, the others blue; colour is never stepped, so it must not split structures."""
    sim = mjx_backend.MjxRollouts(batch_size=4)
    large = ObjectSpec("large", 0.0, 0.25, 0.0, (0.12, 0.06), 0.2)
    small = ObjectSpec("square", 0.0, 0.10, 0.0, (0.05, 0.05), 0.15)
    a = SceneSpec(shelf=ShelfSpec(), objects=(large, small), target=1, scenario=3, seed=1)
    b = SceneSpec(shelf=ShelfSpec(), objects=(small, ObjectSpec("square", 0.1, 0.25, 0.0, (0.05, 0.05), 0.15)),
                  target=0, scenario=3, seed=2)
    wa, wb = sim.prepare(a), sim.prepare(b)
    assert wa.key == wb.key  # prepare checked both against one template: same shared leaves


def test_cpu_rollouts_pickle_without_their_scratch_data():
    sim = CpuRollouts(row_of_boxes())
    copy = pickle.loads(pickle.dumps(sim))
    assert "data" not in sim.__getstate__() and copy.data is not sim.data
    a, b = sim.simulate(0, 3), copy.simulate(0, 3)
    for name in ("touched_gripper", "displacement", "end_xy"):
        np.testing.assert_array_equal(a[name], b[name])


def test_cpu_neighbourhood_rollouts_label_as_full_worlds():
    from data_gen.rollout import NeighbourhoodRollouts

    scene = row_of_boxes()
    pairs = [(j, k) for j in range(scene.num_objects) for k in (1, 3, 5)]
    full = CpuRollouts(scene).run_all(pairs)
    hood = NeighbourhoodRollouts(scene)
    local = hood.run_all(pairs)
    same = np.mean([np.array_equal(a.labels, b.labels) for a, b in zip(full, local)])
    assert same >= 0.9, same
    assert hood.local >= len(pairs) // 2 and 0 <= hood.escaped <= hood.local
    assert len(hood._worlds) < len(pairs)  # a world per distinct neighbourhood, reused
    # A world holds its members at the full world's settled poses.
    members = next(iter(hood._worlds))
    w = hood.world(members)
    np.testing.assert_array_equal(w.xpos0, hood.xpos0[list(members)])


def test_generate_with_a_neighbourhood(tmp_path):
    from data_gen import generate, shards
    from data_gen.samples import SceneConfig

    tiny = SceneConfig(num_points=128, pairs_per_scene=3, min_objects=6, max_objects=6)
    out = str(tmp_path / "nb")
    m = generate.generate("prehensile", 1, out, seed=3, shard_size=1, cfg=tiny, progress=False,
                          neighbourhood=Neighbourhood())
    assert m["backend"] == "cpu[neighbourhood(default)]" and m["counts"]["complete"]
    assert len(shards.load_shard(str(tmp_path / "nb" / shards.shard_name(0)))["labels"]) == 3
    with pytest.raises(ValueError, match="another configuration"):  # a resume without it is another run
        generate.generate("prehensile", 1, out, seed=3, shard_size=1, cfg=tiny, progress=False)
    with pytest.raises(ValueError, match="prehensile"):
        generate.generate("priority", 1, str(tmp_path / "phi"), cfg=tiny, progress=False,
                          neighbourhood=Neighbourhood())
    assert generate.run_backend("cpu", None, Neighbourhood(hops=2)) == "cpu[neighbourhood(hops=2)]"
