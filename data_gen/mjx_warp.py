"""The batched rollout of a structure on MJX's Warp implementation (`MjxRollouts(impl="warp")`).

It returns what the JAX implementation's stepper returns (`mjx_jax.make_jax_stepper`), from the same
inputs, but Warp keeps its state differently, so the loop is built differently:

- Warp's contacts are one pool shared by every world of a call (`contact__*` fields, `contact__worldid` saying
  whose each is, `nacon` how many are live), not B per-world arrays. The touched flags are therefore scattered
  from the pool once per step, over the whole batch, instead of inside a per-world vmap. A pool that fills up
  (`nacon >= naconmax`) may have dropped a contact of any world, so every world of that call is flagged
  `overflow` and re-run on CPU MuJoCo, as a full JAX contact budget is. Each world's constraint rows are
  capped at `row_budget`; Warp drops the rows past it but keeps counting them (`nefc`), so a world whose count
  passes the cap is flagged `overflow` alone.
- Only the per-world fields (`mujoco.mjx.warp.types._BATCH_DIM`) are vmapped; the pools stay unbatched. A
  world that has ended keeps stepping on its last controls instead of being frozen (a select over the whole
  state would batch the pools); its outcome is read at its own last step, so it is the same.
- Model leaves per world are those the JAX path batches; Warp reads per-world sizes and poses from them. Mesh
  vertices are not among the fields Warp batches, so worlds with prism meshes of different sizes cannot share
  one call: round objects are cylinder primitives here (`mjx_backend.ROUND_GEOM`), whose radius and half-height
  are `geom_size`, a batched leaf; Warp's narrow phase collides them with boxes and with each other.
  `check_structure` refuses prism structures with a clear error.
- The pool holds `contact_budget(n)` contacts per world of the call and each world `row_budget(n)` rows, both
  from the structure's object count (stand-ins included): a world's resting contacts (4 per box, up to 5 per
  cylinder on the floor) and the approach's fit well inside, and the rare world past them is re-run on CPU.
"""

from __future__ import annotations

import importlib.util
from typing import Any

from data_gen.mjx_structure import _field, contact_budget

IMPLS = ("jax", "warp")
"""MJX implementations a rollout batch can step on."""
IMPL_CHOICES = ("auto",) + IMPLS
WARP_INSTALL = "pip install -e '.[warp]'"


def warp_available() -> bool:
    """Whether the package warp-lang (module `warp`) is installed."""
    return importlib.util.find_spec("warp") is not None


def resolve_impl(impl: str) -> str:
    """The implementation an `IMPL_CHOICES` name selects: 'auto' is 'warp' where warp-lang is installed and JAX's
    default backend is a GPU, 'jax' otherwise. ValueError for an unknown name; RuntimeError, saying how to
    install it, when 'warp' is asked for without warp-lang."""
    if impl not in IMPL_CHOICES:
        raise ValueError(f"unknown MJX implementation {impl!r}: expected one of {IMPL_CHOICES}")
    if impl == "auto":
        if not warp_available():
            return "jax"
        import jax

        return "warp" if jax.default_backend() == "gpu" else "jax"
    if impl == "warp" and not warp_available():
        raise RuntimeError("MJX impl 'warp' needs the package warp-lang, which is not installed: "
                           f"{WARP_INSTALL}, or use impl='jax'")
    return impl


ROWS_PER_CONTACT = 4
"""Constraint rows of a pyramidal condim-3 contact (2 (condim - 1)): a world's rows are its contact budget's."""


def row_budget(num_objects: int) -> int:
    """Constraint rows kept per world (Warp's njmax): ROWS_PER_CONTACT for each contact of its budget."""
    return ROWS_PER_CONTACT * contact_budget(num_objects)


