"""Scenario files: one YAML format for the CLI and the ROS nodes.

A scenario file is a ROS 2 parameters file whose ``/**: ros__parameters:`` section holds the
whole mission (every node reads the same file). Units are SI (metres, seconds, radians).
Errors name the file and the key and raise :class:`ConfigError` (the CLI exits with status 2).

Over 400 lines because it is the one schema of the scenario file with every physical check,
shared by the CLI and the nodes (one schema, one place).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
import errno
import math
import os
import re
import select
import stat
import time
from pathlib import Path

import numpy as np
import yaml

from ..core.agent import AgentSettings, EstimatorSettings, UavProfile
from ..core.estimation import finest_sigma, resolvable_std
from ..core.faults import FaultSettings, LinkModel
from ..core.kinematics import UavLimits
from ..core.lvfg import LvfgSettings
from ..core.motion_models import ConstantVelocity, LinearMotionModel, Singer
from ..core.planner import PlannerSettings
from ..core.radar import RadarModel, RadarNoise
from ..core.safety import SafetySettings
from ..core.wind import COMPENSATIONS, WindSettings


from .rcl_yaml import rcl_type  # noqa: E402
from ..errors import ConfigError  # noqa: E402,F401  (defined apart so the CLI needs no numpy to catch it)


# -- reading YAML: the one loader for scenario and faults files -------------------------------
MAX_FILE_BYTES = 256 * 1024     # a scenario file is ~2 KB; the pure-Python parser needs ~10 s per MB
MAX_YAML_DEPTH = 16             # a scenario nests 4 levels ('/**', ros__parameters, section, list)


class _Refused(yaml.YAMLError):
    """A YAML construct the scenario format does not allow (aliases, duplicate keys, ...)."""

    def __init__(self, message, key=None):
        super().__init__(message)
        self.message, self.key = message, key


def _line(node_or_event) -> str:
    mark = getattr(node_or_event, "start_mark", None)
    return f" (line {mark.line + 1})" if mark is not None else ""


class StrictLoader(yaml.SafeLoader):
    """yaml.SafeLoader without aliases, anchors or merge keys, with a nesting limit.

    An alias bomb (``a: &a [x, x]``, ``b: &b [*a, *a]``, ...) expands exponentially in the
    constructor; refusing aliases refuses it at the first ``*``. Duplicate keys are found
    after composing (see :func:`load_yaml_text`).
    """

    def __init__(self, stream):
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            raise _Refused(f"YAML aliases (*{self.peek_event().anchor}) are not allowed in a scenario file"
                           + _line(self.peek_event()))
        event = self.peek_event()
        if getattr(event, "anchor", None) is not None:
            raise _Refused(f"YAML anchors (&{event.anchor}) are not allowed in a scenario file" + _line(event))
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                raise _Refused(f"nested deeper than {MAX_YAML_DEPTH} levels" + _line(event))
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


# Numbers as ROS reads them: rcl's parameter parser takes only canonical ints and floats. YAML 1.1
# would also read 1:30 as 90 (base 60), 0b101, 0x10, 010 (octal 8) and 1_000 as numbers, which a
# node then refuses as strings, and reads 1e5 as a string, which a node takes as a double. So the
# plain decimal forms only (and .inf, .nan): anything else stays a string and the schema refuses it.
_INT, _FLOAT = "tag:yaml.org,2002:int", "tag:yaml.org,2002:float"
StrictLoader.yaml_implicit_resolvers = {
    first: [(tag, pattern) for tag, pattern in resolvers if tag not in (_INT, _FLOAT)]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()}
StrictLoader.add_implicit_resolver(_INT, re.compile(r"^[-+]?(?:0|[1-9][0-9]*)$"), list("-+0123456789"))
StrictLoader.add_implicit_resolver(_FLOAT, re.compile(
    r"^[-+]?(?:(?:[0-9]+\.[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?|[0-9]+[eE][-+]?[0-9]+|\.(?:inf|Inf|INF))$"
    r"|^\.(?:nan|NaN|NAN)$"), list("-+0123456789."))

_SCENARIO_PREFIX = ("/**", "ros__parameters")


def _key_path(path) -> str:
    parts = [_key_name(p) for p in path]
    if tuple(parts[:2]) == _SCENARIO_PREFIX and len(parts) > 2:
        parts = parts[2:]
    return ".".join(parts) or "(document)"


def _explicitly_tagged(loader: StrictLoader, node) -> bool:
    """Whether a scalar is tagged ``!!str`` (its start mark is the tag's), which rcl reads as text
    whatever follows; the non-specific ``! inf`` it types as it types ``inf``."""
    return loader.buffer.startswith(("!!str", "!<tag:yaml.org,2002:str>"), node.start_mark.index)


def _check_keys(loader: StrictLoader, node, path) -> None:
    """Refuse duplicate keys, merge keys and non-scalar keys anywhere in a composed document, and
    a plain value that is text here and a bool or a number to a node (:mod:`.rcl_yaml`)."""
    # rcl types every scalar that is not quoted or tagged !!str, block scalars (| and >) too;
    # PyYAML gives a !!str-tagged scalar the same style and tag as a plain one.
    if isinstance(node, yaml.ScalarNode) and node.style not in ("'", '"') and node.tag == "tag:yaml.org,2002:str" \
            and not _explicitly_tagged(loader, node):
        kind = rcl_type(node.value)
        if kind != "string":
            raise _Refused(f"unquoted {node.value[:40]!r} is read by ROS nodes as {'an' if kind == 'integer' else 'a'} "
                           f"{kind}, not as text (rcl's parameter parser){_line(node)}: quote it "
                           f"('{node.value[:40]}') to mean the text"
                           + (", or write the number in decimal" if kind != "bool" else ""),
                           _key_path(path) if path else None)
    if isinstance(node, yaml.SequenceNode):
        for index, item in enumerate(node.value):
            _check_keys(loader, item, [*path, index])
    elif isinstance(node, yaml.MappingNode):
        seen = {}
        for key_node, value_node in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                raise _Refused("YAML merge keys ('<<') are not allowed" + _line(key_node), _key_path(path))
            if not isinstance(key_node, yaml.ScalarNode):
                raise _Refused("a key must be a plain name, not a list or mapping" + _line(key_node),
                               _key_path(path))
            key = loader.construct_object(key_node)
            try:
                hash(key)
            except TypeError:
                raise _Refused("a key must be a plain name" + _line(key_node), _key_path(path)) from None
            if key in seen:
                raise _Refused(f"duplicate key (lines {seen[key] + 1} and {key_node.start_mark.line + 1}; "
                               "YAML would silently keep the last)", _key_path([*path, key]))
            seen[key] = key_node.start_mark.line
            _check_keys(loader, value_node, [*path, key])


def load_yaml_text(text: str, source: str):
    """Parse YAML text with :class:`StrictLoader`; any problem is a :class:`ConfigError` naming ``source``."""
    if len(text) > MAX_FILE_BYTES:
        raise ConfigError(f"{source}: larger than {MAX_FILE_BYTES // 1024} KiB (a scenario file is a few KB)")
    try:
        loader = StrictLoader(text)
    except yaml.reader.ReaderError as error:           # a control character, even in a comment
        line = text.count("\n", 0, max(0, error.position)) + 1
        raise ConfigError(f"{source}: line {line}: control character U+{error.character:04X} is not allowed "
                          "in YAML") from None
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_keys(loader, node, [])
        return loader.construct_document(node)
    except _Refused as error:
        raise ConfigError(f"{source}: {error.key}: {error.message}" if error.key
                          else f"{source}: {error.message}") from None
    except yaml.YAMLError as error:
        raise ConfigError(f"{source}: not valid YAML: {error}".splitlines()[0]) from None
    except RecursionError:
        raise ConfigError(f"{source}: not valid YAML: nested too deeply") from None
    except (ValueError, OverflowError, TypeError) as error:    # e.g. an integer of more than 4300 digits
        raise ConfigError(f"{source}: a value cannot be read: {str(error)[:100]}") from None
    finally:
        loader.dispose()


PIPE_WAIT_S = 30.0          # a pipe (``--config <(...)``, /dev/stdin) silent this long is refused
_PIPED: dict[tuple, bytes] = {}  # what an anonymous pipe gave, by (device, inode): it reads once, and a
                                 # command may read its file twice (system); a named FIFO is read afresh


def _read_bytes(path: Path, source: str, max_bytes: int) -> bytes:
    """Up to ``max_bytes + 1`` bytes of a regular file or a pipe. Opened without blocking and
    checked before reading: a FIFO with no writer blocked open() for ever, a device (/dev/zero)
    reads without end, so a device or socket is refused, and a pipe is read until its end, refused
    if silent for :data:`PIPE_WAIT_S`. An anonymous pipe (``<(...)``, a shell's ``|``: no name, so
    read once only) is kept by its inode for the process's next read of it; a named FIFO is read
    afresh each time (another writer, other content)."""
    try:
        descriptor = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        try:
            status = os.fstat(descriptor)
            mode = status.st_mode
            if stat.S_ISDIR(mode):
                raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR))
            if stat.S_ISFIFO(mode):
                key = (status.st_dev, status.st_ino)
                anonymous = status.st_dev == _pipe_device()
                if anonymous and key in _PIPED:
                    return _PIPED[key]
                data = _read_pipe(descriptor, source, max_bytes)
                if anonymous:
                    _PIPED[key] = data
                return data
            if not stat.S_ISREG(mode):
                raise ConfigError(f"{source}: not a regular file or a pipe (a device or socket)")
            with open(descriptor, "rb", closefd=False) as handle:
                return handle.read(max_bytes + 1)
        finally:
            os.close(descriptor)
    except OSError as error:
        raise ConfigError(f"{source}: cannot read: {error.strerror or error}") from None


def _pipe_device() -> int:
    """The device of anonymous pipes (Linux's pipefs), which no named FIFO shares."""
    if "device" not in _PIPE_DEVICE:
        read, write = os.pipe()
        _PIPE_DEVICE["device"] = os.fstat(read).st_dev
        os.close(read)
        os.close(write)
    return _PIPE_DEVICE["device"]


_PIPE_DEVICE: dict = {}


def _read_pipe(descriptor: int, source: str, max_bytes: int) -> bytes:
    deadline = time.monotonic() + PIPE_WAIT_S
    chunks, size = [], 0
    while size <= max_bytes:
        remaining = deadline - time.monotonic()
        ready, _, _ = select.select([descriptor], [], [], max(0.0, remaining))
        if not ready:
            raise ConfigError(f"{source}: a pipe that gave {size} bytes, then nothing for {PIPE_WAIT_S:g} s "
                              "(nobody writing to it?)")
        try:
            chunk = os.read(descriptor, 65536)
        except BlockingIOError:
            continue
        if not chunk:
            break
        chunks.append(chunk)
        size += len(chunk)
        deadline = time.monotonic() + PIPE_WAIT_S       # silent that long after its last bytes: refused
    return b"".join(chunks)


def read_text_file(path, source=None, max_bytes: int = MAX_FILE_BYTES) -> str:
    """The UTF-8 text of a small file (scenario, faults, .plt), refused before parsing if too large."""
    path = Path(path)
    source = str(path) if source is None else source
    data = _read_bytes(path, source, max_bytes)
    if len(data) > max_bytes:
        size = f"{max_bytes // (1024 * 1024)} MiB" if max_bytes >= 1024 * 1024 else f"{max_bytes // 1024} KiB"
        raise ConfigError(f"{source}: larger than {size}: refused before parsing")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise ConfigError(f"{source}: not UTF-8 text (byte 0x{data[error.start]:02x} at offset {error.start})") from None


def load_yaml_file(path, source=None):
    """Read and parse one scenario or faults file: size limit, strict UTF-8, :class:`StrictLoader`.

    Every YAML file of the scenario format goes through here (and ROS-side readers should too).
    """
    source = str(path) if source is None else source
    return load_yaml_text(read_text_file(path, source), source)


def read_parameters(path) -> dict:
    """The ``/**: ros__parameters:`` mapping of a scenario file, read by :func:`load_yaml_file`."""
    return parameters_section(load_yaml_file(path), str(path))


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
RADAR_KEYS = {     # the radar as it is (per UAV, overridable in uavN): defaults are the paper's ideal radar
    "detection_probability": (float, "probability", 1.0),
    "clutter_rate": (float, NONNEGATIVE, 0.0),
    "clutter_window": (list, 2, [1500.0, math.pi]),
    "outlier_probability": (float, "probability", 0.0),
    "outlier_scale": (float, POSITIVE, 30.0),
    "max_range": (float, POSITIVE, None),
    "measurement_latency": (float, NONNEGATIVE, 0.0),
    "radar_period": (float, POSITIVE, None),
    "radar_phase": (float, NONNEGATIVE, 0.0),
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
        "gate_probability": (float, "probability", 0.999),
        "association": (str, ("auto", "pda", "nearest"), "auto"),
        "confirm_hits": (int, POSITIVE, 2),
        "confirm_window": (int, POSITIVE, 3),
        "max_misses": (int, POSITIVE, 10),
        "oos_window": (float, NONNEGATIVE, 2.0),
        "fusion": (str, ("information", "covariance_intersection"), "information"),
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
    "uav": {**UAV_KEYS, **RADAR_KEYS},
    "safety": {
        "enabled": (bool, None, True),
        "min_separation": (float, NONNEGATIVE, 100.0),
        "look_ahead": (float, POSITIVE, 5.0),
        "age_margin_rate": (float, NONNEGATIVE, 25.0),
        "max_age": (float, NONNEGATIVE, 10.0),
    },
    "wind": {
        "velocity": (list, 2, [0.0, 0.0]),
        "gust_std": (float, NONNEGATIVE, 0.0),
        "gust_time_constant": (float, POSITIVE, 10.0),
        "compensation": (str, COMPENSATIONS, "estimated"),
    },
    "qos": {
        "inter_uav_reliability": (str, ("reliable", "best_effort"), "reliable"),
        "inter_uav_depth": (int, POSITIVE, 200),
    },
    "faults": {
        "link_drop_probability": (float, "probability", 0.0),
        "link_delay_steps": (int, NONNEGATIVE, 0),
        "outage_start": (float, NONNEGATIVE, None),
        "outage_end": (float, NONNEGATIVE, None),
        "lost_uavs": (list, "int_list", None),
        "loss_times": (list, "float_list", None),
    },
}
# Keys that only mean something with X: dotted key -> (the key that chooses, the choices with
# which it acts). Set to anything but its default under another choice, the key is ignored
# (planner.min_separation of 100 km with the paper's objective, a trajectory_file for a
# constant-velocity target): :func:`_inert_keys` says so, and the CLI prints it as a warning. Not
# refused: switching the choice with --set on a shipped file (a recorded target made constant-
# velocity, the geometry objective turned back to the paper's) leaves the other choice's values
# there, meaning nothing but harmless. Left out: a method's keys under the other method (--method
# switches it on the same file), safety.* with safety.enabled false (how the paper's method runs
# every shipped file), the estimator's model keys (the sensing experiment switches estimator.model).
ONLY_WITH = {
    "target.trajectory_file": ("target.model", ("recorded",)),
    "target.first_fix": ("target.model", ("recorded",)),
    "target.last_fix": ("target.model", ("recorded",)),
    "target.initial_position": ("target.model", ("constant_velocity", "singer")),  # recorded: the first fix
    "target.initial_velocity": ("target.model", ("constant_velocity", "singer")),
    "target.maneuver_time_constant": ("target.model", ("singer",)),
    "target.acceleration_std": ("target.model", ("singer",)),
    "planner.geometry_tolerance": ("planner.objective", ("standoff_geometry",)),
    "planner.min_separation": ("planner.objective", ("standoff_geometry",)),
}


def _dotted(values, key):
    for part in key.split("."):
        values = values[part]
    return values


def _inert_keys(values) -> tuple[str, ...]:
    """What is said of each key of :data:`ONLY_WITH` set to other than its default where its
    choice excludes it (the key, its value, and the choice it acts with)."""
    said = []
    for key, (choosing, acting) in ONLY_WITH.items():
        choice = _dotted(values, choosing)
        section, name = key.split(".")
        if choice not in acting and _dotted(values, key) != SCHEMA[section][name][2]:
            said.append(f"{key}: {_show(_dotted(values, key))} has no effect with {choosing} {choice} "
                        f"(it acts only with {' or '.join(acting)})")
    return tuple(said)


PER_UAV_KEYS = {"initial_state": (list, 5, REQUIRED),
                **{key: (kind, rule, None) for key, (kind, rule, _) in {**UAV_KEYS, **RADAR_KEYS}.items()}}


@dataclass(frozen=True)
class QosSettings:
    """The radio links between UAVs (used by the ROS nodes; see ``uav_tracking/ros/qos.py``)."""

    inter_uav_reliability: str = "reliable"
    inter_uav_depth: int = 200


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
    qos: QosSettings = QosSettings()
    warnings: tuple[str, ...] = ()          # what the CLI warns of: keys without effect (:data:`ONLY_WITH`), a weak radar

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
            out = replace(out, seed=check_seed(seed, "--seed"))
        if duration is not None:
            if not (duration > 0 and math.isfinite(duration)):
                raise ConfigError("--duration: must be a positive number of seconds")
            check_mission_length(float(duration), out.time_step, len(out.uavs), "--duration")
            out = replace(out, duration=float(duration))
        return out


def _section_parameters(section) -> dict:
    parameters = section.get("ros__parameters") if isinstance(section, dict) else None
    return parameters if isinstance(parameters, dict) else {}


def _is_mission_key(key) -> bool:
    """Whether a parameter name is one of the scenario's (a section of SCHEMA, or uavN)."""
    first = str(key).split(".", 1)[0]
    return first in SCHEMA or re.fullmatch(r"uav\d+", first, re.ASCII) is not None


NODE_NAMES = ("orchestrator", "radar_node", "target_sim", "uav_node", "vehicle_sim")   # ros/system.py NODES


def _for_our_nodes(section_name) -> bool:
    """Whether a parameters file's section can apply to one of this package's nodes: its node
    name (the last token of the pattern) is one of :data:`NODE_NAMES` or a wildcard."""
    last = str(section_name).rstrip("/").rsplit("/", 1)[-1]
    return last in NODE_NAMES or "*" in last


def check_no_mission_outside_the_scenario(document, source: str) -> None:
    """ConfigError for a mission key (:func:`_is_mission_key`) in a section other than '/**' that
    can apply to one of our nodes, in any parameters file a node takes: simulate and system read
    the scenario's '/**' alone, and a node started with that section too would fly another mission
    (a /target_sim: target.initial_velocity in a second --params-file did). A node's own
    parameters may stay there, and a section for another package's node is not ours to judge."""
    if not isinstance(document, dict):
        return
    for name, other in document.items():
        if name == "/**" or not _for_our_nodes(name):
            continue
        mission = [key for key in _section_parameters(other) if _is_mission_key(key)]
        if mission:
            raise ConfigError(f"{source}: {str(name)[:60]!r}: {str(mission[0])[:60]}: the mission is set in the "
                              "scenario's '/**' only (simulate and system read that section alone, and a node "
                              "started with this one too would fly a different mission); a node's own parameters "
                              "(barrier_timeout, ...) may stay here")


def parameters_section(document, source: str) -> dict:
    """The ``/**: ros__parameters:`` mapping of a ROS 2 parameters document."""
    if not isinstance(document, dict) or "/**" not in document:
        raise ConfigError(f"{source}: '/**': missing (a scenario file is a ROS 2 parameters file "
                          "whose '/**: ros__parameters:' section holds the mission)")
    check_no_mission_outside_the_scenario(document, source)
    section = document["/**"]
    if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
        raise ConfigError(f"{source}: '/**.ros__parameters': missing or not a mapping")
    return section["ros__parameters"]


def load_scenario(path, faults=None, settings=()) -> Scenario:
    """Read and validate a scenario file (and a faults file merged into it, and ``--set``
    overrides ``KEY=VALUE`` applied, if given)."""
    return scenario_from_parameters(*read_scenario_parameters(path, faults, settings))


def read_scenario_parameters(path, faults=None, settings=()) -> tuple[dict, str]:
    """(parameters, source) of :func:`load_scenario`, not yet validated; each file is read once
    (it may be a pipe, which can be read only once)."""
    path = Path(path)
    source = str(path)
    parameters = read_parameters(path)
    if faults is not None:
        parameters = merge_faults(parameters, faults)
        source = f"{source} + {faults}"
    if settings:
        parameters = apply_settings(parameters, settings)
        source = f"{source} + --set"
    return parameters, source


def apply_settings(parameters: dict, settings) -> dict:
    """The parameters with each ``KEY=VALUE`` of ``--set`` applied (dotted keys, e.g.
    ``safety.enabled=false`` or ``uav2.radar_phase=0.1``; the value is read as YAML, so the
    file's typing rules hold: ``1.0`` is a float, ``1`` an integer). Validation is the file's."""
    import copy

    out = copy.deepcopy(parameters)
    for setting in settings:
        key, equals, text = str(setting).partition("=")
        if not equals or not re.fullmatch(r"[A-Za-z0-9_]+(\.[A-Za-z0-9_]+)*", key, re.ASCII):
            raise ConfigError(f"--set {_show(setting)}: expected KEY=VALUE with a dotted key, e.g. "
                              "safety.enabled=false")
        value = load_yaml_text(text, f"--set {key}") if text.strip() else None
        if isinstance(value, dict):
            raise ConfigError(f"--set {key}: a value, not a mapping")
        parent = out
        *path, last = key.split(".")
        for part in path:
            child = parent.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"--set {key}: {part} is not a section")
            parent = child
        parent[last] = value
    return out


INT64_MAX = 2 ** 63 - 1          # ROS integer parameters are int64
MAX_STEPS = 100_000              # duration / time_step: 50 000 s at Ts = 0.5 s
MAX_UAV_STEPS = 500_000          # steps x UAVs: the simulator keeps ~1.3 KB per UAV and step
MAX_UAVS = 50                    # the team sizes `bench --team-sizes` measures
MAX_UAV_ID = 9999                # ids name ROS namespaces /uavN and seed noise streams
MIN_START_DISTANCE = 10.0        # m, between two UAVs' and a UAV's and the target's initial positions
MIN_RANGE_TO_CROSS_RANGE = 0.1   # sigma_range / (standoff_radius sigma_bearing), see _check_uav
MAX_SCANS_PER_STEP = 50          # radar_period >= time_step / 50 (the ROS queues hold 200 messages)
MAX_MANEUVER_STEPS = 100.0       # Singer tau_m <= 100 Ts (the closed-form Q cancels beyond)
NAME_PATTERN = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}", re.ASCII)

