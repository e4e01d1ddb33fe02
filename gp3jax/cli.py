"""The `gp3` command line."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np

from data_gen.cli import add_generate_parser
from gp3jax.evaluation import harness
from gp3jax.evaluation.harness import (PLANNER_FLAGS, SEARCH_FLAGS, EvalConfig, add_evaluate_parser,
                                       add_psi_reading_arguments)
from gp3jax.planning.config import PlannerConfig, SearchConfig, add_arguments
from gp3jax.runtime import compile_cache

SCENE_CHOICES = (1, 2, 3, 4)
"""`gp3 observe` and `gp3 plan`: the paper's scenarios and scenario 4 of household meshes
(`gp3jax.world.scenes.ALL_SCENARIOS`, not imported here: a command's --help loads no world)."""


def _viewpoints(setting: str):
    # Per command: each command loads only the stages it runs.
    from gp3jax.perception import sensing

    return sensing.REAL_VIEWPOINTS if setting == "real" else sensing.PAPER_VIEWPOINTS


def observe_scene(scenario: int, seed: int, out: str, setting: str = "paper", noise: bool = False,
                  num_points: int = 2048, gripper: str = "box") -> dict:
    """Sample a scene (its target retrievable by `gripper`, `gripper_2f85.gripper_spec`), observe it from every
    viewpoint, merge the cloud and write pictures, scene.json and the observation file observation.npz
    (`gp3jax.perception.observation_file`'s format) to `out`."""
    # Per command: each command loads only the stages it runs.
    from gp3jax.execution import gripper_2f85
    from gp3jax.perception import observation_file, pictures, pointcloud, sensing
    from gp3jax.world import scenes

    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()
    spec = gripper_2f85.gripper_spec(gripper)
    scene = (scenes.real_setting(scenario, seed, gripper=spec) if setting == "real"
             else scenes.sample(scenario, seed, gripper=spec))
    t1 = time.perf_counter()
    obs = sensing.observe(scene, _viewpoints(setting), noise=sensing.DepthNoise() if noise else None, seed=seed)
    t2 = time.perf_counter()
    cloud = pointcloud.cloud_from_observation(obs, scene.shelf, num_points=num_points, seed=seed,
                                              num_slots=max(pointcloud.DEFAULT_NUM_SLOTS, scene.num_objects))
    cloud.xyz.block_until_ready()
    t3 = time.perf_counter()
    with open(os.path.join(out, "scene.json"), "w") as f:
        f.write(scene.to_json())
    # The observation file format (`gp3jax.perception.observation_file`), with the simulator's ids as masks and the
    # merged cloud.
    observation_file.save(os.path.join(out, "observation.npz"), obs, scene.shelf, masks=obs.ids, target=scene.target,
                          cloud_xyz=np.asarray(cloud.xyz), cloud_obj=np.asarray(cloud.obj),
                          cloud_valid=np.asarray(cloud.valid))
    drawn = pictures.save_views(obs, out) + [pictures.save_cloud(cloud, scene, out)]
    obj = np.asarray(cloud.obj)[np.asarray(cloud.valid)]
    return {
        "scenario": scenario,
        "seed": seed,
        "setting": setting,
        "objects": [o.mesh or o.kind for o in scene.objects],
        "target": scene.target,
        "target_pixels_per_view": [int((obs.ids[k] == scene.target).sum()) for k in range(len(obs.angles))],
        "cloud_points": int(len(obj)),
        "points_per_object": [int((obj == k).sum()) for k in range(scene.num_objects)],
        "background_points": int((obj < 0).sum()),
        "seconds": {"scene": round(t1 - t0, 3), "observe": round(t2 - t1, 3), "cloud": round(t3 - t2, 3)},
        "files": sorted(os.path.join(out, f) for f in ("scene.json", "observation.npz")) + drawn,
    }


def add_plan_arguments(p: argparse.ArgumentParser) -> None:
    """`gp3 plan`'s planner settings, derived from SearchConfig and PlannerConfig (defaults are the fields')."""
    add_arguments(p, SearchConfig, {"num_simulations": SEARCH_FLAGS["num_simulations"]})
    add_arguments(p, PlannerConfig, {"psi_prune": PLANNER_FLAGS["psi_prune"]})
    add_psi_reading_arguments(p)


def cmd_observe(args: argparse.Namespace) -> int:
    summary = observe_scene(args.scenario, args.seed, args.out, args.setting, args.noise, args.num_points)
    print(json.dumps(summary, indent=1))
    return 0


def _planner(oracle: bool, sims: int, psi_prune: float | None = None, psi_pieces: int = EvalConfig.psi_pieces,
             psi_veto: float | None = EvalConfig.psi_veto, gripper: str = "box"):
    """GP3 on the shipped weights of `gripper`, or on the oracle of its footprint."""
    # Per command: each command loads only the stages it runs.
    from gp3jax.execution import gripper_2f85
    from gp3jax.planning import config, planner
    from gp3jax.planning.config import PlannerConfig, SearchConfig

    split = None if oracle else config.from_count(psi_pieces)  # raises for bad counts
    cfg = PlannerConfig(search=SearchConfig(num_simulations=sims),
                        psi_prune=None if oracle else psi_prune, psi_pieces=split,
                        psi_veto=None if oracle else psi_veto)
    if oracle:
        return planner.Planner.with_oracle(cfg, gripper=gripper_2f85.gripper_spec(gripper))
    try:
        return planner.Planner.pretrained(cfg, weights=harness.default_weights("robosuite", gripper))
    except FileNotFoundError as e:
        raise ValueError(f"{e}; or pass --oracle") from e


def plan_from_file(args: argparse.Namespace) -> int:
    """`gp3 plan --observation FILE --target T`: plan on an observation file (`gp3jax.planning.observed_plan`)."""
    # Per command: each command loads only the stages it runs.
    from gp3jax.perception import observation_file
    from gp3jax.planning import config, observed_plan
    from gp3jax.planning.config import SearchConfig

    if args.target is None:
        raise ValueError("--observation needs --target (pixel:VIEW,ROW,COL, point:X,Y,Z or an object index)")
    if args.oracle:
        raise ValueError("--oracle plans on a simulated scene's ground truth, not on an observation file")
    obs = observation_file.load(args.observation)
    labels = observed_plan.label(obs, args.segmentation)
    p = observed_plan.planner_for(obs, labels.num_objects, search=SearchConfig(num_simulations=args.simulations),
                                  psi_prune=args.psi_prune, psi_pieces=config.from_count(args.psi_pieces),
                                  psi_veto=args.psi_veto)
    t0 = time.perf_counter()
    result = observed_plan.plan_observation(obs, args.target, p, labels=labels, seed=args.seed)
    out = {"observation": args.observation, **result.to_dict(p.angles),
           "seconds": round(time.perf_counter() - t0, 3)}
    return _print_plan(args, args.observation, out, result)


def plan_from_cloud(args: argparse.Namespace) -> int:
    """`gp3 plan --cloud FILE --shelf W,D,H --target T`: plan on a point-cloud file
    (`gp3jax.planning.observed_cloud`)."""
    # Per command: each command loads only the stages it runs.
    from gp3jax.perception import cloud_file
    from gp3jax.planning import config, observed_cloud
    from gp3jax.planning.config import SearchConfig

    if args.observation:
        raise ValueError("pass --observation FILE or --cloud FILE, not both")
    if args.shelf is None:
        raise ValueError("--cloud needs --shelf WIDTH,DEPTH,HEIGHT (metres): a cloud does not say where the shelf is")
    if args.target is None:
        raise ValueError("--cloud needs --target (point:X,Y,Z or an object index)")
    if args.oracle:
        raise ValueError("--oracle plans on a simulated scene's ground truth, not on a point-cloud file")
    shelf = observed_cloud.parse_shelf(args.shelf)
    pose = observed_cloud.parse_pose(args.shelf_pose) if args.shelf_pose else None
    angles = _parse_angles(args.angles)
    pf = cloud_file.read(args.cloud)
    labels = observed_cloud.label_points(pf, shelf, args.segmentation, pose, path=args.cloud)
    p = observed_cloud.planner_for(shelf, angles, labels.num_objects,
                                   search=SearchConfig(num_simulations=args.simulations),
                                   psi_prune=args.psi_prune, psi_pieces=config.from_count(args.psi_pieces),
                                   psi_veto=args.psi_veto)
    t0 = time.perf_counter()
    result = observed_cloud.plan_cloud(pf, shelf, args.target, p, labels=labels, seed=args.seed, path=args.cloud)
    out = {"cloud": args.cloud, "points": pf.num_points, **result.to_dict(p.angles),
           "seconds": round(time.perf_counter() - t0, 3)}
    return _print_plan(args, args.cloud, out, result)


def _parse_angles(text: str | None) -> tuple[float, ...]:
    from gp3jax.world.geometry import PAPER_ANGLES  # per command, as above

    if text is None:
        return tuple(PAPER_ANGLES)
    try:
        angles = tuple(float(a) for a in text.split(","))
    except ValueError:
        raise ValueError(f"--angles {text!r}: expected degrees separated by commas, e.g. -20,-10,0,10,20") from None
    if not angles or not all(np.isfinite(angles)):
        raise ValueError(f"--angles {text!r}: expected degrees separated by commas, e.g. -20,-10,0,10,20")
    return angles


def _print_plan(args: argparse.Namespace, source: str, out: dict, result) -> int:
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{source}: {out['num_objects']} objects ({out['segmentation']}), target object "
          f"{out['target']} (id {out['target_id']})" + ("" if result.plan.found else ": no valid plan found"))
    for m in out["moves"]:
        a = m["approach"]
        print(f"  {'grasp target' if m['is_target'] else 'relocate':>12s} {m['object']:2d} (id {m['object_id']}) "
              f"at {m['centroid']} from {m['angle']:+.0f} deg: start {a['start']}, direction {a['direction']}, "
              f"opening {a['opening']:.3f} m")
    return 0


