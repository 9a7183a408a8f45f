"""The predicted path and the standoff markers a viewer draws: one message per UAV, updated in
place, each serialized message what a fresh one would be."""
from __future__ import annotations

import math

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import MarkerArray
from nav_msgs.msg import Path

from uav_tracking.ros.visualisation import CIRCLE_POINTS, Visuals


def test_the_circle_drawn_is_the_standoff_circle_about_the_estimate_and_moves_with_it():
    visuals = Visuals(2, 500.0)
    first = serialize_message(visuals.markers((100.0, -200.0), 3 * 10**9))
    second = deserialize_message(serialize_message(visuals.markers((400.0, 50.0), 4 * 10**9)), MarkerArray)
    circle, estimate = deserialize_message(first, MarkerArray).markers
    assert circle.ns == "uav2/standoff_circle" and estimate.ns == "uav2/fused_estimate"
    assert circle.header.frame_id == estimate.header.frame_id == "map"
    assert (circle.header.stamp.sec, estimate.header.stamp.sec) == (3, 3)
    assert len(circle.points) == CIRCLE_POINTS
    # The world points (the marker's pose, an identity rotation, plus its points) lie on the circle.
    world = np.array([[circle.pose.position.x + p.x, circle.pose.position.y + p.y] for p in circle.points])
    assert circle.pose.orientation.w == 1.0
    assert np.allclose(np.hypot(world[:, 0] - 100.0, world[:, 1] + 200.0), 500.0)
    assert np.allclose(world[0], world[-1])                                # closed
    assert (estimate.pose.position.x, estimate.pose.position.y) == (100.0, -200.0)
    # The next message moved both (what was serialized before did not change: `first` is above).
    moved_circle, moved_estimate = second.markers
    assert (moved_circle.pose.position.x, moved_estimate.pose.position.y, moved_circle.header.stamp.sec) == (400.0, 50.0, 4)


def test_the_path_holds_each_predicted_position_at_its_time():
    visuals = Visuals(1, 500.0)
    long = np.column_stack([np.arange(11.0), -np.arange(11.0)])
    first = deserialize_message(serialize_message(visuals.path(long, 10**9, 500_000_000)), Path)
    assert first.header.frame_id == "map" and len(first.poses) == 11
    for index, pose in enumerate(first.poses):
        assert (pose.pose.position.x, pose.pose.position.y) == (index, -index)
        assert pose.header.stamp.sec * 10**9 + pose.header.stamp.nanosec == 10**9 + index * 500_000_000
        assert pose.header.frame_id == "map" and pose.pose.orientation.w == 1.0
    short = deserialize_message(serialize_message(visuals.path(long[:3] + 7.0, 2 * 10**9, 500_000_000)), Path)
    assert [(p.pose.position.x, p.header.stamp.sec) for p in short.poses] == [(7.0, 2), (8.0, 2), (9.0, 3)]
    assert math.isclose(short.poses[2].pose.position.y, 5.0)
