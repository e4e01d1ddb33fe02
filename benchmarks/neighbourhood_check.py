"""Neighbourhood rollouts against full-world rollouts, both on CPU MuJoCo: how often the labels differ, how often a
rollout escapes its neighbourhood, and how many bodies a neighbourhood steps (`data_gen.neighbourhood`).

  python benchmarks/neighbourhood_check.py --scenes 40                 # scenario 2, all 84 (j, k) pairs a scene
  python benchmarks/neighbourhood_check.py --scenes 4 --scenario 3 --neighbourhood hops=0 --out /tmp/nb.json

Every (j, k) pair is rolled out twice from the same settled state: in the full world (what CPU MuJoCo labels) and
in the neighbourhood world that MJX steps with `MjxRollouts(neighbourhood=...)` (the same `prepare_subset` and
`widen`), the second in full when it escaped. Both use one solo rollout for P_{j,j}. Reported: identical labels
and rollouts; `unseen_disturbed`, rollouts that did not escape yet whose full run disturbed (touched or moved past
`rollout.MOVE_TOL`) a left-out object, the neighbourhood's real misses; the escape rate; the mean share of object
bodies stepped; and CPU MuJoCo's seconds for the full against the neighbourhood rollouts (escapes re-run
included). Writes benchmarks/results/neighbourhood.json (format: docs/results_format.md).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from results_io import write_json  # noqa: E402

from data_gen.neighbourhood import Neighbourhood, simulated_objects  # noqa: E402
from data_gen.rollout import MOVE_TOL, labels_from_outcome  # noqa: E402
from gp3jax.runtime import provenance  # noqa: E402
from gp3jax.world import scenes  # noqa: E402


def _labels(j: int, o: dict, solo: dict | None) -> np.ndarray:
    s = o if solo is None else solo
    return labels_from_outcome(j, o["touched_gripper"], o["touched_target"], o["displacement"], o["tilt"],
                               bool(s["held"]), bool(s["hit_shelf"]))


def check_scene(args: tuple) -> dict:
    """Every pair of one scene, both ways (module docstring)."""
    scenario, seed, text = args
    from data_gen import mjx_backend

    hood = Neighbourhood.parse(text)
    sim = mjx_backend.MjxRollouts(batch_size=8, neighbourhood=hood)
    scene = scenes.sample(scenario, seed)
    full = sim.prepare(scene)
    n = full.cpu.rm.num_objects
    subsets: dict[tuple, object] = {}
    row = dict(rollouts=0, labels=0, identical_labels=0, identical_rollouts=0, escaped=0, unseen_disturbed=0,
               bodies=0, bodies_full=0, full_seconds=0.0, neighbourhood_seconds=0.0)
    for j in range(scene.num_objects):
        jf = int(full.slots[j])
        for k in range(len(sim.angles)):
            t0 = time.perf_counter()
            of = full.cpu.simulate(jf, k)
            t_full = time.perf_counter() - t0
            row["full_seconds"] += t_full
            keep = simulated_objects(full.cpu.rm.scene, jf, k, hood, sim.angles)
            members = tuple(np.flatnonzero(keep))
            ol = of
            row["bodies_full"] += n
            if len(members) < n:
                if members not in subsets:
                    subsets[members] = sim.prepare_subset(full, members, hood.bin)
                sub = subsets[members]
                t0 = time.perf_counter()
                os_ = sub.cpu.simulate(int(sub.slots[members.index(jf)]), k)
                row["neighbourhood_seconds"] += time.perf_counter() - t0
                row["bodies"] += sub.cpu.rm.num_objects
                ol = full.cpu.widen(jf, sub.members, sub.slots, os_, hood.clearance)
                if ol is None:
                    row["escaped"] += 1
                    row["neighbourhood_seconds"] += t_full
                    ol = of
                else:
                    disturbed = of["touched_gripper"] | of["touched_target"] | (of["displacement"] > MOVE_TOL)
                    real = np.zeros(n, bool)
                    real[full.slots] = True
                    row["unseen_disturbed"] += int((disturbed & ~keep & real).any())
            else:
                row["neighbourhood_seconds"] += t_full
                row["bodies"] += n
            others = np.arange(n) != jf
            collided = [(o["touched_gripper"] & others).any() for o in (of, ol)]
            solo = full.cpu.simulate(jf, k, solo=True) if any(collided) else None
            a = _labels(jf, of, solo if collided[0] else None)[full.slots]
            b = _labels(jf, ol, solo if collided[1] else None)[full.slots]
            row["rollouts"] += 1
            row["labels"] += len(a)
            row["identical_labels"] += int((a == b).sum())
            row["identical_rollouts"] += int(np.array_equal(a, b))
    return row


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenes", type=int, default=40)
    p.add_argument("--scenario", type=int, default=2, choices=(1, 2, 3))
    p.add_argument("--first-seed", type=int, default=3000)
    p.add_argument("--neighbourhood", default="default", help="Neighbourhood fields, e.g. corridor_margin=0.04,hops=2")
    p.add_argument("--workers", type=int, default=os.cpu_count())
    p.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                                 "neighbourhood.json"))
    args = p.parse_args(argv)
    try:
        hood = Neighbourhood.parse(args.neighbourhood)
    except ValueError as e:
        p.error(str(e))
    if args.scenes <= 0 or args.workers <= 0:
        p.error("--scenes and --workers must be positive")
    t0 = time.perf_counter()
    jobs = [(args.scenario, s, args.neighbourhood) for s in range(args.first_seed, args.first_seed + args.scenes)]
    with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
        rows = pool.map(check_scene, jobs)
    tot = {key: sum(r[key] for r in rows) for key in rows[0]}
    run = {"scenario": args.scenario, "scenes": args.scenes, "neighbourhood": hood.describe(),
           "rollouts": tot["rollouts"], "labels": tot["labels"],
           "identical_labels": tot["identical_labels"] / tot["labels"],
           "identical_rollouts": tot["identical_rollouts"] / tot["rollouts"],
           "escaped_fraction": tot["escaped"] / tot["rollouts"],
           "unseen_disturbed_fraction": tot["unseen_disturbed"] / tot["rollouts"],
           "bodies_share": tot["bodies"] / tot["bodies_full"],
           "cpu_full_seconds": tot["full_seconds"], "cpu_neighbourhood_seconds": tot["neighbourhood_seconds"],
           "seconds": time.perf_counter() - t0, "device": provenance.device_name(),
           "command": " ".join(["python"] + [os.path.relpath(sys.argv[0])] + sys.argv[1:])}
    print(json.dumps(run), flush=True)
    runs = []
    if os.path.exists(args.out):  # keep the other settings' rows of earlier runs
        with open(args.out) as f:
            runs = [r for r in json.load(f).get("runs", [])
                    if (r["scenario"], r["neighbourhood"]) != (run["scenario"], run["neighbourhood"])]
    write_json(args.out, {**provenance.stamp([sys.executable] + sys.argv), "runs": runs + [run]})
    return 0


if __name__ == "__main__":
    sys.exit(main())
