"""A mission's recorded arrays: what the simulator writes and what a bag is read back into."""
from __future__ import annotations

from dataclasses import dataclass, field
import csv

import numpy as np

from ..core.wire import transmitted_heading

TRACE_COLUMNS = ("t", "uav", "x", "y", "heading", "speed", "turn_rate", "cmd_speed",
                 "cmd_turn_rate", "target_x", "target_y", "est_x", "est_y")


@dataclass
class MissionRecord:
    """Per step k and UAV i: state at t_k, command applied over [t_k, t_k+1), fused estimate."""

    method: str
    seed: int
    uav_ids: list[int]
    times: np.ndarray            # (K,)
    states: np.ndarray           # (K, N, 5)
    commands: np.ndarray         # (K, N, 2)
    target: np.ndarray           # (K, 2)
    estimates: np.ndarray        # (K, N, 2), NaN before the first estimate
    solve_times: np.ndarray      # (K, N) seconds
    iterations: np.ndarray       # (K, N)
    modes: np.ndarray            # (K, N) strings
    rejected_measurements: dict = field(default_factory=dict)   # uav id -> count
    missing: dict = field(default_factory=dict)   # uav id -> [topic names without any message] (bags)
    # Estimator consistency and the separation layer (None where not recorded):
    local_estimates: np.ndarray | None = None      # (K, N, 2) own track's position, NaN without one
    local_covariances: np.ndarray | None = None    # (K, N, 2, 2) its position covariance
    fused_covariances: np.ndarray | None = None    # (K, N, 2, 2) the fused position covariance
    interventions: np.ndarray | None = None        # (K, N) bool: the separation layer changed the sequence
    tracking: dict = field(default_factory=dict)   # uav id -> {gated, false_detections_used, track_losses,
                                                   #            reacquisition_times}
    agent_steps: np.ndarray | None = None          # (K, N) s of the agent's observe + decide (simulate only)
    headings_transmitted: bool = False   # True when read from a bag: headings came through the quaternion
    planned_duration: float | None = None   # bags: the recorded scenario's steps x Ts (s), which a cut bag falls short of
    skipped_messages: dict = field(default_factory=dict)   # bags: topic -> [count, first reason], left out

    def allocate_estimator_arrays(self) -> None:
        """NaN-filled local estimate and covariance arrays, no intervention (simulator and bags)."""
        k, n = self.states.shape[:2]
        self.local_estimates = np.full((k, n, 2), np.nan)
        self.local_covariances = np.full((k, n, 2, 2), np.nan)
        self.fused_covariances = np.full((k, n, 2, 2), np.nan)
        self.interventions = np.zeros((k, n), dtype=bool)

    def write_trace(self, path) -> None:
        with open(path, "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(TRACE_COLUMNS)
            for k, t in enumerate(self.times):
                for i, uav_id in enumerate(self.uav_ids):
                    s, c, e = self.states[k, i].copy(), self.commands[k, i], self.estimates[k, i]
                    if not self.headings_transmitted:           # as a bag holds it: in [-pi, pi]
                        s[2] = transmitted_heading(float(s[2]))
                    writer.writerow([repr(float(t)), uav_id, *(repr(float(v)) for v in s),
                                     *(repr(float(v)) for v in c),
                                     repr(float(self.target[k, 0])), repr(float(self.target[k, 1])),
                                     repr(float(e[0])), repr(float(e[1]))])


def read_trace(path) -> dict:
    """A trace CSV as ``{uav id: array (K, 13)}`` (for comparisons and tests)."""
    rows: dict[int, list] = {}
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        for row in reader:
            rows.setdefault(int(row["uav"]), []).append([float(row[c]) for c in TRACE_COLUMNS])
    return {uav: np.array(values) for uav, values in rows.items()}