# dotted key (per-UAV keys under "uav.") -> (low, high, unit, reason): inclusive physical ranges,
# checked after the type and sign rules; they also keep every value within float and int64 range
BOUNDS = {
    "time_step": (1e-3, 10.0, "s", "stamps are integer nanoseconds and the lags need Ts <= tau"),
    "duration": (0.0, 1e6, "s", ""),
    "seed": (0, INT64_MAX, "", "ROS integer parameters are int64"),
    "standoff_radius": (1.0, 1e5, "m", ""),
    "arrival_tolerance": (0.0, 1.0, "(a fraction of r_d)", ""),
    "neighbour_max_age": (0.0, 1e6, "s", ""),
    "target.first_fix": (0, 10_000_000, "", ""),
    "target.last_fix": (-1, 10_000_000, "", "-1 means the last fix"),
    "target.maneuver_time_constant": (1e-3, 1e4, "s", ""),
    "target.acceleration_std": (0.0, 100.0, "m/s^2", "10 g"),
    "estimator.noise_density": (0.0, 1e4, "m^2/s^3", ""),
    "estimator.maneuver_time_constant": (1e-3, 1e4, "s", ""),
    "estimator.acceleration_variance": (0.0, 1e4, "m^2/s^4", ""),
    "estimator.initial_velocity_std": (0.0, 1e4, "m/s", ""),
    "estimator.initial_acceleration_std": (0.0, 1e3, "m/s^2", ""),
    "planner.horizon": (3, 100, "steps", "below 3 no command moves a predicted position: u_k sets "
                        "the speed (turn rate) at k+1, which moves the position at k+2 (heading at k+2, "
                        "position at k+3)"),
    "planner.initial_step": (0.0, 100.0, "", ""),
    "planner.termination_step": (1e-9, 100.0, "", ""),
    "planner.max_iterations": (1, 10_000, "", ""),
    "planner.geometry_tolerance": (0.0, 1.0, "", "the weighted residual is at most 1"),
    "planner.min_separation": (0.0, 1e5, "m", ""),
    "lvfg.heading_gain": (0.0, 100.0, "1/s", ""),
    "lvfg.phase_gain": (0.0, 1e4, "m/s per rad", ""),
    "lvfg.phase_spacing_deg": (0.0, 180.0, "deg", ""),
    "uav.cruise_speed": (0.0, 1000.0, "m/s", ""),
    "uav.max_speed_change": (0.0, 1000.0, "m/s", ""),
    "uav.max_turn_rate": (0.0, 2.0 * math.pi, "rad/s", "one turn per second"),
    "uav.speed_time_constant": (0.0, 100.0, "s", ""),
    "uav.turn_rate_time_constant": (0.0, 100.0, "s", ""),
    "uav.sigma_range": (0.01, 1e4, "m", "below 1 cm the EKF covariance loses positive definiteness "
                        "in double precision; above 10 km the radar ranges nothing at mission scale"),
    "uav.sigma_bearing": (1e-6, 0.5, "rad", "below 1e-6 rad the EKF's error is hundreds of times its "
                          "CRLB (double precision); above 0.5 rad the linearised, wrapped bearing is meaningless"),
    "uav.clutter_rate": (0.0, 100.0, "false detections per scan", ""),
    "uav.outlier_scale": (1.0, 1e6, "sigmas", "an outlier is at least as large as the noise"),
    "uav.max_range": (1.0, 1e7, "m", ""),
    "uav.measurement_latency": (0.0, 10.0, "s", ""),
    "uav.radar_period": (1e-3, 100.0, "s", ""),
    "uav.radar_phase": (0.0, 100.0, "s", ""),
    "estimator.gate_probability": (0.5, 1.0, "", "1.0: no gate"),
    "estimator.confirm_hits": (1, 100, "detections", ""),
    "estimator.confirm_window": (1, 100, "scans", ""),
    "estimator.max_misses": (1, 10_000, "scans", ""),
    "estimator.oos_window": (0.0, 60.0, "s", ""),
    "safety.min_separation": (0.0, 1e4, "m", ""),
    "safety.look_ahead": (0.0, 60.0, "s", ""),
    "safety.age_margin_rate": (0.0, 1000.0, "m/s", ""),
    "safety.max_age": (0.0, 1e4, "s", ""),
    "wind.gust_std": (0.0, 50.0, "m/s", ""),
    "wind.gust_time_constant": (1e-3, 1e5, "s", ""),
    "qos.inter_uav_depth": (1, 10_000, "messages", ""),
    "faults.link_delay_steps": (0, 10_000, "steps", ""),
    "faults.outage_start": (0.0, 1e6, "s", ""),
    "faults.outage_end": (0.0, 1e6, "s", ""),
}
LIST_BOUNDS = {   # every entry of the list within [-limit, limit] (or (0, limit] for a covariance)
    "target.initial_position": (1e7, "m"),
    "target.initial_velocity": (1000.0, "m/s"),
    "estimator.initial_covariance_diagonal": (1e12, "(m, m/s, m/s^2 squared)"),
    "faults.loss_times": (1e6, "s"),
    "wind.velocity": (100.0, "m/s"),
}


