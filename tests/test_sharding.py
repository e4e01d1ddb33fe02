"""Sharding over several devices, checked with 4 fake CPU devices in a subprocess (the device count is fixed when
JAX starts, so it cannot change inside this test process)."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from gp3jax.runtime import devices

pytestmark = pytest.mark.subprocess

SCRIPT = textwrap.dedent("""
    import json, os
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
    import jax
    from gp3jax.planning import planner
    from gp3jax.world import scenes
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
    assert devices.local_devices(None) == () and devices.local_devices(1) == ()
    with pytest.raises(ValueError, match="asked for 64 devices"):
        devices.local_devices(64)
    with pytest.raises(ValueError, match="'all', a count"):
        devices.local_devices("some")


MJX_SCRIPT = textwrap.dedent("""
    import json, os, sys
    sys.path.insert(0, os.path.join(os.getcwd(), "tests"))
    from data_gen import mjx_backend
    from test_data_gen_mjx import three_boxes
    a, b = three_boxes(0.0, 0.05, 1), three_boxes(-0.05, 0.045, 2)
    jobs = [(a, 0, 3), (a, 1, 3), (b, 0, 3), (b, 1, 3)]
    out = {}
    # One device at width 4, as tests/test_data_gen_mjx.py steps these jobs (the compile cache then holds those
    # programs); four at width 16, the least that splits over them: 4 worlds a device.
    for name, devices, width in (("one", None, 4), ("four", "all", 16)):
        got = mjx_backend.MjxRollouts(batch_size=width, devices=devices).run_batch(jobs)
        out[name] = [[r.labels.tolist(), bool(r.held), [round(float(x), 4) for x in r.displacement]] for r in got]
    print(json.dumps(out))
""")


def test_sharded_mjx_rollouts_equal_one_device():
    # This process's XLA flags as well: the device count is left out of the compile cache's key, so the one-device
    # programs are those this process's tests compile (and cache) with the same flags.
    flags = os.environ.get("XLA_FLAGS", "")
    env = dict(os.environ, XLA_FLAGS=f"{flags} --xla_force_host_platform_device_count=4".strip())
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, "-c", MJX_SCRIPT], capture_output=True, text=True, env=env, timeout=1200,
                         cwd=root)
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    # Labels and held flags are the samples and must be equal. XLA compiles a sharded step differently from one on
    # a single device, so displacements agree to rounding only, and the paths of pushed or carried objects
    # (chaotic) not even that: compare the objects that stayed put.
    for j, one, four in zip((0, 1, 0, 1), res["one"], res["four"]):
        assert one[:2] == four[:2]
        still = [k for k, lab in enumerate(one[0]) if lab == 1 and k != j]
        np.testing.assert_allclose(np.array(one[2])[still], np.array(four[2])[still], atol=2e-3)
    assert res["one"][0][0] == [1, 0, 1]


def test_mjx_batch_must_split_over_devices():
    from data_gen import mjx_backend

    with pytest.raises(ValueError, match="multiple of 4"):
        mjx_backend.MjxRollouts(batch_size=6, devices=[object(), object()])
