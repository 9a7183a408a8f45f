"""The last gaps of the command line's and the scenario loader's validation (found by a hostile
probe): keys that cannot act, bounds that mean nothing, gaps bridged without a word, outputs
created before a refusal, writes and reads that fail without naming the file."""
from __future__ import annotations

import os
from pathlib import Path
import subprocess
import sys
import time

import pytest

from uav_tracking.cli import main
from uav_tracking.sim.scenario import holds_a_track, load_scenario, lowest_tracking_detection_probability

from conftest import ROOT
from test_scenarios_hostile import HEADER, PAPER, edited, one_line_error, write_plt


# -- keys that only mean something with another choice --------------------------------------
@pytest.mark.parametrize("edits,key,choice", [
    ({"planner.min_separation": 50.0}, "planner.min_separation", "planner.objective paper"),
    ({"planner.geometry_tolerance": 0.01}, "planner.geometry_tolerance", "planner.objective paper"),
    ({"target.trajectory_file": "track.plt"}, "target.trajectory_file", "target.model constant_velocity"),
    ({"target.first_fix": 3}, "target.first_fix", "target.model constant_velocity"),
    ({"target.acceleration_std": 0.5}, "target.acceleration_std", "target.model constant_velocity"),
    ({"target.maneuver_time_constant": 5.0}, "target.maneuver_time_constant", "target.model constant_velocity"),
    # a recorded target starts at its first fix: the paper's initial_position would be ignored
    ({"target.model": "recorded", "target.trajectory_file": "track.plt", "target.initial_velocity": None,
      "uav1.initial_state": [0.0, -300.0, 0.0, 20.0, 0.0], "uav2.initial_state": [-100.0, -300.0, 0.0, 20.0, 0.0]},
     "target.initial_position",
     "target.model recorded"),
])
def test_a_key_that_cannot_act_is_said_to_be_ignored(tmp_path, edits, key, choice):
    said = load_scenario(edited(tmp_path, edits)).warnings
    assert len(said) == 1 and said[0].startswith(f"{key}:") and "has no effect" in said[0], said
    assert choice in said[0], said


def test_the_cli_warns_of_an_ignored_key_and_runs(tmp_path, capsys):
    """Warned, not refused: --set switching a shipped file's choice leaves the other's keys there."""
    path = edited(tmp_path, {"planner.min_separation": 50.0})
    assert main(["simulate", "--config", str(path), "--duration", "5.0"]) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert warnings == [f"uav-tracking: warning: {path}: planner.min_separation: 50.0 has no effect with "
                        "planner.objective paper (it acts only with standoff_geometry)"], warnings


def test_the_same_keys_load_where_they_act_or_at_their_default(tmp_path):
    geometry = load_scenario(edited(tmp_path, {"planner.objective": "standoff_geometry",
                                               "planner.min_separation": 50.0}))
    assert geometry.agent.planner.min_separation == 50.0 and geometry.warnings == ()
    singer = load_scenario(edited(tmp_path, {"target.model": "singer", "target.acceleration_std": 0.05}))
    assert singer.target_model.name == "singer"
    assert load_scenario(edited(tmp_path, {"planner.min_separation": 100.0})).warnings == ()   # the default
    recorded = load_scenario(edited(tmp_path, {"target.model": "recorded", "target.trajectory_file": "t.plt",
                                               "target.initial_position": [0.0, 0.0], "target.initial_velocity": None,
                                               "uav1.initial_state": [0.0, -300.0, 0.0, 20.0, 0.0]}))
    assert recorded.target_trajectory[0] == "t.plt"      # read only when flown


# -- lower bounds that mean something -------------------------------------------------------
def test_the_lowest_detection_probability_follows_the_track_management():
    assert lowest_tracking_detection_probability(2, 3, 10) == pytest.approx(0.1441, abs=1e-4)
    assert lowest_tracking_detection_probability(3, 4, 10) == pytest.approx(0.2063, abs=1e-4)
    assert not holds_a_track(1e-300, 2, 3, 10) and holds_a_track(1.0, 2, 3, 10)
    assert holds_a_track(0.5, 2, 3, 10)              # the sensing experiment's lowest


