"""The paper's experiments, each one command: ``uav-tracking experiment NAME``.

Every experiment runs on the in-process simulator (the same agent code as the ROS nodes) with
fixed seeds, shows progress on stderr, and writes ``OUT/<name>.json`` and PNG figures into OUT.
:func:`write_report` runs them all and writes ``REPORT.md`` with the paper's numbers beside ours.
Nothing here is tuned per experiment: every run uses the scenario files in ``config/``.
"""
from __future__ import annotations

from dataclasses import replace
import json
import math
from pathlib import Path
import shutil
import sys
import time

import numpy as np

from .core.motion_models import ConstantVelocity, Singer
from .core.observability import fim_terms
from .core.radar import RadarNoise
from .sim.engine import simulate
from .sim.metrics import bearings, compute_metrics, crlb_series
from .sim.montecarlo import run_missions, run_montecarlo
from .sim.scenario import ConfigError, load_scenario

CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"
DEFAULT_PLT = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "geolife" / "20090521231053.plt"
PAPER_TABLE2 = {
    "lvfg": {"speed": [2510.0, 0.0], "turn": [37.4, 32.6], "arrival": [216.12, 204.49],
             "distance_error": [17.96, 15.06], "phase_error": 0.51, "elapsed_s": 5.69},
    "mpc": {"speed": [944.5, 887.0], "turn": [36.5, 37.6], "arrival": [84.18, 87.97],
            "distance_error": [0.67, 0.75], "phase_error": 0.23, "elapsed_s": 58.31},
}
PAPER_CRLB_IMPROVEMENT = {3: 16.93, 4: 13.74, 5: 11.38}
PAPER_TABLE3 = {2: (0.06, 0.47, 9.61, 5.66, 0.04, 15.83, 73.05), 3: (0.06, 0.46, 11.23, 7.16, 0.04, 18.95, 71.38),
                4: (0.06, 0.47, 12.39, 8.44, 0.03, 21.39, 92.05), 5: (0.06, 0.49, 14.07, 10.04, 0.04, 24.70, 130.55)}
PAPER_FIG14_AT_LEAST_13 = {"normalised": 62, "not normalised": 295}


def _say(message):
    print(message, file=sys.stderr, flush=True)


def _bar(total, description):
    from tqdm import tqdm

    bar = tqdm(total=total, desc=description, unit="run", file=sys.stderr, leave=False, mininterval=0.5)
    return lambda done, _total: bar.update(done - bar.n)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out: Path, name: str) -> str:
    fig.tight_layout()
    fig.savefig(out / name, dpi=100)
    _plt().close(fig)
    return name


def _config(name):
    """A shipped scenario as the paper has it: the separation layer (beyond the paper) off."""
    return with_safety(load_scenario(CONFIG_DIR / name), False)


def with_safety(scenario, enabled: bool):
    return replace(scenario, agent=replace(scenario.agent, safety=replace(scenario.agent.safety, enabled=enabled)))


def _with_planner(scenario, **changes):
    return replace(scenario, agent=replace(scenario.agent, planner=replace(scenario.agent.planner, **changes)))


def _with_noise(scenario, sigma_range=None, sigma_bearing=None):
    uavs = []
    for uav in scenario.uavs:
        noise = RadarNoise(uav.profile.noise.sigma_range if sigma_range is None else sigma_range,
                           uav.profile.noise.sigma_bearing if sigma_bearing is None else sigma_bearing)
        uavs.append(replace(uav, profile=replace(uav.profile, noise=noise)))
    return replace(scenario, uavs=tuple(uavs))


def _mean_std(values):
    values = [v for v in values if v is not None]
    if not values:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(np.mean(values)), "std": float(np.std(values)), "n": len(values)}


