"""What every experiment shares: the paper's numbers, progress output, figures, scenario variants
and the Monte Carlo summary."""
from __future__ import annotations

from dataclasses import replace
import math
from pathlib import Path
import sys
import time

import numpy as np

from ..core.radar import RadarNoise
from ..sim.metrics import bearings
from ..sim.montecarlo import run_montecarlo
from ..sim.scenario import load_scenario


ROOT = Path(__file__).resolve().parent.parent.parent     # the repository: uav_tracking/experiments/ is two below
CONFIG_DIR = ROOT / "config"
DEFAULT_PLT = ROOT.parent / "shared" / "data" / "geolife" / "20090521231053.plt"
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


def _phase_at(record, t):
    k = min(int(round(t / (record.times[1] - record.times[0]))), len(record.times) - 1)
    phases = bearings(record)[k]
    return float(np.degrees(abs(np.angle(np.exp(1j * (phases[0] - phases[1]))))))


def _fmt(value, digits=1):
    if value is None:
        return "never"
    return f"{value:.{digits}f}"


def _ms(stat, digits=1):
    return "n/a" if stat["mean"] is None else f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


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
