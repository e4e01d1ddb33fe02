"""The shipped planner's batched planning with and without the search's transposition table, timed alternately
in one process so that both see the same machine.

    python benchmarks/search_table.py                         # 2 scenario-2 scenes, shipped weights
    python benchmarks/search_table.py --scenes 4 --repeats 1 --out /tmp/table.json

`Planner.pretrained().plan_batch` scores ψ once per scene before the search (the same work in both settings), so
the difference between the rows is the search's own: φ evaluations, which the table saves and packing spreads
over the batch. Each row: seconds per call (median of `--repeats`, after a compiling call), node evaluations per
plan, and whether the plans are identical to the table-less search's. Writes benchmarks/results/search_table.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from results_io import write_json  # noqa: E402

from gp3jax.perception import pointcloud, sensing  # noqa: E402
from gp3jax.planning import planner  # noqa: E402
from gp3jax.planning.config import PlannerConfig, SearchConfig  # noqa: E402
from gp3jax.runtime import provenance  # noqa: E402
from gp3jax.world import scenes  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=2)
    ap.add_argument("--scenario", type=int, default=2, choices=scenes.SCENARIOS)
    ap.add_argument("--simulations", type=int, default=16)
    ap.add_argument("--num-points", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                                  "search_table.json"))
    args = ap.parse_args(argv)
    if args.scenes < 1 or args.repeats < 1:
        ap.error("--scenes and --repeats must be at least 1")
    specs = [scenes.sample(args.scenario, 3000 + s) for s in range(args.scenes)]
    base = PlannerConfig(search=SearchConfig(num_simulations=args.simulations))
    planners = {table: planner.Planner.pretrained(dataclasses.replace(
        base, search=dataclasses.replace(base.search, transpositions=table))) for table in (True, False)}
    clouds = [pointcloud.cloud_from_observation(sensing.observe(s), s.shelf, num_points=args.num_points, seed=s.seed,
                                                num_slots=base.num_slots, samples=base.cloud_samples) for s in specs]
    targets = [s.target for s in specs]
    plans, first, times = {}, {}, {True: [], False: []}
    for table, gp3 in planners.items():
        t0 = time.perf_counter()
        plans[table] = gp3.plan_batch(clouds, targets)
        first[table] = time.perf_counter() - t0
    for _ in range(args.repeats):
        for table, gp3 in planners.items():
            t0 = time.perf_counter()
            gp3.plan_batch(clouds, targets)
            times[table].append(time.perf_counter() - t0)
    same = [(a.objects, a.views, a.target_view, a.found) == (b.objects, b.views, b.target_view, b.found)
            for a, b in zip(plans[True], plans[False])]
    runs = []
    for table in (True, False):
        evals = [p.stats["evaluations"] for p in plans[table]]
        runs.append(dict(search="transpositions" if table else "plain", scenes=args.scenes, scenario=args.scenario,
                         simulations=args.simulations, num_points=args.num_points,
                         first_call_seconds=round(first[table], 3),
                         seconds=round(statistics.median(times[table]), 3),
                         all_seconds=[round(t, 3) for t in times[table]],
                         evaluations_per_plan=round(float(np.mean(evals)), 2),
                         same_plans_as_plain=round(float(np.mean(same)), 4), device=provenance.device_name()))
        print(runs[-1], flush=True)
    write_json(args.out, {**provenance.stamp(["python"] + sys.argv), "runs": runs})


if __name__ == "__main__":
    main()
