"""What a node holds between messages, apart from ROS: bounded buffers by stamp (:func:`hold`)
and a position read between their entries (:func:`carried`, the real-time radar's), a UAV's
radar scans and the step schedule they follow, and its neighbours' messages (``uav_node``'s).
All tested alone in ``test/test_inbox.py``.

A radar publishes each scan, stamped at its sensing time s, when it senses it; the UAV takes it at
the first step t_k at or after its delivery, s + latency (:func:`~.radar.delivery_step`), as the
in-process simulator does.
"""
from __future__ import annotations

import numpy as np

from .kinematics import interpolate_heading
from .radar import RadarModel, delivery_step, sensing_times_ns
from .wire import nanoseconds, seconds, step_stamp_ns


def hold(buffer: dict, stamp_ns: int, value, keep: int) -> None:
    """Put ``value`` at ``stamp_ns`` in a buffer by stamp that keeps its newest ``keep`` entries
    (a node's memory of a topic: bounded whatever a sender floods it with).

    The buffer's keys stay in increasing order (a dict keeps its insertion order): messages come
    in stamp order, so the oldest is the first key and the eviction costs nothing; one that comes
    late re-sorts the buffer. (``min`` over 200 keys, per message, was 3% of a lockstep step.)"""
    if buffer and stamp_ns not in buffer and stamp_ns < next(reversed(buffer)):
        buffer[stamp_ns] = value
        ordered = sorted(buffer.items())
        buffer.clear()
        buffer.update(ordered[-keep:])
        return
    buffer[stamp_ns] = value
    while len(buffer) > keep:
        del buffer[next(iter(buffer))]


def carried(buffer: dict, stamp_ns: int, position_of, velocity_of) -> np.ndarray:
    """A position (or pose) at ``stamp_ns`` from messages by stamp: linear between the two around
    it, else the newest one before it carried forward by its velocity."""
    before = max((t for t in buffer if t <= stamp_ns), default=None)
    after = min((t for t in buffer if t > stamp_ns), default=None)
    if before is None:
        before = after
    start = np.asarray(position_of(buffer[before]), dtype=float)
    if before == stamp_ns:
        return start
    if after is not None and before < stamp_ns:
        end = np.asarray(position_of(buffer[after]), dtype=float)
        fraction = (stamp_ns - before) / (after - before)
        out = start + fraction * (end - start)
        if len(out) == 3:
            out[2] = interpolate_heading(float(start[2]), float(end[2]), fraction)
        return out
    velocity = np.asarray(velocity_of(buffer[before]), dtype=float)
    return start + seconds(stamp_ns - before) * velocity[: len(start)]


class ScanBuffer:
    """The scans received and not yet handed to the agent, by sensing stamp (ns)."""

    def __init__(self, radar: RadarModel, time_step: float, oos_window: float):
        self.radar = radar
        self.time_step = time_step
        self.time_step_ns = step_stamp_ns(1, time_step)
        self.latency_ns = nanoseconds(radar.latency)
        self.oos_window_ns = nanoseconds(oos_window)
        period = radar.period or time_step
        # Held at most: the scans sensed over latency + a step + the re-filtering window, twice over.
        self.keep = max(200, int(2 * (radar.latency + time_step + oos_window) / period) + 10)
        self.scans: dict[int, tuple] = {}
        self.last_taken_ns = -1            # newest sensing stamp handed to the agent

    def __contains__(self, stamp_ns: int) -> bool:
        return stamp_ns in self.scans

    def on_schedule(self, sense_ns: int) -> bool:
        return sensing_times_ns(self.radar, self.time_step, sense_ns - 1, sense_ns) == [sense_ns]

    def refusal(self, stamp_ns: int, newest_step_ns: int | None) -> str | None:
        """Why a scan stamped ``stamp_ns`` is not taken (None: it is). Lockstep
        (``newest_step_ns`` given): a scan is on the radar's schedule, sensed by the step after the
        newest (the radar may have the vehicle's next odometry before this node) and after the
        newest scan taken, anything else is not the radar's (a repeat, or hostile)
        and would make the run differ from the simulator's. Real time: not older than the
        out-of-sequence window."""
        if newest_step_ns is None:
            if stamp_ns < self.last_taken_ns - self.oos_window_ns:
                return "stamp older than the out-of-sequence window"
            return None
        if stamp_ns <= self.last_taken_ns:
            return "stamp older than the last one processed"
        if stamp_ns > newest_step_ns + self.time_step_ns:
            return "sensing stamp after the next step"   # the radar senses (t_k, t_k+1] once the vehicle is at t_k+1
        if not self.on_schedule(stamp_ns):
            return "sensing stamp not on this UAV's radar schedule"
        return None

    def add(self, stamp_ns: int, detections, labels) -> None:
        hold(self.scans, stamp_ns, (detections, labels), self.keep)

    def due(self, k_ns: int) -> list[int]:
        """The sensing stamps (ns) of the scans delivered at step t_k = ``k_ns``: sensed at s with
        delivery_step(s, latency, Ts) == k, i.e. s + latency in (t_{k-1}, t_k]."""
        k = k_ns // self.time_step_ns
        window = sensing_times_ns(self.radar, self.time_step, k_ns - self.time_step_ns - self.latency_ns - 1,
                                  k_ns - self.latency_ns)
        return [s for s in window if delivery_step(s, self.radar.latency, self.time_step_ns) == k]

    def complete(self, k_ns: int) -> bool:
        return all(s in self.scans for s in self.due(k_ns))

    def missing(self, k_ns: int) -> list[int]:
        return [s for s in self.due(k_ns) if s not in self.scans]

    def take_delivered(self, k_ns: int) -> list:
        """The held scans delivered at or before step t_k, removed, as the agent takes them:
        [(sensing stamp s, detections, labels)] in stamp order."""
        k = k_ns // self.time_step_ns
        return self._take(sorted(s for s in self.scans
                                 if delivery_step(s, self.radar.latency, self.time_step_ns) <= k))

    def take_sensed_by(self, stamp_ns: int) -> list:
        """The held scans sensed at or before ``stamp_ns`` (real time), removed, in stamp order."""
        return self._take(sorted(s for s in self.scans if s <= stamp_ns))

    def _take(self, stamps) -> list:
        out = []
        for stamp_ns in stamps:
            detections, labels = self.scans.pop(stamp_ns)
            out.append((seconds(stamp_ns), detections, labels))
            self.last_taken_ns = max(self.last_taken_ns, stamp_ns)
        return out


