"""The UR5e arm executor against the floating-gripper executors on the same episodes: how often they agree on
success, and where they differ.

  python benchmarks/arm_agreement.py                                   # 20 scenario-2 episodes, GP3 on the oracle
  python benchmarks/arm_agreement.py --episodes 2 --out /tmp/arm.json

Every episode runs the same planner with `gp3jax.arm_execute.ArmExecutor` (the UR5e) and with
`gp3jax.execute.PhysicalExecutor` (a floating gripper), each with the box gripper of the oracle's footprint and
with robosuite's 2F-85: arm against floating with the same gripper isolates the arm. Writes
benchmarks/results/arm_agreement.json (format: docs/results_format.md), with every episode's moves and outcomes.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from results_io import write_json  # noqa: E402

from gp3jax import provenance  # noqa: E402
from gp3jax.evaluate import EvalConfig, run_one  # noqa: E402

EXECUTORS = {"arm-box": ("robosuite", "box"), "floating-box": ("physical", "box"),
             "arm-robotiq": ("robosuite", "robotiq"), "floating-robotiq": ("physical", "robotiq")}
PAIRS = (("arm-box", "floating-box"), ("arm-robotiq", "floating-robotiq"), ("arm-robotiq", "floating-box"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--planner", default="gp3-oracle", help="an evaluate planner name (gp3-oracle, gp3, lee, ...)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="benchmarks/results/arm_agreement.json")
    args = ap.parse_args(argv)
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
