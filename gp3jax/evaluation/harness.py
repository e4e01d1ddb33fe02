"""The Table I harness: scenarios x episodes x planners, run in closed loop (`episode.run_episode`), summarised as
in the paper (success rate; pick-and-places and collisions averaged over successful episodes only).

    gp3 evaluate --scenario 1 2 3 --episodes 100 --planners gp3,gp3-oracle,lee,rots,lee-psi,rots-psi --out DIR

Planner names (`planners.PLANNERS`, checked by `resolve_planners`): "gp3" is GP3 on trained ψ/φ weights
(`--weights DIR` with prehensile.npz and priority.npz; refused when they are missing), "gp3-oracle" GP3's search on
the geometric oracle (`Planner.with_oracle()`, a perfect ψ); "lee", "rots" the TAMP baselines on cylinder
estimates; "lee-psi", "rots-psi" the same with ψ choosing the approach angle, ψ from `--psi oracle` (exact
answers from the scene, until weights ship) or `--psi network` (the ψ weights). Episode e of a scenario is the
scene `scenes.sample(scenario, seed + e)` (or `scenes.real_setting` with `--setting real`), the same for every
planner. Outputs in DIR: episodes.jsonl (one JSON object per episode), summary.json, table.txt, table1.png, and
run.json (the run's settings: the same command run again resumes where it stopped).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import multiprocessing as mp
import os
import time
from dataclasses import dataclass
from typing import Any, Sequence

from gp3jax.evaluation.executors import EXECUTORS, executor_spec
from gp3jax.evaluation.summary import format_table, save_plot, summarise
from gp3jax.planning.config import (AGGREGATES, DECISION_MODES, ROBOTIQ_WEIGHTS_DIR, WEIGHTS_DIR, PlannerConfig,
                                    SearchConfig, add_arguments, default_fallback, default_of, from_args, from_count)
from gp3jax.planning.planners import PLANNERS, planner_spec
SETTINGS = ("paper", "real")
SEGMENTATIONS = ("ids", "depth")
PSI_SOURCES = ("oracle", "network")
DEFAULT_WEIGHTS = WEIGHTS_DIR
ROBOTIQ_WEIGHTS = ROBOTIQ_WEIGHTS_DIR


ARM_EPISODES_PER_WORKER = 40
"""Episodes a worker process runs with the robosuite executor before a fresh one takes its place."""


def default_weights(executor: str, gripper: str) -> str:
    """The shipped weights of the gripper that carries the plans out: the 2F-85's for the physical and robosuite
    executors holding it, the box gripper's otherwise."""
    return ROBOTIQ_WEIGHTS if gripper == "robotiq" and executor != "kinematic" else DEFAULT_WEIGHTS


_GP3_SETTINGS = {  # EvalConfig's flat settings of GP3's planner: how each reads off its PlannerConfig
    "simulations": lambda g: g.search.num_simulations,
    "threshold": lambda g: g.search.threshold,
    "fallback": lambda g: g.fallback_thresholds,
    "decision": lambda g: g.search.decision,
    "cloud_samples": lambda g: g.cloud_samples,
    "psi_aggregate": lambda g: g.psi_aggregate,
    "psi_prune": lambda g: g.psi_prune,
    "psi_veto": lambda g: g.psi_veto,
    "psi_pieces": lambda g: 0 if g.piece_config is None else g.piece_config.num,
}


