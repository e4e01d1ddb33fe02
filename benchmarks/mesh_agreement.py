"""CPU MuJoCo approach rollouts against the geometric oracle on scenario-4 scenes (household mesh objects): the
fraction of identical ψ labels, and where the rest disagree, by the mesh of the labelled object.

  python benchmarks/mesh_agreement.py                      # seeds 0-5, all 84 (j, k) pairs of each scene
  python benchmarks/mesh_agreement.py --scenes 2 --workers 2

A label is one (rollout, object) entry, as in benchmarks/datagen_agreement.py; "self" rows are label[j] (the
target itself taken at this angle), "1/0" a label the rollout gives 1 and the oracle 0. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time
from collections import Counter

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from data_gen.rollout import CpuRollouts  # noqa: E402
from gp3jax.world import oracle, scenes  # noqa: E402


def _scene_labels(seed: int) -> tuple[list[np.ndarray], list[np.ndarray], Counter]:
    spec = scenes.sample(scenes.MESH_SCENARIO, seed)
    table = oracle.pair_table(spec)
    pairs = [(j, k) for j in range(spec.num_objects) for k in range(len(spec.meta["angles"]))]
    sim, truth, why = [], [], Counter()
    for r in CpuRollouts(spec).run_all(pairs):
        t = table[r.target, :, r.viewpoint]
        sim.append(r.labels.astype(bool))
        truth.append(t)
        for i in np.flatnonzero(r.labels.astype(bool) != t):
            key = ("self " if i == r.target else "") + spec.objects[i].mesh + f" {int(r.labels[i])}/{int(t[i])}"
            why[key] += 1
    return sim, truth, why


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=6, help="scenario-4 scenes, seeds 0..scenes-1")
    ap.add_argument("--workers", type=int, default=1, help="processes (one scene each)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    with multiprocessing.Pool(args.workers) as pool:
        out = pool.map(_scene_labels, range(args.scenes))
    same = np.concatenate([s == t for sim, truth, _ in out for s, t in zip(sim, truth)])
    why = sum((w for _, _, w in out), Counter())
    print(json.dumps({"scenario": scenes.MESH_SCENARIO, "scenes": args.scenes,
                      "rollouts": sum(len(sim) for sim, _, _ in out), "labels": int(same.size),
                      "cpu_vs_oracle": float(same.mean()), "disagreements": dict(why.most_common()),
                      "seconds": round(time.perf_counter() - t0, 1)}, indent=1))


if __name__ == "__main__":
    main()
