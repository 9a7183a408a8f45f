"""Mission metrics of the paper's section 5.1, computed from a :class:`MissionRecord`.

- arrival: the first time |rho - r_d| < 5% r_d (rho: true UAV-target distance);
- distance error: mean |rho - r_d| after that UAV's arrival;
- speed / turn consumption: time integrals of |u_v - v_c| and |u_omega| over the mission;
- phase error (two UAVs): mean ||beta_1 - beta_2| - 90 deg| after both arrived;
- geometry residual: mean of |sum_i exp(2j beta_i)| / N after all arrived (0: optimal for equal
  radars); the weighted one, |sum_i s_i exp(2j beta_i)| / sum_i |s_i| with s_i the radar's weight at
  the standoff range (0: optimal for any radars, where achievable);
- CRLB: trace of (sum_i M_i)^-1 at the true target, averaged over the mission;
- RMSE: root mean square over UAVs of the fused position error, averaged over time.
"""
from __future__ import annotations

import math

import numpy as np

from ..core.observability import fim_terms, standoff_terms
from .record import MissionRecord


def _first_true(mask: np.ndarray):
    index = np.flatnonzero(mask)
    return int(index[0]) if index.size else None


def crlb_series(record: MissionRecord, team) -> np.ndarray:
    """trace((sum_i M_i)^-1) at the true target for every step (m^2)."""
    profiles = {p.uav_id: p for p in team}
    c_sum = np.zeros(len(record.times))
    x_sum = np.zeros_like(c_sum)
    y_sum = np.zeros_like(c_sum)
    for i, uav_id in enumerate(record.uav_ids):
        noise = profiles[uav_id].noise
        c, x, y = fim_terms(record.target, record.states[:, i, :2], noise.range_information,
                            noise.bearing_information)
        c_sum += np.nan_to_num(c)          # a lost UAV (NaN state) contributes nothing
        x_sum += np.nan_to_num(x)
        y_sum += np.nan_to_num(y)
    with np.errstate(divide="ignore", invalid="ignore"):      # no UAV left: no information, NaN
        crlb = 2.0 * c_sum / (c_sum ** 2 - x_sum ** 2 - y_sum ** 2)
    return np.where(c_sum > 0.0, crlb, np.nan)


def min_separation(record: MissionRecord, first_step: int = 0):
    """Closest approach of any two UAVs from ``first_step`` on (m); None for a single UAV. The
    paper flies its UAVs at one altitude and has no collision avoidance: this says how close they came."""
    positions = record.states[first_step:, :, :2]
    n = positions.shape[1]
    if n < 2:
        return None
    gaps = np.array([np.linalg.norm(positions[:, i] - positions[:, j], axis=1)
                     for i in range(n) for j in range(i + 1, n)])
    finite = gaps[np.isfinite(gaps)]                 # a lost UAV's pairs end in NaN
    return float(finite.min()) if finite.size else None


def bearings(record: MissionRecord) -> np.ndarray:
    """Phase of each UAV around the true target, (K, N) radians."""
    d = record.states[:, :, :2] - record.target[:, None, :]
    return np.arctan2(d[..., 1], d[..., 0])


def _nanmean(values):
    """The mean of the values that are not NaN; None if there is none (no warning on empty data)."""
    values = np.asarray(values, dtype=float)
    return None if np.isnan(values).all() else float(np.nanmean(values))