def _show(value, limit: int = 60) -> str:
    """repr(value), cut to ``limit`` characters (errors are one short line)."""
    try:
        text = repr(value)
    except ValueError:                       # an integer beyond Python's printing limit
        return "<an integer of more than 4300 digits>"
    return text if len(text) <= limit else text[:limit] + "..."


def _key_name(key) -> str:
    """A mapping key as an error names it: a string as is (cut), anything else by its repr."""
    if isinstance(key, str) and key.isprintable():
        return key if len(key) <= 60 else key[:60] + "..."
    return _show(key)                        # repr: no control character may break the line


def _bound_key(key: str) -> str:
    match = re.fullmatch(r"uav\d+\.(.+)", key, re.ASCII)
    return f"uav.{match.group(1)}" if match else key


def _bounded(value, key, source):
    """``value`` if it is within its physical range (BOUNDS / LIST_BOUNDS), else ConfigError."""
    where = f"{source}: {key}"
    if value is None:
        return value
    spec = BOUNDS.get(_bound_key(key))
    if spec is not None and not isinstance(value, (bool, str, list)):
        low, high, unit, why = spec
        unit = f" {unit}" if unit else ""
        why = f" ({why})" if why else ""
        if not low <= value <= high:
            raise ConfigError(f"{where}: must be within [{low:g}, {high:g}]{unit}{why}, got {_show(value)}")
    spec = LIST_BOUNDS.get(key)
    if spec is not None and isinstance(value, list):
        limit, unit = spec
        if not all(abs(v) <= limit for v in value):
            raise ConfigError(f"{where}: every entry must be within [-{limit:g}, {limit:g}] {unit}, "
                              f"got {_show(value)}")
    return value


