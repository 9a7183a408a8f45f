"""orchestrator: owns /clock and records every topic of its team into a rosbag2 MCAP bag.

Lockstep: it publishes the scenario (latched), waits until every node has announced on
/mission/ready, by role and UAV id (``uav_node 2``, ``vehicle_sim 2``, ``radar_node``,
``target_sim``, whatever the node names), that its publishers are matched (and its own /clock has
its subscribers), then publishes /clock t_0 and advances to t_{k+1} once every UAV has published
its control sequence stamped t_k (each vehicle flies its command of t_k when it has it and
publishes its odometry at t_{k+1}, which starts the UAV's next step; once every UAV is lost, the
target's truth of t_k paces the clock instead). The barrier hears only a
sequence its neighbours would take (:func:`.convert.msg_to_sequence`: frame, joints, horizon
points, finite values); any other is recorded all the same, and dropped and counted. A UAV still missing after
``barrier_timeout`` s of wall time is logged and skipped; one silent twice in a row is no longer
waited for, and is waited for again as soon as a control sequence of the current step comes from
it (a restarted ``uav_node`` rejoins so; :class:`~uav_tracking.core.barrier.StepBarrier` keeps
this bookkeeping apart from ROS). After the last step it waits (at most
``drain_timeout`` s) for every UAV's last diagnostics, then closes the bag.

Real time: it publishes /clock free-running at ``clock_rate`` times real time (no barrier; every
node runs on its own timers on that clock) and records until the clock has run the mission's
duration; with ``clock_rate`` 0 it publishes no clock and records on its node clock (wall time,
or a replayed /clock, whose end also ends the recording). On wall time the mission's t = 0 is
``mission_start`` (this node's start if unset), which the recorded scenario keeps.

However it ends (mission over, discovery failed, interrupted), it announces the end on the
latched ``/mission/end`` (std_msgs/String, the reason), on which every node exits 0, and waits
briefly for every subscriber to acknowledge it. Its closing summary gives, per UAV, the steps
whose control sequence it never received (lost, silent, late or malformed) and the barrier
timeouts, then the messages it dropped from the barrier, by reason.

Every topic is recorded through a raw subscription: the bytes go to the bag untouched, logged at
the time they were received on the recording clock (lockstep: the step's time), under their
names relative to the team namespace, and with the QoS its publishers offer (``topic_qos``). The chunks are
compressed (``bag_compression``: zstd or none) and the visualisation topics recorded once per
``bag_visualisation_period`` s of mission time (0: every message). At its close in lockstep it logs
its process's CPU from step 0's clock to the last step (:data:`STEPS_CPU_LINE`, read by ``bench --ros``).

Over 400 lines because it is the mission's clock, barrier, recorder, drain and end in both run
modes; the bookkeeping that needs no ROS lives in core/barrier.py and ros/bag.py.
"""
from __future__ import annotations

from pathlib import Path
import sys
import time

from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock as ClockMsg
from rosbags.rosbag2 import WriterError
from std_msgs.msg import String

from ..core.barrier import StepBarrier
from ..core.faults import LinkModel
from ..core.wire import MissionOrigin, header_stamp_ns, nanoseconds, seconds, step_stamp_ns
from ..sim.rcl_yaml import dump_parameters
from ..sim.scenario import ConfigError
from . import convert, qos, topics
from .bag import BagRecorder
from .bag_options import COMPRESSIONS, DEFAULT_COMPRESSION, DEFAULT_VISUALISATION_PERIOD, VISUALISATION_ONLY
from .common import Diagnostics, DropCounter, FloodGuard, ready_identity, sequence_size_limit
from .host import run_node
from .params import declare_mission, declare_tunable, mission_origin

VISUAL_TOPICS = ("predicted_path", "markers", "step_report")
STEPS_CPU_LINE = "CPU of this process from step 0 to the last step:"
CLOCK_PERIOD_S = 0.01       # real time: /clock published every 10 ms of wall time
STOPPED_CLOCK_S = 5.0       # real time on a replayed clock: it has ended once it stops this long


