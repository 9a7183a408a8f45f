"""The paper's experiments, each one command: ``uav-tracking experiment NAME``.

Every experiment runs on the in-process simulator (the same agent code as the ROS nodes) with
fixed seeds, shows progress on stderr, and writes ``OUT/<name>.json`` and PNG figures into OUT.
:func:`write_report` runs them all and writes ``REPORT.md`` with the paper's numbers beside ours.
Nothing here is tuned per experiment: every run uses the scenario files in ``config/``.

One module per experiment: :mod:`.table2` (Table 2, Fig. 8), :mod:`.phase_bound` (the
phase-keeping bound against Table 2), :mod:`.sensors` (Figs. 9-10), :mod:`.distances` (Fig. 11),
:mod:`.team_size` (Figs. 12-13), :mod:`.iterations` (Fig. 14), :mod:`.timing` (Table 3),
:mod:`.real_trajectory` (Figs. 15-17, the GeoLife run); beyond the paper :mod:`.faults`, :mod:`.sensing`,
:mod:`.separation`, :mod:`.wind`. Shared helpers are in :mod:`.common`, running by name and ``REPORT.md`` in
:mod:`.report`. Every name the single module had is importable from here.
"""
from ..sim.engine import simulate
from ..sim.metrics import bearings, compute_metrics, crlb_series
from ..sim.montecarlo import run_missions, run_montecarlo
from ..sim.scenario import ConfigError, load_scenario
from .common import (CONFIG_DIR, DEFAULT_PLT, GEOMETRY, PAPER_CRLB_IMPROVEMENT, PAPER_FIG14_AT_LEAST_13,
                     PAPER_TABLE2, PAPER_TABLE3, SAFE, _bar, _config, _fmt, _mean_std, _ms, _phase_at, _plain,
                     _plt, _save, _say, _with_noise, _with_planner, method_scenario, montecarlo,
                     montecarlo_summary, with_safety)
from .distances import experiment_distances, report_distances
from .faults import FAULT_CASES, experiment_faults, fault_row, pair_phase_after, report_faults
from .real_trajectory import (_ratio_summary, experiment_geolife, geolife_fixes, geolife_scenario, geolife_track,
                              motion_labels, report_geolife)
from .iterations import experiment_iterations, report_iterations
from .phase_bound import experiment_phase_bound, mission_bound, report_phase_bound
from .report import EXPERIMENTS, REPORTERS, run_experiment, write_report
from .sensing import (SENSING_SWEEPS, _sensing_combined, _sensing_consistency, _sensing_geolife,
                      experiment_sensing, nees_band, report_sensing, sensing_scenario)
from .sensors import experiment_sensors, report_sensors, scaled_scenario
from .separation import (SEPARATION_CONFIGS, SEPARATION_FAULTS, SEPARATION_METHODS, _separation_scenario,
                         experiment_separation, report_separation)
from .table2 import _geometry_summary, _safety_summary, experiment_table2, report_table2
from .team_size import PLANNER_OPTIONS, _planner_variant, experiment_team_size, report_team
from .timing import _timed_solve, experiment_timing, report_timing
from .wind import experiment_wind, report_wind, wind_scenario

__all__ = [
    "CONFIG_DIR", "DEFAULT_PLT", "EXPERIMENTS", "FAULT_CASES", "GEOMETRY", "PAPER_CRLB_IMPROVEMENT",
    "PAPER_FIG14_AT_LEAST_13", "PAPER_TABLE2", "PAPER_TABLE3", "PLANNER_OPTIONS", "REPORTERS", "SAFE",
    "SENSING_SWEEPS", "SEPARATION_CONFIGS", "SEPARATION_FAULTS", "SEPARATION_METHODS", "ConfigError",
    "_bar", "_config", "_fmt", "_geometry_summary", "_mean_std", "_ms", "_phase_at", "_plain", "_planner_variant",
    "_plt", "_ratio_summary", "_safety_summary", "_save", "_say", "_sensing_combined", "_sensing_consistency",
    "_sensing_geolife", "_separation_scenario", "_timed_solve", "_with_noise", "_with_planner", "bearings",
    "compute_metrics", "crlb_series", "experiment_distances", "experiment_faults", "experiment_geolife",
    "experiment_iterations", "experiment_phase_bound", "experiment_sensing", "experiment_sensors",
    "experiment_separation", "experiment_table2", "experiment_team_size", "experiment_timing", "fault_row",
    "geolife_fixes", "geolife_scenario", "geolife_track", "load_scenario", "method_scenario", "mission_bound", "montecarlo",
    "montecarlo_summary", "motion_labels", "nees_band", "pair_phase_after", "report_distances", "report_faults",
    "report_geolife", "report_iterations", "report_phase_bound", "report_sensing", "report_sensors",
    "report_separation", "report_table2", "report_team", "report_timing", "run_experiment", "run_missions",
    "run_montecarlo", "scaled_scenario", "sensing_scenario", "simulate", "with_safety", "write_report",
    "experiment_wind", "report_wind", "wind_scenario",
]
