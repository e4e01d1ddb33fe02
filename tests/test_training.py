"""`gp3 train` runs (gp3jax.training.runs): outputs, best checkpoint, resume equal to an unbroken run, time limit,
φ runs, and clear errors. Tiny data (CPU rollouts, 128-point clouds) and the tiny network config."""

import json
import os

import jax
import numpy as np
import pytest

from data_gen import generate
from data_gen.samples import SceneConfig
from gp3jax import cli
from gp3jax.nets import io as nets_io, pointnet2
from gp3jax.training import runs
from tiny_nets import TINY

SCENES = SceneConfig(num_points=128, pairs_per_scene=3, min_objects=6, max_objects=6)


@pytest.fixture(scope="module", autouse=True)
def tiny_config():
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(pointnet2.CONFIGS, "tiny", TINY)
        yield


@pytest.fixture(scope="module")
def psi_data(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("psi"))
    generate.generate("prehensile", 4, out, seed=3, shard_size=1, cfg=SCENES, progress=False)
    return out


@pytest.fixture(scope="module")
def phi_data(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("phi"))
    generate.generate("priority", 4, out, seed=4, shard_size=1, cfg=SCENES, progress=False)
    return out


def _cfg(**kw):
    base = dict(net="prehensile", config="tiny", steps=4, batch_size=2, eval_every=2, eval_batches=1, holdout=0.25)
    return runs.RunConfig(**{**base, **kw})


def _rows(out):
    with open(out + ".metrics.jsonl") as f:
        return [json.loads(line) for line in f]


@pytest.mark.slow
def test_run_keeps_best_logs_and_resumes_like_an_unbroken_run(psi_data, tmp_path):
    whole, parts = str(tmp_path / "whole.npz"), str(tmp_path / "parts.npz")
    best = runs.run(psi_data, whole, _cfg(), progress=False)
    rows = _rows(whole)
    assert [r["step"] for r in rows] == [2, 4]
    assert {"train_loss", "eval_accuracy", "eval_precision", "eval_recall", "eval_false_prehensile"} <= rows[0].keys()
    assert best["eval_accuracy"] == max(r["eval_accuracy"] for r in rows)
    for suffix in ("", ".curve.png", ".ckpt.npz"):
        assert os.path.getsize(whole + suffix) > 0
    params, cfg = nets_io.load_params(whole, "prehensile")
    assert cfg == TINY and params

    runs.run(psi_data, parts, _cfg(steps=2), progress=False)
    runs.run(psi_data, parts, _cfg(), progress=False)  # resumes from parts.ckpt.npz at step 2
    assert [r["step"] for r in _rows(parts)] == [2, 4]
    for a, b in zip(rows, _rows(parts)):
        assert a["train_loss"] == pytest.approx(b["train_loss"], rel=1e-5)
        assert a["eval_accuracy"] == b["eval_accuracy"]
    with np.load(whole + ".ckpt.npz") as x, np.load(parts + ".ckpt.npz") as y:
        assert int(x["step"]) == int(y["step"]) == 4
        for k in x.files:
            if k.startswith("leaf_"):
                np.testing.assert_allclose(x[k], y[k], rtol=1e-5, atol=1e-6, err_msg=k)


def test_time_limit_stops_after_one_evaluated_step(psi_data, tmp_path):
    out = str(tmp_path / "new" / "folder" / "quick.npz")  # the output folder is made, not a crash at the save
    runs.run(psi_data, out, _cfg(steps=1000, time_limit=1e-9), progress=False)
    assert [r["step"] for r in _rows(out)] == [1]
    assert os.path.exists(out)


@pytest.mark.slow
def test_priority_run_lowers_td_error_target(phi_data, tmp_path):
    out = str(tmp_path / "phi.npz")
    best = runs.run(phi_data, out, _cfg(net="priority", steps=2, eval_every=1, batch_size=1), progress=False)
    rows = _rows(out)
    assert [r["step"] for r in rows] == [1, 2] and all(np.isfinite(r["eval_td_abs"]) for r in rows)
    assert best["eval_td_abs"] == min(r["eval_td_abs"] for r in rows)
    nets_io.load_params(out, "priority")


def test_bad_runs_are_refused_clearly(psi_data, tmp_path, capsys):
    with pytest.raises(ValueError, match="time_limit"):
        _cfg(time_limit=0)
    with pytest.raises(ValueError, match="no shards"):
        runs.run(str(tmp_path / "empty"), str(tmp_path / "x.npz"), _cfg(), progress=False)
    out = str(tmp_path / "broken.npz")
    with open(out + ".ckpt.npz", "wb") as f:
        f.write(b"not a checkpoint")
    with pytest.raises(ValueError, match="broken.npz.ckpt.npz"):
        runs.run(psi_data, out, _cfg(), progress=False)
    rc = cli.main(["train", "--net", "prehensile", "--data", str(tmp_path / "empty"), "--out", out,
                   "--config", "small"])
    assert rc == 2 and "no shards" in capsys.readouterr().err


