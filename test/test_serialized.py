"""The bytes the nodes publish without building messages (uav_tracking/ros/serialized.py) are the
bytes of the converters' messages: every serializer against rclpy's serialization of the message
its converter builds, on random and hostile values, and through a real publication."""
import math
import struct

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from ros_helpers import add, ros_context, spin_until
from uav_tracking.core.estimation import TargetEstimate
from uav_tracking.core.kinematics import UavLimits
from uav_tracking.core.motion_models import ConstantVelocity, Singer
from uav_tracking.ros import convert, serialized
from uav_tracking.ros.topics import type_name, typestore

DOMAIN = 97
STORE = typestore()
# Every float64, the odd ones included: signed zeros, subnormals, infinities, NaNs with payloads.
ANY_FLOAT = st.one_of(st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True),
                      st.sampled_from([0.0, -0.0, 5e-324, -5e-324, math.inf, -math.inf,
                                       struct.unpack("<d", struct.pack("<Q", 0xFFF0_0000_0000_0001))[0]]))
# Stamps after 2038 too: rclpy keeps the low 32 bits of the seconds, and so does a layout.
STAMPS = st.one_of(st.integers(-(2 ** 31) * 10 ** 9, (2 ** 31) * 10 ** 9 - 1), st.integers(-(10 ** 27), 10 ** 27),
                   st.sampled_from([0, 1, 999_999_999, -1, (2 ** 31 - 1) * 10 ** 9 + 999_999_999, 2 ** 31 * 10 ** 9]))


def canonical(msg) -> bytes:
    """rclpy's bytes of ``msg``, without the tail serialize_message leaves and with the alignment
    padding zeroed (it holds whatever the buffer held): rosbags writes them again."""
    raw, name = serialize_message(msg), type_name(type(msg))
    definition = STORE.get_msgdef(name)
    end = 4 + definition.deserialize_cdr_le(raw[4:], 0, definition.cls, STORE)[1]
    return bytes(STORE.serialize_cdr(STORE.deserialize_cdr(raw[:end], name), name))


def outcome(make):
    """The bytes ``make()`` gives, or what it raises (type and message)."""
    try:
        value = make()
    except Exception as error:      # noqa: BLE001 - the two sides must fail alike
        return type(error), str(error)
    return value if isinstance(value, bytes) else canonical(value)


def floats(n):
    return st.lists(ANY_FLOAT, min_size=n, max_size=n).map(lambda v: np.array(v, dtype=float))


@pytest.mark.filterwarnings("ignore::RuntimeWarning")      # the ground velocity of non-finite values
@settings(max_examples=150, deadline=None)
@given(floats(5), floats(2), STAMPS, st.integers(1, 50))
def test_odometry_and_command_bytes_are_the_messages(state, wind, stamp_ns, uav_id):
    assert outcome(lambda: convert.state_serializer(uav_id)(state, stamp_ns)) == outcome(
        lambda: convert.state_to_odometry(state, stamp_ns, uav_id))
    assert outcome(lambda: convert.command_serializer(uav_id)(state[3:], stamp_ns)) == outcome(
        lambda: convert.command_msg(state[3:], stamp_ns, uav_id))
    assert outcome(lambda: convert.vehicle_odometry_serializer(uav_id)(state, wind, stamp_ns)) == outcome(
        lambda: convert.vehicle_odometry_msg(state, wind, stamp_ns, uav_id))


MODELS = (ConstantVelocity(), Singer(0.05, 1.0))


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(MODELS), st.data(), STAMPS, st.booleans())
def test_estimate_bytes_are_the_message(model, data, stamp_ns, tentative):
    mean = data.draw(floats(model.dim))
    covariance = data.draw(floats(model.dim ** 2)).reshape(model.dim, model.dim)
    estimate = TargetEstimate(1.5, mean, covariance, tentative)
    assert convert.estimate_serializer(model)(estimate, stamp_ns) == canonical(
        convert.estimate_to_msg(estimate, model, stamp_ns))


