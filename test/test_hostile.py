"""Hostile input, property-based (1000 examples per property): message conversions and the agent
never let an exception escape, never produce a non-finite value, never a command off its limits;
and a live node keeps planning through a stream of random well-typed messages."""
from __future__ import annotations

import math

from hypothesis import HealthCheck, given, settings, strategies as st
import pytest
import numpy as np
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from uav_tracking.core.agent import NeighbourReport, UavAgent
from uav_tracking.ros import convert, qos
from uav_tracking.ros.uav_node import UavNode
from uav_tracking.ros.vehicle_sim import VehicleSimNode
from uav_tracking.sim.scenario import load_scenario

from conftest import CONFIG
from ros_helpers import add, node_args, ros_context, spin_until

SCENARIO = load_scenario(CONFIG / "paper_2uav.yaml")
MODEL = SCENARIO.agent.estimator.model
ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True, width=64)
WILD = st.one_of(ANY_FLOAT, st.floats(-1e6, 1e6), st.sampled_from([0.0, -0.0, 1e-300, 1e300, -1e300]))
MANY = settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
NAMES = st.lists(st.sampled_from(["x", "vx", "y", "vy", "range", "bearing", "speed", "turn_rate",
                                  "orbit_direction", "orbit_claim_time", "?"]), max_size=7)


def check_finite(*arrays):
    for array in arrays:
        assert np.all(np.isfinite(np.asarray(array, dtype=float)))


@MANY
@given(NAMES, st.lists(WILD, max_size=7), st.lists(WILD, max_size=4), st.integers(0, 2 ** 31 - 1),
       st.integers(0, 999_999_999))
def test_measurement_conversion(names, values, effort, sec, nanosec):
    msg = JointState(name=names, position=values, effort=effort)
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    try:
        stamp, detections, labels = convert.msg_to_measurement(msg)
    except convert.Malformed:
        return
    count = len(names) // 2          # a scan: [range, bearing] per detection, labels empty or one each
    assert detections.shape == (count, 2) and stamp == sec * 10 ** 9 + nanosec
    assert labels is None or (labels.shape == (count,) and labels.dtype == bool)


@MANY
@given(st.lists(WILD, min_size=6, max_size=6))
def test_state_conversion(values):
    msg = Odometry()
    (msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.orientation.z,
     msg.pose.pose.orientation.w, msg.twist.twist.linear.x, msg.twist.twist.angular.z) = values
    try:
        _, state = convert.odometry_to_state(msg)
    except convert.Malformed:
        return
    check_finite(state)


@MANY
@given(st.one_of(st.just(["x", "vx", "y", "vy"]), NAMES), st.lists(WILD, max_size=6), st.lists(WILD, max_size=20))
def test_estimate_conversion(names, mean, covariance):
    msg = JointState(name=names, position=mean, effort=covariance)
    msg.header.frame_id = convert.WORLD_FRAME
    try:
        estimate = convert.msg_to_estimate(msg, MODEL)
    except convert.Malformed:
        return
    if estimate is None:                 # "no estimate at this stamp"
        assert not (names or mean or covariance)
        return
    check_finite(estimate.mean, estimate.covariance)
    np.linalg.cholesky(estimate.covariance)


@MANY
@given(st.one_of(st.just(convert.SEQUENCE_JOINTS), NAMES), st.lists(st.lists(WILD, max_size=5), max_size=10))
def test_sequence_conversion(names, points):
    msg = JointTrajectory(joint_names=names, points=[JointTrajectoryPoint(positions=p) for p in points])
    try:
        _, sequence, direction, claim = convert.msg_to_sequence(msg)
    except convert.Malformed:
        return
    check_finite(sequence)
    assert direction in (-1, 0, 1)
    assert claim is None or (math.isfinite(claim) and claim >= 0.0)


