"""benchmarks/segmentation_loop.py: depth-segmentation runs compared with instance-id runs."""

import importlib.util
import json
import os

import pytest

_PATH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks", "segmentation_loop.py")
_spec = importlib.util.spec_from_file_location("segmentation_loop", _PATH)
segmentation_loop = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(segmentation_loop)


def _run(folder, segmentation, outcomes, threshold=0.7):
    os.makedirs(folder)
    with open(os.path.join(folder, "run.json"), "w") as f:
        json.dump({"planners": {"gp3": {"segmentation": segmentation, "threshold": threshold}}}, f)
    with open(os.path.join(folder, "episodes.jsonl"), "w") as f:
        for (sc, ep), ok in outcomes.items():
            f.write(json.dumps({"planner": "gp3", "scenario": sc, "episode": ep, "success": ok, "collisions": 1,
                                "pick_and_places": 3, "reason": "target retrieved" if ok else "no plan"}) + "\n")


def test_gaps_are_over_the_episodes_both_runs_finished(tmp_path):
    _run(tmp_path / "d", "depth", {(1, 0): True, (1, 1): False, (1, 2): True, (2, 0): True})
    _run(tmp_path / "i", "ids", {(1, 0): True, (1, 1): True, (2, 0): True, (2, 1): False})
    out = tmp_path / "cmp.json"
    assert segmentation_loop.main(["--pair", "paper", str(tmp_path / "d"), str(tmp_path / "i"), "--episodes", "2",
                                   "--out", str(out)]) == 0
    sc1, sc2 = json.loads(out.read_text())["runs"][0]["scenarios"]
    assert sc1["episodes"] == 2 and sc1["complete"] and sc1["depth"]["success"] == 0.5
    assert sc1["success_gap"] == 0.5 and not sc1["within_goal"]
    assert sc1["depth_failures"] == [{"episode": 1, "reason": "no plan"}]
    assert sc2["episodes"] == 1 and not sc2["complete"] and sc2["success_gap"] == 0.0 and sc2["within_goal"]


def test_runs_of_different_planners_are_refused(tmp_path):
    _run(tmp_path / "d", "depth", {(1, 0): True})
    _run(tmp_path / "i", "ids", {(1, 0): True}, threshold=0.5)
    with pytest.raises(SystemExit, match="more than their segmentation"):
        segmentation_loop.main(["--pair", "paper", str(tmp_path / "d"), str(tmp_path / "i")])
    with pytest.raises(ValueError, match="no episodes.jsonl"):
        segmentation_loop.episodes(str(tmp_path))
    with pytest.raises(SystemExit):  # argparse's error: the message names the folder
        segmentation_loop.main(["--pair", "paper", str(tmp_path / "none"), str(tmp_path / "i")])
