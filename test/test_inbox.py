"""The nodes' bookkeeping, apart from ROS: a uav_node's radar scans and neighbours' messages, the
orchestrator's lockstep barrier."""
from __future__ import annotations

from hypothesis import given, strategies as st
import numpy as np
import pytest

from uav_tracking.core.barrier import StepBarrier
from uav_tracking.core.faults import FaultSettings, LinkModel
from uav_tracking.core.inbox import NeighbourInbox, ScanBuffer, carried, hold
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


def test_a_buffer_by_stamp_keeps_its_newest_entries_whatever_the_order():
    buffer = {}
    for stamp in (5, 1, 9, 3, 7, 2):
        hold(buffer, stamp, str(stamp), keep=3)
    assert buffer == {5: "5", 9: "9", 7: "7"}


@given(st.lists(st.integers(0, 60), max_size=80), st.integers(1, 8))
def test_a_buffer_by_stamp_keeps_what_evicting_the_oldest_each_time_keeps(stamps, keep):
    """hold() keeps its keys sorted to evict in O(1): the same entries as the plain rule (delete
    the smallest stamp while over ``keep``), whatever the order, repeats included."""
    buffer, reference = {}, {}
    for index, stamp in enumerate(stamps):
        hold(buffer, stamp, index, keep)
        reference[stamp] = index
        while len(reference) > keep:
            del reference[min(reference)]
        assert buffer == reference and list(buffer) == sorted(buffer)


def test_a_position_between_messages_is_linear_and_beyond_them_carried_by_the_velocity():
    poses = {0: ([0.0, 0.0, 3.0], [10.0, 0.0, 0.0]), SECOND: ([10.0, 0.0, -3.0], [10.0, 0.0, 0.0])}
    pose_of, velocity_of = (lambda value: value[0]), (lambda value: value[1])
    assert np.array_equal(carried(poses, SECOND, pose_of, velocity_of), [10.0, 0.0, -3.0])     # exact
    between = carried(poses, SECOND // 4, pose_of, velocity_of)
    assert between[:2] == pytest.approx([2.5, 0.0])
    assert between[2] == pytest.approx(3.0 + 0.25 * (2 * np.pi - 6.0))          # across +-pi, the short way
    assert carried(poses, 3 * SECOND // 2, pose_of, velocity_of)[:2] == pytest.approx([15.0, 0.0])
    assert carried(poses, -SECOND, pose_of, velocity_of)[0] == -10.0               # before the first: carried back


def test_the_barrier_waits_for_every_live_uav_and_stops_waiting_for_one_silent_twice():
    link = LinkModel(FaultSettings(lost_uavs=(3,), loss_times=(1.0,)), seed=1, time_step=0.5)
    barrier = StepBarrier([1, 2, 3], link, SECOND // 2)
    assert barrier.awaited(0) == {1, 2, 3} and barrier.awaited(2) == {1, 2}      # 3 lost at 1 s
    barrier.heard(1, 0, step=0)
    barrier.heard(2, 0, step=0)
    assert not barrier.complete(0)
    barrier.heard(3, 0, step=0)
    assert barrier.complete(0) and barrier.close(0) == []
    barrier.heard(1, 0, step=1)                                # late (step 0's): held nowhere
    assert not barrier.complete(1) and barrier.heard_at == {}
    barrier.heard(1, SECOND // 2, step=1)
    assert barrier.close(1) == [2, 3]                          # timed out on 2 and 3
    barrier.heard(1, SECOND, step=2)
    assert barrier.close(2) == [2]                             # 3 is lost: not awaited
    assert barrier.awaited(3) == {1} and barrier.timeouts == {1: 0, 2: 2, 3: 1}
    barrier.heard(2, 3 * SECOND // 2, step=3)                  # back: awaited again
    assert barrier.awaited(4) == {1, 2} and barrier.undelivered == {1: 0, 2: 2, 3: 2}


def test_the_barrier_also_waits_for_the_truth_so_it_paces_the_clock_when_every_uav_is_lost():
    link = LinkModel(FaultSettings(lost_uavs=(1,), loss_times=(1.0,)), seed=1, time_step=0.5)
    barrier = StepBarrier([1], link, SECOND // 2, wait_for_truth=True)
    barrier.heard(1, 0, step=0)
    assert barrier.complete(0) and barrier.close(0) == []      # a UAV awaited: its sequence paces
    assert barrier.awaited(2) == set() and not barrier.complete(2)    # nobody alive: the truth
    barrier.heard_truth(SECOND, step=2)
    assert barrier.complete(2)
    barrier.heard_truth(5 * SECOND, step=2)                    # beyond the next step: held nowhere
    assert set(barrier.heard_at) == {SECOND}
    barrier.close(2)
    assert barrier.truth_timeouts == 0
    barrier.close(3)                                           # timed out without it: counted
    assert barrier.truth_timeouts == 1
    assert StepBarrier([1], link, SECOND // 2).complete(2)     # without: nothing to wait for
