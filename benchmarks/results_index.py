"""Write benchmarks/results/INDEX.md: for every results file its headline, command, device and date.

    python benchmarks/results_index.py            # rewrite INDEX.md
    python benchmarks/results_index.py --check    # exit 1 if INDEX.md is out of date

The headline is derived from the file's own fields (its kind is recognised by the fields its runs hold), so the index
never states a figure the file does not; which files are current is said in docs/results.md. `build_index()` returns
the text without writing it (tests/test_results_index.py compares it with the committed file).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
from typing import Any, Callable

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
INDEX = "INDEX.md"
MAX_ITEMS = 8  # headline items listed per file before "and N more"


def _num(x: Any, digits: int = 3) -> str:
    """A number as the docs write it: thousands separated, at most `digits` decimals, no trailing zeros."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return str(x)
    if abs(x) >= 1000:
        return f"{x:,.0f}"
    s = f"{x:.{digits}f}".rstrip("0").rstrip(".")
    return s if s not in ("", "-0") else "0"


def _items(parts: list[str], limit: int | None = MAX_ITEMS) -> str:
    """The headline's items as a bullet list, the first `limit` of them (all where None)."""
    if limit is not None and len(parts) > limit:
        parts = parts[:limit] + [f"and {len(parts) - limit} more (in the file)"]
    return "".join(f"\n- {p}" for p in parts)


def _rate(x: Any) -> str:
    return f"{x:.2f}" if isinstance(x, (int, float)) and not isinstance(x, bool) else str(x)


def _runs(doc: dict[str, Any]) -> list[dict[str, Any]]:
    runs = doc.get("runs")
    return [r for r in runs if isinstance(r, dict)] if isinstance(runs, list) else []


def _scenarios(summary: dict[str, Any], field: str, digits: int = 2) -> str:
    keys = sorted(k for k in summary if k.startswith("scenario_"))
    return " / ".join(_rate(summary[k].get(field)) for k in keys)


def _episodes(summary: dict[str, Any]) -> str:
    counts = sorted({v.get("episodes") for k, v in summary.items() if k.startswith("scenario_")}, key=str)
    return "/".join(str(c) for c in counts)


def _planner_line(planner: str, summary: dict[str, Any]) -> str:
    scen = ", ".join(k.split("_")[1] for k in sorted(summary) if k.startswith("scenario_"))
    return (f"{planner} (scenarios {scen}, {_episodes(summary)} episodes each): success "
            f"{_scenarios(summary, 'success_rate')}, collisions {_scenarios(summary, 'collisions')}")


# -- one headline per kind of file ------------------------------------------------------------------------------


def _episode_table(doc: dict[str, Any]) -> str:
    """table1.py / gp3 evaluate runs: planner -> scenario_N -> success_rate, collisions, ..."""
    runs = _runs(doc)
    parts = []
    for i, r in enumerate(runs):
        summary = r.get("summary", {})
        name = r.get("key") or f"run {i + 1} ({str(r.get('date', ''))[:10]})"
        planner = "gp3" if "gp3" in summary else next(iter(summary), None)
        if planner is None:
            continue
        extra = f", planners {', '.join(summary)}" if len(summary) > 1 else ""
        parts.append(f"`{name}`: {_planner_line(planner, summary[planner])}{extra}")
    return f"{len(runs)} closed-loop runs (each run's command is in the file):" + _items(parts)


def _plan_check_settings(run: dict[str, Any]) -> str:
    settings = [f"planner {run.get('planner', 'gp3')}"]
    if run.get("gripper", "box") != "box":
        settings.append(f"gripper {run['gripper']}")
    for k in ("threshold", "samples", "veto", "prune"):
        if run.get(k) is not None:
            settings.append(f"{k} {run[k]}")
    pieces = run.get("pieces")
    settings.append(f"pieces {pieces['num']}" if isinstance(pieces, dict) else "whole objects")
    if run.get("fallback") is not None:
        settings.append(f"fallback ladder of {len(run['fallback'])}")
    for k in ("mirror", "view_support"):
        if run.get(k):
            settings.append(k.replace("_", " "))
    return ", ".join(settings)


