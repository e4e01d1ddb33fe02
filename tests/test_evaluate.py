"""The Table I harness: two short episodes per planner (kinematic), the summary format, the table and bad input."""

import json
import os

import pytest

from gp3jax import cli
from gp3jax.evaluation import worker
from gp3jax.evaluation.executors import EXECUTORS, executor_spec
from gp3jax.evaluation.harness import EvalConfig, add_evaluate_parser, evaluate, resolve_planners
from gp3jax.evaluation.summary import summarise, wilson_interval
from gp3jax.planning.planners import PLANNERS, planner_spec

ALL = ("gp3-oracle", "lee", "rots", "lee-psi", "rots-psi")


@pytest.mark.slow
def test_two_episodes_per_planner(tmp_path, monkeypatch):
    from gp3jax.world import scenes

    monkeypatch.setattr(worker, "make_scene", lambda cfg, s, e: scenes.sample(s, cfg.seed + e, num_objects=6))
    cfg = EvalConfig(scenarios=(2,), episodes=2, planners=ALL, executor="kinematic", workers=1, simulations=16)
    out = evaluate(cfg, str(tmp_path), log=None)
    lines = [json.loads(x) for x in open(tmp_path / "episodes.jsonl")]
    assert len(lines) == len(ALL) * 2 == len(out["records"])
    for r in lines:
        assert r["pick_and_places"] == len(r["moves"]) >= 1
        assert r["success"] == (r["reason"] == "target retrieved")
        assert r["success"] or r["reason"] in ("too many collisions", "move budget spent", "no plan")
        if r["success"]:
            assert r["moves"][-1][0] == r["target"]
    summary = json.load(open(tmp_path / "summary.json"))["summary"]
    assert list(summary) == list(ALL)
    for name in ALL:
        cell = summary[name]["scenario_2"]
        assert cell["episodes"] == 2
        rs = [r for r in lines if r["planner"] == name]
        ok = [r for r in rs if r["success"]]
        assert cell["success_rate"] == len(ok) / 2
        lo, hi = cell["success_ci95"]
        assert 0 <= lo <= cell["success_rate"] <= hi <= 1
        if ok:
            assert cell["pick_and_places"] == pytest.approx(sum(r["pick_and_places"] for r in ok) / len(ok), abs=1e-3)
            assert cell["collisions"] == pytest.approx(sum(r["collisions"] for r in ok) / len(ok), abs=1e-3)
        assert cell["plan_seconds"] > 0
    assert "Success Rate" in out["table"] and "# of Pick-and-Places" in out["table"] and "(0.95)" in out["table"]
    assert os.path.getsize(tmp_path / "table1.png") > 1000


def test_render_draws_every_move(tmp_path, monkeypatch):
    import matplotlib.image

    from gp3jax.world import scenes

    monkeypatch.setattr(worker, "make_scene", lambda cfg, s, e: scenes.sample(s, cfg.seed + e, num_objects=6))
    cfg = EvalConfig(scenarios=(2,), episodes=1, planners=("lee",), executor="kinematic", workers=1,
                     render=str(tmp_path / "moves"))
    rec = evaluate(cfg, str(tmp_path), log=None)["records"][0]
    folder = tmp_path / "moves" / "lee_s2_e000"
    files = sorted(os.listdir(folder))
    assert files == [f"move_{i + 1:02d}.png" for i in range(rec["pick_and_places"])]
    img = matplotlib.image.imread(folder / files[0])
    assert img.shape[0] > 400 and img.shape[1] > 800 and img[..., :3].std() > 0.05


