"""RECIPE.json beside trained weights: how they were made, so that anyone can retrain and compare.

  python -m data_gen.recipe --dest gp3jax/weights --psi-data DIR [DIR ...] --phi-data DIR --commands FILE
                            [--gen-seconds S] [--train-seconds S]
  python -m data_gen.recipe --dest gp3jax/weights --fine-tuned prehensile \
                            --commands "gp3 generate ..." "gp3 train --init ..." --data DIR [DIR ...] \
                            --metrics FILE [--stage-out STAGE.json]
  python -m data_gen.recipe --dest gp3jax/weights --append-stage STAGE.json

Collects the commands that ran (one per line of FILE), the data seeds and counts from the shard manifests, the
device and package versions, and the last and best held-out metrics of each net's `*.metrics.jsonl`. A later
fine-tuning of one net (`gp3 train --init`) is appended to the recipe's "fine_tuning" list the same way, and its
best metrics become that net's; `--stage-out` writes that stage on the machine that trained (its device and
versions), `--append-stage` adds it to the recipe where the weights are kept.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

from gp3jax.runtime import provenance

RECIPE = "RECIPE.json"


def _data(folder: str) -> dict[str, Any]:
    from data_gen import shards

    m = shards.read_manifest(folder)
    if m is None:
        raise ValueError(f"{folder} holds no shard manifest: is it the output folder of gp3 generate?")
    stats = m.get("label_stats", {}).get("per_scenario", {})
    labels = sum(v.get("labels", v.get("transitions", 0)) for v in stats.values())
    positives = sum(v.get("positives", 0) for v in stats.values())
    return {"folder": os.path.basename(os.path.normpath(folder)), "version": m["version"], "kind": m["kind"],
            "seed": m["seed"], "backend": m["backend"], "config": m["config"], "counts": m["counts"],
            "labelled": labels, "positives": positives, "per_scenario": stats}


def _metrics(path: str) -> dict[str, Any]:
    if not os.path.exists(path):
        return {}
    with open(path) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    if not rows:
        return {}
    best = [r for r in rows if r.get("best")]
    return {"evaluations": len(rows), "last": rows[-1], "best": best[-1] if best else None}


def recipe(dest: str, psi_data: list[str], phi_data: str, commands: str, gen_seconds: float | None = None,
           train_seconds: float | None = None) -> dict[str, Any]:
    """The recipe of the weights in `dest`, written to dest/RECIPE.json and returned."""
    with open(commands) as f:
        cmds = [line.strip() for line in f if line.strip()]
    out = {
        "date": provenance.now(),
        "script": "data_gen/make_weights.sh",
        "commands": cmds,
        "generate_seconds": gen_seconds,
        "train_seconds": train_seconds,
        "device": provenance.device_info(),
        "versions": provenance.package_versions(),
        "data": {"prehensile": [_data(d) for d in psi_data], "priority": [_data(phi_data)]},
        "metrics": {net: _metrics(os.path.join(dest, f"{net}.npz.metrics.jsonl"))
                    for net in ("prehensile", "priority")},
    }
    with open(os.path.join(dest, RECIPE), "w") as f:
        json.dump(out, f, indent=1, default=float)
        f.write("\n")
    return out


def stage(net: str, commands: list[str], data: list[str], metrics: str) -> dict[str, Any]:
    """One fine-tuning of `net`: the commands that made its data and ran it, the data's manifests, this machine's
    device and versions, and its metrics file's evaluations. Built on the machine that trained, so that the
    device is the one that ran. ValueError when the metrics file holds no rows."""
    out = {"net": net, "commands": list(commands), "date": provenance.now(), "device": provenance.device_info(),
           "versions": provenance.package_versions(), "data": [_data(d) for d in data],
           "metrics_file": os.path.basename(metrics), "metrics": _metrics(metrics)}
    if not out["metrics"]:
        raise ValueError(f"{metrics} holds no metrics rows")
    return out


def append_stage(dest: str, one: dict[str, Any]) -> dict[str, Any]:
    """Append a `stage` to dest/RECIPE.json's "fine_tuning" list (its best metrics become its net's) and return
    the recipe. ValueError when the stage lacks a field."""
    if not isinstance(one, dict):
        raise ValueError(f"a stage is a JSON object, got {type(one).__name__}")
    missing = {"net", "commands", "device", "versions", "data", "metrics_file", "metrics"} - one.keys()
    if missing:
        raise ValueError(f"the stage lacks {sorted(missing)}")
    path = os.path.join(dest, RECIPE)
    with open(path) as f:
        out = json.load(f)
    out.setdefault("fine_tuning", []).append(one)
    out["metrics"][one["net"]] = one["metrics"]
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(out, f, indent=1, default=float)
        f.write("\n")
    os.replace(tmp, path)
    return out


def fine_tuned(dest: str, net: str, commands: list[str], data: list[str], metrics: str) -> dict[str, Any]:
    """Append the fine-tuning of `net` in `dest`, run on this machine (see `stage`), to dest/RECIPE.json, and
    return the recipe."""
    return append_stage(dest, stage(net, commands, data, metrics))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m data_gen.recipe", description=__doc__.splitlines()[0])
    p.add_argument("--dest", required=True)
    p.add_argument("--psi-data", nargs="+")
    p.add_argument("--phi-data")
    p.add_argument("--commands", nargs="+", help="a file of the commands that ran; with --fine-tuned, the commands")
    p.add_argument("--gen-seconds", type=float, default=None)
    p.add_argument("--train-seconds", type=float, default=None)
    p.add_argument("--fine-tuned", choices=("prehensile", "priority"), help="append a fine-tuning of this net")
    p.add_argument("--data", nargs="+", help="the fine-tuning data folders (with --fine-tuned)")
    p.add_argument("--metrics", help="the fine-tuning's metrics file (with --fine-tuned)")
    p.add_argument("--stage-out", help="with --fine-tuned: write the stage to this JSON file instead of appending "
                                       "it (on the machine that trained)")
    p.add_argument("--append-stage", help="append a stage JSON file written by --stage-out elsewhere")
    a = p.parse_args(argv)
    if a.fine_tuned and not (a.commands and a.data and a.metrics):
        p.error("--fine-tuned needs --commands, --data and --metrics")
    if not (a.fine_tuned or a.append_stage or (a.psi_data and a.phi_data and a.commands)):
        p.error("--psi-data, --phi-data and --commands are required")
    try:
        if a.append_stage:
            with open(a.append_stage) as f:
                r = append_stage(a.dest, json.load(f))
        elif a.fine_tuned and a.stage_out:
            one = stage(a.fine_tuned, a.commands, a.data, a.metrics)  # before the file is opened: no empty file
            with open(a.stage_out, "w") as f:
                json.dump(one, f, indent=1, default=float)
                f.write("\n")
            print(f"wrote {a.stage_out}")
            return 0
        elif a.fine_tuned:
            r = fine_tuned(a.dest, a.fine_tuned, a.commands, a.data, a.metrics)
        else:
            r = recipe(a.dest, a.psi_data, a.phi_data, a.commands[0], a.gen_seconds, a.train_seconds)
    except (OSError, ValueError) as e:
        print(f"recipe: error: {e}", file=sys.stderr)
        return 2
    data = dict(r["data"])
    for done in r.get("fine_tuning", []):
        data[f"{done['net']} fine-tuning"] = done["data"]
    print(json.dumps({"data": {k: [(d["folder"], d["counts"]["samples"], d["labelled"]) for d in v]
                               for k, v in data.items()},
                      "metrics": {k: (v.get("best") or {}) for k, v in r["metrics"].items()}}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
