"""Lockstep's barrier at the orchestrator, apart from ROS (used by ``orchestrator``; tested alone
in ``test/test_inbox.py``).

Step k ends once every awaited UAV's control sequence stamped t_k is in (with
``wait_for_truth`` and no UAV awaited, the target's truth stamped t_k instead: with every UAV lost
nothing else paced the clock, which raced past the target simulator; while UAVs are awaited their
sequences, which need the truth's measurements, pace it, and a hung target simulator costs their
timeout as before), or when the barrier times out. A UAV is awaited while it is alive by the scenario's faults (``faults.lost_uavs``) and
not silent: one that made the barrier time out twice in a row is no longer waited for, until a
control sequence of it comes in again.
"""
from __future__ import annotations

from .faults import LinkModel


class StepBarrier:
    """Which UAVs' control sequences step k has heard, and the counts the orchestrator reports."""

    TRUTH = "truth"                                           # the target's truth, among the heard

    def __init__(self, ids, link: LinkModel, time_step_ns: int, wait_for_truth: bool = False):
        self.ids = list(ids)
        self.link = link
        self.time_step_ns = int(time_step_ns)
        self.wait_for_truth = wait_for_truth
        self.heard_at: dict[int, set] = {}                     # stamp ns -> UAVs (and TRUTH) heard
        self.silent = dict.fromkeys(self.ids, 0)              # consecutive timeouts
        self.timeouts = dict.fromkeys(self.ids, 0)            # timeouts, in all
        self.undelivered = dict.fromkeys(self.ids, 0)         # steps without its control sequence
        self.truth_timeouts = 0                               # steps closed without the awaited truth

    def heard(self, uav_id: int, stamp_ns: int, step: int) -> None:
        """A control sequence stamped ``stamp_ns`` from ``uav_id`` (one of an earlier step is late,
        one beyond the next step cannot be the UAV's: both held nowhere, so what is held is bounded)."""
        if not step * self.time_step_ns <= stamp_ns <= (step + 1) * self.time_step_ns:
            return
        self.heard_at.setdefault(stamp_ns, set()).add(uav_id)
        self.silent[uav_id] = 0

    def heard_truth(self, stamp_ns: int, step: int) -> None:
        """The target's truth stamped ``stamp_ns`` (held only for the current and next step)."""
        if step * self.time_step_ns <= stamp_ns <= (step + 1) * self.time_step_ns:
            self.heard_at.setdefault(stamp_ns, set()).add(self.TRUTH)

    def awaited(self, step: int) -> set:
        """The UAVs the barrier waits for at ``step``: not lost, not silent twice in a row."""
        return {i for i in self.ids if self.link.alive(i, step) and self.silent[i] < 2}

    def awaits_truth(self, step: int) -> bool:
        """Whether ``step`` waits for the truth: with ``wait_for_truth``, once no UAV is awaited."""
        return self.wait_for_truth and not self.awaited(step)

    def complete(self, step: int) -> bool:
        heard = self.heard_at.get(step * self.time_step_ns, set())
        return heard.issuperset(self.awaited(step)) and (self.TRUTH in heard or not self.awaits_truth(step))

    def close(self, step: int) -> list[int]:
        """End ``step`` (complete or timed out); the awaited UAVs it did not hear, each counted as
        a timeout."""
        heard = self.heard_at.pop(step * self.time_step_ns, set())
        if self.awaits_truth(step) and self.TRUTH not in heard:
            self.truth_timeouts += 1
        missing = sorted(self.awaited(step) - heard)
        for i in missing:
            self.timeouts[i] += 1
            self.silent[i] += 1
        for i in self.ids:
            if i not in heard:
                self.undelivered[i] += 1
        return missing
