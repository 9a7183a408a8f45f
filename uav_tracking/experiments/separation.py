"""Separation (beyond the paper): the separation layer under every method, config and fault."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ..sim.montecarlo import run_missions
from .common import DEFAULT_PLT, GEOMETRY, _bar, _config, _fmt, _say, method_scenario, with_safety
from .real_trajectory import geolife_scenario


SEPARATION_CONFIGS = ("paper_2uav", "paper_3uav", "paper_4uav", "paper_5uav", "mixed_sensors_3uav",
                      "crowded_8uav", "crossing_2uav", "geolife")
SEPARATION_FAULTS = {
    "none": {},
    "30% link loss": {"link_drop_probability": 0.3},
    "3-step delay": {"link_delay_steps": 3},
    "UAV 2 lost at 300 s": {"lost_uavs": (2,), "loss_times": (300.0,)},
}
SEPARATION_METHODS = ("mpc", GEOMETRY, "lvfg")


def _separation_scenario(config, method, fault, duration=None, plt_path=None):
    from ..core.faults import FaultSettings

    if config == "geolife":
        scenario = geolife_scenario(plt_path or DEFAULT_PLT, duration=duration)
    else:
        scenario = _config(f"{config}.yaml")
        if duration is not None:
            scenario = scenario.with_overrides(duration=min(duration, scenario.duration))
    scenario = with_safety(method_scenario(scenario, method), True)
    return replace(scenario, faults=FaultSettings(**SEPARATION_FAULTS[fault]))


def experiment_separation(out: Path, quick=False, workers=2, plt_path=None):
    """Closest approach with the separation layer on, for every method, config, fault and seed 1-5
    (quick: seed 1, 400 s); beside it the layer-off closest approach (seed 1, no fault)."""
    seeds = (1,) if quick else (1, 2, 3, 4, 5)
    duration = 400.0 if quick else None
    configs = [c for c in SEPARATION_CONFIGS if c != "geolife" or (Path(plt_path) if plt_path else DEFAULT_PLT).is_file()]
    if "geolife" not in configs:
        _say("separation: no GeoLife file: the real-trajectory rows are left out")
    cells = [(c, m, f) for c in configs for m in SEPARATION_METHODS for f in SEPARATION_FAULTS]
    tasks = [(_separation_scenario(c, m, f, duration, plt_path), seed) for c, m, f in cells for seed in seeds]
    off_cells = [(c, m) for c in configs for m in SEPARATION_METHODS]
    tasks += [(with_safety(_separation_scenario(c, m, "none", duration, plt_path), False), 1) for c, m in off_cells]
    _say(f"separation: {len(tasks)} missions")
    results = run_missions(tasks, workers, _bar(len(tasks), "separation"))
    bound = tasks[0][0].agent.safety.min_separation
    table, k = {}, 0
    for c, m, f in cells:
        runs = [metrics for metrics, _ in results[k:k + len(seeds)]]
        k += len(seeds)
        closest = [r["min_separation_m"] for r in runs if r["min_separation_m"] is not None]
        table.setdefault(c, {}).setdefault(m, {})[f] = {
            "min_separation_m": min(closest) if closest else None,
            "separation_violations_s": max(r["separation_violations_s"] for r in runs),
            "safety_interventions": float(np.mean([r["safety_interventions"] or 0 for r in runs])),
            "arrived": all(u["arrival_time_s"] is not None for r in runs for u in r["uavs"])}
    for c, m in off_cells:
        table[c][m]["layer off, no fault"] = {"min_separation_m": results[k][0]["min_separation_m"]}
        k += 1
    worst = min(cell["min_separation_m"] for c in table.values() for m in c.values()
                for f, cell in m.items() if f in SEPARATION_FAULTS and cell["min_separation_m"] is not None)
    return {"bound_m": bound, "seeds": list(seeds), "duration_s": duration, "configs": configs,
            "faults": list(SEPARATION_FAULTS), "methods": list(SEPARATION_METHODS), "table": table,
            "worst_min_separation_m": worst, "worst_fraction_of_bound": worst / bound, "figures": []}


def report_separation(r):
    lines = [f"## Separation (beyond the paper): the layer on, bound {r['bound_m']:.0f} m",
             "", f"Closest approach of any two UAVs over the whole mission, worst of seeds {r['seeds']} "
             f"({'400 s' if r['duration_s'] else 'full'} missions); in brackets the layer off (seed 1, no fault).",
             "", "| config | method | " + " | ".join(r["faults"]) + " |",
             "|---|---|" + "---|" * len(r["faults"])]
    for config, methods in r["table"].items():
        for method, cells in methods.items():
            off = cells.get("layer off, no fault", {}).get("min_separation_m")
            row = [_fmt(cells[f]["min_separation_m"]) for f in r["faults"]]
            row[0] += f" ({_fmt(off)})"
            lines.append(f"| {config} | {method} | " + " | ".join(row) + " |")
    lines += ["", f"Worst closest approach with the layer on: {_fmt(r['worst_min_separation_m'])} m, "
              f"{100 * r['worst_fraction_of_bound']:.1f} % of the bound.", ""]
    return lines
