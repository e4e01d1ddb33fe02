"""Leaf-evaluation throughput of ψ and φ: states per second for batches of [M, 4] states.

    python benchmarks/leaf_eval.py                                   # everything (meant for a GPU)
    python benchmarks/leaf_eval.py --configs small --points 512 --batches 84

Each (config, net, M, batch) is compiled and run once before timing; the reported time is the median of
`--repeats` timed calls, each ended by `block_until_ready`. FLOPs per state are counted analytically from the
layer sizes (2 per multiply-add of every dense layer; FPS, ball query and pooling are not counted). Results go
to `--out` (JSON): runs measured on another device are kept, runs of this device with the same key are
replaced.

`--fps`, `--sa` and `--dtype` choose the Pallas kernels or XLA for farthest point sampling and for the grouped
layers, and the compute dtype (docs/performance.md, "GPU kernels and compute dtype"); each run records its choices.

`--node pair scene` times what the planner does with a node instead: one 12-slot scene's root, ψ over every
(j, i, k) state in that context (`psi.network_prehensile`: "pair" samples each unordered pair's points once
for all viewpoints, "scene" each viewpoint's once) and φ over its slots, on the scenes of
benchmarks/plan_latency.py.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp

# Runnable from a bare checkout (e.g. a GPU machine with only JAX installed), not just an installed package.
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from results_io import write_json  # noqa: E402
from scene_inputs import K, S, make_inputs  # noqa: E402

from gp3jax.nets import NETS, NetConfig, get_config, pointnet2, prehensile, priority  # noqa: E402
from gp3jax.planning.scoring import phi as phi_mod, psi as psi_mod  # noqa: E402
from gp3jax.runtime import provenance  # noqa: E402

DEFAULT_OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "leaf_eval.json")


def dense_flops(din: int, widths: tuple[int, ...]) -> int:
    total = 0
    for dout in widths:
        total += 2 * din * dout
        din = dout
    return total


def flops_per_state(cfg: NetConfig, net: str, num_points: int) -> int:
    """Dense-layer FLOPs of one forward pass on one state of `num_points` points, as `pointnet2.set_abstraction`
    computes them: a sampled level's first layer runs once per input point and centroid, the rest per member."""
    p1, p2 = min(cfg.sa1.npoint, num_points), min(cfg.sa2.npoint, cfg.sa1.npoint, num_points)
    fc = cfg.prehensile_fc if net == "prehensile" else cfg.priority_fc

    def sampled(rows_in: int, centroids: int, nsample: int, din: int, widths: tuple[int, ...]) -> int:
        first = 2 * (rows_in * din + centroids * 3) * widths[0]
        return first + centroids * nsample * dense_flops(widths[0], widths[1:])

    return (
        sampled(num_points, p1, cfg.sa1.nsample, cfg.point_dim, cfg.sa1.mlp)
        + sampled(p1, p2, cfg.sa2.nsample, 3 + cfg.sa1.mlp[-1], cfg.sa2.mlp)
        + p2 * dense_flops(3 + cfg.sa2.mlp[-1], cfg.global_mlp)
        + dense_flops(cfg.global_mlp[-1], fc)
    )


def random_states(key: jax.Array, batch: int, num_points: int) -> tuple[jax.Array, jax.Array]:
    """States like a shelf scene's: xyz in a 0.6 x 0.35 x 0.5 m box, 1 / 0 / -1 features, 10 % padding."""
    kx, kf, kv = jax.random.split(key, 3)
    xyz = jax.random.uniform(kx, (batch, num_points, 3), minval=jnp.array([-0.3, -0.2, 0.4]),
                             maxval=jnp.array([0.3, 0.15, 0.9]))
    feat = jax.random.choice(kf, jnp.array([-1.0, 0.0, 1.0]), (batch, num_points, 1), p=jnp.array([0.8, 0.1, 0.1]))
    valid = jax.random.uniform(kv, (batch, num_points)) < 0.9
    return jnp.concatenate([xyz, feat], -1), valid


def sampling_indices(points: jax.Array, valid: jax.Array, cfg: NetConfig) -> jax.Array:
    """The index work of one forward pass alone (`pointnet2.sample_backbone`: FPS and ball query of both sampled
    levels), reduced to one number so that none of it is dead code."""
    return sum(jnp.sum(level["idx"]) for level in pointnet2.sample_backbone(points[:, :3], valid, cfg))


