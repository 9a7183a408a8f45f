"""rosbag2 bags (metadata.yaml version 9, MCAP storage) through rosbags: writing and reading back.

The recorder stores the serialized bytes of raw subscriptions as they are (rclpy's CDR equals
rosbags' CDR), with the simulation time as log time. :func:`read_mission` turns a bag back into
the :class:`~uav_tracking.sim.record.MissionRecord` that the metrics, trace and figures use, and
the scenario the orchestrator published on ``/mission/scenario``. The bags are written as rosbag2
Jazzy writes them (``ros_distro: jazzy``, each topic's ``offered_qos_profiles`` in metadata.yaml and
in its MCAP channel, optionally zstd-compressed MCAP chunks), so ``ros2 bag play`` replays the
latched topics latched.

Reading a bag never shows a traceback: :func:`bag_metadata` checks the folder, its metadata.yaml
and its MCAP files first, and :func:`read_bag` and :func:`deserialize` turn whatever rosbags, the
mcap library or the CDR decoder raise into a :class:`BagError` naming the bag and what is wrong
(for damage inside an MCAP file, the first damaged chunk or record as bag-repair finds it).
Every chunk the recorder writes carries the CRC-32 of its records, which rosbags checks on reading:
a bag changed after recording is refused, not analysed.

Over 400 lines because writing, reading back, validating and repairing a rosbag2 bag share
one set of format details (metadata, MCAP chunks, QoS, compression) that must not drift apart.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import io
import math
from pathlib import Path, PurePath
import re
import shutil
import struct
import tempfile
import zlib

from mcap.exceptions import McapError
import numpy as np
import yaml
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import CompressionFormat, CompressionMode, ReaderError, StoragePlugin, Writer, WriterError
# rosbag2's own reader, not AnyReader: AnyReader takes a folder named *.bag for a ROS 1 bag file.
from rosbags.rosbag2 import Reader as Rosbag2Reader
from rosbags.rosbag2.metadata import parse_qos
from rosbags.rosbag2.storage_mcap import Channel as StorageChannel
from rosbags.rosbag2.storage_mcap import McapWriter, decompress, write_channel, write_string
# The zstd module rosbags decompresses with (the standard library's compression.zstd from Python
# 3.14, its backport before), taken from rosbags so that its error class is the one raised.
from rosbags.rosbag2.storage_mcap import zstd as rosbags_zstd
from rosbags.serde import SerdeError
from rosbags.typesys import TypesysError, get_types_from_idl, get_types_from_msg
import zstandard

from ..core.faults import LinkModel
from ..core.kinematics import interpolate_heading
from ..core.agent import DECISION_MODES, MPC_PASSES
from ..core.wire import MAX_POSITION_M, seconds, step_stamp_ns
from ..sim.record import MissionRecord
from ..sim.scenario import BOUNDS, ConfigError, load_yaml_text, parameters_section, scenario_from_parameters
from . import convert, topics
from .bag_options import COMPRESSIONS, DEFAULT_COMPRESSION, PeriodSlots
from .errors import BagError

TYPESTORE = topics.typestore()

MCAP_MAGIC = b"\x89MCAP0\r\n"
CHUNK_HEADER = 8 + 8 + 8 + 4                 # a Chunk record's start and end time, size, CRC
CHUNK_CRC_AT = 9 + 8 + 8 + 8                 # its uncompressed_crc, from the record's opcode
SUPPORTED_VERSIONS = range(1, 10)           # rosbag2 metadata versions rosbags reads
MAX_METADATA_BYTES = 1024 * 1024             # rosbag2 writes a few KB; PyYAML parses ~7 s per MB
# What zstd data that does not decompress raises: rosbags' zstd (reading), zstandard (bag-repair).
DECOMPRESSION_ERRORS = (rosbags_zstd.ZstdError, zstandard.ZstdError)
# What rosbags, the mcap library and the CDR decoder raise on damaged input: each becomes a BagError.
READ_ERRORS = (ReaderError, SerdeError, McapError, struct.error, UnicodeDecodeError,
               yaml.YAMLError, KeyError, IndexError, TypeError, ValueError, AttributeError, EOFError,
               OSError, AssertionError, OverflowError, MemoryError, RuntimeError, *DECOMPRESSION_ERRORS)
# (RuntimeError: what lz4.frame raises on an lz4 chunk that does not decompress.)
MISSION_FLUSH_NS = 1_000_000_000             # close the MCAP chunk after this much log (mission) time


def _one_line(error) -> str:
    text = " ".join(str(error).split()) or type(error).__name__
    return text if len(text) <= 300 else text[:297] + "..."


ROS_DISTRO = "jazzy"                         # what rosbag2 writes as ros_distro (rosbags writes "rosbags")
# rmw's "infinite" duration, as the graph reports a publisher's unset (0) deadline, lifespan and
# liveliness lease, and so as rosbag2 records them in offered_qos_profiles.
RMW_DURATION_INFINITE = QosTime(9223372036, 854775807)
_INFINITE_NS = RMW_DURATION_INFINITE.sec * 10 ** 9 + RMW_DURATION_INFINITE.nsec


def _qos_time(duration) -> QosTime:
    nanoseconds = int(getattr(duration, "nanoseconds", duration))
    if nanoseconds <= 0 or nanoseconds >= _INFINITE_NS:
        return RMW_DURATION_INFINITE
    return QosTime(nanoseconds // 10 ** 9, nanoseconds % 10 ** 9)


def offered_qos(profile) -> Qos:
    """The rosbags Qos of an rclpy QoSProfile (its enums have rmw's values, as rosbags' do).

    History and depth are the publisher's own (DDS discovery does not carry them, so rosbag2 would
    write ``unknown``, 0; its player replaces them by its default history anyway); the unset
    durations become rmw's infinite and the default liveliness ``automatic``, as the graph reports
    them. rosbags writes the list in metadata.yaml version 9's form (policies by name, as rosbag2
    Jazzy's ``qos.cpp``) and, as a YAML string, in the MCAP channel's ``offered_qos_profiles``.
    """
    if isinstance(profile, Qos):
        return profile
    liveliness = QosLiveliness(int(profile.liveliness))
    if liveliness == QosLiveliness.SYSTEM_DEFAULT:
        liveliness = QosLiveliness.AUTOMATIC       # DDS's default, as the graph reports it
    return Qos(QosHistory(int(profile.history)), int(profile.depth), QosReliability(int(profile.reliability)),
               QosDurability(int(profile.durability)), _qos_time(profile.deadline), _qos_time(profile.lifespan),
               liveliness, _qos_time(profile.liveliness_lease_duration), bool(profile.avoid_ros_namespace_conventions))


def _with_ros_distro(text: str) -> str:
    """rosbags' metadata YAML (metadata.yaml, or the bagfile information alone as the MCAP file
    holds it) with rosbag2's ``ros_distro``."""
    try:
        return _rewritten(text, *_FAST_YAML)
    except yaml.YAMLError:      # what libyaml refuses and PyYAML's own code reads: see _FAST_YAML
        return _rewritten(text, yaml.SafeLoader, yaml.SafeDumper)