class _GP3Setting:
    """A flat setting of `EvalConfig.gp3` (`_GP3_SETTINGS`): `cfg.<name>` reads the config's planner,
    `EvalConfig.<name>` the default planner's."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, obj: Any, owner: type | None = None) -> Any:
        return _GP3_SETTINGS[self.name](PlannerConfig() if obj is None else obj.gp3)


def _check_decision(decision: str) -> None:
    if decision not in DECISION_MODES:
        raise ValueError(f"unknown decision {decision!r}: expected one of {', '.join(DECISION_MODES)}")


def gp3_config(base: PlannerConfig, **settings: Any) -> PlannerConfig:
    """`base` with flat settings of `_GP3_SETTINGS` applied (psi_pieces a count, 0 for whole objects, and "auto"
    resolved; fallback None for the default ladder). A new threshold without a fallback keeps base's ladder, unless
    that is the default ladder of base's threshold: the default ladder follows the threshold."""
    bad = sorted(set(settings) - set(_GP3_SETTINGS))
    if bad:
        raise TypeError(f"EvalConfig got unexpected settings {bad}")
    if "decision" in settings:
        _check_decision(settings["decision"])
    search = dataclasses.replace(base.search, **{k: settings[f] for k, f in (
        ("num_simulations", "simulations"), ("threshold", "threshold"), ("decision", "decision")) if f in settings})
    fallback = base.fallback_thresholds
    if "fallback" in settings:
        fallback = settings["fallback"]
    elif search.threshold != base.search.threshold and fallback == default_fallback(base.search.threshold):
        fallback = None
    own = {k: settings[k] for k in ("cloud_samples", "psi_aggregate", "psi_prune", "psi_veto") if k in settings}
    # "auto" resolved, so that equal settings make equal configs.
    own["psi_pieces"] = from_count(settings["psi_pieces"]) if "psi_pieces" in settings else base.piece_config
    return dataclasses.replace(base, search=search, fallback_thresholds=fallback, **own)


@dataclass(frozen=True, init=False)
class EvalConfig:
    """One evaluation. planners: resolved names (`resolve_planners`); scenarios: subset of 1, 2, 3;
    weights: folder of ψ/φ weight files (for "gp3" and psi="network"); render: a folder for one picture per move
    (`pictures.save_move`), one subfolder per episode, or None; gp3: GP3's planner settings (`config.PlannerConfig`;
    "gp3-oracle" reads its search only, and each scene sets the object slots).

    GP3's settings may also be given and read flat, under the names of the flags and the run records
    (`_GP3_SETTINGS`): simulations, threshold, fallback (None: `config.default_fallback(threshold)`), decision,
    cloud_samples, psi_aggregate, psi_prune, psi_veto and psi_pieces (a count, 0 for whole objects);
    `EvalConfig.<setting>` is its default, and `EvalConfig(**{**cfg.__dict__, "threshold": 0.5})` changes one.

    segmentation: "ids" (GP3 sees objects by the simulator's instance ids) or "depth" (by depth segmentation,
    `segmented_planner.SegmentingPlanner`; "gp3" only).

    robot_limits: GP3 ("gp3", "gp3-oracle") plans within the moves the robosuite UR5e's links allow
    (`ArmExecutor.allowed_moves`, `episode.run_episode`); the other executors have no such limits."""

    scenarios: tuple[int, ...]
    episodes: int
    planners: tuple[str, ...]
    seed: int = 0
    executor: str = "physical"
    gripper: str = "box"
    setting: str = "paper"
    psi: str = "oracle"
    weights: str | None = None
    workers: int = 0
    max_moves: int = 12
    max_collisions: int = 3
    num_points: int = 1024
    render: str | None = None
    segmentation: str = "ids"
    robot_limits: bool = True
    gp3: PlannerConfig = PlannerConfig()

    simulations, threshold, fallback, decision = _GP3Setting(), _GP3Setting(), _GP3Setting(), _GP3Setting()
    cloud_samples, psi_aggregate, psi_prune = _GP3Setting(), _GP3Setting(), _GP3Setting()
    psi_veto, psi_pieces = _GP3Setting(), _GP3Setting()

    def __init__(self, scenarios: Sequence[int], episodes: int, planners: Sequence[str], **kwargs: Any) -> None:
        settings = {k: kwargs.pop(k) for k in list(kwargs) if k in _GP3_SETTINGS}
        names = [f.name for f in dataclasses.fields(EvalConfig)]
        bad = sorted(set(kwargs) - set(names))
        if bad:
            raise TypeError(f"EvalConfig got unexpected arguments {bad}")
        values = dict(scenarios=tuple(scenarios), episodes=episodes, planners=tuple(planners))
        values.update({name: kwargs.get(name, default_of(EvalConfig, name)) for name in names[3:]})
        values["gp3"] = gp3_config(values["gp3"], **settings)
        if values["weights"] is None:
            values["weights"] = default_weights(values["executor"], values["gripper"])
        for name, v in values.items():
            object.__setattr__(self, name, v)

    def settings(self) -> dict[str, Any]:
        """Every setting flat, GP3's among them, in the order of the records (summary.json's "config")."""
        own = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "gp3"}
        gp3 = {k: read(self.gp3) for k, read in _GP3_SETTINGS.items()}
        render = own.pop("render")
        return {**own, **gp3, "render": render}


