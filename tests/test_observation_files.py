"""Broken observation files: each one, planned with `gp3 plan --observation`, is one line on stderr that names the
field or the file and the likely cause, exit code 2, no traceback; valid files of either setting still load."""

import io
import os
import pickle
import zipfile

import numpy as np
import pytest

from gp3jax import cli
from gp3jax.perception import observation_file as observation, sensing
from gp3jax.perception.observation_fields import ObservationFileError
from gp3jax.perception.segmentation import _quat_mat
from gp3jax.world import scenes


@pytest.fixture(scope="module")
def entries():
    """A small valid file's entries: the real setting's 5 views of 24 x 32 pixels, masks, noise."""
    scene = scenes.real_setting(1, 3)
    obs = sensing.observe(scene, sensing.REAL_VIEWPOINTS, width=32, height=24, noise=sensing.DepthNoise(), seed=3)
    return observation.arrays_of(obs, scene.shelf, masks=obs.ids, target=scene.target)


def _mats(d):
    """cam_to_shelf [K, 4, 4] of the entries' cam_pos and cam_quat."""

    m = np.stack([np.eye(4)] * len(d["cam_pos"]))
    for k, (p, q) in enumerate(zip(d["cam_pos"], d["cam_quat"])):
        m[k, :3, :3], m[k, :3, 3] = _quat_mat(q), p
    return m


def _npz(path, d, compressed=True):
    with open(path, "wb") as f:
        (np.savez_compressed if compressed else np.savez)(f, **d)


def _changed(**changes):
    """A writer of the valid entries with some replaced (None: removed)."""
    def write(path, d):
        d = dict(d)
        for k, v in changes.items():
            if v is None:
                d.pop(k, None)
            else:
                d[k] = v(d) if callable(v) else v
        _npz(path, d)
    return write


def _poses(change):
    """A writer of the entries with cam_to_shelf = change(the valid 4 x 4 poses) instead of cam_pos, cam_quat."""
    def write(path, d):
        m = change(_mats(d))
        d = {k: v for k, v in d.items() if k not in ("cam_pos", "cam_quat")}
        _npz(path, dict(d, cam_to_shelf=m))
    return write


