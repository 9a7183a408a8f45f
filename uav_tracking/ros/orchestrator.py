"""orchestrator: owns /clock in lockstep mode and records every topic into a rosbag2 MCAP bag.

Lockstep: it publishes the scenario (latched), waits until every node has announced on
/mission/ready that its publishers are matched (and its own /clock has its subscribers), then
publishes /clock t_0 and advances to t_{k+1} once every UAV has published its control sequence
stamped t_k. A UAV still missing after ``barrier_timeout`` s of wall time is logged and skipped.
After the last step it waits (at most ``drain_timeout`` s) for every UAV's last diagnostics, then
closes the bag. Real-time mode: it only records, for the mission length on its own clock.

However it ends (mission over, discovery failed, interrupted), it announces the end on the
latched ``/mission/end`` (std_msgs/String, the reason), on which every lockstep node exits 0,
and waits briefly for every subscriber to acknowledge it. Its closing summary gives, per UAV, the
steps whose control sequence it never received (lost, silent, or late) and the barrier timeouts.

Every topic is recorded through a raw subscription: the bytes go to the bag untouched, with the
simulation time as log time.
"""
from __future__ import annotations

import sys
import time

import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from ..core.faults import LinkModel
from ..core.wire import step_stamp_ns
from ..sim.scenario import ConfigError
from . import convert, qos, topics
from .bag import BagRecorder
from .common import declare_mission, run_node

VISUAL_TOPICS = ("predicted_path", "markers", "diagnostics")


def topic_qos(name: str):
    if name == topics.CLOCK:
        return qos.CLOCK
    if name in (topics.SCENARIO, topics.READY):
        return qos.LATCHED
    return qos.VISUALISATION if name.rsplit("/", 1)[-1] in VISUAL_TOPICS else qos.MISSION_DATA