@MANY
@given(st.integers(-2 ** 31, 2 ** 31 - 1), st.integers(0, 2 ** 32 - 1), st.binary(max_size=40))
def test_the_raw_header_stamp_is_the_deserialized_one_and_garbage_gives_none_or_an_int(sec, nanosec, garbage):
    """The raw reading follows the rule of every stamp (:func:`convert.to_ns`): None where that
    one is Malformed (nanosec >= 1e9)."""
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import serialize_message

    from uav_tracking.core.wire import header_stamp_ns

    try:
        expected = convert.to_ns(Time(sec=sec, nanosec=nanosec))
    except convert.Malformed:
        expected = None
    assert expected == (sec * 1_000_000_000 + nanosec if nanosec < 1_000_000_000 else None)
    for msg in (JointTrajectory(), DiagnosticArray()):
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        assert header_stamp_ns(serialize_message(msg)) == expected
    big_endian = bytes([0, 0, 0, 0]) + sec.to_bytes(4, "big", signed=True) + nanosec.to_bytes(4, "big")
    assert header_stamp_ns(big_endian) == expected
    out = header_stamp_ns(garbage)          # never raises
    assert out is None or isinstance(out, int)


def _matrix(values, size):
    values = (list(values) + [1.0] * size * size)[: size * size]
    return np.array(values).reshape(size, size)


@MANY
@given(st.lists(WILD, min_size=2, max_size=3), st.lists(WILD, min_size=5, max_size=5),
       st.lists(WILD, min_size=5, max_size=6), st.lists(WILD, min_size=4, max_size=4),
       st.lists(WILD, max_size=16), st.lists(WILD, max_size=18), st.integers(-3, 3),
       st.sampled_from(["mpc", "lvfg"]), st.floats(-5.0, 5.0))
def test_agent_never_raises_never_leaves_its_limits(measurement, own, neighbour, mean, cov, sequence,
                                                    direction, method, stamp_offset):
    from dataclasses import replace

    agent = UavAgent(SCENARIO.uavs[0].profile, SCENARIO.team, replace(SCENARIO.agent, method=method))
    own_state = np.nan_to_num(np.array(own, dtype=float), nan=0.0, posinf=1e3, neginf=-1e3)  # its own airframe
    agent.estimate(0.0, [2000.0, 0.2], own_state)
    agent.estimate(0.5, measurement, own_state)
    from uav_tracking.core.estimation import TargetEstimate

    report = NeighbourReport(2, neighbour, TargetEstimate(0.5 + stamp_offset, np.array(mean), _matrix(cov, 4)),
                             np.array((list(sequence) + [0.0] * 18)[:18]).reshape(9, 2), direction)
    decision = agent.decide(0.5, own_state, [report, NeighbourReport(9, neighbour)])
    check_finite(decision.sequence, decision.predicted_path)
    assert agent.profile.limits.within(decision.sequence)
    if decision.fused is not None:
        check_finite(decision.fused.mean, decision.fused.covariance)


class Fuzzer(Node):
    def __init__(self, context, seed):
        super().__init__("fuzzer", context=context)
        self.rng = np.random.default_rng(seed)
        self.publishers_ = [self.create_publisher(JointState, "/uav1/measurement", qos.MISSION_DATA),
                            self.create_publisher(Odometry, "/uav2/state", qos.MISSION_DATA),
                            self.create_publisher(JointState, "/uav2/estimate/local", qos.MISSION_DATA),
                            self.create_publisher(JointTrajectory, "/uav2/control_sequence", qos.MISSION_DATA),
                            self.create_publisher(Odometry, "/uav1/odom", qos.MISSION_DATA),
                            self.create_publisher(TwistStamped, "/uav1/cmd_vel", qos.MISSION_DATA)]
        self.sent = 0
        self.sequences = []
        self.create_subscription(JointTrajectory, "/uav1/control_sequence",
                                 lambda m: self.sequences.append(convert.msg_to_sequence(m)[1]), qos.MISSION_DATA)

    def value(self):
        return float(self.rng.choice([np.nan, np.inf, -np.inf, 0.0, self.rng.normal(0, 1e4), self.rng.normal()]))

    def stamp(self, msg, now):
        msg.header.stamp = convert.to_time(max(0, now + int(self.rng.integers(-5e9, 5e9))))

    def send(self, now):
        kind = int(self.rng.integers(6))
        if kind == 0:
            msg = JointState(name=list(self.rng.choice(["range", "bearing", "x"], size=int(self.rng.integers(0, 3)))),
                             position=[self.value() for _ in range(int(self.rng.integers(0, 4)))])
        elif kind == 1:
            msg = Odometry(child_frame_id=f"uav{int(self.rng.choice([2, 7]))}/base_link", header=Header(frame_id="map"))
            (msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.orientation.z,
             msg.pose.pose.orientation.w, msg.twist.twist.linear.x) = [self.value() for _ in range(5)]
        elif kind == 2:
            msg = JointState(header=Header(frame_id="map"), name=["x", "vx", "y", "vy"], position=[self.value() for _ in range(4)],
                             effort=[self.value() for _ in range(int(self.rng.choice([16, 9])))])
        elif kind == 3:
            msg = convert.sequence_to_msg(np.array([[self.value(), self.value()] for _ in range(9)]), 1, 0,
                                          500_000_000, int(self.rng.choice([2, 3])))
        elif kind == 4:          # the vehicle's odometry, as a broken bridge might send it
            msg = Odometry(child_frame_id=f"uav{int(self.rng.choice([1, 7]))}/base_link",
                           header=Header(frame_id=str(self.rng.choice(["map", "odom", ""]))))
            (msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.orientation.z,
             msg.pose.pose.orientation.w, msg.twist.twist.linear.x, msg.twist.twist.linear.y) = [
                self.value() for _ in range(6)]
        else:                    # a command no autopilot should fly
            msg = convert.command_msg([self.value() * 10, self.value()], 0, int(self.rng.choice([1, 4])))
            msg.twist.linear.z = float(self.rng.choice([0.0, self.value()]))
        self.stamp(msg, now)
        self.publishers_[kind].publish(msg)
        self.sent += 1


