"""Scene structures: which scenes can share one compiled MJX model, and the per-world fields that set them apart.

An MJX model compiles to code specialised on everything static in it: geom types, contact pairs and their
collision functions, mesh topologies, array shapes. Two scenes have the same *structure* when their rollout worlds
agree on all of that, i.e. when, in canonical object order (boxes first, then round objects, each in scene
order), they have the same sequence of geom types and round objects are modelled alike (prisms of the same
number of sides, or cylinder primitives: `world.ROUND_GEOMS`). Within a structure one compiled step serves every
world; what differs from world to world (object poses through qpos, box and cylinder sizes, prism vertices,
masses and inertias, bounding radii and boxes) is passed as batched Model leaves, the BATCHED_FIELDS, vmapped
with `in_axes` 0 as in domain randomisation. Every other leaf must equal the structure's template, which
`WorldLeaves.check` enforces (ValueError), so a batch never silently simulates the wrong geometry: each world's
numbers come from compiling that very scene with MuJoCo, the same compiler the CPU backend uses, so both
backends see the same geometry without any quantisation of sizes.

Contacts: the world has explicit pairs only (gripper-object, gripper-shelf, object-shelf and every object-object
pair: a per-scene neighbour list would make every scene its own structure). Pair friction, solref and solimp
are mixed from the two geoms as MuJoCo mixes them. MJX evaluates every pair every step and emits 4 contacts per
pair, most of them far apart; `contact_budget` keeps only the deepest ones (MJX's `max_contact_points`), which
shrinks the constraint solver several-fold. A world that fills its budget with touching contacts is flagged
(`overflow`) and re-run on CPU MuJoCo by the backend.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from data_gen.fields import parse_fields
from gp3jax.execution.grasp_world import RolloutModel, build_rollout_spec, compile_rollout_model
from gp3jax.world import model as world_mod
from gp3jax.types import ObjectSpec, SceneSpec

UNSUPPORTED = {mujoco.mjtGeom.mjGEOM_CYLINDER: "cylinder", mujoco.mjtGeom.mjGEOM_ELLIPSOID: "ellipsoid"}
"""Geom types MJX's JAX backend cannot collide with boxes and meshes (`mjx.ray` does not see cylinders
either): round objects must be convex meshes."""
SHELF_CONTACT = ("shelf_floor", "shelf_left", "shelf_right", "shelf_back")
OBJECT_RGBA = [0.2, 0.5, 0.9, 1.0]
"""Every object's colour in an MJX rollout world: Model.geom_rgba is shared across a batch's worlds."""
MODEL_NAME = "gp3_mjx_rollout"
"""One model name for every scene: names are static fields of an MJX model, so a per-scene name would make
every scene a structure of its own."""
BATCHED_FIELDS = ("qpos0", "qpos_spring", "body_pos", "body_quat", "body_ipos", "body_iquat", "body_mass",
                  "body_subtreemass", "body_inertia", "body_invweight0", "dof_invweight0", "dof_M0", "geom_size",
                  "geom_aabb", "geom_rbound", "geom_pos", "geom_quat", "stat", "_impl.mesh_convex")
"""Model leaves (dotted paths; a prefix covers its sub-fields) that vary with object sizes and poses."""
RAYCAST_ONLY_STATICS = ("mesh_vert", "mesh_normal", "mesh_face", "mesh_graph", "mesh_pos")
"""Static (compile-time) Model fields that only `put_model` and ray casting read, never stepping: a world may
differ from its template there, and the template's values are used for the treedef."""


FAST_CHECK_IGNORED = ("dof_length",) + RAYCAST_ONLY_STATICS
"""MjModel arrays that differ between worlds of one structure and that stepping never reads (neither MJX
implementation reads dof_length), which `WorldLeaves.fast_check` therefore does not compare."""
_OPTION_FIELDS = ("timestep", "iterations", "ls_iterations", "tolerance", "ls_tolerance", "jacobian", "cone",
                  "solver", "integrator", "impratio", "noslip_iterations")


