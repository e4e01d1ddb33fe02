"""The batched rollout of a structure on MJX's Warp implementation (`MjxRollouts(impl="warp")`).

It returns what the JAX implementation's stepper returns (`mjx_backend._make_stepper`), from the same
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


def make_warp_stepper(wl: Any, n: int) -> Any:
    """The jitted rollout of a structure on Warp, with `mjx_backend._make_stepper`'s arguments (d0 unused:
    Warp's Data depends on the batch width and is made per width here) and outputs."""
    import jax
    import jax.numpy as jnp
    from mujoco import mjx
    from mujoco.mjx.warp import types as warp_types

    batched_data = warp_types._BATCH_DIM["Data"]  # per-world Data fields; the rest are shared pools
    model_axes = [0 if b else None for b in wl.batched]
    rows = row_budget(n)  # Warp's njmax, and the count past which a world is flagged
    datas: dict[int, tuple[Any, list]] = {}

    def data_for(width: int) -> tuple[Any, list]:
        if width not in datas:
            budget = contact_budget(n)  # per world, as the JAX path keeps; the pool holds the batch's
            d = mjx.make_data(wl.mj_model, impl="warp", naconmax=width * budget, njmax=rows)
            flat, _ = jax.tree_util.tree_flatten_with_path(d)
            per_world = [bool(batched_data.get(_field(p).rsplit(".", 1)[-1])) for p, _ in flat]  # e.g. contact__dist
            d = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(d), [
                jnp.broadcast_to(x, (width,) + x.shape) if b else jnp.asarray(x)
                for (_, x), b in zip(flat, per_world)])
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

    def _loop(model, d, qpos, mocap_pos, mocap_quat, ctrl, steps, target, geom_slot, is_gripper, is_shelf,
              n_steps):
        width = qpos.shape[0]
        d_axes = datas[width][1]
        forward, step = leafwise(mjx.forward, d_axes), leafwise(mjx.step, d_axes)
        d = d.replace(qpos=qpos, mocap_pos=mocap_pos[:, :1], mocap_quat=mocap_quat[:, None], ctrl=ctrl[:, 0])
        d = forward(model, d)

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

        z = jnp.zeros((width, n + 1), bool)
        init = (d, z, z, jnp.zeros(width, bool), jnp.array(False), jnp.zeros(width, bool), d.xpos, d.xquat)
        _, by_g, by_t, hit, full, rows_full, xpos, xquat = jax.lax.fori_loop(0, n_steps, body, init)
        return by_g[:, :n], by_t[:, :n], xpos, xquat, hit, full | rows_full

    def flat_loop(m_leaves, d_leaves, qpos, *args):
        d_def = jax.tree_util.tree_structure(datas[qpos.shape[0]][0])
        model = jax.tree_util.tree_unflatten(wl.treedef, m_leaves)
        return _loop(model, jax.tree_util.tree_unflatten(d_def, d_leaves), qpos, *args)

    # Leaves in, not pytrees: Warp's Model keeps arrays as static metadata, which jit's cache cannot compare.
    run = jax.jit(flat_loop)

    def stepper(model, d0, qpos, *args):
        del d0
        d, _ = data_for(int(qpos.shape[0]))
        return run(jax.tree_util.tree_leaves(model), jax.tree_util.tree_leaves(d), qpos, *args)

    return stepper

