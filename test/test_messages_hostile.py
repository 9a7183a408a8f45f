"""Hostile messages a node must drop, counted with the reason, before they cost it anything:
oversized scans and control sequences, malformed sequences at the orchestrator's barrier, fields
the conversions did not check (stamps' nanosec, time_from_start, frames, odometry's unused
fields), and the drops vehicle_sim and radar_node did not count or summarize.

The node tests build the nodes in a private context and call their callbacks directly (no
discovery, no spinning): each takes a fraction of a second.
"""
from __future__ import annotations

from copy import deepcopy
import math
import time

from builtin_interfaces.msg import Duration, Time
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from uav_tracking.core.estimation import TargetEstimate
from uav_tracking.core import vehicle as core_vehicle, wire
from uav_tracking.ros import convert
from uav_tracking.sim.scenario import load_scenario

from conftest import CONFIG
from ros_helpers import node_args, ros_context

DOMAIN = 33
PAPER = CONFIG / "paper_2uav.yaml"
SCENARIO = load_scenario(PAPER)
MODEL = SCENARIO.agent.estimator.model
HORIZON = SCENARIO.agent.planner.horizon
TS_NS = 500_000_000


class Logs:
    """A node's logger, kept: ``lines`` holds what it logged."""

    def __init__(self):
        self.lines = []

    def log(self, text, **_):
        self.lines.append(text)

    info = warning = error = debug = log


def reasons(node) -> str:
    return " | ".join(node.drops.by_reason)


def good_sequence(stamp_ns=0, uav_id=2, points=HORIZON):
    return convert.sequence_to_msg(np.tile([20.0, 0.0], (points, 1)), 1, stamp_ns, TS_NS, uav_id, 3.0)


def good_estimate(stamp_ns=0):
    estimate = TargetEstimate(stamp_ns / 1e9, np.array([2000.0, 4.0, 400.0, 3.0]), np.diag([100.0, 4.0, 90.0, 3.0]))
    return convert.estimate_to_msg(estimate, MODEL, stamp_ns)


# -- 1. oversized messages ----------------------------------------------------------------------
def test_the_scan_bound_holds_what_a_radar_model_or_a_real_radar_reports():
    """One target plus a Poisson clutter count (mean + 10 sigma + 10; the scenario allows at most
    100 per scan), and never below the few hundred returns a real radar's driver reports (a bound
    of 11 at no clutter dropped a real radar's 12-detection scan whole)."""
    assert wire.max_scan_detections(0.0) == wire.max_scan_detections(100.0) == wire.REAL_RADAR_RETURNS == 1000
    assert wire.max_scan_detections(1e4) == 1 + 10_000 + 1000 + 10
    rng = np.random.default_rng(0)
    assert rng.poisson(100.0, 100_000).max() + 1 < 1 + 100 + 100 + 10


def test_an_oversized_scan_is_refused_before_its_fields_are_read():
    """1e5 detections stalled a uav_node 2-3 s. The count is checked first: the layout of this scan is
    also wrong, and the reason given is its size (it used to be the layout, read detection by detection)."""
    bound = wire.max_scan_detections(2.0)
    fine = convert.measurement_to_msg(np.tile([2000.0, 0.1], (bound, 1)), 10**9, 1)
    assert convert.msg_to_measurement(fine, bound)[1].shape == (bound, 2)
    huge = JointState(name=["bearing", "range"] * 100_000, position=[1.0] * 200_000)
    started = time.perf_counter()
    with pytest.raises(convert.Malformed, match=f"more than {bound} detections"):
        convert.msg_to_measurement(huge, bound)
    assert time.perf_counter() - started < 0.01        # the full conversion of it takes about 20 ms


def test_a_sequence_of_other_than_horizon_points_is_refused_before_its_points_are_read():
    """A 1e4-point sequence cost 83 ms to convert. The point count is checked first: these points
    are also malformed (three positions), and the reason given is the count."""
    msg = JointTrajectory(joint_names=convert.SEQUENCE_JOINTS,
                          points=[JointTrajectoryPoint(positions=[1.0, 2.0, 3.0])] * 10_000)
    msg.header.frame_id = "uav2/base_link"
    with pytest.raises(convert.Malformed, match=f"expected {HORIZON} points"):
        convert.msg_to_sequence(msg, 2, HORIZON)
    with pytest.raises(convert.Malformed, match="unknown UAV id"):
        convert.msg_to_sequence(good_sequence(uav_id=3), 2, HORIZON)
    assert convert.msg_to_sequence(good_sequence(), 2, HORIZON)[1].shape == (HORIZON, 2)


