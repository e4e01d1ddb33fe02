"""Stream shards into fixed-size, shuffled numpy training batches.

Every batch has exactly `batch_size` samples (a remainder smaller than a batch is carried into the next epoch's
first batch, so nothing is dropped over a long run). Each sample comes with its node's cloud gathered from the
shard (xyz float32 metres in the front-view frame, obj int32 slots with -1 background, valid bool); priority
samples also carry the next node's cloud. Training states (`gp3jax.perception.states`) are built from these by the
trainer.
"""

from __future__ import annotations

import glob
import os
from typing import Iterator

import numpy as np

from data_gen import shards

LABELS = ("sim", "sim-and-oracle")
"""ψ targets: the simulator's labels, or those that the geometric oracle agrees with too (an approach counts as
prehensile only where both say so: the oracle's corridor keeps a margin that grazing contacts in the simulator do
not)."""

CLOUD_FIELDS = ("cloud_xyz", "cloud_obj", "cloud_valid")
SAMPLE_FIELDS = {
    "prehensile": ("target", "viewpoint", "labels", "displacement", "tilt", "held", "hit_shelf", "scenario",
                   "scene_seed"),
    "priority": ("target", "chosen", "reward", "done", "removed", "next_removed", "viewpoint", "scenario",
                 "scene_seed"),
}


def shard_paths(folder: str) -> list[str]:
    """The shard files of a folder in index order (the manifest's, where there is one)."""
    manifest = shards.read_manifest(folder)
    if manifest is not None:
        return [os.path.join(folder, s["file"]) for s in manifest["shards"]]
    return sorted(glob.glob(os.path.join(folder, "shard_*.npz")))


def shard_samples(arrays: dict[str, np.ndarray], kind: str) -> dict[str, np.ndarray]:
    """Per-sample arrays of one shard, clouds gathered: xyz [B, M, 3] float32, obj [B, M] int32, valid [B, M],
    (priority) next_xyz / next_obj / next_valid, then the SAMPLE_FIELDS of the kind."""
    idx = arrays["cloud"]
    out = {"xyz": arrays["cloud_xyz"][idx].astype(np.float32), "obj": arrays["cloud_obj"][idx].astype(np.int32),
           "valid": arrays["cloud_valid"][idx]}
    if kind == "priority":
        nxt = arrays["next_cloud"]
        out.update(next_xyz=arrays["cloud_xyz"][nxt].astype(np.float32),
                   next_obj=arrays["cloud_obj"][nxt].astype(np.int32), next_valid=arrays["cloud_valid"][nxt])
    for k in SAMPLE_FIELDS[kind]:
        out[k] = arrays[k]
    return out


class ShardReader:
    """Iterate fixed-size training batches (dicts of numpy arrays, leading axis batch_size) over the shards of
    `folder` (or an explicit list of paths), shuffled with `seed`: shard order and samples within a window of
    `shuffle_shards` shards are permuted anew each epoch.

    labels (ψ): "sim" or "sim-and-oracle" (`LABELS`); the oracle's answers are computed once per shard.

    Raises ValueError (naming the file) for a shard of another generator version or kind, and when there are
    no shards or fewer samples than one batch."""

    def __init__(self, source: str | list[str], kind: str, batch_size: int, seed: int = 0,
                 shuffle: bool = True, shuffle_shards: int = 4, labels: str = "sim") -> None:
        if kind not in shards.KINDS:
            raise ValueError(f"unknown kind {kind!r}: expected one of {shards.KINDS}")
        if labels not in LABELS:
            raise ValueError(f"unknown labels {labels!r}: expected one of {LABELS}")
        if labels != "sim" and kind != "prehensile":
            raise ValueError(f"labels {labels!r} are for prehensile data, not {kind}")
        if batch_size <= 0:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        self.paths = shard_paths(source) if isinstance(source, str) else list(source)
        if not self.paths:
            raise ValueError(f"no shards found in {source}")
        self.kind, self.batch_size, self.shuffle, self.labels = kind, batch_size, shuffle, labels
        self._oracle: dict[str, np.ndarray] = {}
        self.window = max(int(shuffle_shards), 1)
        self.rng = np.random.default_rng(seed)
        self._carry: dict[str, np.ndarray] | None = None
        self.num_samples = 0
        for p in self.paths:  # check versions up front: fail before training starts, not hours into it
            arrays = shards.load_shard(p, kind)
            self.num_samples += len(arrays["target"])
        if self.num_samples < batch_size:
            raise ValueError(f"{self.num_samples} samples in {len(self.paths)} shards, fewer than one batch "
                             f"of {batch_size}")

    def epoch(self) -> Iterator[dict[str, np.ndarray]]:
        """One pass over all shards; the last partial batch is held back and completes the next epoch's first."""
        order = self.rng.permutation(len(self.paths)) if self.shuffle else np.arange(len(self.paths))
        for start in range(0, len(order), self.window):
            parts = [self._samples(self.paths[i]) for i in order[start:start + self.window]]
            pool = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
            if self._carry is not None:
                pool = {k: np.concatenate([self._carry[k], pool[k]]) for k in pool}
                self._carry = None
            n = len(pool["target"])
            perm = self.rng.permutation(n) if self.shuffle else np.arange(n)
            full = n // self.batch_size * self.batch_size
            for b in range(0, full, self.batch_size):
                sel = perm[b:b + self.batch_size]
                yield {k: v[sel] for k, v in pool.items()}
            if full < n:
                self._carry = {k: v[perm[full:]] for k, v in pool.items()}

    def _samples(self, path: str) -> dict[str, np.ndarray]:
        arrays = shards.load_shard(path, self.kind)
        out = shard_samples(arrays, self.kind)
        if self.labels == "sim-and-oracle":
            from data_gen.samples import oracle_labels

            if path not in self._oracle:
                self._oracle[path] = oracle_labels(arrays)
            sim = out["labels"]
            out["labels"] = np.where(sim < 0, sim, sim & self._oracle[path]).astype(np.int8)
        return out

    def __iter__(self) -> Iterator[dict[str, np.ndarray]]:
        """Batches forever, epoch after epoch."""
        while True:
            yield from self.epoch()
