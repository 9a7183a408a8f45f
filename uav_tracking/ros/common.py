"""What every node shares: the main() idiom, dropped-message accounting, mode parameters.

:func:`run_node` is every node's ``main``. Before ROS starts it checks each ``--params-file``
(readable, YAML, and its ``/**`` section a scenario that ``simulate`` accepts), so that a bad file
gives one line naming it and exit status 2; :func:`.params.declare_mission` rejects parameter
overrides the node does not declare (a misspelt key). SIGINT, SIGTERM and SIGHUP stop the node in order
(its ``close`` runs while ROS is still up, so its last log lines reach /rosout), and a node exits
0 when the orchestrator announces the end of a lockstep mission on ``/mission/end``.
"""
from __future__ import annotations

import contextlib
import math
import os
from pathlib import Path
import re
import signal
import sys
import tempfile
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.signals import SignalHandlerOptions

from ..sim.scenario import ConfigError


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


class SizeLimit:
    """Serialized messages of one kind, deserialized only up to twice the size of the largest
    well-formed one (``largest``): a 1e4-point control sequence took 0.1 s to deserialize and a
    1e5-detection scan 30 ms, before any check on their fields could refuse them."""

    def __init__(self, largest, what: str):
        from rclpy.serialization import serialize_message

        self.msg_type, self.what = type(largest), what
        self.max_bytes = 2 * len(serialize_message(largest))

    def read(self, raw: bytes):
        """The message of ``raw``; Malformed, unread, if it is larger than the limit, and Malformed
        if it does not deserialize (a typed subscription's rmw drops such bytes; raw, rclpy raises
        its RMWError, which escaped the callbacks and ended the node)."""
        from rclpy.serialization import deserialize_message

        from .convert import Malformed

        if len(raw) > self.max_bytes:
            raise Malformed(f"{len(raw)} bytes, more than {self.what}")
        try:
            return deserialize_message(raw, self.msg_type)
        except Exception as error:          # whatever the C layer raises on bytes that are not the type
            raise Malformed(f"does not deserialize as {self.msg_type.__name__} "
                            f"({type(error).__name__}: {str(error).splitlines()[0][:100] if str(error) else ''})") from None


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
    announcement and sets ``finished``, so :func:`run_node` ends and the process exits 0."""
    from std_msgs.msg import String

    from . import qos, topics

    def on_end(msg):
        if not getattr(node, "finished", False):
            node.get_logger().info(f"the orchestrator ended the mission ({msg.data}); exiting")
        node.finished = True

    node.finished = getattr(node, "finished", False)
    node.create_subscription(String, topics.team_topic(topics.MISSION_END, team), on_end, qos.MISSION_END)


def _steady_clock():
    from rclpy.clock import Clock, ClockType

    return Clock(clock_type=ClockType.STEADY_TIME)


def ros_arguments(argv) -> list[str]:
    """The arguments between each ``--ros-args`` and the next ``--`` (rcl's rule)."""
    out, inside = [], False
    for argument in list(argv or [])[1:]:
        if argument == "--ros-args":
            inside = True
        elif argument == "--":
            inside = False
        elif inside:
            out.append(argument)
    return out


def params_files(argv) -> list[str]:
    """The ``--params-file`` paths of a command line, in order."""
    arguments = ros_arguments(argv)
    return [arguments[i + 1] for i, argument in enumerate(arguments[:-1]) if argument == "--params-file"]


def _file_keys(path) -> set:
    """Every dotted parameter name under any ``ros__parameters`` of a params file (none if unreadable)."""
    from ..sim.scenario import load_yaml_file

    try:
        document = load_yaml_file(path)
    except ConfigError:
        return set()
    keys = set()

    def walk(mapping, prefix, parameters):
        if not isinstance(mapping, dict):
            return
        for key, value in mapping.items():
            key = str(key)
            if parameters:
                if isinstance(value, dict):
                    walk(value, f"{prefix}{key}.", True)
                else:
                    keys.add(prefix + key)
            elif key == "ros__parameters":
                walk(value, "", True)
            else:
                walk(value, "", False)

    walk(document, "", False)
    return keys


def check_params_file(path) -> None:
    """ConfigError (one line naming ``path``) unless ROS can read it and ``simulate`` would accept
    its ``/**`` section: the nodes and the CLI accept exactly the same scenario files."""
    from ..sim import scenario as scenario_files

    document = scenario_files.load_yaml_file(path)      # the CLI's reader, with its limits
    if not isinstance(document, dict) or not all(isinstance(v, dict) for v in document.values()):
        raise ConfigError(f"{path}: not a ROS 2 parameters file (a mapping of node names, e.g. "
                          "'/**', each holding 'ros__parameters')")
    if "/**" in document:
        scenario_files.load_scenario(path)


@contextlib.contextmanager
def _stderr_held():
    """Hold what is written on file descriptor 2 (rcl logs there before it raises); yields a
    function that writes the held output out (for when it was not an error)."""
    sys.stderr.flush()
    saved = os.dup(2)
    held = tempfile.TemporaryFile()
    os.dup2(held.fileno(), 2)

    def release():
        held.seek(0)
        data = held.read()
        if data:
            os.write(2, data)

    try:
        yield release
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        held.close()


def _rcl_error_line(error) -> str:
    """One line from an RCLError of ``rcl_init`` (it names the params file and the reason)."""
    text = str(error)
    match = re.search(r"--params-file (.*?)'.*?Error: (.*?)(?:, at |$)", text)
    if match:
        return f"{match.group(1)}: not a valid ROS 2 parameters file: {match.group(2)}"
    return f"invalid ROS arguments: {text.split(', at ')[0]}"


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
STOP_DEADLINE_S = 4          # after a stop signal, SIGALRM ends a node that has not exited by then


class StopRequest:
    """SIGINT, SIGTERM and SIGHUP set ``requested`` (the spin loop then ends and the node closes
    in order); a node still running ``STOP_DEADLINE_S`` later is ended by SIGALRM."""

    def __init__(self):
        self.requested = None
        self.previous = {s: signal.signal(s, self.handle) for s in STOP_SIGNALS}

    def handle(self, signum, _frame):
        if self.requested is None:
            self.requested = signum
            signal.alarm(STOP_DEADLINE_S)

    def restore(self):
        """Put the previous handlers back and cancel the deadline (the node has closed)."""
        signal.alarm(0)
        for s, old in self.previous.items():
            signal.signal(s, old)


def _program() -> str:
    return Path(sys.argv[0]).stem if sys.argv and sys.argv[0] else "node"


def run_node(factory, args=None) -> int:
    """Create a node, spin it, and shut down the Jazzy way; a bad params file, scenario or
    parameter exits with status 2 and one line on stderr."""
    program = _program()
    argv = sys.argv if args is None else args
    for path in params_files(argv):
        try:
            check_params_file(path)
        except ConfigError as error:
            print(f"{program}: error: {error}", file=sys.stderr)
            return 2
        except Exception as error:     # whatever a reader lets through: still one line naming the file
            print(f"{program}: error: {path}: {type(error).__name__}: {error}".splitlines()[0], file=sys.stderr)
            return 2
    stop = StopRequest()
    try:
        with _stderr_held() as release:
            rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
            release()
    except RuntimeError as error:          # rclpy's RCLError: the arguments or a params file
        stop.restore()
        print(f"{program}: error: {_rcl_error_line(error)}", file=sys.stderr)
        return 2
    node = None
    code = 0
    try:
        if stop.requested is None:
            node = factory()
            executor = EventsExecutor()      # rclpy 7's C++-driven executor: half the CPU of the single-threaded one
            executor.add_node(node)
            while rclpy.ok() and stop.requested is None and not getattr(node, "finished", False):
                executor.spin_once(timeout_sec=0.1)
            code = getattr(node, "exit_code", 0)
    except ConfigError as error:
        print(f"{program}: error: {error}", file=sys.stderr)
        code = 2
    except rclpy.exceptions.InvalidParameterTypeException as error:
        print(f"{program}: error: {error}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            closer = getattr(node, "close", None)
            if closer is not None:
                closer()
            node.destroy_node()
        rclpy.try_shutdown()
        stop.restore()
    return code
