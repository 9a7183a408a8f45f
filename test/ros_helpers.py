"""Launch-free helpers for the ROS tests: a private Context, in-process nodes, waits with deadlines."""
from __future__ import annotations

import contextlib
import time

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
import yaml


def short_scenario(source, path, **changes):
    """A copy of a scenario file with some ros__parameters changed."""
    document = yaml.safe_load(open(source))
    document["/**"]["ros__parameters"].update(changes)
    with open(path, "w") as handle:
        yaml.safe_dump(document, handle)
    return path


def node_args(scenario_file, *extra):
    return ["--ros-args", "--params-file", str(scenario_file), *extra]


@contextlib.contextmanager
def ros_context(domain_id: int):
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    executor = SingleThreadedExecutor(context=context)
    nodes = []
    try:
        yield context, executor, nodes
    finally:
        for node in nodes:
            closer = getattr(node, "close", None)
            if closer is not None:
                closer()
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.shutdown(context=context)


def add(executor, nodes, node):
    executor.add_node(node)
    nodes.append(node)
    return node


def spin_until(executor, condition, timeout: float, what: str):
    """Spin until ``condition()`` holds; fail with ``what`` after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        executor.spin_once(timeout_sec=0.05)


def run_lockstep_mission(scenario_file, bag, domain_id: int, uav_ids=(1, 2), timeout=120.0, orchestrator_args=()):
    """Record a lockstep mission with every node in this process; returns the orchestrator
    (``orchestrator_args``: more of its ROS arguments, e.g. ``-p bag_compression:=none``)."""
    from uav_tracking.ros.orchestrator import OrchestratorNode
    from uav_tracking.ros.radar_node import RadarNode
    from uav_tracking.ros.target_sim import TargetSimNode
    from uav_tracking.ros.uav_node import UavNode
    from uav_tracking.ros.vehicle_sim import VehicleSimNode

    with ros_context(domain_id) as (context, executor, nodes):
        add(executor, nodes, TargetSimNode(context=context, cli_args=node_args(scenario_file)))
        add(executor, nodes, RadarNode(context=context, cli_args=node_args(scenario_file)))
        for uav_id in uav_ids:
            add(executor, nodes, VehicleSimNode(context=context, cli_args=node_args(scenario_file, "-r", f"__ns:=/uav{uav_id}")))
            add(executor, nodes, UavNode(context=context, cli_args=node_args(scenario_file, "-r", f"__ns:=/uav{uav_id}")))
        orchestrator = add(executor, nodes, OrchestratorNode(context=context, cli_args=node_args(
            scenario_file, "-p", f"bag_path:={bag}", "-p", "progress:=false", *orchestrator_args)))
        spin_until(executor, lambda: orchestrator.finished, timeout, "the lockstep mission to finish")
    return orchestrator


def recorded_mission(scenario_file, bag, domain_id: int, timeout=120.0):
    """:func:`run_lockstep_mission` for a module's fixture: the mission ended well (exit 0, no
    barrier timeout); returns the orchestrator."""
    orchestrator = run_lockstep_mission(scenario_file, bag, domain_id, timeout=timeout)
    assert orchestrator.exit_code == 0
    assert not any(orchestrator.barrier.timeouts.values())
    return orchestrator
