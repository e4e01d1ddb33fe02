"""Several hosts: `jax.distributed` set up from environment variables (docs/multi_host.md).

  GP3_COORDINATOR    host:port of process 0's coordination service, reachable from every host
  GP3_NUM_PROCESSES  how many processes (one per host) take part
  GP3_PROCESS_ID     this process's index, 0 .. GP3_NUM_PROCESSES - 1

With none of them set, a run is a single process and nothing is initialised. Each process works on the devices
of its own host (`devices.local_devices`); a generation run gives process p of n the shards whose index is p
modulo n, all written into one shared folder under one manifest (`data_gen.shards`).
"""

from __future__ import annotations

import os
from typing import Mapping

import jax

ENV_VARS = ("GP3_COORDINATOR", "GP3_NUM_PROCESSES", "GP3_PROCESS_ID")


def process_from_env(environ: Mapping[str, str] = os.environ) -> tuple[str, int, int] | None:
    """(coordinator, num_processes, process_id) from the environment, or None when none of ENV_VARS is set.
    Raises ValueError naming the variable when only some are set or one is malformed."""
    present = [v for v in ENV_VARS if environ.get(v, "").strip()]
    if not present:
        return None
    missing = [v for v in ENV_VARS if v not in present]
    if missing:
        raise ValueError(f"several-host runs need all of {ENV_VARS}; {present} set but {missing} not")
    coordinator = environ["GP3_COORDINATOR"].strip()
    host, _, port = coordinator.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"GP3_COORDINATOR must be host:port, got {coordinator!r}")
    numbers = {}
    for v in ("GP3_NUM_PROCESSES", "GP3_PROCESS_ID"):
        try:
            numbers[v] = int(environ[v])
        except ValueError:
            raise ValueError(f"{v} must be an integer, got {environ[v]!r}") from None
    n, p = numbers["GP3_NUM_PROCESSES"], numbers["GP3_PROCESS_ID"]
    if n < 1 or not 0 <= p < n:
        raise ValueError(f"need GP3_NUM_PROCESSES >= 1 and 0 <= GP3_PROCESS_ID < GP3_NUM_PROCESSES, got {n}, {p}")
    return coordinator, n, p


def initialize(environ: Mapping[str, str] = os.environ) -> tuple[int, int]:
    """Join the several-host run the environment describes (`jax.distributed.initialize`) and return
    (process_index, process_count); (0, 1) and no initialisation for a single process."""
    spec = process_from_env(environ)
    if spec is None:
        return 0, 1
    coordinator, n, p = spec
    if n > 1:
        jax.distributed.initialize(coordinator_address=coordinator, num_processes=n, process_id=p)
    return jax.process_index(), jax.process_count()
