"""Monte Carlo runs of a scenario over seeds, in worker processes."""
from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
import multiprocessing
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


def run_montecarlo(scenario, seeds, workers: int = 1, progress=None):
    """[(metrics, series)] for each seed, in seed order; ``progress(done, total)`` after each run."""
    seeds = list(seeds)
    tasks = [(scenario, seed) for seed in seeds]
    results = []
    if workers <= 1:
        for done, task in enumerate(tasks, start=1):
            results.append(_run(task))
            if progress:
                progress(done, len(tasks))
        return results
    context = multiprocessing.get_context("fork")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        for done, result in enumerate(pool.map(_run, tasks), start=1):
            results.append(result)
            if progress:
                progress(done, len(tasks))
    return results