def real_time_uav1(context, executor, nodes, seed):
    """UAV 1's vehicle_sim and uav_node in real time and a Fuzzer that reaches both (discovered)."""
    vehicle, uav = (add(executor, nodes, kind(context=context, cli_args=node_args(
        CONFIG / "paper_2uav.yaml", "-r", "__ns:=/uav1", "-p", "mode:=realtime"))) for kind in (VehicleSimNode, UavNode))
    fuzzer = add(executor, nodes, Fuzzer(context, seed=seed))
    spin_until(executor, lambda: all(p.get_subscription_count() > 0 for p in fuzzer.publishers_), 20, "discovery")
    return vehicle, uav, fuzzer


def test_a_live_node_keeps_planning_through_random_messages(tmp_path):
    with ros_context(45) as (context, executor, nodes):
        vehicle, uav, fuzzer = real_time_uav1(context, executor, nodes, seed=11)
        for _ in range(400):
            fuzzer.send(uav.get_clock().now().nanoseconds)
            executor.spin_once(timeout_sec=0.0)
        spin_until(executor, lambda: uav.drops.total + uav.agent.rejected.measurements + uav.agent.rejected.reports > 100,
                   30, "the bad messages to be dropped")
        before = len(fuzzer.sequences)
        good = convert.measurement_to_msg([2000.0, 0.2], uav.get_clock().now().nanoseconds, 1)
        fuzzer.publishers_[0].publish(good)
        spin_until(executor, lambda: len(fuzzer.sequences) >= before + 3, 20, "three more planned steps")
    limits = uav.agent.profile.limits
    for sequence in fuzzer.sequences:
        assert np.all(np.isfinite(sequence)) and limits.within(sequence)
    assert uav.odom is not None and np.all(np.isfinite(uav.odom[1]))
    assert np.all(np.isfinite(vehicle.vehicle.state)) and vehicle.drops.total > 0
    assert limits.within(vehicle.newest[1])               # what it flies is always within eqs. (2)-(3)


