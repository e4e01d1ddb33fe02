"""The planner's settings and their defaults, each written once: the search (`SearchConfig`), ψ on pieces
(`PieceConfig`), the planner (`PlannerConfig`) and its fallback ladders, and command-line flags derived from them
(`add_arguments`, `from_args`).

Plain Python: importing this module loads no JAX, so that a command's --help and its argument checks stay fast.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

WEIGHTS_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "weights")
"""The shipped ψ and φ (prehensile.npz, priority.npz), learned with the box gripper; RECIPE.json says how."""
ROBOTIQ_WEIGHTS_DIR = os.path.join(WEIGHTS_DIR, "robotiq")
"""ψ learned with robosuite's 2F-85 (`gp3 generate --gripper robotiq`; its RECIPE.json), φ the shipped one."""

DECISION_MODES = ("physical", "literal", "joint")
"""Readings of eq. (2) (`gp3jax.planning.decision`): ∃k ∀i, ∀i ∃k, ∃k Π_i."""

PREHENSILE_CONTEXTS = ("scene", "pair")
"""What a ψ state shows besides j and i: every other object of the node, or only the background."""

AGGREGATES = ("mean", "min", "min-mean")
"""How the ψ scores of several samplings of one observation combine (`PlannerConfig.psi_aggregate`)."""


@dataclass(frozen=True)
class SearchConfig:
    """Search parameters.

    num_simulations: select/expand/backward rounds per plan.
    max_depth:       most relocations in a plan (tree depth and rollout length together).
    exploration:     c of eq. (5).
    prune_below:     δ: actions whose φ value is below it are pruned (unless all of a node's would be).
    step:            the value a parent loses to its best child (0.1 in eq. (4)).
    decision:        "physical" (∃k ∀i), "literal" (∀i ∃k) or "joint" (∃k Π_i) reading of eq. (2).
    threshold:       ψ score above which a pair passes. Eq. (2) uses 0.5; the default is stricter because a false
                     "prehensile" costs a collision while a false "blocked" costs at most a relocation (or, with a
                     planner's fallback thresholds, a second search). The oracle's 0/1 scores give the same plans
                     at any threshold.
    transpositions:  reuse the evaluation and rollout of every removal mask met before in the tree (exact).
    eval_states:     network states per evaluation call across the batch: the scenes that need a node evaluated
                     are packed into calls of eval_states // (states per node) scenes (at least one; 0: the
                     whole batch in one call, as a plain vmap would); the roots' ψ scores are made in groups
                     whose largest call holds as many states (`search.score_roots`, `batching.root_group`).
    packing_step:    ratio of successive call widths when packing (`batching.packing_widths`): the calls are each
                     the widest that the scenes still needing an evaluation fill, so none scores a padding scene;
                     0: calls of one width, padded (fewer programs to compile).
    """

    num_simulations: int = 32
    max_depth: int = 10
    exploration: float = 0.3
    prune_below: float = 0.0
    step: float = 0.1
    decision: str = "physical"
    threshold: float = 0.7
    transpositions: bool = True
    eval_states: int = 1024
    packing_step: int = 4

    def __post_init__(self) -> None:
        if self.num_simulations < 0:
            raise ValueError(f"num_simulations must be >= 0, got {self.num_simulations}")
        if self.max_depth < 1:
            raise ValueError(f"max_depth must be >= 1, got {self.max_depth}")
        if self.eval_states < 0:
            raise ValueError(f"eval_states must be >= 0, got {self.eval_states}")
        if self.packing_step == 1 or self.packing_step < 0:
            raise ValueError(f"packing_step must be 0 (one call width) or >= 2, got {self.packing_step}")
        if self.decision not in DECISION_MODES:
            raise ValueError(f"unknown decision mode {self.decision!r}: expected one of {DECISION_MODES}")


@dataclass(frozen=True)
class PieceConfig:
    """num: pieces per object (>= 2); objects: how many objects of a scene are split, the widest first;
    min_extent: metres an object's visible length (5th to 95th percentile along its principal top-view axis)
    must reach to be split. `gp3jax.planning.pieces` does the splitting."""

    num: int = 3
    objects: int = 1
    min_extent: float = 0.0

    def __post_init__(self) -> None:
        if not (isinstance(self.num, int) and self.num >= 2):
            raise ValueError(f"an object needs at least 2 pieces, got num={self.num!r}")
        if not (isinstance(self.objects, int) and self.objects >= 1):
            raise ValueError(f"at least one object is split, got objects={self.objects!r}")
        if not self.min_extent >= 0:
            raise ValueError(f"min_extent must be >= 0 metres, got {self.min_extent!r}")


def from_count(num: int) -> PieceConfig | None:
    """`PieceConfig(num)`, or None for 0 (whole objects), as the command lines and `EvalConfig` give a count;
    ValueError for a count that is neither."""
    return None if num == 0 else PieceConfig(num)


DEFAULT_PIECES = PieceConfig(3)
"""ψ on pieces (`PlannerConfig.psi_pieces="auto"`, the default, in the pair context)."""

