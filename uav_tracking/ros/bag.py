"""rosbag2 bags (metadata.yaml version 9, MCAP storage) through rosbags: writing and reading back.

The recorder stores the serialized bytes of raw subscriptions as they are (rclpy's CDR equals
rosbags' CDR), with the simulation time as log time. :func:`read_mission` turns a bag back into
the :class:`~uav_tracking.sim.record.MissionRecord` that the metrics, trace and figures use, and
the scenario the orchestrator published on ``/mission/scenario``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from ..core.wire import seconds
from ..sim.record import MissionRecord
from ..sim.scenario import ConfigError, parameters_section, scenario_from_parameters
from . import convert, topics

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


class BagRecorder:
    """A rosbag2 writer for a fixed set of topics."""

    def __init__(self, path, topic_types: dict):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        self.connections = {name: self.writer.add_connection(name, kind, typestore=TYPESTORE)
                            for name, kind in topic_types.items()}
        self.count = 0

    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        self.writer.write(self.connections[topic], int(log_time_ns), bytes(data))
        self.count += 1

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def _messages(path):
    with AnyReader([Path(path)], default_typestore=TYPESTORE) as reader:
        for connection, _, raw in reader.messages():
            yield connection.topic, reader.deserialize(raw, connection.msgtype)


class BagError(ValueError):
    """A bag that cannot be analysed (the reason is the message)."""


def read_mission(path):
    """(scenario, MissionRecord) from a bag recorded by the orchestrator."""
    path = Path(path)
    if not (path / "metadata.yaml").exists():
        raise BagError(f"{path}: not a rosbag2 bag (no metadata.yaml; see 'uav-tracking bag-repair')")
    scenario_text = None
    states, sequences, fused, truth, diagnostics = {}, {}, {}, {}, {}
    for topic, msg in _messages(path):
        if topic == topics.SCENARIO:
            scenario_text = msg.data
            continue
        if topic == topics.TARGET_TRUTH:
            stamp, position, _ = convert.odometry_to_truth(msg)
            truth[stamp] = position
            continue
        parts = topic.split("/", 2)
        if len(parts) < 3 or not parts[1].startswith("uav"):
            continue
        uav_id, name = int(parts[1][3:]), parts[2]
        if name == "state":
            stamp, state = convert.odometry_to_state(msg)
            states.setdefault(uav_id, {})[stamp] = state
        elif name == "control_sequence":
            stamp, sequence, _ = convert.msg_to_sequence(msg)
            sequences.setdefault(uav_id, {})[stamp] = sequence[0]
        elif name == "estimate/fused":
            fused.setdefault(uav_id, {})[convert.to_ns(msg.header.stamp)] = (msg.position[0], msg.position[len(msg.position) // 2])
        elif name == "diagnostics":
            values = {kv.key: kv.value for kv in msg.status[0].values}
            diagnostics.setdefault(uav_id, {})[convert.to_ns(msg.header.stamp)] = values
    if scenario_text is None:
        raise BagError(f"{path}: no {topics.SCENARIO} message: not recorded by the orchestrator")
    try:
        scenario = scenario_from_parameters(parameters_section(yaml.safe_load(scenario_text), str(path)),
                                            f"{path}:{topics.SCENARIO}")
    except ConfigError as error:
        raise BagError(str(error)) from None
    ids = [u.profile.uav_id for u in scenario.uavs]
    # The mission's steps: stamps with the truth and at least one UAV's state and command
    # (a lost UAV's rows are NaN from its loss on, as in the simulator).
    flown = set().union(*(set(states.get(i, {})) & set(sequences.get(i, {})) for i in ids))
    stamps = sorted(set(truth) & flown)
    if not stamps:
        raise BagError(f"{path}: no complete step (the truth and some UAV's state and command)")
    n, k = len(ids), len(stamps)
    record = MissionRecord(
        scenario.method, scenario.seed, ids, np.array([seconds(s) for s in stamps]),
        np.empty((k, n, 5)), np.empty((k, n, 2)), np.array([truth[s] for s in stamps]),
        np.full((k, n, 2), np.nan), np.zeros((k, n)), np.zeros((k, n), dtype=int),
        np.empty((k, n), dtype=object))
    for i, uav_id in enumerate(ids):
        for row, stamp in enumerate(stamps):
            if stamp not in states.get(uav_id, {}) or stamp not in sequences.get(uav_id, {}):
                record.states[row, i] = np.nan
                record.commands[row, i] = np.nan
                record.modes[row, i] = "lost"
                continue
            record.states[row, i] = states[uav_id][stamp]
            record.commands[row, i] = sequences[uav_id][stamp]
            if stamp in fused.get(uav_id, {}):
                record.estimates[row, i] = fused[uav_id][stamp]
            values = diagnostics.get(uav_id, {}).get(stamp)
            if values is not None:
                record.solve_times[row, i] = float(values["solve_time_s"])
                record.iterations[row, i] = int(values["iterations"])
                record.modes[row, i] = values["mode"]
        last = diagnostics.get(uav_id, {})
        record.rejected_measurements[uav_id] = int(last[max(last)]["rejected_measurements"]) if last else 0
    return scenario.with_overrides(duration=k * scenario.time_step), record
