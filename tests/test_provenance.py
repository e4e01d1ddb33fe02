"""The stamp every results file carries (gp3jax.runtime.provenance)."""

import os
from datetime import datetime

import jax

from gp3jax.runtime import provenance


def test_stamp_names_device_host_versions_command_and_date():
    s = provenance.stamp(["gp3", "eval-nets", "--scenes", "2"], ("jax", "numpy", "no-such-package-gp3"))
    assert s["device"] == f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}"
    assert s["host"].endswith(f"{os.cpu_count()} cores")
    assert s["versions"]["jax"] == jax.__version__
    assert s["versions"]["no-such-package-gp3"] == "not installed"
    assert "python" in s["versions"]
    assert s["command"] == "gp3 eval-nets --scenes 2"
    assert datetime.fromisoformat(s["date"]).tzinfo is not None


def test_device_info_counts_devices():
    info = provenance.device_info()
    assert info["count"] == jax.device_count() and info["platform"] == jax.devices()[0].platform
