"""The one-process layout of ``system`` (``uav_tracking.ros.host``): its nodes file, and a bad
node argument failing the whole process with one line, as a node alone does. That the nodes in one
process fly as ``simulate`` does, and end on every signal, is tested with ``system`` itself
(test_ros_system.py, test_processes.py)."""
from __future__ import annotations

import json
import time
import os
import re
import signal
import subprocess
import sys

import pytest

from conftest import CONFIG, ROOT


def run_container(tmp_path, listing):
    path = tmp_path / "nodes.json"
    path.write_text(listing if isinstance(listing, str) else json.dumps(listing))
    return subprocess.run([sys.executable, "-m", "uav_tracking.ros.host", str(path)], capture_output=True,
                          text=True, cwd=ROOT, timeout=60, env=dict(os.environ, ROS_DOMAIN_ID="49"))


@pytest.mark.parametrize("listing, message", [
    ("[{", "nodes.json"),
    ("[]", "expected a non-empty JSON list of nodes"),
    ([{"role": "uav_nodes", "ros_args": []}], "node 0: expected {'role': one of"),
    ([{"role": "uav_node", "ros_args": "-p x:=1"}], "node 0: expected"),
])
def test_a_bad_nodes_file_exits_2_with_one_line(tmp_path, listing, message):
    result = run_container(tmp_path, listing)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("host: error: ") and message in lines[0], lines


def test_one_node_with_a_bad_parameter_fails_the_process_with_one_line(tmp_path):
    params = ["--params-file", str(CONFIG / "paper_2uav.yaml")]
    result = run_container(tmp_path, [{"role": "target_sim", "ros_args": params},
                                      {"role": "uav_node", "ros_args": ["-r", "__ns:=/uav1", *params,
                                                                        "-p", "standoff_radius:=-5.0"]}])
    assert result.returncode == 2, result.stderr
    assert "standoff_radius: must be positive" in result.stderr and "Traceback" not in result.stderr


