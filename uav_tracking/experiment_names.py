"""The names of the experiments, apart from their code, for a cheap ``uav-tracking --help``."""

# The experiments ``uav-tracking experiment NAME`` runs (uav_tracking.experiments.report.EXPERIMENTS
# maps each to its function and checks it has exactly these), listed here for a cheap --help.
EXPERIMENT_NAMES = ("table2", "phase-bound", "sensors", "distances", "team-size", "iterations", "timing",
                    "geolife", "faults", "separation", "sensing", "wind")
