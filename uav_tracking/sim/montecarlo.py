"""Monte Carlo runs of a scenario over seeds, in worker processes (or on a Dask cluster: see
:mod:`uav_tracking.sim.cluster`).

The workers never outlive the parent: each asks the kernel for SIGKILL when the parent ends
(whatever kills it), and a SIGTERM or SIGHUP to the parent raises
:class:`~uav_tracking.sim.processes.Terminated`, which kills the workers before it propagates.
"""
from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
import multiprocessing
import os
import signal
import time

import numpy as np

from .engine import simulate
from .metrics import compute_metrics, crlb_series


def run_one(scenario, seed: int):
    """(metrics, per-step series) of one mission: the fused estimates' mean squared error (over
    UAVs) and the CRLB over time; a Monte Carlo RMSE is the root of the mean over runs."""
    run = scenario.with_overrides(seed=seed)
    started = time.perf_counter()
    record = simulate(run)
    elapsed = time.perf_counter() - started
    errors = np.sum((record.estimates - record.target[:, None, :]) ** 2, axis=2)
    series = {"times": record.times, "squared_error_m2": np.nanmean(errors, axis=1),
              "crlb_m2": crlb_series(record, run.team)}
    metrics = compute_metrics(record, run)
    metrics["elapsed_s"] = elapsed
    return metrics, series


def _run(args):
    return run_one(*args)


def _init_worker(parent_pid: int) -> None:
    """Pool initializer: die with the parent, and leave SIGTERM/SIGHUP to their default action
    (a fork inherits the parent's handlers, which raise for the parent's cleanup)."""
    from .processes import TERMINATION_SIGNALS, die_with_parent, release_stops

    release_stops()                       # forked inside the parent's stops_held: its handlers back
    for signum in TERMINATION_SIGNALS:
        signal.signal(signum, signal.SIG_DFL)
    die_with_parent(signal.SIGKILL, parent_pid)


def _kill_workers(pool: ProcessPoolExecutor, timeout: float = 10.0) -> None:
    """SIGKILL every worker of ``pool``, shut it down without waiting for running tasks, and join
    its management thread (at most ``timeout`` s).

    The join matters at exit: CPython 3.11's exit hook for process pools writes to each pool's
    wakeup pipe, and a management thread still tearing down a broken pool can close that pipe
    between the hook's check and its write ("OSError: Bad file descriptor" on stderr after a
    SIGTERM). Once the thread has ended, the pipe is closed and the hook skips it.
    """
    manager = getattr(pool, "_executor_manager_thread", None)
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        if process.is_alive():
            process.kill()
    pool.shutdown(wait=False, cancel_futures=True)
    if manager is not None:
        manager.join(timeout)


def run_montecarlo(scenario, seeds, workers: int = 1, progress=None):
    """[(metrics, series)] for each seed, in seed order; ``progress(done, total)`` after each run."""
    return run_missions([(scenario, seed) for seed in seeds], workers, progress)


def run_missions(tasks, workers: int = 1, progress=None):
    """[(metrics, series)] of each (scenario, seed) task, in task order: on the Dask cluster of the
    enclosing :func:`~uav_tracking.sim.cluster.missions_on` block if there is one, else in a fork
    pool of ``workers`` processes if workers > 1, else here. The results are the same either way."""
    from .cluster import active

    tasks = list(tasks)
    results = []
    dask = active()
    if dask is not None:
        return dask.run(_run, tasks, progress)
    if workers <= 1:
        for done, task in enumerate(tasks, start=1):
            results.append(_run(task))
            if progress:
                progress(done, len(tasks))
        return results
    from .processes import signals_raise, stops_held

    context = multiprocessing.get_context("fork")
    with signals_raise():
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker,
                                   initargs=(os.getpid(),))
        try:
            with stops_held():                 # the workers fork as the tasks are submitted
                running = pool.map(_run, tasks)
            for done, result in enumerate(running, start=1):
                results.append(result)
                if progress:
                    progress(done, len(tasks))
        except BaseException:          # Ctrl-C, SIGTERM, SIGHUP or a failed run: no worker survives
            _kill_workers(pool)
            raise
        pool.shutdown(wait=True)
    return results