# -- table 2 and Fig. 8 ----------------------------------------------------------------------
def montecarlo_summary(results, n_uavs):
    out = {"runs": len(results), "uavs": []}
    for i in range(n_uavs):
        out["uavs"].append({key: _mean_std([m["uavs"][i][field] for m, _ in results]) for key, field in (
            ("speed_consumption", "speed_consumption"), ("turn_consumption", "turn_consumption"),
            ("arrival_time_s", "arrival_time_s"), ("mean_distance_error_m", "mean_distance_error_m"))})
    out["mean_phase_error_deg"] = _mean_std([m["mean_phase_error_deg"] for m, _ in results])
    out["arrival_time_s_all_uavs"] = _mean_std([u["arrival_time_s"] for m, _ in results for u in m["uavs"]])
    out["planner_time_ms"] = _mean_std([m["solve_time_ms"]["mean"] for m, _ in results])
    out["elapsed_s_per_run"] = _mean_std([m["elapsed_s"] for m, _ in results])
    out["crlb_mean_m2"] = _mean_std([m["crlb_mean_m2"] for m, _ in results])
    out["never_arrived"] = sum(1 for m, _ in results for u in m["uavs"] if u["arrival_time_s"] is None)
    out["mean_distance_error_m_all_uavs"] = _mean_std([u["mean_distance_error_m"] for m, _ in results
                                                       for u in m["uavs"]])
    out["min_separation_m"] = _mean_std([m["min_separation_m"] for m, _ in results])
    out["min_separation_m_lowest"] = min((m["min_separation_m"] for m, _ in results
                                          if m["min_separation_m"] is not None), default=None)
    out["separation_violations_s"] = _mean_std([m["separation_violations_s"] for m, _ in results])
    out["safety_interventions"] = _mean_std([m["safety_interventions"] for m, _ in results])
    for key in ("rmse_mean_m", "nees_local_mean", "nees_fused_mean", "nees_fused_above_band",
                "gated_measurements", "false_detections_used", "track_losses", "reacquisition_time_s"):
        out[key] = _mean_std([m[key] for m, _ in results])
    out["arrived_within_100_s"] = sum(all(u["arrival_time_s"] is not None and u["arrival_time_s"] <= 100.0
                                          for u in m["uavs"]) for m, _ in results)
    out["worst_distance_error_m"] = max((u["mean_distance_error_m"] for m, _ in results for u in m["uavs"]
                                         if u["mean_distance_error_m"] is not None), default=None)
    out["worst_rmse_m"] = max((m["rmse_mean_m"] for m, _ in results if m["rmse_mean_m"] is not None), default=None)
    return out


def montecarlo(scenario, runs, workers, progress=None):
    """Monte Carlo of a scenario over seeds 1..runs: (summary, [(metrics, series)])."""
    started = time.perf_counter()
    results = run_montecarlo(scenario, range(1, runs + 1), workers, progress)
    wall = time.perf_counter() - started
    summary = montecarlo_summary(results, len(scenario.uavs))
    summary["wall_s"] = wall
    return summary, results


GEOMETRY = "mpc+geometry"      # the standoff_geometry option (beyond the paper), as a third method
SAFE = "mpc+safety"            # the paper's method with the separation layer on (beyond the paper)


def method_scenario(scenario, method):
    """The scenario for one of: mpc (faithful), lvfg, mpc+geometry, mpc+safety."""
    if method == GEOMETRY:
        return _with_planner(scenario.with_overrides(method="mpc"), objective="standoff_geometry")
    if method == SAFE:
        return with_safety(scenario.with_overrides(method="mpc"), True)
    return scenario.with_overrides(method=method)


def experiment_table2(out: Path, runs=100, workers=2, quick=False, methods=("mpc", "lvfg", GEOMETRY, SAFE)):
    base = _config("paper_2uav.yaml")
    if quick:
        base = base.with_overrides(duration=400.0)
    result = {"runs": runs, "workers": workers, "duration_s": base.duration, "paper": PAPER_TABLE2, "methods": {}}
    series = {}
    for method in methods:
        _say(f"table2: {runs} runs of {method}")
        summary, runs_out = montecarlo(method_scenario(base, method), runs, workers,
                                       _bar(runs, f"table2 {method}"))
        result["methods"][method] = summary
        series[method] = (runs_out[0][1]["times"], np.sqrt(np.mean([s["squared_error_m2"] for _, s in runs_out], axis=0)),
                          np.mean([s["crlb_m2"] for _, s in runs_out], axis=0))
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4))
    for method, (times, rmse, _) in series.items():
        ax.plot(times, rmse, lw=1, label=method.upper())
    ax.set(xlabel="time (s)", ylabel="RMSE of the fused estimate (m)", yscale="log",
           title=f"Fig. 8: target localisation RMSE, mean of {runs} runs")
    ax.legend()
    result["figures"] = [_save(fig, out, "fig8_rmse.png")]
    result["rmse_m_by_time"] = {m: {"times": s[0][::20].tolist(), "rmse": s[1][::20].tolist()}
                                for m, s in series.items()}
    return result


