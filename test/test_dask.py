"""`--scheduler`: mission batches on a Dask cluster give the pool's results, bit for bit.

A two-worker LocalCluster (`--scheduler local`) and a scheduler started in another process
(`--scheduler tcp://...`) against the fork pool (`--workers 2`); the timing fields (wall-clock)
are the only ones allowed to differ. Bad scheduler addresses exit 2 with one line, and the
start-up path (`--help`) never imports Dask.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys

import numpy as np
import pytest

from conftest import CONFIG, ROOT

CLI = [sys.executable, "-m", "uav_tracking.cli"]
PAPER = str(CONFIG / "paper_2uav.yaml")
SHORT = ["--set", "duration=200.0"]            # 400 steps a run: the whole file stays well under a minute
TIMINGS = ("wall_s", "planner_time_ms", "elapsed_s_per_run")


def _montecarlo(tmp_path, name, *options, runs=8):
    out = tmp_path / f"{name}.json"
    done = subprocess.run([*CLI, "montecarlo", "--config", PAPER, "--runs", str(runs), *SHORT, *options,
                           "--json", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Traceback" not in done.stderr, done.stderr[-3000:]
    summary = json.loads(out.read_text())
    for key in TIMINGS:
        summary.pop(key)
    return summary


def test_local_cluster_montecarlo_equals_the_pool(tmp_path):
    """The acceptance check: `montecarlo --scheduler local --runs 8` == `--workers 2 --runs 8`."""
    pool = _montecarlo(tmp_path, "pool", "--workers", "2")
    dask = _montecarlo(tmp_path, "dask", "--scheduler", "local", "--workers", "2")
    assert pool["runs"] == dask["runs"] == 8
    assert dask == pool


def _without_timing(metrics):
    return {k: v for k, v in metrics.items() if k not in ("elapsed_s", "solve_time_ms")}


def test_every_run_and_series_equal_in_task_order_with_progress_as_completed():
    from uav_tracking.sim.cluster import active, missions_on
    from uav_tracking.sim.montecarlo import run_missions
    from uav_tracking.sim.scenario import load_scenario

    paper = load_scenario(PAPER, settings=["duration=100.0"])
    lvfg = paper.with_overrides("lvfg")
    tasks = [(paper, 3), (lvfg, 1), (paper, 1), (lvfg, 2), (paper, 2)]     # mixed: order must hold
    pool = run_missions(tasks, 2)
    calls = []
    with missions_on("local", 2) as cluster:
        assert active() is cluster and len(cluster.worker_pids()) == 2
        dask = run_missions(tasks, 1, lambda done, total: calls.append((done, total)))
        again = run_missions(tasks[:2], 1)                 # the cluster serves every batch of the block
    assert active() is None
    assert calls == [(n, len(tasks)) for n in range(1, len(tasks) + 1)]
    for (a, sa), (b, sb) in zip(pool, dask):
        assert (a["method"], a["seed"]) == (b["method"], b["seed"])
        assert _without_timing(a) == _without_timing(b)
        assert sa.keys() == sb.keys()
        for key in sa:
            assert np.array_equal(sa[key], sb[key], equal_nan=True), key
    assert [_without_timing(m) for m, _ in again] == [_without_timing(m) for m, _ in pool[:2]]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


SCHEDULER_SCRIPT = """
import logging, sys, time
from distributed import LocalCluster
if __name__ == "__main__":
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None,
                           silence_logs=logging.ERROR, preload=["uav_tracking.sim.cluster"])
    print(cluster.scheduler_address, flush=True)
    sys.stdin.read()                    # until the test closes our stdin
    cluster.close()
"""


def test_a_scheduler_address_gives_the_same_results(tmp_path):
    script = tmp_path / "scheduler.py"
    script.write_text(SCHEDULER_SCRIPT)
    server = subprocess.Popen([sys.executable, str(script)], cwd=ROOT, stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    try:
        address = server.stdout.readline().strip()
        assert address.startswith("tcp://127.0.0.1:"), address
        remote = _montecarlo(tmp_path, "remote", "--scheduler", address, runs=3)
        assert remote == _montecarlo(tmp_path, "pool", "--workers", "2", runs=3)
    finally:
        server.stdin.close()
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            server.send_signal(signal.SIGKILL)
            server.wait()


@pytest.mark.parametrize("address,words", [
    ("nonsense", "not a scheduler address"),
    ("foo://host:1", "not a scheduler address"),
    ("tcp://127.0.0.1:99999", "outside 1..65535"),
    ("tcp://127.0.0.1:{free}", "cannot connect"),
])
def test_a_bad_or_unreachable_scheduler_exits_2_with_one_line(address, words):
    address = address.format(free=_free_port())
    done = subprocess.run([*CLI, "montecarlo", "--config", PAPER, "--runs", "2", "--scheduler", address],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr[-2000:]
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"uav-tracking: error: --scheduler {address}: "), lines
    assert words in lines[0]


def test_a_port_without_a_dask_scheduler_is_refused_not_waited_on(tmp_path, monkeypatch):
    from uav_tracking.sim import cluster
    from uav_tracking.sim.scenario import ConfigError

    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 2.0)
    with socket.socket() as listener:              # accepts, never answers (as an HTTP server would)
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        address = f"tcp://127.0.0.1:{listener.getsockname()[1]}"
        with pytest.raises(ConfigError, match="no Dask scheduler answers there"):
            with cluster.missions_on(address):
                pass


def test_help_and_the_pool_never_import_dask():
    code = ("import sys\nfrom uav_tracking.cli import main\n"
            "try:\n    main(['montecarlo', '--help'])\nexcept SystemExit:\n    pass\n"
            "from uav_tracking.sim.cluster import missions_on\n"
            "with missions_on(None):\n    pass\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "--scheduler ADDRESS" in done.stdout
    assert done.stdout.strip().splitlines()[-1] == "[]"
