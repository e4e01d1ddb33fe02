"""Open-loop check of GP3's plans with the shipped networks: plan once on the first observation of a scene, carry
the whole plan out in CPU MuJoCo (`physical.PhysicalExecutor`, the box gripper of the training data), and count the
scenes whose every move the simulator confirms: each planned object comes out, then the target, and nothing else
is disturbed.

  python benchmarks/plan_check.py                                  # 50 scenes per scenario, seeds from 5000
  python benchmarks/plan_check.py --scenes 2 --scenario 2 --out /tmp/check.json
  python benchmarks/plan_check.py --prune 0.03 --out benchmarks/results/plan_check_prune.json \
      --compare benchmarks/results/plan_check_veto_fine_fallback_pieces_sc12.json \
      benchmarks/results/plan_check_veto_fine_fallback_pieces.json   # ψ pair pruning, how often it changes plans

The scenes (seeds SEED..SEED+N-1) lie outside those the shipped weights were trained on (see
gp3jax/weights/RECIPE.json). Writes benchmarks/results/plan_check.json (format: docs/results_format.md) with every
scene's plan and outcome; with --compare, how many scenes got another plan than in earlier runs' files (another
object sequence, or the same sequence from other viewpoints).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from results_io import write_json  # noqa: E402

from gp3jax.evaluation.harness import default_weights, margin_or_off, shown_path as shown_weights  # noqa: E402
from gp3jax.execution import gripper_2f85  # noqa: E402
from gp3jax.execution.physical import PhysicalExecutor  # noqa: E402
from gp3jax.perception import pointcloud, sensing  # noqa: E402
from gp3jax.planning import planner  # noqa: E402
from gp3jax.planning.config import (AGGREGATES, DECISION_MODES, DEFAULT_PIECES, PieceConfig,  # noqa: E402
                                    PlannerConfig, SearchConfig)
from gp3jax.runtime import provenance  # noqa: E402
from gp3jax.world import scenes  # noqa: E402


def check_scene(gp3: planner.Planner, scene, num_points: int, seed: int, gripper: str = "box") -> dict:
    """Plan `scene` once and execute the plan open loop with `gripper` -> the scene's record."""
    obs = sensing.observe(scene)
    cloud = pointcloud.cloud_from_observation(obs, scene.shelf, num_points=num_points, seed=seed,
                                              num_slots=gp3.config.num_slots, samples=gp3.config.cloud_samples)
    t0 = time.perf_counter()
    plan = gp3.plan(cloud, scene.target, scene=scene, seed=seed)
    seconds = time.perf_counter() - t0
    record = {"seed": scene.seed, "target": scene.target, "found": plan.found, "objects": plan.objects,
              "views": plan.views, "target_view": plan.target_view,
              "threshold": plan.threshold, "pessimism": plan.pessimism, "plan_seconds": round(seconds, 3), "moves": []}
    if not plan.found:
        record["confirmed"] = False
        return record
    executor = PhysicalExecutor(scene, gripper=gripper)
    present = np.ones(scene.num_objects, bool)
    confirmed = True
    for obj, view in [*zip(plan.objects, plan.views), (scene.target, plan.target_view)]:
        out = executor(scene, present, obj, view, gp3.angles)
        record["moves"].append({"obj": obj, "view": view, "grasped": out.grasped, "collided": list(out.collided)})
        confirmed &= out.grasped and not out.collided
        if not out.grasped:
            break
        present[obj] = False
    record["confirmed"] = bool(confirmed)
    return record


def _views(record: dict) -> list[int] | None:
    """The viewpoints of a record's planned moves, the target's last; None where an older record lacks them."""
    if "views" in record:
        return [*record["views"], record["target_view"]]
    return None


def load_plans(paths: list[str]) -> dict[int, dict[int, dict]]:
    """Earlier plan_check results files as {scenario: {seed: record}}; a later file's record of the same scene
    replaces an earlier one's."""
    import json

    plans: dict[int, dict[int, dict]] = {}
    for path in paths:
        with open(path) as f:
            doc = json.load(f)
        for run in doc["runs"]:
            plans.setdefault(run["scenario"], {}).update({r["seed"]: r for r in run["records"]})
    return plans


