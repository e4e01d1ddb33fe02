"""The `generate` sub-command of the `gp3` CLI: `add_generate_parser(subparsers)` registers it.

  gp3 generate --kind prehensile|priority --scenes N --out DIR [--backend cpu|mjx] [--seed S] [--shard-size N]
               [--workers N] [--pairs-per-scene N] [--num-points M] [--mjx-impl auto|jax|warp] [--mjx-batch B]
               [--mjx-scenes S] [--[no-]mjx-compact] [--mjx-options K=V,...] [--neighbourhood off|default|K=V,...]
               [--structure-bin N] [--devices all|N] [--gripper box|robotiq]

Re-running the same command resumes after the last complete shard. With the GP3_* variables of
`gp3jax.runtime.distributed` set, each host runs the same command into one shared folder and makes its share of the
shards.
"""

from __future__ import annotations

import argparse
import json

from data_gen.generate import BACKENDS, DEFAULT_MJX_SCENES, DEFAULT_SHARD_SIZE
from data_gen.shards import KINDS

GPU_BATCH, CPU_BATCH = 16384, 1024
"""Default worlds a MJX call (`--mjx-batch`), where JAX's backend is a GPU and elsewhere."""


def cmd_generate(args: argparse.Namespace) -> int:
    from data_gen.generate import generate
    from data_gen.samples import SceneConfig
    from gp3jax.runtime import distributed

    process = distributed.initialize()

    cfg = SceneConfig(num_points=args.num_points, pairs_per_scene=args.pairs_per_scene, gripper=args.gripper)
    from data_gen.mjx_structure import StepOptions
    from data_gen.neighbourhood import Neighbourhood

    hood = None if args.neighbourhood == "off" else Neighbourhood.parse(args.neighbourhood)
    batch, mjx_scenes = args.mjx_batch, args.mjx_scenes
    if args.backend == "mjx" and batch is None:
        import jax

        # Wide calls where a GPU steps them: a step's fixed cost is shared by more worlds.
        batch = GPU_BATCH if jax.default_backend() == "gpu" else CPU_BATCH
    if mjx_scenes is None:  # enough scenes a call to fill its structures' calls (about 60 rollouts a scene)
        mjx_scenes = max(DEFAULT_MJX_SCENES, 3 * (batch or CPU_BATCH) // 64)
    mjx_options = ({"impl": args.mjx_impl, "batch_size": batch, "devices": args.devices,
                    "structure_bin": args.structure_bin, "options": StepOptions.parse(args.mjx_options),
                    "compact": args.mjx_compact}
                   if args.backend == "mjx" else None)
    manifest = generate(args.kind, args.scenes, args.out, backend=args.backend, seed=args.seed,
                        shard_size=args.shard_size, workers=args.workers, cfg=cfg, mjx_options=mjx_options,
                        mjx_scenes=mjx_scenes, process=process, neighbourhood=hood)
    print(json.dumps({"out": args.out, "process": list(process), "counts": manifest["counts"],
                      "label_stats": manifest["label_stats"]}, indent=1))
    return 0


def add_generate_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register `generate` on the sub-parsers of the gp3 CLI; returns its parser."""
    p = subparsers.add_parser("generate", help="generate ψ (prehensile) or φ (priority) training shards")
    p.add_argument("--kind", required=True, choices=KINDS, help="prehensile: ψ labels; priority: φ transitions")
    p.add_argument("--scenes", type=int, required=True, help="number of scenes (worlds) in the run")
    p.add_argument("--out", required=True, help="output folder (shards and manifest.json)")
    p.add_argument("--backend", choices=BACKENDS, default="cpu", help="cpu: MuJoCo; mjx: batched MJX (GPU)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--shard-size", type=int, default=DEFAULT_SHARD_SIZE, help="scenes per shard")
    p.add_argument("--workers", type=int, default=1,
                   help="processes over scenes (cpu: whole scenes; mjx: scene sampling and clouds)")
    p.add_argument("--pairs-per-scene", type=int, default=0,
                   help="(j, k) rollouts per scene, a random subset; 0 = all pairs")
    p.add_argument("--num-points", type=int, default=2048, help="points per stored cloud")
    p.add_argument("--mjx-impl", choices=("auto", "jax", "warp"), default="auto",
                   help="MJX implementation: warp (MuJoCo Warp; needs the [warp] extra), jax, or auto: warp where "
                        "warp-lang is installed and a GPU is present, jax otherwise; warp is part of the run's "
                        "identity")
    p.add_argument("--mjx-batch", type=int, default=None,
                   help=f"worlds per MJX call (default {GPU_BATCH} on a GPU, {CPU_BATCH} elsewhere)")
    p.add_argument("--devices", default=None, type=lambda v: v if v == "all" else int(v),
                   help="'all' or a count: shard each MJX batch's worlds over local devices (same samples)")
    p.add_argument("--structure-bin", type=int, default=4,
                   help="pad box and round counts to multiples of this, so that few MJX structures compile")
    p.add_argument("--mjx-options", default="default",
                   help="MJX step options, e.g. iterations=8,tolerance=1e-6 (data_gen.mjx_structure.StepOptions); "
                        "part of the run's identity")
    p.add_argument("--neighbourhood", default="off",
                   help="'off', or step each ψ approach in a world of the objects it can reach (the clean ones "
                        "that reached beyond it again in full): 'default' or fields, e.g. hops=2 "
                        "(data_gen.neighbourhood); either backend; part of the run's identity")
    p.add_argument("--gripper", choices=("box", "robotiq"), default="box",
                   help="the rollouts' gripper: the thin-finger box gripper, or robosuite's 2F-85 at the object's "
                        "preshape (its scenes are sampled retrievable by it); part of the run's identity")
    p.add_argument("--mjx-compact", action=argparse.BooleanOptionalAction, default=True,
                   help="Warp: carry only a call's live worlds into narrower segments as its shortest rollouts end "
                        "(the same labels, fewer world-steps)")
    p.add_argument("--mjx-scenes", type=int, default=None,
                   help="scenes (whole shards) whose rollouts are batched together in one MJX call (default: "
                        f"3 x batch / 64, at least {DEFAULT_MJX_SCENES}, so that each structure's calls fill)")
    p.set_defaults(func=cmd_generate)
    return p
