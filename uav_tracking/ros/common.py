"""What every node shares: dropped-message accounting, stamp checks, the size limit of what it
reads, its status on /diagnostics, its readiness and the end of the mission (how a node runs in
its process, alone or with others: :mod:`.host`).
"""
from __future__ import annotations

from collections import OrderedDict
import math
import time

import numpy as np


class DropCounter:
    """Counts dropped messages by reason and logs them, each reason at most once per
    ``LOG_PERIOD_S`` (one throttle for all had a flood of one reason hide every other). The
    reasons kept are bounded (a reason can quote what a sender wrote, e.g. a frame id: distinct
    ones by the thousand grew the node and its closing summary without end): at most
    ``MAX_REASONS`` of at most ``MAX_REASON_CHARS`` characters, the rest counted as "other reasons"."""

    MAX_REASONS = 100
    MAX_REASON_CHARS = 200
    LOG_PERIOD_S = 2.0

    def __init__(self, node):
        self.node = node
        self.total = 0
        self.by_reason: dict[str, int] = {}
        self._logged_at: dict[str, float] = {}      # reason -> monotonic time of its last log line

    def drop(self, topic: str, reason: str) -> None:
        self.total += 1
        key = f"{topic}: {reason}"[: self.MAX_REASON_CHARS]
        if key not in self.by_reason and len(self.by_reason) >= self.MAX_REASONS:
            key = "other reasons"
        self.by_reason[key] = self.by_reason.get(key, 0) + 1
        now = time.monotonic()
        if now - self._logged_at.get(key, -math.inf) >= self.LOG_PERIOD_S:
            self._logged_at[key] = now
            self.node.get_logger().warning(f"dropped a message on {topic}: {reason[: self.MAX_REASON_CHARS]} "
                                           f"({self.by_reason[key]} so, {self.total} dropped in all)")

    def log_summary(self) -> None:
        """At close: every reason and its count, if anything was dropped."""
        if self.total:
            self.node.get_logger().warning(f"dropped messages: {self.by_reason}")


DEFAULT_MAX_MESSAGES_PER_SECOND = 1000.0


class FloodGuard:
    """At most ``max_messages_per_second`` messages on each subscribed topic per second of the
    node's clock (sim time or wall time; a burst of as many passes), in real time; the rest are
    dropped unread, each counted as a drop. A publisher flooding one topic (17 000 distinct
    neighbour states a second, each read and refused) took every cycle of the node that read them:
    its timers stopped, and it commanded its vehicle 12-14 times in 40 s instead of 80
    (``test/probe_flood.py``). Dropped unread, a message costs rclpy's take and this check. A
    topic's legitimate traffic is a few tens a second by default (a state, estimate and sequence
    per step, odometry every 0.1 s; at most 1000 with ``odom_period`` or a radar period of 1 ms,
    where the limit should be raised); during a flood it is dropped with the flood, and the node
    goes on as after any lost message. Lockstep and ``estimate_only`` (a replay, at any pace)
    admit every message: lockstep's graph is private, and must lose none to equal ``simulate``.
    The limit is the node parameter ``max_messages_per_second`` (0: no limit); ``clock_ns`` is the
    clock it counts in (the node's: sim time at any clock rate, or wall time)."""

    PARAMETER = "max_messages_per_second"

    @classmethod
    def declare(cls, node) -> None:
        """Declare the node's ``max_messages_per_second`` (before the mission's parameters, whose
        check refuses any override not declared)."""
        from .params import declare_tunable

        declare_tunable(node, cls.PARAMETER, DEFAULT_MAX_MESSAGES_PER_SECOND,
                        "real time: messages per second of the node clock taken from each topic; "
                        "more are dropped unread (0: no limit; read-only)", 0.0, 1e9, read_only=True)

    def __init__(self, node, mode: str, drops, clock_ns=None):
        limit = node.get_parameter(self.PARAMETER).value
        self.drops = drops
        self.clock_ns = clock_ns or (lambda: node.get_clock().now().nanoseconds)
        self.limit = float(limit) if mode == "realtime" else 0.0      # (estimate_only replays at any pace)
        self.burst = max(1.0, self.limit)            # a limit below 1 a second still lets one through
        self._buckets: dict[str, list] = {}          # topic -> [messages it may still take, at clock s]

    def guarded(self, topic: str, callback):
        """``callback`` (of one raw message) behind this guard for ``topic``."""
        if self.limit <= 0.0:
            return callback

        def admitted(raw):
            if self.admits(topic):
                callback(raw)
        return admitted

    def admits(self, topic: str) -> bool:
        now = self.clock_ns() * 1e-9
        bucket = self._buckets.get(topic)
        if bucket is None:
            bucket = self._buckets[topic] = [self.burst, now]
        elapsed = now - bucket[1]
        if elapsed != 0.0:                 # (a clock that went back, a replay's restart: counted from there)
            bucket[0] = min(self.burst, bucket[0] + max(0.0, elapsed) * self.limit)
            bucket[1] = now
        if bucket[0] >= 1.0:
            bucket[0] -= 1.0
            return True
        self.drops.drop(topic, f"more than {self.limit:g} messages per second (a flood): dropped unread")
        return False


