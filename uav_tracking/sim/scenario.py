"""Scenario files: one YAML format for the CLI and the ROS nodes.

A scenario file is a ROS 2 parameters file whose ``/**: ros__parameters:`` section holds the
whole mission (every node reads the same file). Units are SI (metres, seconds, radians).
Errors name the file and the key and raise :class:`ConfigError` (the CLI exits with status 2).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
import math
import re
from pathlib import Path

import numpy as np
import yaml

from ..core.agent import AgentSettings, EstimatorSettings, UavProfile
from ..core.faults import FaultSettings
from ..core.kinematics import UavLimits
from ..core.lvfg import LvfgSettings
from ..core.motion_models import ConstantVelocity, LinearMotionModel, Singer
from ..core.planner import PlannerSettings
from ..core.radar import RadarNoise


class ConfigError(ValueError):
    """A scenario file problem, worded as ``FILE: KEY: what is wrong``."""


POSITIVE = "positive"
NONNEGATIVE = "nonnegative"

# key -> (type, constraint, default or REQUIRED)
REQUIRED = object()
UAV_KEYS = {
    "cruise_speed": (float, POSITIVE, REQUIRED),
    "max_speed_change": (float, POSITIVE, REQUIRED),
    "max_turn_rate": (float, POSITIVE, REQUIRED),
    "speed_time_constant": (float, POSITIVE, REQUIRED),
    "turn_rate_time_constant": (float, POSITIVE, REQUIRED),
    "sigma_range": (float, POSITIVE, REQUIRED),
    "sigma_bearing": (float, POSITIVE, REQUIRED),
}
SCHEMA = {
    "name": (str, None, REQUIRED),
    "time_step": (float, POSITIVE, REQUIRED),
    "duration": (float, POSITIVE, REQUIRED),
    "seed": (int, NONNEGATIVE, 0),
    "method": (str, ("mpc", "lvfg"), "mpc"),
    "standoff_radius": (float, POSITIVE, REQUIRED),
    "arrival_tolerance": (float, POSITIVE, 0.05),
    "uav_ids": (list, "ids", REQUIRED),
    "neighbour_max_age": (float, POSITIVE, 2.0),
    "target": {
        "model": (str, ("constant_velocity", "singer", "recorded"), REQUIRED),
        "trajectory_file": (str, None, None),
        "first_fix": (int, NONNEGATIVE, 0),
        "last_fix": (int, None, -1),
        "initial_position": (list, 2, [0.0, 0.0]),
        "initial_velocity": (list, 2, [0.0, 0.0]),
        "maneuver_time_constant": (float, POSITIVE, 20.0),
        "acceleration_std": (float, NONNEGATIVE, 0.0),
    },
    "estimator": {
        "model": (str, ("constant_velocity", "singer"), REQUIRED),
        "noise_density": (float, NONNEGATIVE, 0.01),
        "maneuver_time_constant": (float, POSITIVE, 20.0),
        "acceleration_variance": (float, POSITIVE, 1.0),
        "initial_velocity_std": (float, POSITIVE, 10.0),
        "initial_acceleration_std": (float, POSITIVE, 1.0),
        "initial_covariance_diagonal": (list, "positive_vector", None),
    },
    "planner": {
        "horizon": (int, POSITIVE, 9),
        "initial_step": (float, POSITIVE, 0.02),
        "termination_step": (float, POSITIVE, 0.001),
        "max_iterations": (int, POSITIVE, 200),
        "gradient_normalization": (bool, None, True),
        "consistent_direction": (bool, None, True),
        "orbit_direction": (str, ("auto", "ccw", "cw"), "auto"),
        "kernel": (str, ("auto", "compiled", "numpy"), "auto"),
        "objective": (str, ("paper", "standoff_geometry"), "paper"),
        "geometry_tolerance": (float, POSITIVE, 0.001),
        "min_separation": (float, NONNEGATIVE, 100.0),
    },
    "lvfg": {
        "heading_gain": (float, POSITIVE, 0.5),
        "phase_gain": (float, NONNEGATIVE, 10.0),
        "phase_spacing_deg": (float, POSITIVE, None),
        "orbit_direction": (str, ("ccw", "cw"), "ccw"),
    },
    "uav": UAV_KEYS,
    "faults": {
        "link_drop_probability": (float, "probability", 0.0),
        "link_delay_steps": (int, NONNEGATIVE, 0),
        "outage_start": (float, NONNEGATIVE, None),
        "outage_end": (float, NONNEGATIVE, None),
        "lost_uavs": (list, "int_list", None),
        "loss_times": (list, "float_list", None),
    },
}
PER_UAV_KEYS = {"initial_state": (list, 5, REQUIRED),
                **{key: (kind, rule, None) for key, (kind, rule, _) in UAV_KEYS.items()}}


@dataclass(frozen=True)
class UavSetup:
    profile: UavProfile
    initial_state: np.ndarray


@dataclass(frozen=True)
class Scenario:
    """A validated mission."""

    name: str
    time_step: float
    duration: float
    seed: int
    standoff_radius: float
    arrival_tolerance: float
    target_model: LinearMotionModel | None  # truth model (None: a recorded trajectory)
    target_initial_state: np.ndarray | None
    target_trajectory: tuple | None
    agent: AgentSettings
    uavs: tuple[UavSetup, ...]
    faults: FaultSettings = FaultSettings()
    source: str = "<dict>"

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.time_step))

    @property
    def team(self) -> list[UavProfile]:
        return [uav.profile for uav in self.uavs]

    @property
    def method(self) -> str:
        return self.agent.method

    def with_overrides(self, method=None, seed=None, duration=None) -> "Scenario":
        """A copy with the CLI's --method, --seed, --duration applied."""
        out = self
        if method is not None:
            if method not in ("mpc", "lvfg"):
                raise ConfigError(f"--method: must be mpc or lvfg, not {method!r}")
            out = replace(out, agent=replace(out.agent, method=method))
        if seed is not None:
            if seed < 0:
                raise ConfigError("--seed: must be a non-negative integer")
            out = replace(out, seed=int(seed))
        if duration is not None:
            if not (duration > 0 and math.isfinite(duration)):
                raise ConfigError("--duration: must be a positive number of seconds")
            out = replace(out, duration=float(duration))
        return out