def test_a_uav_node_drops_oversized_scans_and_sequences_unread(tmp_path):
    """Both topics arrive serialized: far too large a message is dropped by its size before it is
    deserialized (0.1 s for a 1e4-point sequence), a little too large one by its count of
    detections or points, before anything else is read."""
    from uav_tracking.ros.uav_node import UavNode

    with ros_context(DOMAIN) as (context, _, _nodes):
        uav = UavNode(context=context, cli_args=node_args(PAPER, "-r", "__ns:=/uav1", "-p", "mode:=realtime"))
        try:
            now = uav.get_clock().now().nanoseconds
            for count in (100_000, 1001):
                uav.on_measurement(serialize_message(convert.measurement_to_msg(
                    np.tile([2000.0, 0.1], (count, 1)), now, 1)))
            long_frame = convert.measurement_to_msg([2000.0, 0.1], now, 1)
            long_frame.header.frame_id = "x" * 1_000_000
            uav.on_measurement(serialize_message(long_frame))
            assert not uav.scans.scans
            for points in (10_000, HORIZON + 1):
                sequence = JointTrajectory(joint_names=convert.SEQUENCE_JOINTS,
                                           points=[JointTrajectoryPoint(positions=[1.0, 2.0, 3.0])] * points)
                sequence.header.frame_id = "uav2/base_link"
                uav.on_neighbour_sequence(2, serialize_message(sequence))
            assert uav.inbox.buffers["sequence"][2] == {}
            text = reasons(uav)
            for reason in ("measurement: 4", "bytes, more than a scan of 1000 detections",
                           "measurement: a scan of more than 1000 detections",
                           "bytes, more than a control sequence of 9 points",
                           f"uav2/control_sequence: expected {HORIZON} points"):
                assert reason in text, (reason, text)
            assert uav.drops.total == 5
            # bytes that are not the type: rclpy's RMWError escaped the callback and ended the node
            uav.on_measurement(bytes(serialize_message(convert.measurement_to_msg([2000.0, 0.1], now, 1)))[:30])
            uav.on_neighbour_sequence(2, b"\x00\x01\x00\x00" + b"\xff" * 40)
            assert uav.drops.total == 7 and reasons(uav).count("does not deserialize") == 2, reasons(uav)
            uav.on_measurement(serialize_message(convert.measurement_to_msg([2000.0, 0.1], now, 1)))
            uav.on_neighbour_sequence(2, serialize_message(good_sequence(now - 10**9)))
            assert uav.drops.total == 7 and len(uav.scans.scans) == 1 and len(uav.inbox.buffers["sequence"][2]) == 1
        finally:
            uav.destroy_node()


# -- 2. the orchestrator's barrier hears only what a uav_node would take --------------------------
def test_the_barrier_does_not_hear_malformed_control_sequences(tmp_path):
    """Empty JointTrajectory messages stamped t_k closed UAV 1's steps after its node was gone
    (probe e15: timeouts {1: 1} instead of {1: 2}). Now they are dropped and counted."""
    from uav_tracking.ros.orchestrator import OrchestratorNode

    with ros_context(DOMAIN + 1) as (context, _, _nodes):
        orchestrator = OrchestratorNode(context=context, cli_args=node_args(
            PAPER, "-p", f"bag_path:={tmp_path / 'bag'}", "-p", "progress:=false"))
        try:
            empty = JointTrajectory()
            empty.header.frame_id = "uav1/base_link"
            nan = good_sequence(0, 1)
            nan.points[4].positions[0] = float("nan")
            foreign = good_sequence(0, 2)                   # UAV 2's, on UAV 1's topic
            short = good_sequence(0, 1, points=HORIZON - 1)
            huge = good_sequence(0, 1, points=1000)
            [subscription] = [s for s in orchestrator.subscriptions if s.topic_name == "/uav1/control_sequence"]
            recorded = orchestrator.recorder.count
            for msg in (empty, nan, foreign, short, huge):          # as the raw subscription delivers them
                subscription.callback(serialize_message(msg))
            # bytes that are no JointTrajectory (rclpy's RMWError escaped and ended the orchestrator)
            subscription.callback(bytes(serialize_message(good_sequence(0, 1)))[:40])
            assert orchestrator.recorder.count == recorded + 6      # recorded all the same
            assert not orchestrator.barrier.heard_at, orchestrator.barrier.heard_at
            assert orchestrator.drops.total == 6
            text = reasons(orchestrator)
            for reason in (f"expected {HORIZON} points", "non-finite", "unknown UAV id", "bytes, more than",
                           "does not deserialize as JointTrajectory"):
                assert reason in text, (reason, text)
            subscription.callback(serialize_message(good_sequence(0, 1)))
            assert orchestrator.barrier.heard_at == {0: {1}}
        finally:
            orchestrator.recorder.close()
            orchestrator.destroy_node()


def test_the_drain_does_not_hear_a_step_report_from_after_the_clock(tmp_path):
    """The orchestrator waits for every UAV's report of the last step before it closes the bag; a
    report stamped beyond the mission's clock (a node of another run, a replay, an attacker) ended
    that wait at once and lost the real last reports. It is recorded, dropped and counted."""
    from diagnostic_msgs.msg import DiagnosticArray

    from uav_tracking.ros.orchestrator import OrchestratorNode

    with ros_context(DOMAIN + 7) as (context, _, _nodes):
        orchestrator = OrchestratorNode(context=context, cli_args=node_args(
            PAPER, "-p", f"bag_path:={tmp_path / 'bag'}", "-p", "progress:=false"))
        try:
            [subscription] = [s for s in orchestrator.subscriptions if s.topic_name == "/uav1/step_report"]
            recorded = orchestrator.recorder.count
            report = DiagnosticArray()
            last_ns = (orchestrator.n_steps - 1) * orchestrator.time_step_ns
            report.header.stamp = convert.to_time(last_ns)
            subscription.callback(serialize_message(report))
            assert orchestrator.last_diagnostics[1] == -1
            assert orchestrator.drops.total == 1 and "after the clock" in reasons(orchestrator)
            report.header.stamp = convert.to_time(0)
            subscription.callback(serialize_message(report))
            assert orchestrator.last_diagnostics[1] == 0 and orchestrator.drops.total == 1
            assert orchestrator.recorder.count == recorded + 2         # both recorded
        finally:
            orchestrator.recorder.close()
            orchestrator.destroy_node()


# -- 2b. one process's nodes share what they read --------------------------------------------------
CONVERSIONS = []


