"""The batched rollout of a structure on MJX's JAX implementation (`MjxRollouts(impl="jax")`): every world a
vmapped `mjx.step` loop, its contacts read per world, on one device or sharded over several."""

from __future__ import annotations

from typing import Any

import numpy as np

from data_gen.mjx_structure import WorldLeaves


def make_jax_stepper(wl: WorldLeaves, n: int, devices: tuple = ()) -> Any:
    """The jitted, vmapped rollout of a structure: B worlds, each with its own Model leaves.

    Arguments: model (batched leaves [B, ...]), d0, qpos [B, nq], mocap_pos [B, T, 3], mocap_quat [B, 4],
    ctrl [B, T, 2], steps [B], target [B] (canonical slots), geom_slot / is_gripper / is_shelf [ngeom + 1],
    n_steps (loop length, the batch's longest trajectory). Returns touched_gripper [B, N], touched_target [B, N],
    xpos [B, nbody, 3], xquat [B, nbody, 4], hit_shelf [B], overflow [B] (contact budget full at some step)."""
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    def one(m, d0, qpos, mocap_pos, mocap_quat, ctrl, steps, target, geom_slot, is_gripper, is_shelf, n_steps):
        d = d0.replace(qpos=qpos, mocap_pos=mocap_pos[:1], mocap_quat=mocap_quat[None], ctrl=ctrl[0])
        d = mjx.forward(m, d)

        def body(t, carry):
            d, by_g, by_t, hit, full = carry
            nd = mjx.step(m, d.replace(mocap_pos=mocap_pos[t][None], ctrl=ctrl[t]))
            live = t < steps
            nd = jax.tree.map(lambda a, b: jnp.where(live, a, b), nd, d)
            c = nd._impl.contact
            on = (c.dist <= 0) & live
            a, b = c.geom[:, 0], c.geom[:, 1]
            sa, sb = geom_slot[a], geom_slot[b]
            ga, gb = is_gripper[a], is_gripper[b]
            by_g = by_g.at[jnp.where(ga & on, sb, jnp.where(gb & on, sa, n))].set(True)
            by_t = by_t.at[jnp.where((sa == target) & on, sb, jnp.where((sb == target) & on, sa, n))].set(True)
            hit = hit | jnp.any(on & ((ga & is_shelf[b]) | (gb & is_shelf[a])))
            full = full | (live & jnp.all(c.dist <= 0))
            return nd, by_g, by_t, hit, full

        z = jnp.zeros(n + 1, bool)
        d, by_g, by_t, hit, full = jax.lax.fori_loop(0, n_steps, body, (d, z, z, jnp.array(False), jnp.array(False)))
        return by_g[:n], by_t[:n], d.xpos, d.xquat, hit, full

    axes = (wl.in_axes(), None, 0, 0, 0, 0, 0, 0, None, None, None, None)
    batched = jax.vmap(one, in_axes=axes)
    if not devices:
        run = jax.jit(batched)
        stepper = lambda *args: run(*args)
        stepper.cache_size = run._cache_size  # compiled programs, so far
        stepper.world_steps = lambda steps, width, n_steps: width * n_steps  # every world, every step
        return stepper
    # Several devices: each steps its own slice of the worlds (worlds never interact), shared leaves replicated.
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    w, r = PartitionSpec("worlds"), PartitionSpec()
    model_spec = jax.tree_util.tree_unflatten(wl.treedef, [w if b else r for b in wl.batched])
    specs = (model_spec, r, w, w, w, w, w, w, r, r, r, r)
    mesh = Mesh(np.array(devices), ("worlds",))
    sharded = jax.jit(jax.shard_map(batched, mesh=mesh, in_specs=specs, out_specs=w, check_vma=False))
    placement = jax.tree.map(lambda spec: NamedSharding(mesh, spec), specs,
                             is_leaf=lambda x: isinstance(x, PartitionSpec))

    def run(*args):
        # The shared leaves live on one device (they were built there): lay every argument out on the mesh.
        return sharded(*jax.device_put(args, placement))

    run.cache_size = sharded._cache_size  # compiled programs, so far
    run.world_steps = lambda steps, width, n_steps: width * n_steps  # every world, every step
    return run