def check_mission_length(duration: float, time_step: float, n_uavs: int, where: str) -> None:
    """2 <= duration / time_step <= MAX_STEPS and steps x UAVs <= MAX_UAV_STEPS."""
    steps = duration / time_step
    if not steps >= 1.5:                      # n_steps = round(duration / time_step) >= 2
        raise ConfigError(f"{where}: {duration:g} s is {steps:.3g} steps of {time_step:g} s: a mission "
                          "needs at least 2 steps")
    if steps > MAX_STEPS + 0.5:
        raise ConfigError(f"{where}: {duration:g} s is {steps:.3g} steps of {time_step:g} s: at most "
                          f"{MAX_STEPS} steps (the simulator keeps every step in memory)")
    if round(steps) * n_uavs > MAX_UAV_STEPS:
        raise ConfigError(f"{where}: {round(steps)} steps x {n_uavs} UAVs: at most {MAX_UAV_STEPS} "
                          f"UAV-steps ({MAX_UAV_STEPS // n_uavs} steps for {n_uavs} UAVs; memory)")


def check_seed(seed, where: str) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= INT64_MAX:
        raise ConfigError(f"{where}: must be an integer in [0, 2^63 - 1] (ROS integer parameters "
                          f"are int64), got {_show(seed)}")
    return int(seed)