def plan_changes(records: list[dict], earlier: dict[int, dict]) -> dict:
    """How many of `records` planned otherwise than the earlier run's record of the same seed: another object
    sequence (or found / not found), or the same sequence with other viewpoints (where both files have them; else
    the viewpoints of the moves both executed)."""
    compared = changed = views = 0
    for r in records:
        e = earlier.get(r["seed"])
        if e is None:
            continue
        compared += 1
        if (r["found"], r["objects"]) != (e["found"], e["objects"]):
            changed += 1
            continue
        a, b = _views(r), _views(e)
        if a is None or b is None:
            n = min(len(r["moves"]), len(e["moves"]))
            a, b = [m["view"] for m in r["moves"][:n]], [m["view"] for m in e["moves"][:n]]
        views += a != b
    return {"compared_scenes": compared, "changed_sequences": changed, "changed_views_only": views}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--scenes", type=int, default=50, help="scenes per scenario")
    ap.add_argument("--seed", type=int, default=5000, help="first scene seed")
    ap.add_argument("--simulations", type=int, default=16)
    ap.add_argument("--threshold", type=float, default=SearchConfig.threshold)
    ap.add_argument("--fallback", type=float, nargs="*", default=None,
                    help="GP3's fallback thresholds (default: config.NETWORK_FALLBACK below --threshold)")
    ap.add_argument("--decision", default="physical", choices=DECISION_MODES, help="GP3's reading of eq. (2)")
    ap.add_argument("--num-points", type=int, default=1024)
    ap.add_argument("--samples", type=int, default=PlannerConfig.cloud_samples,
                    help="samplings of each observation that ψ is scored on (PlannerConfig.cloud_samples)")
    ap.add_argument("--aggregate", default=PlannerConfig.psi_aggregate, choices=AGGREGATES,
                    help="how the samplings' ψ scores combine (PlannerConfig.psi_aggregate)")
    ap.add_argument("--weights", default=None, help="weights folder (default: the shipped ones of --gripper, "
                    "gp3jax/weights or gp3jax/weights/robotiq)")
    ap.add_argument("--extra-psi", nargs="*", default=[], metavar="FILE",
                    help="more ψ weight files: ψ is then an ensemble, its members' scores combined as the "
                         "samplings' are")
    ap.add_argument("--mirror", action="store_true",
                    help="also read ψ on the mirrored scene from the mirrored viewpoints (PlannerConfig.psi_mirror)")
    ap.add_argument("--view-support", action="store_true",
                    help="a pair passes from a viewpoint only where it passes from one beside it too "
                         "(PlannerConfig.psi_view_support)")
    ap.add_argument("--veto", type=margin_or_off, default=PlannerConfig.psi_veto, metavar="MARGIN|off",
                    help="score 0 every pair whose other object shows points inside the approach corridor narrowed "
                         "by MARGIN metres (PlannerConfig.psi_veto, default %(default)s); off: trust ψ")
    ap.add_argument("--veto-points", type=int, default=PlannerConfig.psi_veto_points,
                    help="points of the other object inside the corridor that veto a pair")
    ap.add_argument("--planner", default="gp3", choices=("gp3", "gp3-oracle"),
                    help="gp3-oracle: the same search on exact geometric answers, the ceiling of a perfect ψ")
    ap.add_argument("--compute-dtype", default="float32", choices=("float32", "bfloat16"),
                    help="dtype of the networks' grouped layers (NetConfig.compute_dtype)")
    ap.add_argument("--prune", type=float, default=None,
                    help="ψ pair pruning with this corridor margin in metres (PlannerConfig.psi_prune)")
    ap.add_argument("--pieces", type=int, default=DEFAULT_PIECES.num,
                    help="score the widest object of each scene as this many pieces where it is in the way "
                         "(PlannerConfig.psi_pieces, default %(default)s; 0: whole objects)")
    ap.add_argument("--pieces-objects", type=int, default=1, help="how many of the widest objects are split")
    ap.add_argument("--pieces-extent", type=float, default=0.0,
                    help="metres of visible length an object needs to be split")
    ap.add_argument("--compare", nargs="+", default=None,
                    help="earlier runs' results files: count the scenes whose plan changed (same scenario and seed)")
    ap.add_argument("--gripper", default="box", choices=("box", "robotiq"),
                    help="the executor's gripper; robotiq: robosuite's 2F-85, its scenes sampled retrievable by it "
                         "and the oracle planning for its footprint")
    ap.add_argument("--out", default="benchmarks/results/plan_check.json")
    args = ap.parse_args(argv)
    if args.scenes < 1:
        ap.error("--scenes must be at least 1")
    if args.samples < 1:
        ap.error("--samples must be at least 1")
    if args.prune is not None and args.prune < 0:
        ap.error("--prune must be a margin >= 0 metres")
    if args.veto is not None and args.veto < 0:
        ap.error("--veto must be a margin >= 0 metres")
    if args.veto_points < 1:
        ap.error("--veto-points must be at least 1")
    try:
        split = (PieceConfig(args.pieces, args.pieces_objects, args.pieces_extent) if args.pieces
                 else None)
    except ValueError as e:
        ap.error(str(e))
    earlier = load_plans(args.compare) if args.compare else None
    if bad := [s for s in args.scenario if s not in (1, 2, 3)]:
        ap.error(f"unknown scenario {bad}: expected 1, 2 or 3")
    cfg = PlannerConfig(search=SearchConfig(num_simulations=args.simulations, threshold=args.threshold,
                                            decision=args.decision),
                        fallback_thresholds=None if args.fallback is None else tuple(args.fallback),
                        cloud_samples=args.samples, psi_aggregate=args.aggregate, psi_prune=args.prune,
                        psi_pieces=split, psi_mirror=args.mirror,
                        psi_view_support=args.view_support, psi_veto=args.veto,
                        psi_veto_points=args.veto_points)
    footprint = gripper_2f85.gripper_spec(args.gripper)
    weights = args.weights or default_weights("physical", args.gripper)
    gp3 = (planner.Planner.with_oracle(cfg, gripper=footprint) if args.planner == "gp3-oracle"
           else planner.Planner.pretrained(cfg, weights=weights, compute_dtype=args.compute_dtype,
                                           extra_psi=args.extra_psi))
    t0 = time.perf_counter()
    runs = []
    for scenario in args.scenario:
        records = []
        for n in range(args.scenes):
            scene = scenes.sample(scenario, args.seed + n, gripper=footprint)
            records.append(check_scene(gp3, scene, args.num_points, args.seed + n, args.gripper))
            r = records[-1]
            print(f"scenario {scenario} seed {scene.seed}: {'plan ' + str(r['objects']) if r['found'] else 'no plan'}"
                  f" -> {'confirmed' if r['confirmed'] else 'not confirmed'} {r['moves']}", flush=True)
        found = sum(r["found"] for r in records)
        runs.append({"scenario": scenario, "scenes": len(records),
                     "confirmed": sum(r["confirmed"] for r in records) / len(records),
                     "found": found / len(records),
                     "fallback_used": sum(r["found"] and r["threshold"] < args.threshold for r in records),
                     # The first search is the same with or without fallbacks: its plans alone are the run
                     # without them.
                     "confirmed_without_fallback": sum(r["confirmed"] and r["threshold"] >= args.threshold
                                                       for r in records) / len(records),
                     "collided_scenes": sum(any(m["collided"] for m in r["moves"]) for r in records),
                     "mean_plan_seconds": round(float(np.mean([r["plan_seconds"] for r in records])), 3),
                     "records": records})
        if earlier is not None:
            runs[-1].update(plan_changes(records, earlier.get(scenario, {})))
        print({k: v for k, v in runs[-1].items() if k != "records"}, flush=True)
    doc = provenance.stamp(["python", *sys.argv])
    shown = None if args.planner == "gp3-oracle" else shown_weights(weights)
    doc.update({"planner": args.planner, "weights": shown, "gripper": args.gripper, "simulations": args.simulations,
                "compute_dtype": args.compute_dtype, "threshold": args.threshold, "decision": args.decision,
                "fallback": list(cfg.fallback_thresholds),
                "num_points": args.num_points, "samples": args.samples, "aggregate": args.aggregate,
                "prune": args.prune, "compared_with": args.compare, "extra_psi": list(args.extra_psi),
                "mirror": args.mirror, "view_support": args.view_support, "veto": args.veto,
                "veto_points": args.veto_points,
                "pieces": None if split is None else dataclasses.asdict(split),
                "seconds": round(time.perf_counter() - t0, 1), "runs": runs})
    write_json(args.out, doc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
