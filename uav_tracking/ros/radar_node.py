"""radar_node: every UAV's radar as it is (:class:`~uav_tracking.core.radar.RadarModel`): misses,
clutter, gross outliers, a range limit, its own schedule (period, phase) and latency.

One ``/uav<N>/measurement`` message per scan, stamped at its sensing time, holding all of the
scan's detections (none, one or several; see :mod:`.convert`), each UAV's draws from its own
streams seeded from (scenario seed, UAV id): :func:`measurement_stream` for the noise and
:func:`clutter_stream` for detection, outlier and clutter.

Lockstep: for each UAV it waits for the target truth and that UAV's state at t_k, then senses
the scans of its schedule in (t_{k-1}, t_k] exactly as the in-process simulator does
(:func:`uav_tracking.sim.engine.sense`: the same draws in the same order, the target and the UAV
interpolated linearly between t_{k-1} and t_k, exact at a step time) and publishes them at once,
in step order, until the orchestrator announces the end of the mission on /mission/end. The
latency is the receiver's business: a ``uav_node`` holds a scan until the step it is delivered at
(:func:`~uav_tracking.core.radar.delivery_step`), as the simulator does.

Real time: at each truth message it senses, for every UAV with a state, the scans of its schedule
since the previous truth message (the target interpolated between the two truth messages, the
UAV where its newest state puts it) and publishes each ``measurement_latency`` later on the node
clock (wall time, or a replayed /clock with ``use_sim_time``).
"""
from __future__ import annotations

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import JointState

from ..core.radar import RadarModel, clutter_stream, measurement_stream, radar_scan, sensing_times_ns
from ..core.wire import seconds, step_stamp_ns
from ..sim.engine import sense
from . import convert, qos, topics
from .common import DropCounter, ReadyAnnouncer, declare_mission, exit_on_mission_end, run_node

KEEP = 50            # truth and state messages held per source
MAX_GAP_STEPS = 10   # real time: a longer gap between truth messages restarts the schedule
MAX_OUTBOX = 10_000  # real time: scans held for their latency at most


