"""Fig. 11: the initial distance to a fixed target."""
from __future__ import annotations

from dataclasses import replace
import math
from pathlib import Path

import numpy as np

from ..sim.engine import simulate
from ..sim.metrics import compute_metrics
from .common import _config, _fmt, _phase_at, _plt, _save, _say, _with_noise


def experiment_distances(out: Path, quick=False):
    base = _with_noise(_config("paper_2uav.yaml"), sigma_range=7.0, sigma_bearing=math.radians(1.0))
    base = base.with_overrides(duration=200.0 if quick else 400.0)
    model = base.target_model
    base = replace(base, target_initial_state=model.state_from_position_velocity([4500.0, 0.0], [0.0, 0.0]))
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5))
    result = {"starts_m": {}, "duration_s": base.duration}
    for x0 in (0.0, 1000.0, 2000.0, 2500.0, 3000.0):
        uavs = tuple(replace(u, initial_state=u.initial_state + np.array([x0, 0, 0, 0, 0])) for u in base.uavs)
        scenario = replace(base, uavs=uavs)
        record = simulate(scenario)
        rho = np.linalg.norm(record.states[:, 0, :2] - record.target, axis=1)
        sigma = rho * scenario.uavs[0].profile.noise.sigma_bearing / scenario.uavs[0].profile.noise.sigma_range
        metrics = compute_metrics(record, scenario)
        result["starts_m"][str(x0)] = {"arrival_time_s": [u["arrival_time_s"] for u in metrics["uavs"]],
                                       "sigma_start": float(sigma[0]), "sigma_end": float(sigma[-1]),
                                       "phase_difference_at_arrival_deg": _phase_at(record, metrics["uavs"][0]["arrival_time_s"] or 0.0)}
        line, = axes[0].plot(record.states[:, 0, 0], record.states[:, 0, 1], lw=0.8, label=f"x0 = {x0:.0f} m")
        axes[0].plot(record.states[:, 1, 0], record.states[:, 1, 1], lw=0.8, ls="--", color=line.get_color())
        axes[1].plot(record.times, sigma, lw=0.9, label=f"x0 = {x0:.0f} m")
    axes[0].plot(4500, 0, "k*", ms=10)
    axes[0].set(aspect="equal", title="Fig. 11: UAV 1 (solid) and 2 (dashed) from several distances",
                xlabel="x (m)", ylabel="y (m)")
    axes[0].legend(fontsize=8)
    axes[1].set(xlabel="time (s)", ylabel="sigma = rho sigma_beta / sigma_rho (UAV 1)", yscale="log")
    axes[1].legend(fontsize=8)
    result["figures"] = [_save(fig, out, "fig11_distances.png")]
    _say("distances: done")
    return result


def report_distances(r):
    lines = ["## Fig. 11: initial distance (target fixed at (4500, 0) m, sigma_rho 7 m, sigma_beta 1 deg)", "",
             "| UAV 1 starts at x = | arrival (s) | sigma at start | phase difference at arrival (deg) |", "|---|---|---|---|"]
    for x0, row in r["starts_m"].items():
        lines.append(f"| {float(x0):.0f} m | {', '.join(_fmt(a) for a in row['arrival_time_s'])} | "
                     f"{row['sigma_start']:.1f} | {row['phase_difference_at_arrival_deg']:.1f} |")
    lines += ["", "Paper: far UAVs separate first (bearing-poor, pure-ranging-like), near ones head straight for "
                  "the circle; compare the phase difference at arrival across starts.", "",
              "![Fig. 11](fig11_distances.png)", ""]
    return lines
