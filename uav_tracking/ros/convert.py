"""Message <-> core conversions. Incoming conversions raise :class:`Malformed` on bad input.

Over 400 lines because it holds every message's conversion both ways, each rule in one place.

Frames are ENU (REP 103): ``map`` for the world, ``uav<N>/base_link`` for a UAV body.
Encodings (the README's topic contract):

- Vehicle odometry ``odom``, ``nav_msgs/Odometry`` (REP 105): pose in ``map`` (x, y, the
  attitude quaternion; a banked one read by its full rotation, ``core.wire.planar_motion``),
  twist in ``uav<N>/base_link``: the ground velocity along the body x and y axes, angular.z =
  turn rate.
- Command ``cmd_vel``, ``geometry_msgs/TwistStamped`` in ``uav<N>/base_link``: linear.x = the
  commanded airspeed u_v, angular.z = the commanded turn rate u_omega (eqs. 2-3).
- UAV state (what a UAV tells its team), ``nav_msgs/Odometry``: pose.position (x, y), yaw
  quaternion = heading, twist.linear.x = airspeed (its own estimate), twist.angular.z = turn rate.
- Target truth, ``nav_msgs/Odometry``: pose.position, twist.linear = velocity (world frame).
- Radar scan, ``sensor_msgs/JointState`` used as a stamped named vector, one message per scan,
  stamped at the sensing time (not the delivery time), frame ``uav<N>/base_link``: name = [range,
  bearing] repeated once per detection, position = [rho_1, beta_1, rho_2, beta_2, ...] (m, rad; the
  bearing relative to the body x-axis, counter-clockwise (REP 103): eq. 4's beta minus the heading). A scan that detected nothing is a message with empty name and position, so a
  receiver knows the scan is complete. effort = one entry per detection, 1.0 for the target and
  0.0 for clutter, filled only by the simulated radar (this ground truth serves only to count the
  false detections the tracker used); a real radar leaves it empty.
- Target estimate, ``sensor_msgs/JointState``: name = the state components (x, vx, [ax,] y, vy, [ay]),
  position = mean, effort = covariance row-major (n*n). Lossless: fusion needs the full covariance.
  velocity = [1.0] for a tentative estimate (a track not yet confirmed by M-of-N initiation: a
  neighbour fuses it only where another estimate corroborates it), [] for a confirmed one.
  "No estimate at this stamp" is a JointState with empty name, position, effort and velocity.
- Diagnostics, ``diagnostic_msgs/DiagnosticArray``: one status per step with key-values (see
  :func:`diagnostics_msg`), among them ``safety_intervened`` and the tracker's running counts.
- Control sequence, ``trajectory_msgs/JointTrajectory``: joints speed, turn_rate, orbit_direction,
  orbit_claim_time; one point per step with time_from_start = l*Ts; orbit_direction is -1, 0 (none
  yet) or +1, orbit_claim_time the time (s) it was first claimed, -1 with none.
"""
from __future__ import annotations

import functools
import math

from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from ..core.estimation import TargetEstimate, is_valid_estimate
from ..core.vehicle import Odometry as VehicleOdometry
from ..core.wire import (MAX_SPEED, MAX_TURN_RATE, beyond_any_vehicle, heading_to_quaternion, planar_motion,
                         quaternion_to_heading, seconds, stamp_to_ns)
from .serialized import Layout, Layouts, ros_time_fields

WORLD_FRAME = "map"
MEASUREMENT_NAMES = ["range", "bearing"]
SEQUENCE_JOINTS = ["speed", "turn_rate", "orbit_direction", "orbit_claim_time"]


class Malformed(ValueError):
    """An incoming message that cannot be used (the reason is the message)."""


def to_time(stamp_ns: int) -> Time:
    return Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))


def to_ns(stamp) -> int:
    """A Time or Duration as integer nanoseconds; Malformed if its nanosec is not in [0, 1e9)
    (:func:`~uav_tracking.core.wire.stamp_to_ns`, the rule for every stamp a node takes)."""
    return _ns(stamp.sec, stamp.nanosec)


def _ns(sec: int, nanosec: int) -> int:
    try:
        return stamp_to_ns(sec, nanosec)
    except ValueError as error:
        raise Malformed(str(error)) from None


def _finite(values, what: str) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if not np.isfinite(array).all():
        raise Malformed(f"non-finite {what}")
    return array