class RadarNode(Node):
    def __init__(self, **kwargs):
        super().__init__("radar_node", **kwargs)
        self.scenario, _, self.mode = declare_mission(self)
        self.drops = DropCounter(self)
        self.time_step_ns = step_stamp_ns(1, self.scenario.time_step)
        self.profiles = {u.profile.uav_id: u.profile for u in self.scenario.uavs}
        self.radars = {i: p.radar or RadarModel(p.noise) for i, p in self.profiles.items()}
        self.streams = {i: measurement_stream(self.scenario.seed, i) for i in self.profiles}
        self.clutter_streams = {i: clutter_stream(self.scenario.seed, i) for i in self.profiles}
        self.truth: dict[int, np.ndarray] = {}
        self.states = {i: {} for i in self.profiles}
        self.last_measured = {i: -1 for i in self.profiles}        # lockstep: last step sensed (ns)
        self.last_truth_ns: int | None = None                      # real time: previous truth message
        self.outbox: list[tuple[int, int, JointState]] = []        # real time: (publish at ns, uav, msg)
        self.scans_published = {i: 0 for i in self.profiles}
        self.publishers_ = {i: self.create_publisher(JointState, topics.uav_topic(i, "measurement"),
                                                     qos.MISSION_DATA) for i in self.profiles}
        self.create_subscription(Odometry, topics.TARGET_TRUTH, self.on_truth, qos.MISSION_DATA)
        if self.mode == "lockstep":
            needed = topics.expected_subscribers(len(self.profiles))["measurement"]
            self.ready = ReadyAnnouncer(self, [(p, needed) for p in self.publishers_.values()])
            exit_on_mission_end(self)
        elif any(radar.latency > 0.0 for radar in self.radars.values()):
            self.create_timer(0.01, self.flush_outbox)
        for i in self.profiles:
            self.create_subscription(Odometry, topics.uav_topic(i, "state"),
                                     lambda msg, i=i: self.on_state(i, msg), qos.MISSION_DATA)

    @staticmethod
    def _hold(buffer: dict, stamp_ns: int, value) -> None:
        buffer[stamp_ns] = value
        while len(buffer) > KEEP:
            del buffer[min(buffer)]

    def on_truth(self, msg):
        try:
            stamp_ns, position, _ = convert.odometry_to_truth(msg)
        except convert.Malformed as error:
            self.drops.drop(topics.TARGET_TRUTH, str(error))
            return
        if self.mode == "realtime":
            self.sense_realtime(stamp_ns, position)
            self._hold(self.truth, stamp_ns, position)
            return
        if stamp_ns % self.time_step_ns:
            self.drops.drop(topics.TARGET_TRUTH, "stamp not a multiple of the time step")
            return
        self._hold(self.truth, stamp_ns, position)
        for i in self.profiles:
            self.try_measure(i, stamp_ns)

    def on_state(self, i, msg):
        try:
            stamp_ns, state = convert.odometry_to_state(msg)
        except convert.Malformed as error:
            self.drops.drop(topics.uav_topic(i, "state"), str(error))
            return
        if self.mode == "lockstep" and stamp_ns % self.time_step_ns:
            self.drops.drop(topics.uav_topic(i, "state"), "stamp not a multiple of the time step")
            return
        self._hold(self.states[i], stamp_ns, state)
        if self.mode == "lockstep":
            self.try_measure(i, stamp_ns)

    # -- lockstep -----------------------------------------------------------------------------
    def try_measure(self, i, stamp_ns):
        if stamp_ns in self.truth and stamp_ns in self.states[i] and stamp_ns > self.last_measured[i]:
            self.measure(i, stamp_ns)

    def measure(self, i, stamp_ns):
        """The scans of UAV i's radar in (t_{k-1}, t_k], as :func:`engine.sense` senses them."""
        self.last_measured[i] = stamp_ns
        before_ns = stamp_ns - self.time_step_ns
        previous_truth, previous_state = self.truth.get(before_ns), self.states[i].get(before_ns)
        if stamp_ns > 0 and (previous_truth is None or previous_state is None):
            self.get_logger().warning(f"UAV {i} at {seconds(stamp_ns):.1f} s: no truth or state at the step "
                                      "before; scans between the steps placed at this step",
                                      throttle_duration_sec=5.0)
            previous_truth = previous_state = None
        scans = sense(self.radars[i], self.scenario.time_step, stamp_ns // self.time_step_ns,
                      self.truth[stamp_ns], self.states[i][stamp_ns], previous_truth, previous_state,
                      self.streams[i], self.clutter_streams[i])
        for _, sense_ns, detections, labels in scans:
            self.publishers_[i].publish(convert.measurement_to_msg(detections, sense_ns, i, labels))
            self.scans_published[i] += 1

    # -- real time ----------------------------------------------------------------------------
    def sense_realtime(self, stamp_ns, position):
        """Every UAV's scans since the previous truth message (the first: since one step before)."""
        after_ns, before = self.last_truth_ns, self.truth.get(self.last_truth_ns)
        if after_ns is not None and stamp_ns <= after_ns:
            return
        if after_ns is None or stamp_ns - after_ns > MAX_GAP_STEPS * self.time_step_ns or before is None:
            after_ns, before = stamp_ns - self.time_step_ns, None     # the first, or after a gap (a clock jump)
        self.last_truth_ns = stamp_ns
        for i, states in self.states.items():
            if not states:
                continue
            radar, uav_at = self.radars[i], states[max(states)][:2]
            for sense_ns in sensing_times_ns(radar, self.scenario.time_step, after_ns, stamp_ns):
                if before is None or sense_ns == stamp_ns:
                    target_at = position
                else:
                    fraction = (sense_ns - after_ns) / (stamp_ns - after_ns)
                    target_at = before + fraction * (position - before)
                detections, labels = radar_scan(radar, target_at, uav_at, self.streams[i], self.clutter_streams[i])
                msg = convert.measurement_to_msg(detections, sense_ns, i, labels)
                if radar.latency > 0.0 and len(self.outbox) < MAX_OUTBOX:
                    self.outbox.append((sense_ns + int(round(radar.latency * 1e9)), i, msg))
                elif radar.latency > 0.0:
                    self.drops.drop(topics.uav_topic(i, "measurement"), "too many scans held for their latency")
                else:
                    self.publishers_[i].publish(msg)
                    self.scans_published[i] += 1
        self.flush_outbox()

    def flush_outbox(self):
        """Publish the held scans whose delivery time (sensing + latency) has come on the node clock."""
        if not self.outbox:
            return
        now_ns = self.get_clock().now().nanoseconds
        due = [item for item in self.outbox if item[0] <= now_ns]
        self.outbox = [item for item in self.outbox if item[0] > now_ns]
        for _, i, msg in sorted(due, key=lambda item: item[0]):
            self.publishers_[i].publish(msg)
            self.scans_published[i] += 1


def main(args=None):
    return run_node(RadarNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