def _shared_fields() -> tuple[str, ...]:
    """The MjModel array fields that `WorldLeaves.fast_check` compares (once a process)."""
    global _SHARED_FIELDS
    if _SHARED_FIELDS is None:
        m = mujoco.MjModel.from_xml_string("<mujoco/>")
        _SHARED_FIELDS = tuple(n for n in dir(m) if not n.startswith("_") and isinstance(getattr(m, n), np.ndarray)
                               and not is_batched(n) and n not in FAST_CHECK_IGNORED)
    return _SHARED_FIELDS


_SHARED_FIELDS: tuple[str, ...] | None = None


def check_mjx_geoms(model: mujoco.MjModel) -> None:
    """Raise ValueError naming the first collidable geom whose type MJX cannot take."""
    paired = set(model.pair_geom1.tolist()) | set(model.pair_geom2.tolist())
    for g in range(model.ngeom):
        collides = model.geom_contype[g] or model.geom_conaffinity[g] or g in paired
        if collides and int(model.geom_type[g]) in UNSUPPORTED:
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"#{g}"
            raise ValueError(f"geom {name!r} is a {UNSUPPORTED[int(model.geom_type[g])]} primitive: MJX's JAX "
                             "backend has no box-cylinder or cylinder-mesh collision; model it as a convex mesh")


def canonical_order(scene: SceneSpec) -> np.ndarray:
    """perm [N] int: canonical slot c holds the scene's object perm[c] (boxes first, then round, stable)."""
    return np.array(sorted(range(scene.num_objects), key=lambda i: bool(scene.objects[i].round)), np.int32)


def canonical_scene(scene: SceneSpec) -> tuple[SceneSpec, np.ndarray]:
    """The scene with its objects in canonical order, and the permutation (see `canonical_order`)."""
    perm = canonical_order(scene)
    inv = np.argsort(perm)
    return dataclasses.replace(scene, objects=tuple(scene.objects[i] for i in perm),
                               target=int(inv[scene.target])), perm


def structure_key(scene: SceneSpec, round_geom: str = "mesh", hand: str = "box") -> tuple:
    """What must agree for two scenes to share a compiled model: geom types in canonical order and, when there
    are round objects, how they are modelled (`world.ROUND_GEOMS`: 'mesh' prisms, with their number of sides,
    or 'cylinder' primitives), and the gripper (`grasp_world.HANDS`; the 2F-85's worlds end in "robotiq").
    Shapes of everything else follow from these."""
    rounds = tuple(bool(scene.objects[i].round) for i in canonical_order(scene))
    if not any(rounds):
        key: tuple = ("box", len(rounds), 0, 0)
    else:
        key = (round_geom, rounds.count(False), rounds.count(True), scene.sides if round_geom == "mesh" else 0)
    return key if hand == "box" else key + (hand,)


STRUCTURE_BIN = 4
"""Box and round counts are padded up to multiples of this with parked stand-ins (`padded_scene`): generated
scenes of 6-12 objects then fall into a handful of structures instead of some fifty, each one compilation."""


def parked_stand_in(round_: bool, k: int) -> ObjectSpec:
    """Stand-in object k of a padded world: far from the shelf, from the solo-rollout parking (`rollout.solo_park`,
    x >= 3) and from the other stand-ins; with no floor under it, it falls freely and touches nothing."""
    if round_:
        return ObjectSpec("cylinder", -3.0 - 0.5 * k, -3.0, 0.0, (0.03, 0.03), 0.12, round=True)
    return ObjectSpec("square", -3.0 - 0.5 * k, -3.5, 0.0, (0.04, 0.04), 0.12)


def padded_scene(canon: SceneSpec, bin_size: int = STRUCTURE_BIN) -> tuple[SceneSpec, np.ndarray]:
    """A canonical scene padded with parked stand-ins so that its box and round counts are multiples of
    `bin_size` (1: no padding), and slots [N] int32: where each canonical object sits in the padded scene
    (boxes, stand-in boxes, rounds, stand-in rounds: still canonical order)."""
    if bin_size < 1:
        raise ValueError(f"bin_size must be at least 1, got {bin_size}")
    rounds = [bool(o.round) for o in canon.objects]
    if rounds != sorted(rounds):
        raise ValueError("padded_scene takes a scene in canonical order (boxes first): see canonical_scene")
    nb, nr = rounds.count(False), rounds.count(True)
    pad_b, pad_r = -nb % bin_size, (-nr % bin_size if nr else 0)
    boxes, rnd = canon.objects[:nb], canon.objects[nb:]
    objects = (tuple(boxes) + tuple(parked_stand_in(False, k) for k in range(pad_b)) + tuple(rnd)
               + tuple(parked_stand_in(True, pad_b + k) for k in range(pad_r)))
    slots = np.r_[np.arange(nb), nb + pad_b + np.arange(nr)].astype(np.int32)
    return dataclasses.replace(canon, objects=objects, target=int(slots[canon.target])), slots


