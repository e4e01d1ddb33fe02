"""Labelled approach rollouts per hour: MJX (a batch sweep) against CPU MuJoCo on all cores of the same machine.

  python benchmarks/datagen_throughput.py --batches 2048 8192 --max-seconds 420   # MJX sweep, CPU on every core
  python benchmarks/datagen_throughput.py --no-mjx --cpu-scenes 2 --out /tmp/datagen.json   # quick CPU check

A CPU rollout is `CpuRollouts.run` (main rollout, plus the solo rollout when the approach collided), spread over
processes by scene, on scenes of the MJX rows' mix. An MJX row is one `MjxRollouts.run_batch` call of B rollouts
from B / 84 different 12-object scenes (`--mix`: of one structure, STRUCTURE_KINDS by default, or the three
scenarios mixed, over several structures, each stepped in its own chunks), timed end to end: host preparation,
stepping, the solo rollouts it needs, labels. A first call on other scenes compiles (its time and the compile time
are printed and recorded); --max-seconds skips batch sizes that would not finish in time. With --neighbourhood, MJX
steps each approach in a world of the objects it can reach (`data_gen.neighbourhood`); its rollouts spread over
several structures, so give it calls of several batches (--jobs-per-call):

  python benchmarks/datagen_throughput.py --batches 1024 --neighbourhood off bin=4 --prepare-workers 15
  python benchmarks/datagen_throughput.py --batches 16 --jobs-per-call 64 --mix boxes --neighbourhood default

MJX's Warp implementation on the three scenarios mixed (round objects as cylinder primitives), with the sensing
of a sample (ray-cast depth, then Cloud, on one host process) timed beside it (`--sensing-scenes`):

  python benchmarks/datagen_throughput.py --impl warp --mix scenarios --batches 1024 4096 16384 --workers 16

Rows: the CPU row, a sensing row and one per MJX batch (rollouts_per_hour, compile_seconds, overflow_fraction:
rollouts re-run on CPU MuJoCo per labelled rollout, the structures met, sensing_share); mjx_over_cpu at the top.
Writes benchmarks/results/datagen.json (format: docs/results_format.md).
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

from data_gen.mjx_structure import StepOptions  # noqa: E402
from data_gen.neighbourhood import Neighbourhood  # noqa: E402
from data_gen.rollout import CpuRollouts  # noqa: E402
from gp3jax.execution import gripper_2f85  # noqa: E402
from gp3jax.runtime import provenance  # noqa: E402
from gp3jax.world import scenes  # noqa: E402


def _cpu_scene(seed: int, mix: str | None = None) -> tuple[int, int]:
    """All (j, k) rollouts of one scene (of `mix`, or of scenario 1 or 2 by seed): (rollouts, solo rollouts)."""
    sim = CpuRollouts(scenes.sample(1 + seed % 2, seed) if mix is None else _structured_scene(seed, mix))
    results = sim.run_all()
    solo = sum(bool((r.touched_gripper & (np.arange(len(r.labels)) != r.target)).any()) for r in results)
    return len(results), solo


def bench_cpu(num_scenes: int, workers: int, mix: str | None = None) -> dict:
    """CPU MuJoCo rollouts (`gp3 generate --backend cpu`'s: round objects as prisms) of num_scenes scenes of
    `mix` (None: scenario 1 or 2 by seed) on `workers` processes."""
    t0 = time.perf_counter()
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        out = pool.starmap(_cpu_scene, [(seed, mix) for seed in range(num_scenes)])
    dt = time.perf_counter() - t0
    rollouts = sum(o[0] for o in out)
    return {"backend": "cpu", "mix": mix, "batch": workers, "workers": workers, "scenes": num_scenes,
            "rollouts": rollouts,
            "solo_fraction": sum(o[1] for o in out) / max(rollouts, 1), "seconds": dt,
            "rollouts_per_hour": rollouts / dt * 3600}


STRUCTURE_KINDS = ["rect"] * 4 + ["square"] * 4 + ["cylinder"] * 4
"""The 12-object mix of the MJX rows: every scene differs in layout, sizes and target, all share one structure."""
MIXES = {"table1": STRUCTURE_KINDS, "boxes": ["rect"] * 6 + ["square"] * 6, "scenarios": None}
"""Object mixes of the MJX rows (`--mix`): 12 objects of these kinds in scenario-2 layouts, or (None) the three
scenarios mixed, scenario 1 + seed % 3 with its own random kinds, whose scenes fall into several structures
(`mjx_structure.structure_key`). Boxes alone compile several times faster (no prism meshes), for CPU
comparisons."""


def _structured_scene(seed: int, mix: str = "table1", gripper: str = "box"):
    """The benchmarks' scene of `seed`: scenarios 1, 2, 3 in turn (or the mix's kinds), sampled retrievable by
    `gripper`'s footprint ("box" or "robotiq", as `gp3 generate --gripper` samples them)."""
    spec = gripper_2f85.gripper_spec(gripper)
    if MIXES[mix] is None:
        return scenes.sample(1 + seed % 3, seed, gripper=spec)
    return scenes.sample(2, seed, kinds=MIXES[mix], gripper=spec)


