"""Replay: a bag's messages on a /clock taken from the bag, closed loop and open loop."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from rclpy.node import Node
from sensor_msgs.msg import JointState

from uav_tracking.ros import convert, qos
from uav_tracking.ros.bag import TYPESTORE, read_mission
from uav_tracking.ros.orchestrator import OrchestratorNode
from uav_tracking.ros.radar_node import RadarNode
from uav_tracking.ros.replay import ReplayNode, bag_messages
from uav_tracking.ros.uav_node import UavNode
from uav_tracking.ros.vehicle_sim import VehicleSimNode
from uav_tracking.sim.scenario import load_scenario

from conftest import CONFIG, ROOT
from ros_helpers import add, node_args, recorded_mission, ros_context, short_scenario, spin_until

DOMAIN = 43


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A 20 s lockstep mission (the bag to replay)."""
    folder = tmp_path_factory.mktemp("replay")
    scenario_file = short_scenario(CONFIG / "paper_2uav.yaml", folder / "s.yaml", duration=20.0, seed=3)
    bag = folder / "recorded"
    recorded_mission(scenario_file, bag, DOMAIN)
    return folder, scenario_file, bag


def test_closed_loop_recorded_truth_drives_a_new_mission(recorded):
    folder, scenario_file, bag = recorded
    new_bag = folder / "closed_loop"
    with ros_context(DOMAIN + 10) as (context, executor, nodes):
        realtime = lambda *extra: node_args(scenario_file, "-p", "mode:=realtime",  # noqa: E731
                                            "-p", "use_sim_time:=true", *extra)
        add(executor, nodes, RadarNode(context=context, cli_args=realtime()))
        for uav_id in (1, 2):
            add(executor, nodes, VehicleSimNode(context=context, cli_args=realtime("-r", f"__ns:=/uav{uav_id}")))
            add(executor, nodes, UavNode(context=context, cli_args=realtime("-r", f"__ns:=/uav{uav_id}")))
        recorder = add(executor, nodes, OrchestratorNode(context=context, cli_args=realtime(   # on the replayed clock
            "-p", f"bag_path:={new_bag}", "-p", "progress:=false", "-p", "clock_rate:=0.0")))
        replay = add(executor, nodes, ReplayNode(bag, rate=5.0, topic_names=["/target/truth"],
                                                 wait_for_subscribers=60.0, context=context))
        spin_until(executor, lambda: replay.finished, 60, "the replay")
        spin_until(executor, lambda: recorder.recorder.count > 100, 10, "the new recording")
        # The replayed clock has stopped: the recorder ends the recording by itself.
        spin_until(executor, lambda: recorder.finished, 30, "the recorder to stop at the replay's end")
    def by_stamp(messages):
        return {convert.to_ns(TYPESTORE.deserialize_cdr(m, "nav_msgs/msg/Odometry").header.stamp): m
                for _, name, _, m in messages if name == "/target/truth"}

    recorded_truth = by_stamp(bag_messages(bag, {"/target/truth"}))
    new = bag_messages(new_bag)
    new_truth = by_stamp(new)
    assert set(new_truth) <= set(recorded_truth) and len(new_truth) > 20
    assert all(new_truth[t] == recorded_truth[t] for t in new_truth)     # the same bytes
    measurements = [m for _, name, _, m in new if name == "/uav1/measurement"]
    states = [TYPESTORE.deserialize_cdr(m, "nav_msgs/msg/Odometry") for _, name, _, m in new if name == "/uav1/state"]
    assert len(measurements) > 20 and len(states) > 20                  # sensed afresh, flown anew
    x = [s.pose.pose.position.x for s in states]
    assert x[-1] > x[0] + 100.0                                          # flying toward the target


class EstimateCollector(Node):
    def __init__(self, context, model):
        super().__init__("estimate_collector", context=context)
        self.model = model
        self.estimates = {}
        self.create_subscription(JointState, "/uav1/estimate/local",
                                 lambda msg: self.estimates.__setitem__(convert.to_ns(msg.header.stamp),
                                                                        convert.msg_to_estimate(msg, model)),
                                 qos.MISSION_DATA)