def contact_budget(num_objects: int) -> int:
    """Contacts kept per step (m): resting on the floor takes 4 per object; CPU MuJoCo's busiest step of
    12-object rollouts had 70 touching contacts."""
    return 8 * num_objects + 32


def _mixed_pair(spec: mujoco.MjSpec, g1: mujoco.MjsGeom, g2: mujoco.MjsGeom) -> None:
    """An explicit contact pair with the parameters MuJoCo would mix from the two geoms (equal solmix)."""
    pair = spec.add_pair(geomname1=g1.name, geomname2=g2.name)
    f1, f2 = np.asarray(g1.friction), np.asarray(g2.friction)
    pair.condim = max(int(g1.condim), int(g2.condim))
    pair.friction = [max(f1[0], f2[0]), max(f1[0], f2[0]), max(f1[1], f2[1]), max(f1[2], f2[2]), max(f1[2], f2[2])]
    pair.solref = ((np.asarray(g1.solref) + np.asarray(g2.solref)) / 2).tolist()
    pair.solimp = ((np.asarray(g1.solimp) + np.asarray(g2.solimp)) / 2).tolist()


@dataclass(frozen=True)
class StepOptions:
    """How MJX steps a rollout world, where it may differ from CPU MuJoCo's defaults (None: the model's own).

    iterations / ls_iterations / tolerance: the constraint solver's caps on Newton and line-search iterations
    and its convergence tolerance. Batched, MJX's solver loops run until the slowest world of the batch has
    converged, so these bound every step's cost by its hardest world; CPU MuJoCo keeps the model's (100 / 50 /
    1e-8). max_geom_pairs: MJX's broad phase keeps only this many pairs of each collision function group, the
    nearest by bounding-sphere gap (an approximation: a touching pair beyond them is missed).
    max_contact_points: the contact budget (default `contact_budget`); a world that fills it is re-run on CPU."""

    iterations: int | None = None
    ls_iterations: int | None = None
    tolerance: float | None = None
    max_geom_pairs: int | None = None
    max_contact_points: int | None = None

    def __post_init__(self) -> None:
        for name in ("iterations", "ls_iterations", "max_geom_pairs", "max_contact_points"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1):
                raise ValueError(f"StepOptions.{name} must be a positive integer or None, got {v!r}")
        t = self.tolerance
        if t is not None and (isinstance(t, bool) or not isinstance(t, (int, float)) or not 0 < t < 1):
            raise ValueError(f"StepOptions.tolerance must be a number in (0, 1) or None, got {t!r}")

    @staticmethod
    def parse(text: str) -> "StepOptions":
        """Options from comma-separated fields, 'iterations=8,tolerance=1e-6' ('' or 'default': none set)."""
        return StepOptions(**parse_fields(text, StepOptions, "MJX step options", ("tolerance",)))

    def describe(self) -> str:
        """The inverse of `parse`: the fields that are set ('default' when none is)."""
        fields = [f"{f.name}={getattr(self, f.name)}" for f in dataclasses.fields(self)
                  if getattr(self, f.name) is not None]
        return ",".join(fields) or "default"

    def solver_model(self, model: mujoco.MjModel) -> mujoco.MjModel:
        """`model`, or a copy of it with the solver settings applied (the CPU model itself is never changed)."""
        if self.iterations is None and self.ls_iterations is None and self.tolerance is None:
            return model
        import copy

        m = copy.copy(model)
        if self.iterations is not None:
            m.opt.iterations = int(self.iterations)
        if self.ls_iterations is not None:
            m.opt.ls_iterations = int(self.ls_iterations)
        if self.tolerance is not None:
            m.opt.tolerance = float(self.tolerance)
        return m


