"""The TAMP baselines of Table I: Lee et al. [5] (`vfh`), ROTS [6] (`rots`), and their -ψ variants, as planners
with the interface that `episode.run_episode` asks of a planner (`episode.EpisodePlanner`: `plan`, `angles`,
`needs_scene`, `config.num_slots`, `config.cloud_samples`).

They plan from the merged cloud only: every object seen is estimated as a cylinder (`estimate`). [5] and ROTS pick
each move's approach direction from their histograms; the -ψ variants keep the object choice and take the
direction from ψ's prehensile decision (eq. (2), physical reading ∃k ∀i). The ψ source is pluggable: any callable
`psi(cloud, removed) -> scores [S, S, K]`; `OraclePsi` (exact answers from a scene's ground truth) stands in until
trained weights exist, `NetworkPsi` runs trained ψ weights.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from gp3jax.perception import pointcloud, sensing
from gp3jax.planning.baselines import rots, vfh
from gp3jax.planning.baselines.estimate import MIN_POINTS, Cylinders, estimate_cylinders
from gp3jax.planning.planner import PlanResult
from gp3jax.planning.scoring.evaluators import network_evaluator
from gp3jax.planning.scoring.inputs import CloudData
from gp3jax.types import Cloud, SceneSpec, ShelfSpec
from gp3jax.world import oracle
from gp3jax.world.geometry import PAPER_ANGLES, ROBOTIQ_2F85, VIEW_RADIUS, GripperSpec, viewpoint_xy

PsiSource = Callable[..., np.ndarray]
"""psi(cloud, removed [S] bool, rows=None) -> scores [S, S, K] in [0, 1]: ψ(P_{j,i}^{X_{q_k}}) for every (j, i, k),
or at least for the rows j named in `rows`."""


class OraclePsi:
    """A perfect ψ from a scene's ground truth (`oracle.pair_table` for `gripper`'s footprint, padded with 1 to
    `num_slots`).

    current: optional callable returning the scene as it is now (e.g. `PhysicalExecutor.current_scene`), so that
    the answers follow objects that earlier moves pushed; without it the answers are those of `scene`."""

    def __init__(self, scene: SceneSpec, angles: Sequence[float] = PAPER_ANGLES, num_slots: int = 12,
                 current: Callable[[], SceneSpec] | None = None, gripper: GripperSpec = ROBOTIQ_2F85) -> None:
        if scene.num_objects > num_slots:
            raise ValueError(f"the scene has {scene.num_objects} objects but only {num_slots} slots")
        self.angles, self.num_slots, self.current = tuple(angles), num_slots, current
        self.gripper = gripper
        self.scores = self._table(scene)

    def _table(self, scene: SceneSpec) -> np.ndarray:
        table = oracle.pair_table(scene, self.angles, self.gripper)
        scores = np.ones((self.num_slots, self.num_slots, len(self.angles)), np.float32)
        scores[: table.shape[0], : table.shape[1]] = table
        return scores

    def __call__(self, cloud: Cloud, removed: np.ndarray, rows: Sequence[int] | None = None) -> np.ndarray:
        return self._table(self.current()) if self.current is not None else self.scores


class NetworkPsi:
    """Trained ψ weights (params, NetConfig) scored on the cloud, pair states ("pair" context, as
    `config.PlannerConfig`'s default)."""

    def __init__(self, psi: tuple[Any, Any], viewpoints: sensing.Viewpoints, shelf: ShelfSpec, num_slots: int
                 ) -> None:
        params, cfg = psi
        self._ev = network_evaluator(cfg, cfg, num_slots, len(viewpoints.angles), context="pair", reuse=True)
        pos, quat = viewpoints.poses(shelf)
        poses = jnp.asarray(np.concatenate([pos, quat], -1), jnp.float32)
        self._vq = pointcloud.viewpoint_transforms(poses, viewpoints.front_index)
        self._params = {"psi": params}
        self._num_slots = num_slots

    def __call__(self, cloud: Cloud, removed: np.ndarray, rows: Sequence[int] | None = None) -> np.ndarray:
        """Scores [S, S, K]; with rows (slots j), only those rows are scored (the others are NaN): a baseline
        needs ψ only for the objects it chose, 1/S of the states each."""
        data = CloudData(cloud=cloud, vq=self._vq)
        rem = np.zeros(self._num_slots, bool)
        rem[: len(removed)] = removed
        rem = jnp.asarray(rem)
        score = _compiled_prehensile(self._ev)
        if rows is None:
            return np.asarray(score(self._params, data, rem))
        out = np.full((self._num_slots, self._num_slots, self._vq.shape[0]), np.nan, np.float32)
        for j in dict.fromkeys(int(r) for r in rows):  # one compiled call per row, whatever their number
            out[j] = np.asarray(score(self._params, data, rem, rows=jnp.array([j])))[0]
        return out


@functools.lru_cache(maxsize=8)
def _compiled_prehensile(ev: Any) -> Callable:
    """The evaluator's ψ scoring, compiled once per evaluator (run eagerly, a plan takes many times as long)."""
    return jax.jit(ev.prehensile.score)


def psi_view(scores: np.ndarray, present: np.ndarray, j: int, threshold: float = 0.5) -> int:
    """ψ's approach viewpoint for object j (eq. (2), physical reading): a viewpoint where every present object
    and j itself pass, the one of largest worst-case score; where none is free, the viewpoint ψ expects to touch
    the fewest objects from (then the largest worst-case score)."""
    relevant = np.asarray(present, bool).copy()
    relevant[j] = True
    margin = np.where(relevant[:, None], scores[j], np.inf).min(0)  # [K]
    fails = (relevant[:, None] & (scores[j] <= threshold)).sum(0)  # [K]
    free = fails == 0
    return int(np.argmax(np.where(free, margin + 2.0, margin - fails)))


@dataclass(frozen=True)
class BaselineConfig:
    """num_slots: object capacity (the cloud's slots); min_points: fewer cloud points and an object is unseen;
    cloud_samples: samplings of each observation the closed loop builds (the baselines read one)."""

    num_slots: int = 12
    min_points: int = MIN_POINTS
    cloud_samples: int = 1


def _lee(cyl: Cylinders, target: int, present: np.ndarray, views_xy: np.ndarray, shelf: ShelfSpec
         ) -> tuple[list[tuple[int, int]], dict[str, int]]:
    moves = vfh.relocation_chain(cyl, target, present, views_xy, shelf)
    return moves, {"chain": len(moves)}


def _rots(cyl: Cylinders, target: int, present: np.ndarray, views_xy: np.ndarray, shelf: ShelfSpec
          ) -> tuple[list[tuple[int, int]] | None, dict[str, int]]:
    moves, expansions, nodes = rots.search(cyl, target, present, views_xy, shelf)
    return moves, {"expansions": expansions, "nodes": nodes}


METHODS: dict[str, Callable[..., tuple[list[tuple[int, int]] | None, dict[str, int]]]] = {"lee": _lee, "rots": _rots}
"""Baseline name -> its method: (cylinders, target, present [S], viewpoints' xy, shelf) -> (the moves (object,
viewpoint), the target's last, or None where it finds none; its statistics)."""


class BaselinePlanner:
    """[5] ("lee") or ROTS ("rots") on cylinder estimates, optionally with ψ choosing the approach angles.

    shelf: the (known) shelf; angles: viewpoint angles (deg); psi: None for the plain baseline, else a PsiSource."""

    needs_scene = False

    def __init__(self, method: str, shelf: ShelfSpec = ShelfSpec(), angles: Sequence[float] = PAPER_ANGLES,
                 psi: PsiSource | None = None, config: BaselineConfig = BaselineConfig(),
                 radius: float = VIEW_RADIUS) -> None:
        if method not in METHODS:
            raise ValueError(f"unknown baseline {method!r}: expected one of {', '.join(METHODS)}")
        self.method = method
        self.shelf = shelf
        self.angles = tuple(float(a) for a in angles)
        self.psi = psi
        self.config = config
        self.viewpoints = sensing.Viewpoints(self.angles, radius=radius)
        self._views_xy = viewpoint_xy(shelf, self.angles, radius)

    @property
    def name(self) -> str:
        return self.method + ("-psi" if self.psi is not None else "")

    def plan(self, cloud: Cloud | None, target: int, scene: SceneSpec | None = None,
             removed: np.ndarray | None = None, seed: int = 0) -> PlanResult:
        """Plan from the merged cloud: moves of the baseline, first one to execute first. removed: [N] bool
        slots already relocated. found is False when the target is not seen or (ROTS) no removal set frees it."""
        if cloud is None:
            raise ValueError(f"the {self.name} baseline plans from the merged cloud: pass cloud=")
        s = self.config.num_slots
        if not 0 <= int(target) < s:
            raise ValueError(f"target {target} is not an object slot (0..{s - 1})")
        rem = np.zeros(s, bool)
        if removed is not None:
            rem[: len(removed)] = np.asarray(removed, bool)
        cyl = estimate_cylinders(cloud, self.shelf, self.viewpoints, s, rem, self.config.min_points)
        present = cyl.seen.copy()
        stats = {"seen": int(present.sum())}
        if not present[target]:
            return PlanResult([], [], -1, False, 0.0, {**stats, "reason_target_unseen": 1})
        moves, more = METHODS[self.method](cyl, int(target), present, self._views_xy, self.shelf)
        stats.update(more)
        if moves is None:
            return PlanResult([], [], -1, False, 0.0, stats)
        if self.psi is not None:
            scores = np.asarray(self.psi(cloud, rem, rows=[o for o, _ in moves]))
            now = present.copy()
            chosen = []
            for obj, _ in moves:
                chosen.append((obj, psi_view(scores, now, obj)))
                now[obj] = False
            moves = chosen
        objects = [o for o, _ in moves[:-1]] if moves[-1][0] == target else [o for o, _ in moves]
        views = [k for _, k in moves[: len(objects)]]
        target_view = moves[-1][1] if moves[-1][0] == target else -1
        return PlanResult(objects=objects, views=views, target_view=target_view, found=True,
                          value=1.0 - 0.1 * len(objects), stats=stats)


__all__ = ["BaselineConfig", "BaselinePlanner", "METHODS", "NetworkPsi", "OraclePsi", "PsiSource", "psi_view"]