def counted_sequence(msg, uav_id, horizon):
    """msg_to_sequence, counted (a module-level function: a stable key for read_as)."""
    CONVERSIONS.append(uav_id)
    return convert.msg_to_sequence(msg, uav_id, horizon)


def test_two_readers_of_the_same_bytes_deserialize_and_convert_them_once():
    """As the nodes of one process: a second reader of the same bytes, alike converted, gets the
    first one's outcome (a value or the same Malformed reason) without the work; another conversion
    or other arguments are worked out apart; the arrays given out are read-only."""
    from uav_tracking.ros.common import sequence_size_limit

    first, second = sequence_size_limit(HORIZON, 2), sequence_size_limit(HORIZON, 2)
    assert first.recent is second.recent
    first.recent.clear()
    CONVERSIONS.clear()
    raw = serialize_message(good_sequence(10**9, 2))
    copy = bytes(bytearray(raw))                      # another object, as another subscription gets
    assert copy is not raw
    out = first.read_as(raw, counted_sequence, 2, HORIZON)
    assert second.read_as(copy, counted_sequence, 2, HORIZON) is out
    assert second.read(copy) is first.read(raw)
    assert CONVERSIONS == [2] and out[0] == 10**9
    with pytest.raises(ValueError, match="read-only"):
        out[1][0, 0] = 1.0
    with pytest.raises(convert.Malformed, match="unknown UAV id"):       # other arguments: converted again
        first.read_as(raw, counted_sequence, 3, HORIZON)
    with pytest.raises(convert.Malformed, match="unknown UAV id"):       # the same reason, not worked out again
        second.read_as(copy, counted_sequence, 3, HORIZON)
    assert CONVERSIONS == [2, 3]
    assert first.read_as(bytearray(raw), counted_sequence, 2, HORIZON)[0] == 10**9   # not bytes: not kept
    assert CONVERSIONS == [2, 3, 2]
    with pytest.raises(convert.Malformed, match="does not deserialize"):
        first.read_as(raw[:40], counted_sequence, 2, HORIZON)


def test_an_estimate_read_once_for_the_whole_process_cannot_be_changed_by_any_reader():
    """Every node of a process that reads a neighbour's estimate gets the same TargetEstimate:
    its fields are frozen and its arrays read-only, so no node can change another's input."""
    from dataclasses import FrozenInstanceError

    from uav_tracking.ros.common import SizeLimit

    raw = serialize_message(good_estimate(TS_NS))
    largest = convert.estimate_to_msg(TargetEstimate(0.0, np.zeros(4), np.eye(4)), MODEL, 0)
    first, second = (SizeLimit(largest, "a target estimate").read_as(
        bytes(bytearray(raw)), convert.msg_to_stamped_estimate, MODEL) for _ in range(2))  # two nodes' readers
    assert first is second and first[1].stamp == TS_NS / 1e9
    estimate = first[1]
    for field, value in (("mean", np.zeros(4)), ("stamp", 0.0), ("tentative", True), ("covariance", np.eye(4))):
        with pytest.raises(FrozenInstanceError):
            setattr(estimate, field, value)
    with pytest.raises(ValueError, match="read-only"):
        estimate.mean[0] = 0.0


def test_the_shared_reads_keep_a_bounded_number_of_messages():
    from uav_tracking.ros.common import SizeLimit, sequence_size_limit

    size = sequence_size_limit(HORIZON, 2)
    size.recent.clear()                   # shared by the process's readers: other tests' reads too
    CONVERSIONS.clear()
    raws = [serialize_message(good_sequence(k * TS_NS, 2)) for k in range(3 * SizeLimit.RECENT)]
    for raw in raws:
        size.read_as(raw, counted_sequence, 2, HORIZON)
    assert len(size.recent) <= 2 * SizeLimit.RECENT
    size.read_as(raws[-1], counted_sequence, 2, HORIZON)            # the newest: kept
    assert len(CONVERSIONS) == len(raws)
    size.read_as(raws[0], counted_sequence, 2, HORIZON)             # the oldest: forgotten, read again
    assert len(CONVERSIONS) == len(raws) + 1


def test_an_oversized_message_is_refused_by_each_reader_unread_and_not_kept():
    """The size limit comes first: 10 MB is neither hashed nor kept, and two readers of one type
    with different limits each apply their own (the first reader's outcome is not the second's)."""
    from uav_tracking.ros.common import sequence_size_limit

    small, large = sequence_size_limit(HORIZON, 2), sequence_size_limit(4 * HORIZON, 2)
    small.recent.clear()
    huge = b"\x00\x01\x00\x00" + bytes(10_000_000)
    started = time.perf_counter()
    for _ in range(100):
        with pytest.raises(convert.Malformed, match="bytes, more than"):
            small.read_as(huge, counted_sequence, 2, HORIZON)
    assert time.perf_counter() - started < 0.05 and not small.recent    # 100 refusals, nothing kept
    longer = serialize_message(good_sequence(0, 2, points=4 * HORIZON))
    assert small.max_bytes < len(longer) <= large.max_bytes
    with pytest.raises(convert.Malformed, match=f"expected {HORIZON} points"):
        large.read_as(longer, counted_sequence, 2, HORIZON)           # read, then refused by its count
    with pytest.raises(convert.Malformed, match="bytes, more than"):
        small.read_as(longer, counted_sequence, 2, HORIZON)           # its own limit, not the outcome kept