# -- Figs. 9-10 and the invariance -----------------------------------------------------------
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


def _phase_at(record, t):
    k = min(int(round(t / (record.times[1] - record.times[0]))), len(record.times) - 1)
    phases = bearings(record)[k]
    return float(np.degrees(abs(np.angle(np.exp(1j * (phases[0] - phases[1]))))))


# -- Fig. 11 ---------------------------------------------------------------------------------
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


# -- Figs. 12-13 -----------------------------------------------------------------------------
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


# -- Fig. 14 ---------------------------------------------------------------------------------
def experiment_iterations(out: Path, quick=False):
    base = _config("paper_2uav.yaml").with_overrides(duration=300.0 if quick else 1000.0)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4))
    result = {"duration_s": base.duration, "paper_at_least_13": PAPER_FIG14_AT_LEAST_13, "variants": {}}
    for name, options in (("normalised, L", {}), ("normalised", {"consistent_direction": False}),
                          ("not normalised, L", {"gradient_normalization": False}),
                          ("not normalised", {"gradient_normalization": False, "consistent_direction": False})):
        scenario = _with_planner(base, **options)
        metrics = compute_metrics(simulate(scenario), scenario)
        histogram = metrics["iterations"]["histogram"]
        result["variants"][name] = {"histogram": histogram, "mean": metrics["iterations"]["mean"],
                                    "at_least_13": int(sum(histogram[13:])),
                                    "share_5_to_9": float(sum(histogram[5:10]) / max(1, sum(histogram)))}
        ax.bar(np.arange(len(histogram)) + 0.2 * len(result["variants"]) - 0.4, histogram, width=0.2, label=name)
    ax.set(yscale="log", xlabel="iterations per planning step", ylabel="count",
           title="Fig. 14: planner iterations (L: consistent circular direction)")
    ax.legend()
    result["figures"] = [_save(fig, out, "fig14_iterations.png")]
    _say("iterations: done")
    return result


# -- Table 3 ---------------------------------------------------------------------------------
def experiment_timing(out: Path, quick=False):
    """Per-step time split as in Table 3, with the numpy kernel (sequential), and the default kernel's total."""
    from .benchmark import capture_instances
    from .core.kinematics import rollout
    from .core.planner import PlanningProblem

    result = {"paper_ms": PAPER_TABLE3, "ms": {}}
    for n in (2, 3, 4, 5):
        scenario = _config(f"paper_{n}uav.yaml").with_overrides(duration=100.0 if quick else 300.0)
        instances = capture_instances(scenario, every=2)
        parts = np.zeros(5)
        totals, compiled_totals = [], []
        for ins in instances:
            planner = ins.planner
            t0 = time.perf_counter()
            model = scenario.agent.estimator.model
            model.extrapolate_positions(model.state_from_position_velocity(ins.problem.target_positions[0], [0, 0]),
                                        scenario.time_step, planner.settings.horizon)
            t1 = time.perf_counter()
            for positions in ins.neighbour_positions:
                rollout(np.r_[positions[0], 0.0, 20.0, 0.0], ins.warm_start, planner.limits, scenario.time_step)
            PlanningProblem.build(ins.problem.target_positions, ins.neighbour_positions, ins.neighbour_noises)
            t2 = time.perf_counter()
            split = _timed_solve(planner, ins)
            parts += np.array([t1 - t0, t2 - t1, *split])
            totals.append(t2 - t0 + sum(split))
            t3 = time.perf_counter()
            planner.solve(ins.state, ins.warm_start, ins.problem)
            compiled_totals.append(time.perf_counter() - t3 + (t2 - t0))
        mean_parts = 1e3 * parts / len(instances)
        result["ms"][str(n)] = {"target_extrapolation": mean_parts[0], "uav_extrapolation": mean_parts[1],
                                "gradient": mean_parts[2], "performance_function": mean_parts[3],
                                "control_update": mean_parts[4], "total_numpy": float(1e3 * np.mean(totals)),
                                "max_numpy": float(1e3 * np.max(totals)),
                                "total_default_kernel": float(1e3 * np.mean(compiled_totals)),
                                "max_default_kernel": float(1e3 * np.max(compiled_totals))}
        _say(f"timing: {n} UAVs done")
    return result


