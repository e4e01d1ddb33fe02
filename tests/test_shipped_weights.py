"""The weights shipped in gp3jax/weights/: format, config, recipe, and one CPU plan with them."""

import json
import os

import jax
import numpy as np
import pytest

from gp3jax.nets import SMALL, io as nets_io
from gp3jax.perception import pointcloud, sensing
from gp3jax.planning.config import WEIGHTS_DIR, PlannerConfig, SearchConfig
from gp3jax.planning.planner import Planner
from gp3jax.world import scenes


def test_files_load_with_the_cpu_config():
    for net in ("prehensile", "priority"):
        path = os.path.join(WEIGHTS_DIR, f"{net}.npz")
        assert os.path.getsize(path) < 8 * 2**20  # small enough to ship
        params, cfg = nets_io.load_params(path, net)
        assert cfg == SMALL
        leaves = [np.asarray(x) for x in jax.tree.leaves(params)]
        assert all(x.dtype == np.float32 and np.isfinite(x).all() for x in leaves)


def test_recipe_says_how_they_were_made():
    with open(os.path.join(WEIGHTS_DIR, "RECIPE.json")) as f:
        recipe = json.load(f)
    assert any(c.split()[2:4] == ["train", "--net"] or " train " in c for c in recipe["commands"])
    assert {"prehensile", "priority"} <= recipe["data"].keys()
    for runs in recipe["data"].values():
        for run in runs:
            assert run["version"] and isinstance(run["seed"], int) and run["counts"]["samples"] > 0
    assert recipe["device"]["kind"] and recipe["versions"]["jax"]
    assert recipe["metrics"]["prehensile"]["best"]["eval_accuracy"] > 0.5


@pytest.mark.slow
def test_pretrained_planner_plans_a_scene_on_cpu():
    scene = scenes.sample(1, 3)
    obs = sensing.observe(scene)
    cloud = pointcloud.cloud_from_observation(obs, scene.shelf, num_points=1024, seed=0)
    planner = Planner.pretrained(PlannerConfig(search=SearchConfig(num_simulations=16)))
    plan = planner.plan(cloud, scene.target)
    assert plan.found
    assert scene.target not in plan.objects and len(set(plan.objects)) == len(plan.objects)
    assert all(0 <= o < scene.num_objects for o in plan.objects) and 0 <= plan.target_view < 7


def test_pretrained_planner_takes_a_compute_dtype():
    planner = Planner.pretrained(compute_dtype="bfloat16")
    assert planner.evaluator.prehensile.score.keywords["cfg"].compute_dtype == "bfloat16"
    assert planner.evaluator.priority.score.keywords["cfg"].compute_dtype == "bfloat16"
    with pytest.raises(ValueError, match="compute_dtype"):
        Planner.pretrained(compute_dtype="float16")


def test_the_2f85_weights_load_say_how_they_were_made_and_are_the_robotiq_default():
    from gp3jax.evaluation import harness

    folder = os.path.join(WEIGHTS_DIR, "robotiq")
    for net in ("prehensile", "priority"):
        params, cfg = nets_io.load_params(os.path.join(folder, f"{net}.npz"), net)
        assert cfg == SMALL
    with open(os.path.join(folder, "RECIPE.json")) as f:
        recipe = json.load(f)
    stage = recipe["stage"]
    assert any("--gripper robotiq" in c for c in stage["commands"]) and recipe["init"].endswith("prehensile.npz")
    assert stage["data"][0]["config"]["gripper"] == "robotiq" and stage["data"][0]["counts"]["samples"] > 0
    # Labelled under the grasp rule the executors use now.
    from gp3jax.execution.grasp_world import ROBOTIQ_GRASP

    assert stage["data"][0]["config"]["grasp"] == ROBOTIQ_GRASP and recipe["grasp"].startswith(ROBOTIQ_GRASP)
    assert stage["metrics"]["best"]["eval_accuracy"] > 0.9
    # The 2F-85 gets its own ψ by default; the box gripper and the kinematic executor the shipped one.
    cfg = harness.EvalConfig(scenarios=(1,), episodes=1, planners=("gp3",), gripper="robotiq")
    assert cfg.weights == harness.ROBOTIQ_WEIGHTS
    assert harness.EvalConfig(scenarios=(1,), episodes=1, planners=("gp3",)).weights == harness.DEFAULT_WEIGHTS
    assert harness.EvalConfig(scenarios=(1,), episodes=1, planners=("gp3",), gripper="robotiq",
                              executor="kinematic").weights == harness.DEFAULT_WEIGHTS
    # A 2F-85 run's identity names its footprint, so that folders of the thin-footprint scenes are not resumed.
    assert harness.planner_identity(cfg, "gp3-oracle")["footprint"] == "gripper_2f85.planning_spec"
    box = harness.EvalConfig(scenarios=(1,), episodes=1, planners=("gp3-oracle",))
    assert "footprint" not in harness.planner_identity(box, "gp3-oracle")
    # ψ differs from the shipped one, φ is the shipped one.
    a = nets_io.load_params(os.path.join(folder, "prehensile.npz"), "prehensile")[0]
    b = nets_io.load_params(os.path.join(WEIGHTS_DIR, "prehensile.npz"), "prehensile")[0]
    assert any(not np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
