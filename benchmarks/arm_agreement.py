"""The UR5e arm executor against the floating-gripper executors on the same episodes: how often they agree on
success, and where they differ.

  python benchmarks/arm_agreement.py                                   # 20 scenario-2 episodes, GP3 on the oracle
  python benchmarks/arm_agreement.py --episodes 2 --out /tmp/arm.json
  python benchmarks/arm_agreement.py --from-runs out/table1_robosuite_robotiq out/table1_physical_robotiq \
      --out benchmarks/results/arm_agreement_2f85.json             # two gp3 evaluate folders' common episodes

Every episode runs the same planner with `gp3jax.execution.arm.ArmExecutor` (the UR5e) and with
`gp3jax.execution.physical.PhysicalExecutor` (a floating gripper), each with the box gripper of the oracle's
footprint and with robosuite's 2F-85: arm against floating with the same gripper isolates the arm. Writes
benchmarks/results/arm_agreement.json (format: docs/results_format.md), with every episode's moves and outcomes.

With --from-runs, nothing is run: the episodes two `gp3 evaluate` folders share (same planner, scenario and
episode; an arm run against a floating run of the same gripper and settings) are compared instead, per planner and
scenario and over all of them.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from results_io import write_json  # noqa: E402

from gp3jax.evaluation.harness import EvalConfig  # noqa: E402
from gp3jax.evaluation.worker import run_one  # noqa: E402
from gp3jax.runtime import provenance  # noqa: E402

EXECUTORS = {"arm-box": ("robosuite", "box"), "floating-box": ("physical", "box"),
             "arm-robotiq": ("robosuite", "robotiq"), "floating-robotiq": ("physical", "robotiq")}
PAIRS = (("arm-box", "floating-box"), ("arm-robotiq", "floating-robotiq"), ("arm-robotiq", "floating-box"))


def _records(folder: str) -> list[dict]:
    import json

    path = os.path.join(folder, "episodes.jsonl")
    if not os.path.exists(path):
        raise ValueError(f"{folder} is not a gp3 evaluate folder: it has no episodes.jsonl")
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def _rate(rows: list[dict], side: str, key: str) -> float:
    return round(sum(float(r[side][key]) for r in rows) / len(rows), 4)


def compare_runs(arm_dir: str, floating_dir: str) -> dict:
    """Success agreement of an arm run and a floating run over their common (planner, scenario, episode)s: per
    planner and scenario, and over all. ValueError where the folders are not an arm run and a floating run of one
    gripper, or share no episode."""
    arm, floating = _records(arm_dir), _records(floating_dir)
    kinds = {(r["executor"], r["gripper"]) for r in arm}, {(r["executor"], r["gripper"]) for r in floating}
    if len(kinds[0]) != 1 or next(iter(kinds[0]))[0] != "robosuite":
        raise ValueError(f"{arm_dir} must hold robosuite (arm) episodes of one gripper, it holds {sorted(kinds[0])}")
    if len(kinds[1]) != 1 or next(iter(kinds[1]))[0] != "physical":
        raise ValueError(f"{floating_dir} must hold physical (floating) episodes, it holds {sorted(kinds[1])}")
    gripper = next(iter(kinds[0]))[1]
    if next(iter(kinds[1]))[1] != gripper:
        raise ValueError(f"the arm run holds the {gripper!r} gripper, the floating run {sorted(kinds[1])[0][1]!r}")
    key = lambda r: (r["planner"], r["scenario"], r["episode"])  # noqa: E731
    other = {key(r): r for r in floating}
    rows = [{"planner": r["planner"], "scenario": r["scenario"], "episode": r["episode"], "arm": r,
             "floating": other[key(r)]} for r in arm if key(r) in other]
    if not rows:
        raise ValueError(f"{arm_dir} and {floating_dir} share no (planner, scenario, episode)")

    def stats(group: list[dict]) -> dict:
        same = [g["arm"]["success"] == g["floating"]["success"] for g in group]
        return {"episodes": len(group), "success_agreement": round(sum(same) / len(group), 4),
                "identical_moves": round(sum(g["arm"]["moves"] == g["floating"]["moves"] for g in group)
                                         / len(group), 4),
                "success": _rate(group, "arm", "success"), "other_success": _rate(group, "floating", "success"),
                "collisions": _rate(group, "arm", "collisions"),
                "other_collisions": _rate(group, "floating", "collisions"),
                "disagreeing_episodes": [[g["scenario"], g["episode"]] for g, s in zip(group, same) if not s]}

    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((row["planner"], row["scenario"]), []).append(row)
    runs = [{"executor": f"arm-{gripper}", "against": f"floating-{gripper}", "planner": p, "scenario": s,
             **stats(g)} for (p, s), g in sorted(groups.items())]
    return {"from_runs": [arm_dir, floating_dir], "gripper": gripper, "overall": stats(rows), "runs": runs,
            "episodes": [{"planner": g["planner"], "scenario": g["scenario"], "episode": g["episode"],
                          **{side: {k: g[side].get(k) for k in ("success", "pick_and_places", "collisions",
                                                                 "reason", "moves", "collision_causes")}
                             for side in ("arm", "floating")}} for g in rows]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--planner", default="gp3-oracle", help="an evaluate planner name (gp3-oracle, gp3, lee, ...)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="benchmarks/results/arm_agreement.json")
    ap.add_argument("--from-runs", nargs=2, metavar=("ARM_DIR", "FLOATING_DIR"), default=None,
                    help="compare two gp3 evaluate folders' common episodes instead of running any")
    args = ap.parse_args(argv)
    if args.from_runs:
        try:
            doc = compare_runs(*args.from_runs)
        except ValueError as e:
            ap.error(str(e))
        doc = {**provenance.stamp(["python", *sys.argv]), **doc}
        write_json(args.out, doc)
        return 0
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    t0 = time.perf_counter()
    episodes = []
    for e in range(args.episodes):
        row = {"episode": e}
        for name, (executor, gripper) in EXECUTORS.items():
            cfg = EvalConfig(scenarios=(args.scenario,), episodes=args.episodes, planners=(args.planner,),
                             seed=args.seed, executor=executor, gripper=gripper)
            rec = run_one(cfg, args.planner, args.scenario, e)
            row[name] = {k: rec.get(k) for k in ("success", "pick_and_places", "collisions", "reason", "moves",
                                                 "episode_seconds", "arm_tracking_mm", "arm_reached")
                         if rec.get(k) is not None}
            row[name]["move_outcomes"] = [[r["obj"], r["grasped"], r["collided"]] for r in rec["move_records"]]
        print(f"episode {e}: " + ", ".join(f"{n} {'ok' if row[n]['success'] else 'fail'} "
                                           f"({row[n]['pick_and_places']} moves, {row[n]['collisions']} coll.)"
                                           for n in EXECUTORS), flush=True)
        episodes.append(row)
    runs = []
    for arm, other in PAIRS:
        same = [r[arm]["success"] == r[other]["success"] for r in episodes]
        same_moves = [r[arm]["moves"] == r[other]["moves"] for r in episodes]
        runs.append({"executor": arm, "against": other, "episodes": len(episodes),
                     "success_agreement": sum(same) / len(same), "identical_moves": sum(same_moves) / len(same_moves),
                     "success": sum(r[arm]["success"] for r in episodes) / len(episodes),
                     "other_success": sum(r[other]["success"] for r in episodes) / len(episodes),
                     "collisions": sum(r[arm]["collisions"] for r in episodes) / len(episodes),
                     "other_collisions": sum(r[other]["collisions"] for r in episodes) / len(episodes),
                     "disagreeing_episodes": [r["episode"] for r, s in zip(episodes, same) if not s]})
        print(runs[-1], flush=True)
    doc = provenance.stamp(["python", *sys.argv])
    doc.update({"scenario": args.scenario, "planner": args.planner, "seed": args.seed,
                "seconds": round(time.perf_counter() - t0, 1), "runs": runs, "episodes": episodes})
    write_json(args.out, doc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