def _timed_solve(planner, ins):
    """Algorithm 1 one candidate at a time with the numpy pieces, timing gradient / J / update."""
    settings = planner.settings
    grad_t = perf_t = update_t = 0.0
    sequence = ins.warm_start.copy()
    t = time.perf_counter()
    cost, gradient = planner.cost_and_gradient(ins.state, sequence, ins.problem)
    grad_t += time.perf_counter() - t
    step_length, iterations = settings.initial_step, 0
    while step_length >= settings.termination_step and iterations < settings.max_iterations:
        t = time.perf_counter()
        candidate = sequence - step_length * planner.search_direction(sequence, gradient)
        update_t += time.perf_counter() - t
        t = time.perf_counter()
        candidate_cost = planner.cost(ins.state, candidate, ins.problem)
        perf_t += time.perf_counter() - t
        iterations += 1
        if candidate_cost < cost:
            sequence = candidate
            t = time.perf_counter()
            cost, gradient = planner.cost_and_gradient(ins.state, sequence, ins.problem)
            grad_t += time.perf_counter() - t
        else:
            step_length *= 0.5
    return grad_t, perf_t, update_t


# -- Figs. 15-17 -----------------------------------------------------------------------------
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
    from .sim.trajectory import GAP_S, longest_gapless_stretch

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


def experiment_geolife(out: Path, plt_path=None, quick=False, first_fix=None, last_fix=None):
    from .sim.trajectory import RecordedTarget

    plt_path = Path(plt_path) if plt_path else DEFAULT_PLT
    if not plt_path.is_file():
        raise ConfigError(f"{plt_path}: no GeoLife file (give --plt PATH; the data is never shipped with the project)")
    first, last, how = geolife_fixes(plt_path, first_fix, last_fix)
    probe = geolife_scenario(plt_path, fixes=(first, last))
    track = RecordedTarget.from_plt(plt_path, probe.time_step, first, last)
    duration = min(track.duration, 1200.0 if quick else track.duration)
    shown_last = last if last >= 0 else "the last"
    _say(f"geolife: {plt_path.name}: fixes {first} to {shown_last} ({how}), {track.duration:.0f} s"
         + (f", flying the first {duration:.0f} s" if duration < track.duration else ""))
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
    # Why the faithful ratio hovers at 1 (README): each radar's FIM at r_d has eigenvalues C_j +- |s_j|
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


# -- faults (not in the paper) ---------------------------------------------------------------
FAULT_CASES = (("none", "paper_2uav.yaml", None), ("30% link loss", "paper_2uav.yaml", "link_loss_30.yaml"),
               ("3-step delay", "paper_2uav.yaml", "link_delay_3_steps.yaml"),
               ("outage 100-130 s", "paper_2uav.yaml", "outage_100_to_130s.yaml"),
               ("UAV 2 of 3 lost at 300 s", "paper_3uav.yaml", "lose_uav2_at_300s.yaml"))


def pair_phase_after(record, first_index, second_index, start_s):
    """Mean and largest |phase difference - 90 deg| of two UAVs from ``start_s`` on, and their
    largest distance error (m)."""
    k = int(round(start_s / (record.times[1] - record.times[0])))
    phases = bearings(record)[k:]
    difference = np.degrees(np.abs(np.angle(np.exp(1j * (phases[:, first_index] - phases[:, second_index])))))
    distance = np.linalg.norm(record.states[k:, :, :2] - record.target[k:, None, :], axis=2)
    return {"mean_abs_error_deg": float(np.mean(np.abs(difference - 90.0))),
            "max_abs_error_deg": float(np.max(np.abs(difference - 90.0))),
            "mean_difference_deg": float(np.mean(difference)),
            "max_distance_error_m": float(np.nanmax(np.abs(distance[:, [first_index, second_index]] - 500.0)))}


def fault_row(record, scenario):
    metrics = compute_metrics(record, scenario)
    row = {"arrival_time_s": [u["arrival_time_s"] for u in metrics["uavs"]],
           "mean_distance_error_m": [u["mean_distance_error_m"] for u in metrics["uavs"]],
           "crlb_mean_m2": metrics["crlb_mean_m2"]}
    if scenario.faults.lost_uavs:
        row["remaining_pair_from_500s"] = pair_phase_after(record, 0, 2, 500.0)
    return row