def _all_finite(msg: Odometry, what: str) -> None:
    """Malformed unless every number of an Odometry is finite, the ones this encoding does not
    use (position.z, the covariances, ...) too: a non-finite field is a broken sender."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    linear, angular = msg.twist.twist.linear, msg.twist.twist.angular
    _finite([p.x, p.y, p.z, q.x, q.y, q.z, q.w, linear.x, linear.y, linear.z, angular.x, angular.y, angular.z], what)
    _finite(msg.pose.covariance, f"{what} pose covariance")
    _finite(msg.twist.covariance, f"{what} twist covariance")


# -- UAV state -------------------------------------------------------------------------------
def _odometry(stamp_ns: int, child_frame_id: str, fields) -> Odometry:
    """An Odometry in ``map`` of ``fields`` = (x, y, yaw quaternion z, w, twist linear x, y,
    angular z), the rest zero: the one builder of a UAV state's and a vehicle's odometry."""
    msg = Odometry()
    msg.header.stamp = to_time(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    msg.child_frame_id = child_frame_id
    x, y, qz, qw, vx, vy, wz = fields
    msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = qz, qw
    msg.twist.twist.linear.x, msg.twist.twist.linear.y = vx, vy
    msg.twist.twist.angular.z = wz
    return msg


def _state_fields(state) -> tuple:
    """The :func:`_odometry` fields of a UAV state [x, y, heading, airspeed, turn rate]."""
    z, w = heading_to_quaternion(float(state[2]))
    return float(state[0]), float(state[1]), z, w, float(state[3]), 0.0, float(state[4])


def state_to_odometry(state, stamp_ns: int, uav_id: int) -> Odometry:
    return _odometry(stamp_ns, f"uav{uav_id}/base_link", _state_fields(state))


def _physical(position, velocity, turn_rate, what: str) -> None:
    reason = beyond_any_vehicle(position, velocity, turn_rate)
    if reason is not None:
        raise Malformed(f"{what}: {reason}")


def odometry_to_state(msg: Odometry, uav_id: int | None = None) -> tuple[int, np.ndarray]:
    """(stamp ns, [x, y, heading, airspeed, turn rate]) of a UAV state; with ``uav_id`` it must
    name that UAV as its sender (``child_frame_id``)."""
    if uav_id is not None and msg.child_frame_id != f"uav{uav_id}/base_link":
        raise Malformed(f"unknown UAV id in frame {msg.child_frame_id[:100]!r}, expected 'uav{uav_id}/base_link'")
    if msg.header.frame_id != WORLD_FRAME:
        raise Malformed(f"UAV state in frame {msg.header.frame_id[:100]!r}, expected {WORLD_FRAME!r}")
    _all_finite(msg, "UAV state")
    q, twist = msg.pose.pose.orientation, msg.twist.twist
    state = _state_of(msg.pose.pose.position.x, msg.pose.pose.position.y, q.x, q.y, q.z, q.w,
                      twist.linear.x, twist.angular.z)
    return to_ns(msg.header.stamp), state


def _state_of(x, y, qx, qy, qz, qw, airspeed, turn_rate) -> np.ndarray:
    """[x, y, heading, airspeed, turn rate] of a UAV state's fields (its message or its bytes)."""
    values = _finite([x, y, qz, qw, airspeed, turn_rate], "UAV state")
    _physical(values[:2], (values[4], 0.0), values[5], "UAV state")
    if abs(qz * qz + qw * qw - 1.0) > 1e-6 or qx != 0.0 or qy != 0.0:
        raise Malformed("orientation is not a unit yaw quaternion")
    heading = quaternion_to_heading(values[2], values[3])
    return np.array([values[0], values[1], heading, values[4], values[5]])


def _state_from_bytes(raw: bytes, uav_id: int | None = None):
    """:func:`odometry_to_state` of the bytes of UAV ``uav_id``'s own layout; None for others."""
    read = None if uav_id is None else _odometry_layout(uav_id).read(raw)
    if read is None:
        return None
    (stamp,), fields = read
    _finite(fields, "UAV state")              # as _all_finite: the layout's other fields are 0
    x, y, qz, qw, airspeed, _, turn_rate = fields.tolist()      # Python floats, as a message's
    state = _state_of(x, y, 0.0, 0.0, qz, qw, airspeed, turn_rate)
    return _ns(*stamp), state


# -- the vehicle interface: odom and cmd_vel ---------------------------------------------------
def _vehicle_fields(state, wind) -> tuple:
    from ..core.vehicle import body_velocity

    fields = _state_fields(state)          # the same pose; the twist is the ground's
    return (*fields[:4], *(float(v) for v in body_velocity(state, wind)), fields[6])


def vehicle_odometry_msg(state, wind, stamp_ns: int, uav_id: int) -> Odometry:
    """A vehicle's ``odom`` (REP 105): pose in ``map`` (ENU; the true heading as a yaw
    quaternion), twist in ``uav<N>/base_link``: the ground velocity along the body axes
    (:func:`~uav_tracking.core.vehicle.body_velocity`) and the turn rate."""
    return _odometry(stamp_ns, f"uav{uav_id}/base_link", _vehicle_fields(state, wind))