def test_summary_only_averages_successes():
    recs = [{"planner": "lee", "scenario": 1, "success": True, "pick_and_places": 3, "collisions": 1,
             "plan_seconds": [0.1], "reason": "target retrieved"},
            {"planner": "lee", "scenario": 1, "success": False, "pick_and_places": 9, "collisions": 4,
             "plan_seconds": [0.3], "reason": "too many collisions"}]
    cell = summarise(recs)["lee"]["scenario_1"]
    assert cell["success_rate"] == 0.5 and cell["pick_and_places"] == 3 and cell["collisions"] == 1
    assert cell["collisions_all"] == 2.5 and cell["plan_seconds"] == pytest.approx(0.2)
    assert "collision_causes" not in cell  # the kinematic executor's records say nothing of causes
    recs[0]["collision_causes"], recs[1]["collision_causes"] = {"finger": 1}, {"arm": 3, "grasp": 1}
    assert summarise(recs)["lee"]["scenario_1"]["collision_causes"] == {"arm": 0.0, "finger": 1.0, "grasp": 0.0}


def test_wilson():
    lo, hi = wilson_interval(20, 20)
    assert hi == 1.0 and 0.83 < lo < 0.85
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and 0.27 < hi < 0.29


def test_bad_input(tmp_path):
    with pytest.raises(ValueError, match="unknown planner"):
        resolve_planners("gp3-oracle,astar")
    with pytest.raises(ValueError, match="gp3-oracle"):
        resolve_planners("gp3", weights=str(tmp_path))
    with pytest.raises(ValueError, match="at least 1"):
        evaluate(EvalConfig(scenarios=(1,), episodes=0, planners=("lee",)), str(tmp_path), log=None)
    with pytest.raises(ValueError, match="scenario"):
        evaluate(EvalConfig(scenarios=(4,), episodes=1, planners=("lee",)), str(tmp_path), log=None)
    with pytest.raises(ValueError, match="fallback thresholds"):
        evaluate(EvalConfig(scenarios=(1,), episodes=1, planners=("gp3-oracle",), fallback=(0.8,)), str(tmp_path),
                 log=None)
    assert set(ALL) < set(PLANNERS)
    with pytest.raises(ValueError, match="unknown executor"):
        evaluate(EvalConfig(scenarios=(1,), episodes=1, planners=("lee",), executor="arm"), str(tmp_path), log=None)


def test_registries_name_their_planners_and_executors():
    """Planners and executors by name (`planners.PLANNERS`, `executors.EXECUTORS`): an unknown name is refused
    with the known ones listed; each name gives its factory and default config (gripper)."""
    assert tuple(PLANNERS) == ("gp3", "gp3-oracle", "lee", "rots", "lee-psi", "rots-psi")
    with pytest.raises(ValueError, match="unknown planner 'astar': expected one of gp3, gp3-oracle, lee, rots, "
                                         "lee-psi, rots-psi"):
        planner_spec("astar")
    with pytest.raises(ValueError, match="unknown executor 'arm': expected one of physical, kinematic, robosuite"):
        executor_spec("arm")
    assert [n for n, s in PLANNERS.items() if s.search] == ["gp3", "gp3-oracle"]
    assert [n for n, s in PLANNERS.items() if s.networks] == ["gp3"]
    assert [n for n, s in PLANNERS.items() if s.psi_source] == ["lee-psi", "rots-psi"]
    assert PLANNERS["gp3"].default_config().search.num_simulations == 32
    assert PLANNERS["lee"].default_config().num_slots == 12
    assert {n: s.gripper for n, s in EXECUTORS.items()} == {"physical": "box", "kinematic": None,
                                                            "robosuite": "robotiq"}


