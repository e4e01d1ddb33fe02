"""Several-host set-up from GP3_* environment variables, and a real two-process jax.distributed run on CPU."""

import json
import os
import socket
import subprocess
import sys
import textwrap

import pytest

from data_gen import shards
from gp3jax.runtime import distributed

pytestmark = pytest.mark.subprocess

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_environment_is_read_and_checked():
    assert distributed.process_from_env({}) is None
    assert distributed.initialize({}) == (0, 1)
    env = {"GP3_COORDINATOR": "10.0.0.1:1234", "GP3_NUM_PROCESSES": "4", "GP3_PROCESS_ID": "3"}
    assert distributed.process_from_env(env) == ("10.0.0.1:1234", 4, 3)
    bad = [({**env, "GP3_PROCESS_ID": ""}, "GP3_PROCESS_ID"), ({**env, "GP3_COORDINATOR": "nohost"}, "host:port"),
           ({**env, "GP3_NUM_PROCESSES": "four"}, "integer"), ({**env, "GP3_PROCESS_ID": "4"}, "PROCESS_ID <")]
    for e, message in bad:
        with pytest.raises(ValueError, match=message):
            distributed.process_from_env(e)


WORKER = textwrap.dedent("""
    import json, sys
    from gp3jax.runtime import distributed
    from data_gen import generate
    from data_gen.samples import SceneConfig
    rank, count = distributed.initialize()
    cfg = SceneConfig(num_points=64, pairs_per_scene=1, min_objects=6, max_objects=6)
    m = generate.generate("prehensile", 3, sys.argv[1], seed=7, shard_size=1, cfg=cfg, progress=False,
                          process=(rank, count))
    print(json.dumps({"rank": rank, "count": count}))
""")


def test_two_processes_join_and_split_a_run(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "PYTHONPATH": ROOT, "JAX_PLATFORMS": "cpu", "GP3_COORDINATOR": f"127.0.0.1:{port}",
           "GP3_NUM_PROCESSES": "2"}
    out = str(tmp_path / "run")
    procs = [subprocess.Popen([sys.executable, "-c", WORKER, out], env={**env, "GP3_PROCESS_ID": str(p)},
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for p in (0, 1)]
    results = [p.communicate(timeout=300) for p in procs]
    for p, (stdout, stderr) in zip(procs, results):
        assert p.returncode == 0, stderr[-2000:]
    lines = [json.loads(stdout.strip().splitlines()[-1]) for stdout, _ in results]
    assert [(r["rank"], r["count"]) for r in lines] == [(0, 2), (1, 2)]
    whole = shards.read_manifest(out)
    assert whole["counts"]["complete"] and [e["index"] for e in whole["shards"]] == [0, 1, 2]
