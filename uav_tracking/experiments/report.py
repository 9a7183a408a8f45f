"""Running the experiments by name, and ``REPORT.md``: every experiment's table beside the paper's."""
from __future__ import annotations

import json
from pathlib import Path
import time

from ..sim.scenario import ConfigError
from .common import _plain
from .distances import experiment_distances, report_distances
from .faults import experiment_faults, report_faults
from .real_trajectory import experiment_geolife, report_geolife
from .iterations import experiment_iterations, report_iterations
from .phase_bound import experiment_phase_bound, report_phase_bound
from .sensing import experiment_sensing, report_sensing
from .sensors import experiment_sensors, report_sensors
from .separation import experiment_separation, report_separation
from .table2 import experiment_table2, report_table2
from .team_size import experiment_team_size, report_team
from .timing import experiment_timing, report_timing
from .wind import experiment_wind, report_wind

EXPERIMENTS = {
    "table2": experiment_table2, "phase-bound": experiment_phase_bound, "sensors": experiment_sensors,
    "distances": experiment_distances, "team-size": experiment_team_size, "iterations": experiment_iterations,
    "timing": experiment_timing, "geolife": experiment_geolife, "faults": experiment_faults,
    "separation": experiment_separation, "sensing": experiment_sensing, "wind": experiment_wind,
}

from ..experiment_names import EXPERIMENT_NAMES  # noqa: E402

assert set(EXPERIMENTS) == set(EXPERIMENT_NAMES), "uav_tracking/experiment_names.py lists the experiments for --help"

REPORTERS = {"table2": report_table2, "phase-bound": report_phase_bound, "sensors": report_sensors,
             "distances": report_distances, "team-size": report_team, "iterations": report_iterations,
             "timing": report_timing, "geolife": report_geolife, "faults": report_faults,
             "separation": report_separation, "sensing": report_sensing, "wind": report_wind}


def _package():
    """The package namespace: names looked up there at call time, so a test that patches
    ``uav_tracking.experiments.X`` reaches these functions as it did the single module."""
    from .. import experiments

    return experiments


def run_experiment(name, out, runs=None, workers=2, quick=False, plt_path=None, ros=False,
                   first_fix=None, last_fix=None, table2=None) -> dict:
    """Run one experiment and write ``OUT/<name>.json``. ``table2``: that experiment's result from
    the same run, for phase-bound's points (the report passes it)."""
    package = _package()
    out = Path(out)
    if name == "geolife":
        package.geolife_track(plt_path, first_fix, last_fix)     # a bad .plt: refused before OUT exists
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    if name == "table2":
        result = package.experiment_table2(out, runs or (4 if quick else 100), workers, quick)
    elif name == "phase-bound":
        result = package.experiment_phase_bound(out, quick, table2=table2)
    elif name == "geolife":
        result = package.experiment_geolife(out, plt_path, quick, first_fix, last_fix)
    elif name == "faults":
        result = package.experiment_faults(out, quick, ros=ros)
    elif name == "separation":
        result = package.experiment_separation(out, quick, workers, plt_path)
    elif name == "sensing":
        result = package.experiment_sensing(out, quick, workers)
    elif name == "wind":
        result = package.experiment_wind(out, quick, workers)
    else:
        result = package.EXPERIMENTS[name](out, quick=quick)
    result["wall_s"] = time.perf_counter() - started
    result["quick"] = quick
    (out / f"{name.replace('-', '_')}.json").write_text(json.dumps(_plain(result), indent=2) + "\n")
    return result


def write_report(out, quick=False, workers=2, runs=None, plt_path=None, first_fix=None, last_fix=None) -> Path:
    """Run every experiment and write ``OUT/REPORT.md`` from this run's numbers and figures."""
    package = _package()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    lines = ["# uav_tracking: the paper's experiments beside ours", "",
             f"Written by `uav-tracking report{' --quick' if quick else ''} --out {out}` on "
             f"{time.strftime('%Y-%m-%d %H:%M')}; every number and figure below comes from this run."
             + (" Quick mode: few runs and short missions, so the numbers are indicative only." if quick else ""), ""]
    results = {}
    for name in package.EXPERIMENTS:
        try:
            result = package.run_experiment(name, out, runs, workers, quick, plt_path,
                                            first_fix=first_fix, last_fix=last_fix,
                                            **({"table2": results.get("table2")} if name == "phase-bound" else {}))
        except ConfigError as error:
            lines += [f"## {name}", "", f"Not run: {error}", ""]
            continue
        results[name] = result
        lines += package.REPORTERS[name](result)
        lines.append(f"_{name}: {result['wall_s']:.0f} s of wall time._")
        lines.append("")
    lines.append(f"Total: {time.perf_counter() - started:.0f} s.")
    path = out / "REPORT.md"
    path.write_text("\n".join(lines) + "\n")
    return path
