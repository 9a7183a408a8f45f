"""Typed ROS parameters for the scenario, declared from the same schema the CLI validates.

Each node declares the scenario keys its role uses (:data:`ROLE_USES`; dotted, e.g.
``planner.horizon``): typed, read-only (a mission cannot change under way: ``set_parameters``
answers ``successful=False`` with rclpy's reason), with a description and, where the schema
bounds a value (``BOUNDS``), a ``FloatingPointRange``/``IntegerRange``. The keys a role does not
use are still read from the same params file (rclpy holds every override that applies to the
node) so that the whole scenario is validated by the CLI's schema, one schema in one place.

The node parameters besides the scenario are declared here too: ``mode`` and ``mission_start``
(:func:`declare_mission`), a per-UAV node's ``uav_id`` and ``barrier_timeout``
(:func:`declare_uav`), and each node's own (:func:`declare_tunable`).
"""
from __future__ import annotations

import re
import sys

import yaml
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterUninitializedException)
from rclpy.parameter import Parameter

from ..core.wire import MissionOrigin, wall_time_origin_ns
from ..sim.scenario import (BOUNDS, PER_UAV_KEYS, RADAR_KEYS, REQUIRED, SCHEMA, UAV_KEYS, ConfigError,
                            check_value, scenario_from_parameters)
from . import topics
from .host import _file_keys, params_files, ros_arguments
from .topics import MISSION_START

_TYPES = {float: Parameter.Type.DOUBLE, int: Parameter.Type.INTEGER, bool: Parameter.Type.BOOL,
          str: Parameter.Type.STRING}
MISSION = {"name", "time_step", "duration", "seed", "uav_ids"}
SENSOR = {"sigma_range", "sigma_bearing", *RADAR_KEYS}


def _uav_key(name: str) -> str | None:
    """``cruise_speed`` of ``uav.cruise_speed`` or ``uav3.cruise_speed`` (None for other keys)."""
    head, _, tail = name.partition(".")
    return tail if tail and (head == "uav" or (head.startswith("uav") and head[3:].isdigit())) else None


def _vehicle_uses(name: str) -> bool:
    key = _uav_key(name)
    return (name in MISSION or name.startswith(("wind.", "faults.")) or key in UAV_KEYS
            or key == "initial_state")


def _radar_uses(name: str) -> bool:
    return name in MISSION or _uav_key(name) in SENSOR


def _target_uses(name: str) -> bool:
    return name in MISSION or name.startswith("target.")


ROLE_USES = {
    "orchestrator": lambda name: True,                  # it publishes and records the whole scenario
    "uav_node": lambda name: not name.startswith("target."),
    "vehicle_sim": _vehicle_uses,
    "radar_node": _radar_uses,
    "target_sim": _target_uses,
}


def _parameter_type(kind, rule):
    if kind is list:
        return Parameter.Type.INTEGER_ARRAY if rule in ("ids", "int_list") else Parameter.Type.DOUBLE_ARRAY
    return _TYPES[kind]


def _flatten(schema, prefix=""):
    for key, spec in schema.items():
        if isinstance(spec, dict):
            yield from _flatten(spec, f"{prefix}{key}.")
        else:
            yield prefix + key, spec


def _bound_key(name: str) -> str:
    key = _uav_key(name)
    return f"uav.{key}" if key is not None else name


def descriptor(name: str, kind, rule) -> ParameterDescriptor:
    """Read-only, typed, described, with the schema's range where it has one."""
    bounds = BOUNDS.get(_bound_key(name))
    text = f"scenario key {name}"
    if isinstance(rule, tuple):
        text += f": one of {', '.join(rule)}"
    out = ParameterDescriptor(type=_parameter_type(kind, rule).value, read_only=True)
    if bounds is not None:
        low, high, unit, why = bounds
        text += f" ({unit})" if unit else ""
        text += f", in [{low:g}, {high:g}]" + (f": {why}" if why else "")
        if kind is float:
            out.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
        elif kind is int:
            out.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
    out.description = text + " (read-only: fixed for the mission; see docs/scenarios.md)"
    return out


