"""The open-loop check's run keys, its merging of runs into one file and its comparison of plans against earlier
runs (benchmarks/plan_check.py)."""

from __future__ import annotations

import json


def _write(path, runs):
    path.write_text(json.dumps({"runs": [{"scenario": s, "records": recs} for s, recs in runs]}))
    return str(path)


def _rec(seed, objects, views, found=True):
    return {"seed": seed, "found": found, "objects": objects, "views": views, "target_view": 6, "moves": []}


def test_plans_of_several_earlier_files_are_merged_and_compared(tmp_path):
    from benchmarks.plan_check import load_plans, plan_changes

    first = _write(tmp_path / "a.json", [(1, [_rec(0, [3], [1]), _rec(1, [2, 4], [0, 0])])])
    second = _write(tmp_path / "b.json", [(3, [_rec(0, [], [])]), (1, [_rec(1, [2, 4], [0, 5])])])
    plans = load_plans([first, second])
    assert sorted(plans) == [1, 3] and sorted(plans[1]) == [0, 1]
    assert plans[1][1]["views"] == [0, 5]  # the later file's record of a scene replaces the earlier one's
    now = [_rec(0, [3], [2]), _rec(1, [4], [0]), _rec(7, [1], [1])]  # seed 7 is in neither file
    assert plan_changes(now, plans[1]) == {"compared_scenes": 2, "changed_sequences": 1, "changed_views_only": 1}
    assert plan_changes([_rec(0, [], [], found=False)], plans[3])["changed_sequences"] == 1


def _run(key_fields, scenario=1, seed=0, scenes=2, records=()):
    return {"scenarios": [{"scenario": scenario, "scenes": scenes, "first_seed": seed, "records": list(records)}],
            **key_fields}


def test_run_key_names_the_settings_off_the_reference():
    from benchmarks.plan_check import run_key
    from gp3jax.planning.config import COARSE_FALLBACK, NETWORK_FALLBACK

    today = {"planner": "gp3", "samples": 4, "veto": 0.005, "fallback": list(NETWORK_FALLBACK),
             "pieces": {"num": 3, "objects": 1, "min_extent": 0.0}}
    entry = lambda s, seed: {"scenario": s, "scenes": 50, "first_seed": seed, "records": []}
    assert run_key({**today, "scenarios": [entry(1, 5050), entry(2, 5050)]}) == \
        "veto-fine_fallback-pieces-sc12-seed5050"
    assert run_key({**today, "scenarios": [entry(s, 5000) for s in (1, 2, 3)]}) == "veto-fine_fallback-pieces"
    # a file from before the options: one sampling, ψ trusted, whole objects, the coarse ladder
    before = {"planner": "gp3", "fallback": list(COARSE_FALLBACK), "scenarios": [entry(s, 5000) for s in (1, 2, 3)]}
    assert run_key(before) == "samples1"
    assert run_key({**before, "samples": 4}) == "base"
    assert run_key({**before, "planner": "gp3-oracle"}) == "oracle"  # the oracle reads no ψ setting
    assert run_key({**before, "samples": 4, "gripper": "robotiq", "label": "previous_psi",
                    "weights": "gp3jax/weights/robotiq (a note)"}) == "robotiq-previous_psi"
    assert run_key({**today, "prune": 0.03, "threshold": 0.5, "fallback": [0.4],
                    "scenarios": [entry(3, 5000)]}) == "threshold0.5-veto-fallback0.4-pieces-prune0.03-sc3"


def test_a_run_replaces_the_run_of_its_key_and_keeps_the_others(tmp_path):
    from benchmarks.plan_check import load_plans, merge_run, read_runs, run_of_file

    a = {"key": "a", "date": "2026-01-01", "command": "one", **_run({}, records=[_rec(0, [1], [0])])}
    b = {"key": "b", "date": "2026-01-02", "command": "two", **_run({}, records=[_rec(0, [2], [0])])}
    doc = merge_run(merge_run([], b)["runs"], a)
    assert [r["key"] for r in doc["runs"]] == ["a", "b"] and doc["command"] == "two"  # the latest run's stamp
    a2 = {**a, "date": "2026-01-03", "command": "three"}
    doc = merge_run(doc["runs"], a2)
    assert [r["command"] for r in doc["runs"]] == ["three", "two"] and doc["command"] == "three"
    path = tmp_path / "merged.json"
    path.write_text(json.dumps(doc))
    assert load_plans(["b"], str(path))[1][0]["objects"] == [2]
    assert load_plans([f"{path}:a"])[1][0]["objects"] == [1]
    # a file of the one-run layout reads as one run with its own fields, named after the file
    old = {"command": "old", "date": "2025", "samples": 4, "fallback": [0.4, 0.3, 0.2, 0.1, 0.05, 0.02],
           "runs": [{"scenario": 2, "scenes": 50, "records": [_rec(5000, [], [])]}]}
    run = run_of_file(old, "plan_check_old.json")
    assert run["key"] == "sc2" and run["former_file"] == "plan_check_old.json" and run["scenarios"] == old["runs"]
    (tmp_path / "old.json").write_text(json.dumps(old))
    assert read_runs(str(tmp_path / "old.json"))[0]["command"] == "old"