def test_fine_tuning_starts_from_init_and_never_keeps_worse(psi_data, tmp_path):
    first = str(tmp_path / "first.npz")
    runs.run(psi_data, first, _cfg(steps=2), progress=False)
    start, _ = nets_io.load_params(first, "prehensile")
    tuned = str(tmp_path / "tuned.npz")
    best = runs.run(psi_data, tuned, _cfg(init=first, learning_rate=0.0), progress=False)
    rows = _rows(tuned)
    assert [r["step"] for r in rows] == [0, 2, 4] and rows[0]["init"] == first and rows[0]["train_loss"] is None
    # With no learning the weights stay the init's: step 0's score is the best and the kept file is the init.
    assert rows[0]["eval_accuracy"] == rows[1]["eval_accuracy"] == best["eval_accuracy"]
    kept, _ = nets_io.load_params(tuned, "prehensile")
    for a, b in zip(jax.tree.leaves(start), jax.tree.leaves(kept), strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="first.npz"):  # another config: named, refused before any step
        runs.run(psi_data, str(tmp_path / "other.npz"), _cfg(init=first, config="small"), progress=False)


def test_sim_and_oracle_labels_are_the_simulators_where_the_oracle_agrees(psi_data):
    from data_gen import reader, shards
    from data_gen.samples import oracle_labels
    from gp3jax.perception import sensing
    from gp3jax.world import oracle, scenes

    path = reader.shard_paths(psi_data)[0]
    arrays = shards.load_shard(path, "prehensile")
    orc = oracle_labels(arrays)
    sim = arrays["labels"]
    assert orc.shape == sim.shape and ((orc < 0) == (sim < 0)).all()
    # A shard written before the field existed: the scenes are rebuilt from the cloud fields, to the same answers.
    np.testing.assert_array_equal(oracle_labels({k: v for k, v in arrays.items() if k != "oracle"}), orc)
    # Rebuilt here from the cloud's scene fields: the sample's own scene, so the oracle agrees with most labels.
    c, j, k = int(arrays["cloud"][0]), int(arrays["target"][0]), int(arrays["viewpoint"][0])
    scene = scenes.sample(int(arrays["cloud_scenario"][c]), int(arrays["cloud_scene_seed"][c]),
                          num_objects=int(arrays["cloud_num_objects"][c]))
    np.testing.assert_array_equal(orc[0, :scene.num_objects],
                                  oracle.pair_table(scene, sensing.PAPER_VIEWPOINTS.angles)[j, :, k])
    known = sim >= 0
    assert (orc[known] == sim[known]).mean() > 0.8
    both = next(reader.ShardReader([path], "prehensile", len(sim), shuffle=False, labels="sim-and-oracle").epoch())
    plain = next(reader.ShardReader([path], "prehensile", len(sim), shuffle=False).epoch())
    np.testing.assert_array_equal(plain["labels"], sim)
    np.testing.assert_array_equal(both["labels"], np.where(known, sim & orc, -1))
    with pytest.raises(ValueError, match="unknown labels 'oracle'"):
        reader.ShardReader([path], "prehensile", 1, labels="oracle")
    with pytest.raises(ValueError, match="prehensile data"):
        reader.ShardReader([path], "priority", 1, labels="sim-and-oracle")
    with pytest.raises(ValueError, match="ψ targets"):
        _cfg(net="priority", labels="sim-and-oracle")
    with pytest.raises(ValueError, match="unknown labels"):
        _cfg(labels="both")


def test_a_run_on_sim_and_oracle_labels_evaluates_against_them(psi_data, tmp_path):
    sim = runs.run(psi_data, str(tmp_path / "sim.npz"), _cfg(steps=2), progress=False)
    both = runs.run(psi_data, str(tmp_path / "both.npz"), _cfg(steps=2, labels="sim-and-oracle"),
                    progress=False)
    # The held-out pairs are the same; only their targets can turn from prehensile to not.
    assert both["eval_n"] == sim["eval_n"] and both["eval_positives"] <= sim["eval_positives"]