def check_value(value, kind, rule, key, source):
    """``value`` of ``key`` as its schema entry (kind, rule) reads it; ConfigError naming
    ``source`` and the key, with the reason (e.g. "write 20.0, not 20"), if it is not one."""
    where = f"{source}: {key}"
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {_show(value)}")
        if isinstance(value, int):
            raise ConfigError(f"{where}: write {value}.0, not {value} (ROS parameters are typed: "
                              "a float must be written as a float)")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: must be finite")
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {_show(value)}")
    elif kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {_show(value)}")
    elif kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {_show(value)}")
    elif kind is list:
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {_show(value)}")
        if rule == "int_list":
            if not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
                raise ConfigError(f"{where}: expected integers, got {_show(value)}")
            if len(set(value)) != len(value):
                raise ConfigError(f"{where}: each id at most once, got {_show(value)}")
            return list(value)
        if rule == "ids":
            if not value:
                raise ConfigError(f"{where}: the team needs at least one UAV")
            if len(value) > MAX_UAVS:
                raise ConfigError(f"{where}: at most {MAX_UAVS} UAVs, got {len(value)}")
            if not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= MAX_UAV_ID for v in value):
                raise ConfigError(f"{where}: UAV ids must be integers in [1, {MAX_UAV_ID}], got {_show(value)}")
            if len(set(value)) != len(value):
                raise ConfigError(f"{where}: UAV ids must be unique")
            return list(value)
        if not all(isinstance(v, float) and math.isfinite(v) for v in value):
            raise ConfigError(f"{where}: expected finite floats (written like 1.0), got {_show(value)}")
        value = [float(v) for v in value]
        if isinstance(rule, int) and len(value) != rule:
            raise ConfigError(f"{where}: expected {rule} numbers, got {len(value)}")
        if rule == "positive_vector" and not all(v > 0 for v in value):
            raise ConfigError(f"{where}: every entry must be positive")
        return value
    if rule == "probability" and not 0.0 <= value <= 1.0:
        raise ConfigError(f"{where}: must be a probability in [0, 1], got {_show(value)}")
    if rule == POSITIVE and not value > 0:
        raise ConfigError(f"{where}: must be positive, got {_show(value)}")
    if rule == NONNEGATIVE and not value >= 0:
        raise ConfigError(f"{where}: must be non-negative, got {_show(value)}")
    if isinstance(rule, tuple) and value not in rule:
        raise ConfigError(f"{where}: must be one of {', '.join(rule)}, got {_show(value)}")
    return value


def _validate(mapping, schema, prefix, source, extra_sections=()):
    if not isinstance(mapping, dict):
        raise ConfigError(f"{source}: {prefix.rstrip('.') or '/**.ros__parameters'}: expected a mapping")
    unknown = sorted((set(mapping) - set(schema) - set(extra_sections)), key=str)
    if unknown:
        raise ConfigError(f"{source}: {prefix}{_key_name(unknown[0])}: unknown key")
    out = {}
    for key, spec in schema.items():
        if isinstance(spec, dict):
            if mapping.get(key, None) == {}:
                raise ConfigError(f"{source}: {prefix}{key}: an empty section ({{}}), which ROS 2 reads as a "
                                  "parameter, not a section: leave it out, or give it keys")
            out[key] = _validate(mapping.get(key, {}), spec, f"{prefix}{key}.", source)
            continue
        kind, rule, default = spec
        if key not in mapping:
            if default is REQUIRED:
                raise ConfigError(f"{source}: {prefix}{key}: missing")
            out[key] = default
            continue
        out[key] = _bounded(check_value(mapping[key], kind, rule, prefix + key, source), prefix + key, source)
    return out


def _radar_model(key, noise, merged, origin, time_step, source) -> RadarModel:
    """One UAV's radar (misses, clutter, outliers, range limit, latency, schedule), checked."""
    if not merged["detection_probability"] > 0.0:
        raise ConfigError(f"{source}: {origin['detection_probability']}: must be above 0 (a radar that "
                          "never detects the target cannot track it)")
    half_range, half_bearing = merged["clutter_window"]
    if not (0.0 < half_range <= 1e6 and 0.0 < half_bearing <= math.pi):
        raise ConfigError(f"{source}: {origin['clutter_window']}: [range half-width (m), bearing half-width "
                          f"(rad)] around the target, each positive, the bearing at most pi, got "
                          f"{_show(merged['clutter_window'])}")
    period = time_step if merged["radar_period"] is None else merged["radar_period"]
    if period < time_step / MAX_SCANS_PER_STEP:
        raise ConfigError(f"{source}: {origin['radar_period']}: at most {MAX_SCANS_PER_STEP} scans per time step "
                          f"(a period of at least {time_step / MAX_SCANS_PER_STEP:g} s): the lockstep graph "
                          f"queues a step's scans, got {period:g}")
    if not merged["radar_phase"] < period:
        raise ConfigError(f"{source}: {origin['radar_phase']}: must be below the radar period ({period:g} s), "
                          f"got {merged['radar_phase']:g}")
    return RadarModel(noise, merged["detection_probability"], merged["clutter_rate"],
                      (half_range, half_bearing), merged["outlier_probability"], merged["outlier_scale"],
                      math.inf if merged["max_range"] is None else merged["max_range"],
                      merged["measurement_latency"], merged["radar_period"], merged["radar_phase"])


def _check_radar_reach(radar, origin, values, source, warnings=None) -> None:
    """A radar must see the target from the standoff circle, and its scans must arrive while the
    agent still remembers where it was when they were sensed, oos_window + Ts back (a later scan
    is dropped: with every scan that late there is never a track; measured: 2.5 s tracks at
    Ts = 0.5 s and the default 2 s window, 2.6 s never does)."""
    if radar.max_range < values["standoff_radius"]:
        raise ConfigError(f"{source}: {origin['max_range']}: {radar.max_range:g} m is below standoff_radius "
                          f"({values['standoff_radius']:g} m): from the standoff circle the radar never sees the target")
    tracker = values["estimator"]
    hits, window, misses = tracker["confirm_hits"], tracker["confirm_window"], tracker["max_misses"]
    p_d = radar.detection_probability
    if hits <= window:
        scans = scans_to_confirm(p_d, hits, window)
        if not scans <= MAX_SCANS_TO_CONFIRM:
            raise ConfigError(f"{source}: {origin['detection_probability']}: {p_d:g}: with {hits}-of-{window} "
                              f"initiation (estimator.confirm_hits, confirm_window) a track would take about "
                              f"{scans:.3g} scans to confirm, more than {MAX_SCANS_TO_CONFIRM:.0e}: this radar "
                              "practically never tracks")
        if warnings is not None and not holds_a_track(p_d, hits, window, misses):
            warnings.append(f"{origin['detection_probability']}: {p_d:g} is below "
                            f"{lowest_tracking_detection_probability(hits, window, misses):.3g}: with {hits}-of-"
                            f"{window} initiation and {misses} misses to lose a track, one radar alone holds a "
                            "track less than half the time (the team's fusion may still track)")
    # The agent remembers its poses back to oos_window + Ts (to place a late scan where it was sensed).
    window = values["estimator"]["oos_window"] + values["time_step"]
    if radar.latency > window + 1e-9:
        raise ConfigError(f"{source}: {origin['measurement_latency']}: {radar.latency:g} s is beyond "
                          f"estimator.oos_window + time_step ({window:g} s): every scan would arrive too late to "
                          "be placed and used")


# A P_D with which the tracker would take more scans than this to confirm a track (1e6 scans:
# almost six days at Ts = 0.5 s) practically never tracks: refused. Below holds_a_track's floor a
# lone radar loses its track more than it holds it, which a team's fusion may bridge: a warning.
MAX_SCANS_TO_CONFIRM = 1e6


