"""Sensing (beyond the paper): the radar as it is, one imperfection at a time."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ..sim.engine import simulate
from ..sim.metrics import compute_metrics
from ..sim.montecarlo import run_missions
from ..sim.scenario import load_scenario
from .common import CONFIG_DIR, DEFAULT_PLT, _bar, _mean_std, _ms, _plt, _save, _say, with_safety
from .real_trajectory import geolife_scenario


SENSING_SWEEPS = {
    "detection_probability": (1.0, 0.9, 0.7, 0.5),
    "clutter_rate": (0.0, 1.0, 2.0, 5.0),
    "outlier_probability": (0.0, 0.02, 0.05, 0.1),
    "measurement_latency": (0.0, 0.5, 1.0, 2.0),
}


def sensing_scenario(key, value, duration=None):
    """The paper scenario (as shipped) with the default 0.999 gate and one radar key changed."""
    scenario = load_scenario(CONFIG_DIR / "paper_2uav.yaml")
    if duration is not None:
        scenario = scenario.with_overrides(duration=duration)
    scenario = replace(scenario, agent=replace(scenario.agent, estimator=replace(
        scenario.agent.estimator, gate_probability=0.999)))
    uavs = tuple(replace(u, profile=replace(u.profile, radar=replace(u.profile.radar, **{
        "latency" if key == "measurement_latency" else key: value}))) for u in scenario.uavs)
    return replace(scenario, uavs=uavs)


def experiment_sensing(out: Path, quick=False, workers=2):
    """Sweep detection probability, clutter rate, outlier probability and latency one at a time
    (seeds 1-3, 1000 s; quick: seed 1, 300 s): arrival, distance error, RMSE and NEES."""
    seeds = (1,) if quick else (1, 2, 3)
    duration = 300.0 if quick else None
    cells = [(key, value) for key, values in SENSING_SWEEPS.items() for value in values]
    tasks = [(sensing_scenario(key, value, duration), seed) for key, value in cells for seed in seeds]
    _say(f"sensing: {len(tasks)} missions")
    results = run_missions(tasks, workers, _bar(len(tasks), "sensing"))
    table = {}
    for n, (key, value) in enumerate(cells):
        runs = [m for m, _ in results[n * len(seeds):(n + 1) * len(seeds)]]
        table.setdefault(key, {})[str(value)] = {
            "arrival_time_s": _mean_std([u["arrival_time_s"] for r in runs for u in r["uavs"]]),
            "mean_distance_error_m": _mean_std([u["mean_distance_error_m"] for r in runs for u in r["uavs"]]),
            "rmse_mean_m": _mean_std([r["rmse_mean_m"] for r in runs]),
            "nees_local_mean": _mean_std([r["nees_local_mean"] for r in runs]),
            "nees_fused_mean": _mean_std([r["nees_fused_mean"] for r in runs]),
            "nees_fused_above_band": _mean_std([r["nees_fused_above_band"] for r in runs]),
            "gated_measurements": _mean_std([r["gated_measurements"] for r in runs]),
            "track_losses": _mean_std([r["track_losses"] for r in runs]),
            "never_arrived": sum(u["arrival_time_s"] is None for r in runs for u in r["uavs"])}
    plt = _plt()
    metrics = (("arrival_time_s", "arrival (s)"), ("mean_distance_error_m", "distance error (m)"),
               ("rmse_mean_m", "RMSE (m)"), ("nees_fused_mean", "fused NEES"))
    fig, axes = plt.subplots(len(metrics), len(SENSING_SWEEPS), figsize=(15, 11), sharex="col")
    for col, (key, values) in enumerate(SENSING_SWEEPS.items()):
        for row, (metric, label) in enumerate(metrics):
            ax = axes[row, col]
            ys = [table[key][str(v)][metric]["mean"] for v in values]
            ax.plot(values, [np.nan if y is None else y for y in ys], "o-")
            if metric == "nees_fused_mean":
                ax.axhline(2.0, color="grey", ls="--", lw=0.8)
            ax.set(ylabel=label if col == 0 else None, xlabel=key if row == len(metrics) - 1 else None)
    fig.suptitle(f"Sensing: one imperfection at a time (paper scenario, seeds {list(seeds)})")
    result = {"seeds": list(seeds), "duration_s": duration, "sweeps": {k: list(v) for k, v in SENSING_SWEEPS.items()},
              "table": table, "figures": [_save(fig, out, "sensing_sweeps.png")]}
    result["combined"] = _sensing_combined(quick, workers)
    result["consistency"] = _sensing_consistency(quick, workers)
    if DEFAULT_PLT.is_file():
        result["geolife"] = _sensing_geolife(quick)
    else:
        _say("sensing: no GeoLife file: the real-trajectory check is left out")
    return result


def _sensing_combined(quick, workers):
    """config/imperfect_radar_2uav.yaml against the ideal radar, seed by seed (seeds 1-20)."""
    seeds = range(1, 3 if quick else 21)
    duration = 300.0 if quick else None
    imperfect = load_scenario(CONFIG_DIR / "imperfect_radar_2uav.yaml")
    ideal = load_scenario(CONFIG_DIR / "paper_2uav.yaml")
    if duration is not None:
        imperfect, ideal = imperfect.with_overrides(duration=duration), ideal.with_overrides(duration=duration)
    runs = run_missions([(imperfect, s) for s in seeds] + [(ideal, s) for s in seeds], workers,
                        _bar(2 * len(seeds), "sensing: imperfect radar"))
    n = len(seeds)
    rows = []
    for (a, _), (b, _) in zip(runs[:n], runs[n:]):
        rows.append({"seed": a["seed"], "arrival_time_s": [u["arrival_time_s"] for u in a["uavs"]],
                     "distance_error_ratio": [u["mean_distance_error_m"] / v["mean_distance_error_m"]
                                              for u, v in zip(a["uavs"], b["uavs"])],
                     "rmse_ratio": a["rmse_mean_m"] / b["rmse_mean_m"], "track_losses": a["track_losses"],
                     "reacquisition_time_s": a["reacquisition_time_s"], "tracks_at_end": a["track_losses"] == 0
                     or a["reacquisition_time_s"] is not None,
                     "nees_local_mean": a["nees_local_mean"], "nees_fused_mean": a["nees_fused_mean"]})
    return {"seeds": list(seeds), "duration_s": duration, "rows": rows,
            "latest_arrival_s": max(t for r in rows for t in r["arrival_time_s"] if t is not None),
            "never_arrived": sum(t is None for r in rows for t in r["arrival_time_s"]),
            "worst_distance_error_ratio": max(max(r["distance_error_ratio"]) for r in rows),
            "worst_rmse_ratio": max(r["rmse_ratio"] for r in rows),
            "track_losses": sum(r["track_losses"] for r in rows)}


def nees_band(runs: int, probability: float = 0.95, dof: int = 2) -> tuple[float, float]:
    """The two-sided band of the average of ``runs`` independent chi-square(dof) NEES values."""
    from scipy.stats import chi2

    tail = (1.0 - probability) / 2.0
    return (float(chi2.ppf(tail, dof * runs)) / runs, float(chi2.ppf(1.0 - tail, dof * runs)) / runs)


def _sensing_consistency(quick, workers):
    """NEES, local and fused: the paper scenario (CV truth, matched q = 0) and a Singer truth with a
    matched Singer EKF, information fusion against covariance intersection."""
    seeds = range(1, 3 if quick else 11)
    duration = 300.0 if quick else None
    # A gently manoeuvring target (sigma_a 0.05 m/s^2, tau_m 20 s: its speed wanders by ~10 m/s over
    # the mission; with 1 m/s^2 it would outrun the UAVs) and the EKF matched to it.
    singer = ["target.model=singer", "target.maneuver_time_constant=20.0", "target.acceleration_std=0.05",
              "estimator.model=singer", "estimator.maneuver_time_constant=20.0",
              "estimator.acceleration_variance=0.0025"]
    cases = {"paper (CV, q = 0), information": [],
             "Singer truth and EKF, information": singer,
             "Singer truth and EKF, covariance intersection": singer + ["estimator.fusion=covariance_intersection"]}
    out = {"seeds": list(seeds), "band_of_the_average": nees_band(len(seeds)), "cases": {}}
    for name, settings in cases.items():
        scenario = with_safety(load_scenario(CONFIG_DIR / "paper_2uav.yaml", settings=settings), False)
        if duration is not None:
            scenario = scenario.with_overrides(duration=duration)
        runs = [m for m, _ in run_missions([(scenario, s) for s in seeds], workers, _bar(len(seeds), f"sensing: {name}"))]
        out["cases"][name] = {key: float(np.mean([r[key] for r in runs]))
                              for key in ("nees_local_mean", "nees_fused_mean", "nees_fused_above_band", "rmse_mean_m")}
    return out


def _sensing_geolife(quick):
    """The GeoLife run with detection probability 0.8 and one false detection a scan (PDA)."""
    scenario = geolife_scenario(DEFAULT_PLT, duration=1200.0 if quick else None)
    uavs = tuple(replace(u, profile=replace(u.profile, radar=replace(u.profile.radar, detection_probability=0.8,
                                                                      clutter_rate=1.0))) for u in scenario.uavs)
    scenario = replace(scenario, uavs=uavs, agent=replace(scenario.agent, estimator=replace(
        scenario.agent.estimator, gate_probability=0.999, confirm_hits=3, confirm_window=4)))
    record = simulate(scenario)
    metrics = compute_metrics(record, scenario)
    distance = np.linalg.norm(record.states[:, :, :2] - record.target[:, None, :], axis=2)
    within = []
    for i, uav in enumerate(metrics["uavs"]):
        arrival = uav["arrival_time_s"]
        after = distance[record.times >= arrival, i] if arrival is not None else np.array([])
        within.append(float(np.mean(np.abs(after - scenario.standoff_radius) <= 0.05 * scenario.standoff_radius))
                      if after.size else None)
    return {"duration_s": scenario.duration, "share_within_5_percent_after_arrival": within,
            "rmse_mean_m": metrics["rmse_mean_m"], "track_losses": metrics["track_losses"],
            "gated_measurements": metrics["gated_measurements"]}


def report_sensing(r):
    lines = [f"## Sensing (beyond the paper): one radar imperfection at a time, seeds {r['seeds']}", "",
             "| key | value | arrival (s) | distance error (m) | RMSE (m) | NEES local / fused | gated | track losses |",
             "|---|---|---|---|---|---|---|---|"]
    for key, cells in r["table"].items():
        for value, c in cells.items():
            lines.append(f"| {key} | {value} | {_ms(c['arrival_time_s'])} | {_ms(c['mean_distance_error_m'], 2)} | "
                         f"{_ms(c['rmse_mean_m'], 2)} | {_ms(c['nees_local_mean'], 2)} / {_ms(c['nees_fused_mean'], 2)} | "
                         f"{_ms(c['gated_measurements'], 0)} | {_ms(c['track_losses'], 1)} |")
    c = r["combined"]
    lines += ["", f"`config/imperfect_radar_2uav.yaml` against the ideal radar, seeds {c['seeds'][0]}-{c['seeds'][-1]}: "
              f"latest arrival {c['latest_arrival_s']:.1f} s ({c['never_arrived']} never), worst distance error "
              f"{c['worst_distance_error_ratio']:.2f}x the ideal radar's, worst RMSE {c['worst_rmse_ratio']:.2f}x, "
              f"{c['track_losses']} track losses."]
    k = r["consistency"]
    low, high = k["band_of_the_average"]
    lines += ["", f"NEES (position, 2 dof), mean over seeds {k['seeds'][0]}-{k['seeds'][-1]}; the 95% band of "
              f"such an average is [{low:.2f}, {high:.2f}]:", "",
              "| case | local | fused | fused steps above the per-step band | RMSE (m) |", "|---|---|---|---|---|"]
    for name, v in k["cases"].items():
        lines.append(f"| {name} | {v['nees_local_mean']:.2f} | {v['nees_fused_mean']:.2f} | "
                     f"{100 * v['nees_fused_above_band']:.1f} % | {v['rmse_mean_m']:.2f} |")
    if "geolife" in r:
        g = r["geolife"]
        share = " / ".join("n/a" if v is None else f"{100 * v:.0f} %" for v in g["share_within_5_percent_after_arrival"])
        lines += ["", f"GeoLife ({g['duration_s']:.0f} s) with P_D 0.8 and one false detection a scan: within 5% of "
                  f"r_d after arrival {share} of the time; RMSE {g['rmse_mean_m']:.2f} m, {g['track_losses']} track losses."]
    return lines + ["", "![sensing](sensing_sweeps.png)", ""]