def _plan_check(doc: dict[str, Any]) -> str:
    """plan_check.py: open-loop first plans confirmed by the simulator; one item per run (its key, its settings and
    per scenario the share confirmed). A file of the layout before runs were merged is one run."""
    runs = _runs(doc)
    if not all("scenarios" in r for r in runs):
        runs = [{**doc, "scenarios": runs}]
    parts = []
    for i, run in enumerate(runs):
        entries = [e for e in run["scenarios"] if isinstance(e, dict)]
        join = lambda xs: " / ".join(xs)
        seeds = [str(e.get("first_seed", (e.get("records") or [{}])[0].get("seed", "?"))) for e in entries]
        scenes = sorted({str(e.get("scenes")) for e in entries})
        changed = (f", {join(str(e['changed_sequences']) for e in entries)} of "
                   f"{join(sorted({str(e.get('compared_scenes')) for e in entries}))} sequences changed"
                   if all("changed_sequences" in e for e in entries) and entries else "")
        name = run.get("key") or f"run {i + 1}"
        scenarios = join(str(e.get("scenario")) for e in entries)
        confirmed = join(_rate(e.get("confirmed")) for e in entries)
        seeds = seeds[0] if len(set(seeds)) == 1 else join(seeds)
        seconds = join(_num(e.get("mean_plan_seconds"), 1 if (e.get("mean_plan_seconds") or 0) >= 0.1 else 3)
                       for e in entries)
        parts.append(f"`{name}` ({_plan_check_settings(run)}): scenario {scenarios}: {confirmed} of {join(scenes)} "
                     f"scenes confirmed, seeds from {seeds}, {seconds} s a plan{changed}")
    head = (f"{len(runs)} runs of open-loop first plans, each confirmed collision-free by the simulator or not "
            "(each run's command and date are in the file):")
    return head + _items(parts, limit=None)


def _leaf_eval(doc: dict[str, Any]) -> str:
    """leaf_eval.py: ψ/φ states per second; the fastest run of each (device, config, net)."""
    runs = _runs(doc)
    best: dict[tuple, dict] = {}
    for r in runs:
        k = (r.get("device"), r.get("config"), r.get("net"))
        if r.get("states_per_s") is not None and (k not in best or r["states_per_s"] > best[k]["states_per_s"]):
            best[k] = r
    parts = [f"{d} {c} {n}: {_num(r['states_per_s'], 1)} states/s at batch {r.get('batch')}, M = {r.get('num_points')}"
             f" ({r.get('compute_dtype', 'float32')}, fps {r.get('fps', 'xla')}, sa {r.get('sa', 'xla')})"
             for (d, c, n), r in sorted(best.items(), key=lambda kv: tuple(map(str, kv[0])))]
    return f"{len(runs)} network throughput runs; the fastest of each device, config and net:" + _items(parts)


def _fps(doc: dict[str, Any]) -> str:
    """fps_bench.py: farthest point sampling, kernel against the XLA loop."""
    runs = _runs(doc)
    parts = []
    for r in sorted(runs, key=lambda r: (str(r.get("impl")), r.get("batch", 0))):
        if r.get("warps") not in (None, 4) and r.get("impl") == "pallas":
            continue
        parts.append(f"{r.get('impl')} batch {r.get('batch')}: {_num(r.get('ms_per_batch'), 2)} ms")
    same = {r.get("same_indices_as_xla") for r in runs if "same_indices_as_xla" in r}
    share = " / ".join(_num(x) for x in sorted(same)) if same else "not measured"
    return f"{len(runs)} farthest-point-sampling runs, the share of indices the same as XLA's {share}:" + _items(parts)