def test_an_estimate_of_another_shape_is_published_as_its_message():
    model = ConstantVelocity()
    odd = TargetEstimate(0.0, np.zeros(3), np.eye(3))
    assert isinstance(convert.estimate_serializer(model)(odd, 5), type(convert.estimate_to_msg(odd, model, 5)))


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 25).flatmap(lambda n: floats(2 * n)), st.sampled_from([-1, 0, 1]),
       st.one_of(st.none(), ANY_FLOAT), STAMPS, st.sampled_from([1, 500_000_000, 10 ** 9 + 7]))
def test_sequence_bytes_are_the_message(flat, direction, claim, stamp_ns, time_step_ns):
    sequence = flat.reshape(-1, 2)
    assert convert.sequence_serializer(3)(sequence, direction, stamp_ns, time_step_ns, claim) == canonical(
        convert.sequence_to_msg(sequence, direction, stamp_ns, time_step_ns, 3, claim))


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 30).flatmap(lambda n: st.tuples(floats(2 * n), st.lists(st.booleans(), min_size=n,
                                                                                     max_size=n))),
       st.booleans(), STAMPS)
def test_scan_bytes_are_the_message(scan, labelled, stamp_ns):
    flat, labels = scan
    detections, labels = flat.reshape(-1, 2), (labels if labelled else None)
    assert convert.measurement_serializer(4)(detections, stamp_ns, labels) == canonical(
        convert.measurement_to_msg(detections, stamp_ns, 4, labels))


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 15).flatmap(lambda n: floats(2 * n)), floats(2), STAMPS,
       st.sampled_from([1, 500_000_000, 3 * 10 ** 9 + 1]))
def test_visualisation_bytes_are_the_messages(flat, position, stamp_ns, time_step_ns):
    from uav_tracking.ros.visualisation import Visuals

    visuals = Visuals(2, 450.0)
    path = flat.reshape(-1, 2)
    assert visuals.path_bytes(path, stamp_ns, time_step_ns) == canonical(visuals.path(path, stamp_ns, time_step_ns))
    assert visuals.markers_bytes(position, stamp_ns) == canonical(visuals.markers(position, stamp_ns))


def test_a_scan_with_the_wrong_labels_is_refused_as_by_its_converter():
    with pytest.raises(ValueError, match="2 labels for 1 detections"):
        convert.measurement_serializer(1)(np.ones((1, 2)), 0, [True, False])


def test_a_stamp_beyond_int64_seconds_is_refused_as_rclpy_fails_on_it():
    with pytest.raises(ValueError, match="not a ROS time"):
        convert.command_serializer(1)([20.0, 0.0], 2 ** 63 * 10 ** 9)
    with pytest.raises(Exception):       # noqa: B017 - rclpy's own failure (a SystemError here)
        serialize_message(convert.command_msg([20.0, 0.0], 2 ** 63 * 10 ** 9, 1))


def test_a_builder_that_does_not_put_each_value_in_its_own_field_is_refused():
    """A value computed on (here: negated) or left out cannot be written where its marker is."""
    negated = lambda stamps, v: convert.command_msg([-v[0], v[1]], stamps[0], 1)  # noqa: E731
    with pytest.raises(ValueError, match="value 0 is not in exactly one"):
        serialized.Layout(negated, 2)
    with pytest.raises(ValueError, match="value 2 is not in exactly one"):
        serialized.Layout(lambda stamps, v: convert.command_msg(v[:2], stamps[0], 1), 3)
    with pytest.raises(ValueError, match="stamp 1 is not in exactly one"):
        serialized.Layout(lambda stamps, v: convert.command_msg(v, stamps[0], 1), 2, stamps=2)


