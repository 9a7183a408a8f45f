"""The orchestrator's bags are rosbag2 Jazzy bags: ``ros_distro: jazzy``, each topic's offered QoS
in metadata.yaml (version 9: a list of policies by name) and in its MCAP channel (a YAML string,
with ``topic_type_hash``), as rosbag2 and rosbag2_storage_mcap write them, so the latched topics
replay latched; zstd chunk compression; the visualisation topics at a lower rate."""
from __future__ import annotations

import os
import subprocess
import sys
import time

from hypothesis import given, settings, strategies as st
from mcap.reader import make_reader
import pytest
from rclpy.node import Node
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosReliability
import yaml

from uav_tracking import cli
from uav_tracking.ros import topics
from uav_tracking.ros.bag import TYPESTORE, BagRecorder, read_mission
from uav_tracking.ros.bag_options import PeriodSlots
from uav_tracking.ros.orchestrator import topic_qos
from uav_tracking.ros.system import mission_nodes

from conftest import CONFIG, ROOT
from ros_helpers import recorded_mission, ros_context, short_scenario, spin_until

DOMAIN = 85
# The keys of one offered profile, as rosbag2_storage's qos.cpp writes them (metadata version 9).
PROFILE_KEYS = {"history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
                "liveliness_lease_duration", "avoid_ros_namespace_conventions"}
INFINITE = {"sec": 9223372036, "nsec": 854775807}


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    """A 5 s lockstep mission (10 steps), recorded with the orchestrator's defaults."""
    folder = tmp_path_factory.mktemp("bag_format")
    scenario_file = short_scenario(CONFIG / "paper_2uav.yaml", folder / "s.yaml", duration=5.0, seed=2)
    bag = folder / "bag"
    MISSION_SKIPPED.append(recorded_mission(scenario_file, bag, DOMAIN).recorder.skipped)
    return scenario_file, bag


MISSION_SKIPPED: list = []     # the mission's recorder's count of messages it left out


def metadata(bag) -> dict:
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def topic_metadata(info) -> dict:
    return {t["topic_metadata"]["name"]: (t["topic_metadata"], t["message_count"])
            for t in info["topics_with_message_count"]}


def test_metadata_is_rosbag2_jazzys_with_each_topics_offered_qos(mission):
    _, bag = mission
    info = metadata(bag)
    assert info["version"] == 9 and info["ros_distro"] == "jazzy" and info["storage_identifier"] == "mcap"
    assert info["compression_format"] == "" and info["compression_mode"] == ""     # storage-level (chunk) compression
    table = topic_metadata(info)
    assert set(table) == set(topics.all_topics([1, 2]))
    for name, (meta, _) in table.items():
        (profile,) = meta["offered_qos_profiles"]
        assert set(profile) == PROFILE_KEYS, name
        assert profile["history"] == "keep_last" and profile["reliability"] == "reliable", name
        assert profile["liveliness"] == "automatic", name
        for key in ("deadline", "lifespan", "liveliness_lease_duration"):
            assert profile[key] == INFINITE, (name, key)
        assert profile["avoid_ros_namespace_conventions"] is False
        expected = topic_qos(name)
        assert profile["depth"] == expected.depth, name
        latched = name in (topics.SCENARIO, topics.READY)
        assert profile["durability"] == ("transient_local" if latched else "volatile"), name
    assert table["/clock"][0]["offered_qos_profiles"][0]["depth"] == 10
    assert table["/uav1/state"][0]["offered_qos_profiles"][0]["depth"] == 200


def test_mcap_channels_and_metadata_record_carry_the_same_qos_as_rosbag2_storage_mcap(mission):
    _, bag = mission
    table = topic_metadata(metadata(bag))
    with open(next(bag.glob("*.mcap")), "rb") as handle:
        reader = make_reader(handle)
        channels = {c.topic: c for c in reader.get_summary().channels.values()}
        records = {m.name: m.metadata for m in reader.iter_metadata()}
    assert set(channels) == set(table)
    for name, channel in channels.items():
        assert set(channel.metadata) == {"offered_qos_profiles", "topic_type_hash"}, name
        assert isinstance(channel.metadata["offered_qos_profiles"], str)           # a YAML string, as rosbag2's
        assert yaml.safe_load(channel.metadata["offered_qos_profiles"]) == table[name][0]["offered_qos_profiles"]
        assert channel.metadata["topic_type_hash"] == table[name][0]["type_description_hash"]
        assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
    embedded = yaml.safe_load(records["rosbag2"]["serialized_metadata"])
    assert embedded["ros_distro"] == "jazzy" and embedded["version"] == 9
    assert {n: m["offered_qos_profiles"] for n, (m, _) in topic_metadata(embedded).items()} == {
        n: m["offered_qos_profiles"] for n, (m, _) in table.items()}
    # rosbags reads the channel's QoS back: the scenario is latched.
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        offered = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    assert offered[topics.SCENARIO][0].durability == QosDurability.TRANSIENT_LOCAL
    assert offered["/uav1/state"][0].durability == QosDurability.VOLATILE
    assert all(q[0].reliability == QosReliability.RELIABLE for q in offered.values())


