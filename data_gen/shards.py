"""Shard files and the manifest of a generation run.

A shard is one `.npz` holding the samples of `shard_size` consecutive scenes (the last shard may hold fewer):
each scene's clouds once, and samples that reference them by index. Files are written atomically (a temporary
file in the same folder, then `os.replace`), so a reader never sees a partial shard and an interrupted run
leaves at most a stray `*.tmp` file, which the next run removes.

Several processes (hosts) may write one run into one shared folder: process p of n makes the shards whose index
is p modulo n and lists them in its own manifest part, `manifest.part-PPP-of-NNN.json`; `read_manifest` merges
`manifest.json` and every part into the run's one manifest, and the process that finds the run complete writes
that merged manifest as `manifest.json`.

Shard arrays (C clouds, B samples, M points, S slots):
  version [] str, kind [] str, shard [] int: what wrote it;
  cloud_xyz [C, M, 3] float16 (m, front-view frame), cloud_obj [C, M] int8 (-1 background), cloud_valid [C, M];
  cloud_scenario [C], cloud_scene_seed [C] (sampler seed), cloud_scene_index [C], cloud_num_objects [C] int32;
  kind "prehensile": cloud [B] int32, scenario [B], scene_seed [B], target [B], viewpoint [B], labels [B, S],
                     displacement [B, S], tilt [B, S], held [B], hit_shelf [B], and (shards written since it was
                     added) oracle [B, S], the geometric oracle's answers (see samples.prehensile_records);
  kind "priority":   cloud [B], next_cloud [B], scenario [B], scene_seed [B], removed [B, S], next_removed [B, S],
                     target [B], chosen [B], reward [B], done [B], viewpoint [B] (see samples.priority_episode).
"""

from __future__ import annotations

import glob
import json
import os
import tempfile
from typing import Any, Mapping

import numpy as np

from data_gen import GENERATOR_VERSION

MANIFEST = "manifest.json"
RUN_KEYS = ("version", "kind", "scenes", "seed", "shard_size", "backend", "config")
"""What a manifest says about its run; the rest (shards, counts, label_stats) follows from the shards."""
KINDS = ("prehensile", "priority")


def shard_name(index: int) -> str:
    return f"shard_{index:05d}.npz"


def atomic_write_bytes(path: str, write) -> None:
    """Call write(file) on a temporary file beside `path`, fsync it, then rename it onto `path`."""
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=os.path.basename(path) + ".", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def write_shard(path: str, arrays: Mapping[str, np.ndarray]) -> None:
    """Write a shard atomically (module docstring)."""
    atomic_write_bytes(path, lambda f: np.savez_compressed(f, **arrays))


def part_name(process: int, count: int) -> str:
    """The manifest part of process `process` of `count`."""
    return f"manifest.part-{process:03d}-of-{count:03d}.json"


def summarize(manifest: dict[str, Any]) -> dict[str, Any]:
    """Set a manifest's counts and label_stats from its run keys and shard entries (sorted by index)."""
    manifest["shards"] = sorted(manifest["shards"], key=lambda e: e["index"])
    total = -(-int(manifest["scenes"]) // int(manifest["shard_size"]))
    manifest["counts"] = {"shards": len(manifest["shards"]), "shards_total": total,
                          "scenes": sum(e["scenes"] for e in manifest["shards"]),
                          "samples": sum(e["samples"] for e in manifest["shards"]),
                          "complete": len(manifest["shards"]) == total}
    manifest["label_stats"] = merge_stats([e["label_stats"] for e in manifest["shards"]])
    return manifest


def write_manifest(folder: str, manifest: Mapping[str, Any], part: tuple[int, int] | None = None) -> None:
    """Write the manifest (or, with part = (process, count), that process's manifest part) atomically."""
    name = MANIFEST if part is None or part[1] == 1 else part_name(*part)
    atomic_write_bytes(os.path.join(folder, name),
                       lambda f: f.write(json.dumps(manifest, indent=1, sort_keys=True).encode()))


def _load_json(path: str) -> dict[str, Any]:
    with open(path) as f:
        try:
            return json.load(f)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path} is not a valid manifest: {e}") from e


