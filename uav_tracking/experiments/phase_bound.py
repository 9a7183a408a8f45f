"""The phase-keeping bound (docs/paper-reproduction.md, "The phase-keeping bound"): the least speed
consumption of two UAVs that hold r_d and 90 deg around Table 2's target, beside the paper's
numbers and, in a report run, this run's Table 2."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..sim.phase_bound import (OrbitProblem, approach_lower_bound, command_lag_margin, greedy_orbit,
                               instantaneous_minimum, locked_lower_bound, optimal_orbit, phase_box_strategy,
                               phase_error_bound)
from .common import PAPER_TABLE2, _config, _fmt, _plt, _save, _say

PHASE_ERRORS_DEG = tuple(float(v) for v in np.geomspace(0.02, 30.0, 41))
BOXES_DEG = (0.0, 0.1, 0.3, 1.0, 3.0, 10.0, 20.0, 30.0)


def mission_bound(problem, scenario, duration, arrivals, phase_error_deg) -> dict:
    """The least team consumption of a mission of ``duration`` s whose UAVs arrive at ``arrivals``
    and then keep the circle with a mean phase error of ``phase_error_deg``."""
    model = scenario.target_model
    state = scenario.target_initial_state
    position = [state[i] for i in model.position_index]
    velocity = [state[i] for i in model.velocity_index]
    limits = scenario.uavs[0].profile.limits
    approach = sum(approach_lower_bound(uav.initial_state[:2], position, velocity, arrival, scenario.standoff_radius,
                                        limits.cruise_speed, scenario.arrival_tolerance)
                   for uav, arrival in zip(scenario.uavs, arrivals))
    window = duration - max(arrivals)
    margin = len(scenario.uavs) * command_lag_margin(limits.speed_time_constant, scenario.time_step,
                                                     limits.max_speed_change)
    after = float(phase_error_bound(problem, math.radians(phase_error_deg), window)[0])
    return {"duration_s": duration, "arrivals_s": list(arrivals), "window_s": window,
            "phase_error_deg": phase_error_deg, "approach_m": approach,
            "after_arrival_m": max(0.0, after - margin), "command_lag_margin_m": margin,
            "locked_after_arrival_m": max(0.0, locked_lower_bound(problem, window) - margin),
            "team_m": approach + max(0.0, after - margin)}


def _row(name, bound, reported, n_uavs, note=""):
    per_uav = bound["team_m"] / n_uavs
    return {"name": name, "phase_error_deg": bound["phase_error_deg"], "reported_per_uav": reported,
            "reported_team": None if reported is None else [float(v) for v in reported],
            "bound": bound, "bound_per_uav": per_uav,
            "below_bound": None if reported is None else bool(sum(reported) < bound["team_m"]), "note": note}


def experiment_phase_bound(out: Path, quick=False, table2=None):
    """The bound for Table 2's scenario and where the paper's and our methods sit against it.

    ``table2``: a table2 result of the same run (the report passes it); without it only the
    paper's rows are shown."""
    scenario = _config("paper_2uav.yaml")
    problem = OrbitProblem.from_scenario(scenario)
    n = len(scenario.uavs)
    orbit = optimal_orbit(problem)
    cost, _ = instantaneous_minimum(problem)
    result = {"problem": {"target_speed_mps": problem.target_speed, "cruise_speed_mps": problem.cruise_speed,
                          "max_speed_change_mps": problem.max_speed_change,
                          "standoff_radius_m": problem.standoff_radius,
                          "offsets_deg": [math.degrees(v) for v in problem.offsets]},
              "instantaneous": {"angle_mean_mps": float(np.mean(cost)), "min_mps": float(np.min(cost)),
                                "max_mps": float(np.max(cost))},
              "greedy_orbit": greedy_orbit(problem), "greedy_orbit_without_limits": greedy_orbit(problem, False),
              "optimal_orbit": {k: v for k, v in orbit.items() if k != "orbit_speed_mps"}, "rows": []}
    _say("phase-bound: the locked orbit done")
    paper_duration = scenario.duration
    for method, label in (("mpc", "paper MPC"), ("lvfg", "paper LVFG")):
        paper = PAPER_TABLE2[method]
        bound = mission_bound(problem, scenario, paper_duration, paper["arrival"], paper["phase_error"])
        note = "distance error 15-18 m: the bound assumes 0" if method == "lvfg" else ""
        result["rows"].append(_row(label, bound, paper["speed"], n, note))
    durations = {paper_duration: PAPER_TABLE2["mpc"]["arrival"]}
    if table2 is not None:
        for method, summary in table2["methods"].items():
            arrivals = [u["arrival_time_s"]["mean"] for u in summary["uavs"]]
            phase = summary["mean_phase_error_deg"]["mean"]
            speeds = [u["speed_consumption"]["mean"] for u in summary["uavs"]]
            if phase is None or None in arrivals or None in speeds:
                continue
            bound = mission_bound(problem, scenario, table2["duration_s"], arrivals, phase)
            result["rows"].append(_row(f"ours {method.upper()}", bound, speeds, n))
            durations.setdefault(table2["duration_s"], arrivals)
    _say("phase-bound: the missions done")
    result["curves"] = {}
    for duration, arrivals in durations.items():
        zero = mission_bound(problem, scenario, duration, arrivals, 0.0)
        curve = [mission_bound(problem, scenario, duration, arrivals, e)["team_m"] / n for e in PHASE_ERRORS_DEG]
        result["curves"][f"{duration:g}"] = {"arrivals_s": list(arrivals), "phase_error_deg": list(PHASE_ERRORS_DEG),
                                             "bound_per_uav": curve, "locked_per_uav": zero["team_m"] / n}
    window = paper_duration - max(PAPER_TABLE2["mpc"]["arrival"])
    approach = result["rows"][0]["bound"]["approach_m"]
    boxes = [phase_box_strategy(problem, math.radians(b), window) for b in BOXES_DEG]
    result["phase_box_strategy"] = {"window_s": window, "box_deg": list(BOXES_DEG),
                                    "mean_phase_error_deg": [math.degrees(b["mean_phase_error_rad"]) for b in boxes],
                                    "after_arrival_m": [b["consumption_m"] for b in boxes],
                                    "with_least_approach_per_uav": [(b["consumption_m"] + approach) / n for b in boxes]}
    _say("phase-bound: the phase-box strategy done")
    result["figures"] = [_figure(out, result)]
    return result


