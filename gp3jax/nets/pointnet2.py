"""PointNet++ (single-scale grouping) building blocks in pure JAX, for one cloud at a time.

Every function here takes one cloud: `xyz: [M, 3]` metres, `feat: [M, C]` point features and `valid: [M]` bool,
and is vmapped over a leading batch axis by its callers (`apply_batched`). Padded / removed points are carried
along with `valid = False` and never influence an output:

* farthest point sampling only picks valid points while any remain unpicked;
* ball query only returns valid points;
* max pooling masks invalid group members with -inf, and a group without a valid member pools to 0.

The networks are plain ReLU MLPs without batch norm: batch statistics would couple the states of one vmapped
tree-search batch (the value of a leaf would depend on its siblings) and need running averages in the params.

Parameters are nested dicts of float32 arrays: `{"sa1": {"mlp0": {"w": [Cin, Cout], "b": [Cout]}, ...}, "sa2":
..., "sa3": ..., "head": {"fc0": ..., ...}}`.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
from dataclasses import dataclass
from typing import Any, Callable

import jax
import jax.numpy as jnp

from gp3jax.nets.layers import grouped_mlp_pool, masked_max_pool
from gp3jax.perception.pointcloud import transform

Params = dict[str, Any]


@dataclass(frozen=True)
class SAConfig:
    """One sampled set-abstraction level: `npoint` FPS centroids, ball radius in metres, group size, MLP widths."""

    npoint: int
    radius: float
    nsample: int
    mlp: tuple[int, ...]


COMPUTE_DTYPES = ("float32", "bfloat16")


@dataclass(frozen=True)
class NetConfig:
    """Sizes of ψ and φ: two sampled SA levels, a group-all SA level, and one FC head per network.

    Hashable, so it can be a static argument of `jax.jit`.

    in_features:   per-point features after xyz (1: the paper's 1 / 0 / -1 object feature).
    normalize_xyz: divide the relative xyz of a group by the ball radius, so the first layer sees O(1) inputs
                   whatever the scene scale (metres here, a unit sphere in the reference).
    compute_dtype: "float32" or "bfloat16": the dtype of the grouped layers after the first one and of the
                   group-all level, where nearly all the work and activation memory is. The first layer (on
                   absolute xyz, where bfloat16 would lose the centimetres that matter inside a ball), sampling and
                   the head stay float32. How the weights are run, not what they are: not stored in weight files,
                   and files load under either.
    """

    name: str
    sa1: SAConfig
    sa2: SAConfig
    global_mlp: tuple[int, ...]
    prehensile_fc: tuple[int, ...]
    priority_fc: tuple[int, ...]
    in_features: int = 1
    normalize_xyz: bool = True
    compute_dtype: str = "float32"

    def __post_init__(self) -> None:
        for sa in (self.sa1, self.sa2):
            if sa.npoint <= 0 or sa.nsample <= 0 or not sa.mlp or min(sa.mlp) <= 0:
                raise ValueError(f"bad set-abstraction sizes {sa}")
            if not sa.radius > 0:
                raise ValueError(f"ball radius must be positive, got {sa.radius}")
        for name in ("global_mlp", "prehensile_fc", "priority_fc"):
            sizes = getattr(self, name)
            if not sizes or min(sizes) <= 0:
                raise ValueError(f"{name} must be non-empty positive widths, got {sizes}")
        if self.prehensile_fc[-1] != 1 or self.priority_fc[-1] != 1:
            raise ValueError("the last FC layer of each head must have width 1")
        if self.in_features < 0:
            raise ValueError(f"in_features must be >= 0, got {self.in_features}")
        if self.compute_dtype not in COMPUTE_DTYPES:
            raise ValueError(f"compute_dtype must be one of {COMPUTE_DTYPES}, got {self.compute_dtype!r}")

    @property
    def point_dim(self) -> int:
        """Last dimension of the input points: xyz + features."""
        return 3 + self.in_features

    @property
    def dtype(self) -> Any:
        """`compute_dtype` as a JAX dtype."""
        return jnp.dtype(self.compute_dtype)

    def to_json(self) -> str:
        """The sizes as JSON (what a weight file stores: `compute_dtype` is left out)."""
        d = dataclasses.asdict(self)
        del d["compute_dtype"]
        return json.dumps(d, sort_keys=True)

    @staticmethod
    def from_json(text: str) -> "NetConfig":
        d = json.loads(text)
        sa = lambda s: SAConfig(int(s["npoint"]), float(s["radius"]), int(s["nsample"]),
                                tuple(int(c) for c in s["mlp"]))
        return NetConfig(
            name=str(d["name"]),
            sa1=sa(d["sa1"]),
            sa2=sa(d["sa2"]),
            global_mlp=tuple(int(c) for c in d["global_mlp"]),
            prehensile_fc=tuple(int(c) for c in d["prehensile_fc"]),
            priority_fc=tuple(int(c) for c in d["priority_fc"]),
            in_features=int(d.get("in_features", 1)),
            normalize_xyz=bool(d.get("normalize_xyz", True)),
        )


PAPER = NetConfig(
    name="paper",
    # PointNet++ SSG classification sizes; radii 0.2 / 0.4 of a unit sphere scaled to a ~0.6 m shelf scene.
    sa1=SAConfig(npoint=512, radius=0.04, nsample=32, mlp=(64, 64, 128)),
    sa2=SAConfig(npoint=128, radius=0.08, nsample=64, mlp=(128, 128, 256)),
    global_mlp=(256, 512, 1024),
    prehensile_fc=(512, 256, 1),
    priority_fc=(512, 256, 128, 1),
)

SMALL = NetConfig(
    name="small",
    # Fewer, wider balls than PAPER so 128 / 32 centroids still cover the scene.
    sa1=SAConfig(npoint=128, radius=0.05, nsample=16, mlp=(32, 32, 64)),
    sa2=SAConfig(npoint=32, radius=0.10, nsample=16, mlp=(64, 64, 128)),
    global_mlp=(128, 256),
    prehensile_fc=(128, 64, 1),
    priority_fc=(128, 64, 32, 1),
)

CONFIGS = {"paper": PAPER, "small": SMALL}


def get_config(name: str) -> NetConfig:
    """The named config ("paper" or "small")."""
    if name not in CONFIGS:
        raise ValueError(f"unknown network config {name!r}; known: {sorted(CONFIGS)}")
    return CONFIGS[name]


# ---------------------------------------------------------------------------------------------------------------
# Sampling and grouping


IMPLS = ("auto", "xla", "pallas")
_impl = {"fps": os.environ.get("GP3JAX_FPS", "auto"), "sa": os.environ.get("GP3JAX_SA", "auto")}
"""How two stages run: "fps" (`farthest_point_sample`: `fps_kernel` or a `lax.fori_loop`) and "sa" (the grouped
layers and pool of a sampled level: `sa_kernel` or XLA ops)."""


def set_impl(stage: str, name: str) -> None:
    """Choose how `stage` ("fps" or "sa") runs: "xla" (plain JAX, any backend), "pallas" (its GPU kernel; on
    other backends through the Pallas interpreter, for tests) or "auto" (pallas on a GPU, xla elsewhere), the
    default (or $GP3JAX_FPS / $GP3JAX_SA; their speed: docs/performance.md). Read when a function is traced:
    functions jit-compiled before the change keep what they were traced with. Both choices give the same results
    (up to float rounding in "sa")."""
    if stage not in _impl:
        raise ValueError(f"unknown stage {stage!r}; choose one of {sorted(_impl)}")
    if name not in IMPLS:
        raise ValueError(f"unknown implementation {name!r} for {stage}; choose one of {IMPLS}")
    _impl[stage] = name


def impl(stage: str) -> str:
    """The implementation `stage` ("fps" or "sa") traces now: "xla" or "pallas" ("auto" resolved)."""
    name = _impl[stage]
    if name not in IMPLS:
        raise ValueError(f"GP3JAX_{stage.upper()}={name!r} is not one of {IMPLS}")
    if name == "auto":
        return "pallas" if jax.default_backend() == "gpu" else "xla"
    return name


def _interpret() -> bool:
    return jax.default_backend() != "gpu"


def farthest_point_sample(xyz: jax.Array, valid: jax.Array, npoint: int) -> tuple[jax.Array, jax.Array]:
    """Farthest point sampling of `npoint` centroid indices among the valid points.

    xyz: [M, 3] metres; valid: [M] bool. Starts from the first valid point, then repeatedly takes the valid,
    not yet chosen point farthest from the chosen set (ties: lowest index). Once every valid point is chosen
    the remaining slots repeat the first chosen index and are marked invalid. Runs as `impl("fps")` says.

    Returns idx [npoint] int32 and centroid validity [npoint] bool.
    """
    if impl("fps") == "pallas":
        from gp3jax.nets import fps_kernel  # Pallas is imported only where it runs

        return fps_kernel.farthest_point_sample(xyz, valid, npoint, interpret=_interpret())
    return farthest_point_sample_xla(xyz, valid, npoint)


FPS_UNROLL = 4
"""Steps of the XLA loop per iteration: fewer iterations to pay for, and XLA fuses across the unrolled steps (the
same indices; measured in docs/performance.md)."""


def farthest_point_sample_xla(xyz: jax.Array, valid: jax.Array, npoint: int) -> tuple[jax.Array, jax.Array]:
    """`farthest_point_sample` as a `lax.fori_loop` over the npoint steps (any backend)."""
    xyz, valid = jnp.asarray(xyz), jnp.asarray(valid)  # numpy inputs cannot be indexed by the loop's tracers
    num_valid = jnp.sum(valid, dtype=jnp.int32)
    first = jnp.argmax(valid).astype(jnp.int32)
    # Chosen and invalid points hold -1: min(-1, d >= 0) keeps them below every candidate.
    dist = jnp.where(valid, jnp.inf, -1.0).astype(jnp.float32).at[first].set(-1.0)
    idx = jnp.full((npoint,), first, jnp.int32)

    planes = xyz.T  # [3, M]: distances as three [M] passes, not a reduction over a minor axis of 3

    def body(k, carry):
        idx, dist = carry
        last = xyz[idx[k - 1]]
        d = sum((planes[c] - last[c]) ** 2 for c in range(3))
        dist = jnp.minimum(dist, d)
        nxt = jnp.where(k < num_valid, jnp.argmax(dist).astype(jnp.int32), first)
        return idx.at[k].set(nxt), dist.at[nxt].set(-1.0)

    idx, _ = jax.lax.fori_loop(1, npoint, body, (idx, dist), unroll=FPS_UNROLL)
    return idx, jnp.arange(npoint) < num_valid


def ball_query(
    xyz: jax.Array, valid: jax.Array, centroids: jax.Array, cvalid: jax.Array, radius: float, nsample: int
) -> tuple[jax.Array, jax.Array]:
    """The first `nsample` valid points (index order) strictly within `radius` of each centroid.

    xyz: [M, 3] metres; valid: [M] bool; centroids: [P, 3] metres; cvalid: [P] bool. Groups with fewer hits are
    padded with their first hit (as the reference PointNet++). A centroid with no hit, or an invalid centroid,
    gives an all-invalid group of index 0. A valid centroid taken from `xyz` always hits itself.

    Returns idx [P, nsample] int32 and group-member validity [P, nsample] bool.
    """
    d2 = sum((centroids[:, None, c] - xyz[None, :, c]) ** 2 for c in range(3))  # [P, M], one [P, M] pass per axis
    hit = (d2 < radius * radius) & valid[None, :] & cvalid[:, None]
    idx, total = first_hits(hit, nsample)
    idx = jnp.where(jnp.arange(nsample)[None, :] < total[:, None], idx, idx[:, :1])
    has_hit = total[:, None] > 0
    return jnp.where(has_hit, idx, 0), jnp.broadcast_to(has_hit, idx.shape)


def first_hits(hit: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
    """Column of the r-th True of each row of hit [P, M] bool for r = 0 .. n - 1 ([P, n] int32; unspecified where
    the row has r or fewer), and the row's number of Trues [P] int32.

    Each row is packed into 32-bit words: the word holding the r-th hit is found among M / 32 word counts and the
    bit within it by a 5-step binary search on popcounts, instead of a running count over all M columns.
    """
    rows, m = hit.shape
    num_words = -(-m // 32)
    packed = jnp.pad(hit, ((0, 0), (0, num_words * 32 - m))).reshape(rows, num_words, 32).astype(jnp.uint32)
    words = jnp.sum(packed << jnp.arange(32, dtype=jnp.uint32), axis=-1, dtype=jnp.uint32)  # distinct bits: sum = or
    counts = jax.lax.population_count(words).astype(jnp.int32)  # [P, W]
    ends = jnp.cumsum(counts, axis=-1)
    before = ends - counts  # hits in the words before each word
    rank = jnp.arange(n, dtype=jnp.int32)
    # The r-th hit lies in the last word with fewer than r + 1 hits before it.
    w = jax.vmap(lambda b: jnp.searchsorted(b, rank, side="right"))(before).astype(jnp.int32) - 1
    word = jnp.take_along_axis(words, w, axis=-1)
    k = rank[None, :] - jnp.take_along_axis(before, w, axis=-1)  # its rank among the word's set bits
    pos = jnp.zeros_like(w)
    for step in (16, 8, 4, 2, 1):  # largest pos with at most k set bits below it: the k-th set bit
        below = jax.lax.population_count(word & ((jnp.uint32(1) << (pos + step).astype(jnp.uint32)) - 1))
        pos = jnp.where(below.astype(jnp.int32) <= k, pos + step, pos)
    return w * 32 + pos, ends[:, -1]


def group_points(
    xyz: jax.Array, feat: jax.Array, centroids: jax.Array, idx: jax.Array, scale: float = 1.0
) -> jax.Array:
    """Grouped inputs [P, nsample, 3 + C]: member xyz relative to its centroid (times `scale`), then features.

    xyz: [M, 3]; feat: [M, C]; centroids: [P, 3]; idx: [P, nsample] from `ball_query`.
    """
    rel = (xyz[idx] - centroids[:, None, :]) * scale
    return jnp.concatenate([rel, feat[idx]], axis=-1)


def sample_and_group(
    xyz: jax.Array, feat: jax.Array, valid: jax.Array, sa: SAConfig, normalize_xyz: bool = True
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """FPS centroids, ball query and grouping of one SA level.

    Returns new_xyz [P, 3] metres, new_valid [P], grouped [P, nsample, 3 + C] and group validity [P, nsample].
    """
    level = sample_level(xyz, valid, sa)
    grouped = group_points(xyz, feat, level["centroids"], level["idx"], 1.0 / sa.radius if normalize_xyz else 1.0)
    return level["centroids"], level["cvalid"], grouped, level["gvalid"]


def sample_and_group_all(
    xyz: jax.Array, feat: jax.Array, valid: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """The whole cloud as one group around the origin: new_xyz [1, 3] zeros, new_valid [1] (any valid point),
    grouped [1, M, 3 + C] (absolute xyz then features) and group validity [1, M]."""
    grouped = jnp.concatenate([xyz, feat], axis=-1)[None]
    return jnp.zeros((1, 3), xyz.dtype), jnp.any(valid)[None], grouped, valid[None]


# ---------------------------------------------------------------------------------------------------------------
# Layers


def init_dense(key: jax.Array, din: int, dout: int, gain: float = 2.0) -> Params:
    """A dense layer {"w": [din, dout], "b": [dout]}, w ~ N(0, gain / din) (He init for ReLU at gain 2)."""
    w = jax.random.normal(key, (din, dout), jnp.float32) * jnp.sqrt(gain / din)
    return {"w": w, "b": jnp.zeros((dout,), jnp.float32)}


def init_mlp(key: jax.Array, din: int, widths: tuple[int, ...], prefix: str, last_gain: float = 2.0) -> Params:
    """Layers {prefix0: ..., prefix1: ...} of the given widths; the last one uses `last_gain`."""
    keys = jax.random.split(key, len(widths))
    layers = {}
    for n, (k, dout) in enumerate(zip(keys, widths)):
        layers[f"{prefix}{n}"] = init_dense(k, din, dout, last_gain if n == len(widths) - 1 else 2.0)
        din = dout
    return layers


def dense(layer: Params, x: jax.Array, dtype: Any = jnp.float32) -> jax.Array:
    """x @ w + b with inputs, weights and result in `dtype` (matmuls accumulate in float32 either way)."""
    return x.astype(dtype) @ layer["w"].astype(dtype) + layer["b"].astype(dtype)


def mlp(layers: Params, x: jax.Array, prefix: str, relu_last: bool = True, dtype: Any = jnp.float32) -> jax.Array:
    """Apply `layers` (from `init_mlp`) to the last axis of x in `dtype`; ReLU after each layer (and the last if
    relu_last)."""
    n = len(layers)
    for i in range(n):
        x = dense(layers[f"{prefix}{i}"], x, dtype)
        if i < n - 1 or relu_last:
            x = jax.nn.relu(x)
    return x


def first_layer_terms(layer: Params, xyz: jax.Array, feat: jax.Array, centroids: jax.Array, scale: float = 1.0
                      ) -> tuple[jax.Array, jax.Array]:
    """The first shared layer of a sampled level as two terms, per point [M, Cout] and per centroid [P, Cout]
    (bias folded in): a member's pre-activation, `group_points(...) @ w + b`, is per_point[member] -
    per_centroid[group].

    That layer is linear in [scale (x_j - c), f_j], so it is applied once per point ([M] rows) and per centroid
    ([P] rows) and the result gathered, instead of once per group member ([P * nsample] rows): the same numbers
    with a 1 / nsample share of that layer's work and no grouped copy of the inputs."""
    w_xyz, w_feat = layer["w"][:3] * scale, layer["w"][3:]
    return xyz @ w_xyz + feat @ w_feat, centroids @ w_xyz - layer["b"]


def sample_level(xyz: jax.Array, valid: jax.Array, sa: SAConfig) -> dict[str, jax.Array]:
    """The index work of one sampled SA level, which depends on xyz and validity only (not on features): FPS
    centroids and their ball-query groups.

    Returns {"centroids": [P, 3] metres, "cvalid": [P], "idx": [P, nsample], "gvalid": [P, nsample]}.
    """
    cidx, cvalid = farthest_point_sample(xyz, valid, sa.npoint)
    centroids = xyz[cidx]
    idx, gvalid = ball_query(xyz, valid, centroids, cvalid, sa.radius, sa.nsample)
    return {"centroids": centroids, "cvalid": cvalid, "idx": idx, "gvalid": gvalid}


def abstract_level(
    layers: Params, xyz: jax.Array, feat: jax.Array, level: dict[str, jax.Array], sa: SAConfig,
    normalize_xyz: bool = True, dtype: Any = jnp.float32,
) -> jax.Array:
    """The feature work of one sampled SA level on groups from `sample_level`: shared MLP on every member
    (the first layer per point in float32, `first_layer_terms`; the others in `dtype`), masked max pool per
    group -> [P, mlp[-1]] float32 (0 at invalid centroids)."""
    scale = 1.0 / sa.radius if normalize_xyz else 1.0
    pp, pc = first_layer_terms(layers["mlp0"], xyz, feat.astype(jnp.float32), level["centroids"], scale)
    weights = tuple((layers[f"mlp{i}"]["w"], layers[f"mlp{i}"]["b"]) for i in range(1, len(layers)))
    if impl("sa") == "pallas":
        from gp3jax.nets import sa_kernel  # Pallas is imported only where it runs

        if sa_kernel.supported(level["idx"].shape[0], sa.nsample, sa.mlp):
            return sa_kernel.grouped_mlp_pool(pp, pc, level["idx"], level["gvalid"], weights, dtype, _interpret())
    return grouped_mlp_pool(pp, pc, level["idx"], level["gvalid"], weights, dtype)


def set_abstraction(
    layers: Params, xyz: jax.Array, feat: jax.Array, valid: jax.Array, sa: SAConfig, normalize_xyz: bool = True
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """One SA level: sample and group, shared MLP on every member, masked max pool per group.

    Same result as the shared MLP on `sample_and_group`'s groups.

    Returns new_xyz [P, 3] metres, new_feat [P, mlp[-1]] (0 at invalid centroids) and new_valid [P].
    """
    level = sample_level(xyz, valid, sa)
    return level["centroids"], abstract_level(layers, xyz, feat, level, sa, normalize_xyz), level["cvalid"]


def set_abstraction_all(layers: Params, xyz: jax.Array, feat: jax.Array, valid: jax.Array,
                        dtype: Any = jnp.float32) -> jax.Array:
    """The group-all SA level: shared MLP (in `dtype`) on [xyz, feat] of every point, masked max pool ->
    [mlp[-1]] float32."""
    _, _, grouped, gvalid = sample_and_group_all(xyz, feat, valid)
    return masked_max_pool(mlp(layers, grouped, "mlp", dtype=dtype), gvalid)[0].astype(jnp.float32)


# ---------------------------------------------------------------------------------------------------------------
# Backbone shared by ψ and φ


def init_backbone(key: jax.Array, cfg: NetConfig) -> Params:
    """Params {"sa1", "sa2", "sa3"} of the three SA levels."""
    k1, k2, k3 = jax.random.split(key, 3)
    return {
        "sa1": init_mlp(k1, 3 + cfg.in_features, cfg.sa1.mlp, "mlp"),
        "sa2": init_mlp(k2, 3 + cfg.sa1.mlp[-1], cfg.sa2.mlp, "mlp"),
        "sa3": init_mlp(k3, 3 + cfg.sa2.mlp[-1], cfg.global_mlp, "mlp"),
    }


def sample_backbone(xyz: jax.Array, valid: jax.Array, cfg: NetConfig) -> list[dict[str, jax.Array]]:
    """`sample_level` of both sampled levels for one cloud (xyz [M, 3] metres, valid [M]): everything of a forward
    pass that does not depend on the point features, so states that differ only in features can share it."""
    first = sample_level(xyz, valid, cfg.sa1)
    return [first, sample_level(first["centroids"], first["cvalid"], cfg.sa2)]


def backbone_features(params: Params, xyz: jax.Array, valid: jax.Array, feat: jax.Array,
                      levels: list[dict[str, jax.Array]], cfg: NetConfig) -> jax.Array:
    """Global feature [global_mlp[-1]] of one cloud from its `sample_backbone` levels and point features [M, C]."""
    feat1 = abstract_level(params["sa1"], xyz, feat, levels[0], cfg.sa1, cfg.normalize_xyz, cfg.dtype)
    xyz2 = levels[0]["centroids"]
    feat2 = abstract_level(params["sa2"], xyz2, feat1, levels[1], cfg.sa2, cfg.normalize_xyz, cfg.dtype)
    return set_abstraction_all(params["sa3"], levels[1]["centroids"], feat2, levels[1]["cvalid"], cfg.dtype)


def backbone(params: Params, points: jax.Array, valid: jax.Array, cfg: NetConfig) -> jax.Array:
    """Global feature [global_mlp[-1]] of one cloud: points [M, 3 + in_features] (xyz metres, features), valid [M]."""
    xyz, feat = points[:, :3], points[:, 3:]
    return backbone_features(params, xyz, valid, feat, sample_backbone(xyz, valid, cfg), cfg)


def check_inputs(points: Any, valid: Any, cfg: NetConfig) -> None:
    """Raise ValueError unless points is [..., M, 3 + in_features] and valid is [..., M] (same leading dims)."""
    pshape, vshape = tuple(jnp.shape(points)), tuple(jnp.shape(valid))
    if len(pshape) < 2 or pshape[-1] != cfg.point_dim:
        raise ValueError(f"points must be [..., M, {cfg.point_dim}] (xyz + {cfg.in_features} features), got {pshape}")
    if vshape != pshape[:-1]:
        raise ValueError(f"valid must be [..., M] = {pshape[:-1]} to match points {pshape}, got {vshape}")


def apply_batched(
    fn: Callable[[Params, jax.Array, jax.Array], jax.Array],
    params: Params,
    points: jax.Array,
    valid: jax.Array,
    chunk: int | None = None,
) -> jax.Array:
    """Map a one-cloud function fn(params, [M, D], [M]) -> [...] over any leading dims of points [..., M, D].

    chunk: evaluate that many clouds at a time (lax.map) to bound memory for large batches; None vmaps all.
    """
    lead = points.shape[:-2]
    flat_p = points.reshape((-1,) + points.shape[-2:]).astype(jnp.float32)
    flat_v = valid.reshape((-1, valid.shape[-1])).astype(bool)
    one = lambda pv: fn(params, pv[0], pv[1])
    if chunk is None or chunk >= flat_p.shape[0]:
        out = jax.vmap(one)((flat_p, flat_v))
    else:
        out = jax.lax.map(one, (flat_p, flat_v), batch_size=chunk)
    return out.reshape(lead + out.shape[1:])


# ---------------------------------------------------------------------------------------------------------------
# A scalar regressor: the backbone, then fully connected layers to one output. ψ and φ are both of this form and
# differ only in their FC widths and in how the output is read (a logit, a value).


def init_regressor(key: jax.Array, cfg: NetConfig, fc: tuple[int, ...]) -> Params:
    """Params {"sa1", "sa2", "sa3", "head": {"fc0", ...}} with FC widths `fc` (the last one 1)."""
    kb, kh = jax.random.split(key)
    params = init_backbone(kb, cfg)
    params["head"] = init_mlp(kh, cfg.global_mlp[-1], fc, "fc", last_gain=1.0)
    return params


def regressor_one(params: Params, points: jax.Array, valid: jax.Array, cfg: NetConfig) -> jax.Array:
    """Output (scalar) of one cloud: points [M, 4], valid [M]. No shape checks; use inside jit / vmap."""
    return mlp(params["head"], backbone(params, points, valid, cfg), "fc", relu_last=False)[0]


def regressor_shared(params: Params, xyz: jax.Array, valid: jax.Array, feats: jax.Array, cfg: NetConfig,
                     chunk: int | None = None) -> jax.Array:
    """Outputs [N] of N states that share xyz [M, 3] (metres) and valid [M] and differ in features [N, M, C]:
    equal to `regressor_one` on each state, with FPS and ball query run once for all N. No shape checks; use
    inside jit / vmap. chunk: feature sets evaluated at once (lax.map); None: all together."""
    return regressor_levels(params, xyz, valid, feats, sample_backbone(xyz, valid, cfg), cfg, chunk)


def regressor_levels(params: Params, xyz: jax.Array, valid: jax.Array, feats: jax.Array,
                     levels: list[dict[str, jax.Array]], cfg: NetConfig, chunk: int | None = None) -> jax.Array:
    """`regressor_shared` on given `sample_backbone` levels (in xyz's frame): outputs [N]."""
    one = lambda f: mlp(params["head"], backbone_features(params, xyz, valid, f, levels, cfg), "fc", relu_last=False)[0]
    if chunk is None or chunk >= feats.shape[0]:
        return jax.vmap(one)(feats)
    return jax.lax.map(one, feats, batch_size=chunk)


def transform_levels(levels: list[dict[str, jax.Array]], q: jax.Array) -> list[dict[str, jax.Array]]:
    """`sample_backbone` levels of a cloud, moved by the rigid transform q ([7], eq. (1)) with it: the centroids
    move, the groups (indices into the points) stay, since the transform keeps every distance."""
    return [dict(level, centroids=transform(level["centroids"], q)) for level in levels]


def regressor_frames(params: Params, xyz: jax.Array, valid: jax.Array, feats: jax.Array, frames: jax.Array,
                     cfg: NetConfig) -> jax.Array:
    """Outputs [K, N] of the N states of `regressor_shared` seen in K frames: state (k, n) is xyz mapped by the
    rigid transform frames[k] ([7]: translation, quaternion w x y z; eq. (1), `pointcloud.transform`) with
    features feats[n]. FPS and ball query depend only on distances between points, which a rigid transform
    keeps, so they run once in xyz's own frame and their centroids are mapped into each frame: the same groups
    as sampling each frame anew, up to float rounding at exact ties. No shape checks; use inside jit / vmap."""
    levels = sample_backbone(xyz, valid, cfg)
    one_frame = lambda q: regressor_levels(params, transform(xyz, q), valid, feats, transform_levels(levels, q), cfg)
    return jax.vmap(one_frame)(frames.astype(jnp.float32))


@functools.partial(jax.jit, static_argnames=("cfg", "chunk"))
def _regressor(params: Params, points: jax.Array, valid: jax.Array, cfg: NetConfig, chunk: int | None) -> jax.Array:
    return apply_batched(functools.partial(regressor_one, cfg=cfg), params, points, valid, chunk)


def regressor(params: Params, points: jax.Array, valid: jax.Array, cfg: NetConfig, chunk: int | None = None
              ) -> jax.Array:
    """Outputs [...] of clouds points [..., M, 4] with validity [..., M] (any leading dims, none included), shapes
    checked (ValueError). chunk: clouds evaluated at once (bounds memory for very large batches); None: all."""
    check_inputs(points, valid, cfg)
    return _regressor(params, points, valid, cfg, chunk)


def check_batch(points: Any) -> None:
    """ValueError unless points is one batch [B, M, D]."""
    if len(jnp.shape(points)) != 3:
        raise ValueError(f"apply_batch expects points [B, M, 4], got shape {jnp.shape(points)}")