def test_uav_nodes_of_one_process_each_count_a_malformed_message_they_share(tmp_path):
    """Two UAVs' nodes in one context (one process) get the same malformed state of UAV 3: the
    conversion runs once, and each node drops and counts it with the reason; a good one, each keeps."""
    from uav_tracking.ros.uav_node import UavNode

    three = CONFIG / "paper_3uav.yaml"
    with ros_context(DOMAIN + 4) as (context, _, _nodes):
        uavs = [UavNode(context=context, cli_args=node_args(three, "-r", f"__ns:=/uav{i}")) for i in (1, 2)]
        try:
            state = convert.state_to_odometry([10.0, 20.0, 0.3, 20.0, 0.0], 0, 3)
            state.twist.twist.linear.x = 1e6                      # beyond any vehicle
            bad, good = serialize_message(state), serialize_message(convert.state_to_odometry(
                [10.0, 20.0, 0.3, 20.0, 0.0], TS_NS, 3))
            for uav in uavs:
                uav.on_neighbour_state(3, bytes(bytearray(bad)))
                uav.on_neighbour_state(3, bytes(bytearray(good)))
            for uav in uavs:
                assert uav.drops.total == 1 and "uav3/state: UAV state" in reasons(uav), reasons(uav)
                assert list(uav.inbox.buffers["state"][3]) == [TS_NS]
            kept = [uav.inbox.buffers["state"][3][TS_NS] for uav in uavs]
            assert kept[0] is kept[1] and not kept[0].flags.writeable
        finally:
            for uav in uavs:
                uav.destroy_node()


# -- 3. unchecked fields ------------------------------------------------------------------------
@pytest.mark.parametrize("nanosec", [1_000_000_000, 1_500_000_000, 2**32 - 1])
def test_a_stamp_whose_nanosec_is_not_below_1e9_is_malformed_everywhere(nanosec):
    with pytest.raises(convert.Malformed, match="nanosec"):
        convert.to_ns(Time(sec=5, nanosec=nanosec))
    msg = good_sequence()
    msg.header.stamp = Time(sec=5, nanosec=nanosec)
    assert wire.header_stamp_ns(serialize_message(msg)) is None       # the orchestrator's raw reading
    for bad in (msg, convert.measurement_to_msg([2000.0, 0.1], 0, 1), good_estimate(),
                convert.state_to_odometry([0.0, 0.0, 0.0, 20.0, 0.0], 0, 2),
                convert.vehicle_odometry_msg([0.0, 0.0, 0.0, 20.0, 0.0], (0.0, 0.0), 0, 1)):
        bad.header.stamp = Time(sec=5, nanosec=nanosec)
        with pytest.raises(convert.Malformed, match="nanosec"):
            if isinstance(bad, JointTrajectory):
                convert.msg_to_sequence(bad)
            elif isinstance(bad, JointState) and bad.name and bad.name[0] == "range":
                convert.msg_to_measurement(bad)
            elif isinstance(bad, JointState):
                convert.msg_to_estimate(bad, MODEL)
            elif bad.child_frame_id == "uav2/base_link":
                convert.odometry_to_state(bad)
            else:
                convert.msg_to_vehicle_odometry(bad, 1)
    assert convert.to_ns(Time(sec=5, nanosec=999_999_999)) == 5_999_999_999


def test_nodes_drop_stamps_with_a_bad_nanosec_and_go_on(tmp_path):
    """uav_node's neighbour estimates and /clock, vehicle_sim's and target_sim's /clock: converted
    outside any check before (an estimate so stamped was held, 4.3 s after its sec)."""
    from rosgraph_msgs.msg import Clock as ClockMsg

    from uav_tracking.ros.target_sim import TargetSimNode
    from uav_tracking.ros.uav_node import UavNode
    from uav_tracking.ros.vehicle_sim import VehicleSimNode

    with ros_context(DOMAIN + 2) as (context, _, _nodes):
        uav = UavNode(context=context, cli_args=node_args(PAPER, "-r", "__ns:=/uav1"))
        vehicle = VehicleSimNode(context=context, cli_args=node_args(PAPER, "-r", "__ns:=/uav1"))
        target = TargetSimNode(context=context, cli_args=node_args(PAPER))
        try:
            estimate = good_estimate()
            estimate.header.stamp = Time(sec=0, nanosec=2**32 - 1)
            uav.on_neighbour_estimate(2, serialize_message(estimate))
            fused = good_estimate()
            fused.header.stamp = Time(sec=0, nanosec=2**32 - 1)
            uav.on_neighbour_fused(2, serialize_message(fused))
            uav.on_clock_of_a_lost_uav(ClockMsg(clock=Time(sec=0, nanosec=2**32 - 1)))
            assert uav.drops.total == 3 and "nanosec" in reasons(uav), reasons(uav)
            assert uav.inbox.buffers["estimate"][2] == {}
            assert all(e is None for e in uav.latest_fused.values())
            vehicle.on_clock(ClockMsg(clock=Time(sec=0, nanosec=2**32 - 1)))
            assert vehicle.drops.total == 1 and "nanosec" in reasons(vehicle) and vehicle.pending_ns is None
            target.on_clock(ClockMsg(clock=Time(sec=0, nanosec=2**32 - 1)))
            assert target.drops.total == 1 and "nanosec" in reasons(target) and target.published == -1
            target.on_clock(ClockMsg(clock=Time(sec=0, nanosec=500_000_000)))      # and it goes on
            assert target.published == 1
        finally:
            uav.destroy_node()
            vehicle.destroy_node()
            target.destroy_node()