STEP_KINDS = {"state": "state", "estimate": "estimate", "sequence": "control sequence"}
KEEP = 200                          # messages held per neighbour and kind


class NeighbourInbox:
    """What a UAV holds of its neighbours' messages, by stamp (ns), and the lockstep barrier on
    them: which messages step k needs under the link faults (:class:`~.faults.Holdings`, the
    simulator's rule), which are missing, and who has fallen silent (a neighbour that made the
    UAV wait out its barrier twice in a row is not waited for until it delivers a whole step)."""

    def __init__(self, link, uav_id: int, neighbours, time_step: float):
        from .faults import Holdings

        self.neighbours = list(neighbours)
        self.time_step_ns = step_stamp_ns(1, time_step)
        self.holdings = Holdings(link, uav_id, self.neighbours)
        self.buffers = {kind: {j: {} for j in self.neighbours} for kind in STEP_KINDS}
        self.latest_sequence = {j: None for j in self.neighbours}   # (stamp, sequence, direction, claim)
        self.silent_steps = {j: 0 for j in self.neighbours}   # consecutive steps a neighbour made us wait out
        self.barrier_waits = {j: 0 for j in self.neighbours}  # steps each neighbour made us wait out, in all
        self._expected = None             # (k_ns, expected(k_ns)) until the holdings change

    def add(self, kind: str, j: int, stamp_ns: int, payload) -> None:
        hold(self.buffers[kind][j], stamp_ns, payload, KEEP)
        if kind == "sequence":
            latest = self.latest_sequence[j]
            if latest is None or stamp_ns > latest[0]:
                self.latest_sequence[j] = (stamp_ns, *payload)

    # -- lockstep -----------------------------------------------------------------------------
    def expected(self, k_ns: int) -> dict:
        """{(j, kind): sent stamp} step t_k should deliver under the link faults (read-only: it is
        kept until the step is taken, as every message asks it again)."""
        if self._expected is None or self._expected[0] != k_ns:
            self._expected = (k_ns, {key: step * self.time_step_ns
                                     for key, step in self.holdings.due(k_ns // self.time_step_ns).items()})
        return self._expected[1]

    def missing_keys(self, k_ns: int) -> list[tuple[int, str]]:
        """The (neighbour, kind) step t_k still waits for, silent neighbours left out (checked on
        every message: no text built)."""
        return [(j, kind) for (j, kind), sent_ns in self.expected(k_ns).items()
                if sent_ns not in self.buffers[kind][j] and self.silent_steps[j] < 2]

    def missing(self, k_ns: int) -> list[str]:
        """What step t_k still waits for, as text (``uav2 state``...), silent neighbours left out."""
        return [f"uav{j} {STEP_KINDS[kind]}" for j, kind in self.missing_keys(k_ns)]

    def waited_out(self, missing) -> None:
        """The barrier timed out on these (``missing`` entries): count the neighbours silent."""
        for j in {int(m.split()[0][3:]) for m in missing if m.startswith("uav")}:
            self.silent_steps[j] += 1
            self.barrier_waits[j] += 1

    def take_step(self, k_ns: int, stamp_of) -> list:
        """The reports for step t_k from what has arrived (the simulator's Holdings.reports)."""
        delivered, short = set(), set()         # neighbours with every / not every message due this step
        for (j, kind), sent_ns in self.expected(k_ns).items():
            buffer = self.buffers[kind][j]
            if sent_ns in buffer:
                self.holdings.take(j, kind, sent_ns // self.time_step_ns, buffer[sent_ns])
                delivered.add(j)
            else:
                short.add(j)
        self._expected = None
        # A neighbour is heard again only once it delivers a whole step: a message it sent before
        # falling silent (its last control sequence, used a step later) must not reset the count,
        # or the node would wait it out a third time; nor does a step with nothing due (an outage).
        for j in delivered - short:
            self.silent_steps[j] = 0
        return self.holdings.reports(stamp_of)

    # -- real time ----------------------------------------------------------------------------
    def newest(self, stamp_ns: int):
        """[(j, state stamp, state, estimate, latest sequence)] of the newest of each neighbour's
        messages stamped at or before ``stamp_ns`` (None where it has none)."""
        out = []
        for j in self.neighbours:
            states, estimates = self.buffers["state"][j], self.buffers["estimate"][j]
            state_ns = max((t for t in states if t <= stamp_ns), default=None)
            estimate_ns = max((t for t in estimates if t <= stamp_ns), default=None)
            out.append((j, state_ns, None if state_ns is None else states[state_ns],
                        None if estimate_ns is None else estimates[estimate_ns], self.latest_sequence[j]))
        return out
