"""Message <-> core conversions. Incoming conversions raise :class:`Malformed` on bad input.

Frames are ENU (REP 103): ``map`` for the world, ``uav<N>/base_link`` for a UAV body.
Encodings (the README's topic contract):

- UAV state, ``nav_msgs/Odometry``: pose.position (x, y), yaw quaternion = heading,
  twist.linear.x = speed (body frame), twist.angular.z = turn rate.
- Target truth, ``nav_msgs/Odometry``: pose.position, twist.linear = velocity (world frame).
- Radar measurement, ``sensor_msgs/JointState`` used as a stamped named vector:
  name = [range, bearing], position = [m, rad].
- Target estimate, ``sensor_msgs/JointState``: name = the state components (x, vx, [ax,] y, vy, [ay]),
  position = mean, effort = covariance row-major (n*n). Lossless: fusion needs the full covariance.
- Control sequence, ``trajectory_msgs/JointTrajectory``: joints speed, turn_rate, orbit_direction,
  orbit_claim_time; one point per step with time_from_start = l*Ts; orbit_direction is -1, 0 (none
  yet) or +1, orbit_claim_time the time (s) it was first claimed, -1 with none.
"""
from __future__ import annotations

import math

from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PoseStamped
from nav_msgs.msg import Odometry, Path
import numpy as np
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from ..core.estimation import TargetEstimate, is_valid_estimate
from ..core.wire import heading_to_quaternion, quaternion_to_heading, seconds

WORLD_FRAME = "map"
MEASUREMENT_NAMES = ["range", "bearing"]
SEQUENCE_JOINTS = ["speed", "turn_rate", "orbit_direction", "orbit_claim_time"]


class Malformed(ValueError):
    """An incoming message that cannot be used (the reason is the message)."""


def to_time(stamp_ns: int) -> Time:
    return Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))


def to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _finite(values, what: str) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(array)):
        raise Malformed(f"non-finite {what}")
    return array