def _rewritten(text: str, loader, dumper) -> str:
    document = yaml.load(text, Loader=loader)
    info = document.get("rosbag2_bagfile_information", document)
    info["ros_distro"] = ROS_DISTRO
    return yaml.dump(document, Dumper=dumper, sort_keys=False, default_flow_style=False)


# libyaml's safe loader and dumper where PyYAML has them (its wheels do): the same document in a
# tenth of the time (0.34 s -> 0.09 s for a 5-UAV bag's 37 kB, twice at every close). libyaml
# refuses an escaped lone surrogate, which ruamel writes for one in custom_data and PyYAML's own
# code reads (review): that text takes PyYAML's own pass, so the bag is closed all the same.
_FAST_YAML = ((yaml.CSafeLoader, yaml.CSafeDumper) if getattr(yaml, "__with_libyaml__", False)
              else (yaml.SafeLoader, yaml.SafeDumper))


class _JazzyMcapWriter(McapWriter):
    """rosbags' MCAP storage writer with the channel metadata and the ``rosbag2`` metadata record
    that rosbag2_storage_mcap (Jazzy) writes: ``offered_qos_profiles`` and ``topic_type_hash`` per
    channel, ``ros_distro: jazzy``; and with each chunk's ``uncompressed_crc`` (rosbags writes 0,
    "not computed"). (Mirrors ``McapWriter.add_connection`` and ``close_chunk`` of rosbags 0.11.9,
    pinned.)"""

    def close_chunk(self) -> None:
        """rosbags' chunk, then its CRC-32 of the uncompressed records written into the Chunk record's
        ``uncompressed_crc`` (the MCAP spec's field after start, end time and size), which every
        reader then checks: rosbags' (any non-zero CRC), the mcap library's (``validate_crcs``)."""
        crc = zlib.crc32(self.chunk.bio.getbuffer())
        super().close_chunk()
        (chunk_start,) = struct.unpack_from("<Q", self.chunks[-1].getbuffer(), 16)   # its ChunkIndex
        end = self.bio.tell()
        self.bio.seek(chunk_start + CHUNK_CRC_AT)
        self.bio.write(struct.pack("<I", crc))
        self.bio.seek(end)

    def add_connection(self, connection, offered_qos_profiles: str) -> None:
        metadata = io.BytesIO()
        for key, value in (("offered_qos_profiles", offered_qos_profiles), ("topic_type_hash", connection.digest)):
            write_string(metadata, key)
            write_string(metadata, value)
        self.channels.append(StorageChannel(connection.id, connection.msgtype, connection.topic,
                                            connection.ext.serialization_format, metadata.getvalue()))
        self.channel_stats[connection.id] = 0
        write_channel(self.chunk.bio, self.channels[-1], self.schemas)

    def close(self, version: int, metadata: str) -> None:
        super().close(version, _with_ros_distro(metadata).strip())


class JazzyWriter(Writer):
    """A rosbags Writer (metadata version 9, MCAP) whose bag reads as rosbag2 Jazzy's own:
    ``ros_distro: jazzy`` in metadata.yaml and in the MCAP file, the channels' metadata as above."""

    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: _JazzyMcapWriter}

    def __init__(self, path, compression: str = "none"):
        super().__init__(path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression {compression!r}: must be one of {', '.join(COMPRESSIONS)}")
        if compression == "zstd":                  # MCAP chunk compression (rosbag2's "storage" mode)
            self.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)

    def close(self) -> None:
        super().close()
        temporary = self.metapath.with_suffix(".yaml.tmp")
        temporary.write_text(_with_ros_distro(self.metapath.read_text("utf-8")), "utf-8")
        temporary.replace(self.metapath)


class BagRecorder:
    """A rosbag2 writer for a fixed set of topics.

    ``qos``: {topic: the QoS profile its publishers offer} (rclpy's or rosbags'), recorded in
    metadata.yaml and the MCAP channels as rosbag2 does, so that ``ros2 bag play`` offers each
    topic as recorded (the transient-local ones latched). ``compression``: ``zstd`` (each MCAP
    chunk compressed) or ``none``. ``periods``: {topic: s of log time}: such a topic is recorded at
    most once per slot of that length (the first message of each slot); 0 or absent: every message.

    Besides :meth:`flush` (the orchestrator calls it every ``flush_interval`` s of wall time), the
    recorder closes its MCAP chunk and flushes it to disk by itself whenever the log time (the
    mission time) has advanced by ``flush_every_ns`` since the chunk's first message: a lockstep
    mission runs many times faster than real time, and a chunk spanning many seconds of mission
    would all be lost to a crash of the recorder.
    """

    def __init__(self, path, topic_types: dict, flush_every_ns: int = MISSION_FLUSH_NS, qos=None,
                 compression: str = DEFAULT_COMPRESSION, periods=None):
        self.path = Path(path)
        qos = dict(qos or {})
        self.slots = {}                       # {topic: PeriodSlots} of the topics kept once per period
        for topic, period in dict(periods or {}).items():
            period = float(period)
            if not np.isfinite(period) or period < 0.0:
                raise ValueError(f"{topic}: recording period {period!r}: must be finite and >= 0")
            if period > 0.0:
                self.slots[topic] = PeriodSlots(period)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.writer = JazzyWriter(self.path, compression)
        self.compression = compression
        self.writer.open()
        self.connections = {name: self.writer.add_connection(
                                name, kind, typestore=TYPESTORE,
                                offered_qos_profiles=[offered_qos(qos[name])] if name in qos else ())
                            for name, kind in topic_types.items()}
        self.count = 0
        self.skipped = 0                      # messages left out by ``periods``
        self.flush_every_ns = int(flush_every_ns)
        self.chunk_start_ns = None           # log time of the first message of the pending chunk

    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        log_time_ns = int(log_time_ns)
        slots = self.slots.get(topic)
        if slots is not None and not slots.due(log_time_ns):
            self.skipped += 1
            return
        if self.chunk_start_ns is None:
            self.chunk_start_ns = log_time_ns
        elif abs(log_time_ns - self.chunk_start_ns) >= self.flush_every_ns:
            self.flush()                     # the chunk holds [start, start + 1 s) of mission time
            self.chunk_start_ns = log_time_ns
        self.writer.write(self.connections[topic], log_time_ns, bytes(data))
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
        self.chunk_start_ns = None

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


# -- checking a bag before reading it ------------------------------------------------------------
def _check_folder(path: Path) -> None:
    if not path.exists():
        raise BagError(f"{path}: no such bag folder")
    if not path.is_dir():
        raise BagError(f"{path}: not a bag folder (a rosbag2 bag is a folder holding metadata.yaml "
                       f"and an MCAP file)")


def _repair_hint(path: Path) -> str:
    return f"run `uav-tracking bag-repair {path}`"