def test_sequences_with_bad_offsets_or_velocities_are_malformed():
    for change, reason in ((lambda m: setattr(m.points[3], "time_from_start", Duration(sec=-7)), "time_from_start"),
                           (lambda m: setattr(m.points[0], "time_from_start", Duration(sec=-1)), "time_from_start"),
                           (lambda m: setattr(m.points[2], "time_from_start", m.points[1].time_from_start), "time_from_start"),
                           (lambda m: setattr(m.points[2], "time_from_start", Duration(sec=0, nanosec=2**32 - 1)), "nanosec"),
                           (lambda m: setattr(m.points[0], "velocities", [float("nan")] * 4), "positions only"),
                           (lambda m: setattr(m.points[5], "accelerations", [0.0] * 4), "positions only")):
        msg = good_sequence()
        change(msg)
        with pytest.raises(convert.Malformed, match=reason):
            convert.msg_to_sequence(msg)


@pytest.mark.parametrize("column, value, reason", [(0, 1e308, "speed above"), (0, -1001.0, "speed above"),
                                                   (1, 7.0, "turn rate above"), (1, -1e300, "turn rate above")])
def test_a_sequence_no_vehicle_flies_is_malformed(column, value, reason):
    """Finite, but no vehicle flies 1e308 m/s (analyze printed an infinite speed consumption of the
    UAV whose topic a hostile publisher used): the bounds of a vehicle's state."""
    msg = good_sequence()
    msg.points[4].positions[column] = value
    with pytest.raises(convert.Malformed, match=f"control sequence: .*{reason}"):
        convert.msg_to_sequence(msg)
    edge = good_sequence()
    edge.points[4].positions[0], edge.points[4].positions[1] = wire.MAX_SPEED, -wire.MAX_TURN_RATE
    assert convert.msg_to_sequence(edge)[1][4].tolist() == [wire.MAX_SPEED, -wire.MAX_TURN_RATE]


@pytest.mark.parametrize("position, velocity, reason", [([1e308, 0.0], [0.0, 0.0], "position beyond"),
                                                        ([0.0, -2e7], [0.0, 0.0], "position beyond"),
                                                        ([0.0, 0.0], [0.0, 1500.0], "speed above")])
def test_a_truth_no_target_has_is_malformed_and_radar_node_drops_it(tmp_path, position, velocity, reason):
    """radar_node measured a truth at 1e308 m (only NaN was dropped), and analyze's RMSE was inf."""
    from uav_tracking.ros.radar_node import RadarNode

    msg = convert.truth_to_odometry(position, velocity, 0)
    with pytest.raises(convert.Malformed, match=f"target truth: .*{reason}"):
        convert.odometry_to_truth(msg)
    with ros_context(DOMAIN + 6) as (context, _, _nodes):
        radar = RadarNode(context=context, cli_args=node_args(PAPER))
        try:
            radar.on_truth(serialize_message(msg))
            assert radar.drops.total == 1 and reason in reasons(radar), reasons(radar)
        finally:
            radar.destroy_node()


def test_a_neighbour_state_off_its_frame_or_with_a_non_finite_field_is_malformed():
    for change, reason in ((lambda m: setattr(m.header, "frame_id", "odom"), "frame 'odom'"),
                           (lambda m: setattr(m.pose.pose.position, "z", float("nan")), "non-finite"),
                           (lambda m: setattr(m.twist.twist.linear, "y", float("inf")), "non-finite"),
                           # the team's states are yaw-only (q's norm was 1.06 here, and taken as 1)
                           (lambda m: setattr(m.pose.pose.orientation, "x", 0.35), "unit yaw quaternion")):
        msg = convert.state_to_odometry([10.0, 20.0, 0.3, 20.0, 0.0], 10**9, 2)
        change(msg)
        with pytest.raises(convert.Malformed, match=reason):
            convert.odometry_to_state(msg)
    sent = convert.state_to_odometry([10.0, 20.0, 0.3, 20.0, 0.0], 10**9, 2)
    assert convert.odometry_to_state(sent, 2)[0] == 10**9          # named by its sender
    with pytest.raises(convert.Malformed, match="unknown UAV id in frame 'uav2/base_link'"):
        convert.odometry_to_state(sent, 3)


def test_an_estimate_off_the_map_frame_is_malformed_and_no_estimate_is_none():
    for frame in ("uav7/base_link", "odom", "x" * 100_000):
        for msg in (good_estimate(), convert.no_estimate_msg(0)):
            msg.header.frame_id = frame
            with pytest.raises(convert.Malformed, match="expected 'map'"):
                convert.msg_to_estimate(msg, MODEL)
    assert convert.msg_to_estimate(convert.no_estimate_msg(0), MODEL) is None
    assert convert.msg_to_estimate(good_estimate(), MODEL).mean[0] == 2000.0


@pytest.mark.parametrize("index,value,reason", [(0, 1e308, "a position"), (2, -1e308, "a position"),
                                                (1, 2000.0, "a speed"), (3, -1e300, "a speed")])
def test_an_estimate_of_no_target_is_malformed(index, value, reason):
    """Finite and positive definite, but no target is 1e308 m away or flies 2 km/s (probe e14)."""
    msg = good_estimate()
    msg.position[index] = value
    with pytest.raises(convert.Malformed, match=f"estimate: {reason}"):
        convert.msg_to_estimate(msg, MODEL)