def median_seconds(fn: Callable[[], jax.Array], repeats: int) -> float:
    fn().block_until_ready()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn().block_until_ready()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def time_one(cfg: NetConfig, net: str, num_points: int, batch: int, repeats: int, chunk: int | None) -> dict[str, Any]:
    """One (config, net, M, batch) point: the whole forward pass, and its sampling and grouping indices alone."""
    module = NETS[net]
    params = module.init(jax.random.key(0), cfg)
    points, valid = random_states(jax.random.key(1), batch, num_points)
    sec = median_seconds(lambda: module.apply(params, points, valid, cfg, chunk), repeats)
    sampling = jax.jit(lambda p, v: pointnet2.apply_batched(lambda _, a, b: sampling_indices(a, b, cfg), None, p, v,
                                                            chunk))
    sampling_sec = median_seconds(lambda: sampling(points, valid), repeats)
    return {
        "device": provenance.device_name(),
        "config": cfg.name,
        "net": net,
        "num_points": num_points,
        "batch": batch,
        "states_per_s": batch / sec,
        "flops_per_state": flops_per_state(cfg, net, num_points),
        "ms_per_batch": 1e3 * sec,
        "sampling_ms_per_batch": 1e3 * sampling_sec,
        "fps": pointnet2.impl("fps"), "sa": pointnet2.impl("sa"),
        "compute_dtype": cfg.compute_dtype, "sa_tiling": sa_tiling_label(),
    }


def time_node(cfg: NetConfig, context: str, num_points: int, repeats: int, chunk: int | None) -> dict[str, Any]:
    """One root node of a 12-slot scene, as the planner evaluates it: ψ over its S x S x K states, then φ over its
    S slots (random weights: the time does not depend on them)."""
    params = {"psi": prehensile.init(jax.random.key(0), cfg), "phi": priority.init(jax.random.key(1), cfg)}
    node = make_inputs(1, num_points)[0]
    psi = jax.jit(lambda p, d, r: psi_mod.network_prehensile(p, d, r, cfg=cfg, context=context, chunk=chunk))
    phi = jax.jit(lambda p, d, r, t: phi_mod.network_priority(p, d, removed=r, scores=None, present=None, target=t,
                                                              cfg=cfg, chunk=chunk))
    psi_sec = median_seconds(lambda: psi(params, node.data.scene, node.removed), repeats)
    phi_sec = median_seconds(lambda: phi(params, node.data.scene, node.removed, node.target), repeats)
    return {"device": provenance.device_name(), "config": cfg.name, "net": "node", "context": context,
            "num_points": num_points, "batch": S * S * K, "states_per_s": S * S * K / psi_sec,
            "node_ms": 1e3 * (psi_sec + phi_sec), "psi_ms": 1e3 * psi_sec, "phi_ms": 1e3 * phi_sec,
            "flops_per_state": flops_per_state(cfg, "prehensile", num_points), "fps": pointnet2.impl("fps"),
            "sa": pointnet2.impl("sa"), "compute_dtype": cfg.compute_dtype, "sa_tiling": sa_tiling_label()}


def sa_tiling_label() -> str | None:
    """The SA kernel's tiling (`sa_kernel.Tiling.label`) where the kernel runs, else None."""
    if pointnet2.impl("sa") != "pallas":
        return None
    from gp3jax.nets import sa_kernel

    return sa_kernel.tiling().label()


def add_kernel_args(ap: argparse.ArgumentParser) -> None:
    """--fps, --sa (`pointnet2.set_impl`) and --dtype (NetConfig.compute_dtype): how the networks run."""
    ap.add_argument("--fps", default="auto", choices=pointnet2.IMPLS,
                    help="farthest point sampling: XLA loop, Pallas GPU kernel, or auto (the kernel on a GPU)")
    ap.add_argument("--sa", default="auto", choices=pointnet2.IMPLS,
                    help="grouped layers and pool of a sampled level: XLA ops, a Pallas GPU kernel, or auto")
    ap.add_argument("--dtype", default="float32", choices=pointnet2.COMPUTE_DTYPES,
                    help="compute dtype of the grouped layers (NetConfig.compute_dtype)")


def use_kernel_args(args: argparse.Namespace) -> None:
    pointnet2.set_impl("fps", args.fps)
    pointnet2.set_impl("sa", args.sa)


RUN_KEY = ("device", "config", "net", "num_points", "batch", "context", "fps", "sa", "compute_dtype", "sa_tiling")