def msg_to_vehicle_odometry(msg: Odometry, uav_id: int):
    """(stamp ns, :class:`~uav_tracking.core.vehicle.Odometry`) of UAV ``uav_id``'s ``odom``."""
    if msg.header.frame_id != WORLD_FRAME or msg.child_frame_id != f"uav{uav_id}/base_link":
        raise Malformed(f"odometry frames {msg.header.frame_id!r} -> {msg.child_frame_id!r}, expected "
                        f"{WORLD_FRAME!r} -> 'uav{uav_id}/base_link'")
    # Only the fields used are checked: a flight-controller bridge copies MAVLink's ODOMETRY, whose
    # unknown covariance is NaN, and may have no altitude (the team's states are held to all finite).
    q, linear, angular = msg.pose.pose.orientation, msg.twist.twist.linear, msg.twist.twist.angular
    return _vehicle_odometry_of(lambda: to_ns(msg.header.stamp), msg.pose.pose.position.x, msg.pose.pose.position.y,
                                (q.x, q.y, q.z, q.w), (linear.x, linear.y, linear.z), (angular.x, angular.y, angular.z))


def _vehicle_odometry_of(stamp_ns_of, x, y, q, linear, angular):
    """(stamp ns, :class:`~uav_tracking.core.vehicle.Odometry`) of an ``odom``'s fields (its
    message or its bytes); ``stamp_ns_of()`` reads the stamp, last, as a message's is read."""
    values = _finite([x, y, *q, linear[0], linear[1], angular[2]], "odometry")
    if abs(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3] - 1.0) > 1e-6:
        raise Malformed("orientation is not a unit quaternion")
    try:
        heading, velocity, yaw_rate = planar_motion(q, linear, angular)
    except ValueError as error:
        raise Malformed(f"odometry: {error}") from None
    _physical(values[:2], velocity, yaw_rate, "odometry")
    stamp_ns = stamp_ns_of()
    return stamp_ns, VehicleOdometry(seconds(stamp_ns), (values[0], values[1]), heading, velocity, yaw_rate)


def _vehicle_odometry_from_bytes(raw: bytes, uav_id: int):
    """:func:`msg_to_vehicle_odometry` of the bytes of UAV ``uav_id``'s own layout; None for others."""
    read = _odometry_layout(uav_id).read(raw)
    if read is None:
        return None
    (stamp,), fields = read
    x, y, qz, qw, forward, left, yaw_rate = fields.tolist()     # Python floats, as a message's
    return _vehicle_odometry_of(lambda: _ns(*stamp), x, y, (0.0, 0.0, qz, qw), (forward, left, 0.0), (0.0, 0.0, yaw_rate))


def command_msg(command, stamp_ns: int, uav_id: int) -> TwistStamped:
    """``cmd_vel`` (frame ``uav<N>/base_link``): linear.x = airspeed u_v, angular.z = turn rate u_omega."""
    return _command(stamp_ns, f"uav{uav_id}/base_link", (float(command[0]), float(command[1])))


def _command(stamp_ns: int, frame_id: str, fields) -> TwistStamped:
    msg = TwistStamped()
    msg.header.stamp = to_time(stamp_ns)
    msg.header.frame_id = frame_id
    msg.twist.linear.x, msg.twist.angular.z = fields
    return msg


def msg_to_command(msg: TwistStamped, uav_id: int, limits) -> tuple[int, np.ndarray]:
    """(stamp ns, [u_v, u_omega]) of a ``cmd_vel``; Malformed unless finite, in UAV ``uav_id``'s
    body frame, with no other component, and within eqs. (2)-(3)."""
    if msg.header.frame_id != f"uav{uav_id}/base_link":
        raise Malformed(f"frame {msg.header.frame_id!r}, expected 'uav{uav_id}/base_link'")
    t = msg.twist
    return _command_of(lambda: to_ns(msg.header.stamp),
                       [t.linear.x, t.angular.z, t.linear.y, t.linear.z, t.angular.x, t.angular.y], limits)


def _command_of(stamp_ns, fields, limits) -> tuple[int, np.ndarray]:
    """:func:`msg_to_command` of a command's fields (its message or its bytes): linear.x, angular.z,
    then the four that must be 0; ``stamp_ns()`` gives the stamp (Malformed last, as before)."""
    values = _finite(fields, "command")
    if (values[2:] != 0.0).any():
        raise Malformed("a fixed-wing command has only linear.x (airspeed) and angular.z (turn rate)")
    command = values[:2]
    if not limits.within(command):
        raise Malformed(f"command {command.tolist()} outside eqs. (2)-(3)")
    return stamp_ns(), command


