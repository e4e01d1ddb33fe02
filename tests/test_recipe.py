"""RECIPE.json beside trained weights (data_gen.recipe): the first training and an appended fine-tuning."""

import json

import pytest

from data_gen import generate, recipe
from data_gen.samples import SceneConfig

SCENES = SceneConfig(num_points=128, pairs_per_scene=2, min_objects=6, max_objects=6)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("psi"))
    generate.generate("prehensile", 1, out, seed=5, shard_size=1, cfg=SCENES, progress=False)
    return out


def _rows(path, rows):
    with open(path, "w") as f:
        f.writelines(json.dumps(r) + "\n" for r in rows)


def test_fine_tuning_is_appended_and_its_best_metrics_become_the_nets(data, tmp_path):
    dest = tmp_path / "weights"
    dest.mkdir()
    (dest / "cmds").write_text("gp3 generate ...\ngp3 train --net prehensile ...\n")
    _rows(dest / "prehensile.npz.metrics.jsonl", [{"step": 10, "eval_accuracy": 0.9, "best": True}])
    first = recipe.recipe(str(dest), [data], data, str(dest / "cmds"))
    assert first["metrics"]["prehensile"]["best"]["eval_accuracy"] == 0.9 and "fine_tuning" not in first

    tune_log = tmp_path / "tuned.metrics.jsonl"
    _rows(tune_log, [{"step": 0, "eval_accuracy": 0.9, "best": True}, {"step": 400, "eval_accuracy": 0.95,
                                                                         "best": True}])
    rc = recipe.main(["--dest", str(dest), "--fine-tuned", "prehensile", "--commands", "gp3 generate y", "gp3 train --init x",
                      "--data", data, "--metrics", str(tune_log)])
    assert rc == 0
    with open(dest / recipe.RECIPE) as f:
        now = json.load(f)
    (stage,) = now["fine_tuning"]
    assert stage["commands"] == ["gp3 generate y", "gp3 train --init x"] and stage["data"][0]["seed"] == 5
    assert now["metrics"]["prehensile"]["best"]["eval_accuracy"] == 0.95
    assert now["commands"] == first["commands"]  # the first training's record is kept


def test_bad_recipe_calls_are_refused(data, tmp_path, capsys):
    with pytest.raises(SystemExit):
        recipe.main(["--dest", str(tmp_path), "--fine-tuned", "prehensile"])
    assert "--fine-tuned needs" in capsys.readouterr().err
    assert recipe.main(["--dest", str(tmp_path), "--fine-tuned", "prehensile", "--commands", "c", "--data", data,
                        "--metrics", str(tmp_path / "none.jsonl")]) == 2  # no RECIPE.json there yet


def test_a_stage_written_where_it_trained_is_appended_elsewhere(data, tmp_path):
    dest = tmp_path / "weights"
    dest.mkdir()
    (dest / "cmds").write_text("gp3 train --net prehensile ...\n")
    _rows(dest / "prehensile.npz.metrics.jsonl", [{"step": 10, "eval_accuracy": 0.9, "best": True}])
    recipe.recipe(str(dest), [data], data, str(dest / "cmds"))
    log = tmp_path / "grow.metrics.jsonl"
    _rows(log, [{"step": 0, "eval_accuracy": 0.91, "best": True}, {"step": 500, "eval_accuracy": 0.93, "best": True}])
    out = tmp_path / "stage.json"
    assert recipe.main(["--dest", str(tmp_path), "--fine-tuned", "prehensile", "--commands", "gp3 train --init a",
                        "--data", data, "--metrics", str(log), "--stage-out", str(out)]) == 0
    with open(dest / recipe.RECIPE) as f:
        assert "fine_tuning" not in json.load(f)  # writing a stage appends nothing
    assert recipe.main(["--dest", str(dest), "--append-stage", str(out)]) == 0
    with open(dest / recipe.RECIPE) as f:
        now = json.load(f)
    (one,) = now["fine_tuning"]
    assert one["commands"] == ["gp3 train --init a"] and one["metrics_file"] == "grow.metrics.jsonl"
    assert now["metrics"]["prehensile"]["best"]["eval_accuracy"] == 0.93
    for wrong in ({"net": "prehensile"}, ["not", "a", "stage"]):
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps(wrong))
        assert recipe.main(["--dest", str(dest), "--append-stage", str(bad)]) == 2
    with open(dest / recipe.RECIPE) as f:
        assert len(json.load(f)["fine_tuning"]) == 1  # refused stages leave the recipe as it was