def bag_metadata(path) -> dict:
    """The ``rosbag2_bagfile_information`` of a bag's metadata.yaml, checked; BagError otherwise."""
    path = Path(path)
    _check_folder(path)
    file = path / "metadata.yaml"
    if not file.exists():
        hint = f"; if its recorder was killed, {_repair_hint(path)}" if any(path.glob("*.mcap")) else ""
        raise BagError(f"{path}: not a rosbag2 bag (no metadata.yaml{hint})")
    try:
        with open(file, "rb") as handle:
            raw = handle.read(MAX_METADATA_BYTES + 1)
    except OSError as error:
        raise BagError(f"{path}: metadata.yaml cannot be read: {error.strerror or error}") from None
    rebuild = f"to rebuild it from the MCAP file, {_repair_hint(path)}"
    if len(raw) > MAX_METADATA_BYTES:
        raise BagError(f"{path}: metadata.yaml is larger than {MAX_METADATA_BYTES // (1024 * 1024)} MiB "
                       f"(rosbag2 writes a few KB): refused before parsing; {rebuild}")
    if not raw.strip():
        raise BagError(f"{path}: metadata.yaml is empty; {rebuild}")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as error:
        raise BagError(f"{path}: metadata.yaml is not UTF-8 text (byte {error.start}); {rebuild}") from None
    try:
        document = yaml.safe_load(text)
    except yaml.reader.ReaderError as error:           # a character YAML does not allow, before parsing
        line = text.count("\n", 0, error.position) + 1
        column = error.position - (text.rfind("\n", 0, error.position) + 1) + 1
        code = int(error.character)
        kind = "control character" if code < 0x20 or 0x7F <= code < 0xA0 else "character"
        raise BagError(f"{path}: metadata.yaml is not valid YAML at line {line}, column {column} "
                       f"({kind} U+{code:04X} not allowed); {rebuild}") from None
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(error, "problem", None) or "malformed"
        raise BagError(f"{path}: metadata.yaml is not valid YAML{where} ({problem}); {rebuild}") from None
    except RecursionError:                          # PyYAML composes nested collections recursively
        raise BagError(f"{path}: metadata.yaml is not valid YAML (nested too deeply); {rebuild}") from None
    info = document.get("rosbag2_bagfile_information") if isinstance(document, dict) else None
    if not isinstance(info, dict):
        raise BagError(f"{path}: metadata.yaml has no rosbag2_bagfile_information mapping; {rebuild}")
    version = info.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version not in SUPPORTED_VERSIONS:
        raise BagError(f"{path}: metadata.yaml: rosbag2 version {version!r} is not supported "
                       f"(versions {SUPPORTED_VERSIONS.start} to {SUPPORTED_VERSIONS.stop - 1})")
    files = info.get("relative_file_paths")
    if not isinstance(files, list) or not files or not all(isinstance(f, str) and f for f in files):
        raise BagError(f"{path}: metadata.yaml: relative_file_paths must list the bag's files; {rebuild}")
    for name in files:
        data_file = path / PurePath(name).name
        if not data_file.is_file():
            raise BagError(f"{path}: metadata.yaml names {name}, which is missing from the bag folder")
        if data_file.suffix == ".mcap":
            _check_mcap(path, data_file)
    counts = info.get("topics_with_message_count")
    if not isinstance(counts, list) or not all(
            isinstance(c, dict) and isinstance(c.get("topic_metadata"), dict)
            and isinstance(c["topic_metadata"].get("name"), str) and isinstance(c.get("message_count"), int)
            and not isinstance(c["message_count"], bool) for c in counts):
        raise BagError(f"{path}: metadata.yaml: topics_with_message_count is malformed; {rebuild}")
    for c in counts:
        if c["message_count"] < 0:
            raise BagError(f"{path}: metadata.yaml: message_count {c['message_count']} of "
                           f"{c['topic_metadata']['name']} is negative; {rebuild}")
    return info


def _check_mcap(path: Path, file: Path) -> None:
    try:
        size = file.stat().st_size
        with open(file, "rb") as handle:
            head = handle.read(len(MCAP_MAGIC))
            handle.seek(max(0, size - len(MCAP_MAGIC)))
            tail = handle.read()
    except OSError as error:
        raise BagError(f"{path}: {file.name} cannot be read: {error.strerror or error}") from None
    if size == 0:
        raise BagError(f"{path}: {file.name} is empty (0 bytes)")
    if head != MCAP_MAGIC:
        raise BagError(f"{path}: {file.name} is not an MCAP file (no MCAP magic at its start)")
    if size < 2 * len(MCAP_MAGIC) + 37 or tail != MCAP_MAGIC:
        raise BagError(f"{path}: {file.name} is truncated ({size} bytes, no MCAP footer: its recorder "
                       f"was killed or the copy is incomplete); {_repair_hint(path)}")


def _topic_counts(info: dict) -> dict:
    return {c["topic_metadata"]["name"]: c["message_count"] for c in info["topics_with_message_count"]}


def bag_topics(path) -> dict:
    """{topic: message type} of a bag (checked)."""
    path = Path(path)
    bag_metadata(path)
    try:
        with Rosbag2Reader(path) as reader:
            return {c.topic: c.msgtype for c in reader.connections}
    except READ_ERRORS as error:
        raise _unreadable(path, error) from None


def _unreadable(path: Path, error) -> BagError:
    """The BagError of a bag that rosbags (or a decompressor under it) fails to read.

    Past :func:`bag_metadata`'s checks that is damage inside the MCAP file (a flipped byte, a chunk
    whose CRC does not match or that does not decompress, a damaged record), which bag-repair gets
    around by keeping every intact record; so the line says where the first damage is, as
    bag-repair finds it, and what bag-repair will do. A file that cannot be read at all (OSError)
    is not damage bag-repair mends.
    """
    if isinstance(error, OSError):
        return BagError(f"{path}: unreadable bag: {error.strerror or _one_line(error)}")
    where = _first_damage(path)
    if where is not None:
        file, (_, what) = where
        kept = ("it drops that chunk and keeps the others" if what.startswith("the chunk")
                else "it keeps the records before it" if "no intact record follows" in what
                else "it keeps every intact record" if what.startswith("no intact Footer")
                else "it resumes at the next intact record")
        return BagError(f"{path}: damaged bag: {file.name}: {what}; {_repair_hint(path)} ({kept})")
    if isinstance(error, DECOMPRESSION_ERRORS):
        return BagError(f"{path}: damaged bag: its compressed data does not decompress ({_one_line(error)}); "
                        f"{_repair_hint(path)}")
    return BagError(f"{path}: damaged bag ({_one_line(error)}); {_repair_hint(path)}")


def _first_damage(path: Path):
    """(MCAP file, (offset, what)) of the first damage bag-repair finds in the bag's MCAP files,
    in name order; None if it finds none."""
    for file in sorted(path.glob("*.mcap")):
        try:
            found = _salvage(file.read_bytes())
        except OSError:
            continue
        if found.damage:
            return file, found.damage[0]
    return None


def read_bag(path, wanted=None):
    """Yield (topic, message type, log time ns, raw CDR bytes) of a bag's messages on ``wanted``
    topics (all when None), in the bag's order. Every failure of the bag is a BagError naming it
    (a chunk whose CRC does not match included: rosbags checks every non-zero one), and so is a
    bag holding fewer messages on a topic than its metadata.yaml lists (truncated), or more (a
    second copy of its MCAP file, say)."""
    path = Path(path)
    info = bag_metadata(path)
    listed = _topic_counts(info)
    seen: dict[str, int] = {}
    try:
        with Rosbag2Reader(path) as reader:
            connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
            if not connections:
                return                           # an empty list would mean "every topic" to rosbags
            for connection, timestamp, raw in reader.messages(connections=connections):
                seen[connection.topic] = seen.get(connection.topic, 0) + 1
                yield connection.topic, connection.msgtype, int(timestamp), bytes(raw)
            topics_read = {c.topic for c in connections}
    except BagError:
        raise
    except READ_ERRORS as error:
        raise _unreadable(path, error) from None
    differing = sorted(t for t in topics_read if seen.get(t, 0) != listed.get(t, 0))
    if differing:
        t = differing[0]
        why = " (truncated?)" if seen.get(t, 0) < listed.get(t, 0) else ""
        raise BagError(f"{path}: metadata.yaml lists {listed.get(t, 0)} messages on {t} but the bag holds "
                       f"{seen.get(t, 0)}{why}; {_repair_hint(path)}")


