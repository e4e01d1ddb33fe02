"""CPU MuJoCo against MJX on the same scenes: fraction of identical ψ labels, and each backend's agreement with
the geometric oracle (`gp3jax.world.oracle.pair_table`).

  python benchmarks/datagen_agreement.py                         # 200 scenes, all (j, k) pairs, MJX batch 4096
  python benchmarks/datagen_agreement.py --scenes 4 --pairs-per-scene 3 --batch 16 --out /tmp/agree.json
  python benchmarks/datagen_agreement.py --shards DIR --max-shards 2    # a generated run against CPU MuJoCo

With --shards, the first shards of a run written by `gp3 generate` (any backend, e.g. MJX on a GPU) are
regenerated scene for scene on CPU MuJoCo here, and their labels compared entry by entry.

Scenes are 12-object scenario-2 layouts of one structure (`datagen_throughput.STRUCTURE_KINDS`), so a GPU run
compiles once, or with `--mix scenarios` the three scenarios mixed; CPU rollouts are spread over every core. With
`--impl warp` round objects are cylinder primitives on both backends (CPU MuJoCo as the Warp batch's twin):

  python benchmarks/datagen_agreement.py --impl warp --mix scenarios --scenes 200 --pairs-per-scene 12

A label is one (rollout, object) entry. Writes benchmarks/results/datagen_agreement.json (format:
docs/results_format.md).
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

from benchmarks.datagen_throughput import MIXES, _structured_scene  # noqa: E402
from data_gen.mjx_structure import StepOptions  # noqa: E402
from data_gen.neighbourhood import Neighbourhood  # noqa: E402
from data_gen.rollout import CpuRollouts  # noqa: E402
from gp3jax.execution import gripper_2f85  # noqa: E402
from gp3jax.execution.grasp_world import build_rollout_model  # noqa: E402
from gp3jax.runtime import provenance  # noqa: E402
from gp3jax.world import oracle  # noqa: E402


def _pairs(scene, count: int, seed: int) -> list[tuple[int, int]]:
    pairs = [(j, k) for j in range(scene.num_objects) for k in range(7)]
    if count == 0 or count >= len(pairs):
        return pairs
    rng = np.random.default_rng(seed)
    return [pairs[i] for i in sorted(rng.choice(len(pairs), size=count, replace=False))]


def _cpu_labels(args: tuple) -> list[np.ndarray]:
    """CPU MuJoCo's labels of a scene's pairs, round objects as `round_geom` (the MJX batch's twin)."""
    scene, pairs, round_geom, hand = args
    sim = CpuRollouts(scene, rm=build_rollout_model(scene, round_geom=round_geom, hand=hand))
    return [sim.run(j, k).labels for j, k in pairs]


def _cpu_shard(args: tuple) -> dict:
    from data_gen import generate

    kind, seed, shard, indices, cfg = args
    return generate.assemble_shard(kind, shard, [generate.scene_record(kind, seed, i, cfg) for i in indices])


def compare_shards(folder: str, max_shards: int, workers: int) -> dict:
    """Labels of the first `max_shards` shards of a ψ run against the same scenes rolled out on CPU MuJoCo."""
    from data_gen import shards
    from data_gen.samples import SceneConfig

    m = shards.read_manifest(folder)
    if m is None or m["kind"] != "prehensile":
        raise ValueError(f"{folder} holds no ψ (prehensile) run with a manifest")
    cfg = SceneConfig.from_dict(m["config"])
    entries = m["shards"][:max_shards]
    jobs = [("prehensile", m["seed"], e["index"], list(range(e["first_scene"], e["first_scene"] + e["scenes"])), cfg)
            for e in entries]
    t0 = time.perf_counter()
    with multiprocessing.get_context("spawn").Pool(max(1, min(workers, len(jobs)))) as pool:
        cpu = pool.map(_cpu_shard, jobs)
    given = [shards.load_shard(os.path.join(folder, e["file"]), "prehensile") for e in entries]
    a = np.concatenate([g["labels"] for g in given])
    b = np.concatenate([c["labels"] for c in cpu])
    if a.shape != b.shape:
        raise ValueError(f"regenerated shards have labels {b.shape}, the run's {a.shape}: not the same scenes")
    valid = a >= 0
    return {"backend": f"{m['backend']}-shards-vs-cpu", "folder": os.path.basename(os.path.normpath(folder)),
            "shards": len(entries), "scenes": int(sum(e["scenes"] for e in entries)), "rollouts": int(len(a)),
            "labels": int(valid.sum()), "identical_labels": float((a == b)[valid].mean()),
            "identical_rollouts": float(np.mean([np.array_equal(x, y) for x, y in zip(a, b)])),
            "positives_run": float((a[valid] == 1).mean()), "positives_cpu": float((b[valid] == 1).mean()),
            "cpu_seconds": time.perf_counter() - t0}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenes", type=int, default=200)
    p.add_argument("--pairs-per-scene", type=int, default=0, help="random (j, k) subset per scene; 0 = all 84")
    p.add_argument("--batch", type=int, default=4096, help="MJX worlds per batch")
    p.add_argument("--workers", type=int, default=os.cpu_count())
    p.add_argument("--impl", choices=("jax", "warp"), default="jax",
                   help="MJX implementation; with warp, round objects are cylinder primitives, on CPU MuJoCo too")
    p.add_argument("--mix", choices=sorted(MIXES), default="table1",
                   help="the scenes (datagen_throughput.MIXES): 'scenarios' mixes scenarios 1, 2 and 3")
    p.add_argument("--mjx-options", default="default",
                   help="MJX step options, e.g. iterations=8,tolerance=1e-6 (data_gen.mjx_structure.StepOptions)")
    p.add_argument("--neighbourhood", default="off",
                   help="'off', or MJX steps each rollout in a world of the objects it can reach: 'default' or "
                        "data_gen.neighbourhood.Neighbourhood fields, e.g. bin=4")
    p.add_argument("--gripper", choices=("box", "robotiq"), default="box",
                   help="the rollouts' gripper: the box gripper or robosuite's 2F-85, whose footprint the oracle "
                        "answers for (scenes sampled retrievable by it)")
    p.add_argument("--shards", default=None, help="compare this generated ψ run's first shards with CPU MuJoCo")
    p.add_argument("--max-shards", type=int, default=2)
    p.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                                 "datagen_agreement.json"))
    args = p.parse_args(argv)
    try:
        StepOptions.parse(args.mjx_options)
        hood = None if args.neighbourhood == "off" else Neighbourhood.parse(args.neighbourhood)
    except ValueError as e:
        p.error(str(e))
    if args.scenes <= 0 or args.batch <= 0 or args.pairs_per_scene < 0:
        p.error("--scenes and --batch must be positive, --pairs-per-scene >= 0")
    import jax

    if args.shards:
        run = compare_shards(args.shards, args.max_shards, args.workers)
        print(json.dumps(run), flush=True)
        write_json(args.out, {**provenance.stamp([sys.executable] + sys.argv),
                              "device": f"cpu:{provenance.host()} (regeneration)", "runs": [run]})
        return 0
    from data_gen import mjx_backend

    if args.impl == "warp":
        try:
            mjx_backend.resolve_impl("warp")
        except RuntimeError as e:
            p.error(str(e))
    round_geom = mjx_backend.ROUND_GEOM[args.impl]
    t0 = time.perf_counter()
    with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
        scene_list = pool.starmap(_structured_scene, [(s, args.mix, args.gripper)
                                                      for s in range(2000, 2000 + args.scenes)])
        pairs = [_pairs(s, args.pairs_per_scene, i) for i, s in enumerate(scene_list)]
        t1 = time.perf_counter()
        cpu = [lab for labs in pool.map(_cpu_labels, [(s, ps, round_geom, args.gripper)
                                            for s, ps in zip(scene_list, pairs)])
               for lab in labs]
    cpu_s = time.perf_counter() - t1
    print(f"sampled {len(scene_list)} scenes in {t1 - t0:.0f} s; CPU rollouts in {cpu_s:.0f} s", flush=True)
    sim = mjx_backend.MjxRollouts(impl=args.impl, batch_size=args.batch,
                                  options=mjx_backend.StepOptions.parse(args.mjx_options), neighbourhood=hood,
                                  hand=args.gripper)
    t2 = time.perf_counter()
    results = sim.run_batch([(s, j, k) for s, ps in zip(scene_list, pairs) for j, k in ps])
    mjx_s = time.perf_counter() - t2
    print(f"MJX rollouts in {mjx_s:.0f} s (compiling and first batches {sim.compile_seconds:.0f} s)", flush=True)
    tables = [oracle.pair_table(s, gripper=gripper_2f85.gripper_spec(args.gripper)) for s in scene_list]
    truth = [tables[i][j, :, k] for i, ps in enumerate(pairs) for j, k in ps]
    mjx = [r.labels for r in results]

    def agree(a: list[np.ndarray], b: list[np.ndarray]) -> float:
        return float(np.mean(np.concatenate([x == y for x, y in zip(a, b)])))

    per_scenario = {}
    at = 0
    for s, ps in zip(scene_list, pairs):
        d = per_scenario.setdefault(f"scenario_{s.scenario}", {"rollouts": 0, "same": 0, "labels": 0})
        for r in range(at, at + len(ps)):
            d["rollouts"] += 1
            d["labels"] += len(cpu[r])
            d["same"] += int((cpu[r] == mjx[r]).sum())
        at += len(ps)
    run = {"device": provenance.device_name(), "backend": "cpu+mjx", "impl": args.impl, "mix": args.mix,
           "gripper": args.gripper,
           "round_geom": round_geom,
           "identical_labels_by_scenario": {k: v["same"] / v["labels"] for k, v in sorted(per_scenario.items())},
           "options": sim.options.describe(),
           "neighbourhood": "off" if hood is None else hood.describe(),
           "escaped_fraction": sim.escaped_rollouts / max(len(results), 1), "batch": args.batch,
           "scenes": len(scene_list), "rollouts": len(mjx), "labels": int(sum(len(x) for x in mjx)),
           "identical_labels": agree(cpu, mjx),
           "identical_rollouts": float(np.mean([np.array_equal(x, y) for x, y in zip(cpu, mjx)])),
           "cpu_vs_oracle": agree(cpu, truth), "mjx_vs_oracle": agree(mjx, truth),
           "cpu_seconds": cpu_s, "mjx_seconds": mjx_s, "mjx_compile_seconds": sim.compile_seconds,
           "mjx_cpu_fallbacks": sim.cpu_fallbacks, "jax_device": str(jax.devices()[0])}
    print(json.dumps(run), flush=True)
    result = {**provenance.stamp([sys.executable] + sys.argv), "runs": [run]}
    write_json(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
