"""Plan latency and batched-plan throughput of the GP3 search, beside a sequential plain-Python reference.

    python benchmarks/plan_latency.py                                    # everything (meant for a GPU)
    python benchmarks/plan_latency.py --configs small --batches 1 --points 512 --reference-scenes 1   # CPU

Scenes are scenario-2 shelves (12 objects, 7 viewpoints), observed and merged into clouds of `--points` points;
`--scenes` distinct scenes are tiled to fill a batch. The networks have random weights, so to give the trees the
shape they have with trained networks, decisions come from the geometric oracle while ψ and φ still run in full
on every state (their outputs enter the scores with a weight of 1e-3, below any decision margin). The network
work per plan is therefore exactly that of a trained planner: with "reuse" and "pruned", the widest object is
also scored as `--pieces` pieces (`PlannerConfig.psi_pieces`, 3 by default as in the planner; 0 for whole
objects), S x K x pieces more ψ states per plan (with pruning, only the rows that the corridors need).

Modes: "reuse" scores ψ on pair states once at the root and reuses them (exact; the default planner), "pruned"
does so on the pairs that lie in some approach corridor only (`PlannerConfig.psi_prune`, an approximation; its
states are those its passes score), "per-node" scores ψ at every evaluated node, as the reference does. The
search evaluates each removal mask once (its transposition table; `--no-transpositions` turns it off), scores
its roots and packs the node evaluations of a batch in calls of `--max-states` states; its states per plan are
the evaluations it made. The reference evaluates every node and rollout state it visits, as a straightforward
implementation would. Each configuration is compiled and run once before timing; times are medians of
`--repeats` calls ended by block_until_ready. The matmul throughput of the device is measured in the same run,
to say what fraction of it the search's network work reaches.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import statistics
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from results_io import write_json  # noqa: E402

import reference_mcts  # noqa: E402
from leaf_eval import add_kernel_args, flops_per_state, merge_runs, sa_tiling_label, use_kernel_args  # noqa: E402
from scene_inputs import K, S, make_inputs  # noqa: E402

from gp3jax.nets import get_config, pointnet2, prehensile, priority  # noqa: E402
from gp3jax.planning import config, pieces, pruning  # noqa: E402
from gp3jax.planning.config import DEFAULT_PIECES, PieceConfig, SearchConfig  # noqa: E402
from gp3jax.planning.scoring import evaluators, passes, phi as phi_mod, psi as psi_mod, psi_pieces  # noqa: E402
from gp3jax.planning.scoring.passes import PIECE_CAPACITY, PRUNE_CAPACITY  # noqa: E402
from gp3jax.planning.search import batching, search  # noqa: E402
from gp3jax.planning.search.base import Evaluator, PrehensileScorer, PriorityScorer, SearchInput  # noqa: E402
from gp3jax.runtime.provenance import device_name  # noqa: E402

DEFAULT_OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "plan_latency.json")


def _bench_scores(data, psi):
    """The oracle's table with the network's scores as a small perturbation, so that the plans are the oracle's
    while the network work is the network's."""
    return jnp.where(data.table > 0.5, 0.75, 0.25) + 1e-3 * (psi - 0.5)


def _bench_prehensile(params, data, removed, *, cfg, context, chunk, prune=None, split=None):
    return _bench_scores(data, psi_mod.network_prehensile(params, data.scene, removed, cfg=cfg, context=context,
                                                          chunk=chunk, prune=prune, split=split))


def _bench_prehensile_group(params, data, removed, *, cfg, context, chunk, prune=None, split=None):
    return _bench_scores(data, psi_mod.network_prehensile_group(params, data.scene, removed, cfg=cfg,
                                                                context=context, chunk=chunk, prune=prune,
                                                                split=split))


def _bench_root_cost(data, *, num_slots, margin):
    return psi_mod.pruned_root_cost(data.scene, num_slots, margin)


def _bench_priority(params, data, *, cfg, chunk, **node):
    phi = phi_mod.network_priority(params, data.scene, cfg=cfg, chunk=chunk, **node)
    return evaluators.oracle_priority(params, data, **node) + 1e-3 * jnp.tanh(phi)


