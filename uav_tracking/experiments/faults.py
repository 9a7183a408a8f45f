"""Faults (beyond the paper): lossy and late links, a lost UAV."""
from __future__ import annotations

from pathlib import Path
import shutil

import numpy as np

from ..sim.engine import simulate
from ..sim.metrics import bearings, compute_metrics
from ..sim.scenario import load_scenario
from .common import CONFIG_DIR, _fmt, _say, with_safety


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
        from ..ros.bag import read_mission
        from ..ros.system import run_system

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