def _truncated(path, d):
    buf = io.BytesIO()
    np.savez_compressed(buf, **d)
    open(path, "wb").write(buf.getvalue()[: len(buf.getvalue()) // 2])


def _bad_crc(path, d):
    _npz(path, d, compressed=False)
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("depth.npy")
    raw = bytearray(open(path, "rb").read())
    at = info.header_offset + 30 + len(info.filename) + info.compress_size // 2  # inside depth's data
    raw[at] ^= 0xFF
    open(path, "wb").write(bytes(raw))


def _npy(path, d):
    with open(path, "wb") as f:
        np.save(f, d["depth"])


def _bytes(data):
    def write(path, d):
        open(path, "wb").write(data)
    return write


def _zip_with_text(path, d):
    _npz(path, d)
    with zipfile.ZipFile(path, "a") as z:
        z.writestr("notes.txt", "shelf in lab 3")


def _pickled_masks(path, d):
    """Masks as an object array of per-view arrays (np.savez pickles it)."""
    masks = np.empty(len(d["masks"]), dtype=object)
    masks[:] = list(d["masks"])
    _npz(path, dict(d, masks=masks))


def _folder(path, d):
    os.mkdir(path)


def _rename(old, new):
    def write(path, d):
        d = dict(d)
        d[new] = d.pop(old)
        _npz(path, d)
    return write


def _opengl(m):
    out = m.copy()
    out[:, :3, :3] = m[:, :3, :3] @ np.diag([1.0, -1.0, -1.0])
    return out


def _flip_view(d):
    depth = d["depth"].copy()
    depth[2] = np.nan
    return depth


def _other_resolution(d):
    k = d["intrinsics"].copy()
    k[:2] *= 4  # for images 4 times as large
    return k


def _normalised(d):
    k = d["intrinsics"].copy()
    k[0] /= d["depth"].shape[2]
    k[1] /= d["depth"].shape[1]
    return k


def _empty_file(path, d):
    open(path, "wb").close()


BAD = {  # name: (writer, words the one line must hold)
    "truncated archive": (_truncated, "cut short"),
    "bad CRC in depth": (_bad_crc, "'depth': its data in the archive is damaged (bad CRC-32"),
    "a .npy named .npz": (_npy, "single .npy array"),
    "a text file": (_bytes(b"depth,intrinsics\n0.4,0.5\n"), "is a text file"),
    "a PNG named .npz": (_bytes(b"\x89PNG\r\n\x1a\n" + bytes(64)), "is a PNG image"),
    "a pickle": (lambda path, d: open(path, "wb").write(pickle.dumps(dict(d))), "Python pickle"),
    "an empty file": (_empty_file, "is empty"),
    "a folder": (_folder, "is a folder"),
    "a PLY cloud": (_bytes(b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n"), "--cloud"),
    "a text member in the archive": (_zip_with_text, "'notes.txt', which is not a numpy array"),
    "pickled object array": (_pickled_masks, "'masks': holds Python objects"),
    "no depth": (_changed(depth=None), "'depth': missing"),
    "intrinsics named K": (_rename("intrinsics", "K"), "the file holds 'K': name it 'intrinsics'"),
    "no shelf size": (_changed(shelf_size=None), "'shelf_size': missing"),
    "no camera poses": (_changed(cam_pos=None, cam_quat=None), "'cam_pos': missing"),
    "masks named mask": (_rename("masks", "mask"), "'mask': is not a field"),
    "depth as uint16 millimetres": (_changed(depth=lambda d: np.nan_to_num(d["depth"] * 1000).astype(np.uint16)),
                                    "millimetres"),
    "depth in millimetres": (_changed(depth=lambda d: d["depth"] * 1000), "'depth': looks like millimetres: values "
                             "up to"),
    "depth in centimetres": (_changed(depth=lambda d: d["depth"] * 100), "looks like centimetres"),
    "depth transposed [K, W, H]": (_changed(depth=lambda d: d["depth"].transpose(0, 2, 1).copy(),
                                            masks=lambda d: d["masks"].transpose(0, 2, 1).copy()),
                                   "stored [K, W, H]"),
    "depth of one view without K": (_changed(depth=lambda d: d["depth"][0]), "add a leading axis"),
    "depth with a channel axis": (_changed(depth=lambda d: d["depth"][..., None]), "channel axis"),
    "depth as strings": (_changed(depth=np.array(["0.4", "0.5"])), "floating-point metres"),
    "infinite depth": (_changed(depth=lambda d: np.where(np.isnan(d["depth"]), np.inf, d["depth"])),
                       "'depth': holds infinite or negative"),
    "negative depth": (_changed(depth=lambda d: -d["depth"]), "'depth': holds infinite or negative"),
    "no return at all": (_changed(depth=lambda d: np.zeros_like(d["depth"])), "no return at all"),
    "an empty view": (_changed(depth=_flip_view), "views [2] have no return"),
    "NaN camera position": (_changed(cam_pos=lambda d: np.where(np.eye(5, 3, dtype=bool), np.nan, d["cam_pos"])),
                            "'cam_pos': holds NaN"),
    "shelf size in millimetres": (_changed(shelf_size=lambda d: d["shelf_size"] * 1000),
                                  "'shelf_size': [400, 280, 300] looks like millimetres"),
    "shelf size in centimetres": (_changed(shelf_size=lambda d: d["shelf_size"] * 100), "looks like centimetres"),
    "negative shelf size": (_changed(shelf_size=lambda d: -d["shelf_size"]), "must be positive"),
    "a shelf a few mm tall": (_changed(shelf_size=lambda d: d["shelf_size"] * [1, 1, 0.01]),
                              "not a plausible shelf"),
    "camera positions in millimetres": (_changed(cam_pos=lambda d: d["cam_pos"] * 1000),
                                        "'cam_pos': the cameras stand"),
    "angles of +-60 on cameras at +-20": (_changed(angles=lambda d: d["angles"] * 3), "'angles': the file gives"),
    "angles in radians": (_changed(angles=lambda d: np.radians(d["angles"])), "look like radians"),
    "angles in reverse order": (_changed(angles=lambda d: d["angles"][::-1].copy()), "another order"),
    "OpenGL camera axes": (_poses(_opengl), "OpenGL"),
    "quaternions in (x, y, z, w) order": (_changed(cam_quat=lambda d: d["cam_quat"][:, [1, 2, 3, 0]].copy()),
                                          "(x, y, z, w) order"),
    "shelf-to-camera poses": (_poses(lambda m: np.linalg.inv(m)), "inverted (shelf-to-camera)"),
    "poses in a base frame without shelf_pose": (_poses(lambda m: np.einsum("ij,kjl->kil", _base(), m)),
                                                 "'cam_to_shelf'"),
    "a non-unit quaternion": (_changed(cam_quat=lambda d: d["cam_quat"] * 1.1), "unit norm"),
    "a bad last pose row": (_poses(lambda m: m + np.eye(4)[3] * 0.5), "last row must be [0, 0, 0, 1]"),
    "a pose with a scaled rotation": (_poses(lambda m: m @ np.diag([2.0, 2, 2, 1])), "not a rotation"),
    "transposed intrinsics": (_changed(intrinsics=lambda d: d["intrinsics"].T.copy()), "it is transposed"),
    "intrinsics of another resolution": (_changed(intrinsics=_other_resolution), "another resolution"),
    "normalised intrinsics": (_changed(intrinsics=_normalised), "normalised"),
    "intrinsics of the wrong shape": (_changed(intrinsics=np.eye(4)), "'intrinsics': must have shape"),
    "NaN intrinsics": (_changed(intrinsics=lambda d: d["intrinsics"] * np.nan), "'intrinsics': holds NaN"),
    "float masks": (_changed(masks=lambda d: d["masks"].astype(np.float32)), "'masks': must be integers"),
    "masks transposed": (_changed(masks=lambda d: d["masks"].transpose(0, 2, 1).copy()), "transposed"),
    "mask ids below -1": (_changed(masks=lambda d: d["masks"] - 5), "'masks': ids must be >= 0"),
    "poses of fewer views than depth": (_changed(cam_pos=lambda d: d["cam_pos"][:3]), "'cam_pos': must have shape"),
    "a shelf pose that is no rigid motion": (_changed(shelf_pose=2 * np.eye(4)), "'shelf_pose'"),
    "a target that is a name": (_changed(target=np.array("cup")), "'target'"),
    "cam_pos and cam_to_shelf disagree": (
        lambda path, d: _npz(path, dict(d, cam_to_shelf=_mats(d), cam_pos=d["cam_pos"] + 0.05)),
        "'cam_pos': disagrees with cam_to_shelf"),
}


def _base():
    """A base frame the shelf stands in, 1 m and 40 degrees away."""

    m = np.eye(4)
    m[:3, :3] = _quat_mat(np.array([np.cos(0.35), 0, 0, np.sin(0.35)]))
    m[:3, 3] = [0.8, -1.0, 0.7]
    return m


def test_the_valid_files_of_both_settings_load(entries, tmp_path):
    path = str(tmp_path / "ok.npz")
    _npz(path, entries)
    assert observation.load(path).num_views == 5
    for scenario, seed in ((1, 0), (2, 1), (3, 2)):  # the paper's 7 views at full size, with noise
        scene = scenes.sample(scenario, seed)
        obs = sensing.observe(scene, noise=sensing.DepthNoise(), seed=seed)
        observation.validate(observation.arrays_of(obs, scene.shelf, masks=obs.ids))
    # Camera-to-base poses with the shelf's pose in the base frame are fine.
    observation.validate(_poses_in_base(entries))


def _poses_in_base(d):
    rest = {k: v for k, v in d.items() if k not in ("cam_pos", "cam_quat")}
    return dict(rest, cam_to_shelf=np.einsum("ij,kjl->kil", _base(), _mats(d)), shelf_pose=_base())


@pytest.mark.parametrize("name", list(BAD))
def test_every_broken_file_is_one_line_naming_the_problem(name, entries, tmp_path, capsys):
    write, words = BAD[name]
    path = str(tmp_path / "observation.npz")
    write(path, dict(entries))
    code = cli.main(["plan", "--observation", path, "--target", "0"])
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, (code, err)
    assert lines[0].startswith("gp3 plan: error: ") and words in lines[0], lines[0]


def test_there_are_at_least_25_kinds_of_broken_file():
    assert len(BAD) >= 25


def test_the_errors_name_the_field(entries):
    d = dict(entries, depth=entries["depth"] * 1000)
    with pytest.raises(ObservationFileError) as e:
        observation.validate(d)
    assert e.value.field == "depth" and "values up to" in str(e.value)