def parameters_section(document, source: str) -> dict:
    """The ``/**: ros__parameters:`` mapping of a ROS 2 parameters document."""
    if not isinstance(document, dict) or "/**" not in document:
        raise ConfigError(f"{source}: '/**': missing (a scenario file is a ROS 2 parameters file "
                          "whose '/**: ros__parameters:' section holds the mission)")
    section = document["/**"]
    if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
        raise ConfigError(f"{source}: '/**.ros__parameters': missing or not a mapping")
    return section["ros__parameters"]


def load_scenario(path, faults=None) -> Scenario:
    """Read and validate a scenario file (and a faults file merged into it, if given)."""
    path = Path(path)
    source = str(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise ConfigError(f"{source}: cannot read: {error.strerror}") from None
    try:
        document = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ConfigError(f"{source}: not valid YAML: {error}".splitlines()[0]) from None
    parameters = parameters_section(document, source)
    if faults is not None:
        parameters = merge_faults(parameters, faults)
        source = f"{source} + {faults}"
    return scenario_from_parameters(parameters, source)


def _check(value, kind, rule, key, source):
    where = f"{source}: {key}"
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if isinstance(value, int):
            raise ConfigError(f"{where}: write {value}.0, not {value} (ROS parameters are typed: "
                              "a float must be written as a float)")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: must be finite")
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
    elif kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
    elif kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
    elif kind is list:
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if rule == "int_list":
            if not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
                raise ConfigError(f"{where}: expected integers, got {value!r}")
            return list(value)
        if rule == "ids":
            if not value:
                raise ConfigError(f"{where}: the team needs at least one UAV")
            if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in value):
                raise ConfigError(f"{where}: UAV ids must be integers >= 1")
            if len(set(value)) != len(value):
                raise ConfigError(f"{where}: UAV ids must be unique")
            return list(value)
        if not all(isinstance(v, float) and math.isfinite(v) for v in value):
            raise ConfigError(f"{where}: expected finite floats (written like 1.0), got {value!r}")
        value = [float(v) for v in value]
        if isinstance(rule, int) and len(value) != rule:
            raise ConfigError(f"{where}: expected {rule} numbers, got {len(value)}")
        if rule == "positive_vector" and not all(v > 0 for v in value):
            raise ConfigError(f"{where}: every entry must be positive")
        return value
    if rule == "probability" and not 0.0 <= value <= 1.0:
        raise ConfigError(f"{where}: must be a probability in [0, 1], got {value!r}")
    if rule == POSITIVE and not value > 0:
        raise ConfigError(f"{where}: must be positive, got {value!r}")
    if rule == NONNEGATIVE and not value >= 0:
        raise ConfigError(f"{where}: must be non-negative, got {value!r}")
    if isinstance(rule, tuple) and value not in rule:
        raise ConfigError(f"{where}: must be one of {', '.join(rule)}, got {value!r}")
    return value


def _validate(mapping, schema, prefix, source, extra_sections=()):
    if not isinstance(mapping, dict):
        raise ConfigError(f"{source}: {prefix.rstrip('.') or '/**.ros__parameters'}: expected a mapping")
    unknown = sorted(set(mapping) - set(schema) - set(extra_sections))
    if unknown:
        raise ConfigError(f"{source}: {prefix}{unknown[0]}: unknown key")
    out = {}
    for key, spec in schema.items():
        if isinstance(spec, dict):
            out[key] = _validate(mapping.get(key, {}), spec, f"{prefix}{key}.", source)
            continue
        kind, rule, default = spec
        if key not in mapping:
            if default is REQUIRED:
                raise ConfigError(f"{source}: {prefix}{key}: missing")
            out[key] = default
            continue
        out[key] = _check(mapping[key], kind, rule, prefix + key, source)
    return out


