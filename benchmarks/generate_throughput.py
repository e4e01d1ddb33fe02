"""`gp3 generate` end to end, as users run it: MJX (Warp by default) against CPU MuJoCo on all cores of one host.

  python benchmarks/generate_throughput.py --mjx-scenes-total 2400 --mjx-batch 16384 --mjx-scenes 800 \
      --cpu-scenes 400 --out benchmarks/results/generate_throughput.json
  python benchmarks/generate_throughput.py --impl jax --mjx-scenes-total 4 --mjx-batch 64 --mjx-scenes 2 \
      --warm-scenes 2 --cpu-scenes 4 --shard-size 2 --pairs-per-scene 4 --num-points 64 --out /tmp/gt.json  # CPU check

Each run is the `gp3 generate --kind prehensile` command in a fresh process, into a fresh folder, timed from its
start to its complete manifest; the same seed, so that the CPU run's scenes are the first scenes of the MJX run.
Three runs, in this order:

1. `mjx-first`: a short MJX run (`--warm-scenes`, another seed) on a machine whose caches may be empty: its
   start-up is what a user's first run pays (XLA programs and Warp kernels, both kept in the folder of
   `gp3jax.runtime.compile_cache`).
2. `mjx`: the timed MJX run, which finds the caches warm: samples an hour from start to manifest, and the steady
   state after its first call (`generate_stats.json`, written by `gp3 generate`): rollouts an hour, device-busy
   fraction (device seconds over wall seconds), host fraction, compile seconds, useful world-step fraction
   (world-steps the rollouts asked for over world-steps stepped).
3. `cpu`: CPU MuJoCo on `--workers` processes (default: every core).

The file holds one row per run and, at the top level, `mjx_over_cpu` (steady state and end to end).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmarks.results_io import write_json  # noqa: E402
from gp3jax.runtime import provenance  # noqa: E402


def run_generate(out: str, scenes: int, backend: str, args: argparse.Namespace, seed: int, workers: int,
                 extra: list[str]) -> dict:
    """One `gp3 generate` process: its wall seconds, the manifest's counts and, for MJX, its generate_stats."""
    cmd = [sys.executable, "-m", "gp3jax.cli", "generate", "--kind", "prehensile", "--scenes", str(scenes),
           "--out", out, "--backend", backend, "--seed", str(seed), "--shard-size", str(args.shard_size),
           "--workers", str(workers), "--num-points", str(args.num_points), "--gripper", args.gripper,
           "--pairs-per-scene", str(args.pairs_per_scene)] + extra
    print("$", " ".join(cmd[1:]), flush=True)
    t0 = time.perf_counter()
    if args.logs:  # the command's own output as it goes, so that a run cut short still says how far it got
        os.makedirs(args.logs, exist_ok=True)
        log = os.path.join(args.logs, os.path.basename(out) + ".log")
        with open(log, "w") as f:
            proc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, text=True)
        tail = open(log).read()[-4000:]
    else:
        proc = subprocess.run(cmd, capture_output=True, text=True)
        tail = proc.stderr[-4000:]
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"gp3 generate failed ({proc.returncode}):\n{tail}")
    manifest = json.load(open(os.path.join(out, "manifest.json")))
    samples = int(manifest["counts"]["samples"])
    row = {"backend": backend, "scenes": scenes, "samples": samples, "wall_seconds": wall,
           "samples_per_hour": samples / wall * 3600, "complete": bool(manifest["counts"]["complete"]),
           "command": "gp3 " + " ".join(cmd[3:]), "workers": workers}
    stats_path = os.path.join(out, "generate_stats.json")
    if os.path.exists(stats_path):
        row.update(steady_state(json.load(open(stats_path)), wall))
    print(json.dumps({k: v for k, v in row.items() if k != "calls"}), flush=True)
    return row


