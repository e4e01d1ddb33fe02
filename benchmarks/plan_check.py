"""Open-loop check of GP3's plans with the shipped networks: plan once on the first observation of a scene, carry
the whole plan out in CPU MuJoCo (`physical.PhysicalExecutor`, the box gripper of the training data), and count the
scenes whose every move the simulator confirms: each planned object comes out, then the target, and nothing else
is disturbed.

  python benchmarks/plan_check.py                                  # 50 scenes per scenario, seeds from 5000
  python benchmarks/plan_check.py --scenes 2 --scenario 2 --out /tmp/check.json
  python benchmarks/plan_check.py --prune 0.03 \
      --compare veto-fine_fallback-pieces-sc12 veto-fine_fallback-pieces-sc3   # ψ pair pruning: plans it changes

The scenes (seeds SEED..SEED+N-1) lie outside those the shipped weights were trained on (see
gp3jax/weights/RECIPE.json). Merges its run into benchmarks/results/plan_check.json (format:
docs/results_format.md), with every scene's plan and outcome, under a key named from its settings (`run_key`, e.g.
"veto-fine_fallback-pieces-sc12-seed5050"): a run of the same key replaces the earlier one, runs of other settings
are kept. With --compare, how many scenes got another plan than in earlier runs (another object sequence, or the same
sequence from other viewpoints).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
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
from gp3jax.planning.config import (AGGREGATES, COARSE_FALLBACK, DECISION_MODES, DEFAULT_PIECES,  # noqa: E402
                                    PieceConfig, PlannerConfig, SearchConfig, default_fallback)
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


KEY_REFERENCE = {"planner": "gp3", "gripper": "box", "simulations": 16, "threshold": 0.7, "decision": "physical",
                 "num_points": 1024, "samples": 4, "aggregate": "min-mean", "compute_dtype": "float32",
                 "veto": 0.005, "veto_points": 2, "pieces": (3, 1, 0.0), "scenarios": [1, 2, 3], "seeds": [5000],
                 "scenes": [50]}
"""The settings a run key leaves unnamed, or names by the feature alone ("veto", "pieces"). Fixed here rather than
read from today's defaults, so that a key keeps its meaning when a default changes."""

SHIPPED_WEIGHTS = {"box": "gp3jax/weights", "robotiq": "gp3jax/weights/robotiq"}


def _first_seed(entry: dict) -> int | None:
    if "first_seed" in entry:
        return entry["first_seed"]
    return entry["records"][0]["seed"] if entry.get("records") else None


