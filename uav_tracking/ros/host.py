"""How nodes run in a process: one (every executable's ``main``, :func:`run_node`) or several on one
executor (``system``'s default layout in lockstep, :func:`run_nodes`).

Before ROS starts, each ``--params-file`` is checked (readable, YAML, and its ``/**`` section a
scenario that ``simulate`` accepts), so that a bad file gives one line naming it and exit status
2; :func:`.params.declare_mission` rejects parameter overrides the node does not declare (a
misspelt key). SIGINT, SIGTERM and SIGHUP stop the nodes in order (each ``close`` runs while ROS
is still up, so its last log lines reach /rosout), and a node exits 0 when the orchestrator
announces the end of a lockstep mission on ``/mission/end``.

Several nodes in one process stay the rclpy nodes they are alone (the same classes, topics,
parameters and QoS); they share one DDS participant, so a message between them is handed over
inside it, not through the shared-memory transport and a semaphore per reader: with 5 UAVs a
lockstep step costs about half the CPU of one process per node (docs/performance.md).
``python -m uav_tracking.ros.host NODES.json`` is what ``system`` runs, the file a JSON list of
``{"role": ROLE, "ros_args": [...]}``, ROLE one of :data:`.system.NODES` and ``ros_args`` the
arguments after that node's ``--ros-args`` (``system`` adds each node's ``name``, for the reader).
"""
from __future__ import annotations

import contextlib
import importlib
import json
import os
from pathlib import Path
import re
import signal
import sys
import tempfile
import time

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy._rclpy_pybind11 import InvalidHandle, RCLError
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from ..sim.processes import forget_interrupt
from ..sim.scenario import ConfigError
from . import watchdog
from .system import NODES


def _split_arguments(argv) -> tuple[list[str], list[str]]:
    """(the arguments between each ``--ros-args`` and the next ``--``, rcl's rule; the others)."""
    ros, other, inside = [], [], False
    for argument in list(argv or [])[1:]:
        if argument in ("--ros-args", "--"):
            inside = argument == "--ros-args"
        else:
            (ros if inside else other).append(argument)
    return ros, other


def ros_arguments(argv) -> list[str]:
    """The arguments between each ``--ros-args`` and the next ``--`` (rcl's rule)."""
    return _split_arguments(argv)[0]


def _after(arguments, flags) -> list[str]:
    """The value that follows each of ``flags`` in ``arguments``, in order."""
    return [arguments[i + 1] for i, argument in enumerate(arguments[:-1]) if argument in flags]


def _usage(program: str, factory) -> str:
    """The node's usage line and the first paragraph of its module's docstring, in plain text."""
    module = sys.modules.get(getattr(factory, "__module__", ""))
    summary = ((module.__doc__ if module else None) or "").strip().split("\n\n")[0]
    summary = re.sub(r":\w+:`~?(?:[\w.]*\.)?(\w+)`", r"\1", summary).replace("``", "")
    return (f"usage: {program} --ros-args --params-file SCENARIO.yaml [-r __ns:=NAMESPACE] [-p NAME:=VALUE ...]\n\n"
            f"{' '.join(summary.split())}\n\nA ROS 2 node: it takes ROS arguments only. The scenario file (e.g. "
            "config/paper_2uav.yaml) is the mission; its parameters, topics and QoS: docs/ros-interface.md.")


def _command_line_refusal(program: str, factory, argv) -> tuple[int, str] | None:
    """(status, text) for a node's command line that is not one: --help (0, the usage), other
    arguments outside --ros-args, or no --params-file nor -p uav_ids (2, one line); None when it
    is fine."""
    own = _split_arguments(argv)[1]
    if any(argument in ("-h", "--help") for argument in own):
        return 0, _usage(program, factory)
    form = f"{program} --ros-args --params-file SCENARIO.yaml [...]; {program} --help"
    if own:
        return 2, f"{program}: error: unrecognized arguments: {' '.join(own)[:200]} (a node takes ROS arguments " \
                  f"only: {form})"
    given = {value.split(":=", 1)[0] for value in _after(ros_arguments(argv), ("-p", "--param"))}
    if not params_files(argv) and "uav_ids" not in given:      # the mission may also come as -p values
        return 2, f"{program}: error: no --params-file: a node reads its mission from a scenario file ({form})"
    return None


def params_files(argv) -> list[str]:
    """The ``--params-file`` paths of a command line, in order."""
    return _after(ros_arguments(argv), ("--params-file",))


def _file_keys(path, node_sections_only: bool = False) -> set:
    """Every dotted parameter name under any ``ros__parameters`` of a params file (none if unreadable;
    ``node_sections_only``: of the sections named for a node, not ``/**``)."""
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

    walk({k: v for k, v in document.items() if str(k) != "/**"} if node_sections_only and isinstance(document, dict)
         else document, "", False)
    return keys