def _faults(values, ids, source) -> FaultSettings:
    lost, times = values["lost_uavs"] or [], values["loss_times"] or []
    if len(lost) != len(times):
        raise ConfigError(f"{source}: faults.loss_times: needs one time per entry of faults.lost_uavs")
    for uav_id in lost:
        if uav_id not in ids:
            raise ConfigError(f"{source}: faults.lost_uavs: {uav_id} is not in uav_ids")
    start, end = values["outage_start"], values["outage_end"]
    if (start is None) != (end is None) or (start is not None and end <= start):
        raise ConfigError(f"{source}: faults.outage_end: give outage_start and a later outage_end, or neither")
    return FaultSettings(values["link_drop_probability"], values["link_delay_steps"], start, end,
                         tuple(lost), tuple(float(t) for t in times))


def merge_faults(parameters: dict, faults_path) -> dict:
    """The scenario parameters with the ``faults:`` mapping of a faults file merged in."""
    faults_path = Path(faults_path)
    try:
        document = yaml.safe_load(faults_path.read_text())
    except OSError as error:
        raise ConfigError(f"{faults_path}: cannot read: {error.strerror}") from None
    except yaml.YAMLError as error:
        raise ConfigError(f"{faults_path}: not valid YAML: {error}".splitlines()[0]) from None
    if not isinstance(document, dict) or not isinstance(document.get("faults"), dict):
        raise ConfigError(f"{faults_path}: faults: missing (a faults file holds a 'faults:' mapping)")
    merged = dict(parameters)
    merged["faults"] = {**parameters.get("faults", {}), **document["faults"]}
    return merged


def scenario_from_parameters(parameters: dict, source: str = "<dict>") -> Scenario:
    """Validate a parameters mapping (the ``ros__parameters`` of a scenario file)."""
    if not isinstance(parameters, dict):
        raise ConfigError(f"{source}: /**.ros__parameters: expected a mapping")
    if "uav_ids" not in parameters:
        raise ConfigError(f"{source}: uav_ids: missing")
    ids = _check(parameters["uav_ids"], list, "ids", "uav_ids", source)
    for key in parameters:
        if re.fullmatch(r"uav\d+", key) and int(key[3:]) not in ids:
            raise ConfigError(f"{source}: {key}: not listed in uav_ids")
    values = _validate(parameters, SCHEMA, "", source, [f"uav{i}" for i in ids])
    uavs = []
    for uav_id in values["uav_ids"]:
        key = f"uav{uav_id}"
        if key not in parameters:
            raise ConfigError(f"{source}: {key}: missing (listed in uav_ids)")
        own = _validate(parameters[key], PER_UAV_KEYS, f"{key}.", source)
        merged = {name: (own[name] if own[name] is not None else values["uav"][name]) for name in UAV_KEYS}
        limits = UavLimits(merged["cruise_speed"], merged["max_speed_change"], merged["max_turn_rate"],
                           merged["speed_time_constant"], merged["turn_rate_time_constant"])
        noise = RadarNoise(merged["sigma_range"], merged["sigma_bearing"])
        uavs.append(UavSetup(UavProfile(uav_id, limits, noise), np.array(own["initial_state"])))

    target = values["target"]
    trajectory = None
    if target["model"] == "recorded":
        if not target["trajectory_file"]:
            raise ConfigError(f"{source}: target.trajectory_file: missing (needed by model recorded)")
        truth = target_state = None
        trajectory = (target["trajectory_file"], target["first_fix"], target["last_fix"])
    else:
        if target["model"] == "singer":
            truth = Singer(target["maneuver_time_constant"], target["acceleration_std"] ** 2)
        else:
            truth = ConstantVelocity(noise_density=1.0)   # the truth moves without noise
        target_state = truth.state_from_position_velocity(target["initial_position"],
                                                          target["initial_velocity"])

    est = values["estimator"]
    model = (Singer(est["maneuver_time_constant"], est["acceleration_variance"])
             if est["model"] == "singer" else ConstantVelocity(est["noise_density"]))
    diagonal = est["initial_covariance_diagonal"]
    if diagonal is not None and len(diagonal) != model.dim:
        raise ConfigError(f"{source}: estimator.initial_covariance_diagonal: expected {model.dim} "
                          f"numbers for the {model.name} model, got {len(diagonal)}")
    planner = PlannerSettings(**values["planner"])
    faults = _faults(values["faults"], values["uav_ids"], source)
    lvfg_values = dict(values["lvfg"])
    lvfg_values["orbit_direction"] = 1 if lvfg_values["orbit_direction"] == "ccw" else -1
    agent = AgentSettings(
        method=values["method"], time_step=values["time_step"],
        standoff_radius=values["standoff_radius"],
        neighbour_max_age=values["neighbour_max_age"],
        estimator=EstimatorSettings(model, est["initial_velocity_std"], est["initial_acceleration_std"],
                                    None if diagonal is None else tuple(diagonal)),
        planner=planner, lvfg=LvfgSettings(**lvfg_values))
    return Scenario(values["name"], values["time_step"], values["duration"], values["seed"],
                    values["standoff_radius"], values["arrival_tolerance"], truth, target_state,
                    trajectory, agent, tuple(uavs), faults, source)
