"""Training runs of ψ and φ from generated shards: `gp3 train`.

Streams shards (`data_gen.reader`), turns each raw sample into network states, steps `gp3jax.training.steps`,
evaluates on held-out shards every `eval_every` steps, keeps the best weights (`nets.io` format) at `out`, and writes
beside it:

  out.metrics.jsonl   one JSON object per evaluation (train loss, held-out metrics, step, seconds)
  out.curve.png       the learning curve
  out.ckpt.npz        the last training state (params, optimiser state, step, best score): re-running the same
                      command resumes from it

States. A ψ sample is one approach rollout (scene cloud, object j, viewpoint k, labels[i] for every slot); each
training state is P_{j,i}^{X_{q_k}} for one slot i drawn among those with points in the cloud (i == j included),
labelled labels[i]. With context "pair" (the planner's default) the state keeps only j, i and the background, as
`scoring.evaluators.network_evaluator` does. A φ sample is one random-policy transition; its state is Q_{t,i}^X and the
next states are Q_{t,j}^{X_{i}} over the slots j present in the next cloud.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
import zipfile
from dataclasses import dataclass
from typing import Any, Iterator

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from data_gen import shards
from data_gen.reader import LABELS, ShardReader, shard_paths
from gp3jax.nets import get_config, io as nets_io, prehensile
from gp3jax.nets.pointnet2 import NetConfig
from gp3jax.perception import pointcloud, sensing, states
from gp3jax.training.metrics import binary_metrics
from gp3jax.training.steps import (TrainConfig, TrainState, create_train_state, prehensile_train_step,
                                   priority_train_step, td_error)
from gp3jax.types import Cloud, ShelfSpec

CONTEXTS = ("pair", "scene")
AUGMENTS = ("none", "mirror", "merge", "mirror+merge")
"""Training-time augmentations (`RunConfig.augment`), both exact (a state and its label stay true to the rollout):

