"""Table I's summary of episode records: success rates with their Wilson intervals, pick-and-places and collisions
over successful episodes (`summarise`), the paper's layout beside the paper's numbers (`format_table`) and a plot
(`save_plot`).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

PAPER_TABLE1 = {  # paper Table I (20 episodes per scenario): success, pick-and-places, collisions
    "gp3": {1: (1.00, 3.70, 0.30), 2: (0.95, 3.95, 0.53), 3: (1.00, 5.20, 0.50)},
    "lee": {1: (1.00, 3.55, 0.35), 2: (0.70, 4.07, 0.64), 3: (0.80, 4.13, 1.06)},
    "rots": {1: (0.95, 3.84, 0.26), 2: (0.60, 3.75, 0.83), 3: (0.65, 3.92, 1.23)},
    "lee-psi": {1: (1.00, 3.70, 0.30), 2: (0.80, 4.88, 0.56), 3: (0.80, 5.75, 0.69)},
    "rots-psi": {1: (1.00, 3.65, 0.40), 2: (0.80, 4.81, 0.50), 3: (0.75, 5.87, 0.60)},
}

PAPER_TABLE2 = {"gp3": (1.00, 3.80, 0.30), "lee-psi": (0.60, 4.33, 0.33), "rots-psi": (0.80, 4.00, 0.25)}


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % for the default z)."""
    if n <= 0:
        raise ValueError("the Wilson interval needs at least one trial")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def summarise(records: Sequence[dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """planner -> "scenario_N" -> episodes, successes, success_rate, success_ci95 [lo, hi], pick_and_places and
    collisions (means over successful episodes; None when none succeeded), collisions_all (mean over all),
    plan_seconds (mean per planning call), reasons (count per end reason), and collision_causes (cause -> mean
    count over successful episodes, `physical.CAUSES`, where the records say what each collision was)."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    groups: dict[tuple[str, int], list[dict]] = {}
    for r in records:
        groups.setdefault((r["planner"], r["scenario"]), []).append(r)
    for (name, scenario), rs in sorted(groups.items()):
        ok = [r for r in rs if r["success"]]
        lo, hi = wilson_interval(len(ok), len(rs))
        plan_times = [t for r in rs for t in r["plan_seconds"]]
        reasons: dict[str, int] = {}
        for r in rs:
            reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1
        out.setdefault(name, {})[f"scenario_{scenario}"] = {
            "episodes": len(rs), "successes": len(ok), "success_rate": round(len(ok) / len(rs), 4),
            "success_ci95": [round(lo, 4), round(hi, 4)],
            "pick_and_places": round(float(np.mean([r["pick_and_places"] for r in ok])), 3) if ok else None,
            "collisions": round(float(np.mean([r["collisions"] for r in ok])), 3) if ok else None,
            "collisions_all": round(float(np.mean([r["collisions"] for r in rs])), 3),
            "plan_seconds": round(float(np.mean(plan_times)), 4) if plan_times else None,
            "reasons": reasons,
        }
        if ok and all("collision_causes" in r for r in rs):
            causes = sorted({c for r in rs for c in r["collision_causes"]})
            out[name][f"scenario_{scenario}"]["collision_causes"] = {
                c: round(float(np.mean([r["collision_causes"].get(c, 0) for r in ok])), 3) for c in causes}
    return out


def _paper_key(name: str) -> str:
    return "gp3" if name.startswith("gp3") else name


def format_table(summary: dict, setting: str = "paper") -> str:
    """The paper's layout: per scenario, rows success / pick-and-places / collisions, a column per planner,
    each cell `ours (paper)`."""
    names = list(summary)
    scenarios = sorted({int(k.split("_")[1]) for v in summary.values() for k in v})
    rows = (("Success Rate", "success_rate", 0), ("# of Pick-and-Places", "pick_and_places", 1),
            ("# of Collisions", "collisions", 2))
    lines = []
    for s in scenarios:
        lines.append(f"Scenario {s} ({'Table II set-up' if setting == 'real' else 'Table I'}): ours (paper)")
        lines.append(" | ".join([f"{'Algorithm':22s}"] + [f"{n:>16s}" for n in names]))
        for label, key, col in rows:
            cells = []
            for n in names:
                v = summary[n].get(f"scenario_{s}", {}).get(key)
                ref = PAPER_TABLE2.get(_paper_key(n)) if setting == "real" else PAPER_TABLE1.get(
                    _paper_key(n), {}).get(s)
                ours = "  -  " if v is None else f"{v:.2f}"
                cells.append(f"{ours + (f' ({ref[col]:.2f})' if ref else ''):>16s}")
            lines.append(" | ".join([f"{label:22s}"] + cells))
        eps = {summary[n].get(f"scenario_{s}", {}).get("episodes") for n in names}
        lines.append(f"(episodes per planner: {sorted(e for e in eps if e)})")
        lines.append("")
    return "\n".join(lines)


def save_plot(summary: dict, path: str) -> str:
    """Grouped bars (success rate with its 95 % interval, pick-and-places, collisions) per scenario and planner."""
    import matplotlib  # loads only to draw: `gp3 --help` imports this module (through the harness)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the backend is chosen

    names = list(summary)
    scenarios = sorted({int(k.split("_")[1]) for v in summary.values() for k in v})
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    width = 0.8 / max(len(names), 1)
    for ax, (key, title) in zip(axes, (("success_rate", "Success rate"), ("pick_and_places", "Pick-and-places"),
                                        ("collisions", "Collisions"))):
        for i, n in enumerate(names):
            cells = [summary[n].get(f"scenario_{s}", {}) for s in scenarios]
            vals = [c.get(key) if c.get(key) is not None else 0.0 for c in cells]
            x = np.arange(len(scenarios)) + (i - (len(names) - 1) / 2) * width
            err = None
            if key == "success_rate":
                err = np.array([[v - c["success_ci95"][0], c["success_ci95"][1] - v] if c else [0, 0]
                                for v, c in zip(vals, cells)]).T
            ax.bar(x, vals, width, label=n, yerr=err, capsize=2)
        ax.set_xticks(np.arange(len(scenarios)), [f"S{s}" for s in scenarios])
        ax.set_title(title + (" (successful episodes)" if key != "success_rate" else ""), fontsize=9)
    axes[0].set_ylim(0, 1.05)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
