"""Shared fixtures: scenes and observations are built once per session to keep the suite fast."""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
# The suite shares in-process jit caches; the `gp3` commands it runs leave the on-disk cache alone.
os.environ.setdefault("GP3_COMPILE_CACHE", "off")

import pytest  # noqa: E402

from gp3jax import scenes, sensing  # noqa: E402


@pytest.fixture(scope="session")
def scene2():
    return scenes.sample(2, 0)


@pytest.fixture(scope="session")
def obs2(scene2):
    return sensing.observe(scene2)
