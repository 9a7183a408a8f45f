"""What crosses the wire between UAVs, as pure functions shared by both runners.

The ROS messages carry every float64 exactly, except the heading of a UAV state, which travels
as a yaw quaternion (nav_msgs/Odometry, REP 103). The in-process simulator passes neighbour states
through :func:`transmitted_state` so that both runners feed the agents bit-identical numbers.
Stamps are integer nanoseconds on the wire; :func:`step_stamp_ns` and :func:`seconds` give both
runners the same float times.
"""
from __future__ import annotations

import math
import struct

import numpy as np

from .kinematics import HEADING


def heading_to_quaternion(heading: float) -> tuple[float, float]:
    """(z, w) of the yaw-only unit quaternion for ``heading`` (rad, ENU, counter-clockwise from east)."""
    return math.sin(0.5 * heading), math.cos(0.5 * heading)


def quaternion_to_heading(z: float, w: float) -> float:
    """Heading in [-pi, pi] of a yaw-only quaternion (x = y = 0)."""
    return 2.0 * math.atan2(z, w) if w >= 0.0 else 2.0 * math.atan2(-z, -w)


def planar_motion(quaternion, linear, angular):
    """(heading, (u, v), yaw rate) of a vehicle's attitude quaternion (x, y, z, w; unit, body to
    ENU) and its body-frame twist (``linear``, ``angular``: x, y, z, REP 103 FLU): the planar
    model's heading, the ground velocity along the heading and to its left, and the heading's rate.

    A yaw-only attitude (x = y = 0, what ``vehicle_sim`` publishes) is read as it is written:
    (u, v) = (linear x, y), the yaw rate = angular z, bit for bit. A banked or pitched one (a real
    fixed wing turns banked) by the full rotation R (q normalised first): the heading is the
    horizontal direction of the body's plane of symmetry (x-z), atan2(-R01, R11), which is the
    direction of the air velocity in level flight without sideslip whatever the bank and the
    angle of attack (the nose's direction, the Euler yaw, is off by about alpha sin(phi)); its rate
    follows from dR/dt = R [omega]x; (u, v) is the body velocity turned into ENU, its horizontal
    part along that heading. ValueError when the plane of symmetry is within 1e-6 of horizontal
    (banked 90 degrees: no heading), or linear z or angular x, which it then uses, is not finite."""
    x, y, z, w = quaternion
    if x == 0.0 and y == 0.0:
        return quaternion_to_heading(z, w), (linear[0], linear[1]), angular[2]
    if not (math.isfinite(linear[2]) and math.isfinite(angular[0])):
        raise ValueError("a banked or pitched attitude needs a finite twist.linear.z and angular.x")
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    # The first two rows of R (Hamilton, body -> ENU).
    r00, r01, r02 = 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)
    r10, r11, r12 = 2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)
    ahead_x, ahead_y = r11, -r01              # the body y axis's horizontal part, turned -90 degrees
    squared = ahead_x * ahead_x + ahead_y * ahead_y
    if squared < 1e-12:
        raise ValueError("the attitude is banked 90 degrees (its plane of symmetry is horizontal): it has no heading")
    heading = math.atan2(ahead_y, ahead_x)
    p, _, r = angular                         # d(R e_y)/dt = R (omega x e_y) = -r R e_x + p R e_z
    rate_x, rate_y = -r * r10 + p * r12, -(-r * r00 + p * r02)
    yaw_rate = (ahead_x * rate_y - ahead_y * rate_x) / squared
    vx, vy, vz = linear
    east = r00 * vx + r01 * vy + r02 * vz
    north = r10 * vx + r11 * vy + r12 * vz
    cos_h, sin_h = math.cos(heading), math.sin(heading)
    return heading, (cos_h * east + sin_h * north, -sin_h * east + cos_h * north), yaw_rate


def transmitted_heading(heading: float) -> float:
    return quaternion_to_heading(*heading_to_quaternion(heading))


def transmitted_state(state: np.ndarray) -> np.ndarray:
    """A UAV state as a neighbour receives it (heading through the quaternion)."""
    out = np.array(state, dtype=float)
    out[HEADING] = transmitted_heading(float(out[HEADING]))
    return out


# What a UAV's pose and motion can be on the wire (a larger finite value is a fault, not a vehicle:
# 1e308 m/s of drift made the wind estimate 1e308, then NaN with its opposite): within 10 000 km
# of the local frame's origin, 1000 m/s (the bound on a target's speed), a turn a second.
MAX_POSITION_M = 1e7
MAX_SPEED = 1000.0
MAX_TURN_RATE = 2.0 * math.pi


def beyond_any_vehicle(position, velocity, turn_rate) -> str | None:
    """Why a pose and motion (m, m/s, rad/s) are no vehicle's; None if they may be."""
    if max(abs(position[0]), abs(position[1])) > MAX_POSITION_M:
        return f"a position beyond {MAX_POSITION_M:g} m"
    if math.hypot(*velocity) > MAX_SPEED:
        return f"a speed above {MAX_SPEED:g} m/s"
    if abs(turn_rate) > MAX_TURN_RATE:
        return f"a turn rate above {MAX_TURN_RATE:.3g} rad/s"
    return None


def nanoseconds(duration_s: float) -> int:
    """Seconds as the nearest integer nanoseconds (the wire's stamps and durations)."""
    return int(round(duration_s * 1e9))


