"""Shard files and the manifest of a generation run.

A shard is one `.npz` holding the samples of `shard_size` consecutive scenes (the last shard may hold fewer):
each scene's clouds once, and samples that reference them by index. Files are written atomically (a temporary
file in the same folder, then `os.replace`), so a reader never sees a partial shard and an interrupted run
leaves at most a stray `*.tmp` file, which the next run removes.

Shard arrays (C clouds, B samples, M points, S slots):
  version [] str, kind [] str, shard [] int: what wrote it;
  cloud_xyz [C, M, 3] float16 (m, front-view frame), cloud_obj [C, M] int8 (-1 background), cloud_valid [C, M];
  cloud_scenario [C], cloud_scene_seed [C] (sampler seed), cloud_scene_index [C], cloud_num_objects [C] int32;
  kind "prehensile": cloud [B] int32, scenario [B], scene_seed [B], target [B], viewpoint [B], labels [B, S],
                     displacement [B, S], tilt [B, S], held [B], hit_shelf [B] (see samples.prehensile_records);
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


def write_manifest(folder: str, manifest: Mapping[str, Any]) -> None:
    atomic_write_bytes(os.path.join(folder, MANIFEST),
                       lambda f: f.write(json.dumps(manifest, indent=1, sort_keys=True).encode()))


def read_manifest(folder: str) -> dict[str, Any] | None:
    path = os.path.join(folder, MANIFEST)
    if not os.path.exists(path):
        return None
    with open(path) as f:
        try:
            return json.load(f)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path} is not a valid manifest: {e}") from e


def remove_stale_temporaries(folder: str) -> list[str]:
    """Delete temporary files an interrupted run left behind; returns their paths."""
    stale = glob.glob(os.path.join(folder, "*.tmp"))
    for p in stale:
        os.remove(p)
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
