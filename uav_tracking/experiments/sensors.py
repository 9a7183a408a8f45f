"""Figs. 9-10: sensor noise sweeps, and the noise-scaling invariance of section 5.2."""
from __future__ import annotations

from dataclasses import replace
import math
from pathlib import Path

import numpy as np

from ..core.motion_models import ConstantVelocity, Singer
from ..sim.engine import simulate
from ..sim.metrics import compute_metrics
from .common import _config, _fmt, _phase_at, _plt, _save, _say, _with_noise


def scaled_scenario(scenario, factor):
    """Every sensor noise scaled by ``factor``, and the estimator's covariances by factor^2."""
    scaled = replace(scenario, uavs=tuple(replace(u, profile=replace(u.profile, noise=u.profile.noise.scaled(factor)))
                                          for u in scenario.uavs))
    estimator = scaled.agent.estimator
    model = estimator.model
    if isinstance(model, Singer):
        model = Singer(model.maneuver_time_constant, model.acceleration_variance * factor ** 2)
    else:
        model = ConstantVelocity(model.noise_density * factor ** 2)
    diagonal = estimator.initial_covariance_diagonal
    estimator = replace(estimator, model=model, initial_velocity_std=estimator.initial_velocity_std * factor,
                        initial_acceleration_std=estimator.initial_acceleration_std * factor,
                        initial_covariance_diagonal=None if diagonal is None else tuple(d * factor ** 2 for d in diagonal))
    return replace(scaled, agent=replace(scaled.agent, estimator=estimator))


def experiment_sensors(out: Path, quick=False):
    base = _config("paper_2uav.yaml").with_overrides(duration=150.0 if quick else 300.0)
    ranges = [1.0, 10.0, 60.0, 300.0, 2000.0]
    bearings_deg = [0.1, 0.5, 1.0, 3.0, 10.0]
    plt = _plt()
    result = {"duration_s": base.duration, "range_sweep": {}, "bearing_sweep": {}}
    figures = []
    for label, values, build, title, fig_name in (
            ("range_sweep", ranges, lambda v: _with_noise(base, sigma_range=v, sigma_bearing=math.radians(1.0)),
             "Fig. 9: sigma_beta = 1 deg, sigma_rho =", "fig9_range_noise.png"),
            ("bearing_sweep", bearings_deg, lambda v: _with_noise(base, sigma_range=20.0, sigma_bearing=math.radians(v)),
             "Fig. 10: sigma_rho = 20 m, sigma_beta =", "fig10_bearing_noise.png")):
        fig, axes = plt.subplots(1, len(values), figsize=(4 * len(values), 4))
        for ax, value in zip(axes, values):
            scenario = build(value)
            record = simulate(scenario)
            metrics = compute_metrics(record, scenario)
            result[label][str(value)] = {"arrival_time_s": [u["arrival_time_s"] for u in metrics["uavs"]],
                                         "crlb_mean_m2": metrics["crlb_mean_m2"],
                                         "phase_difference_at_100s_deg": _phase_at(record, 100.0)}
            for i in range(len(record.uav_ids)):
                ax.plot(record.states[:, i, 0], record.states[:, i, 1], lw=0.8)
            ax.plot(record.target[:, 0], record.target[:, 1], "k-", lw=1)
            ax.set_aspect("equal")
            ax.set_title(f"{value:g} {'m' if label == 'range_sweep' else 'deg'}", fontsize=9)
        fig.suptitle(title + " ...")
        figures.append(_save(fig, out, fig_name))
        _say(f"sensors: {label} done")
    # The invariance of section 5.2: scale both noises by 2 (exact in binary floating point).
    noiseless, scaled = simulate(base, measurement_noise=False), simulate(scaled_scenario(base, 2.0), measurement_noise=False)
    noisy, scaled_noisy = simulate(base), simulate(scaled_scenario(base, 2.0))
    result["invariance"] = {
        "factor": 2.0,
        "max_position_difference_m_without_measurement_noise": float(np.abs(noiseless.states[:, :, :2] - scaled.states[:, :, :2]).max()),
        "max_position_difference_m_with_measurement_noise": float(np.abs(noisy.states[:, :, :2] - scaled_noisy.states[:, :, :2]).max()),
    }
    result["figures"] = figures
    return result


def report_sensors(r):
    lines = [f"## Figs. 9-10: sensor noise ({r['duration_s']:.0f} s)", "",
             "| sweep | value | arrival (s) | phase difference at 100 s (deg) | CRLB mean (m^2) |", "|---|---|---|---|---|"]
    for sweep, unit in (("range_sweep", "m (sigma_beta 1 deg)"), ("bearing_sweep", "deg (sigma_rho 20 m)")):
        for value, row in r[sweep].items():
            lines.append(f"| {sweep.split('_')[0]} | {value} {unit} | {', '.join(_fmt(a) for a in row['arrival_time_s'])} | "
                         f"{row['phase_difference_at_100s_deg']:.1f} | {row['crlb_mean_m2']:.1f} |")
    inv = r["invariance"]
    lines += ["", "Paper: near pure ranging the UAVs separate first, near bearing-only they approach with a larger "
                  "tangential component; ours shows the same trend in the phase separation reached at 100 s.",
              f"Invariance (section 5.2), both noises scaled by {inv['factor']:g}: largest position difference "
              f"{inv['max_position_difference_m_without_measurement_noise']:.3g} m without measurement noise "
              f"(the estimator's covariances scaled by the same factor squared), "
              f"{inv['max_position_difference_m_with_measurement_noise']:.3g} m with it (the paper: 'tiny variations "
              "caused by errors of target state estimates').", "",
              "![Fig. 9](fig9_range_noise.png)", "", "![Fig. 10](fig10_bearing_noise.png)", ""]
    return lines