def test_published_bytes_arrive_as_the_message():
    """Through a real publication: a raw subscriber takes the bytes as sent, and a typed one
    the message the converter builds."""
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from trajectory_msgs.msg import JointTrajectory

    state, stamp_ns = np.array([10.5, -3.25, 0.7, 21.0, -0.01]), 1_234_500_000_000
    sequence = np.column_stack([np.full(10, 20.0), np.linspace(-0.2, 0.2, 10)])
    with ros_context(DOMAIN) as (context, executor, nodes):
        node = add(executor, nodes, Node("serialized_test", context=context))
        raw, typed = [], []
        for kind, topic in ((Odometry, "/serialized/state"), (JointTrajectory, "/serialized/sequence")):
            node.create_subscription(kind, topic, raw.append, 10, raw=True)
            node.create_subscription(kind, topic, typed.append, 10)
        state_pub = node.create_publisher(Odometry, "/serialized/state", 10)
        sequence_pub = node.create_publisher(JointTrajectory, "/serialized/sequence", 10)
        spin_until(executor, lambda: state_pub.get_subscription_count() == 2
                   and sequence_pub.get_subscription_count() == 2, 10, "the subscriptions")
        sent = [convert.state_serializer(2)(state, stamp_ns),
                convert.sequence_serializer(2)(sequence, 1, stamp_ns, 500_000_000, 12.5)]
        state_pub.publish(sent[0])
        sequence_pub.publish(sent[1])
        spin_until(executor, lambda: len(raw) == 2 and len(typed) == 2, 10, "the messages")
    assert sorted(raw, key=len) == sorted(sent, key=len)
    expected = [convert.state_to_odometry(state, stamp_ns, 2),
                convert.sequence_to_msg(sequence, 1, stamp_ns, 500_000_000, 2, 12.5)]
    assert sorted(typed, key=lambda m: type(m).__name__) == sorted(expected, key=lambda m: type(m).__name__)
    assert deserialize_message(sent[0], Odometry) == expected[0]


# -- reading: the numbers where a layout has them, against deserializing and converting ------------
def bits(value):
    """``value`` with every float as its bits (NaN payloads and signed zeros compared)."""
    import dataclasses

    if isinstance(value, np.ndarray):
        return "array", value.dtype.str, value.shape, value.tobytes()
    if isinstance(value, (float, np.floating)):
        return type(value).__name__, struct.pack("<d", float(value))
    if isinstance(value, (tuple, list)):
        return tuple(bits(item) for item in value)
    if dataclasses.is_dataclass(value):
        return type(value).__name__, bits([getattr(value, f.name) for f in dataclasses.fields(value)])
    return value


def read_outcome(read):
    try:
        return bits(read())
    except convert.Malformed as error:
        return "Malformed", str(error)


def slow_read(conversion, raw, *args):
    msg_type = {convert.odometry_to_state: "nav_msgs/msg/Odometry", convert.msg_to_vehicle_odometry:
                "nav_msgs/msg/Odometry", convert.msg_to_stamped_estimate: "sensor_msgs/msg/JointState",
                convert.msg_to_sequence: "trajectory_msgs/msg/JointTrajectory",
                convert.msg_to_command: "geometry_msgs/msg/TwistStamped"}[conversion]
    return conversion(STORE.deserialize_cdr(raw, msg_type), *args)


# Values a sender might put there: sane ones near each field's use, and hostile ones.
FIELD = st.one_of(st.floats(-30.0, 30.0), st.sampled_from([0.0, -0.0, 1.0, -1.0, math.sqrt(0.5), 1e308]), ANY_FLOAT)
NANOSEC = st.one_of(st.integers(0, 999_999_999), st.sampled_from([10 ** 9, 2 ** 32 - 1]))


def with_nanosec(raw: bytes, offset: int, nanosec: int) -> bytes:
    data = bytearray(raw)
    struct.pack_into("<I", data, offset + 4, nanosec)
    return bytes(data)


