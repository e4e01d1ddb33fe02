"""Table I on CPU: 3 scenarios x N episodes x the planners -> benchmarks/results/table1.json; with --setting real,
the Table II set-up in simulation -> benchmarks/results/table2_sim.json.

    .venv/bin/python benchmarks/table1.py [--episodes 100] [--executor physical|kinematic] [--gripper robotiq|box]
        [--planners gp3,gp3-oracle,lee,rots,lee-psi,rots-psi] [--psi oracle|network] [--simulations 16]
        [--fallback 0.4 0.3 ...] [--setting paper|real] [--scenarios 1 2 3] [--out DIR] [--no-run] [--result FILE]

It takes every option of `gp3 evaluate` (the same parser), with all planners but GP3 by default and --out optional.

--out names the `gp3 evaluate` folder the episodes go to: a folder holding some of them already (a GP3 run made
by `gp3 evaluate` with the same settings) is resumed, so only the missing episodes run. --no-run runs none: the
run is written from the episodes the folder holds, with "missing_episodes" counting those it lacks.

The file is {"device", "versions", "command", "date", "runs": [...]}: one run per (executor, gripper) key, the
latest replacing an earlier one of the same key and the others kept, each with its own device, versions, command,
date, config, the summary (planner -> scenario_N -> {episodes, success_rate, success_ci95, pick_and_places,
collisions, plan_seconds}) and the paper's numbers; the top-level keys describe the latest run. Episodes (JSON
lines), the table and the bar plot go to --out (default out/table1_<executor>).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from results_io import write_json  # noqa: E402

from gp3jax.evaluation.harness import EvalConfig, add_config_arguments, config_from_args, evaluate  # noqa: E402
from gp3jax.evaluation.summary import PAPER_TABLE1, PAPER_TABLE2  # noqa: E402
from gp3jax.planning.config import default_fallback  # noqa: E402
from gp3jax.runtime import provenance  # noqa: E402

PLANNERS = ("gp3-oracle", "lee", "rots", "lee-psi", "rots-psi")


def run_key(config: dict) -> str:
    """"kinematic", or "<executor>-<gripper>" (physical or robosuite), with "-psi-network" where the -psi
    baselines ran on the ψ network, "real-" before it for the Table II set-up, and "-threshold-T" where GP3 ran at
    another ψ threshold than the default ("-decision-D" another decision reading, "-samples-N" another number of
    cloud samplings, "-prune-M" ψ pair pruning at margin M, "-veto-M" / "-veto-off" another ψ veto margin than the
    default, "-fallback-T,..." another fallback ladder, "-pieces-N" / "-pieces-off" ψ on another number of pieces
    of the widest object than the default, or on whole objects; "-squeeze-across" for 2F-85 runs made before its
    grasp squeezed inside the object's narrowest width; "-no-limits" for UR5e runs of GP3 that planned without the
    arm's reach, `--no-robot-limits` or from before it): runs of
    different executors, ψ sources, set-ups and GP3 settings are kept side by side (a run from before the default
    became 0.7 ran at 0.5)."""
    key = "kinematic" if config["executor"] == "kinematic" else f"{config['executor']}-{config['gripper']}"
    key = ("real-" if config.get("setting") == "real" else "") + key + (
        "-psi-network" if config.get("psi") == "network" else "")
    if "gp3" in config["planners"] and config["threshold"] != EvalConfig.threshold:
        key += f"-threshold-{config['threshold']}"
    if any(p.startswith("gp3") for p in config["planners"]) and config.get("decision", EvalConfig.decision) != \
            EvalConfig.decision:
        key += f"-decision-{config['decision']}"
    # Runs from before the option scored ψ on one sampling and carry no cloud_samples.
    if "gp3" in config["planners"] and config.get("cloud_samples", 1) != EvalConfig.cloud_samples:
        key += f"-samples-{config.get('cloud_samples', 1)}"
    if "gp3" in config["planners"] and config.get("psi_prune") is not None:
        key += f"-prune-{config['psi_prune']}"
    # Runs from before the option trusted ψ and carry no psi_veto.
    if "gp3" in config["planners"] and config.get("psi_veto") != EvalConfig.psi_veto:
        key += "-veto-" + ("off" if config.get("psi_veto") is None else str(config["psi_veto"]))
    # Fallback ladders are stored resolved; a run that stored none ran its threshold's default ladder.
    if "gp3" in config["planners"] and config.get("fallback") is not None and \
            tuple(config["fallback"]) != default_fallback(config["threshold"]):
        key += "-fallback-" + (",".join(f"{t:g}" for t in config["fallback"]) or "none")
    # Runs from before the option scored whole objects and carry no psi_pieces (or None).
    num_pieces = config.get("psi_pieces") or 0
    if "gp3" in config["planners"] and num_pieces != EvalConfig.psi_pieces:
        key += f"-pieces-{num_pieces or 'off'}"
    # 2F-85 runs from before the narrowest-width squeeze (`grasp_world.ROBOTIQ_GRASP`) name no grasp rule.
    if config.get("gripper") == "robotiq" and config["executor"] != "kinematic" and config.get("grasp") is None:
        key += "-squeeze-across"
    # UR5e runs of GP3 from before it planned within the arm's reach carry no robot_limits.
    if config["executor"] == "robosuite" and any(p.startswith("gp3") for p in config["planners"]) and \
            not config.get("robot_limits", False):
        key += "-no-limits"
    return key


def paper_numbers(real: bool) -> dict:
    """The paper's Table II (real robot, one set-up) or Table I (per scenario), as {planner: {...}}."""
    fields = ("success_rate", "pick_and_places", "collisions")
    if real:
        return {n: dict(zip(fields, v)) for n, v in PAPER_TABLE2.items()}
    return {n: {f"scenario_{s}": dict(zip(fields, v)) for s, v in t.items()} for n, t in PAPER_TABLE1.items()}


def previous_runs(path: str) -> list[dict]:
    """The keyed runs already in the result file (none when it is missing or from an older layout)."""
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [r for r in json.load(f).get("runs", []) if "key" in r]


def merge_runs(previous: list[dict], run: dict) -> list[dict]:
    """`previous` runs with `run` added, replacing the run of its key that ran the same settings. A run that the
    key named before one of its settings' defaults changed keeps its place under the key its settings give now
    (e.g. "-veto-off"), so that no run is lost to a newer one of other settings."""
    kept = []
    for r in previous:
        if r.get("key") == run["key"]:
            now = run_key(r["config"])
            if now == run["key"]:
                continue
            r = {**r, "key": now}
        kept.append(r)
    return kept + [run]


def main() -> int:
    ap = argparse.ArgumentParser()
    add_config_arguments(ap)
    ap.set_defaults(planners=",".join(PLANNERS))
    ap.add_argument("--out", default=None, help="the gp3 evaluate folder (default: out/table1_<executor>)")
    ap.add_argument("--result", default=None, help="default: results/table1.json, or table2_sim.json for real")
    ap.add_argument("--no-run", action="store_true",
                    help="run no episode: summarise those --out holds (a run spread over machines, part done)")
    args = ap.parse_args()
    real = args.setting == "real"
    result_path = args.result or os.path.join(os.path.dirname(__file__), "results",
                                              "table2_sim.json" if real else "table1.json")
    cfg = config_from_args(args)
    result = evaluate(cfg, args.out or f"out/table{2 if real else 1}_{args.executor}", run=not args.no_run)
    print(result["table"])
    info = provenance.stamp(["python"] + sys.argv)
    device, versions, command, date = (info[k] for k in ("device", "versions", "command", "date"))
    device = f"{device} ({info['host']})"
    key = run_key(result["config"])
    run = {"key": key, "device": device, "versions": versions, "command": command, "date": date,
           "config": result["config"], "seconds": result["seconds"], "resumed_episodes": result["resumed"],
           **({"missing_episodes": result["missing"]} if result["missing"] else {}),
           "table": result["table"],
           "summary": result["summary"],
           "paper": paper_numbers(real)}
    runs = merge_runs(previous_runs(result_path), run)
    doc = {"device": device, "versions": versions, "command": command, "date": date, "runs": runs}
    write_json(result_path, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