def deserialize(path, topic: str, msgtype: str, log_ns: int, raw: bytes):
    """A message of a bag, or a BagError naming the bag, the topic and the log time."""
    try:
        return TYPESTORE.deserialize_cdr(raw, msgtype)
    except READ_ERRORS as error:
        raise BagError(f"{path}: the message on {topic} at log time {seconds(log_ns):.3f} s is corrupt "
                       f"({type(error).__name__}: {_one_line(error)})") from None


def bag_problem(path):
    """None if the bag is healthy (metadata.yaml readable, every message readable), else the reason."""
    try:
        _read_every_message(path)
    except BagError as error:
        return str(error)
    return None


def _read_every_message(path) -> int:
    """How many messages the bag holds, each read and deserialized; BagError at the first failure."""
    count = 0
    for topic, msgtype, log_ns, raw in read_bag(path):
        deserialize(path, topic, msgtype, log_ns, raw)
        count += 1
    return count


# -- bag-repair --------------------------------------------------------------------------------
@dataclass
class Repair:
    path: Path
    recovered: int = 0                # messages in the rebuilt bag (a healthy bag: the messages read)
    dropped: int = 0                  # complete records whose payload does not deserialize
    damaged: Path | None = None       # where the original folder went (None: nothing repaired)
    bad_chunks: int = 0               # chunks dropped: CRC mismatch, or they do not decompress
    damaged_records: int = 0          # damaged records skipped (the salvage resumed after each)
    empty_topics: tuple = ()          # topics of the rebuilt bag without any message left

    @property
    def scenario_lost(self) -> bool:
        """The rebuilt bag has no /mission/scenario message: analyze cannot read it (replay can)."""
        return self.damaged is not None and topics.SCENARIO in self.empty_topics


@dataclass
class _Salvaged:
    """What :func:`_salvage` finds in MCAP bytes."""
    schemas: dict = field(default_factory=dict)        # id -> message type
    channels: dict = field(default_factory=dict)       # id -> (topic, schema id, channel metadata)
    messages: list = field(default_factory=list)       # (channel id, log time, payload), in file order
    loose: list = field(default_factory=list)          # the same of Messages outside any chunk
    chunks: int = 0                                    # Chunk records whose header parsed
    compressions: set = field(default_factory=set)     # the chunk compressions seen
    damage: list = field(default_factory=list)         # (offset, what) of each damaged chunk or record skipped
    bad_chunks: int = 0
    data_end: int = 0                                  # where the summary starts (past the DataEnd record)
    footer: bool = False                               # an intact Footer reached


RECORDS = {0x01: "Header", 0x02: "Footer", 0x03: "Schema", 0x04: "Channel", 0x05: "Message", 0x06: "Chunk",
           0x07: "MessageIndex", 0x08: "ChunkIndex", 0x09: "Attachment", 0x0A: "AttachmentIndex",
           0x0B: "Statistics", 0x0C: "Metadata", 0x0D: "MetadataIndex", 0x0E: "SummaryOffset", 0x0F: "DataEnd"}
_OPCODE = re.compile(rb"[\x01-\x0f]")                  # the MCAP record opcodes (0x01 Header .. 0x0F DataEnd)
_RESYNC_RECORDS = 3                                     # well-formed records in a row that resume a salvage


def _partial_zstd(data: bytes) -> bytes:
    """What a zstd frame cut short decompresses to (the bytes before the cut)."""
    try:
        return zstandard.ZstdDecompressor().decompressobj().decompress(data)
    except zstandard.ZstdError:
        return b""


def _chunk_parts(data: bytes, body: int, end: int):
    """(compression, CRC, start and end of its records, uncompressed size) of the MCAP Chunk record
    whose body starts at ``body`` (the end as its records' length says, maybe beyond ``end``); None
    if ``end`` (of the file) cuts its header."""
    if body + CHUNK_HEADER + 4 > end:
        return None
    (name_length,) = struct.unpack_from("<I", data, body + CHUNK_HEADER)
    records = body + CHUNK_HEADER + 4 + name_length + 8
    if records > end:
        return None
    compression = bytes(data[body + CHUNK_HEADER + 4: records - 8]).decode("utf-8", "replace")
    (records_length,) = struct.unpack_from("<Q", data, records - 8)
    size, crc = struct.unpack_from("<QI", data, body + 16)
    return compression, crc, records, records + records_length, size


def _chunk_content(records: bytes, compression: str, crc: int, size: int):
    """(the uncompressed records of a complete chunk, None), or (None, what is wrong with it). A CRC
    of 0 is "not computed" (the MCAP spec): older bags of this recorder, other writers'."""
    try:
        raw = decompress(records, compression, size, 0) if compression else bytes(records)
    except (*DECOMPRESSION_ERRORS, ReaderError, RuntimeError, MemoryError) as error:
        # ReaderError: rosbags' size check or an unknown compression; RuntimeError: lz4.frame's only error.
        return None, f"does not decompress ({_one_line(error)})"
    if len(raw) != size:
        return None, f"holds {len(raw)} bytes, not the {size} its header says"
    if crc and zlib.crc32(raw) != crc:
        return None, "fails its CRC check (its data changed after it was recorded)"
    return raw, None


def _salvage_chunk(data: bytes, position: int, length: int, found: _Salvaged):
    """Salvage the Chunk record at ``position``: where the next record starts, None if the end of the
    file cuts the chunk (its complete records are kept), -1 if its header is damaged (resync).

    A chunk is kept when its content checks (size, and CRC when it has one), so one whose record
    length is damaged but whose records' length is right is kept, and the other way round; a
    complete chunk that fails is dropped (``found.damage``, ``found.bad_chunks``) and the salvage
    goes on after it."""
    end = len(data)
    body = position + 9
    parts = _chunk_parts(data, body, end)
    if parts is None:
        return None if body + length > end else -1
    compression, crc, records, stop, size = parts
    found.chunks += 1
    found.compressions.add(compression)
    declared = body + length
    problem = None
    for candidate in dict.fromkeys(e for e in (stop, declared) if records <= e <= end):
        raw, problem = _chunk_content(data[records:candidate], compression, crc, size)
        if raw is not None:
            _salvage_records(raw, position, found)
            return candidate                   # where its verified records end (a damaged length lies)
    if problem is not None:                                 # complete, and damaged
        found.damage.append((position, f"the chunk at byte {position} {problem}"))
        found.bad_chunks += 1
        return declared if declared <= end else -1
    # Cut by the end of the file: the complete records before the cut.
    if not compression:
        _salvage_records(data[records:end], position, found)
    elif compression == "zstd":
        _salvage_records(_partial_zstd(data[records:end]), position, found)
    return None


