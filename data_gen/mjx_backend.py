"""The approach rollouts of `rollout` batched with MJX: thousands of (scene, j, k) rollouts from many scenes
stepped at once.

Scenes are grouped by structure (`mjx_structure`): one compiled MJX step per structure, with per-world Model
leaves for sizes and poses, so one batch holds rollouts of many scenes. Each world is simulated in canonical
object order (boxes first), padded with parked stand-ins to a few structures (`mjx_structure.padded_scene`), and
its results mapped back to the scene's slots. The motion is
`grasp_world.plan_approach`, the labels `rollout.labels_from_outcome`, the settled start state CPU MuJoCo's on the
same rollout world: both backends label the same way. The solo rollout of a collided approach runs in a world of
its target alone (`MjxRollouts.prepare_solo`), where CPU MuJoCo parks the other objects far away: the same
physics, without stepping a dozen idle bodies. With a neighbourhood (`data_gen.neighbourhood`) every approach
is stepped in a world of the objects it can reach, and again in full when a clean one reached a left-out object.
Worlds can be made ahead in other processes (`prepare_scene`, `scene_inputs`), so that the host's share of a
batch overlaps the device's stepping of the one before.

Shapes are kept few so that compilations stay few: trajectories are padded to `max_steps` (a call loops to its
longest trajectory), calls to one of four widths (`MjxRollouts._chunk_sizes`; the padding repeats the last
rollout), and a structure's rollouts are stepped in order of trajectory length. Compiled steps are cached per
(structure, step options, batch width) for the life of the process.

`impl="warp"` selects MJX's Warp implementation (`data_gen.mjx_warp`), whose worlds model round objects as
cylinder primitives (`ROUND_GEOM`), their CPU MuJoCo twins too; it needs the `warp` package (warp-lang; MJX
ships the MuJoCo Warp code) and raises RuntimeError here when it is missing. `impl="auto"` takes Warp where it is
installed and a GPU is present, JAX otherwise (`resolve_impl`).
"""

from __future__ import annotations

import collections
import dataclasses
import warnings
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from data_gen import mjx_jax, mjx_warp, samples
from data_gen.mjx_calls import Call, CallTimer
from data_gen.mjx_warp import IMPL_CHOICES, IMPLS, resolve_impl
from data_gen.neighbourhood import Neighbourhood, object_gaps, simulated_objects
from data_gen.mjx_structure import (STRUCTURE_BIN, UNSUPPORTED, StepOptions, WorldLeaves, build_mjx_rollout_model,
                                    canonical_scene, check_mjx_geoms, padded_scene, structure_key)
from data_gen.rollout import CpuRollouts, RolloutResult, labels_from_outcome, tilt_of
from data_gen.samples import SceneConfig
from gp3jax.perception import sensing
from gp3jax.execution.grasp_world import ApproachPlan, held_at_end, plan_approach
from gp3jax.types import SceneSpec

__all__ = ["MjxRollouts", "StepOptions", "scene_records", "build_mjx_rollout_model", "check_mjx_geoms",
           "UNSUPPORTED", "IMPLS", "IMPL_CHOICES", "resolve_impl"]
ROUND_GEOM = {"jax": "mesh", "warp": "cylinder"}
"""How each implementation's worlds model round objects (`world.ROUND_GEOMS`): MJX's JAX implementation as
prism meshes (it has no cylinder collisions), Warp as cylinder primitives, whose per-world size is a batched
Model leaf (a prism's vertices are not). A world's CPU MuJoCo twin (settling, fallbacks) uses the same."""
MAX_STEPS = 1024
"""Trajectory capacity (steps); the longest 12-object rollout plans take about 700. Longer plans grow it."""
MIN_WIDTH = 8
IN_FLIGHT = 2
"""Rollout calls launched and not yet collected at most (each holds its worlds' state on the device)."""


