"""`gp3 view`: the scene description (no viewer library needed), its sources and bad input, the HTML recording,
and, where viser and Chromium are installed, the live viewer drawn in a headless browser."""

import io
import json
import os
import socket
import sys

import numpy as np
import pytest

from gp3jax import cli
from gp3jax.viewer import browser, record, sources
from gp3jax.viewer.scene import (BACKGROUND_COLOUR, TARGET_COLOUR, describe_move, format_psi_row, point_colours, prism,
                                 shelf_boxes)
from gp3jax.world import oracle, scenes
from gp3jax.world.geometry import PAPER_ANGLES, viewpoint_xy

try:
    import viser  # noqa: F401

    HAVE_VISER = True
except ImportError:
    HAVE_VISER = False
CHROMIUM = browser.find_chromium()
needs_viser = pytest.mark.skipif(not HAVE_VISER, reason="viser is not installed (pip install -e '.[viewer]')")
needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium on PATH (Debian: apt-get install chromium)")


def oracle_moves(scene):
    """The fewest relocations the oracle finds, each from its first free viewpoint, then the target's grasp."""
    table = oracle.pair_table(scene, PAPER_ANGLES)
    _, seq = oracle.min_relocations(table, scene.target)
    present = np.ones(scene.num_objects, bool)
    moves = []
    for obj in seq + [scene.target]:
        view = int(np.flatnonzero(oracle.prehensile_views(table, present)[obj])[0])
        moves.append((int(obj), view))
        present[obj] = False
    return moves


@pytest.fixture(scope="module")
def scene():
    return scenes.sample(2, 0)


@pytest.fixture(scope="module")
def vs(scene):
    """The demo scene's shortest oracle episode replayed with the oracle's readout, 128-point clouds."""
    moves = oracle_moves(scene)
    p = sources.make_planner(True, scene, PAPER_ANGLES)
    steps = sources.replay_steps(scene, moves, grasped=[True] * len(moves))
    return sources.build(scene, steps, p, PAPER_ANGLES, "test scene", {"success": True}, num_points=128)


def test_scene_description(vs, scene):
    n, k = scene.num_objects, len(PAPER_ANGLES)
    names = [b[0] for b in shelf_boxes(scene.shelf)]
    assert names == ["floor", "top", "left", "right", "back"]
    floor = dict((b[0], b) for b in shelf_boxes(scene.shelf))["floor"]
    assert np.isclose(floor[1][2] + floor[2][2] / 2, 0.0)  # the floor's top face is z = 0
    assert (vs.colours[scene.target] == TARGET_COLOUR).all()
    assert (point_colours(np.array([-1, scene.target, 99]), vs.colours)
            == np.stack([BACKGROUND_COLOUR, TARGET_COLOUR, BACKGROUND_COLOUR])).all()
    assert len(vs.cameras) == k
    xy = viewpoint_xy(scene.shelf, PAPER_ANGLES)
    assert np.allclose([c.position[:2] for c in vs.cameras], xy)
    table = oracle.pair_table(scene, PAPER_ANGLES)
    assert vs.frames[-1].obj == scene.target
    for f in vs.frames:
        assert f.cloud_xyz.shape[1] == 3 and 0 < len(f.cloud_xyz) <= 128
        lo, hi = -scene.shelf.width / 2 - 0.02, scene.shelf.width / 2 + 0.02
        assert (f.cloud_xyz[:, 0] > lo).all() and (f.cloud_xyz[:, 0] < hi).all()
        assert (f.cloud_xyz[:, 1] > -0.01).all() and (f.cloud_xyz[:, 1] < scene.shelf.depth + 0.02).all()
        seen = set(np.unique(f.cloud_obj[f.cloud_obj >= 0]).tolist())
        assert seen <= set(np.flatnonzero(f.present).tolist())  # removed objects are gone from the cloud
        assert np.allclose(f.corridor[0] + f.corridor[3], 2 * xy[f.view])  # the corridor starts at the viewpoint
        assert f.corridor_z[0] < f.corridor_z[1] < scene.objects[f.obj].height
        r = f.readout
        assert r.source == "oracle" and r.psi.shape == (n, n, k) and r.phi.shape == (n,)
        assert np.array_equal(r.psi > 0.5, table)
        assert r.prehensile[f.obj]  # every move of the shortest sequence is of a prehensile object
        row = vs.psi_row(f.index, f.obj)
        assert row["prehensile"] and vs.angles[f.view] in row["free_viewpoints"]
    # The target's row at the first move: exactly the present pairs the oracle blocks.
    row = vs.psi_row(0, scene.target)
    want = {(i, v) for i in range(n) for v in range(k) if not table[scene.target, i, v]}
    assert {(b["object"], b["viewpoint"]) for b in row["blocked_by"]} == want
    assert not row["prehensile"]
    text = format_psi_row(row, vs.angles)
    assert "not prehensile" in text and text.count("\n| ") == k + 1  # the header and one line per viewpoint
    gone = vs.psi_row(len(vs.frames) - 1, vs.frames[0].obj)
    assert not gone["present"] and "no longer on the shelf" in format_psi_row(gone, vs.angles)
    assert "Move 1 of" in describe_move(vs, 0)
    with pytest.raises(ValueError, match="not a slot"):
        vs.psi_row(0, n)
    d = json.loads(json.dumps(vs.to_dict()))
    assert len(d["frames"]) == len(vs.frames) and len(d["frames"][0]["rows"]) == n