def _salvage_records(raw: bytes, position: int, found: _Salvaged) -> None:
    """:func:`_salvage` of the records of the chunk at ``position``, its damage named by the chunk
    (a chunk without a CRC: the intact records around a damaged one are kept)."""
    first = len(found.damage)
    _salvage(raw, found, inside=True)
    found.damage[first:] = [(position, f"in the chunk at byte {position}, {what}") for _, what in found.damage[first:]]


def _read_record(data: bytes, opcode: int, body: int, length: int, found: _Salvaged, inside=True) -> bool:
    """Keep a complete Schema, Channel or Message record (others are skipped but the Header,
    DataEnd and Footer, checked); False if it is damaged (malformed, its text not UTF-8, a message
    definition rosbags does not parse, a footer not pointing at the summary). A Message outside a
    chunk (``inside`` False) is held apart (``found.loose``): kept only if the file has no chunk
    at all (rosbag2's ``fastwrite`` preset writes none), since in a chunked file it is a resync that
    landed in a chunk whose header is damaged, whose records no CRC vouches for (the reviewer's
    flipped opcode kept a truth 36 km off)."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Header, Message, Schema

    stream = ReadDataStream(io.BytesIO(data[body: body + length]))
    try:
        if opcode == 0x01:
            if Header.read(stream).profile != "ros2":        # rosbags reads nothing else
                return False
        elif opcode == 0x03:
            schema = Schema.read(stream)
            _check_definition(schema)
            found.schemas[schema.id] = schema.name
        elif opcode == 0x04:
            channel = Channel.read(stream)
            found.channels[channel.id] = (channel.topic, channel.schema_id, dict(channel.metadata))
        elif opcode == 0x05:
            message = Message.read(stream, length)
            (found.messages if inside else found.loose).append((message.channel_id, message.log_time,
                                                                bytes(message.data)))
        elif opcode == 0x0F:
            found.data_end = body + length                  # the summary starts here
        elif opcode == 0x02:
            (summary_start,) = struct.unpack_from("<Q", data, body)
            closed = len(data) - (body + length) == len(MCAP_MAGIC) and data.startswith(MCAP_MAGIC, body + length)
            if length != 20 or not closed or summary_start not in (0, found.data_end):
                return False                                 # (rosbags refuses a footer that is not so)
            found.footer = True
    except (*READ_ERRORS, TypesysError):
        return False
    return True


def _check_definition(schema) -> None:
    """TypesysError (or UnicodeDecodeError) if a schema's message definition is not one rosbags parses."""
    text = bytes(schema.data).decode("utf-8")
    if schema.encoding == "ros2msg":
        get_types_from_msg(text, schema.name)
    elif schema.encoding == "ros2idl":
        separator = "=" * 80 + "\n"                     # rosbag2's concatenated IDLs, split as AnyReader does
        if text.startswith(f"{separator}IDL: "):
            for part in text.split(separator)[1:]:
                get_types_from_idl(part.split("\n", 1)[1])
        else:
            get_types_from_idl(text)


def _next_record(data: bytes, start: int):
    """The first offset from ``start`` on where ``_RESYNC_RECORDS`` well-formed records follow one
    another (known opcodes, lengths within the data; fewer if they reach its end or the file's
    closing magic); None if there is none."""
    end = len(data)
    for match in _OPCODE.finditer(data, start):
        position = match.start()
        for _ in range(_RESYNC_RECORDS):
            if position + 9 > end or not 0x01 <= data[position] <= 0x0F:
                break
            position += 9 + struct.unpack_from("<Q", data, position + 1)[0]
            if position > end:
                break
            if position == end or (end - position == len(MCAP_MAGIC) and data.startswith(MCAP_MAGIC, position)):
                return match.start()
        else:
            return match.start()
    return None


def _salvage(data: bytes, found: _Salvaged | None = None, inside=False) -> _Salvaged:
    """Every complete Schema, Channel and Message record of MCAP bytes (a file, from past its magic
    on, or a chunk's records), in order: chunks included, and the complete records of a chunk the
    end of the file cuts (compressed or not). A chunk whose CRC does not match or that does not
    decompress is dropped (the schemas and channels it held are found again in the file's summary);
    after a damaged record (a flipped length, say) the salvage resumes at the next offset where
    well-formed records follow one another. Stops at the Footer or the end; ``damage`` also says
    when a file that ends with the MCAP magic has no intact Footer before it."""
    found = _Salvaged() if found is None else found
    position, end = (0 if inside else len(MCAP_MAGIC)), len(data)
    while position + 9 <= end and not (found.footer and not inside):
        opcode = data[position]
        (length,) = struct.unpack_from("<Q", data, position + 1)
        body = position + 9
        if opcode == 0x06 and not inside:
            after = _salvage_chunk(data, position, length, found)
            if after is None:
                break                                         # the end of the file cuts this chunk
        elif 0x01 <= opcode <= 0x0F and body + length <= end and _read_record(data, opcode, body, length, found,
                                                                              inside):
            after = body + length
        else:
            after = -1
        if after < 0:                                         # damaged: resume at the next good record
            after = _next_record(data, position + 1)
            what = f"the {RECORDS[opcode]} record" if opcode in RECORDS and body + length <= end else "the record"
            what += f" at byte {position}" + (" of its records" if inside else "")
            if after is None:
                if not inside and data.endswith(MCAP_MAGIC):   # not merely cut by the end of the file
                    found.damage.append((position, f"{what} is damaged, and no intact record follows"))
                break
            found.damage.append((position, f"{what} is damaged (resumed at byte {after})"))
        position = after
    if not inside and not found.footer and data.endswith(MCAP_MAGIC) and not found.damage:
        found.damage.append((position, f"no intact Footer record before its closing magic (what follows "
                                       f"byte {position} is cut short)"))
    if not inside and not found.chunks:               # a file without chunks: its messages are these
        found.messages.extend(found.loose)
    return found


def _recorded_qos(metadata: dict) -> list:
    """The offered QoS profiles of a salvaged channel's metadata ([] if absent or unreadable)."""
    try:
        return parse_qos(metadata.get("offered_qos_profiles", ""))
    except (ReaderError, KeyError, TypeError, ValueError, AttributeError):
        return []


def _free_name(parent: Path, base: str) -> Path:
    candidate = parent / base
    number = 1
    while candidate.exists() or candidate.is_symlink():
        candidate = parent / f"{base}.{number}"
        number += 1
    return candidate