def test_the_recorded_qos_is_what_the_graph_reports_for_each_publisher(mission):
    """What a rosbag2 recorder would see of our publishers (``get_publishers_info_by_topic``), but
    history and depth, which DDS discovery does not carry (the graph says unknown, 0)."""
    _, bag = mission
    table = topic_metadata(metadata(bag))
    names = {"reliability": {1: "reliable", 2: "best_effort"}, "durability": {1: "transient_local", 2: "volatile"},
             "liveliness": {1: "automatic", 3: "manual_by_topic"}}
    with ros_context(DOMAIN + 1) as (context, executor, nodes):
        node = Node("qos_probe", context=context)
        nodes.append(node)
        executor.add_node(node)
        probed = {}
        for name in table:
            kind = topics.message_class(topics.all_topics([1, 2])[name])
            node.create_publisher(kind, f"/probe{name}", topic_qos(name))
        spin_until(executor, lambda: all(node.get_publishers_info_by_topic(f"/probe{n}") for n in table), 20,
                   "the probe publishers in the graph")
        for name in table:
            (info,) = node.get_publishers_info_by_topic(f"/probe{name}")
            probed[name] = info.qos_profile
    for name, (meta, _) in table.items():
        recorded, seen = meta["offered_qos_profiles"][0], probed[name]
        for policy, values in names.items():
            assert recorded[policy] == values[int(getattr(seen, policy))], (name, policy)
        for key in ("deadline", "lifespan", "liveliness_lease_duration"):
            duration = getattr(seen, key)
            assert recorded[key]["sec"] * 10 ** 9 + recorded[key]["nsec"] == duration.nanoseconds, (name, key)
        assert recorded["avoid_ros_namespace_conventions"] == seen.avoid_ros_namespace_conventions


def test_the_default_bag_has_zstd_chunks_and_reads_back(mission):
    scenario_file, bag = mission
    with open(next(bag.glob("*.mcap")), "rb") as handle:
        indexes = make_reader(handle).get_summary().chunk_indexes
    assert indexes and {c.compression for c in indexes} == {"zstd"}
    assert all(c.compressed_size < c.uncompressed_size for c in indexes)
    _, record = read_mission(bag)
    assert record.states.shape == (10, 2, 5)


