"""How the orchestrator records its bag: chunk compression and the rate of the visualisation topics.

A module of its own (no rosbags import) so that the command line can offer the choices cheaply.

The default compression was chosen by measurement on the demo mission (2 UAVs, 1000 s, 2000
steps, visualisation topics at 1 s): ``uav-tracking system --config config/paper_2uav.yaml --seed 1
--bag /tmp/x --compression C`` gives a 19.0 MB MCAP file with ``none`` and 4.6 MB with ``zstd``
(level 3, one chunk per second of mission): 1.14 against 0.28 MB per simulated minute. The
recorder's CPU for the same 36 005 messages (the demo bag re-recorded through
:class:`~uav_tracking.ros.bag.BagRecorder`, ``time.process_time`` around its writes and close,
median of 5, on this 2-core machine under load): 0.33 s with ``none``, 0.36-0.39 s with
``zstd``; the whole run's CPU (``/usr/bin/time``, every process) was 47.9 s and 47.2 s. So zstd:
4 times smaller for about 0.05 s of CPU per 1000 s mission.
"""

COMPRESSIONS = ("zstd", "none")          # MCAP chunk compression (rosbag2's storage-level compression)
DEFAULT_COMPRESSION = "zstd"

# Recorded once per this much mission time (s); 0 = every message. The rest of the topics (the
# diagnostics included: `analyze` needs every step's) are recorded at every message.
VISUALISATION_ONLY = ("predicted_path", "markers")
DEFAULT_VISUALISATION_PERIOD = 1.0


class PeriodSlots:
    """Once per ``period`` of mission time: a stamp is due when it falls in a slot
    floor(t / period) not seen before (0: every stamp). The recorder keeps the visualisation
    topics by this rule and ``uav_node`` publishes them by it, so with the same period the node
    builds only the messages the bag keeps (each costs more to build than the step's plan)."""

    def __init__(self, period_s: float):
        from ..core.wire import nanoseconds       # here: the command line imports this module for its choices

        self.period_ns = nanoseconds(float(period_s))
        self.last_slot = None

    def due(self, stamp_ns: int) -> bool:
        if self.period_ns <= 0:
            return True
        slot = int(stamp_ns) // self.period_ns
        if slot == self.last_slot:
            return False
        self.last_slot = slot
        return True