def check_structure(key: tuple) -> None:
    """ValueError unless a structure (`mjx_structure.structure_key`) can run batched on Warp: boxes and cylinder
    primitives, whose sizes are per-world Model leaves. Prism meshes are refused: Warp shares mesh vertices
    across the worlds of a call, so prisms of per-world sizes cannot share one."""
    if key[0] not in ("box", "cylinder"):
        raise ValueError(f"MJX's Warp implementation cannot batch the structure {key}: its round objects are "
                         "prism meshes of per-world sizes, and Warp shares mesh vertices across the worlds of a "
                         "call. Model round objects as cylinder primitives (MjxRollouts(impl='warp') does)")


SEGMENT_LEVELS = 4
"""Widths a Warp call narrows through as its worlds end (`make_warp_stepper`): its own, half, quarter, eighth."""
MIN_SEGMENT_WIDTH = 64
"""No segment narrower than this: below it a step costs about the same at any width."""


def segment_schedule(steps: Any, width: int, levels: int = SEGMENT_LEVELS,
                     min_width: int = MIN_SEGMENT_WIDTH) -> list[tuple[int, int, int]]:
    """How a call of `width` worlds with trajectory lengths `steps` [width] (ascending: the backend sorts a call's
    rollouts by length) narrows as its worlds end: (live width, first step, end step) per segment. Segment i
    steps the last w_i worlds, w_i = width >> i, from the step at which every world before them has ended; a
    segment that would be empty is left out. One segment of the whole width when levels is 1."""
    import numpy as np

    steps = np.asarray(steps)
    end = int(steps.max()) if len(steps) else 0
    widths = [width >> i for i in range(max(levels, 1)) if (width >> i) >= min_width or i == 0]
    out, t = [], 0
    for i, w in enumerate(widths):
        nxt = widths[i + 1] if i + 1 < len(widths) else None
        # This segment lasts until every world the next one leaves out has ended (to the end, for the last).
        stop = end if nxt is None else min(end, max(t, int(steps[:width - nxt].max())))
        if stop > t or (not out and nxt is None):
            out.append((w, t, stop))
        t = stop
        if t >= end:
            break
    if out and out[-1][2] < end:  # the narrowest segment runs to the end
        w, a, _ = out[-1]
        out[-1] = (w, a, end)
    return out


