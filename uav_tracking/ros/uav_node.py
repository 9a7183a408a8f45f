"""uav_node: one UAV (its simulated airframe and its :class:`UavAgent`), one process per UAV.

Lockstep mode (default): on ``/clock`` t_k it publishes its state x_k. Its radar's schedule is
in the scenario (``profile.radar``: period, phase, latency), so it knows which scans are delivered
at step k: those sensed at s with ``delivery_step(s, latency, Ts) == k`` (the radar publishes a
scan, stamped s, when it senses it; this node holds it until then). Once it holds each of them
(a scan that detected nothing is a message too) it runs its local track on them in stamp order
(``UavAgent.observe``, exactly as the in-process simulator does) and publishes the local estimate
(tentative or not; "no estimate" when it has none at t_k); once it holds every neighbour's state
and local estimate at t_k and control sequence from t_{k-1} (or after ``barrier_timeout`` s of
wall time) it fuses, plans, publishes its control sequence stamped t_k, and steps its airframe.
It exits when the orchestrator announces the end of the mission on ``/mission/end``.

Real-time mode: a timer every Ts on the node clock (wall time, or a replayed ``/clock`` with
``use_sim_time``) does the same with the newest data it has, never waiting: the scans that have
arrived, stamped at or before now, in stamp order (late ones re-filtered by the tracker).

Estimate-only mode (open-loop replay): no airframe and no planner; the UAV's recorded states and
scans drive its local track, which publishes ``estimate/local``. At a recorded state stamped at a
step t_k it waits for the scans delivered at k (as lockstep; it goes on without them once two
newer states are in); at any other stamp it takes the scans that have arrived.

Usage: ``uav_node --ros-args -r __ns:=/uav1 --params-file config/paper_2uav.yaml``
"""
from __future__ import annotations

import os
import re
import signal
import time

import numpy as np
from nav_msgs.msg import Odometry, Path
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory
from diagnostic_msgs.msg import DiagnosticArray
from visualization_msgs.msg import MarkerArray

from ..core.agent import NeighbourReport, UavAgent
from ..core.faults import Holdings, LinkModel
from ..core.kinematics import step as airframe_step
from ..core.radar import RadarModel, delivery_step, sensing_times_ns
from ..core.wire import seconds, step_stamp_ns
from ..sim.scenario import ConfigError
from . import convert, qos, topics
from .common import DropCounter, ReadyAnnouncer, declare_mission, exit_on_mission_end, run_node

MODES = ("lockstep", "realtime", "estimate_only")


