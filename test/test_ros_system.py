"""Multi-process runs: `uav-tracking system` and its equivalence with `simulate`, Ctrl-C, and a
short real-time run. Each test uses its own ROS domain."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from rclpy.node import Node
from trajectory_msgs.msg import JointTrajectory

from uav_tracking.ros import convert, qos
from uav_tracking.ros.bag import read_mission
from uav_tracking.ros.system import Graph, mission_nodes, ros_environment
from uav_tracking.sim.record import read_trace

from conftest import CONFIG, ROOT, signals_as_default
from ros_helpers import add, ros_context, short_scenario, spin_until

CLI = [sys.executable, "-m", "uav_tracking.cli"]


def run_cli(*args, domain=None, extra_env=None, **kwargs):
    env = dict(os.environ, **(extra_env or {}))
    if domain is not None:
        env["ROS_DOMAIN_ID"] = str(domain)
    return subprocess.run([*CLI, *args], capture_output=True, text=True, cwd=ROOT, env=env, **kwargs)


def bag_and_simulate_traces(tmp_path, bag, *simulate_args):
    """(analyze, simulate, their traces {uav: (K, 13)}) of ``bag`` and of ``simulate`` with
    ``simulate_args``, each command checked to succeed."""
    analyze = run_cli("analyze", str(bag), "--trace", str(tmp_path / "b.csv"), timeout=120)
    assert analyze.returncode == 0, analyze.stderr[-2000:]
    simulate = run_cli("simulate", *simulate_args, "--trace", str(tmp_path / "a.csv"), timeout=120)
    assert simulate.returncode == 0, simulate.stderr[-2000:]
    return analyze, simulate, read_trace(tmp_path / "a.csv"), read_trace(tmp_path / "b.csv")


def test_system_equals_simulate_within_a_micrometre(tmp_path):
    config = str(CONFIG / "paper_2uav.yaml")
    bag = tmp_path / "bag"
    system = run_cli("system", "--config", config, "--seed", "2", "--duration", "30", "--bag", str(bag),
                     "--json", "-", timeout=300)
    assert system.returncode == 0, system.stderr[-2000:]
    # --json -: the metrics alone on stdout (a pipe to jq reads them), the table and the bag's name on stderr
    assert json.loads(system.stdout)["n_uavs"] == 2
    assert "arrival" in system.stderr and f"bag: {bag}" in system.stderr
    analyze, simulate, a, b = bag_and_simulate_traces(tmp_path, bag, "--config", config, "--seed", "2",
                                                      "--duration", "30")
    assert sorted(a) == sorted(b) == [1, 2]
    for uav in a:
        assert a[uav].shape == b[uav].shape == (60, 13)
        np.testing.assert_allclose(b[uav][:, 2:4], a[uav][:, 2:4], atol=1e-6, rtol=0)
    # The metrics printed from the bag are those of simulate (planner times aside).
    assert analyze.stdout.splitlines()[:4] == simulate.stdout.splitlines()[:4]


@pytest.mark.parametrize("processes, log_name", [("one", "mission.log"), ("per-node", "orchestrator.log")])
def test_ctrl_c_stops_every_child_and_leaves_a_readable_bag(tmp_path, processes, log_name):
    bag = tmp_path / "bag"
    env = dict(os.environ)
    process = subprocess.Popen([*CLI, "system", "--config", str(CONFIG / "paper_2uav.yaml"),
                                "--duration", "1000", "--bag", str(bag), "--processes", processes], cwd=ROOT,
                               env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               preexec_fn=signals_as_default)
    deadline = time.monotonic() + 120
    log = tmp_path / "bag.logs" / log_name
    while not (log.exists() and "starting" in log.read_text()):
        assert time.monotonic() < deadline and process.poll() is None, "the mission did not start"
        time.sleep(0.2)
    time.sleep(2.0)          # let the mission run a little before the interrupt
    process.send_signal(signal.SIGINT)
    process.communicate(timeout=60)
    children = subprocess.run(["pgrep", "-f", str(bag)], capture_output=True, text=True).stdout.split()
    assert children == [], "children survived the Ctrl-C"
    scenario, record = read_mission(bag)
    assert 1 <= len(record.times) < 2000
    assert scenario.name == "paper_2uav"


class SequenceCounter(Node):
    def __init__(self, context, uav_ids):
        super().__init__("sequence_counter", context=context)
        self.arrivals = {i: [] for i in uav_ids}
        for i in uav_ids:
            self.create_subscription(JointTrajectory, f"/uav{i}/control_sequence",
                                     lambda msg, i=i: self.arrivals[i].append(
                                         (time.monotonic(), convert.msg_to_sequence(msg)[1])),
                                     qos.MISSION_DATA)


def test_real_time_run_publishes_a_sequence_every_time_step(tmp_path):
    domain = 47
    scenario_file = short_scenario(CONFIG / "paper_2uav.yaml", tmp_path / "s.yaml", duration=60.0)
    graph = Graph(tmp_path / "logs", ros_environment(domain))
    graph.start(mission_nodes(scenario_file, [1, 2], tmp_path / "bag", mode="realtime", progress=False))
    try:
        with ros_context(domain) as (context, executor, nodes):
            counter = add(executor, nodes, SequenceCounter(context, [1, 2]))
            spin_until(executor, lambda: all(len(v) >= 10 for v in counter.arrivals.values()), 60,
                       "ten control sequences from every UAV")
            start = {i: len(v) for i, v in counter.arrivals.items()}
            started = time.monotonic()
            spin_until(executor, lambda: time.monotonic() - started > 3.0, 10, "three seconds")
    finally:
        graph.stop()
    for uav_id, arrivals in counter.arrivals.items():
        recent = arrivals[start[uav_id]:]
        assert len(recent) >= 5                     # Ts = 0.5 s: about 6 in 3 s
        gaps = np.diff([t for t, _ in arrivals])
        assert np.median(gaps) == pytest.approx(0.5, abs=0.1)
        limits_ok = [np.all(np.abs(seq[:, 0] - 20.0) <= 5.0 + 1e-9) for _, seq in arrivals]
        assert all(limits_ok)
    log = (tmp_path / "logs" / "uav1.log").read_text()
    assert "planner latency over" in log
    print([line for line in log.splitlines() if "planner latency" in line][0])


@pytest.mark.parametrize("extra,message", [
    (["-p", "uav_id:=9"], "uav_id: 9 is not in uav_ids"),
    (["-p", "standoff_radius:=-5.0"], "standoff_radius: must be positive"),
    (["-p", "standoff_radius:=500"], "standoff_radius"),            # an integer for a double
    (["-p", "mode:=fast"], "parameter mode: must be one of"),
])
def test_a_node_with_bad_parameters_exits_2_with_one_clear_line(extra, message):
    result = subprocess.run([sys.executable, "-m", "uav_tracking.ros.uav_node", "--ros-args", "-r", "__ns:=/uav1",
                             "--params-file", str(CONFIG / "paper_2uav.yaml"), *extra],
                            capture_output=True, text=True, cwd=ROOT, timeout=60,
                            env=dict(os.environ, ROS_DOMAIN_ID="48"))
    assert result.returncode == 2, result.stderr
    assert message in result.stderr and "Traceback" not in result.stderr


@pytest.mark.parametrize("processes, log_name", [("one", "mission.log"), ("per-node", "uav2.log")])
def test_system_with_link_loss_and_a_uav_killed_equals_simulate(tmp_path, processes, log_name):
    """A lost UAV's node ends (alone in its process, by SIGKILL; in one process with the others,
    just that node) and the rest fly on as simulate has them."""
    faults = tmp_path / "faults.yaml"
    faults.write_text("faults:\n  link_drop_probability: 0.3\n  lost_uavs: [2]\n  loss_times: [20.0]\n")
    config = str(CONFIG / "paper_3uav.yaml")
    common = ["--config", config, "--duration", "40", "--faults", str(faults)]
    system = run_cli("system", *common, "--bag", str(tmp_path / "bag"), "--trace", str(tmp_path / "b.csv"),
                     "--processes", processes, timeout=300)
    assert system.returncode == 0, system.stderr[-2000:]
    log = (tmp_path / "bag.logs" / log_name).read_text()
    assert "UAV 2 is lost at 20.0 s (faults.lost_uavs)" in log
    simulate = run_cli("simulate", *common, "--trace", str(tmp_path / "a.csv"), timeout=120)
    assert simulate.returncode == 0, simulate.stderr[-2000:]
    a, b = read_trace(tmp_path / "a.csv"), read_trace(tmp_path / "b.csv")
    for uav in (1, 2, 3):
        np.testing.assert_array_equal(np.isnan(a[uav][:, 2]), np.isnan(b[uav][:, 2]))
        np.testing.assert_allclose(b[uav][:, 2:4], a[uav][:, 2:4], atol=1e-6, rtol=0)
    assert np.isnan(b[2][40:, 2]).all() and not np.isnan(b[2][:40, 2]).any()


def test_with_every_uav_lost_system_still_flies_the_target_to_the_end_as_simulate_does(tmp_path):
    """Once every UAV is lost nothing but the truth paces the lockstep clock: it raced to the end
    (measured: the truth of 3-14.5 s never recorded, the rest logged at 19.5 s), and the bag read
    3 s where simulate says 20 s."""
    faults = tmp_path / "faults.yaml"
    faults.write_text("faults:\n  lost_uavs: [1, 2]\n  loss_times: [3.0, 3.0]\n")
    common = ["--config", str(CONFIG / "paper_2uav.yaml"), "--duration", "20", "--faults", str(faults)]
    system = run_cli("system", *common, "--bag", str(tmp_path / "bag"), "--json", str(tmp_path / "b.json"),
                     timeout=300)
    assert system.returncode == 0, system.stderr[-2000:]
    from uav_tracking.ros.bag import TYPESTORE
    from uav_tracking.ros.replay import bag_messages

    truth = [(log_ns, convert.to_ns(TYPESTORE.deserialize_cdr(raw, kind).header.stamp))
             for log_ns, _, kind, raw in bag_messages(tmp_path / "bag", {"/target/truth"})]
    assert truth == [(k * 500_000_000, k * 500_000_000) for k in range(40)], truth      # each at its step
    simulate = run_cli("simulate", *common, "--json", str(tmp_path / "a.json"), timeout=120)
    assert simulate.returncode == 0, simulate.stderr[-2000:]
    scenario, record = read_mission(tmp_path / "bag")
    assert scenario.duration == 20.0 and len(record.times) == 40
    assert (record.modes[6:] == "lost").all() and not np.isnan(record.target).any()
    import json

    a, b = (json.loads((tmp_path / f"{x}.json").read_text()) for x in "ab")
    assert a["duration_s"] == b["duration_s"] == 20.0, (a.get("duration_s"), b.get("duration_s"))


@pytest.mark.parametrize("where, message", [("existing", "exists already (bags are never overwritten"),
                                            ("under_a_file", "cannot record there")])
def test_an_orchestrator_given_a_bag_path_it_cannot_record_to_exits_2_with_one_line(tmp_path, where, message):
    """A by-hand run repeated (README step 6): a traceback and exit 1 (the other nodes left waiting)."""
    (tmp_path / "existing").mkdir()
    (tmp_path / "file").write_text("")
    bag = tmp_path / "existing" if where == "existing" else tmp_path / "file" / "bag"
    result = subprocess.run([sys.executable, "-m", "uav_tracking.ros.orchestrator", "--ros-args", "--params-file",
                             str(CONFIG / "paper_2uav.yaml"), "-p", f"bag_path:={bag}"],
                            capture_output=True, text=True, cwd=ROOT, timeout=60,
                            env=dict(os.environ, ROS_DOMAIN_ID="48"))
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and f"parameter bag_path: {bag}" in lines[0], lines


def test_system_flies_a_recorded_target_given_as_a_pipe_as_simulate_flies_its_file(tmp_path):
    """``--set target.trajectory_file=/dev/stdin`` (or ``<(...)``): the command reads the pipe, and
    its nodes, in other processes, could not (target_sim failed: a pipe reads once, /dev/fd/N is
    the command's own); they now read a copy, and fly what simulate flies from the same fixes."""
    from test_trajectory import write_plt

    plt = write_plt(tmp_path / "t.plt", [(40.0, 116.3 + 0.0001 * k, 5.0 * k) for k in range(40)])
    common = ["--config", str(CONFIG / "real_trajectory_2uav.yaml"), "--duration", "20", "--seed", "1",
              "--set", "target.first_fix=0", "--set", "target.last_fix=-1"]
    bag, scratch = tmp_path / "bag", tmp_path / "tmp"
    scratch.mkdir()
    system = run_cli("system", *common, "--set", "target.trajectory_file=/dev/stdin", "--bag", str(bag),
                     input=plt.read_text(), timeout=300, extra_env={"TMPDIR": str(scratch)})
    assert system.returncode == 0, system.stderr[-2000:]
    _, _, a, b = bag_and_simulate_traces(tmp_path, bag, *common, "--set", f"target.trajectory_file={plt}")
    assert sorted(a) == sorted(b) == [1, 2]
    for uav in a:
        assert a[uav].shape == b[uav].shape == (40, 13)
        np.testing.assert_allclose(b[uav], a[uav], atol=1e-6, rtol=0, equal_nan=True)
    assert not list(scratch.glob("uav_tracking-inputs-*"))         # the copy is gone


def test_a_bad_trajectory_given_as_a_pipe_is_refused_by_the_name_given_before_any_node(tmp_path):
    bag = tmp_path / "bag"
    system = run_cli("system", "--config", str(CONFIG / "real_trajectory_2uav.yaml"), "--duration", "20",
                     "--set", "target.trajectory_file=/dev/stdin", "--bag", str(bag),
                     input="Geolife trajectory\nnot a fix\n", timeout=120)
    assert system.returncode == 2, system.stderr[-2000:]
    assert "/dev/stdin" in system.stderr and "uav_tracking-inputs-" not in system.stderr, system.stderr
    assert not bag.exists()


def test_system_flies_a_trajectory_given_as_a_descriptor_of_its_own(tmp_path):
    """``target.trajectory_file=/dev/fd/3`` with the file open on descriptor 3 of the command: its
    nodes, started without that descriptor, read a copy."""
    from test_trajectory import write_plt

    plt = write_plt(tmp_path / "t.plt", [(40.0, 116.3 + 0.0001 * k, 5.0 * k) for k in range(40)])
    with open(plt) as handle:
        descriptor = handle.fileno()
        system = subprocess.run(
            [*CLI, "system", "--config", str(CONFIG / "real_trajectory_2uav.yaml"), "--duration", "5",
             "--set", "target.first_fix=0", "--set", "target.last_fix=-1",
             "--set", f"target.trajectory_file=/dev/fd/{descriptor}", "--bag", str(tmp_path / "bag")],
            capture_output=True, text=True, cwd=ROOT, pass_fds=(descriptor,), timeout=300)
    assert system.returncode == 0, system.stderr[-2000:]


def test_the_scenario_loader_knows_every_node_name_the_launcher_starts():
    from uav_tracking.ros.system import NODES
    from uav_tracking.sim.scenario import NODE_NAMES

    assert sorted(NODES) == sorted(NODE_NAMES)
