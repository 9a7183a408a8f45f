"""vehicle_sim: one simulated fixed-wing UAV (eq. 1 in the wind), one process per UAV.

It obeys ``cmd_vel`` (geometry_msgs/TwistStamped, ``linear.x`` = airspeed u_v, ``angular.z`` =
turn rate u_omega, within eqs. 2-3) and publishes ``odom`` (nav_msgs/Odometry, REP 105), both in
its namespace (``<team>/uav<N>``). Anything that publishes odometry and obeys the command can
replace it (a flight-controller bridge, another simulator).

Lockstep: on ``/clock`` t_k it publishes the odometry at t_k: at t_0 the scenario's initial
state; later, once it holds the command stamped t_{k-1} (or after ``barrier_timeout`` s of wall
time, the newest command it holds), it flies that command over [t_{k-1}, t_k) and publishes. The
orchestrator's barrier thus includes the vehicle step: a UAV's control sequence at t_k follows
its odometry at t_k, which follows its command at t_{k-1}.

Real time: a timer every ``odom_period`` s on the node clock (sim time or wall time) flies the
newest command over the time elapsed since the previous tick, whatever it was (a late tick
integrates the whole gap), and publishes the odometry.

A UAV lost by the scenario's faults (``faults.lost_uavs``) stops at its loss time: no odometry
from then on, as the in-process simulator's lost vehicle.
"""
from __future__ import annotations

import time

import numpy as np
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

from ..core.faults import LinkModel
from ..core.inbox import hold
from ..core.vehicle import flight_start_ns
from ..core.wire import seconds, step_stamp_ns
from ..sim.engine import build_vehicle
from ..sim.scenario import ConfigError
from . import convert, qos, topics
from .common import (Diagnostics, DropCounter, FloodGuard, ReadyAnnouncer, SizeLimit, StampCheck, exit_on_mission_end,
                     ready_identity)
from .host import run_node
from .params import declare_tunable, declare_uav, mission_origin

MODES = ("lockstep", "realtime")


