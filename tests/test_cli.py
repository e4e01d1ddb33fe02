import json
import os

import numpy as np
import pytest

from gp3jax import cli


def test_help_lists_subcommands(capsys):
    parser = cli.build_parser()
    text = parser.format_help()
    for name in ("demo", "observe"):
        assert name in text


def test_observe_writes_pictures_and_arrays(tmp_path, capsys):
    out = tmp_path / "obs"
    assert cli.main(["observe", "--scenario", "3", "--seed", "1", "--out", str(out), "--num-points", "512"]) == 0
    summary = json.loads(capsys.readouterr().out)
    for name in ("depth.png", "ids.png", "cloud.png", "scene.json", "observation.npz"):
        assert os.path.getsize(out / name) > 0
    arr = np.load(out / "observation.npz")
    assert arr["depth"].shape == (7, 128, 128) and arr["masks"].shape == (7, 128, 128)
    assert arr["cloud_xyz"].shape == (512, 3)
    from gp3jax.perception import observation_file

    obs = observation_file.load(str(out / "observation.npz"))  # the observation file format
    assert obs.num_views == 7 and obs.target == summary["target"] and obs.shelf.width == 0.6
    assert summary["cloud_points"] == 512
    assert sum(summary["points_per_object"]) + summary["background_points"] == 512
    assert "large" in summary["objects"]


def test_observe_real_setting(tmp_path, capsys):
    assert cli.main(["observe", "--setting", "real", "--noise", "--out", str(tmp_path), "--num-points", "256"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert len(summary["objects"]) == 8 and len(summary["target_pixels_per_view"]) == 5


def test_bad_input_is_an_error_message(capsys):
    assert cli.main(["observe", "--out", "/tmp/x", "--num-points", "0"]) == 2
    assert "num_points must be positive" in capsys.readouterr().err


def test_a_negative_seed_and_an_unwritable_folder_are_error_messages(capsys, tmp_path):
    assert cli.main(["plan", "--oracle", "--seed", "-1"]) == 2
    assert "gp3 plan: error: a scene seed must be a non-negative integer, got -1" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert cli.main(["observe", "--out", str(blocker / "obs"), "--num-points", "256"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gp3 observe: error: ") and str(blocker) in err


@pytest.mark.slow
def test_plan_json(capsys):
    assert cli.main(["plan", "--oracle", "--scenario", "1", "--seed", "2", "--json", "--simulations", "8"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["found"] and len(out["objects"]) == len(out["view_angles"])
    assert out["target_angle"] in (-30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0)


def test_plan_with_a_negative_pruning_margin_is_a_clear_error(capsys):
    assert cli.main(["plan", "--scenario", "1", "--psi-prune", "-0.5"]) == 2
    assert "psi_prune must be None or a margin >= 0 metres" in capsys.readouterr().err


def test_plan_with_a_bad_veto_margin_is_a_clear_error(capsys):
    assert cli.main(["plan", "--scenario", "1", "--psi-veto", "-0.5"]) == 2
    assert "psi_veto must be None or a margin >= 0 metres" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["plan", "--scenario", "1", "--psi-veto", "near"])
    assert "expected a margin in metres or 'off'" in capsys.readouterr().err


def test_plan_with_one_piece_is_a_clear_error(capsys):
    assert cli.main(["plan", "--scenario", "3", "--psi-pieces", "1"]) == 2
    assert "gp3 plan: error: an object needs at least 2 pieces, got num=1" in capsys.readouterr().err


def test_plan_without_weights_is_a_clear_error(capsys, monkeypatch, tmp_path):
    from gp3jax.evaluation import harness

    monkeypatch.setattr(harness, "DEFAULT_WEIGHTS", str(tmp_path))
    assert cli.main(["plan", "--scenario", "1"]) == 2
    err = capsys.readouterr().err
    assert "no trained weights" in err and "prehensile.npz" in err and "--oracle" in err


@pytest.mark.slow
def test_pretrained_planner_loads_weights_from_a_folder(tmp_path):
    import jax

    from gp3jax.nets import get_config, io, prehensile, priority
    from gp3jax.planning import planner

    cfg = get_config("small")
    io.save_params(str(tmp_path / "prehensile.npz"), prehensile.init(jax.random.key(0), cfg), cfg, "prehensile")
    with pytest.raises(FileNotFoundError, match="priority.npz"):
        planner.Planner.pretrained(weights=str(tmp_path))
    io.save_params(str(tmp_path / "priority.npz"), priority.init(jax.random.key(1), cfg), cfg, "priority")
    p = planner.Planner.pretrained(weights=str(tmp_path))
    assert not p.needs_scene and set(p.params) == {"psi", "phi"}