def topic_qos(name: str, inter_uav=None):
    """The QoS a topic's publishers offer (``inter_uav``: the radio links' profile, if not the
    mission-data one)."""
    if name == topics.CLOCK:
        return qos.CLOCK
    if name in (topics.SCENARIO, topics.READY):
        return qos.LATCHED
    if inter_uav is not None and topics.is_inter_uav(name):
        return inter_uav
    return qos.VISUALISATION if name.rsplit("/", 1)[-1] in VISUAL_TOPICS else qos.MISSION_DATA


class OrchestratorNode(Node):
    def __init__(self, **kwargs):
        super().__init__("orchestrator", **kwargs)
        declare_tunable(self, "bag_path", "", "the bag folder to create (read-only)", read_only=True)
        declare_tunable(self, "barrier_timeout", 10.0, "lockstep: wall s to wait for a UAV's control sequence "
                        "before skipping it", 0.01, 3600.0)
        declare_tunable(self, "discovery_timeout", 60.0, "wall s to wait for every node to be ready", 0.1, 3600.0)
        declare_tunable(self, "drain_timeout", 2.0, "wall s to wait for the last step's messages", 0.0, 600.0)
        declare_tunable(self, "progress", True, "a progress bar on stderr (read-only)", read_only=True)
        declare_tunable(self, "flush_interval", 1.0, "wall s between flushes of the bag to disk", 0.01, 3600.0)
        declare_tunable(self, "clock_rate", 1.0, "real time: /clock published free-running at this many times "
                        "real time (0: publish none; record on the node clock, wall time or a replayed /clock)",
                        0.0, topics.MAX_CLOCK_RATE, read_only=True)
        self.declare_parameter("bag_compression", DEFAULT_COMPRESSION, ParameterDescriptor(
            type=ParameterType.PARAMETER_STRING, read_only=True,
            description="MCAP chunk compression of the bag: zstd or none"))
        self.declare_parameter("bag_visualisation_period", DEFAULT_VISUALISATION_PERIOD, ParameterDescriptor(
            type=ParameterType.PARAMETER_DOUBLE, read_only=True, description="s of mission time between the recorded messages "
            f"of each {'/'.join(VISUALISATION_ONLY)} topic (0: every message; the other topics: every message)"))
        self.team = topics.team_of(self.get_namespace(), uav=False)
        FloodGuard.declare(self)
        self.scenario, parameters, self.mode = declare_mission(self, "orchestrator")
        self.clock_rate = float(self.get_parameter("clock_rate").value)
        self.link_qos = qos.inter_uav(self.scenario, self.mode)
        bag_path = self.get_parameter("bag_path").value
        if not bag_path:
            raise ConfigError("parameter bag_path: missing (the folder of the bag to record)")

        self.last_flush = time.monotonic()
        self.ids = [u.profile.uav_id for u in self.scenario.uavs]
        self.n_steps = self.scenario.n_steps
        self.time_step_ns = step_stamp_ns(1, self.scenario.time_step)
        self.end_ns = step_stamp_ns(self.n_steps, self.scenario.time_step)   # the mission's end, all modes
        self.topic_types = topics.all_topics(self.ids)
        compression = self.get_parameter("bag_compression").value
        period = float(self.get_parameter("bag_visualisation_period").value)
        if compression not in COMPRESSIONS:
            raise ConfigError(f"parameter bag_compression: must be one of {', '.join(COMPRESSIONS)}, "
                              f"not {compression!r}")
        if not 0.0 <= period < 1e6:                       # also refuses nan and inf
            raise ConfigError(f"parameter bag_visualisation_period: must be in [0, 1e6) s, not {period!r}")
        visual = [name for name in self.topic_types if name.rsplit("/", 1)[-1] in VISUALISATION_ONLY]
        if Path(bag_path).exists():        # (a traceback, and every other node of a by-hand run left waiting)
            raise ConfigError(f"parameter bag_path: {bag_path} exists already (bags are never overwritten; "
                              "choose another)")
        try:
            self.recorder = BagRecorder(bag_path, self.topic_types, compression=compression,
                                        qos={name: topic_qos(name, self.link_qos) for name in self.topic_types},
                                        periods=dict.fromkeys(visual, period))
        except (OSError, WriterError) as error:
            raise ConfigError(f"parameter bag_path: {bag_path}: cannot record there "
                              f"({getattr(error, 'strerror', None) or error})") from None
        self.log_ns = 0
        self.finished = False
        self.exit_code = 0
        self.drops = DropCounter(self)
        self.horizon = self.scenario.agent.planner.horizon
        self.sequence_sizes = {i: sequence_size_limit(self.horizon, i) for i in self.ids}

        self.wall_clock = self.mode == "realtime" and self.clock_rate == 0.0    # no /clock of its own
        self.on_wall_time = self.wall_clock and not self.get_parameter("use_sim_time").value
        # The mission's t = 0: on wall time mission_start (or this node's start); on a replayed
        # /clock mission_start if given (a wall-time bag's replay: its clock is the epoch), else
        # the clock's first reading; on its own /clock, 0.
        given = self.wall_clock and self.get_parameter(topics.MISSION_START).value > 0
        self.origin = mission_origin(self, self.time_step_ns) if self.on_wall_time or given else MissionOrigin(0)
        if self.origin.start_ns:
            # The bag's stamps are epoch times: it keeps the mission's t = 0 (whole seconds).
            parameters = {**parameters, topics.MISSION_START: self.origin.start_ns // 1_000_000_000}
        scenario_msg = String(data=dump_parameters({"/**": {"ros__parameters": parameters}}))
        in_team = lambda name: topics.team_topic(name, self.team)  # noqa: E731  (the bag keeps team-relative names)
        self.scenario_bytes = serialize_message(scenario_msg)
        self.pub_scenario = self.create_publisher(String, in_team(topics.SCENARIO), qos.LATCHED)
        self.pub_scenario.publish(scenario_msg)
        if not self.wall_clock:                # the mission starts at t = 0 of its clock
            self.recorder.write(topics.SCENARIO, 0, self.scenario_bytes)
        self.pub_clock = self.create_publisher(ClockMsg, topics.CLOCK, qos.CLOCK)
        self.pub_end = self.create_publisher(String, in_team(topics.MISSION_END), qos.MISSION_END)
        self.end_announced = False
        # One subscription per topic, raw: the recorder's. The barrier reads the control sequences
        # and the stamps of the step reports from the same raw messages (one reader fewer per UAV
        # and topic: at 5 UAVs a tenth of this node's messages).
        stamped = {}
        for uav_id in self.ids if self.mode == "lockstep" else ():
            stamped[topics.uav_topic(uav_id, "control_sequence")] = lambda raw, i=uav_id: self.on_sequence(i, raw)
            stamped[topics.uav_topic(uav_id, "step_report")] = lambda raw, i=uav_id: self.on_diagnostics(i, raw)
        if self.mode == "lockstep":
            stamped[topics.TARGET_TRUTH] = self.on_truth
        self.flood = FloodGuard(self, self.mode, self.drops, self.recording_now_ns)   # in its recording clock
        for name, kind in self.topic_types.items():
            if name in (topics.CLOCK, topics.SCENARIO):
                continue                                  # written directly when published
            self.create_subscription(topics.message_class(kind), in_team(name), self.flood.guarded(
                name, lambda data, name=name, then=stamped.get(name): self.record(name, data, then)),
                topic_qos(name, self.link_qos), raw=True, qos_overriding_options=qos.OVERRIDABLE)
        self.ready: set[str] = set()
        self.create_subscription(String, in_team(topics.READY), lambda msg: self.ready.add(msg.data),
                                 qos.READY_LISTENER)
        self.last_diagnostics = {i: -1 for i in self.ids}
        # Real time on its own clock: the clock starts once every node is up (as lockstep's step 0).
        self.phase = "recording" if self.wall_clock else "discovery"
        self.started = time.monotonic()
        self.record_start_ns = None
        self.clock_advanced = time.monotonic()          # wall time the recording clock last moved
        self.end_reached_at = None
        self.step = 0
        # Lockstep: this process's CPU (time.process_time) at step 0's clock, and over the steps to the
        # last one's close (start-up and bag close left out).
        self.steps_cpu_from, self.steps_cpu_s = None, None
        self.step_started = 0.0
        self.barrier = StepBarrier(self.ids, LinkModel(self.scenario.faults, self.scenario.seed,
                                                       self.scenario.time_step), self.time_step_ns,
                                   wait_for_truth=True)
        self.progress = None
        if self.get_parameter("progress").value:
            from tqdm import tqdm

            self.progress = tqdm(total=self.n_steps, desc=f"mission {self.scenario.name}", unit="step",
                                 file=sys.stderr, mininterval=0.5, leave=False)
        self.create_timer(0.02 if self.mode == "lockstep" else CLOCK_PERIOD_S, self.on_timer,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        Diagnostics(self, "orchestrator", self.health_report)
        self.get_logger().info(f"recording {len(self.topic_types)} topics to {bag_path}; "
                               f"{self.n_steps} steps of {self.scenario.time_step} s in {self.mode} mode")

    def health_report(self):
        """WARN once the barrier has timed out on a UAV (it names them), else OK."""
        skipped = {i: n for i, n in self.barrier.timeouts.items() if n}
        values = {"phase": self.phase, "step": self.step, "messages": self.recorder.count}
        if skipped:
            return 1, f"barrier timeouts per UAV: {skipped}", values
        return 0, self.phase, values

    # Tunable while the mission runs (set_parameters; rclpy checks the ranges).
    barrier_timeout = property(lambda self: self.get_parameter("barrier_timeout").value)
    discovery_timeout = property(lambda self: self.get_parameter("discovery_timeout").value)
    drain_timeout = property(lambda self: self.get_parameter("drain_timeout").value)
    flush_interval = property(lambda self: self.get_parameter("flush_interval").value)

    # -- lockstep -----------------------------------------------------------------------------
    def expected_ready(self) -> set[str]:
        """Every node by role and UAV id (:func:`~.common.ready_identity`), whatever its node name."""
        return ({ready_identity("uav_node", i) for i in self.ids} | {ready_identity("vehicle_sim", i) for i in self.ids}
                | {ready_identity("radar_node"), ready_identity("target_sim")})

    def record(self, name, data, then=None):
        """Log a message at the time this recorder received it on the recording clock (lockstep:
        the step's time), whatever it holds; then ``then(data)`` if given."""
        on_step = self.mode == "lockstep" or self.phase == "discovery"      # before the clock: t = 0
        self.recorder.write(name, self.log_ns if on_step else self.recording_now_ns(), data)
        if then is not None:
            then(data)

    def recording_now_ns(self) -> int:
        """The recording clock now: the /clock this node publishes (rate x wall time since the
        start), else the node clock (wall time, or a replayed /clock)."""
        if self.clock_rate > 0.0:       # it stops at the mission's end: no node runs past it
            return min(nanoseconds(self.clock_rate * (time.monotonic() - self.started)), self.end_ns)
        return self.get_clock().now().nanoseconds

    def publish_clock(self):
        if self.step == 0 and self.steps_cpu_from is None:
            self.steps_cpu_from = time.process_time()
        stamp_ns = self.step * self.time_step_ns
        self.log_ns = stamp_ns
        msg = ClockMsg(clock=convert.to_time(stamp_ns))
        self.pub_clock.publish(msg)
        self.recorder.write(topics.CLOCK, stamp_ns, serialize_message(msg))
        self.step_started = time.monotonic()
        self.try_advance()

    def on_sequence(self, uav_id, raw):
        """A UAV's control sequence (serialized) closes its step only if a neighbour's uav_node
        would take it (:func:`convert.msg_to_sequence`: its frame, horizon points, finite...);
        the rest is dropped and counted, so a UAV sending only garbage times the barrier out."""
        try:
            stamp_ns = self.sequence_sizes[uav_id].read_as(raw, convert.msg_to_sequence, uav_id, self.horizon)[0]
        except convert.Malformed as error:
            self.drops.drop(topics.uav_topic(uav_id, "control_sequence"), str(error))
            return
        self.barrier.heard(uav_id, stamp_ns, self.step)
        self.try_advance()

    def on_truth(self, raw):
        """The target's truth of a step: it closes the step too (with every UAV lost, nothing else
        would pace the clock)."""
        stamp_ns = header_stamp_ns(raw)
        if stamp_ns is not None:
            self.barrier.heard_truth(stamp_ns, self.step)
            self.try_advance()

    def on_diagnostics(self, uav_id, raw):
        """The newest step a UAV has reported, for the drain; one after the clock's step is no
        uav_node's (it ended the drain before the real last reports): recorded, not heard."""
        stamp_ns, now_ns = header_stamp_ns(raw), self.step * self.time_step_ns
        if stamp_ns is not None and stamp_ns > now_ns:
            self.drops.drop(topics.uav_topic(uav_id, "step_report"), f"stamped {stamp_ns} ns, after the clock ({now_ns})")
        elif stamp_ns is not None:
            self.last_diagnostics[uav_id] = max(self.last_diagnostics[uav_id], stamp_ns)

    def try_advance(self, force=False):
        if self.phase != "running":
            return
        if not force and not self.barrier.complete(self.step):
            return
        if force and self.barrier.awaits_truth(self.step) and \
                StepBarrier.TRUTH not in self.barrier.heard_at.get(self.step * self.time_step_ns, set()):
            self.get_logger().warning(f"t = {seconds(self.step * self.time_step_ns):.1f} s: no target truth after "
                                      f"{self.barrier_timeout:.1f} s; going on without", throttle_duration_sec=5.0)
        missing = self.barrier.close(self.step)
        if missing:
            self.get_logger().warning(f"t = {seconds(self.step * self.time_step_ns):.1f} s: no control sequence "
                                      f"from UAV(s) {missing} after {self.barrier_timeout:.1f} s; going on without",
                                      throttle_duration_sec=5.0)
        if self.progress is not None:
            self.progress.update(1)
        if self.step + 1 >= self.n_steps:
            if self.steps_cpu_from is not None and self.steps_cpu_s is None:
                self.steps_cpu_s = time.process_time() - self.steps_cpu_from
            self.phase = "draining"
            self.step_started = time.monotonic()
            return
        self.step += 1
        self.publish_clock()

    def on_timer(self):
        if self.finished:             # hosted with the others, it may spin while they hear the end
            return
        now = time.monotonic()
        if now - self.last_flush >= self.flush_interval:
            self.recorder.flush()          # a SIGKILL loses at most this much recording
            self.last_flush = now
        if self.phase == "discovery":
            matched = self.pub_clock.get_subscription_count() >= len(self.ids) + 1
            if matched and self.ready >= self.expected_ready():
                self.get_logger().info(f"every node is ready after {now - self.started:.1f} s; starting")
                if self.mode == "lockstep":
                    self.phase = "running"
                    self.publish_clock()
                else:
                    self.phase, self.started = "recording", now     # the clock's t = 0
            elif now - self.started > self.discovery_timeout:
                missing = sorted(self.expected_ready() - self.ready)
                self.get_logger().error(f"nodes not ready after {self.discovery_timeout:.0f} s: {missing}")
                self.exit_code = 1
                self.finish(f"nodes not ready after {self.discovery_timeout:.0f} s: {missing}")
        elif self.phase == "running":
            if now - self.step_started > self.barrier_timeout:
                self.try_advance(force=True)
        elif self.phase == "draining":
            last_ns = (self.n_steps - 1) * self.time_step_ns
            if all(self.last_diagnostics[i] >= last_ns for i in self.barrier.awaited(self.step)) or now - self.step_started > self.drain_timeout:
                self.finish(f"mission {self.scenario.name} complete: {self.n_steps} steps")
        elif self.phase == "recording":
            self.on_recording_timer(now)

    def on_recording_timer(self, now: float) -> None:
        """Real time: publish /clock (free-running at ``clock_rate`` x real time), and end the
        mission once the recording clock has run its duration (or a replayed clock has stopped)."""
        now_ns = self.recording_now_ns()
        if self.clock_rate > 0.0:
            msg = ClockMsg(clock=convert.to_time(now_ns))
            self.pub_clock.publish(msg)
            self.recorder.write(topics.CLOCK, now_ns, serialize_message(msg))
        if now_ns > self.log_ns:
            self.clock_advanced = now
        elif self.clock_rate == 0.0 and self.record_start_ns is not None and now - self.clock_advanced > STOPPED_CLOCK_S:
            self.finish(f"the recording clock stopped at {now_ns * 1e-9:.1f} s (end of a replay)")
            return
        self.log_ns = max(self.log_ns, now_ns)
        if now_ns <= 0:
            return
        if self.origin.since_start(now_ns) < 0:
            return                                     # wall time: mission_start is still ahead
        if self.record_start_ns is None:
            # The mission's t = 0: the clock's on its own /clock, mission_start on wall time, the
            # first reading of a replayed /clock.
            self.record_start_ns = now_ns if self.wall_clock and not self.origin.start_ns else self.origin.stamp_at(0)
            if self.wall_clock:
                self.recorder.write(topics.SCENARIO, now_ns, self.scenario_bytes)
        self.step = min(self.n_steps, int((now_ns - self.record_start_ns) // self.time_step_ns))   # steps elapsed
        if self.progress is not None:
            self.progress.update(self.step - self.progress.n)
        if now_ns - self.record_start_ns >= self.end_ns:
            if self.end_reached_at is None:            # let the last step's messages in
                self.end_reached_at = now
            elif now - self.end_reached_at >= self.drain_timeout:
                self.finish(f"mission {self.scenario.name} complete: {self.scenario.duration:g} s in real time")

    # -- the end --------------------------------------------------------------------------------
    def finish(self, reason: str) -> None:
        """End the mission: announce it on /mission/end (once) and let run_node close the node.
        What is recorded reaches the disk now (the timer's flushes stop here): a process that
        cannot get to the close loses none of it (:mod:`.watchdog`)."""
        self.announce_end(reason)
        if not self.finished:
            self.recorder.flush()
        self.finished = True

    def announce_end(self, reason: str) -> None:
        if self.end_announced:
            return
        self.end_announced = True
        self.pub_end.publish(String(data=reason))

    def close(self):
        if self.progress is not None:
            self.progress.close()
        self.recorder.close()
        if not self.end_announced:
            reason = f"mission {self.scenario.name} interrupted at step {self.step} of {self.n_steps}"
            self.get_logger().warning(reason)
            self.announce_end(reason)
        # The nodes exit on it: make sure they have it before this process (and its writer) ends.
        self.pub_end.wait_for_all_acked(Duration(seconds=1.0))
        undelivered = {i: n for i, n in self.barrier.undelivered.items() if n}
        skipped = {i: n for i, n in self.barrier.timeouts.items() if n}
        self.get_logger().info(f"bag closed: {self.recorder.count} messages in {self.recorder.path}"
                               + (f"; steps without a control sequence per UAV: {undelivered}"
                                  if undelivered else "")
                               + (f"; barrier timeouts per UAV: {skipped}" if skipped else "")
                               + (f"; steps without the target's truth: {self.barrier.truth_timeouts}"
                                  if self.barrier.truth_timeouts else ""))
        self.drops.log_summary()          # recorded, but not heard by the barrier
        if self.steps_cpu_s is not None:
            # With every node in this process (system's default), the graph's CPU: `bench --ros` reads it.
            self.get_logger().info(f"{STEPS_CPU_LINE} {self.steps_cpu_s:.4f} s over {self.n_steps} steps "
                                   f"({1e3 * self.steps_cpu_s / self.n_steps:.3f} ms per step)")


def main(args=None):
    return run_node(OrchestratorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