class OrchestratorNode(Node):
    def __init__(self, **kwargs):
        super().__init__("orchestrator", **kwargs)
        self.declare_parameter("bag_path", "")
        self.declare_parameter("barrier_timeout", 10.0)
        self.declare_parameter("discovery_timeout", 60.0)
        self.declare_parameter("drain_timeout", 2.0)
        self.declare_parameter("progress", True)
        self.declare_parameter("flush_interval", 1.0)
        self.scenario, parameters, self.mode = declare_mission(self)
        bag_path = self.get_parameter("bag_path").value
        if not bag_path:
            raise ConfigError("parameter bag_path: missing (the folder of the bag to record)")
        self.barrier_timeout = float(self.get_parameter("barrier_timeout").value)
        self.discovery_timeout = float(self.get_parameter("discovery_timeout").value)
        self.drain_timeout = float(self.get_parameter("drain_timeout").value)
        self.flush_interval = float(self.get_parameter("flush_interval").value)
        self.last_flush = time.monotonic()
        self.ids = [u.profile.uav_id for u in self.scenario.uavs]
        self.n_steps = self.scenario.n_steps
        self.time_step_ns = step_stamp_ns(1, self.scenario.time_step)
        self.topic_types = topics.all_topics(self.ids)
        self.recorder = BagRecorder(bag_path, self.topic_types)
        self.log_ns = 0
        self.finished = False
        self.exit_code = 0

        scenario_msg = String(data=yaml.safe_dump({"/**": {"ros__parameters": parameters}}, sort_keys=False))
        self.pub_scenario = self.create_publisher(String, topics.SCENARIO, qos.LATCHED)
        self.pub_scenario.publish(scenario_msg)
        self.recorder.write(topics.SCENARIO, 0, serialize_message(scenario_msg))
        self.pub_clock = self.create_publisher(ClockMsg, topics.CLOCK, qos.CLOCK)
        self.pub_end = self.create_publisher(String, topics.MISSION_END, qos.MISSION_END)
        self.end_announced = False
        for name, kind in self.topic_types.items():
            if name in (topics.CLOCK, topics.SCENARIO):
                continue                                  # written directly when published
            self.create_subscription(topics.message_class(kind), name,
                                     lambda data, name=name: self.recorder.write(name, self.log_ns, data),
                                     topic_qos(name), raw=True)
        self.ready: set[str] = set()
        self.create_subscription(String, topics.READY, lambda msg: self.ready.add(msg.data), qos.LATCHED)
        self.received: dict[int, set] = {}
        self.last_diagnostics = {i: -1 for i in self.ids}
        for uav_id in self.ids:
            self.create_subscription(JointTrajectory, topics.uav_topic(uav_id, "control_sequence"),
                                     lambda msg, i=uav_id: self.on_sequence(i, msg), qos.MISSION_DATA)
            self.create_subscription(DiagnosticArray, topics.uav_topic(uav_id, "diagnostics"),
                                     lambda msg, i=uav_id: self.on_diagnostics(i, msg), qos.VISUALISATION)
        self.phase = "discovery" if self.mode == "lockstep" else "recording"
        self.started = time.monotonic()
        self.record_start_ns = None
        self.step = 0
        self.step_started = 0.0
        self.skipped: dict[int, int] = {i: 0 for i in self.ids}          # barrier timeouts
        self.undelivered: dict[int, int] = {i: 0 for i in self.ids}      # steps without its control sequence
        self.link = LinkModel(self.scenario.faults, self.scenario.seed, self.scenario.time_step)
        self.silent: dict[int, int] = {i: 0 for i in self.ids}    # consecutive barrier timeouts
        self.progress = None
        if self.get_parameter("progress").value and self.mode == "lockstep":
            from tqdm import tqdm

            self.progress = tqdm(total=self.n_steps, desc=f"mission {self.scenario.name}", unit="step",
                                 file=sys.stderr, mininterval=0.5, leave=False)
        self.create_timer(0.02, self.on_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"recording {len(self.topic_types)} topics to {bag_path}; "
                               f"{self.n_steps} steps of {self.scenario.time_step} s in {self.mode} mode")

    # -- lockstep -----------------------------------------------------------------------------
    def expected_ready(self) -> set[str]:
        return {f"/uav{i}/uav_node" for i in self.ids} | {"/radar_node", "/target_sim"}

    def publish_clock(self):
        stamp_ns = self.step * self.time_step_ns
        self.log_ns = stamp_ns
        self.received[stamp_ns] = self.received.get(stamp_ns, set())
        msg = ClockMsg(clock=convert.to_time(stamp_ns))
        self.pub_clock.publish(msg)
        self.recorder.write(topics.CLOCK, stamp_ns, serialize_message(msg))
        self.step_started = time.monotonic()
        self.try_advance()

    def on_sequence(self, uav_id, msg):
        stamp_ns = convert.to_ns(msg.header.stamp)
        self.received.setdefault(stamp_ns, set()).add(uav_id)
        if stamp_ns >= self.step * self.time_step_ns:      # a late sequence does not make it heard again
            self.silent[uav_id] = 0
        self.try_advance()

    def awaited(self) -> set:
        """The UAVs the barrier waits for at this step: not lost (faults), not silent twice in a row."""
        return {i for i in self.ids if self.link.alive(i, self.step) and self.silent[i] < 2}

    def on_diagnostics(self, uav_id, msg):
        self.last_diagnostics[uav_id] = max(self.last_diagnostics[uav_id], convert.to_ns(msg.header.stamp))

    def try_advance(self, force=False):
        if self.phase != "running":
            return
        stamp_ns = self.step * self.time_step_ns
        got = self.received.get(stamp_ns, set())
        awaited = self.awaited()
        if not force and not got.issuperset(awaited):
            return
        if force:
            missing = sorted(awaited - got)
            for i in missing:
                self.skipped[i] += 1
                self.silent[i] += 1
            self.get_logger().warning(f"t = {stamp_ns * 1e-9:.1f} s: no control sequence from UAV(s) "
                                      f"{missing} after {self.barrier_timeout:.1f} s; going on without",
                                      throttle_duration_sec=5.0)
        for i in self.ids:
            if i not in got:
                self.undelivered[i] += 1
        self.received.pop(stamp_ns, None)
        if self.progress is not None:
            self.progress.update(1)
        if self.step + 1 >= self.n_steps:
            self.phase = "draining"
            self.step_started = time.monotonic()
            return
        self.step += 1
        self.publish_clock()

    def on_timer(self):
        now = time.monotonic()
        if now - self.last_flush >= self.flush_interval:
            self.recorder.flush()          # a SIGKILL loses at most this much recording
            self.last_flush = now
        if self.phase == "discovery":
            matched = self.pub_clock.get_subscription_count() >= len(self.ids) + 1
            if matched and self.ready >= self.expected_ready():
                self.get_logger().info(f"every node is ready after {now - self.started:.1f} s; starting")
                self.phase = "running"
                self.publish_clock()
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
            if all(self.last_diagnostics[i] >= last_ns for i in self.awaited()) or now - self.step_started > self.drain_timeout:
                self.finish(f"mission {self.scenario.name} complete: {self.n_steps} steps")
        elif self.phase == "recording":
            # The node clock: wall time, or a replayed /clock with use_sim_time.
            self.log_ns = self.get_clock().now().nanoseconds
            if self.log_ns > 0:
                if self.record_start_ns is None:
                    self.record_start_ns = self.log_ns
                elif self.log_ns - self.record_start_ns >= self.scenario.duration * 1e9:
                    self.finish(f"recording of {self.scenario.duration:g} s complete")

    # -- the end --------------------------------------------------------------------------------
    def finish(self, reason: str) -> None:
        """End the mission: announce it on /mission/end (once) and let run_node close the node."""
        self.announce_end(reason)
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
        self.announce_end(f"mission {self.scenario.name} interrupted at step {self.step} of {self.n_steps}")
        # The nodes exit on it: make sure they have it before this process (and its writer) ends.
        self.pub_end.wait_for_all_acked(Duration(seconds=1.0))
        undelivered = {i: n for i, n in self.undelivered.items() if n}
        skipped = {i: n for i, n in self.skipped.items() if n}
        self.get_logger().info(f"bag closed: {self.recorder.count} messages in {self.recorder.path}"
                               + (f"; steps without a control sequence per UAV: {undelivered}"
                                  if undelivered else "")
                               + (f"; barrier timeouts per UAV: {skipped}" if skipped else ""))


def main(args=None):
    return run_node(OrchestratorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
