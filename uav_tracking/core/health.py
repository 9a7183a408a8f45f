"""A UAV's health as a ROS operator reads it on /diagnostics, apart from ROS.

:class:`UavHealth` takes what a ``uav_node`` knows at each step (which neighbours it heard, its
track, its vehicle, the tracker's and planner's counts) and gives, once a second, a level with a
message: OK; WARN when a neighbour has left the team (nothing from it for longer than
``neighbour_max_age``), when measurements were gated out or scans missed the target since the
last report, or when the planner hit its iteration cap; ERROR when the UAV has no target
estimate or no vehicle state. State changes (a neighbour lost or back, the track lost or
confirmed, the vehicle lost or back) come out once each, for the node to log.
"""
from __future__ import annotations

from dataclasses import dataclass, field

OK, WARN, ERROR = 0, 1, 2          # diagnostic_msgs/DiagnosticStatus levels
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR"}


@dataclass
class Report:
    level: int
    message: str
    values: dict = field(default_factory=dict)


class UavHealth:
    def __init__(self, uav_id: int, neighbours, neighbour_max_age: float, max_iterations: int):
        self.uav_id = uav_id
        self.neighbour_max_age = neighbour_max_age
        self.max_iterations = max_iterations
        self.last_heard = {j: None for j in neighbours}      # mission time of the newest state
        self.present = {j: True for j in neighbours}
        self.has_estimate = None
        self.has_vehicle = None
        self._window = {"gated": 0, "missed": 0, "capped": 0, "steps": 0}
        self._last_counts = None
        self.events: list[tuple[int, str]] = []              # (level, text) to log once

    def heard(self, neighbour: int, stamp: float) -> None:
        if neighbour in self.last_heard:
            self.last_heard[neighbour] = max(stamp, self.last_heard[neighbour] or stamp)

    def _event(self, level: int, text: str) -> None:
        self.events.append((level, text))

    def step(self, now: float, has_vehicle: bool, has_estimate: bool, iterations: int = 0,
             tracker_counts: dict | None = None) -> None:
        """What this step showed: the vehicle's state, a fused estimate, the planner's iterations
        and the tracker's running counts (gated detections, scans without a gated one)."""
        if has_vehicle != self.has_vehicle:
            if self.has_vehicle is not None:
                self._event(OK if has_vehicle else ERROR,
                            f"UAV {self.uav_id}: vehicle state {'back' if has_vehicle else 'lost'}")
            self.has_vehicle = has_vehicle
        if has_estimate != self.has_estimate:
            if self.has_estimate is not None or has_estimate:
                self._event(OK if has_estimate else WARN,
                            f"UAV {self.uav_id}: target {'tracked' if has_estimate else 'track lost'}")
            self.has_estimate = has_estimate
        for j, stamp in self.last_heard.items():
            present = stamp is not None and now - stamp <= self.neighbour_max_age
            if stamp is None and now <= self.neighbour_max_age:
                present = True                               # the mission has just begun
            if present != self.present[j]:
                self._event(OK if present else WARN,
                            f"UAV {self.uav_id}: neighbour {j} {'is back' if present else 'has left the team'}")
                self.present[j] = present
        self._window["steps"] += 1
        self._window["capped"] += int(iterations >= self.max_iterations)
        if tracker_counts is not None:
            counts = (tracker_counts.get("gated", 0), tracker_counts.get("misses", 0))
            if self._last_counts is not None:
                self._window["gated"] += max(0, counts[0] - self._last_counts[0])
                self._window["missed"] += max(0, counts[1] - self._last_counts[1])
            self._last_counts = counts

    def report(self) -> Report:
        """The level and message for the time since the last report (then the window restarts)."""
        window, self._window = self._window, {"gated": 0, "missed": 0, "capped": 0, "steps": 0}
        lost = sorted(j for j, present in self.present.items() if not present)
        problems = []
        level = OK
        if self.has_vehicle is False:
            level, problems = ERROR, ["no vehicle state"]
        elif self.has_estimate is False:
            level, problems = ERROR, ["no target estimate"]
        if lost:
            level = max(level, WARN)
            problems.append(f"neighbour{'s' if len(lost) > 1 else ''} {', '.join(map(str, lost))} left the team")
        if window["gated"] or window["missed"]:
            level = max(level, WARN)
            problems.append(f"{window['gated']} measurements gated out, {window['missed']} scans missed")
        if window["capped"]:
            level = max(level, WARN)
            problems.append(f"planner at its iteration cap in {window['capped']} of {window['steps']} steps")
        values = {"neighbours_lost": ",".join(map(str, lost)), "gated": str(window["gated"]),
                  "missed": str(window["missed"]), "iteration_cap_steps": str(window["capped"]),
                  "steps": str(window["steps"])}
        return Report(level, "; ".join(problems) if problems else "tracking", values)

    def take_events(self) -> list[tuple[int, str]]:
        events, self.events = self.events, []
        return events
