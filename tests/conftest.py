"""Shared fixtures: scenes and observations are built once per session to keep the suite fast.

Compiled programs are shared too: the suite and the `gp3` commands it runs keep JAX's persistent compilation
cache in `.pytest_cache/xla` of the checkout, so a program that several test modules (or xdist workers, or child
processes) compile is compiled once, and a second run of the suite reads everything from disk.

Speed tiers are markers on the tests themselves (registered in pyproject.toml; `make test-fast` leaves out all four):
a module's `pytestmark` where all its tests share one, else a decorator on each test that takes more than about
20 s on 2 cores (from `pytest --durations=0`; a few oracle searches of test_search from about 10 s, to keep
`make test-fast` short)."""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
_CACHE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".pytest_cache", "xla")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", _CACHE)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
os.environ.setdefault("GP3_COMPILE_CACHE", os.environ["JAX_COMPILATION_CACHE_DIR"])

import jax  # noqa: E402
import pytest  # noqa: E402

from gp3jax.perception import sensing  # noqa: E402
from gp3jax.world import scenes  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _drop_compiled_programs():
    """Each program XLA compiles for the CPU holds a few memory mappings, and a process may hold only so many
    (vm.max_map_count, 65,530 by default): the whole suite in one process ran out of them. A module's programs
    are dropped when it ends, so the suite holds one module's at a time (the disk cache keeps them)."""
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
    from gp3jax.perception import pointcloud

    clouds, targets = [], []
    for scenario, seed in ((1, 3), (2, 4), (3, 5)):
        spec = scenes.sample(scenario, seed)
        clouds.append(pointcloud.cloud_from_observation(sensing.observe(spec), spec.shelf, num_points=128,
                                                        num_slots=12))
        targets.append(spec.target)
    return clouds, targets
