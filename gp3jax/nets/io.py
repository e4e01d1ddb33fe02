"""Weight files of ψ and φ: one uncompressed `.npz` per network.

Entries: one float32 array per parameter under its flat pytree path ("sa1/mlp0/w", "head/fc2/b", ...), plus
`__format_version__` (int), `__net__` ("prehensile" or "priority") and `__config__` (the NetConfig as JSON).
Nothing is pickled. `load_params` checks every entry against the network's own init shapes.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import zipfile
from typing import Any

import jax
import numpy as np

from gp3jax.nets import NETS
from gp3jax.nets.pointnet2 import NetConfig, Params

FORMAT_VERSION = 1
_META = ("__format_version__", "__net__", "__config__")


def _flatten(params: Params) -> dict[str, Any]:
    """Nested dict pytree -> {"a/b/c": leaf}, leaves untouched."""
    flat: dict[str, Any] = {}

    def walk(node: Any, prefix: str) -> None:
        if isinstance(node, dict):
            for k in sorted(node):
                if "/" in k:
                    raise ValueError(f"parameter key {k!r} contains '/'")
                walk(node[k], f"{prefix}/{k}" if prefix else k)
        else:
            flat[prefix] = node

    walk(params, "")
    return flat


def flatten_params(params: Params) -> dict[str, np.ndarray]:
    """Nested dict pytree -> {"a/b/c": numpy array}."""
    return {k: np.asarray(v) for k, v in _flatten(params).items()}


def unflatten_params(flat: dict[str, np.ndarray]) -> Params:
    """{"a/b/c": array} -> nested dict pytree."""
    params: Params = {}
    for path, value in flat.items():
        node = params
        *parents, leaf = path.split("/")
        for k in parents:
            node = node.setdefault(k, {})
        node[leaf] = value
    return params


def expected_shapes(net: str, cfg: NetConfig) -> dict[str, tuple[int, ...]]:
    """Flat path -> shape of the params `NETS[net].init(key, cfg)` makes (computed abstractly)."""
    abstract = jax.eval_shape(functools.partial(NETS[net].init, cfg=cfg), jax.random.key(0))
    return {k: tuple(v.shape) for k, v in _flatten(abstract).items()}


def _check_net(net: str) -> None:
    if net not in NETS:
        raise ValueError(f"unknown net {net!r}; known: {sorted(NETS)}")


def _check_against(where: str, flat: dict[str, np.ndarray], net: str, cfg: NetConfig) -> None:
    want = expected_shapes(net, cfg)
    missing = sorted(set(want) - set(flat))
    extra = sorted(set(flat) - set(want))
    if missing or extra:
        raise ValueError(f"{where}: parameters do not match {net} config {cfg.name!r}: missing {missing}, "
                         f"unexpected {extra}")
    for k, shape in want.items():
        if flat[k].shape != shape:
            raise ValueError(f"{where}: parameter {k} has shape {flat[k].shape}, config {cfg.name!r} needs {shape}")
        if flat[k].dtype != np.float32:
            raise ValueError(f"{where}: parameter {k} has dtype {flat[k].dtype}, expected float32")
        if not np.isfinite(flat[k]).all():
            raise ValueError(f"{where}: parameter {k} has non-finite values")


def save_params(path: str | os.PathLike, params: Params, cfg: NetConfig, net: str) -> None:
    """Write params of `net` ("prehensile" / "priority") with config `cfg` to `path` (exactly that name)."""
    _check_net(net)
    flat = {k: v.astype(np.float32, copy=False) for k, v in flatten_params(jax.device_get(params)).items()}
    _check_against(f"refusing to save {os.fspath(path)}", flat, net, cfg)
    meta = {
        "__format_version__": np.array(FORMAT_VERSION, np.int64),
        "__net__": np.array(net),
        "__config__": np.array(cfg.to_json()),
    }
    # Through a temporary file and a rename: a save cut short leaves the previous weights intact.
    tmp = os.fspath(path) + ".tmp"
    with open(tmp, "wb") as f:
        np.savez(f, **flat, **meta)
    os.replace(tmp, path)


def load_params(path: str | os.PathLike, net: str, cfg: NetConfig | None = None) -> tuple[Params, NetConfig]:
    """Read a file written by `save_params`. Returns (params as numpy float32 arrays, the file's config).

    net: the expected network name. cfg: if given, the file's config must equal it (`compute_dtype` aside: the
    returned config keeps the caller's). Raises ValueError naming
    the file on an unreadable / truncated file, a different format version or net, or keys / shapes that do not
    fit the config.
    """
    _check_net(net)
    where = os.fspath(path)
    try:
        with np.load(where, allow_pickle=False) as z:
            entries = {k: z[k] for k in z.files}
    except FileNotFoundError as e:
        raise ValueError(f"{where}: no such weight file") from e
    except (OSError, EOFError, zipfile.BadZipFile, ValueError, KeyError) as e:
        raise ValueError(f"{where}: not a readable .npz weight file (truncated or corrupt?): "
                         f"{type(e).__name__}: {e}") from e
    absent = [k for k in _META if k not in entries]
    if absent:
        raise ValueError(f"{where}: missing metadata entries {absent}; not a gp3jax weight file")
    try:
        version = int(entries["__format_version__"])
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: bad __format_version__ entry {entries['__format_version__']!r}") from e
    if version != FORMAT_VERSION:
        raise ValueError(f"{where}: format version {version}, this gp3jax reads version {FORMAT_VERSION}")
    file_net = str(entries["__net__"])
    if file_net != net:
        raise ValueError(f"{where}: holds a {file_net!r} network, expected {net!r}")
    try:
        file_cfg = NetConfig.from_json(str(entries["__config__"]))
    except (ValueError, KeyError, TypeError, json.JSONDecodeError) as e:
        raise ValueError(f"{where}: bad __config__ entry: {type(e).__name__}: {e}") from e
    if cfg is not None and dataclasses.replace(file_cfg, compute_dtype=cfg.compute_dtype) != cfg:
        raise ValueError(f"{where}: config {file_cfg.name!r} in the file differs from the requested config "
                         f"{cfg.name!r}: file {file_cfg.to_json()} vs requested {cfg.to_json()}")
    flat = {k: v for k, v in entries.items() if k not in _META}
    _check_against(where, flat, net, file_cfg)
    if cfg is not None:  # the caller's way of running them (compute_dtype) stays
        file_cfg = dataclasses.replace(file_cfg, compute_dtype=cfg.compute_dtype)
    return unflatten_params(flat), file_cfg