def run_key(run: dict) -> str:
    """The run's name, built from its settings: one token for each that differs from `KEY_REFERENCE`, in the
    order of the command's flags, "-" between them; "base" where none does (ψ trusted on 4 samplings, whole objects,
    `COARSE_FALLBACK`, scenarios 1-3, 50 scenes from seed 5000).

    Tokens: "oracle" (`--planner gp3-oracle`, whose key names no ψ setting: it reads none), the gripper, "weights-DIR"
    (weights other than the gripper's shipped ones), the compute dtype, "samplesN", "aggregate-A", "thresholdT",
    "decision-D", "simulationsN", "pointsN", "veto" ("vetoM" for another margin), "veto_pointsN", "fine_fallback"
    (`config.default_fallback` of the threshold; `COARSE_FALLBACK` is unnamed, any other ladder "fallbackT,T,..."
    or "no_fallback"), "pieces" ("piecesN", "piecesNxK" for K objects, "...-minE" for a minimum extent), "pruneM",
    "mirror", "view_support", "ensembleN" (N ψ members), the run's `label`, "scNN" (its scenarios), "seedS" (its
    first seed; "seedsS+S" where scenarios started at several), "scenesN".

    Fields a run from before an option lacks read as that option off (one sampling, ψ trusted, whole objects)."""
    get = run.get
    planner, gripper = get("planner") or "gp3", get("gripper") or "box"
    oracle = planner == "gp3-oracle"
    tokens = ["oracle" if oracle else planner] if planner != KEY_REFERENCE["planner"] else []
    if gripper != KEY_REFERENCE["gripper"]:
        tokens.append(gripper)
    threshold = get("threshold", KEY_REFERENCE["threshold"])
    samples = get("samples") or 1
    if not oracle:
        weights = str(get("weights") or SHIPPED_WEIGHTS.get(gripper, "")).split(" ")[0]  # notes after the path
        if weights != SHIPPED_WEIGHTS.get(gripper):
            tokens.append("weights-" + os.path.basename(weights.rstrip("/")))
        if (get("compute_dtype") or "float32") != KEY_REFERENCE["compute_dtype"]:
            tokens.append(get("compute_dtype"))
        if samples != KEY_REFERENCE["samples"]:
            tokens.append(f"samples{samples}")
        members = 1 + len(get("extra_psi") or [])
        if (samples > 1 or members > 1) and (get("aggregate") or "min-mean") != KEY_REFERENCE["aggregate"]:
            tokens.append(f"aggregate-{get('aggregate')}")
    if threshold != KEY_REFERENCE["threshold"]:
        tokens.append(f"threshold{threshold:g}")
    if (get("decision") or "physical") != KEY_REFERENCE["decision"]:
        tokens.append(f"decision-{get('decision')}")
    if get("simulations", 16) != KEY_REFERENCE["simulations"]:
        tokens.append(f"simulations{get('simulations')}")
    if not oracle:
        if get("num_points", 1024) != KEY_REFERENCE["num_points"]:
            tokens.append(f"points{get('num_points')}")
        if get("veto") is not None:
            tokens.append("veto" if get("veto") == KEY_REFERENCE["veto"] else f"veto{get('veto'):g}")
            if get("veto_points", 2) != KEY_REFERENCE["veto_points"]:
                tokens.append(f"veto_points{get('veto_points')}")
        ladder = tuple(get("fallback") or ())
        if ladder == default_fallback(threshold):
            tokens.append("fine_fallback")
        elif ladder != COARSE_FALLBACK:
            tokens.append("fallback" + ",".join(f"{t:g}" for t in ladder) if ladder else "no_fallback")
        pieces = get("pieces")
        if pieces:
            num, objects, extent = pieces["num"], pieces.get("objects", 1), pieces.get("min_extent", 0.0)
            if (num, objects, extent) == KEY_REFERENCE["pieces"]:
                tokens.append("pieces")
            else:
                tokens.append(f"pieces{num}" + (f"x{objects}" if objects != 1 else "") +
                              (f"-min{extent:g}" if extent else ""))
        if get("prune") is not None:
            tokens.append(f"prune{get('prune'):g}")
        tokens += [k for k in ("mirror", "view_support") if get(k)]
        if members > 1:
            tokens.append(f"ensemble{members}")
    if get("label"):
        tokens.append(str(get("label")))
    entries = get("scenarios") or []
    scenarios = sorted({e["scenario"] for e in entries if "scenario" in e})
    if scenarios != KEY_REFERENCE["scenarios"]:
        tokens.append("sc" + "".join(map(str, scenarios)))
    seeds = sorted({s for s in map(_first_seed, entries) if s is not None})
    if seeds != KEY_REFERENCE["seeds"]:
        tokens.append(f"seed{seeds[0]}" if len(seeds) == 1 else "seeds" + "+".join(map(str, seeds)))
    scenes = sorted({e["scenes"] for e in entries if "scenes" in e})
    if scenes != KEY_REFERENCE["scenes"]:
        tokens.append("scenes" + "+".join(map(str, scenes)))
    return "-".join(tokens) or "base"


def run_of_file(doc: dict, name: str | None = None) -> dict:
    """A results file of the layout before runs were merged (one run a file, its per-scenario results in `runs`)
    as one run of today's layout: every field kept, `runs` renamed `scenarios`, with its key and, as `former_file`,
    the file's name (which older commands and `compared_with` fields name)."""
    run = {k: v for k, v in doc.items() if k != "runs"}
    run["scenarios"] = doc["runs"]
    if name is not None:
        run["former_file"] = name
    return {"key": run_key(run), **run}


