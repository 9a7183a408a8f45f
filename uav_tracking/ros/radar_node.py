"""radar_node: one noisy range-bearing measurement (eq. 4) per UAV per step.

For each UAV it waits for the target truth and that UAV's state with the same stamp, then
publishes ``/uav<N>/measurement`` with that UAV's own noise, drawn from its stream seeded from
(scenario seed, UAV id), in step order, until the orchestrator announces the end of the
mission on /mission/end. In real-time mode it measures every UAV, with its
newest state, at each truth message.
"""
from __future__ import annotations

from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import JointState

from ..core.radar import measurement_stream, noisy_measurement
from . import convert, qos, topics
from .common import DropCounter, ReadyAnnouncer, declare_mission, exit_on_mission_end, run_node


class RadarNode(Node):
    def __init__(self, **kwargs):
        super().__init__("radar_node", **kwargs)
        self.scenario, _, self.mode = declare_mission(self)
        self.drops = DropCounter(self)
        self.profiles = {u.profile.uav_id: u.profile for u in self.scenario.uavs}
        self.streams = {i: measurement_stream(self.scenario.seed, i) for i in self.profiles}
        self.truth: dict[int, object] = {}
        self.states = {i: {} for i in self.profiles}
        self.last_measured = {i: -1 for i in self.profiles}
        self.publishers_ = {i: self.create_publisher(JointState, topics.uav_topic(i, "measurement"),
                                                     qos.MISSION_DATA) for i in self.profiles}
        self.create_subscription(Odometry, topics.TARGET_TRUTH, self.on_truth, qos.MISSION_DATA)
        if self.mode == "lockstep":
            needed = topics.expected_subscribers(len(self.profiles))["measurement"]
            self.ready = ReadyAnnouncer(self, [(p, needed) for p in self.publishers_.values()])
            exit_on_mission_end(self)
        for i in self.profiles:
            self.create_subscription(Odometry, topics.uav_topic(i, "state"),
                                     lambda msg, i=i: self.on_state(i, msg), qos.MISSION_DATA)

    def on_truth(self, msg):
        try:
            stamp_ns, position, _ = convert.odometry_to_truth(msg)
        except convert.Malformed as error:
            self.drops.drop(topics.TARGET_TRUTH, str(error))
            return
        self.truth[stamp_ns] = position
        while len(self.truth) > 50:
            del self.truth[min(self.truth)]
        if self.mode == "realtime":
            for i, states in self.states.items():
                if states:
                    self.measure(i, stamp_ns, position, states[max(states)])
        else:
            for i in self.profiles:
                self.try_measure(i, stamp_ns)

    def on_state(self, i, msg):
        try:
            stamp_ns, state = convert.odometry_to_state(msg)
        except convert.Malformed as error:
            self.drops.drop(topics.uav_topic(i, "state"), str(error))
            return
        self.states[i][stamp_ns] = state
        while len(self.states[i]) > 50:
            del self.states[i][min(self.states[i])]
        if self.mode == "lockstep":
            self.try_measure(i, stamp_ns)

    def try_measure(self, i, stamp_ns):
        if stamp_ns in self.truth and stamp_ns in self.states[i] and stamp_ns > self.last_measured[i]:
            self.measure(i, stamp_ns, self.truth[stamp_ns], self.states[i][stamp_ns])

    def measure(self, i, stamp_ns, target_position, state):
        self.last_measured[i] = stamp_ns
        z = noisy_measurement(target_position, state[:2], self.profiles[i].noise, self.streams[i])
        self.publishers_[i].publish(convert.measurement_to_msg(z, stamp_ns, i))


def main(args=None):
    return run_node(RadarNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
