"""Segmentation from depth alone against the simulator's ground-truth ids.

Per scenario, `--scenes` simulated scenes (seeds SEED..) observed with the real setting's depth noise
(`sensing.DepthNoise()`): object-level precision and recall at pixel IoU >= 0.5, point accuracy, and recall of the
objects that stand close to another. Touching objects are measured on their own, on scenes sampled with no
minimum gap between objects (`min_gap=0`), over the objects within `--touch-gap` of a neighbour. Robustness runs
(on `--robust-scenes` scenes each): missing returns (dropout), a shelf pose off by a few mm and degrees, the
real-robot set-up (`scenes.real_setting`, five views), and the 3-D voxel clustering for comparison.

    python benchmarks/segmentation.py --out benchmarks/results/segmentation.json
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

from gp3jax.perception import segmentation as seg, sensing  # noqa: E402
from gp3jax.runtime import provenance  # noqa: E402
from gp3jax.world import scenes  # noqa: E402
from gp3jax.world.geometry import footprints, separation  # noqa: E402


def rotation(axis: np.ndarray, deg: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = np.radians(deg)
    return np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * k @ k


def perturb_poses(pos: np.ndarray, quat: np.ndarray, rng: np.random.Generator, mm: float, deg: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Camera poses as seen from a shelf frame off by `mm` millimetres and `deg` degrees (random directions)."""
    r = rotation(rng.standard_normal(3), deg)
    t = rng.standard_normal(3)
    t = t / np.linalg.norm(t) * mm / 1000
    mats = np.stack([seg._quat_mat(q) for q in quat])
    import mujoco

    out_q = []
    for m in mats:
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, (r @ m).ravel())
        out_q.append(q)
    return pos @ r.T + t, np.array(out_q)


def gaps(scene) -> np.ndarray:
    p = footprints(scene.objects, scene.sides)
    g = separation(p[:, None], p[None])
    np.fill_diagonal(g, np.inf)
    return g.min(axis=1)