def test_cli_errors(tmp_path, capsys):
    import argparse

    parser = argparse.ArgumentParser(prog="gp3")
    add_evaluate_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["evaluate", "--episodes", "0", "--planners", "lee", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="episodes"):
        args.func(args)
    args = parser.parse_args(["evaluate", "--threshold", "1.5", "--planners", "lee", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="threshold"):
        args.func(args)
    args = parser.parse_args(["evaluate", "--decision", "sometimes", "--planners", "lee", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="unknown decision 'sometimes'"):
        args.func(args)
    args = parser.parse_args(["evaluate", "--planners", "nope", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="unknown planner"):
        args.func(args)
    assert "evaluate" in cli.build_parser().format_help()


@pytest.mark.slow
def test_rerun_resumes_and_refuses_another_run(tmp_path, monkeypatch):
    from gp3jax.world import scenes

    monkeypatch.setattr(worker, "make_scene", lambda cfg, s, e: scenes.sample(s, cfg.seed + e, num_objects=6))
    calls = []
    run_one = worker.run_one
    monkeypatch.setattr(worker, "run_one", lambda *a: calls.append(a[1:]) or run_one(*a))
    cfg = EvalConfig(scenarios=(1,), episodes=3, planners=("lee",), executor="kinematic", workers=1)
    full = evaluate(cfg, str(tmp_path / "full"), log=None)

    # A run killed after two episodes, the second line cut off mid-write: re-running re-runs episodes 1 and 2 only.
    out = tmp_path / "cut"
    evaluate(EvalConfig(**{**cfg.__dict__, "episodes": 2}), str(out), log=None)
    lines = open(out / "episodes.jsonl").read().splitlines()
    with open(out / "episodes.jsonl", "w") as f:
        f.write(lines[0] + "\n" + lines[1][: len(lines[1]) // 2])
    calls.clear()
    again = evaluate(cfg, str(out), log=None)
    assert calls == [("lee", 1, 1), ("lee", 1, 2)] and again["resumed"] == 1
    strip = lambda rs: [{k: v for k, v in r.items() if not k.endswith("seconds")} for r in rs]
    assert strip(again["records"]) == strip(full["records"])
    assert len(open(out / "episodes.jsonl").read().splitlines()) == 3
    assert again["summary"]["lee"]["scenario_1"]["episodes"] == 3

    # Fewer episodes asked of the same folder: nothing runs, nothing is dropped from the file.
    calls.clear()
    one = evaluate(EvalConfig(**{**cfg.__dict__, "episodes": 1}), str(out), log=None)
    assert calls == [] and len(one["records"]) == 1
    assert len(open(out / "episodes.jsonl").read().splitlines()) == 3

    # A setting lee's episodes depend on, changed in the same folder: refused, and the episodes stay. One that
    # only the search reads is no reason to re-run lee, and a planner may join the folder.
    with pytest.raises(ValueError, match="lee episodes of other settings.*max_moves"):
        evaluate(EvalConfig(**{**cfg.__dict__, "max_moves": 5}), str(out), log=None)
    assert len(open(out / "episodes.jsonl").read().splitlines()) == 3
    calls.clear()
    more = EvalConfig(**{**cfg.__dict__, "planners": ("lee", "rots"), "simulations": 8})
    assert len(evaluate(more, str(out), log=None)["records"]) == 6 and calls == [("rots", 1, e) for e in range(3)]
    with pytest.raises(ValueError, match="lee episodes of other settings.*seed"):
        evaluate(EvalConfig(**{**more.__dict__, "seed": 1}), str(out), log=None)
    assert len(open(out / "episodes.jsonl").read().splitlines()) == 6
    (out / "run.json").unlink()
    with pytest.raises(ValueError, match="not recorded"):
        evaluate(cfg, str(out), log=None)


def test_run_records_older_than_a_setting_or_with_unread_ones_resume(tmp_path):
    import gp3jax.evaluation.harness as ev

    cfg = EvalConfig(scenarios=(1,), episodes=1, planners=("gp3-oracle",))
    # An older record: no decision yet, and ψ pass marks that the oracle's 0/1 scores never read.
    old = {**{k: v for k, v in ev.planner_identity(cfg, "gp3-oracle").items() if k != "decision"},
           "threshold": 0.5, "fallback": [0.4]}
    assert "threshold" in ev.planner_identity(cfg, "gp3") and "threshold" not in ev.planner_identity(cfg, "gp3-oracle")
    from gp3jax.planning.config import SearchConfig

    assert cfg.threshold == SearchConfig.threshold  # the harness plans at the search's default
    cfg = EvalConfig(**{**cfg.__dict__, "threshold": 0.7})
    (tmp_path / "run.json").write_text(json.dumps({"planners": {"gp3-oracle": old}}))
    (tmp_path / "episodes.jsonl").write_text(json.dumps({"planner": "gp3-oracle", "scenario": 1, "episode": 0}) + "\n")
    records, _ = ev._finished_episodes(str(tmp_path), {"gp3-oracle": ev.planner_identity(cfg, "gp3-oracle")})
    assert len(records) == 1
    joint = EvalConfig(**{**cfg.__dict__, "decision": "joint"})
    with pytest.raises(ValueError, match="decision: 'physical' there, 'joint' now"):
        ev._finished_episodes(str(tmp_path), {"gp3-oracle": ev.planner_identity(joint, "gp3-oracle")})


def test_a_run_without_running_summarises_what_the_folder_holds(tmp_path, monkeypatch):
    from gp3jax.world import scenes

    monkeypatch.setattr(worker, "make_scene", lambda cfg, s, e: scenes.sample(s, cfg.seed + e, num_objects=6))
    one = EvalConfig(scenarios=(1,), episodes=1, planners=("lee",), executor="kinematic", workers=1)
    evaluate(one, str(tmp_path), log=None)
    two = EvalConfig(**{**one.__dict__, "episodes": 2, "planners": ("lee", "rots")})
    out = evaluate(two, str(tmp_path), log=None, run=False)
    assert len(out["records"]) == 1 and out["missing"] == 3
    assert out["summary"]["lee"]["scenario_1"]["episodes"] == 1 and "rots" not in out["summary"]
    assert len(open(tmp_path / "episodes.jsonl").readlines()) == 1
    assert evaluate(one, str(tmp_path), log=None)["missing"] == 0


def test_2f85_episodes_of_an_older_grasp_rule_are_not_resumed(tmp_path):
    import gp3jax.evaluation.harness as ev

    cfg = EvalConfig(scenarios=(1,), episodes=1, planners=("gp3-oracle",), executor="robosuite", gripper="robotiq")
    now = ev.planner_identity(cfg, "gp3-oracle")
    assert now["grasp"] == "squeeze-narrowest"
    assert "grasp" not in ev.planner_identity(EvalConfig(**{**cfg.__dict__, "gripper": "box"}), "gp3-oracle")
    old = {k: v for k, v in now.items() if k != "grasp"}
    (tmp_path / "run.json").write_text(json.dumps({"planners": {"gp3-oracle": old}}))
    (tmp_path / "episodes.jsonl").write_text(json.dumps({"planner": "gp3-oracle", "scenario": 1, "episode": 0}) + "\n")
    with pytest.raises(ValueError, match="grasp: None there, 'squeeze-narrowest' now"):
        ev._finished_episodes(str(tmp_path), {"gp3-oracle": now})


def test_real_setting_observes_with_depth_noise(tmp_path, monkeypatch):
    from gp3jax.perception import sensing

    seen = []
    observe = sensing.observe
    monkeypatch.setattr(sensing, "observe", lambda *a, **k: seen.append(k.get("noise")) or observe(*a, **k))
    for setting in ("real", "paper"):
        cfg = EvalConfig(scenarios=(1,), episodes=1, planners=("lee",), executor="kinematic", workers=1,
                         setting=setting, max_moves=1)
        rec = evaluate(cfg, str(tmp_path / setting), log=None)["records"][0]
        assert rec["setting"] == setting and (setting != "real" or rec["num_objects"] == 8)
        noises = seen[:]
        seen.clear()
        assert noises and all((n is not None) == (setting == "real") for n in noises)


def test_table1_run_key_names_the_gp3_settings_that_differ_from_the_defaults():
    from benchmarks.table1 import run_key

    from gp3jax.planning.config import COARSE_FALLBACK, default_fallback

    base = dict(executor="physical", gripper="box", psi="network", planners=["gp3", "lee"], threshold=0.7,
                decision="physical", cloud_samples=4, psi_veto=EvalConfig.psi_veto, psi_pieces=EvalConfig.psi_pieces)
    assert run_key(base) == "physical-box-psi-network"
    assert run_key({**base, "cloud_samples": 2}) == "physical-box-psi-network-samples-2"
    old = {k: v for k, v in base.items() if k != "cloud_samples"}  # a record from before the option: one sampling
    assert run_key(old) == "physical-box-psi-network-samples-1"
    assert run_key({**old, "planners": ["lee"]}) == "physical-box-psi-network"
    assert run_key({**base, "decision": "joint"}) == "physical-box-psi-network-decision-joint"
    assert run_key({**base, "threshold": 0.5}) == "physical-box-psi-network-threshold-0.5"
    assert run_key({**base, "planners": ["gp3-oracle"], "decision": "joint"}).endswith("-decision-joint")
    assert run_key({**base, "planners": ["lee"], "decision": "joint"}) == "physical-box-psi-network"
    assert run_key({**base, "psi_prune": 0.03}) == "physical-box-psi-network-prune-0.03"
    assert run_key({**base, "psi_prune": None}) == "physical-box-psi-network"
    assert run_key({**base, "fallback": list(default_fallback(0.7))}) == "physical-box-psi-network"
    # Runs of the ladder before the finer default keep a key of their own.
    assert run_key({**base, "fallback": list(COARSE_FALLBACK)}) == \
        "physical-box-psi-network-fallback-0.4,0.3,0.2,0.1,0.05,0.02"
    assert run_key({**base, "fallback": [0.65, 0.5]}) == "physical-box-psi-network-fallback-0.65,0.5"
    assert run_key({**base, "fallback": []}) == "physical-box-psi-network-fallback-none"
    assert run_key({**base, "planners": ["lee"], "fallback": []}) == "physical-box-psi-network"
    # 2F-85 runs name their grasp rule; those from before the narrowest-width squeeze keep a key of their own.
    arm = {**base, "executor": "robosuite", "gripper": "robotiq", "psi": "oracle", "grasp": "squeeze-narrowest",
           "robot_limits": True}
    assert run_key(arm) == "robosuite-robotiq"
    assert run_key({k: v for k, v in arm.items() if k != "grasp"}) == "robosuite-robotiq-squeeze-across"
    assert run_key({k: v for k, v in arm.items() if k != "grasp"} | {"executor": "kinematic"}) == "kinematic"


def test_table1_keeps_a_run_whose_key_a_changed_default_now_gives_to_other_settings():
    from benchmarks.table1 import merge_runs, run_key

    now = dict(executor="physical", gripper="box", psi="network", planners=["gp3"], threshold=0.7,
               decision="physical", cloud_samples=4, psi_veto=EvalConfig.psi_veto, psi_pieces=EvalConfig.psi_pieces)
    before = {k: v for k, v in now.items() if k != "psi_veto"}  # ran before the veto had a setting
    if EvalConfig.psi_veto is None:
        before["psi_veto"] = 0.01
    key = run_key(now)
    old = {"key": key, "config": before, "table": "old"}
    same = {"key": key, "config": dict(now), "table": "same"}
    other = {"key": "kinematic", "config": {"executor": "kinematic", "planners": ["lee"]}, "table": "other"}
    new = {"key": key, "config": dict(now), "table": "new"}
    runs = merge_runs([other, old, same], new)
    assert [r["table"] for r in runs] == ["other", "old", "new"]  # the same settings replaced, nothing lost
    assert runs[1]["key"] == run_key(before) != key


def test_psi_pruning_is_part_of_gp3s_identity_only_and_checked():
    import gp3jax.evaluation.harness as ev

    cfg = EvalConfig(scenarios=(1,), episodes=1, planners=("gp3", "gp3-oracle"))
    pruned = EvalConfig(**{**cfg.__dict__, "psi_prune": 0.03})
    assert ev.planner_identity(cfg, "gp3")["psi_prune"] is None
    assert ev.planner_identity(pruned, "gp3")["psi_prune"] == 0.03
    assert "psi_prune" not in ev.planner_identity(pruned, "gp3-oracle")
    assert ev._LATER_SETTINGS["psi_prune"] is None  # records from before the option scored every pair
    with pytest.raises(ValueError, match="psi_prune"):
        ev.check_config(EvalConfig(**{**cfg.__dict__, "psi_prune": -0.1}))


def test_psi_pieces_is_part_of_gp3s_identity_only_and_checked():
    import gp3jax.evaluation.harness as ev
    from benchmarks.table1 import run_key
    from gp3jax.world.scenes import sample

    split = EvalConfig(scenarios=(1,), episodes=1, planners=("gp3", "gp3-oracle"))  # 3 pieces, the default
    cfg = EvalConfig(**{**split.__dict__, "psi_pieces": 0})
    assert ev.planner_identity(cfg, "gp3")["psi_pieces"] == 0
    assert ev.planner_identity(split, "gp3")["psi_pieces"] == 3
    assert "psi_pieces" not in ev.planner_identity(split, "gp3-oracle")
    assert ev._LATER_SETTINGS["psi_pieces"] == 0  # records from before the option scored whole objects
    from gp3jax.planning.config import from_count

    assert from_count(0) is None and from_count(3).num == 3
    base = dict(executor="physical", gripper="box", psi="network", planners=["gp3"], threshold=0.7,
                decision="physical", cloud_samples=4, psi_veto=cfg.psi_veto)
    assert run_key({**base, "psi_pieces": 3}) == "physical-box-psi-network"
    assert run_key({**base, "psi_pieces": 4}) == "physical-box-psi-network-pieces-4"
    # Runs from before the option (no psi_pieces, or None) scored whole objects.
    assert run_key({**base, "psi_pieces": 0}) == run_key(base) == run_key({**base, "psi_pieces": None}) == \
        "physical-box-psi-network-pieces-off"
    for bad in (1, -2):
        with pytest.raises(ValueError, match="at least 2 pieces"):
            ev.check_config(EvalConfig(**{**cfg.__dict__, "psi_pieces": bad}))
    scene = sample(1, 0)
    assert worker.make_planner(split, "gp3", scene).config.psi_pieces.num == 3  # the planner the episodes run
    assert worker.make_planner(cfg, "gp3", scene).config.psi_pieces is None
    assert worker.make_planner(split, "gp3-oracle", scene).config.psi_pieces is None


def test_the_psi_aggregate_choices_are_the_planners():
    import argparse

    from gp3jax.evaluation.harness import add_config_arguments
    from gp3jax.planning.config import AGGREGATES, DEFAULT_PIECES, PlannerConfig

    p = argparse.ArgumentParser()
    add_config_arguments(p)
    action = next(a for a in p._actions if a.dest == "psi_aggregate")
    assert tuple(action.choices) == AGGREGATES and action.default == PlannerConfig.psi_aggregate
    assert p.get_default("cloud_samples") == PlannerConfig.cloud_samples
    assert p.get_default("psi_veto") == EvalConfig.psi_veto == PlannerConfig.psi_veto
    assert p.get_default("psi_pieces") == EvalConfig.psi_pieces == DEFAULT_PIECES.num
    assert PlannerConfig().piece_config == DEFAULT_PIECES


def test_psi_veto_is_part_of_gp3s_identity_only_and_parsed():
    import argparse

    import gp3jax.evaluation.harness as ev
    from benchmarks.table1 import run_key

    cfg = EvalConfig(scenarios=(1,), episodes=1, planners=("gp3", "gp3-oracle"))
    other = 0.01 if cfg.psi_veto is None else None
    changed = EvalConfig(**{**cfg.__dict__, "psi_veto": other})
    assert ev.planner_identity(changed, "gp3")["psi_veto"] == other
    assert ev.planner_identity(cfg, "gp3") != ev.planner_identity(changed, "gp3")
    assert "psi_veto" not in ev.planner_identity(changed, "gp3-oracle")
    assert ev._LATER_SETTINGS["psi_veto"] is None  # records from before the option trusted ψ
    base = dict(executor="physical", gripper="box", psi="network", planners=["gp3"], threshold=0.7,
                decision="physical", cloud_samples=4, psi_veto=cfg.psi_veto, psi_pieces=cfg.psi_pieces)
    assert run_key(base) == "physical-box-psi-network"
    assert run_key({**base, "psi_veto": 0.02}) == "physical-box-psi-network-veto-0.02"
    assert run_key({**base, "planners": ["lee"], "psi_veto": 0.02}) == "physical-box-psi-network"
    if cfg.psi_veto is not None:  # a record from before the option
        assert run_key({k: v for k, v in base.items() if k != "psi_veto"}).endswith("-veto-off")
    assert ev.margin_or_off("off") is None and ev.margin_or_off(" None ") is None
    assert ev.margin_or_off("0.01") == 0.01
    with pytest.raises(argparse.ArgumentTypeError, match="metres or 'off'"):
        ev.margin_or_off("near")
    with pytest.raises(ValueError, match="psi_veto"):
        ev.check_config(EvalConfig(**{**cfg.__dict__, "psi_veto": -0.1}))


def test_robot_limits_are_part_of_gp3s_identity_on_the_arm_only():
    import argparse

    import gp3jax.evaluation.harness as ev
    from benchmarks.table1 import run_key

    arm = EvalConfig(scenarios=(1,), episodes=1, planners=("gp3", "gp3-oracle", "lee"), executor="robosuite",
                     gripper="robotiq")
    assert arm.robot_limits and ev.planner_identity(arm, "gp3")["robot_limits"] is True
    assert ev.planner_identity(arm, "gp3-oracle")["robot_limits"] is True
    assert "robot_limits" not in ev.planner_identity(arm, "lee")
    floating = EvalConfig(**{**arm.__dict__, "executor": "physical"})
    assert "robot_limits" not in ev.planner_identity(floating, "gp3")
    # A folder of UR5e episodes from before the option planned without the arm's reach: resumed only with it off.
    now = ev.planner_identity(arm, "gp3-oracle")
    old = {k: v for k, v in now.items() if k != "robot_limits"}
    off = ev.planner_identity(EvalConfig(**{**arm.__dict__, "robot_limits": False}), "gp3-oracle")
    assert old == {k: v for k, v in off.items() if k != "robot_limits"}
    with pytest.raises(ValueError, match="robot_limits: False there, True now"):
        _resume(ev, old, now)
    base = dict(executor="robosuite", gripper="robotiq", psi="oracle", planners=["gp3"], threshold=0.7,
                decision="physical", cloud_samples=4, psi_veto=EvalConfig.psi_veto, psi_pieces=EvalConfig.psi_pieces,
                grasp="squeeze-narrowest", robot_limits=True)
    assert run_key(base) == "robosuite-robotiq"
    assert run_key({k: v for k, v in base.items() if k != "robot_limits"}) == "robosuite-robotiq-no-limits"
    assert run_key({**base, "planners": ["lee"], "robot_limits": False}) == "robosuite-robotiq"
    parser = argparse.ArgumentParser()
    ev.add_config_arguments(parser)
    assert ev.config_from_args(parser.parse_args(["--executor", "robosuite"])).robot_limits
    assert not ev.config_from_args(parser.parse_args(["--executor", "robosuite", "--no-robot-limits"])).robot_limits


def _resume(ev, old, now):
    """Resume a folder of one gp3-oracle episode recorded under identity `old` with identity `now`."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        with open(os.path.join(d, "run.json"), "w") as f:
            json.dump({"planners": {"gp3-oracle": old}}, f)
        with open(os.path.join(d, "episodes.jsonl"), "w") as f:
            f.write(json.dumps({"planner": "gp3-oracle", "scenario": 1, "episode": 0}) + "\n")
        ev._finished_episodes(d, {"gp3-oracle": now})
