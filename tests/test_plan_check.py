"""The open-loop check's comparison of plans against earlier runs' files (benchmarks/plan_check.py)."""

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
