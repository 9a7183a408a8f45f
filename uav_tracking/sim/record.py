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

    def write_trace(self, path) -> None:
        with open(path, "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(TRACE_COLUMNS)
            for k, t in enumerate(self.times):
                for i, uav_id in enumerate(self.uav_ids):
                    s, c, e = self.states[k, i].copy(), self.commands[k, i], self.estimates[k, i]
                    s[2] = transmitted_heading(float(s[2]))     # as a bag holds it: in [-pi, pi]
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