def test_mirror_augmentation_negates_camera_x_of_about_half_the_states(psi_data, phi_data):
    from data_gen.reader import ShardReader

    vq = runs.viewpoint_transforms()
    raw = next(ShardReader(psi_data, "prehensile", 12, shuffle=False).epoch())
    plain = runs.prehensile_batch(raw, vq, 16, "pair", np.random.default_rng(0))
    aug = runs.prehensile_batch(raw, vq, 16, "pair", np.random.default_rng(0), augment="mirror")
    np.testing.assert_array_equal(aug["label"], plain["label"])  # the same pairs: the flips are drawn after them
    np.testing.assert_array_equal(aug["valid"], plain["valid"])
    np.testing.assert_array_equal(aug["points"][..., 1:], plain["points"][..., 1:])
    x, x_aug = np.asarray(plain["points"][..., 0]), np.asarray(aug["points"][..., 0])
    flipped = np.all(x_aug == -x, axis=1) & np.any(x != 0, axis=1)
    kept = np.all(x_aug == x, axis=1)
    assert (flipped | kept).all() and 0 < flipped.sum() < len(flipped)

    raw = next(ShardReader(phi_data, "priority", 4, shuffle=False).epoch())
    flip = np.array([True, False, True, False])
    plain, aug = runs.priority_batch(raw, 16), runs.priority_batch(raw, 16, flip)
    for key in ("points", "next_points"):
        sign = np.where(flip, -1.0, 1.0).reshape((-1,) + (1,) * (plain[key].ndim - 2))
        np.testing.assert_array_equal(aug[key][..., 0], sign * plain[key][..., 0])
        np.testing.assert_array_equal(aug[key][..., 1:], plain[key][..., 1:])
    for key in ("reward", "done", "next_mask", "valid", "next_valid"):
        np.testing.assert_array_equal(aug[key], plain[key])
    with pytest.raises(ValueError, match="unknown augment 'rotate'"):
        _cfg(augment="rotate")


def test_an_augmented_run_resumes_like_an_unbroken_one_and_the_cli_passes_augment(psi_data, tmp_path, monkeypatch):
    whole, parts = str(tmp_path / "whole.npz"), str(tmp_path / "parts.npz")
    runs.run(psi_data, whole, _cfg(augment="mirror"), progress=False)
    runs.run(psi_data, parts, _cfg(augment="mirror", steps=2), progress=False)
    runs.run(psi_data, parts, _cfg(augment="mirror"), progress=False)
    for a, b in zip(_rows(whole), _rows(parts), strict=True):
        assert a["train_loss"] == pytest.approx(b["train_loss"], rel=1e-5)
    seen = {}
    monkeypatch.setattr(runs, "run", lambda data, out, cfg: seen.setdefault("cfg", cfg) and {})
    cli.main(["train", "--net", "prehensile", "--data", psi_data, "--out", whole, "--augment", "mirror"])
    assert seen["cfg"].augment == "mirror"


def test_merge_augmentation_joins_the_nearest_object_into_i_with_both_labels(psi_data):
    from data_gen.reader import ShardReader

    raw = next(ShardReader(psi_data, "prehensile", 12, shuffle=False).epoch())
    obj, xyz, valid, labels = raw["obj"], raw["xyz"], raw["valid"], raw["labels"]
    rng = np.random.default_rng(0)
    j = raw["target"].astype(np.int32)
    i = runs._pick_other(obj, valid, labels, j, 16, rng)
    new_obj, label, other = runs.merged_objects(obj, xyz, valid, labels, j, i, np.ones(len(j), bool))
    assert (other >= 0).any() and ((other >= 0) == (i != j)).all()
    for b in range(len(j)):
        if other[b] < 0:
            np.testing.assert_array_equal(new_obj[b], obj[b])
            assert label[b] == labels[b, i[b]]
            continue
        o = other[b]
        present = [s for s in range(labels.shape[1]) if labels[b, s] >= 0 and (valid[b] & (obj[b] == s)).any()]
        centre = {s: xyz[b][valid[b] & (obj[b] == s)].mean(0) for s in present}
        nearest = min((s for s in present if s not in (i[b], j[b])),
                      key=lambda s: np.linalg.norm(centre[s] - centre[i[b]]))
        assert o == nearest
        np.testing.assert_array_equal(new_obj[b], np.where(obj[b] == o, i[b], obj[b]))
        assert label[b] == (labels[b, i[b]] & labels[b, o])
    kept, kept_label, none = runs.merged_objects(obj, xyz, valid, labels, j, i, np.zeros(len(j), bool))
    np.testing.assert_array_equal(kept, obj)
    assert (none == -1).all() and (kept_label == labels[np.arange(len(j)), i]).all()

    # In a ψ batch the joined object's points are "the other object" (feature 0) and stay in the pair state.
    vq = runs.viewpoint_transforms()
    rng = np.random.default_rng(1)
    j = raw["target"].astype(np.int32)
    i = runs._pick_other(obj, valid, labels, j, 16, rng)
    merge = rng.random(len(j)) < runs.MERGE_FRACTION
    _, want, other = runs.merged_objects(obj, xyz, valid, labels, j, i, merge)
    batch = runs.prehensile_batch(raw, vq, 16, "pair", np.random.default_rng(1), augment="merge")
    np.testing.assert_array_equal(batch["label"], want)
    assert (other >= 0).any()
    for b in np.flatnonzero(other >= 0):
        joined = valid[b] & (obj[b] == other[b])
        assert joined.any() and np.asarray(batch["valid"][b])[joined].all()
        assert (np.asarray(batch["points"][b, :, 3])[joined] == 0).all()
    with pytest.raises(ValueError, match="ψ augmentation"):
        _cfg(net="priority", augment="merge")