class VehicleSimNode(Node):
    barrier_timeout = property(lambda self: self.get_parameter("barrier_timeout").value)   # tunable

    def __init__(self, **kwargs):
        super().__init__("vehicle_sim", **kwargs)
        declare_tunable(self, "odom_period", 0.1, "real time: s between odometry messages (read-only)",
                        1e-3, 10.0, read_only=True)
        FloodGuard.declare(self)
        self.team, self.scenario, self.mode, self.uav_id, setup = declare_uav(self, "vehicle_sim", MODES,
                                                                              "the step's command")
        self.odom_period = float(self.get_parameter("odom_period").value)
        if not 0.0 < self.odom_period <= self.scenario.time_step:
            raise ConfigError(f"parameter odom_period: must be in (0, time_step = {self.scenario.time_step:g}] s, "
                              f"got {self.odom_period!r}")
        self.limits = setup.profile.limits
        self.vehicle = build_vehicle(self.scenario, setup)
        self.time_step_ns = step_stamp_ns(1, self.scenario.time_step)
        link = LinkModel(self.scenario.faults, self.scenario.seed, self.scenario.time_step)
        loss_step = link.loss_step(self.uav_id)
        self.loss_ns = None if loss_step is None else loss_step * self.time_step_ns   # mission time
        self.origin = mission_origin(self, self.time_step_ns)
        self.drops = DropCounter(self)
        self.flood = FloodGuard(self, self.mode, self.drops)      # real time: a flooded topic dropped unread
        self.stamps = StampCheck(self, self.scenario, self.mode, self.drops)
        self.finished = False
        self.commands: dict[int, np.ndarray] = {}        # stamp ns -> command
        self.newest: tuple[int, np.ndarray] | None = None
        self.flown_ns: int | None = None                  # the time the vehicle's state is at
        self.pending_ns: int | None = None                # lockstep: a clock waiting for its command
        self.pending_since = 0.0
        self.lost_logged = False

        self.pub_odom = self.create_publisher(Odometry, topics.uav_topic(self.uav_id, "odom", self.team),
                                              qos.MISSION_DATA, qos_overriding_options=qos.OVERRIDABLE)
        self.odometry_bytes = convert.vehicle_odometry_serializer(self.uav_id)   # its bytes (serialized.Layout)
        # Serialized, as every message a node takes (:class:`~.common.SizeLimit`).
        self.command_size = SizeLimit(convert.command_msg([0.0, 0.0], 0, self.uav_id), "a command")
        self.create_subscription(TwistStamped, topics.uav_topic(self.uav_id, "cmd_vel", self.team),
                                 self.flood.guarded(f"uav{self.uav_id}/cmd_vel", self.on_command), qos.MISSION_DATA, raw=True,
                                 qos_overriding_options=qos.OVERRIDABLE)
        if self.mode == "lockstep":
            clock = self.create_subscription(ClockMsg, topics.CLOCK, self.on_clock, qos.CLOCK)
            self.create_timer(0.05, self.check_timeout, clock=Clock(clock_type=ClockType.STEADY_TIME))
            needs = [(clock, 1)]
        else:
            self.create_timer(self.odom_period, self.on_tick)
            needs = []
        self.ready = ReadyAnnouncer(self, [(self.pub_odom, topics.expected_subscribers(
            len(self.scenario.uavs))["odom"]), *needs], ready_identity("vehicle_sim", self.uav_id), self.team)
        exit_on_mission_end(self, self.team)
        self.reported_drops = 0
        Diagnostics(self, f"vehicle{self.uav_id}", self.health_report)

    def health_report(self):
        """ERROR once lost; WARN when commands were dropped since the last report."""
        dropped, self.reported_drops = self.drops.total - self.reported_drops, self.drops.total
        if self.lost_logged:
            return 2, "lost (faults.lost_uavs)", {}
        state = {"x": f"{self.vehicle.state[0]:.1f}", "y": f"{self.vehicle.state[1]:.1f}",
                 "airspeed": f"{self.vehicle.state[3]:.2f}"}
        if dropped:
            return 1, f"{dropped} commands dropped", state
        return 0, "flying" if self.newest is not None else "cruising, no command yet", state

    def on_command(self, raw):
        try:
            stamp_ns, command = self.command_size.read_as(raw, convert.msg_to_command, self.uav_id, self.limits)
        except convert.Malformed as error:
            self.drops.drop(f"uav{self.uav_id}/cmd_vel", str(error))
            return
        if self.stamps.refused(f"uav{self.uav_id}/cmd_vel", stamp_ns):
            return
        if self.mode == "realtime" and self.newest is not None and stamp_ns < self.newest[0]:
            self.drops.drop(f"uav{self.uav_id}/cmd_vel", "stamp before the newest command (real time flies only the newest)")
            return
        hold(self.commands, stamp_ns, command, 50)
        if self.newest is None or stamp_ns >= self.newest[0]:
            self.newest = (stamp_ns, command)
        self.try_step()

    def lost(self, stamp_ns: int) -> bool:
        if self.loss_ns is None or self.origin.since_start(stamp_ns) < self.loss_ns:
            return False
        if not self.lost_logged:
            self.get_logger().warning(f"UAV {self.uav_id} is lost at {seconds(self.loss_ns):.1f} s "
                                      "(faults.lost_uavs): no odometry from now on")
            self.lost_logged = True
        return True

    def publish(self, stamp_ns: int) -> None:
        self.pub_odom.publish(self.odometry_bytes(self.vehicle.state,
                                                  self.vehicle.wind_at(seconds(self.origin.since_start(stamp_ns))), stamp_ns))

    def fly_to(self, stamp_ns: int, command) -> None:
        """Fly ``command`` from the vehicle's time to ``stamp_ns`` (after a jump of the clock, only
        its end: :func:`~uav_tracking.core.vehicle.flight_start_ns`)."""
        if self.flown_ns is not None:
            start_ns = flight_start_ns(self.flown_ns, stamp_ns, self.time_step_ns)
            if start_ns > self.flown_ns:
                self.get_logger().warning(f"the clock jumped {seconds(stamp_ns - self.flown_ns):.3g} s ahead: flying the "
                                          f"last {seconds(stamp_ns - start_ns):g} s of it", throttle_duration_sec=5.0)
                self.flown_ns = start_ns
        if self.flown_ns is not None and stamp_ns > self.flown_ns:
            self.vehicle.advance(command, seconds(self.origin.since_start(self.flown_ns)),
                                 seconds(stamp_ns - self.flown_ns))
        self.flown_ns = stamp_ns if self.flown_ns is None else max(self.flown_ns, stamp_ns)

    # -- lockstep -----------------------------------------------------------------------------
    def on_clock(self, msg):
        try:
            stamp_ns = convert.to_ns(msg.clock)
        except convert.Malformed as error:
            self.drops.drop(topics.CLOCK, str(error))
            return
        if stamp_ns % self.time_step_ns or (self.flown_ns is not None and stamp_ns <= self.flown_ns):
            return
        if self.stamps.refused(topics.CLOCK, stamp_ns):
            return
        if self.pending_ns is not None:           # the orchestrator moved on: fly what we hold
            self.finish(force=True)
        if self.lost(stamp_ns):
            return
        self.pending_ns = stamp_ns
        self.pending_since = time.monotonic()
        self.try_step()

    def try_step(self):
        if self.mode != "lockstep" or self.pending_ns is None:
            return
        if self.flown_ns is None or (self.pending_ns - self.time_step_ns) in self.commands:
            self.finish()

    def finish(self, force=False):
        stamp_ns, self.pending_ns = self.pending_ns, None
        if self.flown_ns is not None:
            wanted = self.commands.get(stamp_ns - self.time_step_ns)
            if wanted is None:
                wanted = self.newest[1] if self.newest is not None else self.limits.cruise_command()
            self.fly_to(stamp_ns, wanted)
        else:
            self.flown_ns = stamp_ns
        self.publish(stamp_ns)

    def check_timeout(self):
        if self.pending_ns is not None and time.monotonic() - self.pending_since > self.barrier_timeout:
            self.get_logger().warning(f"t = {seconds(self.pending_ns):.1f} s: no command stamped "
                                      f"{seconds(self.pending_ns - self.time_step_ns):.1f} s after "
                                      f"{self.barrier_timeout:.1f} s; flying the newest one held",
                                      throttle_duration_sec=5.0)
            self.finish(force=True)

    # -- real time ----------------------------------------------------------------------------
    def on_tick(self):
        stamp_ns = self.get_clock().now().nanoseconds
        if self.flown_ns is not None and stamp_ns <= self.flown_ns:
            return
        if self.lost(stamp_ns):
            return
        self.fly_to(stamp_ns, self.newest[1] if self.newest is not None else self.limits.cruise_command())
        self.publish(stamp_ns)

    def close(self):
        self.drops.log_summary()


def main(args=None):
    return run_node(VehicleSimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
