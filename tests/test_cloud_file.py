"""Point-cloud files in: PLY (trimesh) and PCD (ascii, binary, binary_compressed) read to points and labels, labels
or geometric segments as objects, the planner's cloud, a plan like its observation file's, bad clouds refused."""

import jax
import numpy as np
import pytest

from gp3jax import cli
from gp3jax.perception import cloud_file, observation_file as observation, segmentation, sensing
from gp3jax.planning import observed_cloud, observed_plan, planner
from gp3jax.planning.config import PlannerConfig, SearchConfig
from gp3jax.world import scenes
from gp3jax.nets import prehensile, priority
from tiny_nets import TINY


@pytest.fixture(scope="module")
def scene_obs():
    scene = scenes.real_setting(1, 3)
    return scene, sensing.observe(scene, sensing.REAL_VIEWPOINTS, width=128, height=96)


@pytest.fixture(scope="module")
def file_obs(scene_obs):
    scene, obs = scene_obs
    return observation.validate(observation.arrays_of(obs, scene.shelf, masks=obs.ids, target=scene.target))


def _all_points(f):
    """Every return of an observation file in the shelf frame, with its mask id."""
    labels = observed_plan.label(f)
    return labels.points[labels.returned], f.masks[labels.returned]


def test_ply_and_pcd_round_trips(tmp_path):
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-0.2, 0.3, (50, 3)).astype(np.float32)
    lab = rng.integers(0, 4, 50)
    got = cloud_file.read(cloud_file.write_ply(str(tmp_path / "a.ply"), xyz, lab, label_field="instance"))
    np.testing.assert_allclose(got.xyz, xyz)
    assert got.labels.tolist() == lab.tolist() and got.label_field == "instance"
    for data in ("ascii", "binary"):
        got = cloud_file.read(cloud_file.write_pcd(str(tmp_path / f"{data}.pcd"), xyz, lab, data=data))
        np.testing.assert_allclose(got.xyz, xyz, atol=1e-6)
        assert got.labels.tolist() == lab.tolist() and got.label_field == "label"
    assert cloud_file.read(cloud_file.write_ply(str(tmp_path / "n.ply"), xyz)).labels is None


def test_an_ascii_ply_with_nan_points_and_a_segment_property(tmp_path):
    path = tmp_path / "s.ply"
    path.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                    "property uchar red\nproperty int segment\nend_header\n0.1 0.2 0.05 255 3\nnan nan nan 0 -1\n"
                    "0.0 0.1 0.02 10 -1\n")
    got = cloud_file.read(str(path))
    assert got.num_points == 2 and got.labels.tolist() == [3, -1] and got.label_field == "segment"


def _lzf_literals(data: bytes) -> bytes:
    """LZF of `data` as literal runs only (valid LZF, no compression)."""
    out = bytearray()
    for i in range(0, len(data), 32):
        chunk = data[i:i + 32]
        out += bytes([len(chunk) - 1]) + chunk
    return bytes(out)


def test_binary_compressed_pcd_and_lzf_back_references(tmp_path):
    xyz = np.array([[0.1, 0.2, 0.05], [0.0, 0.1, 0.02], [-0.1, 0.15, 0.1]], np.float32)
    lab = np.array([1, 2, 2], np.uint32)
    columns = xyz[:, 0].tobytes() + xyz[:, 1].tobytes() + xyz[:, 2].tobytes() + lab.tobytes()  # field by field
    packed = _lzf_literals(columns)
    header = ("VERSION 0.7\nFIELDS x y z label\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\nWIDTH 3\nHEIGHT 1\n"
              "POINTS 3\nDATA binary_compressed\n").encode()
    path = tmp_path / "c.pcd"
    path.write_bytes(header + np.array([len(packed), len(columns)], "<u4").tobytes() + packed)
    got = cloud_file.read(str(path))
    np.testing.assert_allclose(got.xyz, xyz)
    assert got.labels.tolist() == [1, 2, 2]
    # "abcabcabca": 3 literals, then a back reference 3 back of length 7 (overlapping itself).
    assert cloud_file.lzf_decompress(bytes([2]) + b"abc" + bytes([(5 << 5) | 0, 2]), 10) == b"abcabcabca"


