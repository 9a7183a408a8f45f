"""``uav-tracking replay BAG``: plays a bag's messages on a /clock taken from the bag.

Messages go out raw (the recorded bytes), in log-time order, with /clock set to each message's
log time (the simulation time at which it was recorded), paced at ``rate`` times real time.
Nodes started with ``use_sim_time`` run on that clock. Two uses (both tested):

- closed loop: replay ``/target/truth`` (and /clock); a radar_node and new uav_nodes in real-time
  mode sense the recorded target afresh and fly a new mission;
- open loop: replay ``/uavN/odom`` and ``/uavN/measurement``; uav_nodes in ``estimate_only`` mode
  run their EKF on the recorded measurements, to compare estimator settings on the same data.
"""
from __future__ import annotations

import math
import time

from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

from ..sim.scenario import ConfigError
from . import convert, qos, topics
from .bag import deserialize, read_bag, recorded_parameters
from .errors import BagError
from .orchestrator import topic_qos


def bag_messages(path, wanted=None, check=False):
    """[(log time ns, topic, type, raw bytes)] of a bag, sorted by log time (``wanted``: only these
    topics; ``check``: deserialize every message, so a corrupt one is a BagError naming it, not
    garbage on the wire). A damaged bag is a BagError naming it and what is wrong."""
    out = []
    for topic, msgtype, log_ns, raw in read_bag(path, wanted):
        if check:
            deserialize(path, topic, msgtype, log_ns, raw)
        out.append((log_ns, topic, msgtype, raw))
    out.sort(key=lambda item: item[0])
    return out


def recorded_mission_start(path) -> int:
    """The ``mission_start`` (epoch s) in a bag's /mission/scenario: a wall-time mission's t = 0;
    0 for a bag on its own clock, or without a readable scenario."""
    try:
        for topic, msgtype, log_ns, raw in read_bag(path, {topics.SCENARIO}):
            _, start = recorded_parameters(deserialize(path, topic, msgtype, log_ns, raw).data, path)
            return max(start, 0)
    except (BagError, ConfigError, AttributeError, TypeError, ValueError):
        pass
    return 0


class ReplayNode(Node):
    """Publishes a bag's messages; ``finished`` once the last one is out."""

    def __init__(self, bag, rate=1.0, topic_names=None, wait_for_subscribers=10.0, messages=None, **kwargs):
        super().__init__("replay", **kwargs)
        if not math.isfinite(rate) or rate <= 0:
            raise ValueError(f"rate {rate!r}: must be finite and positive")
        if not math.isfinite(wait_for_subscribers) or wait_for_subscribers < 0:
            raise ValueError(f"wait {wait_for_subscribers!r}: must be finite and >= 0")
        if messages is None:
            wanted = None if not topic_names else set(topic_names) - {topics.CLOCK}
            messages = bag_messages(bag, wanted)
        self.messages = [m for m in messages if m[1] != topics.CLOCK]
        if not self.messages:
            raise ValueError(f"{bag}: no messages on the selected topics")
        self.rate = rate
        start = recorded_mission_start(bag)
        if start:       # the replayed /clock is the epoch: nodes flying on it need the mission's t = 0
            self.get_logger().info(
                f"{bag} was recorded on wall time, its mission starting at {start} s since the epoch: start "
                f"the nodes that fly on this replay with -p {topics.MISSION_START}:={start}, so that the "
                "scenario's fault and schedule times count from it")
        self.publishers_ = {}
        for _, name, kind, _ in self.messages:
            if name not in self.publishers_:
                self.publishers_[name] = self.create_publisher(topics.message_class(kind), name, topic_qos(name))
        self.pub_clock = self.create_publisher(ClockMsg, topics.CLOCK, qos.CLOCK)
        self.index = 0
        self.finished = False
        self.wait_until = time.monotonic() + wait_for_subscribers
        self.started_wall = None
        self.first_log = self.messages[0][0]
        self.last_clock = -1
        self.timer = self.create_timer(0.001, self.on_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def subscribers_ready(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in self.publishers_.values())

    def on_timer(self):
        if self.started_wall is None:
            if not self.subscribers_ready() and time.monotonic() < self.wait_until:
                return
            self.started_wall = time.monotonic()
        elapsed_log = (time.monotonic() - self.started_wall) * self.rate * 1e9 + self.first_log
        while self.index < len(self.messages) and self.messages[self.index][0] <= elapsed_log:
            log_ns, name, _, raw = self.messages[self.index]
            if log_ns > self.last_clock:
                self.pub_clock.publish(ClockMsg(clock=convert.to_time(log_ns)))
                self.last_clock = log_ns
            self.publishers_[name].publish(raw)
            self.index += 1
        if self.index >= len(self.messages):
            # Reliable samples still unacknowledged when the process exits would be lost.
            for publisher in [*self.publishers_.values(), self.pub_clock]:
                publisher.wait_for_all_acked(Duration(seconds=10))
            self.finished = True
            self.timer.cancel()