def step_stamp_ns(step: int, time_step: float) -> int:
    """t_k in integer nanoseconds."""
    return int(step) * nanoseconds(time_step)


def stamp_to_ns(sec: int, nanosec: int) -> int:
    """A stamp or duration on the wire (builtin_interfaces Time or Duration: int32 ``sec``, uint32
    ``nanosec``) as integer nanoseconds; ValueError unless ``0 <= nanosec < 1e9``. The one rule for
    every stamp a node takes: a nanosec of 1e9 or more is no normalized time (2**32 - 1 read as
    sec + nanosec is 4.3 s later than its sec says, and rclpy's Time refuses it)."""
    if not 0 <= int(nanosec) < 1_000_000_000:
        raise ValueError(f"stamp nanosec {int(nanosec)} is not in [0, 1e9)")
    return int(sec) * 1_000_000_000 + int(nanosec)


def header_stamp_ns(raw: bytes) -> int | None:
    """The header stamp (ns) of a serialized message that starts with a ``std_msgs/Header``
    (``JointTrajectory``, ``DiagnosticArray``, ...), read from the CDR bytes without
    deserializing: the 4-byte encapsulation (its second byte 1 for little-endian), then int32 sec
    and uint32 nanosec. None if too short, not CDR, or not a stamp by :func:`stamp_to_ns`'s rule."""
    if len(raw) < 12 or raw[0] != 0 or raw[1] not in (0, 1):
        return None
    sec, nanosec = struct.unpack_from("<iI" if raw[1] == 1 else ">iI", raw, 4)
    return sec * 1_000_000_000 + nanosec if nanosec < 1_000_000_000 else None


# A scan holds the target's detection (the scenario has one target) and its radar's clutter, a
# Poisson count of mean ``clutter_rate`` (core/radar.py RadarModel): no scan the radar model can
# produce holds more than the mean plus ten standard deviations plus ten (at the scenario's largest
# rate, 100 per scan, 211 detections, a chance below 1e-15 per scan). A real radar's driver reports
# every return above its threshold, which its clutter model does not bound: a few hundred in
# clutter. So the bound is at least REAL_RADAR_RETURNS, 1000, which the tracker scores in about
# 4 ms; a larger scan is a fault or an attack (1e5 detections stalled a uav_node for 2-3 s).
TARGETS = 1
REAL_RADAR_RETURNS = 1000


def max_scan_detections(clutter_rate: float) -> int:
    """The most detections a plausible scan of a radar with this clutter rate holds (see above)."""
    rate = max(0.0, float(clutter_rate))
    return max(TARGETS + math.ceil(rate + 10.0 * math.sqrt(rate)) + 10, REAL_RADAR_RETURNS)


def seconds(stamp_ns: int) -> float:
    """Integer nanoseconds as the nearest float of seconds (exact division: 123 s is 123.0, not the
    123.00000000000001 of ``ns * 1e-9``; Python's int / int is correctly rounded)."""
    return int(stamp_ns) / 1_000_000_000


class MissionOrigin:
    """Where the mission's t = 0 lies on a node's clock, ``start_ns`` (integer nanoseconds).

    The scenario's times (a UAV's loss, a link outage, the wind's gusts, the radar's phase) count
    from the mission's start: on sim time the clock's 0, on wall time an agreed epoch instant, the
    same for every node of the mission (:func:`wall_time_origin_ns` when none is agreed).
    """

    def __init__(self, start_ns: int = 0):
        self.start_ns = int(start_ns)

    def since_start(self, stamp_ns: int) -> int:
        """``stamp_ns`` on the mission's time (ns since its start; negative before it)."""
        return int(stamp_ns) - self.start_ns

    def stamp_at(self, mission_ns: int) -> int:
        """A mission time (ns since the start) as a stamp on the node clock."""
        return self.start_ns + int(mission_ns)


def wall_time_origin_ns(now_ns: int, time_step_ns: int) -> int:
    """A mission's t = 0 on wall time when none was agreed: ``now_ns`` floored to a multiple of
    both a whole second and the time step, so that nodes started within one such period agree, and
    nodes that do not still agree on the step grid (their stamps differ by whole steps)."""
    period = math.lcm(1_000_000_000, int(time_step_ns))
    return int(now_ns) - int(now_ns) % period


class StampGuard:
    """Which message stamps a node takes. A stamp from the future would stay the newest for ever
    (a UAV's state, the command in force, a buffer that keeps its newest entries), so: in
    lockstep, where stamps are the mission's steps, none after its last step; in real time none
    more than ``ahead_ns`` ahead of the node's clock (once it has one: on sim time it reads 0
    until the first /clock)."""

    def __init__(self, lockstep: bool, end_ns: int, ahead_ns: int):
        self.lockstep, self.end_ns, self.ahead_ns = lockstep, int(end_ns), int(ahead_ns)

    def refusal(self, stamp_ns: int, now_ns: int) -> str | None:
        """Why ``stamp_ns`` is refused when the node clock reads ``now_ns`` (None: it is taken)."""
        if self.lockstep:
            return f"stamp after the mission's last step ({seconds(self.end_ns):g} s)" if stamp_ns > self.end_ns else None
        if now_ns > 0 and stamp_ns > now_ns + self.ahead_ns:
            return f"stamp {seconds(stamp_ns - now_ns):.3g} s ahead of this node's clock"
        return None