def experiment_faults(out: Path, quick=False, ros=False):
    result = {"cases": {}}
    for label, config, faults in FAULT_CASES:
        for method in ("mpc", "lvfg"):
            path = None if faults is None else CONFIG_DIR / "faults" / faults
            # The paper's method under faults (the layer under faults: experiment separation).
            scenario = with_safety(load_scenario(CONFIG_DIR / config, path).with_overrides(method=method), False)
            result["cases"][f"{label} / {method}"] = fault_row(simulate(scenario), scenario)
        _say(f"faults: {label} done")
    if ros:
        from .ros.bag import read_mission
        from .ros.system import run_system

        for label, config, faults in FAULT_CASES[1:]:
            bag = out / f"ros_{faults.split('.')[0]}"
            if bag.exists():
                shutil.rmtree(bag)
                shutil.rmtree(out / f"{bag.name}.logs", ignore_errors=True)
            run_system(CONFIG_DIR / config, bag=bag, progress=False, faults=CONFIG_DIR / "faults" / faults,
                       settings=["safety.enabled=false"])
            scenario, record = read_mission(bag)
            result["cases"][f"{label} / mpc / ROS"] = fault_row(record, scenario)
            _say(f"faults: {label} through ROS done")
    return result


# -- sensing (beyond the paper): the radar as it is, one imperfection at a time ------------------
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


# -- separation (beyond the paper): the layer under every method, config and fault ---------------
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
    from .core.faults import FaultSettings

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


EXPERIMENTS = {
    "table2": experiment_table2, "sensors": experiment_sensors, "distances": experiment_distances,
    "team-size": experiment_team_size, "iterations": experiment_iterations, "timing": experiment_timing,
    "geolife": experiment_geolife, "faults": experiment_faults, "separation": experiment_separation,
    "sensing": experiment_sensing,
}


def run_experiment(name, out, runs=None, workers=2, quick=False, plt_path=None, ros=False,
                   first_fix=None, last_fix=None) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    if name == "table2":
        result = experiment_table2(out, runs or (4 if quick else 100), workers, quick)
    elif name == "geolife":
        result = experiment_geolife(out, plt_path, quick, first_fix, last_fix)
    elif name == "faults":
        result = experiment_faults(out, quick, ros=ros)
    elif name == "separation":
        result = experiment_separation(out, quick, workers, plt_path)
    elif name == "sensing":
        result = experiment_sensing(out, quick, workers)
    else:
        result = EXPERIMENTS[name](out, quick=quick)
    result["wall_s"] = time.perf_counter() - started
    result["quick"] = quick
    (out / f"{name.replace('-', '_')}.json").write_text(json.dumps(_plain(result), indent=2) + "\n")
    return result


def _plain(value):
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return None if not math.isfinite(float(value)) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


# -- the report ------------------------------------------------------------------------------
def _fmt(value, digits=1):
    if value is None:
        return "never"
    return f"{value:.{digits}f}"