def _declare(node, name, kind, rule, default):
    described = descriptor(name, kind, rule)
    try:
        if default is REQUIRED or default is None:
            node.declare_parameter(name, _parameter_type(kind, rule), described)
        else:
            node.declare_parameter(name, default, described)
    except InvalidParameterTypeException as error:
        # e.g. -p duration:=20 for a double: the schema's reason ("write 20.0, not 20"), as the
        # CLI gives it, rather than rclpy's type names
        check_value(_override(node, name), kind, rule, name, f"parameters of {node.get_name()}")
        raise ConfigError(f"parameters of {node.get_name()}: {name}: {error}") from None
    except InvalidParameterValueException:
        # Outside the range: declare it unbounded, so that the schema's validation (the CLI's)
        # rejects it with its own reason, naming the key as ``simulate`` does.
        described.floating_point_range, described.integer_range = [], []
        node.declare_parameter(name, default if default not in (REQUIRED, None) else _parameter_type(kind, rule),
                               described)


def _value(node, name):
    try:
        return node.get_parameter(name).value
    except ParameterUninitializedException:
        return None


def _override(node, name):
    """The value the params file (or ``-p``) gives a key this node does not declare, if any."""
    parameter = (getattr(node, "_parameter_overrides", {}) or {}).get(name)
    return None if parameter is None else parameter.value


def scenario_parameters(node, role: str = "orchestrator") -> dict:
    """Declare the scenario parameters ``role`` uses on ``node``; the whole scenario as a nested
    mapping (the keys it does not use from its overrides)."""
    uses = ROLE_USES[role]
    _declare(node, "uav_ids", list, "ids", REQUIRED)
    ids = _value(node, "uav_ids")
    nested: dict = {}
    entries = list(_flatten(SCHEMA))
    for uav_id in list(ids or []):
        entries += [(f"uav{uav_id}.{key}", spec) for key, spec in PER_UAV_KEYS.items()]
    for name, (kind, rule, default) in entries:
        if name == "uav_ids":
            value = ids
        elif uses(name):
            _declare(node, name, kind, rule, default)
            value = _value(node, name)
        else:
            value = _override(node, name)
        if value is None:
            continue
        if kind is list:
            value = [int(v) for v in value] if rule in ("ids", "int_list") else [float(v) for v in value]
        parent = nested
        *path, last = name.split(".")
        for part in path:
            parent = parent.setdefault(part, {})
        parent[last] = value
    return nested


def is_scenario_key(name: str, uav_ids=()) -> bool:
    """True for a key of the scenario schema (a node that does not use it takes it unread)."""
    keys = {name for name, _ in _flatten(SCHEMA)}
    per_uav = {f"uav{i}.{key}" for i in uav_ids for key in PER_UAV_KEYS}
    return name in keys or name in per_uav


def scenario_from_node(node, role: str = "orchestrator"):
    """(scenario, parameters mapping) from the node's parameters."""
    parameters = scenario_parameters(node, role)
    return scenario_from_parameters(parameters, f"parameters of {node.get_fully_qualified_name()}"), parameters


def declare_mission(node, role: str, modes=("lockstep", "realtime")):
    """Declare ``mode`` and the scenario parameters ``role`` uses; (scenario, parameters mapping,
    mode). All of them read-only: a mission does not change under way.

    Call it once the node has declared its own parameters: any override left undeclared (from a
    params file or ``-p``) that is not a scenario key is an unknown key, a ConfigError, as
    ``simulate`` rejects it.
    """
    node.declare_parameter("mode", modes[0], ParameterDescriptor(
        type=ParameterType.PARAMETER_STRING, read_only=True,
        description=f"run mode, one of {', '.join(modes)} (read-only)"))
    declare_tunable(node, MISSION_START, 0, "wall time: the mission's t = 0, whole s since the epoch, the same "
                    "for every node of the mission (0: this node's start, floored to whole seconds and steps; "
                    "on sim time, the clock's 0: give a replayed wall-time bag's, which replay prints; "
                    "ignored in lockstep; read-only)", 0, 10**11, read_only=True)
    scenario, parameters = scenario_from_node(node, role)
    for said in scenario.warnings:        # as the CLI warns of them (a weak radar, a key without effect)
        node.get_logger().warning(said)
    mode = node.get_parameter("mode").value
    if mode not in modes:
        raise ConfigError(f"parameter mode: must be one of {', '.join(modes)}, not {mode!r}")
    reject_unknown_overrides(node)
    reject_dropped_overrides(node)
    return scenario, parameters, mode