def test_a_uav_node_drops_neighbour_messages_off_their_frames(tmp_path):
    from uav_tracking.ros.uav_node import UavNode

    with ros_context(DOMAIN + 3) as (context, _, _nodes):
        uav = UavNode(context=context, cli_args=node_args(PAPER, "-r", "__ns:=/uav1"))
        try:
            estimate = good_estimate()
            estimate.header.frame_id = "uav7/base_link"
            uav.on_neighbour_estimate(2, serialize_message(estimate))
            nothing = convert.no_estimate_msg(0)
            nothing.header.frame_id = "odom"
            uav.on_neighbour_estimate(2, serialize_message(nothing))
            state = convert.state_to_odometry([10.0, 20.0, 0.3, 20.0, 0.0], 0, 2)
            state.header.frame_id = "odom"
            uav.on_neighbour_state(2, serialize_message(state))
            assert uav.drops.total == 3, reasons(uav)
            assert "uav2/estimate/local: estimate in frame" in reasons(uav)
            assert "uav2/state: UAV state in frame 'odom'" in reasons(uav)
            assert uav.inbox.buffers["estimate"][2] == {} and uav.inbox.buffers["state"][2] == {}
        finally:
            uav.destroy_node()


@pytest.mark.parametrize("field", ["pose.pose.position.z", "twist.twist.linear.z", "twist.twist.angular.x",
                                   "twist.twist.angular.y", "pose.covariance", "twist.covariance"])
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_a_vehicles_unused_odometry_fields_may_hold_anything_and_the_truths_may_not(field, value):
    """A flight-controller bridge copies MAVLink's ODOMETRY, whose unknown covariance is NaN (and
    an altitude it may not have): the fields the agent does not use are ignored, whatever they hold
    (e3f8635 dropped every such odom, leaving the UAV without a state). The target_sim's truth and
    the team's states, our own contracts, stay finite in every field."""
    msg = convert.vehicle_odometry_msg([10.0, 20.0, 0.3, 20.0, 0.0], (0.0, 0.0), 10**9, 1)
    clean = convert.msg_to_vehicle_odometry(msg, 1)
    *path, name = field.split(".")
    target = msg
    for part in path:
        target = getattr(target, part)
    if name == "covariance":
        covariance = np.zeros(36)
        covariance[0] = value
        target.covariance = covariance
    else:
        setattr(target, name, value)
    assert convert.msg_to_vehicle_odometry(msg, 1) == clean
    target_truth = convert.truth_to_odometry([1.0, 2.0], [3.0, 4.0], 0)
    target_truth.pose.pose.position.z = value
    with pytest.raises(convert.Malformed, match="non-finite target truth"):
        convert.odometry_to_truth(target_truth)


def test_a_banked_vehicles_odometry_is_read_by_its_full_attitude(tmp_path):
    """A real fixed wing turns banked, and its bridge sends the full attitude: such odometry was
    dropped as "not a unit yaw quaternion", every message of every turn, leaving the UAV without a
    state. Now its heading, ground velocity and yaw rate come from the full rotation (the
    arithmetic: test_vehicle.py); it then needs twist.linear.z and angular.x, and a unit norm."""
    from uav_tracking.ros.uav_node import UavNode

    phi, omega = math.radians(25.0), 0.08                 # a level coordinated turn on heading 0.3
    msg = convert.vehicle_odometry_msg([10.0, 20.0, 0.3, 20.0, 0.0], (0.0, 0.0), 10**9, 1)
    q = msg.pose.pose.orientation
    q.x, q.y, q.z, q.w = (math.sin(phi / 2) * math.cos(0.15), math.sin(phi / 2) * math.sin(0.15),
                          math.cos(phi / 2) * math.sin(0.15), math.cos(phi / 2) * math.cos(0.15))
    msg.twist.twist.angular.y, msg.twist.twist.angular.z = omega * math.sin(phi), omega * math.cos(phi)
    stamp_ns, odometry = convert.msg_to_vehicle_odometry(msg, 1)
    assert math.isclose(odometry.heading, 0.3) and math.isclose(odometry.yaw_rate, omega)
    assert math.isclose(odometry.body_velocity[0], 20.0) and abs(odometry.body_velocity[1]) < 1e-12
    for field, value in (("angular", "x"), ("linear", "z")):
        unknown = deepcopy(msg)
        setattr(getattr(unknown.twist.twist, field), value, float("nan"))
        with pytest.raises(convert.Malformed, match="banked or pitched attitude needs a finite"):
            convert.msg_to_vehicle_odometry(unknown, 1)
    no_pitch_rate = deepcopy(msg)                    # not used by the heading's rate
    no_pitch_rate.twist.twist.angular.y = float("nan")
    assert convert.msg_to_vehicle_odometry(no_pitch_rate, 1)[1].yaw_rate == odometry.yaw_rate
    long = deepcopy(msg)
    long.pose.pose.orientation.w *= 1.01
    with pytest.raises(convert.Malformed, match="not a unit quaternion"):
        convert.msg_to_vehicle_odometry(long, 1)
    with ros_context(DOMAIN + 5) as (context, _, _nodes):
        uav = UavNode(context=context, cli_args=node_args(PAPER, "-r", "__ns:=/uav1", "-p", "mode:=realtime"))
        try:
            uav.on_odom(serialize_message(msg))
            assert uav.drops.total == 0, reasons(uav)
            assert uav.odom[0] == 10**9 and math.isclose(uav.odom[1][2], 0.3)
        finally:
            uav.destroy_node()


