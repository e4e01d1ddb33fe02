"""RECIPE.json beside trained weights: how they were made, so that anyone can retrain and compare.

  python -m data_gen.recipe --dest gp3jax/weights --psi-data DIR [DIR ...] --phi-data DIR --commands FILE
                            [--gen-seconds S] [--train-seconds S]

Collects the commands that ran (one per line of FILE), the data seeds and counts from the shard manifests, the
device and package versions, and the last and best held-out metrics of each net's `*.metrics.jsonl`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

from gp3jax import provenance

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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m data_gen.recipe", description=__doc__.splitlines()[0])
    p.add_argument("--dest", required=True)
    p.add_argument("--psi-data", required=True, nargs="+")
    p.add_argument("--phi-data", required=True)
    p.add_argument("--commands", required=True)
    p.add_argument("--gen-seconds", type=float, default=None)
    p.add_argument("--train-seconds", type=float, default=None)
    a = p.parse_args(argv)
    try:
        r = recipe(a.dest, a.psi_data, a.phi_data, a.commands, a.gen_seconds, a.train_seconds)
    except (OSError, ValueError) as e:
        print(f"recipe: error: {e}", file=sys.stderr)
        return 2
    print(json.dumps({"data": {k: [(d["folder"], d["counts"]["samples"], d["labelled"]) for d in v]
                               for k, v in r["data"].items()},
                      "metrics": {k: (v.get("best") or {}) for k, v in r["metrics"].items()}}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