def shown_path(path: str) -> str:
    """The shipped weights as "gp3jax/weights[/robotiq]", so that result files do not carry this checkout's
    location."""
    for shipped, shown in ((DEFAULT_WEIGHTS, "gp3jax/weights"), (ROBOTIQ_WEIGHTS, "gp3jax/weights/robotiq")):
        if os.path.abspath(path) == os.path.abspath(shipped):
            return shown
    return path


def weights_available(weights: str) -> bool:
    return all(os.path.exists(os.path.join(weights, f"{n}.npz")) for n in ("prehensile", "priority"))


def resolve_planners(names: Sequence[str] | str, weights: str = DEFAULT_WEIGHTS, psi: str = "oracle"
                     ) -> tuple[str, ...]:
    """Check planner names and make the GP3 variant explicit: "gp3" stays "gp3" (networks) only when ψ/φ
    weights exist in `weights`, otherwise a ValueError says to ask for "gp3-oracle"."""
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",") if n.strip()]
    if not names:
        raise ValueError(f"no planner given: expected some of {tuple(PLANNERS)}")
    bad = [n for n in names if n not in PLANNERS]
    if bad:
        raise ValueError(f"unknown planner(s) {bad}: expected some of {tuple(PLANNERS)}")
    if len(set(names)) != len(names):
        raise ValueError(f"planner names repeat: {list(names)}")
    networked = [n for n in names if PLANNERS[n].networks]
    if networked and not weights_available(weights):
        raise ValueError(f"planner {networked[0]!r} runs the trained ψ/φ networks, but no weights are in {weights!r} "
                         "(prehensile.npz, priority.npz): ask for 'gp3-oracle' (GP3's search on the geometric "
                         "oracle) until they ship, or pass --weights DIR")
    if psi not in PSI_SOURCES:
        raise ValueError(f"unknown ψ source {psi!r}: expected one of {PSI_SOURCES}")
    if psi == "network" and any(PLANNERS[n].psi_source for n in names) and not weights_available(weights):
        raise ValueError(f"--psi network needs ψ weights in {weights!r}; use --psi oracle until they ship")
    return tuple(names)


def check_config(cfg: EvalConfig) -> None:
    """ValueError for input the harness cannot run."""
    # JAX and MuJoCo load only when a run needs them: `gp3 --help` imports this module.
    from gp3jax.world.scenes import SCENARIOS

    if cfg.episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {cfg.episodes}")
    # GP3's settings were checked when its PlannerConfig was made.
    if not cfg.scenarios:
        raise ValueError("no scenario given: expected some of 1, 2, 3")
    bad = [s for s in cfg.scenarios if s not in SCENARIOS]
    if bad:
        raise ValueError(f"unknown scenario(s) {bad}: the planners handle scenarios {SCENARIOS}")
    executor_spec(cfg.executor)  # ValueError naming the known executors
    if cfg.gripper not in ("robotiq", "box"):
        raise ValueError(f"unknown gripper {cfg.gripper!r}: expected robotiq or box")
    if cfg.setting not in SETTINGS:
        raise ValueError(f"unknown setting {cfg.setting!r}: expected one of {SETTINGS}")
    if cfg.segmentation not in SEGMENTATIONS:
        raise ValueError(f"unknown segmentation {cfg.segmentation!r}: expected one of {SEGMENTATIONS}")
    if cfg.segmentation == "depth" and any(n != "gp3" for n in cfg.planners):
        raise ValueError(f"segmentation 'depth' applies to the planner 'gp3' only, got {list(cfg.planners)}")
    if cfg.max_moves < 1 or cfg.max_collisions < 0:
        raise ValueError("max_moves must be >= 1 and max_collisions >= 0")
    resolve_planners(list(cfg.planners), cfg.weights, cfg.psi)


