"""Resumable generation of ψ or φ training data into shards (see `shards` for the file format).

Scene i of a run is `samples.scene_for_index(seed, i)` and shard s holds scenes [s * shard_size, (s + 1) *
shard_size), every random choice seeded from (seed, scene index): a shard's content does not depend on which
shards were made before it, on the number of workers, or on interruptions. Re-running the same command skips
the shards the manifest lists (and whose files exist) and makes the rest, so a resumed run equals an
uninterrupted one, sample for sample.
"""

from __future__ import annotations

import collections
import json
import multiprocessing
import os
import time
from typing import Any, Callable, Iterable, Iterator

import numpy as np
from tqdm.auto import tqdm

from data_gen import GENERATOR_VERSION, samples, shards
from data_gen.samples import SceneConfig

BACKENDS = ("cpu", "mjx")
DEFAULT_SHARD_SIZE = 16
DEFAULT_MJX_SCENES = 256
"""Scenes per MJX call: 256 scenes of 84 rollouts fill several 4096-world batches of the common structures."""


def scene_record(kind: str, seed: int, index: int, cfg: SceneConfig, neighbourhood: Any = None) -> dict[str, Any]:
    """Clouds and sample arrays of one scene (CPU backend; ψ approaches in neighbourhood worlds with a
    `neighbourhood.Neighbourhood`). Top-level so worker processes can run it."""
    scene = samples.scene_for_index(seed, index, cfg)
    s = samples.scene_seed(seed, index)
    if kind == "prehensile":
        cloud, arrays = samples.prehensile_scene(scene, cfg, s, neighbourhood=neighbourhood)
        clouds = [cloud]
        arrays["cloud"] = np.zeros(len(arrays["target"]), np.int32)
    else:
        clouds, arrays = samples.priority_episode(scene, cfg, s)
    return {"index": index, "scenario": scene.scenario, "scene_seed": scene.seed, "num_objects": scene.num_objects,
            "clouds": clouds, "arrays": arrays}


def _scene_record_star(args: tuple) -> dict[str, Any]:
    return scene_record(*args)


def _host_worker() -> None:
    """Worker processes do host work (clouds, CPU rollouts): keep them off the accelerator, which the parent
    may be using (each process would otherwise claim most of its memory)."""
    import jax

    jax.config.update("jax_platforms", "cpu")


def _scene_inputs_star(args: tuple) -> dict[str, Any]:
    from data_gen import mjx_backend

    return mjx_backend.scene_inputs(*args)