def check_params_file(path) -> None:
    """ConfigError (one line naming ``path``) unless ROS can read it and ``simulate`` would accept
    its ``/**`` section: the nodes and the CLI accept exactly the same scenario files."""
    from ..sim import scenario as scenario_files

    document = scenario_files.load_yaml_file(path)      # the CLI's reader, with its limits
    if not isinstance(document, dict) or not all(isinstance(v, dict) for v in document.values()):
        raise ConfigError(f"{path}: not a ROS 2 parameters file (a mapping of node names, e.g. "
                          "'/**', each holding 'ros__parameters')")
    scenario_files.check_no_mission_outside_the_scenario(document, str(path))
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


def _program() -> str:
    return Path(sys.argv[0]).stem if sys.argv and sys.argv[0] else "node"


class _ArgumentsRefused(Exception):
    """A hosted node's own ROS arguments that rcl refuses (one line, exit status 2)."""


class NodeLost(Exception):
    """Raised by :func:`lose` in a callback of a node hosted with others: nothing after it runs,
    and :func:`run_nodes` removes just that node."""

    def __init__(self, node):
        super().__init__(f"{node.get_name()} lost")
        self.node = node


_hosted = 0          # how many nodes run_nodes hosts in this process


def lose(node) -> None:
    """A node whose UAV the scenario's faults lose (``faults.lost_uavs``) ends here, in its
    callback: alone in its process, by SIGKILL of the process (as a vehicle that falls out of the
    sky: no exception crosses the executor); hosted with others, by :class:`NodeLost`."""
    if _hosted == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    raise NodeLost(node)


END_GRACE_S = 5.0    # several nodes in one process: how long the others may take to hear the end
END_CHECK_S = 0.02   # how often the spin loop looks for the end (rclpy.ok() and the nodes' flags)