def fallback_of(cfg: EvalConfig) -> tuple[float, ...]:
    """GP3's fallback thresholds under `cfg`, the default ladder resolved."""
    return cfg.gp3.fallback_thresholds


# ---------------------------------------------------------------------------------------------------------------
# The whole run


RUN_FILE = "run.json"
# What every planner's episodes depend on, and what only some planners read.
_EPISODE_SETTINGS = ("seed", "executor", "gripper", "setting", "max_moves", "max_collisions", "num_points")
_SEARCH_SETTINGS = ("simulations", "decision")
# ψ pass marks only matter to network scores: the oracle's are 0 or 1, and its planner has no fallback.
_NETWORK_SEARCH_SETTINGS = ("threshold", "fallback", "cloud_samples", "psi_aggregate", "psi_prune", "psi_veto",
                            "psi_pieces", "segmentation")
# Settings added after run records existed: a record without one ran with this value.
_LATER_SETTINGS = {"decision": "physical", "cloud_samples": 1, "psi_aggregate": "min-mean", "psi_prune": None,
                   "psi_veto": None, "psi_pieces": 0,
                   "segmentation": "ids", "robot_limits": False}


def _digest(path: str) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()[:16]


def planner_identity(cfg: EvalConfig, name: str) -> dict[str, Any]:
    """What planner `name`'s episodes depend on under `cfg`: the episode settings, the settings that planner
    reads, and a digest of the weight files it loads (so that retrained weights never mix with old episodes).
    Two runs whose identities agree record the same episodes, whatever their episode counts or workers."""
    # JAX and MuJoCo load only when a run needs them: `gp3 --help` imports this module.
    from gp3jax.evaluation import worker

    spec = planner_spec(name)
    keys = _EPISODE_SETTINGS + (_SEARCH_SETTINGS if spec.search else ()) + (
        _NETWORK_SEARCH_SETTINGS if spec.networks else ()) + (("psi",) if spec.psi_source else ()) + (
        ("robot_limits",) if spec.search and cfg.executor == "robosuite" else ())
    ident = {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.settings().items() if k in keys}
    if "fallback" in ident:
        ident["fallback"] = list(fallback_of(cfg))
    nets = ("prehensile", "priority") if spec.networks else ("prehensile",) if (
        spec.psi_source and cfg.psi == "network") else ()
    if nets:
        ident["weights_sha256"] = {n: _digest(os.path.join(cfg.weights, f"{n}.npz")) for n in nets}
    if worker.planning_gripper(cfg).half_widths:
        # The 2F-85's scenes and oracle footprint are its measured corridor's (`make_scene`, `make_planner`): a
        # folder of earlier 2F-85 episodes, sampled and planned for the thin footprint, is not resumed.
        ident["footprint"] = "gripper_2f85.planning_spec"
    if cfg.gripper == "robotiq" and cfg.executor != "kinematic":
        # MuJoCo loads only when a run needs it: `gp3 --help` imports this module.
        from gp3jax.execution.grasp_world import ROBOTIQ_GRASP

        ident["grasp"] = ROBOTIQ_GRASP
    return ident