def _how_they_differ(files) -> str:
    """What bag-repair says of the MCAP files of one folder: which are copies of another, or that
    they hold different missions (their first /mission/scenario messages differ); "" otherwise."""
    try:
        contents = [file.read_bytes() for file in files]
    except OSError:
        return ""
    first = {}
    copies = [f"{file.name} is a copy of {first.setdefault(data, file).name}"
              for file, data in zip(files, contents) if first.setdefault(data, file) is not file]
    if copies:
        return f": {', '.join(copies)}"
    scenarios, spans = {}, {}
    for file, data in zip(files, contents):
        found = _salvage(data)
        ids = {cid for cid, (topic, _, _) in found.channels.items() if topic == topics.SCENARIO}
        scenarios[file.name] = next((payload for cid, _, payload in found.messages if cid in ids), None)
        if found.messages:
            spans[file.name] = (min(m[1] for m in found.messages), max(m[1] for m in found.messages))
    held = {name: text for name, text in scenarios.items() if text is not None}
    if len(set(held.values())) > 1:
        return f": {' and '.join(held)} hold different missions (their {topics.SCENARIO} messages differ)"
    overlapping = [(a, b) for a in spans for b in spans if a < b
                   and spans[a][0] <= spans[b][1] and spans[b][0] <= spans[a][1]]
    if overlapping:
        a, b = overlapping[0]
        return f": {a} and {b} are two recordings of the same log times"
    return ""


def repair_bag(path) -> Repair:
    """Rebuild a bag whose recorder died (no metadata.yaml, MCAP without its summary) or whose
    metadata.yaml or MCAP file is damaged; a healthy bag is left untouched (``damaged`` None).

    Every complete record of the MCAP file is read in order (:func:`_salvage`), including those of
    a chunk the end of the file cuts (compressed or not), those after a chunk whose CRC does not
    match or that does not decompress (dropped, ``bad_chunks``) and those after a damaged record
    (resumed at the next intact one, ``damaged_records``), and written into a new, complete bag
    (its chunks with CRCs) with the channels' recorded QoS profiles and, if the original's chunks
    were zstd-compressed, zstd chunks; a message whose payload does not deserialize is dropped.
    ``empty_topics`` lists the topics left without a message (``scenario_lost``: analyze cannot
    read the result). A healthy bag's ``recovered`` is the count of messages read, not the one
    metadata.yaml lists. The damaged folder is kept beside it as ``<bag>.damaged`` (or
    ``<bag>.damaged.N``, the first free name: an earlier one is never overwritten).

    A folder holding more than one MCAP file is refused: the orchestrator records one per bag
    (``<bag>.mcap``), so the others belong to other recordings, which a repair would merge into one
    mixed bag (or, for a copy of the same file, record twice).
    """
    path = Path(path)
    _check_folder(path)
    try:
        return Repair(path, _read_every_message(path))            # healthy: left untouched
    except BagError:
        pass
    files = sorted(f for f in path.glob("*.mcap") if f.is_file())
    if not files:
        raise BagError(f"{path}: no MCAP file to repair")
    if len(files) > 1:
        names = ", ".join(f.name for f in files)
        raise BagError(f"{path}: holds {len(files)} MCAP files ({names}){_how_they_differ(files)}; a bag recorded "
                       f"by uav-tracking has one: move the others out of the folder, then repair it")
    (file,) = files
    try:
        data = file.read_bytes()
    except OSError as error:
        raise BagError(f"{path}: {file.name} cannot be read: {error.strerror or error}") from None
    if not data:
        raise BagError(f"{path}: {file.name} is empty (0 bytes): nothing to recover")
    if not data.startswith(MCAP_MAGIC):
        raise BagError(f"{path}: {file.name} is not an MCAP file (no MCAP magic at its start): "
                       f"nothing to recover")
    found = _salvage(data)
    kinds = {cid: (topic, found.schemas.get(schema_id), metadata)
             for cid, (topic, schema_id, metadata) in found.channels.items()}
    kinds = {cid: value for cid, value in kinds.items() if value[1]}
    if not kinds:
        raise BagError(f"{path}: no readable channel in {file.name}: nothing to recover")
    if not any(cid in kinds for cid, _, _ in found.messages):
        lost = (f" ({found.bad_chunks} chunks fail their CRC check or do not decompress)" if found.bad_chunks
                else "")
        raise BagError(f"{path}: no intact message in {file.name}{lost}: nothing to recover; the bag is left as it is")
    try:
        workspace = Path(tempfile.mkdtemp(prefix=f"{path.name}.repairing.", dir=path.parent))
    except OSError as error:
        raise BagError(f"{path}: cannot write the repaired bag beside it: {error.strerror or error}") from None
    rebuilt = workspace / path.name
    count = dropped = 0
    try:
        writer = JazzyWriter(rebuilt, "zstd" if "zstd" in found.compressions else "none")
        writer.open()
        connections = {}
        for cid, (topic, kind, metadata) in sorted(kinds.items()):
            if topic in {c.topic for c in connections.values()}:
                continue
            try:
                connections[cid] = writer.add_connection(topic, kind, typestore=TYPESTORE,
                                                         offered_qos_profiles=_recorded_qos(metadata))
            except Exception:                                      # noqa: BLE001 - an unknown type
                continue
        written = dict.fromkeys((c.topic for c in connections.values()), 0)
        for cid, log_time, data in found.messages:
            connection = connections.get(cid)
            if connection is None:
                continue
            try:
                TYPESTORE.deserialize_cdr(data, connection.msgtype)
            except READ_ERRORS:
                dropped += 1
                continue
            writer.write(connection, log_time, data)
            written[connection.topic] += 1
            count += 1
        writer.close()
        damaged = _free_name(path.parent, f"{path.name}.damaged")
        path.rename(damaged)
        try:
            rebuilt.rename(path)
        except OSError:
            damaged.rename(path)                                    # put the original back
            raise
    except (OSError, WriterError) as error:
        raise BagError(f"{path}: cannot write the repaired bag: {_one_line(error)}") from None
    finally:
        shutil.rmtree(workspace, ignore_errors=True)
    return Repair(path, count, dropped, damaged, found.bad_chunks, len(found.damage) - found.bad_chunks,
                  tuple(sorted(topic for topic, n in written.items() if n == 0)))


# -- reading a mission back --------------------------------------------------------------------
UAV_TOPICS = ("state", "control_sequence", "estimate/fused", "step_report", "estimate/local")


def _uav_topic(topic: str):
    """(uav id, name) of a /uav<N>/<name> topic this reader uses, else None."""
    parts = topic.split("/", 2)
    if len(parts) < 3 or not parts[1].startswith("uav") or not parts[1][3:].isdigit():
        return None
    return (int(parts[1][3:]), parts[2]) if parts[2] in UAV_TOPICS else None


MAX_PLANNER_ITERATIONS = MPC_PASSES * BOUNDS["planner.max_iterations"][1]   # a step's report sums its passes


def _diagnostic_values(msg) -> tuple:
    """(solve time, iterations, mode, rejected measurements, separation layer intervened or None,
    tracker summary or None): the last two only in bags that carry them."""
    values = {kv.key: kv.value for kv in msg.status[0].values}
    intervened = values.get("safety_intervened")
    if intervened not in (None, "0", "1"):
        raise ValueError(f"safety_intervened must be 0 or 1, not {intervened!r}")
    solve_time, iterations = float(values["solve_time_s"]), int(values["iterations"])
    mode, rejected = str(values["mode"]), int(values["rejected_measurements"])
    # What no planner reports (a sender's garbage): 1e20 iterations overflowed the record's
    # integers, -5 stopped the metrics, 1e12 asked for 7 TiB.
    if not (math.isfinite(solve_time) and solve_time >= 0.0):
        raise ValueError(f"solve_time_s must be a finite time >= 0, not {values['solve_time_s']!r}")
    if not 0 <= iterations <= MAX_PLANNER_ITERATIONS:
        raise ValueError(f"iterations must be in 0..{MAX_PLANNER_ITERATIONS} (two passes of the planner's "
                         f"largest max_iterations), not {values['iterations']!r}")
    if mode not in DECISION_MODES:
        raise ValueError(f"mode must be one of {', '.join(DECISION_MODES)}, not {mode[:40]!r}")
    if rejected < 0:
        raise ValueError(f"rejected_measurements must be >= 0, not {rejected}")
    return (solve_time, iterations, mode, rejected, None if intervened is None else intervened == "1",
            convert.diagnostics_tracking(values))


