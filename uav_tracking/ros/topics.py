"""Topic names and types of the system (the README's topic contract).

Every name lives in the team's namespace (``team`` "" or e.g. "/team_a"): a UAV's node runs in
``<team>/uav<N>`` and reaches its neighbours at ``<team>/uav<M>/...``; the ground nodes run in
``<team>``. Only ``/clock`` is global, as ROS keeps it (a team with its own clock remaps it).
Bags store the names relative to the team, so a bag reads the same whatever namespace made it.
"""
import functools
import re

CLOCK = "/clock"
SCENARIO = "/mission/scenario"
READY = "/mission/ready"
MISSION_END = "/mission/end"        # std_msgs/String, latched: the orchestrator's end of the mission
TARGET_TRUTH = "/target/truth"


def uav_topic(uav_id: int, name: str, team: str = "") -> str:
    return f"{team}/uav{uav_id}/{name}"


def team_topic(name: str, team: str = "") -> str:
    """A mission-wide topic (``/mission/...``, ``/target/truth``) in the team's namespace."""
    return name if name == CLOCK else f"{team}{name}"


def team_of(namespace: str, uav: bool) -> str:
    """The team namespace of a node: a UAV's node or vehicle runs in ``<team>/uav<N>``, a ground
    node in ``<team>``; "" for the root."""
    namespace = namespace.rstrip("/")
    if uav:
        namespace = namespace.rsplit("/", 1)[0] if re.fullmatch(r".*/uav\d+", namespace) else namespace
    return namespace


def uav_id_of(namespace: str):
    """N of a namespace ending in ``/uav<N>`` (None otherwise)."""
    match = re.fullmatch(r".*/uav(\d+)", namespace.rstrip("/"))
    return int(match.group(1)) if match else None


# per-UAV topic name -> ROS type name (as written in a bag)
UAV_TOPICS = {
    "odom": "nav_msgs/msg/Odometry",                  # the vehicle's (vehicle_sim or a real one)
    "cmd_vel": "geometry_msgs/msg/TwistStamped",      # the uav_node's command to its vehicle
    "state": "nav_msgs/msg/Odometry",                 # what the UAV tells its team
    "measurement": "sensor_msgs/msg/JointState",      # one per radar scan, stamped at its sensing time
    "estimate/local": "sensor_msgs/msg/JointState",   # velocity [1.0]: tentative
    "estimate/fused": "sensor_msgs/msg/JointState",
    "control_sequence": "trajectory_msgs/msg/JointTrajectory",
    "predicted_path": "nav_msgs/msg/Path",
    "markers": "visualization_msgs/msg/MarkerArray",
    "step_report": "diagnostic_msgs/msg/DiagnosticArray",   # per-step figures for the analysis
}
GLOBAL_TOPICS = {
    CLOCK: "rosgraph_msgs/msg/Clock",
    SCENARIO: "std_msgs/msg/String",
    READY: "std_msgs/msg/String",
    TARGET_TRUTH: "nav_msgs/msg/Odometry",
}


MAX_CLOCK_RATE = 1000.0     # real time: the fastest /clock, times real time (a 1000 s mission in 1 s)
MIN_CLOCK_RATE = 0.01       # ... and the slowest (a 1000 s mission in 28 h)
MISSION_START = "mission_start"   # wall time: the parameter (and /mission/scenario key) of the mission's t = 0, epoch s

INTER_UAV = ("state", "estimate/local", "estimate/fused", "control_sequence")   # over the radio links


def is_inter_uav(name: str) -> bool:
    """True for a UAV topic its neighbours read over the radio (``.../uavN/state`` etc.)."""
    match = re.fullmatch(r".*/uav\d+/(.+)", name)
    return bool(match) and match.group(1) in INTER_UAV


def all_topics(uav_ids, team: str = "") -> dict:
    """Every topic of a mission with this team: name -> type."""
    out = {team_topic(name, team): kind for name, kind in GLOBAL_TOPICS.items()}
    for uav_id in uav_ids:
        for name, kind in UAV_TOPICS.items():
            out[uav_topic(uav_id, name, team)] = kind
    return out


def message_class(type_name: str):
    """The rclpy message class of a type name such as ``nav_msgs/msg/Odometry``."""
    import importlib

    package, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def type_name(message_class) -> str:
    """The type name (``nav_msgs/msg/Odometry``) of an rclpy message class."""
    return f"{message_class.__module__.split('.')[0]}/msg/{message_class.__name__}"


@functools.lru_cache(maxsize=1)
def typestore():
    """The rosbags type store of ROS 2 Jazzy: how a bag is read, and how a node reads the
    serialized messages of its raw subscriptions (4-5 times faster than rclpy for an Odometry)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def expected_subscribers(n_uavs: int, mode: str = "lockstep") -> dict:
    """Subscribers each publisher of a mission must have matched before step 0 (the clock's start).

    The orchestrator records every topic (one subscription each; its barrier reads the control
    sequences' stamps from the same messages); the radar and the UAV's node read its vehicle's odometry, the vehicle its node's
    command; each UAV reads its neighbours' states, local estimates and control sequences (and, in
    real time only, their fused estimates).
    """
    others = n_uavs - 1
    return {"odom": 3, "cmd_vel": 2,
            "state": 1 + others, "estimate/local": others + 1, "control_sequence": others + 1,
            "estimate/fused": 1 if mode == "lockstep" else 1 + others, "predicted_path": 1, "markers": 1, "step_report": 1,
            "measurement": 2, "truth": 2}