@dataclass
class PreparedWorld:
    """One scene made ready for MJX: the scene's object j is object slots[j] of the rollout world (canonical
    order, padded); `cpu` holds that world settled on CPU MuJoCo (start state, ids, plans); leaves are its
    per-world Model leaves (`mjx_structure.WorldLeaves.check`). A world of some of a prepared world's objects
    (`MjxRollouts.prepare_subset`) has `members`: the full world's slots of its objects, whose own slots are
    `slots`, in the same order."""

    scene: SceneSpec
    slots: np.ndarray
    cpu: CpuRollouts
    key: tuple
    leaves: list[np.ndarray]
    members: np.ndarray | None = None
    gaps: np.ndarray | None = None  # `neighbourhood.object_gaps` of the world, once a neighbourhood needs them
    plans: dict[tuple[int, int], ApproachPlan] = dataclasses.field(default_factory=dict)
    """`plan_approach` motions by (slot, viewpoint), made once (in the worker that prepared the world)."""

    def plan(self, j: int, k: int, angles: Sequence[float]) -> ApproachPlan:
        """The approach to slot j from viewpoint k (`grasp_world.plan_approach`), from the cache when made."""
        key = (int(j), int(k))
        if key not in self.plans:
            self.plans[key] = plan_approach(self.cpu.rm, key[0], key[1], angles)
        return self.plans[key]


@dataclass(frozen=True)
class RolloutJob:
    """One rollout of a batch: target slot j of prepared world `world` (an index into the call's prepared worlds),
    from viewpoint k."""

    world: int
    j: int
    k: int


@dataclass
class SceneWorlds:
    """The worlds that the rollouts of one scene may need (`MjxRollouts.prepare_scene`): its full world, the
    neighbourhood worlds of its jobs by their members (the full world's slots, ascending) and the solo world of
    each target by its slot."""

    full: PreparedWorld
    subsets: dict[tuple[int, ...], PreparedWorld]
    solos: dict[int, PreparedWorld]


class _WorldSet:
    """The prepared worlds of one `run_batch` call, in one list (a RolloutJob's `world` indexes it): taken from
    worlds made ahead where there are some, made here otherwise, each once."""

    def __init__(self, sim: "MjxRollouts", prepared: dict[int, SceneWorlds]) -> None:
        self.sim, self.prepared = sim, prepared
        self.worlds: list[PreparedWorld] = []
        self._ahead: dict[int, SceneWorlds] = {}  # full world index -> what was made ahead for its scene
        self._index: dict[tuple, int] = {}

    def _add(self, key: tuple, world: PreparedWorld) -> int:
        # A world made elsewhere may be of a structure new here: register it from its scene compiled here (an
        # unpickled MjModel gives MJX other static fields than a freshly compiled one).
        if (world.key, self.sim.impl, self.sim.options) not in _STRUCTURES:
            fresh = build_mjx_rollout_model(world.cpu.rm.scene, self.sim.options, self.sim.round_geom,
                                            self.sim.hand).model
            self.sim.structure(world.key, self.sim.options.solver_model(fresh))
        self._index[key] = len(self.worlds)
        self.worlds.append(world)
        return self._index[key]

    def full(self, scene: SceneSpec) -> int:
        key = ("full", id(scene))
        if key not in self._index:
            ahead = self.prepared.get(id(scene))
            w = self._add(key, ahead.full if ahead is not None else self.sim.prepare(scene))
            if ahead is not None:
                self._ahead[w] = ahead
        return self._index[key]

    def subset(self, world: int, members: tuple[int, ...]) -> int:
        key = ("subset", world, members)
        if key not in self._index:
            made = self._ahead[world].subsets.get(members) if world in self._ahead else None
            self._add(key, made or self.sim.prepare_subset(self.worlds[world], members, self.sim.neighbourhood.bin))
        return self._index[key]

    def solo(self, world: int, j: int) -> int:
        key = ("solo", world, j)
        if key not in self._index:
            made = self._ahead[world].solos.get(j) if world in self._ahead else None
            self._add(key, made or self.sim.prepare_solo(self.worlds[world], j))
        return self._index[key]


_STRUCTURES: dict[tuple, WorldLeaves] = {}
_STEPPERS: dict[tuple, Any] = {}
"""Process-wide caches keyed by (structure key, impl, step options): every MjxRollouts reuses the compiled
steps."""


