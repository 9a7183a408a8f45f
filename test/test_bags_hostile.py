"""Hostile bags (issue 11, items 4-7 and the times of 16): damaged bags give one line naming the
bag and what is wrong (exit 2, no traceback), replay refuses unknown topics and meaningless rates,
bag-repair leaves a healthy bag alone and is idempotent, a truncated bag keeps what was written
before the cut, the recorder closes its chunk by mission time, missing data is reported as
missing, and times are exact. The same for bags with zstd-compressed chunks (the default).
Integrity (the hostile probe's S8, S9): each chunk carries its CRC, a chunk failing it is refused
by analyze and replay and dropped by bag-repair, which also resumes after a damaged record."""
from __future__ import annotations

from collections import Counter
from fractions import Fraction
import json
import os
import shutil
import struct
import subprocess
import sys
import warnings
import zlib

from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
import yaml
import zstandard

from uav_tracking import cli
from uav_tracking.core.wire import seconds, step_stamp_ns
from uav_tracking.ros.bag import TYPESTORE, BagRecorder, read_mission
from uav_tracking.sim.engine import simulate
from uav_tracking.sim.metrics import compute_metrics
from uav_tracking.sim.scenario import load_scenario

from conftest import CONFIG, ROOT
from ros_helpers import run_lockstep_mission, short_scenario

DOMAIN = 67
MAGIC = b"\x89MCAP0\r\n"
BY_MISSION_TIME_ONLY = ("-p", "flush_interval:=3600.0")     # no wall-clock flush within a test's mission


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A 20 s lockstep mission, recorded once without compression (the tests that damage payloads
    find them in the file's bytes); each test copies it. Its chunks are a second of mission each:
    the orchestrator's wall-clock flush (every flush_interval s) is put out of reach, since one
    that fell inside the mission split a chunk and made the chunk counts a matter of the machine's
    speed (the every-chunk CRC test failed 1 run in 3-4, at 8af481c too)."""
    folder = tmp_path_factory.mktemp("hostile_bags")
    scenario_file = short_scenario(CONFIG / "paper_2uav.yaml", folder / "s.yaml", duration=20.0, seed=3)
    bag = folder / "recorded"
    run_lockstep_mission(scenario_file, bag, DOMAIN, orchestrator_args=("-p", "bag_compression:=none",
                                                                        *BY_MISSION_TIME_ONLY))
    return scenario_file, bag


@pytest.fixture(scope="module")
def recorded_zstd(tmp_path_factory):
    """The same mission recorded with the orchestrator's default compression (zstd chunks)."""
    folder = tmp_path_factory.mktemp("hostile_bags_zstd")
    scenario_file = short_scenario(CONFIG / "paper_2uav.yaml", folder / "s.yaml", duration=20.0, seed=3)
    bag = folder / "recorded"
    run_lockstep_mission(scenario_file, bag, DOMAIN + 5, orchestrator_args=BY_MISSION_TIME_ONLY)
    return scenario_file, bag


def chunks_of(bag):
    with open(mcap_of(bag), "rb") as handle:
        return [r for r in StreamReader(handle, emit_chunks=True).records if isinstance(r, Chunk)]


def copy_bag(recorded, tmp_path, name="bag"):
    target = tmp_path / name
    shutil.copytree(recorded[1], target)
    return target


def mcap_of(bag):
    (file,) = sorted(bag.glob("*.mcap"))
    return file


def message_records(path):
    """[(topic, log time, payload start, record end)] of every message, in file order, from the
    file's bytes (the recorder writes uncompressed chunks; channels from the mcap summary)."""
    data = path.read_bytes()
    with open(path, "rb") as handle:
        channels = {cid: c.topic for cid, c in make_reader(handle).get_summary().channels.items()}
    out = []

    def walk(start, end, inside):
        position = start
        while position + 9 <= end:
            opcode = data[position]
            (length,) = struct.unpack_from("<Q", data, position + 1)
            body = position + 9
            if opcode == 0x06 and not inside:
                (name_length,) = struct.unpack_from("<I", data, body + 28)
                assert name_length == 0, "the recorder writes uncompressed chunks"
                records = body + 32 + 8
                (records_length,) = struct.unpack_from("<Q", data, records - 8)
                walk(records, records + records_length, True)
            elif opcode == 0x05:
                (cid,) = struct.unpack_from("<H", data, body)
                (log_time,) = struct.unpack_from("<Q", data, body + 6)
                out.append((channels[cid], log_time, body + 22, body + length))
            position = body + length

    walk(len(MAGIC), len(data), False)
    return out


def run(args, capsys):
    """(exit status, stdout, stderr) of the CLI in this process."""
    code = cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code, err, bag, *fragments):
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, err
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith(f"uav-tracking: error: {bag}: "), lines[0]
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


# -- item 4: damaged bags ----------------------------------------------------------------------
def truncate(fraction):
    def damage(bag):
        file = mcap_of(bag)
        data = file.read_bytes()
        file.write_bytes(data[: int(len(data) * fraction)])
    return damage


def truncate_to(size):
    def damage(bag):
        file = mcap_of(bag)
        file.write_bytes(file.read_bytes()[:size])
    return damage


def set_metadata(text):
    return lambda bag: (bag / "metadata.yaml").write_bytes(text if isinstance(text, bytes) else text.encode())


def edit_metadata(old, new):
    def damage(bag):
        file = bag / "metadata.yaml"
        text = file.read_text()
        assert old in text
        file.write_text(text.replace(old, new, 1))
    return damage


def corrupt_state_payload(how):
    """Flip bytes inside the CDR payload of /uav1/state at t = 5 s, the chunk's CRC made to match."""
    def damage(bag):
        file = mcap_of(bag)
        data = bytearray(file.read_bytes())
        (_, _, start, end), = [r for r in message_records(file) if r[0] == "/uav1/state" and r[1] == 5 * 10 ** 9]
        if how == "string length":                       # frame_id's length: 2 GB
            data[start + 12: start + 16] = b"\xff\xff\xff\x7f"
        elif how == "encapsulation":
            data[start: start + 4] = b"\x07\x07\x07\x07"
        else:                                             # the yaw quaternion's w: no longer unit
            msg = TYPESTORE.deserialize_cdr(bytes(data[start:end]), "nav_msgs/msg/Odometry")
            w = struct.pack("<d", msg.pose.pose.orientation.w)
            at = bytes(data[start:end]).index(w)
            data[start + at: start + at + 8] = struct.pack("<d", 0.25)
        file.write_bytes(bytes(reseal_chunks(data)))       # as if recorded so: past the chunk's CRC
    return damage


def set_byte(offset, value):
    """The byte at ``offset`` of the MCAP file set to ``value``."""
    def damage(bag):
        file = mcap_of(bag)
        data = bytearray(file.read_bytes())
        data[offset] = value
        file.write_bytes(bytes(data))
    return damage


def pad_metadata(size):
    """metadata.yaml made ``size`` bytes longer by a comment: still valid YAML, and the same bag."""
    def damage(bag):
        file = bag / "metadata.yaml"
        file.write_text(file.read_text() + "#" + "x" * size + "\n")
    return damage