def _command_from_bytes(raw: bytes, uav_id: int, limits):
    """:func:`msg_to_command` of the bytes of UAV ``uav_id``'s own layout; None for others."""
    read = _command_layout(uav_id).read(raw)
    if read is None:
        return None
    (stamp,), fields = read
    speed, turn_rate = fields.tolist()          # Python floats, as a message's
    return _command_of(lambda: _ns(*stamp), [speed, turn_rate, 0.0, 0.0, 0.0, 0.0], limits)


# -- target truth -----------------------------------------------------------------------------
def truth_to_odometry(position, velocity, stamp_ns: int) -> Odometry:
    msg = Odometry()
    msg.header.stamp = to_time(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    msg.child_frame_id = "target"
    msg.pose.pose.position.x = float(position[0])
    msg.pose.pose.position.y = float(position[1])
    msg.pose.pose.orientation.w = 1.0
    msg.twist.twist.linear.x = float(velocity[0])
    msg.twist.twist.linear.y = float(velocity[1])
    return msg


def odometry_to_truth(msg: Odometry):
    _all_finite(msg, "target truth")
    values = _finite([msg.pose.pose.position.x, msg.pose.pose.position.y,
                      msg.twist.twist.linear.x, msg.twist.twist.linear.y], "target truth")
    _physical(values[:2], values[2:], 0.0, "target truth")    # a target at 1e308 m: RMSE inf in analyze
    return to_ns(msg.header.stamp), values[:2], values[2:]


# -- radar measurement ------------------------------------------------------------------------
def _measurement_fields(detections, labels):
    """(the position values, the effort values or None) of a scan's JointState."""
    rows = np.asarray(detections, dtype=float).reshape(-1, 2)
    if labels is None:
        return rows.ravel(), None
    labels = np.asarray(labels, dtype=bool).reshape(-1)
    if labels.shape != (len(rows),):
        raise ValueError(f"{len(labels)} labels for {len(rows)} detections")
    return rows.ravel(), np.where(labels, 1.0, 0.0)


def _measurement(stamp_ns: int, frame_id: str, position, effort) -> JointState:
    msg = JointState()
    msg.header.stamp = to_time(stamp_ns)
    msg.header.frame_id = frame_id
    msg.name = MEASUREMENT_NAMES * (len(position) // 2)
    msg.position = [float(v) for v in position]
    if effort is not None:
        msg.effort = [float(v) for v in effort]
    return msg


def measurement_to_msg(detections, stamp_ns: int, uav_id: int, labels=None) -> JointState:
    """One scan sensed at ``stamp_ns``: ``detections`` one [range, bearing] or an (m, 2) array
    (m >= 0); ``labels`` (simulated radars only) m booleans, True for the target."""
    return _measurement(stamp_ns, f"uav{uav_id}/base_link", *_measurement_fields(detections, labels))


def msg_to_measurement(msg: JointState, max_detections: int | None = None):
    """(stamp ns, detections (m, 2) of [range, bearing], labels (m,) booleans or None).

    The agent itself rejects (and counts) non-finite or non-positive detections; a message whose
    layout is wrong, or with more than ``max_detections`` detections (counted on the message's
    fields before anything is copied: :func:`~uav_tracking.core.wire.max_scan_detections`), is
    :class:`Malformed`.
    """
    if max_detections is not None and max(len(msg.name), len(msg.position), len(msg.effort)) > 2 * max_detections:
        raise Malformed(f"a scan of more than {max_detections} detections (more than any radar reports)")
    names, values, effort = list(msg.name), list(msg.position), list(msg.effort)
    count = len(names) // 2
    if len(names) % 2 or names != MEASUREMENT_NAMES * count or len(values) != len(names):
        raise Malformed("a scan needs name [range, bearing] once per detection and two positions each")
    if len(msg.velocity):
        raise Malformed("a scan has no velocity values")
    labels = None
    if effort:
        if len(effort) != count or any(v not in (0.0, 1.0) for v in effort):
            raise Malformed("a scan's effort (its labels) needs one 1.0 (target) or 0.0 (clutter) per detection")
        labels = np.array([v == 1.0 for v in effort], dtype=bool)
    return to_ns(msg.header.stamp), np.asarray(values, dtype=float).reshape(count, 2), labels


# -- target estimate --------------------------------------------------------------------------
def state_names(model) -> list[str]:
    axis = ["", "v", "a"][: model.axis_size]
    return [prefix + coordinate for coordinate in ("x", "y") for prefix in axis]


def estimate_to_msg(estimate: TargetEstimate, model, stamp_ns: int) -> JointState:
    return _estimate(stamp_ns, state_names(model), estimate.mean, np.asarray(estimate.covariance).ravel(),
                     getattr(estimate, "tentative", False))


def _estimate(stamp_ns: int, names, mean, covariance, tentative: bool) -> JointState:
    msg = JointState()
    msg.header.stamp = to_time(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    msg.name = names
    msg.position = [float(v) for v in mean]
    msg.effort = [float(v) for v in covariance]
    msg.velocity = [1.0] if tentative else []
    return msg


def no_estimate_msg(stamp_ns: int) -> JointState:
    """"No estimate at this stamp" (before a first measurement, or after a numerical failure):
    an empty JointState, so a neighbour knows not to wait for one and not to fuse an old one."""
    msg = JointState()
    msg.header.stamp = to_time(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    return msg


def is_no_estimate(msg) -> bool:
    return not (len(msg.name) or len(msg.position) or len(msg.effort) or len(msg.velocity))


def msg_to_estimate(msg: JointState, model) -> TargetEstimate | None:
    """The target estimate of a ``estimate/local`` or ``estimate/fused`` message, None for "no
    estimate at this stamp"; Malformed unless it holds the model's components, in ``map``."""
    stamp = seconds(to_ns(msg.header.stamp))
    if is_no_estimate(msg):
        _estimate_frame(msg)
        return None
    dim, names = model.dim, state_names(model)
    if len(msg.name) != dim or list(msg.name) != names:
        raise Malformed(f"estimate components {list(msg.name[: dim + 1])} are not {names}")
    if len(msg.position) != dim or len(msg.effort) != dim * dim:
        raise Malformed("estimate has the wrong number of values")
    flag = list(msg.velocity[:2])
    if flag not in ([], [1.0]):
        raise Malformed("estimate velocity must be [] (confirmed) or [1.0] (tentative)")
    estimate = _estimate_of(stamp, np.asarray(msg.position, dtype=float), np.asarray(msg.effort, dtype=float),
                            flag == [1.0], model)
    _estimate_frame(msg)
    return estimate


def _estimate_of(stamp: float, mean, covariance, tentative: bool, model) -> TargetEstimate:
    """The estimate of its fields (a message's or its bytes'): ``covariance`` row-major."""
    dim = model.dim
    estimate = TargetEstimate(stamp, mean, covariance.reshape(dim, dim), tentative)
    if not is_valid_estimate(estimate, dim):
        raise Malformed("estimate is non-finite or its covariance is not positive definite")
    axis = model.axis_size                 # x, vx, [ax,] y, vy, [ay]
    _physical(estimate.mean[[0, axis]], estimate.mean[[1, axis + 1]], 0.0, "estimate")
    return estimate


def _stamped_estimate_from_bytes(raw: bytes, model):
    """:func:`msg_to_stamped_estimate` of the bytes of a (confirmed or tentative) estimate's
    layout; None for other bytes ("no estimate" among them)."""
    names, dim = tuple(state_names(model)), model.dim
    for tentative in (False, True):
        read = _estimate_layout(names, tentative).read(raw)
        if read is not None:
            (stamp,), values = read
            stamp_ns = _ns(*stamp)
            return stamp_ns, _estimate_of(seconds(stamp_ns), values[:dim], values[dim:], tentative, model)
    return None


def msg_to_stamped_estimate(msg: JointState, model) -> tuple[int, TargetEstimate | None]:
    """(stamp ns, :func:`msg_to_estimate`) of a local or fused estimate message."""
    return to_ns(msg.header.stamp), msg_to_estimate(msg, model)


def _estimate_frame(msg: JointState) -> None:
    if msg.header.frame_id != WORLD_FRAME:
        raise Malformed(f"estimate in frame {msg.header.frame_id[:100]!r}, expected {WORLD_FRAME!r}")


# -- control sequence -------------------------------------------------------------------------
def sequence_to_msg(sequence, orbit_direction: int, stamp_ns: int, time_step_ns: int,
                    uav_id: int, claim_time: float | None = None) -> JointTrajectory:
    points = _sequence_points(sequence, orbit_direction, claim_time)
    return _sequence(stamp_ns, f"uav{uav_id}/base_link", _step_offsets(int(time_step_ns), len(points)), points)


def _sequence_points(sequence, orbit_direction: int, claim_time: float | None) -> np.ndarray:
    """(N, 4): each point's [speed, turn rate, orbit direction, claim time (-1: none)]."""
    rows = np.asarray(sequence, dtype=float).reshape(-1, 2)
    points = np.empty((len(rows), 4))
    points[:, :2] = rows
    points[:, 2] = float(orbit_direction)
    points[:, 3] = -1.0 if claim_time is None else float(claim_time)
    return points


def _sequence(stamp_ns: int, frame_id: str, offsets, points) -> JointTrajectory:
    """The sequence of ``points`` (N, 4), the l-th at time_from_start ``offsets[l]`` (a Duration)."""
    msg = JointTrajectory()
    msg.header.stamp = to_time(stamp_ns)
    msg.header.frame_id = frame_id
    msg.joint_names = list(SEQUENCE_JOINTS)
    msg.points = [JointTrajectoryPoint(positions=[float(v) for v in values], time_from_start=offset)
                  for values, offset in zip(points, offsets)]
    return msg


@functools.lru_cache(maxsize=8)
def _step_offsets(time_step_ns: int, count: int) -> tuple:
    """time_from_start = l Ts of a control sequence's points, built once (read at serialization
    only, so the messages may share them)."""
    return tuple(_duration(index * time_step_ns) for index in range(count))


def _duration(offset_ns: int) -> Duration:
    return Duration(sec=offset_ns // 1_000_000_000, nanosec=offset_ns % 1_000_000_000)


def msg_to_sequence(msg: JointTrajectory, uav_id: int | None = None, horizon: int | None = None):
    """(stamp ns, sequence (N, 2), orbit direction, claim time or None) of a control sequence;
    with ``uav_id`` it must be in that UAV's frame, with ``horizon`` hold that many points (both
    checked first, before any per-point work: a 1e4-point sequence cost 83 ms). Its points carry
    positions only, at time_from_start >= 0 strictly increasing (l Ts)."""
    if uav_id is not None and msg.header.frame_id != f"uav{uav_id}/base_link":
        raise Malformed(f"unknown UAV id in frame {msg.header.frame_id[:100]!r}, expected 'uav{uav_id}/base_link'")
    if horizon is not None and len(msg.points) != horizon:
        raise Malformed(f"expected {horizon} points")
    if list(msg.joint_names) != SEQUENCE_JOINTS:
        raise Malformed(f"control sequence joints {list(msg.joint_names)} are not {SEQUENCE_JOINTS}")
    if not msg.points or any(len(p.positions) != 4 for p in msg.points):
        raise Malformed("control sequence points need four positions each")
    if any(len(p.velocities) or len(p.accelerations) or len(p.effort) for p in msg.points):
        raise Malformed("control sequence points carry positions only (no velocities, accelerations or effort)")
    offsets = [to_ns(p.time_from_start) for p in msg.points]
    sequence = _sequence_of(offsets, [list(p.positions) for p in msg.points])
    return (to_ns(msg.header.stamp), *sequence)


def _sequence_of(offsets, positions):
    """(sequence (N, 2), orbit direction, claim time or None) of a sequence's time_from_start (ns)
    and points' positions (its message's or its bytes')."""
    if offsets[0] < 0 or any(later <= earlier for earlier, later in zip(offsets, offsets[1:])):
        raise Malformed("control sequence time_from_start must be >= 0 and increasing")
    values = _finite(positions, "control sequence")
    # A speed or turn rate no vehicle flies is a fault (1e308 m/s gave an infinite speed
    # consumption in analyze): the bound of a vehicle's state.
    if (np.abs(values[:, 0]) > MAX_SPEED).any() or (np.abs(values[:, 1]) > MAX_TURN_RATE).any():
        raise Malformed(f"control sequence: a speed above {MAX_SPEED:g} m/s or a turn rate above "
                        f"{MAX_TURN_RATE:.3g} rad/s")
    direction = values[0, 2]
    if direction not in (-1.0, 0.0, 1.0):
        raise Malformed("orbit_direction must be -1, 0 or 1")
    claim = float(values[0, 3])
    if claim != -1.0 and claim < 0.0:
        raise Malformed("orbit_claim_time must be -1 (none) or a time >= 0")
    return values[:, :2], int(direction), None if claim == -1.0 else claim


def _sequence_from_bytes(raw: bytes, uav_id: int | None = None, horizon: int | None = None):
    """:func:`msg_to_sequence` of the bytes of UAV ``uav_id``'s layout of ``horizon`` points; None
    for other bytes."""
    read = None if uav_id is None or not horizon else _sequence_layout(uav_id, horizon).read(raw)
    if read is None:
        return None
    stamps, values = read
    sequence = _sequence_of([_ns(*offset) for offset in stamps[1:]], values.reshape(-1, 4))
    return (_ns(*stamps[0]), *sequence)


TRACKING_KEYS = ("gated", "false_detections_used", "track_losses", "late_refiltered", "late_dropped")


def _diagnostics_fields(uav_id: int, decision, rejected, dropped_messages: int, tracking: dict | None):
    """(name, hardware_id, message, [(key, value)]) of the step report: the one definition of
    :func:`diagnostics_msg` and :func:`diagnostics_bytes`."""
    values = [("mode", decision.mode), ("iterations", str(decision.iterations)),
              ("solve_time_s", repr(decision.solve_time_s)),
              ("rejected_measurements", str(rejected.measurements)), ("rejected_reports", str(rejected.reports)),
              ("dropped_messages", str(dropped_messages)),
              ("safety_intervened", "1" if decision.safety_intervened else "0")]
    if tracking is not None:
        values += [(key, str(int(tracking[key]))) for key in TRACKING_KEYS]
        values.append(("reacquisition_times", ",".join(repr(float(t)) for t in tracking["reacquisition_times"])))
    return f"uav{uav_id}/planner", f"uav{uav_id}", decision.mode, values


def diagnostics_msg(uav_id: int, decision, rejected, dropped_messages: int, stamp_ns: int,
                    tracking: dict | None = None) -> DiagnosticArray:
    """Planner and tracker figures per step (read back by ``analyze``): solve time, iterations,
    whether the separation layer changed the sequence (``safety_intervened`` "1"/"0") and, from
    ``tracking`` (:meth:`UavAgent.tracking_summary` after this step), the tracker's running counts
    and ``reacquisition_times`` (seconds, comma-separated reprs; empty with none)."""
    name, hardware_id, message, values = _diagnostics_fields(uav_id, decision, rejected, dropped_messages, tracking)
    status = DiagnosticStatus(level=DiagnosticStatus.OK, name=name, hardware_id=hardware_id, message=message,
                              values=[KeyValue(key=key, value=value) for key, value in values])
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = to_time(stamp_ns)
    return msg


def diagnostics_bytes(uav_id: int, decision, rejected, dropped_messages: int, stamp_ns: int,
                      tracking: dict | None = None) -> bytes:
    """What publishing :func:`diagnostics_msg` sends, as bytes: its strings change length from step
    to step, so no :class:`Layout` fits; rosbags serializes it, in about a quarter of the time of
    building the rclpy message and publishing it (37 against 134 us, ``timeit``)."""
    name, hardware_id, message, values = _diagnostics_fields(uav_id, decision, rejected, dropped_messages, tracking)
    store, types = _diagnostic_types()
    array, header, time, status, key_value = types
    c = _c_string                       # rclpy's strings end at their first NUL; rosbags' do not
    msg = array(header(time(*ros_time_fields(stamp_ns)), ""),
                [status(ord(DiagnosticStatus.OK), c(name), c(message), c(hardware_id),
                        [key_value(c(key), c(value)) for key, value in values])])
    return bytes(store.serialize_cdr(msg, "diagnostic_msgs/msg/DiagnosticArray"))


def _c_string(text: str) -> str:
    """``text`` up to its first NUL, as rclpy hands a string field to C."""
    return text.split("\x00", 1)[0]


@functools.lru_cache(maxsize=1)
def _diagnostic_types():
    from .topics import typestore

    store = typestore()
    return store, tuple(store.types[name] for name in (
        "diagnostic_msgs/msg/DiagnosticArray", "std_msgs/msg/Header", "builtin_interfaces/msg/Time",
        "diagnostic_msgs/msg/DiagnosticStatus", "diagnostic_msgs/msg/KeyValue"))


def diagnostics_tracking(values: dict) -> dict | None:
    """The tracker's summary from a diagnostics message's key-values (None if it has none);
    ValueError on a malformed value."""
    if not all(key in values for key in (*TRACKING_KEYS, "reacquisition_times")):
        return None
    out = {key: int(values[key]) for key in TRACKING_KEYS}
    times = [float(t) for t in str(values["reacquisition_times"]).split(",") if t.strip()]
    if any(not math.isfinite(t) for t in times) or any(out[key] < 0 for key in TRACKING_KEYS):
        raise ValueError("non-finite reacquisition time or negative count")
    out["reacquisition_times"] = times
    return {"gated": out["gated"], "false_detections_used": out["false_detections_used"],
            "track_losses": out["track_losses"], "reacquisition_times": out["reacquisition_times"],
            "late_refiltered": out["late_refiltered"], "late_dropped": out["late_dropped"]}


# -- the same messages as bytes (serialized.Layout: what publishing the message would send) -------
def state_serializer(uav_id: int):
    """``serialize(state, stamp_ns)``: the bytes of :func:`state_to_odometry` for this UAV."""
    layout = _odometry_layout(uav_id)
    return lambda state, stamp_ns: layout.serialize((stamp_ns,), _state_fields(state))


def vehicle_odometry_serializer(uav_id: int):
    """``serialize(state, wind, stamp_ns)``: the bytes of :func:`vehicle_odometry_msg`."""
    layout = _odometry_layout(uav_id)
    return lambda state, wind, stamp_ns: layout.serialize((stamp_ns,), _vehicle_fields(state, wind))


def command_serializer(uav_id: int):
    """``serialize(command, stamp_ns)``: the bytes of :func:`command_msg`."""
    layout = _command_layout(uav_id)
    return lambda command, stamp_ns: layout.serialize((stamp_ns,), (float(command[0]), float(command[1])))


def estimate_serializer(model):
    """``serialize(estimate, stamp_ns)``: what :func:`estimate_to_msg` publishes, as bytes (the
    message itself if its arrays do not have the model's shapes)."""
    names, dim = tuple(state_names(model)), model.dim

    def serialize(estimate, stamp_ns):
        mean, covariance = np.asarray(estimate.mean), np.asarray(estimate.covariance)
        if mean.shape != (dim,) or covariance.shape != (dim, dim):
            return estimate_to_msg(estimate, model, stamp_ns)
        values = np.concatenate((mean.astype(float, copy=False), covariance.astype(float, copy=False).ravel()))
        return _estimate_layout(names, bool(getattr(estimate, "tentative", False))).serialize((stamp_ns,), values)
    return serialize


def sequence_serializer(uav_id: int):
    """``serialize(sequence, orbit_direction, stamp_ns, time_step_ns, claim_time)``: the bytes
    of :func:`sequence_to_msg` for this UAV."""
    def serialize(sequence, orbit_direction, stamp_ns, time_step_ns, claim_time=None):
        points = _sequence_points(sequence, orbit_direction, claim_time)
        offsets = (index * int(time_step_ns) for index in range(len(points)))
        return _sequence_layout(uav_id, len(points)).serialize((stamp_ns, *offsets), points.ravel())
    return serialize


def measurement_serializer(uav_id: int):
    """``serialize(detections, stamp_ns, labels=None)``: the bytes of :func:`measurement_to_msg`."""
    frame = f"uav{uav_id}/base_link"
    layouts = Layouts(lambda shape: (lambda stamps, v: _measurement(stamps[0], frame, v[: 2 * shape[0]],
                                                                    v[2 * shape[0]:] if shape[1] else None),
                                     3 * shape[0] if shape[1] else 2 * shape[0]))

    def serialize(detections, stamp_ns, labels=None):
        position, effort = _measurement_fields(detections, labels)
        count = len(position) // 2
        values = position if effort is None else np.concatenate((position, effort))
        return layouts.get((count, effort is not None)).serialize((stamp_ns,), values)
    return serialize


# The layouts both ways: a node's serializer and its neighbours' readers share them.
@functools.lru_cache(maxsize=256)
def _odometry_layout(uav_id: int) -> Layout:
    frame = f"uav{uav_id}/base_link"
    return Layout(lambda stamps, fields: _odometry(stamps[0], frame, fields), 7)


@functools.lru_cache(maxsize=256)
def _command_layout(uav_id: int) -> Layout:
    frame = f"uav{uav_id}/base_link"
    return Layout(lambda stamps, v: _command(stamps[0], frame, v), 2)


@functools.lru_cache(maxsize=16)
def _estimate_layout(names: tuple, tentative: bool) -> Layout:
    dim = len(names)
    return Layout(lambda stamps, v: _estimate(stamps[0], list(names), v[:dim], v[dim:], tentative), dim + dim * dim)


@functools.lru_cache(maxsize=256)
def _sequence_layout(uav_id: int, count: int) -> Layout:
    """A sequence of ``count`` points; its stamps: the header's, then each point's time_from_start."""
    frame = f"uav{uav_id}/base_link"
    return Layout(lambda stamps, v: _sequence(stamps[0], frame, tuple(_duration(t) for t in stamps[1:]),
                                              np.reshape(v, (-1, 4))), 4 * count, 1 + count)


# ``conversion(message, *args)`` -> ``reader(raw, *args)``: the same outcome from the bytes of a
# layout it knows (Malformed included), None for other bytes (then the message is deserialized).
# :meth:`.common.SizeLimit.read_as` takes them: deserializing with rosbags and converting took
# 70-300 us a message, reading the numbers where a layout has them 5-10 us.
FROM_BYTES = {odometry_to_state: _state_from_bytes, msg_to_vehicle_odometry: _vehicle_odometry_from_bytes,
              msg_to_stamped_estimate: _stamped_estimate_from_bytes, msg_to_sequence: _sequence_from_bytes,
              msg_to_command: _command_from_bytes}
