"""GP3's closed loop on depth segmentation against the same loop on the simulator's instance ids.

Reads pairs of `gp3 evaluate` folders, one run with `--segmentation depth` and one with `--segmentation ids`
(same planner identity otherwise, checked from their run.json), and compares success, collisions and
pick-and-places per scenario over the episodes both have finished. The issue's goal: depth's success within 0.05
of ids', 50 episodes per scenario, in the paper and the real setting.

    gp3 evaluate --planners gp3 --segmentation depth --setting paper --scenario 1 2 3 --episodes 50 --out runs/p_d
    gp3 evaluate --planners gp3 --segmentation ids --setting paper --scenario 1 2 3 --episodes 50 --out runs/p_ids
    python benchmarks/segmentation_loop.py --pair paper runs/p_d runs/p_ids \\
        --out benchmarks/results/segmentation_loop.json

Each row names the episodes it compared; a row with fewer than `--episodes` of them is marked incomplete.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from results_io import write_json  # noqa: E402

from gp3jax.runtime import provenance  # noqa: E402

GOAL = 0.05
"""Largest success gap (ids minus depth) the issue allows."""


def episodes(folder: str, planner: str = "gp3") -> dict[tuple[int, int], dict]:
    """{(scenario, episode): record} of a `gp3 evaluate` folder's episodes.jsonl, for one planner."""
    path = os.path.join(folder, "episodes.jsonl")
    if not os.path.exists(path):
        raise ValueError(f"{folder} holds no episodes.jsonl: is it a gp3 evaluate folder?")
    out = {}
    with open(path) as f:
        for line in f:
            if line.strip():
                e = json.loads(line)
                if e.get("planner") == planner:
                    out[(int(e["scenario"]), int(e["episode"]))] = e
    return out


def identity(folder: str, planner: str = "gp3") -> dict:
    """The planner's identity from a folder's run.json, less its segmentation."""
    path = os.path.join(folder, "run.json")
    if not os.path.exists(path):
        raise ValueError(f"{folder} holds no run.json: is it a gp3 evaluate folder?")
    with open(path) as f:
        planners = json.load(f)["planners"]
    if planner not in planners:
        raise ValueError(f"{folder} holds no {planner} run")
    ident = dict(planners[planner])
    ident.pop("segmentation", None)
    return ident


def compare(depth: dict, ids: dict, want: int) -> list[dict]:
    """One row per scenario over the episodes both runs finished."""
    rows = []
    for sc in sorted({s for s, _ in depth} | {s for s, _ in ids}):
        common = sorted(e for s, e in set(depth) & set(ids) if s == sc)
        row = {"scenario": sc, "episodes": len(common), "complete": len(common) >= want}
        if common:
            for name, run in (("depth", depth), ("ids", ids)):
                rs = [run[(sc, e)] for e in common]
                row[name] = {"success": sum(r["success"] for r in rs) / len(rs),
                             "collisions": sum(r["collisions"] for r in rs) / len(rs),
                             "pick_and_places": sum(r["pick_and_places"] for r in rs) / len(rs)}
            row["success_gap"] = row["ids"]["success"] - row["depth"]["success"]
            row["within_goal"] = row["success_gap"] <= GOAL + 1e-9
            row["depth_failures"] = [{"episode": e, "reason": depth[(sc, e)]["reason"]} for e in common
                                     if not depth[(sc, e)]["success"]]
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pair", nargs=3, action="append", required=True, metavar=("SETTING", "DEPTH_DIR", "IDS_DIR"),
                   help="a setting's name and its depth and ids run folders (repeat per setting)")
    p.add_argument("--episodes", type=int, default=50, help="episodes per scenario the goal asks for")
    p.add_argument("--device", default="", help="where the runs ran, for the file (default: this machine)")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    runs = []
    for setting, d, i in args.pair:
        try:
            same = identity(d) == identity(i)
            rows = compare(episodes(d), episodes(i), args.episodes)
        except ValueError as e:
            p.error(str(e))
        if not same:
            raise SystemExit(f"{d} and {i} differ in more than their segmentation: compare runs of one planner")
        runs.append({"setting": setting, "identity": identity(d), "scenarios": rows})
        for r in rows:
            if r["episodes"]:
                print(f"{setting} scenario {r['scenario']}: {r['episodes']} episodes, success depth "
                      f"{r['depth']['success']:.2f} ids {r['ids']['success']:.2f} (gap {r['success_gap']:+.2f}), "
                      f"collisions {r['depth']['collisions']:.2f} / {r['ids']['collisions']:.2f}")
    if args.out:
        stamp = provenance.stamp(["python", "benchmarks/segmentation_loop.py", *(argv or sys.argv[1:])])
        if args.device:
            stamp["device"] = args.device
        write_json(args.out, {**stamp, "goal_success_gap": GOAL, "runs": runs})
    return 0


if __name__ == "__main__":
    sys.exit(main())