def compute_metrics(record: MissionRecord, scenario) -> dict:
    """The metrics of a mission. Where the record holds no data for a value (a topic missing from
    a bag, no step, every UAV lost) the value is None, never a zero."""
    ts = scenario.time_step
    rd = scenario.standoff_radius
    missing = {uav_id: set(names) for uav_id, names in getattr(record, "missing", {}).items()}
    lacks = lambda uav_id, name: name in missing.get(uav_id, ())          # noqa: E731
    no_states = any(lacks(i, "state") for i in record.uav_ids)
    distances = np.linalg.norm(record.states[:, :, :2] - record.target[:, None, :], axis=2)
    errors = np.abs(distances - rd)
    arrived_mask = errors < scenario.arrival_tolerance * rd
    profiles = {p.uav_id: p for p in scenario.team}
    uavs = []
    arrivals = []
    for i, uav_id in enumerate(record.uav_ids):
        arrival = None if lacks(uav_id, "state") else _first_true(arrived_mask[:, i])
        arrivals.append(arrival)
        limits = profiles[uav_id].limits
        commands = record.commands[:, i]
        flown = np.isfinite(commands).all(axis=1)
        known = flown.any() and not lacks(uav_id, "control_sequence")
        uavs.append({
            "id": uav_id,
            "arrival_time_s": None if arrival is None else float(record.times[arrival]),
            "mean_distance_error_m": None if arrival is None else _nanmean(errors[arrival:, i]),
            "speed_consumption": float(np.nansum(np.abs(commands[:, 0] - limits.cruise_speed)) * ts) if known else None,
            "turn_consumption": float(np.nansum(np.abs(commands[:, 1])) * ts) if known else None,
            "missing_topics": [f"/uav{uav_id}/{name}" for name in sorted(missing.get(uav_id, ()))],
        })
    all_arrived = None if no_states or any(a is None for a in arrivals) else max(arrivals)
    phases = bearings(record)
    phase_error = None
    residual = weighted_residual = None
    if all_arrived is not None:
        if len(record.uav_ids) == 2:
            difference = np.abs(np.angle(np.exp(1j * (phases[all_arrived:, 0] - phases[all_arrived:, 1]))))
            phase_error = _nanmean(np.degrees(np.abs(difference - math.pi / 2)))
        after = phases[all_arrived:]
        present = np.isfinite(after)                  # lost UAVs are left out of the arrangement
        sums = np.abs(np.where(present, np.exp(2j * np.nan_to_num(after)), 0.0).sum(axis=1))
        residual = float(np.mean(sums / np.maximum(present.sum(axis=1), 1)))
        # Weighted by each radar's s_j at the standoff range: 0 is optimal for any mix of sensors
        # (when one |s_j| exceeds the others' sum, the optimum is 2 max|s_j| - sum|s_j| > 0).
        weights = np.array([standoff_terms(profiles[i].noise.range_information,
                                           profiles[i].noise.bearing_information, rd)
                            for i in record.uav_ids])
        terms = np.where(present, weights * np.exp(2j * np.nan_to_num(after)), 0.0)
        weighted_residual = float(np.mean(np.abs(terms.sum(axis=1))
                                          / np.maximum((np.abs(weights) * present).sum(axis=1), 1e-300)))
    crlb = None if no_states else _nanmean(crlb_series(record, scenario.team))
    closest = None if no_states else min_separation(record)
    closest_after = None if all_arrived is None else min_separation(record, all_arrived)
    rmse = None
    if not any(lacks(i, "estimate/fused") for i in record.uav_ids):
        estimate_error2 = np.sum((record.estimates - record.target[:, None, :]) ** 2, axis=2)   # (K, N)
        valid = np.any(np.isfinite(estimate_error2), axis=1)
        if valid.any():
            rmse = float(np.sqrt(np.nanmean(estimate_error2[valid], axis=1)).mean())
    planned = np.asarray(record.modes == "mpc", dtype=bool).reshape(record.iterations.shape)
    ran = np.asarray(record.modes != "lost", dtype=bool).reshape(record.solve_times.shape)
    solve_ms = record.solve_times[ran & np.isfinite(record.solve_times)] * 1e3
    iterations = record.iterations[planned]
    histogram = np.bincount(iterations).tolist() if iterations.size else []
    no_diagnostics = any(lacks(i, "diagnostics") for i in record.uav_ids)
    return {
        "method": record.method,
        "seed": record.seed,
        "n_uavs": len(record.uav_ids),
        "duration_s": float(len(record.times) * ts),
        "uavs": uavs,
        "all_arrived_time_s": None if all_arrived is None else float(record.times[all_arrived]),
        "mean_phase_error_deg": phase_error,
        "geometry_residual": residual,
        "weighted_geometry_residual": weighted_residual,
        "crlb_mean_m2": crlb,
        "min_separation_m": closest,
        "min_separation_after_arrival_m": closest_after,
        "rmse_mean_m": rmse,
        "solve_time_ms": ({"mean": float(solve_ms.mean()), "p99": float(np.percentile(solve_ms, 99)),
                           "max": float(solve_ms.max())} if solve_ms.size
                          else {"mean": None, "p99": None, "max": None}),
        "iterations": {"mean": float(iterations.mean()) if iterations.size else None,
                       "histogram": histogram},
        "rejected_measurements": (None if no_diagnostics or not record.uav_ids
                                  else int(sum(record.rejected_measurements.get(i, 0) for i in record.uav_ids))),
        "missing_topics": [t for uav in uavs for t in uav["missing_topics"]],
    }