def cmd_plan(args: argparse.Namespace) -> int:
    # Per command: each command loads only the stages it runs.
    from gp3jax.perception import pointcloud, sensing
    from gp3jax.world import scenes

    if args.cloud:
        return plan_from_cloud(args)
    for flag in ("shelf", "shelf_pose", "angles"):
        if getattr(args, flag) is not None:
            raise ValueError(f"--{flag.replace('_', '-')} describes a point-cloud file: pass --cloud FILE too")
    if args.observation:
        return plan_from_file(args)
    if args.target is not None:
        raise ValueError("--target names an object of an observation file: pass --observation FILE too")
    scene = scenes.real_setting(args.scenario, args.seed) if args.setting == "real" else scenes.sample(
        args.scenario, args.seed)
    p = _planner(args.oracle, args.simulations, args.psi_prune, args.psi_pieces, args.psi_veto)
    cloud, truth = None, scene
    if not p.needs_scene:  # networks plan from what the cameras see
        obs = sensing.observe(scene, sensing.Viewpoints(p.angles))
        cloud = pointcloud.cloud_from_observation(obs, scene.shelf, num_points=1024, seed=args.seed,
                                                  num_slots=p.config.num_slots, samples=p.config.cloud_samples)
        truth = None
    t0 = time.perf_counter()
    plan = p.plan(cloud, scene.target, scene=truth, seed=args.seed)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    plan = p.plan(cloud, scene.target, scene=truth, seed=args.seed)
    again = time.perf_counter() - t0
    out = {"scenario": args.scenario, "seed": args.seed, "target": scene.target,
           "planner": "oracle" if args.oracle else "gp3", **plan.to_dict(p.angles),
           "seconds": {"first_call": round(first, 3), "plan": round(again, 4)}}
    if args.json:
        print(json.dumps(out))
    else:
        moves = ", ".join(f"{o} from {a:+.0f}°" for o, a in zip(plan.objects, out.get("view_angles", [])))
        print(f"scenario {args.scenario}, seed {args.seed}: target {scene.target}; "
              + (f"relocate [{moves}] then grasp the target from {out['target_angle']:+.0f}°" if plan.found
                 else "no valid plan found"))
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    # Per command: each command loads only the stages it runs.
    from gp3jax.evaluation import episode
    from gp3jax.execution import gripper_2f85
    from gp3jax.execution.physical import PhysicalExecutor
    from gp3jax.world import scenes

    hand = args.arm or "box"
    summary = observe_scene(2, 0, args.out, gripper=hand)
    print(f"gp3 demo: scenario 2, seed 0 ({len(summary['objects'])} objects, target = object {summary['target']})")
    print(f"  observed from 7 viewpoints, target pixels per view: {summary['target_pixels_per_view']}")
    print(f"  merged cloud: {summary['cloud_points']} points, {summary['points_per_object']} per object, "
          f"{summary['background_points']} background")
    print("  wrote: " + ", ".join(summary["files"]))
    scene = scenes.sample(2, 0, gripper=gripper_2f85.gripper_spec(hand))
    what = "the geometric oracle" if args.oracle else "the shipped ψ/φ networks"
    if args.arm:
        # robosuite loads only for --arm.
        from gp3jax.execution.arm import ArmExecutor
        from gp3jax.execution.robosuite_env import OVERVIEW_CAMERA, rendering_problem

        camera = None
        if args.frames:
            problem = rendering_problem()
            if problem:
                print(f"  no frames: {problem}; set MUJOCO_GL=egl (or osmesa) where an offscreen GL exists")
            else:
                camera = OVERVIEW_CAMERA
        executor = ArmExecutor(scene, gripper=args.arm, render_camera=camera)
        how = f"carried out by the UR5e with the {args.arm} gripper in robosuite"
    else:
        executor, how = PhysicalExecutor(scene), "pick-and-place simulated in MuJoCo"
    print(f"  planned episode (GP3 search on {what}, {how}):")
    result = episode.run_episode(scene, _planner(args.oracle, 32, gripper=hand), executor=executor,
                                 log=lambda m: print("    " + m))
    print(f"  {'success' if result.success else 'failure'} ({result.reason}): {result.pick_and_places} "
          f"pick-and-places, {result.collisions} collisions, plan times (s) "
          f"{[round(t, 3) for t in result.plan_seconds]}")
    with open(os.path.join(args.out, "episode.json"), "w") as f:
        json.dump(result.to_dict(), f, indent=1)
    if args.arm and args.frames and camera is not None:
        print("  wrote " + executor.save_frames(os.path.join(args.out, "arm_frames.png")))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gp3", description="GP3 grasp planning on a lateral-access shelf")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("demo", help="observe a scenario-2 scene, write its pictures and run a planned episode")
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.add_argument("--oracle", action="store_true", help="search on exact geometric answers instead of ψ/φ")
    p.add_argument("--arm", choices=("box", "robotiq"), help="carry the plan out with the UR5e of the robosuite "
                   "LateralShelf environment and this gripper, instead of a floating gripper")
    p.add_argument("--frames", action="store_true", help="with --arm: also write a strip of frames (needs GL)")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("observe", help="sample a scene, render its depth views and merged cloud to a folder")
    p.add_argument("--scenario", type=int, default=2, choices=SCENE_CHOICES,
                   help="1-3: the paper's scenarios; 4: household mesh objects")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--setting", choices=("paper", "real"), default="paper",
                   help="paper: 60 x 35 cm, 12 objects, 7 views; real: 40 x 28 cm, 8 objects, 5 views")
    p.add_argument("--noise", action="store_true", help="add depth noise")
    p.add_argument("--num-points", type=int, default=2048, help="points in the merged cloud")
    p.set_defaults(func=cmd_observe)

    p = sub.add_parser("plan", help="plan the relocations that free a scene's target (a sampled scene, or an "
                       "observation file)")
    p.add_argument("--scenario", type=int, default=2, choices=SCENE_CHOICES,
                   help="1-3: the paper's scenarios; 4: household mesh objects")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--setting", choices=("paper", "real"), default="paper")
    p.add_argument("--oracle", action="store_true", help="search on exact geometric answers instead of ψ/φ")
    add_plan_arguments(p)
    p.add_argument("--json", action="store_true", help="print the plan as one JSON object")
    p.add_argument("--observation", metavar="FILE", help="plan on an observation file (.npz, "
                   "docs/observation_format.md; `gp3 observe` writes one) instead of a sampled scene")
    p.add_argument("--target", metavar="PIXEL|POINT|INDEX", help="with --observation: the object to retrieve, as "
                   "pixel:VIEW,ROW,COL, point:X,Y,Z (metres, shelf frame) or an object index (a mask id, or a "
                   "segment with depth segmentation)")
    p.add_argument("--segmentation", choices=("auto", "masks", "depth"), default="auto",
                   help="with --observation: objects from the file's masks, or segmented from depth alone "
                        "(auto: masks where the file has them); with --cloud: from its per-point labels, or "
                        "segmented from the points' geometry")
    p.add_argument("--cloud", metavar="FILE", help="plan on a point cloud (.ply or .pcd, points in the shelf frame, "
                   "an optional per-point label/instance/segment property; docs/observation_format.md) instead of "
                   "a sampled scene; needs --shelf and --target point:X,Y,Z or an index")
    p.add_argument("--shelf", metavar="W,D,H", help="with --cloud: the shelf compartment's inner width, depth and "
                   "height (metres)")
    p.add_argument("--shelf-pose", metavar="POSE", help="with --cloud: the shelf frame's pose in the cloud's frame, "
                   "X,Y,Z,QW,QX,QY,QZ or 16 numbers of a [4, 4] row by row (default: the points are in the shelf "
                   "frame)")
    p.add_argument("--angles", metavar="DEG,...", help="with --cloud: the viewpoint angles GP3 approaches from "
                   "(default the paper's: --angles=-30,-20,-10,0,10,20,30)")
    p.set_defaults(func=cmd_plan)

    add_generate_parser(sub)
    _add_train_parser(sub)
    _add_eval_nets_parser(sub)
    add_evaluate_parser(sub)
    _add_view_parser(sub)
    return parser


