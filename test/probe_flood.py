"""A flood probe (not a test: its figures depend on the machine; docs/ros-interface.md quotes it).

A 2-UAV real-time mission of 40 s on its own clock at real time (a process per node), and from
8 s on, for 25 s, a publisher sending distinct UAV-2 states to ``/uav2/state`` (read by uav1 and
the recorder), each stamped far ahead so that every one read is refused; then how often uav1
commanded its vehicle (``/uav1/cmd_vel`` in the bag, 80 without a flood) and the longest gap.

    python test/probe_flood.py OUT_DIR [--rate MSGS_PER_S] [--domain ID] [--no-flood]
"""
from __future__ import annotations

import argparse
from pathlib import Path
import sys
import time

import numpy as np
import rclpy
from nav_msgs.msg import Odometry
from rclpy.context import Context

sys.path.insert(0, str(Path(__file__).resolve().parent))

from uav_tracking.ros import convert, qos  # noqa: E402
from uav_tracking.ros.bag import TYPESTORE, read_bag  # noqa: E402
from uav_tracking.ros.system import Graph, mission_nodes, ros_environment  # noqa: E402

from conftest import CONFIG  # noqa: E402
from ros_helpers import short_scenario  # noqa: E402


def flood(domain: int, rate: float, seconds: float) -> int:
    """Publish distinct states to /uav2/state for ``seconds`` (as fast as possible if ``rate`` is 0)."""
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("flooder", context=context)
    publisher = node.create_publisher(Odometry, "/uav2/state", qos.MISSION_DATA)
    msg = convert.state_to_odometry([10.0, 20.0, 0.3, 20.0, 0.0], 0, 2)
    msg.header.stamp.sec = 2_000_000_000
    started = time.monotonic()
    sent = 0
    while time.monotonic() - started < seconds:
        msg.header.stamp.nanosec = (sent * 7919) % 1_000_000_000
        publisher.publish(msg)
        sent += 1
        if rate and sent % 50 == 0:
            ahead = sent / rate - (time.monotonic() - started)
            if ahead > 0:
                time.sleep(ahead)
    node.destroy_node()
    rclpy.shutdown(context=context)
    return sent


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--rate", type=float, default=0.0, help="messages per second (0: as fast as possible)")
    parser.add_argument("--domain", type=int, default=77)
    parser.add_argument("--no-flood", action="store_true")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    scenario = short_scenario(CONFIG / "paper_2uav.yaml", args.out / "s.yaml", duration=40.0, seed=1)
    graph = Graph(args.out / "logs", ros_environment(args.domain))
    graph.start(mission_nodes(scenario, [1, 2], args.out / "bag", mode="realtime", progress=False, rate=1.0))
    sent, seconds = 0, 25.0
    try:
        time.sleep(8.0)
        if not args.no_flood:
            sent = flood(args.domain, args.rate, seconds)
        graph.wait_for_exit(120.0)
    finally:
        graph.stop()
    stamps = sorted(convert.to_ns(TYPESTORE.deserialize_cdr(raw, msgtype).header.stamp)
                    for _, msgtype, _, raw in read_bag(args.out / "bag", {"/uav1/cmd_vel"}))
    gaps = np.diff(stamps) * 1e-9
    print(f"flood: {sent} messages, {sent / seconds:.0f} per s; uav1 commanded {len(stamps)} times, "
          f"longest gap {gaps.max():.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