def mission_origin(node, time_step_ns: int) -> MissionOrigin:
    """The mission's t = 0 on ``node``'s clock (:class:`~uav_tracking.core.wire.MissionOrigin`):
    the clock's 0 in lockstep (its stamps are /clock's); in real time the ``mission_start``
    parameter if given (also on sim time: a replayed wall-time bag's /clock is the epoch, and
    ``replay`` prints the bag's mission_start to give), else the clock's 0 on sim time and, on
    wall time, this node's start on a grid of whole seconds and steps
    (:func:`~uav_tracking.core.wire.wall_time_origin_ns`), with a warning."""
    if node.get_parameter("mode").value != "realtime":
        return MissionOrigin(0)
    start = node.get_parameter(MISSION_START).value
    if start > 0:
        return MissionOrigin(start * 1_000_000_000)
    if node.get_parameter("use_sim_time").value:
        return MissionOrigin(0)
    origin = MissionOrigin(wall_time_origin_ns(node.get_clock().now().nanoseconds, time_step_ns))
    node.get_logger().warning(f"wall time without mission_start: the mission's t = 0 is this node's start, "
                              f"{origin.start_ns // 1_000_000_000} s since the epoch (give every node of "
                              "the mission the same -p mission_start:=<epoch s>)")
    return origin


def reject_unknown_overrides(node, argv=None) -> None:
    """ConfigError naming the file (or ``-p``) and the key of an override ``node`` never declared.

    rclpy keeps every override that applies to the node (``/**`` and the node's own sections of
    each params file, ``-p``) in ``_parameter_overrides``; those the node did not declare would
    otherwise be ignored silently. ``qos_overrides.*`` are rclpy's own.
    """
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    ids = overrides["uav_ids"].value if "uav_ids" in overrides else ()
    unknown = sorted(name for name in overrides
                     if not node.has_parameter(name) and not name.startswith("qos_overrides.")
                     and not is_scenario_key(name, ids or ()))
    if not unknown:
        return
    key = unknown[0]
    where = f"not a parameter of {node.get_fully_qualified_name()}"
    for path in params_files(sys.argv if argv is None else argv):
        if key in _file_keys(path):
            raise ConfigError(f"{path}: {key}: unknown key ({where})")
    raise ConfigError(f"parameter {key}: unknown key ({where})")


# How rcl reads a -p value's text (rcl_yaml_param_parser): its boolean words, a C integer
# literal (strtol, base 0: 010 is octal), else a double (strtod: 1e3, .5, 0x1p9, inf, YAML's .inf).
_RCL_BOOLS = {"true", "false", "yes", "no", "on", "off", "y", "n"}
_RCL_INTEGER = re.compile(r"[+-]?(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)")
_YAML_SPECIAL_FLOATS = {".inf", "+.inf", "-.inf", ".nan"}


def _rcl_reads_as(text: str, value) -> bool:
    """Whether rcl may read a ``-p`` value's text as a value of ``value``'s type (bool, int or
    float); when unsure, yes."""
    text = text.strip()
    if isinstance(value, bool):
        return text.lower() in _RCL_BOOLS
    if _RCL_INTEGER.fullmatch(text):
        return True                       # an integer (for a double, rclpy's own type error follows)
    if isinstance(value, int):
        return False
    if text.lower() in _YAML_SPECIAL_FLOATS:
        return True
    hexadecimal = text.lower().lstrip("+-").startswith("0x")
    try:
        (float.fromhex if hexadecimal else float)(text)
    except ValueError:
        return False
    return "_" not in text                 # Python reads 1_000, strtod does not