def _figure(out, result):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(13, 5.5))
    for n, (duration, curve) in enumerate(result["curves"].items()):
        ax.plot(curve["phase_error_deg"], curve["bound_per_uav"], "k-" if n == 0 else "k--", lw=1.4,
                label=f"certified least consumption, {duration} s mission, arrivals "
                      f"{' / '.join(f'{a:.0f}' for a in curve['arrivals_s'])} s")
        ax.plot([PHASE_ERRORS_DEG[0]], [curve["locked_per_uav"]], "k>" if n == 0 else "w>", mec="k", ms=8,
                label=f"exact phase, {duration} s mission")
    box = result["phase_box_strategy"]
    ax.plot(box["mean_phase_error_deg"][1:], box["with_least_approach_per_uav"][1:], ":", color="grey",
            label="phase kept in a box (kinematic, after arrival) + least approach, 1000 s mission")
    markers = {"paper": "*", "ours": "o"}
    for row in result["rows"]:
        if row["reported_per_uav"] is None:
            continue
        value = sum(row["reported_per_uav"]) / len(row["reported_per_uav"])
        x = max(row["phase_error_deg"], PHASE_ERRORS_DEG[0])
        point, = ax.plot(x, value, markers[row["name"].split()[0]], ms=11,
                         label=f"{row['name']}: {row['phase_error_deg']:.2f} deg, {value:.0f} (bound {row['bound_per_uav']:.0f})")
        # The row's own bound (its arrivals and mission length): a bar, joined to the point.
        ax.plot([x, x], [value, row["bound_per_uav"]], "-", color=point.get_color(), lw=0.8)
        ax.plot(x, row["bound_per_uav"], "_", color=point.get_color(), ms=14, mew=2)
    ax.set(xscale="log", xlabel="mean phase error after arrival (deg)",
           ylabel="speed consumption per UAV over the mission (m)",
           title="Phase keeping costs speed: Table 2's scenario (v_t 5 m/s, r_d 500 m, v_c 20 +- 5 m/s)")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return _save(fig, out, "phase_bound.png")