def run(name: str, scenario: int, seeds: range, cfg: seg.SegmentConfig, noise: sensing.DepthNoise,
        real: bool = False, pose_error: tuple[float, float] | None = None, min_gap: float | None = None,
        touch_gap: float = 0.005, close_gap: float = 0.015, min_true_pixels: int = 30) -> dict:
    tp = num_pred = num_true = 0
    acc, seconds, prec_s, rec_s = [], [], [], []
    close = [0, 0]  # matched, counted: objects within close_gap (or touch_gap with min_gap) of a neighbour
    far = [0, 0]
    skipped = []
    for seed in seeds:
        kw = {} if min_gap is None else {"min_gap": min_gap}
        try:
            scene = scenes.real_setting(scenario, seed, **kw) if real else scenes.sample(scenario, seed, **kw)
        except ValueError:  # the sampler found no valid scene for this seed (e.g. scenario 3 on the small shelf)
            skipped.append(seed)
            continue
        vp = sensing.REAL_VIEWPOINTS if real else sensing.PAPER_VIEWPOINTS
        obs = sensing.observe(scene, vp, noise=noise, seed=seed)
        pos, quat = obs.cam_pos, obs.cam_quat
        if pose_error is not None:
            pos, quat = perturb_poses(pos, quat, np.random.default_rng(10_000 + seed), *pose_error)
        t0 = time.perf_counter()
        s = seg.segment(obs.depth, obs.intrinsics, pos, quat, scene.shelf, cfg)
        seconds.append(time.perf_counter() - t0)
        m = seg.match(s.labels, obs.ids, scene.num_objects, min_true_pixels=min_true_pixels)
        tp, num_pred, num_true = tp + m["tp"], num_pred + m["num_pred"], num_true + m["num_true"]
        prec_s.append(m["precision"])
        rec_s.append(m["recall"])
        acc.append(m["point_accuracy"])
        hit = np.zeros(scene.num_objects, bool)
        hit[m["matched"][m["matched"] >= 0]] = True
        seen = m["true_pixels"] >= min_true_pixels
        near = gaps(scene) < (touch_gap if min_gap is not None else close_gap)
        for sel, box in ((seen & near, close), (seen & ~near, far)):
            box[0] += int(hit[sel].sum())
            box[1] += int(sel.sum())
    out = {"name": name, "scenario": scenario, "scenes": len(seeds) - len(skipped), "first_seed": seeds.start,
           "seeds_without_a_scene": skipped,
           "setting": "real" if real else "paper", "noise": dataclasses.asdict(noise),
           "config": dataclasses.asdict(cfg), "pose_error_mm_deg": list(pose_error) if pose_error else None,
           "min_gap": min_gap, "objects": num_true, "segments": num_pred,
           "precision": round(tp / max(num_pred, 1), 4), "recall": round(tp / max(num_true, 1), 4),
           "scene_mean_precision": round(float(np.mean(prec_s)), 4) if acc else None,
           "scene_mean_recall": round(float(np.mean(rec_s)), 4) if acc else None,
           "point_accuracy": round(float(np.mean(acc)), 4) if acc else None,
           "close_objects" if min_gap is None else "touching_objects": {
               "gap_below_m": close_gap if min_gap is None else touch_gap, "objects": close[1],
               "recall": round(close[0] / close[1], 4) if close[1] else None},
           "other_objects": {"objects": far[1], "recall": round(far[0] / far[1], 4) if far[1] else None},
           "seconds_per_scene": round(float(np.mean(seconds)), 4) if acc else None}
    if not acc:
        print(f"{name:>12s} s{scenario}: no scene could be sampled", flush=True)
        return out
    print(f"{name:>12s} s{scenario}: P {out['precision']:.3f} R {out['recall']:.3f} acc {out['point_accuracy']:.3f}"
          f" near {close[0]}/{close[1]} ({len(seeds)} scenes, {out['seconds_per_scene']:.2f} s)", flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--touching-scenes", type=int, default=50)
    ap.add_argument("--robust-scenes", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dropout", type=float, default=0.05, help="missing returns of the dropout run")
    ap.add_argument("--pose-error", type=float, nargs=2, default=[3.0, 1.0], metavar=("MM", "DEG"))
    ap.add_argument("--out", default="benchmarks/results/segmentation.json")
    args = ap.parse_args()
    cfg = seg.SegmentConfig()
    noise = sensing.DepthNoise()
    seeds = range(args.seed, args.seed + args.scenes)
    rseeds = range(args.seed, args.seed + args.robust_scenes)
    runs = []
    t0 = time.perf_counter()
    for sc in args.scenarios:
        runs.append(run("noise", sc, seeds, cfg, noise))
        runs.append(run("touching", sc, range(args.seed, args.seed + args.touching_scenes), cfg, noise, min_gap=0.0))
        runs.append(run("dropout", sc, rseeds, cfg, dataclasses.replace(noise, dropout=args.dropout)))
        runs.append(run("pose_error", sc, rseeds, cfg, noise, pose_error=tuple(args.pose_error)))
        runs.append(run("real_setting", sc, rseeds, cfg, noise, real=True))
        runs.append(run("voxel_3d", sc, rseeds, dataclasses.replace(cfg, mode="voxel"), noise))
        stamp = provenance.stamp(["python", "benchmarks/segmentation.py", *sys.argv[1:]],
                                 packages=("numpy", "scipy", "mujoco"))
        for r in runs:
            r["device"] = stamp["host"]
        write_json(args.out, {"device": stamp["host"], "versions": stamp["versions"], "command": stamp["command"],
                              "date": stamp["date"], "seconds": round(time.perf_counter() - t0, 1),
                              "goal": "recall >= 0.95 in scenarios 1-2 (runs named 'noise')", "runs": runs})


if __name__ == "__main__":
    main()