def steady_state(stats: dict, wall: float) -> dict:
    """What a run's generate_stats say: start-up (process start to the first call's records), and the rate,
    device-busy and host fractions after the first call."""
    calls = stats["calls"]
    start_up = wall - stats["seconds"] + (stats["first_batch_seconds"] or 0.0)  # interpreter start included
    out = {"start_up_seconds": start_up, "compile_seconds": stats["compile_seconds"],
           "device_seconds": stats["device_seconds"], "world_steps": stats["world_steps"],
           "useful_world_step_fraction": stats["useful_world_step_fraction"], "cpu_fallbacks": stats["cpu_fallbacks"],
           "mjx_batch": stats["batch_size"], "impl": stats["impl"], "compact": stats["compact"], "calls": calls,
           "rollouts": stats["rollouts"]}
    if len(calls) > 1:
        t_first, t_end = calls[0]["end"], calls[-1]["end"]
        later = sum(c["rollouts"] for c in calls[1:])
        device_later = calls[-1]["device_seconds"] - calls[0]["device_seconds"]
        out.update(steady_rollouts_per_hour=later / (t_end - t_first) * 3600,
                   steady_device_busy_fraction=device_later / (t_end - t_first),
                   steady_host_fraction=1.0 - device_later / (t_end - t_first),
                   steady_world_steps_per_device_second=(calls[-1]["world_steps"] - calls[0]["world_steps"])
                   / max(device_later, 1e-9))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--impl", default="warp", choices=("warp", "jax"), help="MJX implementation")
    p.add_argument("--mjx-scenes-total", type=int, default=2400, help="scenes of the timed MJX run")
    p.add_argument("--warm-scenes", type=int, default=400, help="scenes of the first (start-up) MJX run; 0: none")
    p.add_argument("--cpu-scenes", type=int, default=400, help="scenes of the CPU run; 0: none")
    p.add_argument("--mjx-batch", type=int, default=16384)
    p.add_argument("--mjx-scenes", type=int, default=800, help="scenes a MJX call (gp3 generate --mjx-scenes)")
    p.add_argument("--mjx-extra", default="", help="more gp3 generate options for the MJX runs, e.g. --no-mjx-compact")
    p.add_argument("--workers", type=int, default=os.cpu_count(), help="CPU run processes (default: every core)")
    p.add_argument("--shard-size", type=int, default=50)
    p.add_argument("--pairs-per-scene", type=int, default=0)
    p.add_argument("--num-points", type=int, default=2048)
    p.add_argument("--gripper", default="box", choices=("box", "robotiq"))
    p.add_argument("--logs", default=None, help="write each run's output to a file in this folder as it goes")
    p.add_argument("--keep", default=None, help="keep the runs' folders under this folder")
    p.add_argument("--runs", nargs="+", default=["mjx-first", "mjx", "cpu"], choices=("mjx-first", "mjx", "cpu"),
                   help="which runs to make; rows of the others already in --out are kept (the same host's runs "
                        "can be made by several invocations)")
    p.add_argument("--out", default="benchmarks/results/generate_throughput.json")
    args = p.parse_args(argv)
    info = provenance.stamp([sys.executable] + sys.argv)
    base = args.keep or tempfile.mkdtemp(prefix="gp3_generate_")
    mjx_workers = max(1, args.workers - 1)  # one core for the process that drives the device
    mjx_opts = ["--mjx-impl", args.impl, "--mjx-batch", str(args.mjx_batch), "--mjx-scenes", str(args.mjx_scenes)]
    mjx_opts += args.mjx_extra.split()
    doc = dict(info, runs=[])
    rows = []
    if os.path.exists(args.out):  # rows of runs not made now stay
        rows = [r for r in json.load(open(args.out)).get("runs", []) if r.get("run") not in args.runs]

    def save() -> None:  # after every run, so that a benchmark cut short keeps what it measured
        doc["runs"] = rows
        by = {r["run"]: r for r in rows}
        if "mjx" in by and "cpu" in by:
            doc["mjx_over_cpu"] = {"end_to_end": by["mjx"]["samples_per_hour"] / by["cpu"]["samples_per_hour"]}
            if "steady_rollouts_per_hour" in by["mjx"]:
                doc["mjx_over_cpu"]["steady_state"] = (by["mjx"]["steady_rollouts_per_hour"]
                                                       / by["cpu"]["samples_per_hour"])
        write_json(args.out, doc)

    try:
        plan = [("mjx-first", args.warm_scenes, "mjx", 1), ("mjx", args.mjx_scenes_total, "mjx", 0),
                ("cpu", args.cpu_scenes, "cpu", 0)]
        for name, scenes, backend, seed in plan:
            if scenes <= 0 or name not in args.runs:
                continue
            folder = os.path.join(base, name)
            shutil.rmtree(folder, ignore_errors=True)
            workers = mjx_workers if backend == "mjx" else args.workers
            row = run_generate(folder, scenes, backend, args, seed, workers, mjx_opts if backend == "mjx" else [])
            row.update(run=name, device=info["device"] if backend == "mjx" else
                       f"cpu:{provenance.host()}, {workers} processes")
            rows = [r for r in rows if r.get("run") != name] + [row]
            save()
    finally:
        if args.keep is None:
            shutil.rmtree(base, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
