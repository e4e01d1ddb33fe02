"""How good is ψ: `gp3 eval-nets`.

On fresh scenes of each scenario (scenario 3's large objects included, unseen in training), every sampled
approach (j, k) is rolled out on CPU MuJoCo exactly as the data generator does (`data_gen.samples`), and ψ is
asked about every state P_{j,i}^{X_{q_k}} of it (i over the slots with points in the cloud, j included). Its
answers are scored against the simulator's labels and against the geometric oracle (`oracle.pair_table`):
accuracy, precision, recall, the rate of false "prehensile" answers (the ones that cause collisions) and the
expected calibration error, overall, per scenario and per viewpoint.

Scene seeds start at EVAL_SEED_BASE, far from the seeds the generator draws for training scenes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from data_gen import samples
from gp3jax.nets import prehensile
from gp3jax.nets.pointnet2 import NetConfig, Params
from gp3jax.perception import pointcloud, sensing
from gp3jax.training.metrics import binary_metrics, safe_threshold
from gp3jax.training.runs import PSI_STATES, viewpoint_transforms
from gp3jax.types import Cloud
from gp3jax.world import oracle, scenes

EVAL_SEED_BASE = 900_000_000


@dataclass(frozen=True)
class EvalConfig:
    """scenes: per scenario; pairs_per_scene: random (j, k) approaches rolled out per scene (0: all);
    num_points: cloud size (the planner's); context: "pair" keeps only j, i and the background, as the planner
    does; seed: first scene seed offset."""

    scenes: int = 50
    scenarios: tuple[int, ...] = (1, 2, 3)
    pairs_per_scene: int = 12
    num_points: int = 1024
    context: str = "pair"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.scenes <= 0 or self.pairs_per_scene < 0 or self.num_points <= 0:
            raise ValueError(f"scenes and num_points must be positive and pairs_per_scene >= 0, got {self}")
        if self.context not in ("pair", "scene"):
            raise ValueError(f"unknown context {self.context!r}: expected 'pair' or 'scene'")
        bad = [s for s in self.scenarios if s not in scenes.SCENARIOS]
        if bad or not self.scenarios:
            raise ValueError(f"scenarios must be among {scenes.SCENARIOS}, got {self.scenarios}")


def scene_states(scenario: int, index: int, cfg: EvalConfig) -> dict[str, np.ndarray]:
    """Rollouts, oracle answers and ψ states of one evaluation scene: points [n, M, 4], valid [n, M], sim [n]
    bool (simulator label), oracle [n] bool, viewpoint [n], is_target [n] bool (i == j); {} if no state."""
    seed = EVAL_SEED_BASE + 1000 * cfg.seed + index
    scene = scenes.sample(scenario, seed)
    scfg = samples.SceneConfig(num_points=cfg.num_points, pairs_per_scene=cfg.pairs_per_scene,
                               num_slots=max(pointcloud.DEFAULT_NUM_SLOTS, scene.num_objects))
    cloud, arrays = samples.prehensile_scene(scene, scfg, seed)
    table = oracle.pair_table(scene, sensing.PAPER_VIEWPOINTS.angles)
    seen = np.zeros(scfg.num_slots, bool)
    seen[np.unique(cloud.obj[cloud.valid & (cloud.obj >= 0)])] = True
    rows = [(int(j), int(i), int(k), int(arrays["labels"][r, i]))
            for r, (j, k) in enumerate(zip(arrays["target"], arrays["viewpoint"]))
            for i in range(scene.num_objects) if seen[i] and arrays["labels"][r, i] >= 0]
    if not rows:
        return {}
    j, i, k, lab = map(np.array, zip(*rows))
    c = Cloud(xyz=jnp.asarray(cloud.xyz, jnp.float32), obj=jnp.asarray(cloud.obj, jnp.int32),
              valid=jnp.asarray(cloud.valid))
    vq = viewpoint_transforms(scene.shelf)
    points, valid = jax.vmap(PSI_STATES[cfg.context], in_axes=(None, 0, 0, 0, None))(
        c, jnp.asarray(j), jnp.asarray(i), vq[jnp.asarray(k)], jnp.arange(scfg.num_slots))
    return {"points": np.asarray(points), "valid": np.asarray(valid), "sim": lab.astype(bool),
            "oracle": table[j, i, k], "viewpoint": k, "is_target": i == j}


def evaluate(params: Params, net_cfg: NetConfig, cfg: EvalConfig = EvalConfig(), progress: bool = True
             ) -> dict[str, Any]:
    """ψ's scores (`binary_metrics`) against simulator labels and the oracle: overall, per scenario, per
    viewpoint (of all scenarios) and for target states (i == j) alone."""
    t0 = time.perf_counter()
    per: dict[int, list[dict[str, np.ndarray]]] = {s: [] for s in cfg.scenarios}
    bar = tqdm(total=cfg.scenes * len(cfg.scenarios), desc="eval ψ", disable=not progress, unit="scene")
    for s in cfg.scenarios:
        for index in range(cfg.scenes):
            rec = scene_states(s, index, cfg)
            if rec:
                prob = np.asarray(prehensile.apply(params, jnp.asarray(rec.pop("points")),
                                                   jnp.asarray(rec.pop("valid")), net_cfg, chunk=256))
                per[s].append({**rec, "prob": prob})
            bar.update(1)
    bar.close()

    def cat(recs: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        return {k: np.concatenate([r[k] for r in recs]) for k in recs[0]} if recs else {}

    def scores(r: dict[str, np.ndarray]) -> dict[str, Any]:
        if not r:
            return {"n": 0}
        return {"vs_sim": binary_metrics(r["prob"], r["sim"]), "vs_oracle": binary_metrics(r["prob"], r["oracle"]),
                "safe_threshold_vs_sim": safe_threshold(r["prob"], r["sim"]),
                "sim_vs_oracle": float((r["sim"] == r["oracle"]).mean()),
                "targets_vs_sim": binary_metrics(r["prob"][r["is_target"]], r["sim"][r["is_target"]])}

    everything = cat([r for recs in per.values() for r in recs])
    out: dict[str, Any] = {"config": {"scenes": cfg.scenes, "scenarios": list(cfg.scenarios),
                                      "pairs_per_scene": cfg.pairs_per_scene, "num_points": cfg.num_points,
                                      "context": cfg.context, "seed": cfg.seed, "net": net_cfg.name},
                           "overall": scores(everything),
                           "per_scenario": {str(s): scores(cat(recs)) for s, recs in per.items()},
                           "per_viewpoint": {}, "seconds": time.perf_counter() - t0}
    if everything:
        for k in np.unique(everything["viewpoint"]):
            sel = everything["viewpoint"] == k
            out["per_viewpoint"][str(int(k))] = scores({key: v[sel] for key, v in everything.items()})
    return out
