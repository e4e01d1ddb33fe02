"""Farthest point sampling alone: XLA's loop against the Pallas kernel (`gp3jax.nets.fps_kernel`), same clouds.

    python benchmarks/fps_bench.py                       # on a GPU: both implementations, every size
    python benchmarks/fps_bench.py --impls xla --points 512 --batches 1 12

For each (M, batch) a batch of random shelf-like clouds (10 % padding) is sampled at both of the paper network's
levels (M -> 512 -> 128 centroids, as `pointnet2.sample_backbone` does); the time is the median of `--repeats`
calls ended by block_until_ready, after one compiling call. Each kernel run also records the fraction of its
centroid indices equal to the XLA loop's on the same clouds (ties broken alike; float rounding of the distances
may differ between the two compilers). Results go to `--out`.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from leaf_eval import median_seconds, merge_runs, random_states  # noqa: E402
from results_io import write_json  # noqa: E402

from gp3jax.nets import fps_kernel, pointnet2  # noqa: E402
from gp3jax.runtime import provenance  # noqa: E402

DEFAULT_OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "fps.json")
LEVELS = (512, 128)


def two_levels(fps: Any, xyz: jax.Array, valid: jax.Array) -> jax.Array:
    """Both levels' centroid indices of one cloud, concatenated: [sum(LEVELS)] int32."""
    idx1, v1 = fps(xyz, valid, LEVELS[0])
    idx2, _ = fps(xyz[idx1], v1, LEVELS[1])
    return jnp.concatenate([idx1, idx2])


def implementations(impls: list[str], gathers: list[str], warps: list[int]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for impl in impls:
        if impl == "xla":
            out["xla"] = pointnet2.farthest_point_sample_xla
        else:
            for g in gathers:
                for w in warps:
                    out[f"pallas-{g}-w{w}"] = functools.partial(fps_kernel.farthest_point_sample, gather=g,
                                                                num_warps=w)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--impls", nargs="+", default=["xla", "pallas"], choices=("xla", "pallas"))
    ap.add_argument("--gathers", nargs="+", default=list(fps_kernel.GATHERS), choices=fps_kernel.GATHERS)
    ap.add_argument("--warps", nargs="+", type=int, default=[1, 4, 8])
    ap.add_argument("--points", nargs="+", type=int, default=[512, 1024, 2048])
    ap.add_argument("--batches", nargs="+", type=int, default=[1, 12, 84, 1008])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    impls = implementations(args.impls, args.gathers, args.warps)
    command = "python benchmarks/fps_bench.py " + " ".join(sys.argv[1:] if argv is None else argv)
    runs: list[dict[str, Any]] = []
    for m in args.points:
        for b in args.batches:
            points, valid = random_states(jax.random.key(m + b), b, m)
            xyz = points[..., :3]
            reference = None
            for name, fps in impls.items():
                fn = jax.jit(jax.vmap(functools.partial(two_levels, fps)))
                try:
                    sec = median_seconds(lambda: fn(xyz, valid), args.repeats)
                except Exception as e:  # a kernel that does not compile here must not lose the other results
                    print(f"{name} M={m} B={b}: failed: {type(e).__name__}: {str(e)[:300]}", flush=True)
                    continue
                idx = np.asarray(fn(xyz, valid))
                reference = idx if name == "xla" else reference
                run = {"device": provenance.device_name(), "impl": name, "num_points": m, "batch": b,
                       "levels": list(LEVELS), "ms_per_batch": round(1e3 * sec, 4),
                       "clouds_per_s": round(b / sec, 1)}
                if reference is not None and name != "xla":
                    run["same_indices_as_xla"] = float(np.mean(idx == reference))
                runs.append(run)
                write_json(args.out, merge_runs(args.out, [run], command.strip(),
                                                key=("device", "impl", "num_points", "batch")))
                print(f"{name:12s} M={m:5d} B={b:5d}  {run['ms_per_batch']:9.3f} ms  "
                      f"{run['clouds_per_s']:12.1f} clouds/s  same as xla: {run.get('same_indices_as_xla', '-')}",
                      flush=True)
    print(f"wrote {len(runs)} runs to {args.out}")


if __name__ == "__main__":
    main()