class UavNode(Node):
    def __init__(self, **kwargs):
        super().__init__("uav_node", **kwargs)
        namespace_id = re.fullmatch(r"/uav(\d+)", self.get_namespace())
        self.declare_parameter("uav_id", int(namespace_id.group(1)) if namespace_id else 0)
        self.declare_parameter("barrier_timeout", 5.0)
        self.scenario, _, self.mode = declare_mission(self, MODES)
        self.uav_id = self.get_parameter("uav_id").value
        self.barrier_timeout = float(self.get_parameter("barrier_timeout").value)
        setup = next((u for u in self.scenario.uavs if u.profile.uav_id == self.uav_id), None)
        if setup is None:
            raise ConfigError(f"{self.scenario.source}: uav_id: {self.uav_id} is not in uav_ids "
                              f"{[u.profile.uav_id for u in self.scenario.uavs]} (set -p uav_id:=N or "
                              "the namespace /uavN)")
        self.agent = UavAgent(setup.profile, self.scenario.team, self.scenario.agent)
        self.model = self.scenario.agent.estimator.model
        self.state = setup.initial_state.astype(float).copy()
        self.time_step_ns = step_stamp_ns(1, self.scenario.time_step)
        self.radar = setup.profile.radar or RadarModel(setup.profile.noise)
        self.oos_window_ns = int(round(self.scenario.agent.estimator.oos_window * 1e9))
        # Scans held at most: those sensed over latency + a step + the re-filtering window, twice over.
        period = self.radar.period or self.scenario.time_step
        self.keep_scans = max(200, int(2 * (self.radar.latency + self.scenario.time_step
                                            + self.scenario.agent.estimator.oos_window) / period) + 10)
        self.neighbours = [u.profile.uav_id for u in self.scenario.uavs if u.profile.uav_id != self.uav_id]
        self.link = LinkModel(self.scenario.faults, self.scenario.seed, self.scenario.time_step)
        self.loss_step = self.link.loss_step(self.uav_id)
        # What this UAV holds of each neighbour, by the same rule as the simulator.
        self.holdings = Holdings(self.link, self.uav_id, self.neighbours)
        self.silent_steps = {j: 0 for j in self.neighbours}   # consecutive steps a neighbour made us wait out
        self.barrier_waits = {j: 0 for j in self.neighbours}  # steps each neighbour made us wait out, in all
        self.drops = DropCounter(self)
        self.finished = False

        own = lambda name: topics.uav_topic(self.uav_id, name)  # noqa: E731
        self.pub_state = self.create_publisher(Odometry, own("state"), qos.MISSION_DATA)
        self.pub_local = self.create_publisher(JointState, own("estimate/local"), qos.MISSION_DATA)
        self.pub_fused = self.create_publisher(JointState, own("estimate/fused"), qos.MISSION_DATA)
        self.pub_sequence = self.create_publisher(JointTrajectory, own("control_sequence"), qos.MISSION_DATA)
        self.pub_path = self.create_publisher(Path, own("predicted_path"), qos.VISUALISATION)
        self.pub_markers = self.create_publisher(MarkerArray, own("markers"), qos.VISUALISATION)
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, own("diagnostics"), qos.VISUALISATION)

        # Buffers keyed by stamp (ns): neighbour data and own scans (sensing stamp -> (detections, labels)).
        self.scans: dict[int, tuple] = {}
        self.last_scan_ns = -1                   # newest sensing stamp handed to the agent
        self.neighbour_states = {j: {} for j in self.neighbours}
        self.neighbour_estimates = {j: {} for j in self.neighbours}
        self.neighbour_sequences = {j: {} for j in self.neighbours}
        self.latest_sequence = {j: None for j in self.neighbours}   # (stamp, sequence, direction)
        self.pending_ns: int | None = None       # lockstep: step being worked on
        self.pending_since = 0.0
        self.estimated = False
        self.last_clock_ns = -1
        self.planned_steps = 0
        self.latencies: list[float] = []
        self.own_states: dict[int, np.ndarray] = {}     # real time: own state by published stamp

        self.create_subscription(JointState, own("measurement"), self.on_measurement, qos.MISSION_DATA)
        for j in self.neighbours:
            self.create_subscription(Odometry, topics.uav_topic(j, "state"),
                                     lambda msg, j=j: self.on_neighbour_state(j, msg), qos.MISSION_DATA)
            self.create_subscription(JointState, topics.uav_topic(j, "estimate/local"),
                                     lambda msg, j=j: self.on_neighbour_estimate(j, msg), qos.MISSION_DATA)
            self.create_subscription(JointTrajectory, topics.uav_topic(j, "control_sequence"),
                                     lambda msg, j=j: self.on_neighbour_sequence(j, msg), qos.MISSION_DATA)
        if self.mode == "lockstep":
            self.create_subscription(ClockMsg, topics.CLOCK, self.on_clock, qos.CLOCK)
            self.create_timer(0.05, self.check_timeout, clock=Clock(clock_type=ClockType.STEADY_TIME))
            needs = topics.expected_subscribers(len(self.scenario.uavs))
            self.ready = ReadyAnnouncer(self, [
                (self.pub_state, needs["state"]), (self.pub_local, needs["estimate/local"]),
                (self.pub_sequence, needs["control_sequence"]), (self.pub_fused, needs["estimate/fused"]),
                (self.pub_path, needs["predicted_path"]), (self.pub_markers, needs["markers"]),
                (self.pub_diagnostics, needs["diagnostics"])])
            exit_on_mission_end(self)
        elif self.mode == "realtime":
            self.create_timer(self.scenario.time_step, self.on_tick)
        else:
            self.create_subscription(Odometry, own("state"), self.on_own_recorded_state, qos.MISSION_DATA)
            self.recorded_states: dict[int, np.ndarray] = {}
        if self.mode == "realtime":
            # The airframe is at its initial state until the first tick: the agent places scans
            # sensed before it there (it places a scan between the positions it remembers).
            self.agent.observe(seconds(max(0, self.get_clock().now().nanoseconds)), [], self.state)
        self.get_logger().info(f"UAV {self.uav_id} ready: {self.scenario.method}, {self.mode}, "
                               f"neighbours {self.neighbours}")

    # -- incoming messages ----------------------------------------------------------------------
    def _convert(self, topic, function, msg):
        try:
            return function(msg)
        except convert.Malformed as error:
            self.drops.drop(topic, str(error))
            return None

    def on_measurement(self, msg):
        out = self._convert("measurement", convert.msg_to_measurement, msg)
        if out is None:
            return
        stamp_ns, detections, labels = out
        if self.mode == "lockstep":
            # A scan is on the radar's schedule, sensed by the newest step (the radar needs this
            # node's state at it) and after the newest scan processed: anything else is not the
            # radar's (a repeat, or hostile) and would make this run differ from the simulator's.
            if stamp_ns <= self.last_scan_ns:
                self.drops.drop("measurement", "stamp older than the last one processed")
                return
            if stamp_ns > self.last_clock_ns:
                self.drops.drop("measurement", "sensing stamp after the current step")
                return
            if not self.on_schedule(stamp_ns):
                self.drops.drop("measurement", "sensing stamp not on this UAV's radar schedule")
                return
        elif stamp_ns < self.last_scan_ns - self.oos_window_ns:
            self.drops.drop("measurement", "stamp older than the out-of-sequence window")
            return
        self.scans[stamp_ns] = (detections, labels)
        self._trim(self.scans, self.keep_scans)
        if self.mode == "estimate_only":
            self._estimate_from_recording()
        else:
            self.try_lockstep()

    def on_schedule(self, sense_ns: int) -> bool:
        return sensing_times_ns(self.radar, self.scenario.time_step, sense_ns - 1, sense_ns) == [sense_ns]

    def due_scans(self, k_ns: int) -> list[int]:
        """The sensing stamps (ns) of the scans delivered at step t_k = ``k_ns``: sensed at s with
        delivery_step(s, latency, Ts) == k, i.e. s + latency in (t_{k-1}, t_k]."""
        k = k_ns // self.time_step_ns
        latency_ns = int(round(self.radar.latency * 1e9))
        window = sensing_times_ns(self.radar, self.scenario.time_step, k_ns - self.time_step_ns - latency_ns - 1,
                                  k_ns - latency_ns)
        return [s for s in window if delivery_step(s, self.radar.latency, self.time_step_ns) == k]

    def take_scans(self, k_ns: int) -> list:
        """The held scans delivered at or before step t_k, removed from the buffer, as the agent
        takes them: [(sensing stamp s, detections, labels)] in stamp order."""
        k = k_ns // self.time_step_ns
        stamps = sorted(s for s in self.scans if delivery_step(s, self.radar.latency, self.time_step_ns) <= k)
        return self._scan_list(stamps)

    def _scan_list(self, stamps) -> list:
        out = []
        for stamp_ns in stamps:
            detections, labels = self.scans.pop(stamp_ns)
            out.append((seconds(stamp_ns), detections, labels))
            self.last_scan_ns = max(self.last_scan_ns, stamp_ns)
        return out

    def _from(self, j, frame_id, topic) -> bool:
        """Messages name their sender in the frame id; another UAV's id on j's topic is dropped."""
        if frame_id != f"uav{j}/base_link":
            self.drops.drop(topic, f"unknown UAV id in frame {frame_id!r}")
            return False
        return True

    def on_neighbour_state(self, j, msg):
        if not self._from(j, msg.child_frame_id, f"uav{j}/state"):
            return
        out = self._convert(f"uav{j}/state", convert.odometry_to_state, msg)
        if out is not None:
            self.neighbour_states[j][out[0]] = out[1]
            self._trim(self.neighbour_states[j])
            self.try_lockstep()

    def on_neighbour_estimate(self, j, msg):
        stamp_ns = convert.to_ns(msg.header.stamp)
        if convert.is_no_estimate(msg):        # j had no estimate at this stamp: hold none, as the simulator
            self.neighbour_estimates[j][stamp_ns] = None
            self.try_lockstep()
            return
        estimate = self._convert(f"uav{j}/estimate/local", lambda m: convert.msg_to_estimate(m, self.model), msg)
        if estimate is not None:
            self.neighbour_estimates[j][stamp_ns] = estimate
            self._trim(self.neighbour_estimates[j])
            self.try_lockstep()

    def on_neighbour_sequence(self, j, msg):
        if not self._from(j, msg.header.frame_id, f"uav{j}/control_sequence"):
            return
        out = self._convert(f"uav{j}/control_sequence", convert.msg_to_sequence, msg)
        if out is None:
            return
        stamp_ns, sequence, direction, claim = out
        if sequence.shape != (self.agent.horizon, 2):
            self.drops.drop(f"uav{j}/control_sequence", f"expected {self.agent.horizon} points")
            return
        self.neighbour_sequences[j][stamp_ns] = (sequence, direction, claim)
        self._trim(self.neighbour_sequences[j])
        latest = self.latest_sequence[j]
        if latest is None or stamp_ns > latest[0]:
            self.latest_sequence[j] = (stamp_ns, sequence, direction, claim)
        self.try_lockstep()

    @staticmethod
    def _trim(buffer: dict, keep: int = 200) -> None:
        while len(buffer) > keep:
            del buffer[min(buffer)]

    # -- lockstep -----------------------------------------------------------------------------
    def on_clock(self, msg):
        stamp_ns = convert.to_ns(msg.clock)
        if stamp_ns <= self.last_clock_ns:
            return
        if stamp_ns % self.time_step_ns:
            self.drops.drop("/clock", "not a multiple of the time step")
            return
        self.last_clock_ns = stamp_ns
        if self.loss_step is not None and stamp_ns >= self.loss_step * self.time_step_ns:
            self.get_logger().warning(f"UAV {self.uav_id} is lost at {seconds(stamp_ns):.1f} s (faults.lost_uavs): SIGKILL")
            os.kill(os.getpid(), signal.SIGKILL)
        if self.pending_ns is not None:           # the orchestrator moved on: finish with what we have
            self.get_logger().warning(f"step {seconds(self.pending_ns):.1f} s not complete at the next "
                                      "clock; planning with the data at hand")
            self.finish_step(force=True)
        self.pending_ns = stamp_ns
        self.pending_since = time.monotonic()
        self.estimated = False
        self.pub_state.publish(convert.state_to_odometry(self.state, stamp_ns, self.uav_id))
        self.try_lockstep()

    def check_timeout(self):
        if self.pending_ns is not None and time.monotonic() - self.pending_since > self.barrier_timeout:
            missing = self.missing_inputs()
            for j in {int(m.split()[0][3:]) for m in missing if m.startswith("uav")}:
                self.silent_steps[j] += 1
                self.barrier_waits[j] += 1
            self.get_logger().warning(f"step {seconds(self.pending_ns):.1f} s: no {', '.join(missing)} after "
                                      f"{self.barrier_timeout:.1f} s; going on without",
                                      throttle_duration_sec=5.0)
            self.finish_step(force=True)

    STEP_KINDS = {"state": "state", "estimate": "estimate", "sequence": "control sequence"}

    def _buffer(self, j, kind):
        return {"state": self.neighbour_states, "estimate": self.neighbour_estimates,
                "sequence": self.neighbour_sequences}[kind][j]

    def expected(self, k_ns):
        """{(j, kind): sent stamp} this step should deliver under the link faults (none without news)."""
        return {key: step * self.time_step_ns
                for key, step in self.holdings.due(k_ns // self.time_step_ns).items()}

    def missing_inputs(self) -> list[str]:
        k_ns = self.pending_ns
        missing = [] if self.estimated else [f"own scan sensed at {seconds(s):g} s"
                                             for s in self.due_scans(k_ns) if s not in self.scans]
        for (j, kind), sent_ns in self.expected(k_ns).items():
            if sent_ns not in self._buffer(j, kind) and self.silent_steps[j] < 2:
                missing.append(f"uav{j} {self.STEP_KINDS[kind]}")
        return missing

    def try_lockstep(self):
        if self.mode != "lockstep" or self.pending_ns is None:
            return
        if not self.estimated and all(s in self.scans for s in self.due_scans(self.pending_ns)):
            self.run_estimate(self.pending_ns)
        if self.estimated and not self.missing_inputs():
            self.finish_step()

    def run_estimate(self, stamp_ns):
        """The local track at t_k on the scans delivered by then; the local estimate as the simulator
        sends it: the agent's estimate if it is stamped t_k (tentative or not), else "none"."""
        estimate = self.agent.observe(seconds(stamp_ns), self.take_scans(stamp_ns), self.state)
        self.estimated = True
        if estimate is not None and estimate.stamp == seconds(stamp_ns):
            self.pub_local.publish(convert.estimate_to_msg(estimate, self.model, stamp_ns))
        else:
            self.pub_local.publish(convert.no_estimate_msg(stamp_ns))

    def finish_step(self, force=False):
        k_ns = self.pending_ns
        if not self.estimated:
            self.run_estimate(k_ns)           # without the scans that did not come
        delivered, short = set(), set()         # neighbours with every / not every message due this step
        for (j, kind), sent_ns in self.expected(k_ns).items():
            buffer = self._buffer(j, kind)
            if sent_ns in buffer:
                self.holdings.take(j, kind, sent_ns // self.time_step_ns, buffer[sent_ns])
                delivered.add(j)
            else:
                short.add(j)
        # A neighbour is heard again only once it delivers a whole step: a message it sent before
        # falling silent (its last control sequence, used a step later) must not reset the count,
        # or the node would wait it out a third time; nor does a step with nothing due (an outage).
        for j in delivered - short:
            self.silent_steps[j] = 0
        reports = self.holdings.reports(lambda step: seconds(step * self.time_step_ns))
        self.pending_ns = None
        self.plan_and_publish(k_ns, reports)

    # -- real time ----------------------------------------------------------------------------
    def on_tick(self):
        stamp_ns = self.get_clock().now().nanoseconds
        if stamp_ns <= self.last_clock_ns:
            return
        self.last_clock_ns = stamp_ns
        self.pub_state.publish(convert.state_to_odometry(self.state, stamp_ns, self.uav_id))
        self.own_states[stamp_ns] = self.state.copy()
        self._trim(self.own_states)
        # The scans that have arrived, sensed by now, in stamp order (the agent places each one
        # between the positions it remembers and re-filters late ones).
        self.agent.observe(seconds(stamp_ns), self._scan_list(sorted(s for s in self.scans if s <= stamp_ns)),
                           self.state)
        if self.agent.local_estimate is not None:
            self.pub_local.publish(convert.estimate_to_msg(self.agent.local_estimate, self.model,
                                                           int(round(self.agent.local_estimate.stamp * 1e9))))
        reports = []
        for j in self.neighbours:              # the newest of everything, with its age
            states = self.neighbour_states[j]
            state_ns = max((t for t in states if t <= stamp_ns), default=None)
            estimates = self.neighbour_estimates[j]
            estimate_ns = max((t for t in estimates if t <= stamp_ns), default=None)
            estimate = None if estimate_ns is None else estimates[estimate_ns]
            latest = self.latest_sequence[j]
            reports.append(NeighbourReport(
                j, None if state_ns is None else states[state_ns], estimate,
                None if latest is None else latest[1], 0 if latest is None else latest[2],
                None if latest is None else latest[3],
                state_stamp=None if state_ns is None else seconds(state_ns),
                sequence_stamp=None if latest is None else seconds(latest[0])))
        self.plan_and_publish(stamp_ns, reports)

    # -- estimate only (open-loop replay) -----------------------------------------------------
    def on_own_recorded_state(self, msg):
        out = self._convert("state", convert.odometry_to_state, msg)
        if out is not None:
            self.recorded_states[out[0]] = out[1]
            self._trim(self.recorded_states)
            self._estimate_from_recording()

    def _estimate_from_recording(self):
        """Each recorded state in stamp order: at a step stamp once its due scans are in (or two newer
        states are: the replay lost them), elsewhere with the scans that have arrived."""
        while self.recorded_states:
            stamp_ns = min(self.recorded_states)
            on_step = stamp_ns % self.time_step_ns == 0
            if on_step and len(self.recorded_states) < 3 and not all(
                    s in self.scans or s <= self.last_scan_ns for s in self.due_scans(stamp_ns)):
                return
            state = self.recorded_states.pop(stamp_ns)
            scans = (self.take_scans(stamp_ns) if on_step
                     else self._scan_list(sorted(s for s in self.scans if s <= stamp_ns)))
            estimate = self.agent.observe(seconds(stamp_ns), scans, state)
            if estimate is not None and estimate.stamp == seconds(stamp_ns):
                self.pub_local.publish(convert.estimate_to_msg(estimate, self.model, stamp_ns))

    # -- output -------------------------------------------------------------------------------
    def plan_and_publish(self, stamp_ns, reports):
        started = time.perf_counter()
        decision = self.agent.decide(seconds(stamp_ns), self.state, reports)
        self.latencies.append(time.perf_counter() - started)
        if decision.fused is not None:
            self.pub_fused.publish(convert.estimate_to_msg(decision.fused, self.model, stamp_ns))
            self.pub_markers.publish(convert.markers_msg(
                self.uav_id, decision.fused.position(self.model), self.scenario.standoff_radius, stamp_ns))
        self.pub_path.publish(convert.path_msg(decision.predicted_path, stamp_ns, self.time_step_ns))
        self.pub_diagnostics.publish(convert.diagnostics_msg(self.uav_id, decision, self.agent.rejected,
                                                             self.drops.total, stamp_ns,
                                                             self.agent.tracking_summary()))
        self.pub_sequence.publish(convert.sequence_to_msg(decision.sequence, decision.orbit_direction,
                                                          stamp_ns, self.time_step_ns, self.uav_id,
                                                          decision.orbit_claim_time))
        self.state = airframe_step(self.state, decision.command, self.agent.profile.limits,
                                   self.scenario.time_step)
        self.planned_steps += 1


    def close(self):
        if self.latencies:
            ms = 1e3 * np.array(self.latencies)
            self.get_logger().info(f"planner latency over {len(ms)} steps: median {np.median(ms):.3f} ms, "
                                   f"p99 {np.percentile(ms, 99):.3f} ms, max {ms.max():.3f} ms")
        if self.drops.total:
            self.get_logger().warning(f"dropped messages: {self.drops.by_reason}")


def main(args=None):
    return run_node(UavNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
