"""Figs. 15-17: the GeoLife car."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ..core.observability import fim_terms
from ..sim.engine import simulate
from ..sim.metrics import compute_metrics, crlb_series
from ..sim.scenario import ConfigError
from .common import DEFAULT_PLT, GEOMETRY, SAFE, _config, _fmt, _plt, _save, _say, method_scenario


def geolife_scenario(plt_path, method="mpc", duration=None, fixes=None):
    """The GeoLife scenario on ``plt_path``; ``fixes`` = (first, last) or the config's (160, 1002)."""
    scenario = _config("real_trajectory_2uav.yaml")
    trajectory = (str(plt_path), *(fixes if fixes is not None else scenario.target_trajectory[1:]))
    scenario = replace(scenario, target_trajectory=trajectory).with_overrides(method=method)
    if duration is not None:
        scenario = scenario.with_overrides(duration=duration)
    return scenario


def _ratio_summary(ratio):
    return {"share_above_1": float(np.mean(ratio > 1.0)), "median": float(np.median(ratio))}


def motion_labels(speeds, cruise_speed):
    """stopped (< 0.5 m/s), slow (< v_c / 2), fast."""
    return np.where(speeds < 0.5, "stopped", np.where(speeds < cruise_speed / 2.0, "slow", "fast"))


def geolife_fixes(plt_path, first_fix=None, last_fix=None):
    """(first, last, how): the fixes the geolife experiment flies, and why those.

    ``--first-fix/--last-fix`` if given; else for the default file the config's pickup-to-airport
    fixes (160..1002, also its longest gap-free stretch); else the longest stretch of the file
    with no more than 10 s between fixes (a gap is where the logger stopped)."""
    from ..sim.trajectory import GAP_S, longest_gapless_stretch

    if first_fix is not None or last_fix is not None:
        first = 0 if first_fix is None else first_fix
        last = -1 if last_fix is None else last_fix
        if first < 0:
            raise ConfigError(f"--first-fix: must be a fix index >= 0, got {first}")
        if last != -1 and last <= first:
            raise ConfigError(f"--last-fix: must be -1 (the last fix) or after --first-fix ({first}), got {last}")
        return first, last, "--first-fix/--last-fix"
    if Path(plt_path).resolve() == DEFAULT_PLT.resolve():
        first, last = _config("real_trajectory_2uav.yaml").target_trajectory[1:]
        return first, last, "pickup to airport (config/real_trajectory_2uav.yaml)"
    first, last = longest_gapless_stretch(plt_path)
    return first, last, f"the longest stretch without a gap of more than {GAP_S:g} s between fixes"


def geolife_track(plt_path=None, first_fix=None, last_fix=None):
    """(path, first, last, how, track): the experiment's .plt read and checked, which
    :func:`~uav_tracking.experiments.report.run_experiment` does before it makes any output."""
    from ..sim.trajectory import RecordedTarget

    plt_path = Path(plt_path) if plt_path else DEFAULT_PLT
    if not plt_path.is_file():
        raise ConfigError(f"{plt_path}: no GeoLife file (give --plt PATH; the data is never shipped with the project)")
    first, last, how = geolife_fixes(plt_path, first_fix, last_fix)
    track = RecordedTarget.from_plt(plt_path, geolife_scenario(plt_path, fixes=(first, last)).time_step, first, last)
    return plt_path, first, last, how, track