def merge_runs(path: str, runs: list[dict[str, Any]], command: str, key: tuple[str, ...] = RUN_KEY) -> dict[str, Any]:
    """Read the results file `path` (if any), replace its runs that match a new run on every field of `key`, keep
    all others (other devices' runs included), and stamp device, versions, command and date: on the file (the
    latest run's) and on each new run, since one file holds runs of several machines."""
    doc: dict[str, Any] = {}
    if os.path.exists(path):
        with open(path) as f:
            doc = json.load(f)
    k = lambda r: tuple(r.get(f) for f in key)
    stamp = provenance.stamp([command])
    runs = [{**r, **{f: stamp[f] for f in ("host", "versions", "command", "date")}} for r in runs]
    new_keys = {k(r) for r in runs}
    kept = [r for r in doc.get("runs", []) if k(r) not in new_keys]
    doc.update(**stamp, runs=sorted(kept + runs, key=lambda r: tuple(str(x) for x in k(r))))
    return doc


def save(path: str, runs: list[dict[str, Any]], argv: list[str] | None) -> None:
    """Merge runs into the results file now, so that a run cut short keeps what it measured."""
    command = "python benchmarks/leaf_eval.py " + " ".join(sys.argv[1:] if argv is None else argv)
    doc = merge_runs(path, runs, command.strip())
    write_json(path, doc)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--configs", nargs="+", default=["small", "paper"])
    ap.add_argument("--nets", nargs="+", default=["prehensile", "priority"], choices=sorted(NETS))
    ap.add_argument("--points", nargs="+", type=int, default=[512, 1024, 2048])
    ap.add_argument("--batches", nargs="+", type=int, default=[84, 1008, 4096])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--chunk", type=int, default=None, help="states per lax.map chunk (bounds memory)")
    ap.add_argument("--out", default=DEFAULT_OUT)
    ap.add_argument("--node", nargs="+", default=None, choices=("pair", "scene"),
                    help="time a planner's root node in these ψ contexts instead of random batches")
    ap.add_argument("--sa-tiling", nargs="+", default=[None], type=_tiling_arg, metavar="R,T,W,S,SPLIT",
                    help="SA kernel tilings to time one after another (sa_kernel.Tiling.parse; default: its own)")
    add_kernel_args(ap)
    args = ap.parse_args(argv)
    use_kernel_args(args)
    cfgs = [dataclasses.replace(get_config(name), compute_dtype=args.dtype) for name in args.configs]
    runs: list[dict[str, Any]] = []
    for tiling in args.sa_tiling:
        if tiling is not None:
            from gp3jax.nets import sa_kernel

            sa_kernel.set_tiling(tiling)
            jax.clear_caches()  # the tiling is read at trace time
        runs += _time_all(args, cfgs, argv)
    print(f"wrote {len(runs)} runs to {args.out}")


def _tiling_arg(text: str) -> Any:
    from gp3jax.nets import sa_kernel

    try:
        return sa_kernel.Tiling.parse(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _time_all(args: argparse.Namespace, cfgs: list[NetConfig], argv: list[str] | None) -> list[dict[str, Any]]:
    """Every requested point under the current kernel choices, each saved as soon as it is measured."""
    runs = []
    if args.node:
        for cfg in cfgs:
            for m in args.points:
                for context in args.node:
                    run = time_node(cfg, context, m, args.repeats, args.chunk)
                    runs.append(run)
                    save(args.out, [run], argv)
                    print(f"{cfg.name:6s} node ({context}) M={m:5d}  {run['node_ms']:9.2f} ms a node (ψ "
                          f"{run['psi_ms']:.2f}, φ {run['phi_ms']:.2f}), {run['states_per_s']:10.1f} ψ states/s",
                          flush=True)
        return runs
    for cfg in cfgs:
        for net in args.nets:
            for m in args.points:
                for b in args.batches:
                    try:
                        run = time_one(cfg, net, m, b, args.repeats, args.chunk)
                    except Exception as e:  # an out-of-memory size should not lose the other results
                        print(f"{cfg.name} {net} M={m} B={b}: failed: {type(e).__name__}: {str(e)[:200]}", flush=True)
                        continue
                    runs.append(run)
                    save(args.out, [run], argv)
                    print(f"{cfg.name:6s} {net:10s} M={m:5d} B={b:5d} tiling {run['sa_tiling']}  "
                          f"{run['states_per_s']:12.1f} states/s  "
                          f"{run['ms_per_batch']:10.2f} ms/batch (sampling {run['sampling_ms_per_batch']:8.2f})  "
                          f"{run['flops_per_state'] / 1e6:9.1f} MFLOP/state",
                          flush=True)
    return runs


if __name__ == "__main__":
    main()