def make_warp_stepper(wl: Any, n: int, compact: bool = True, min_width: int = MIN_SEGMENT_WIDTH) -> Any:
    """The rollout of a structure on Warp, with `mjx_jax.make_jax_stepper`'s arguments (d0 unused: Warp's Data
    depends on the batch width and is made per width here) and outputs.

    compact: as the worlds of a call end (shortest first: the backend sorts them by trajectory length), carry
    only the live ones into narrower segments (`segment_schedule`), so that ended worlds stop costing steps.
    Each segment is a jitted loop of one width, compiled once per width and shared by every call that passes
    through that width; a world's outcome is the same as in one loop of the whole width (worlds never interact:
    a segment's state is the live worlds' slice of the last one's, its contact pool made anew). min_width: the
    narrowest segment."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from mujoco import mjx
    from mujoco.mjx.warp import types as warp_types

    batched_data = warp_types._BATCH_DIM["Data"]  # per-world Data fields; the rest are shared pools
    model_axes = [0 if b else None for b in wl.batched]
    rows = row_budget(n)  # Warp's njmax, and the count past which a world is flagged
    datas: dict[int, tuple[Any, list]] = {}

    def data_for(width: int) -> tuple[Any, list]:
        """A `width`-world Data: its shared pools sized for the width, its per-world fields those of one world
        (broadcast over the worlds inside `_start`, so that no width keeps a batch of them), and the vmap axes."""
        if width not in datas:
            budget = contact_budget(n)  # per world, as the JAX path keeps; the pool holds the batch's
            d = mjx.make_data(wl.mj_model, impl="warp", naconmax=width * budget, njmax=rows)
            flat, _ = jax.tree_util.tree_flatten_with_path(d)
            per_world = [bool(batched_data.get(_field(p).rsplit(".", 1)[-1])) for p, _ in flat]  # e.g. contact__dist
            d = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(d), [jnp.asarray(x) for _, x in flat])
            datas[width] = d, [0 if b else None for b in per_world]
        return datas[width]

    def leafwise(fn: Any, d_axes: list) -> Any:
        """fn(model, data) vmapped over the worlds, on flat leaf lists: the axes are lists of 0 / None, which
        vmap takes where the pytree prefixes of Warp's Data (static array metadata) do not compare."""
        def flat(m_leaves, d_leaves, d_def):
            m = jax.tree_util.tree_unflatten(wl.treedef, m_leaves)
            return jax.tree_util.tree_leaves(fn(m, jax.tree_util.tree_unflatten(d_def, d_leaves)))

        def call(model, d):
            d_leaves, d_def = jax.tree_util.tree_flatten(d)
            out = jax.vmap(lambda ml, dl: flat(ml, dl, d_def), in_axes=(model_axes, d_axes), out_axes=d_axes)(
                jax.tree_util.tree_leaves(model), d_leaves)
            return jax.tree_util.tree_unflatten(d_def, out)

        return call

    def _start(m_leaves, d_leaves, qpos, mocap_pos, mocap_quat, ctrl):
        """The worlds' Data at step 0 (qpos, first controls, forward) and empty outputs."""
        width = qpos.shape[0]
        d_def, d_axes = jax.tree_util.tree_structure(datas[width][0]), datas[width][1]
        model = jax.tree_util.tree_unflatten(wl.treedef, m_leaves)
        d_leaves = [jnp.broadcast_to(x, (width,) + x.shape) if ax == 0 else x for x, ax in zip(d_leaves, d_axes)]
        d = jax.tree_util.tree_unflatten(d_def, d_leaves)
        d = d.replace(qpos=qpos, mocap_pos=mocap_pos[:, :1], mocap_quat=mocap_quat[:, None], ctrl=ctrl[:, 0])
        d = leafwise(mjx.forward, d_axes)(model, d)
        z = jnp.zeros((width, n + 1), bool)
        outs = (z, z, jnp.zeros(width, bool), jnp.array(False), jnp.zeros(width, bool), d.xpos, d.xquat)
        return jax.tree_util.tree_leaves(d), outs

    def _segment(m_leaves, d_leaves, outs, mocap_pos, mocap_quat, ctrl, steps, target, geom_slot, is_gripper,
                 is_shelf, t0, t1):
        """Steps [t0, t1) of `width` worlds (the call's live ones), their outputs carried on."""
        del mocap_quat
        width = steps.shape[0]
        d_def, d_axes = jax.tree_util.tree_structure(datas[width][0]), datas[width][1]
        model = jax.tree_util.tree_unflatten(wl.treedef, m_leaves)
        step = leafwise(mjx.step, d_axes)

        def body(t, carry):
            d, by_g, by_t, hit, full, rows_full, xpos, xquat = carry
            d = d.replace(mocap_pos=jax.lax.dynamic_index_in_dim(mocap_pos, t, 1),
                          ctrl=jax.lax.dynamic_index_in_dim(ctrl, t, 1, keepdims=False))
            d = step(model, d)
            im = d._impl
            pool = im.contact__dist.shape[0]
            nacon = jnp.reshape(im.nacon, (-1,))[0]
            w = jnp.clip(im.contact__worldid, 0, width - 1)
            on = (jnp.arange(pool) < nacon) & (im.contact__dist <= 0) & (t < steps)[w]
            a, b = im.contact__geom[:, 0], im.contact__geom[:, 1]
            sa, sb = geom_slot[a], geom_slot[b]
            ga, gb = is_gripper[a], is_gripper[b]
            by_g = by_g.at[w, jnp.where(ga & on, sb, jnp.where(gb & on, sa, n))].set(True)
            tw = target[w]
            by_t = by_t.at[w, jnp.where((sa == tw) & on, sb, jnp.where((sb == tw) & on, sa, n))].set(True)
            shelf = on & ((ga & is_shelf[b]) | (gb & is_shelf[a]))
            hit = hit.at[jnp.where(shelf, w, width)].set(True, mode="drop")
            full = full | (nacon >= pool)
            rows_full = rows_full | ((jnp.reshape(im.nefc, (width, -1))[:, 0] > rows) & (t < steps))
            end = (t == steps - 1)[:, None, None]
            return (d, by_g, by_t, hit, full, rows_full, jnp.where(end, d.xpos, xpos),
                    jnp.where(end, d.xquat, xquat))

        d = jax.tree_util.tree_unflatten(d_def, d_leaves)
        carry = jax.lax.fori_loop(t0, t1, body, (d,) + tuple(outs))
        return jax.tree_util.tree_leaves(carry[0]), carry[1:]

    # Leaves in, not pytrees: Warp's Model keeps arrays as static metadata, which jit's cache cannot compare.
    start, segment = jax.jit(_start), jax.jit(_segment)

    def narrow(m_leaves, d_leaves, outs, per_world_args, keep):
        """The last `keep` worlds: their slices of the per-world Model and Data leaves, outputs and inputs; the
        shared Data pools of a `keep`-wide Data."""
        pools = jax.tree_util.tree_leaves(data_for(keep)[0])
        cut = lambda x: x[x.shape[0] - keep:]
        m = [cut(x) if b else x for x, b in zip(m_leaves, wl.batched)]
        d = [cut(x) if ax == 0 else p for x, p, ax in zip(d_leaves, pools, datas[keep][1])]
        outs = tuple(o if o.ndim == 0 else cut(o) for o in outs)
        return m, d, outs, [cut(x) for x in per_world_args]

    def stepper(model, d0, qpos, mocap_pos, mocap_quat, ctrl, steps, target, geom_slot, is_gripper, is_shelf,
                n_steps):
        del d0
        width = int(qpos.shape[0])
        host_steps = np.minimum(np.asarray(steps), int(n_steps))
        schedule = segment_schedule(host_steps, width, SEGMENT_LEVELS if compact else 1, min_width)
        d, _ = data_for(width)
        m_leaves = jax.tree_util.tree_leaves(model)
        d_leaves, outs = start(m_leaves, jax.tree_util.tree_leaves(d), qpos, mocap_pos, mocap_quat, ctrl)
        args = [mocap_pos, mocap_quat, ctrl, steps, target]
        done: list[tuple] = []  # outputs of the worlds each narrowing left behind, in world order
        live = width
        for w, t0, t1 in schedule:
            if w < live:
                data_for(w)
                done.append(tuple(o if o.ndim == 0 else o[:live - w] for o in outs))
                m_leaves, d_leaves, outs, args = narrow(m_leaves, d_leaves, outs, args, w)
                live = w
            d_leaves, outs = segment(m_leaves, d_leaves, outs, *args, geom_slot, is_gripper, is_shelf,
                                     jnp.int32(t0), jnp.int32(t1))
        by_g, by_t, hit, full, rows_full, xpos, xquat = join(done, outs)
        return by_g[:, :n], by_t[:, :n], xpos, xquat, hit, full | rows_full

    stepper.cache_size = lambda: start._cache_size() + segment._cache_size()  # compiled programs, so far
    stepper.world_steps = lambda steps, width, n_steps: sum(  # what a call steps: worlds x steps, per segment
        w * (t1 - t0) for w, t0, t1 in segment_schedule(np.minimum(steps, n_steps), width,
                                                         SEGMENT_LEVELS if compact else 1, min_width))
    return stepper


def join(done: list[tuple], outs: tuple) -> tuple:
    """A compacted call's outputs over all its worlds (`make_warp_stepper`): the parts each narrowing left
    behind, then the last segment's; a full contact pool in any segment flags every world (a contact of any of
    them may have been dropped)."""
    import jax.numpy as jnp

    full = outs[3]
    for p in done:
        full = full | p[3]
    cat = lambda i: jnp.concatenate([p[i] for p in done] + [outs[i]]) if done else outs[i]
    by_g, by_t, hit, rows_full, xpos, xquat = (cat(i) for i in (0, 1, 2, 4, 5, 6))
    return by_g, by_t, hit, full, rows_full, xpos, xquat
