"""Shared fixtures: scenes and observations are built once per session to keep the suite fast."""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
# The suite shares in-process jit caches; the `gp3` commands it runs leave the on-disk cache alone.
os.environ.setdefault("GP3_COMPILE_CACHE", "off")

import jax  # noqa: E402
import pytest  # noqa: E402

from gp3jax import scenes, sensing  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _drop_compiled_programs():
    """Each program XLA compiles for the CPU holds a few memory mappings, and a process may hold only so many
    (vm.max_map_count, 65,530 by default): the whole suite in one process ran out of them. A module's programs
    are dropped when it ends, so the suite holds one module's at a time."""
    yield
    jax.clear_caches()


@pytest.fixture(scope="session")
def scene2():
    return scenes.sample(2, 0)


@pytest.fixture(scope="session")
def obs2(scene2):
    return sensing.observe(scene2)


@pytest.fixture(scope="session")
def three_scenes():
    """Clouds (M = 128, 12 slots) and targets of a scenario 1, 2 and 3 scene (seeds 3, 4, 5)."""
    from gp3jax import pointcloud

    clouds, targets = [], []
    for scenario, seed in ((1, 3), (2, 4), (3, 5)):
        spec = scenes.sample(scenario, seed)
        clouds.append(pointcloud.cloud_from_observation(sensing.observe(spec), spec.shelf, num_points=128,
                                                        num_slots=12))
        targets.append(spec.target)
    return clouds, targets
