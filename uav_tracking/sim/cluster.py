"""Mission batches on a Dask distributed cluster (``--scheduler``), the same results as the pool's.

``with missions_on(scheduler, workers): ...`` makes every :func:`~uav_tracking.sim.montecarlo.run_missions`
call inside it (the experiments', ``montecarlo``'s, ``sweep``'s) submit its missions to Dask:

- ``scheduler="local"``: a :class:`distributed.LocalCluster` started here, ``workers`` worker
  processes (2 if not given) of one thread each, no dashboard, listening on 127.0.0.1 only;
- any other string: the address of a running scheduler (``tcp://host:8786``); its workers must
  be able to import this package (``uav_tracking``, same version: the tasks name its functions);
- ``None`` or ``""``: nothing changes (today's in-process loop or fork pool).

Process hygiene as for the pool: every worker of a local cluster asks the kernel for SIGKILL when
its parent ends (a worker preload, :func:`dask_setup`), whatever ends it; SIGTERM and SIGHUP
raise :class:`~uav_tracking.sim.processes.Terminated` while the cluster lives, and any exception
leaving the ``with`` block SIGKILLs the local workers before the cluster is closed.

Dask is imported only here, and only when a scheduler is asked for (``uav-tracking --help``
must stay fast). A bad or unreachable address is a :class:`ConfigError` (exit status 2).
"""
from __future__ import annotations

import asyncio
import contextlib
import contextvars
import logging
import os
import signal
import socket

from .scenario import ConfigError

CONNECT_TIMEOUT_S = 10.0
SCHEMES = ("tcp", "tls", "ws", "wss")       # the schemes of a scheduler on another host
NANNY_CHILD = "Dask Worker process (from Nanny)"   # distributed.nanny names its worker processes so
_ACTIVE: contextvars.ContextVar = contextvars.ContextVar("uav_tracking_missions_on", default=None)


def active():
    """The :class:`DaskMissions` of the innermost ``missions_on`` block, or None (the pool)."""
    return _ACTIVE.get()


@contextlib.contextmanager
def missions_on(scheduler: str | None, workers: int | None = None):
    """Run the mission batches of this block on ``scheduler`` (see the module docstring)."""
    if scheduler is None or str(scheduler).strip() == "":
        yield None
        return
    from .processes import signals_raise

    with signals_raise():
        missions = DaskMissions(str(scheduler).strip(), workers)
        token = _ACTIVE.set(missions)
        try:
            yield missions
        except BaseException:
            missions.kill()
            raise
        finally:
            _ACTIVE.reset(token)
            missions.close()


def dask_setup(worker=None) -> None:
    """Worker preload of a local cluster: SIGKILL from the kernel when the parent process ends.

    A worker is a spawned child of the process that started the cluster (its nanny runs there, in
    the cluster's event-loop thread: the signal also comes when that thread ends, i.e. at the
    latest when the cluster closes); if that process is already gone, the worker ends at once.
    Distributed's own watch of the parent usually ends a worker too, but it needs a thread of the
    worker to get to run (and a clean exit); the kernel's signal needs nothing of the worker.
    """
    import multiprocessing

    from .processes import TERMINATION_SIGNALS, die_with_parent

    with contextlib.suppress(ValueError):          # only the main thread may set handlers
        for signum in TERMINATION_SIGNALS:
            signal.signal(signum, signal.SIG_DFL)
    parent = multiprocessing.parent_process()
    die_with_parent(signal.SIGKILL, parent.pid if parent is not None else None)


def _quiet_dask_logs(level=logging.ERROR) -> None:
    for name in ("distributed", "distributed.nanny", "distributed.scheduler", "distributed.worker",
                 "distributed.core", "distributed.comm", "distributed.client", "tornado"):
        logging.getLogger(name).setLevel(level)


def _check_address(address: str) -> None:
    """A ConfigError naming ``--scheduler`` if ``address`` is malformed or nothing listens there."""
    from distributed.comm.addressing import get_address_host_port, parse_address

    where = f"--scheduler {address}"
    expected = "expected 'local' or tcp://HOST:PORT (also tls://, ws://, wss://)"
    try:
        scheme, _ = parse_address(address)
        host, port = get_address_host_port(address)
    except (ValueError, TypeError) as error:
        raise ConfigError(f"{where}: not a scheduler address ({error}; {expected})") from None
    if scheme not in SCHEMES:
        raise ConfigError(f"{where}: not a scheduler address (scheme {scheme}://; {expected})")
    if not 0 < port < 65536:
        raise ConfigError(f"{where}: not a scheduler address (port {port} outside 1..65535)")
    try:
        socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S).close()
    except (OSError, OverflowError, ValueError) as error:
        raise ConfigError(f"{where}: cannot connect ({error})") from None
    try:                 # the Client would wait forever for the handshake of another kind of server
        identity = asyncio.run(asyncio.wait_for(_identity(address), CONNECT_TIMEOUT_S))
    except (OSError, ValueError, TypeError, asyncio.TimeoutError, EOFError) as error:
        identity = error
    if not isinstance(identity, dict) or identity.get("type") != "Scheduler":
        raise ConfigError(f"{where}: no Dask scheduler answers there (something listens on port {port}, "
                          f"but it did not identify as a scheduler within {CONNECT_TIMEOUT_S:.0f} s)")


