"""The uav_node's bookkeeping, apart from ROS: its radar's scans and its neighbours' messages."""
from __future__ import annotations

from uav_tracking.core.faults import FaultSettings, LinkModel
from uav_tracking.core.inbox import NeighbourInbox, ScanBuffer
from uav_tracking.core.radar import RadarModel

SECOND = 1_000_000_000


def test_scans_are_taken_at_the_step_of_their_delivery():
    buffer = ScanBuffer(RadarModel(latency=0.7, period=0.25), time_step=0.5, oos_window=2.0)
    # Sensed at 0 and 0.25 s, delivered at 0.7 and 0.95 s: both taken at the step of 1 s.
    assert buffer.due(SECOND) == [0, int(0.25 * SECOND)] and buffer.due(SECOND // 2) == []
    buffer.add(int(0.25 * SECOND), [[100.0, 0.1]], None)
    assert not buffer.complete(SECOND) and buffer.missing(SECOND) == [0]
    buffer.add(0, [], None)
    assert buffer.complete(SECOND)
    taken = buffer.take_delivered(SECOND)
    assert [stamp for stamp, *_ in taken] == [0.0, 0.25] and buffer.last_taken_ns == int(0.25 * SECOND)


def test_scans_off_the_schedule_or_from_the_past_are_refused():
    buffer = ScanBuffer(RadarModel(period=0.5, phase=0.1), time_step=0.5, oos_window=2.0)
    assert buffer.refusal(int(0.3 * SECOND), 0) is not None            # not phase + n period
    assert buffer.refusal(int(0.1 * SECOND), 0) is None                # sensed before the next step
    assert "after the next step" in buffer.refusal(int(1.1 * SECOND), 0)
    buffer.add(int(0.1 * SECOND), [], None)
    buffer.take_delivered(SECOND)
    assert "older" in buffer.refusal(int(0.1 * SECOND), SECOND)
    assert buffer.refusal(-5 * SECOND, None) is not None               # real time: beyond the window


def test_the_barrier_waits_for_each_neighbour_then_stops_waiting_for_a_silent_one():
    inbox = NeighbourInbox(LinkModel(FaultSettings(), 1, 0.5), 1, [2, 3], 0.5)
    step = SECOND
    assert sorted(inbox.missing(step)) == ["uav2 control sequence", "uav2 estimate", "uav2 state",
                                           "uav3 control sequence", "uav3 estimate", "uav3 state"]
    for kind, sent in (("state", step), ("estimate", step), ("sequence", step - SECOND // 2)):
        inbox.add(kind, 2, sent, [0.0] * 5 if kind == "state" else None if kind == "estimate" else ([[0.0]], 0, None))
    assert all(m.startswith("uav3") for m in inbox.missing(step))
    for _ in range(2):
        inbox.waited_out(inbox.missing(step))
    assert inbox.missing(step) == [] and inbox.barrier_waits == {2: 0, 3: 2}
    reports = inbox.take_step(step, lambda k: k * 0.5)
    assert [r.uav_id for r in reports] == [2, 3] and reports[0].state is not None and reports[1].state is None
    assert inbox.silent_steps == {2: 0, 3: 2}


def test_real_time_takes_the_newest_of_each_message():
    inbox = NeighbourInbox(LinkModel(FaultSettings(), 1, 0.5), 1, [2], 0.5)
    inbox.add("state", 2, 3 * SECOND, "old")
    inbox.add("state", 2, 4 * SECOND, "new")
    inbox.add("state", 2, 9 * SECOND, "future")
    inbox.add("sequence", 2, 4 * SECOND, ("sequence", 1, 0.0))
    (j, stamp, state, estimate, latest), = inbox.newest(5 * SECOND)
    assert (j, stamp, state, estimate, latest[0]) == (2, 4 * SECOND, "new", None, 4 * SECOND)
