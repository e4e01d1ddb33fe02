"""benchmarks/arm_agreement.py --from-runs: an arm run's episodes compared with a floating run's."""

import importlib.util
import json
import os

import pytest

_PATH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks", "arm_agreement.py")
_spec = importlib.util.spec_from_file_location("arm_agreement", _PATH)
arm_agreement = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(arm_agreement)


def _run(folder, executor, outcomes, gripper="robotiq"):
    os.makedirs(folder)
    with open(os.path.join(folder, "episodes.jsonl"), "w") as f:
        for (planner, sc, ep), (ok, moves) in outcomes.items():
            f.write(json.dumps({"planner": planner, "scenario": sc, "episode": ep, "success": ok, "collisions": 1,
                                "pick_and_places": len(moves), "reason": "target retrieved" if ok else "no plan",
                                "moves": moves, "executor": executor, "gripper": gripper}) + "\n")


def test_agreement_is_over_the_common_episodes(tmp_path):
    m = [[1, 2], [0, 3]]
    _run(tmp_path / "arm", "robosuite", {("gp3-oracle", 1, 0): (True, m), ("gp3-oracle", 1, 1): (False, m),
                                         ("gp3-oracle", 1, 2): (True, m), ("gp3-oracle", 2, 0): (True, m)})
    _run(tmp_path / "fl", "physical", {("gp3-oracle", 1, 0): (True, m), ("gp3-oracle", 1, 1): (True, [[1, 2]]),
                                       ("gp3-oracle", 1, 2): (True, m), ("gp3", 2, 0): (True, m)})
    out = tmp_path / "a.json"
    assert arm_agreement.main(["--from-runs", str(tmp_path / "arm"), str(tmp_path / "fl"), "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["gripper"] == "robotiq" and doc["overall"]["episodes"] == 3  # gp3 2/0 is not in the arm run
    assert doc["overall"]["success_agreement"] == pytest.approx(2 / 3, abs=1e-4)
    assert doc["overall"]["identical_moves"] == pytest.approx(2 / 3, abs=1e-4)
    assert doc["overall"]["disagreeing_episodes"] == [[1, 1]]
    assert [(r["planner"], r["scenario"]) for r in doc["runs"]] == [("gp3-oracle", 1)]
    assert doc["device"] and doc["command"].startswith("python")


def test_runs_of_other_executors_or_grippers_are_refused(tmp_path):
    _run(tmp_path / "a", "robosuite", {("gp3", 1, 0): (True, [])})
    _run(tmp_path / "b", "physical", {("gp3", 1, 0): (True, [])}, gripper="box")
    _run(tmp_path / "c", "robosuite", {("gp3", 1, 1): (True, [])})
    out = str(tmp_path / "x.json")
    for pair, match in (((tmp_path / "a", tmp_path / "b"), "gripper"), ((tmp_path / "b", tmp_path / "a"), "robosuite"),
                        ((tmp_path / "a", tmp_path / "c"), "physical"), ((tmp_path / "a", tmp_path / "z"), "no episodes")):
        with pytest.raises(SystemExit):
            arm_agreement.main(["--from-runs", str(pair[0]), str(pair[1]), "--out", out])