@pytest.mark.parametrize("edits,key,needle", [
    ({"uav.detection_probability": 1.0e-300}, "uav.detection_probability", "practically never tracks"),
    ({"uav2.detection_probability": 1.0e-4}, "uav2.detection_probability", "about 5e+07 scans to confirm"),
    ({"estimator.initial_covariance_diagonal": [1.0e-300] * 4}, "estimator.initial_covariance_diagonal",
     "entry 0 (position)"),
    ({"estimator.initial_covariance_diagonal": [100.0, 1.0e-300, 100.0, 1.0e-300]},
     "estimator.initial_covariance_diagonal", "entry 1 (velocity)"),
    ({"estimator.initial_covariance_diagonal": [1.0e-14, 1.0, 1.0, 1.0]},      # just below (1.3e-7 m)^2
     "estimator.initial_covariance_diagonal", "below 1.69e-14 m squared"),
    ({"estimator.initial_velocity_std": 1.0e-300}, "estimator.initial_velocity_std", "by nothing in floating point"),
])
def test_lower_bounds_refuse_what_means_nothing(tmp_path, capsys, edits, key, needle):
    path = edited(tmp_path, edits)
    one_line_error(capsys, ["simulate", "--config", path, "--duration", "5.0"], path, f"{key}:", needle)


@pytest.mark.parametrize("edits,warned", [
    ({"uav2.detection_probability": 0.1}, "uav2.detection_probability: 0.1 is below 0.144"),   # reviewer: flies
    ({"uav.detection_probability": 0.3, "estimator.max_misses": 3}, "3 misses to lose a track"),
    ({"uav.detection_probability": 0.15}, None),                                             # just above 0.144
    ({"estimator.initial_covariance_diagonal": [2.0e-14, 1.0, 1.0, 1.0]}, None),               # just above the floor
    ({"estimator.initial_velocity_std": 0.01}, None),
    ({"duration": 1.0}, None),                               # a short mission: any sane prior (the first floor refused it)
    ({"duration": 5.0, "estimator.model": "singer", "estimator.noise_density": 0.0}, None),
])
def test_values_that_mean_something_load_a_weak_radar_with_a_warning(tmp_path, edits, warned):
    scenario = load_scenario(edited(tmp_path, edits))
    if warned is None:
        assert scenario.warnings == (), scenario.warnings
    else:
        assert len(scenario.warnings) == 1 and warned in scenario.warnings[0], scenario.warnings
        assert "half the time" in scenario.warnings[0]


# -- .plt gaps bridged as a straight drive --------------------------------------------------
def recorded_scenario(tmp_path, track, duration=600.0):
    return edited(tmp_path, {"target.model": "recorded", "target.trajectory_file": str(track),
                             "target.initial_position": None, "target.initial_velocity": None,
                             "duration": duration, "uav1.initial_state": [0.0, -300.0, 0.0, 20.0, 0.0],
                             "uav2.initial_state": [-100.0, -300.0, 0.0, 20.0, 0.0]}, "recorded.yaml")


def test_gaps_in_the_flown_stretch_are_warned_about(tmp_path, capsys):
    # fixes every 5 s, a 60 s and a 300 s pause (line 7 + 20 + 1 and line 7 + 40 + 1), then on
    times = [5.0 * k for k in range(21)]
    times += [times[-1] + 60.0 + 5.0 * k for k in range(20)]
    times += [times[-1] + 300.0 + 5.0 * k for k in range(20)]
    track = write_plt(tmp_path / "paused.plt", times)
    assert main(["simulate", "--config", str(recorded_scenario(tmp_path, track)), "--duration", "600.0"]) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(warnings) == 1, warnings
    assert str(track) in warnings[0] and "2 gaps" in warnings[0] and "300 s" in warnings[0], warnings
    assert "line 48" in warnings[0] and "straight" in warnings[0], warnings
    # the same line from the commands that run many missions, once
    config = recorded_scenario(tmp_path, track, duration=300.0)
    for argv in (["montecarlo", "--config", config, "--runs", "1", "--workers", "1"],
                 ["sweep", "--config", config, "--set", "uav.sigma_range=60.0", "--runs", "1", "--workers", "1",
                  "--out", tmp_path / "sweep"]):
        assert main([str(a) for a in argv]) == 0
        warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
        assert len(warnings) == 1 and "2 gaps" in warnings[0], (argv[0], warnings)
    # a mission that ends before the gaps flies none of them: nothing to say
    assert main(["simulate", "--config", str(recorded_scenario(tmp_path, track)), "--duration", "90.0"]) == 0
    assert "warning" not in capsys.readouterr().err