def test_a_bad_params_file_of_any_node_is_named(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    time_step: -1.0\n")
    result = run_container(tmp_path, [{"role": "target_sim", "ros_args": ["--params-file", str(CONFIG / "paper_2uav.yaml")]},
                                      {"role": "radar_node", "ros_args": ["--params-file", str(bad)]}])
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and "uav_ids: missing" in lines[0], lines


def test_the_orchestrator_hears_every_ready_announcement_of_a_large_team_in_one_process():
    """50 UAVs in one process: 102 nodes announce at once, before anything spins; a depth of 100
    lost two of them and the mission never started ("nodes not ready after 60 s")."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    from uav_tracking.ros import qos

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=50)
    try:
        node = rclpy.create_node("ready_test", context=context)
        heard = set()
        node.create_subscription(String, "/mission/ready", lambda msg: heard.add(msg.data), qos.READY_LISTENER)
        publishers = [node.create_publisher(String, "/mission/ready", qos.LATCHED) for _ in range(130)]
        for index, publisher in enumerate(publishers):
            publisher.publish(String(data=f"node {index}"))
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + 20.0
        while len(heard) < len(publishers) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert len(heard) == len(publishers), len(heard)
    finally:
        rclpy.shutdown(context=context)


LOST_SCRIPT = '''
import sys
from rclpy.node import Node
from std_msgs.msg import String
from uav_tracking.ros import host


class Lost(Node):                         # lost on "go", while its 1 ms timer keeps events queued
    def __init__(self, **kwargs):
        super().__init__("lost", **kwargs)
        self.pub = self.create_publisher(String, "out", 10)
        self.create_subscription(String, "go", lambda msg: host.lose(self), 10)
        self.create_timer(0.001, lambda: self.pub.publish(String(data="x")))


class Other(Node):                        # says "go" at 0.3 s, ends at 1.5 s
    def __init__(self, **kwargs):
        super().__init__("other", **kwargs)
        self.finished = False
        self.go = self.create_publisher(String, "go", 10)
        self.ticks = 0
        self.create_timer(0.1, self.tick)

    def tick(self):
        self.ticks += 1
        if self.ticks == 3:
            self.go.publish(String(data="go"))
        self.finished = self.ticks >= 15


sys.exit(host.run_nodes([(Lost, None), (Other, None)], ["lost_test"]))
'''


def test_a_node_lost_in_a_shared_process_is_removed_and_the_others_run_on(tmp_path):
    """The lost node's timer had events queued when it was destroyed: their InvalidHandle ended
    every node of the process (the reviewer's probe)."""
    script = tmp_path / "lost.py"
    script.write_text(LOST_SCRIPT)
    for _ in range(3):
        result = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=ROOT,
                                timeout=60, env=dict(os.environ, ROS_DOMAIN_ID="51"))
        assert result.returncode == 0, result.stderr[-3000:]
        assert "InvalidHandle" not in result.stderr


def test_a_hosted_node_whose_arguments_rcl_refuses_fails_the_process_with_one_line(tmp_path):
    """rcl parses a hosted node's own arguments when it is built: a traceback and exit 1, where
    the same arguments to the node alone give one line and exit 2."""
    params = ["--params-file", str(CONFIG / "paper_2uav.yaml")]
    result = run_container(tmp_path, [{"role": "target_sim", "ros_args": params},
                                      {"role": "radar_node", "ros_args": [*params, "-p", "no_assignment"]}])
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("host: error: ") and "Traceback" not in result.stderr, lines


STUCK_SCRIPT = '''
import ctypes, os, signal, sys, time
from rclpy.node import Node
from std_msgs.msg import String
from uav_tracking.ros import common, host, qos, topics, watchdog

watchdog.STUCK_EXIT_S = 5.0
watchdog.EXIT_DEADLINE_S = 3.0
host.END_GRACE_S = 2.0
WHERE = sys.argv[1]
if WHERE == "exit":                       # a C exit handler that never returns (as Fast DDS's might)
    libc = ctypes.CDLL(None)
    libc.__cxa_atexit(libc.pause, None, None)


class Stuck(Node):           # hears the end of the mission, then hangs where it is told
    def __init__(self, **kwargs):
        super().__init__("stuck", **kwargs)
        common.exit_on_mission_end(self)
        self.end = self.create_publisher(String, topics.MISSION_END, qos.MISSION_END)
        self.create_timer(0.1, self.tick)

    def tick(self):
        if not self.finished:
            self.end.publish(String(data="test over"))

    def close(self):
        if WHERE == "long_close":
            time.sleep(host.END_GRACE_S + watchdog.STUCK_EXIT_S + 2.0)    # longer than any deadline
        if WHERE == "stop_in_close":      # a stop signal while it closes: its deadline holds
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1000)
        sys.stderr.write("closed\\n")
        sys.stderr.flush()

    def destroy_node(self):
        if WHERE == "teardown":
            time.sleep(1000)                  # a shutdown that never ends
        super().destroy_node()


class Sleeper(Node):         # not finished: the loop spins on, and this callback never returns
    def __init__(self, **kwargs):
        super().__init__("sleeper", **kwargs)
        self.create_timer(0.05, self.tick)

    def tick(self):
        if stuck[0].finished:
            time.sleep(1000)


stuck = []
specs = [(lambda **kwargs: stuck.append(Stuck(**kwargs)) or stuck[0], None)]
sys.exit(host.run_nodes(specs + ([(Sleeper, None)] if WHERE == "spin" else []), ["stuck_test"]))
'''


@pytest.mark.parametrize("where", ["spin", "teardown", "exit", "stop_in_close", "nowhere", "long_close"])
def test_a_process_stuck_after_the_mission_end_is_ended_and_says_where(tmp_path, where):
    """A node process that heard the end and hangs (in a callback; in rclpy's teardown after
    every close ran; in a C exit handler, where faulthandler no longer runs; in a close after a
    stop signal) writes its threads' tracebacks (but at the C exit) and is ended by SIGALRM,
    instead of running on until something kills it. One that is not stuck exits 0 as before,
    and so does one whose close takes longer than every deadline: a close is never cut short
    but by a stop signal's deadline."""
    script = tmp_path / "stuck.py"
    script.write_text(STUCK_SCRIPT)
    started = time.monotonic()
    result = subprocess.run([sys.executable, str(script), where], capture_output=True, text=True, cwd=ROOT,
                            timeout=60, env=dict(os.environ, ROS_DOMAIN_ID="39", FASTDDS_BUILTIN_TRANSPORTS="UDPv4"))
    took = time.monotonic() - started
    if where in ("nowhere", "long_close"):
        assert result.returncode == 0 and "Timeout" not in result.stderr, result.stderr[-3000:]
        assert "closed" in result.stderr
        return
    assert result.returncode == -signal.SIGALRM, (result.returncode, result.stderr[-3000:])
    assert took < 40, took
    if where == "exit":                   # after the interpreter's own exit: no traceback, but an end
        assert "closed" in result.stderr and "Timeout" not in result.stderr, result.stderr[-3000:]
        return
    assert "Timeout (0:00:0" in result.stderr and "most recent call first" in result.stderr, result.stderr[-3000:]
    hung_in = {"spin": "in tick", "teardown": "in destroy_node", "stop_in_close": "in close"}[where]
    assert hung_in in result.stderr, result.stderr[-3000:]                        # the script's frame
    assert ("closed" in result.stderr) == (where == "teardown"), result.stderr[-3000:]
    if where == "stop_in_close":          # its 4 s, not the stuck deadlines' 5 s and more
        assert re.search(r"Timeout \(0:00:0[34]", result.stderr) and took < 10, (took, result.stderr[-3000:])


def test_the_soonest_deadline_holds_to_the_fraction_of_a_second():
    """A later arm() never moves the deadline (nor its tracebacks) later, and a deadline is kept
    to the fraction of a second (alarm()'s whole seconds slid a stop's deadline by one at each
    new arm: review)."""
    code = ("import time\nfrom uav_tracking.ros import watchdog\nwatchdog.enable()\n"
            "print(time.monotonic(), flush=True)\nwatchdog.arm(1.5)\n"
            "time.sleep(0.9)\nwatchdog.arm(3.0)\ndef waiting():\n    time.sleep(100)\nwaiting()\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    ended = time.monotonic()
    assert result.returncode == -signal.SIGALRM, result.stderr
    assert "Timeout (0:00:00." in result.stderr and "in waiting" in result.stderr, result.stderr   # the first's
    took = ended - float(result.stdout.split()[0])   # from the first arm(): 1.5 s and the second to SIGALRM
    assert 2.5 <= took < 3.5, took                   # (the second arm()'s would be 0.9 + 3.0 + 1.0)


def test_a_stop_signal_inside_a_reprogramming_keeps_its_deadline():
    """The stop signal's handler runs between two bytecodes of the main thread, so it may land in
    the middle of disarm()'s reprogramming, which then wrote its earlier choice over the stop's
    deadline (review's reproduction: no timer left at all)."""
    code = '''
import faulthandler, os, signal
from uav_tracking.ros import watchdog
watchdog.enable()
stop = watchdog.StopRequest()
watchdog.arm(35.0)
cancel = faulthandler.cancel_dump_traceback_later
def cancel_then_stop():
    cancel()
    faulthandler.cancel_dump_traceback_later = cancel
    os.kill(os.getpid(), signal.SIGTERM)       # its handler runs before the timer is written
faulthandler.cancel_dump_traceback_later = cancel_then_stop
watchdog.arm(35.0)
watchdog.disarm()
print(stop.requested == signal.SIGTERM, round(signal.getitimer(signal.ITIMER_REAL)[0]))
signal.setitimer(signal.ITIMER_REAL, 0.0)
'''
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert result.stdout.split() == ["True", "5"], (result.stdout, result.stderr)   # the stop's 4 s, then 1
