"""Shared fixtures: scenes and observations are built once per session to keep the suite fast.

Compiled programs are shared too: the suite and the `gp3` commands it runs keep JAX's persistent compilation
cache in `.pytest_cache/xla` of the checkout, so a program that several test modules (or xdist workers, or child
processes) compile is compiled once, and a second run of the suite reads everything from disk."""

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


# Speed tiers (markers registered in pyproject.toml; `make test-fast` leaves out all four). Whole modules first,
# then single tests that take more than about 20 s on 2 cores (a few oracle searches of test_search from about
# 10 s, to keep `make test-fast` short), from `pytest --durations=0`.
_MODULE_MARKS = {
    "test_arm_execute": ("robosuite", "slow"),
    "test_robosuite_env": ("robosuite",),
    "test_compile_cache": ("subprocess",),
    "test_distributed": ("subprocess",),
    "test_sharding": ("subprocess",),
    "test_data_gen_mjx": ("mjx",),
}
_TEST_MARKS = {
    "test_data_gen.py::test_cpu_and_mjx_give_the_same_labels": ("mjx", "slow"),
    "test_data_gen.py::test_worker_pool_writes_the_serial_run_shards": ("subprocess", "slow"),
    "test_neighbourhood.py::test_mjx_neighbourhood_rollouts_give_cpu_labels": ("mjx", "slow"),
    "test_world_sensing.py::test_mjx_accepts_the_world": ("mjx",),
    "test_data_gen_mjx.py::test_two_scenes_in_one_batch_match_cpu": ("slow",),
    "test_data_gen_mjx.py::test_generate_mjx_packs_shards_like_cpu": ("slow",),
    "test_search.py::test_every_move_is_prehensile": ("slow",),
    "test_search.py::test_plan_length_is_minimal_on_random_scenes": ("slow",),
    "test_search.py::test_literal_mode_plans_are_literal_valid": ("slow",),
    "test_search.py::test_pruning_never_empties_a_node_with_prehensile_moves": ("slow",),
    "test_search.py::test_batched_equals_single_and_same_key_same_plan": ("slow",),
    "test_search.py::test_network_planner_moves_follow_its_own_decision": ("slow",),
    "test_search.py::test_psi_over_several_samplings": ("slow",),
    "test_search.py::test_search_plans_alike_with_phi_on_the_live_slots_or_on_every_slot": ("slow",),
    "test_search.py::test_fallback_thresholds_plan_where_the_first_finds_nothing": ("slow",),
    "test_search.py::test_psi_veto_zeroes_exactly_the_pairs_the_cloud_shows_blocked": ("slow",),
    "test_search.py::test_network_scores_of_a_node_equal_those_of_its_rows_one_by_one": ("slow",),
    "test_search.py::test_psi_ensemble_members_score_like_samplings": ("slow",),
    "test_search.py::test_transpositions_keep_the_plans_and_save_evaluations": ("slow",),
    "test_search.py::test_priority_of_the_live_slots_pooled_equals_that_of_every_slot": ("slow",),
    "test_search.py::test_packing_widths_and_their_plans": ("slow",),
    "test_search.py::test_psi_mirror_reads_the_mirrored_scene_from_the_mirrored_viewpoints": ("slow",),
    "test_pruning.py::test_pooled_pruning_plans_a_batch_as_it_plans_each_scene": ("slow",),
    "test_plan_buckets.py::test_fallback_rungs": ("slow",),
    "test_plan_buckets.py::test_a_batch_of_3_padded_to_4_plans_each_scene_as_alone": ("slow",),
    "test_plan_buckets.py::test_a_batch_mixing_fallback_scenes_plans_each_as_alone_and_compiles_nothing": ("slow",),
    "test_plan_buckets.py::test_allowed_moves_in_a_padded_batch": ("slow",),
    "test_pruning.py::test_pruned_roots_scored_together_equal_those_scored_one_by_one": ("slow",),
    "test_pruning.py::test_pruning_planner_plans_and_bad_settings_are_refused": ("slow",),
    "test_pruning.py::test_pruned_scores_equal_the_full_ones_on_the_pairs_they_score": ("slow",),
    "test_pieces.py::test_split_scores_are_the_smallest_over_the_piece_clouds": ("slow",),
    "test_training.py::test_priority_run_lowers_td_error_target": ("slow",),
    "test_training.py::test_run_keeps_best_logs_and_resumes_like_an_unbroken_run": ("slow",),
    "test_train.py::test_prehensile_learns_front_back": ("slow",),
    "test_train.py::test_priority_bellman_reduces_td_error": ("slow",),
    "test_train.py::test_target_network_update": ("slow",),
    "test_evaluate.py::test_two_episodes_per_planner": ("slow",),
    "test_evaluate.py::test_rerun_resumes_and_refuses_another_run": ("slow",),
    "test_nets.py::test_bfloat16_compute_is_close_to_float32": ("slow",),
    "test_nets.py::test_leading_dims_and_chunking": ("slow",),
    "test_baselines.py::test_network_psi_scores_only_the_rows_asked_for_and_equal_the_full_table": ("slow",),
    "test_cli.py::test_plan_json": ("slow",),
    "test_cli.py::test_pretrained_planner_loads_weights_from_a_folder": ("slow",),
    "test_shipped_weights.py::test_pretrained_planner_plans_a_scene_on_cpu": ("slow",),
}


def pytest_collection_modifyitems(config, items):
    for item in items:
        module = item.path.stem
        name = f"{item.path.name}::{item.originalname}"
        for mark in _MODULE_MARKS.get(module, ()) + _TEST_MARKS.get(name, ()):
            item.add_marker(mark)