NETWORK_FALLBACK = (0.65, 0.6, 0.55, 0.5, 0.45, 0.4, 0.35, 0.3, 0.25, 0.2, 0.1, 0.05, 0.02)
"""The ψ thresholds a network planner retries a scene at, in turn, when the search at its threshold finds no plan
(those below the threshold). A ψ that wrongly calls one approach blocked otherwise ends an episode that one
relocation would solve; a plan on a less confident pair may collide, but it is the most confident plan there is.
The rungs are 0.05 apart down to 0.2, so a scene plans at about the highest threshold any plan passes (the ladder
before, `COARSE_FALLBACK`, went from 0.7 straight to 0.4)."""

COARSE_FALLBACK = (0.4, 0.3, 0.2, 0.1, 0.05, 0.02)
"""The fallback ladder before `NETWORK_FALLBACK` (and stored with the runs that used it)."""


def default_fallback(threshold: float) -> tuple[float, ...]:
    """`NETWORK_FALLBACK` below `threshold`."""
    return tuple(t for t in NETWORK_FALLBACK if t < threshold)


def check_thresholds(threshold: float, fallback: Sequence[float] = ()) -> None:
    """ValueError unless the ψ threshold and its fallbacks lie in (0, 1), each below the one before it."""
    if not 0.0 < threshold < 1.0:
        raise ValueError(f"threshold must be in (0, 1), got {threshold}")
    ladder = (threshold, *fallback)
    if any(not 0.0 < t < 1.0 for t in fallback) or any(b >= a for a, b in zip(ladder, ladder[1:])):
        raise ValueError(f"fallback thresholds must lie in (0, 1), each below the one before it and below the "
                         f"threshold {threshold}, got {list(fallback)}")


@dataclass(frozen=True)
class PlannerConfig:
    """search: the MCTS parameters; num_slots: object capacity (scenes with more objects are refused);
    min_points: an object needs this many cloud points to be a candidate for a network planner;
    prehensile_context / reuse_prehensile / chunk: how ψ states are built and evaluated
    (`scoring.evaluators.network_evaluator`);
    fallback_thresholds: ψ thresholds tried in turn, each lower than the last, for the scenes a search at
    `search.threshold` finds no plan for (the most confident plan there is, instead of none); None (the default)
    for `default_fallback(search.threshold)`, () for none. The oracle planner has none (its answers are 0 or 1).
    cloud_samples: how many samplings of each observation the closed loop and the command line build
    (`pointcloud.cloud_from_observation(samples=...)`); a planner scores ψ on every sampling a cloud holds
    (results: benchmarks/results/plan_check.json, run "base" against run "samples1").
    psi_aggregate: how the samplings' ψ scores combine (`scoring.psi.aggregate_samples`): "mean", "min", or
    "min-mean" (the default): search on the minimum first, then, where that finds no plan, on the mean at the same
    threshold, then the fallback thresholds on the mean. With one sampling all three are the plain scores.
    psi_prune: None (the default) scores ψ on every pair; a margin in metres (e.g. `pruning.DEFAULT_MARGIN`)
    scores only pairs whose other object has points in some approach corridor of theirs widened by it, and calls
    the rest prehensile (an approximation: `pruning`; `benchmarks/plan_check.py --prune` measures what it
    changes). PlanResult.stats["states"] counts every pair still (`plan_latency.pruned_psi_states` counts the
    scored ones).
    psi_pieces: a `PieceConfig` scores the widest objects of a scene as pieces where they are the other object of
    a pair (`pieces`: ψ(P_{j,i}) = min over i's pieces, as if each were an object of its own), for objects wider
    than ψ was trained on; None scores every object whole; "auto" (the default) is `DEFAULT_PIECES` (the widest
    object as 3 pieces) in the pair context and None in the scene context, whose states hold no pairs
    (`piece_config` resolves it).
    psi_mirror, psi_view_support: experimental ψ readings that measured to change nothing worth their cost
    (`gp3jax.planning.scoring.psi_readings`, which says where each was measured); off by default.
    psi_veto: a margin in metres (0.005, the default) scores 0 every pair whose other object shows at least
    `psi_veto_points` points inside the approach corridor narrowed by that margin in some sampling
    (`pruning.blocked_pairs`): a collision the cloud itself shows, at every threshold of the ladder and at every
    node of a search that scores ψ per node; None trusts ψ (results: benchmarks/results/plan_check.json, the runs
    "veto-*")."""

    search: SearchConfig = field(default_factory=SearchConfig)
    num_slots: int = 12
    min_points: int = 8
    prehensile_context: str = "pair"
    reuse_prehensile: bool = True
    chunk: int | None = None
    fallback_thresholds: tuple[float, ...] | None = None
    cloud_samples: int = 4
    psi_aggregate: str = "min-mean"
    psi_prune: float | None = None
    psi_pieces: PieceConfig | None | str = "auto"
    psi_mirror: bool = False
    psi_view_support: bool = False
    psi_veto: float | None = 0.005
    psi_veto_points: int = 2

    def __post_init__(self) -> None:
        if self.fallback_thresholds is None:
            object.__setattr__(self, "fallback_thresholds", default_fallback(self.search.threshold))
        object.__setattr__(self, "fallback_thresholds", tuple(float(t) for t in self.fallback_thresholds))
        check_thresholds(self.search.threshold, self.fallback_thresholds)
        if self.cloud_samples < 1:
            raise ValueError(f"cloud_samples must be at least 1, got {self.cloud_samples}")
        if self.psi_aggregate not in AGGREGATES:
            raise ValueError(f"unknown psi_aggregate {self.psi_aggregate!r}: expected one of {AGGREGATES}")
        if self.psi_prune is not None and not (isinstance(self.psi_prune, (int, float)) and self.psi_prune >= 0):
            raise ValueError(f"psi_prune must be None or a margin >= 0 metres, got {self.psi_prune!r}")
        if self.psi_prune is not None and self.prehensile_context != "pair":
            raise ValueError("psi_prune needs prehensile_context 'pair'")
        if not (self.psi_pieces is None or isinstance(self.psi_pieces, PieceConfig)
                or (isinstance(self.psi_pieces, str) and self.psi_pieces == "auto")):
            raise ValueError(f"psi_pieces must be 'auto', None or a pieces.PieceConfig, got {self.psi_pieces!r}")
        if isinstance(self.psi_pieces, PieceConfig) and self.prehensile_context != "pair":
            raise ValueError("psi_pieces needs prehensile_context 'pair'")
        if self.psi_veto is not None and not (isinstance(self.psi_veto, (int, float)) and self.psi_veto >= 0):
            raise ValueError(f"psi_veto must be None or a margin >= 0 metres, got {self.psi_veto!r}")
        if not (isinstance(self.psi_veto_points, int) and self.psi_veto_points >= 1):
            raise ValueError(f"psi_veto_points must be an integer >= 1, got {self.psi_veto_points!r}")

    @property
    def piece_config(self) -> PieceConfig | None:
        """The pieces ψ scores the widest objects as (`psi_pieces` with "auto" resolved for the context), or None
        for whole objects."""
        if isinstance(self.psi_pieces, str):
            return DEFAULT_PIECES if self.prehensile_context == "pair" else None
        return self.psi_pieces

    def ladder(self, samples: int) -> list[tuple[float, float]]:
        """The searches a scene may need, in turn: (ψ threshold, pessimism of `aggregate_samples`), for clouds
        of `samples` samplings. Each runs only for the scenes the ones before it found no plan for."""
        th, fallback = self.search.threshold, self.fallback_thresholds
        if samples == 1 or self.psi_aggregate == "mean":
            return [(t, 0.0) for t in (th, *fallback)]
        if self.psi_aggregate == "min":
            return [(t, 1.0) for t in (th, *fallback)]
        return [(th, 1.0), (th, 0.0), *((t, 0.0) for t in fallback)]