def assemble_shard(kind: str, shard_index: int, records: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Concatenate scene records into shard arrays, offsetting cloud indices."""
    clouds, parts, meta = [], [], {"cloud_scenario": [], "cloud_scene_seed": [], "cloud_scene_index": [],
                                   "cloud_num_objects": []}
    for rec in records:
        offset = len(clouds)
        clouds += rec["clouds"]
        for _ in rec["clouds"]:
            meta["cloud_scenario"].append(rec["scenario"])
            meta["cloud_scene_seed"].append(rec["scene_seed"])
            meta["cloud_scene_index"].append(rec["index"])
            meta["cloud_num_objects"].append(rec["num_objects"])
        arr = dict(rec["arrays"])
        b = len(arr["target"])
        arr["cloud"] = arr["cloud"] + offset
        if "next_cloud" in arr:
            arr["next_cloud"] = arr["next_cloud"] + offset
        arr["scenario"] = np.full(b, rec["scenario"], np.int8)
        arr["scene_seed"] = np.full(b, rec["scene_seed"], np.int64)
        parts.append(arr)
    out: dict[str, np.ndarray] = {
        "version": np.array(GENERATOR_VERSION), "kind": np.array(kind), "shard": np.array(shard_index),
        "cloud_xyz": np.stack([c.xyz for c in clouds]), "cloud_obj": np.stack([c.obj for c in clouds]),
        "cloud_valid": np.stack([c.valid for c in clouds]),
    }
    out.update({k: np.asarray(v, np.int64 if k == "cloud_scene_seed" else np.int32) for k, v in meta.items()})
    for key in parts[0]:
        out[key] = np.concatenate([p[key] for p in parts])
    return out


def _shard_indices(shard: int, shard_size: int, num_scenes: int) -> list[int]:
    return list(range(shard * shard_size, min((shard + 1) * shard_size, num_scenes)))


def _shard_batches(todo: list[int], shard_size: int, num_scenes: int, backend: str, mjx_scenes: int,
                   max_shards: int | None) -> Iterable[list[int]]:
    """The shards to make, in order, grouped into lists: one shard each for the cpu backend, whole shards of
    about `mjx_scenes` scenes for mjx; at most max_shards shards in all."""
    todo = todo if max_shards is None else todo[:max_shards]
    per_call = max(1, mjx_scenes // shard_size) if backend == "mjx" else 1
    for start in range(0, len(todo), per_call):
        yield todo[start:start + per_call]


def _ahead(pool: Any, fn: Callable, arg_batches: Iterable[list], depth: int = 2) -> Iterator[list]:
    """fn over each batch of arguments, batch by batch in order; with a pool, the next `depth` batches are
    computed in the background (bounded, so the workers never run far ahead of the consumer)."""
    if pool is None:
        yield from ([fn(a) for a in args] for args in arg_batches)
        return
    queue: collections.deque = collections.deque()
    for args in arg_batches:
        queue.append(pool.map_async(fn, args, chunksize=1))
        if len(queue) > depth:
            yield queue.popleft().get()
    while queue:
        yield queue.popleft().get()


class RunStats:
    """Where an MJX run's time went, written beside its manifest as `generate_stats.json` (one file a process:
    `generate_stats.part-P-of-N.json` when several share the folder). Not part of the data: a resumed run
    writes its own. Seconds from the start of `generate`: `first_batch_seconds` (the first MJX call's records
    ready, compiling included), `seconds` (the last shard written); the MjxRollouts' counters (compiling,
    device-busy seconds, world-steps stepped and those the rollouts asked for, CPU fallbacks) and per call:
    scenes, rollouts, its seconds, when it ended and the counters then."""

    def __init__(self, sim: Any) -> None:
        self.sim, self.t0, self.calls = sim, time.perf_counter(), []

    def call(self, scenes: int, rollouts: int, seconds: float) -> None:
        sim = self.sim
        self.calls.append({"scenes": scenes, "rollouts": rollouts, "seconds": seconds,
                           "end": time.perf_counter() - self.t0, "device_seconds": sim.device_seconds,
                           "compile_seconds": sim.compile_seconds, "world_steps": sim.world_steps,
                           "trajectory_steps": sim.trajectory_steps})

    def summary(self, shards_written: int) -> dict[str, Any]:
        sim = self.sim
        return {"seconds": time.perf_counter() - self.t0, "shards_written": shards_written,
                "first_batch_seconds": self.calls[0]["end"] if self.calls else None,
                "rollouts": sum(c["rollouts"] for c in self.calls), "scenes": sum(c["scenes"] for c in self.calls),
                "compile_seconds": sim.compile_seconds, "device_seconds": sim.device_seconds,
                "world_steps": sim.world_steps, "trajectory_steps": sim.trajectory_steps,
                "useful_world_step_fraction": sim.trajectory_steps / max(sim.world_steps, 1),
                "cpu_fallbacks": sim.cpu_fallbacks, "batch_size": sim.batch_size, "impl": sim.impl,
                "compact": sim.compact, "calls": self.calls}

    def write(self, out: str, process: tuple[int, int], shards_written: int) -> None:
        name = "generate_stats.json" if process[1] == 1 else f"generate_stats.part-{process[0]}-of-{process[1]}.json"
        shards.atomic_write_bytes(os.path.join(out, name),
                                  lambda f: f.write(json.dumps(self.summary(shards_written), indent=1).encode()))


def _mjx_pipeline(batches: Iterable[list[int]], inputs: Iterator[list], sim: Any, seed: int, cfg: SceneConfig,
                  shard_size: int, num_scenes: int, stats: RunStats) -> Iterator[tuple[list[int], dict]]:
    """(shards, records by scene index) of each batch of shards, in order: each batch's rollouts one MJX call
    (`mjx_backend.scene_records`) in a background thread that starts the next call as soon as one ends, while
    the caller writes the last call's shards."""
    from concurrent.futures import ThreadPoolExecutor

    from data_gen import mjx_backend

    def run(batch: list[int]) -> dict:
        indices = [i for s in batch for i in _shard_indices(s, shard_size, num_scenes)]
        ready = next(inputs)
        t = time.perf_counter()
        records = {r["index"]: r for r in mjx_backend.scene_records(sim, seed, indices, cfg, inputs=ready)}
        rollouts = sum(len(r["arrays"]["target"]) for r in records.values())
        stats.call(len(indices), rollouts, time.perf_counter() - t)
        tqdm.write(f"mjx call: {len(indices)} scenes, {rollouts} rollouts in {time.perf_counter() - t:.1f} s; "
                   f"compiling so far {sim.compile_seconds:.1f} s, cpu fallbacks {sim.cpu_fallbacks}")
        return records

    with ThreadPoolExecutor(1) as thread:
        queue: collections.deque = collections.deque()
        for batch in batches:
            queue.append((batch, thread.submit(run, batch)))
            if len(queue) > 1:
                done, future = queue.popleft()
                yield done, future.result()
        while queue:
            done, future = queue.popleft()
            yield done, future.result()