REPAIR = "run `uav-tracking bag-repair {bag}`"
DAMAGES = {
    "truncated at 10%": (truncate(0.10), ["truncated", REPAIR]),
    "truncated at 50%": (truncate(0.50), ["truncated", REPAIR]),
    "truncated at 99.9%": (truncate(0.999), ["truncated", REPAIR]),
    "truncated to 20 bytes": (truncate_to(20), ["truncated", REPAIR]),
    "zero-byte mcap": (lambda bag: mcap_of(bag).write_bytes(b""), ["empty (0 bytes)"]),
    "garbage mcap": (lambda bag: mcap_of(bag).write_bytes(os.urandom(4096)), ["not an MCAP file"]),
    "empty metadata": (set_metadata(""), ["metadata.yaml is empty", REPAIR]),
    "non-UTF-8 metadata": (set_metadata(b"\xff\xfe rosbag2 \x80"), ["not UTF-8", REPAIR]),
    "malformed metadata": (set_metadata("rosbag2_bagfile_information: [version: 9\n  files: }\n"),
                           ["not valid YAML", REPAIR]),
    "metadata a list": (set_metadata("- 1\n- 2\n"), ["no rosbag2_bagfile_information"]),
    "deeply nested metadata": (set_metadata("[" * 5000), ["not valid YAML (nested too deeply)", REPAIR]),
    "metadata over 1 MiB": (pad_metadata(1024 * 1024), ["larger than 1 MiB", "refused before parsing", REPAIR]),
    "negative message count": (edit_metadata("message_count: 40\n", "message_count: -5\n"),
                               ["message_count -5", "is negative", REPAIR]),
    "version 99": (edit_metadata("version: 9", "version: 99"), ["version 99 is not supported"]),
    "missing file": (lambda bag: mcap_of(bag).rename(bag / "elsewhere.bin"), ["which is missing"]),
    "header record length flipped": (set_byte(16, 0xFF), ["damaged bag", REPAIR]),   # its highest byte
    "more messages listed than held": (edit_metadata("message_count: 40\n", "message_count: 80\n"),
                                       ["lists 80 messages", "holds 40", REPAIR]),
}
# Recorded so (their chunk's CRC holds): what a faulty sender published. analyze leaves them out
# with a warning; replay refuses to put one that does not deserialize on the wire (a malformed one
# goes out as recorded: the nodes drop it).
GARBLED = {
    "corrupt string length": (corrupt_state_payload("string length"), ["/uav1/state", "5.000 s", "corrupt"]),
    "corrupt encapsulation": (corrupt_state_payload("encapsulation"), ["/uav1/state", "5.000 s", "corrupt"]),
    "malformed quaternion": (corrupt_state_payload("quaternion"), ["/uav1/state", "5.000 s", "malformed",
                                                                   "quaternion"]),
}


@pytest.mark.parametrize("command", ["analyze", "replay"])
@pytest.mark.parametrize("case", sorted(DAMAGES))
def test_a_damaged_bag_is_one_line_naming_it(recorded, tmp_path, capsys, case, command):
    check_damaged_bag(recorded, tmp_path, capsys, case, command)


def check_damaged_bag(recorded, tmp_path, capsys, case, command):
    """``command`` on a copy of ``recorded`` damaged by ``case``: one line naming the bag, and for
    a truncated bag the advice to repair it; no output written."""
    bag = copy_bag(recorded, tmp_path)
    damage, fragments = DAMAGES[case]
    damage(bag)
    extra = ["--wait", "0"] if command == "replay" else ["--json", tmp_path / "m.json"]
    code, _, err = run([command, bag, *extra], capsys)
    line = assert_one_line_error(code, err, bag, *[f.format(bag=bag) for f in fragments])
    if "truncated" in case:
        assert line.endswith(REPAIR.format(bag=bag)), line
    assert not (tmp_path / "m.json").exists()


@pytest.mark.parametrize("case", sorted(GARBLED))
def test_a_message_recorded_garbled_is_left_out_by_analyze_and_refused_by_replay(recorded, tmp_path, capsys, case):
    """A sender's garbage, recorded as it came, must not make the rest of the mission unreadable:
    analyze leaves that message out, says so and analyses the rest (it refused the whole bag)."""
    damage, fragments = GARBLED[case]
    bag = copy_bag(recorded, tmp_path)
    damage(bag)
    code, out, err = run(["analyze", bag], capsys)
    warnings = [line for line in err.splitlines() if line.startswith("uav-tracking: warning:")]
    assert code == 0 and "RMSE" in out, err
    assert len(warnings) == 1 and "1 message on /uav1/state left out of the analysis" in warnings[0], warnings
    assert str(bag) in warnings[0] and all(f in warnings[0] for f in fragments), warnings
    _, record = read_mission(bag)
    assert record.skipped_messages["/uav1/state"][0] == 1
    assert record.modes[list(record.times).index(5.0), 0] == "lost"     # that step of UAV 1 is not made up
    if "corrupt" in fragments:
        code, _, err = run(["replay", bag, "--wait", "0"], capsys)
        assert_one_line_error(code, err, bag, *fragments)


def test_a_truncated_bag_through_the_real_command_line(recorded, tmp_path):
    bag = copy_bag(recorded, tmp_path)
    truncate(0.5)(bag)
    for command in ("analyze", "replay"):
        done = subprocess.run([sys.executable, "-m", "uav_tracking.cli", command, str(bag)], cwd=ROOT,
                              capture_output=True, text=True, timeout=60,
                              env=dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN + 1)))
        line = assert_one_line_error(done.returncode, done.stderr, bag, "truncated")
        assert line.endswith(REPAIR.format(bag=bag))


def test_analyze_of_a_bag_cut_short_says_the_mission_ended_early(recorded, tmp_path, capsys):
    """A repaired bag holds the first part of the mission: the metrics are of that part, and analyze
    says so (it reported the shorter duration without a word)."""
    bag = copy_bag(recorded, tmp_path)
    truncate(0.3)(bag)
    assert run(["bag-repair", bag], capsys)[0] == 0
    code, _, err = run(["analyze", bag], capsys)
    assert code == 0 and "it stopped early" in err, err
    code, _, err = run(["analyze", recorded[1]], capsys)
    assert code == 0 and "stopped early" not in err, err


# -- item 5: replay's topics and rates ---------------------------------------------------------
def test_replay_of_a_topic_the_bag_lacks_is_refused_with_the_bags_topics(recorded, tmp_path):
    bag = copy_bag(recorded, tmp_path)
    done = subprocess.run([sys.executable, "-m", "uav_tracking.cli", "replay", str(bag), "--topics", "/uav1/sate",
                           "--wait", "0", "--rate", "100"], cwd=ROOT, capture_output=True, text=True, timeout=60,
                          env=dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN + 2)))
    line = assert_one_line_error(done.returncode, done.stderr, bag, "/uav1/sate", "/uav1/state", "/target/truth")
    assert "replayed" not in done.stdout, line


@pytest.mark.parametrize("argument", [["--rate", "nan"], ["--rate", "0"], ["--rate", "-2"], ["--rate", "inf"],
                                      ["--rate", "fast"], ["--wait", "-1"], ["--wait", "nan"], ["--wait", "inf"]])
def test_replay_refuses_meaningless_rates_and_waits_at_parsing(capsys, argument):
    with pytest.raises(SystemExit) as stop:
        cli.build_parser().parse_args(["replay", "some_bag", *argument])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert argument[0] in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err


def test_replay_node_refuses_a_nan_rate():
    from uav_tracking.ros.replay import ReplayNode

    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=DOMAIN + 3)
    try:
        for rate in (float("nan"), float("inf"), 0.0):
            with pytest.raises(ValueError, match="rate"):
                ReplayNode("unused", rate=rate, messages=[(0, "/t", "std_msgs/msg/String", b"")], context=context)
    finally:
        rclpy.shutdown(context=context)