def build_mjx_rollout_model(scene: SceneSpec, options: StepOptions = StepOptions(),
                            round_geom: str = "mesh", hand: str = "box") -> RolloutModel:
    """The rollout world of a scene (in its own object order) with explicit contact pairs only, the contact
    budget (module docstring) and the broad-phase cap of `options`; round objects as `round_geom`
    (`world.ROUND_GEOMS`). Prism worlds are checked for the geom types of MJX's JAX implementation (ValueError);
    cylinder worlds are for CPU MuJoCo and MJX's Warp implementation."""
    spec = build_rollout_spec(scene, round_geom=round_geom, hand=hand)
    spec.modelname = MODEL_NAME
    geoms = {g.name: g for g in spec.geoms}
    objects = [geoms[f"object_{k}"] for k in range(scene.num_objects)]
    gripper = [g for g in spec.geoms if g.group == world_mod.GRIPPER_GROUP]
    shelf = [geoms[n] for n in SHELF_CONTACT]
    for g in spec.geoms:
        g.contype, g.conaffinity = 0, 0
    for o in objects:  # colour (large objects are grey) is never read when stepping: one keeps one structure
        o.rgba = OBJECT_RGBA
    for o in objects:
        for other in gripper + shelf:
            _mixed_pair(spec, other, o)
    for g in gripper:
        for s in shelf:
            _mixed_pair(spec, g, s)
    for a in range(len(objects)):
        for b in range(a + 1, len(objects)):
            _mixed_pair(spec, objects[a], objects[b])
    budget = contact_budget(scene.num_objects) if options.max_contact_points is None else options.max_contact_points
    spec.add_numeric(name="max_contact_points", data=[float(budget)])
    if options.max_geom_pairs is not None:
        spec.add_numeric(name="max_geom_pairs", data=[float(options.max_geom_pairs)])
    rm = compile_rollout_model(spec, scene, hand=hand)
    if round_geom == "mesh":
        check_mjx_geoms(rm.model)
    return rm


def _field(path: Any) -> str:
    """'geom_size' or '_impl.mesh_convex' from a jax key path."""
    import jax

    return jax.tree_util.keystr(path).lstrip(".").split("[")[0]


def is_batched(field: str) -> bool:
    return any(field == f or field.startswith(f + ".") for f in BATCHED_FIELDS)