def _ms(stat, digits=1):
    return "n/a" if stat["mean"] is None else f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def report_table2(r):
    lines = [f"## Table 2 and Fig. 8: Monte Carlo, {r['runs']} runs of {r['duration_s']:.0f} s per method",
             "", "| method | UAV | speed consumption (paper / ours) | turn consumption (rad) | arrival (s) | "
             "distance error (m) | phase error (deg) |", "|---|---|---|---|---|---|---|"]
    for method in ("lvfg", "mpc", GEOMETRY, SAFE):
        if method not in r["methods"]:
            continue
        ours = r["methods"][method]
        paper = PAPER_TABLE2.get(method, {k: ["-", "-"] for k in ("speed", "turn", "arrival", "distance_error")}
                                 | {"phase_error": "-"})
        for i in range(2):
            u = ours["uavs"][i]
            lines.append(f"| {method.upper()} | {i + 1} | {paper['speed'][i]} / {_ms(u['speed_consumption'])} | "
                         f"{paper['turn'][i]} / {_ms(u['turn_consumption'])} | {paper['arrival'][i]} / "
                         f"{_ms(u['arrival_time_s'])} | {paper['distance_error'][i]} / "
                         f"{_ms(u['mean_distance_error_m'], 2)} | {paper['phase_error']} / "
                         f"{_ms(ours['mean_phase_error_deg'], 2)} |")
    mpc, lvfg = r["methods"]["mpc"], r["methods"]["lvfg"]
    lines += ["", f"Mean arrival over both UAVs and all runs: MPC {_ms(mpc['arrival_time_s_all_uavs'])} s, "
                  f"LVFG {_ms(lvfg['arrival_time_s_all_uavs'])} s (UAVs that never arrived: MPC {mpc['never_arrived']}, "
                  f"LVFG {lvfg['never_arrived']}). Planner time per UAV step: MPC {_ms(mpc['planner_time_ms'], 3)} ms "
                  f"(paper 15.83 ms in Table 3, another machine and language); one 1000 s mission takes "
                  f"{_ms(mpc['elapsed_s_per_run'], 2)} s here (paper's 'elapsed time' 58.31 s).",
              "",
              ("Consumptions are integrals over the mission: these missions are shorter than the paper's 1000 s, "
               "so they are smaller. " if r["duration_s"] < 1000.0 else "")
              + f"The MPC's phase error is {_ms(mpc['mean_phase_error_deg'], 2)} deg against the paper's 0.23 deg: "
              "det of the summed FIM is flat near 90 deg, so a faithful implementation lets the phase drift with "
              "the orbit period around the moving target; we did not tune it (the MPC+GEOMETRY rows are "
              "the option that holds it, beyond the paper). Our LVFG arrives sooner than the paper's and its phase error is "
              f"{_ms(lvfg['mean_phase_error_deg'], 2)} deg because both UAVs fly the field at a relative speed "
              "(README: the paper's reference UAV at constant airspeed cannot hold 90 deg around a 5 m/s target "
              "within its speed limits); its speed consumption is therefore higher, and that of UAV 2 is not 0.",
              "", "The distance errors depend on the estimator more than on the planner: the paper configs "
                  "match the EKF to the constant-velocity target (white-acceleration density 0); with 0.01 "
                  "every method's distance error is about 2 m (README).",
              "", (_geometry_summary(r["methods"][GEOMETRY], mpc) if GEOMETRY in r["methods"] else ""),
              "", (_safety_summary(r["methods"][SAFE], mpc) if SAFE in r["methods"] else ""),
              "", "![Fig. 8](fig8_rmse.png)", ""]
    return lines


def _safety_summary(safe, mpc):
    """The separation layer's cost on the paper's scenario: MPC+SAFETY against the faithful MPC."""
    def mean(summary, key):
        return summary[key]["mean"]

    arrival = mean(safe, "arrival_time_s_all_uavs") - mean(mpc, "arrival_time_s_all_uavs")
    error = mean(safe, "mean_distance_error_m_all_uavs") - mean(mpc, "mean_distance_error_m_all_uavs")
    crlb = 100.0 * (mean(safe, "crlb_mean_m2") / mean(mpc, "crlb_mean_m2") - 1.0)
    return ("MPC+SAFETY is the paper's method with the separation layer on (`safety.enabled`, bound "
            "100 m; beyond the paper). Its cost against the faithful MPC, mean over the runs: arrival "
            f"{arrival:+.2f} s, distance error {error:+.3f} m, CRLB {crlb:+.2f} %; closest approach "
            f"{_fmt(safe['min_separation_m_lowest'])} m in the worst run (faithful: "
            f"{_fmt(mpc['min_separation_m_lowest'])} m), {_ms(safe['safety_interventions'])} interventions "
            "per run.")


def _geometry_summary(geometry, mpc):
    ratio = geometry["planner_time_ms"]["mean"] / mpc["planner_time_ms"]["mean"]
    errors = " / ".join(_ms(u["mean_distance_error_m"], 2) for u in geometry["uavs"])
    return ("MPC+GEOMETRY is the `planner.objective: standoff_geometry` option (beyond the paper, no paper "
            f"value): phase error {_ms(geometry['mean_phase_error_deg'], 2)} deg, mean arrival "
            f"{_ms(geometry['arrival_time_s_all_uavs'])} s, distance error {errors} m, planner time "
            f"{_ms(geometry['planner_time_ms'], 3)} ms per UAV step, {ratio:.2f}x the faithful MPC's in the same run.")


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