# -- item 6: bag-repair ------------------------------------------------------------------------
def snapshot(folder):
    """Every file under ``folder``: its bytes and modification time."""
    return {p.relative_to(folder): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_bag_repair_leaves_a_healthy_bag_untouched(recorded, tmp_path, capsys):
    bag = copy_bag(recorded, tmp_path)
    before = snapshot(tmp_path)
    code, out, err = run(["bag-repair", bag], capsys)
    assert code == 0, err
    assert "nothing to repair" in out
    assert snapshot(tmp_path) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag"]


def test_bag_repair_is_idempotent_and_never_overwrites_a_damaged_folder(recorded, tmp_path, capsys):
    bag = copy_bag(recorded, tmp_path)
    truncate(0.6)(bag)
    (bag / "metadata.yaml").unlink()                      # as a killed recorder leaves it
    (tmp_path / "bag.repairing").mkdir()                  # a leftover of an interrupted repair
    code, out, err = run(["bag-repair", bag], capsys)
    assert code == 0, err
    assert "repaired" in out and (tmp_path / "bag.damaged").is_dir()
    first = snapshot(bag)
    for _ in range(2):                                    # the second and third runs
        code, out, err = run(["bag-repair", bag], capsys)
        assert code == 0, err
        assert "nothing to repair" in out
    assert snapshot(bag) == first
    # Damaged again: the first .damaged folder is kept as it is, the new one takes a free name.
    kept = snapshot(tmp_path / "bag.damaged")
    truncate(0.5)(bag)
    code, out, err = run(["bag-repair", bag], capsys)
    assert code == 0, err
    assert (tmp_path / "bag.damaged.1").is_dir() and str(tmp_path / "bag.damaged.1") in out
    assert snapshot(tmp_path / "bag.damaged") == kept
    assert (tmp_path / "bag.repairing").is_dir() and not any((tmp_path / "bag.repairing").iterdir())
    assert not [p for p in tmp_path.iterdir() if p.name.startswith("bag.repairing.")]
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        assert reader.message_count > 100


@pytest.mark.parametrize("what, reason", [("no mcap", "no MCAP file"), ("a file", "not a bag folder"),
                                          ("nothing", "no such bag folder")])
def test_bag_repair_of_something_that_is_not_a_bag(tmp_path, capsys, what, reason):
    target = tmp_path / "thing"
    if what == "no mcap":
        target.mkdir()
        (target / "notes.txt").write_text("hello")
    elif what == "a file":
        target.write_text("hello")
    code, _, err = run(["bag-repair", target], capsys)
    assert_one_line_error(code, err, target, reason)
    assert sorted(p.name for p in tmp_path.iterdir()) == ([] if what == "nothing" else ["thing"])


def repaired_cuts(recorded, size, tmp_path, capsys):
    """(offset, bag) for copies of the bag cut at the middle of each tenth of its MCAP file, without
    metadata.yaml, each repaired by bag-repair (exit 0; a cut inside the first records may leave
    nothing to keep: then one line and exit 2, and that copy is not yielded)."""
    for tenth in range(10):
        offset = int(size * (tenth + 0.5) / 10)
        bag = copy_bag(recorded, tmp_path, f"cut{tenth}")
        file = mcap_of(bag)
        file.write_bytes(file.read_bytes()[:offset])
        (bag / "metadata.yaml").unlink()
        code, _, err = run(["bag-repair", bag], capsys)
        if tenth == 0 and code == 2:
            assert_one_line_error(code, err, bag)
            continue
        assert code == 0, err
        yield offset, bag


def test_a_bag_truncated_anywhere_keeps_the_messages_written_before_the_cut(recorded, tmp_path, capsys):
    original = mcap_of(recorded[1])
    records = message_records(original)
    size = original.stat().st_size
    assert len(records) > 500
    for offset, bag in repaired_cuts(recorded, size, tmp_path, capsys):
        before = [(topic, log) for topic, log, _, end in records if end <= offset]
        with AnyReader([bag], default_typestore=TYPESTORE) as reader:
            kept = [(c.topic, t) for c, t, _ in reader.messages()]
        assert len(kept) >= 0.9 * len(before), (offset, len(kept), len(before))
        assert Counter(kept) <= Counter(before), offset          # nothing made up


def test_the_recorder_closes_its_chunk_every_second_of_mission_time(tmp_path):
    """Without any flush by wall time, what was written up to the last second is on disk."""
    recorder = BagRecorder(tmp_path / "bag", {"/clock": "rosgraph_msgs/msg/Clock"})
    from rosbags.typesys.stores.ros2_jazzy import builtin_interfaces__msg__Time as Time
    from rosbags.typesys.stores.ros2_jazzy import rosgraph_msgs__msg__Clock as Clock

    for k in range(21):                                   # 0 .. 10 s every 0.5 s, as lockstep writes
        stamp = k * 500_000_000
        clock = Clock(clock=Time(sec=stamp // 10 ** 9, nanosec=stamp % 10 ** 9))
        recorder.write("/clock", stamp, TYPESTORE.serialize_cdr(clock, Clock.__msgtype__))
    data = (tmp_path / "bag" / "bag.mcap").read_bytes()     # the recorder is still open
    on_disk = []
    (tmp_path / "copy.mcap").write_bytes(data)
    with open(tmp_path / "copy.mcap", "rb") as handle:
        try:
            for record in StreamReader(handle, emit_chunks=False).records:
                if isinstance(record, Message):
                    on_disk.append(record.log_time)
        except Exception:                                 # noqa: BLE001 - the unfinished end
            pass
    recorder.close()
    assert on_disk == [k * 500_000_000 for k in range(20)]


@pytest.mark.parametrize("fixture, compression", [("recorded", ""), ("recorded_zstd", "zstd")])
def test_a_lockstep_bag_has_no_chunk_longer_than_a_second_of_mission(request, fixture, compression):
    chunks = chunks_of(request.getfixturevalue(fixture)[1])
    assert len(chunks) >= 19
    assert all(c.message_end_time - c.message_start_time < 10 ** 9 for c in chunks)
    assert {c.compression for c in chunks} == {compression}


# -- zstd-compressed chunks (the default): every reader, and bag-repair ---------------------------
def test_the_default_zstd_bag_is_smaller_and_reads_back_the_same_mission(recorded, recorded_zstd, tmp_path, capsys):
    plain, packed = mcap_of(recorded[1]).stat().st_size, mcap_of(recorded_zstd[1]).stat().st_size
    assert packed < plain / 3, (packed, plain)
    _, a = read_mission(recorded[1])
    _, b = read_mission(recorded_zstd[1])
    for name in ("times", "states", "commands", "target", "estimates", "fused_covariances"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    outputs = {}
    for label, bag in (("none", recorded[1]), ("zstd", recorded_zstd[1])):
        code, out, err = run(["analyze", bag, "--json", tmp_path / f"{label}.json"], capsys)
        assert code == 0, err
        metrics = json.loads((tmp_path / f"{label}.json").read_text())
        metrics.pop("solve_time_ms")                       # wall-clock planner times differ run to run
        outputs[label] = metrics
    assert outputs["none"] == outputs["zstd"]


ZSTD_DAMAGES = sorted(DAMAGES)


@pytest.mark.parametrize("command", ["analyze", "replay"])
@pytest.mark.parametrize("case", ZSTD_DAMAGES)
def test_a_damaged_zstd_bag_is_one_line_naming_it(recorded_zstd, tmp_path, capsys, case, command):
    check_damaged_bag(recorded_zstd, tmp_path, capsys, case, command)


def test_bag_repair_of_a_truncated_zstd_bag_keeps_its_compression_and_qos(recorded_zstd, tmp_path, capsys):
    bag = copy_bag(recorded_zstd, tmp_path)
    truncate(0.6)(bag)
    (bag / "metadata.yaml").unlink()                      # as a killed recorder leaves it
    code, out, err = run(["bag-repair", bag], capsys)
    assert code == 0, err
    assert "repaired" in out and (tmp_path / "bag.damaged").is_dir()
    first = snapshot(bag)
    code, out, err = run(["bag-repair", bag], capsys)
    assert code == 0 and "nothing to repair" in out, err
    assert snapshot(bag) == first
    assert {c.compression for c in chunks_of(bag)} == {"zstd"}
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["ros_distro"] == "jazzy"
    qos = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
           for t in info["topics_with_message_count"]}
    assert qos["/mission/scenario"][0]["durability"] == "transient_local"
    assert qos["/uav1/state"][0]["durability"] == "volatile" and qos["/uav1/state"][0]["depth"] == 200
    code, out, err = run(["analyze", bag, "--json", tmp_path / "m.json"], capsys)
    assert code == 0, err
    assert 5.0 < json.loads((tmp_path / "m.json").read_text())["duration_s"] < 20.0


def chunk_offsets(path):
    """[(record start, record end)] of the Chunk records of an MCAP file, in file order."""
    data = path.read_bytes()
    out, position = [], len(MAGIC)
    while position + 9 <= len(data):
        opcode = data[position]
        (length,) = struct.unpack_from("<Q", data, position + 1)
        if opcode == 0x06:
            out.append((position, position + 9 + length))
        position += 9 + length
    return out


def zstd_message_chunks(path):
    """[(chunk record end, [(topic, log time)])] of an MCAP file with compressed chunks, in file order."""
    from mcap.records import Channel

    with open(path, "rb") as handle:
        stream = StreamReader(handle, emit_chunks=True)
        records = list(stream.records)
    channels = {r.id: r.topic for r in records if isinstance(r, Channel)}
    out = [end for _, end in chunk_offsets(path)]
    chunks = [r for r in records if isinstance(r, Chunk)]
    assert len(chunks) == len(out)
    result = []
    for end, chunk in zip(out, chunks):
        assert chunk.compression == "zstd"
        raw = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        messages, at = [], 0
        while at + 9 <= len(raw):
            (length,) = struct.unpack_from("<Q", raw, at + 1)
            if raw[at] == 0x05:
                (cid,) = struct.unpack_from("<H", raw, at + 9)
                (log_time,) = struct.unpack_from("<Q", raw, at + 9 + 6)
                messages.append((channels[cid], log_time))
            at += 9 + length
        result.append((end, messages))
    return result


def test_a_zstd_bag_truncated_anywhere_keeps_the_chunks_written_before_the_cut(recorded_zstd, tmp_path, capsys):
    original = mcap_of(recorded_zstd[1])
    chunks = zstd_message_chunks(original)
    size = original.stat().st_size
    assert len(chunks) >= 19
    for offset, bag in repaired_cuts(recorded_zstd, size, tmp_path, capsys):
        before = Counter(m for end, messages in chunks if end <= offset for m in messages)
        started = Counter(m for i, (_, messages) in enumerate(chunks) if i == 0 or chunks[i - 1][0] < offset
                          for m in messages)
        with AnyReader([bag], default_typestore=TYPESTORE) as reader:
            kept = Counter((c.topic, t) for c, t, _ in reader.messages())
        assert before <= kept <= started, offset          # every complete chunk, nothing made up
        assert sum(before.values()) > 0


def test_bag_repair_salvages_the_part_of_a_large_zstd_chunk_before_the_cut(tmp_path, capsys):
    """A zstd chunk the end of the file cuts (rosbags closes chunks at 1 MiB, rosbag2's zstd_small
    preset at 4 MiB) still gives the messages of its zstd blocks before the cut."""
    from rosbags.typesys.stores.ros2_jazzy import std_msgs__msg__String as String

    bag = tmp_path / "big"
    recorder = BagRecorder(bag, {"/text": "std_msgs/msg/String"}, flush_every_ns=10 ** 18, compression="zstd")
    for k in range(2500):                                 # ~2.6 MiB: two chunks of 1 MiB and the rest
        text = f"{k:06d}" + os.urandom(500).hex()
        recorder.write("/text", k, TYPESTORE.serialize_cdr(String(data=text), String.__msgtype__))
    recorder.close()
    (first_end, first), (second_end, second), *_ = zstd_message_chunks(mcap_of(bag))
    cut = (first_end + second_end) // 2 + 1000             # inside the second chunk's compressed data
    file = mcap_of(bag)
    file.write_bytes(file.read_bytes()[:cut])
    (bag / "metadata.yaml").unlink()
    code, out, err = run(["bag-repair", bag], capsys)
    assert code == 0, err
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        kept = [t for _, t, _ in reader.messages()]
    assert kept[: len(first)] == [t for _, t in first]
    assert len(first) < len(kept) < len(first) + len(second), (len(first), len(kept), len(second))
    assert kept == list(range(len(kept)))                  # in order, nothing made up


def break_zstd_chunk(number):
    """The chunk ``number`` of a bag with zstd chunks made undecompressable: its zstd frame's magic
    number overwritten (so that it fails before its CRC is checked)."""
    def damage(bag):
        file = mcap_of(bag)
        data = bytearray(file.read_bytes())
        start, _ = chunk_offsets(file)[number]
        frame = start + 9 + 28 + 4 + len("zstd") + 8                  # past the chunk's header
        assert data[frame: frame + 4] == b"\x28\xb5\x2f\xfd"
        data[frame: frame + 4] = b"\0\0\0\0"
        file.write_bytes(bytes(data))
    return damage


@pytest.mark.parametrize("command", ["analyze", "replay"])
def test_a_zstd_chunk_that_does_not_decompress_is_one_line_naming_it_and_where(recorded_zstd, tmp_path, capsys,
                                                                                command):
    bag = copy_bag(recorded_zstd, tmp_path)
    break_zstd_chunk(3)(bag)
    start, _ = chunk_offsets(mcap_of(bag))[3]
    extra = ["--wait", "0"] if command == "replay" else ["--json", tmp_path / "m.json"]
    code, _, err = run([command, bag, *extra], capsys)
    line = assert_one_line_error(code, err, bag, f"{mcap_of(bag).name}: the chunk at byte {start} does not "
                                 "decompress", "Zstandard", REPAIR.format(bag=bag))
    assert line.endswith("(it drops that chunk and keeps the others)"), line
    assert not (tmp_path / "m.json").exists()


@pytest.mark.parametrize("broken", [0, 3])
def test_bag_repair_skips_a_chunk_that_does_not_decompress_and_keeps_every_other(recorded_zstd, tmp_path, capsys,
                                                                                 broken):
    """Chunk 0 also holds the schemas and channels: they are found again in the file's summary."""
    bag = copy_bag(recorded_zstd, tmp_path)
    chunks = zstd_message_chunks(mcap_of(bag))
    break_zstd_chunk(broken)(bag)
    code, out, err = run(["bag-repair", bag], capsys)
    assert code == 0, err
    assert "repaired" in out and (tmp_path / "bag.damaged").is_dir()
    expected = Counter(m for number, (_, messages) in enumerate(chunks) if number != broken for m in messages)
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        kept = Counter((c.topic, t) for c, t, _ in reader.messages())
    assert kept == expected
    assert sum(expected.values()) > 0.9 * sum(len(messages) for _, messages in chunks)


def other_mission_mcap(tmp_path):
    """An MCAP file whose /mission/scenario differs from the recorded one's."""
    from rosbags.typesys.stores.ros2_jazzy import std_msgs__msg__String as String

    recorder = BagRecorder(tmp_path / "other", {"/mission/scenario": "std_msgs/msg/String"})
    recorder.write("/mission/scenario", 0, TYPESTORE.serialize_cdr(String(data="name: other"), String.__msgtype__))
    recorder.close()
    return mcap_of(tmp_path / "other")


@pytest.mark.parametrize("second", ["a copy of the same file", "another recording", "another mission"])
def test_bag_repair_refuses_a_folder_of_two_mcap_files(recorded, recorded_zstd, tmp_path, capsys, second):
    """Merging them would make one bag of two missions' messages (or each message twice); the line
    says which is a copy, that they hold different missions (the hostile probe's
    bag_two_missions_nometa), or that they overlap (the same scenario recorded twice)."""
    bag = copy_bag(recorded, tmp_path)
    (bag / "metadata.yaml").unlink()
    source = {"a copy of the same file": mcap_of(recorded[1]), "another recording": mcap_of(recorded_zstd[1]),
              "another mission": other_mission_mcap(tmp_path)}[second]
    shutil.copy(source, bag / "second.mcap")
    before = snapshot(tmp_path)
    code, _, err = run(["bag-repair", bag], capsys)
    how = {"a copy of the same file": "second.mcap is a copy of recorded.mcap",
           "another recording": "recorded.mcap and second.mcap are two recordings of the same log times",
           "another mission": "recorded.mcap and second.mcap hold different missions (their /mission/scenario "
                              "messages differ)"}[second]
    assert_one_line_error(code, err, bag, "holds 2 MCAP files", how, "move the others")
    assert snapshot(tmp_path) == before


# -- item 7: missing data is missing, not zero -------------------------------------------------
def without_topics(recorded, tmp_path, dropped):
    """A copy of the recorded bag without some topics (rewritten with rosbags)."""
    target = tmp_path / "partial"
    writer = Writer(target, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    with AnyReader([recorded[1]], default_typestore=TYPESTORE) as reader:
        connections = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=TYPESTORE)
                       for c in reader.connections if c.topic not in dropped}
        for c, t, raw in reader.messages():
            if c.id in connections:
                writer.write(connections[c.id], t, raw)
    writer.close()
    return target


def analyze_json(bag, tmp_path, capsys):
    code, out, err = run(["analyze", bag, "--json", tmp_path / "m.json"], capsys)
    assert code == 0, err
    assert "Traceback" not in err
    return json.loads((tmp_path / "m.json").read_text()), out, err


def test_a_uav_without_state_is_reported_missing_not_never_arrived(recorded, tmp_path, capsys):
    bag = without_topics(recorded, tmp_path, {"/uav1/state"})
    metrics, out, err = analyze_json(bag, tmp_path, capsys)
    assert "warning" in err and "/uav1/state" in err
    uav1, uav2 = metrics["uavs"]
    assert uav1["missing_topics"] == ["/uav1/state"] and uav2["missing_topics"] == []
    assert uav1["arrival_time_s"] is None and uav1["mean_distance_error_m"] is None
    assert uav1["speed_consumption"] > 0.0                 # its commands are there
    assert metrics["crlb_mean_m2"] is None and metrics["min_separation_m"] is None
    table_row = [line for line in out.splitlines() if line.split()[:1] == ["1"]][0]
    assert table_row.split()[1:3] == ["n/a", "n/a"], table_row
    assert "never" in [line for line in out.splitlines() if line.split()[:1] == ["2"]][0]


def test_a_uav_without_control_sequence_has_no_consumption(recorded, tmp_path, capsys):
    bag = without_topics(recorded, tmp_path, {"/uav2/control_sequence"})
    metrics, out, err = analyze_json(bag, tmp_path, capsys)
    assert "/uav2/control_sequence" in err
    uav1, uav2 = metrics["uavs"]
    assert uav2["speed_consumption"] is None and uav2["turn_consumption"] is None
    assert uav1["speed_consumption"] > 0.0
    table_row = [line for line in out.splitlines() if line.split()[:1] == ["2"]][0]
    assert table_row.split()[3:5] == ["n/a", "n/a"], table_row
    assert metrics["crlb_mean_m2"] is not None             # its states are there


def test_a_bag_without_diagnostics_has_no_planner_times(recorded, tmp_path, capsys):
    bag = without_topics(recorded, tmp_path, {"/uav1/step_report", "/uav2/step_report"})
    metrics, out, err = analyze_json(bag, tmp_path, capsys)
    assert "/uav1/step_report" in err and "/uav2/step_report" in err
    assert metrics["solve_time_ms"] == {"mean": None, "p99": None, "max": None}
    assert metrics["iterations"]["mean"] is None and metrics["rejected_measurements"] is None
    assert "0.000 ms" not in out and "planner: n/a" in out


def short_record(tmp_path):
    scenario = load_scenario(short_scenario(CONFIG / "paper_2uav.yaml", tmp_path / "s.yaml", duration=3.0))
    return scenario, simulate(scenario)


def test_metrics_of_a_record_with_no_step_or_every_uav_lost(tmp_path):
    scenario, record = short_record(tmp_path)
    empty = type(record)(record.method, record.seed, record.uav_ids, record.times[:0], record.states[:0],
                         record.commands[:0], record.target[:0], record.estimates[:0], record.solve_times[:0],
                         record.iterations[:0], record.modes[:0], dict(record.rejected_measurements))
    lost = type(record)(record.method, record.seed, record.uav_ids, record.times,
                        np.full_like(record.states, np.nan), np.full_like(record.commands, np.nan), record.target,
                        np.full_like(record.estimates, np.nan), np.zeros_like(record.solve_times),
                        np.zeros_like(record.iterations), np.full(record.modes.shape, "lost", dtype=object),
                        {i: 0 for i in record.uav_ids})
    for case in (empty, lost):
        with warnings.catch_warnings():
            warnings.simplefilter("error")                 # no numpy warning either
            metrics = compute_metrics(case, scenario)
            table = cli.format_metrics(metrics)
        for uav in metrics["uavs"]:
            assert uav["arrival_time_s"] is None and uav["speed_consumption"] is None
            assert uav["turn_consumption"] is None
        for key in ("crlb_mean_m2", "rmse_mean_m", "min_separation_m", "geometry_residual"):
            assert metrics[key] is None, key
        assert metrics["solve_time_ms"]["mean"] is None and metrics["iterations"]["mean"] is None
        json.dumps(metrics, allow_nan=False)
        assert "nan" not in table and "0.000 ms" not in table
    assert compute_metrics(empty, scenario)["duration_s"] == 0.0


# -- item 16 (part): exact times ---------------------------------------------------------------
def test_integer_nanoseconds_become_exact_seconds():
    assert seconds(123 * 10 ** 9) == 123.0
    assert seconds(np.int64(1_500_000_000)) == 1.5
    for time_step in (0.5, 0.1, 0.05, 0.25):
        for k in range(0, 20001, 7):
            assert seconds(step_stamp_ns(k, time_step)) == float(Fraction(step_stamp_ns(k, time_step), 10 ** 9))
    assert all(seconds(step_stamp_ns(k, 0.5)) == k * 0.5 for k in range(20001))


def test_bag_times_equal_the_simulators_and_the_json_is_exact(recorded, tmp_path, capsys):
    scenario_file, bag = recorded
    _, from_bag = read_mission(bag)
    simulated = simulate(load_scenario(scenario_file))
    np.testing.assert_array_equal(from_bag.times, simulated.times)
    assert from_bag.times.tolist() == [k * 0.5 for k in range(40)]
    code, _, err = run(["analyze", bag, "--json", tmp_path / "m.json", "--trace", tmp_path / "t.csv"], capsys)
    assert code == 0, err
    assert json.loads((tmp_path / "m.json").read_text())["duration_s"] == 20.0
    times = {line.split(",")[0] for line in (tmp_path / "t.csv").read_text().splitlines()[1:]}
    assert "19.5" in times and not any("0000000" in t for t in times)


# -- integrity: chunk CRCs, resynchronisation, honest counts ----------------------------------------
def chunk_records(data):
    """[(record start, compression, CRC offset, records start, records end)] of the Chunk records of
    MCAP bytes, in file order."""
    out = []
    for start, _ in chunk_offsets_of(data):
        body = start + 9
        (name_length,) = struct.unpack_from("<I", data, body + 28)
        compression = bytes(data[body + 32: body + 32 + name_length]).decode()
        records = body + 32 + name_length + 8
        (records_length,) = struct.unpack_from("<Q", data, records - 8)
        out.append((start, compression, body + 24, records, records + records_length))
    return out


def chunk_offsets_of(data):
    out, position = [], len(MAGIC)
    while position + 9 <= len(data):
        (length,) = struct.unpack_from("<Q", data, position + 1)
        if data[position] == 0x06:
            out.append((position, position + 9 + length))
        position += 9 + length
    return out


def reseal_chunks(data: bytearray) -> bytearray:
    """Each uncompressed chunk's CRC recomputed: the bytes as if they had been recorded so (a
    message written corrupt, which only its deserialization can catch)."""
    for _, compression, crc_at, records, end in chunk_records(data):
        assert compression == "", "reseal_chunks handles uncompressed chunks"
        data[crc_at: crc_at + 4] = struct.pack("<I", zlib.crc32(bytes(data[records:end])))
    return data


def messages_of(bag):
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        return Counter((c.topic, t, bytes(raw)) for c, t, raw in reader.messages())


def chunk_messages(bag, number):
    """Counter of (topic, log time) of the messages in chunk ``number`` of an uncompressed bag."""
    records = message_records(mcap_of(bag))
    start, _, _, first, end = chunk_records(mcap_of(bag).read_bytes())[number]
    return Counter((topic, log) for topic, log, at, stop in records if first <= at < end)


def flip_truth_x(bag, log_time_ns):
    """One byte of the x position of the /target/truth message at ``log_time_ns`` changed (the
    payload only: its chunk's CRC no longer matches). Returns the chunk's record start."""
    file = mcap_of(bag)
    data = bytearray(file.read_bytes())
    (_, _, start, end), = [r for r in message_records(file) if r[0] == "/target/truth" and r[1] == log_time_ns]
    msg = TYPESTORE.deserialize_cdr(bytes(data[start:end]), "nav_msgs/msg/Odometry")
    at = start + bytes(data[start:end]).index(struct.pack("<d", msg.pose.pose.position.x))
    data[at + 6] ^= 0x40                                   # an exponent bit: hundreds of metres off
    file.write_bytes(bytes(data))
    return next(c[0] for c in chunk_records(data) if c[3] <= at < c[4])


@pytest.mark.parametrize("fixture", ["recorded", "recorded_zstd"])
def test_the_recorder_writes_each_chunks_crc(request, fixture):
    """uncompressed_crc: the CRC-32 of the chunk's uncompressed records (the MCAP spec's Chunk)."""
    chunks = chunks_of(request.getfixturevalue(fixture)[1])
    assert len(chunks) >= 19
    for chunk in chunks:
        raw = (zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
               if chunk.compression else chunk.data)
        assert chunk.uncompressed_crc == zlib.crc32(raw) != 0


def test_the_mcap_librarys_validating_reader_reads_the_recorded_bags(recorded, recorded_zstd):
    for bag in (recorded[1], recorded_zstd[1]):
        with open(mcap_of(bag), "rb") as handle:
            assert sum(1 for _ in make_reader(handle, validate_crcs=True).iter_messages()) > 500


@pytest.mark.parametrize("command", ["analyze", "replay"])
def test_a_chunk_failing_its_crc_is_refused_naming_it(recorded, tmp_path, capsys, command):
    """The hostile probe's S8: x of /target/truth changed in the file, RMSE 17.85 -> 1013 m, exit 0."""
    bag = copy_bag(recorded, tmp_path)
    start = flip_truth_x(bag, 7 * 10 ** 9)
    extra = ["--wait", "0"] if command == "replay" else ["--json", tmp_path / "m.json"]
    code, out, err = run([command, bag, *extra], capsys)
    line = assert_one_line_error(code, err, bag, f"{mcap_of(bag).name}: the chunk at byte {start} fails its CRC",
                                 REPAIR.format(bag=bag))
    assert line.endswith("(it drops that chunk and keeps the others)"), line
    assert not (tmp_path / "m.json").exists() and "RMSE" not in out


def test_bag_repair_drops_the_chunk_failing_its_crc_and_keeps_the_others(recorded, tmp_path, capsys):
    from uav_tracking.ros.bag import repair_bag

    bag = copy_bag(recorded, tmp_path)
    expected = Counter((topic, t) for topic, t, _ in messages_of(recorded[1]).elements())
    lost = chunk_messages(bag, 7)
    flip_truth_x(bag, 7 * 10 ** 9)
    result = repair_bag(bag)
    assert result.damaged is not None and result.bad_chunks == 1
    assert result.recovered == sum((expected - lost).values())
    assert Counter((topic, t) for topic, t, _ in messages_of(bag).elements()) == expected - lost
    code, _, err = run(["analyze", bag], capsys)
    assert code == 0, err
    # a hole, not an early end (it said "it stopped early")
    assert "steps are missing from the recording (inside it" in err and "stopped early" not in err, err


def test_system_warns_of_a_hole_in_its_recording_as_analyze_does(recorded, tmp_path, capsys, monkeypatch):
    """A mission whose target_sim stalled has steps without the truth: ``system`` printed its metrics
    with no word of it (only ``analyze`` of the same bag warned)."""
    from uav_tracking.ros import system
    from uav_tracking.ros.bag import repair_bag

    bag = copy_bag(recorded, tmp_path)
    flip_truth_x(bag, 7 * 10 ** 9)
    repair_bag(bag)                       # a bag with a hole of whole steps inside it
    monkeypatch.setattr(system, "run_system", lambda *args, **kwargs: bag)
    code, out, err = run(["system", "--config", recorded[0]], capsys)
    assert code == 0 and f"bag: {bag}" in out, err
    assert "steps are missing from the recording (inside it: steps without the target's truth" in err, err
    _, _, analyzed = run(["analyze", bag], capsys)
    assert [line for line in err.splitlines() if "warning" in line] == \
        [line for line in analyzed.splitlines() if "warning" in line]


@pytest.mark.parametrize("header_damage, payload_changed", [("opcode", True), ("length shorter", False)])
def test_bag_repair_keeps_only_what_was_recorded_when_a_chunk_header_is_damaged(recorded, tmp_path, header_damage,
                                                                                payload_changed):
    """A chunk whose header is damaged and whose payload changed: the resync landed on its own
    Message records, kept with no CRC check (reviewer: truth x 38 km off, and with a shortened
    length 36 duplicates). Whatever bag-repair keeps is a subset of what was recorded."""
    from uav_tracking.ros.bag import repair_bag

    bag = copy_bag(recorded, tmp_path)
    original = messages_of(recorded[1])
    if payload_changed:
        chunk = flip_truth_x(bag, 7 * 10 ** 9)
    else:
        chunk = chunk_records(mcap_of(bag).read_bytes())[7][0]
    file = mcap_of(bag)
    data = bytearray(file.read_bytes())
    if header_damage == "opcode":
        data[chunk] = 0x00
    else:
        (length,) = struct.unpack_from("<Q", data, chunk + 1)
        struct.pack_into("<Q", data, chunk + 1, length // 2)
    file.write_bytes(bytes(data))
    (bag / "metadata.yaml").unlink()                      # counts from the file only
    result = repair_bag(bag)
    repaired = messages_of(bag)
    assert not repaired - original, sorted(repaired - original)[:3]       # nothing made up, nothing twice
    assert result.recovered == sum(repaired.values()) > 0.8 * sum(original.values())


def test_bag_repair_recovers_a_bag_written_without_chunks(recorded, tmp_path):
    """rosbag2's fastwrite preset writes no chunks: every message is a top-level record, which
    0823309 stopped keeping (it recovered nothing). A recorder killed so leaves no summary."""
    from mcap.reader import make_reader
    from mcap.writer import Writer as McapFileWriter

    from uav_tracking.ros.bag import repair_bag

    bag = tmp_path / "unchunked"
    bag.mkdir()
    with open(mcap_of(recorded[1]), "rb") as source, open(bag / "unchunked.mcap", "wb") as out:
        reader = make_reader(source)
        writer = McapFileWriter(out, use_chunking=False)
        writer.start(profile="ros2", library="fastwrite-like")
        summary = reader.get_summary()
        for schema in summary.schemas.values():
            writer.register_schema(schema.name, schema.encoding, schema.data)
        for channel in summary.channels.values():
            writer.register_channel(channel.topic, channel.message_encoding, channel.schema_id, channel.metadata)
        for _, channel, message in reader.iter_messages(log_time_order=False):
            writer.add_message(channel.id, message.log_time, message.data, message.publish_time)
        writer.finish()
    data = (bag / "unchunked.mcap").read_bytes()
    (bag / "unchunked.mcap").write_bytes(data[: int(0.95 * len(data))])     # killed: no summary, no footer
    result = repair_bag(bag)
    repaired, original = messages_of(bag), messages_of(recorded[1])
    assert not repaired - original and sum(repaired.values()) > 0.8 * sum(original.values()), result


def test_a_chunk_without_a_crc_still_reads(recorded, tmp_path, capsys):
    """CRC 0 means "not computed" (the MCAP spec): older bags of this recorder, other writers'."""
    bag = copy_bag(recorded, tmp_path)
    file = mcap_of(bag)
    data = bytearray(file.read_bytes())
    for _, _, crc_at, _, _ in chunk_records(data):
        data[crc_at: crc_at + 4] = b"\0\0\0\0"
    file.write_bytes(bytes(data))
    assert messages_of(bag) == messages_of(recorded[1])
    code, out, err = run(["bag-repair", bag], capsys)
    assert code == 0 and "nothing to repair" in out, err
    assert run(["analyze", bag], capsys)[0] == 0


@pytest.mark.parametrize("offset", [12, 16])                 # bytes of the Header record's length
@pytest.mark.parametrize("fixture", ["recorded", "recorded_zstd"])
def test_bag_repair_resyncs_after_a_damaged_header_length(request, tmp_path, capsys, fixture, offset):
    """The hostile probe's S9 (bag_flip_12): "nothing to recover" although only the header is hit."""
    recorded_bag = request.getfixturevalue(fixture)
    bag = copy_bag(recorded_bag, tmp_path)
    set_byte(offset, 0xA5)(bag)
    code, _, err = run(["analyze", bag], capsys)
    assert_one_line_error(code, err, bag, f"{mcap_of(bag).name}: the record at byte 8", REPAIR.format(bag=bag))
    code, out, err = run(["bag-repair", bag], capsys)
    assert code == 0, err
    assert messages_of(bag) == messages_of(recorded_bag[1])


@pytest.mark.parametrize("payload_too", [False, True])
def test_bag_repair_resyncs_after_a_damaged_chunk_length(recorded_zstd, tmp_path, capsys, payload_too):
    """A chunk whose record length is damaged is kept when its records' length and CRC vouch for it,
    and lost if its data is damaged too; the chunks after it are kept either way."""
    bag = copy_bag(recorded_zstd, tmp_path)
    chunks = zstd_message_chunks(mcap_of(bag))
    start, end = chunk_offsets(mcap_of(bag))[4]
    set_byte(start + 8, 0x7F)(bag)                           # the length's highest byte
    if payload_too:
        set_byte(end - 20, mcap_of(bag).read_bytes()[end - 20] ^ 0x01)(bag)
    (bag / "metadata.yaml").unlink()                      # rosbags reads past the length by the index
    code, out, err = run(["bag-repair", bag], capsys)
    assert code == 0, err
    expected = Counter(m for number, (_, messages) in enumerate(chunks) if number != 4 or not payload_too
                       for m in messages)
    assert Counter((topic, t) for topic, t, _ in messages_of(bag).elements()) == expected


def test_a_bag_holding_more_messages_than_its_metadata_lists_is_damaged(recorded, tmp_path, capsys):
    """The hostile probe's bag_two_mcaps_listed: metadata.yaml lists a second copy of the MCAP file,
    analyze read every message twice and bag-repair said "all 807 messages are readable" (1614)."""
    bag = copy_bag(recorded, tmp_path)
    shutil.copy(mcap_of(bag), bag / "second.mcap")
    edit_metadata("relative_file_paths:\n  - recorded.mcap\n",
                  "relative_file_paths:\n  - recorded.mcap\n  - second.mcap\n")(bag)
    code, _, err = run(["analyze", bag], capsys)
    assert_one_line_error(code, err, bag, "metadata.yaml lists 40 messages on /clock but the bag holds 80",
                          REPAIR.format(bag=bag))
    code, _, err = run(["bag-repair", bag], capsys)
    assert_one_line_error(code, err, bag, "holds 2 MCAP files")


def test_bag_repair_says_when_the_scenario_is_lost(recorded_zstd, tmp_path, capsys):
    """The first chunk holds /mission/scenario: a repair without it gives a bag analyze cannot read."""
    from uav_tracking.ros.bag import repair_bag

    bag = copy_bag(recorded_zstd, tmp_path)
    break_zstd_chunk(0)(bag)
    twin = tmp_path / "twin"
    shutil.copytree(bag, twin)
    result = repair_bag(bag)
    assert result.damaged is not None and result.bad_chunks == 1
    assert result.scenario_lost and "/mission/scenario" in result.empty_topics
    code, out, err = run(["bag-repair", twin], capsys)          # the command says both
    assert code == 0 and "1 damaged chunks dropped" in out, out
    assert err.strip() == (f"uav-tracking: warning: {twin}: no /mission/scenario message survived the repair (it was "
                           "in a damaged chunk): analyze cannot read this bag; replay can"), err
    code, _, err = run(["analyze", bag], capsys)
    assert_one_line_error(code, err, bag, "no /mission/scenario message")
    bag = copy_bag(recorded_zstd, tmp_path, "other")
    break_zstd_chunk(3)(bag)
    result = repair_bag(bag)
    assert not result.scenario_lost and "/mission/scenario" not in result.empty_topics


def lz4_copy(recorded, tmp_path):
    """The recorded bag rewritten by the mcap library with lz4 chunks (rosbag2's other chunk
    compression; rosbags reads it), in chunks of 16 KiB."""
    from mcap.writer import CompressionType, Writer as McapLibraryWriter

    bag = copy_bag(recorded, tmp_path, "lz4")
    file = mcap_of(bag)
    with open(mcap_of(recorded[1]), "rb") as source, open(file, "wb") as target:
        reader = make_reader(source)
        summary = reader.get_summary()
        writer = McapLibraryWriter(target, compression=CompressionType.LZ4, chunk_size=16384)
        writer.start(profile="ros2", library="test")
        schemas = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in sorted(summary.schemas.items())}
        channels = {cid: writer.register_channel(c.topic, c.message_encoding, schemas[c.schema_id], c.metadata)
                    for cid, c in sorted(summary.channels.items())}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            writer.add_message(channels[channel.id], message.log_time, message.data, message.publish_time)
        writer.finish()
    return bag


@pytest.mark.parametrize("command", ["analyze", "replay"])
def test_an_lz4_chunk_that_does_not_decompress_is_one_line_naming_it(recorded, tmp_path, capsys, command):
    bag = lz4_copy(recorded, tmp_path)
    assert run(["analyze", bag], capsys)[0] == 0          # the lz4 copy itself reads
    file = mcap_of(bag)
    data = bytearray(file.read_bytes())
    start, compression, _, records, _ = chunk_records(data)[3]
    assert compression == "lz4" and data[records: records + 4] == b"\x04\x22\x4d\x18"
    data[records: records + 4] = b"\0\0\0\0"
    file.write_bytes(bytes(data))
    extra = ["--wait", "0"] if command == "replay" else []
    code, _, err = run([command, bag, *extra], capsys)
    line = assert_one_line_error(code, err, bag, f"{file.name}: the chunk at byte {start} does not decompress",
                                 REPAIR.format(bag=bag))
    assert line.endswith("(it drops that chunk and keeps the others)"), line
    if command == "analyze":
        from uav_tracking.ros.bag import repair_bag

        before = sum(messages_of(lz4_copy(recorded, tmp_path / "again")).values())
        result = repair_bag(bag)
        assert result.bad_chunks == 1 and 0.8 * before < result.recovered < before


def test_a_control_character_in_metadata_is_named_with_its_line_and_column(recorded, tmp_path, capsys):
    bag = copy_bag(recorded, tmp_path)
    text = (bag / "metadata.yaml").read_text()
    line_number = text[: text.index("ros_distro: jazzy")].count("\n") + 1
    (bag / "metadata.yaml").write_text(text.replace("ros_distro: jazzy", "ros_distro: jaz\x00zy"))
    code, _, err = run(["analyze", bag], capsys)
    assert_one_line_error(code, err, bag, f"metadata.yaml is not valid YAML at line {line_number}, column 18",
                          "control character U+0000", REPAIR.format(bag=bag))


def summary_records(path, opcode):
    """[(record start, record end)] of the records with ``opcode`` after the DataEnd record."""
    data = path.read_bytes()
    out, position, summary = [], len(MAGIC), False
    while position + 9 <= len(data):
        (length,) = struct.unpack_from("<Q", data, position + 1)
        if summary and data[position] == opcode:
            out.append((position, position + 9 + length))
        summary = summary or data[position] == 0x0F
        position += 9 + length
    return out


@pytest.mark.parametrize("damage", ["schema text", "footer summary offset"])
def test_damage_outside_the_chunks_is_named_by_its_record_and_repaired(recorded, tmp_path, capsys, damage):
    """The summary holds no CRC (rosbags writes none): a damaged Schema record there gave the raw
    "'utf-8' codec can't decode byte" of the hostile probe's bag_flip_109629, a damaged footer
    "Invalid MCAP summary offset"; both name the record now, and bag-repair keeps every message."""
    bag = copy_bag(recorded, tmp_path)
    file = mcap_of(bag)
    if damage == "schema text":
        start, end = summary_records(file, 0x03)[0]
        set_byte(end - 10, 0x8B)(bag)                        # inside its message definition text
        what = f"the Schema record at byte {start} is damaged"
    else:
        (start, end), = summary_records(file, 0x02)
        set_byte(start + 9 + 2, 0x44)(bag)                   # the summary start's third byte
        what = f"the Footer record at byte {start} is damaged"
    code, _, err = run(["analyze", bag], capsys)
    assert_one_line_error(code, err, bag, f"damaged bag: {file.name}: {what}", REPAIR.format(bag=bag))
    code, _, err = run(["bag-repair", bag], capsys)
    assert code == 0, err
    assert messages_of(bag) == messages_of(recorded[1])


def test_bag_repair_of_a_bag_whose_every_chunk_fails_its_crc_recovers_nothing(recorded, tmp_path, capsys):
    """A chunk is the CRC's unit (a second of mission): a byte changed in each leaves no intact message;
    the repair says so and leaves the bag as it is (it wrote an empty bag in its place)."""
    bag = copy_bag(recorded, tmp_path)
    for k in range(0, 40, 2):
        flip_truth_x(bag, k * 500_000_000)
    before = snapshot(tmp_path)
    code, _, err = run(["bag-repair", bag], capsys)
    assert_one_line_error(code, err, bag, "no intact message", "20 chunks fail their CRC check", "nothing to recover")
    assert snapshot(tmp_path) == before


# -- a sender's finite garbage, recorded as it came (hostile review, 2026-12-23) -------------------
def rewritten(recorded, tmp_path, topic, edit):
    """A copy of the recorded bag whose first message on ``topic`` at 5 s or later is replaced by
    ``edit(msg)`` (as a faulty sender would have published it; rewritten with rosbags)."""
    target = tmp_path / "rewritten"
    writer = Writer(target, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    done = False
    with AnyReader([recorded[1]], default_typestore=TYPESTORE) as reader:
        connections = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=TYPESTORE) for c in reader.connections}
        for c, t, raw in reader.messages():
            if not done and c.topic == topic and (t >= 5 * 10 ** 9 or topic == "/mission/scenario"):
                msg = TYPESTORE.deserialize_cdr(bytes(raw), c.msgtype)
                edit(msg)
                raw, done = bytes(TYPESTORE.serialize_cdr(msg, c.msgtype)), True
            writer.write(connections[c.id], t, raw)
    writer.close()
    assert done
    return target


def report_value(key, value):
    def edit(msg):
        (entry,) = [kv for kv in msg.status[0].values if kv.key == key]
        entry.value = value
    return edit


def emptied_estimate(msg):
    msg.position, msg.effort = msg.position[:0], msg.effort[:0]


def estimate_at(value):
    def edit(msg):
        msg.position = np.concatenate([[value], msg.position[1:]])
    return edit


def sequence_speed(value):
    def edit(msg):
        msg.points[0].positions = np.concatenate([[value], msg.points[0].positions[1:]])
    return edit


def truth_x(value):
    def edit(msg):
        msg.pose.pose.position.x = value
    return edit


RECORDED_GARBAGE = {
    "iterations 1e20": ("/uav1/step_report", report_value("iterations", "99999999999999999999"), "iterations"),
    "iterations -5": ("/uav1/step_report", report_value("iterations", "-5"), "iterations"),
    "iterations 1e12": ("/uav1/step_report", report_value("iterations", "1000000000000"), "iterations"),
    "iterations 20001": ("/uav1/step_report", report_value("iterations", "20001"), "0..20000"),
    "solve time nan": ("/uav1/step_report", report_value("solve_time_s", "nan"), "solve_time_s"),
    "solve time -1": ("/uav1/step_report", report_value("solve_time_s", "-1.0"), "solve_time_s"),
    "mode unknown": ("/uav1/step_report", report_value("mode", "lost"), "mode"),
    "rejected -1": ("/uav1/step_report", report_value("rejected_measurements", "-1"), "rejected_measurements"),
    "local estimate names without values": ("/uav1/estimate/local", emptied_estimate, "at least a position"),
    "fused estimate at 1e308 m": ("/uav1/estimate/fused", estimate_at(1e308), "beyond"),
    "local estimate at 1e308 m": ("/uav1/estimate/local", estimate_at(1e308), "beyond"),
    "sequence speed 1e308": ("/uav1/control_sequence", sequence_speed(1e308), "speed above"),
    "truth at 1e308 m": ("/target/truth", truth_x(1e308), "position beyond"),
}


@pytest.mark.parametrize("case", sorted(RECORDED_GARBAGE))
def test_a_recorded_message_no_node_publishes_is_left_out_and_the_rest_analysed(recorded, tmp_path, capsys, case):
    """Finite garbage a hostile or broken sender published, recorded as it came: analyze (and
    `system`'s report, which reads the bag) stopped with a traceback (iterations 1e20 or -5, an
    estimate of names without values), asked for 7 TiB (1e12 iterations) or printed inf (a sequence
    at 1e308 m/s, a truth or an estimate at 1e308 m). Each is now left out, counted and named."""
    topic, edit, reason = RECORDED_GARBAGE[case]
    bag = rewritten(recorded, tmp_path, topic, edit)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)              # no overflow on the way
        metrics, out, err = analyze_json(bag, tmp_path, capsys)
    notes = [line for line in err.splitlines() if line.startswith("uav-tracking: warning:")]
    left_out = [line for line in notes if "left out of the analysis" in line]
    assert len(left_out) == 1 and f"1 message on {topic} left out of the analysis" in left_out[0], err
    assert reason in left_out[0], left_out[0]
    # Without the truth at 5 s that step is not in the metrics, and analyze says so.
    assert len(notes) == 1 + (topic == "/target/truth"), err
    assert " inf" not in out and "nan" not in out.replace("n/a", ""), out
    assert metrics["iterations"]["mean"] <= 200 and metrics["solve_time_ms"]["mean"] >= 0.0


