"""Latency and throughput of the planner as users call it: `Planner.pretrained()`, its default `PlannerConfig`, on
observed clouds of real scenes, through `plan` and `plan_batch` as README.md shows.

    python benchmarks/planner_throughput.py                                    # one GPU: batch 1, 16, 64, 256, 1024
    python benchmarks/planner_throughput.py --batches 1 4 --scenes 6           # 2 CPU cores

Scenes are `scenes.sample` of scenarios 1, 2, 3 in turn (seeds from `--seed`; for the 2F-85, sampled for its
footprint, as `plan_check.py` does), each observed from the seven viewpoints (`sensing.observe`) and merged into
`PlannerConfig.cloud_samples` samplings of 1,024 points (`pointcloud.cloud_from_observation`, as the closed loop
and `gp3 plan` build them). A batch of B plans the first B scenes, each once, as long as `--scenes` holds B
(`distinct_scenes` in a row says how many it held). `--grippers box robotiq` plans with the shipped weights of
each (`gp3jax/weights`, `gp3jax/weights/robotiq`).

Batch 1 plans the first `--latency-scenes` scenes one at a time with `plan`, after one plan to compile, and gives
the 50th and 99th percentiles of their times. A batch of B > 1 is one `plan_batch` call to compile, then
`--repeats` timed calls (the median). Times are wall clock around the call, which returns plain Python plans;
the process's CPU time beside them (`process_cpu_*`, all its threads) tells a machine shared with other work apart.
Compile seconds are JAX's own (tracing, lowering and XLA compiling, `jax.monitoring`) during a row's first call,
for the bucket its batch runs as (`planner.batch_bucket`) and for the buckets its fallback searches run as
(`searches`). The FLOP share counts the dense-layer FLOPs of ψ on every sampling of every scene and of φ in each
scene's last search (`leaf_eval.flops_per_state`; φ in the searches before it is not counted, nor the padding)
against a matmul measured in the same run (`plan_latency.matmul_tflops`). Peak memory is the device's
`memory_stats()["peak_bytes_in_use"]` since the process began, where the backend reports it (not on CPU).
`plan_digest` hashes every plan of a row (objects, views, target view, found), to compare two runs.

Rows are merged into `--out` per (device, gripper, batch, kernels, dtype): a CPU row and a GPU row live side by
side. The file is saved after every row, so a run cut short, or stopped by `--max-seconds`, keeps what it measured.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import sys
import time
from typing import Any, Sequence

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from results_io import write_json  # noqa: E402

import jax  # noqa: E402

from leaf_eval import add_kernel_args, flops_per_state, merge_runs, sa_tiling_label, use_kernel_args  # noqa: E402
from plan_latency import matmul_tflops  # noqa: E402

from gp3jax.execution.gripper_2f85 import gripper_spec  # noqa: E402
from gp3jax.nets import pointnet2  # noqa: E402
from gp3jax.perception import pointcloud, sensing  # noqa: E402
from gp3jax.planning import planner  # noqa: E402
from gp3jax.planning.config import ROBOTIQ_WEIGHTS_DIR, WEIGHTS_DIR, PlannerConfig  # noqa: E402
from gp3jax.runtime import compile_cache  # noqa: E402
from gp3jax.runtime.provenance import device_name  # noqa: E402
from gp3jax.types import Cloud  # noqa: E402
from gp3jax.world import scenes  # noqa: E402

DEFAULT_OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "planner_throughput.json")
WEIGHTS = {"box": WEIGHTS_DIR, "robotiq": ROBOTIQ_WEIGHTS_DIR}
SHOWN_WEIGHTS = {"box": "gp3jax/weights", "robotiq": "gp3jax/weights/robotiq"}
NUM_POINTS = 1024
RUN_KEY = ("device", "gripper", "batch", "fps", "sa", "compute_dtype", "sa_tiling")
COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration",
                  "/jax/core/compile/backend_compile_duration")


# -- scenes ------------------------------------------------------------------------------------------------------

def observed_scene(gripper: str, scenario: int, seed: int, samples: int) -> tuple[dict[str, np.ndarray], int]:
    """One scene's merged cloud (numpy fields [samples, M, ...]) and target slot, as the closed loop observes it."""
    spec = scenes.sample(scenario, seed, gripper=gripper_spec(gripper))
    cloud = pointcloud.cloud_from_observation(sensing.observe(spec), spec.shelf, num_points=NUM_POINTS,
                                              num_slots=PlannerConfig.num_slots, seed=seed, samples=samples)
    return {f: np.asarray(getattr(cloud, f)) for f in ("xyz", "obj", "valid")}, int(spec.target)


