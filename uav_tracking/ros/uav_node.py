"""uav_node: one UAV's autonomy (its :class:`UavAgent`), one process per UAV, in ``<team>/uav<N>``.

It never integrates an airframe: it reads its vehicle's state from ``odom`` (nav_msgs/Odometry,
REP 105; :mod:`.vehicle_sim` or a real vehicle) and commands it on ``cmd_vel``
(geometry_msgs/TwistStamped: airspeed u_v, turn rate u_omega, within eqs. 2-3), beside its
control sequence. Its own topics are relative to its namespace; its neighbours' are those of the
same team (``<team>/uav<M>/...``).

Lockstep mode (default): at its vehicle's odometry stamped t_k it takes its state x_k (the wind
estimate updated) and publishes it on ``state``. Its radar's schedule is in the scenario
(``profile.radar``: period, phase, latency), so it knows which scans are delivered at step k
(:class:`~uav_tracking.core.inbox.ScanBuffer`). Once it holds each of them (a scan that
detected nothing is a message too) it runs its local track on them in stamp order
(``UavAgent.observe``, exactly as the in-process simulator does) and publishes the local
estimate (tentative or not; "no estimate" when it has none at t_k); once it holds every
neighbour's state and local estimate at t_k and control sequence from t_{k-1} (or after
``barrier_timeout`` s of wall time) it fuses, plans and publishes its control sequence and its
command stamped t_k. It exits when the orchestrator announces the end of the mission.

Real-time mode: a timer every Ts on the node clock (sim time or wall time) does the same with the
newest data it has, never waiting: its state is the newest odometry (at most ``odom_timeout`` s
old, else it reports no vehicle state and commands nothing) carried forward to now by eq. (1)
under the command in force; the scans that have arrived, stamped at or before now, in stamp
order (late ones re-filtered by the tracker). A node started mid-mission (a restart) resumes
from its vehicle's odometry and, until its own track is confirmed, takes the newest fused
estimate a neighbour publishes.

Estimate-only mode (open-loop replay): no vehicle command and no planner; the UAV's recorded
odometry and scans drive its local track (exactly the inputs it had), which publishes
``estimate/local``. At an odometry stamped at a step t_k it waits for the scans delivered at k
(as lockstep; it goes on without them once two newer odometry messages are in); at any other
stamp it takes the scans that have arrived.

Usage: ``uav_node --ros-args -r __ns:=/uav1 --params-file config/paper_2uav.yaml``

Over 400 lines because it adapts one agent to ROS in three run modes (lockstep, real time,
open-loop replay); their bookkeeping lives in ROS-free classes (core/inbox.py, core/health.py).
"""
from __future__ import annotations

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry, Path
from rosgraph_msgs.msg import Clock as ClockMsg
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from ..core.agent import NeighbourReport, UavAgent
from ..core.estimation import TargetEstimate
from ..core.faults import LinkModel
from ..core.health import UavHealth
from ..core.inbox import NeighbourInbox, ScanBuffer, hold
from ..core.vehicle import carried_forward
from ..core.radar import RadarModel
from ..core.wire import max_scan_detections, nanoseconds, seconds, step_stamp_ns
from . import convert, qos, topics, visualisation
from .bag_options import DEFAULT_VISUALISATION_PERIOD, VISUALISATION_ONLY, PeriodSlots
from .common import (Diagnostics, DropCounter, FloodGuard, ReadyAnnouncer, SizeLimit, StampCheck, exit_on_mission_end,
                     log_events, ready_identity, sequence_size_limit)
from .host import lose, run_node
from .params import declare_tunable, declare_uav, mission_origin

MODES = ("lockstep", "realtime", "estimate_only")