@pytest.mark.parametrize("start", [".inf", "-5", "true", "1.5", "'1700000000'", "1.0e+30"])
def test_a_recorded_mission_start_that_is_no_epoch_second_is_one_line_naming_it(recorded, tmp_path, capsys, start):
    """The orchestrator records mission_start as whole epoch seconds; .inf stopped analyze with an
    OverflowError, true shifted the mission by a second, 1e30 said the truth was missing."""
    def edit(msg):
        msg.data = msg.data.replace("    name:", f"    mission_start: {start}\n    name:", 1)
    bag = rewritten(recorded, tmp_path, "/mission/scenario", edit)
    code, _, err = run(["analyze", bag], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith(f"uav-tracking: error: {bag}:/mission/scenario: mission_start: expected whole seconds "
                          "since the epoch"), err


@pytest.mark.parametrize("mode, iterations", [("fallback", 0), ("mpc", 20000), ("direction", 0), ("idle", 0),
                                              ("lvfg", 0)])
def test_every_step_report_an_agent_can_publish_is_read_back(mode, iterations):
    """The bounds of the read must hold every report a uav_node publishes: a numerical failure's
    "fallback" and the two planner passes of the standoff-geometry objective, each up to
    max_iterations (a 300 s mission at max_iterations 10000 reported 10039: left out at first)."""
    from types import SimpleNamespace

    from uav_tracking.core.agent import DECISION_MODES
    from uav_tracking.ros import convert
    from uav_tracking.ros.bag import _diagnostic_values

    assert mode in DECISION_MODES
    decision = SimpleNamespace(mode=mode, iterations=iterations, solve_time_s=0.002, safety_intervened=False)
    rejected = SimpleNamespace(measurements=3, reports=0)
    values = _diagnostic_values(convert.diagnostics_msg(1, decision, rejected, 0, 5 * 10 ** 9))
    assert values[:4] == (0.002, iterations, mode, 3)