def confirmation_probability(detection_probability, confirm_hits, confirm_window) -> float:
    """P_c: the chance that a tentative track (started on a detection) is confirmed, at least
    confirm_hits - 1 detections in the next confirm_window - 1 scans, P(Binomial(N - 1, p) >= M - 1)."""
    p = float(detection_probability)
    return sum(math.comb(confirm_window - 1, j) * p ** j * (1.0 - p) ** (confirm_window - 1 - j)
               for j in range(confirm_hits - 1, confirm_window))


def scans_to_confirm(detection_probability, confirm_hits, confirm_window) -> float:
    """About 1 / (p P_c) scans until a track is confirmed (inf if it never is)."""
    rate = float(detection_probability) * confirmation_probability(detection_probability, confirm_hits, confirm_window)
    return math.inf if rate <= 0.0 else 1.0 / rate


def holds_a_track(detection_probability, confirm_hits, confirm_window, max_misses) -> bool:
    """Whether one tracker's track management (core/tracking.py) keeps a track at least half the time.

    With P_D = p and q = 1 - p per scan: a track is confirmed after about 1 / (p P_c) scans
    (:func:`confirmation_probability`). A confirmed track is lost at max_misses = K misses in a
    row, the first run of K failures, after (1 - q^K) / (p q^K) scans on average. Held at least as
    long as it takes to confirm it: (1 - q^K) P_c >= q^K."""
    run = (1.0 - float(detection_probability)) ** max_misses
    return (1.0 - run) * confirmation_probability(detection_probability, confirm_hits, confirm_window) >= run


def lowest_tracking_detection_probability(confirm_hits, confirm_window, max_misses) -> float:
    """The smallest P_D with :func:`holds_a_track` (bisection: holding grows with P_D). Defaults
    (2 of 3, 10 misses): 0.144; the imperfect radar's 3 of 4: 0.206."""
    low, high = 0.0, 1.0
    for _ in range(60):
        middle = 0.5 * (low + high)
        low, high = (low, middle) if holds_a_track(middle, confirm_hits, confirm_window, max_misses) else (middle, high)
    return high


def _check_initial_uncertainty(estimator, model, uavs, values, source) -> None:
    """The first estimate's uncertainty (initial_covariance_diagonal, or initial_velocity_std and
    initial_acceleration_std where they are used) must leave the measurements an effect at all:
    a prior variance below eps times a measurement's (s, the finest radar at the standoff radius,
    min(sigma_range, r_d sigma_bearing), eps = 2.2e-16) gives the Kalman update a gain of exactly
    zero in floating point, and so does a velocity (acceleration) whose one-step growth Ts sigma
    (Ts^2 sigma) lies below that: the track then follows its prior for good (measured, paper
    scenario: 1e-300 on the whole diagonal took the RMSE from 1.7 m to 97 m). A merely confident
    prior, however short the mission, is the user's to choose."""
    ts, r_d = values["time_step"], values["standoff_radius"]
    finest = finest_sigma([u.profile.noise for u in uavs], r_d)
    floors = resolvable_std(finest, ts)       # std: position, velocity, acceleration
    names = ("position", "velocity", "acceleration")
    units = ("m", "m/s", "m/s^2")
    where = (f"below it a measurement (sigma {finest:.3g} m, the finest radar at the standoff radius) changes "
             "the estimate by nothing in floating point, so the track never follows the radar")
    diagonal = estimator["initial_covariance_diagonal"]
    if diagonal is not None:
        for index, variance in enumerate(diagonal):
            order = index % model.axis_size
            if variance < floors[order] ** 2:
                raise ConfigError(f"{source}: estimator.initial_covariance_diagonal: entry {index} ({names[order]}) "
                                  f"is {variance:g}, below {floors[order] ** 2:.3g} {units[order]} squared: {where}")
        return
    used = [("initial_velocity_std", 1)] + ([("initial_acceleration_std", 2)] if model.axis_size == 3 else [])
    for key, order in used:
        if estimator[key] < floors[order]:
            raise ConfigError(f"{source}: estimator.{key}: {estimator[key]:g} {units[order]} is below "
                              f"{floors[order]:.3g} {units[order]}: {where}")


def _check_separation(values, n_uavs: int, source) -> None:
    """The separation layer's distance must fit the team on the standoff circle: n UAVs evenly
    spread on it are 2 r_d sin(pi / n) apart."""
    safety = values["safety"]
    if not safety["enabled"] or n_uavs < 2:
        return
    spacing = 2.0 * values["standoff_radius"] * math.sin(math.pi / n_uavs)
    if safety["min_separation"] >= spacing:
        raise ConfigError(f"{source}: safety.min_separation: {safety['min_separation']:g} m is not below the "
                          f"spacing of {n_uavs} UAVs evenly spread on the standoff circle ({spacing:.0f} m): "
                          "they could never all hold it there")


def _safety(values, time_step, source) -> SafetySettings:
    if values["enabled"] and values["look_ahead"] < time_step:
        raise ConfigError(f"{source}: safety.look_ahead: must be at least one time step ({time_step:g} s), "
                          f"got {values['look_ahead']:g}")
    return SafetySettings(values["enabled"], values["min_separation"], values["look_ahead"],
                          values["age_margin_rate"], values["max_age"])


def _check_uav(key, merged, origin, initial_state, values, source) -> None:
    """One UAV's physical consistency: its lags and time step, speed range, radar and start.

    - Ts <= min(tau_v, tau_w): eq. (1)'s Euler step of a lag, x_{k+1} = x_k + (Ts/tau)(u - x_k),
      has the error factor 1 - Ts/tau per step. For Ts <= tau it approaches the command without
      overshoot, as the continuous lag does (and a speed or turn rate stays within the command
      box of eqs. 2-3); for tau < Ts < 2 tau it overshoots and rings; for Ts >= 2 tau it diverges
      (Ts = 2 s, tau_w = 0.5 s: speeds from -60 to 99 m/s). The paper's Ts = tau_w = 0.5 s is the
      deadbeat limit.
    - 0 < v_c - Delta v_max: a fixed-wing's slowest commanded airspeed must be positive
      (at or below 0 the UAV hovers or flies backwards).
    - r_d >= (v_c - Delta v_max) / omega_max: the tightest circle the UAV can fly.
    - sigma_range >= 0.1 r_d sigma_bearing: with the range far more precise than the
      cross-range, the team FIM's determinant hardly depends on the distance (its distance
      terms weigh (sigma_range / (rho sigma_beta))^2 against the phase terms), so the paper's
      performance function no longer brings the UAVs to r_d or keeps them there. Paper
      scenario, 1 deg, 1000 s: 0.1 m (ratio 0.011) never arrives, 0.15-0.2 m (0.017-0.023)
      arrive and leave the circle by 1-2 km, 0.3-0.45 m (0.034-0.052) hold it or leave it
      depending on small changes to the planner, 1 m (0.115, the paper's Fig. 9) stays within
      ~100 m, 2 m (0.23) and above within 1 m.
    - the initial speed within [v_c - Delta v_max, v_c + Delta v_max], the turn rate within
      +-omega_max, the heading within +-2 pi, the position within 10 000 km.
    """
    ts = values["time_step"]
    for name, symbol in (("speed_time_constant", "tau_v"), ("turn_rate_time_constant", "tau_w")):
        tau = merged[name]
        if ts > tau * (1.0 + 1e-12):
            raise ConfigError(
                f"{source}: time_step: {ts:g} s is longer than {key}'s {symbol} = {tau:g} s ({origin[name]}): "
                f"the Euler step of the actuator lag, x += (Ts/tau)(u - x), overshoots for Ts > tau and "
                f"diverges for Ts >= 2 tau; need time_step <= min(tau_v, tau_w)")
    v_c, dv, omega = merged["cruise_speed"], merged["max_speed_change"], merged["max_turn_rate"]
    if not dv < v_c:
        raise ConfigError(f"{source}: {origin['max_speed_change']}: must be below cruise_speed ({v_c:g} m/s), "
                          f"got {dv:g}: the slowest airspeed v_c - Delta v_max of a fixed-wing must be positive")
    r_d = values["standoff_radius"]
    tightest = (v_c - dv) / omega
    if r_d < tightest:
        raise ConfigError(f"{source}: standoff_radius: {r_d:g} m is tighter than {key}'s smallest turning "
                          f"radius (v_c - Delta v_max) / omega_max = {tightest:.4g} m")
    sigma_range, sigma_bearing = merged["sigma_range"], merged["sigma_bearing"]
    ratio = sigma_range / (r_d * sigma_bearing)
    if ratio < MIN_RANGE_TO_CROSS_RANGE:
        raise ConfigError(
            f"{source}: {origin['sigma_range']}: {sigma_range:g} m is {ratio:.3g} times the cross-range sigma "
            f"standoff_radius x sigma_bearing = {r_d * sigma_bearing:.4g} m; need at least "
            f"{MIN_RANGE_TO_CROSS_RANGE:g} ({MIN_RANGE_TO_CROSS_RANGE * r_d * sigma_bearing:.3g} m): with the range "
            "that much finer the FIM hardly depends on the distance and the UAVs never reach r_d")
    x, y, heading, speed, turn_rate = initial_state
    where = f"{source}: {key}.initial_state"
    if not (abs(x) <= 1e7 and abs(y) <= 1e7):
        raise ConfigError(f"{where}: x and y must be within [-1e+07, 1e+07] m, got {x:g}, {y:g}")
    if not abs(heading) <= 2.0 * math.pi:
        raise ConfigError(f"{where}: heading must be within [-2 pi, 2 pi] rad, got {heading:g}")
    if not v_c - dv <= speed <= v_c + dv:
        raise ConfigError(f"{where}: speed must be within the airframe's [v_c - Delta v_max, v_c + Delta v_max] "
                          f"= [{v_c - dv:g}, {v_c + dv:g}] m/s, got {speed:g}")
    if not abs(turn_rate) <= omega:
        raise ConfigError(f"{where}: turn rate must be within +-omega_max = {omega:g} rad/s, got {turn_rate:g}")


