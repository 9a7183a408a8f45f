"""Typed ROS parameters for the scenario, declared from the same schema the CLI validates.

Every node declares the scenario keys (dotted, e.g. ``planner.horizon``) with their types and
reads them back into the mapping that :func:`~uav_tracking.sim.scenario.scenario_from_parameters`
validates, so a node and the CLI accept exactly the same files.
"""
from __future__ import annotations

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter

from ..sim.scenario import PER_UAV_KEYS, REQUIRED, SCHEMA, scenario_from_parameters

_TYPES = {float: Parameter.Type.DOUBLE, int: Parameter.Type.INTEGER, bool: Parameter.Type.BOOL,
          str: Parameter.Type.STRING}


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


def _declare(node, name, kind, rule, default):
    descriptor = ParameterDescriptor(description=f"scenario key {name}")
    if default is REQUIRED or default is None:
        node.declare_parameter(name, _parameter_type(kind, rule), descriptor)
    else:
        node.declare_parameter(name, default, descriptor)


def _value(node, name):
    try:
        return node.get_parameter(name).value
    except ParameterUninitializedException:
        return None


def scenario_parameters(node) -> dict:
    """Declare and read the scenario parameters of ``node`` as a nested mapping."""
    _declare(node, "uav_ids", list, "ids", REQUIRED)
    ids = _value(node, "uav_ids")
    nested: dict = {}
    entries = list(_flatten(SCHEMA))
    for uav_id in list(ids or []):
        entries += [(f"uav{uav_id}.{key}", spec) for key, spec in PER_UAV_KEYS.items()]
    for name, (kind, rule, default) in entries:
        if name != "uav_ids":
            _declare(node, name, kind, rule, default)
        value = _value(node, name)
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


def scenario_from_node(node):
    """(scenario, parameters mapping) from the node's declared parameters."""
    parameters = scenario_parameters(node)
    return scenario_from_parameters(parameters, f"parameters of {node.get_fully_qualified_name()}"), parameters