def experiment_geolife(out: Path, plt_path=None, quick=False, first_fix=None, last_fix=None):
    from ..sim.trajectory import bridged_gaps_warning, read_plt

    plt_path, first, last, how, track = geolife_track(plt_path, first_fix, last_fix)
    probe = geolife_scenario(plt_path, fixes=(first, last))
    duration = min(track.duration, 1200.0 if quick else track.duration)
    shown_last = last if last >= 0 else "the last"
    _say(f"geolife: {plt_path.name}: fixes {first} to {shown_last} ({how}), {track.duration:.0f} s"
         + (f", flying the first {duration:.0f} s" if duration < track.duration else ""))
    warning = bridged_gaps_warning(plt_path, read_plt(plt_path, first, last), duration)
    if warning:
        _say(f"geolife: warning: {warning}")
    records, metrics = {}, {}
    for method in ("mpc", "lvfg", GEOMETRY, SAFE):
        scenario = method_scenario(geolife_scenario(plt_path, duration=duration, fixes=(first, last)), method)
        records[method] = simulate(scenario)
        metrics[method] = compute_metrics(records[method], scenario)
        _say(f"geolife: {method} done")
    rd = probe.standoff_radius
    result = {"file": plt_path.name, "fixes": [first, last], "selection": how,
              "track_duration_s": track.duration, "duration_s": duration, "methods": {}}
    crlb = {m: crlb_series(records[m], probe.team) for m in records}
    ratio = crlb["lvfg"] / crlb["mpc"]
    ratio_geometry = crlb["lvfg"] / crlb[GEOMETRY]
    speeds = np.linalg.norm(np.gradient(records["mpc"].target, probe.time_step, axis=0), axis=1)
    labels = motion_labels(speeds, probe.uavs[0].profile.limits.cruise_speed)
    for method, record in records.items():
        rho = np.linalg.norm(record.states[:, :, :2] - record.target[:, None, :], axis=2)
        within = []
        for i, uav in enumerate(metrics[method]["uavs"]):
            if uav["arrival_time_s"] is None:
                within.append(0.0)
                continue
            k = int(round(uav["arrival_time_s"] / probe.time_step))
            within.append(float(np.mean(np.abs(rho[k:, i] - rd) <= 0.05 * rd)))
        result["methods"][method] = {"arrival_time_s": [u["arrival_time_s"] for u in metrics[method]["uavs"]],
                                     "share_within_5_percent_after_arrival": within,
                                     "mean_distance_error_m": [u["mean_distance_error_m"] for u in metrics[method]["uavs"]],
                                     "mean_phase_error_deg": metrics[method]["mean_phase_error_deg"],
                                     "crlb_mean_m2": metrics[method]["crlb_mean_m2"],
                                     "rmse_mean_m": metrics[method]["rmse_mean_m"]}
    result["crlb_ratio_lvfg_over_mpc"] = _ratio_summary(ratio)
    result["crlb_ratio_lvfg_over_mpc_geometry"] = _ratio_summary(ratio_geometry)
    # Why the faithful ratio hovers at 1 (docs/paper-reproduction.md): each radar's FIM at r_d has eigenvalues C_j +- |s_j|
    # (range and bearing information); with sigma_rho 10 m and sigma_beta 1 deg it is nearly round,
    # so det of the team FIM is almost flat in the phases: the faithful planner lets the UAVs bunch
    # (at worst a CRLB 1 / (1 - anisotropy^2) times the optimum) and range differences weigh as much.
    noise = probe.uavs[0].profile.noise
    c, x, y = fim_terms(np.zeros(2), np.array([rd, 0.0]), noise.range_information, noise.bearing_information)
    result["fim_anisotropy_at_standoff"] = float(np.hypot(x, y) / c)
    result["target_motion_share"] = {label: float(np.mean(labels == label)) for label in ("stopped", "slow", "fast")}
    result["target_speed_max_mps"] = float(speeds.max())
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 6))                 # Fig. 15 without the satellite map
    vehicle = records["mpc"].target
    points = ax.scatter(vehicle[:, 0], vehicle[:, 1], c=speeds, s=2, cmap="viridis")
    fig.colorbar(points, ax=ax, label="vehicle speed (m/s)")
    ax.set(aspect="equal", xlabel="east (m)", ylabel="north (m)",
           title=f"Fig. 15: {plt_path.name}, fixes {first} to {shown_last} ({duration:.0f} s, ENU about the first)")
    figures_15 = _save(fig, out, "fig15_geolife_track.png")
    fig, axes = plt.subplots(1, 3, figsize=(20, 6))
    for ax, method in zip(axes, ("lvfg", "mpc", GEOMETRY)):
        record = records[method]
        ax.plot(record.target[:, 0], record.target[:, 1], "k-", lw=1.2, label="vehicle")
        for i in range(2):
            ax.plot(record.states[:, i, 0], record.states[:, i, 1], lw=0.5, label=f"UAV {i + 1}")
        ax.set(aspect="equal", title=f"Fig. 16: {method.upper()} on {plt_path.name}", xlabel="east (m)", ylabel="north (m)")
        ax.legend(fontsize=8)
    figures = [figures_15, _save(fig, out, "fig16_geolife_trajectories.png")]
    fig, ax = plt.subplots(figsize=(13, 5))
    times = records["mpc"].times
    for method, style in (("mpc", "-"), ("lvfg", ":")):
        rho = np.linalg.norm(records[method].states[:, :, :2] - records[method].target[:, None, :], axis=2)
        for i in range(2):
            ax.plot(times, rho[:, i], style, lw=0.7, label=f"{method.upper()} UAV {i + 1}")
    colours = {"stopped": "#dddddd", "slow": "#cfe8ff", "fast": "#ffd9c0"}
    start = 0
    for k in range(1, len(labels) + 1):
        if k == len(labels) or labels[k] != labels[start]:
            ax.axvspan(times[start], times[k - 1], color=colours[labels[start]], lw=0)
            start = k
    ax.set(xlabel="time (s)", ylabel="distance to the vehicle (m)", ylim=(0, 3 * rd),
           title=f"Fig. 17: {plt_path.name}: distance (background: vehicle stopped grey, slow blue, fast orange) "
                 "and CRLB ratio")
    ax.legend(fontsize=7, loc="upper left")
    twin = ax.twinx()
    twin.plot(times, ratio, "k-", lw=0.6, label="CRLB LVFG / MPC")
    twin.plot(times, ratio_geometry, "-", color="tab:purple", lw=0.6, label=f"CRLB LVFG / {GEOMETRY.upper()}")
    twin.axhline(1.0, color="k", ls="--", lw=0.5)
    twin.set(ylabel="CRLB ratio", yscale="log")
    twin.legend(fontsize=7, loc="upper right")
    figures.append(_save(fig, out, "fig17_geolife_distance_crlb_ratio.png"))
    result["figures"] = figures
    result["note"] = "derived from GeoLife data: licence forbids redistribution; keep out of the repository"
    return result


