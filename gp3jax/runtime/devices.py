"""The local devices a batch of scenes is split over, and a batched function split over them.

Scenes are independent, so a device plans (or simulates) its own slice of the batch with no communication; this
module knows nothing of what the function computes, so that any stage can shard its batch with it.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, PartitionSpec


def local_devices(devices: str | int | Sequence[Any] | None) -> tuple:
    """Devices to shard a batch over: None or 1 -> none (one device); "all" -> every local device;
    an int n -> the first n local devices; or an explicit sequence of devices."""
    if devices is None or devices == 1:
        return ()
    local = jax.local_devices()
    if devices == "all":
        chosen = local
    elif isinstance(devices, int):
        if not 1 <= devices <= len(local):
            raise ValueError(f"asked for {devices} devices, this host has {len(local)}")
        chosen = local[:devices]
    elif isinstance(devices, str):
        raise ValueError(f"devices must be 'all', a count or a list of devices, got {devices!r}")
    else:
        chosen = list(devices)
    return tuple(chosen) if len(chosen) > 1 else ()


def shard_scenes(body: Callable, devices: tuple) -> Callable:
    """jit of body(shared, batch, keys) split over `devices` along the leading (scene) axis of batch and keys,
    `shared` (e.g. network parameters) replicated; the outputs are split the same way. The batch must divide
    evenly. The caller caches the result: each call builds a new program."""
    mesh = Mesh(np.array(devices), ("scenes",))
    spec = PartitionSpec("scenes")
    return jax.jit(jax.shard_map(body, mesh=mesh, in_specs=(PartitionSpec(), spec, spec), out_specs=spec,
                                 check_vma=False))