def test_prism_is_closed_and_outward():
    sq = np.array([[0.0, 0], [1, 0], [1, 1], [0, 1], [0, 1]])  # a padded vertex is dropped
    v, f = prism(sq, 0.0, 2.0)
    assert v.shape == (8, 3) and f.shape == (12, 3)
    tri = v[f]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    outward = tri.mean(1) - v.mean(0)
    assert ((normals * outward).sum(1) > 0).all()
    assert np.isclose(np.abs(normals).sum() / 2, 2 * 1 + 4 * 2)  # closed: twice the surface area, halved


def test_replay_infers_what_came_out(scene):
    t = scene.target
    other = (t + 1) % scene.num_objects
    steps = sources.replay_steps(scene, [(other, 0), (other, 1), (t, 2)], success=True)
    assert [s.present[other] for s in steps] == [True, True, False]  # moved again: the first try failed
    assert steps[2].present[t]
    with pytest.raises(ValueError, match="not an object slot"):
        sources.replay_steps(scene, [(scene.num_objects, 0)])


def test_recording_is_self_contained(vs, tmp_path):
    path = record.write_html(vs, str(tmp_path / "sub" / "plan.html"))
    text = open(path, encoding="utf-8").read()
    assert "<script src" not in text and "http://" not in text and "https://" not in text
    blob = text.split('<script id="scene-data" type="application/json">')[1].split("</script>")[0]
    data = json.loads(blob)
    assert data["target"] == vs.scene.target and len(data["frames"]) == len(vs.frames)
    assert "Move 1 of" in data["frames"][0]["text"]


def write_demo_folder(folder, scene, moves):
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, "scene.json"), "w") as f:
        f.write(scene.to_json())
    plans = [{"objects": [o for o, _ in moves[m:-1]], "views": [v for _, v in moves[m:-1]],
              "target_view": moves[-1][1], "threshold": 0.7, "pessimism": 0.0} for m in range(len(moves))]
    with open(os.path.join(folder, "episode.json"), "w") as f:
        json.dump({"success": True, "moves": [list(m) for m in moves], "collisions": 0, "reason": "target retrieved",
                   "plans": plans}, f)