def test_system_warns_before_it_starts_the_graph(tmp_path, capsys, monkeypatch):
    from uav_tracking.ros import system

    def no_graph(*args, **kwargs):
        raise RuntimeError("no graph in this test")

    monkeypatch.setattr(system, "run_system", no_graph)
    track = write_plt(tmp_path / "paused.plt", [5.0 * k for k in range(21)] + [160.0 + 5.0 * k for k in range(20)])
    assert main(["system", "--config", str(recorded_scenario(tmp_path, track)), "--bag", str(tmp_path / "bag")]) == 1
    err = capsys.readouterr().err
    assert "warning" in err and "1 gap " in err and "60 s before line 28" in err, err


# -- outputs: created only after every input is read; their failures named ------------------
def test_geolife_refuses_a_bad_track_before_it_creates_its_output_folder(tmp_path, capsys):
    bad = tmp_path / "bad.plt"
    bad.write_text(HEADER + "91.0,116.3,0,100,39744.0,2008-10-23,00:00:00\r\n"
                   "40.0,116.3,0,100,39744.1,2008-10-23,00:00:00\r\n")
    out = tmp_path / "out"
    one_line_error(capsys, ["experiment", "geolife", "--quick", "--plt", bad, "--out", out], bad, "line 7")
    assert not out.exists()


def test_a_failed_write_names_the_file(capsys):
    one_line_error(capsys, ["simulate", "--config", PAPER, "--duration", "2.0", "--json", "/dev/full"],
                   "--json /dev/full", "No space left")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs named pipes")
def test_a_fifo_nobody_writes_to_is_refused_after_a_wait(tmp_path, monkeypatch):
    """It blocked open() for ever."""
    from uav_tracking.sim import scenario as scenario_module
    from uav_tracking.sim.scenario import ConfigError

    monkeypatch.setattr(scenario_module, "PIPE_WAIT_S", 0.5)
    fifo = tmp_path / "scenario.yaml"
    os.mkfifo(fifo)
    started = time.monotonic()
    with pytest.raises(ConfigError, match="a pipe that gave 0 bytes, then nothing for 0.5 s"):
        load_scenario(fifo)
    assert time.monotonic() - started < 5.0


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs named pipes")
def test_a_named_fifo_is_read_afresh_each_time_and_an_anonymous_pipe_once(tmp_path):
    """Only an anonymous pipe is kept (it reads once; system reads its config twice): a named
    FIFO's next writer may send another scenario, which a cache by path served stale (second review)."""
    import threading

    fifo = tmp_path / "scenario.yaml"
    os.mkfifo(fifo)
    names = []
    for name in ("first", "second"):
        text = Path(PAPER).read_text().replace("name: paper_2uav", f"name: {name}")
        writer = threading.Thread(target=lambda t=text: fifo.write_text(t))
        writer.start()
        names.append(load_scenario(fifo).name)
        writer.join(10)
    assert names == ["first", "second"]
    read, write = os.pipe()                  # an anonymous pipe (<(...)): read once, kept for the next read
    os.write(write, Path(PAPER).read_bytes())
    os.close(write)
    try:
        assert load_scenario(f"/dev/fd/{read}").name == load_scenario(f"/dev/fd/{read}").name == "paper_2uav"
    finally:
        os.close(read)