def _check_starts(uavs, values, source) -> None:
    """Initial positions: UAVs at least MIN_START_DISTANCE apart and from the target's start.

    Two UAVs with the same initial state make the same decisions for ever (the agents are
    deterministic and see the same data): they fly as one (CRLB 1870 m^2 instead of 380 in the
    paper scenario), and airframes of a few metres' span closer than 10 m at one altitude have
    collided. A UAV on the target has range 0: the bearing atan2(0, 0) is undefined and the FIM
    infinite (the mission CRLB is NaN).
    """
    target = values["target"]
    target_start = (np.zeros(2) if target["model"] == "recorded"     # the track's first kept fix is the origin
                    else np.array(target["initial_position"], dtype=float))
    for i, uav in enumerate(uavs):
        key = f"uav{uav.profile.uav_id}.initial_state"
        position = uav.initial_state[:2]
        to_target = float(np.hypot(*(position - target_start)))
        if to_target < MIN_START_DISTANCE:
            raise ConfigError(f"{source}: {key}: starts {to_target:.3g} m from the target's initial position; "
                              f"at least {MIN_START_DISTANCE:g} m (at range 0 the bearing is undefined)")
        for other in uavs[:i]:
            apart = float(np.hypot(*(position - other.initial_state[:2])))
            if apart < MIN_START_DISTANCE:
                raise ConfigError(f"{source}: {key}: starts {apart:.3g} m from uav{other.profile.uav_id}; at least "
                                  f"{MIN_START_DISTANCE:g} m apart (two UAVs started together fly as one)")


def _check_target_speed(speed, uavs, source) -> None:
    """A target at constant velocity, relative to the mean wind, no slower than a UAV's top
    airspeed (cruise_speed + max_speed_change): that UAV can never reach its standoff circle, let
    alone orbit on it (a 30 m/s target against 25 m/s UAVs ran, and no UAV ever arrived; a 26 m/s
    target in a 10 m/s wind along it moves at 16 m/s through the air, and they do arrive)."""
    slowest = min(uavs, key=lambda u: u.profile.limits.cruise_speed + u.profile.limits.max_speed_change)
    top = slowest.profile.limits.cruise_speed + slowest.profile.limits.max_speed_change
    if speed >= top:
        raise ConfigError(f"{source}: target.initial_velocity: a target at {speed:g} m/s through the air "
                          f"(its velocity less the mean wind) reaches uav"
                          f"{slowest.profile.uav_id}'s top airspeed, {top:g} m/s (cruise_speed + max_speed_change): "
                          "it could never reach its standoff circle, let alone orbit on it")


def _wind(values, uavs, source) -> WindSettings:
    """The wind, checked against the slowest airspeed: a UAV that cannot fly upwind (the mean
    wind plus three gust deviations at least its slowest commanded airspeed) cannot hold a
    standoff circle, and eq. (1) would carry it away."""
    slowest = min(u.profile.limits.cruise_speed - u.profile.limits.max_speed_change for u in uavs)
    strongest = math.hypot(*values["velocity"]) + 3.0 * values["gust_std"]
    if strongest >= slowest:
        raise ConfigError(f"{source}: wind.velocity: a wind of {math.hypot(*values['velocity']):g} m/s "
                          f"(gusts {values['gust_std']:g} m/s, three of them counted) reaches the slowest "
                          f"airspeed, {slowest:g} m/s (cruise_speed - max_speed_change): no UAV could hold "
                          "its standoff circle upwind")
    return WindSettings(tuple(values["velocity"]), values["gust_std"], values["gust_time_constant"],
                        values["compensation"])


def _faults(values, ids, time_step, duration, source) -> FaultSettings:
    """The link model's settings; a fault that cannot happen in the mission is refused (a loss or
    an outage after its end, a delay as long as the mission), and so is a loss before the first
    step (that UAV never flies)."""
    lost, times = values["lost_uavs"] or [], values["loss_times"] or []
    if len(lost) != len(times):
        raise ConfigError(f"{source}: faults.loss_times: needs one time per entry of faults.lost_uavs")
    for uav_id in lost:
        if uav_id not in ids:
            raise ConfigError(f"{source}: faults.lost_uavs: {_show(uav_id)} is not in uav_ids")
    for uav_id, when in zip(lost, times):
        if not when > 0.0 or LinkModel(FaultSettings(lost_uavs=(uav_id,), loss_times=(when,)), 0,
                                       time_step).loss_step(uav_id) < 1:
            raise ConfigError(f"{source}: faults.loss_times: {when:g} s is before the first step (a UAV lost "
                              "then never flies: leave it out of uav_ids instead)")
        if when >= duration:
            raise ConfigError(f"{source}: faults.loss_times: {when:g} s is not before the mission's end "
                              f"({duration:g} s): that loss never happens")
    start, end = values["outage_start"], values["outage_end"]
    if (start is None) != (end is None) or (start is not None and end <= start):
        raise ConfigError(f"{source}: faults.outage_end: give outage_start and a later outage_end, or neither")
    if start is not None and start >= duration:
        raise ConfigError(f"{source}: faults.outage_start: {start:g} s is not before the mission's end "
                          f"({duration:g} s): that outage never happens")
    if values["link_delay_steps"] * time_step >= duration:
        raise ConfigError(f"{source}: faults.link_delay_steps: {values['link_delay_steps']} steps "
                          f"({values['link_delay_steps'] * time_step:g} s) is not shorter than the mission "
                          f"({duration:g} s): no message would ever arrive")
    return FaultSettings(values["link_drop_probability"], values["link_delay_steps"], start, end,
                         tuple(lost), tuple(float(t) for t in times))


