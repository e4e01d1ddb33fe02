"""Where an MJX approach-rollout step spends its time, and what the step options (`StepOptions`) buy.

  python benchmarks/mjx_profile.py --batch 1024 --steps 200           # on a GPU: the default variants
  python benchmarks/mjx_profile.py --batch 8 --steps 20 --variants default collision --out /tmp/prof.json
  python benchmarks/mjx_profile.py --impl warp --mix scenarios --variants default iterations=8

One chunk of `--batch` rollouts of a datagen structure (`--mix`: `datagen_throughput.MIXES`, all 84 (j, k) pairs of
each scene; of the three scenarios mixed, the scenes of their commonest structure), on MJX's JAX or Warp
implementation (`--impl`), is stepped `--steps` steps (the approach, where contacts start) once per variant:

  default                        MJX as `MjxRollouts` steps it by default (CPU MuJoCo's solver settings);
  iterations=I,ls_iterations=L   solver caps; max_geom_pairs=K a broad-phase cap (any `StepOptions` fields);
  collision                      kinematics and collision detection alone, the gripper placed on its path
                                 (no dynamics): the collision stage's share of a step.

Each row: the first call's seconds (compiling), the timed call's milliseconds a step and world-steps a second,
and, for dynamics variants, how far its outcome after `--steps` steps is from the default's: the fraction of worlds
whose touched sets (by the gripper, by the target) and shelf hit are identical, and the largest object
displacement difference (m). Writes benchmarks/results/mjx_profile.json (format: docs/results_format.md).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from results_io import write_json  # noqa: E402

from benchmarks.datagen_throughput import MIXES, _jobs, sample_scenes  # noqa: E402
from gp3jax.execution.grasp_world import plan_approach  # noqa: E402
from gp3jax.runtime import provenance  # noqa: E402

DEFAULT_VARIANTS = ["default", "collision", "iterations=8", "tolerance=1e-6", "max_geom_pairs=16",
                    "max_contact_points=64"]


def parse_variant(text: str):
    """'default', 'collision' or `StepOptions.parse` fields ('iterations=8,ls_iterations=4')."""
    from data_gen.mjx_structure import StepOptions

    return StepOptions() if text == "collision" else StepOptions.parse(text)


def _collision_stepper(sim, worlds, jobs):
    """A jitted function stepping only kinematics and collision along each job's path; returns it and its
    arguments. The gripper is placed where its mount is (the weld's target) and the fingers at their targets."""
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    key = worlds[jobs[0].world].key
    wl = sim.structure(key)
    rm = worlds[jobs[0].world].cpu.rm
    plans = [plan_approach(worlds[jb.world].cpu.rm, jb.j, jb.k, sim.angles) for jb in jobs]
    qpos, pos, quat, ctrl = sim._inputs(worlds, jobs, plans)
    d0 = mjx.make_data(wl.template, impl=sim.impl)
    base, fingers = rm.base_qpos, jnp.asarray(rm.finger_qpos)

    def one(m, qpos, mocap_pos, mocap_quat, ctrl, n_steps):
        def body(t, touching):
            q = qpos.at[base:base + 3].set(mocap_pos[t]).at[base + 3:base + 7].set(mocap_quat)
            q = q.at[fingers].set(ctrl[t])
            d = mjx.collision(m, mjx.kinematics(m, d0.replace(qpos=q)))
            return touching + jnp.sum(d._impl.contact.dist <= 0)

        return jax.lax.fori_loop(0, n_steps, body, jnp.int32(0))

    fn = jax.jit(jax.vmap(one, in_axes=(wl.in_axes(), 0, 0, 0, 0, None)))
    model = wl.batched_model([worlds[jb.world].leaves for jb in jobs])
    f32 = jnp.float32
    args = (model, jnp.asarray(qpos, f32), jnp.asarray(pos, f32), jnp.asarray(quat, f32), jnp.asarray(ctrl, f32))
    return fn, args


def profile_variant(name: str, batch: int, steps: int, scene_list: list, impl: str = "jax"
                    ) -> tuple[dict, tuple | None]:
    """Step one chunk of `batch` jobs of `scene_list` with the variant (module docstring), twice; the row and, for
    dynamics variants, the outputs."""
    import jax

    from data_gen import mjx_backend

    sim = mjx_backend.MjxRollouts(batch_size=batch, options=parse_variant(name), impl=impl)
    worlds = [sim.prepare(s) for s in scene_list]
    index = {id(s): i for i, s in enumerate(scene_list)}
    jobs = [mjx_backend.RolloutJob(world=index[id(s)], j=int(worlds[index[id(s)]].slots[j]), k=k)
            for s, j, k in _jobs(scene_list, batch)]
    row = {"variant": name, "impl": impl, "batch": batch, "steps": steps, "jax_device": str(jax.devices()[0])}
    if name == "collision":
        fn, args = _collision_stepper(sim, worlds, jobs)
        times = []
        for _ in range(2):
            t0 = time.perf_counter()
            np.asarray(fn(*args, steps))
            times.append(time.perf_counter() - t0)
        out = None
    else:
        times, out = [], None
        for _ in range(2):
            t0 = time.perf_counter()
            _, out = sim.step_chunk(worlds, jobs, n_steps=steps)
            times.append(time.perf_counter() - t0)
        row["overflow_fraction"] = float(np.mean(out[5]))
    row.update(first_call_seconds=times[0], seconds=times[1], ms_per_step=times[1] / steps * 1e3,
               world_steps_per_second=batch * steps / times[1])
    return row, out


def compare(out: tuple, ref: tuple) -> dict:
    """How far a variant's outputs are from the default's (module docstring)."""
    by_g, by_t, xpos, _, hit, _ = out
    rg, rt, rx, _, rh, _ = ref
    same = np.all(by_g == rg, axis=1) & np.all(by_t == rt, axis=1) & (hit == rh)
    return {"identical_outcomes": float(np.mean(same)),
            "max_position_difference": float(np.max(np.abs(xpos - rx)))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--steps", type=int, default=200, help="steps of each rollout (from the approach's start)")
    p.add_argument("--variants", nargs="+", default=DEFAULT_VARIANTS)
    p.add_argument("--workers", type=int, default=os.cpu_count())
    p.add_argument("--impl", choices=("jax", "warp"), default="jax", help="MJX implementation (MjxRollouts.impl)")
    p.add_argument("--mix", choices=sorted(MIXES), default="table1", help="the 12-object mix of the scenes")
    p.add_argument("--max-seconds", type=float, default=0.0, help="skip the remaining variants after this long")
    p.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                                 "mjx_profile.json"))
    args = p.parse_args(argv)
    if args.batch < 1 or args.steps < 1:
        p.error("--batch and --steps must be positive")
    for v in args.variants:
        try:
            parse_variant(v)
        except ValueError as e:
            p.error(str(e))
    if args.impl == "warp" and "collision" in args.variants:
        p.error("the collision variant steps the JAX implementation's stages; drop it with --impl warp")
    start = time.perf_counter()
    need = -(-args.batch // 84)
    if MIXES[args.mix] is None:  # several structures: the chunk takes scenes of the commonest one
        from data_gen import mjx_backend, mjx_structure as ms

        def key(scene):
            world, _ = ms.padded_scene(ms.canonical_scene(scene)[0])
            return ms.structure_key(world, mjx_backend.ROUND_GEOM[args.impl])

        pool = sample_scenes(3 * need, args.workers, mix=args.mix)
        keys = [key(sc) for sc in pool]
        common = max(set(keys), key=keys.count)
        scene_list = [sc for sc, k in zip(pool, keys) if k == common]
        scene_list = (scene_list * need)[:need]  # a rare shortfall repeats scenes (other (j, k) pairs follow)
    else:
        scene_list = sample_scenes(need, args.workers, mix=args.mix)
    info = provenance.stamp([sys.executable] + sys.argv)
    runs, ref = [], None
    for v in args.variants:
        if args.max_seconds and time.perf_counter() - start > args.max_seconds:
            print(f"skipping {v}: --max-seconds {args.max_seconds:.0f} passed", flush=True)
            continue
        row, out = profile_variant(v, args.batch, args.steps, scene_list, args.impl)
        if v == "default":
            ref = out
        elif out is not None and ref is not None:
            row.update(compare(out, ref))
        row["device"], row["mix"] = info["device"], args.mix
        runs.append(row)
        print(json.dumps(row), flush=True)
        write_json(args.out, {**info, "runs": runs})
    return 0


if __name__ == "__main__":
    sys.exit(main())