def report_iterations(r):
    lines = [f"## Fig. 14: planner iterations ({r['duration_s']:.0f} s)", "",
             "| variant | mean | share of steps with 5-9 iterations | steps with >= 13 iterations (paper) |", "|---|---|---|---|"]
    for name, row in r["variants"].items():
        paper = PAPER_FIG14_AT_LEAST_13["not normalised" if name.startswith("not") else "normalised"]
        lines.append(f"| {name} | {row['mean']:.2f} | {100 * row['share_5_to_9']:.0f}% | {row['at_least_13']} ({paper}) |")
    lines += ["", "Our reading of 'without normalisation' (eq. 28 with the gradient scaled to a largest component "
                  "of one) is ours: the paper does not say how the raw gradient (about 1e-7) is scaled.", "",
              "![Fig. 14](fig14_iterations.png)", ""]
    return lines


def report_timing(r):
    lines = ["## Table 3: time per planning step (ms)", "",
             "| UAVs | target extrap. | UAV extrap. | gradient | performance fn | control update | total (numpy) | "
             "max (numpy) | total (default kernel) | paper total / max |", "|---|---|---|---|---|---|---|---|---|---|"]
    for n, row in r["ms"].items():
        paper = PAPER_TABLE3[int(n)]
        lines.append(f"| {n} | {row['target_extrapolation']:.3f} | {row['uav_extrapolation']:.3f} | {row['gradient']:.3f} | "
                     f"{row['performance_function']:.3f} | {row['control_update']:.3f} | {row['total_numpy']:.3f} | "
                     f"{row['max_numpy']:.2f} | {row['total_default_kernel']:.3f} | {paper[5]} / {paper[6]} |")
    lines += ["", "The split is measured on the numpy kernel run one candidate at a time (the default kernel fuses "
                  "the pieces); the paper's machine and language differ, so only the proportions compare.", ""]
    return lines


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


def report_faults(r):
    lines = ["## Faults (beyond the paper): links and a lost UAV", "",
             "| case / method | arrival (s) | distance error (m) | remaining pair from 500 s: mean / max abs(phase - 90) (deg), max distance error (m) |",
             "|---|---|---|---|"]
    for case, row in r["cases"].items():
        pair = row.get("remaining_pair_from_500s")
        lines.append(f"| {case} | {', '.join(_fmt(a) for a in row['arrival_time_s'])} | "
                     f"{', '.join(_fmt(d, 2) for d in row['mean_distance_error_m'])} | "
                     + ("" if pair is None else f"{pair['mean_abs_error_deg']:.1f} / {pair['max_abs_error_deg']:.1f}, "
                        f"{pair['max_distance_error_m']:.1f}") + " |")
    return lines + [""]


REPORTERS = {"table2": report_table2, "sensors": report_sensors, "distances": report_distances,
             "team-size": report_team, "iterations": report_iterations, "timing": report_timing,
             "geolife": report_geolife, "faults": report_faults, "separation": report_separation,
             "sensing": report_sensing}


def write_report(out, quick=False, workers=2, runs=None, plt_path=None, first_fix=None, last_fix=None) -> Path:
    """Run every experiment and write ``OUT/REPORT.md`` from this run's numbers and figures."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    lines = ["# uav_tracking: the paper's experiments beside ours", "",
             f"Written by `uav-tracking report{' --quick' if quick else ''} --out {out}` on "
             f"{time.strftime('%Y-%m-%d %H:%M')}; every number and figure below comes from this run."
             + (" Quick mode: few runs and short missions, so the numbers are indicative only." if quick else ""), ""]
    for name in EXPERIMENTS:
        try:
            result = run_experiment(name, out, runs, workers, quick, plt_path,
                                    first_fix=first_fix, last_fix=last_fix)
        except ConfigError as error:
            lines += [f"## {name}", "", f"Not run: {error}", ""]
            continue
        lines += REPORTERS[name](result)
        lines.append(f"_{name}: {result['wall_s']:.0f} s of wall time._")
        lines.append("")
    lines.append(f"Total: {time.perf_counter() - started:.0f} s.")
    path = out / "REPORT.md"
    path.write_text("\n".join(lines) + "\n")
    return path
