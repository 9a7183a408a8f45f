"""radar_node: every UAV's radar as it is (:class:`~uav_tracking.core.radar.RadarModel`): misses,
clutter, gross outliers, a range limit, its own schedule (period, phase) and latency.

One ``/uav<N>/measurement`` message per scan, stamped at its sensing time, holding all of the
scan's detections (none, one or several; see :mod:`.convert`), each UAV's draws from its own
streams seeded from (scenario seed, UAV id): :func:`measurement_stream` for the noise and
:func:`clutter_stream` for detection, outlier and clutter.

Each scan is what an airborne radar reports: range and bearing relative to the UAV's body x-axis
(REP 103), stamped at its sensing time, frame ``uav<N>/base_link``. The radar places the UAV by
its vehicle's odometry (``<team>/uav<N>/odom``), and measures a UAV only while that odometry is
fresh (no older than two sensing periods): a vehicle that has stopped reporting gets nothing.

Lockstep: for each UAV it waits for the target truth and that UAV's odometry at t_k, then senses
the scans of its schedule in (t_{k-1}, t_k] exactly as the in-process simulator does
(:func:`uav_tracking.sim.engine.sense`: the same draws in the same order, the target and the UAV
interpolated linearly between t_{k-1} and t_k, exact at a step time) and publishes them at once,
in step order, until the orchestrator announces the end of the mission on /mission/end. The
latency is the receiver's business: a ``uav_node`` holds a scan until the step it is delivered at
(:func:`~uav_tracking.core.radar.delivery_step`), as the simulator does.

Real time: a timer every ``sense_period`` s on the node clock senses, for every UAV, the scans of
its own schedule (``radar_period``, ``radar_phase``) that have come due: the target interpolated
between the truth messages around the sensing time (or carried by its velocity from the newest),
the UAV likewise from its odometry; each scan is published ``measurement_latency`` after its
sensing time on the node clock (sim time or wall time).
"""
from __future__ import annotations

from nav_msgs.msg import Odometry
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState

from ..core.inbox import carried, hold
from ..core.radar import RadarModel, clutter_stream, measurement_stream, radar_scan, sensing_times_ns
from ..core.wire import nanoseconds, seconds, step_stamp_ns
from ..sim.engine import radar_pose, sense
from ..sim.scenario import ConfigError
from . import convert, qos, topics
from .common import (Diagnostics, DropCounter, FloodGuard, ReadyAnnouncer, SizeLimit, StampCheck, exit_on_mission_end,
                     ready_identity)
from .host import run_node
from .params import declare_mission, declare_tunable, mission_origin

KEEP = 50            # truth and odometry messages held per source
MAX_OUTBOX = 10_000  # real time: scans held for their latency at most
MAX_CATCH_UP_STEPS = 10   # real time: a sensing pass looks this far back at most (a jump of the clock)