@dataclass
class WorldLeaves:
    """The leaves of one structure's MJX model, split into shared and per-world ones.

    template: the structure's MJX model on the default device (its shared leaves are used as they are);
    batched [L] bool: which of the flattened leaves vary per world; names [L]: their dotted paths."""

    key: tuple
    template: Any
    treedef: Any
    batched: list[bool]
    names: list[str]
    host_leaves: list[np.ndarray]
    mj_model: Any = None  # the MjModel the template was made from (Warp makes its Data from it)
    fast: bool | None = None  # whether `fast_check` gives `put_check`'s leaves (None: not known yet)

    @staticmethod
    def from_model(key: tuple, model: mujoco.MjModel, impl: str = "jax") -> "WorldLeaves":
        import jax
        from mujoco import mjx

        template = mjx.put_model(model, impl=impl)
        flat, treedef = jax.tree_util.tree_flatten_with_path(template)
        names = [_field(p) for p, _ in flat]
        return WorldLeaves(key=key, template=template, treedef=treedef, batched=[is_batched(n) for n in names],
                           names=names, host_leaves=[np.asarray(x) for _, x in flat], mj_model=model)

    def in_axes(self) -> Any:
        """The vmap in_axes tree of the model: 0 for per-world leaves, None for shared ones."""
        import jax

        return jax.tree_util.tree_unflatten(self.treedef, [0 if b else None for b in self.batched])

    def check(self, model: mujoco.MjModel, what: str, impl: str = "jax") -> list[np.ndarray]:
        """The per-world leaves of `model` (host arrays, one per batched leaf), after checking that it has this
        structure. Raises ValueError naming the first static field, shape or shared leaf that differs.

        On Warp the leaves are read from the MjModel's own arrays (`fast_check`, about 1 ms) once the first
        world of the structure has shown that they equal what `mjx.put_model` gives (about 130 ms a world on the
        host, most of a scene's preparation before)."""
        if impl == "warp" and self.mj_model is not None:
            if self.fast is None:
                slow = self.put_check(model, what, impl)
                fast = self.fast_check(model, what)
                self.fast = fast is not None and len(fast) == len(slow) and all(
                    a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b) for a, b in zip(fast, slow))
                return slow
            if self.fast:
                return self.fast_check(model, what)
        return self.put_check(model, what, impl)

    def fast_check(self, model: mujoco.MjModel, what: str) -> list[np.ndarray] | None:
        """`check` from the MjModel alone: every array field of `model` outside BATCHED_FIELDS and
        FAST_CHECK_IGNORED must equal the template's MjModel (ValueError naming the first that differs), and the
        batched leaves are its fields cast to the template leaves' dtypes and shapes. None where a batched leaf
        has no MjModel field of its name (the JAX implementation's `_impl.mesh_convex`)."""
        ref = self.mj_model
        for name in _shared_fields():
            a, b = getattr(model, name), getattr(ref, name)
            if a.shape != b.shape:
                raise ValueError(f"{what} does not have the structure {self.key} of this MJX batch: "
                                 f"MjModel.{name} has shape {a.shape}, not {b.shape}")
            if not np.array_equal(a, b):
                raise ValueError(f"{what} differs from the structure {self.key} of this MJX batch in "
                                 f"MjModel.{name}, which the batch shares across worlds")
        for name in _OPTION_FIELDS:
            if getattr(model.opt, name) != getattr(ref.opt, name):
                raise ValueError(f"{what} differs from the structure {self.key} of this MJX batch in opt.{name}")
        out = []
        for name, batched, leaf in zip(self.names, self.batched, self.host_leaves):
            if not batched:
                continue
            src = getattr(model.stat, name[5:], None) if name.startswith("stat.") else getattr(model, name, None)
            if src is None:
                return None
            out.append(np.asarray(src, leaf.dtype).reshape(leaf.shape))
        return out

    def put_check(self, model: mujoco.MjModel, what: str, impl: str = "jax") -> list[np.ndarray]:
        """`check` through `mjx.put_model`: the leaves as MJX makes them."""
        import jax
        from mujoco import mjx

        with jax.default_device(jax.devices("cpu")[0]):
            m = mjx.put_model(model, impl=impl)
        m = m.replace(**{f: getattr(self.template, f) for f in RAYCAST_ONLY_STATICS})
        if impl == "jax":
            m = m.tree_replace({"_impl.geom_rbound_hfield": self.template._impl.geom_rbound_hfield})
        leaves, treedef = jax.tree_util.tree_flatten(m)
        try:
            same = treedef == self.treedef
        except ValueError:  # Warp's model holds arrays as static metadata (its kinematic tree): leaves decide
            same = treedef.num_leaves == self.treedef.num_leaves
        if not same:
            raise ValueError(f"{what} does not have the structure {self.key} of this MJX batch: its compiled "
                             "model differs in static fields (geom types, contact pairs, meshes)")
        out = []
        for name, batched, ref, leaf in zip(self.names, self.batched, self.host_leaves, leaves):
            leaf = np.asarray(leaf)
            if leaf.shape != ref.shape:
                raise ValueError(f"{what} does not have the structure {self.key} of this MJX batch: "
                                 f"Model.{name} has shape {leaf.shape}, not {ref.shape}")
            if batched:
                out.append(leaf)
            elif not np.array_equal(leaf, ref):
                raise ValueError(f"{what} differs from the structure {self.key} of this MJX batch in Model.{name}, "
                                 "which the batch shares across worlds")
        return out

    def batched_model(self, per_world: list[list[np.ndarray]]) -> Any:
        """The model with each batched leaf stacked over worlds ([B, ...]) and the template's shared leaves."""
        import jax
        import jax.numpy as jnp

        cols = iter(zip(*per_world))
        tmpl = jax.tree_util.tree_leaves(self.template)
        leaves = [jnp.asarray(np.stack(next(cols))) if b else t for b, t in zip(self.batched, tmpl)]
        return jax.tree_util.tree_unflatten(self.treedef, leaves)
