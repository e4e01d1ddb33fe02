"""Labelled approach rollouts per hour: MJX (a batch sweep) against CPU MuJoCo on all cores of the same machine.

  python benchmarks/datagen_throughput.py                       # MJX sweep 256..8192 and CPU on every core
  python benchmarks/datagen_throughput.py --no-mjx --cpu-scenes 2 --out /tmp/datagen.json   # quick CPU check

A CPU rollout is `CpuRollouts.run` (main rollout, plus the solo rollout when the approach collided), spread over
processes by scene. An MJX batch is B rollouts of (j, k) pairs of one 12-object scene, cycled, stepped at once
(compilation excluded: each batch size runs once to compile, then is timed); solo rollouts are counted as the
CPU backend needs them, at the measured solo fraction. Writes benchmarks/results/datagen.json (DESIGN.md).
"""

from __future__ import annotations

import argparse
import datetime
import json
import multiprocessing
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from data_gen.rollout import CpuRollouts  # noqa: E402
from gp3jax import scenes  # noqa: E402


def _cpu_scene(seed: int) -> tuple[int, int]:
    """All (j, k) rollouts of one scene: (rollouts, solo rollouts)."""
    sim = CpuRollouts(scenes.sample(1 + seed % 2, seed))
    results = sim.run_all()
    solo = sum(bool((r.touched_gripper & (np.arange(len(r.labels)) != r.target)).any()) for r in results)
    return len(results), solo


def bench_cpu(num_scenes: int, workers: int) -> dict:
    t0 = time.perf_counter()
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        out = pool.map(_cpu_scene, range(num_scenes))
    dt = time.perf_counter() - t0
    rollouts = sum(o[0] for o in out)
    return {"backend": "cpu", "batch": workers, "workers": workers, "scenes": num_scenes, "rollouts": rollouts,
            "solo_fraction": sum(o[1] for o in out) / max(rollouts, 1), "seconds": dt,
            "rollouts_per_hour": rollouts / dt * 3600}


def bench_mjx(batch: int, impl: str, solo_fraction: float) -> dict:
    import jax
    from mujoco import mjx

    from data_gen import mjx_backend

    scene = scenes.sample(2, 0)
    rm = mjx_backend.build_mjx_rollout_model(scene)
    cpu = CpuRollouts(scene, rm=rm)
    sim = mjx_backend.MjxRollouts(impl=impl, batch_size=batch)
    m = mjx.put_model(rm.model, impl=impl)
    d0 = mjx.make_data(m, impl=impl)
    pairs = [(j, k, False) for j in range(scene.num_objects) for k in range(len(cpu.angles))]
    jobs = [pairs[i % len(pairs)] for i in range(batch)]
    t0 = time.perf_counter()
    sim._run_jobs(cpu, m, d0, jobs)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    sim._run_jobs(cpu, m, d0, jobs)
    dt = time.perf_counter() - t0
    # A labelled rollout costs 1 + solo_fraction simulated rollouts.
    return {"backend": "mjx", "impl": impl, "batch": batch, "seconds": dt, "compile_seconds": compile_s,
            "simulated_rollouts_per_hour": batch / dt * 3600,
            "rollouts_per_hour": batch / dt * 3600 / (1 + solo_fraction), "jax_device": str(jax.devices()[0])}


def device_name() -> str:
    try:
        import jax

        d = jax.devices()[0]
        if d.platform != "cpu":
            return f"{d.device_kind} ({d.platform})"
    except Exception:  # noqa: BLE001 - jax missing or broken: report the CPU
        pass
    return f"{platform.processor() or platform.machine()} x{os.cpu_count()} (cpu)"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batches", type=int, nargs="+", default=[256, 1024, 4096, 8192])
    p.add_argument("--cpu-scenes", type=int, default=0, help="scenes for the CPU run (default 2 per core)")
    p.add_argument("--workers", type=int, default=os.cpu_count())
    p.add_argument("--impl", choices=("jax", "warp"), default="jax")
    p.add_argument("--no-mjx", action="store_true", help="CPU only (a quick check on machines without a GPU)")
    p.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                                 "datagen.json"))
    args = p.parse_args(argv)
    import mujoco

    versions = {"python": platform.python_version(), "mujoco": mujoco.__version__, "numpy": np.__version__}
    try:
        import jax

        versions["jax"] = jax.__version__
    except ImportError:
        pass
    device = device_name()
    runs = []
    cpu = bench_cpu(args.cpu_scenes or 2 * args.workers, args.workers)
    cpu["device"] = f"{platform.processor() or platform.machine()} x{args.workers} (cpu)"
    runs.append(cpu)
    print(json.dumps(cpu))
    if not args.no_mjx:
        for b in args.batches:
            r = bench_mjx(b, args.impl, cpu["solo_fraction"])
            r["device"] = device
            runs.append(r)
            print(json.dumps(r))
    best_mjx = max((r["rollouts_per_hour"] for r in runs if r["backend"] == "mjx"), default=None)
    result = {"device": device, "versions": versions, "command": " ".join([sys.executable] + sys.argv),
              "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), "runs": runs,
              "mjx_over_cpu": None if best_mjx is None else best_mjx / cpu["rollouts_per_hour"]}
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
