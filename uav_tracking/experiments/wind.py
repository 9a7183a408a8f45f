"""Wind (beyond the paper): the paper scenario in a 5 m/s east wind with 1 m/s gusts, each method
with each ``wind.compensation`` (none, known, estimated), seeds 1..N.

``uav-tracking experiment wind`` writes ``wind.json`` and a table: arrival, distance error and
phase error per method and compensation, means over the seeds.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.wind import COMPENSATIONS
from ..sim.montecarlo import run_missions
from ..sim.scenario import load_scenario
from .common import CONFIG_DIR, GEOMETRY, _bar, _fmt, method_scenario, with_safety

WIND = ("wind.velocity=[5.0, 0.0]", "wind.gust_std=1.0")
WIND_METHODS = ("mpc", GEOMETRY, "lvfg")


def wind_scenario(method, compensation, duration=None):
    settings = [*WIND, f"wind.compensation={compensation}"] + ([f"duration={duration}"] if duration else [])
    scenario = load_scenario(CONFIG_DIR / "paper_2uav.yaml", settings=settings)
    return with_safety(method_scenario(scenario, method), False)      # the methods as the paper has them


def experiment_wind(out: Path, quick=False, workers=2):
    seeds = range(1, 3 if quick else 6)
    cases = [(method, compensation) for method in WIND_METHODS for compensation in COMPENSATIONS]
    tasks = [(wind_scenario(m, c, 300.0 if quick else None), seed) for m, c in cases for seed in seeds]
    results = run_missions(tasks, workers, _bar(len(tasks), "wind"))
    out_cases = {}
    for index, (method, compensation) in enumerate(cases):
        runs = [metrics for metrics, _ in results[index * len(seeds):(index + 1) * len(seeds)]]
        arrivals = [u["arrival_time_s"] for m in runs for u in m["uavs"]]
        out_cases[f"{method} / {compensation}"] = {
            "arrival_time_s_max": None if None in arrivals else float(max(arrivals)),
            "arrived_fraction": float(np.mean([a is not None for a in arrivals])),
            "mean_distance_error_m": float(np.mean([u["mean_distance_error_m"] for m in runs for u in m["uavs"]])),
            "mean_phase_error_deg": float(np.mean([m["mean_phase_error_deg"] for m in runs])),
            "speed_consumption": float(np.mean([u["speed_consumption"] for m in runs for u in m["uavs"]])),
        }
    return {"wind": list(WIND), "seeds": list(seeds), "cases": out_cases}


def report_wind(r):
    lines = ["## Wind (beyond the paper): each method with each wind compensation", "",
             f"Paper scenario in wind ({', '.join(r['wind'])}), seeds {r['seeds'][0]}-{r['seeds'][-1]}, "
             "means over seeds and UAVs:", "",
             "| method / compensation | latest arrival (s) | distance error (m) | phase error (deg) | speed cons. |",
             "|---|---|---|---|---|"]
    for name, row in r["cases"].items():
        lines.append(f"| {name} | {_fmt(row['arrival_time_s_max'])} | {_fmt(row['mean_distance_error_m'], 2)} | "
                     f"{_fmt(row['mean_phase_error_deg'], 2)} | {_fmt(row['speed_consumption'], 0)} |")
    lines.append("")
    return lines