def test_visualisation_topics_are_recorded_once_per_second_and_the_rest_every_step(mission):
    _, bag = mission
    counts = {name: count for name, (_, count) in topic_metadata(metadata(bag)).items()}
    for uav in (1, 2):
        assert counts[f"/uav{uav}/state"] == counts[f"/uav{uav}/step_report"] == 10
        assert counts[f"/uav{uav}/control_sequence"] == counts[f"/uav{uav}/estimate/fused"] == 10
        assert counts[f"/uav{uav}/predicted_path"] == counts[f"/uav{uav}/markers"] == 5     # 10 steps of 0.5 s
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        times = [t for c, t, _ in reader.messages() if c.topic == "/uav1/predicted_path"]
    assert len({t // 10 ** 9 for t in times}) == len(times) == 5                # one in each second
    # The UAV nodes publish them by the recorder's rule (visualisation_period = 1 s by default):
    # nothing was built only to be left out.
    assert MISSION_SKIPPED == [0]


def test_period_slots_take_the_first_stamp_of_each_slot_and_every_stamp_at_period_zero():
    slots = PeriodSlots(1.0)
    stamps = [0, 400_000_000, 990_000_000, 1_010_000_000, 1_500_000_000, 2_200_000_000, 4_000_000_000]
    assert [t for t in stamps if slots.due(t)] == [0, 1_010_000_000, 2_200_000_000, 4_000_000_000]
    every = PeriodSlots(0.0)
    assert all(every.due(t) for t in stamps + stamps)


def clock_bytes(stamp_ns):
    from rosbags.typesys.stores.ros2_jazzy import builtin_interfaces__msg__Time as Time
    from rosbags.typesys.stores.ros2_jazzy import rosgraph_msgs__msg__Clock as Clock

    msg = Clock(clock=Time(sec=stamp_ns // 10 ** 9, nanosec=stamp_ns % 10 ** 9))
    return TYPESTORE.serialize_cdr(msg, Clock.__msgtype__)


def recorded_times(bag, topic):
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        return [t for c, t, _ in reader.messages() if c.topic == topic]


def test_the_recorder_keeps_the_first_message_of_each_period_slot(tmp_path):
    kinds = {"/a/markers": "rosgraph_msgs/msg/Clock", "/a/state": "rosgraph_msgs/msg/Clock",
             "/b/markers": "rosgraph_msgs/msg/Clock"}
    recorder = BagRecorder(tmp_path / "bag", kinds, periods={"/a/markers": 1.0, "/b/markers": 0.0})
    stamps = [0, 400_000_000, 990_000_000, 1_010_000_000, 1_500_000_000, 2_200_000_000, 4_000_000_000]
    for stamp in stamps:                                      # jittered, as in real-time mode
        for topic in kinds:
            recorder.write(topic, stamp, clock_bytes(stamp))
    recorder.close()
    assert recorded_times(tmp_path / "bag", "/a/markers") == [0, 1_010_000_000, 2_200_000_000, 4_000_000_000]
    assert recorded_times(tmp_path / "bag", "/b/markers") == stamps     # period 0: every message
    assert recorded_times(tmp_path / "bag", "/a/state") == stamps       # no period: every message
    assert recorder.skipped == 3 and recorder.count == 3 * len(stamps) - 3
    assert topic_metadata(metadata(tmp_path / "bag"))["/a/markers"][1] == 4


def test_a_bag_folder_named_like_a_ros1_bag_file_is_read(tmp_path):
    """``--bag run.bag`` made a readable rosbag2 folder that every reader took for a ROS 1 bag
    file (rosbags' AnyReader goes by the suffix) and called damaged, with a bag-repair hint."""
    from uav_tracking.ros.bag import bag_topics, read_bag

    bag = tmp_path / "run.bag"
    recorder = BagRecorder(bag, {"/clock": "rosgraph_msgs/msg/Clock"})
    for stamp in (0, 500_000_000):
        recorder.write("/clock", stamp, clock_bytes(stamp))
    recorder.close()
    assert bag.is_dir()
    assert bag_topics(bag) == {"/clock": "rosgraph_msgs/msg/Clock"}
    assert [t for _, _, t, _ in read_bag(bag)] == [0, 500_000_000]


@pytest.mark.parametrize("period", [-1.0, float("nan"), float("inf")])
def test_the_recorder_refuses_a_meaningless_period(tmp_path, period):
    with pytest.raises(ValueError, match="period"):
        BagRecorder(tmp_path / "bag", {"/a": "rosgraph_msgs/msg/Clock"}, periods={"/a": period})
    assert not (tmp_path / "bag").exists()


def test_the_recorder_refuses_an_unknown_compression(tmp_path):
    with pytest.raises(ValueError, match="compression 'lz4'"):
        BagRecorder(tmp_path / "bag", {"/a": "rosgraph_msgs/msg/Clock"}, compression="lz4")
    assert not (tmp_path / "bag").exists()


def test_compression_none_writes_plain_chunks_and_zstd_smaller_ones(tmp_path):
    sizes = {}
    for compression in ("none", "zstd"):
        bag = tmp_path / compression
        recorder = BagRecorder(bag, {"/clock": "rosgraph_msgs/msg/Clock"}, compression=compression,
                               flush_every_ns=60 * 10 ** 9)           # a chunk a minute of log time
        for k in range(2000):
            recorder.write("/clock", k * 500_000_000, clock_bytes(k * 500_000_000))
        recorder.close()
        with open(bag / f"{compression}.mcap", "rb") as handle:
            assert {c.compression for c in make_reader(handle).get_summary().chunk_indexes} == (
                {""} if compression == "none" else {"zstd"})
        sizes[compression] = (bag / f"{compression}.mcap").stat().st_size
        assert recorded_times(bag, "/clock") == [k * 500_000_000 for k in range(2000)]
    assert sizes["zstd"] < sizes["none"] / 2


@pytest.mark.parametrize("override, fragment", [
    ("bag_compression:=lz4", "parameter bag_compression: must be one of zstd, none, not 'lz4'"),
    ("bag_visualisation_period:=-1.0", "parameter bag_visualisation_period: must be in [0, 1e6) s"),
    ("bag_visualisation_period:=.inf", "parameter bag_visualisation_period: must be in [0, 1e6) s"),
    ("bag_visualisation_period:=often", "bag_visualisation_period"),
    ("bag_visualisation_period:=2", "bag_visualisation_period"),
    ("bag_compression:=7", "bag_compression"),
])
def test_the_orchestrator_refuses_bad_bag_parameters_with_one_line(tmp_path, override, fragment):
    bag = tmp_path / "bag"
    started = time.monotonic()
    done = subprocess.run([sys.executable, "-m", "uav_tracking.ros.orchestrator", "--ros-args", "--params-file",
                           str(CONFIG / "paper_2uav.yaml"), "-p", f"bag_path:={bag}", "-p", override],
                          cwd=ROOT, capture_output=True, text=True, timeout=60,
                          env=dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN + 2)))
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1 and lines[0].startswith("orchestrator: error: "), done.stderr
    assert fragment in lines[0], lines[0]
    assert not bag.exists() and time.monotonic() - started < 30


def test_system_offers_the_compressions_and_passes_the_choice_to_the_orchestrator(capsys):
    with pytest.raises(SystemExit) as stop:
        cli.build_parser().parse_args(["system", "--config", "c.yaml", "--compression", "lz4"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "--compression" in err and len(err.strip().splitlines()) == 1
    assert cli.build_parser().parse_args(["system", "--config", "c.yaml"]).compression == "zstd"
    nodes = mission_nodes("s.yaml", [1], "/tmp/b", compression="none")
    assert nodes["orchestrator"][1][-2:] == ["-p", "bag_compression:=none"]
    assert not any("bag_compression" in a for a in mission_nodes("s.yaml", [1], "/tmp/b")["orchestrator"][1])



_SCALARS = (st.text(st.characters(codec=None), max_size=30)      # lone surrogates too (ruamel escapes them,
            | st.sampled_from(["\ud800", "a\udfffb"])               # and libyaml refuses the escape: review)
            | st.integers(-2**63, 2**63 - 1) | st.booleans() | st.none() | st.floats(allow_nan=False))
_DOCUMENTS = st.recursive(_SCALARS, lambda inner: st.lists(inner, max_size=4)
                          | st.dictionaries(st.text(max_size=12), inner, max_size=4), max_leaves=20)


def _strict(value):
    """``value`` with every scalar as (type, repr): True, 1 and 1.0, or 0.0 and -0.0, differ."""
    if isinstance(value, dict):
        return [(_strict(k), _strict(v)) for k, v in value.items()]
    if isinstance(value, list):
        return [_strict(v) for v in value]
    return type(value).__name__, repr(value)



@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.text(max_size=12).filter(lambda key: key != "rosbag2_bagfile_information"),
                       _DOCUMENTS, max_size=6), st.booleans())
def test_the_ros_distro_rewrite_keeps_the_document_rosbags_wrote(info, nested):
    """metadata.yaml, as rosbags writes it (ruamel's safe dumper), goes through libyaml at every
    close (PyYAML's own code where libyaml refuses the text): PyYAML must read back the very
    document it reads in rosbags' text, types and key order included, plus ``ros_distro``.
    (Not ruamel: PyYAML writes YAML 1.1, so a string such as '1e5' or '0o17', which no bag of
    ours holds, comes back from a YAML 1.2 reader as a number, with PyYAML's own dumper too.)"""
    import io

    from rosbags.rosbag2.writer import YAML      # the YAML class rosbags' Writer dumps with (ruamel's)

    from uav_tracking.ros.bag import _with_ros_distro

    document = {"rosbag2_bagfile_information": dict(info)} if nested else dict(info)
    stream, writer = io.StringIO(), YAML(typ="safe")
    writer.default_flow_style = False                  # rosbags' Writer.close
    writer.dump(document, stream)
    text = stream.getvalue()
    expected = yaml.safe_load(text)
    (expected["rosbag2_bagfile_information"] if nested else expected)["ros_distro"] = "jazzy"
    assert _strict(yaml.safe_load(_with_ros_distro(text))) == _strict(expected)
