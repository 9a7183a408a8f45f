"""What a person looks at (Foxglove, RViz): a UAV's predicted path and the markers of its standoff
circle, built by ``uav_node`` (once per ``visualisation_period``); ENU, frame ``map``.

Each is one message per UAV (:class:`Visuals`), built once and updated in place: rclpy's publish
serializes a message before it returns, so an update cannot change what was sent, and a Marker
takes 20 us to construct, a Path of 11 poses 76 us (serialized, a MarkerArray of the
73-point circle it had took 66 us, a Path 47). The node publishes them as bytes
(``path_bytes``, ``markers_bytes``: :class:`~.serialized.Layout` of the same builders), as
publishing the messages took 100-125 us each."""
from __future__ import annotations

import math

from geometry_msgs.msg import Point, PoseStamped
from nav_msgs.msg import Path
import numpy as np
from visualization_msgs.msg import Marker, MarkerArray

from .convert import WORLD_FRAME, to_time
from .serialized import Layout, Layouts

CIRCLE_POINTS = 37          # every 10 degrees, closed: 1.9 m from the true circle at 500 m, 9 us less to serialize


class Visuals:
    """UAV ``uav_id``'s ``predicted_path`` and ``markers`` messages. Each call returns the same
    message object, updated: publish it before the next call."""

    def __init__(self, uav_id: int, standoff_radius: float):
        self._path = Path()
        self._path.header.frame_id = WORLD_FRAME
        circle = Marker(type=Marker.LINE_STRIP, action=Marker.ADD, ns=f"uav{uav_id}/standoff_circle", id=0)
        circle.header.frame_id = WORLD_FRAME
        circle.pose.orientation.w = 1.0
        circle.scale.x = 3.0
        circle.color.r, circle.color.g, circle.color.b, circle.color.a = 0.2, 0.6, 1.0, 0.8
        # In the marker's frame, whose pose is the estimate (as RViz and Foxglove draw a LINE_STRIP).
        circle.points = [Point(x=standoff_radius * math.cos(angle), y=standoff_radius * math.sin(angle))
                         for angle in np.linspace(0.0, 2.0 * math.pi, CIRCLE_POINTS).tolist()]
        estimate = Marker(type=Marker.SPHERE, action=Marker.ADD, ns=f"uav{uav_id}/fused_estimate", id=1)
        estimate.header.frame_id = WORLD_FRAME
        estimate.pose.orientation.w = 1.0
        estimate.scale.x = estimate.scale.y = estimate.scale.z = 30.0
        estimate.color.r, estimate.color.a = 1.0, 1.0
        self._markers = MarkerArray(markers=[circle, estimate])
        self._markers_layout = Layout(self._markers_of, 4, stamps=2)
        self._path_layouts = Layouts(lambda count: (self._path_of, 2 * count, count + 1))

    def path(self, positions, stamp_ns: int, time_step_ns: int) -> Path:
        """The predicted positions, the l-th stamped t_k + l Ts."""
        stamps, values = _path_fields(positions, stamp_ns, time_step_ns)
        return self._path_of(stamps, values.tolist())

    def _path_of(self, stamps, values) -> Path:
        """The Path stamped ``stamps[0]``, its l-th pose at ``values[2l: 2l + 2]`` stamped ``stamps[l + 1]``."""
        poses = self._path.poses
        while len(poses) < len(stamps) - 1:
            pose = PoseStamped()
            pose.header.frame_id = WORLD_FRAME
            pose.pose.orientation.w = 1.0
            poses.append(pose)
        del poses[len(stamps) - 1:]
        self._path.header.stamp = to_time(stamps[0])
        for index, pose in enumerate(poses):
            pose.header.stamp = to_time(stamps[index + 1])
            pose.pose.position.x, pose.pose.position.y = values[2 * index], values[2 * index + 1]
        return self._path

    def path_bytes(self, positions, stamp_ns: int, time_step_ns: int) -> bytes:
        """:meth:`path` serialized (:class:`~.serialized.Layout`: 5 us, not 135 to build and publish)."""
        stamps, values = _path_fields(positions, stamp_ns, time_step_ns)
        return self._path_layouts.get(len(stamps) - 1).serialize(stamps, values)

    def markers(self, fused_position, stamp_ns: int) -> MarkerArray:
        """The standoff circle around this UAV's fused estimate, and the estimate itself."""
        return self._markers_of(*_marker_fields(fused_position, stamp_ns))

    def _markers_of(self, stamps, values) -> MarkerArray:
        """Marker m stamped ``stamps[m]`` at ``values[2m: 2m + 2]``."""
        for index, marker in enumerate(self._markers.markers):
            marker.header.stamp = to_time(stamps[index])
            marker.pose.position.x, marker.pose.position.y = values[2 * index], values[2 * index + 1]
        return self._markers

    def markers_bytes(self, fused_position, stamp_ns: int) -> bytes:
        """:meth:`markers` serialized (:class:`~.serialized.Layout`)."""
        return self._markers_layout.serialize(*_marker_fields(fused_position, stamp_ns))


def _path_fields(positions, stamp_ns: int, time_step_ns: int):
    """(the path's stamp and each pose's, t_k + l Ts; the poses' x, y in a row) of a predicted path."""
    points = np.asarray(positions, dtype=float)
    return (stamp_ns, *(stamp_ns + index * time_step_ns for index in range(len(points)))), points.ravel()


def _marker_fields(fused_position, stamp_ns: int):
    """(each marker's stamp; each marker's x, y) of the markers at the fused estimate."""
    x, y = float(fused_position[0]), float(fused_position[1])
    return (stamp_ns, stamp_ns), (x, y, x, y)