# -- UAV state -------------------------------------------------------------------------------
def state_to_odometry(state, stamp_ns: int, uav_id: int) -> Odometry:
    msg = Odometry()
    msg.header.stamp = to_time(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    msg.child_frame_id = f"uav{uav_id}/base_link"
    msg.pose.pose.position.x = float(state[0])
    msg.pose.pose.position.y = float(state[1])
    z, w = heading_to_quaternion(float(state[2]))
    msg.pose.pose.orientation.z = z
    msg.pose.pose.orientation.w = w
    msg.twist.twist.linear.x = float(state[3])
    msg.twist.twist.angular.z = float(state[4])
    return msg


def odometry_to_state(msg: Odometry) -> tuple[int, np.ndarray]:
    q = msg.pose.pose.orientation
    values = _finite([msg.pose.pose.position.x, msg.pose.pose.position.y, q.z, q.w,
                      msg.twist.twist.linear.x, msg.twist.twist.angular.z], "UAV state")
    if abs(q.z * q.z + q.w * q.w - 1.0) > 1e-6:
        raise Malformed("orientation is not a unit yaw quaternion")
    heading = quaternion_to_heading(values[2], values[3])
    return to_ns(msg.header.stamp), np.array([values[0], values[1], heading, values[4], values[5]])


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
    values = _finite([msg.pose.pose.position.x, msg.pose.pose.position.y,
                      msg.twist.twist.linear.x, msg.twist.twist.linear.y], "target truth")
    return to_ns(msg.header.stamp), values[:2], values[2:]


# -- radar measurement ------------------------------------------------------------------------
def measurement_to_msg(measurement, stamp_ns: int, uav_id: int) -> JointState:
    msg = JointState()
    msg.header.stamp = to_time(stamp_ns)
    msg.header.frame_id = f"uav{uav_id}/base_link"
    msg.name = list(MEASUREMENT_NAMES)
    msg.position = [float(measurement[0]), float(measurement[1])]
    return msg


def msg_to_measurement(msg: JointState):
    """(stamp ns, [range, bearing]); the agent itself rejects non-finite or non-positive values."""
    if list(msg.name) != MEASUREMENT_NAMES or len(msg.position) != 2:
        raise Malformed("a measurement needs name [range, bearing] and two positions")
    return to_ns(msg.header.stamp), np.asarray(msg.position, dtype=float)


# -- target estimate --------------------------------------------------------------------------
def state_names(model) -> list[str]:
    axis = ["", "v", "a"][: model.axis_size]
    return [prefix + coordinate for coordinate in ("x", "y") for prefix in axis]


def estimate_to_msg(estimate: TargetEstimate, model, stamp_ns: int) -> JointState:
    msg = JointState()
    msg.header.stamp = to_time(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    msg.name = state_names(model)
    msg.position = [float(v) for v in estimate.mean]
    msg.effort = [float(v) for v in np.asarray(estimate.covariance).ravel()]
    return msg


def no_estimate_msg(stamp_ns: int) -> JointState:
    """"No estimate at this stamp" (before a first measurement, or after a numerical failure):
    an empty JointState, so a neighbour knows not to wait for one and not to fuse an old one."""
    msg = JointState()
    msg.header.stamp = to_time(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    return msg


def is_no_estimate(msg) -> bool:
    return not msg.name and not msg.position and not msg.effort


def msg_to_estimate(msg: JointState, model) -> TargetEstimate:
    dim = model.dim
    if list(msg.name) != state_names(model):
        raise Malformed(f"estimate components {list(msg.name)} are not {state_names(model)}")
    if len(msg.position) != dim or len(msg.effort) != dim * dim:
        raise Malformed("estimate has the wrong number of values")
    estimate = TargetEstimate(seconds(to_ns(msg.header.stamp)), np.asarray(msg.position, dtype=float),
                              np.asarray(msg.effort, dtype=float).reshape(dim, dim))
    if not is_valid_estimate(estimate, dim):
        raise Malformed("estimate is non-finite or its covariance is not positive definite")
    return estimate


# -- control sequence -------------------------------------------------------------------------
def sequence_to_msg(sequence, orbit_direction: int, stamp_ns: int, time_step_ns: int,
                    uav_id: int, claim_time: float | None = None) -> JointTrajectory:
    msg = JointTrajectory()
    msg.header.stamp = to_time(stamp_ns)
    msg.header.frame_id = f"uav{uav_id}/base_link"
    msg.joint_names = list(SEQUENCE_JOINTS)
    for index, (speed, turn) in enumerate(np.asarray(sequence, dtype=float).tolist()):
        offset = index * time_step_ns
        msg.points.append(JointTrajectoryPoint(
            positions=[speed, turn, float(orbit_direction), -1.0 if claim_time is None else float(claim_time)],
            time_from_start=Duration(sec=offset // 1_000_000_000, nanosec=offset % 1_000_000_000)))
    return msg


def msg_to_sequence(msg: JointTrajectory):
    """(stamp ns, sequence (N, 2), orbit direction, claim time or None)."""
    if list(msg.joint_names) != SEQUENCE_JOINTS:
        raise Malformed(f"control sequence joints {list(msg.joint_names)} are not {SEQUENCE_JOINTS}")
    if not msg.points or any(len(p.positions) != 4 for p in msg.points):
        raise Malformed("control sequence points need four positions each")
    values = _finite([list(p.positions) for p in msg.points], "control sequence")
    direction = values[0, 2]
    if direction not in (-1.0, 0.0, 1.0):
        raise Malformed("orbit_direction must be -1, 0 or 1")
    claim = float(values[0, 3])
    if claim != -1.0 and claim < 0.0:
        raise Malformed("orbit_claim_time must be -1 (none) or a time >= 0")
    return to_ns(msg.header.stamp), values[:, :2], int(direction), None if claim == -1.0 else claim


# -- what a person looks at -------------------------------------------------------------------
def path_msg(positions, stamp_ns: int, time_step_ns: int) -> Path:
    msg = Path()
    msg.header.stamp = to_time(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    for index, (x, y) in enumerate(np.asarray(positions, dtype=float).tolist()):
        pose = PoseStamped()
        pose.header.stamp = to_time(stamp_ns + index * time_step_ns)
        pose.header.frame_id = WORLD_FRAME
        pose.pose.position.x = x
        pose.pose.position.y = y
        pose.pose.orientation.w = 1.0
        msg.poses.append(pose)
    return msg


def markers_msg(uav_id: int, fused_position, standoff_radius: float, stamp_ns: int) -> MarkerArray:
    """The standoff circle around this UAV's fused estimate, and the estimate itself."""
    stamp = to_time(stamp_ns)
    circle = Marker(type=Marker.LINE_STRIP, action=Marker.ADD, ns=f"uav{uav_id}/standoff_circle", id=0)
    circle.header.stamp = stamp
    circle.header.frame_id = WORLD_FRAME
    circle.pose.orientation.w = 1.0
    circle.scale.x = 3.0
    circle.color.r, circle.color.g, circle.color.b, circle.color.a = 0.2, 0.6, 1.0, 0.8
    for angle in np.linspace(0.0, 2.0 * math.pi, 73):
        circle.points.append(Point(x=float(fused_position[0] + standoff_radius * math.cos(angle)),
                                   y=float(fused_position[1] + standoff_radius * math.sin(angle))))
    estimate = Marker(type=Marker.SPHERE, action=Marker.ADD, ns=f"uav{uav_id}/fused_estimate", id=1)
    estimate.header.stamp = stamp
    estimate.header.frame_id = WORLD_FRAME
    estimate.pose.position.x = float(fused_position[0])
    estimate.pose.position.y = float(fused_position[1])
    estimate.pose.orientation.w = 1.0
    estimate.scale.x = estimate.scale.y = estimate.scale.z = 30.0
    estimate.color.r, estimate.color.a = 1.0, 1.0
    return MarkerArray(markers=[circle, estimate])


def diagnostics_msg(uav_id: int, decision, rejected, dropped_messages: int, stamp_ns: int) -> DiagnosticArray:
    """Planner figures per step (read back by ``analyze`` for solve times and iterations)."""
    status = DiagnosticStatus(level=DiagnosticStatus.OK, name=f"uav{uav_id}/planner",
                              hardware_id=f"uav{uav_id}", message=decision.mode)
    status.values = [KeyValue(key="mode", value=decision.mode),
                     KeyValue(key="iterations", value=str(decision.iterations)),
                     KeyValue(key="solve_time_s", value=repr(decision.solve_time_s)),
                     KeyValue(key="rejected_measurements", value=str(rejected.measurements)),
                     KeyValue(key="rejected_reports", value=str(rejected.reports)),
                     KeyValue(key="dropped_messages", value=str(dropped_messages))]
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = to_time(stamp_ns)
    return msg