def _plan_latency(doc: dict[str, Any]) -> str:
    """plan_latency.py: per device the fastest single plan and the highest batched throughput."""
    runs = _runs(doc)
    parts = []
    for dev in sorted({r.get("device") for r in runs}, key=str):
        rs = [r for r in runs if r.get("device") == dev]
        ones = [r for r in rs if r.get("batch") == 1 and r.get("latency_ms") is not None]
        if ones:
            r = min(ones, key=lambda r: r["latency_ms"])
            parts.append(f"{dev}: one plan {_num(r['latency_ms'], 1)} ms ({r.get('config')} nets, M = "
                         f"{r.get('num_points')}, {r.get('simulations')} simulations, {r.get('mode')}, "
                         f"{r.get('compute_dtype', 'float32')})")
        many = [r for r in rs if (r.get("batch") or 0) > 1 and r.get("scenes_per_s") is not None]
        if many:
            r = max(many, key=lambda r: r["scenes_per_s"])
            parts.append(f"{dev}: {_num(r['scenes_per_s'], 2)} plans/s at batch {r.get('batch')}"
                         f" ({_num(r.get('speedup_vs_sequential'), 1)}x the sequential reference)")
    return f"{len(runs)} plan latency runs; per device the fastest plan and batch:" + _items(parts)


def _planner_throughput(doc: dict[str, Any]) -> str:
    """planner_throughput.py: per device and gripper the pretrained planner's one-plan latency and its throughput."""
    runs = _runs(doc)
    parts = []
    group = lambda r: (r.get("device"), r.get("gripper"), r.get("compute_dtype"))
    for dev, grip, dtype in sorted({group(r) for r in runs}, key=str):
        rs = sorted((r for r in runs if group(r) == (dev, grip, dtype)), key=lambda r: r.get("batch") or 0)
        ones = [f"one plan {_num(r['latency_ms_p50'], 1)} ms p50, {_num(r.get('latency_ms_p99'), 1)} ms p99"
                for r in rs if r.get("batch") == 1 and r.get("latency_ms_p50") is not None]
        many = [f"{_num(r['plans_per_s'], 2)} plans/s at batch {r.get('batch')}" for r in rs
                if (r.get("batch") or 0) > 1 and r.get("plans_per_s") is not None]
        parts.append(f"{dev}, {grip} weights ({dtype}): {', '.join(ones + many)}")
    return f"{len(runs)} runs of the pretrained planner on observed scenes:" + _items(parts)


def _datagen(doc: dict[str, Any]) -> str:
    """datagen_throughput.py: labelled approach rollouts an hour per backend and batch."""
    runs = _runs(doc)
    parts = [(f"mjx{'[' + r['impl'] + ']' if r.get('impl', 'jax') != 'jax' else ''} batch {r.get('batch')}"
              if r.get("backend") == "mjx" else f"{r.get('backend')}, {r.get('workers')} workers")
             + f": {_num(r['rollouts_per_hour'])} labelled rollouts an hour"
             + (f" ({r['code']})" if "code" in r else "") for r in runs if "rollouts_per_hour" in r]
    parts += [f"{r['backend']} ({r.get('scenes')} scenes, {r.get('device')}): {_num(r['seconds_per_scene'])} s a scene"
              for r in runs if "rollouts_per_hour" not in r and "seconds_per_scene" in r]
    ratios = [f"{k.replace('_', ' ')} {_num(doc[k], 2)}" for k in ("mjx_over_cpu", "mjx_after_over_before")
              if isinstance(doc.get(k), (int, float))]
    tail = f" ({', '.join(ratios)})" if ratios else ""
    return f"{len(runs)} data-generation runs{tail}:" + _items(parts)


def _agreement(doc: dict[str, Any]) -> str:
    """datagen_agreement.py / neighbourhood_check.py: identical labels between two ways of labelling."""
    parts = []
    for r in _runs(doc):
        where = f"scenario {r['scenario']}, " if "scenario" in r else ""
        what = f"{r.get('backend', '')} {r.get('impl', '')}".strip() or "neighbourhood"
        parts.append(f"{what} ({where}{r.get('scenes')} scenes, {r.get('labels')} labels): "
                     f"{_num(r.get('identical_labels'), 4)} identical")
    return "Identical ψ labels between two ways of labelling:" + _items(parts)


