import json
import os

import numpy as np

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
    assert arr["depth"].shape == (7, 128, 128) and arr["ids"].shape == (7, 128, 128)
    assert arr["cloud_xyz"].shape == (512, 3)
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


def test_plan_json(capsys):
    assert cli.main(["plan", "--oracle", "--scenario", "1", "--seed", "2", "--json", "--simulations", "8"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["found"] and len(out["objects"]) == len(out["view_angles"])
    assert out["target_angle"] in (-30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0)


def test_plan_without_weights_is_a_clear_error(capsys):
    assert cli.main(["plan", "--scenario", "1"]) == 2
    assert "--oracle" in capsys.readouterr().err
