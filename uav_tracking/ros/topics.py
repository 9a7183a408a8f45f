"""Topic names and types of the system (the README's topic contract)."""

CLOCK = "/clock"
SCENARIO = "/mission/scenario"
READY = "/mission/ready"
MISSION_END = "/mission/end"        # std_msgs/String, latched: the orchestrator's end of the mission
TARGET_TRUTH = "/target/truth"


def uav_topic(uav_id: int, name: str) -> str:
    return f"/uav{uav_id}/{name}"


# per-UAV topic name -> ROS type name (as written in a bag)
UAV_TOPICS = {
    "state": "nav_msgs/msg/Odometry",
    "measurement": "sensor_msgs/msg/JointState",      # one per radar scan, stamped at its sensing time
    "estimate/local": "sensor_msgs/msg/JointState",   # velocity [1.0]: tentative
    "estimate/fused": "sensor_msgs/msg/JointState",
    "control_sequence": "trajectory_msgs/msg/JointTrajectory",
    "predicted_path": "nav_msgs/msg/Path",
    "markers": "visualization_msgs/msg/MarkerArray",
    "diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}
GLOBAL_TOPICS = {
    CLOCK: "rosgraph_msgs/msg/Clock",
    SCENARIO: "std_msgs/msg/String",
    READY: "std_msgs/msg/String",
    TARGET_TRUTH: "nav_msgs/msg/Odometry",
}


def all_topics(uav_ids) -> dict:
    """Every topic of a mission with this team: name -> type."""
    out = dict(GLOBAL_TOPICS)
    for uav_id in uav_ids:
        for name, kind in UAV_TOPICS.items():
            out[uav_topic(uav_id, name)] = kind
    return out


def message_class(type_name: str):
    """The rclpy message class of a type name such as ``nav_msgs/msg/Odometry``."""
    import importlib

    package, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def expected_subscribers(n_uavs: int) -> dict:
    """Subscribers each publisher of a lockstep mission must have matched before step 0.

    The orchestrator records every topic (one subscription each) and also waits on the control
    sequences; the radar reads every state; each UAV reads its neighbours' states, local estimates
    and control sequences.
    """
    others = n_uavs - 1
    return {"state": 1 + others + 1, "estimate/local": others + 1, "control_sequence": others + 2,
            "estimate/fused": 1, "predicted_path": 1, "markers": 1, "diagnostics": 1,
            "measurement": 2, "truth": 2}