class StampCheck:
    """A node's :class:`~uav_tracking.core.wire.StampGuard` at its message callbacks: a stamp it
    refuses is dropped and counted (``drops``) with the reason. Real time allows a stamp up to
    max(1 s, 2 Ts) ahead of the node clock (odometry is stamped when measured, clocks of two hosts
    differ by their synchronisation)."""

    def __init__(self, node, scenario, mode: str, drops):
        from ..core.wire import StampGuard, step_stamp_ns

        self.node, self.drops = node, drops
        self.enabled = mode in ("lockstep", "realtime")        # a replay's stamps are the recording's
        self.guard = StampGuard(mode == "lockstep", step_stamp_ns(scenario.n_steps, scenario.time_step),
                                max(1_000_000_000, step_stamp_ns(2, scenario.time_step)))

    def refused(self, topic: str, stamp_ns: int) -> bool:
        if not self.enabled:
            return False
        now_ns = 0 if self.guard.lockstep else self.node.get_clock().now().nanoseconds   # lockstep: not needed
        reason = self.guard.refusal(stamp_ns, now_ns)
        if reason is not None:
            self.drops.drop(topic, reason)
        return reason is not None


FRAME_ID_BYTES = 1024       # room beyond twice the largest message: another sender's frame ids


class SizeLimit:
    """Serialized messages of one kind, deserialized only up to twice the size of the largest
    well-formed one (``largest``): a 1e4-point control sequence took 0.1 s to deserialize and a
    1e5-detection scan 30 ms, before any check on their fields could refuse them.

    Read with the rosbags type store (:func:`.topics.typestore`, what reads the bags): the same
    field names as rclpy's classes (numpy arrays for the arrays), 4-5 times faster for an
    Odometry (8 against 38 us), and every subscription of a node's hot path is raw.

    Nodes in one process (``system --processes one``) receive the same bytes several times (a
    control sequence: every other UAV and the orchestrator); per type, the last ``2 * RECENT``
    messages read and conversions (:meth:`read_as`) are kept, oldest out first, shared by the
    process's readers, and a repeat is neither deserialized nor converted again. Only bytes within
    this reader's limit are looked up or kept (each reader's limit holds, and an oversized message
    costs nothing). Nothing can change a message read or a conversion for the other readers: their
    arrays are read-only and a TargetEstimate is frozen."""

    RECENT = 64
    # type name -> {raw bytes: message, (raw, conversion, args): outcome}, oldest first
    _recent: dict[str, OrderedDict] = {}

    def __init__(self, largest, what: str):
        from rclpy.serialization import serialize_message

        from . import topics

        self.msg_type, self.what = type(largest), what
        self.typestore = topics.typestore()
        name = topics.type_name(self.msg_type)
        self.definition = self.typestore.get_msgdef(name)
        self.recent = SizeLimit._recent.setdefault(name, OrderedDict())
        self.max_bytes = 2 * len(serialize_message(largest)) + FRAME_ID_BYTES

    def read(self, raw: bytes):
        """The message of ``raw``; Malformed, unread, if it is larger than the limit, and Malformed
        if it does not deserialize (a typed subscription's rmw drops such bytes; raw, rclpy raised
        its RMWError, which escaped the callbacks and ended the node)."""
        from .convert import Malformed

        if len(raw) > self.max_bytes:
            raise Malformed(f"{len(raw)} bytes, more than {self.what}")
        shared = type(raw) is bytes
        if shared and raw in self.recent:
            return self.recent[raw]
        msg = self._deserialize(raw)
        if shared:
            self._keep(raw, msg)
        return msg

    def read_as(self, raw: bytes, conversion, *args):
        """``conversion(message, *args)`` of ``raw`` (read as :meth:`read`), a pure function of its
        arguments: the same bytes converted alike by another node of the process give the same
        outcome, the value (its arrays read-only) or the same Malformed reason, without the work."""
        from .convert import FROM_BYTES, Malformed

        if type(raw) is not bytes or len(raw) > self.max_bytes:    # too large: refused, never kept
            return conversion(self.read(raw), *args)
        key = (raw, conversion, args)
        outcome = self.recent.get(key)
        if outcome is None:
            try:
                from_bytes = FROM_BYTES.get(conversion)      # the numbers where a layout has them
                value = None if from_bytes is None else from_bytes(raw, *args)
                outcome = (True, _read_only(conversion(self.read(raw), *args) if value is None else value))
            except Malformed as error:
                outcome = (False, str(error))
            self._keep(key, outcome)
        if outcome[0]:
            return outcome[1]
        raise Malformed(outcome[1])

    def _keep(self, key, value):
        self.recent[key] = value
        if len(self.recent) > 2 * self.RECENT:
            self.recent.popitem(last=False)

    def _deserialize(self, raw):
        from .convert import Malformed

        try:
            # TypeStore.deserialize_cdr without its test of the length: rclpy's serialize_message
            # (a sender's publish of serialized bytes) leaves trailing bytes, which rclpy ignores too.
            if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
                raise ValueError("not a CDR encapsulation")
            read = self.definition.deserialize_cdr_le if raw[1] else self.definition.deserialize_cdr_be
            return read(raw[4:], 0, self.definition.cls, self.typestore)[0]
        except Exception as error:          # whatever the reader raises on bytes that are not the type
            raise Malformed(f"does not deserialize as {self.msg_type.__name__} "
                            f"({type(error).__name__}: {str(error).splitlines()[0][:100] if str(error) else ''})") from None


