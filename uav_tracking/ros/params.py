"""Typed ROS parameters for the scenario, declared from the same schema the CLI validates.

Each node declares the scenario keys its role uses (:data:`ROLE_USES`; dotted, e.g.
``planner.horizon``): typed, read-only (a mission cannot change under way: ``set_parameters``
answers ``successful=False`` with rclpy's reason), with a description and, where the schema
bounds a value (``BOUNDS``), a ``FloatingPointRange``/``IntegerRange``. The keys a role does not
use are still read from the same params file (rclpy holds every override that applies to the
node) so that the whole scenario is validated by the CLI's schema, one schema in one place.
"""
from __future__ import annotations

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterValueException, ParameterUninitializedException
from rclpy.parameter import Parameter

from ..sim.scenario import (BOUNDS, PER_UAV_KEYS, RADAR_KEYS, REQUIRED, SCHEMA, UAV_KEYS, scenario_from_parameters)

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