def merge_faults(parameters: dict, faults_path) -> dict:
    """The scenario parameters with the ``faults:`` mapping of a faults file merged in."""
    faults_path = Path(faults_path)
    document = load_yaml_file(faults_path)
    if not isinstance(document, dict) or not isinstance(document.get("faults"), dict):
        raise ConfigError(f"{faults_path}: faults: missing (a faults file holds a 'faults:' mapping)")
    unknown = sorted((_key_name(key) for key in document if key != "faults"))
    if unknown:
        raise ConfigError(f"{faults_path}: {unknown[0]}: unknown key (a faults file holds only a 'faults:' mapping)")
    known = set(SCHEMA["faults"])
    unknown = sorted(_key_name(key) for key in document["faults"] if key not in known)
    if unknown:
        raise ConfigError(f"{faults_path}: faults.{unknown[0]}: unknown key")
    own = parameters.get("faults", {})
    merged = dict(parameters)
    # a scenario whose own 'faults' is not a mapping is reported by the validation that follows
    merged["faults"] = {**own, **document["faults"]} if isinstance(own, dict) else own
    return merged


def scenario_from_parameters(parameters: dict, source: str = "<dict>") -> Scenario:
    """Validate a parameters mapping (the ``ros__parameters`` of a scenario file)."""
    if not isinstance(parameters, dict):
        raise ConfigError(f"{source}: /**.ros__parameters: expected a mapping")
    if "uav_ids" not in parameters:
        raise ConfigError(f"{source}: uav_ids: missing")
    ids = check_value(parameters["uav_ids"], list, "ids", "uav_ids", source)
    for key in parameters:
        if isinstance(key, str) and re.fullmatch(r"uav\d+", key, re.ASCII) and int(key[3:]) not in ids:
            raise ConfigError(f"{source}: {key}: not listed in uav_ids")
    values = _validate(parameters, SCHEMA, "", source, [f"uav{i}" for i in ids])
    if not NAME_PATTERN.fullmatch(values["name"]):
        raise ConfigError(f"{source}: name: must be a plain name of 1-64 letters, digits, '_', '.' or '-', "
                          f"not starting with '.' or '-' (it names the bag folder), got {_show(values['name'])}")
    ts = values["time_step"]
    check_mission_length(values["duration"], ts, len(ids), f"{source}: duration")
    if values["target"]["model"] == "recorded" and not values["target"]["trajectory_file"]:
        raise ConfigError(f"{source}: target.trajectory_file: missing (needed by model recorded)")
    uavs = []
    said = []                                   # warnings: meaningful, but likely not what was meant
    for uav_id in values["uav_ids"]:
        key = f"uav{uav_id}"
        if key not in parameters:
            raise ConfigError(f"{source}: {key}: missing (listed in uav_ids)")
        own = _validate(parameters[key], PER_UAV_KEYS, f"{key}.", source)
        merged = {name: (own[name] if own[name] is not None else values["uav"][name]) for name in UAV_KEYS}
        origin = {name: f"{key}.{name}" if own[name] is not None else f"uav.{name}" for name in UAV_KEYS}
        _check_uav(key, merged, origin, own["initial_state"], values, source)
        limits = UavLimits(merged["cruise_speed"], merged["max_speed_change"], merged["max_turn_rate"],
                           merged["speed_time_constant"], merged["turn_rate_time_constant"])
        noise = RadarNoise(merged["sigma_range"], merged["sigma_bearing"])
        origin_of_radar = {name: f"{key}.{name}" if own[name] is not None else f"uav.{name}" for name in RADAR_KEYS}
        radar = _radar_model(key, noise, {name: (own[name] if own[name] is not None else values["uav"][name])
                                          for name in RADAR_KEYS}, origin_of_radar, ts, source)
        uavs.append(UavSetup(UavProfile(uav_id, limits, noise, radar), np.array(own["initial_state"])))
        _check_radar_reach(radar, origin_of_radar, values, source, said)
    _check_starts(uavs, values, source)
    _check_separation(values, len(uavs), source)

    target = values["target"]
    for section in ("target", "estimator"):
        tau_m = values[section]["maneuver_time_constant"]
        if values[section]["model"] == "singer" and tau_m > MAX_MANEUVER_STEPS * ts:
            raise ConfigError(f"{source}: {section}.maneuver_time_constant: {tau_m:g} s is more than "
                              f"{MAX_MANEUVER_STEPS:g} time steps ({MAX_MANEUVER_STEPS * ts:g} s): the closed-form "
                              "Singer process noise loses its digits to cancellation there (use constant_velocity)")
    if target["last_fix"] not in (-1, None) and target["last_fix"] <= target["first_fix"]:
        raise ConfigError(f"{source}: target.last_fix: must be -1 or after first_fix ({target['first_fix']}), "
                          f"got {target['last_fix']}")
    if values["estimator"]["confirm_hits"] > values["estimator"]["confirm_window"]:
        raise ConfigError(f"{source}: estimator.confirm_hits: {values['estimator']['confirm_hits']} detections "
                          f"cannot fit in estimator.confirm_window = {values['estimator']['confirm_window']} scans")
    if values["planner"]["termination_step"] > values["planner"]["initial_step"]:
        raise ConfigError(f"{source}: planner.termination_step: must not exceed planner.initial_step "
                          f"({values['planner']['initial_step']:g}), got {values['planner']['termination_step']:g}")
    trajectory = None
    if target["model"] == "recorded":
        truth = target_state = None
        trajectory = (target["trajectory_file"], target["first_fix"], target["last_fix"])
    else:
        if target["model"] == "singer":
            truth = Singer(target["maneuver_time_constant"], target["acceleration_std"] ** 2)
        else:
            truth = ConstantVelocity(noise_density=1.0)   # the truth moves without noise
        target_state = truth.state_from_position_velocity(target["initial_position"],
                                                          target["initial_velocity"])
        if target["model"] == "constant_velocity":     # against the air, where the UAVs' airspeed acts
            wind = values["wind"]["velocity"]
            _check_target_speed(math.hypot(target["initial_velocity"][0] - wind[0],
                                           target["initial_velocity"][1] - wind[1]), uavs, source)

    est = values["estimator"]
    model = (Singer(est["maneuver_time_constant"], est["acceleration_variance"])
             if est["model"] == "singer" else ConstantVelocity(est["noise_density"]))
    diagonal = est["initial_covariance_diagonal"]
    if diagonal is not None and len(diagonal) != model.dim:
        raise ConfigError(f"{source}: estimator.initial_covariance_diagonal: expected {model.dim} "
                          f"numbers for the {model.name} model, got {len(diagonal)}")
    _check_initial_uncertainty(est, model, uavs, values, source)
    planner = PlannerSettings(**values["planner"])
    faults = _faults(values["faults"], values["uav_ids"], ts, values["duration"], source)
    lvfg_values = dict(values["lvfg"])
    lvfg_values["orbit_direction"] = 1 if lvfg_values["orbit_direction"] == "ccw" else -1
    agent = AgentSettings(
        method=values["method"], time_step=values["time_step"],
        standoff_radius=values["standoff_radius"],
        neighbour_max_age=values["neighbour_max_age"],
        estimator=EstimatorSettings(model, est["initial_velocity_std"], est["initial_acceleration_std"],
                                    None if diagonal is None else tuple(diagonal),
                                    est["gate_probability"], est["association"], est["confirm_hits"],
                                    est["confirm_window"], est["max_misses"], est["oos_window"], est["fusion"]),
        planner=planner, lvfg=LvfgSettings(**lvfg_values), safety=_safety(values["safety"], ts, source),
        wind=_wind(values["wind"], uavs, source))
    return Scenario(values["name"], values["time_step"], values["duration"], values["seed"],
                    values["standoff_radius"], values["arrival_tolerance"], truth, target_state,
                    trajectory, agent, tuple(uavs), faults, source, QosSettings(**values["qos"]),
                    tuple(dict.fromkeys(said)) + _inert_keys(values))     # a shared uav.* key once