# -- 4. drops vehicle_sim did not count, and radar_node did not summarize -------------------------
def test_vehicle_sim_counts_commands_older_than_its_newest_in_real_time(tmp_path):
    from uav_tracking.ros.vehicle_sim import VehicleSimNode

    with ros_context(DOMAIN + 4) as (context, _, _nodes):
        vehicle = VehicleSimNode(context=context, cli_args=node_args(PAPER, "-r", "__ns:=/uav1", "-p", "mode:=realtime"))
        try:
            vehicle.on_command(serialize_message(convert.command_msg([22.0, 0.1], 2 * 10**9, 1)))
            vehicle.on_command(serialize_message(convert.command_msg([18.0, -0.1], 1 * 10**9, 1)))     # older: never flown
            vehicle.on_command(serialize_message(convert.command_msg([21.0, 0.0], 2 * 10**9, 1)))      # the same stamp: replaces it
            assert vehicle.drops.total == 1 and "before the newest command" in reasons(vehicle)
            assert vehicle.newest[0] == 2 * 10**9 and vehicle.newest[1][0] == 21.0
        finally:
            vehicle.destroy_node()


def test_radar_node_summarizes_its_drops_at_close(tmp_path):
    from uav_tracking.ros.radar_node import RadarNode

    with ros_context(DOMAIN + 5) as (context, _, _nodes):
        radar = RadarNode(context=context, cli_args=node_args(PAPER))
        try:
            logs = Logs()
            radar.get_logger = lambda: logs
            radar.on_truth(serialize_message(convert.truth_to_odometry([float("nan"), 0.0], [0.0, 0.0], 0)))
            radar.close()
            assert radar.drops.total == 1
            assert any(line.startswith("dropped messages: {'/target/truth: non-finite") for line in logs.lines), logs.lines
        finally:
            radar.destroy_node()


# -- 5. the clock-jump cap, ROS-free -------------------------------------------------------------
def test_a_vehicle_flies_at_most_the_last_10_s_or_4_steps_of_a_clock_jump():
    assert core_vehicle.max_flight_ns(TS_NS) == 10 * 10**9 and core_vehicle.max_flight_ns(5 * 10**9) == 20 * 10**9
    assert core_vehicle.flight_start_ns(3 * 10**9, 5 * 10**9, TS_NS) == 3 * 10**9              # no jump: from the vehicle's time
    assert core_vehicle.flight_start_ns(3 * 10**9, 13 * 10**9, TS_NS) == 3 * 10**9             # exactly the cap: all of it
    assert core_vehicle.flight_start_ns(3 * 10**9, 10**6 * 10**9, TS_NS) == (10**6 - 10) * 10**9
    assert core_vehicle.flight_start_ns(0, 100 * 10**9, 5 * 10**9) == 80 * 10**9


def test_vehicle_sim_flies_only_the_end_of_a_clock_jump(tmp_path):
    """The node calls the core rule (behaviour unchanged: 10 s flown of a 1000 s jump)."""
    from uav_tracking.ros.vehicle_sim import VehicleSimNode

    with ros_context(DOMAIN + 6) as (context, _, _nodes):
        vehicle = VehicleSimNode(context=context, cli_args=node_args(PAPER, "-r", "__ns:=/uav1", "-p", "mode:=realtime"))
        try:
            vehicle.flown_ns = 0
            start = vehicle.vehicle.state.copy()
            vehicle.fly_to(1000 * 10**9, vehicle.limits.cruise_command())
            flown = float(np.hypot(*(vehicle.vehicle.state[:2] - start[:2])))
            assert vehicle.flown_ns == 1000 * 10**9
            top_speed = vehicle.limits.cruise_speed + vehicle.limits.max_speed_change
            assert 0.5 * 10 * start[3] < flown <= 10 * top_speed + 1e-6, flown        # not 1000 s of it
        finally:
            vehicle.destroy_node()


# -- 6. floods -----------------------------------------------------------------------------------
def flood_of_states(count, sender=2):
    """``count`` distinct serialized states of UAV ``sender`` (no two alike: none is a repeat a
    node could skip), stamped far ahead, so that each one read is refused by its stamp."""
    msg = convert.state_to_odometry([10.0, 20.0, 0.3, 20.0, 0.0], 0, sender)
    out = []
    for k in range(count):
        msg.header.stamp.sec, msg.header.stamp.nanosec = 2_000_000_000, k
        out.append(serialize_message(msg))
    return out


@pytest.mark.parametrize("mode, read", [("realtime", 1000), ("lockstep", 1500)])
def test_a_flooded_topic_is_read_up_to_its_limit_per_second_in_real_time_and_in_full_in_lockstep(mode, read):
    """Real time: 1500 distinct states of UAV 2 within one second of the node clock: the first 1000
    are read (each refused by its stamp), the other 500 dropped unread as a flood; the next second
    admits 1000 again. Lockstep reads every one (its graph must lose no message)."""
    from uav_tracking.ros.common import DEFAULT_MAX_MESSAGES_PER_SECOND
    from uav_tracking.ros.uav_node import UavNode

    assert DEFAULT_MAX_MESSAGES_PER_SECOND == 1000.0
    with ros_context(DOMAIN + 8) as (context, _, _nodes):
        uav = UavNode(context=context, cli_args=node_args(PAPER, "-r", "__ns:=/uav1", "-p", f"mode:={mode}"))
        try:
            now = [5 * 10**9]
            uav.flood.clock_ns = lambda: now[0]
            [subscription] = [s for s in uav.subscriptions if s.topic_name == "/uav2/state"]
            for raw in flood_of_states(1500):
                subscription.callback(raw)
            flood = sum(n for reason, n in uav.drops.by_reason.items() if "(a flood): dropped unread" in reason)
            assert uav.drops.total == 1500 and flood == 1500 - read, uav.drops.by_reason
            if mode == "realtime":
                now[0] += 10**9                       # a second later: as many again
                for raw in flood_of_states(1001)[1:]:
                    subscription.callback(raw)
                assert uav.drops.total == 2500 and sum(n for reason, n in uav.drops.by_reason.items()
                                                       if "(a flood)" in reason) == 500
                assert uav.get_parameter("max_messages_per_second").value == 1000.0
        finally:
            uav.destroy_node()