def _observe(scene) -> None:
    from data_gen import samples

    samples.observe_cloud(scene, np.ones(scene.num_objects, bool), samples.SceneConfig(), scene.seed)


def bench_sensing(scene_list: list) -> dict:
    """The sensing of a generated sample, in this process: ray-cast depth from the paper's viewpoints, then the
    stored Cloud (`samples.observe_cloud`, as `gp3 generate` makes it for each scene on the host), timed over
    `scene_list` after one untimed scene (compilation). seconds_per_scene, and seconds_per_rollout when every
    (j, k) pair of a scene is a sample, sharing its cloud."""
    _observe(scene_list[0])
    t0 = time.perf_counter()
    for scene in scene_list[1:]:
        _observe(scene)
    per_scene = (time.perf_counter() - t0) / max(len(scene_list) - 1, 1)
    rollouts = np.mean([7 * s.num_objects for s in scene_list[1:]])
    return {"scenes": len(scene_list) - 1, "seconds_per_scene": per_scene,
            "seconds_per_rollout": per_scene / rollouts}


def structures(scene_list: list, impl: str) -> dict:
    """How many scenes of `scene_list` fall into each structure of `MjxRollouts(impl)`'s full worlds."""
    from data_gen import mjx_backend, mjx_structure as ms

    out: dict = {}
    for scene in scene_list:
        world, _ = ms.padded_scene(ms.canonical_scene(scene)[0])
        key = str(ms.structure_key(world, mjx_backend.ROUND_GEOM[impl]))
        out[key] = out.get(key, 0) + 1
    return out


def sample_scenes(count: int, workers: int, first_seed: int = 1000, mix: str = "table1") -> list:
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        return pool.starmap(_structured_scene, [(s, mix) for s in range(first_seed, first_seed + count)])


def _jobs(scene_list: list, batch: int) -> list:
    """`batch` (scene, j, k) rollouts taken scene after scene (all 84 pairs of each)."""
    jobs = [(s, j, k) for s in scene_list for j in range(s.num_objects) for k in range(7)]
    if len(jobs) < batch:
        raise ValueError(f"{len(scene_list)} scenes give {len(jobs)} rollouts, fewer than a batch of {batch}")
    return jobs[:batch]


def _prepare_star(args: tuple):
    from data_gen import mjx_backend

    return mjx_backend.prepare_scene_with(*args)


def _prepared(sim, jobs: list, pool) -> dict | None:
    """Every world of the jobs' scenes made in the pool's processes (`MjxRollouts.prepare_scene`), or None."""
    if pool is None:
        return None
    by_scene: dict[int, tuple] = {}
    for s, j, k in jobs:
        by_scene.setdefault(id(s), (s, []))[1].append((j, k))
    made = pool.map(_prepare_star, [(sim.host_settings(), s, pairs) for s, pairs in by_scene.values()])
    return dict(zip(by_scene, made))