def message_bytes(data):
    """(conversion, args, raw) of a message a layout writes, its stamps' nanosec maybe out of range,
    maybe with one byte changed anywhere."""
    kind = data.draw(st.sampled_from(["state", "odom", "estimate", "sequence", "command"]))
    model = data.draw(st.sampled_from(MODELS))
    if kind == "command":
        layout = convert._command_layout(3)
        # near the box of eqs. (2)-(3) (airspeed 25 +- 5 m/s, turn rate +- 0.4 rad/s) and hostile
        speed = data.draw(st.one_of(st.floats(15.0, 35.0), FIELD))
        raw = layout.serialize((data.draw(STAMPS),), [speed, data.draw(st.one_of(st.floats(-0.6, 0.6), FIELD))])
        conversion, args = convert.msg_to_command, (3, UavLimits(25.0, 5.0, 0.4))
    elif kind in ("state", "odom"):
        layout = convert._odometry_layout(3)
        raw = layout.serialize((data.draw(STAMPS),), data.draw(st.lists(FIELD, min_size=7, max_size=7)))
        conversion, args = ((convert.odometry_to_state, (3,)) if kind == "state"
                            else (convert.msg_to_vehicle_odometry, (3,)))
    elif kind == "estimate":
        layout = convert._estimate_layout(tuple(convert.state_names(model)), data.draw(st.booleans()))
        dim = model.dim
        covariance = np.eye(dim) * data.draw(st.floats(0.1, 100.0))
        values = np.concatenate((data.draw(st.lists(FIELD, min_size=dim, max_size=dim)), covariance.ravel()))
        if data.draw(st.booleans()):
            values[dim + data.draw(st.integers(0, dim * dim - 1))] = data.draw(FIELD)
        raw = layout.serialize((data.draw(STAMPS),), values)
        conversion, args = convert.msg_to_stamped_estimate, (model,)
    else:
        count = data.draw(st.integers(1, 12))
        layout = convert._sequence_layout(3, count)
        step = data.draw(st.sampled_from([500_000_000, 1, 10 ** 9]))
        offsets = [index * step for index in range(count)]
        if data.draw(st.booleans()):
            offsets[data.draw(st.integers(0, count - 1))] = data.draw(st.integers(-(10 ** 10), 10 ** 10))
        points = np.array(data.draw(st.lists(st.tuples(FIELD, FIELD), min_size=count, max_size=count)))
        rows = np.column_stack([points, np.full(count, float(data.draw(st.sampled_from([-1, 0, 1, 2])))),
                                np.full(count, data.draw(st.sampled_from([-1.0, 3.5, -2.0])))])
        raw = layout.serialize((data.draw(STAMPS), *offsets), rows.ravel())
        conversion, args = convert.msg_to_sequence, (3, data.draw(st.sampled_from([count, count + 1])))
    if data.draw(st.booleans()):
        raw = with_nanosec(raw, data.draw(st.sampled_from(layout.stamp_offsets)), data.draw(NANOSEC))
    if data.draw(st.integers(0, 3)) == 0:
        data_ = bytearray(raw)
        data_[data.draw(st.integers(0, len(raw) - 1))] ^= 1 << data.draw(st.integers(0, 7))
        raw = bytes(data_)
    return conversion, args, raw


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@settings(max_examples=400, deadline=None)
@given(st.data())
def test_reading_a_layouts_bytes_gives_what_deserializing_and_converting_gives(data):
    conversion, args, raw = message_bytes(data)
    fast = convert.FROM_BYTES[conversion]
    try:
        fast_outcome = fast(raw, *args)
    except convert.Malformed as error:
        fast_outcome = ("Malformed", str(error))
    if fast_outcome is None:                  # not the layout's bytes: the converter's path reads them
        return
    fast_outcome = fast_outcome if isinstance(fast_outcome[0], str) else bits(fast_outcome)
    try:
        slow_outcome = read_outcome(lambda: slow_read(conversion, raw, *args))
    except Exception as error:     # noqa: BLE001 - bytes rosbags cannot read are never the layout's
        pytest.fail(f"the layout read bytes rosbags refuses: {type(error).__name__}: {error}")
    assert fast_outcome == slow_outcome


@pytest.mark.parametrize("lateral", [math.nan, math.inf, -math.inf])
def test_a_state_with_a_non_finite_unused_field_is_refused_from_its_bytes_too(lateral):
    raw = convert._odometry_layout(2).serialize((10 ** 9,), (1.0, 2.0, 0.0, 1.0, 20.0, lateral, 0.0))
    expected = read_outcome(lambda: slow_read(convert.odometry_to_state, raw, 2))
    assert expected == ("Malformed", "non-finite UAV state")
    assert read_outcome(lambda: convert.FROM_BYTES[convert.odometry_to_state](raw, 2)) == expected