class MjxRollouts(CallTimer):
    """Batched approach rollouts with MJX over many scenes (module docstring).

    batch_size: most worlds stepped at once; max_steps: trajectory capacity (steps); structure_bin: box and round
    counts are padded to multiples of it (1: every count mix is a structure of its own); options: solver and
    broad-phase settings of MJX's step (`StepOptions`; the default steps as CPU MuJoCo does); neighbourhood:
    step each rollout in a world of the objects it can reach (`data_gen.neighbourhood`), a rollout that
    reached beyond them again in the full world; None steps every rollout in its full world. compact (Warp):
    carry only a call's live worlds into narrower segments as its shortest rollouts end
    (`mjx_warp.segment_schedule`), none narrower than segment_width; the labels are the same either way.
    Its calls' time counters are `mjx_calls.CallTimer`'s."""

    def __init__(self, impl: str = "jax", batch_size: int = 1024, max_steps: int = MAX_STEPS,
                 angles: Sequence[float] = sensing.PAPER_VIEWPOINTS.angles,
                 devices: str | int | Sequence[Any] | None = None, structure_bin: int = STRUCTURE_BIN,
                 options: StepOptions = StepOptions(), neighbourhood: Neighbourhood | None = None,
                 hand: str = "box", compact: bool = True,
                 segment_width: int = mjx_warp.MIN_SEGMENT_WIDTH) -> None:
        from gp3jax.execution.grasp_world import check_hand
        from gp3jax.runtime.devices import local_devices

        super().__init__()
        impl = resolve_impl(impl)
        check_hand(hand)
        self.hand = hand
        if not isinstance(options, StepOptions):
            raise TypeError(f"options must be a data_gen.mjx_structure.StepOptions, got {type(options).__name__}")
        if neighbourhood is not None and not isinstance(neighbourhood, Neighbourhood):
            raise TypeError("neighbourhood must be a data_gen.neighbourhood.Neighbourhood or None, got "
                            f"{type(neighbourhood).__name__}")
        self.options, self.neighbourhood = options, neighbourhood
        if batch_size <= 0 or max_steps <= 0 or structure_bin <= 0:
            raise ValueError(f"batch_size, max_steps and structure_bin must be positive, got {batch_size}, "
                             f"{max_steps}, {structure_bin}")
        self.devices = local_devices(devices)
        if self.devices and impl == "warp":
            raise ValueError("impl='warp' steps on one device: leave devices unset")
        if self.devices and batch_size % (4 * len(self.devices)):
            raise ValueError(f"batch_size {batch_size} must be a multiple of 4 x {len(self.devices)} devices "
                             "(full and quarter batches are split evenly over the devices)")
        self.impl, self.batch_size, self.max_steps, self.structure_bin = impl, batch_size, max_steps, structure_bin
        self.compact, self.segment_width = bool(compact), int(segment_width)
        self.round_geom = ROUND_GEOM[impl]
        self.angles = tuple(angles)
        self.cpu_fallbacks = 0  # rollouts re-run on CPU MuJoCo because their contact budget filled up
        self.neighbourhood_rollouts = 0  # approach rollouts stepped in a neighbourhood world
        self.escaped_rollouts = 0  # of those, the ones that reached a left-out object and ran again in full
        self.bodies_stepped = 0  # object bodies (stand-ins included) of the approach rollouts' worlds, summed

    def host_settings(self) -> dict[str, Any]:
        """What another process needs to make the same worlds (`scene_inputs`): everything but the devices and the
        batch size, which only stepping reads."""
        return {"impl": self.impl, "max_steps": self.max_steps, "angles": self.angles, "hand": self.hand,
                "structure_bin": self.structure_bin, "options": self.options, "neighbourhood": self.neighbourhood}

    def structure(self, key: tuple, model: Any = None) -> WorldLeaves:
        """The shared model of a structure (made from `model`, an MjModel, when not cached yet)."""
        wl = _STRUCTURES.get((key, self.impl, self.options))
        if wl is None:
            if model is None:
                raise ValueError(f"no MJX model of structure {key} yet")
            wl = _STRUCTURES[(key, self.impl, self.options)] = WorldLeaves.from_model(key, model, self.impl)
        return wl

    def prepare(self, scene: SceneSpec) -> PreparedWorld:
        """A scene's canonical rollout world, settled, with its leaves. ValueError where MJX cannot take its geoms."""
        canon, perm = canonical_scene(scene)
        world, canon_slots = padded_scene(canon, self.structure_bin)
        rm = build_mjx_rollout_model(world, self.options, self.round_geom, self.hand)
        cpu = CpuRollouts(world, self.angles, rm=rm)  # settles the objects exactly as the CPU backend does
        key = structure_key(world, self.round_geom, self.hand)
        if self.impl == "warp":
            mjx_warp.check_structure(key)
        model = self.options.solver_model(rm.model)
        try:
            leaves = self.structure(key, model).check(model, f"scene seed {scene.seed}", self.impl)
        except NotImplementedError as e:
            raise ValueError(f"MJX cannot take the rollout world of scene seed {scene.seed}: {e}") from e
        return PreparedWorld(scene=scene, slots=canon_slots[np.argsort(perm)], cpu=cpu, key=key, leaves=leaves)

    def prepare_subset(self, world: PreparedWorld, members: Sequence[int], bin_size: int = 1) -> PreparedWorld:
        """The world of some objects of a prepared (full) world: the same objects, shelf and gripper, each at its
        settled pose there; members: their slots in `world` (ascending, so canonical order is kept); box and
        round counts padded to multiples of bin_size. What the others would have done is not simulated: see
        `data_gen.neighbourhood` for when that is safe."""
        members = np.asarray(members, np.int32)
        if members.size == 0 or np.any(np.diff(members) <= 0) or members[0] < 0 \
                or members[-1] >= world.cpu.rm.num_objects:
            raise ValueError(f"members must be ascending slots of the {world.cpu.rm.num_objects}-object world, "
                             f"got {members.tolist()}")
        full = world.cpu.rm
        sub = dataclasses.replace(full.scene, objects=tuple(full.scene.objects[i] for i in members), target=0)
        padded, slots = padded_scene(sub, bin_size)
        rm = build_mjx_rollout_model(padded, self.options, self.round_geom, self.hand)
        cpu = CpuRollouts(padded, self.angles, rm=rm)  # settles its stand-ins; the members' poses come from world
        cpu.start_as(world.cpu, members, slots)
        key = structure_key(padded, self.round_geom, self.hand)
        model = self.options.solver_model(rm.model)
        leaves = self.structure(key, model).check(
            model, f"objects {members.tolist()} of scene seed {world.scene.seed}", self.impl)
        return PreparedWorld(scene=world.scene, slots=slots, cpu=cpu, key=key, leaves=leaves, members=members)

    def prepare_solo(self, world: PreparedWorld, j: int) -> PreparedWorld:
        """The world of slot j of a prepared world alone (a structure of one object). A solo rollout here sees what
        CPU MuJoCo's `simulate(j, k, solo=True)` sees with the other objects parked far away, at a small fraction
        of the cost of stepping them."""
        return self.prepare_subset(world, [j])

    def _rungs(self) -> list[int]:
        """The widths a structure is stepped at, widest first: batch_size, its half, quarter and eighth, none
        narrower than MIN_WIDTH (at most four compilations a structure)."""
        return [self.batch_size >> i for i in range(4) if self.batch_size >> i >= MIN_WIDTH] or [self.batch_size]

    def _width(self, count: int) -> int:
        """Batch width for a call of `count` rollouts (at most batch_size): the narrowest rung that holds them."""
        return min(w for w in self._rungs() if w >= count)

    def _chunk_sizes(self, count: int) -> list[int]:
        """Rollouts a call for `count` rollouts of one structure: full batches, then rungs, so that padding
        (stepped worlds that label nothing) stays under an eighth of a call wherever the rungs allow it."""
        rungs, sizes = self._rungs(), []
        while count > 0:
            up = self._width(min(count, rungs[0]))
            fits = count <= up and (up * 7 <= count * 8 or up == rungs[-1])
            sizes.append(count if fits else max(w for w in rungs if w <= count))
            count -= sizes[-1]
        return sizes

    def _stepper(self, key: tuple, n: int) -> tuple[Any, Any, set]:
        """(jitted rollout, initial Data, compiled (width, max_steps) set) of a structure, made once a process."""
        from mujoco import mjx

        cache = (key, self.impl, self.options, self.devices) + ((self.compact, self.segment_width)
                                                                 if self.impl == "warp" else ())
        if cache not in _STEPPERS:
            wl = self.structure(key)
            if self.impl == "warp":  # its Data depends on the batch width: made per width by the stepper
                _STEPPERS[cache] = (mjx_warp.make_warp_stepper(wl, n, self.compact, self.segment_width), None,
                                    set())
            else:
                _STEPPERS[cache] = (mjx_jax.make_jax_stepper(wl, n, self.devices),
                                    mjx.make_data(wl.template, impl="jax"), set())
        return _STEPPERS[cache]

    def step_chunk(self, worlds: list[PreparedWorld], jobs: list[RolloutJob], n_steps: int | None = None,
                   plans: list[ApproachPlan] | None = None) -> tuple[list[ApproachPlan], tuple[np.ndarray, ...]]:
        """Step one chunk of jobs of one structure (at most batch_size; padded to its width by repeating the
        last job) for `n_steps` steps (default: to the end of the longest trajectory); `plans`: the jobs'
        `plan_approach` motions when already made.

        Returns the padded jobs' plans and the stepper's outputs as host arrays, [width, ...] each:
        touched_gripper, touched_target, xpos, xquat, hit_shelf, overflow (`mjx_jax.make_jax_stepper`)."""
        call = self._dispatch(worlds, jobs, n_steps, plans)
        return call.plans, self._collect(call)

    def _dispatch(self, worlds: list[PreparedWorld], jobs: list[RolloutJob], n_steps: int | None = None,
                  plans: list[ApproachPlan] | None = None) -> Call:
        """`step_chunk` up to the device: its inputs built and the call launched (JAX dispatches it
        asynchronously), not waited for. The host builds the next chunk's inputs while the device steps this one."""
        import jax.numpy as jnp

        key = worlds[jobs[0].world].key
        first = worlds[jobs[0].world].cpu
        fn, d0, compiled = self._stepper(key, first.rm.num_objects)
        width = self._width(len(jobs))
        padded = jobs + [jobs[-1]] * (width - len(jobs))
        if plans is None:
            plans = [worlds[jb.world].plan(jb.j, jb.k, self.angles) for jb in jobs]
        plans = list(plans) + [plans[-1]] * (width - len(jobs))
        longest = max(p.num_steps for p in plans)
        loop = longest if n_steps is None else min(n_steps, longest)  # the steps the call runs
        if longest > self.max_steps:
            self.max_steps = -(-longest // 256) * 256
        qpos, pos, quat, ctrl = self._inputs(worlds, padded, plans)
        model = self.structure(key).batched_model([worlds[jb.world].leaves for jb in padded])
        f32 = jnp.float32
        args = (model, d0, jnp.asarray(qpos, f32), jnp.asarray(pos, f32), jnp.asarray(quat, f32),
                jnp.asarray(ctrl, f32), jnp.asarray([p.num_steps for p in plans], jnp.int32),
                jnp.asarray([jb.j for jb in padded], jnp.int32), jnp.asarray(first.geom_slot),
                jnp.asarray(first.is_gripper), jnp.asarray(first.is_shelf), jnp.int32(loop))
        call = self._launch(fn, args, plans, width, loop, len(jobs))
        if call.fresh:
            compiled.add((width, self.max_steps))
        return call

    def _simulate(self, worlds: list[PreparedWorld], jobs: list[RolloutJob]) -> list[dict]:
        """Outcomes (canonical slots, as `CpuRollouts.simulate` returns them) of jobs of one structure."""
        return self._simulate_grouped(worlds, jobs)

    def _chunks(self, worlds: list[PreparedWorld], jobs: list[RolloutJob],
                idx: Sequence[int]) -> list[tuple[list[int], list[ApproachPlan]]]:
        """The calls that step jobs[idx] (all of one structure): (job indices, their plans) per call.

        Jobs are stepped in order of trajectory length, so that a call's loop (to its longest trajectory) wastes
        few steps on worlds that have ended; every world's outcome is its own, whatever shares its call."""
        motions = [worlds[jobs[i].world].plan(jobs[i].j, jobs[i].k, self.angles) for i in idx]
        order = np.argsort([p.num_steps for p in motions], kind="stable")
        calls, start = [], 0
        for size in self._chunk_sizes(len(idx)):
            sel, start = order[start:start + size], start + size
            calls.append(([int(idx[i]) for i in sel], [motions[i] for i in sel]))
        return calls

    def _finish(self, worlds: list[PreparedWorld], jobs: list[RolloutJob], ids: list[int], call: Call,
                out: list) -> None:
        """The outcomes of a dispatched call's jobs (job indices `ids`) into out."""
        by_g, by_t, xpos, xquat, hit, full = self._collect(call)
        for r, (i, p) in enumerate(zip(ids, call.plans)):
            jb = jobs[i]
            cpu = worlds[jb.world].cpu
            if full[r]:  # the contact budget may have dropped a touching contact: CPU MuJoCo decides
                self.cpu_fallbacks += 1
                out[i] = cpu.simulate(jb.j, jb.k)
                continue
            body = cpu.rm.object_body
            tt = by_t[r].copy()
            tt[jb.j] = False
            out[i] = dict(touched_gripper=by_g[r], touched_target=tt,
                          displacement=np.linalg.norm(xpos[r, body, :2] - cpu.xpos0[:, :2], axis=-1),
                          tilt=tilt_of(xquat[r, body]), held=held_at_end(xpos[r, body[jb.j]], p, p.mocap_pos[-1]),
                          hit_shelf=bool(hit[r]), end_xy=xpos[r, body, :2], end_xquat=xquat[r, body])

    def _inputs(self, worlds: list[PreparedWorld], jobs: list[RolloutJob],
                plans: list[ApproachPlan]) -> tuple[np.ndarray, ...]:
        """qpos [B, nq], mocap_pos [B, T, 3], mocap_quat [B, 4], ctrl [B, T, 2] (T = max_steps, padded with
        each trajectory's last step)."""
        b, t_max = len(jobs), self.max_steps
        qpos = np.stack([worlds[jb.world].cpu.qpos0 for jb in jobs])
        pos = np.zeros((b, t_max, 3))
        ctrl = np.zeros((b, t_max, 2))
        for r, (jb, p) in enumerate(zip(jobs, plans)):
            rm = worlds[jb.world].cpu.rm
            qpos[r, rm.finger_qpos] = rm.finger_pose(p.ctrl[0])
            qpos[r, rm.base_qpos:rm.base_qpos + 3] = p.mocap_pos[0]
            qpos[r, rm.base_qpos + 3:rm.base_qpos + 7] = p.mocap_quat
            pos[r, :p.num_steps], pos[r, p.num_steps:] = p.mocap_pos, p.mocap_pos[-1]
            ctrl[r, :p.num_steps], ctrl[r, p.num_steps:] = p.ctrl, p.ctrl[-1]
        return qpos, pos, np.stack([p.mocap_quat for p in plans]), ctrl

    def _simulate_grouped(self, worlds: list[PreparedWorld], jobs: list[RolloutJob]) -> list[dict]:
        """Outcomes of jobs of any structures, in job order: the calls of one structure after another, each
        launched before the one before it is collected (IN_FLIGHT calls at most), so that the device steps one
        call while the host builds the next one's inputs and reads the last one's outputs."""
        groups: dict[tuple, list[int]] = {}
        for i, jb in enumerate(jobs):
            groups.setdefault(worlds[jb.world].key, []).append(i)
        out: list[dict | None] = [None] * len(jobs)
        pending: collections.deque = collections.deque()
        for idx in groups.values():
            for ids, plans in self._chunks(worlds, jobs, idx):
                pending.append((ids, self._dispatch(worlds, [jobs[i] for i in ids], plans=plans)))
                if len(pending) >= IN_FLIGHT:
                    self._finish(worlds, jobs, *pending.popleft(), out)
        while pending:
            self._finish(worlds, jobs, *pending.popleft(), out)
        return out  # type: ignore[return-value]

    def _check_pair(self, scene: SceneSpec, j: int, k: int) -> None:
        if not 0 <= j < scene.num_objects:
            raise ValueError(f"object {j} is not a slot of a {scene.num_objects}-object scene")
        if not 0 <= k < len(self.angles):
            raise ValueError(f"viewpoint {k} is not one of the {len(self.angles)} viewpoints")

    def members(self, full: PreparedWorld, j: int, k: int) -> tuple[int, ...]:
        """Slots of a full world that the approach to its slot j from viewpoint k steps: its neighbourhood's
        (`neighbourhood.simulated_objects`), or all of them without a neighbourhood."""
        n = full.cpu.rm.num_objects
        if self.neighbourhood is None:
            return tuple(range(n))
        if full.gaps is None:  # the same for every (j, k) of the world: once
            full.gaps = object_gaps(full.cpu.rm.scene)
        return tuple(int(i) for i in np.flatnonzero(
            simulated_objects(full.cpu.rm.scene, j, k, self.neighbourhood, self.angles, gaps=full.gaps)))

    def prepare_scene(self, scene: SceneSpec, pairs: Sequence[tuple[int, int]]) -> SceneWorlds:
        """Every world that the rollouts of the scene's (j, k) pairs can need: its full world, their
        neighbourhood worlds and the solo world of every j. Made ahead of `run_batch` (in a worker process, by
        `scene_inputs`), so that the host's share overlaps the device's; pickles."""
        for j, k in pairs:
            self._check_pair(scene, j, k)
        full = self.prepare(scene)
        subsets, solos = {}, {}
        for j, k in pairs:
            jf = int(full.slots[j])
            members = self.members(full, jf, k)
            if len(members) < full.cpu.rm.num_objects and members not in subsets:
                subsets[members] = self.prepare_subset(full, members, self.neighbourhood.bin)
            if jf not in solos:
                solos[jf] = self.prepare_solo(full, jf)
            # The motions too: a solo world's object 0 is j itself, at the pose j's motion is planned from.
            solos[jf].plans[(0, int(k))] = full.plan(jf, k, self.angles)
        return SceneWorlds(full=full, subsets=subsets, solos=solos)

    def _approach(self, ws: "_WorldSet", jobs: list[RolloutJob]) -> list[dict]:
        """Outcomes of approach rollouts in their full worlds' slots: each stepped in its neighbourhood world when
        there is a neighbourhood, and again in its full world when it escaped (`neighbourhood.widen`); else all
        in their full worlds."""
        worlds = ws.worlds
        local = []
        for jb in jobs:
            full = worlds[jb.world]
            members = self.members(full, jb.j, jb.k)
            if len(members) == full.cpu.rm.num_objects:
                local.append(jb)
                continue
            w = ws.subset(jb.world, members)
            local.append(RolloutJob(world=w, j=int(worlds[w].slots[members.index(jb.j)]), k=jb.k))
        out = self._simulate_grouped(worlds, local)
        again = []
        for i, (jb, lj) in enumerate(zip(jobs, local)):
            self.bodies_stepped += worlds[lj.world].cpu.rm.num_objects
            if lj.world == jb.world:
                continue
            self.neighbourhood_rollouts += 1
            sub = worlds[lj.world]
            out[i] = worlds[jb.world].cpu.widen(jb.j, sub.members, sub.slots, out[i], self.neighbourhood.clearance)
            if out[i] is None:
                again.append(i)
        self.escaped_rollouts += len(again)
        self.bodies_stepped += sum(worlds[jobs[i].world].cpu.rm.num_objects for i in again)
        for i, o in zip(again, self._simulate_grouped(worlds, [jobs[i] for i in again])):
            out[i] = o
        return out

    def run_batch(self, jobs: Sequence[tuple[SceneSpec, int, int]],
                  prepared: dict[int, SceneWorlds] | None = None) -> list[RolloutResult]:
        """Rollouts of (scene, j, k) triples from any number of scenes, labelled as `CpuRollouts.run` does, in
        the scene's own slots. Scenes are grouped by structure and each group stepped in batches of up to
        batch_size worlds; the solo rollouts that collided approaches need run as a second batched pass, each in
        a world of its target alone (`prepare_solo`). prepared: worlds made ahead (`prepare_scene`), by id() of
        their scene objects in `jobs`; the others are made here."""
        if not jobs:
            return []
        ws = _WorldSet(self, prepared or {})
        main: list[RolloutJob] = []
        for scene, j, k in jobs:
            self._check_pair(scene, j, k)
            w = ws.full(scene)
            main.append(RolloutJob(world=w, j=int(ws.worlds[w].slots[j]), k=int(k)))
        first = self._approach(ws, main)
        collided = [i for i, (jb, o) in enumerate(zip(main, first))
                    if (o["touched_gripper"] & (np.arange(len(o["touched_gripper"])) != jb.j)).any()]
        solo_jobs = [RolloutJob(world=ws.solo(main[i].world, main[i].j), j=0, k=main[i].k) for i in collided]
        solo = dict(zip(collided, self._simulate_grouped(ws.worlds, solo_jobs))) if solo_jobs else {}
        results = []
        for i, ((_, j, _), jb, o) in enumerate(zip(jobs, main, first)):
            w = ws.worlds[jb.world]
            back = {name: np.asarray(o[name])[w.slots]
                    for name in ("touched_gripper", "touched_target", "displacement", "tilt")}
            s = solo.get(i, o)
            j = int(j)
            labels = labels_from_outcome(j, back["touched_gripper"], back["touched_target"], back["displacement"],
                                         back["tilt"], bool(s["held"]), bool(s["hit_shelf"]))
            results.append(RolloutResult(target=j, viewpoint=jb.k,
                                         touched=back["touched_gripper"] | back["touched_target"],
                                         displacement=back["displacement"], tilt=back["tilt"], held=bool(o["held"]),
                                         hit_shelf=bool(o["hit_shelf"]), labels=labels,
                                         touched_gripper=back["touched_gripper"]))
        if self.cpu_fallbacks:
            warnings.warn(f"{self.cpu_fallbacks} rollouts so far filled their MJX contact budget and ran on CPU "
                          "MuJoCo instead", RuntimeWarning, stacklevel=2)
        return results

    def run(self, scene: SceneSpec, pairs: Sequence[tuple[int, int]] | None = None) -> list[RolloutResult]:
        """Rollouts of the (j, k) pairs of one scene (all by default)."""
        if pairs is None:
            pairs = [(j, k) for j in range(scene.num_objects) for k in range(len(self.angles))]
        return self.run_batch([(scene, j, k) for j, k in pairs])


_HOST_SIMS: dict[tuple, MjxRollouts] = {}
"""A worker process's MjxRollouts per host settings (`MjxRollouts.host_settings`), for `scene_inputs`."""


def scene_inputs(seed: int, index: int, cfg: SceneConfig,
                 worlds: dict[str, Any] | None = None) -> dict[str, Any]:
    """The host-side part of a ψ scene record that needs no device: the scene, its (j, k) pairs (chosen exactly
    as the CPU backend chooses them), its cloud and, given `worlds` (an MjxRollouts' `host_settings()`), every
    world its rollouts can need (`prepare_scene`). Top-level so that worker processes can make them while the
    GPU steps the previous batch."""
    scene = samples.scene_for_index(seed, index, cfg)
    s = samples.scene_seed(seed, index)
    pairs = samples.choose_pairs(scene, len(sensing.PAPER_VIEWPOINTS.angles), cfg.pairs_per_scene,
                                 np.random.default_rng([int(s), 11]))
    cloud = samples.observe_cloud(scene, np.ones(scene.num_objects, bool), cfg, s)
    out = {"index": index, "scene": scene, "pairs": pairs, "cloud": cloud}
    if worlds is not None:
        out["worlds"] = prepare_scene_with(worlds, scene, pairs)
    return out


def prepare_scene_with(settings: dict[str, Any], scene: SceneSpec, pairs: Sequence[tuple[int, int]]) -> SceneWorlds:
    """`MjxRollouts.prepare_scene` by an MjxRollouts of these `host_settings()`, made once a process: what a
    worker process runs to make worlds ahead."""
    key = tuple(sorted((k, repr(v)) for k, v in settings.items()))
    if key not in _HOST_SIMS:
        _HOST_SIMS[key] = MjxRollouts(**settings)
    return _HOST_SIMS[key].prepare_scene(scene, pairs)


def scene_records(sim: MjxRollouts, seed: int, indices: Sequence[int], cfg: SceneConfig,
                  inputs: Sequence[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """ψ scene records (as `generate.scene_record` makes them) of many scenes, their rollouts run by MJX in one
    `run_batch` call. `inputs`: the scenes' `scene_inputs`, when made elsewhere (e.g. by a process pool)."""
    if inputs is None:
        inputs = [scene_inputs(seed, index, cfg) for index in indices]
    if [x["index"] for x in inputs] != list(indices):
        raise ValueError("scene inputs do not match the scene indices of the batch")
    if tuple(sim.angles) != tuple(sensing.PAPER_VIEWPOINTS.angles):
        raise ValueError("generated ψ data uses the paper's viewpoints: make the MjxRollouts with the default angles")
    if sim.hand != cfg.gripper:
        raise ValueError(f"the run labels with the {cfg.gripper!r} gripper but the MjxRollouts holds {sim.hand!r}")
    prepared = {id(x["scene"]): x["worlds"] for x in inputs if "worlds" in x}
    results = sim.run_batch([(x["scene"], j, k) for x in inputs for j, k in x["pairs"]], prepared=prepared)
    records, at = [], 0
    for x in inputs:
        scene, n = x["scene"], len(x["pairs"])
        arrays = samples.prehensile_records(scene, results[at:at + n], cfg.num_slots, gripper=cfg.gripper)
        at += n
        arrays["cloud"] = np.zeros(len(arrays["target"]), np.int32)
        records.append({"index": x["index"], "scenario": scene.scenario, "scene_seed": scene.seed,
                        "num_objects": scene.num_objects, "clouds": [x["cloud"]], "arrays": arrays})
    return records
