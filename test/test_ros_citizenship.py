"""ROS citizenship: parameters that mean what they say, nodes known by role not by name,
/diagnostics with real levels."""
from __future__ import annotations

import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter

from uav_tracking.core.health import ERROR, OK, WARN, UavHealth
from uav_tracking.ros import qos
from uav_tracking.ros.bag import read_mission
from uav_tracking.ros.orchestrator import OrchestratorNode
from uav_tracking.ros.radar_node import RadarNode
from uav_tracking.ros.target_sim import TargetSimNode
from uav_tracking.ros.uav_node import UavNode
from uav_tracking.ros.vehicle_sim import VehicleSimNode
from uav_tracking.sim.engine import simulate
from uav_tracking.sim.scenario import load_scenario

from conftest import CONFIG
from ros_helpers import add, node_args, ros_context, short_scenario, spin_until

DOMAIN = 71


def call_set_parameters(executor, client_node, target: str, parameters):
    client = client_node.create_client(SetParameters, f"{target}/set_parameters")
    spin_until(executor, client.service_is_ready, 20, f"{target}/set_parameters")
    future = client.call_async(SetParameters.Request(parameters=[p.to_parameter_msg() for p in parameters]))
    spin_until(executor, future.done, 20, "the set_parameters answer")
    return future.result().results


@pytest.mark.parametrize("name,value", [
    ("planner.horizon", 3), ("uav_id", 2), ("time_step", -1.0), ("mode", "nonsense"),
    ("standoff_radius", 400.0),
])
def test_a_parameter_change_the_mission_cannot_take_is_refused_with_a_reason(tmp_path, name, value):
    scenario_file = short_scenario(CONFIG / "paper_2uav.yaml", tmp_path / "s.yaml")
    with ros_context(DOMAIN) as (context, executor, nodes):
        add(executor, nodes, UavNode(context=context, cli_args=node_args(scenario_file, "-r", "__ns:=/uav1")))
        client = add(executor, nodes, Node("client", context=context))
        result, = call_set_parameters(executor, client, "/uav1/uav_node", [Parameter(name, value=value)])
    assert result.successful is False
    assert result.reason                       # says why


def test_a_tunable_parameter_is_range_checked(tmp_path):
    scenario_file = short_scenario(CONFIG / "paper_2uav.yaml", tmp_path / "s.yaml")
    with ros_context(DOMAIN + 1) as (context, executor, nodes):
        uav = add(executor, nodes, UavNode(context=context, cli_args=node_args(scenario_file, "-r", "__ns:=/uav1")))
        client = add(executor, nodes, Node("client", context=context))
        bad, = call_set_parameters(executor, client, "/uav1/uav_node", [Parameter("barrier_timeout", value=-3.0)])
        good, = call_set_parameters(executor, client, "/uav1/uav_node", [Parameter("barrier_timeout", value=2.0)])
        descriptor = uav.describe_parameter("planner.horizon")
    assert not bad.successful and good.successful and uav.barrier_timeout == 2.0
    assert descriptor.read_only and descriptor.description
    assert descriptor.integer_range and descriptor.integer_range[0].from_value == 3


def test_each_node_declares_only_the_parameters_it_uses(tmp_path):
    scenario_file = short_scenario(CONFIG / "paper_2uav.yaml", tmp_path / "s.yaml")
    with ros_context(DOMAIN + 2) as (context, executor, nodes):
        radar = add(executor, nodes, RadarNode(context=context, cli_args=node_args(scenario_file)))
        target = add(executor, nodes, TargetSimNode(context=context, cli_args=node_args(scenario_file)))
        vehicle = add(executor, nodes, VehicleSimNode(context=context, cli_args=node_args(scenario_file, "-r",
                                                                                          "__ns:=/uav1")))
        for node in (radar, target, vehicle):
            assert not node.has_parameter("planner.horizon") and not node.has_parameter("lvfg.heading_gain")
        assert not radar.has_parameter("target.initial_velocity") and target.has_parameter("target.initial_velocity")
        assert vehicle.has_parameter("wind.velocity") and not radar.has_parameter("wind.velocity")


