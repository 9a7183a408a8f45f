"""UAV nodes on separate hosts: each in its own network namespace, joined by veth links and a
bridge, Fast DDS restricted to UDP (shared memory would bypass the network). The mission must give
the trajectories of the single-host in-process simulation. Needs root (it makes and removes the
namespaces itself)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import uuid

import numpy as np
import pytest

from uav_tracking.ros.bag import read_mission
from uav_tracking.ros.system import Graph, mission_nodes, resolved_scenario_file
from uav_tracking.sim.engine import simulate
from uav_tracking.sim.scenario import load_scenario

from conftest import CONFIG

SUFFIX = uuid.uuid4().hex[:4]
HOSTS = {"ground": "10.231.7.1", "uav1": "10.231.7.11", "uav2": "10.231.7.12"}
BRIDGE = f"uavbr{SUFFIX}"


def ip(*args, namespace=None, check=True):
    command = (["ip", "netns", "exec", namespace] if namespace else []) + ["ip", *args]
    return subprocess.run(command, capture_output=True, text=True, check=check)


def can_make_namespaces() -> str | None:
    if os.geteuid() != 0:
        return "needs root to create network namespaces"
    if shutil.which("ip") is None:
        return "needs iproute2's ip command"
    probe = f"uavprobe{SUFFIX}"
    result = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if result.returncode != 0:
        return f"ip netns add is not allowed here: {result.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


REASON = can_make_namespaces()


@pytest.fixture
def hosts():
    ip("link", "add", BRIDGE, "type", "bridge")
    ip("link", "set", BRIDGE, "up")
    made = []
    try:
        for index, (name, address) in enumerate(HOSTS.items()):
            namespace = f"uavt{SUFFIX}{name}"
            ip("netns", "add", namespace)
            made.append(namespace)
            outside, inside = f"vu{SUFFIX}{index}", f"vi{SUFFIX}{index}"
            ip("link", "add", outside, "type", "veth", "peer", "name", inside)
            ip("link", "set", outside, "master", BRIDGE)
            ip("link", "set", outside, "up")
            ip("link", "set", inside, "netns", namespace)
            ip("addr", "add", f"{address}/24", "dev", inside, namespace=namespace)
            ip("link", "set", inside, "up", "multicast", "on", namespace=namespace)
            ip("link", "set", "lo", "up", namespace=namespace)
            ip("route", "add", "224.0.0.0/4", "dev", inside, namespace=namespace)
        yield {name: f"uavt{SUFFIX}{name}" for name in HOSTS}
    finally:
        for namespace in made:
            subprocess.run(["ip", "netns", "del", namespace], capture_output=True)
        subprocess.run(["ip", "link", "del", BRIDGE], capture_output=True)


def run_across_hosts(graph, nodes, hosts, timeout):
    """Start each node in its host's namespace (each UAV's uav_node and vehicle_sim on its own
    host, the ground nodes on the ground host) and wait for the orchestrator to end the mission."""
    placement = {"uav1": hosts["uav1"], "vehicle1": hosts["uav1"], "uav2": hosts["uav2"], "vehicle2": hosts["uav2"]}
    for name, (module, args) in nodes.items():
        namespace = placement.get(name, hosts["ground"])
        graph.start_command(name, ["ip", "netns", "exec", namespace, sys.executable, "-m", module, "--ros-args", *args])
    try:
        deadline = time.monotonic() + timeout
        while graph.processes["orchestrator"].poll() is None:
            assert time.monotonic() < deadline, graph.log_tail("orchestrator")
            failure = graph.failed_early()
            assert failure is None, f"{failure}: {graph.log_tail(failure[0])}"
            time.sleep(0.2)
        assert graph.processes["orchestrator"].returncode == 0, graph.log_tail("orchestrator")
    finally:
        graph.stop()


@pytest.mark.skipif(REASON is not None, reason=REASON or "")
def test_a_mission_across_three_hosts_equals_the_single_host_simulation(tmp_path, hosts):
    scenario_file = resolved_scenario_file(CONFIG / "paper_2uav.yaml", tmp_path / "s.yaml", seed=3, duration=20.0)
    env = dict(os.environ, ROS_DOMAIN_ID="52", ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET",
               FASTDDS_BUILTIN_TRANSPORTS="UDPv4", PYTHONUNBUFFERED="1")
    env.pop("ROS_LOCALHOST_ONLY", None)
    graph = Graph(tmp_path / "logs", env)
    nodes = mission_nodes(scenario_file, [1, 2], tmp_path / "bag", progress=False)
    run_across_hosts(graph, nodes, hosts, 180)
    _, record = read_mission(tmp_path / "bag")
    reference = simulate(load_scenario(scenario_file))
    assert record.states.shape == reference.states.shape == (40, 2, 5)
    np.testing.assert_allclose(record.states[:, :, :2], reference.states[:, :, :2], atol=1e-6, rtol=0)
    # The UAVs really were on other hosts: their namespaces hold only their own addresses.
    addresses = ip("-4", "-o", "addr", "show", namespace=hosts["uav1"]).stdout
    assert f"{HOSTS['uav1']}/24" in addresses and f"{HOSTS['ground']}/24" not in addresses


@pytest.mark.skipif(REASON is not None, reason=REASON or "")
def test_real_time_over_best_effort_links_losing_packets_across_hosts(tmp_path, hosts):
    """Real time on a free-running clock, the UAVs on separate hosts, best-effort radio links that
    lose 30% of the neighbours' messages (the link model's draws): the fault logic that exists
    (neighbour ages, newest-of-each) keeps both UAVs on their circle."""
    from uav_tracking.sim.metrics import compute_metrics
    from uav_tracking.sim.scenario import apply_settings, read_parameters

    import yaml

    parameters = apply_settings(read_parameters(CONFIG / "paper_2uav.yaml"), [
        "qos.inter_uav_reliability=best_effort", "faults.link_drop_probability=0.3", "duration=200.0", "seed=1"])
    scenario_file = tmp_path / "s.yaml"
    scenario_file.write_text(yaml.safe_dump({"/**": {"ros__parameters": parameters}}))
    env = dict(os.environ, ROS_DOMAIN_ID="53", ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET",
               FASTDDS_BUILTIN_TRANSPORTS="UDPv4", PYTHONUNBUFFERED="1")
    env.pop("ROS_LOCALHOST_ONLY", None)
    graph = Graph(tmp_path / "logs", env)
    nodes = mission_nodes(scenario_file, [1, 2], tmp_path / "bag", mode="realtime", progress=False, rate=5.0)
    run_across_hosts(graph, nodes, hosts, 240)
    scenario, record = read_mission(tmp_path / "bag")
    metrics = compute_metrics(record, scenario)
    for uav in metrics["uavs"]:
        assert uav["arrival_time_s"] is not None and uav["arrival_time_s"] <= 110.0
        assert uav["mean_distance_error_m"] <= 5.0
    log = (tmp_path / "logs" / "uav1.log").read_text()
    assert "best_effort" not in log                        # honoured (only lockstep overrides it)
