"""Every QoS profile of the system, in one place.

Lockstep runs must not lose a message (both runners must see the same inputs), so all mission
data is reliable with a deep history; visualisation is reliable too so a recorder keeps it. The
scenario and the ready announcements are transient-local so a late subscriber still gets them
(with a deep history: several nodes write /mission/ready and a depth of 1 would keep only one).
"""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

MISSION_DATA = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200,
                          reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
CLOCK = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                   reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
VISUALISATION = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20,
                           reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                     reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
# /mission/ready as the orchestrator hears it: every announcement kept (the nodes of one process
# announce at once: 102 of a 50-UAV team overflowed a depth of 100 and the mission never started).
READY_LISTENER = QoSProfile(history=HistoryPolicy.KEEP_ALL,
                            reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
# /mission/end: one latched announcement, so a node that (re)connects late still hears it.
MISSION_END = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)

# Every publisher and subscription of mission data accepts QoS overrides through parameters
# (``qos_overrides.<topic>.publisher.reliability`` etc., rclpy's QoSOverridingOptions).
from rclpy.qos_overriding_options import QoSOverridingOptions  # noqa: E402

OVERRIDABLE = QoSOverridingOptions.with_default_policies()


def inter_uav(scenario, mode: str, logger=None) -> QoSProfile:
    """The one profile of the radio links between UAVs (state, estimates, control sequences):
    ``qos.inter_uav_reliability`` and ``qos.inter_uav_depth``. Reliable by default: over a
    link that loses packets a reliable writer retransmits until its history is exhausted, so a
    neighbour's message arrives late rather than not at all, and the fault logic (age checks,
    silent neighbours) handles late data; best effort trades that for lower latency and no
    head-of-line blocking on a congested radio. Lockstep must not lose a message (both runners
    must see the same inputs): there the links are reliable whatever the setting."""
    reliability = scenario.qos.inter_uav_reliability
    if mode == "lockstep" and reliability != "reliable":
        if logger is not None:
            logger.warning("qos.inter_uav_reliability: best_effort ignored in lockstep (it must not lose "
                           "a message); the links are reliable")
        reliability = "reliable"
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=scenario.qos.inter_uav_depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliability == "reliable"
                      else ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)


# /diagnostics (diagnostic_msgs/DiagnosticArray), as diagnostic_updater publishes it.
DIAGNOSTICS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