def test_a_scenario_from_a_pipe_runs_and_a_device_is_refused(tmp_path):
    """`--config <(...)` and `--config /dev/stdin` are common idioms (the first fix refused every
    non-regular file); a device reads without end (/dev/zero) and stays refused."""
    done = subprocess.run([sys.executable, "-m", "uav_tracking.cli", "simulate", "--config", "/dev/stdin",
                           "--duration", "2.0"], input=Path(PAPER).read_text(), capture_output=True, text=True,
                          cwd=ROOT, timeout=60)                 # a pipe on stdin (a file there is a regular file)
    assert done.returncode == 0 and "UAVs 2" in done.stdout, done.stderr
    done = subprocess.run(["bash", "-c", f"{sys.executable} -m uav_tracking.cli simulate --config <(cat {PAPER}) "
                                         "--duration 2.0"], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert done.returncode == 0 and "UAVs 2" in done.stdout, done.stderr
    done = subprocess.run([sys.executable, "-m", "uav_tracking.cli", "simulate", "--config", "/dev/zero"],
                          capture_output=True, text=True, cwd=ROOT, timeout=30)
    assert done.returncode == 2 and "/dev/zero: not a regular file or a pipe" in done.stderr, done.stderr


@pytest.mark.parametrize("namespace, needle", [("/a__b", "double underscore"), ("/team__", "double underscore"),
                                               ("/" + "a" * 200, "longer than 200 characters"),
                                               ("/1team", "not an absolute ROS namespace"),
                                               ("team", "not an absolute ROS namespace")])
def test_a_namespace_no_node_can_take_is_refused_at_parsing(tmp_path, capsys, namespace, needle):
    """/a__b passed the parser, then every node failed on `-r __ns:=/a__b` (rcl's remap lexer reads
    __ as a token) and the run left its BAG.logs folder behind."""
    bag = tmp_path / "bag"
    with pytest.raises(SystemExit) as stop:
        main(["system", "--config", str(PAPER), "--duration", "2", "--namespace", namespace, "--bag", str(bag)])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "argument --namespace" in err and needle in err and "Traceback" not in err
    assert not list(tmp_path.iterdir())


def test_montecarlo_takes_faults_as_simulate_does(tmp_path, capsys):
    """docs/scenarios.md promised --faults on montecarlo; it was refused as an unknown argument."""
    import json

    faults = ROOT / "config" / "faults" / "link_loss_30.yaml"
    summaries = {}
    for name, extra in (("clean", []), ("faults", ["--faults", str(faults)])):
        out = tmp_path / f"{name}.json"
        assert main(["montecarlo", "--config", str(PAPER), "--runs", "2", "--workers", "1", "--set", "duration=60.0",
                     "--json", str(out), *extra]) == 0
        summaries[name] = json.loads(out.read_text())
    capsys.readouterr()
    assert summaries["clean"]["crlb_mean_m2"] != summaries["faults"]["crlb_mean_m2"]    # 30% of messages lost
    bad = tmp_path / "bad_faults.yaml"
    bad.write_text("faults:\n  link_drop_probabilty: 0.3\n")
    one_line_error(capsys, ["montecarlo", "--config", PAPER, "--runs", "2", "--faults", bad],
                   f"{bad}: faults.link_drop_probabilty: unknown key")


def test_json_dash_writes_the_json_on_stdout_and_the_table_on_stderr(tmp_path, capsys, monkeypatch):
    """`--json -` is stdout, as a Unix tool reads it (it once wrote a file named "-"): the metrics
    parse from stdout alone, the table moves to stderr, and no file "-" appears."""
    import json

    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "--config", str(PAPER), "--seed", "1", "--duration", "40", "--json", "-"]) == 0
    out, err = capsys.readouterr()
    metrics = json.loads(out)
    assert metrics["seed"] == 1 and len(metrics["uavs"]) == 2
    assert "arrival (s)" in err and "arrival (s)" not in out
    assert not (tmp_path / "-").exists()
    assert main(["simulate", "--config", str(PAPER), "--seed", "1", "--duration", "40", "--json", "m.json"]) == 0
    out, _ = capsys.readouterr()
    assert "arrival (s)" in out and json.loads((tmp_path / "m.json").read_text())["uavs"] == metrics["uavs"]


def test_montecarlo_prints_a_table_and_its_json_goes_where_asked(tmp_path, capsys, monkeypatch):
    """`montecarlo` printed its whole summary as JSON (150 lines); it prints a table of mean +- std
    per UAV and for the team, and `--json -` puts the summary itself on stdout."""
    import json

    monkeypatch.chdir(tmp_path)
    argv = ["montecarlo", "--config", str(PAPER), "--runs", "2", "--workers", "1", "--set", "duration=60.0"]
    assert main(argv) == 0
    table = capsys.readouterr().out
    assert "2 runs (mean +- std over the runs)" in table and "arrival_time_s" in table
    assert len(table.splitlines()) < 40
    with pytest.raises(json.JSONDecodeError):
        json.loads(table)
    assert main([*argv, "--json", "-"]) == 0
    out, err = capsys.readouterr()
    summary = json.loads(out)
    assert summary["runs"] == 2 and len(summary["uavs"]) == 2
    assert "2 runs (mean +- std over the runs)" in err
    rows = {line.split()[0]: line for line in table.splitlines()[2:4]}
    speed = summary["uavs"][0]["speed_consumption"]
    assert f"{speed['mean']:.2f} +- {speed['std']:.2f}" in rows["1"]
