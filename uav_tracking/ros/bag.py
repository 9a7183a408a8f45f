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
from .errors import BagError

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

    def flush(self) -> None:
        """Close the pending MCAP chunk and flush it to disk, so a crash loses at most what came since.

        rosbags buffers up to 1 MiB per chunk in memory; this reaches into its MCAP storage
        writer (``storage.chunk``, ``close_chunk``, ``bio``), pinned with rosbags 0.11.9 and tested.
        """
        storage = getattr(self.writer, "storage", None)
        if storage is None:
            return
        if storage.chunk.bio.tell():
            storage.close_chunk()
        storage.bio.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def repair_bag(path) -> tuple[Path, int]:
    """Rebuild a bag whose recorder died (no metadata.yaml, MCAP without its summary).

    Every complete record of the MCAP file is read in order (the mcap library's stream reader,
    stopping at the first truncated record) and written into a new, complete bag; the damaged
    folder is kept beside it as ``<bag>.damaged``. Returns (bag path, messages recovered).
    """
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    path = Path(path)
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise BagError(f"{path}: no MCAP file to repair")
    schemas, channels, messages = {}, {}, []
    with open(files[0], "rb") as handle:
        try:
            for record in StreamReader(handle, emit_chunks=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = (record.topic, schemas.get(record.schema_id))
                elif isinstance(record, Message):
                    messages.append((record.channel_id, record.log_time, bytes(record.data)))
        except Exception:          # a truncated record at the end of a killed recorder's file
            pass
    if not channels:
        raise BagError(f"{path}: no readable channel in {files[0].name}")
    rebuilt = path.parent / f"{path.name}.repairing"
    writer = Writer(rebuilt, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    connections = {cid: writer.add_connection(topic, kind, typestore=TYPESTORE)
                   for cid, (topic, kind) in channels.items() if kind}
    count = 0
    for cid, log_time, data in messages:
        if cid in connections:
            writer.write(connections[cid], log_time, data)
            count += 1
    writer.close()
    damaged = path.parent / f"{path.name}.damaged"
    path.rename(damaged)
    rebuilt.rename(path)
    _fix_relative_path(path)
    return path, count


def _fix_relative_path(path: Path) -> None:
    """The rebuilt MCAP is named after the temporary folder: name it after the bag."""
    metadata = path / "metadata.yaml"
    text = metadata.read_text()
    old = f"{path.name}.repairing.mcap"
    if old in text:
        (path / old).rename(path / f"{path.name}.mcap")
        metadata.write_text(text.replace(old, f"{path.name}.mcap"))


def _messages(path):
    with AnyReader([Path(path)], default_typestore=TYPESTORE) as reader:
        for connection, _, raw in reader.messages():
            yield connection.topic, reader.deserialize(raw, connection.msgtype)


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
            stamp, sequence, *_ = convert.msg_to_sequence(msg)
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