def test_max_messages_per_second_zero_reads_every_message_in_real_time():
    from uav_tracking.ros.uav_node import UavNode

    with ros_context(DOMAIN + 8) as (context, _, _nodes):
        uav = UavNode(context=context, cli_args=node_args(PAPER, "-r", "__ns:=/uav1", "-p", "mode:=realtime",
                                                          "-p", "max_messages_per_second:=0.0"))
        try:
            [subscription] = [s for s in uav.subscriptions if s.topic_name == "/uav2/state"]
            for raw in flood_of_states(1200):
                subscription.callback(raw)
            assert uav.drops.total == 1200 and not any("(a flood)" in reason for reason in uav.drops.by_reason)
        finally:
            uav.destroy_node()


def test_the_recorder_keeps_a_flooded_topic_up_to_its_limit_per_second_of_the_recording_clock(tmp_path):
    """Real time: the orchestrator records what a topic carries up to the limit per second of its
    recording clock (a flood at 20 000 a second also stopped its /clock timer); the rest is counted."""
    from uav_tracking.ros.orchestrator import OrchestratorNode

    with ros_context(DOMAIN + 8) as (context, _, _nodes):
        orchestrator = OrchestratorNode(context=context, cli_args=node_args(
            PAPER, "-p", f"bag_path:={tmp_path / 'bag'}", "-p", "progress:=false", "-p", "mode:=realtime"))
        try:
            orchestrator.flood.clock_ns = lambda: 7 * 10**9
            [subscription] = [s for s in orchestrator.subscriptions if s.topic_name == "/uav2/state"]
            recorded = orchestrator.recorder.count
            for raw in flood_of_states(1300):
                subscription.callback(raw)
            assert orchestrator.recorder.count == recorded + 1000
            assert orchestrator.drops.total == 300 and "(a flood)" in reasons(orchestrator)
        finally:
            orchestrator.recorder.close()
            orchestrator.destroy_node()


def test_an_estimate_only_replay_and_every_real_time_subscriber_are_guarded_as_documented(tmp_path):
    """estimate_only (a replay, at any pace) reads every message; in real time vehicle_sim's
    commands and the radar's odometry are guarded like uav_node's topics, the orchestrator counts
    in its recording clock, and a limit below one a second still lets one message through."""
    from uav_tracking.ros.orchestrator import OrchestratorNode
    from uav_tracking.ros.radar_node import RadarNode
    from uav_tracking.ros.uav_node import UavNode
    from uav_tracking.ros.vehicle_sim import VehicleSimNode

    with ros_context(DOMAIN + 8) as (context, _, _nodes):
        replay = UavNode(context=context, cli_args=node_args(PAPER, "-r", "__ns:=/uav1", "-p", "mode:=estimate_only"))
        slow = UavNode(context=context, cli_args=node_args(PAPER, "-r", "__ns:=/uav1", "-r", "__node:=slow",
                                                           "-p", "mode:=realtime", "-p", "max_messages_per_second:=0.5"))
        vehicle = VehicleSimNode(context=context, cli_args=node_args(PAPER, "-r", "__ns:=/uav1", "-p", "mode:=realtime"))
        radar = RadarNode(context=context, cli_args=node_args(PAPER, "-p", "mode:=realtime"))
        orchestrator = OrchestratorNode(context=context, cli_args=node_args(
            PAPER, "-p", f"bag_path:={tmp_path / 'bag'}", "-p", "progress:=false", "-p", "mode:=realtime"))
        try:
            assert replay.flood.limit == 0.0 and vehicle.flood.limit == radar.flood.limit == 1000.0
            assert orchestrator.flood.clock_ns == orchestrator.recording_now_ns
            now = [3 * 10**9]
            for node in (slow, vehicle, radar):
                node.flood.clock_ns = lambda: now[0]
            [state] = [s for s in slow.subscriptions if s.topic_name == "/uav2/state"]
            for raw in flood_of_states(3):
                state.callback(raw)
            assert sum(n for r, n in slow.drops.by_reason.items() if "(a flood)" in r) == 2     # one passed
            now[0] += 2 * 10**9                                                                 # 2 s: one more
            state.callback(flood_of_states(4)[3])
            assert sum(n for r, n in slow.drops.by_reason.items() if "(a flood)" in r) == 2
            command = serialize_message(convert.command_msg([20.0, 0.0], 0, 1))
            [cmd_vel] = [s for s in vehicle.subscriptions if s.topic_name == "/uav1/cmd_vel"]
            odom = serialize_message(convert.vehicle_odometry_msg(np.zeros(5), np.zeros(2), 0, 1))
            [radar_odom] = [s for s in radar.subscriptions if s.topic_name == "/uav1/odom"]
            for subscription, node, raw in ((cmd_vel, vehicle, command), (radar_odom, radar, odom)):
                for _ in range(1005):
                    subscription.callback(raw)
                assert sum(n for r, n in node.drops.by_reason.items() if "(a flood)" in r) == 5, node.drops.by_reason
        finally:
            orchestrator.recorder.close()
            for node in (replay, slow, vehicle, radar, orchestrator):
                node.destroy_node()