def _bench_priority_group(params, data, *, removed, scores, present, target, live, cfg):
    phi = phi_mod.network_priority_group(params, data.scene, removed=removed, scores=scores, present=present,
                                         target=target, live=live, cfg=cfg)
    oracle = jax.vmap(lambda d, r, sc, pr, t: evaluators.oracle_priority(params, d, removed=r, scores=sc, present=pr,
                                                                         target=t))(data, removed, scores, present,
                                                                                    target)
    return oracle + 1e-3 * jnp.tanh(phi)


@functools.lru_cache(maxsize=32)
def bench_evaluator(cfg_name: str, mode: str, chunk: int | None = None, dtype: str = "float32",
                    num_pieces: int = 0, root_grouping: str = "pooled", priority_scoring: str = "live"
                    ) -> Evaluator:
    """chunk: ψ states of one scene evaluated at once, which bounds memory: the paper network holds about 16 MB
    of activations per state. Across the batch, the search scores its roots `SearchConfig.eval_states` states at
    a time (`search.score_roots`) and packs its node evaluations into calls of as many. dtype: the networks'
    compute dtype (NetConfig.compute_dtype). num_pieces: the widest object's pieces in the pair context
    (`pieces.from_count`: 0 for whole objects); the per-node mode scores whole objects, as the planner does.
    root_grouping: "pooled" (as the planner's evaluator does): score as many roots together as fit the largest call
    of one root's ψ scoring (`base.PrehensileScorer.root_states`), their live units in one list
    (`base.PrehensileScorer.group`); "call": as many, each in its own passes; "total": as fit all of one
    root's states. priority_scoring: "live" (as the planner's evaluator does): φ only on the slots the search
    reads, pooled over a call's nodes (`base.PriorityScorer.group`); "all": every slot of every node."""
    cfg = dataclasses.replace(get_config(cfg_name), compute_dtype=dtype)
    reuse = mode in ("reuse", "pruned")
    prune = pruning.DEFAULT_MARGIN if mode == "pruned" else None
    by_call = root_grouping in ("pooled", "call")
    pooled = prune is not None and root_grouping == "pooled"
    split = config.from_count(num_pieces) if reuse else None
    prehensile = PrehensileScorer(
        score=functools.partial(_bench_prehensile, cfg=cfg, context="pair" if reuse else "scene", chunk=chunk,
                                prune=prune, split=split),
        states=S * S * K, reuse=reuse,
        root_states=(passes.pair_call_states(S, K, chunk=chunk, pruned=prune is not None, split=split, pooled=pooled)
                     if reuse and by_call else 0),
        root_cost=(functools.partial(_bench_root_cost, num_slots=S, margin=prune)
                   if prune is not None and by_call else None),
        group=(functools.partial(_bench_prehensile_group, cfg=cfg, context="pair", chunk=chunk, prune=prune,
                                 split=split) if pooled else None),
    )
    priority = PriorityScorer(
        score=functools.partial(_bench_priority, cfg=cfg, chunk=None),
        states=passes.priority_share(S) if priority_scoring == "live" else S,
        group=(functools.partial(_bench_priority_group, cfg=cfg) if priority_scoring == "live" else None),
    )
    return Evaluator(prehensile=prehensile, priority=priority)