def _nets(doc: dict[str, Any]) -> str:
    """gp3 eval-nets: ψ against simulator labels and the oracle."""
    o = doc.get("overall", {})
    parts = []
    for k in ("vs_sim", "vs_oracle"):
        if k in o:
            parts.append(f"{k.replace('_', ' ')}: accuracy {_num(o[k].get('accuracy'))}, false prehensile "
                         f"{_num(o[k].get('false_prehensile'))} of {o[k].get('n')} states")
    return "ψ on held-out scenes:" + _items(parts)


def _arm(doc: dict[str, Any]) -> str:
    """arm_agreement.py: the UR5e against the floating grippers. The planner and scenario are the file's, or each
    run's where the file merges runs of several."""
    runs = _runs(doc)
    planners = _distinct(doc, "planner")
    scenarios = [str(doc["scenario"])] if "scenario" in doc else sorted(
        {str(r["scenario"]) for r in runs if "scenario" in r})
    per_run = "scenario" not in doc
    parts = [(f"scenario {r['scenario']}, " if per_run and "scenario" in r else "") +
             f"{r.get('executor')}" + (f" ({r['episodes']} episodes)" if "episodes" in r else "") +
             f": success {_rate(r.get('success'))}, collisions {_rate(r.get('collisions'))} an "
             f"episode; success agrees with {r.get('against')} in {_rate(r.get('success_agreement'))}"
             for r in runs]
    where = (f" on scenario{'s' if len(scenarios) > 1 else ''} {', '.join(scenarios)}" if scenarios else "")
    return f"Arm execution{', ' + ', '.join(planners) if planners else ''}{where}:" + _items(parts)


def _mjx_profile(doc: dict[str, Any]) -> str:
    parts = [f"{r.get('variant')}: {_num(r.get('ms_per_step'), 1)} ms a step at batch {r.get('batch')}"
             for r in _runs(doc)]
    return "MJX rollout step profile:" + _items(parts)


def _search_table(doc: dict[str, Any]) -> str:
    parts = [f"{r.get('search')}: {_num(r.get('seconds'), 1)} s for {r.get('scenes')} plans, "
             f"{_num(r.get('evaluations_per_plan'), 1)} node evaluations a plan, first call "
             f"{_num(r.get('first_call_seconds'), 0)} s" for r in _runs(doc)]
    return "The search with and without its transposition table:" + _items(parts)


def _segmentation_loop(doc: dict[str, Any]) -> str:
    """segmentation_loop.py: GP3's success on depth segmentation against instance ids, per setting and scenario."""
    parts = [f"{r['setting']} scenario {s['scenario']} ({s['episodes']} episodes): success depth "
             f"{_num(s['depth']['success'], 2)}, ids {_num(s['ids']['success'], 2)}, collisions depth "
             f"{_num(s['depth']['collisions'], 2)}, ids {_num(s['ids']['collisions'], 2)}"
             for r in _runs(doc) for s in r["scenarios"] if s.get("episodes")]
    return "GP3's closed loop on depth segmentation against instance ids:" + _items(parts)


def _segmentation(doc: dict[str, Any]) -> str:
    """segmentation.py: depth segmentation's objects against the instance ids, per setting and scenario."""
    runs = _runs(doc)
    parts = [f"{r.get('name')} scenario {r.get('scenario')} ({r.get('scenes')} scenes, {r.get('setting')} set-up): "
             f"precision {_num(r.get('precision'), 2)}, recall {_num(r.get('recall'), 2)}" for r in runs]
    return f"{len(runs)} depth segmentation runs against the instance ids:" + _items(parts)