@pytest.mark.parametrize("conversion", [convert.odometry_to_state, convert.msg_to_vehicle_odometry])
def test_an_overflowing_field_warns_on_neither_path(conversion):
    """A quaternion of 1e200 is refused alike; read from the bytes it must not overflow in numpy
    (a RuntimeWarning, an exception out of the node's read under -W error) where floats do not."""
    import warnings

    raw = convert._odometry_layout(2).serialize((10 ** 9,), (1.0, 2.0, 1e200, 1.0, 20.0, 0.0, 0.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fast = read_outcome(lambda: convert.FROM_BYTES[conversion](raw, 2))
        assert fast == read_outcome(lambda: slow_read(conversion, raw, 2))
    assert fast[0] == "Malformed"


def test_a_sequence_of_no_points_is_left_to_the_converter():
    raw = convert._sequence_layout(2, 0).serialize((10 ** 9,), [])
    assert convert.FROM_BYTES[convert.msg_to_sequence](raw, 2, 0) is None
    assert read_outcome(lambda: slow_read(convert.msg_to_sequence, raw, 2, 0))[0] == "Malformed"


def test_the_layout_readers_take_their_own_bytes_and_no_others():
    state = np.array([100.0, -50.0, 0.4, 21.0, 0.02])
    raw = convert.state_serializer(2)(state, 3 * 10 ** 9)
    assert convert.FROM_BYTES[convert.odometry_to_state](raw, 2)[0] == 3 * 10 ** 9
    assert convert.FROM_BYTES[convert.odometry_to_state](raw, 5) is None          # another UAV's frame
    assert convert.FROM_BYTES[convert.odometry_to_state](raw + b"\0", 2) is None  # another length
    sequence = np.column_stack([np.full(10, 20.0), np.zeros(10)])
    tailed = serialize_message(convert.sequence_to_msg(sequence, 1, 10 ** 9, 500_000_000, 2))   # rclpy's tail
    assert convert.FROM_BYTES[convert.msg_to_sequence](tailed, 2, 10) is None
    assert convert.FROM_BYTES[convert.msg_to_sequence](
        convert.sequence_serializer(2)(sequence, 1, 10 ** 9, 500_000_000), 2, 10)[0] == 10 ** 9
    assert convert.FROM_BYTES[convert.msg_to_stamped_estimate](
        canonical(convert.no_estimate_msg(0)), ConstantVelocity()) is None


class _Decision:
    def __init__(self, mode, iterations, solve_time_s, safety_intervened):
        self.mode, self.iterations, self.solve_time_s = mode, iterations, solve_time_s
        self.safety_intervened = safety_intervened


class _Rejected:
    def __init__(self, measurements, reports):
        self.measurements, self.reports = measurements, reports


COUNTS = st.integers(0, 2 ** 40)
TRACKING = st.none() | st.fixed_dictionaries(
    {key: COUNTS for key in convert.TRACKING_KEYS}).flatmap(
    lambda counts: st.lists(ANY_FLOAT, max_size=4).map(lambda times: {**counts, "reacquisition_times": times}))


@settings(max_examples=150, deadline=None)
@given(st.one_of(st.text(max_size=12), st.sampled_from(["\x00", "a\x00b", "mpc\x00\x00"])), st.integers(0, 20000),
       ANY_FLOAT, st.booleans(), COUNTS, COUNTS, COUNTS, STAMPS, st.integers(1, 50), TRACKING)
def test_step_report_bytes_are_the_message(mode, iterations, solve_time, intervened, measurements, reports, dropped,
                                           stamp_ns, uav_id, tracking):
    """The step report's strings change length, so rosbags writes its bytes: the same as rclpy's
    serialization of :func:`convert.diagnostics_msg` (any text, a NUL in it too, which ends an
    rclpy string; float reprs; stamps after 2038)."""
    arguments = (uav_id, _Decision(mode, iterations, solve_time, intervened), _Rejected(measurements, reports),
                 dropped, stamp_ns, tracking)
    assert outcome(lambda: convert.diagnostics_bytes(*arguments)) == outcome(
        lambda: convert.diagnostics_msg(*arguments))