* "mirror" reflects each training state, with probability 1/2, across the shelf's centre plane: a state's camera
  x is negated. That is the same state of the mirrored scene (`scenes.mirror`) from the mirrored viewpoint, with
  the same label, because the shelf, the scene distribution, the viewpoints and the gripper are all symmetric
  about that plane (tested, down to the simulator's own labels).
* "merge" (ψ) joins, in MERGE_FRACTION of the states whose other object i is not j, the object nearest to i into
  i: the state shows one larger, irregular object, and its label is labels[i] and labels[i'], since one rollout
  disturbed neither or not both. ψ thereby meets other objects larger than any single one it was trained on, as
  scenario 3's large object is."""
MERGE_FRACTION = 0.3


@dataclass(frozen=True)
class RunConfig:
    """net: "prehensile" or "priority"; config: network config name; steps / batch_size / eval_every /
    eval_batches: the schedule; holdout: fraction of shards held out for evaluation (at least one);
    num_slots: object capacity of the states; context: ψ state context; seed: data order and initialisation;
    time_limit: seconds of training after which the run evaluates, saves and stops early (None: no limit; a
    resumed run gets the limit afresh); init: a weights file of the same net and config to start from
    (fine-tuning): it is evaluated first, as step 0, and stays the kept best unless training beats it;
    labels (ψ): the targets, trained on and evaluated against: "sim" (the simulator's) or "sim-and-oracle"
    (prehensile only where the geometric oracle agrees, `data_gen.reader.LABELS`); augment: one of AUGMENTS,
    applied to training batches only (held-out scores stay on the states as generated)."""

    net: str = "prehensile"
    config: str = "small"
    steps: int = 2000
    batch_size: int = 64
    eval_every: int = 200
    eval_batches: int = 8
    holdout: float = 0.1
    num_slots: int = 16
    context: str = "pair"
    seed: int = 0
    learning_rate: float = 1e-3
    time_limit: float | None = None
    init: str | None = None
    labels: str = "sim"
    augment: str = "none"

    def __post_init__(self) -> None:
        if self.net not in ("prehensile", "priority"):
            raise ValueError(f"unknown net {self.net!r}: expected 'prehensile' or 'priority'")
        if self.context not in CONTEXTS:
            raise ValueError(f"unknown context {self.context!r}: expected one of {CONTEXTS}")
        if min(self.steps, self.batch_size, self.eval_every, self.eval_batches) <= 0:
            raise ValueError(f"steps, batch_size, eval_every and eval_batches must be positive: {self}")
        if not 0 < self.holdout < 1:
            raise ValueError(f"holdout must be in (0, 1), got {self.holdout}")
        if self.time_limit is not None and not self.time_limit > 0:
            raise ValueError(f"time_limit must be positive seconds or None, got {self.time_limit}")
        if self.labels not in LABELS:
            raise ValueError(f"unknown labels {self.labels!r}: expected one of {LABELS}")
        if self.labels != "sim" and self.net != "prehensile":
            raise ValueError(f"labels {self.labels!r} are ψ targets; φ trains on rewards")
        if self.augment not in AUGMENTS:
            raise ValueError(f"unknown augment {self.augment!r}: expected one of {AUGMENTS}")
        if "merge" in self.augment and self.net != "prehensile":
            raise ValueError(f"augment {self.augment!r}: merging objects is a ψ augmentation (φ's rewards are "
                             "about whole objects)")
        get_config(self.config)


def viewpoint_transforms(shelf: ShelfSpec = ShelfSpec(), viewpoints: sensing.Viewpoints = sensing.PAPER_VIEWPOINTS
                         ) -> jax.Array:
    """V_q [K, 7]: front view -> each viewpoint, for the shelf the shards were generated on."""
    pos, quat = viewpoints.poses(shelf)
    return pointcloud.viewpoint_transforms(jnp.asarray(np.c_[pos, quat], jnp.float32), viewpoints.front_index)


def mirrored(points: jax.Array, flip: np.ndarray) -> jax.Array:
    """States [B, ..., 4] (camera xyz, feature) with camera x negated in the samples where flip [B] is True."""
    sign = np.where(np.asarray(flip, bool), -1.0, 1.0).astype(np.float32)
    sign = sign.reshape((-1,) + (1,) * (points.ndim - 2))
    return points.at[..., 0].multiply(jnp.asarray(sign))


def _pick_other(obj: np.ndarray, valid: np.ndarray, labels: np.ndarray, j: np.ndarray, num_slots: int,
                rng: np.random.Generator) -> np.ndarray:
    """For each sample, a slot i with points in its cloud and a label (j itself always qualifies). [B] int32."""
    b = obj.shape[0]
    counts = np.zeros((b, num_slots + 1), np.int32)
    np.add.at(counts, (np.arange(b)[:, None].repeat(obj.shape[1], 1), np.where(valid, obj + 1, 0)), 1)
    seen = counts[:, 1:] > 0
    labelled = np.zeros((b, num_slots), bool)
    labelled[:, : labels.shape[1]] = labels >= 0
    ok = seen & labelled
    ok[np.arange(b), j] = True
    u = rng.random((b, num_slots)) * ok
    return np.argmax(u, axis=1).astype(np.int32)


def _cloud(xyz: np.ndarray, obj: np.ndarray, valid: np.ndarray) -> Cloud:
    return Cloud(xyz=jnp.asarray(xyz, jnp.float32), obj=jnp.asarray(obj, jnp.int32), valid=jnp.asarray(valid, bool))


@jax.jit
def _psi_states_pair(cloud: Cloud, j: jax.Array, i: jax.Array, q: jax.Array, slots: jax.Array):
    keep = (slots == j) | (slots == i)
    return states.prehensile_state(cloud, ~keep, j, i, q)


@jax.jit
def _psi_states_scene(cloud: Cloud, j: jax.Array, i: jax.Array, q: jax.Array, slots: jax.Array):
    return states.prehensile_state(cloud, jnp.zeros(slots.shape, bool), j, i, q)


PSI_STATES = {"pair": _psi_states_pair, "scene": _psi_states_scene}
"""ψ's state of (cloud, j, i, q_k, slots [S]) per context, as training builds it (`eval_nets` builds the same)."""


def merged_objects(obj: np.ndarray, xyz: np.ndarray, valid: np.ndarray, labels: np.ndarray, j: np.ndarray,
                   i: np.ndarray, merge: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The "merge" augmentation: where merge [B] is True and i != j, the labelled object nearest to i (centroids
    of the cloud's points, excluding j) becomes part of i.

    obj [B, M] slots, xyz [B, M, 3], valid [B, M], labels [B, L] int8 (-1 unknown), j / i [B]. Returns the new
    obj [B, M], the label [B] of (j, i) as merged (labels[i] & labels[i']), and the merged slot i' [B] (-1 where
    nothing was merged)."""
    b, s = obj.shape[0], labels.shape[1]
    rows = np.arange(b)
    slot = np.where(valid & (obj >= 0) & (obj < s), obj, s)
    counts = np.zeros((b, s + 1))
    sums = np.zeros((b, s + 1, 3))
    np.add.at(counts, (rows[:, None], slot), 1.0)
    np.add.at(sums, (rows[:, None], slot), xyz)
    centre = sums[:, :s] / np.maximum(counts[:, :s, None], 1.0)
    ok = (counts[:, :s] > 0) & (labels >= 0)
    ok[rows, np.minimum(j, s - 1)] = False
    ok[rows, np.minimum(i, s - 1)] = False
    dist = np.where(ok, np.linalg.norm(centre - centre[rows, np.minimum(i, s - 1)][:, None], axis=-1), np.inf)
    other = np.argmin(dist, axis=1)
    chosen = merge & (i != j) & (i < s) & np.isfinite(dist[rows, other])
    label = labels[rows, np.minimum(i, s - 1)].astype(np.int8)
    label = np.where(chosen, label & labels[rows, other], label)
    new_obj = np.where(chosen[:, None] & (obj == other[:, None]), i[:, None], obj)
    return new_obj, label, np.where(chosen, other, -1).astype(np.int32)


def prehensile_batch(raw: dict[str, np.ndarray], vq: jax.Array, num_slots: int, context: str,
                     rng: np.random.Generator, augment: str = "none") -> dict[str, jax.Array]:
    """Training batch of ψ from a reader batch: points [B, M, 4], valid [B, M], label [B]. Augments (AUGMENTS)
    draw from `rng` after the pairs: "merge" first (`merged_objects`, in MERGE_FRACTION of the states), then
    "mirror" (`mirrored`, each state with probability 1/2)."""
    j = raw["target"].astype(np.int32)
    i = _pick_other(raw["obj"], raw["valid"], raw["labels"], j, num_slots, rng)
    obj = raw["obj"]
    if "merge" in augment:
        obj, label, _ = merged_objects(obj, raw["xyz"], raw["valid"], raw["labels"], j, i,
                                       rng.random(len(j)) < MERGE_FRACTION)
        label = label.astype(np.float32)
    else:
        label = raw["labels"][np.arange(len(j)), i].astype(np.float32)
    build = PSI_STATES[context]
    slots = jnp.arange(num_slots)
    points, valid = jax.vmap(build, in_axes=(0, 0, 0, 0, None))(
        _cloud(raw["xyz"], obj, raw["valid"]), jnp.asarray(j), jnp.asarray(i),
        vq[jnp.asarray(raw["viewpoint"].astype(np.int32))], slots)
    if "mirror" in augment:
        points = mirrored(points, rng.random(len(j)) < 0.5)
    return {"points": points, "valid": valid, "label": jnp.asarray(label)}


@jax.jit
def _phi_states(cloud: Cloud, nxt: Cloud, removed: jax.Array, next_removed: jax.Array, t: jax.Array, i: jax.Array):
    points, valid = states.conditioned_state(cloud, removed, t, i)
    next_points, next_valid = states.priority_states(nxt, next_removed, t)
    return points, valid, next_points, next_valid


def priority_batch(raw: dict[str, np.ndarray], num_slots: int, flip: np.ndarray | None = None
                   ) -> dict[str, jax.Array]:
    """Training batch of φ from a reader batch (eq. (3)): Q and every next Q' with its mask. flip [B] bool:
    samples whose transition is mirrored (`mirrored`: Q and its next states together), None for none."""
    b = raw["target"].shape[0]
    pad = lambda m: np.pad(m.astype(bool), ((0, 0), (0, num_slots - m.shape[1])))
    removed, next_removed = pad(raw["removed"]), pad(raw["next_removed"])
    t = raw["target"].astype(np.int32)
    points, valid, next_points, next_valid = jax.vmap(_phi_states)(
        _cloud(raw["xyz"], raw["obj"], raw["valid"]), _cloud(raw["next_xyz"], raw["next_obj"], raw["next_valid"]),
        jnp.asarray(removed), jnp.asarray(next_removed), jnp.asarray(t), jnp.asarray(raw["chosen"].astype(np.int32)))
    counts = np.zeros((b, num_slots + 1), np.int32)
    nobj = raw["next_obj"]
    np.add.at(counts, (np.arange(b)[:, None].repeat(nobj.shape[1], 1), np.where(raw["next_valid"], nobj + 1, 0)), 1)
    mask = (counts[:, 1:] > 0) & ~next_removed
    mask[np.arange(b), t] = False
    if flip is not None:
        points, next_points = mirrored(points, flip), mirrored(next_points, flip)
    return {"points": points, "valid": valid, "reward": jnp.asarray(raw["reward"], jnp.float32),
            "done": jnp.asarray(raw["done"], jnp.float32), "next_points": next_points, "next_valid": next_valid,
            "next_mask": jnp.asarray(mask)}


def prehensile_metrics(logits: np.ndarray, labels: np.ndarray) -> dict[str, float]:
    """`metrics.binary_metrics` of ψ's logits against labels (1 prehensile): accuracy, precision, recall, the
    rate of false "prehensile" answers (of all answers), positives, calibration error."""
    logits = np.asarray(logits, np.float64)
    return binary_metrics(0.5 * (1.0 + np.tanh(0.5 * logits)), np.asarray(labels) > 0.5)  # sigmoid, no overflow


def _split(paths: list[str], holdout: float) -> tuple[list[str], list[str]]:
    if len(paths) < 2:
        raise ValueError(f"need at least 2 shards to hold one out for evaluation, found {len(paths)}")
    n_eval = max(1, int(round(len(paths) * holdout)))
    return paths[:-n_eval], paths[-n_eval:]


def split_folders(folders: list[str], holdout: float) -> tuple[list[str], list[str]]:
    """Train and held-out shard paths over one or more data folders: the last `holdout` of each folder's shards
    (in index order, at least one) is held out, so that every run is represented in the evaluation. Folders
    must hold data of one kind and cloud size (ValueError naming them)."""
    if not folders:
        raise ValueError("no data folder given")
    seen: dict[tuple, str] = {}
    for folder in folders:
        m = shards.read_manifest(folder)
        if m is not None:
            seen.setdefault((m["kind"], m["config"]["num_points"]), folder)
    if len(seen) > 1:
        raise ValueError(f"data folders hold different kinds or cloud sizes {sorted(seen)}: {sorted(seen.values())}")
    train, held = [], []
    for folder in folders:
        paths = shard_paths(folder)
        if not paths:
            raise ValueError(f"no shards found in {folder}")
        if len(folders) > 1 and len(paths) == 1:
            train += paths
            continue
        a, b = _split(paths, holdout)
        train, held = train + a, held + b
    if not train:
        raise ValueError(f"need at least 2 shards to hold one out for evaluation, found {len(held)}")
    return train, held


def _checkpoint_save(path: str, state: TrainState, best: float, rng_state: dict) -> None:
    leaves = jax.tree.leaves((state.params, state.opt_state, state.target_params))
    tmp = path + ".tmp.npz"
    np.savez(tmp, step=np.asarray(state.step), best=np.asarray(best), rng=json.dumps(rng_state),
             **{f"leaf_{k:05d}": np.asarray(v) for k, v in enumerate(leaves)})
    os.replace(tmp, path)


def _checkpoint_load(path: str, state: TrainState) -> tuple[TrainState, float, dict]:
    """The training state stored at `path`; ValueError naming the file when it is unreadable or of another
    network config."""
    try:
        with np.load(path, allow_pickle=False) as f:
            stored = {k: f[k] for k in f.files}
        step, best, rng_state = int(stored["step"]), float(stored["best"]), json.loads(str(stored["rng"]))
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(f"checkpoint {path} cannot be read ({type(e).__name__}: {e}): delete it to start the "
                         "run afresh") from e
    tree = (state.params, state.opt_state, state.target_params)
    leaves, treedef = jax.tree.flatten(tree)
    names = [f"leaf_{k:05d}" for k in range(len(leaves))]
    bad = [k for k, (a, name) in enumerate(zip(leaves, names)) if np.shape(a) != np.shape(stored.get(name))]
    if bad or f"leaf_{len(leaves):05d}" in stored:
        raise ValueError(f"checkpoint {path} does not match this network config (leaves {bad[:5]})")
    params, opt_state, target = jax.tree.unflatten(treedef, [jnp.asarray(stored[n]) for n in names])
    state = dataclasses.replace(state, params=params, opt_state=opt_state, target_params=target,
                                step=jnp.asarray(step, jnp.int32))
    return state, best, rng_state


def save_curve(rows: list[dict[str, Any]], path: str, net: str) -> None:
    import matplotlib  # with its Agg backend, only where a curve is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the backend is chosen

    steps = [r["step"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    trained = [r for r in rows if r["train_loss"] is not None]  # a fine-tuning run's step 0 has none
    ax.plot([r["step"] for r in trained], [r["train_loss"] for r in trained], label="train loss")
    key = "eval_accuracy" if net == "prehensile" else "eval_td_abs"
    ax.plot(steps, [r[key] for r in rows], label=key.replace("_", " "))
    ax.set_xlabel("step")
    ax.legend()
    ax.set_title(f"{net} training")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run(data_dir: str | list[str], out: str, cfg: RunConfig = RunConfig(), progress: bool = True
        ) -> dict[str, Any]:
    """Train, evaluate, keep the best weights at `out`; resumes from `out.ckpt.npz` if it exists.

    data_dir: one data folder or several (see `split_folders`). Returns the best held-out metrics. Raises
    ValueError for missing or mismatched data."""
    net_cfg: NetConfig = get_config(cfg.config)
    train_paths, eval_paths = split_folders([data_dir] if isinstance(data_dir, str) else list(data_dir),
                                            cfg.holdout)
    kind = cfg.net
    # Made before any step runs, so that a missing output folder cannot discard a finished run at its first save.
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    reader = ShardReader(train_paths, kind, cfg.batch_size, seed=cfg.seed, labels=cfg.labels)
    held_samples = ShardReader(eval_paths, kind, 1, seed=cfg.seed + 1, shuffle=False).num_samples
    # A small held-out split is evaluated in smaller batches rather than refused.
    evaluator = ShardReader(eval_paths, kind, min(cfg.batch_size, held_samples), seed=cfg.seed + 1, shuffle=False,
                            labels=cfg.labels)
    held_out = [raw for _, raw in zip(range(cfg.eval_batches), evaluator.epoch())]
    vq = viewpoint_transforms()
    if "mirror" in cfg.augment:
        sensing.check_mirror_symmetric(sensing.PAPER_VIEWPOINTS)
    train_cfg = TrainConfig(learning_rate=cfg.learning_rate)
    start = None
    if cfg.init is not None:
        start, _ = nets_io.load_params(cfg.init, kind, net_cfg)
        start = jax.tree.map(jnp.asarray, start)
    state = create_train_state(jax.random.key(cfg.seed), kind, net_cfg, train_cfg, params=start)
    ckpt, log_path = out + ".ckpt.npz", out + ".metrics.jsonl"
    rng = np.random.default_rng(cfg.seed)
    best = -np.inf
    rows: list[dict[str, Any]] = []
    if os.path.exists(ckpt):
        state, best, rng_state = _checkpoint_load(ckpt, state)
        rng.bit_generator.state = rng_state
        if os.path.exists(log_path):
            with open(log_path) as f:
                rows = [json.loads(line) for line in f if line.strip()]

    def score_of(row: dict[str, Any]) -> float:  # higher is better: ψ accuracy, φ's negated TD error
        return row["eval_accuracy"] if kind == "prehensile" else -row["eval_td_abs"]

    def record(row: dict[str, Any]) -> None:
        rows.append(row)
        with open(log_path, "a") as f:
            f.write(json.dumps(row) + "\n")

    if start is not None and not rows:
        row = {"step": 0, "train_loss": None, "seconds": 0.0,
               **{f"eval_{k}": v for k, v in evaluate(state, held_out, vq, cfg).items()}, "init": cfg.init}
        best = score_of(row)
        nets_io.save_params(out, state.params, net_cfg, kind)
        record({**row, "best": True})
    step_fn = prehensile_train_step if kind == "prehensile" else priority_train_step
    mirror = "mirror" in cfg.augment
    to_batch = ((lambda raw: prehensile_batch(raw, vq, cfg.num_slots, cfg.context, rng, cfg.augment))
                if kind == "prehensile" else
                (lambda raw: priority_batch(raw, cfg.num_slots,
                                            rng.random(len(raw["target"])) < 0.5 if mirror else None)))
    batches: Iterator[dict[str, np.ndarray]] = iter(reader)
    start_step = int(state.step)
    for _ in range(start_step):  # replay the data order so that a resumed run sees what an unbroken one would
        next(batches)
    t0 = time.perf_counter()
    losses: list[float] = []
    bar = tqdm(range(start_step, cfg.steps), desc=f"train {kind}", disable=not progress, initial=start_step,
               total=cfg.steps)
    for step in bar:
        state, metrics = step_fn(state, to_batch(next(batches)))
        losses.append(float(metrics["loss"]))
        out_of_time = cfg.time_limit is not None and time.perf_counter() - t0 >= cfg.time_limit
        if (step + 1) % cfg.eval_every == 0 or step + 1 == cfg.steps or out_of_time:
            row = {"step": step + 1, "train_loss": float(np.mean(losses)), "seconds": time.perf_counter() - t0,
                   **{f"eval_{k}": v for k, v in evaluate(state, held_out, vq, cfg).items()}}
            losses = []
            score = score_of(row)
            if score > best:
                best = score
                nets_io.save_params(out, state.params, net_cfg, kind)
            row["best"] = bool(score >= best)
            record(row)
            _checkpoint_save(ckpt, state, best, rng.bit_generator.state)
            bar.set_postfix(loss=f"{row['train_loss']:.3f}", score=f"{score:.3f}")
        if out_of_time:
            break
    if rows:
        save_curve(rows, out + ".curve.png", kind)
    return max(rows, key=score_of) if rows else {}


def evaluate(state: TrainState, held_out: list[dict[str, np.ndarray]], vq: jax.Array, cfg: RunConfig
             ) -> dict[str, float]:
    """Held-out metrics over fixed raw batches (the pair drawn for each ψ sample is fixed too)."""
    rng = np.random.default_rng(12345)
    if state.net == "prehensile":
        logits, labels = [], []
        for raw in held_out:
            b = prehensile_batch(raw, vq, cfg.num_slots, cfg.context, rng)
            logits.append(np.asarray(prehensile.logits(state.params, b["points"], b["valid"], state.cfg)))
            labels.append(np.asarray(b["label"]))
        return prehensile_metrics(np.concatenate(logits), np.concatenate(labels))
    tds = [np.abs(np.asarray(td_error(state.params, state.target_params, priority_batch(raw, cfg.num_slots),
                                      state.cfg, state.train_cfg.gamma))) for raw in held_out]
    return {"td_abs": float(np.mean(np.concatenate(tds)))}
