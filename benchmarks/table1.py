"""Table I on CPU: 3 scenarios x N episodes x 5 planners -> benchmarks/results/table1.json.

    .venv/bin/python benchmarks/table1.py [--episodes 100] [--executor physical|kinematic] [--gripper robotiq|box]

The file is {"device", "versions", "command", "date", "runs": [...], planner -> scenario_N -> {episodes,
success_rate, success_ci95, pick_and_places, collisions, plan_seconds}}; each run also carries its config and the
paper's numbers. Episodes (JSON lines), the table and the bar plot go to --out.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from gp3jax.evaluate import PAPER_TABLE1, EvalConfig, evaluate  # noqa: E402

PLANNERS = ("gp3-oracle", "lee", "rots", "lee-psi", "rots-psi")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--executor", default="physical", choices=("physical", "kinematic"))
    ap.add_argument("--gripper", default="robotiq", choices=("robotiq", "box"))
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--out", default="out/table1")
    ap.add_argument("--result", default=os.path.join(os.path.dirname(__file__), "results", "table1.json"))
    args = ap.parse_args()
    import jax
    import mujoco

    cfg = EvalConfig(scenarios=(1, 2, 3), episodes=args.episodes, planners=PLANNERS, executor=args.executor,
                     gripper=args.gripper, workers=args.workers)
    result = evaluate(cfg, args.out)
    print(result["table"])
    device = f"CPU ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)"
    run = {"device": device, "config": result["config"], "seconds": result["seconds"], **result["summary"],
           "paper": {n: {f"scenario_{s}": dict(zip(("success_rate", "pick_and_places", "collisions"), v))
                         for s, v in t.items()} for n, t in PAPER_TABLE1.items()}}
    doc = {"device": device, "versions": {"jax": jax.__version__, "mujoco": mujoco.__version__,
                                          "python": platform.python_version()},
           "command": " ".join(["python"] + sys.argv), "date": datetime.date.today().isoformat(), "runs": [run],
           **result["summary"]}
    os.makedirs(os.path.dirname(args.result), exist_ok=True)
    with open(args.result, "w") as f:
        json.dump(doc, f, indent=1)
    print(f"wrote {args.result}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
