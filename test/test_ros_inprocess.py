"""The ROS nodes in one process on one SingleThreadedExecutor (own Context, own domain id)."""
from __future__ import annotations

import math

from mcap.reader import make_reader
import numpy as np
import pytest
from rclpy.node import Node
from rosbags.highlevel import AnyReader

from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from uav_tracking.core.wire import step_stamp_ns
from uav_tracking.ros import convert, qos
from uav_tracking.ros.bag import TYPESTORE, read_mission
from uav_tracking.ros.orchestrator import OrchestratorNode
from uav_tracking.ros.radar_node import RadarNode
from uav_tracking.ros.target_sim import TargetSimNode
from uav_tracking.ros.uav_node import UavNode
from uav_tracking.ros.vehicle_sim import VehicleSimNode
from uav_tracking.sim.engine import simulate
from uav_tracking.sim.scenario import load_scenario

from conftest import CONFIG
from ros_helpers import add, node_args, recorded_mission, ros_context, short_scenario, spin_until

DOMAIN = 41


@pytest.fixture(scope="module")
def lockstep_bag(tmp_path_factory):
    """A 15 s lockstep mission of the 2-UAV paper scenario, recorded in-process."""
    folder = tmp_path_factory.mktemp("inprocess")
    scenario_file = short_scenario(CONFIG / "paper_2uav.yaml", folder / "s.yaml", duration=15.0, seed=4)
    bag = folder / "bag"
    recorded_mission(scenario_file, bag, DOMAIN)
    return scenario_file, bag


def test_lockstep_ros_run_equals_the_in_process_simulation(lockstep_bag):
    scenario_file, bag = lockstep_bag
    _, from_bag = read_mission(bag)
    reference = simulate(load_scenario(scenario_file))
    assert from_bag.states.shape == reference.states.shape == (30, 2, 5)
    np.testing.assert_allclose(from_bag.states[:, :, :2], reference.states[:, :, :2], atol=1e-6, rtol=0)
    np.testing.assert_allclose(from_bag.commands, reference.commands, atol=1e-9, rtol=0)
    np.testing.assert_allclose(from_bag.estimates, reference.estimates, atol=1e-6, rtol=0)


def test_bag_reads_with_rosbags_and_mcap_with_standard_types_and_sim_time(lockstep_bag):
    _, bag = lockstep_bag
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        kinds = {c.topic: c.msgtype for c in reader.connections}
        assert kinds["/uav1/state"] == "nav_msgs/msg/Odometry"
        assert kinds["/uav2/control_sequence"] == "trajectory_msgs/msg/JointTrajectory"
        assert kinds["/uav1/markers"] == "visualization_msgs/msg/MarkerArray"
        assert kinds["/uav1/predicted_path"] == "nav_msgs/msg/Path"
        stamps = []
        for connection, log_time, raw in reader.messages(connections=[c for c in reader.connections
                                                                       if c.topic == "/uav1/state"]):
            msg = reader.deserialize(raw, connection.msgtype)
            stamps.append(convert.to_ns(msg.header.stamp))
            assert log_time == convert.to_ns(msg.header.stamp)       # log time is simulation time
        assert stamps == [step_stamp_ns(k, 0.5) for k in range(30)]
    mcap_file = next(bag.glob("*.mcap"))
    with open(mcap_file, "rb") as handle:
        reader = make_reader(handle)
        schemas = {schema.name for schema in reader.get_summary().schemas.values()}
        count = sum(1 for _ in reader.iter_messages(topics=["/target/truth"]))
    assert {"nav_msgs/msg/Odometry", "sensor_msgs/msg/JointState", "rosgraph_msgs/msg/Clock"} <= schemas
    assert count == 30
    assert "version: 9" in (bag / "metadata.yaml").read_text()