class _Turns:
    """The spin loop's turns: each :meth:`spin` runs callbacks for about :data:`END_CHECK_S` of wall
    time, not one. rclpy's EventsExecutor asks ``Context.ok()`` and gives up and takes back the GIL
    every time a spin returns, which a turn per callback paid at every message (a twentieth of a
    lockstep step's CPU, docs/performance.md). A steady timer on one hosted node ends each turn: in
    rclpy 7.1.6 a spin's timeout is honoured only once no event is pending, and a lockstep graph
    always has one pending, so the timeout alone would never let the loop look at its stop flags."""

    def __init__(self, executor):
        self.executor, self.future, self.timer_node = executor, None, None

    def _end(self) -> None:
        if self.future is not None and not self.future.done():
            self.future.set_result(None)

    def spin(self, nodes) -> None:
        if not nodes:
            self.executor.spin_once(timeout_sec=END_CHECK_S)
            return
        if self.timer_node not in nodes:              # the first turn, or that node was lost
            self.timer_node = nodes[0]
            self.timer_node.create_timer(END_CHECK_S, self._end, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.future = Future()
        self.executor.spin_until_future_complete(self.future, timeout_sec=END_CHECK_S)


def run_node(factory, args=None) -> int:
    """Create a node, spin it, and shut down the Jazzy way; a bad params file, scenario or
    parameter exits with status 2 and one line on stderr, and so do arguments outside
    ``--ros-args`` and a missing ``--params-file`` (``--help`` prints the usage)."""
    refusal = _command_line_refusal(_program(), factory, sys.argv if args is None else args)
    if refusal is not None:
        print(refusal[1], file=sys.stderr if refusal[0] else sys.stdout)
        return refusal[0]
    return run_nodes([(factory, None)], args)


def run_nodes(specs, args=None) -> int:
    """Host the nodes ``specs`` [(factory, ROS arguments or None)] in this process, on one executor
    (``factory(**kwargs)`` builds a node; with arguments it is given ``cli_args``, e.g.
    ``["--ros-args", "-r", "__ns:=/uav1", "--params-file", FILE]``; None: the process's own).

    Every node's params files are checked first (a bad one exits with status 2 and one line on
    stderr, as a bad scenario or parameter does). The loop ends on SIGINT, SIGTERM or SIGHUP,
    or once every node is ``finished`` (at most :data:`END_GRACE_S` after the first); every node
    is then closed and destroyed, in order. The status is the first node's non-zero
    ``exit_code``, else 0. A node that raises :class:`NodeLost` (:func:`lose`) is destroyed at once.
    A process stuck once only its exit is left is ended, with its tracebacks (:mod:`.watchdog`)."""
    program = _program()
    argv = sys.argv if args is None else args
    for path in [path for factory, node_args in specs
                 for path in params_files(argv if node_args is None else ["", *node_args])]:
        try:
            check_params_file(path)
        except ConfigError as error:
            print(f"{program}: error: {error}", file=sys.stderr)
            return 2
        except Exception as error:     # whatever a reader lets through: still one line naming the file
            print(f"{program}: error: {path}: {type(error).__name__}: {error}".splitlines()[0], file=sys.stderr)
            return 2
    stop = watchdog.StopRequest()
    try:
        with _stderr_held() as release:
            rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
            release()
    except RuntimeError as error:          # rclpy's RCLError: the arguments or a params file
        stop.restore()
        print(f"{program}: error: {_rcl_error_line(error)}", file=sys.stderr)
        return 2
    nodes = []
    code = 0
    watchdog.enable()                # a process stuck with nothing left but its exit is ended
    try:
        if stop.requested is None:
            executor = EventsExecutor()      # rclpy 7's C++-driven executor: half the CPU of the single-threaded one
            global _hosted
            _hosted = len(specs)
            for factory, node_args in specs:
                try:
                    node = factory() if node_args is None else factory(cli_args=list(node_args))
                except RCLError as error:       # rcl parses a hosted node's own arguments here
                    raise _ArgumentsRefused(_rcl_error_line(error)) from None
                nodes.append(node)
                executor.add_node(node)
            first_finished = None
            lost_nodes = 0
            turns = _Turns(executor)
            while stop.requested is None:
                try:
                    turns.spin(nodes)
                except NodeLost as lost:
                    executor.remove_node(lost.node)
                    nodes.remove(lost.node)
                    lost.node.destroy_node()
                    lost_nodes += 1
                except InvalidHandle:
                    if not lost_nodes:
                        raise
                    # an event the executor had queued for a lost node (a timer's, before its removal)
                now = time.monotonic()
                finished = [getattr(node, "finished", False) for node in nodes]
                if not rclpy.ok() or all(finished):
                    break
                if any(finished):
                    first_finished = first_finished or now
                    if now - first_finished > END_GRACE_S:
                        break
            code = next((c for c in (getattr(node, "exit_code", 0) for node in nodes) if c), 0)
    except (ConfigError, _ArgumentsRefused) as error:
        print(f"{program}: error: {error}", file=sys.stderr)
        code = 2
    except rclpy.exceptions.InvalidParameterTypeException as error:
        print(f"{program}: error: {error}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        forget_interrupt()                  # exit 0 as a stopped node does, not by SIGINT
    finally:
        try:
            watchdog.disarm()      # a close (a bag of any size) has no deadline but a stop signal's
            # Every close() before any destroy, the last node built first: the orchestrator (its
            # bag) closes before the stop deadline however many nodes share the process.
            for node in reversed(nodes):
                closer = getattr(node, "close", None)
                if closer is not None:
                    closer()
            watchdog.arm()                            # what is left: destroy, shutdown, the exit
            for node in reversed(nodes):
                node.destroy_node()
            rclpy.try_shutdown()
        finally:
            stop.restore()
            watchdog.disable()                        # (armed again at the interpreter's exit)
    return code


def node_specs(path) -> list:
    """[(node class, ["--ros-args", ...])] of a nodes file; ValueError naming what is wrong."""
    with open(path) as handle:
        try:
            entries = json.load(handle)
        except json.JSONDecodeError as error:
            raise ValueError(f"{path}: not JSON ({error})") from None
    if not isinstance(entries, list) or not entries:
        raise ValueError(f"{path}: expected a non-empty JSON list of nodes")
    specs = []
    for index, entry in enumerate(entries):
        role = entry.get("role") if isinstance(entry, dict) else None
        arguments = entry.get("ros_args") if isinstance(entry, dict) else None
        if role not in NODES or not isinstance(arguments, list) \
                or not all(isinstance(a, str) for a in arguments):
            raise ValueError(f"{path}: node {index}: expected {{'role': one of {sorted(NODES)}, "
                             "'ros_args': [strings]}")
        module, name = NODES[role]
        specs.append((getattr(importlib.import_module(module), name), ["--ros-args", *arguments]))
    return specs


def main(args=None) -> int:
    """``python -m uav_tracking.ros.host NODES.json``: the nodes of a nodes file in this process."""
    argv = sys.argv if args is None else args
    if len(argv) != 2:
        print("usage: python -m uav_tracking.ros.host NODES.json", file=sys.stderr)
        return 2
    try:
        specs = node_specs(argv[1])
    except (OSError, ValueError) as error:
        print(f"host: error: {error}", file=sys.stderr)
        return 2
    return run_nodes(specs, [argv[0]])


if __name__ == "__main__":
    # Through the imported module, not this __main__ copy of it: the nodes raise its NodeLost.
    from uav_tracking.ros import host

    raise SystemExit(host.main())