def reject_dropped_overrides(node, argv=None) -> None:
    """ConfigError for a ``-p NAME:=VALUE`` that rcl dropped without a word.

    rcl keeps a parameter's values of each type side by side and rclpy reads them in a fixed
    order, so after a params file that gives ``seed: 1``, ``-p seed:=1.5`` leaves ``seed`` 1, and
    ``-p planner.horizon:=10.0`` leaves the horizon 9. A ``-p`` without a node name that is the
    last word on a key (no params file after it names the key, no node section of one names it)
    must be of the type the node holds; if the node holds a bool, an integer or a double that the
    ``-p`` text cannot be, rcl dropped it: refused with the schema's reason where it gives one.
    Strings and arrays are not judged (rcl's quoting and element types are not worth guessing:
    a legitimate value must never be refused).
    """
    arguments = ros_arguments(sys.argv if argv is None else argv)
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    last, ruled = {}, set()             # key -> the text of its last plain -p; keys a later file or a node section sets
    for flag, value in zip(arguments, arguments[1:]):
        if flag == "--params-file":
            ruled |= _file_keys(value, node_sections_only=True)
            for key in _file_keys(value):
                last.pop(key, None)
        elif flag in ("-p", "--param") and ":=" in value:
            name, text = value.split(":=", 1)
            if ":" not in name:                           # node:name applies to one node: not judged
                last[name] = text
    for key, text in sorted(last.items()):
        held = overrides.get(key)
        if key in ruled or held is None or not isinstance(held.value, (bool, int, float)) \
                or _rcl_reads_as(text, held.value):
            continue
        spec = dict(_flatten(SCHEMA)).get(key) or PER_UAV_KEYS.get(_uav_key(key) or "")
        reason = f"not a {held.type_.name.lower()} as rcl reads it"
        if spec is not None:
            try:
                check_value(yaml.safe_load(text), spec[0], spec[1], key, "-p")
            except ConfigError as error:
                reason = str(error).removeprefix(f"-p: {key}: ")
            except yaml.YAMLError:
                pass
        raise ConfigError(f"-p {key}:={text}: {reason} (rcl did not apply it, the node holds {held.value!r}: rcl "
                          "drops a -p whose type differs from the value the key already has)")


def declare_uav(node, role: str, modes, barrier_what: str):
    """The parameters of a per-UAV node (``uav_node``, ``vehicle_sim``): ``uav_id`` (from the
    namespace ``.../uavN``), ``barrier_timeout``, then the mission; (team, scenario, mode, uav_id,
    this UAV's setup). Call it after the node's own other parameters are declared."""
    team = topics.team_of(node.get_namespace(), uav=True)
    declare_tunable(node, "uav_id", topics.uav_id_of(node.get_namespace()) or 0,
                    f"which UAV of uav_ids this {role} is (default: N of the namespace .../uavN; read-only)",
                    0, 1_000_000, read_only=True)
    declare_tunable(node, "barrier_timeout", 5.0, f"lockstep: wall s to wait for {barrier_what}", 0.01, 3600.0)
    scenario, _, mode = declare_mission(node, role, modes)
    uav_id = node.get_parameter("uav_id").value
    setup = next((u for u in scenario.uavs if u.profile.uav_id == uav_id), None)
    if setup is None:
        raise ConfigError(f"{scenario.source}: uav_id: {uav_id} is not in uav_ids "
                          f"{[u.profile.uav_id for u in scenario.uavs]} (set -p uav_id:=N or the namespace /uavN)")
    return team, scenario, mode, uav_id, setup


def declare_tunable(node, name: str, default, description: str, low=None, high=None, read_only=False):
    """A node parameter besides the scenario: typed, described, range-checked by rclpy (a value
    outside it, set at start or by ``set_parameters``, is refused with the reason); its current
    value is always ``node.get_parameter(name).value``."""
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    if low is not None and isinstance(default, float):
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
    elif low is not None and isinstance(default, int) and not isinstance(default, bool):
        descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
    try:
        return node.declare_parameter(name, default, descriptor).value
    except (InvalidParameterValueException, InvalidParameterTypeException) as error:
        raise ConfigError(f"parameter {name}: {error}") from None
