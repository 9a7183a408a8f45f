"""Table 2 and Fig. 8: Monte Carlo of the paper scenario for every method."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .common import (GEOMETRY, PAPER_TABLE2, SAFE, _bar, _config, _fmt, _ms, _plt, _save, _say, method_scenario,
                     montecarlo)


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
              "(docs/paper-reproduction.md: the paper's reference UAV at constant airspeed cannot hold 90 deg around a 5 m/s target "
              "within its speed limits); its speed consumption is therefore higher, and that of UAV 2 is not 0.",
              "", "The distance errors depend on the estimator more than on the planner: the paper configs "
                  "match the EKF to the constant-velocity target (white-acceleration density 0); with 0.01 "
                  "every method's distance error is about 2 m (docs/paper-reproduction.md).",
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