def bench_mjx(batch: int, impl: str, warm_scenes: list, timed_scenes: list, devices: int | None = None,
              options: str = "default", neighbourhood: str = "off", jobs_per_call: int = 0,
              prepare_workers: int = 0) -> dict:
    """One call of rollouts of many scenes: a first call compiles (warm_scenes), a second on other scenes is
    timed end to end (host preparation, stepping, solo rollouts, labels). devices: shard the worlds over this
    many local devices (`MjxRollouts(devices=...)`), None for one; options: `StepOptions.parse` text;
    neighbourhood: 'off' or `Neighbourhood.parse` text; jobs_per_call: rollouts a call (0: one batch). A
    neighbourhood splits a call's rollouts over several structures, so it wants calls of several batches; a
    structure the first call did not meet compiles inside the timed one (`timed_compile_seconds`).
    prepare_workers: make the worlds in this many processes first, inside the timed window (`gp3 generate`
    makes them there too, ahead of the device, so this bounds its host share from above); 0: in this process."""
    import jax

    from data_gen import mjx_backend
    from data_gen.neighbourhood import Neighbourhood

    hood = None if neighbourhood == "off" else Neighbourhood.parse(neighbourhood)
    sim = mjx_backend.MjxRollouts(impl=impl, batch_size=batch, devices=devices,
                                  options=mjx_backend.StepOptions.parse(options), neighbourhood=hood)
    count = jobs_per_call or batch
    pool = None
    if prepare_workers:
        from data_gen.generate import _host_worker

        pool = multiprocessing.get_context("spawn").Pool(prepare_workers, initializer=_host_worker)
    t0 = time.perf_counter()
    warm = _jobs(warm_scenes, count)
    sim.run_batch(warm, prepared=_prepared(sim, warm, pool))
    first_s, compile_s = time.perf_counter() - t0, sim.compile_seconds
    print(f"mjx batch {batch}: first call {first_s:.1f} s, of which compiling and stepping {compile_s:.1f} s",
          flush=True)
    jobs = _jobs(timed_scenes, count)
    counters = ("neighbourhood_rollouts", "escaped_rollouts", "bodies_stepped", "device_seconds", "world_steps",
                "trajectory_steps")
    before = [getattr(sim, c) for c in counters]
    fallbacks = sim.cpu_fallbacks
    t0 = time.perf_counter()
    results = sim.run_batch(jobs, prepared=_prepared(sim, jobs, pool))
    dt = time.perf_counter() - t0
    if pool is not None:
        pool.close()
    timed_compile = sim.compile_seconds - compile_s
    solo = sum(bool((r.touched_gripper & (np.arange(len(r.labels)) != r.target)).any()) for r in results)
    local, escaped, bodies, device_s, world_steps, trajectory_steps = (
        getattr(sim, c) - b for c, b in zip(counters, before))
    return {"backend": "mjx", "impl": impl, "options": sim.options.describe(),
            "neighbourhood": "off" if hood is None else hood.describe(), "batch": batch, "rollouts": count,
            "prepare_workers": prepare_workers,
            "scenes": len({id(s) for s, _, _ in jobs}), "seconds": dt, "first_call_seconds": first_s,
            "compile_seconds": compile_s, "timed_compile_seconds": timed_compile,
            "solo_fraction": solo / count, "cpu_fallbacks": sim.cpu_fallbacks,
            "overflow_fraction": (sim.cpu_fallbacks - fallbacks) / count,
            "structures": structures(list({id(s): s for s, _, _ in jobs}.values()), sim.impl),
            "neighbourhood_fraction": local / count, "escaped_fraction": escaped / count,
            "bodies_per_rollout": bodies / count, "rollouts_per_hour": count / dt * 3600,
            "device_seconds": device_s, "host_seconds": dt - device_s - timed_compile,
            "world_steps": world_steps, "padding_efficiency": trajectory_steps / max(world_steps, 1),
            "world_steps_per_device_second": world_steps / max(device_s, 1e-9),
            "jax_device": str(jax.devices()[0])}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batches", type=int, nargs="+", default=[1024, 4096])
    p.add_argument("--max-seconds", type=float, default=0.0,
                   help="skip the remaining MJX batch sizes once this much time has passed (0: no limit)")
    p.add_argument("--cpu-scenes", type=int, default=0, help="scenes for the CPU run (default 2 per core)")
    p.add_argument("--workers", type=int, default=os.cpu_count())
    p.add_argument("--impl", choices=("jax", "warp"), default="jax", help="MJX implementation (warp: round "
                   "objects as cylinder primitives; needs warp-lang)")
    p.add_argument("--mjx-options", default="default",
                   help="MJX step options, e.g. iterations=8,tolerance=1e-6 (data_gen.mjx_structure.StepOptions)")
    p.add_argument("--neighbourhood", nargs="+", default=["off"],
                   help="one MJX row per setting and batch: 'off', or step each rollout in a world of the objects "
                        "it can reach, 'default' or data_gen.neighbourhood.Neighbourhood fields, e.g. bin=4 "
                        "(rows of one run share compiled structures)")
    p.add_argument("--prepare-workers", type=int, default=0,
                   help="make the MJX rows' worlds in this many processes (inside the timed call); 0: serially")
    p.add_argument("--mix", choices=sorted(MIXES), default="table1", help="the MJX rows' 12-object mix")
    p.add_argument("--jobs-per-call", type=int, default=0, help="rollouts per timed call (0: one batch)")
    p.add_argument("--sensing-scenes", type=int, default=4,
                   help="time the sensing (depth, then Cloud) of this many scenes of the mix in a host process, "
                        "beside the rollouts (0: skip)")
    p.add_argument("--no-mjx", action="store_true", help="CPU only (a quick check on machines without a GPU)")
    p.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                                 "datagen.json"))
    args = p.parse_args(argv)
    try:
        StepOptions.parse(args.mjx_options)
        for text in args.neighbourhood:
            if text != "off":
                Neighbourhood.parse(text)
    except ValueError as e:
        p.error(str(e))
    if args.jobs_per_call < 0 or args.sensing_scenes < 0:
        p.error("--jobs-per-call and --sensing-scenes must be >= 0")
    if args.impl == "warp" and not args.no_mjx:
        from data_gen.mjx_warp import resolve_impl

        try:
            resolve_impl("warp")
        except RuntimeError as e:
            p.error(str(e))
    info = provenance.stamp([sys.executable] + sys.argv)
    device = info["device"]
    runs = []
    start = time.perf_counter()
    cpu = bench_cpu(args.cpu_scenes or 2 * args.workers, args.workers, args.mix)
    cpu["device"] = f"cpu:{provenance.host()}, {args.workers} workers"
    runs.append(cpu)
    print(json.dumps(cpu), flush=True)
    sensing = None
    if args.sensing_scenes:
        from data_gen.generate import _host_worker

        with multiprocessing.get_context("spawn").Pool(1, initializer=_host_worker) as one:
            scene_list = one.starmap(_structured_scene, [(s, args.mix) for s in range(args.sensing_scenes + 1)])
            sensing = {"backend": "sensing", "mix": args.mix, **one.apply(bench_sensing, (scene_list,)),
                       "device": f"cpu:{provenance.host()}, one process"}
        runs.append(sensing)
        print(json.dumps(sensing), flush=True)

    def shares(seconds_per_rollout: float) -> dict:
        """The sensing of a row's rollout beside its rollout: its share of the two done one after the other,
        and the rollouts an hour that sensing on --workers host processes keeps up with."""
        if sensing is None:
            return {}
        s = sensing["seconds_per_rollout"]
        return {"sensing_share": s / (s + seconds_per_rollout),
                "host_sensing_rollouts_per_hour": args.workers / s * 3600}

    cpu.update(shares(3600 / cpu["rollouts_per_hour"] * args.workers))  # one rollout's time on one core

    def save() -> None:  # after every row, so that a run cut short keeps what it measured
        best = max((r["rollouts_per_hour"] for r in runs if r["backend"] == "mjx"), default=None)
        write_json(args.out, {**info, "runs": runs,
                              "mjx_over_cpu": None if best is None else best / cpu["rollouts_per_hour"]})

    save()
    if not args.no_mjx:
        per_set = -(-max(max(args.batches), args.jobs_per_call) // 84)
        pool = sample_scenes(2 * per_set, args.workers, mix=args.mix)
        print(f"sampled {len(pool)} scenes in {time.perf_counter() - start:.0f} s", flush=True)
        last = None  # (batch, its first call's seconds past its timed call's, its timed call's seconds)
        for b, hood in [(b, h) for b in sorted(args.batches) for h in args.neighbourhood]:
            elapsed = time.perf_counter() - start
            # The next batch's two calls: its compilation (about the last first call's excess over its timed
            # call) and twice the last timed call's stepping, scaled by the batch.
            guess = 0.0 if last is None else 1.2 * (last[1] + 2 * last[2] * max(b / last[0], 1.0))
            if args.max_seconds and elapsed + guess > args.max_seconds:
                print(f"skipping batch {b}: {elapsed:.0f} s used, about {guess:.0f} s more needed, "
                      f"--max-seconds {args.max_seconds:.0f}", flush=True)
                continue
            n = -(-max(b, args.jobs_per_call) // 84)
            r = bench_mjx(b, args.impl, pool[:n], pool[per_set:per_set + n], options=args.mjx_options,
                          neighbourhood=hood, jobs_per_call=args.jobs_per_call,
                          prepare_workers=args.prepare_workers)
            r["device"], r["mix"] = device, args.mix
            r.update(shares(3600 / r["rollouts_per_hour"]))
            runs.append(r)
            last = (b, max(r["first_call_seconds"] - r["seconds"], 0.0), r["seconds"])
            print(json.dumps(r), flush=True)
            save()
    return 0


if __name__ == "__main__":
    sys.exit(main())