class RadarNode(Node):
    def __init__(self, **kwargs):
        super().__init__("radar_node", **kwargs)
        self.team = topics.team_of(self.get_namespace(), uav=False)
        declare_tunable(self, "sense_period", 0.1, "real time: s between sensing passes (read-only)",
                        1e-3, 10.0, read_only=True)
        FloodGuard.declare(self)
        self.scenario, _, self.mode = declare_mission(self, "radar_node")
        self.sense_period = float(self.get_parameter("sense_period").value)
        if not 0.0 < self.sense_period <= 10.0:
            raise ConfigError(f"parameter sense_period: must be in (0, 10] s, got {self.sense_period!r}")
        self.drops = DropCounter(self)
        self.flood = FloodGuard(self, self.mode, self.drops)      # real time: a flooded topic dropped unread
        self.stamps = StampCheck(self, self.scenario, self.mode, self.drops)
        self.time_step_ns = step_stamp_ns(1, self.scenario.time_step)
        self.profiles = {u.profile.uav_id: u.profile for u in self.scenario.uavs}
        self.radars = {i: p.radar or RadarModel(p.noise) for i, p in self.profiles.items()}
        self.streams = {i: measurement_stream(self.scenario.seed, i) for i in self.profiles}
        self.clutter_streams = {i: clutter_stream(self.scenario.seed, i) for i in self.profiles}
        self.truth: dict[int, tuple] = {}                          # stamp -> (position, velocity)
        self.poses = {i: {} for i in self.profiles}                # stamp -> (pose [x, y, heading], odometry)
        self.last_measured = {i: -1 for i in self.profiles}        # lockstep: last step sensed (ns)
        self.last_sensed = {i: None for i in self.profiles}        # real time: newest sensing time done
        self.outbox: list[tuple[int, int, bytes]] = []             # real time: (publish at ns, uav, scan)
        self.origin = mission_origin(self, self.time_step_ns)     # real time: the schedules' phases count from it
        self.scans_published = {i: 0 for i in self.profiles}
        self.publishers_ = {i: self.create_publisher(JointState, topics.uav_topic(i, "measurement", self.team),
                                                     qos.MISSION_DATA, qos_overriding_options=qos.OVERRIDABLE) for i in self.profiles}
        self.scan_bytes = {i: convert.measurement_serializer(i) for i in self.profiles}   # (serialized.Layout)
        # Serialized, as every message a node takes (:class:`~.common.SizeLimit`).
        self.truth_size = SizeLimit(convert.truth_to_odometry(np.zeros(2), np.zeros(2), 0), "a truth message")
        self.odom_sizes = {i: SizeLimit(convert.vehicle_odometry_msg(np.zeros(5), np.zeros(2), 0, i),
                                        "an odometry message") for i in self.profiles}
        self.create_subscription(Odometry, topics.team_topic(topics.TARGET_TRUTH, self.team),
                                 self.flood.guarded(topics.TARGET_TRUTH, self.on_truth),
                                 qos.MISSION_DATA, raw=True, qos_overriding_options=qos.OVERRIDABLE)
        needed = topics.expected_subscribers(len(self.profiles))["measurement"]
        self.ready = ReadyAnnouncer(self, [(p, needed) for p in self.publishers_.values()],
                                    ready_identity("radar_node"), self.team)
        if self.mode != "lockstep":
            self.create_timer(self.sense_period, self.sense_due)
        exit_on_mission_end(self, self.team)
        Diagnostics(self, "radar", self.health_report)
        for i in self.profiles:
            self.create_subscription(Odometry, topics.uav_topic(i, "odom", self.team),
                                     self.flood.guarded(topics.uav_topic(i, "odom"), lambda raw, i=i: self.on_odom(i, raw)),
                                     qos.MISSION_DATA, raw=True, qos_overriding_options=qos.OVERRIDABLE)

    def health_report(self):
        """WARN while a UAV's odometry is missing (it is not measured), else OK."""
        newest = {i: max(poses, default=None) for i, poses in self.poses.items()}
        known = [t for t in newest.values() if t is not None]
        stale = sorted(i for i, t in newest.items() if known and (t is None or max(known) - t > 2 * self.time_step_ns))
        values = {f"scans_uav{i}": n for i, n in self.scans_published.items()}
        if stale:
            return 1, f"no fresh odometry from UAV {', '.join(map(str, stale))}: not measured", values
        return 0, "sensing" if known else "waiting for odometry", values

    def on_truth(self, raw):
        try:
            stamp_ns, position, velocity = convert.odometry_to_truth(self.truth_size.read(raw))
        except convert.Malformed as error:
            self.drops.drop(topics.TARGET_TRUTH, str(error))
            return
        if self.mode == "lockstep" and stamp_ns % self.time_step_ns:
            self.drops.drop(topics.TARGET_TRUTH, "stamp not a multiple of the time step")
            return
        if self.stamps.refused(topics.TARGET_TRUTH, stamp_ns):
            return
        hold(self.truth, stamp_ns, (position, velocity), KEEP)
        if self.mode == "lockstep":
            for i in self.profiles:
                self.try_measure(i, stamp_ns)

    def on_odom(self, i, raw):
        topic = topics.uav_topic(i, "odom")
        try:
            stamp_ns, odometry = self.odom_sizes[i].read_as(raw, convert.msg_to_vehicle_odometry, i)
        except convert.Malformed as error:
            self.drops.drop(topic, str(error))
            return
        if self.mode == "lockstep" and stamp_ns % self.time_step_ns:
            self.drops.drop(topic, "stamp not a multiple of the time step")
            return
        if self.stamps.refused(topic, stamp_ns):
            return
        hold(self.poses[i], stamp_ns, (radar_pose(odometry), odometry), KEEP)
        if self.mode == "lockstep":
            self.try_measure(i, stamp_ns)

    # -- lockstep -----------------------------------------------------------------------------
    def try_measure(self, i, stamp_ns):
        if stamp_ns in self.truth and stamp_ns in self.poses[i] and stamp_ns > self.last_measured[i]:
            self.measure(i, stamp_ns)

    def measure(self, i, stamp_ns):
        """The scans of UAV i's radar in (t_{k-1}, t_k], as :func:`engine.sense` senses them."""
        self.last_measured[i] = stamp_ns
        before_ns = stamp_ns - self.time_step_ns
        previous_truth, previous_pose = self.truth.get(before_ns), self.poses[i].get(before_ns)
        if stamp_ns > 0 and (previous_truth is None or previous_pose is None):
            self.get_logger().warning(f"UAV {i} at {seconds(stamp_ns):.1f} s: no truth or odometry at the step "
                                      "before; scans between the steps placed at this step",
                                      throttle_duration_sec=5.0)
            previous_truth = previous_pose = None
        scans = sense(self.radars[i], self.scenario.time_step, stamp_ns // self.time_step_ns,
                      self.truth[stamp_ns][0], self.poses[i][stamp_ns][0],
                      None if previous_truth is None else previous_truth[0],
                      None if previous_pose is None else previous_pose[0],
                      self.streams[i], self.clutter_streams[i])
        for _, sense_ns, detections, labels in scans:
            self.publishers_[i].publish(self.scan_bytes[i](detections, sense_ns, labels))
            self.scans_published[i] += 1

    # -- real time ----------------------------------------------------------------------------
    def sense_due(self):
        """Every UAV's scans sensed since the last call, then the held scans whose time has come."""
        now_ns = self.get_clock().now().nanoseconds
        if self.truth:
            for i, radar in self.radars.items():
                after_ns = self.last_sensed[i]
                if after_ns is None or now_ns - after_ns > MAX_CATCH_UP_STEPS * self.time_step_ns:
                    after_ns = now_ns - self.time_step_ns          # the first call, or after a jump of the clock
                if now_ns <= after_ns:
                    continue
                self.last_sensed[i] = now_ns
                period_ns = nanoseconds(radar.period or self.scenario.time_step)
                for sense_ns in sensing_times_ns(radar, self.scenario.time_step, self.origin.since_start(after_ns),
                                                 self.origin.since_start(now_ns)):
                    self.sense_one(i, radar, self.origin.stamp_at(sense_ns), period_ns)
        self.flush_outbox(now_ns)

    def sense_one(self, i, radar, sense_ns, period_ns):
        poses = self.poses[i]
        newest = max(poses, default=None)
        if newest is None or newest < sense_ns - 2 * period_ns:
            return                                   # no fresh odometry: the UAV is not there to measure
        target_at = carried(self.truth, sense_ns, lambda value: value[0], lambda value: value[1])
        uav = carried(poses, sense_ns, lambda value: value[0], lambda value: value[1].world_rates())
        detections, labels = radar_scan(radar, target_at, uav[:2], self.streams[i], self.clutter_streams[i],
                                        heading=float(uav[2]))
        msg = self.scan_bytes[i](detections, sense_ns, labels)
        if radar.latency <= 0.0:
            self.publishers_[i].publish(msg)
            self.scans_published[i] += 1
        elif len(self.outbox) < MAX_OUTBOX:
            self.outbox.append((sense_ns + nanoseconds(radar.latency), i, msg))
        else:
            self.drops.drop(topics.uav_topic(i, "measurement"), "too many scans held for their latency")

    def flush_outbox(self, now_ns):
        """Publish the held scans whose delivery time (sensing + latency) has come on the node clock."""
        if not self.outbox:
            return
        due = [item for item in self.outbox if item[0] <= now_ns]
        self.outbox = [item for item in self.outbox if item[0] > now_ns]
        for _, i, msg in sorted(due, key=lambda item: item[0]):
            self.publishers_[i].publish(msg)
            self.scans_published[i] += 1

    def close(self):
        self.drops.log_summary()


def main(args=None):
    return run_node(RadarNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
