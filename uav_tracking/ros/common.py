"""What every node shares: the main() idiom, dropped-message accounting, mode parameters."""
from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from ..sim.scenario import ConfigError


class DropCounter:
    """Counts dropped messages by reason and logs them with throttling."""

    def __init__(self, node):
        self.node = node
        self.total = 0
        self.by_reason: dict[str, int] = {}

    def drop(self, topic: str, reason: str) -> None:
        self.total += 1
        key = f"{topic}: {reason}"
        self.by_reason[key] = self.by_reason.get(key, 0) + 1
        self.node.get_logger().warning(f"dropped a message on {topic}: {reason} "
                                       f"({self.total} dropped so far)", throttle_duration_sec=2.0)


def declare_mission(node, modes=("lockstep", "realtime")):
    """Declare ``mode`` and the scenario parameters; (scenario, parameters mapping, mode)."""
    from .params import scenario_from_node

    node.declare_parameter("mode", modes[0])
    scenario, parameters = scenario_from_node(node)
    mode = node.get_parameter("mode").value
    if mode not in modes:
        raise ConfigError(f"parameter mode: must be one of {', '.join(modes)}, not {mode!r}")
    return scenario, parameters, mode


class ReadyAnnouncer:
    """Publishes the node's name on /mission/ready once its publishers have matched the
    subscribers they need, so the orchestrator starts step 0 only when no message can be lost."""

    def __init__(self, node, needs):
        from std_msgs.msg import String

        from . import qos, topics

        self.node = node
        self.needs = list(needs)          # (publisher, matched subscriptions needed)
        self.message = String(data=node.get_fully_qualified_name())
        self.publisher = node.create_publisher(String, topics.READY, qos.LATCHED)
        self.timer = node.create_timer(0.05, self.check, clock=_steady_clock())

    def check(self):
        if all(publisher.get_subscription_count() >= count for publisher, count in self.needs):
            self.publisher.publish(self.message)
            self.timer.cancel()


def _steady_clock():
    from rclpy.clock import Clock, ClockType

    return Clock(clock_type=ClockType.STEADY_TIME)


def run_node(factory, args=None) -> int:
    """Create a node, spin it, and shut down the Jazzy way; a bad scenario exits with status 2."""
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = factory()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok() and not getattr(node, "finished", False):
            executor.spin_once(timeout_sec=0.1)
        code = getattr(node, "exit_code", 0)
    except ConfigError as error:
        print(f"{sys.argv[0]}: error: {error}", file=sys.stderr)
        code = 2
    except rclpy.exceptions.InvalidParameterTypeException as error:
        print(f"{sys.argv[0]}: error: {error}", file=sys.stderr)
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
    return code