def pruned_psi_states(batch: list[SearchInput], num_pieces: int = 0, group: int = 1,
                      by_cost: bool = False, pooled: bool = False) -> np.ndarray:
    """ψ states [B] that the "pruned" mode scores for each scene of a batch whose roots are scored `group` scenes
    at a time (`batching.map_roots`; by_cost: grouped in order of `psi.pruned_root_cost`).

    Each scene's relevant ordered pair states run in passes of PRUNE_CAPACITY of its (pair, viewpoint) units (two
    states each), as many as the busiest scene of its group needs, or, pooled (`base.PrehensileScorer.group`),
    in as many passes of `passes.pair_pass_units` as the group's live states fill (each scene its share). Then the
    S x K states of each object alone, and the (piece, row) units (K states each) of the relevant rows of its
    widest object: in passes of PIECE_CAPACITY, as many as the busiest scene of its group needs, or, pooled, in as
    many passes of `passes.piece_pass_units` as the group's units fill."""
    a, b = np.triu_indices(S, 1)
    per_scene = len(a) * K
    piece_cap = passes.pass_units(PIECE_CAPACITY, num_pieces * S)
    piece_units, pair_live = (np.zeros(len(batch), int) for _ in range(2))
    for n, inp in enumerate(batch):
        d = inp.data.scene
        rel = np.asarray(pruning.relevant_pairs(d.cloud, d.front, d.views, S, *pruning.corridor_reach()))
        pair_live[n] = int(psi_mod.live_pair_states(rel).sum())  # psi.pruned_root_cost: what map_roots sorts by
        if num_pieces:
            split_at, live = pieces.split_slots(d.cloud, pruning.top_view(d.cloud, d.front), S,
                                                PieceConfig(num_pieces))
            rows = np.asarray(psi_pieces.piece_units(rel, split_at[0], live[0], S)).any(1)
            piece_units[n] = int(rows.sum()) * num_pieces
    # lax.map(batch_size=group) scores consecutive groups (of the scenes in order of cost, when sorted); a
    # remainder is a group of its own.
    order = np.argsort(pair_live, kind="stable") if by_cost and 1 < group < len(batch) else np.arange(len(batch))
    pair, piece = np.zeros(len(batch)), np.zeros(len(batch))
    for g in np.split(order, range(group, len(batch), group)):
        if pooled:
            cap = 2 * passes.pair_pass_units(len(g), per_scene)
            pair[g] = cap * -(-pair_live[g].sum() // cap) / len(g)
            if num_pieces:
                cap = passes.piece_pass_units(len(g), num_pieces * S)
                piece[g] = K * cap * -(-piece_units[g].sum() // cap) / len(g)
        else:
            cap = 2 * passes.pass_units(PRUNE_CAPACITY, per_scene)
            pair[g] = cap * -(-pair_live[g].max() // cap)
            piece[g] = piece_cap * K * -(-piece_units[g].max() // piece_cap)
    return pair + S * K + piece


def plan_digest(plan: Any) -> str:
    """Short hash of the planned object sequences and viewpoints of a (batch of) plan(s): equal digests, equal
    plans, so two runs of the same scenes and keys (other FPS, other chunking) can be compared for identity."""
    import hashlib

    h = hashlib.sha256()
    for name in ("objects", "views", "length", "target_view", "found"):
        if hasattr(plan, name):
            h.update(np.ascontiguousarray(np.asarray(getattr(plan, name))).tobytes())
    return h.hexdigest()[:16]


def timed(fn, repeats: int) -> float:
    jax.block_until_ready(fn())
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def matmul_tflops(n: int = 8192, dtype: str = "float32") -> float:
    """Measured TFLOP/s of an [n, n] @ [n, n] product in `dtype` (the compute dtype of the networks' grouped
    layers, so that bfloat16 runs are measured against bfloat16 matmuls), accumulating in float32."""
    a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32).astype(dtype)
    f = jax.jit(lambda x: jnp.matmul(x, x, preferred_element_type=jnp.float32))
    return 2 * n ** 3 / timed(lambda: f(a), 5) / 1e12


def save(path: str, runs: list[dict[str, Any]], peak: float, dtype: str = "float32") -> None:
    """Merge runs into the results file now, so that a run cut short keeps what it measured."""
    doc = merge_runs(path, runs, " ".join(["python"] + sys.argv),
                     key=("device", "config", "mode", "search", "batch", "num_points", "simulations", "fps",
                          "sa", "compute_dtype", "pieces", "packing_step", "root_group", "root_pooling",
                          "priority_scoring", "sa_tiling"))
    name = device_name() if dtype == "float32" else f"{device_name()} {dtype}"
    doc["matmul_tflops"] = {**doc.get("matmul_tflops", {}), name: round(peak, 2)}
    write_json(path, doc)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", nargs="+", default=["small", "paper"])
    ap.add_argument("--batches", nargs="+", type=int, default=[1, 64, 256, 1024])
    ap.add_argument("--modes", nargs="+", default=["reuse", "per-node"], choices=("reuse", "pruned", "per-node"))
    ap.add_argument("--per-node-batches", nargs="+", type=int, default=[1, 16],
                    help="batches for the per-node mode (it scores every node: far more work)")
    ap.add_argument("--max-states", type=int, default=0,
                    help="network states in flight at once (SearchConfig.eval_states; 0: its default): roots and "
                         "nodes are scored in calls of this many, and one scene's ψ in chunks of it when it is "
                         "less than the scene's S x S x K states")
    ap.add_argument("--points", type=int, default=1024)
    ap.add_argument("--simulations", type=int, default=32)
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--reference-scenes", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--max-seconds", type=float, default=1e9, help="skip the remaining configurations after this")
    ap.add_argument("--no-transpositions", action="store_true",
                    help="search without its transposition table (SearchConfig.transpositions), for comparison")
    ap.add_argument("--pieces", type=int, default=DEFAULT_PIECES.num,
                    help="pieces of the widest object in the reuse and pruned modes (0: whole objects)")
    ap.add_argument("--packing-step", type=int, default=SearchConfig.packing_step,
                    help="SearchConfig.packing_step: ratio of the node-evaluation call widths (0: one width, padded)")
    ap.add_argument("--priority-scoring", choices=("live", "all"), default="live",
                    help="φ only on the slots that the search reads, pooled over each call's nodes ('live', as the "
                         "planner does), or on every slot of every node ('all')")
    ap.add_argument("--root-grouping", choices=("pooled", "call", "total"), default="pooled",
                    help="scenes whose roots are scored together: as many as fit --max-states at the largest call "
                         "of one root's ψ scoring, in order of cost, their live units scored as one list ('pooled', "
                         "as the planner does) or each scene's in its own passes ('call'), or as many as fit all of a "
                         "root's ψ states ('total')")
    ap.add_argument("--time-roots", action="store_true",
                    help="also time the roots' ψ tables alone (search.score_roots) in the modes that score them once, "
                         "recorded as root_seconds")
    ap.add_argument("--out", default=DEFAULT_OUT)
    add_kernel_args(ap)
    args = ap.parse_args(argv)
    try:
        config.from_count(args.pieces)
        cfg = SearchConfig(num_simulations=args.simulations, transpositions=not args.no_transpositions,
                           eval_states=args.max_states or SearchConfig.eval_states,
                           packing_step=args.packing_step)
    except ValueError as e:
        ap.error(str(e))
    use_kernel_args(args)
    dtype = args.dtype
    start = time.perf_counter()
    inputs = make_inputs(args.scenes, args.points)
    peak = matmul_tflops(8192 if jax.devices()[0].platform == "gpu" else 2048, dtype)
    print(f"device {device_name()}: {dtype} matmul {peak:.1f} TFLOP/s", flush=True)
    runs: list[dict[str, Any]] = []
    for cfg_name in args.configs:
        net_cfg = get_config(cfg_name)
        params = {"psi": prehensile.init(jax.random.key(0), net_cfg), "phi": priority.init(jax.random.key(1), net_cfg)}
        fps = flops_per_state(net_cfg, "prehensile", args.points)
        # Sequential reference: per-node ψ and φ, Python tree, scenes one after another.
        ref_chunk = None if not args.max_states or args.max_states >= S * S * K else args.max_states
        ref_eval = reference_mcts.make_node_eval(bench_evaluator(cfg_name, "per-node", ref_chunk, dtype), cfg)
        jax.block_until_ready(ref_eval(params, inputs[0], jnp.zeros(S, bool)))
        t0 = time.perf_counter()
        ref_states = 0
        for inp in inputs[: args.reference_scenes]:
            _, evals = reference_mcts.plan(ref_eval, cfg, params, inp)
            ref_states += evals * (S * S * K + S)
        ref_s = (time.perf_counter() - t0) / args.reference_scenes
        print(f"{cfg_name}: reference {ref_s * 1e3:.1f} ms/plan, {ref_states / args.reference_scenes:.0f} states/plan",
              flush=True)
        for mode in args.modes:
            for b in (args.per_node_batches if mode == "per-node" else args.batches):
                if time.perf_counter() - start > args.max_seconds:
                    print("time budget spent: skipping the rest", flush=True)
                    break
                chunk = ref_chunk  # the search scores roots in groups of eval_states states (search.score_roots)
                num_pieces = args.pieces if mode != "per-node" else 0
                ev = bench_evaluator(cfg_name, mode, chunk, dtype, num_pieces, args.root_grouping,
                                     args.priority_scoring)
                root_group = batching.root_group(ev, cfg.eval_states, b)
                batched = jax.jit(functools.partial(search.search_batch, ev, cfg))
                single = jax.jit(lambda p, i, k, ev=ev: search.search(ev, cfg, p, i, k)[0])
                keys = jax.random.split(jax.random.key(0), b)
                if b == 1:
                    fn = lambda: single(params, inputs[0], keys[0])
                else:
                    batch = jax.tree.map(lambda *x: jnp.stack(x), *[inputs[i % len(inputs)] for i in range(b)])
                    fn = lambda: batched(params, batch, keys)
                try:
                    sec = timed(fn, args.repeats)
                except Exception as e:  # out of memory at the largest sizes: record and go on
                    print(f"{cfg_name} {mode} batch {b}: failed ({type(e).__name__}: {str(e)[:200]})", flush=True)
                    continue
                root_sec = None
                if args.time_roots and ev.prehensile.reuse:  # the roots' ψ tables alone, as the search scores them
                    roots = jax.jit(lambda p, i, ev=ev: search.score_roots(ev, cfg, p, i))
                    stacked = batch if b > 1 else jax.tree.map(lambda x: x[None], inputs[0])
                    root_sec = timed(lambda: roots(params, stacked), args.repeats)
                plan = jax.device_get(fn())
                evals = np.atleast_1d(plan.num_evaluations)
                psi_states = S * S * K
                if mode == "pruned":
                    psi_states = pruned_psi_states([inputs[i % len(inputs)] for i in range(b)], num_pieces, root_group,
                                                   ev.prehensile.root_cost is not None, ev.prehensile.group is not None)
                elif mode == "reuse":
                    psi_states += S * K * num_pieces  # every row of the widest object's column, from each view
                phi_states = np.atleast_1d(plan.num_priority_states)
                states = psi_states * (1 if ev.prehensile.reuse else evals) + phi_states
                states_per_plan = float(np.mean(states))
                run = dict(device=device_name(), config=cfg_name, mode=mode,
                           search="transpositions" if cfg.transpositions else "plain", batch=b, chunk=chunk,
                           eval_states=cfg.eval_states, num_objects=S,
                           num_viewpoints=K,
                           num_points=args.points, simulations=args.simulations,
                           latency_ms=round(sec * 1e3, 3),
                           batch_seconds=round(sec, 5),
                           root_seconds=None if root_sec is None else round(root_sec, 5),
                           scenes_per_s=round(b / sec, 3),
                           states_per_plan=round(states_per_plan, 1),
                           priority_states_per_plan=round(float(np.mean(phi_states)), 1), flops_per_state=fps,
                           network_tflops=round(b * states_per_plan * fps / sec / 1e12, 4),
                           fraction_of_matmul=round(b * states_per_plan * fps / sec / 1e12 / peak, 4),
                           matmul_tflops=round(peak, 2),
                           reference_ms_per_plan=round(ref_s * 1e3, 2),
                           speedup_vs_sequential=round((b / sec) / (1.0 / ref_s), 2), fps=pointnet2.impl("fps"),
                           sa=pointnet2.impl("sa"), sa_tiling=sa_tiling_label(),
                           compute_dtype=dtype, pieces=num_pieces, packing_step=cfg.packing_step,
                           root_group=root_group, root_pooling=ev.prehensile.group is not None,
                           priority_scoring=args.priority_scoring,
                           plan_digest=plan_digest(plan))
                runs.append(run)
                print(json.dumps(run), flush=True)
                save(args.out, [run], peak, dtype)
    print(f"wrote {len(runs)} runs to {args.out}")


if __name__ == "__main__":
    main()