def _estimate_arrays(msg):
    """(mean, covariance values, tentative) of an estimate message as recorded, or None for "no
    estimate at this stamp"; checked against the scenario's model once it is known."""
    if convert.is_no_estimate(msg):
        return None
    mean, effort = np.asarray(msg.position, dtype=float), np.asarray(msg.effort, dtype=float)
    # An estimate no UAV publishes (a sender's garbage): names with no values stopped analyze, a
    # mean at 1e308 m made the RMSE inf.
    if mean.size < 2:
        raise ValueError(f"an estimate needs at least a position, not {mean.size} values")
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(effort))):
        raise ValueError("a non-finite estimate")
    if np.any(np.abs(mean) > MAX_POSITION_M):
        raise ValueError(f"an estimate beyond {MAX_POSITION_M:g} m")
    return mean, effort, list(msg.velocity) == [1.0]


def _position_block(arrays, dim, index):
    """(position mean, position covariance 2x2) of recorded estimate arrays; the covariance NaN if
    the message does not hold a full dim x dim covariance."""
    mean, effort, _ = arrays
    position = mean[index] if len(mean) == dim else np.array([mean[0], mean[len(mean) // 2]])
    covariance = (effort.reshape(dim, dim)[np.ix_(index, index)] if len(mean) == dim and len(effort) == dim * dim
                  else np.full((2, 2), np.nan))
    return position, covariance


def _interpolated_states(by_stamp: dict, grid) -> dict:
    """A UAV's states at the grid times within its first and last state: linear between the two
    states around each (the heading along the shorter turn)."""
    import bisect

    stamps = sorted(by_stamp)
    out = {}
    for t in grid:
        if not stamps or t < stamps[0] or t > stamps[-1]:
            continue
        after = bisect.bisect_left(stamps, t)
        if stamps[after] == t:
            out[t] = by_stamp[t].copy()
            continue
        before, after = stamps[after - 1], stamps[after]
        start, end = by_stamp[before], by_stamp[after]
        fraction = (t - before) / (after - before)
        state = start + fraction * (end - start)
        state[2] = interpolate_heading(float(start[2]), float(end[2]), fraction)
        out[t] = state
    return out


def _since(by_stamp: dict, origin_ns: int) -> dict:
    """A table by stamp on the mission's time: stamps from ``origin_ns`` on, less ``origin_ns``."""
    return {stamp - origin_ns: value for stamp, value in by_stamp.items() if stamp >= origin_ns}


def _held(by_stamp: dict, grid, first=None) -> dict:
    """What was in force at each grid time (at or after ``first``): the newest message stamped at
    or before it (a command is flown, an estimate used, until the next)."""
    stamps = sorted(by_stamp)
    out, position = {}, -1
    for t in grid:
        while position + 1 < len(stamps) and stamps[position + 1] <= t:
            position += 1
        if position >= 0 and (first is None or t >= first):
            out[t] = by_stamp[stamps[position]]
    return out


def read_mission(path):
    """(scenario, MissionRecord) from a bag recorded by the orchestrator.

    The record is filled as :func:`uav_tracking.sim.engine.simulate` fills it: states, commands,
    the fused estimate and its position covariance (``estimate/fused``), the UAV's own confirmed
    track's position and covariance (``estimate/local``, tentative and "no estimate" messages
    left NaN), the separation layer's interventions per step and the tracker's counts of the last
    step (``diagnostics``: ``safety_intervened``, ``gated``, ``false_detections_used``,
    ``track_losses``, ``reacquisition_times``, ``late_refiltered``, ``late_dropped``). A bag
    without them (an older recording, a topic missing) has ``interventions`` None and no
    ``tracking`` entry for that UAV: the metrics report them as missing.

    A real-time bag (each UAV on its own timer, its stamps off the step grid) is read on the step
    grid: each UAV's state interpolated linearly between the two states around each step time,
    its command, estimates and diagnostics those in force then (the newest at or before it). A
    wall-time bag (its scenario holds ``mission_start``) is read on the mission's time: its stamps
    less that start, the messages stamped before it left out.

    A damaged bag: BagError naming the bag. A message that does not deserialize or convert (what a
    faulty or hostile sender published, recorded as it came; damage on disk fails the chunk's CRC
    first) is left out and counted in ``record.skipped_messages`` (topic -> [count, the first one's
    reason]), which analyze reports; a malformed /mission/scenario is a BagError. A UAV topic
    without any message is recorded in ``record.missing`` (the metrics report it as missing, never
    as zeros).
    """
    path = Path(path)
    scenario_text = None
    states, sequences, fused, truth, diagnostics, local = {}, {}, {}, {}, {}, {}
    skipped = {}
    for topic, msgtype, log_ns, raw in read_bag(path):
        uav_topic = _uav_topic(topic)
        if topic not in (topics.SCENARIO, topics.TARGET_TRUTH) and uav_topic is None:
            continue
        try:
            msg = deserialize(path, topic, msgtype, log_ns, raw)
        except BagError as error:          # recorded so (the chunk's CRC holds): a sender's garbage
            _skip(skipped, topic, str(error).removeprefix(f"{path}: "))
            continue
        try:
            if topic == topics.SCENARIO:
                scenario_text = str(msg.data)
            elif topic == topics.TARGET_TRUTH:
                stamp, position, _ = convert.odometry_to_truth(msg)
                truth[stamp] = position
            else:
                uav_id, name = uav_topic
                if name == "state":
                    stamp, state = convert.odometry_to_state(msg)
                    states.setdefault(uav_id, {})[stamp] = state
                elif name == "control_sequence":
                    stamp, sequence, *_ = convert.msg_to_sequence(msg)
                    sequences.setdefault(uav_id, {})[stamp] = sequence[0]
                elif name == "estimate/fused":
                    if msg.position is not None and len(msg.position):
                        fused.setdefault(uav_id, {})[convert.to_ns(msg.header.stamp)] = _estimate_arrays(msg)
                    else:
                        fused.setdefault(uav_id, {})             # "no estimate yet": still recorded
                elif name == "estimate/local":
                    arrays = _estimate_arrays(msg)
                    table = local.setdefault(uav_id, {})         # "no estimate" messages: still recorded
                    if arrays is not None and not arrays[2]:     # tentative: not the UAV's own track yet
                        table[convert.to_ns(msg.header.stamp)] = arrays
                elif name == "step_report":
                    diagnostics.setdefault(uav_id, {})[convert.to_ns(msg.header.stamp)] = _diagnostic_values(msg)
        except (convert.Malformed, ValueError, KeyError, IndexError, TypeError, AttributeError) as error:
            if topic == topics.SCENARIO:
                raise BagError(f"{path}: the {topics.SCENARIO} message at log time {seconds(log_ns):.3f} s is "
                               f"malformed ({_one_line(error)})") from None
            _skip(skipped, topic, f"the message on {topic} at log time {seconds(log_ns):.3f} s is malformed "
                                  f"({_one_line(error)})")
    if scenario_text is None:
        raise BagError(f"{path}: no {topics.SCENARIO} message: not recorded by the orchestrator, or lost with "
                       f"a damaged chunk (bag-repair drops those); analyze needs it, replay does not")
    try:
        parameters, mission_start = recorded_parameters(scenario_text, path)
        origin_ns = mission_start * 1_000_000_000          # wall time: the mission's t = 0
        scenario = scenario_from_parameters(parameters, f"{path}:{topics.SCENARIO}")
    except ConfigError as error:
        raise BagError(str(error)) from None
    except (yaml.YAMLError, ValueError, TypeError, KeyError, AttributeError) as error:
        raise BagError(f"{path}: the {topics.SCENARIO} message is not a scenario ({_one_line(error)})") from None
    if origin_ns:
        truth = _since(truth, origin_ns)
        for tables in (states, sequences, fused, local, diagnostics):
            for uav_id in tables:
                tables[uav_id] = _since(tables[uav_id], origin_ns)
    ids = [u.profile.uav_id for u in scenario.uavs]
    step_ns = step_stamp_ns(1, scenario.time_step)
    if any(stamp % step_ns for table in states.values() for stamp in table):
        # A real-time bag: every UAV on its own timer. The metrics are taken on the step grid.
        grid = sorted(stamp for stamp in truth if stamp % step_ns == 0 and stamp < scenario.n_steps * step_ns)
        for uav_id in list(states):
            states[uav_id] = _interpolated_states(states[uav_id], grid)
            for table in (sequences, fused, local, diagnostics):
                if uav_id in table:
                    table[uav_id] = _held(table[uav_id], grid, first=min(states[uav_id], default=None))
    missing = {}
    for uav_id in ids:
        names = [name for name, table in zip(UAV_TOPICS, (states, sequences, fused, diagnostics, local))
                 if uav_id not in table]
        if names:
            missing[uav_id] = names

    def flown(uav_id):
        """The stamps with this UAV's state and command (of the topics the bag holds)."""
        held = [set(table[uav_id]) for table in (states, sequences) if uav_id in table]
        return set.intersection(*held) if held else set()

    # The mission's steps: stamps with the truth and at least one UAV's state and command, and the
    # steps of the truth once every UAV is lost by the scenario's faults (a lost UAV's rows are NaN
    # from its loss on, as in the simulator, which goes on to the mission's end).
    link = LinkModel(scenario.faults, scenario.seed, scenario.time_step)

    def everyone_lost(stamp):
        return stamp % step_ns == 0 and stamp < scenario.n_steps * step_ns and not any(
            link.alive(i, stamp // step_ns) for i in ids)

    stamps = sorted(set(truth) & set().union(*(flown(i) for i in ids)) | {s for s in truth if everyone_lost(s)})
    if not stamps:
        absent = [topics.TARGET_TRUTH] if not truth else []
        absent += [topics.uav_topic(i, name) for i in ids for name in ("state", "control_sequence")
                   if name in missing.get(i, [])]
        raise BagError(f"{path}: no complete step (the truth and some UAV's state and command)"
                       + (f"; no messages on {', '.join(absent)}" if absent else ""))
    n, k = len(ids), len(stamps)
    record = MissionRecord(
        scenario.method, scenario.seed, ids, np.array([seconds(s) for s in stamps]),
        np.full((k, n, 5), np.nan), np.full((k, n, 2), np.nan), np.array([truth[s] for s in stamps]),
        np.full((k, n, 2), np.nan), np.full((k, n), np.nan), np.zeros((k, n), dtype=int),
        np.empty((k, n), dtype=object), missing=missing)
    # As the simulator fills them: the fused position covariance at every step with a fused
    # estimate, the UAV's own (confirmed) track's position and covariance, the layer's interventions.
    record.headings_transmitted = True
    record.allocate_estimator_arrays()
    model = scenario.agent.estimator.model
    dim, index = model.dim, list(model.position_index)
    for i, uav_id in enumerate(ids):
        steps = flown(uav_id)
        for row, stamp in enumerate(stamps):
            if stamp not in steps:
                record.modes[row, i] = "lost"
                continue
            if uav_id in states:
                record.states[row, i] = states[uav_id][stamp]
            if uav_id in sequences:
                record.commands[row, i] = sequences[uav_id][stamp]
            if stamp in fused.get(uav_id, {}):
                record.estimates[row, i], record.fused_covariances[row, i] = _position_block(
                    fused[uav_id][stamp], dim, index)
            if stamp in local.get(uav_id, {}):
                record.local_estimates[row, i], record.local_covariances[row, i] = _position_block(
                    local[uav_id][stamp], dim, index)
            values = diagnostics.get(uav_id, {}).get(stamp)
            if values is not None:
                record.solve_times[row, i], record.iterations[row, i], record.modes[row, i] = values[:3]
                record.interventions[row, i] = bool(values[4])
        last = diagnostics.get(uav_id, {})
        if last:
            record.rejected_measurements[uav_id] = last[max(last)][3]
            if last[max(last)][5] is not None:
                record.tracking[uav_id] = last[max(last)][5]
    if any(uav_id not in diagnostics or any(v[4] is None for v in diagnostics[uav_id].values()) for uav_id in ids):
        record.interventions = None              # not recorded for every UAV: missing, not "never"
    record.planned_duration = scenario.n_steps * scenario.time_step
    record.skipped_messages = skipped
    return scenario.with_overrides(duration=k * scenario.time_step), record


def recorded_parameters(scenario_text: str, path) -> tuple[dict, int]:
    """(the scenario parameters, mission_start in epoch s, 0 if none) of a bag's /mission/scenario
    text (the orchestrator adds mission_start on wall time); ConfigError if it is not a parameters file."""
    parameters = dict(parameters_section(load_yaml_text(scenario_text, f"{path}:{topics.SCENARIO}"), str(path)))
    start = parameters.pop(topics.MISSION_START, 0)
    # The orchestrator writes whole epoch seconds (an int); .inf stopped analyze, true shifted the
    # mission by a second.
    if isinstance(start, bool) or not isinstance(start, int) or not 0 <= start < 2 ** 63 // 1_000_000_000:
        raise ConfigError(f"{path}:{topics.SCENARIO}: {topics.MISSION_START}: expected whole seconds since "
                          f"the epoch (an integer >= 0), not {start!r}")
    return parameters, start


def _skip(skipped: dict, topic: str, reason: str) -> None:
    """Count a message the analysis leaves out: topic -> [count, the first one's reason]."""
    entry = skipped.setdefault(topic, [0, reason])
    entry[0] += 1


def missing_topics(record) -> list[str]:
    """The full names of the UAV topics a record read from a bag had no message on."""
    return [topics.uav_topic(uav_id, name) for uav_id, names in sorted(getattr(record, "missing", {}).items())
            for name in names]
