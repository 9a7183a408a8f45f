"""A SIGKILLed orchestrator: the recovered bag opens and loses at most the last seconds."""
from __future__ import annotations

import signal
import subprocess
import sys
import time

from rclpy.node import Node
from rosbags.highlevel import AnyReader
from rosgraph_msgs.msg import Clock

from uav_tracking.ros import convert, qos
from uav_tracking.ros.bag import TYPESTORE, read_mission
from uav_tracking.ros.system import Graph, mission_nodes, ros_environment

from conftest import CONFIG, ROOT
from ros_helpers import add, ros_context, spin_until

DOMAIN = 49


class ClockWatch(Node):
    def __init__(self, context):
        super().__init__("clock_watch", context=context)
        self.seen = []            # (wall time, sim time ns)
        self.create_subscription(Clock, "/clock", lambda m: self.seen.append((time.monotonic(), convert.to_ns(m.clock))),
                                 qos.CLOCK)


def test_bag_after_sigkill_of_the_orchestrator_is_repaired(tmp_path):
    bag = tmp_path / "bag"
    graph = Graph(tmp_path / "logs", ros_environment(DOMAIN))
    graph.start(mission_nodes(CONFIG / "paper_2uav.yaml", [1, 2], bag, progress=False))
    try:
        with ros_context(DOMAIN) as (context, executor, nodes):
            watch = add(executor, nodes, ClockWatch(context))
            spin_until(executor, lambda: watch.seen and watch.seen[-1][1] >= 150 * 10 ** 9
                       and time.monotonic() - watch.seen[0][0] > 5.0, 120, "150 s of mission and 5 s of wall time")
            graph.processes["orchestrator"].send_signal(signal.SIGKILL)
            killed_at = time.monotonic()
            graph.processes["orchestrator"].wait(10)
            last_clock = watch.seen[-1][1]
    finally:
        graph.stop()
    assert not (bag / "metadata.yaml").exists()                       # the recorder never closed it
    repair = subprocess.run([sys.executable, "-m", "uav_tracking.cli", "bag-repair", str(bag)], cwd=ROOT,
                            capture_output=True, text=True, timeout=120)
    assert repair.returncode == 0, repair.stderr
    assert (bag / "metadata.yaml").exists() and (tmp_path / "bag.damaged").exists()
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        clocks = [convert.to_ns(reader.deserialize(raw, c.msgtype).clock)
                  for c, _, raw in reader.messages(connections=[c for c in reader.connections if c.topic == "/clock"])]
    # Every clock step is there, in order, up to at most the last 3 s of wall time before the kill.
    assert clocks == sorted(clocks) and clocks[0] == 0
    assert all(b - a == 500_000_000 for a, b in zip(clocks, clocks[1:]))
    three_seconds_before = max(ns for wall, ns in watch.seen if wall <= killed_at - 3.0)
    assert clocks[-1] >= three_seconds_before, (clocks[-1], three_seconds_before, last_clock)
    _, record = read_mission(bag)
    assert len(record.times) >= three_seconds_before / 5e8