def _cpu_worker() -> None:
    """A scene worker runs MuJoCo and the cloud's merge on the CPU, leaving the accelerator to the planner."""
    jax.config.update("jax_platforms", "cpu")


def _observe_job(job: tuple[str, int, int, int]) -> tuple[dict[str, np.ndarray], int]:
    return observed_scene(*job)


def observe_scenes(gripper: str, count: int, first_seed: int, samples: int, workers: int
                   ) -> list[tuple[Cloud, int]]:
    """`count` scenes of scenarios 1, 2, 3 in turn, seeds first_seed, first_seed + 1, ...: (Cloud, target) each,
    observed in `workers` processes (0: in this one)."""
    jobs = [(gripper, 1 + n % 3, first_seed + n, samples) for n in range(count)]
    if workers > 0 and count > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(min(workers, count), mp_context=multiprocessing.get_context("spawn"),
                                 initializer=_cpu_worker) as pool:
            done = list(pool.map(_observe_job, jobs, chunksize=max(1, count // (4 * workers))))
    else:
        done = [observed_scene(*job) for job in jobs]
    # On the device, as `cloud_from_observation` gives a caller its clouds.
    return [(Cloud(**{f: jax.device_put(x) for f, x in fields.items()}), target) for fields, target in done]


# -- measuring ---------------------------------------------------------------------------------------------------

class CompileClock:
    """Seconds JAX spends tracing, lowering and compiling programs, summed from its monitoring events."""

    def __init__(self) -> None:
        self.seconds, self.events = 0.0, 0
        jax.monitoring.register_event_duration_secs_listener(self._record)

    def _record(self, event: str, duration: float, **_: Any) -> None:
        if event in COMPILE_EVENTS:
            self.seconds += duration
            self.events += event == COMPILE_EVENTS[-1]

    def read(self) -> tuple[float, int]:
        return self.seconds, self.events


def plan_digest(plans: Sequence[planner.PlanResult]) -> str:
    """Short hash of the plans' object sequences, viewpoints, target viewpoints and found flags, in order."""
    text = json.dumps([[p.objects, p.views, p.target_view, p.found] for p in plans])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def searches(gp3: planner.Planner, plans: Sequence[planner.PlanResult], samples: int) -> list[list[int]]:
    """[scenes, bucket] of each search a `plan_batch` of these plans ran: the first on every scene, each fallback
    on the scenes that the searches before it found no plan for."""
    ladder = gp3.config.ladder(samples)
    rung = [ladder.index((p.threshold, p.pessimism)) for p in plans]
    out = []
    for r in range(len(ladder)):
        n = sum(k >= r for k in rung)
        if n == 0:
            break
        out.append([n, 1 if n == 1 else planner.batch_bucket(n)])
    return out


def peak_memory() -> int | None:
    """Peak bytes in use on the first device since the process began, where the backend tells (None on CPU)."""
    stats = jax.local_devices()[0].memory_stats()
    return None if not stats else stats.get("peak_bytes_in_use")


def measure(gp3: planner.Planner, batch: int, items: list[tuple[Cloud, int]], repeats: int,
            latency_scenes: int, clock: CompileClock) -> dict[str, Any]:
    """One row: batch 1 (`plan`, one scene at a time) or batch > 1 (`plan_batch`)."""
    programs = gp3.compiled_programs()
    if batch == 1:
        timed_items = items[:latency_scenes]
        call = lambda: [gp3.plan(c, t) for c, t in timed_items[:1]]
    else:
        timed_items = [items[k % len(items)] for k in range(batch)]
        clouds, targets = [c for c, _ in timed_items], [t for _, t in timed_items]
        call = lambda: gp3.plan_batch(clouds, targets)
    c0, e0 = clock.read()
    t0 = time.perf_counter()
    call()  # compiles this batch's bucket and its fallback searches' buckets
    first = time.perf_counter() - t0
    c1, e1 = clock.read()
    times, cpu_times, plans = [], [], []
    if batch == 1:
        for _ in range(repeats):
            plans = []
            for c, t in timed_items:
                t0, p0 = time.perf_counter(), time.process_time()
                plans.append(gp3.plan(c, t))
                times.append(time.perf_counter() - t0)
                cpu_times.append(time.process_time() - p0)
    else:
        for _ in range(repeats):
            t0, p0 = time.perf_counter(), time.process_time()
            plans = call()
            times.append(time.perf_counter() - t0)
            cpu_times.append(time.process_time() - p0)
    c2, e2 = clock.read()
    ms = np.asarray(times) * 1e3
    samples = int(np.shape(timed_items[0][0].obj)[0])
    first_rung = gp3.config.ladder(samples)[0]
    psi_cfg, phi_cfg = gp3.evaluator.prehensile.score.keywords["cfg"], gp3.evaluator.priority.score.keywords["cfg"]
    readings = samples * len(gp3.psi_members)
    psi_states = readings * gp3.evaluator.prehensile.states
    phi_states = float(np.mean([p.stats["priority_states"] for p in plans]))
    flops = (psi_states * flops_per_state(psi_cfg, "prehensile", NUM_POINTS)
             + phi_states * flops_per_state(phi_cfg, "priority", NUM_POINTS))
    seconds_per_plan = float(np.median(ms)) / 1e3 if batch == 1 else statistics.median(times) / batch
    row: dict[str, Any] = dict(batch=batch, bucket=planner.batch_bucket(batch), distinct_scenes=len(
        {id(c) for c, _ in timed_items}), plans_timed=len(times) if batch == 1 else len(times) * batch)
    if batch == 1:
        row.update(latency_ms_p50=round(float(np.percentile(ms, 50)), 2),
                   latency_ms_p99=round(float(np.percentile(ms, 99)), 2),
                   latency_ms_mean=round(float(ms.mean()), 2), latency_ms_max=round(float(ms.max()), 2),
                   plans_per_s=round(1.0 / seconds_per_plan, 3),
                   process_cpu_ms_p50=round(float(np.percentile(cpu_times, 50)) * 1e3, 2))
    else:
        row.update(batch_seconds=round(statistics.median(times), 4),
                   plans_per_s=round(batch / statistics.median(times), 3),
                   process_cpu_seconds=round(statistics.median(cpu_times), 3))
    row.update(first_call_seconds=round(first, 3), compile_seconds=round(c1 - c0, 2), programs_compiled=e1 - e0,
               compile_seconds_after_first=round(c2 - c1, 3), programs_compiled_after_first=e2 - e1,
               planner_programs=gp3.compiled_programs() - programs,
               searches=searches(gp3, plans, samples) if batch > 1 else None,
               searches_per_plan=round(float(np.mean([len(searches(gp3, [p], samples)) for p in plans])), 3),
               fallback_fraction=round(float(np.mean([(p.threshold, p.pessimism) != first_rung for p in plans])), 4),
               found_fraction=round(float(np.mean([p.found for p in plans])), 4),
               psi_states_per_plan=psi_states, phi_states_per_plan=round(phi_states, 1),
               gflop_per_plan=round(flops / 1e9, 2), network_tflops=round(flops / seconds_per_plan / 1e12, 4),
               peak_memory_bytes=peak_memory(), plan_digest=plan_digest(plans))
    return row


def save(path: str, runs: list[dict[str, Any]], peak: float, dtype: str) -> None:
    doc = merge_runs(path, runs, " ".join(["python"] + sys.argv), key=RUN_KEY)
    name = device_name() if dtype == "float32" else f"{device_name()} {dtype}"
    doc["matmul_tflops"] = {**doc.get("matmul_tflops", {}), name: round(peak, 2)}
    write_json(path, doc)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", nargs="+", type=int, default=[1, 16, 64, 256, 1024])
    ap.add_argument("--scenes", type=int, default=0,
                    help="distinct scenes observed per gripper (0: the largest batch); a larger batch cycles them")
    ap.add_argument("--latency-scenes", type=int, default=64, help="scenes planned one at a time at batch 1")
    ap.add_argument("--grippers", nargs="+", default=["box", "robotiq"], choices=sorted(WEIGHTS),
                    help="whose shipped weights plan: the box gripper's, the 2F-85's")
    ap.add_argument("--repeats", type=int, default=2,
                    help="timed calls per batch (batch 1: passes over the latency scenes)")
    ap.add_argument("--seed", type=int, default=7000, help="seed of the first scene")
    ap.add_argument("--workers", type=int, default=None,
                    help="processes that observe the scenes (default: one per core where there are more than 4, "
                         "else 0: this one)")
    ap.add_argument("--compile-cache", default=None,
                    help="a folder for JAX's persistent compilation cache (`gp3jax.runtime.compile_cache.enable`); the "
                         "default compiles everything afresh, so that compile seconds are compile seconds")
    ap.add_argument("--max-seconds", type=float, default=1e9,
                    help="start no further row after this many seconds; rows measured are saved as they finish")
    ap.add_argument("--out", default=DEFAULT_OUT)
    add_kernel_args(ap)
    args = ap.parse_args(argv)
    if min(args.batches) < 1 or args.repeats < 1 or args.latency_scenes < 1 or args.scenes < 0:
        ap.error("batches, --repeats and --latency-scenes must be at least 1, --scenes at least 0")
    workers = args.workers if args.workers is not None else (os.cpu_count() if os.cpu_count() > 4 else 0)
    if args.compile_cache:
        compile_cache.enable(args.compile_cache)
    use_kernel_args(args)
    start = time.perf_counter()
    clock = CompileClock()
    peak = matmul_tflops(8192 if jax.devices()[0].platform == "gpu" else 2048, args.dtype)
    print(f"device {device_name()}: {args.dtype} matmul {peak:.2f} TFLOP/s", flush=True)
    count = args.scenes or max(args.batches)
    runs: list[dict[str, Any]] = []
    for gripper in args.grippers:
        if time.perf_counter() - start > args.max_seconds:
            print("time budget spent: skipping the rest", flush=True)
            break
        gp3 = planner.Planner.pretrained(weights=WEIGHTS[gripper], compute_dtype=args.dtype)
        t0 = time.perf_counter()
        items = observe_scenes(gripper, count, args.seed, gp3.config.cloud_samples, workers)
        observe_s = time.perf_counter() - t0
        print(f"{gripper}: {count} scenes observed in {observe_s:.1f} s", flush=True)
        for batch in args.batches:
            if time.perf_counter() - start > args.max_seconds:
                print("time budget spent: skipping the rest", flush=True)
                break
            row = measure(gp3, batch, items, args.repeats, args.latency_scenes, clock)
            network = row["network_tflops"]
            run = dict(device=device_name(), gripper=gripper, weights=SHOWN_WEIGHTS[gripper], **row,
                       matmul_tflops=round(peak, 3), fraction_of_matmul=round(network / peak, 4),
                       num_points=NUM_POINTS, samples=gp3.config.cloud_samples,
                       simulations=gp3.config.search.num_simulations, scenes_seconds=round(observe_s, 1),
                       first_seed=args.seed, fps=pointnet2.impl("fps"), sa=pointnet2.impl("sa"),
                       sa_tiling=sa_tiling_label(), compute_dtype=args.dtype,
                       compile_cache=jax.config.jax_compilation_cache_dir or None)
            runs.append(run)
            print(json.dumps(run), flush=True)
            save(args.out, [run], peak, args.dtype)
    print(f"wrote {len(runs)} runs to {args.out} in {time.perf_counter() - start:.0f} s", flush=True)


if __name__ == "__main__":
    main()