def run_open_loop(recorded, domain, *overrides):
    folder, scenario_file, bag = recorded
    scenario = load_scenario(scenario_file)
    with ros_context(domain) as (context, executor, nodes):
        add(executor, nodes, UavNode(context=context, cli_args=node_args(
            scenario_file, "-r", "__ns:=/uav1", "-p", "mode:=estimate_only", "-p", "use_sim_time:=true",
            *overrides)))
        collector = add(executor, nodes, EstimateCollector(context, scenario.agent.estimator.model))
        spin_until(executor, lambda: collector.count_publishers("/uav1/estimate/local") > 0, 20, "discovery")
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
        replay = subprocess.Popen([sys.executable, "-m", "uav_tracking.cli", "replay", str(bag), "--rate", "20",
                                   "--topics", "/uav1/odom", "/uav1/measurement", "--wait", "60"], cwd=ROOT, env=env,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        spin_until(executor, lambda: replay.poll() is not None, 120, "the replay command")
        spin_until(executor, lambda: len(collector.estimates) >= 40, 10, "40 estimates")
        out, err = replay.communicate()
        assert replay.returncode == 0, err
        assert "replayed" in out
    return collector.estimates


def test_open_loop_recorded_measurements_drive_the_estimator(recorded):
    _, scenario_file, bag = recorded
    model = load_scenario(scenario_file).agent.estimator.model
    original = {t: TYPESTORE.deserialize_cdr(m, "sensor_msgs/msg/JointState")
                for t, _, _, m in bag_messages(bag, {"/uav1/estimate/local"})}
    same = run_open_loop(recorded, DOMAIN + 20)
    # Same settings, same measurements: the estimator reproduces the recorded estimates exactly.
    assert set(same) == set(original)
    for stamp, estimate in same.items():
        np.testing.assert_array_equal(estimate.mean, np.asarray(original[stamp].position))
    # Other settings on the same data: other estimates, still tracking the truth.
    other = run_open_loop(recorded, DOMAIN + 21, "-p", "estimator.noise_density:=2.0")
    _, record = read_mission(bag)
    truth = {int(round(t * 1e9)): p for t, p in zip(record.times, record.target)}
    errors = [np.linalg.norm(other[s].position(model) - truth[s]) for s in sorted(other)[10:]]
    assert max(abs(other[s].mean[0] - same[s].mean[0]) for s in other) > 1e-3
    assert np.mean(errors) < 60.0


class Listener(Node):
    """Counts the messages on some topics."""

    def __init__(self, context, names):
        from nav_msgs.msg import Odometry
        from rosgraph_msgs.msg import Clock

        super().__init__("listener", context=context)
        self.counts = {name: 0 for name in names}
        for name in names:
            kind, profile = (Clock, qos.CLOCK) if "clock" in name else (Odometry, qos.MISSION_DATA)
            self.create_subscription(kind, name, lambda _msg, name=name: self.counts.__setitem__(
                name, self.counts[name] + 1), profile)


def test_replay_passes_its_ros_args_to_rclpy_like_a_node(recorded):
    _, _, bag = recorded
    domain = DOMAIN + 30
    names = ["/clock", "/replay_clock", "/target/truth", "/recorded/truth"]
    with ros_context(domain) as (context, executor, nodes):
        listener = add(executor, nodes, Listener(context, names))
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
        replay = subprocess.Popen([sys.executable, "-m", "uav_tracking.cli", "replay", str(bag), "--rate", "10",
                                   "--topics", "/target/truth", "--wait", "60", "--ros-args",
                                   "-r", "/clock:=/replay_clock", "-r", "/target/truth:=/recorded/truth",
                                   "-p", "use_sim_time:=true"],
                                  cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        spin_until(executor, lambda: replay.poll() is not None, 120, "the replay command")
        out, err = replay.communicate()
        assert replay.returncode == 0, err
        spin_until(executor, lambda: listener.counts["/recorded/truth"] >= 40, 10,
                   f"the remapped truth (counts {listener.counts})")
    assert "replayed 40 messages" in out
    assert listener.counts["/replay_clock"] > 0                          # /clock remapped
    assert listener.counts["/clock"] == 0 and listener.counts["/target/truth"] == 0


@pytest.mark.parametrize("ros_args, fragment", [
    (["-p", "no_such_parameter:=1"], "no_such_parameter: unknown key"),
    (["-r", "not a remapping"], "replay --ros-args"),
    (["-p", "use_sim_time:=not_a_bool"], "use_sim_time"),
])
def test_replay_refuses_bad_ros_args_with_one_line(recorded, ros_args, fragment):
    _, _, bag = recorded
    done = subprocess.run([sys.executable, "-m", "uav_tracking.cli", "replay", str(bag), "--wait", "0",
                           "--ros-args", *ros_args], cwd=ROOT, capture_output=True, text=True, timeout=60,
                          env=dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN + 31)))
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1 and lines[0].startswith("uav-tracking: error: "), done.stderr
    assert fragment in lines[0], lines[0]
    assert "Traceback" not in done.stderr and "replayed" not in done.stdout