def _is_merged(doc: dict) -> bool:
    return all("scenarios" in r and "key" in r for r in doc.get("runs", []))


def read_runs(path: str) -> list[dict]:
    """The runs of the results file `path` (none if it does not exist); a file of the one-run layout is one run."""
    if not os.path.exists(path):
        return []
    with open(path) as f:
        doc = json.load(f)
    return doc["runs"] if _is_merged(doc) else [run_of_file(doc, os.path.basename(path))]


def merge_run(runs: list[dict], run: dict) -> dict:
    """The results file's object: `runs` with `run` added in place of the run of its key, sorted by key, under the
    top-level device, host, versions, command and date of the latest run."""
    runs = sorted([r for r in runs if r["key"] != run["key"]] + [run], key=lambda r: r["key"])
    latest = max(runs, key=lambda r: str(r.get("date", "")))
    return {**{k: latest[k] for k in ("device", "host", "versions", "command", "date") if k in latest}, "runs": runs}


def load_plans(refs: list[str], out: str | None = None) -> dict[int, dict[int, dict]]:
    """Earlier runs' plans as {scenario: {seed: record}}; a later run's record of the same scene replaces an
    earlier one's. Each of `refs` is a run key in the file `out`, FILE:KEY, or a file (all its runs)."""
    plans: dict[int, dict[int, dict]] = {}
    for ref in refs:
        if os.path.exists(ref):
            path, key = ref, None
        elif ":" in ref:
            path, _, key = ref.rpartition(":")
        else:
            path, key = out, ref
        runs = read_runs(path) if path else []
        if key is not None:
            runs = [r for r in runs if r["key"] == key]
            if not runs:
                raise ValueError(f"no run {key!r} in {path}")
        for run in runs:
            for entry in run["scenarios"]:
                plans.setdefault(entry["scenario"], {}).update({r["seed"]: r for r in entry["records"]})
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
    ap.add_argument("--compare", nargs="+", default=None, metavar="KEY|FILE[:KEY]",
                    help="earlier runs, each a run key of --out's file, FILE:KEY or a whole file: count the scenes "
                         "whose plan changed (same scenario and seed)")
    ap.add_argument("--gripper", default="box", choices=("box", "robotiq"),
                    help="the executor's gripper; robotiq: robosuite's 2F-85, its scenes sampled retrievable by it "
                         "and the oracle planning for its footprint")
    ap.add_argument("--label", default=None,
                    help="a word added to the run's key for what its flags do not show (e.g. weights of an earlier "
                         "commit at the shipped path)")
    ap.add_argument("--out", default="benchmarks/results/plan_check.json",
                    help="the results file the run is merged into, replacing the run of its key")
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
    try:
        earlier = load_plans(args.compare, args.out) if args.compare else None
    except ValueError as e:
        ap.error(str(e))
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
        runs.append({"scenario": scenario, "scenes": len(records), "first_seed": args.seed,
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
    stamp = provenance.stamp(["python", *sys.argv])
    shown = None if args.planner == "gp3-oracle" else shown_weights(weights)
    run = {**{k: stamp[k] for k in ("device", "host", "versions", "command", "date")},
           **({"label": args.label} if args.label else {}),
           "planner": args.planner, "weights": shown, "gripper": args.gripper, "simulations": args.simulations,
           "compute_dtype": args.compute_dtype, "threshold": args.threshold, "decision": args.decision,
           "fallback": list(cfg.fallback_thresholds),
           "num_points": args.num_points, "samples": args.samples, "aggregate": args.aggregate,
           "prune": args.prune, "compared_with": args.compare, "extra_psi": list(args.extra_psi),
           "mirror": args.mirror, "view_support": args.view_support, "veto": args.veto,
           "veto_points": args.veto_points,
           "pieces": None if split is None else dataclasses.asdict(split),
           "seconds": round(time.perf_counter() - t0, 1), "scenarios": runs}
    run = {"key": run_key(run), **run}
    print(f"run {run['key']!r} -> {args.out}", flush=True)
    doc = merge_run(read_runs(args.out), run)
    write_json(args.out, doc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