def test_view_records_an_episode_file(scene, tmp_path, capsys):
    moves = oracle_moves(scene)
    write_demo_folder(str(tmp_path / "demo"), scene, moves)
    out = str(tmp_path / "view.html")
    assert cli.main(["view", str(tmp_path / "demo"), "--oracle", "--num-points", "128", "--record", out]) == 0
    data = json.loads(open(out).read().split('type="application/json">')[1].split("</script>")[0])
    assert [(f["obj"], f["view"]) for f in data["frames"]] == moves
    assert data["frames"][0]["plan"]["objects"] == [o for o, _ in moves[:-1]]
    # An evaluate folder's record of the same episode.
    ev = tmp_path / "eval"
    ev.mkdir()
    rec = {"planner": "gp3-oracle", "scenario": 2, "episode": 0, "scene_seed": 0, "setting": "paper",
           "success": True, "reason": "target retrieved", "moves": [list(m) for m in moves],
           "move_records": [{"obj": o, "view": v, "grasped": True, "collided": []} for o, v in moves]}
    (ev / "episodes.jsonl").write_text(json.dumps(rec) + "\n")
    assert cli.main(["view", str(ev), "--num-points", "128", "--record", out]) == 0
    data = json.loads(open(out).read().split('type="application/json">')[1].split("</script>")[0])
    assert len(data["frames"]) == len(moves) and data["frames"][0]["rows"][0]["source"] == "oracle"
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize("case, message", [
    ("missing", "no such file or folder"),
    ("unknown", "unknown file type"),
    ("empty_folder", "holds no episodes"),
    ("empty_jsonl", "holds no episodes"),
    ("not_episode", "not an episode"),
    ("observation", "observation field"),
])
def test_bad_input_gives_one_clear_error(case, message, tmp_path, capsys):
    path = tmp_path / case
    if case == "unknown":
        path = tmp_path / "plan.txt"
        path.write_text("hello")
    elif case == "empty_folder":
        path.mkdir()
    elif case == "empty_jsonl":
        path.mkdir()
        (path / "episodes.jsonl").write_text("")
    elif case == "not_episode":
        path = tmp_path / "x.json"
        path.write_text('{"a": 1}')
    elif case == "observation":
        path = tmp_path / "obs.npz"
        np.savez(path, depth=np.zeros(1))
    with pytest.raises(ValueError, match=message):
        sources.load(str(path))
    assert cli.main(["view", str(path), "--record", str(tmp_path / "o.html")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gp3 view: error:") and message in err[0]


def test_imports_and_explains_without_viser(monkeypatch, capsys):
    from gp3jax.viewer import server

    monkeypatch.setitem(sys.modules, "viser", None)  # import viser now raises ImportError
    with pytest.raises(ImportError, match=r"pip install -e '\.\[viewer\]'"):
        server.require_viser()
    assert cli.main(["view", "--oracle"]) == 2  # refused before any planning
    assert "pip install -e '.[viewer]'" in capsys.readouterr().err


@needs_viser
def test_port_in_use_gives_the_next_free_port(vs):
    from gp3jax.viewer.server import ViewerApp

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        taken = s.getsockname()[1]
        app = ViewerApp(vs, host="127.0.0.1", port=taken)
        try:
            assert app.port != taken and app.url == f"http://127.0.0.1:{app.port}/"
        finally:
            app.stop()
    with pytest.raises(ValueError, match="port"):
        ViewerApp(vs, port=70000)


def shelf_region_ink(png: bytes, box=(0.2, 0.2, 0.65, 0.8)) -> float:
    """Fraction of pixels in the box (fractions of width / height: left, top, right, bottom) that differ from the
    picture's top-left pixel, the background."""
    import matplotlib.image as mpimg

    img = mpimg.imread(io.BytesIO(png), format="png")[..., :3]
    h, w = img.shape[:2]
    region = img[int(box[1] * h):int(box[3] * h), int(box[0] * w):int(box[2] * w)]
    return float((np.abs(region - img[2, 2]).max(-1) > 0.1).mean())


@pytest.mark.slow
@needs_chromium
@needs_viser
def test_live_viewer_draws_in_headless_chromium(vs):
    from gp3jax.viewer.server import ViewerApp

    app = ViewerApp(vs, host="127.0.0.1", port=0)
    connected = []  # viser's own record of the browser's connection, polled until the page has connected

    def ready() -> bool:
        connected.append(app.clients())
        return connected[-1] > 0

    try:
        # Software WebGL on a busy machine takes a while to draw: capture until the shelf's region has ink.
        png = browser.screenshot_live(app.url, ready=ready, settle_s=2.0, timeout=300,
                                      until=lambda png: shelf_region_ink(png) > 0.05)
    finally:
        app.stop()
    assert max(connected) >= 1
    assert shelf_region_ink(png) > 0.05


@pytest.mark.slow
@needs_chromium
def test_recording_draws_in_headless_chromium(vs, tmp_path):
    path = record.write_html(vs, str(tmp_path / "plan.html"))
    png = browser.screenshot_file(path, wait_ms=2000)
    assert shelf_region_ink(png) > 0.05


@pytest.mark.slow
def test_view_plans_a_scenario(tmp_path, capsys):
    out = str(tmp_path / "plan.html")
    assert cli.main(["view", "--scenario", "2", "--seed", "0", "--oracle", "--num-points", "128",
                     "--record", out]) == 0
    data = json.loads(open(out).read().split('type="application/json">')[1].split("</script>")[0])
    assert data["outcome"]["success"] and data["frames"][-1]["obj"] == data["target"]
    assert all(f["plan"] is not None and f["rows"] for f in data["frames"])


def test_an_observation_file_is_planned_and_drawn(tmp_path):
    """A robot's observation file (here a simulated one, written with its masks): one frame, objects as the boxes
    over their points, the plan of `plan_observation` and the network's readout."""
    import jax

    from gp3jax.nets import prehensile, priority
    from gp3jax.perception import observation_file, sensing
    from gp3jax.planning import observed_plan, planner
    from gp3jax.planning.config import PlannerConfig, SearchConfig
    from tiny_nets import TINY

    scene = scenes.sample(1, 7)
    obs = sensing.observe(scene)
    path = observation_file.save(str(tmp_path / "o.npz"), obs, scene.shelf, masks=obs.ids, target=scene.target)
    nets = (prehensile.init(jax.random.key(2), TINY), TINY), (priority.init(jax.random.key(1), TINY), TINY)
    cfg = PlannerConfig(search=SearchConfig(num_simulations=4), cloud_samples=1, psi_pieces=None,
                        psi_veto=None, fallback_thresholds=())
    p = planner.Planner(*nets, config=cfg)
    vs = sources.from_observation_file(path, num_points=128, planner=p)
    labels = observed_plan.label(observation_file.load(path))
    want = observed_plan.plan_observation(observation_file.load(path), scene.target, planner=p, labels=labels,
                                          num_points=128)
    assert len(vs.frames) == 1 and vs.scene.num_objects == labels.num_objects
    assert vs.scene.target == want.target and vs.frames[0].plan["objects"] == list(want.plan.objects)
    f = vs.frames[0]
    assert f.readout is not None and f.readout.source == "network" and len(f.cloud_xyz) > 0
    for k, o in enumerate(vs.scene.objects):  # each box stands near the object whose points made it
        true = scene.objects[int(labels.slot_ids[k])]
        assert np.hypot(o.x - true.x, o.y - true.y) < 0.05
    with pytest.raises(ValueError, match="names no target"):
        bare = tmp_path / "bare.npz"
        observation_file.save(str(bare), obs, scene.shelf, masks=obs.ids)
        sources.from_observation_file(str(bare), planner=p)
