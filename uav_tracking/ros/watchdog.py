"""How a node process ends when it does not by itself: stop signals, and a process stuck at its exit.

**Stop signals** (:class:`StopRequest`): SIGINT, SIGTERM and SIGHUP end the spin loop of
:func:`.host.run_nodes`, which closes the nodes in order; a process still running
:data:`STOP_DEADLINE_S` later is ended by SIGALRM.

**Stuck at the exit.** A vehicle_sim run by hand once heard the mission's end, logged it, and
was still running 120 s later (one test in the fourteenth sitting's six full runs; not
reproduced in 160 runs since). So a process that ``run_nodes`` runs keeps a deadline whenever
only its exit is left:

- from a node's hearing of ``/mission/end`` (:func:`.common.exit_on_mission_end`): the grace its
  process gives the other nodes to hear it, plus :data:`STUCK_EXIT_S`;
- none while its nodes ``close`` (a bag's close is never cut short; after a stop signal,
  :data:`STOP_DEADLINE_S` still runs);
- :data:`STUCK_EXIT_S` once every close has run (destroying the nodes, rclpy's shutdown), and
  again at the interpreter's exit (the executor's and Fast DDS's teardown).

At the deadline faulthandler writes every thread's Python traceback to stderr (a node's log; the
terminal for ``system``'s one-process host and its orchestrator): its watchdog is a C thread,
which writes even while a C++ call holds the GIL. A second later the kernel's default action
for SIGALRM ends the process (status -14; 142 in a shell), even in the C exit handlers, where
faulthandler no longer runs. SIGUSR1 writes the tracebacks at any time: ``system`` sends it to a
node still running 5 s after the mission's end, before it stops that node.
"""
from __future__ import annotations

import atexit
import faulthandler
import math
import signal
import sys
import time

from ..sim.processes import STOP_SIGNALS      # SIGINT, SIGTERM, SIGHUP

BAG_CLOSED = "bag closed:"     # the orchestrator's log line once its close has run (its bag is whole)
STOP_DEADLINE_S = 4     # s after a stop signal: SIGALRM ends a node that has not exited by then
STUCK_EXIT_S = 30.0     # s a node process may take to exit once it has nothing else to do
_enabled = False        # arm() arms (run_nodes is running)
_registered = False     # SIGUSR1 and the exit's deadline are set up


class StopRequest:
    """SIGINT, SIGTERM and SIGHUP set ``requested`` (the spin loop then ends and the node closes
    in order); a node still running ``STOP_DEADLINE_S`` later is ended by SIGALRM."""

    def __init__(self):
        self.requested = None
        self.previous = {s: signal.signal(s, self.handle) for s in STOP_SIGNALS}

    def handle(self, signum, _frame):
        if self.requested is None:
            self.requested = signum
            _sooner_alarm(STOP_DEADLINE_S)

    def restore(self):
        """Put the previous handlers back and cancel the deadline (the node has closed)."""
        signal.alarm(0)
        for s, old in self.previous.items():
            signal.signal(s, old)


def enable() -> None:
    """This process is the nodes' own (:func:`.host.run_nodes`): :func:`arm` may end it, SIGUSR1
    writes its tracebacks, and its interpreter's exit has a deadline (from then on, for good)."""
    global _enabled, _registered
    if not _registered:
        faulthandler.register(signal.SIGUSR1, all_threads=True)
        atexit.register(_at_exit)
        _registered = True
    _enabled = True


def _at_exit() -> None:
    _arm(STUCK_EXIT_S)


def disable() -> None:
    """Cancel the deadline and stop arming (``run_nodes`` returns to its caller)."""
    global _enabled
    disarm()
    _enabled = False


def arm(seconds: float | None = None) -> None:
    """From now on, this process has ``seconds`` (default :data:`STUCK_EXIT_S`) to exit, or a
    sooner deadline already set (a stop signal's); nothing unless :func:`enable` was called."""
    if _enabled:
        _arm(STUCK_EXIT_S if seconds is None else seconds)


def disarm() -> None:
    """Cancel the deadline (call it only while no stop signal's deadline is running)."""
    faulthandler.cancel_dump_traceback_later()
    signal.alarm(0)


def _arm(seconds: float) -> None:
    faulthandler.dump_traceback_later(seconds)
    _sooner_alarm(math.ceil(seconds) + 1)


def _sooner_alarm(seconds: int) -> None:
    """SIGALRM in ``seconds``, or when the one pending was due, if sooner."""
    pending = signal.alarm(0)
    signal.alarm(min(pending, seconds) if pending else seconds)


# -- the launcher's side (``system``) ---------------------------------------------------------
def wait_or_report_stuck(graph, seconds: float) -> None:
    """Wait up to ``seconds`` for every child of ``graph`` (a :class:`.system.Graph`) to exit; warn
    of those still running, and have each write its threads' tracebacks to its log (SIGUSR1:
    :func:`enable`), before they are stopped."""
    if graph.wait_for_exit(seconds):
        return
    stuck = [name for name, process in graph.processes.items() if process.poll() is None]
    for name in stuck:
        graph.processes[name].send_signal(signal.SIGUSR1)
    time.sleep(0.5)                  # faulthandler writes from the signal handler, at once
    print(f"uav-tracking: warning: {', '.join(stuck)} still running {seconds:g} s after the mission's end: "
          f"stopping {'it' if len(stuck) == 1 else 'them'} (where each was: the tracebacks in "
          f"{', '.join(str(graph.log_dir / f'{name}.log') for name in stuck)})", file=sys.stderr)


def ended_after_its_work(graph, name: str) -> bool:
    """Whether the orchestrator (``graph``'s child ``name``) was ended by its deadline after it
    closed the bag (its log holds :data:`BAG_CLOSED`): its work is done, which earns a warning,
    not a failure."""
    if graph.processes[name].returncode != -signal.SIGALRM or BAG_CLOSED not in graph.log_tail(name, 10_000):
        return False
    print(f"uav-tracking: warning: {name} closed the bag, then did not exit: ended by its deadline "
          "(where it was: the tracebacks on stderr above)", file=sys.stderr)
    return True