def read_manifest(folder: str) -> dict[str, Any] | None:
    """The run's manifest: `manifest.json` merged with every manifest part (None when there is neither).
    Raises ValueError naming the file when one is unreadable or describes another run."""
    paths = [os.path.join(folder, MANIFEST)] if os.path.exists(os.path.join(folder, MANIFEST)) else []
    paths += sorted(glob.glob(os.path.join(folder, "manifest.part-*-of-*.json")))
    if not paths:
        return None
    manifests = [_load_json(p) for p in paths]
    if len(manifests) == 1:
        return manifests[0]
    run = {k: manifests[0].get(k) for k in RUN_KEYS}
    by_index: dict[int, dict[str, Any]] = {}
    for path, m in zip(paths, manifests):
        if {k: m.get(k) for k in RUN_KEYS} != run:
            raise ValueError(f"{path} describes another run than {paths[0]}: these files do not belong together")
        for entry in m.get("shards", []):
            by_index.setdefault(int(entry["index"]), entry)
    return summarize(dict(run, shards=list(by_index.values())))


def remove_stale_temporaries(folder: str, part: tuple[int, int] = (0, 1)) -> list[str]:
    """Delete temporary files an interrupted run left behind; returns their paths. With part = (process,
    count), only that process's own (its shards' and its manifest part's): other processes may be writing."""
    process, count = part
    stale = []
    for p in glob.glob(os.path.join(folder, "*.tmp")):
        name = os.path.basename(p)
        if count > 1:
            if name.startswith("shard_"):
                if int(name[len("shard_"):len("shard_") + 5]) % count != process:
                    continue
            elif not name.startswith(part_name(process, count)):
                continue
        os.remove(p)
        stale.append(p)
    return stale


def load_shard(path: str, kind: str | None = None) -> dict[str, np.ndarray]:
    """All arrays of a shard. Raises ValueError naming the file when it was written by another generator
    version, is of another kind, or cannot be read."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise ValueError(f"cannot read shard {path}: {e}") from e
    version = str(arrays.get("version", "<none>"))
    if version != GENERATOR_VERSION:
        raise ValueError(f"shard {path} was written by generator version {version!r}, but this reader is "
                         f"{GENERATOR_VERSION!r}: regenerate the data")
    if kind is not None and str(arrays["kind"]) != kind:
        raise ValueError(f"shard {path} holds {str(arrays['kind'])!r} samples, not {kind!r}")
    return arrays


def label_stats(arrays: Mapping[str, np.ndarray], kind: str) -> dict[str, Any]:
    """Counts for the manifest: per scenario and per viewpoint, labels (or transitions) and positives."""
    stats: dict[str, Any] = {"per_scenario": {}, "per_viewpoint": {}}
    if kind == "prehensile":
        labels = arrays["labels"]
        is_target = np.arange(labels.shape[1])[None] == arrays["target"][:, None].astype(np.int64)
        groups = {"per_scenario": arrays["scenario"], "per_viewpoint": arrays["viewpoint"]}
        for name, key in groups.items():
            for v in np.unique(key):
                sel = labels[key == v]
                tgt = is_target[key == v]
                stats[name][str(int(v))] = {
                    "samples": int(len(sel)),
                    "labels": int((sel >= 0).sum()),
                    "positives": int((sel == 1).sum()),
                    "target_positives": int((sel[tgt] == 1).sum()),
                }
    else:
        groups = {"per_scenario": arrays["scenario"], "per_viewpoint": arrays["viewpoint"]}
        for name, key in groups.items():
            for v in np.unique(key):
                sel = key == v
                stats[name][str(int(v))] = {
                    "transitions": int(sel.sum()),
                    "positives": int((arrays["reward"][sel] > 0).sum()),
                    "done": int(arrays["done"][sel].sum()),
                }
    return stats


def merge_stats(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """Sum per-shard label statistics."""
    out: dict[str, Any] = {"per_scenario": {}, "per_viewpoint": {}}
    for part in parts:
        for group in out:
            for key, counts in part.get(group, {}).items():
                acc = out[group].setdefault(key, {})
                for name, value in counts.items():
                    acc[name] = acc.get(name, 0) + int(value)
    return out
