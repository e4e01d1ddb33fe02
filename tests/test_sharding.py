"""Sharding over several devices, checked with 4 fake CPU devices in a subprocess (the device count is fixed when
JAX starts, so it cannot change inside this test process)."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

from gp3jax import planner

SCRIPT = textwrap.dedent("""
    import json, os
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
    import jax
    from gp3jax import planner, scenes
    p = planner.Planner.with_oracle()
    specs = [scenes.sample(sc, s) for sc in (1, 2, 3) for s in range(2)]
    targets = [s.target for s in specs]
    one = p.plan_batch([None] * 6, targets, scenes=specs, seed=1)
    four = p.plan_batch([None] * 6, targets, scenes=specs, seed=1, devices="all")
    two = p.plan_batch([None] * 6, targets, scenes=specs, seed=1, devices=2)
    print(json.dumps({"devices": len(jax.devices()), "one": [r.to_dict() for r in one],
                      "four": [r.to_dict() for r in four], "two": [r.to_dict() for r in two]}))
""")


def test_sharded_planning_equals_one_device():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["devices"] == 4
    assert res["four"] == res["one"] and res["two"] == res["one"]
    assert all(r["found"] for r in res["one"])


def test_device_selection_errors():
    assert planner.local_devices(None) == () and planner.local_devices(1) == ()
    with pytest.raises(ValueError, match="asked for 64 devices"):
        planner.local_devices(64)
    with pytest.raises(ValueError, match="'all', a count"):
        planner.local_devices("some")
