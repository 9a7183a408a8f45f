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
# one per value, and stamps no clock gives. Each must occur exactly once in the template.
_MARKER_BITS = 0x7FF8_5A3C_0000_0000
_SEC_MARK, _NANOSEC_MARK = 0x2A5C_3E17, 0x1B2D_3C4E


def _marker(index: int) -> float:
    return struct.unpack("<d", struct.pack("<Q", _MARKER_BITS + 97 * index + 13))[0]


def _marker_stamp_ns(index: int) -> int:
    return (_SEC_MARK + 31 * index) * 1_000_000_000 + _NANOSEC_MARK


class Layout:
    """The CDR bytes of the messages ``build(stamps_ns, values)`` makes, ``stamps_ns`` a tuple of
    ``stamps`` integer nanoseconds, each put in a ``builtin_interfaces/Time`` field, and ``values``
    ``count`` floats, each put verbatim in a float64 field: :meth:`serialize`, for any stamps and
    values. ``build`` must give the same shape whatever they are (what differs with them, e.g. an
    array's length, is another layout)."""

    def __init__(self, build, count: int, stamps: int = 1):
        from rclpy.serialization import serialize_message

        from .topics import type_name, typestore

        msg = build(tuple(_marker_stamp_ns(i) for i in range(stamps)), [_marker(i) for i in range(count)])
        raw = serialize_message(msg)
        store, name = typestore(), type_name(type(msg))
        definition = store.get_msgdef(name)
        # serialize_message leaves its buffer's unused tail, and its alignment padding holds whatever
        # the buffer held: rosbags writes the same message again, padding zeroed, tail cut.
        end = 4 + definition.deserialize_cdr_le(raw[4:], 0, definition.cls, store)[1]
        self.template = bytes(store.serialize_cdr(store.deserialize_cdr(raw[:end], name), name))
        if self.template[:2] != b"\x00\x01":
            raise ValueError(f"{type(msg).__name__}: not little-endian CDR")
        what = type(msg).__name__
        self.slots = self._find([struct.pack("<d", _marker(i)) for i in range(count)], 8, what, "value")
        # Time is (int32 sec, uint32 nanosec), 4-aligned: its index in 32-bit words.
        self.stamp_slots = self._find([struct.pack("<iI", *divmod(_marker_stamp_ns(i), 1_000_000_000))
                                       for i in range(stamps)], 4, what, "stamp")
        self.count, self.stamps = count, stamps
        self.stamp_offsets = (4 + 4 * self.stamp_slots).tolist()
        variable = np.zeros(len(self.template), dtype=bool)      # the bytes serialize writes
        for first in (4 + 8 * self.slots).tolist():
            variable[first: first + 8] = True
        for first in self.stamp_offsets:
            variable[first: first + 8] = True
        self.fixed = np.flatnonzero(~variable)
        self.fixed_bytes = np.frombuffer(self.template, dtype=np.uint8)[self.fixed].tobytes()

    def _find(self, marks, size, what, kind) -> np.ndarray:
        """Each mark's index in ``size``-byte words after the 4-byte encapsulation header."""
        slots = np.empty(len(marks), dtype=np.intp)
        for i, mark in enumerate(marks):
            at = self.template.find(mark)
            if at < 0 or self.template.find(mark, at + 1) >= 0 or (at - 4) % size:
                raise ValueError(f"{what}: {kind} {i} is not in exactly one aligned field of its own")
            slots[i] = (at - 4) // size
        return slots

    def serialize(self, stamps_ns, values) -> bytes:
        """The bytes of ``build(stamps_ns, values)``, as rclpy serializes it (a stamp after 2038 too:
        rclpy keeps the low 32 bits of its seconds). ValueError if the number of stamps is not the
        layout's, or a stamp's seconds are beyond int64 (on which rclpy fails too)."""
        buffer = bytearray(self.template)
        if len(stamps_ns) != self.stamps:
            raise ValueError(f"{len(stamps_ns)} stamps for a layout of {self.stamps}")
        for offset, stamp_ns in zip(self.stamp_offsets, stamps_ns):
            struct.pack_into("<iI", buffer, offset, *ros_time_fields(stamp_ns))
        if self.count:
            fields = np.frombuffer(buffer, dtype="<f8", offset=4, count=(len(buffer) - 4) // 8)
            fields[self.slots] = values
        return bytes(buffer)

    def read(self, raw: bytes):
        """``(stamps, values)`` of bytes this layout writes, whatever their stamps and values:
        each stamp's (sec, nanosec) as the message holds them, and the values (a float64 array,
        bit for bit); None for any other bytes (another length, string, array length or constant,
        or padding that is not zero: the message then takes the converter's own path)."""
        if len(raw) != len(self.template) or \
                np.frombuffer(raw, dtype=np.uint8)[self.fixed].tobytes() != self.fixed_bytes:
            return None
        stamps = [struct.unpack_from("<iI", raw, offset) for offset in self.stamp_offsets]
        values = np.frombuffer(raw, dtype="<f8", offset=4, count=(len(raw) - 4) // 8)[self.slots] \
            if self.count else np.empty(0)
        return stamps, values.astype(float, copy=False)      # native float64, a copy (fancy indexing)


def ros_time_fields(stamp_ns: int) -> tuple[int, int]:
    """(sec, nanosec) of a ``builtin_interfaces/Time`` as rclpy serializes ``stamp_ns``: it keeps the
    low 32 bits of the seconds (a stamp after 2038 wraps), and fails beyond int64 (ValueError here)."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    if not -(2 ** 63) <= sec < 2 ** 63:
        raise ValueError(f"stamp {stamp_ns} ns is not a ROS time")
    return (sec + 2 ** 31) % 2 ** 32 - 2 ** 31, nanosec


class Layouts:
    """A :class:`Layout` per shape, made on first use: ``build_for(key)`` gives the ``Layout``
    arguments (``build, count[, stamps]``) of the shape ``key``."""

    def __init__(self, build_for):
        self.build_for, self.layouts = build_for, {}

    def get(self, key) -> Layout:
        layout = self.layouts.get(key)
        if layout is None:
            layout = self.layouts[key] = Layout(*self.build_for(key))
        return layout
