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
    # counts and numbers that would run for ever or fill the memory; digits of other scripts
    (["montecarlo", "--config", PAPER, "--runs", "1000000000"], "at most 100000"),
    (["sweep", "--config", PAPER, "--set", "duration=10.0,12.0", "--runs", "60000", "--out", "/tmp/uav_sw"],
     "more than 100000 missions"),
    (["replay", "bags", "--rate", "1e-300"], "from 0.01"),
    (["replay", "bags", "--wait", "1e300"], "at most 3600"),
    (["simulate", "--config", PAPER, "--seed", "\u0661\u0662"], "--seed"),
    (["simulate", "--config", PAPER, "--duration", "\uff11\uff10"], "--duration"),
    (["simulate", "--config", PAPER, "--duration", "1_0"], "--duration"),     # was 10 s; text in a scenario file
    (["simulate", "--config", PAPER, "--seed", "1_000"], "--seed"),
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


@pytest.mark.parametrize("rate,fragment", [("1e9", "to 1000"), ("nan", "--rate"), ("-3", "--rate"),
                                           ("inf", "--rate"), ("1e-9", "from 0.01")])
def test_a_real_time_rate_no_clock_can_run_is_refused_before_any_node_starts(rate, fragment):
    assert_refused(["system", "--config", PAPER, "--mode", "realtime", "--rate", rate], ["--rate", fragment])


def test_an_output_never_overwrites_an_input_or_another_output(tmp_path):
    """An output path equal to an input, inside an input bag folder, inside the bag being recorded
    or equal to another output is refused before any work (it destroyed the input, exit 0)."""
    config = tmp_path / "x.yaml"
    config.write_text(open(PAPER).read())
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("x")
    for args, names in [
        (["simulate", "--config", config, "--json", config], ["--json", "input --config"]),
        (["simulate", "--config", PAPER, "--json", tmp_path / "a", "--trace", tmp_path / "a"], ["--trace", "output --json"]),
        (["analyze", bag, "--json", bag / "metadata.yaml"], ["--json", "lies inside the input bag"]),
        (["analyze", bag, "--trace", bag / "bag.mcap"], ["--trace", "lies inside the input bag"]),
        (["system", "--config", PAPER, "--bag", tmp_path / "new", "--json", tmp_path / "new"], ["--json", "--bag"]),
        (["system", "--config", PAPER, "--bag", tmp_path / "new", "--trace", tmp_path / "new" / "t.csv"],
         ["--trace", "--bag"]),
    ]:
        assert_refused([str(a) for a in args], names)
    assert config.read_text() == open(PAPER).read() and (bag / "metadata.yaml").read_text() == "x"


def test_an_empty_path_or_a_file_name_ending_in_a_slash_is_refused(tmp_path):
    for args, names in [(["simulate", "--config", ""], ["--config: an empty path"]),
                        (["analyze", ""], ["an empty path"]),
                        (["simulate", "--config", PAPER, "--json", ""], ["--json: an empty path"]),
                        (["simulate", "--config", PAPER, "--json", f"{tmp_path}/new/"], ["--json", "ends with '/'"])]:
        assert_refused(args, names)


def test_an_output_the_system_refuses_is_one_line(tmp_path):
    """A full disk, /proc, a name too long: exit 2 with the reason (they were tracebacks, some only
    after the whole run)."""
    for option, path, reason in [("--json", "/dev/full", "No space left"), ("--trace", "/proc/x.csv", "No such file"),
                                 ("--json", str(tmp_path / ("a" * 300)), "File name too long")]:
        code, err, _ = run_cli("simulate", "--config", PAPER, "--duration", "2", option, path)
        assert code == 2 and "Traceback" not in err and reason in err, err


def test_system_reads_the_trajectory_file_before_it_starts_any_node(tmp_path):
    """A bad .plt: exit 2 before any node starts and no bag folder left behind (it was exit 1 from
    target_sim, with a partial bag)."""
    track = tmp_path / "track.plt"
    track.write_text("Geolife trajectory\r\nWGS 84\r\nAltitude is in Feet\r\nReserved 3\r\n"
                     "0,2,255,My Track,0,0,2,8421376\r\n0\r\n91.0,116.3,0,100,39744.0,2008-10-23,00:00:00\r\n")
    config = tmp_path / "recorded.yaml"
    config.write_text((CONFIG / "real_trajectory_2uav.yaml").read_text().replace(
        "../shared/data/geolife/20090521231053.plt", str(track)).replace("first_fix: 160", "first_fix: 0")
        .replace("last_fix: 1002", "last_fix: -1"))
    assert_refused(["system", "--config", str(config), "--duration", "10", "--bag", str(tmp_path / "bag")],
                   [str(track)], limit=20.0)
    assert not (tmp_path / "bag").exists()


def test_a_rate_without_real_time_is_refused_not_ignored():
    """`system --rate 5` in lockstep ran at its own pace: the rate was silently ignored."""
    assert_refused(["system", "--config", PAPER, "--rate", "5", "--duration", "10"],
                   ["--rate", "only with --mode realtime"])
