"""The paper's method without ROS: models, estimation, observability, planners, the agent.

Nothing below this package imports rclpy.
"""