def test_a_message_from_the_future_takes_over_nothing(tmp_path):
    """One well-formed odometry stamped 2**31 - 1 s made a real-time uav_node refuse every real one
    after it ("not after the newest") and plan from the hostile pose for ever; one command so stamped
    made the vehicle fly it for ever. Both are dropped now, counted with the reason, and the nodes go on."""
    from uav_tracking.core.wire import StampGuard

    with ros_context(46) as (context, executor, nodes):
        vehicle, uav, fuzzer = real_time_uav1(context, executor, nodes, seed=3)
        spin_until(executor, lambda: uav.odom is not None, 20, "the vehicle's odometry")
        future_ns = (2**31 - 1) * 1_000_000_000
        fuzzer.publishers_[4].publish(convert.vehicle_odometry_msg(np.array([5000.0, 5000.0, 0.0, 20.0, 0.0]),
                                                                   np.zeros(2), future_ns, 1))
        fuzzer.publishers_[5].publish(convert.command_msg(np.array([24.0, 0.5]), future_ns, 1))
        spin_until(executor, lambda: uav.drops.total >= 1 and vehicle.drops.total >= 1, 20, "the drops")
        stamp = uav.odom[0]
        spin_until(executor, lambda: uav.odom[0] > stamp, 20, "real odometry after the hostile one")
    assert uav.odom[0] < future_ns and abs(uav.odom[1][0]) < 4000.0
    assert vehicle.newest is None or vehicle.newest[0] < future_ns
    assert any("ahead of this node's clock" in reason for reason in uav.drops.by_reason)
    assert any("ahead of this node's clock" in reason for reason in vehicle.drops.by_reason)
    # Lockstep: nothing after the mission's last step (a /clock there hung target_sim and vehicle_sim).
    guard = StampGuard(True, 1000 * 10**9, 10**9)
    assert guard.refusal(1000 * 10**9, 0) is None and "last step" in guard.refusal(1000 * 10**9 + 1, 0)
    assert StampGuard(False, 10, 10**9).refusal(5 * 10**9, 0) is None        # no clock yet: nothing to compare


def test_drop_reasons_stay_bounded_whatever_the_senders_write():
    """Reasons quoting a sender's frame id, 1000 distinct ones of 10 kB: the counter kept them all
    (RSS 76 -> 192 MB) and the closing summary became one 200 MB line."""
    from uav_tracking.ros.common import DropCounter

    class Quiet:
        def get_logger(self):
            return self

        def warning(self, *args, **kwargs):
            pass

    drops = DropCounter(Quiet())
    for k in range(1000):
        drops.drop("uav2/state", f"unknown UAV id in frame {'x' * 10_000 + str(k)!r}")
    assert drops.total == 1000 == sum(drops.by_reason.values())
    assert len(drops.by_reason) <= DropCounter.MAX_REASONS + 1
    assert all(len(reason) <= DropCounter.MAX_REASON_CHARS for reason in drops.by_reason)


def test_a_flood_of_one_drop_reason_does_not_hide_the_others():
    """One throttle for every reason: during a flood of one, no other was ever logged."""
    from uav_tracking.ros.common import DropCounter

    class Lines:
        def __init__(self):
            self.lines = []

        def get_logger(self):
            return self

        def warning(self, text, **kwargs):
            self.lines.append(text)

    node = Lines()
    drops = DropCounter(node)
    for k in range(10_000):
        drops.drop("uav2/state", "frame 'odom'")
        if k == 5000:
            drops.drop("uav2/control_sequence", "expected 9 points, got 0")
    assert drops.total == 10_001
    assert len(node.lines) == 2, node.lines                 # each reason once in the period
    assert "uav2/control_sequence" in node.lines[1] and "(1 so, 5002 dropped in all)" in node.lines[1]


@pytest.mark.parametrize("field,value", [("position.x", 1e308), ("linear.y", 1e308), ("linear.x", -2000.0),
                                         ("angular.z", 100.0)])
def test_odometry_beyond_any_vehicle_is_dropped(field, value):
    """Finite but absurd: 1e308 m/s of drift made the wind estimate 1e308, then NaN for good."""
    msg = convert.vehicle_odometry_msg(np.array([10.0, 20.0, 0.3, 20.0, 0.0]), np.zeros(2), 5 * 10**9, 1)
    part, name = field.split(".")
    target = msg.pose.pose.position if part == "position" else getattr(msg.twist.twist, part)
    setattr(target, name, value)
    with pytest.raises(convert.Malformed, match="odometry: a "):
        convert.msg_to_vehicle_odometry(msg, 1)
    state = convert.state_to_odometry(np.array([10.0, 20.0, 0.3, 20.0, 0.0]), 5 * 10**9, 1)
    state.twist.twist.linear.x = 1e308
    with pytest.raises(convert.Malformed, match="UAV state: a speed"):
        convert.odometry_to_state(state)
