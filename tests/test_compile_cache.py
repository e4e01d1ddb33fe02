"""The persistent compilation cache of the `gp3` commands (gp3jax.runtime.compile_cache)."""

import os
import subprocess
import sys

import pytest

from gp3jax.runtime import compile_cache

pytestmark = pytest.mark.subprocess

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Compiles one program with the cache on and prints the folder, the environment its workers inherit, the result
# and the cache's hits and misses (JAX's monitoring events).
CHILD = """
import os, jax, jax.numpy as jnp
from gp3jax.runtime import compile_cache
events = []
jax.monitoring.register_event_listener(lambda name, **kw: events.append(name))
folder = compile_cache.enable()
print(folder)
print(os.environ["JAX_COMPILATION_CACHE_DIR"])
print(float(jax.jit(lambda x: jnp.sin(x) @ x.T)(jnp.ones((8, 8))).sum()))
print("hits=%d" % events.count("/jax/compilation_cache/cache_hits"))
print("misses=%d" % events.count("/jax/compilation_cache/cache_misses"))
"""


def _child(env_value: str) -> list[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
    env.update(GP3_COMPILE_CACHE=env_value, PYTHONPATH=ROOT)
    out = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


def test_a_second_process_reads_what_the_first_wrote(tmp_path):
    folder = tmp_path / "xla"
    first = _child(str(folder))
    assert first[:2] == [str(folder), str(folder)]
    compiled = int(first[4].removeprefix("misses="))
    assert first[3] == "hits=0" and compiled >= 1
    assert os.listdir(folder), "the first process cached nothing"
    second = _child(str(folder))
    assert second[:3] == first[:3]
    assert second[3:] == [f"hits={compiled}", "misses=0"], "the second process compiled again"


@pytest.fixture
def no_cache_named(monkeypatch):
    """Neither the environment nor jax.config names a cache folder (the suite's own is put back after)."""
    import jax

    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    before = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", None)
    yield
    jax.config.update("jax_compilation_cache_dir", before)


def test_resolve_order_and_off(monkeypatch, tmp_path, no_cache_named):
    monkeypatch.delenv(compile_cache.ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert compile_cache.resolve() == str(tmp_path / "gp3jax" / "xla")
    monkeypatch.setenv(compile_cache.ENV, str(tmp_path / "env"))
    assert compile_cache.resolve() == str(tmp_path / "env")
    assert compile_cache.resolve(tmp_path / "arg") == str(tmp_path / "arg")
    for off in ("off", "OFF", "0", "none", "", " "):
        monkeypatch.setenv(compile_cache.ENV, off)
        assert compile_cache.resolve() is None
        assert compile_cache.enable() is None
    assert compile_cache.resolve("off") is None


def test_a_folder_that_cannot_be_made_warns_and_runs_on(monkeypatch, tmp_path):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    import jax

    before = jax.config.jax_compilation_cache_dir
    with pytest.warns(UserWarning, match="compilation cache off: cannot make .*file"):
        assert compile_cache.enable(blocker / "xla") is None
    assert jax.config.jax_compilation_cache_dir == before


def test_a_folder_jax_already_names_is_kept(monkeypatch, tmp_path):
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "theirs"))
    monkeypatch.setenv(compile_cache.ENV, str(tmp_path / "ours"))
    assert compile_cache.enable() == str(tmp_path / "theirs")
    assert not (tmp_path / "ours").exists()
