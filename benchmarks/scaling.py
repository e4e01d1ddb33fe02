"""Scaling over the GPUs of one host: batched planning (scenes per second) and MJX data generation (labelled
rollouts per second) on 1, 2, 4 and 8 devices.

    python benchmarks/scaling.py                                     # both, every power of two up to the devices
    XLA_FLAGS=--xla_force_host_platform_device_count=4 python benchmarks/scaling.py --per-device 4 --config small \
        --gen-per-device 4          # a CPU smoke test with fake devices (efficiency there says nothing about GPUs)

Both grow the batch with the devices (weak scaling). Planning: `--per-device` scenes each, planned by
`Planner.plan_batch(..., devices=n)`'s shard_map over the scene axis (no communication); network work is the real
ψ/φ of `--config` with random weights and oracle-shaped decisions, as in plan_latency.py. Generation:
`--gen-per-device` approach rollouts each, one batch of `MjxRollouts(devices=n)` timed after a compiling call on
other scenes (`datagen_throughput.bench_mjx`). Efficiency is throughput(n) / (n throughput(1)). Writes
benchmarks/results/scaling.json (runs: part, gpus, batch, throughput, efficiency).
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import time

import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from results_io import write_json  # noqa: E402

import leaf_eval  # noqa: E402
import plan_latency  # noqa: E402
import scene_inputs  # noqa: E402

from gp3jax.nets import get_config, prehensile, priority  # noqa: E402
from gp3jax.planning import planner  # noqa: E402
from gp3jax.planning.config import SearchConfig  # noqa: E402
from gp3jax.planning.search import search  # noqa: E402
from gp3jax.runtime.provenance import device_name  # noqa: E402

DEFAULT_OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "scaling.json")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="paper")
    ap.add_argument("--per-device", type=int, default=256, help="scenes per device")
    ap.add_argument("--points", type=int, default=1024)
    ap.add_argument("--simulations", type=int, default=32)
    ap.add_argument("--max-states", type=int, default=4096, help="ψ states in flight per device")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--parts", nargs="+", choices=("plan", "generate"), default=["plan", "generate"])
    ap.add_argument("--gen-per-device", type=int, default=1024, help="MJX rollouts per device (a multiple of 4)")
    ap.add_argument("--out", default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    if args.gen_per_device < 4 or args.gen_per_device % 4:
        ap.error("--gen-per-device must be a positive multiple of 4")
    local = jax.local_devices()
    counts = [n for n in (1, 2, 4, 8, 16) if n <= len(local)]
    runs = []
    if "plan" in args.parts:
        runs += scale_planning(args, local, counts)
    if "generate" in args.parts:
        runs += scale_generation(args, counts)
    doc = leaf_eval.merge_runs(args.out, runs, " ".join(["python"] + sys.argv),
                               key=("part", "device", "gpus", "config", "per_device"))
    write_json(args.out, doc)
    print(f"wrote {len(runs)} runs to {args.out}; {time.strftime('%H:%M:%S')}")


def scale_generation(args: argparse.Namespace, counts: list[int]) -> list[dict]:
    """Labelled MJX rollouts per second on n devices, `--gen-per-device` each."""
    from datagen_throughput import bench_mjx, sample_scenes

    per_scene = 84
    need = -(-max(counts) * args.gen_per_device // per_scene)
    scene_list = sample_scenes(2 * need, workers=min(os.cpu_count() or 1, 8))
    runs, base = [], None
    for n in counts:
        b = n * args.gen_per_device
        r = bench_mjx(b, "jax", scene_list[:need], scene_list[need:], devices=n if n > 1 else None)
        throughput = b / r["seconds"]
        base = base or throughput
        run = dict(part="generate", device=device_name(), gpus=n, config="mjx", batch=b,
                   per_device=args.gen_per_device, seconds=round(r["seconds"], 3), throughput=round(throughput, 3),
                   unit="rollouts/s", rollouts_per_hour=round(r["rollouts_per_hour"]),
                   first_call_seconds=round(r["first_call_seconds"], 1), efficiency=round(throughput / (n * base), 4))
        runs.append(run)
        print(run, flush=True)
    return runs


def scale_planning(args: argparse.Namespace, local: list, counts: list[int]) -> list[dict]:
    """Scenes per second of batched planning on n devices, `--per-device` scenes each."""
    cfg = SearchConfig(num_simulations=args.simulations)
    net_cfg = get_config(args.config)
    params = {"psi": prehensile.init(jax.random.key(0), net_cfg), "phi": priority.init(jax.random.key(1), net_cfg)}
    inputs = scene_inputs.make_inputs(8, args.points)
    chunk = max(1, args.max_states // args.per_device)
    ev = plan_latency.bench_evaluator(args.config, "reuse", chunk if chunk < 12 * 12 * 7 else None)
    runs, base = [], None
    for n in counts:
        b = n * args.per_device
        batch = jax.tree.map(lambda *x: jnp.stack(x), *[inputs[i % len(inputs)] for i in range(b)])
        keys = jax.random.split(jax.random.key(0), b)
        devices = tuple(local[:n])
        fn = (planner._sharded_search(ev, cfg, devices) if n > 1
              else jax.jit(functools.partial(search.search_batch, ev, cfg)))
        sec = plan_latency.timed(lambda: fn(params, batch, keys), args.repeats)
        throughput = b / sec
        base = base or throughput
        run = dict(part="plan", device=device_name(), gpus=n, config=args.config, batch=b, per_device=args.per_device,
                   seconds=round(sec, 4), throughput=round(throughput, 3), unit="scenes/s",
                   efficiency=round(throughput / (n * base), 4))
        runs.append(run)
        print(run, flush=True)
    return runs


if __name__ == "__main__":
    main()