def _generic(doc: dict[str, Any]) -> str:
    runs = _runs(doc)
    fields = sorted({k for r in runs for k in r})[:8]
    return f"{len(runs)} runs (fields: {', '.join(fields)})." if runs else "No runs."


KINDS: list[tuple[Callable[[dict, dict], bool], Callable[[dict], str]]] = [
    (lambda d, r: "summary" in r, _episode_table),
    (lambda d, r: "scenarios" in r and "identity" in r, _segmentation_loop),
    (lambda d, r: "confirmed" in r or ("key" in r and "confirmed" in (r.get("scenarios") or [{}])[0]), _plan_check),
    (lambda d, r: "states_per_s" in r, _leaf_eval),
    (lambda d, r: "clouds_per_s" in r, _fps),
    (lambda d, r: "latency_ms" in r, _plan_latency),
    (lambda d, r: "plans_per_s" in r and "gripper" in r, _planner_throughput),
    (lambda d, r: "rollouts_per_hour" in r, _datagen),
    (lambda d, r: "identical_labels" in r, _agreement),
    (lambda d, r: "success_agreement" in r, _arm),
    (lambda d, r: "ms_per_step" in r, _mjx_profile),
    (lambda d, r: "segments" in r and "recall" in r, _segmentation),
    (lambda d, r: "evaluations_per_plan" in r, _search_table),
    (lambda d, r: "overall" in d, _nets),
]


def headline(doc: dict[str, Any]) -> str:
    first = (_runs(doc) or [{}])[0]
    for test, describe in KINDS:
        if test(doc, first):
            return describe(doc)
    return _generic(doc)


def _distinct(doc: dict[str, Any], field: str) -> list[str]:
    top = doc.get(field)
    if isinstance(top, list):
        return [str(x) for x in top]
    if top:
        return [str(top)]
    seen: list[str] = []
    for r in _runs(doc):
        v = r.get(field)
        if v and str(v) not in seen:
            seen.append(str(v))
    return seen


def entry(name: str, doc: dict[str, Any]) -> str:
    commands = _distinct(doc, "command")
    devices = sorted({str(doc["device"])} | {str(r["device"]) for r in _runs(doc) if r.get("device")}
                     if doc.get("device") else set(_distinct(doc, "device")))
    span = sorted({d[:10] for d in _distinct(doc, "date")} | {str(r["date"])[:10] for r in _runs(doc) if r.get("date")})
    date = "—" if not span else span[0] if len(span) == 1 else f"{span[0]} to {span[-1]}"
    if not commands:
        command = "—"
    elif len(commands) == 1:
        command = f"`{commands[0]}`"
    else:
        command = f"{len(commands)} commands, the latest `{commands[-1]}`"
    return "\n".join([
        f"## [{name}]({name})",
        "",
        headline(doc),
        "",
        f"- command: {command}",
        f"- device: {', '.join(devices) if devices else '—'}",
        f"- date: {date}",
        "",
    ])


def build_index(results: str = RESULTS) -> str:
    """INDEX.md's text for every *.json in `results`, in name order."""
    out = [
        "# Results index",
        "",
        "Generated from the files' own fields by `python benchmarks/results_index.py`; do not edit by hand. The files'",
        "layout is in [docs/results_format.md](../../docs/results_format.md), which files are current and which are",
        "kept for a comparison in [docs/results.md](../../docs/results.md#which-results-files-are-current).",
        "",
    ]
    for path in sorted(glob.glob(os.path.join(results, "*.json"))):
        with open(path) as f:
            doc = json.load(f)
        out.append(entry(os.path.basename(path), doc))
    return "\n".join(out).rstrip("\n") + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if INDEX.md differs from the files")
    args = ap.parse_args(argv)
    text = build_index()
    path = os.path.join(RESULTS, INDEX)
    if args.check:
        with open(path) as f:
            same = f.read() == text
        print("INDEX.md is up to date" if same else "INDEX.md is out of date: run python benchmarks/results_index.py")
        return 0 if same else 1
    with open(path, "w") as f:
        f.write(text)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