def cmd_view(args: argparse.Namespace) -> int:
    # Per command: each command loads only the stages it runs.
    from gp3jax.viewer import sources
    from gp3jax.viewer.record import write_html
    from gp3jax.viewer.server import ViewerApp, require_viser

    if args.record is None:  # fail before planning when the live viewer cannot start
        try:
            require_viser()
        except ImportError as e:
            print(f"gp3 view: error: {e}", file=sys.stderr)
            return 2
    if args.source is None:
        scenario, seed = 2 if args.scenario is None else args.scenario, 0 if args.seed is None else args.seed
        print(f"gp3 view: planning scenario {scenario}, seed {seed} ...")
        vs = sources.from_scenario(scenario, seed, args.setting, args.oracle,
                                   args.num_points or sources.DEFAULT_NUM_POINTS, args.simulations, args.executor,
                                   log=lambda m: print("  " + m))
    else:
        vs = sources.load(args.source, scenario=args.scenario, seed=args.seed, oracle=args.oracle or None,
                          planner=args.planner, episode=args.episode, num_points=args.num_points,
                          target=args.target, segmentation=args.segmentation)
    if args.record is not None:
        print(f"wrote {write_html(vs, args.record)} (opens in a browser without a server)")
        return 0
    app = ViewerApp(vs, host=args.host, port=args.port)
    if app.port != args.port:
        print(f"port {args.port} is in use: serving on port {app.port} instead")
    print(f"gp3 view: {vs.title}\n  open {app.url} (Ctrl-C stops)")
    app.wait()
    return 0


