"""Figs. 12-13: team size, for every planner option and LVFG."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..sim.engine import simulate
from ..sim.metrics import bearings, compute_metrics, crlb_series
from .common import PAPER_CRLB_IMPROVEMENT, _config, _fmt, _plt, _save, _say, _with_planner, with_safety


PLANNER_OPTIONS = {
    "mpc": {},
    "mpc, no normalisation": {"gradient_normalization": False},
    "mpc, no consistent direction": {"consistent_direction": False},
    "mpc, neither": {"gradient_normalization": False, "consistent_direction": False},
    "mpc+geometry (beyond the paper)": {"objective": "standoff_geometry"},
    "mpc+safety (beyond the paper)": {"safety": True},
}


def _planner_variant(scenario, options):
    """The scenario with a PLANNER_OPTIONS entry applied (``safety``: the separation layer on)."""
    options = dict(options)
    if options.pop("safety", False):
        scenario = with_safety(scenario, True)
    return _with_planner(scenario, **options) if options else scenario


def experiment_team_size(out: Path, quick=False):
    sizes = (2, 3, 4, 5)
    duration = 300.0 if quick else 1000.0
    plt = _plt()
    result = {"duration_s": duration, "paper_crlb_improvement_percent": PAPER_CRLB_IMPROVEMENT, "methods": {}}
    crlb_curves = {}
    fig_traj, traj_axes = plt.subplots(1, 3, figsize=(15, 5))
    for name, options in [*PLANNER_OPTIONS.items(), ("lvfg", None)]:
        rows = {}
        for n in sizes:
            scenario = _config(f"paper_{n}uav.yaml").with_overrides(duration=duration)
            scenario = scenario.with_overrides(method="lvfg") if options is None else _planner_variant(scenario, options)
            record = simulate(scenario)
            metrics = compute_metrics(record, scenario)
            final = np.degrees(np.sort(np.mod(bearings(record)[-1], 2 * math.pi)))
            rows[str(n)] = {"crlb_mean_m2": metrics["crlb_mean_m2"], "geometry_residual": metrics["geometry_residual"],
                            "weighted_geometry_residual": metrics["weighted_geometry_residual"],
                            "final_phases_deg": [round(float(v), 1) for v in final],
                            "min_separation_after_arrival_m": metrics["min_separation_after_arrival_m"],
                            "min_separation_m": metrics["min_separation_m"],
                            "arrival_time_s": [u["arrival_time_s"] for u in metrics["uavs"]]}
            if name == "mpc":
                crlb_curves[n] = (record.times, crlb_series(record, scenario.team))
                if n >= 3:
                    ax = traj_axes[n - 3]
                    for i in range(n):
                        ax.plot(record.states[:, i, 0] - record.target[:, 0], record.states[:, i, 1] - record.target[:, 1], lw=0.7)
                    ax.add_patch(plt.Circle((0, 0), scenario.standoff_radius, fill=False, ls="--", color="grey"))
                    ax.set(aspect="equal", title=f"Fig. 12: {n} UAVs (relative to the target)")
        crlbs = [rows[str(n)]["crlb_mean_m2"] for n in sizes]
        for n, before, after in zip(sizes[1:], crlbs, crlbs[1:]):
            rows[str(n)]["crlb_improvement_percent"] = 100.0 * (before - after) / before
        rows["crlb_decreases_with_every_uav"] = all(b < a for a, b in zip(crlbs, crlbs[1:]))
        result["methods"][name] = rows
        _say(f"team-size: {name} done")
    result["mixed_sensors"] = {}
    for name, options in [*PLANNER_OPTIONS.items(), ("lvfg", None)]:   # 3 UAVs carrying different radars
        scenario = _config("mixed_sensors_3uav.yaml").with_overrides(duration=duration)
        scenario = scenario.with_overrides(method="lvfg") if options is None else _planner_variant(scenario, options)
        metrics = compute_metrics(simulate(scenario), scenario)
        result["mixed_sensors"][name] = {"weighted_geometry_residual": metrics["weighted_geometry_residual"],
                                         "geometry_residual": metrics["geometry_residual"],
                                         "min_separation_after_arrival_m": metrics["min_separation_after_arrival_m"],
                                         "crlb_mean_m2": metrics["crlb_mean_m2"]}
    _say("team-size: mixed sensors done")
    result["figures"] = [_save(fig_traj, out, "fig12_team_trajectories.png")]
    fig, ax = plt.subplots(figsize=(9, 4))
    for n, (times, curve) in crlb_curves.items():
        ax.semilogy(times, curve, lw=0.9, label=f"{n} UAVs")
    ax.set(xlabel="time (s)", ylabel="CRLB trace (m^2)", title="Fig. 13: CRLB with different numbers of UAVs (MPC)")
    ax.legend()
    result["figures"].append(_save(fig, out, "fig13_crlb_team.png"))
    return result


def report_team(r):
    lines = [f"## Figs. 12-13: team size ({r['duration_s']:.0f} s)", "",
             "| method | UAVs | CRLB mean (m^2) | improvement (ours / paper) | geometry residual | final phases (deg) | closest approach after arrival (m) |",
             "|---|---|---|---|---|---|---|"]
    for name, rows in r["methods"].items():
        for n in ("2", "3", "4", "5"):
            row = rows[n]
            improvement = row.get("crlb_improvement_percent")
            paper = PAPER_CRLB_IMPROVEMENT.get(int(n))
            lines.append(f"| {name} | {n} | {row['crlb_mean_m2']:.1f} | "
                         f"{'' if improvement is None else f'{improvement:.1f}% / {paper}%'} | "
                         f"{_fmt(row['geometry_residual'], 3)} | {row['final_phases_deg']} | "
                         f"{_fmt(row['min_separation_after_arrival_m'], 1)} |")
    decreasing = {name: rows["crlb_decreases_with_every_uav"] for name, rows in r["methods"].items()}
    mpc = r["methods"]["mpc"]
    ours = [mpc[n]["crlb_improvement_percent"] for n in ("3", "4", "5")]
    residuals = [mpc[n]["geometry_residual"] for n in ("2", "3", "4", "5")]
    lines += ["", f"CRLB decreases with every added UAV: {decreasing}.",
              f"MPC improvements per added UAV: {', '.join(f'{v:.1f}%' for v in ours)} against the paper's 16.93, "
              "13.74 and 11.38%; the paper does not state its CRLB averaging window, ours is the whole mission, "
              f"approach included. MPC geometry residuals {', '.join(_fmt(v, 3) for v in residuals)} for 2-5 UAVs "
              "(0 is the optimal arrangement for equal radars at equal range): the faithful performance function "
              "does not hold it; compare LVFG's row.", "",
              "Three UAVs with different radars (`config/mixed_sensors_3uav.yaml`): the optimum weighs each UAV "
              "by s_j, so the weighted residual is the measure (0 optimal):", "",
              "| method | weighted residual | plain residual | CRLB mean (m^2) | closest approach after arrival (m) |",
              "|---|---|---|---|---|",
              *[f"| {name} | {_fmt(row['weighted_geometry_residual'], 3)} | {_fmt(row['geometry_residual'], 3)} | "
                f"{row['crlb_mean_m2']:.1f} | {_fmt(row['min_separation_after_arrival_m'], 1)} |"
                for name, row in r.get("mixed_sensors", {}).items()], "",
              "The paper flies its UAVs at one altitude without collision avoidance; the closest approach says "
              "how near two came. With MPC+GEOMETRY both passes refuse a step that brings a UAV's predicted path "
              "within planner.min_separation (100 m) of a neighbour's, or closer still once it is that close; the "
              "rule does not push UAVs apart, so two already converging when it binds can come closer.", "",
              "![Fig. 12](fig12_team_trajectories.png)", "", "![Fig. 13](fig13_crlb_team.png)", ""]
    return lines