def _read_only(value):
    """``value`` with every numpy array in it (in tuples, or fields of an object) made read-only."""
    if isinstance(value, np.ndarray):
        value.flags.writeable = False
    elif isinstance(value, tuple):
        for item in value:
            _read_only(item)
    elif hasattr(value, "__dict__"):
        for item in vars(value).values():
            _read_only(item)
    return value


def sequence_size_limit(horizon: int, uav_id: int) -> SizeLimit:
    """The :class:`SizeLimit` of UAV ``uav_id``'s control sequences (``horizon`` points)."""
    from .convert import sequence_to_msg

    return SizeLimit(sequence_to_msg([[0.0, 0.0]] * horizon, 0, 0, 1, uav_id, 0.0),
                     f"a control sequence of {horizon} points")


def ready_identity(role: str, uav_id=None) -> str:
    """How a node names itself on /mission/ready: its role and UAV id (e.g. ``uav_node 2``),
    never its node name or namespace, which a user may remap."""
    return role if uav_id is None else f"{role} {uav_id}"


class Diagnostics:
    """The node's status on ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, one status named
    ``uav_tracking: <who>``) every second of wall time: ``report()`` gives (level, message,
    key-values), the levels of :mod:`uav_tracking.core.health` (0 OK, 1 WARN, 2 ERROR)."""

    PERIOD_S = 1.0

    def __init__(self, node, who: str, report):
        from diagnostic_msgs.msg import DiagnosticArray

        from . import qos

        self.node, self.name, self.report = node, f"uav_tracking: {who}", report
        self.publisher = node.create_publisher(DiagnosticArray, "/diagnostics", qos.DIAGNOSTICS)
        node.create_timer(self.PERIOD_S, self.publish, clock=_steady_clock())

    def publish(self):
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        level, message, values = self.report()
        status = DiagnosticStatus(level=bytes([int(level)]), name=self.name, message=message,
                                  hardware_id=self.node.get_fully_qualified_name(),
                                  values=[KeyValue(key=str(k), value=str(v)) for k, v in values.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.publisher.publish(msg)


def log_events(node, events) -> None:
    """Log health state changes once each: INFO for a return to normal, WARN otherwise."""
    for level, text in events:          # one call site per severity (rclpy's rule)
        if level == 0:
            node.get_logger().info(text)
        else:
            node.get_logger().warning(text)


class ReadyAnnouncer:
    """Publishes the node's role and UAV id (:func:`ready_identity`) on /mission/ready once its
    publishers have matched the subscribers they need, so the orchestrator starts step 0 only
    when no message can be lost."""

    def __init__(self, node, needs, identity: str, team: str = ""):
        from std_msgs.msg import String

        from . import qos, topics

        self.node = node
        self.needs = list(needs)          # (publisher or subscription, matched counterparts needed)
        self.message = String(data=identity)
        self.publisher = node.create_publisher(String, topics.team_topic(topics.READY, team), qos.LATCHED)
        self.timer = node.create_timer(0.05, self.check, clock=_steady_clock())

    def check(self):
        """Publishers: their matched subscriptions; subscriptions (e.g. to /clock): their publishers."""
        if all((entity.get_subscription_count() if hasattr(entity, "get_subscription_count")
                else entity.get_publisher_count()) >= count for entity, count in self.needs):
            self.publisher.publish(self.message)
            self.timer.cancel()


def exit_on_mission_end(node, team: str = "") -> None:
    """Subscribe ``node`` to the orchestrator's latched /mission/end: on it the node logs the
    announcement and sets ``finished``, so :func:`run_node` ends and the process exits 0 (or, if
    it cannot, is ended with its tracebacks: :mod:`.watchdog`)."""
    from std_msgs.msg import String

    from . import qos, topics

    def on_end(msg):
        if not getattr(node, "finished", False):
            from . import watchdog
            from .host import END_GRACE_S

            node.get_logger().info(f"{watchdog.END_HEARD} ({msg.data}); exiting")
            watchdog.arm(END_GRACE_S + watchdog.STUCK_EXIT_S)    # its process's other nodes may take the grace
        node.finished = True

    node.finished = getattr(node, "finished", False)
    node.create_subscription(String, topics.team_topic(topics.MISSION_END, team), on_end, qos.MISSION_END)


def _steady_clock():
    from rclpy.clock import Clock, ClockType

    return Clock(clock_type=ClockType.STEADY_TIME)