class Probe(Node):
    """Publishes hostile messages to a UAV node and records what it publishes back."""

    def __init__(self, context):
        super().__init__("probe", context=context)
        self.pub_measurement = self.create_publisher(JointState, "/uav1/measurement", qos.MISSION_DATA)
        self.pub_state = self.create_publisher(Odometry, "/uav2/state", qos.MISSION_DATA)
        self.pub_estimate = self.create_publisher(JointState, "/uav2/estimate/local", qos.MISSION_DATA)
        self.pub_sequence = self.create_publisher(JointTrajectory, "/uav2/control_sequence", qos.MISSION_DATA)
        self.pub_odom = self.create_publisher(Odometry, "/uav1/odom", qos.MISSION_DATA)
        self.pub_command = self.create_publisher(TwistStamped, "/uav1/cmd_vel", qos.MISSION_DATA)
        self.sequences = []

        self.create_subscription(JointTrajectory, "/uav1/control_sequence",
                                 lambda m: self.sequences.append(convert.msg_to_sequence(m)), qos.MISSION_DATA)


def test_hostile_messages_are_dropped_and_the_node_keeps_planning(tmp_path):
    scenario_file = short_scenario(CONFIG / "paper_2uav.yaml", tmp_path / "s.yaml")
    with ros_context(DOMAIN + 1) as (context, executor, nodes):
        vehicle = add(executor, nodes, VehicleSimNode(context=context, cli_args=node_args(
            scenario_file, "-r", "__ns:=/uav1", "-p", "mode:=realtime")))
        uav = add(executor, nodes, UavNode(context=context, cli_args=node_args(
            scenario_file, "-r", "__ns:=/uav1", "-p", "mode:=realtime")))
        probe = add(executor, nodes, Probe(context))
        publishers = [probe.pub_measurement, probe.pub_state, probe.pub_estimate, probe.pub_sequence,
                      probe.pub_odom, probe.pub_command]
        spin_until(executor, lambda: uav.odom is not None, 20, "the vehicle's first odometry")
        spin_until(executor, lambda: all(p.get_subscription_count() > 0 for p in publishers), 20, "discovery")
        now = uav.get_clock().now().nanoseconds
        good = convert.measurement_to_msg([2000.0, 0.2], now, 1)
        probe.pub_measurement.publish(good)
        spin_until(executor, lambda: uav.agent.local_estimate is not None, 20, "the first estimate")
        bad_names = convert.measurement_to_msg([2000.0, 0.2], now + 1, 1)
        bad_names.name = ["bearing", "range"]
        probe.pub_measurement.publish(bad_names)
        stale = convert.measurement_to_msg([2000.0, 0.2], now - 10_000_000_000, 1)
        probe.pub_measurement.publish(stale)
        impostor = convert.state_to_odometry([0.0, 0.0, 0.0, 20.0, 0.0], now, 7)
        probe.pub_state.publish(impostor)
        nan_state = convert.state_to_odometry([np.nan, 0.0, 0.0, 20.0, 0.0], now, 2)
        probe.pub_state.publish(nan_state)
        bad_quaternion = convert.state_to_odometry([0.0, 0.0, 0.0, 20.0, 0.0], now, 2)
        bad_quaternion.pose.pose.orientation.w = 3.0
        probe.pub_state.publish(bad_quaternion)
        bad_cov = JointState(name=["x", "vx", "y", "vy"], position=[0.0] * 4, effort=(-np.eye(4)).ravel().tolist())
        bad_cov.header.stamp = convert.to_time(now)
        probe.pub_estimate.publish(bad_cov)
        short = JointState(name=["x", "vx", "y", "vy"], position=[0.0] * 3, effort=[1.0] * 16)
        probe.pub_estimate.publish(short)
        inf_sequence = convert.sequence_to_msg(np.full((9, 2), np.inf), 0, now, 500_000_000, 2)
        probe.pub_sequence.publish(inf_sequence)
        # The vehicle interface: odometry and commands that no vehicle or autopilot could mean.
        nan_odom = convert.vehicle_odometry_msg([np.nan, 0.0, 0.0, 20.0, 0.0], (0.0, 0.0), now, 1)
        probe.pub_odom.publish(nan_odom)
        foreign_odom = convert.vehicle_odometry_msg([0.0, 0.0, 0.0, 20.0, 0.0], (0.0, 0.0), now, 3)
        probe.pub_odom.publish(foreign_odom)
        too_fast = convert.command_msg([99.0, 0.0], now, 1)
        probe.pub_command.publish(too_fast)
        nan_command = convert.command_msg([np.nan, 0.0], now, 1)
        probe.pub_command.publish(nan_command)
        sideways = convert.command_msg([20.0, 0.0], now, 1)
        sideways.twist.linear.y = 3.0
        probe.pub_command.publish(sideways)
        spin_until(executor, lambda: vehicle.drops.total >= 3, 20, "three dropped commands")
        assert {"outside eqs. (2)-(3)", "non-finite", "only linear.x"} <= {
            word for reason in vehicle.drops.by_reason for word in
            ("outside eqs. (2)-(3)", "non-finite", "only linear.x") if word in reason}, vehicle.drops.by_reason
        try:
            spin_until(executor, lambda: uav.drops.total >= 10, 20, "ten dropped messages")
        except AssertionError:
            raise AssertionError(uav.drops.by_reason) from None
        reasons = " ".join(uav.drops.by_reason)
        for reason in ("non-finite", "unit yaw quaternion", "positive definite", "wrong number",
                       "older than", "unknown UAV id", "range, bearing", "odometry frames"):
            assert reason in reasons, (reason, uav.drops.by_reason)
        spin_until(executor, lambda: len(probe.sequences) >= 3, 20, "three planned steps after the bad input")
        limits = uav.agent.profile.limits
        for _, sequence, *_ in probe.sequences:
            assert np.all(np.isfinite(sequence)) and limits.within(sequence)
        assert uav.agent.local_estimate is not None and np.all(np.isfinite(uav.agent.local_estimate.mean))
        assert not math.isnan(uav.odom[1][0])
        assert limits.within(uav.command) and limits.within(vehicle.newest[1])   # what is commanded and flown
        assert all(np.isfinite(vehicle.vehicle.state)) and vehicle.drops.total >= 3


