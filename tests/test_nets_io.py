"""Weight files: exact round trip and clear errors on every kind of bad file."""

import dataclasses
import zipfile

import jax
import numpy as np
import pytest

from gp3jax.nets import SMALL, SAConfig, prehensile, priority
from gp3jax.nets.io import FORMAT_VERSION, flatten_params, load_params, save_params


@pytest.fixture(scope="module")
def psi():
    return prehensile.init(jax.random.key(0), SMALL)


def rewrite(src, dst, change):
    with np.load(src) as z:
        entries = {k: z[k] for k in z.files}
    change(entries)
    with open(dst, "wb") as f:
        np.savez(f, **entries)


@pytest.mark.parametrize("module", [prehensile, priority])
def test_round_trip_exact(tmp_path, module):
    params = module.init(jax.random.key(3), SMALL)
    path = tmp_path / "w.npz"
    save_params(path, params, SMALL, module.NET_NAME)
    loaded, cfg = load_params(path, module.NET_NAME, SMALL)
    assert cfg == SMALL
    a, b = flatten_params(params), flatten_params(loaded)
    assert sorted(a) == sorted(b) and "sa1/mlp0/w" in a and "head/fc0/b" in a
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
        assert b[k].dtype == np.float32
    x = np.random.default_rng(0).uniform(-0.3, 0.3, (2, 64, 4)).astype(np.float32)
    v = np.ones((2, 64), bool)
    np.testing.assert_array_equal(np.asarray(module.apply(params, x, v, SMALL)),
                                  np.asarray(module.apply(loaded, x, v, SMALL)))
    assert not list(tmp_path.glob("w.npz.npz"))


def test_config_from_file_when_not_given(tmp_path, psi):
    save_params(tmp_path / "w.npz", psi, SMALL, "prehensile")
    _, cfg = load_params(tmp_path / "w.npz", "prehensile")
    assert cfg == SMALL


def test_compute_dtype_is_not_part_of_the_file(tmp_path, psi):
    save_params(tmp_path / "w.npz", psi, dataclasses.replace(SMALL, compute_dtype="bfloat16"), "prehensile")
    _, cfg = load_params(tmp_path / "w.npz", "prehensile")
    assert cfg == SMALL
    _, cfg = load_params(tmp_path / "w.npz", "prehensile", dataclasses.replace(SMALL, compute_dtype="bfloat16"))
    assert cfg.compute_dtype == "bfloat16" and dataclasses.replace(cfg, compute_dtype="float32") == SMALL


def test_bad_files(tmp_path, psi):
    good = tmp_path / "good.npz"
    save_params(good, psi, SMALL, "prehensile")
    bad = tmp_path / "bad.npz"

    with pytest.raises(ValueError, match="missing.npz: no such weight file"):
        load_params(tmp_path / "missing.npz", "prehensile")

    data = good.read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="bad.npz: not a readable .npz"):
        load_params(bad, "prehensile")

    bad.write_bytes(b"definitely not a zip file" * 10)
    with pytest.raises(ValueError, match="bad.npz: not a readable .npz"):
        load_params(bad, "prehensile")

    with pytest.raises(ValueError, match="good.npz: holds a 'prehensile' network, expected 'priority'"):
        load_params(good, "priority")

    other = dataclasses.replace(SMALL, name="other", sa1=SAConfig(64, 0.05, 16, (32, 32, 64)))
    with pytest.raises(ValueError, match="good.npz: config 'small' in the file differs"):
        load_params(good, "prehensile", other)

    rewrite(good, bad, lambda e: e.update(__format_version__=np.array(FORMAT_VERSION + 1)))
    with pytest.raises(ValueError, match=f"bad.npz: format version {FORMAT_VERSION + 1}"):
        load_params(bad, "prehensile")

    rewrite(good, bad, lambda e: e.pop("__config__"))
    with pytest.raises(ValueError, match=r"bad.npz: missing metadata entries \['__config__'\]"):
        load_params(bad, "prehensile")

    rewrite(good, bad, lambda e: e.update(__config__=np.array("{not json")))
    with pytest.raises(ValueError, match="bad.npz: bad __config__ entry"):
        load_params(bad, "prehensile")

    rewrite(good, bad, lambda e: e.pop("sa2/mlp1/w"))
    with pytest.raises(ValueError, match=r"bad.npz: parameters do not match .*missing \['sa2/mlp1/w'\]"):
        load_params(bad, "prehensile")

    rewrite(good, bad, lambda e: e.update({"head/fc9/w": np.zeros((2, 2), np.float32)}))
    with pytest.raises(ValueError, match=r"unexpected \['head/fc9/w'\]"):
        load_params(bad, "prehensile")

    rewrite(good, bad, lambda e: e.update({"sa1/mlp0/w": np.zeros((5, 32), np.float32)}))
    with pytest.raises(ValueError, match=r"bad.npz: parameter sa1/mlp0/w has shape \(5, 32\).*needs \(4, 32\)"):
        load_params(bad, "prehensile")

    rewrite(good, bad, lambda e: e.update({"sa1/mlp0/b": np.zeros(32, np.float64)}))
    with pytest.raises(ValueError, match="sa1/mlp0/b has dtype float64"):
        load_params(bad, "prehensile")


def test_corrupt_member(tmp_path, psi):
    """Flip bytes inside a stored (uncompressed) array: the zip CRC check must turn it into a ValueError."""
    good = tmp_path / "good.npz"
    save_params(good, psi, SMALL, "prehensile")
    with zipfile.ZipFile(good) as zf:
        info = zf.getinfo("sa3/mlp1/w.npy")
    data = bytearray(good.read_bytes())
    start = info.header_offset + 30 + len(info.filename) + 200
    data[start:start + 64] = bytes(64)
    bad = tmp_path / "flipped.npz"
    bad.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="flipped.npz: not a readable .npz"):
        load_params(bad, "prehensile")


def test_save_rejects_mismatched_params(tmp_path, psi):
    with pytest.raises(ValueError, match="refusing to save"):
        save_params(tmp_path / "w.npz", psi, SMALL, "priority")
    with pytest.raises(ValueError, match="unknown net"):
        save_params(tmp_path / "w.npz", psi, SMALL, "value")