def _as_wall_time_bag(recorded_bag, out, mission_start):
    """``recorded_bag``'s scenario and truth in a new bag whose scenario holds ``mission_start``
    (as the orchestrator writes it on wall time)."""
    import yaml
    from std_msgs.msg import String
    from rclpy.serialization import serialize_message

    from uav_tracking.ros.bag import BagRecorder

    messages = bag_messages(recorded_bag, {"/mission/scenario", "/target/truth"})
    recorder = BagRecorder(out, {"/mission/scenario": "std_msgs/msg/String", "/target/truth": "nav_msgs/msg/Odometry"})
    for log_ns, topic, msgtype, raw in messages:
        if topic == "/mission/scenario":
            document = yaml.safe_load(TYPESTORE.deserialize_cdr(raw, msgtype).data)
            document["/**"]["ros__parameters"]["mission_start"] = mission_start
            raw = bytes(serialize_message(String(data=yaml.safe_dump(document))))
        recorder.write(topic, log_ns, raw)
    recorder.close()
    return out


def test_replay_of_a_wall_time_bag_says_its_mission_start_and_nodes_on_sim_time_take_it(recorded, tmp_path):
    """A wall-time bag's replayed /clock is the epoch: the nodes flying on it count the scenario's
    fault and schedule times from the bag's mission_start when given it (on sim time too), and
    replay says which; a bag on its own clock has none."""
    from uav_tracking.ros.replay import recorded_mission_start
    from uav_tracking.ros.target_sim import TargetSimNode

    folder, scenario_file, bag = recorded
    start = 1_797_329_000
    wall_bag = _as_wall_time_bag(bag, tmp_path / "wall", start)
    assert recorded_mission_start(wall_bag) == start
    assert recorded_mission_start(bag) == 0
    with ros_context(DOMAIN + 50) as (context, executor, nodes):
        on_replay = add(executor, nodes, TargetSimNode(context=context, cli_args=node_args(
            scenario_file, "-p", "mode:=realtime", "-p", "use_sim_time:=true", "-p", f"mission_start:={start}")))
        own_clock = add(executor, nodes, TargetSimNode(context=context, cli_args=node_args(
            scenario_file, "-p", "mode:=realtime", "-p", "use_sim_time:=true", "-r", "__node:=other")))
        lockstep = add(executor, nodes, TargetSimNode(context=context, cli_args=node_args(
            scenario_file, "-p", f"mission_start:={start}", "-r", "__node:=third")))
        assert on_replay.origin.start_ns == start * 10**9
        assert own_clock.origin.start_ns == 0 and lockstep.origin.start_ns == 0
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN + 51))
    done = subprocess.run([sys.executable, "-m", "uav_tracking.cli", "replay", str(wall_bag), "--rate", "1000",
                           "--wait", "0"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert f"-p mission_start:={start}" in done.stderr
    plain = subprocess.run([sys.executable, "-m", "uav_tracking.cli", "replay", str(bag), "--rate", "1000",
                            "--wait", "0", "--topics", "/target/truth"], cwd=ROOT, env=env,
                           capture_output=True, text=True, timeout=120)
    assert plain.returncode == 0, plain.stderr
    assert "mission_start" not in plain.stderr


def _on_the_epoch(recorded_bag, out, start_s):
    """``recorded_bag``'s scenario and truth as a wall-time recording started at ``start_s`` (epoch s)
    would hold them: stamps and log times shifted to the epoch, mission_start in the scenario."""
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message, serialize_message

    start_ns = start_s * 10**9
    _as_wall_time_bag(recorded_bag, out / "scenario_only", start_s)
    recorder_messages = bag_messages(out / "scenario_only")
    from uav_tracking.ros.bag import BagRecorder

    recorder = BagRecorder(out / "bag", {"/mission/scenario": "std_msgs/msg/String",
                                         "/target/truth": "nav_msgs/msg/Odometry"})
    for log_ns, topic, _, raw in recorder_messages:
        if topic == "/target/truth":
            msg = deserialize_message(raw, Odometry)
            msg.header.stamp = convert.to_time(convert.to_ns(msg.header.stamp) + start_ns)
            raw = bytes(serialize_message(msg))
        recorder.write(topic, log_ns + start_ns, raw)
    recorder.close()
    return out / "bag"


def test_a_closed_loop_replay_of_a_wall_time_bag_keeps_the_mission_time(recorded, tmp_path, capsys):
    """A wall-time bag replayed (its /clock the epoch), nodes and recorder given its mission_start:
    the scenario's outage happens at its mission time (before: never, its steps 1.8e8 long past)
    and the new bag analyses on the mission's time."""
    folder, scenario_file, bag = recorded
    start = 1_797_329_000
    wall_bag = _on_the_epoch(bag, tmp_path, start)
    faulty = short_scenario(scenario_file, tmp_path / "outage.yaml", duration=20.0, seed=3,
                            faults={"outage_start": 6.0, "outage_end": 12.0})
    new_bag = tmp_path / "closed_loop"
    with ros_context(DOMAIN + 60) as (context, executor, nodes):
        realtime = lambda *extra: node_args(faulty, "-p", "mode:=realtime", "-p", "use_sim_time:=true",  # noqa: E731
                                            "-p", f"mission_start:={start}", *extra)
        add(executor, nodes, RadarNode(context=context, cli_args=realtime()))
        uavs = []
        for uav_id in (1, 2):
            add(executor, nodes, VehicleSimNode(context=context, cli_args=realtime("-r", f"__ns:=/uav{uav_id}")))
            uavs.append(add(executor, nodes, UavNode(context=context, cli_args=realtime("-r", f"__ns:=/uav{uav_id}"))))
        recorder = add(executor, nodes, OrchestratorNode(context=context, cli_args=realtime(
            "-p", f"bag_path:={new_bag}", "-p", "progress:=false", "-p", "clock_rate:=0.0")))
        replay = add(executor, nodes, ReplayNode(wall_bag, rate=5.0, topic_names=["/target/truth"],
                                                 wait_for_subscribers=60.0, context=context))
        spin_until(executor, lambda: replay.finished, 60, "the replay")
        spin_until(executor, lambda: recorder.finished, 30, "the recorder to stop at the replay's end")
        assert all(uav.radio_losses > 0 for uav in uavs), [uav.radio_losses for uav in uavs]
    _, record = read_mission(new_bag)
    assert record.times[0] <= 1.0 and 30 <= len(record.times) <= 40, record.times     # on the mission time
    assert np.isfinite(record.states[-1]).all()
    if record.times[0] > 0.0:             # the nodes came up after t = 0: analyze says where the steps went
        from uav_tracking.cli import main

        assert main(["analyze", str(new_bag)]) == 0
        assert f"it begins at {record.times[0]:g} s: its UAVs started after" in capsys.readouterr().err
