"""How a node process ends when it does not by itself: stop signals, and a process stuck at its exit.

**Stop signals** (:class:`StopRequest`): SIGINT, SIGTERM and SIGHUP end the spin loop of
:func:`.host.run_nodes`, which closes the nodes in order; a process still running
:data:`STOP_DEADLINE_S` later writes where it is and is ended by SIGALRM (status -14; 142 in a
shell), as below.

**Stuck at the exit.** A vehicle_sim run by hand once heard the mission's end, logged it, and
was still running 120 s later (one test in the fourteenth sitting's six full runs; not
reproduced in 160 runs since). So a process that ``run_nodes`` runs keeps a deadline whenever
only its exit is left:

- from a node's hearing of ``/mission/end`` (:func:`.common.exit_on_mission_end`): the grace its
  process gives the other nodes to hear it, plus :data:`STUCK_EXIT_S`;
- none while its nodes ``close`` (a bag's close is never cut short, but by a stop signal's
  deadline);
- :data:`STUCK_EXIT_S` once every close has run (destroying the nodes, rclpy's shutdown);
- at the interpreter's exit (the executor's and Fast DDS's teardown, a one-process host of 50
  UAVs spent about 15 s in Fast DDS's exit handler under load): :data:`EXIT_DEADLINE_S`, or
  what is left of a stop signal's :data:`STOP_DEADLINE_S`, counted from the signal.

The soonest deadline holds. At it, faulthandler writes every thread's Python traceback to
stderr (a node's log; the terminal for ``system``'s one-process host and its orchestrator): its
watchdog is a C thread, which writes even while a C++ call holds the GIL. :data:`KILL_AFTER_S`
later the kernel's default action for SIGALRM ends the process, even in its C exit handlers,
where faulthandler no longer runs (so no traceback from there). ``system`` names
every node its deadline ended (:func:`report_deadline_ends`).
"""
from __future__ import annotations

import atexit
import faulthandler
import signal
import sys
import time

from ..sim.processes import STOP_SIGNALS      # SIGINT, SIGTERM, SIGHUP

STOP_DEADLINE_S = 4.0   # s after a stop signal: a node that has not exited by then is ended
STUCK_EXIT_S = 30.0     # s a node process may take to exit once it has nothing else to do
EXIT_DEADLINE_S = 120.0  # s for the interpreter's exit (rclpy's and Fast DDS's teardown)
KILL_AFTER_S = 1.0      # s from a deadline's tracebacks to SIGALRM
END_HEARD = "the orchestrator ended the mission"      # a node's log line when it hears the end
_due: dict = {}         # "stop", "stuck": the time.monotonic() of the deadline
_enabled = False        # arm() arms (run_nodes is running)
_registered = False     # the interpreter's exit has its deadline
_stop_due = None        # a stop signal's deadline, kept for the interpreter's exit
_changes = 0            # _program() calls: a stop signal's handler may run inside one


class StopRequest:
    """SIGINT, SIGTERM and SIGHUP set ``requested`` (the spin loop then ends and the node closes
    in order); a node still running :data:`STOP_DEADLINE_S` later is ended (module docstring)."""

    def __init__(self):
        self.requested = None
        self.previous = {s: signal.signal(s, self.handle) for s in STOP_SIGNALS}

    def handle(self, signum, _frame):
        global _stop_due
        if self.requested is None:
            self.requested = signum
            _set("stop", STOP_DEADLINE_S)
            _stop_due = _due["stop"]

    def restore(self):
        """Put the previous handlers back, then cancel the deadline (the node has closed; the
        interpreter's exit keeps it)."""
        for s, old in self.previous.items():
            signal.signal(s, old)
        _due.pop("stop", None)
        _program()


def enable() -> None:
    """This process is the nodes' own (:func:`.host.run_nodes`): :func:`arm` may end it, and its
    interpreter's exit has a deadline (from then on, for good: a program that calls run_nodes
    and goes on has :data:`EXIT_DEADLINE_S` for its own exit, or a stop signal's, if one came)."""
    global _enabled, _registered
    if not _registered:
        atexit.register(_at_exit)
        _registered = True
    _enabled = True


def disable() -> None:
    """Cancel the stuck deadline and stop arming (``run_nodes`` returns to its caller)."""
    global _enabled
    disarm()
    _enabled = False


def arm(seconds: float | None = None) -> None:
    """From now on, this process has ``seconds`` (default :data:`STUCK_EXIT_S`) to exit, or less
    if a deadline already set is sooner; nothing unless :func:`enable` was called."""
    if _enabled:
        _set("stuck", STUCK_EXIT_S if seconds is None else seconds)


def disarm() -> None:
    """Cancel the stuck deadline (a stop signal's stays)."""
    _due.pop("stuck", None)
    _program()


def _at_exit() -> None:
    _set("stuck", EXIT_DEADLINE_S)
    if _stop_due is not None:                 # the stop's deadline, counted from its signal
        _due["stop"] = _stop_due
        _program()


def _set(reason: str, seconds: float) -> None:
    due = time.monotonic() + seconds
    _due[reason] = min(_due.get(reason, due), due)
    _program()


def _program() -> None:
    """faulthandler's tracebacks at the soonest deadline, SIGALRM :data:`KILL_AFTER_S` later (a
    real-time interval timer: exact, where alarm() counts whole seconds); neither without one."""
    global _changes
    _changes += 1
    mine = _changes
    if not _due:
        faulthandler.cancel_dump_traceback_later()
        signal.setitimer(signal.ITIMER_REAL, 0.0)
    else:
        left = max(min(_due.values()) - time.monotonic(), 1e-3)
        faulthandler.dump_traceback_later(left)
        signal.setitimer(signal.ITIMER_REAL, left + KILL_AFTER_S)
    if _changes != mine:          # a stop signal's handler ran in between: its deadline holds
        _program()


# -- the launcher's side (``system``) ---------------------------------------------------------
def report_deadline_ends(graph, on_terminal=()) -> None:
    """Warn of each child of ``graph`` (a :class:`.system.Graph`) that its deadline ended (status
    -SIGALRM), and where its tracebacks are: its log, or the terminal for ``on_terminal``."""
    for name, process in graph.processes.items():
        if process.returncode == -signal.SIGALRM:
            where = "on stderr above" if name in on_terminal else f"in {graph.log_path(name)}"
            print(f"uav-tracking: warning: {name} did not exit in time and was ended by its deadline "
                  f"(where it was: its threads' tracebacks {where}, unless it was past Python)", file=sys.stderr)