def test_an_unlabelled_cloud_is_segmented_from_its_geometry(file_obs, scene_obs):
    scene, _ = scene_obs
    xyz, ids = _all_points(file_obs)
    labels = observed_cloud.label_points(cloud_file.PointFile(xyz, None), scene.shelf)
    assert labels.source == "depth"
    truth = np.where(observed_cloud.inside_crop(xyz, scene.shelf), ids, -1)
    m = segmentation.match(labels.slots, truth, scene.num_objects, min_true_pixels=30)
    assert m["recall"] >= 0.9 and m["precision"] >= 0.75


def test_labels_name_the_objects_and_the_target(file_obs, scene_obs):
    scene, _ = scene_obs
    xyz, ids = _all_points(file_obs)
    labels = observed_cloud.label_points(cloud_file.PointFile(xyz, np.where(ids >= 0, ids + 10, -1), "label"),
                                         scene.shelf)
    assert labels.source == "labels" and labels.slot_ids.tolist() == sorted(set((ids[ids >= 0] + 10).tolist()))
    t = observed_plan.resolve_target(scene.target + 10, labels)
    assert labels.slot_ids[t] == scene.target + 10
    point = ",".join(str(v) for v in xyz[ids == scene.target][0])
    assert observed_plan.resolve_target(f"point:{point}", labels) == t
    with pytest.raises(ValueError, match="no object with label 99"):
        observed_plan.resolve_target(99, labels)


def _tiny(shelf):
    nets = (prehensile.init(jax.random.key(2), TINY), TINY), (priority.init(jax.random.key(1), TINY), TINY)
    # A low pass mark: the untrained networks' scores pass, so that there is a plan to compare.
    cfg = PlannerConfig(search=SearchConfig(num_simulations=4, threshold=0.05), cloud_samples=1,
                                psi_pieces=None, psi_veto=None, fallback_thresholds=())
    return planner.Planner(*nets, config=cfg, viewpoints=sensing.REAL_VIEWPOINTS, shelf=shelf)


@pytest.mark.slow  # compiles a search (tiny networks)
def test_a_ply_of_a_simulated_scene_plans_as_its_npz(file_obs, scene_obs, tmp_path):
    """The PLY holds the merged cloud the .npz's plan was made on (shelf frame, mask ids as labels): the cloud
    the planner gets from it is the same, and so is the plan."""
    scene, _ = scene_obs
    p = _tiny(scene.shelf)
    labels = observed_plan.label(file_obs)
    from_npz = observed_plan.cloud_of(file_obs, labels.slots, 128, p.config.num_slots, 3, 1)
    pos, quat = sensing.REAL_VIEWPOINTS.poses(scene.shelf)
    valid = np.asarray(from_npz.valid)
    shelf_xyz = np.asarray(from_npz.xyz)[valid] @ segmentation._quat_mat(quat[2]).T + pos[2]
    obj = np.asarray(from_npz.obj)[valid]
    ids = np.where(obj >= 0, labels.slot_ids[np.clip(obj, 0, None)], -1)
    path = cloud_file.write_ply(str(tmp_path / "scene.ply"), shelf_xyz, ids)
    pf = cloud_file.read(path)
    cl = observed_cloud.label_points(pf, scene.shelf)
    from_ply = observed_cloud.build_cloud(cl.points, cl.slots, sensing.REAL_VIEWPOINTS, scene.shelf, 128,
                                          p.config.num_slots)
    np.testing.assert_array_equal(np.asarray(from_ply.obj), np.asarray(from_npz.obj))
    np.testing.assert_allclose(np.asarray(from_ply.xyz), np.asarray(from_npz.xyz), atol=1e-5)
    want = observed_plan.plan_observation(file_obs, scene.target, p, num_points=128, seed=3)
    got = observed_cloud.plan_cloud(pf, scene.shelf, scene.target, p, num_points=128, seed=3)
    assert want.plan.found and got.plan.objects == want.plan.objects and got.plan.views == want.plan.views
    assert got.plan.target_view == want.plan.target_view and got.moves[0]["object"] == want.moves[0]["object"]


