"""The real-time mode as a first-class run: the same nodes as lockstep on a free-running /clock,
its bags analysable, a killed node restarted mid-mission, teams in namespaces sharing a domain."""
from __future__ import annotations

import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest
import yaml
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

from uav_tracking.ros import convert, qos
from uav_tracking.ros.bag import TYPESTORE, read_bag
from uav_tracking.ros.system import Graph, mission_nodes, ros_environment

from conftest import CONFIG, ROOT
from ros_helpers import add, ros_context, short_scenario, spin_until

CLI = [sys.executable, "-m", "uav_tracking.cli"]
PAPER = str(CONFIG / "paper_2uav.yaml")


def run_cli(*args, **kwargs):
    return subprocess.run([*CLI, *args], capture_output=True, text=True, cwd=ROOT, **kwargs)


def metrics_of(path):
    data = json.loads(open(path).read())
    for uav in data["uavs"]:
        uav.pop("planner", None)
    return data


def without_timing(metrics):
    out = json.loads(json.dumps(metrics))
    out.pop("planner", None)
    return out


def test_real_time_system_run_is_analysable_and_close_to_lockstep(tmp_path):
    bag = tmp_path / "bag"
    done = run_cli("system", "--config", PAPER, "--seed", "1", "--duration", "300", "--mode", "realtime",
                   "--rate", "10", "--bag", str(bag), "--json", str(tmp_path / "rt.json"), timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    analyze = run_cli("analyze", str(bag), "--json", str(tmp_path / "analyze.json"), timeout=120)
    assert analyze.returncode == 0, analyze.stderr[-2000:]
    realtime = json.loads((tmp_path / "rt.json").read_text())
    assert without_timing(json.loads((tmp_path / "analyze.json").read_text())) == without_timing(realtime)
    lockstep = run_cli("simulate", "--config", PAPER, "--seed", "1", "--duration", "300",
                       "--json", str(tmp_path / "ls.json"), timeout=120)
    assert lockstep.returncode == 0
    lockstep = json.loads((tmp_path / "ls.json").read_text())
    for rt, ls in zip(realtime["uavs"], lockstep["uavs"]):
        assert rt["arrival_time_s"] is not None and rt["arrival_time_s"] <= 100.0
        assert rt["mean_distance_error_m"] <= 2.0 * ls["mean_distance_error_m"] + 0.5
    assert realtime["mean_phase_error_deg"] <= lockstep["mean_phase_error_deg"] + 5.0
    metadata = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert metadata["starting_time"]["nanoseconds_since_epoch"] == 0        # the mission's t = 0
    assert metadata["duration"]["nanoseconds"] == pytest.approx(300e9, abs=1e9)


def test_a_real_time_mission_off_the_step_grid_ends_at_its_last_step_and_logs_nothing_after(tmp_path):
    """5.2 s at Ts = 0.5 s is 10 steps: the clock stops at 5.0 s and so must the mission (it used to
    wait for 5.2 s forever); what came in before the clock started is logged at t = 0, not at a
    discovery time the clock later goes back below."""
    bag = tmp_path / "bag"
    done = run_cli("system", "--config", PAPER, "--duration", "5.2", "--mode", "realtime", "--rate", "10",
                   "--bag", str(bag), timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    times = [log_ns for _, _, log_ns, _ in read_bag(bag)]
    assert times and max(times) <= 5_000_000_000 and min(times) >= 0


def log_times(bag, topic):
    return [log_ns for _, _, log_ns, _ in read_bag(bag, {topic})]


def test_the_recorder_logs_when_it_receives_not_on_a_timer(tmp_path):
    """Real time: a message's log time is its receipt on the recording clock, never before its stamp."""
    bag = tmp_path / "bag"
    done = run_cli("system", "--config", PAPER, "--duration", "40", "--mode", "realtime", "--rate", "4",
                   "--bag", str(bag), timeout=180)
    assert done.returncode == 0, done.stderr[-3000:]
    late = []
    for topic, msgtype, log_ns, raw in read_bag(bag, {"/target/truth", "/uav1/odom", "/uav1/control_sequence"}):
        stamp = convert.to_ns(TYPESTORE.deserialize_cdr(raw, msgtype).header.stamp)
        late.append(log_ns - stamp)
    assert min(late) >= 0                                # nothing logged before it was stamped
    assert np.median(late) < 0.1e9                       # and promptly (rate 4: within 25 ms of wall time)


class Watcher(Node):
    """Listens to a mission's clock, UAV 2's odometry and state, and the truth."""

    def __init__(self, context, clock_topic="/clock"):
        super().__init__("watcher", context=context)
        self.now_ns = 0
        self.odom, self.states, self.truth = {}, [], {}
        self.create_subscription(ClockMsg, clock_topic, self.on_clock, qos.CLOCK)
        self.create_subscription(Odometry, "/uav2/odom", lambda m: self.odom.__setitem__(
            convert.to_ns(m.header.stamp), (m.pose.pose.position.x, m.pose.pose.position.y)), qos.MISSION_DATA)
        self.create_subscription(Odometry, "/uav2/state", lambda m: self.states.append(
            (convert.to_ns(m.header.stamp), m.pose.pose.position.x, m.pose.pose.position.y)), qos.MISSION_DATA)
        self.create_subscription(Odometry, "/target/truth", lambda m: self.truth.__setitem__(
            convert.to_ns(m.header.stamp), (m.pose.pose.position.x, m.pose.pose.position.y)), qos.MISSION_DATA)

    def on_clock(self, msg):
        self.now_ns = max(self.now_ns, convert.to_ns(msg.clock))


def nearest(table, stamp):
    return table[min(table, key=lambda t: abs(t - stamp))]


def test_a_killed_uav_node_restarted_mid_mission_resumes_from_its_vehicle(tmp_path):
    domain = 61
    scenario_file = short_scenario(CONFIG / "paper_2uav.yaml", tmp_path / "s.yaml", duration=480.0, seed=1)
    nodes_ = mission_nodes(scenario_file, [1, 2], tmp_path / "bag", mode="realtime", progress=False, rate=10.0)
    graph = Graph(tmp_path / "logs", ros_environment(domain))
    graph.start(nodes_)
    try:
        with ros_context(domain) as (context, executor, nodes):
            watcher = add(executor, nodes, Watcher(context))
            spin_until(executor, lambda: watcher.now_ns >= 300e9, 120, "mission time 300 s")
            graph.processes["uav2"].kill()                     # SIGKILL
            graph.processes["uav2"].wait()
            killed_at = len(watcher.states)
            spin_until(executor, lambda: watcher.now_ns >= 320e9, 30, "mission time 320 s")
            module, args = nodes_["uav2"]
            graph.start_command("uav2-restarted", [sys.executable, "-m", module, "--ros-args", *args])
            restarted = lambda: [s for s in watcher.states[killed_at:] if s[0] >= 320e9]  # noqa: E731
            spin_until(executor, lambda: restarted(), 60, "the restarted node's first state")
            first = restarted()[0]
            # Its start-up took 1-4 s of wall time here, 10-40 s of this 10x clock (5 runs): the
            # minute to get back is counted from its first state, not from a fixed 380 s (which
            # failed about one run in five on this machine, before and after 2026-12-24's changes).
            back_by = first[0] + 60e9
            spin_until(executor, lambda: watcher.now_ns >= back_by + 5e9, 60, "a minute after its first state")
            after = [s for s in watcher.states[killed_at:] if s[0] >= back_by]
    finally:
        graph.stop()
    assert first[0] >= 320e9
    vehicle = nearest(watcher.odom, first[0])
    assert math.dist(first[1:], vehicle) <= 50.0          # it starts where its vehicle is
    assert after, "no state a minute after its first"
    for stamp, x, y in after:                             # back on the circle within 60 s
        assert abs(math.dist((x, y), nearest(watcher.truth, stamp)) - 500.0) <= 0.05 * 500.0
    odom = sorted(watcher.odom.items())                   # the vehicle never jumped
    steps = [math.dist(a[1], b[1]) / ((b[0] - a[0]) * 1e-9) for a, b in zip(odom, odom[1:]) if b[0] > a[0]]
    assert max(steps) <= 26.0


@pytest.fixture
def shared_domain():
    return 63


def test_two_namespaced_missions_on_one_domain_in_lockstep_each_equal_their_solo_run(tmp_path, shared_domain):
    runs = {}
    for team in ("/team_a", "/team_b"):
        runs[team] = subprocess.Popen(
            [*CLI, "system", "--config", PAPER, "--seed", "3" if team == "/team_a" else "4", "--duration", "30",
             "--namespace", team, "--domain-id", str(shared_domain), "--bag", str(tmp_path / team.strip("/")),
             "--trace", str(tmp_path / f"{team.strip('/')}.csv")],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for team, process in runs.items():
        out, err = process.communicate(timeout=300)
        assert process.returncode == 0, err[-3000:]
    for team, seed in (("team_a", "3"), ("team_b", "4")):
        solo = run_cli("simulate", "--config", PAPER, "--seed", seed, "--duration", "30",
                       "--trace", str(tmp_path / f"{team}_solo.csv"), timeout=120)
        assert solo.returncode == 0
        assert (tmp_path / f"{team}.csv").read_bytes() == (tmp_path / f"{team}_solo.csv").read_bytes()
        topics = {topic for topic, *_ in read_bag(tmp_path / team, None)}
        assert "/uav1/odom" in topics and not any(t.startswith("/team") for t in topics)


def test_two_namespaced_missions_in_real_time_stay_within_the_stated_tolerance(tmp_path):
    runs = {}
    for team in ("/team_a", "/team_b"):
        runs[team] = subprocess.Popen(
            [*CLI, "system", "--config", PAPER, "--seed", "1", "--duration", "200", "--mode", "realtime",
             "--rate", "10", "--namespace", team, "--domain-id", "65", "--bag", str(tmp_path / team.strip("/")),
             "--json", str(tmp_path / f"{team.strip('/')}.json")],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for process in runs.values():
        _, err = process.communicate(timeout=300)
        assert process.returncode == 0, err[-3000:]
    solo = run_cli("simulate", "--config", PAPER, "--seed", "1", "--duration", "200",
                   "--json", str(tmp_path / "solo.json"), timeout=120)
    assert solo.returncode == 0
    reference = json.loads((tmp_path / "solo.json").read_text())
    for team in ("team_a", "team_b"):
        metrics = json.loads((tmp_path / f"{team}.json").read_text())
        for got, want in zip(metrics["uavs"], reference["uavs"]):     # the README's tolerance
            assert abs(got["arrival_time_s"] - want["arrival_time_s"]) <= 15.0
            assert got["mean_distance_error_m"] <= 2.0 * want["mean_distance_error_m"] + 0.5
        assert metrics["mean_phase_error_deg"] <= reference["mean_phase_error_deg"] + 5.0


def test_five_uavs_in_real_time_command_every_time_step_on_time(tmp_path):
    bag = tmp_path / "bag"
    done = run_cli("system", "--config", str(CONFIG / "paper_5uav.yaml"), "--duration", "30", "--mode",
                   "realtime", "--rate", "1", "--bag", str(bag), timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    for uav in range(1, 6):
        stamps = [convert.to_ns(TYPESTORE.deserialize_cdr(raw, msgtype).header.stamp)
                  for _, msgtype, _, raw in read_bag(bag, {f"/uav{uav}/cmd_vel"})]
        gaps = np.diff(sorted(stamps)) * 1e-9
        assert len(gaps) >= 50
        assert np.median(np.abs(gaps - 0.5)) <= 0.010, (uav, np.percentile(np.abs(gaps - 0.5), [50, 90, 99]))


def test_on_wall_time_the_fault_times_count_from_the_mission_start(tmp_path):
    """No /clock (``--rate 0``): stamps are epoch times, the faults' times mission times, from the
    mission's start (5 s after the launch: the nodes start meanwhile). UAV 2 is lost at 11 s (it
    used to kill itself on its first tick: 11 s is long past on the epoch), and the outage from
    7 s to 9 s (4 steps) loses UAV 2's state, estimate and sequence on the way to UAV 1 (it used
    to lose nothing: the steps were counted from 1970). The bag is read on the mission's time, as
    a sim-time bag."""
    faults = tmp_path / "faults.yaml"
    faults.write_text(yaml.safe_dump({"faults": {"lost_uavs": [2], "loss_times": [11.0], "outage_start": 7.0,
                                                 "outage_end": 9.0, "link_drop_probability": 0.01}}))
    bag = tmp_path / "bag"
    done = run_cli("system", "--config", PAPER, "--duration", "15", "--mode", "realtime", "--rate", "0",
                   "--faults", str(faults), "--bag", str(bag), "--json", str(tmp_path / "wall.json"), timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    lost_at = re.findall(r"UAV 2 is lost at ([0-9.]+) s", (tmp_path / "bag.logs" / "uav2.log").read_text())
    assert lost_at and 11.0 <= float(lost_at[0]) <= 11.6, lost_at     # its first tick from 11 s on
    losses = [line for line in (tmp_path / "bag.logs" / "uav1.log").read_text().splitlines()
              if "lost on the radio" in line]
    # 3 kinds x 4 steps, and about one of the rest at 1% (none drawn for a message sent before the
    # start: a negative step used to crash the node's random draw)
    assert losses and 9 <= int(losses[-1].rsplit(" ", 1)[-1]) <= 18, losses
    from uav_tracking.ros.bag import read_mission

    _, record = read_mission(bag)
    assert 0.0 <= record.times[0] < 7.0 and record.times[-1] == pytest.approx(14.5)
    flying = ~np.isnan(record.states[:, :, 0])
    assert flying[record.times <= 10.0, 1].any() and not flying[record.times >= 11.5, 1].any()
    assert flying[record.times >= 11.5, 0].all()                    # UAV 1 flies on
