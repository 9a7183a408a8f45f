"""What a person looks at (Foxglove, RViz): a UAV's predicted path and the markers of its standoff
circle, built by ``uav_node`` (once per ``visualisation_period``); ENU, frame ``map``."""
from __future__ import annotations

import math

from geometry_msgs.msg import Point, PoseStamped
from nav_msgs.msg import Path
import numpy as np
from visualization_msgs.msg import Marker, MarkerArray

from .convert import WORLD_FRAME, to_time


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