def test_renamed_nodes_complete_a_lockstep_mission_equal_to_simulate(tmp_path):
    scenario_file = short_scenario(CONFIG / "paper_2uav.yaml", tmp_path / "s.yaml", duration=10.0, seed=5)
    bag = tmp_path / "bag"
    with ros_context(DOMAIN + 3) as (context, executor, nodes):
        args = lambda *extra: node_args(scenario_file, *extra)  # noqa: E731
        add(executor, nodes, TargetSimNode(context=context, cli_args=args("-r", "__node:=truth_source")))
        add(executor, nodes, RadarNode(context=context, cli_args=args("-r", "__node:=sensors")))
        for uav_id in (1, 2):
            add(executor, nodes, VehicleSimNode(context=context, cli_args=args(
                "-r", f"__ns:=/uav{uav_id}", "-r", "__node:=autopilot")))
            add(executor, nodes, UavNode(context=context, cli_args=args(
                "-r", f"__ns:=/uav{uav_id}", "-r", "__node:=autonomy")))
        orchestrator = add(executor, nodes, OrchestratorNode(context=context, cli_args=args(
            "-p", f"bag_path:={bag}", "-p", "progress:=false")))
        spin_until(executor, lambda: orchestrator.finished, 120, "the mission")
    assert orchestrator.exit_code == 0 and not any(orchestrator.barrier.timeouts.values())
    _, record = read_mission(bag)
    expected = simulate(load_scenario(scenario_file))
    assert (record.states[:, :, :2] == expected.states[:, :, :2]).all()


class DiagnosticsListener(Node):
    def __init__(self, context):
        super().__init__("diagnostics_listener", context=context)
        self.levels: dict[str, list] = {}
        self.create_subscription(DiagnosticArray, "/diagnostics", self.on_diagnostics, qos.DIAGNOSTICS)

    def on_diagnostics(self, msg):
        for status in msg.status:
            level = status.level if isinstance(status.level, int) else int.from_bytes(status.level, "little")
            self.levels.setdefault(status.name, []).append((time.monotonic(), level, status.message))


def test_diagnostics_warn_when_a_neighbour_is_killed_and_clear_when_it_returns(tmp_path):
    scenario_file = short_scenario(CONFIG / "paper_2uav.yaml", tmp_path / "s.yaml", duration=600.0)
    realtime = lambda *extra: node_args(scenario_file, "-p", "mode:=realtime", *extra)  # noqa: E731
    with ros_context(DOMAIN + 4) as (context, executor, nodes):
        listener = add(executor, nodes, DiagnosticsListener(context))
        add(executor, nodes, TargetSimNode(context=context, cli_args=realtime()))
        add(executor, nodes, RadarNode(context=context, cli_args=realtime()))
        for uav_id in (1, 2):
            add(executor, nodes, VehicleSimNode(context=context, cli_args=realtime("-r", f"__ns:=/uav{uav_id}")))
        add(executor, nodes, UavNode(context=context, cli_args=realtime("-r", "__ns:=/uav1")))
        uav2 = add(executor, nodes, UavNode(context=context, cli_args=realtime("-r", "__ns:=/uav2")))
        name = "uav_tracking: uav1"

        def latest():
            return listener.levels.get(name, [(0, None, "")])[-1]

        spin_until(executor, lambda: latest()[1] == OK, 30, "uav1 OK (tracking, neighbour heard)")
        executor.remove_node(uav2)                 # UAV 2's node dies
        nodes.remove(uav2)
        uav2.destroy_node()
        spin_until(executor, lambda: latest()[1] == WARN and "left the team" in latest()[2], 30,
                   "uav1 WARN: neighbour 2 left the team")
        add(executor, nodes, UavNode(context=context, cli_args=realtime("-r", "__ns:=/uav2")))
        spin_until(executor, lambda: latest()[1] == OK, 30, "uav1 OK again")
    assert {"uav_tracking: uav2", "uav_tracking: vehicle1", "uav_tracking: radar",
            "uav_tracking: target"} <= set(listener.levels)


def test_health_levels_and_state_changes_apart_from_ros():
    health = UavHealth(1, [2, 3], neighbour_max_age=2.0, max_iterations=200)
    health.step(0.0, has_vehicle=True, has_estimate=False)
    assert health.report().level == ERROR                   # no target estimate
    for k in range(1, 8):
        health.heard(2, 0.5 * k)
        health.heard(3, 0.5 * k)
        health.step(0.5 * k, True, True, iterations=5, tracker_counts={"gated": 0, "misses": 0})
    assert health.report().level == OK
    assert any("tracked" in text for _, text in health.take_events())
    for k in range(8, 20):
        health.heard(2, 0.5 * k)                            # 3 falls silent
        health.step(0.5 * k, True, True, iterations=200, tracker_counts={"gated": 1, "misses": 0})
    report = health.report()
    assert report.level == WARN and "3 left the team" in report.message and "iteration cap" in report.message
    events = health.take_events()
    assert [text for _, text in events] == ["UAV 1: neighbour 3 has left the team"]   # once
    health.step(10.0, has_vehicle=False, has_estimate=True)
    assert health.report().level == ERROR and health.take_events()[0][0] == ERROR