BAD_CLOUDS = {  # name: (file text or bytes, extra CLI arguments, words the one line must hold)
    "an empty file": (b"", [], "is empty"),
    "not a cloud": (b"hello world\n", [], "neither a PLY"),
    "an npz": (b"PK\x03\x04" + bytes(30), [], "plan it with --observation"),
    "a broken PLY": (b"ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nend_header\n1\n", [],
                     "not a readable PLY"),
    "a PCD cut short": (b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 10\nHEIGHT 1\n"
                        b"POINTS 10\nDATA binary\n" + bytes(20), [], "is cut short"),
    "a PCD without DATA": (b"VERSION 0.7\nFIELDS x y z\n", [], "without a DATA line"),
    "a PCD without z": (b"VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\n"
                        b"DATA ascii\n0.1 0.2\n", [], "has no z coordinate"),
    "a PCD of bad type": (b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 3\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\n"
                          b"POINTS 1\nDATA ascii\n0.1 0.2 0.3\n", [], "which PCD does not define"),
    "fractional labels": ("pts", ["labels:0.5"], "whole instance ids"),
    "points in millimetres": ("pts", ["scale:1000"], "look like millimetres"),
    "points in another frame": ("pts", ["shift:2"], "--shelf-pose"),
    "no shelf": ("pts", ["no-shelf"], "--cloud needs --shelf"),
    "a shelf in millimetres": ("pts", ["--shelf", "400,280,300"], "looks like millimetres"),
    "a bad shelf pose": ("pts", ["--shelf-pose", "1,2,3"], "--shelf-pose '1,2,3'"),
    "a pixel target": ("pts", ["--target", "pixel:0,1,2"], "has no pixels"),
    "angles outside training": ("pts", ["--angles=-45,0,45"], "--angles: view 0 at -45.0"),
    "no labelled point on the shelf": ("pts", ["labels:none"], "no labelled point"),
}


@pytest.mark.parametrize("name", list(BAD_CLOUDS))
def test_every_bad_cloud_is_one_line(name, file_obs, scene_obs, tmp_path, capsys):
    scene, _ = scene_obs
    content, extra, words = BAD_CLOUDS[name]
    path = str(tmp_path / ("c.pcd" if b"VERSION" in (content if isinstance(content, bytes) else b"") else "c.ply"))
    if content == "pts":
        xyz, ids = _all_points(file_obs)
        xyz, ids = xyz[::4], ids[::4]
        opts = dict(e.split(":") for e in extra if ":" in e)
        xyz = xyz * float(opts.get("scale", 1)) + float(opts.get("shift", 0))
        if "labels" in opts:
            lab = np.full(len(ids), -1.0) if opts["labels"] == "none" else np.where(ids >= 0, ids, 0) + 0.5
            data = np.zeros(len(xyz), [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("label", "<f4")])
            data["x"], data["y"], data["z"], data["label"] = *xyz.T, lab
            with open(path, "wb") as f:
                f.write(f"ply\nformat binary_little_endian 1.0\nelement vertex {len(xyz)}\nproperty float x\n"
                        "property float y\nproperty float z\nproperty float label\nend_header\n".encode())
                f.write(data.tobytes())
        else:
            cloud_file.write_ply(path, xyz, ids)
        extra = [e for e in extra if ":" not in e or e.startswith(("pixel", "--"))]
    else:
        open(path, "wb").write(content)
    sh = scene.shelf
    argv = ["plan", "--cloud", path]
    if "no-shelf" not in extra and "--shelf" not in extra:
        argv += ["--shelf", f"{sh.width},{sh.depth},{sh.height}"]
    if "--target" not in extra:
        argv += ["--target", "0"]
    code = cli.main(argv + [e for e in extra if e != "no-shelf"])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, (code, err)
    assert lines[0].startswith("gp3 plan: error: ") and words in lines[0], lines[0]