# ---------------------------------------------------------------------------------------------------------------
# Command-line flags derived from the dataclasses


def default_of(cls: type, name: str) -> Any:
    """The default of dataclass `cls`'s field `name` (its default_factory called); KeyError for no such field,
    ValueError for a field without a default."""
    f = {f.name: f for f in dataclasses.fields(cls)}[name]
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise ValueError(f"{cls.__name__}.{name} has no default")


def _flag(name: str, spec: Mapping[str, Any], prefix: str) -> tuple[str, str]:
    """(--flag, dest) of field `name` under `spec` (its "flag" entry names the flag, else the field does)."""
    flag = prefix + spec.get("flag", name).replace("_", "-")
    return f"--{flag}", spec.get("dest", flag.replace("-", "_"))


def add_arguments(parser: argparse.ArgumentParser, cls: type, flags: Mapping[str, Mapping[str, Any]],
                  prefix: str = "") -> None:
    """One flag per entry of `flags` (field name of dataclass `cls` -> argparse keywords): --<prefix><flag>, where
    flag is the entry's "flag" or the field's name with dashes, its default the field's own unless the keywords
    give one, and its type that of the default where neither the keywords nor the default (None) say otherwise.
    `from_args` reads the values back under the same `flags`."""
    for name, spec in flags.items():
        kw = {k: v for k, v in spec.items() if k not in ("flag", "dest")}
        kw.setdefault("default", default_of(cls, name))
        if "type" not in kw and kw.get("action") is None and type(kw["default"]) in (int, float):
            kw["type"] = type(kw["default"])
        flag, dest = _flag(name, spec, prefix)
        parser.add_argument(flag, dest=dest, **kw)


def from_args(args: argparse.Namespace, flags: Mapping[str, Mapping[str, Any]], prefix: str = "") -> dict:
    """{field name: parsed value} of the flags `add_arguments` added under the same `flags` and `prefix`."""
    return {name: getattr(args, _flag(name, spec, prefix)[1]) for name, spec in flags.items()}