def _run_config(kind: str, num_scenes: int, seed: int, shard_size: int, backend: str,
                cfg: SceneConfig) -> dict[str, Any]:
    return {"version": GENERATOR_VERSION, "kind": kind, "scenes": num_scenes, "seed": seed,
            "shard_size": shard_size, "backend": backend, "config": cfg.to_dict()}


def run_backend(backend: str, mjx_options: dict[str, Any] | None, neighbourhood: Any = None) -> str:
    """The backend as a run's manifest names it: 'mjx[iterations=8]' when MJX steps with other than the
    default `StepOptions`, 'cpu[neighbourhood(default)]' or 'mjx[neighbourhood(default)]' when approaches
    are stepped in neighbourhood worlds (`data_gen.neighbourhood`; for MJX also from mjx_options), joined by
    ';': their labels may differ, so a resume cannot mix them. MJX's Warp implementation is 'mjx[warp]' (its
    round objects are cylinder primitives, not prisms)."""
    from data_gen.mjx_structure import StepOptions

    hood = neighbourhood if neighbourhood is not None or backend != "mjx" else (mjx_options or {}).get("neighbourhood")
    step = (mjx_options or {}).get("options", StepOptions()) if backend == "mjx" else StepOptions()
    warp = backend == "mjx" and (mjx_options or {}).get("impl") == "warp"
    parts = (["warp"] if warp else []) + ([] if step == StepOptions() else [step.describe()]) + \
        ([] if hood is None else [f"neighbourhood({hood.describe()})"])
    return f"{backend}[{';'.join(parts)}]" if parts else backend


def check_arguments(kind: str, num_scenes: int, shard_size: int, backend: str, workers: int) -> None:
    if kind not in shards.KINDS:
        raise ValueError(f"unknown kind {kind!r}: expected one of {shards.KINDS}")
    if num_scenes <= 0:
        raise ValueError(f"the number of scenes must be positive, got {num_scenes}")
    if shard_size <= 0:
        raise ValueError(f"shard size must be positive, got {shard_size}")
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}: expected one of {BACKENDS}")
    if backend == "mjx" and kind == "priority":
        raise ValueError("priority (φ) episodes are sequential: they run on the cpu backend only")
    if workers <= 0:
        raise ValueError(f"workers must be positive, got {workers}")