def report_phase_bound(r):
    p = r["problem"]
    inst, greedy, orbit = r["instantaneous"], r["greedy_orbit"], r["optimal_orbit"]
    lines = ["## The phase-keeping bound (beyond the paper: is Table 2 consistent with its own model?)", "",
             f"Two UAVs on the circle r_d = {p['standoff_radius_m']:.0f} m, 90 deg apart, around a target at "
             f"{p['target_speed_mps']:g} m/s, airspeed within {p['cruise_speed_mps']:g} +- "
             f"{p['max_speed_change_mps']:g} m/s: holding the phase forces speed changes "
             "(derivation: docs/paper-reproduction.md, \"The phase-keeping bound\"). Rates are integrals of "
             "|v - v_c| per second of orbit, as Table 2's speed consumption.", "",
             "| quantity | team (m/s) | per UAV (m/s) |", "|---|---|---|",
             f"| (a) least cost at each angle (greedy common rate), mean over the angle (min / max) | "
             f"{inst['angle_mean_mps']:.3f} ({inst['min_mps']:.2f} / {inst['max_mps']:.2f}) | "
             f"{inst['angle_mean_mps'] / 2:.3f} |",
             f"| (b) that greedy choice flown round the orbit, weighted by dwell time | {greedy['rate_mps']:.3f} | "
             f"{greedy['rate_mps'] / 2:.3f} |",
             f"| (c) the steady phase-locked orbit of least cost (period {orbit['orbit_period_s']:.0f} s) | "
             f"{orbit['orbit_rate_mps']:.3f} | {orbit['orbit_rate_mps'] / 2:.3f} |",
             f"| (c) certified lower bound on the long-run rate of any locked trajectory | {orbit['rate_mps']:.3f} | "
             f"{orbit['rate_mps'] / 2:.3f} |",
             f"| (c) the same optimum with eq. (2) on every airspeed | {orbit['constrained_rate_mps']:.3f} | "
             f"{orbit['constrained_rate_mps'] / 2:.3f} |",
             "| min over angle and rate (a valid lower bound, and useless) | 0 | 0 |", "",
             f"Over T s after arrival a locked team spends at least {orbit['rate_mps']:.3f} T - "
             f"{orbit['boundary_m']:.0f} m. With a phase error the bound below is the certified least "
             "consumption for that mean phase error (UAVs still on the circle); arriving by the reported "
             "arrival times costs at least the approach column.", "",
             "| mission | phase error (deg) | after arrival (s) | least consumption per UAV: approach + after arrival "
             "= mission | reported per UAV (UAV 1 / 2) | |", "|---|---|---|---|---|---|"]
    for row in r["rows"]:
        b = row["bound"]
        reported = row["reported_per_uav"]
        verdict = ("**below the bound**" if row["below_bound"] else "above the bound") + (
            f" ({row['note']})" if row["note"] else "")
        lines.append(f"| {row['name']} | {row['phase_error_deg']:.2f} | {b['window_s']:.0f} | "
                     f"{b['approach_m'] / 2:.0f} + {b['after_arrival_m'] / 2:.0f} = {row['bound_per_uav']:.0f} | "
                     f"{sum(reported) / len(reported):.1f} ({' / '.join(_fmt(v) for v in reported)}) | {verdict} |")
    paper = r["rows"][0]
    b = paper["bound"]
    lines += ["", ("The paper's three numbers cannot hold together under its own model: " if paper["below_bound"]
                   else "The paper's numbers are consistent with the bound: ")
              + f"with a {paper['phase_error_deg']} deg phase error and the UAVs on the circle, its team must spend "
              f"at least {b['after_arrival_m']:.0f} m after arrival (exactly locked: {b['locked_after_arrival_m']:.0f}) "
              f"and {b['approach_m']:.0f} m to arrive at {' / '.join(f'{a:g}' for a in b['arrivals_s'])} s, "
              f"{paper['bound_per_uav']:.0f} per UAV, against {sum(paper['reported_per_uav']) / 2:.1f} reported. "
              "A distance error of 0.7 m buys back at most a few hundred metres (docs). A phase that drifts, "
              "like our faithful MPC's, is what such a consumption buys.", "", "![phase bound](phase_bound.png)", ""]
    return lines

