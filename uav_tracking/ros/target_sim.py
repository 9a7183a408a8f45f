"""target_sim: publishes the target truth on /target/truth.

Lockstep: on /clock t_k it publishes the truth at t_k (advancing its model one step per clock).
It exits when the orchestrator announces the end on /mission/end.
Real time: a timer every Ts on the node clock. The source is the scenario's ``target``: a motion
model (constant velocity or Singer, with its own seeded stream), or ``model: recorded`` with a
``trajectory_file`` (a GeoLife ``.plt`` file converted to local ENU metres, interpolated to Ts).
"""
from __future__ import annotations

from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

from ..core.wire import step_stamp_ns
from ..sim.target import make_target
from . import convert, qos, topics
from .common import ReadyAnnouncer, declare_mission, exit_on_mission_end, run_node


class TargetSimNode(Node):
    def __init__(self, **kwargs):
        super().__init__("target_sim", **kwargs)
        self.scenario, _, self.mode = declare_mission(self)
        self.target = make_target(self.scenario)     # a bad trajectory file raises a ConfigError
        self.time_step_ns = step_stamp_ns(1, self.scenario.time_step)
        self.step = 0
        self.publisher = self.create_publisher(Odometry, topics.TARGET_TRUTH, qos.MISSION_DATA)
        if self.mode == "lockstep":
            self.create_subscription(ClockMsg, topics.CLOCK, self.on_clock, qos.CLOCK)
            self.ready = ReadyAnnouncer(self, [(self.publisher, topics.expected_subscribers(
                len(self.scenario.uavs))["truth"])])
            exit_on_mission_end(self)
        else:
            self.create_timer(self.scenario.time_step, self.on_tick)

    def publish(self, stamp_ns):
        self.publisher.publish(convert.truth_to_odometry(self.target.position, self.target.velocity, stamp_ns))

    def on_clock(self, msg):
        stamp_ns = convert.to_ns(msg.clock)
        if stamp_ns % self.time_step_ns:
            return
        wanted = stamp_ns // self.time_step_ns
        if wanted < self.step:
            return
        while self.step < wanted:
            self.target.advance()
            self.step += 1
        self.publish(stamp_ns)

    def on_tick(self):
        self.publish(self.get_clock().now().nanoseconds)
        self.target.advance()


def main(args=None):
    return run_node(TargetSimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
