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


NEES_BAND = 0.95         # two-sided band of a 2-dof NEES per step


def nees_series(estimates: np.ndarray, covariances: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Position NEES e^T P^-1 e (2 dof) per step and UAV, NaN where there is no estimate.

    ``estimates`` (K, N, 2), ``covariances`` (K, N, 2, 2), ``truth`` (K, 2)."""
    error = estimates - truth[:, None, :]
    a, b, c = covariances[..., 0, 0], covariances[..., 0, 1], covariances[..., 1, 1]
    det = a * c - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        nees = (c * error[..., 0] ** 2 - 2.0 * b * error[..., 0] * error[..., 1] + a * error[..., 1] ** 2) / det
    return np.where(det > 0.0, nees, np.nan)


def nees_upper_bound(probability: float = NEES_BAND, dof: int = 2) -> float:
    """The upper edge of the two-sided ``probability`` band of a chi-square(dof) NEES (the
    closed-form quantile for 2 dof: importing scipy.stats costs a ``simulate`` 0.6 s)."""
    from ..core.fusion import gate_threshold

    return gate_threshold(0.5 + probability / 2.0, dof)


def separation_series(record: MissionRecord) -> np.ndarray:
    """(K, N): distance from each UAV to its nearest neighbour (NaN: lost, or alone)."""
    positions = record.states[:, :, :2]
    n = positions.shape[1]
    out = np.full(positions.shape[:2], np.nan)
    for i in range(n):
        for j in range(n):
            if i != j:
                gap = np.linalg.norm(positions[:, i] - positions[:, j], axis=1)
                out[:, i] = np.fmin(out[:, i], gap)
    return out


def _estimator_metrics(record: MissionRecord, scenario, ts) -> tuple[dict, dict]:
    """(per-UAV, team) NEES and tracking figures; None where the record has no such data."""
    ids = record.uav_ids
    per_uav = {i: {} for i in ids}
    team = {"nees_local_mean": None, "nees_fused_mean": None, "nees_fused_above_band": None}
    if record.local_covariances is not None and len(record.times):
        local = nees_series(record.local_estimates, record.local_covariances, record.target)
        fused = nees_series(record.estimates, record.fused_covariances, record.target)
        bound = nees_upper_bound()
        for i, uav_id in enumerate(ids):
            per_uav[uav_id]["nees_local_mean"] = _nanmean(local[:, i])
            per_uav[uav_id]["nees_fused_mean"] = _nanmean(fused[:, i])
        team["nees_local_mean"] = _nanmean(local)
        team["nees_fused_mean"] = _nanmean(fused)
        finite = fused[np.isfinite(fused)]
        team["nees_fused_above_band"] = float(np.mean(finite > bound)) if finite.size else None
    totals = {"gated_measurements": None, "false_detections_used": None, "track_losses": None,
              "reacquisition_time_s": None}
    if record.tracking and all(i in record.tracking for i in ids):
        times = []
        for uav_id in ids:
            summary = record.tracking[uav_id]
            per_uav[uav_id].update({
                "gated_measurements": int(summary["gated"]),
                "false_detections_used": int(summary["false_detections_used"]),
                "track_losses": int(summary["track_losses"]),
                "reacquisition_time_s": (float(np.mean(summary["reacquisition_times"]))
                                         if summary["reacquisition_times"] else None)})
            times += list(summary["reacquisition_times"])
        totals = {"gated_measurements": sum(per_uav[i]["gated_measurements"] for i in ids),
                  "false_detections_used": sum(per_uav[i]["false_detections_used"] for i in ids),
                  "track_losses": sum(per_uav[i]["track_losses"] for i in ids),
                  "reacquisition_time_s": float(np.mean(times)) if times else None}
    team.update(totals)
    return per_uav, team


def _safety_metrics(record: MissionRecord, scenario, ts) -> tuple[dict, dict]:
    """Time below the separation bound and the layer's interventions, per UAV and for the team."""
    bound = scenario.agent.safety.min_separation
    per_uav = {i: {} for i in record.uav_ids}
    nearest = separation_series(record)
    below = nearest < bound
    for i, uav_id in enumerate(record.uav_ids):
        per_uav[uav_id]["separation_violations_s"] = float(np.count_nonzero(below[:, i]) * ts)
        per_uav[uav_id]["safety_interventions"] = (None if record.interventions is None
                                                   else int(np.count_nonzero(record.interventions[:, i])))
    team = {"separation_bound_m": bound,
            "separation_violations_s": float(np.count_nonzero(below.any(axis=1)) * ts),
            "safety_interventions": (None if record.interventions is None
                                     else int(np.count_nonzero(record.interventions)))}
    return per_uav, team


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
    no_diagnostics = any(lacks(i, "step_report") for i in record.uav_ids)
    estimator_uavs, estimator_team = _estimator_metrics(record, scenario, ts)
    safety_uavs, safety_team = _safety_metrics(record, scenario, ts)
    for uav in uavs:
        uav.update(estimator_uavs[uav["id"]])
        uav.update(safety_uavs[uav["id"]])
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
        **estimator_team,
        **safety_team,
    }