def _finished_episodes(out: str, identities: dict[str, dict]) -> tuple[list[dict], dict[str, dict]]:
    """The records an earlier run left in out/episodes.jsonl, one per (planner, scenario, episode) (a line cut
    off by a kill is dropped and its episode re-run), and the planner identities of out/run.json. ValueError
    when the folder holds episodes of one of the planners in `identities` (this run's) under other settings."""
    path, run_path = os.path.join(out, "episodes.jsonl"), os.path.join(out, RUN_FILE)
    recorded: dict[str, dict] = {}
    if os.path.exists(run_path):
        try:
            with open(run_path) as f:
                recorded = dict(json.load(f)["planners"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{run_path} is not a run record ({e}): choose another --out folder, or move that "
                             "one away") from None
    if not os.path.exists(path) or os.path.getsize(path) == 0:
        return [], recorded
    records, seen = [], set()
    with open(path) as f:
        for line in f:
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue
            key = (r.get("planner"), r.get("scenario"), r.get("episode"))
            if None not in key and key not in seen:
                seen.add(key)
                records.append(r)
    for name in sorted({r["planner"] for r in records} & set(identities)):
        before, now = recorded.get(name), identities[name]
        if before is None:
            raise ValueError(f"{path} holds {name} episodes whose settings were not recorded in {RUN_FILE}: "
                             "choose another --out folder, or move that one away")
        # A recorded setting this planner no longer reads is no reason to refuse its episodes.
        before = {k: before.get(k, _LATER_SETTINGS.get(k)) for k in now}
        if before != now:
            differ = sorted(k for k in now if before[k] != now[k])
            shown = ", ".join(f"{k}: {before.get(k)!r} there, {now.get(k)!r} now" for k in differ)
            raise ValueError(f"{out} holds {name} episodes of other settings ({shown}): choose another --out "
                             "folder, or move that one away")
    return records, recorded


def evaluate(cfg: EvalConfig, out: str, log=print, run: bool = True) -> dict[str, Any]:
    """Run every (planner, scenario, episode), write DIR/episodes.jsonl, summary.json, table.txt, table1.png and
    return {"config", "summary", "table", "records", "seconds", "resumed", "missing"} (resumed: episodes an earlier
    run had left in DIR; seconds covers this run's alone). run=False runs nothing: it summarises the episodes DIR
    holds, and "missing" counts those of `cfg` it lacks.

    Episodes are appended to episodes.jsonl as they finish, and DIR/run.json records each planner's identity
    (`planner_identity`): the same command run again after an interruption keeps the finished episodes and runs
    only the rest, and a run may add episodes, scenarios or planners to a folder; a folder holding a planner's
    episodes of other settings is refused, never overwritten."""
    # JAX and MuJoCo load only when a run needs them: `gp3 --help` imports this module.
    from gp3jax.evaluation import worker

    check_config(cfg)
    os.makedirs(out, exist_ok=True)
    tasks = [(cfg, n, s, e) for n in cfg.planners for s in cfg.scenarios for e in range(cfg.episodes)]
    identities = {n: planner_identity(cfg, n) for n in cfg.planners}
    kept, recorded = _finished_episodes(out, identities)
    wanted = {(n, s, e) for _, n, s, e in tasks}
    records = [r for r in kept if (r["planner"], r["scenario"], r["episode"]) in wanted]
    done = {(r["planner"], r["scenario"], r["episode"]) for r in records}
    tasks = [t for t in tasks if (t[1], t[2], t[3]) not in done]
    missing = 0 if run else len(tasks)
    if not run:
        tasks = []
        if log:
            log(f"  summarising the {len(records)} episodes in {out}; {missing} not run")
    elif records and log:
        log(f"  {len(records)} of these episodes are already in {out}: running the other {len(tasks)}")
    path = os.path.join(out, "episodes.jsonl")
    # Rewrite what is kept first (dropping a cut-off line), atomically, then append.
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.writelines(json.dumps(r) + "\n" for r in kept)
    os.replace(tmp, path)
    with open(os.path.join(out, RUN_FILE) + ".tmp", "w") as f:
        json.dump({"planners": {**recorded, **identities}}, f, indent=1)
    os.replace(os.path.join(out, RUN_FILE) + ".tmp", os.path.join(out, RUN_FILE))
    workers = cfg.workers or min(os.cpu_count() or 1, max(1, len(tasks)))
    t0 = time.perf_counter()
    total = len(records) + len(tasks)
    with open(path, "a") as f:
        if workers <= 1 or not tasks:
            results = map(worker.worker, tasks)
            pool = None
        else:
            # spawn: JAX's threads do not survive fork. One episode per task, so each is written when it ends.
            # robosuite leaves about 30 MB behind per environment: its workers are replaced every
            # ARM_EPISODES_PER_WORKER episodes (after 150 episodes a worker held 5 GB and stalled).
            pool = mp.get_context("spawn").Pool(
                workers, maxtasksperchild=ARM_EPISODES_PER_WORKER if cfg.executor == "robosuite" else None)
            results = pool.imap_unordered(worker.worker, tasks)
        try:
            for r in results:
                records.append(r)
                f.write(json.dumps(r) + "\n")
                f.flush()
                if log and len(records) % max(1, total // 20) == 0:
                    log(f"  {len(records)}/{total} episodes ({time.perf_counter() - t0:.0f} s)")
        finally:
            if pool is not None:
                pool.close()
                pool.join()
    records.sort(key=lambda r: (cfg.planners.index(r["planner"]), r["scenario"], r["episode"]))
    summary = summarise(records)
    summary = {n: summary[n] for n in cfg.planners if n in summary}
    table = format_table(summary, cfg.setting)
    config = dict(cfg.settings(), weights=shown_path(cfg.weights), fallback=list(fallback_of(cfg)))
    grasp = planner_identity(cfg, cfg.planners[0]).get("grasp")
    if grasp is not None:  # the 2F-85's grasp rule (`grasp_world.ROBOTIQ_GRASP`)
        config["grasp"] = grasp
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump({"config": config, "summary": summary}, f, indent=1)
    with open(os.path.join(out, "table.txt"), "w") as f:
        f.write(table)
    save_plot(summary, os.path.join(out, "table1.png"))
    return {"config": config, "summary": summary, "table": table, "records": records,
            "seconds": round(time.perf_counter() - t0, 2), "resumed": total - len(tasks), "missing": missing}


def gp3_from_args(args: argparse.Namespace) -> PlannerConfig:
    """GP3's planner settings of arguments parsed with `add_config_arguments`."""
    _check_decision(args.decision)
    return PlannerConfig(search=SearchConfig(**from_args(args, SEARCH_FLAGS)), **from_args(args, PLANNER_FLAGS),
                         psi_veto=args.psi_veto, psi_pieces=from_count(args.psi_pieces))


def config_from_args(args: argparse.Namespace) -> EvalConfig:
    """The EvalConfig of arguments parsed with `add_config_arguments`."""
    return EvalConfig(scenarios=tuple(args.scenario), episodes=args.episodes,
                      planners=resolve_planners(args.planners, args.weights or default_weights(args.executor,
                                                                                              args.gripper), args.psi),
                      **from_args(args, _RUN_FLAGS), **from_args(args, _RENDER_FLAG), gp3=gp3_from_args(args))


def cmd_evaluate(args: argparse.Namespace) -> int:
    result = evaluate(config_from_args(args), args.out)
    print(result["table"])
    print(f"wrote {args.out}/episodes.jsonl, summary.json, table.txt, table1.png in {result['seconds']} s")
    return 0


def margin_or_off(text: str) -> float | None:
    """An argparse type: a margin in metres, or "off" (also "none") for None."""
    if text.strip().lower() in ("off", "none"):
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a margin in metres or 'off', got {text!r}") from None


def add_psi_reading_arguments(p: argparse.ArgumentParser) -> None:
    """--psi-veto and --psi-pieces, GP3's readings of ψ that `gp3 plan` and `gp3 evaluate` share."""
    p.add_argument("--psi-veto", type=margin_or_off, default=EvalConfig.psi_veto, metavar="METRES|off",
                   help="score ψ 0 on pairs whose other object shows points in the approach corridor narrowed by "
                        "this margin (PlannerConfig.psi_veto); off: trust ψ (default %(default)s)")
    p.add_argument("--psi-pieces", type=int, default=EvalConfig.psi_pieces, metavar="N",
                   help="score the widest object as N pieces where it is in the way (PlannerConfig.psi_pieces; "
                        "default %(default)s; 0: whole objects)")


# Flags derived from the dataclasses (`config.add_arguments`): field -> argparse keywords; defaults are the fields'.
_RUN_FLAGS = {  # EvalConfig
    "seed": dict(help="episode e uses scene seed SEED + e"),
    "executor": dict(choices=tuple(EXECUTORS), help="physical: CPU MuJoCo pick-and-place with a floating gripper "
                     "(default); robosuite: the UR5e of the LateralShelf environment with its 2F-85; kinematic: "
                     "geometric execution"),
    "gripper": dict(choices=("robotiq", "box"), help="physical and robosuite executors' gripper: robosuite's "
                    "2F-85, or the box gripper of the oracle's footprint"),
    "setting": dict(choices=SETTINGS, help="paper: Table I; real: Table II set-up (40 x 28 cm, 8 objects, 5 "
                    "views, depth noise)"),
    "psi": dict(choices=PSI_SOURCES, help="ψ of the -psi baselines"),
    "weights": dict(help="folder with prehensile.npz and priority.npz (default: the shipped ones of the gripper, "
                    "gp3jax/weights or gp3jax/weights/robotiq)"),
    "workers": dict(help="processes (default: one per core)"),
    "max_moves": dict(),
    "segmentation": dict(choices=SEGMENTATIONS, help="how GP3 ('gp3' only) tells objects apart: ids: the "
                         "simulator's instance ids (default); depth: segmented from depth alone "
                         "(gp3jax.perception.segmentation)"),
    "robot_limits": dict(action=argparse.BooleanOptionalAction, help="robosuite executor: GP3 plans only moves "
                         "the UR5e's links allow, off its shelf boards and objects (ArmExecutor.allowed_moves; "
                         "default on)"),
}
_RENDER_FLAG = {"render": dict(metavar="DIR", help="save a picture of every move (views, shelf from above with the "
                               "approach line, the planner's cloud) under DIR, one folder per episode")}
SEARCH_FLAGS = {  # SearchConfig
    "num_simulations": dict(flag="simulations", help="GP3 MCTS simulations per plan"),
    "threshold": dict(help="ψ score above which GP3 counts a pair as passing (default %(default)s; eq. (2) uses "
                      "0.5)"),
    "decision": dict(help="GP3's reading of eq. (2): physical (one viewpoint every pair passes), joint (one "
                     "viewpoint whose product of pair scores passes), literal (as printed)"),
}
PLANNER_FLAGS = {  # PlannerConfig
    "fallback_thresholds": dict(flag="fallback", type=float, nargs="*", metavar="T",
                                help="lower ψ thresholds GP3 tries in turn when it finds no plan (default: those of "
                                     "config.NETWORK_FALLBACK below --threshold; the flag alone: none)"),
    "cloud_samples": dict(help="samplings of each observation GP3 scores ψ on (PlannerConfig.cloud_samples)"),
    "psi_aggregate": dict(choices=AGGREGATES, help="how GP3 combines the samplings' ψ scores "
                          "(PlannerConfig.psi_aggregate)"),
    "psi_prune": dict(type=float, metavar="METRES", help="score ψ only on pairs near an approach corridor widened "
                      "by this margin, e.g. 0.03 (PlannerConfig.psi_prune; an approximation); default: every pair"),
}
DEFAULT_PLANNERS = ",".join(PLANNERS)


def add_config_arguments(p: argparse.ArgumentParser) -> None:
    """The options of an evaluation (all of EvalConfig), for `gp3 evaluate` and benchmarks/table1.py."""
    p.add_argument("--scenario", "--scenarios", dest="scenario", type=int, nargs="+", default=[1, 2, 3],
                   help="scenarios (1 2 3)")
    p.add_argument("--episodes", type=int, default=100, help="episodes per scenario and planner")
    p.add_argument("--planners", default=DEFAULT_PLANNERS,
                   help=f"comma-separated, from {','.join(PLANNERS)} ('gp3' needs trained weights; default "
                        "%(default)s)")
    add_arguments(p, EvalConfig, _RUN_FLAGS)
    add_arguments(p, SearchConfig, SEARCH_FLAGS)
    add_arguments(p, PlannerConfig, PLANNER_FLAGS)
    add_psi_reading_arguments(p)
    add_arguments(p, EvalConfig, _RENDER_FLAG)


def add_evaluate_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add `gp3 evaluate` to the CLI's subparsers."""
    p = subparsers.add_parser("evaluate", help="Table I: run scenarios x episodes x planners and summarise")
    add_config_arguments(p)
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=cmd_evaluate)
    return p
