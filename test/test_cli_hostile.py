"""Hostile command lines (issue 11, items 10-11): outputs that cannot be written and counts that
mean nothing are refused before any work starts, with one line on stderr and exit status 2."""
from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from conftest import CONFIG

PAPER = str(CONFIG / "paper_2uav.yaml")


def run_cli(*args, timeout=30.0):
    """(exit status, stderr, wall seconds) of ``uav-tracking ARGS`` as a subprocess."""
    started = time.monotonic()
    done = subprocess.run([sys.executable, "-m", "uav_tracking.cli", *args], capture_output=True,
                          text=True, timeout=timeout)
    return done.returncode, done.stderr, time.monotonic() - started


def assert_refused(args, names, limit=15.0):
    code, err, wall = run_cli(*args)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, (args, code, err)
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for name in names:
        assert name in lines[0], (name, lines[0])
    assert wall < limit, f"refused only after {wall:.1f} s: the check must come before the work"


@pytest.fixture
def a_file(tmp_path):
    path = tmp_path / "plain_file"
    path.write_text("x")
    return path


@pytest.mark.parametrize("command", [
    ["simulate", "--config", PAPER],
    ["system", "--config", PAPER],
    ["analyze", "bags/none"],
])
@pytest.mark.parametrize("option", ["--json", "--trace"])
def test_output_file_that_is_a_directory_or_under_a_file(command, option, tmp_path, a_file):
    assert_refused([*command, option, str(tmp_path)], [option, str(tmp_path), "directory"])
    under = a_file / "x.out"
    assert_refused([*command, option, str(under)], [option, str(under), "file"])


@pytest.mark.parametrize("command", [["simulate", "--config", PAPER], ["system", "--config", PAPER]])
def test_plots_folder_that_is_a_file(command, a_file):
    assert_refused([*command, "--plots", str(a_file)], ["--plots", str(a_file)])


def test_system_bag_under_a_file_or_existing(a_file, tmp_path):
    assert_refused(["system", "--config", PAPER, "--bag", str(a_file / "bag")], ["--bag"])
    assert_refused(["system", "--config", PAPER, "--bag", str(tmp_path)], ["--bag", "exists"])


def test_bench_and_experiment_outputs_checked_first(a_file):
    assert_refused(["bench", "--json", str(a_file / "b.json")], ["--json"])
    assert_refused(["experiment", "table2", "--out", str(a_file)], ["--out"])
    assert_refused(["report", "--quick", "--out", str(a_file / "r")], ["--out"])
    assert_refused(["montecarlo", "--config", PAPER, "--runs", "2", "--json", str(a_file / "m")], ["--json"])


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere: an unwritable folder needs a non-root user")
def test_unwritable_folder(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o555)
    assert_refused(["simulate", "--config", PAPER, "--json", str(locked / "m.json")], ["--json", "not writable"])


@pytest.mark.parametrize("args,name", [
    (["montecarlo", "--config", PAPER, "--runs", "0"], "--runs"),
    (["montecarlo", "--config", PAPER, "--runs", "-1"], "--runs"),
    (["montecarlo", "--config", PAPER, "--workers", "0"], "--workers"),
    (["experiment", "table2", "--runs", "0"], "--runs"),
    (["experiment", "table2", "--workers", "-3"], "--workers"),
    (["report", "--out", "out/x", "--workers", "0"], "--workers"),
    (["montecarlo", "--config", PAPER, "--runs", "two"], "--runs"),
])
def test_non_positive_counts(args, name):
    assert_refused(args, [name])


def test_an_existing_output_file_is_overwritten(tmp_path):
    from uav_tracking.cli import check_output

    existing = tmp_path / "m.json"
    existing.write_text("{}")
    check_output(existing, "--json")            # no error: a file may be replaced


def test_workers_capped_at_runs_and_cpus():
    from uav_tracking.cli import usable_workers

    cpus = os.cpu_count() or 1
    assert usable_workers(1000, 3) == min(3, cpus)
    assert usable_workers(1000) == cpus
    assert usable_workers(1, 100) == 1


def test_thousand_workers_run_two(tmp_path):
    """--workers 1000 with two runs: the run says it uses at most two workers and succeeds."""
    done = subprocess.run([sys.executable, "-m", "uav_tracking.cli", "montecarlo", "--config", PAPER,
                           "--runs", "2", "--workers", "1000", "--json", str(tmp_path / "m.json")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    cpus = os.cpu_count() or 1
    assert f"--workers 1000: using {min(2, cpus)}" in done.stderr
    assert (tmp_path / "m.json").exists()


@pytest.mark.parametrize("setting,name", [("safety.enabled=maybe", "safety.enabled"),
                                          ("planner.horizn=3", "planner.horizn"),
                                          ("nonsense", "--set"), ("planner.horizon=1", "planner.horizon")])
def test_bad_set_overrides(setting, name):
    assert_refused(["simulate", "--config", PAPER, "--set", setting], [name])


def test_set_overrides_a_key(tmp_path):
    from uav_tracking.sim.scenario import load_scenario

    scenario = load_scenario(PAPER, settings=["safety.enabled=false", "uav2.radar_phase=0.25",
                                              "estimator.fusion=covariance_intersection"])
    assert not scenario.agent.safety.enabled
    assert scenario.uavs[1].profile.radar.phase == 0.25 and scenario.uavs[0].profile.radar.phase == 0.0
    assert scenario.agent.estimator.fusion == "covariance_intersection"


def test_a_closed_pipe_is_no_traceback():
    done = subprocess.run(f"{sys.executable} -m uav_tracking.cli simulate --config {PAPER} --duration 20 | head -c 10",
                          shell=True, capture_output=True, text=True, timeout=60)
    assert "Traceback" not in done.stderr


@pytest.mark.parametrize("rate,fragment", [("1e9", "at most 1000"), ("nan", "--rate"), ("-3", "--rate"),
                                           ("inf", "--rate")])
def test_a_real_time_rate_no_clock_can_run_is_refused_before_any_node_starts(rate, fragment):
    assert_refused(["system", "--config", PAPER, "--mode", "realtime", "--rate", rate], ["--rate", fragment])