def generate(kind: str, num_scenes: int, out: str, backend: str = "cpu", seed: int = 0,
             shard_size: int = DEFAULT_SHARD_SIZE, workers: int = 1, cfg: SceneConfig | None = None,
             progress: bool = True, max_shards: int | None = None,
             after_shard: Callable[[int], None] | None = None, mjx_options: dict[str, Any] | None = None,
             mjx_scenes: int = DEFAULT_MJX_SCENES, process: tuple[int, int] = (0, 1),
             neighbourhood: Any = None) -> dict[str, Any]:
    """Generate (or resume generating) `num_scenes` scenes of `kind` samples into folder `out`.

    max_shards: stop after writing this many new shards (a deliberate interruption; re-run to continue).
    after_shard: called with each shard index once it and the manifest are written (tests use it to
    interrupt). mjx_options: keyword arguments of `mjx_backend.MjxRollouts` for backend "mjx"; mjx_scenes: scenes
    (whole shards, at least one) whose rollouts go into one MJX call, batched by structure. process: (p, n),
    this process's share of a run that n processes (hosts) write into one shared folder: the shards whose index
    is p modulo n, listed in its own manifest part (see `shards`); the samples do not depend on n.
    neighbourhood: a `neighbourhood.Neighbourhood` to step ψ approaches in neighbourhood worlds, on either
    backend (part of the run's identity).
    Returns the manifest (of the whole run, as far as it is written). Raises ValueError for bad arguments or
    when `out` holds a run of another config.
    """
    cfg = cfg or SceneConfig()
    if mjx_scenes <= 0:
        raise ValueError(f"mjx_scenes must be positive, got {mjx_scenes}")
    check_arguments(kind, num_scenes, shard_size, backend, workers)
    if neighbourhood is not None and kind != "prehensile":
        raise ValueError("neighbourhood worlds are for ψ (prehensile) approach rollouts; φ episodes step full worlds")
    if backend == "mjx":  # 'auto' resolved here, so that the manifest names what runs
        from data_gen.mjx_warp import resolve_impl

        mjx_options = {**(mjx_options or {}), "impl": resolve_impl((mjx_options or {}).get("impl", "jax"))}
    if neighbourhood is not None and backend == "mjx":
        mjx_options = {**(mjx_options or {}), "neighbourhood": neighbourhood}
    if backend == "mjx":  # MJX steps the run's gripper
        mjx_options = {**(mjx_options or {}), "hand": cfg.gripper}
    rank, ranks = process
    if not 0 <= rank < ranks:
        raise ValueError(f"process must be (p, n) with 0 <= p < n, got {process}")
    os.makedirs(out, exist_ok=True)
    shards.remove_stale_temporaries(out, process)
    run = _run_config(kind, num_scenes, seed, shard_size, run_backend(backend, mjx_options, neighbourhood), cfg)
    manifest = shards.read_manifest(out)
    if manifest is None:
        manifest = dict(run, shards=[], counts={}, label_stats={})
    else:
        old = {k: manifest.get(k) for k in run}
        if old != run:
            diff = {k: (old[k], run[k]) for k in run if old[k] != run[k]}
            raise ValueError(f"{out} holds a run with another configuration {diff} (existing, requested): "
                             "use a new output folder")
    done = {s["index"] for s in manifest["shards"] if os.path.exists(os.path.join(out, s["file"]))}
    # What this process lists: its share of the written shards (all of them when alone; parts merge on read).
    manifest = dict(run, shards=[s for s in manifest["shards"] if s["index"] in done and s["index"] % ranks == rank],
                    counts={}, label_stats={})
    num_shards = -(-num_scenes // shard_size)
    todo = [s for s in range(num_shards) if s not in done and s % ranks == rank]
    scenes_done = sum(s["scenes"] for s in manifest["shards"])
    share = sum(len(_shard_indices(s, shard_size, num_scenes)) for s in range(rank, num_shards, ranks))
    bar = tqdm(total=share, initial=scenes_done, unit="world", disable=not progress,
               desc=f"generate {kind}")
    pool = multiprocessing.get_context("spawn").Pool(workers, initializer=_host_worker) if workers > 1 else None
    mjx_sim, mjx_inputs, cpu_records, stats = None, None, None, None
    t0, made_samples, written = time.perf_counter(), 0, 0
    try:
        batches = _shard_batches(todo, shard_size, num_scenes, backend, mjx_scenes, max_shards)
        if backend == "mjx":
            from data_gen import mjx_backend

            mjx_sim = mjx_backend.MjxRollouts(**(mjx_options or {}))
            # Scene sampling, clouds and every world the rollouts need (`MjxRollouts.prepare_scene`) are made a
            # batch or two ahead in the workers; the MJX calls run in one background thread, so that the device
            # steps batch n + 1 while this thread writes the shards of batch n.
            host = mjx_sim.host_settings() if pool is not None else None
            mjx_inputs = _ahead(pool, _scene_inputs_star, (
                [(seed, i, cfg, host) for s in b for i in _shard_indices(s, shard_size, num_scenes)]
                for b in _shard_batches(todo, shard_size, num_scenes, backend, mjx_scenes, max_shards)))
            stats = RunStats(mjx_sim)
            batches = _mjx_pipeline(batches, mjx_inputs, mjx_sim, seed, cfg, shard_size, num_scenes, stats)
        for batch in batches:
            if backend == "mjx":
                batch, by_index = batch
                bar.update(sum(len(_shard_indices(s, shard_size, num_scenes)) for s in batch))
            for s in batch:
                indices = _shard_indices(s, shard_size, num_scenes)
                if backend == "mjx":
                    records = [by_index[i] for i in indices]
                else:
                    if cpu_records is None:
                        # Scenes of the next shards queue behind the current one, so that no worker idles at a
                        # shard's end; shards are still written whole and in order.
                        depth = max(2, -(-2 * workers // shard_size))
                        cpu_records = _ahead(pool, _scene_record_star, (
                            [(kind, seed, i, cfg, neighbourhood) for i in _shard_indices(s, shard_size, num_scenes)]
                            for b in _shard_batches(todo, shard_size, num_scenes, backend, mjx_scenes, max_shards)
                            for s in b), depth=depth)
                    records = next(cpu_records)
                    made_samples += sum(len(rec["arrays"]["target"]) for rec in records)
                    bar.update(len(records))
                    bar.set_postfix(samples_per_s=f"{made_samples / (time.perf_counter() - t0):.1f}")
                arrays = assemble_shard(kind, s, records)
                name = shards.shard_name(s)
                shards.write_shard(os.path.join(out, name), arrays)
                entry = {"index": s, "file": name, "scenes": len(indices), "samples": int(len(arrays["target"])),
                         "clouds": int(len(arrays["cloud_xyz"])), "first_scene": indices[0],
                         "label_stats": shards.label_stats(arrays, kind)}
                manifest["shards"].append(entry)
                shards.write_manifest(out, shards.summarize(manifest), process)
                written += 1
                if after_shard is not None:
                    after_shard(s)
    finally:
        bar.close()
        if pool is not None:
            pool.terminate()
        if stats is not None:
            stats.write(out, process, written)
    if ranks == 1:
        return shards.summarize(manifest)
    shards.write_manifest(out, shards.summarize(manifest), process)
    whole = shards.read_manifest(out)
    if whole is not None and whole["counts"]["complete"]:
        shards.write_manifest(out, whole)  # the last process to finish writes the run's one manifest
    return whole