async def _identity(address: str):
    """The ``identity`` reply of the Dask server at ``address``."""
    from distributed.comm import connect

    comm = await connect(address, timeout=CONNECT_TIMEOUT_S)
    try:
        await comm.write({"op": "identity", "reply": True})
        return await comm.read()
    finally:
        comm.abort()


def _discard_failed_client(error) -> None:
    """Close the half-made Client of a failed connection now, while its loop runs (left to the
    garbage collector, it would wait 20 s at exit and print a traceback)."""
    from distributed import Client

    frame = error.__traceback__
    while frame is not None:
        client = frame.tb_frame.f_locals.get("self")
        if isinstance(client, Client):
            with contextlib.suppress(Exception):
                client.close(timeout=2)
            client.status = "closed"
            break
        frame = frame.tb_next
    error.__traceback__ = None


class DaskMissions:
    """A Dask client (and the local cluster it started, if any) that runs mission tasks."""

    def __init__(self, scheduler: str, workers: int | None = None):
        self.scheduler = scheduler
        self.cluster = None
        self.client = None
        _quiet_dask_logs()
        from distributed import Client

        if scheduler == "local":
            from distributed import LocalCluster
            from distributed.deploy.spec import SpecCluster

            before = set(SpecCluster._instances)
            try:
                self.cluster = LocalCluster(n_workers=int(workers or 2), threads_per_worker=1, processes=True,
                                            host="127.0.0.1", dashboard_address=None, scheduler_port=0,
                                            silence_logs=logging.ERROR, preload=["uav_tracking.sim.cluster"])
                self.client = Client(self.cluster, set_as_default=False)
            except BaseException:          # a signal or a failure half-way through the start
                self.kill()
                _abandon(set(SpecCluster._instances) - before)
                self.client = self.cluster = None
                raise
            return
        _check_address(scheduler)
        try:
            self.client = Client(scheduler, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except (OSError, ValueError, TypeError, TimeoutError) as error:
            _discard_failed_client(error)
            raise ConfigError(f"--scheduler {scheduler}: cannot connect ({error}; is a Dask "
                              f"scheduler listening there?)") from None

    def run(self, function, tasks, progress=None) -> list:
        """[function(task)] in task order; ``progress(done, total)`` as each one completes."""
        from distributed import as_completed

        tasks = list(tasks)
        if not tasks:
            return []
        futures = [self.client.submit(function, task, pure=False) for task in tasks]   # unique keys
        index = {future.key: n for n, future in enumerate(futures)}
        results = [None] * len(tasks)
        try:
            for done, future in enumerate(as_completed(futures, loop=self.client.loop), start=1):
                results[index[future.key]] = future.result()
                if progress:
                    progress(done, len(tasks))
        except BaseException:
            self.client.cancel(futures, force=True)
            raise
        return results

    def worker_pids(self) -> list[int]:
        """The PIDs of the local cluster's worker processes (none for a remote scheduler)."""
        pids = []
        for nanny in list(getattr(self.cluster, "workers", {}).values()):
            pid = getattr(nanny, "pid", None)
            if pid:
                pids.append(int(pid))
        return pids

    def kill(self) -> None:
        """SIGKILL the local workers now (a signal or a failure: no graceful shutdown to wait for).

        The workers are this process's multiprocessing children that the nannies started (also
        those of a cluster whose start was cut short, which has no worker list yet)."""
        import multiprocessing

        _quiet_dask_logs(logging.CRITICAL + 1)
        logging.getLogger("distributed").disabled = True
        if self.scheduler != "local":
            return
        pids = set(self.worker_pids())
        pids.update(child.pid for child in multiprocessing.active_children()
                    if child.name == NANNY_CHILD and child.pid)
        for pid in pids:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)

    def close(self) -> None:
        from distributed.deploy.spec import SpecCluster

        with contextlib.suppress(Exception):
            if self.client is not None:
                self.client.close(timeout=5)
        with contextlib.suppress(Exception):
            if self.cluster is not None:
                self.cluster.close(timeout=5)
        if self.cluster is not None:               # closed or not, distributed's atexit leaves it be
            _abandon({self.cluster}, SpecCluster)
        self.client = self.cluster = None


def _abandon(clusters, spec_cluster=None) -> None:
    """Leave ``clusters`` (their workers killed) out of distributed's atexit close, which would
    wait on them and print a traceback; stop their event loops."""
    if spec_cluster is None:
        from distributed.deploy.spec import SpecCluster as spec_cluster
    from distributed.core import Status

    for cluster in clusters:
        spec_cluster._instances.discard(cluster)
        with contextlib.suppress(Exception):
            if cluster.status != Status.closed:
                cluster.status = Status.closed
                cluster._loop_runner.stop()
