"""What a result was made on and with: the device, the package versions, the command and the date.

Every results file (`benchmarks/results/*.json`), `gp3 eval-nets` output and the weights' RECIPE.json carry the
same stamp, so that numbers from different machines are never compared by mistake.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from datetime import datetime, timezone
from importlib import metadata
from typing import Any, Sequence

PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "optax", "robosuite")
"""The distributions every stamp names: the project's dependencies whose versions change its numbers."""


def package_versions(names: Sequence[str] = PACKAGES) -> dict[str, str]:
    """{"python": ..., name: version or "not installed"} for each distribution name."""
    out = {"python": platform.python_version()}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def device_name() -> str:
    """JAX's first device as "platform:kind" (e.g. "gpu:NVIDIA H100 80GB HBM3", "cpu:cpu")."""
    import jax  # on use only: data_gen.recipe stamps versions without starting JAX

    d = jax.devices()[0]
    return f"{d.platform}:{d.device_kind}"


def host() -> str:
    """The host's CPU, e.g. "x86_64, 16 cores"."""
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"


def device_info() -> dict[str, Any]:
    """JAX's devices and the host, with nvidia-smi's name and memory of each GPU where it answers."""
    import jax  # on use only: data_gen.recipe stamps versions without starting JAX

    d = jax.devices()[0]
    info: dict[str, Any] = {"platform": d.platform, "kind": d.device_kind, "count": jax.device_count(),
                            "host": host()}
    if d.platform == "gpu":
        try:
            info["nvidia_smi"] = subprocess.run(
                ["nvidia-smi", "--query-gpu=name,memory.total", "--format=csv,noheader"],
                capture_output=True, text=True, timeout=20).stdout.strip()
        except (OSError, subprocess.TimeoutExpired):
            pass
    return info


def now() -> str:
    """The UTC time to the second, ISO 8601."""
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def stamp(command: Sequence[str], packages: Sequence[str] = PACKAGES) -> dict[str, Any]:
    """{"device", "host", "versions", "command", "date"} of a results file; command: the argv that ran, written
    as a user would type it (the interpreter as `python`, the script relative to the working directory)."""
    argv = list(command)
    if argv and argv[0] == sys.executable:
        argv[0] = "python"
        if len(argv) > 1 and os.path.isabs(argv[1]):
            argv[1] = os.path.relpath(argv[1])
    return {"device": device_name(), "host": host(), "versions": package_versions(packages),
            "command": " ".join(argv), "date": now()}