def test_a_uav_missing_at_the_barrier_is_logged_and_skipped(tmp_path):
    scenario_file = short_scenario(CONFIG / "paper_2uav.yaml", tmp_path / "s.yaml", duration=6.0)
    bag = tmp_path / "bag"
    with ros_context(DOMAIN + 2) as (context, executor, nodes):
        args = lambda *extra: node_args(scenario_file, *extra)  # noqa: E731
        add(executor, nodes, TargetSimNode(context=context, cli_args=args()))
        add(executor, nodes, RadarNode(context=context, cli_args=args()))
        for uav_id in (1, 2):
            add(executor, nodes, VehicleSimNode(context=context, cli_args=args(
                "-r", f"__ns:=/uav{uav_id}", "-p", "barrier_timeout:=0.3")))
        uav1 = add(executor, nodes, UavNode(context=context, cli_args=args(
            "-r", "__ns:=/uav1", "-p", "barrier_timeout:=0.3")))
        uav2 = add(executor, nodes, UavNode(context=context, cli_args=args("-r", "__ns:=/uav2")))
        orchestrator = add(executor, nodes, OrchestratorNode(context=context, cli_args=args(
            "-p", f"bag_path:={bag}", "-p", "progress:=false", "-p", "barrier_timeout:=0.5")))
        spin_until(executor, lambda: orchestrator.step >= 3, 60, "three steps")
        executor.remove_node(uav2)           # UAV 2 stops answering
        nodes.remove(uav2)
        uav2.destroy_node()
        spin_until(executor, lambda: orchestrator.finished, 60, "the mission to go on and finish")
        # Two timeouts in a row, then the barrier stops waiting for the silent UAV. UAV 2's last
        # control sequence (step 2, used by UAV 1 at step 3) does not make UAV 1 wait a third time.
        assert orchestrator.barrier.timeouts == {1: 0, 2: 2}                # barrier timeouts
        assert orchestrator.barrier.silent[2] >= 2
        assert uav1.inbox.barrier_waits == {2: 2}
        assert orchestrator.barrier.undelivered == {1: 0, 2: 12 - 3}       # steps 3..11 without its sequence
        assert uav1.planned_steps == 12             # UAV 1 planned every step without its neighbour
        spin_until(executor, lambda: uav1.finished, 10, "UAV 1 to hear the end of the mission")
