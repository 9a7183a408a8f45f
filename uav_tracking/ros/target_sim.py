"""target_sim: publishes the target truth on /target/truth.

Lockstep: on /clock t_k it publishes the truth at t_k (advancing its model one step per clock).
Real time: a timer every Ts on the node clock (the truth at each tick's time: the model
advanced one step per tick). It exits when the orchestrator announces the end on /mission/end. The source is the scenario's ``target``: a motion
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
from .common import Diagnostics, DropCounter, ReadyAnnouncer, exit_on_mission_end, ready_identity
from .host import run_node
from .params import declare_mission, mission_origin


class TargetSimNode(Node):
    def __init__(self, **kwargs):
        super().__init__("target_sim", **kwargs)
        self.team = topics.team_of(self.get_namespace(), uav=False)
        self.scenario, _, self.mode = declare_mission(self, "target_sim")
        self.target = make_target(self.scenario)     # a bad trajectory file raises a ConfigError
        self.time_step_ns = step_stamp_ns(1, self.scenario.time_step)
        self.step = 0
        self.published = -1
        self.origin = mission_origin(self, self.time_step_ns)
        self.drops = DropCounter(self)
        self.end_ns = step_stamp_ns(self.scenario.n_steps, self.scenario.time_step)
        self.publisher = self.create_publisher(Odometry, topics.team_topic(topics.TARGET_TRUTH, self.team),
                                               qos.MISSION_DATA, qos_overriding_options=qos.OVERRIDABLE)
        if self.mode == "lockstep":
            clock = self.create_subscription(ClockMsg, topics.CLOCK, self.on_clock, qos.CLOCK)
            needs = [(clock, 1)]
        else:
            self.create_timer(self.scenario.time_step, self.on_tick)
            needs = []
        self.ready = ReadyAnnouncer(self, [(self.publisher, topics.expected_subscribers(
            len(self.scenario.uavs))["truth"]), *needs], ready_identity("target_sim"), self.team)
        exit_on_mission_end(self, self.team)
        Diagnostics(self, "target", lambda: (0, "publishing" if self.published >= 0 else "waiting for the clock",
                                             {"step": self.published}))

    def close(self):
        self.drops.log_summary()

    def on_clock(self, msg):
        try:
            stamp_ns = convert.to_ns(msg.clock)
        except convert.Malformed as error:
            self.drops.drop(topics.CLOCK, str(error))
            return
        if stamp_ns % self.time_step_ns or stamp_ns > self.end_ns:
            return                  # off the step grid, or after the mission's end (a hostile clock)
        self.publish_step(stamp_ns // self.time_step_ns)

    def publish_step(self, wanted: int) -> None:
        """The truth at t_wanted (the model advanced one step per Ts, never backwards)."""
        if wanted < self.step or (wanted == self.step and self.published == wanted):
            return
        while self.step < wanted:
            self.target.advance()
            self.step += 1
        self.published = wanted
        self.publish(wanted * self.time_step_ns)

    def on_tick(self):
        """Real time: the truth at the newest step time the clock has passed (a late tick skips
        the steps it missed: the target is where the clock says, stamped at that step), on the
        mission's time (:func:`.params.mission_origin`)."""
        since_start_ns = self.origin.since_start(self.get_clock().now().nanoseconds)
        if 0 <= since_start_ns <= self.end_ns:       # a clock beyond the end would advance it for hours
            self.publish_step(since_start_ns // self.time_step_ns)

    def publish(self, stamp_ns):
        """The truth ``stamp_ns`` after the mission's start (stamped on the node clock)."""
        self.publisher.publish(convert.truth_to_odometry(self.target.position, self.target.velocity,
                                                         self.origin.stamp_at(stamp_ns)))


def main(args=None):
    return run_node(TargetSimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