class UavNode(Node):
    barrier_timeout = property(lambda self: self.get_parameter("barrier_timeout").value)   # tunable

    def __init__(self, **kwargs):
        super().__init__("uav_node", **kwargs)
        declare_tunable(self, "visualisation_period", DEFAULT_VISUALISATION_PERIOD,
                        f"s of mission time between published {'/'.join(VISUALISATION_ONLY)} messages (0: every "
                        "step; the recorder keeps one per bag_visualisation_period; read-only)", 0.0, 1e6,
                        read_only=True)
        declare_tunable(self, "odom_timeout", 0.0, "real time: odometry older than this (s) is no vehicle state "
                        "(0: two time steps; read-only)", 0.0, 3600.0, read_only=True)
        FloodGuard.declare(self)
        self.team, self.scenario, self.mode, self.uav_id, setup = declare_uav(self, "uav_node", MODES,
                                                                              "a step's inputs")
        # Real time: odometry older than this is no vehicle state (0: two planning steps).
        self.odom_timeout_ns = nanoseconds(float(self.get_parameter("odom_timeout").value)
                                           or 2.0 * self.scenario.time_step)
        self.agent = UavAgent(setup.profile, self.scenario.team, self.scenario.agent)
        period = self.get_parameter("visualisation_period").value
        self.marker_slots, self.path_slots = PeriodSlots(period), PeriodSlots(period)   # as the recorder: per topic
        self.visuals = visualisation.Visuals(self.uav_id, self.scenario.standoff_radius)
        self.model = self.scenario.agent.estimator.model
        # What it publishes every step, as the bytes rclpy would send (serialized.Layout): a tenth
        # of the cost of building and publishing the messages.
        self.state_bytes, self.estimate_bytes = convert.state_serializer(self.uav_id), convert.estimate_serializer(self.model)
        self.sequence_bytes, self.command_bytes = (convert.sequence_serializer(self.uav_id),
                                                   convert.command_serializer(self.uav_id))
        self.limits = setup.profile.limits
        self.state: np.ndarray | None = None     # lockstep: x_k of the step being worked on
        self.odom: tuple[int, np.ndarray] | None = None   # real time: newest (stamp, state) from odom
        self.command = self.limits.cruise_command()   # the command in force
        self.time_step_ns = step_stamp_ns(1, self.scenario.time_step)
        self.radar = setup.profile.radar or RadarModel(setup.profile.noise)
        self.max_detections = max_scan_detections(self.radar.clutter_rate)   # a larger scan is dropped unread
        self.scan_size = SizeLimit(convert.measurement_to_msg(np.zeros((self.max_detections, 2)), 0, self.uav_id,
                                                              np.ones(self.max_detections, dtype=bool)),
                                   f"a scan of {self.max_detections} detections")
        self.scans = ScanBuffer(self.radar, self.scenario.time_step, self.scenario.agent.estimator.oos_window)
        self.neighbours = [u.profile.uav_id for u in self.scenario.uavs if u.profile.uav_id != self.uav_id]
        self.sequence_sizes = {j: sequence_size_limit(self.agent.horizon, j) for j in self.neighbours}
        self.odom_size = SizeLimit(convert.vehicle_odometry_msg(np.zeros(5), np.zeros(2), 0, self.uav_id),
                                   "an odometry message")
        self.state_size = SizeLimit(convert.state_to_odometry(np.zeros(5), 0, self.uav_id), "a UAV state")
        dim = self.scenario.agent.estimator.model.dim
        self.estimate_size = SizeLimit(convert.estimate_to_msg(TargetEstimate(0.0, np.zeros(dim), np.eye(dim)),
                                                               self.scenario.agent.estimator.model, 0),
                                       "a target estimate")
        self.link = LinkModel(self.scenario.faults, self.scenario.seed, self.scenario.time_step)
        self.loss_step = self.link.loss_step(self.uav_id)
        self.origin = mission_origin(self, self.time_step_ns)    # the scenario's fault times count from it
        # What this UAV holds of each neighbour, by the same rule as the simulator.
        self.inbox = NeighbourInbox(self.link, self.uav_id, self.neighbours, self.scenario.time_step)
        self.drops = DropCounter(self)
        self.flood = FloodGuard(self, self.mode, self.drops)
        self.stamps = StampCheck(self, self.scenario, self.mode, self.drops)
        self.finished = False
        self.health = UavHealth(self.uav_id, self.neighbours, self.scenario.agent.neighbour_max_age,
                                self.scenario.agent.planner.max_iterations)
        self.diagnostics = Diagnostics(self, f"uav{self.uav_id}", self.health_report)

        own = lambda name: topics.uav_topic(self.uav_id, name, self.team)  # noqa: E731
        link = qos.inter_uav(self.scenario, self.mode, self.get_logger())     # the radio links
        self.pub_state = self.create_publisher(Odometry, own("state"), link, qos_overriding_options=qos.OVERRIDABLE)
        self.pub_local = self.create_publisher(JointState, own("estimate/local"), link, qos_overriding_options=qos.OVERRIDABLE)
        self.pub_fused = self.create_publisher(JointState, own("estimate/fused"), link, qos_overriding_options=qos.OVERRIDABLE)
        self.pub_sequence = self.create_publisher(JointTrajectory, own("control_sequence"), link, qos_overriding_options=qos.OVERRIDABLE)
        self.pub_command = self.create_publisher(TwistStamped, own("cmd_vel"), qos.MISSION_DATA, qos_overriding_options=qos.OVERRIDABLE)
        self.pub_path = self.create_publisher(Path, own("predicted_path"), qos.VISUALISATION)
        self.pub_markers = self.create_publisher(MarkerArray, own("markers"), qos.VISUALISATION)
        # The per-step figures the analysis reads (not /diagnostics, which says how the UAV is).
        self.pub_report = self.create_publisher(DiagnosticArray, own("step_report"), qos.VISUALISATION)

        self.latest_fused = {j: None for j in self.neighbours}      # real time: newest fused estimate
        self.pending_ns: int | None = None       # lockstep: step being worked on
        self.pending_since = 0.0
        self.estimated = False
        self.last_step_ns = -1                   # lockstep: newest step started; real time: newest tick
        self.planned_steps = 0
        self.radio_losses = 0                    # real time: neighbour messages the link faults lost
        self.latencies: list[float] = []

        # Every message arrives serialized (:class:`~.common.SizeLimit`): one too large is dropped
        # before it is read, and the rest is read by rosbags, 4-5 times faster than rclpy.
        # In real time a topic flooded beyond max_messages_per_second is dropped unread (FloodGuard).
        guarded = self.flood.guarded
        self.create_subscription(JointState, own("measurement"), guarded("measurement", self.on_measurement),
                                 qos.MISSION_DATA, raw=True, qos_overriding_options=qos.OVERRIDABLE)
        self.create_subscription(Odometry, own("odom"), guarded("odom", self.on_odom), qos.MISSION_DATA, raw=True,
                                 qos_overriding_options=qos.OVERRIDABLE)
        for j in self.neighbours:
            theirs = lambda name, j=j: topics.uav_topic(j, name, self.team)  # noqa: E731
            self.create_subscription(Odometry, theirs("state"),
                                     guarded(f"uav{j}/state", lambda raw, j=j: self.on_neighbour_state(j, raw)),
                                     link, raw=True, qos_overriding_options=qos.OVERRIDABLE)
            self.create_subscription(JointState, theirs("estimate/local"),
                                     guarded(f"uav{j}/estimate/local",
                                             lambda raw, j=j: self.on_neighbour_estimate(j, raw)),
                                     link, raw=True, qos_overriding_options=qos.OVERRIDABLE)
            self.create_subscription(JointTrajectory, theirs("control_sequence"),
                                     guarded(f"uav{j}/control_sequence",
                                             lambda raw, j=j: self.on_neighbour_sequence(j, raw)),
                                     link, raw=True, qos_overriding_options=qos.OVERRIDABLE)
            if self.mode == "realtime":
                self.create_subscription(JointState, theirs("estimate/fused"),
                                         guarded(f"uav{j}/estimate/fused", lambda raw, j=j: self.on_neighbour_fused(j, raw)),
                                         link, raw=True, qos_overriding_options=qos.OVERRIDABLE)
        if self.mode != "estimate_only":
            needs = topics.expected_subscribers(len(self.scenario.uavs), self.mode)
            self.ready = ReadyAnnouncer(self, [
                (self.pub_state, needs["state"]), (self.pub_local, needs["estimate/local"]),
                (self.pub_sequence, needs["control_sequence"]), (self.pub_fused, needs["estimate/fused"]),
                (self.pub_command, needs["cmd_vel"]),
                (self.pub_path, needs["predicted_path"]), (self.pub_markers, needs["markers"]),
                (self.pub_report, needs["step_report"])], ready_identity("uav_node", self.uav_id), self.team)
        if self.mode == "lockstep":
            self.create_timer(0.05, self.check_timeout, clock=Clock(clock_type=ClockType.STEADY_TIME))
            if self.loss_step is not None:   # its vehicle reports nothing from the loss on: it dies on /clock
                self.create_subscription(ClockMsg, topics.CLOCK, self.on_clock_of_a_lost_uav, qos.CLOCK)
        elif self.mode == "realtime":
            self.create_timer(self.scenario.time_step, self.on_tick)
        else:
            self.recorded_states: dict[int, np.ndarray] = {}
        exit_on_mission_end(self, self.team)
        self.get_logger().info(f"UAV {self.uav_id} ready: {self.scenario.method}, {self.mode}, "
                               f"neighbours {self.neighbours}")

    # -- incoming messages ----------------------------------------------------------------------
    def _convert(self, topic, function, msg):
        try:
            return function(msg)
        except convert.Malformed as error:
            self.drops.drop(topic, str(error))
            return None

    def _read(self, topic, size, conversion, raw, *args):
        """``conversion(message, *args)`` of a raw message read within its size limit (shared with
        the process's other nodes: :meth:`.SizeLimit.read_as`); None (dropped and counted) if it is
        too large, does not deserialize or is malformed."""
        return self._convert(topic, lambda r: size.read_as(r, conversion, *args), raw)

    def _read_estimate(self, topic, raw):
        """(stamp ns, estimate or None) of a neighbour's local or fused estimate, or None (dropped)."""
        return self._read(topic, self.estimate_size, convert.msg_to_stamped_estimate, raw, self.model)

    def on_measurement(self, raw):
        msg = self._convert("measurement", self.scan_size.read, raw)
        out = None if msg is None else self._convert(
            "measurement", lambda m: convert.msg_to_measurement(m, self.max_detections), msg)
        if out is None:
            return
        stamp_ns, detections, labels = out
        if self.stamps.refused("measurement", stamp_ns):
            return
        if msg.header.frame_id != f"uav{self.uav_id}/base_link":
            self.drops.drop("measurement", f"frame {msg.header.frame_id!r}, expected 'uav{self.uav_id}/base_link'")
            return
        refusal = self.scans.refusal(stamp_ns, self.last_step_ns if self.mode == "lockstep" else None)
        if refusal is not None:
            self.drops.drop("measurement", refusal)
            return
        self.scans.add(stamp_ns, detections, labels)
        if self.mode == "estimate_only":
            self._estimate_from_recording()
        else:
            self.try_lockstep()

    def on_odom(self, raw):
        out = self._read("odom", self.odom_size, convert.msg_to_vehicle_odometry, raw, self.uav_id)
        if out is None:
            return
        stamp_ns, odometry = out
        if self.stamps.refused("odom", stamp_ns):
            return
        if self.mode == "estimate_only":
            self.on_own_recorded_odometry(stamp_ns, odometry)
            return
        if self.mode == "lockstep":
            self.start_step(stamp_ns, odometry)
            return
        if self.odom is not None and stamp_ns <= self.odom[0]:
            self.drops.drop("odom", "stamp not after the newest odometry")
            return
        state = self.agent.vehicle_state(odometry)
        if state is not None:
            self.odom = (stamp_ns, state)
            self.agent.note_pose(seconds(stamp_ns), state)     # scans sensed between ticks are placed here

    def on_neighbour_state(self, j, raw):
        out = self._read(f"uav{j}/state", self.state_size, convert.odometry_to_state, raw, j)   # j's, named so
        if out is not None and not self.stamps.refused(f"uav{j}/state", out[0]) and not self.radio_lost(j, "state", out[0]):
            self.health.heard(j, seconds(out[0]))
            self.inbox.add("state", j, out[0], out[1])
            self.try_lockstep()

    def radio_lost(self, j, kind, stamp_ns) -> bool:
        """Real time: the scenario's link faults (``faults.link_drop_probability``, outages) lose
        this message on the radio, by the same draw as lockstep's (counted apart from drops)."""
        if self.mode != "realtime" or not self.scenario.faults.active:
            return False
        sent_step = self.origin.since_start(stamp_ns) // self.time_step_ns
        if sent_step < 0:
            return False                 # sent before the mission's start (wall time): no faults yet
        lost = self.link.dropped(j, self.uav_id, kind, sent_step)
        self.radio_losses += int(lost)
        return lost

    def on_neighbour_estimate(self, j, raw):
        topic = f"uav{j}/estimate/local"
        out = self._read_estimate(topic, raw)
        if out is None:
            return
        stamp_ns, estimate = out             # estimate None: j had none at this stamp; held so, as the simulator
        if self.stamps.refused(topic, stamp_ns) or self.radio_lost(j, "estimate", stamp_ns):
            return
        self.inbox.add("estimate", j, stamp_ns, estimate)
        self.try_lockstep()

    def on_neighbour_sequence(self, j, raw):
        out = self._read(f"uav{j}/control_sequence", self.sequence_sizes[j],   # the orchestrator's barrier applies the same rule
                         convert.msg_to_sequence, raw, j, self.agent.horizon)
        if out is None:
            return
        stamp_ns, sequence, direction, claim = out
        if self.stamps.refused(f"uav{j}/control_sequence", stamp_ns) or self.radio_lost(j, "sequence", stamp_ns):
            return
        self.inbox.add("sequence", j, stamp_ns, (sequence, direction, claim))
        self.try_lockstep()

    # -- lockstep -----------------------------------------------------------------------------
    def start_step(self, stamp_ns, odometry):
        """The vehicle's odometry at t_k starts step k (the orchestrator published /clock t_k)."""
        if stamp_ns <= self.last_step_ns:
            self.drops.drop("odom", "stamp not after the current step")
            return
        if stamp_ns % self.time_step_ns:
            self.drops.drop("odom", "stamp not a multiple of the time step")
            return
        state = self.agent.vehicle_state(odometry)
        if state is None:
            self.drops.drop("odom", "malformed odometry")
            return
        self.last_step_ns = stamp_ns
        self.check_loss(stamp_ns)
        if self.pending_ns is not None:           # the orchestrator moved on: finish with what we have
            self.get_logger().warning(f"step {seconds(self.pending_ns):.1f} s not complete at the next "
                                      "step; planning with the data at hand")
            self.finish_step(force=True)
        self.state = state
        self.pending_ns = stamp_ns
        self.pending_since = time.monotonic()
        self.estimated = False
        self.pub_state.publish(self.state_bytes(self.state, stamp_ns))
        self.try_lockstep()

    def check_loss(self, stamp_ns):
        """A UAV of ``faults.lost_uavs`` is lost at its loss time (mission time): nothing more runs
        (:func:`~.host.lose`: alone in its process, the node kills it)."""
        mission_ns = self.origin.since_start(stamp_ns)
        if self.loss_step is not None and mission_ns >= self.loss_step * self.time_step_ns:
            self.get_logger().warning(f"UAV {self.uav_id} is lost at {seconds(mission_ns):.1f} s (faults.lost_uavs)")
            lose(self)

    def on_clock_of_a_lost_uav(self, msg):
        stamp_ns = self._convert(topics.CLOCK, lambda m: convert.to_ns(m.clock), msg)
        if stamp_ns is not None and not self.stamps.refused(topics.CLOCK, stamp_ns):
            self.check_loss(stamp_ns)

    def check_timeout(self):
        if self.pending_ns is not None and time.monotonic() - self.pending_since > self.barrier_timeout:
            missing = self.missing_inputs()
            self.inbox.waited_out(missing)
            self.get_logger().warning(f"step {seconds(self.pending_ns):.1f} s: no {', '.join(missing)} after "
                                      f"{self.barrier_timeout:.1f} s; going on without",
                                      throttle_duration_sec=5.0)
            self.finish_step(force=True)

    def missing_inputs(self) -> list[str]:
        k_ns = self.pending_ns
        own = [] if self.estimated else [f"own scan sensed at {seconds(s):g} s" for s in self.scans.missing(k_ns)]
        return own + self.inbox.missing(k_ns)

    def try_lockstep(self):
        if self.mode != "lockstep" or self.pending_ns is None:
            return
        if not self.estimated and self.scans.complete(self.pending_ns):
            self.run_estimate(self.pending_ns)
        if self.estimated and not self.inbox.missing_keys(self.pending_ns):
            self.finish_step()

    def run_estimate(self, stamp_ns):
        """The local track at t_k on the scans delivered by then; the local estimate as the simulator
        sends it: the agent's estimate if it is stamped t_k (tentative or not), else "none"."""
        estimate = self.agent.observe(seconds(stamp_ns), self.scans.take_delivered(stamp_ns), self.state)
        self.estimated = True
        if estimate is not None and estimate.stamp == seconds(stamp_ns):
            self.pub_local.publish(self.estimate_bytes(estimate, stamp_ns))
        else:
            self.pub_local.publish(convert.no_estimate_msg(stamp_ns))

    def finish_step(self, force=False):
        k_ns = self.pending_ns
        if not self.estimated:
            self.run_estimate(k_ns)           # without the scans that did not come
        reports = self.inbox.take_step(k_ns, lambda step: seconds(step * self.time_step_ns))
        self.pending_ns = None
        self.plan_and_publish(k_ns, self.state, reports)

    # -- real time ----------------------------------------------------------------------------
    def on_neighbour_fused(self, j, raw):
        topic = f"uav{j}/estimate/fused"
        out = self._read_estimate(topic, raw)
        if out is None or out[1] is None or self.stamps.refused(topic, out[0]):
            return
        estimate = out[1]
        if self.latest_fused[j] is None or estimate.stamp > self.latest_fused[j].stamp:
            self.latest_fused[j] = estimate

    def state_now(self, stamp_ns):
        """The newest odometry's state carried forward to ``stamp_ns`` by eq. (1) under the command in
        force (and the wind this UAV uses), or None if there is none at most ``odom_timeout`` old."""
        if self.odom is None or stamp_ns - self.odom[0] > self.odom_timeout_ns:
            return None
        odom_ns, state = self.odom
        return carried_forward(state, self.command, self.limits, seconds(max(0, stamp_ns - odom_ns)),
                               self.agent.wind.estimate)

    def on_tick(self):
        stamp_ns = self.get_clock().now().nanoseconds
        if stamp_ns <= self.last_step_ns:
            return
        self.last_step_ns = stamp_ns
        self.check_loss(stamp_ns)
        state = self.state_now(stamp_ns)
        if state is None:
            self.get_logger().error(f"UAV {self.uav_id}: no vehicle state (no odometry in the last "
                                    f"{seconds(self.odom_timeout_ns):g} s); commanding nothing",
                                    throttle_duration_sec=5.0)
            self.health.step(seconds(stamp_ns), has_vehicle=False, has_estimate=self.agent.local_estimate is not None)
            log_events(self, self.health.take_events())
            return
        self.pub_state.publish(self.state_bytes(state, stamp_ns))
        # The scans that have arrived, sensed by now, in stamp order (the agent places each one
        # between the poses it remembers and re-filters late ones).
        self.agent.observe(seconds(stamp_ns), self.scans.take_sensed_by(stamp_ns), state)
        if self.agent.local_estimate is not None:
            self.pub_local.publish(self.estimate_bytes(self.agent.local_estimate,
                                                     nanoseconds(self.agent.local_estimate.stamp)))
        reports = [NeighbourReport(                 # the newest of everything, with its age
            j, state, estimate, None if latest is None else latest[1], 0 if latest is None else latest[2],
            None if latest is None else latest[3], state_stamp=None if state_ns is None else seconds(state_ns),
            sequence_stamp=None if latest is None else seconds(latest[0]))
            for j, state_ns, state, estimate, latest in self.inbox.newest(stamp_ns)]
        fused = [e for e in self.latest_fused.values() if e is not None and e.stamp <= seconds(stamp_ns)]
        self.plan_and_publish(stamp_ns, state, reports,
                              max(fused, key=lambda e: e.stamp) if fused else None)

    # -- estimate only (open-loop replay) -----------------------------------------------------
    def on_own_recorded_odometry(self, stamp_ns, odometry):
        state = self.agent.vehicle_state(odometry)
        if state is not None:
            hold(self.recorded_states, stamp_ns, state, 200)
            self._estimate_from_recording()

    def _estimate_from_recording(self):
        """Each recorded state in stamp order: at a step stamp once its due scans are in (or two newer
        states are: the replay lost them), elsewhere with the scans that have arrived."""
        while self.recorded_states:
            stamp_ns = min(self.recorded_states)
            on_step = stamp_ns % self.time_step_ns == 0
            if on_step and len(self.recorded_states) < 3 and not all(
                    s in self.scans or s <= self.scans.last_taken_ns for s in self.scans.due(stamp_ns)):
                return
            state = self.recorded_states.pop(stamp_ns)
            scans = (self.scans.take_delivered(stamp_ns) if on_step else self.scans.take_sensed_by(stamp_ns))
            estimate = self.agent.observe(seconds(stamp_ns), scans, state)
            if estimate is not None and estimate.stamp == seconds(stamp_ns):
                self.pub_local.publish(self.estimate_bytes(estimate, stamp_ns))

    # -- output -------------------------------------------------------------------------------
    def plan_and_publish(self, stamp_ns, state, reports, fallback=None):
        started = time.perf_counter()
        decision = self.agent.decide(seconds(stamp_ns), state, reports, fallback=fallback)
        self.latencies.append(time.perf_counter() - started)
        if decision.fused is not None:
            self.pub_fused.publish(self.estimate_bytes(decision.fused, stamp_ns))
            if self.marker_slots.due(stamp_ns):
                self.pub_markers.publish(self.visuals.markers_bytes(decision.fused.position(self.model), stamp_ns))
        if self.path_slots.due(stamp_ns):
            self.pub_path.publish(self.visuals.path_bytes(decision.predicted_path, stamp_ns, self.time_step_ns))
        self.pub_report.publish(convert.diagnostics_bytes(self.uav_id, decision, self.agent.rejected,
                                                              self.drops.total, stamp_ns,
                                                              self.agent.tracking_summary()))
        self.pub_sequence.publish(self.sequence_bytes(decision.sequence, decision.orbit_direction, stamp_ns,
                                                      self.time_step_ns, decision.orbit_claim_time))
        counts = self.agent.tracker.counts
        self.health.step(seconds(stamp_ns), True, decision.fused is not None, decision.iterations,
                         {"gated": counts.gated, "misses": counts.misses})
        log_events(self, self.health.take_events())
        self.command = self.limits.clip(decision.command)     # always within eqs. (2)-(3)
        self.pub_command.publish(self.command_bytes(self.command, stamp_ns))
        self.planned_steps += 1

    def health_report(self):
        report = self.health.report()
        return report.level, report.message, dict(report.values, dropped_messages=self.drops.total,
                                                    planned_steps=self.planned_steps)

    def close(self):
        if self.latencies:
            ms = 1e3 * np.array(self.latencies)
            self.get_logger().info(f"planner latency over {len(ms)} steps: median {np.median(ms):.3f} ms, "
                                   f"p99 {np.percentile(ms, 99):.3f} ms, max {ms.max():.3f} ms")
        self.drops.log_summary()
        if self.radio_losses:
            self.get_logger().info(f"neighbour messages lost on the radio (the scenario's link faults): "
                                   f"{self.radio_losses}")


def main(args=None):
    return run_node(UavNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