def _add_view_parser(sub) -> None:
    p = sub.add_parser("view", help="see a plan in 3-D: shelf, cloud, viewpoints, every move's approach and ψ, "
                       "in the browser")
    p.add_argument("source", nargs="?", default=None,
                   help="an episode.json (gp3 demo), an episodes.jsonl, a gp3 evaluate folder or an observation "
                        ".npz (docs/observation_format.md); default: plan --scenario/--seed now")
    p.add_argument("--target", default=None, help="of an observation file: pixel:VIEW,ROW,COL, point:X,Y,Z or an "
                   "index (default: the file's own target)")
    p.add_argument("--segmentation", choices=("auto", "masks", "depth"), default="auto",
                   help="of an observation file: objects from its masks or from depth alone (default auto)")
    p.add_argument("--scenario", type=int, default=None, choices=SCENE_CHOICES,
                   help="scenario to plan (default 2; 4: household mesh objects)")
    p.add_argument("--seed", type=int, default=None, help="scene seed (default 0)")
    p.add_argument("--setting", choices=("paper", "real"), default="paper")
    p.add_argument("--oracle", action="store_true",
                   help="plan, and read ψ and φ, on exact geometric answers instead of the ψ/φ networks")
    add_arguments(p, SearchConfig, {"num_simulations": SEARCH_FLAGS["num_simulations"]})
    p.add_argument("--executor", choices=("kinematic", "physical"), default="kinematic",
                   help="how a planned episode's moves are carried out: by geometry, or in CPU MuJoCo")
    p.add_argument("--num-points", type=int, default=None, help="points in each move's merged cloud (default 1024)")
    p.add_argument("--planner", default=None, help="of a gp3 evaluate folder: the planner's episodes (default: any)")
    p.add_argument("--episode", type=int, default=None, help="of a gp3 evaluate folder: the episode (default: first)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080, help="port (default 8080; taken: the next free one)")
    p.add_argument("--record", metavar="FILE", default=None,
                   help="write a self-contained HTML file that opens without a server, instead of serving")
    p.set_defaults(func=cmd_view)


def cmd_train(args: argparse.Namespace) -> int:
    # Per command: each command loads only the stages it runs.
    from gp3jax.training import runs

    cfg = runs.RunConfig(net=args.net, config=args.config, steps=args.steps, batch_size=args.batch_size,
                         eval_every=args.eval_every, eval_batches=args.eval_batches, holdout=args.holdout,
                         context=args.context, seed=args.seed, learning_rate=args.lr,
                         time_limit=args.time_limit, init=args.init, labels=args.labels,
                         augment=args.augment)
    best = runs.run(args.data, args.out, cfg)
    print(json.dumps({"out": args.out, "best": best}, indent=1, default=float))
    return 0


def cmd_eval_nets(args: argparse.Namespace) -> int:
    # Per command: each command loads only the stages it runs.
    from gp3jax.nets import io as nets_io
    from gp3jax.planning.config import WEIGHTS_DIR
    from gp3jax.runtime import provenance
    from gp3jax.training import eval_nets

    path = args.weights or os.path.join(WEIGHTS_DIR, "prehensile.npz")
    cfg = eval_nets.EvalConfig(scenes=args.scenes, scenarios=tuple(args.scenarios),
                               pairs_per_scene=args.pairs_per_scene, num_points=args.num_points,
                               context=args.context, seed=args.seed)
    params, net_cfg = nets_io.load_params(path, "prehensile")
    net_cfg = dataclasses.replace(net_cfg, compute_dtype=args.compute_dtype)
    command = ["gp3", "eval-nets", *getattr(args, "argv", [])]
    result = {"weights": os.path.relpath(path), "compute_dtype": net_cfg.compute_dtype, **provenance.stamp(command),
              **eval_nets.evaluate(params, net_cfg, cfg)}
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
            f.write("\n")
    rows = [("all", result["overall"])] + [(f"scenario {k}", v) for k, v in result["per_scenario"].items()]
    for name, r in rows:
        if r.get("n", 1) == 0:
            continue
        sim, orc = r["vs_sim"], r["vs_oracle"]
        print(f"{name:>11}: {sim['n']:6d} states  vs simulator acc {sim['accuracy']:.3f} prec {sim['precision']:.3f} "
              f"rec {sim['recall']:.3f} false-prehensile {sim['false_prehensile']:.3f} ece {sim['ece']:.3f}"
              f"  | vs oracle acc {orc['accuracy']:.3f}")
    safe = result["overall"].get("safe_threshold_vs_sim", {})
    if safe.get("threshold") is not None:
        print(f"threshold {safe['threshold']:.2f} keeps false-prehensile at {safe['false_prehensile']:.3f} "
              f"(accuracy {safe['accuracy']:.3f}, recall {safe['recall']:.3f})")
    return 0


def _add_eval_nets_parser(sub) -> None:
    p = sub.add_parser("eval-nets", help="score ψ against simulator labels and the oracle on fresh scenes")
    p.add_argument("--weights", default=None,
                   help="ψ weight file (default: the shipped gp3jax/weights/prehensile.npz)")
    p.add_argument("--scenes", type=int, default=50, help="scenes per scenario")
    p.add_argument("--scenarios", type=int, nargs="+", choices=(1, 2, 3), default=[1, 2, 3])
    p.add_argument("--pairs-per-scene", type=int, default=12, help="approaches (j, k) rolled out per scene; 0 = all")
    p.add_argument("--num-points", type=int, default=1024)
    p.add_argument("--context", choices=("pair", "scene"), default="pair")
    p.add_argument("--compute-dtype", choices=("float32", "bfloat16"), default="float32",
                   help="dtype of ψ's grouped layers (NetConfig.compute_dtype)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="write the full results as JSON here")
    p.set_defaults(func=cmd_eval_nets)


def _add_train_parser(sub) -> None:
    p = sub.add_parser("train", help="train ψ or φ on generated shards (resumes from OUT.ckpt.npz)")
    p.add_argument("--net", choices=("prehensile", "priority"), required=True)
    p.add_argument("--data", required=True, nargs="+",
                   help="folder(s) of shards written by gp3 generate (one kind and cloud size)")
    p.add_argument("--out", required=True, help="weights file (.npz); metrics, curve and checkpoint go beside it")
    p.add_argument("--config", choices=("small", "paper"), default="small")
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--eval-every", type=int, default=200)
    p.add_argument("--eval-batches", type=int, default=8)
    p.add_argument("--holdout", type=float, default=0.1, help="fraction of shards held out for evaluation")
    p.add_argument("--context", choices=("pair", "scene"), default="pair", help="ψ state context")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--init", default=None, help="weights file (same net and config) to fine-tune from")
    p.add_argument("--labels", choices=("sim", "sim-and-oracle"), default="sim",
                   help="ψ targets: the simulator's, or prehensile only where the geometric oracle agrees too")
    p.add_argument("--augment", choices=("none", "mirror", "merge", "mirror+merge"), default="none",
                   help="mirror: reflect half of the training states across the shelf's centre plane (exact: "
                        "the shelf, scenes, viewpoints and gripper are symmetric about it); merge (ψ): join the "
                        "object nearest to i into i in some states, labelled by both objects' labels")
    p.add_argument("--time-limit", type=float, default=None,
                   help="seconds: evaluate, keep the best and stop once training has run this long")
    p.set_defaults(func=cmd_train)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    args.argv = argv[1:]
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    compile_cache.enable()
    try:
        return int(args.func(args))
    except (ValueError, OSError) as e:  # bad input, or a folder or file that cannot be read or written
        print(f"gp3 {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