def report_geolife(r):
    fixes = r.get("fixes", [None, None])
    lines = [f"## Figs. 15-17: the GeoLife car ({r['file']}, fixes {fixes[0]} to "
             f"{'the last' if fixes[1] == -1 else fixes[1]}: {r.get('selection', 'pickup to airport')}; "
             f"{r['duration_s']:.0f} s)", "",
             "| method | arrival (s) | share of time within 5% of r_d after arrival | distance error (m) | phase error (deg) | CRLB mean (m^2) |",
             "|---|---|---|---|---|---|"]
    for method, row in r["methods"].items():
        lines.append(f"| {method.upper()} | {', '.join(_fmt(a) for a in row['arrival_time_s'])} | "
                     f"{', '.join(f'{100 * s:.0f}%' for s in row['share_within_5_percent_after_arrival'])} | "
                     f"{', '.join(_fmt(d, 1) for d in row['mean_distance_error_m'])} | "
                     f"{_fmt(row['mean_phase_error_deg'], 1)} | {row['crlb_mean_m2']:.1f} |")
    ratio, ratio_geometry = r["crlb_ratio_lvfg_over_mpc"], r["crlb_ratio_lvfg_over_mpc_geometry"]
    faithful_phase = r["methods"]["mpc"]["mean_phase_error_deg"] or 0.0
    lvfg_phase = r["methods"]["lvfg"]["mean_phase_error_deg"] or 0.0
    motion = r["target_motion_share"]
    lines += ["", f"CRLB ratio LVFG / MPC (the paper's method): above 1 for {100 * ratio['share_above_1']:.0f}% of the "
                  f"time, median {ratio['median']:.3f}; LVFG / {GEOMETRY.upper()} (beyond the paper): above 1 for "
                  f"{100 * ratio_geometry['share_above_1']:.0f}%, median {ratio_geometry['median']:.3f}. The vehicle is "
                  f"stopped {100 * motion['stopped']:.0f}%, slow {100 * motion['slow']:.0f}%, fast "
                  f"{100 * motion['fast']:.0f}% of the time (top speed {r['target_speed_max_mps']:.1f} m/s).",
              "",
              "Paper: the MPC keeps its distance when the car is fast while LVFG falls behind, so the ratio exceeds 1. "
              + ("Ours agrees on the ratio too. " if ratio["share_above_1"] > 0.5 else
                 "Ours agrees on the distance keeping but not on the ratio. ")
              + "With sigma_rho 10 m and sigma_beta 1 deg each radar's FIM at r_d is nearly round (eigenvalues "
              f"differ by {100 * r['fim_anisotropy_at_standoff']:.0f}% of their mean), so det of the team FIM hardly "
              "depends on the phases"
              + (f": the faithful MPC lets the two UAVs drift together (phase error {faithful_phase:.0f} deg against "
                 f"LVFG's {lvfg_phase:.0f}), which costs about as much information as LVFG loses by straying from r_d. "
                 if faithful_phase > lvfg_phase else ". ")
              + f"Holding the optimal geometry ({GEOMETRY}) gives {100 * ratio_geometry['share_above_1']:.0f}% above 1. "
              "Nothing was tuned to this run.",
              "Figures made from GeoLife data: do not redistribute them (licence).", "",
              "![Fig. 15](fig15_geolife_track.png)", "", "![Fig. 16](fig16_geolife_trajectories.png)", "",
              "![Fig. 17](fig17_geolife_distance_crlb_ratio.png)", ""]
    return lines
