"""uav_tracking: observation-driven MPC standoff tracking with a team of fixed-wing UAVs.

Layers (imports go one way, ros -> sim -> core):

- :mod:`uav_tracking.core`: the paper's method in pure numpy/scipy (no rclpy).
- :mod:`uav_tracking.sim`: scenarios, the in-process simulator, metrics and figures.
- :mod:`uav_tracking.ros`: rclpy nodes that wrap the same :class:`~uav_tracking.core.agent.UavAgent`.
"""

__version__ = "0.1.0"
