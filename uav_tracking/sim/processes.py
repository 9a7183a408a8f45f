"""Child processes that never outlive their parent, and termination signals as exceptions.

Two tools shared by ``uav-tracking system`` (one OS process per ROS node) and the Monte Carlo
pool (fork workers):

- :func:`die_with_parent`: asks the kernel (Linux ``prctl(PR_SET_PDEATHSIG)``) to send a signal
  to the calling process when the thread that created it ends, whatever the cause (SIGKILL
  included). Called in a child between fork and exec (``preexec_fn``) or in a pool initializer.
- :func:`signals_raise`: while active, SIGTERM and SIGHUP (what ``timeout``, CI runners,
  ``docker stop`` and a closed terminal send) raise :class:`Terminated` in the main thread, as
  Ctrl-C raises KeyboardInterrupt, so that ``finally`` blocks stop the children in order.
"""
from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import signal
import sys
import threading

PR_SET_PDEATHSIG = 1            # <linux/prctl.h>
TERMINATION_SIGNALS = (signal.SIGTERM, signal.SIGHUP)

_libc = None
if sys.platform.startswith("linux"):
    try:                        # loaded once here: nothing to look up in a freshly forked child
        _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError:
        _libc = None


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP received: an interrupt, with the signal (exit status 128 + signum)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)

    @property
    def exit_status(self) -> int:
        return 128 + self.signum


def die_with_parent(signum: int = signal.SIGKILL, parent_pid: int | None = None) -> None:
    """Have the kernel send ``signum`` to this process when its parent (thread) ends.

    With ``parent_pid`` (the parent's pid, read before the fork) a parent that already ended
    before the request took effect is detected, and this process ends at once (``os._exit``:
    nothing of the parent's state is worth cleaning up here). A no-op where ``prctl`` is not
    available (not Linux).
    """
    if _libc is None:
        return
    _libc.prctl(PR_SET_PDEATHSIG, int(signum), 0, 0, 0)
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(128 + int(signum))


def parent_death_preexec(signum: int = signal.SIGTERM):
    """A ``preexec_fn`` for :class:`subprocess.Popen`: the child gets ``signum`` when we end.

    The Popen must be called from the main thread (the kernel watches the creating thread).
    """
    parent_pid = os.getpid()

    def preexec():
        die_with_parent(signum, parent_pid)

    return preexec


STOP_SIGNALS = (signal.SIGINT, *TERMINATION_SIGNALS)
_held: dict = {}                 # the handlers stops_held replaced (main thread only), for release_stops


def forget_interrupt() -> None:
    """Forget a KeyboardInterrupt that was raised inside exec() of a string and then handled.

    CPython (3.11 to 3.13 at least) marks such an interrupt as unhandled even when the caller
    catches it, and a process started with ``python -m`` then ends itself by SIGINT when the main
    module returns: exit status -2, not the 130 the command chose (a Ctrl-C 0.4 s into
    ``python -m uav_tracking.cli system``, while rosbags' type store built its dataclasses, whose
    methods dataclasses exec; 11 of 40 tries). The mark is reset at the start of every exec of a
    string, so one that raises nothing clears it. A KeyboardInterrupt that does leave the main
    module is marked again by the interpreter after this, so that one still ends by SIGINT."""
    exec("pass")


@contextlib.contextmanager
def stops_held():
    """Hold SIGINT, SIGTERM and SIGHUP while the block forks: a stop that arrives is noted, and
    raised again when the block ends, to the handlers it had.

    A stop that arrived while a fork ran the interpreter's at-fork hooks (logging's lock release)
    raised inside the hook, where Python prints the exception and drops it: the stop was lost, and
    with :func:`signals_raise`'s ``once`` every later one too (a SIGHUP 0.6 s into ``system`` let
    the whole mission run and exit 0). Masking the signals is not enough: in a process with other
    threads (DDS's) another thread takes the signal and Python still runs the handler in the main
    thread, in the hook. A child forked here keeps the noting handler until it execs (exec resets
    it) or calls :func:`release_stops` (the pool's initializer does). A handler Python did not
    install (``getsignal`` gives None) or SIG_IGN is left as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    noted = []

    def note(signum, _frame):
        noted.append(signum)

    for signum in STOP_SIGNALS:
        old = signal.getsignal(signum)
        if old is not None and old is not signal.SIG_IGN:
            _held[signum] = signal.signal(signum, note)
    try:
        yield
    finally:
        release_stops()
        for signum in dict.fromkeys(noted):
            signal.raise_signal(signum)


def release_stops() -> None:
    """Give the stop signals back the handlers :func:`stops_held` replaced (in a child forked
    inside it that does not exec, too)."""
    while _held:
        signum, old = _held.popitem()
        signal.signal(signum, old)


@contextlib.contextmanager
def signals_raise(signals=TERMINATION_SIGNALS, once=True):
    """While active, each of ``signals`` raises :class:`Terminated` in the main thread.

    With ``once``, only the first such signal raises (the cleanup that follows is not cut short
    by a second one). Outside the main thread this does nothing (Python allows signal handlers
    only there); a signal the process ignores on entry stays ignored. The previous handlers are
    restored on exit.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    raised = []

    def handler(signum, _frame):
        if once and raised:
            return
        raised.append(signum)
        raise Terminated(signum)

    # A signal ignored on entry stays ignored: under nohup (SIGHUP ignored) a hangup must not stop
    # the mission.
    previous = {s: signal.signal(s, handler) for s in signals if signal.getsignal(s) is not signal.SIG_IGN}
    try:
        yield
    finally:
        for s, old in previous.items():
            signal.signal(s, old)
