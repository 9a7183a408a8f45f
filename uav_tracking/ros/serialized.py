"""The bytes rclpy would publish for a message, built without building the message.

``Publisher.publish(msg)`` converts every field of a Python message to C before it serializes:
40-72 us for a 10-point ``JointTrajectory`` here, against 4-6 us for ``Publisher.publish(bytes)``,
which hands the bytes to the rmw as they are (``publish_raw``). Most messages a node publishes
each step have one shape (the same strings, the same array lengths) and differ only in their
stamp and some float64 fields, so :class:`Layout` serializes one message of that shape once,
with rclpy, a distinct marker in each such field, and from then on copies those bytes and writes
the numbers where the markers were. The converters of :mod:`uav_tracking.ros.convert` stay the
one definition of every message: a layout is made from the converter's own builder, and the tests
hold its bytes to rclpy's for the same values, sign bits, NaN and infinities included
(``test_serialized.py``).
"""
from __future__ import annotations

import struct

import numpy as np

# Markers: float64 bit patterns no real field of these messages holds (a quiet NaN with a payload),
# one per value, and a stamp that no clock gives. Each must occur exactly once in the template.
_MARKER_BITS = 0x7FF8_5A3C_0000_0000
_SEC_MARK, _NANOSEC_MARK = 0x2A5C_3E17, 0x1B2D_3C4E


def _marker(index: int) -> float:
    return struct.unpack("<d", struct.pack("<Q", _MARKER_BITS + 97 * index + 13))[0]


def _marker_stamp_ns() -> int:
    return _SEC_MARK * 1_000_000_000 + _NANOSEC_MARK


class Layout:
    """The CDR bytes of the messages ``build(stamp_ns, values)`` makes (``values`` a sequence of
    ``count`` floats, each put verbatim in a float64 field; the header stamp from ``stamp_ns``),
    for any values: :meth:`serialize`. ``build`` must give the same shape whatever the values
    (what differs with them, e.g. an array's length, is a different layout)."""

    def __init__(self, build, count: int):
        from rclpy.serialization import serialize_message

        from .topics import type_name, typestore

        msg = build(_marker_stamp_ns(), [_marker(i) for i in range(count)])
        raw = serialize_message(msg)
        store, name = typestore(), type_name(type(msg))
        definition = store.get_msgdef(name)
        # serialize_message leaves its buffer's unused tail, and its alignment padding holds whatever
        # the buffer held: rosbags writes the same message again, padding zeroed, tail cut.
        end = 4 + definition.deserialize_cdr_le(raw[4:], 0, definition.cls, store)[1]
        self.template = bytes(store.serialize_cdr(store.deserialize_cdr(raw[:end], name), name))
        if self.template[:2] != b"\x00\x01" or struct.unpack_from("<iI", self.template, 4) != (_SEC_MARK, _NANOSEC_MARK):
            raise ValueError(f"{type(msg).__name__}: not little-endian CDR with the header stamp first")
        self.slots = np.empty(count, dtype=np.intp)        # float64 index (after the 4-byte header)
        for i in range(count):
            mark = struct.pack("<d", _marker(i))
            at = self.template.find(mark)
            if at < 0 or self.template.find(mark, at + 1) >= 0 or (at - 4) % 8:
                raise ValueError(f"{type(msg).__name__}: value {i} is not in exactly one aligned float64 field")
            self.slots[i] = (at - 4) // 8
        self.msg_type, self.count = type(msg), count

    def serialize(self, stamp_ns: int, values) -> bytes:
        """The bytes of ``build(stamp_ns, values)``, as rclpy serializes it. ValueError if the
        stamp is not a ROS time (seconds outside int32) or there are not ``count`` values."""
        buffer = bytearray(self.template)
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        try:
            struct.pack_into("<iI", buffer, 4, sec, nanosec)
        except struct.error:
            raise ValueError(f"stamp {stamp_ns} ns is not a ROS time") from None
        if self.count:
            fields = np.frombuffer(buffer, dtype="<f8", offset=4, count=(len(buffer) - 4) // 8)
            fields[self.slots] = values
        return bytes(buffer)


class Layouts:
    """A :class:`Layout` per shape, made on first use: ``shape_of(*args)`` gives the key, and
    ``build_for(key)`` the ``(build, count)`` of that shape."""

    def __init__(self, build_for):
        self.build_for, self.layouts = build_for, {}

    def get(self, key) -> Layout:
        layout = self.layouts.get(key)
        if layout is None:
            layout = self.layouts[key] = Layout(*self.build_for(key))
        return layout
