"""Hostile scenario, faults and .plt files (issue 11, items 8, 9, 12, 13, 15): each is refused with
one line naming the file and the key, exit status 2, no traceback, quickly; or, where a value is
physically meaningful at its bound, it runs."""
from __future__ import annotations

import copy
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from uav_tracking.cli import main
from uav_tracking.core import faults as faults_module
from uav_tracking.core.faults import KINDS, FaultSettings, Holdings, LinkModel
from uav_tracking.sim.engine import simulate
from uav_tracking.sim.scenario import (ConfigError, MAX_STEPS, load_scenario, load_yaml_text,
                                       scenario_from_parameters)
from uav_tracking.sim.trajectory import TrajectoryError, longest_gapless_stretch, read_plt

from conftest import CONFIG, ROOT

PAPER = CONFIG / "paper_2uav.yaml"
CLI = [sys.executable, "-m", "uav_tracking.cli"]
GEOLIFE = ROOT.parent / "shared" / "data" / "geolife" / "20090521231053.plt"
HEADER = "Geolife trajectory\r\nWGS 84\r\nAltitude is in Feet\r\nReserved 3\r\n0,2,255,My Track,0,0,2,8421376\r\n0\r\n"


def paper_parameters() -> dict:
    return copy.deepcopy(yaml.safe_load(PAPER.read_text())["/**"]["ros__parameters"])


def edited(tmp_path, edits: dict, name="scenario.yaml") -> Path:
    """A copy of the paper scenario with dotted keys set (None deletes)."""
    params = paper_parameters()
    for key, value in edits.items():
        parent = params
        *path, last = key.split(".")
        for part in path:
            parent = parent.setdefault(part, {})
        if value is None:
            parent.pop(last, None)
        else:
            parent[last] = value
    path = tmp_path / name
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": params}}, sort_keys=False))
    return path


def one_line_error(capsys, argv, *needles):
    """Run the CLI in-process; assert exit 2 and one stderr line holding every needle."""
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1, err
    assert err[0].startswith("uav-tracking: error: ")
    for needle in needles:
        assert str(needle) in err[0], err[0]
    return err[0]


def run_cli(argv, timeout=60.0):
    started = time.monotonic()
    result = subprocess.run([*CLI, *map(str, argv)], capture_output=True, text=True, cwd=ROOT, timeout=timeout)
    return result, time.monotonic() - started


# -- item 8: files that validate but mean nothing ----------------------------------------------
MEANINGLESS = [
    ({"time_step": 2.0}, "time_step", "tau_v"),
    ({"time_step": 0.75}, "time_step", "tau_w"),                   # stable but overshooting
    ({"uav2.turn_rate_time_constant": 0.25}, "time_step", "uav2.turn_rate_time_constant"),
    ({"planner.horizon": 1}, "planner.horizon", "[3, 100]"),
    ({"planner.horizon": 2}, "planner.horizon", "[3, 100]"),
    ({"uav.max_speed_change": 20.0}, "uav.max_speed_change", "below cruise_speed"),
    ({"uav.max_speed_change": 30.0}, "uav.max_speed_change", "below cruise_speed"),
    ({"uav2.max_speed_change": 25.0}, "uav2.max_speed_change", "below cruise_speed"),
    ({"uav.sigma_range": 0.1}, "uav.sigma_range", "need at least 0.1"),
    ({"uav.sigma_range": 0.45}, "uav.sigma_range", "need at least 0.1"),
    ({"uav.sigma_range": 1e-9}, "uav.sigma_range", "[0.01"),
    ({"uav.sigma_bearing": 1e-9}, "uav.sigma_bearing", "[1e-06"),
    ({"uav2.sigma_range": 0.15}, "uav2.sigma_range", "need at least 0.1"),
    ({"uav2.initial_state": [0.0, 0.0, 0.0, 20.0, 0.0]}, "uav2.initial_state", "from uav1"),
    ({"uav2.initial_state": [3.0, 4.0, 1.0, 20.0, 0.0]}, "uav2.initial_state", "10 m apart"),
    ({"uav1.initial_state": [2000.0, 400.0, 0.0, 20.0, 0.0]}, "uav1.initial_state", "target"),
    ({"uav1.initial_state": [0.0, 0.0, 0.0, -20.0, 0.0]}, "uav1.initial_state", "speed"),
    ({"uav1.initial_state": [0.0, 0.0, 0.0, 20.0, 3.0]}, "uav1.initial_state", "turn rate"),
    ({"standoff_radius": 10.0}, "standoff_radius", "turning radius"),
    ({"planner.termination_step": 0.5}, "planner.termination_step", "initial_step"),
    ({"target.model": "recorded"}, "target.trajectory_file", "missing"),     # not a start-position error
    ({"uav.max_range": 100.0}, "uav.max_range", "never sees the target"),
    ({"uav2.max_range": 499.0}, "uav2.max_range", "never sees the target"),
    ({"uav.measurement_latency": 2.6}, "uav.measurement_latency", "too late"),   # 2.5 s (2 s + Ts) still tracks
    ({"safety.min_separation": 1000.0}, "safety.min_separation", "spacing of 2 UAVs"),
    ({"target.initial_velocity": [30.0, 0.0]}, "target.initial_velocity", "top airspeed, 25"),   # nobody arrived
    ({"target.initial_velocity": [15.0, 20.0]}, "target.initial_velocity", "top airspeed, 25"),  # 25 m/s: at it
    ({"uav2.max_speed_change": 1.0, "target.initial_velocity": [21.0, 0.0]}, "target.initial_velocity",
     "uav2's top airspeed, 21"),
    ({"target.initial_velocity": [20.0, 0.0], "wind.velocity": [-5.0, 0.0]}, "target.initial_velocity",
     "25 m/s through the air"),                                    # 20 m/s over the ground, into a 5 m/s wind
]


@pytest.mark.parametrize("edits,key,reason", MEANINGLESS, ids=[str(e) for e, _, _ in MEANINGLESS])
def test_meaningless_values_are_refused_with_the_reason(tmp_path, capsys, edits, key, reason):
    path = edited(tmp_path, edits)
    one_line_error(capsys, ["simulate", "--config", path, "--duration", "5.0"], path, f"{key}:", reason)


def test_a_target_faster_than_the_uavs_over_the_ground_but_not_through_the_air_is_flown(tmp_path, capsys):
    """26 m/s with a 10 m/s wind along it is 16 m/s through the air: the UAVs arrive (review)."""
    assert main(["simulate", "--config", str(PAPER), "--duration", "300", "--json", str(tmp_path / "m.json"),
                 "--set", "target.initial_velocity=[26.0, 0.0]", "--set", "wind.velocity=[10.0, 0.0]"]) == 0
    import json

    arrived = json.loads((tmp_path / "m.json").read_text())["all_arrived_time_s"]
    assert arrived is not None and arrived < 300.0, arrived


def test_the_bounds_that_pass_mean_something(tmp_path):
    """At each bound the mission works: Ts = tau_w (deadbeat), horizon 3, the sigma ratio 0.1, a
    latency of oos_window + Ts."""
    for edits in ({"time_step": 0.5, "uav.turn_rate_time_constant": 0.5}, {"planner.horizon": 3},
                  {"uav.sigma_range": 1.0},           # 1 m at 1 deg: ratio 0.115, just above 0.1
                  {"uav.measurement_latency": 2.5}):
        scenario = load_scenario(edited(tmp_path, edits)).with_overrides(duration=600.0)
        record = simulate(scenario)
        rho = np.linalg.norm(record.states[600:, :, :2] - record.target[600:, None, :], axis=2)
        share = np.mean(np.abs(rho - 500.0) <= 25.0, axis=0)        # within 5% of r_d from 300 s on
        assert np.all(share > 0.8) and np.all(rho < 1000.0), (edits, share, rho.max())
        speeds = record.states[:, :, 3]
        assert np.all((speeds >= 15.0 - 1e-9) & (speeds <= 25.0 + 1e-9))   # Ts <= tau: no overshoot


def test_every_shipped_config_and_faults_file_stays_valid():
    for path in sorted(CONFIG.glob("*.yaml")):
        load_scenario(path)
    for path in sorted((CONFIG / "faults").glob("*.yaml")):
        load_scenario(CONFIG / ("paper_3uav.yaml" if "lose" in path.name else "paper_2uav.yaml"), path)


# -- item 9: tracebacks, overflow, memory -----------------------------------------------------
MAGNITUDES = [
    ({"standoff_radius": 1e308}, "standoff_radius"),
    ({"uav.sigma_range": 1e308}, "uav.sigma_range"),
    ({"uav.sigma_bearing": 1e308}, "uav.sigma_bearing"),
    ({"duration": 1e308}, "duration"),
    ({"time_step": 1e308}, "time_step"),
    ({"time_step": 1e-10}, "time_step"),
    ({"uav.cruise_speed": 1e308}, "uav.cruise_speed"),
    ({"target.initial_velocity": [1e308, 0.0]}, "target.initial_velocity"),
    ({"target.initial_position": [1e308, 0.0]}, "target.initial_position"),
    ({"uav1.initial_state": [1e308, 0.0, 0.0, 20.0, 0.0]}, "uav1.initial_state"),
    ({"estimator.initial_velocity_std": 1e308}, "estimator.initial_velocity_std"),
    ({"neighbour_max_age": 1e308}, "neighbour_max_age"),
    ({"planner.horizon": 10 ** 30}, "planner.horizon"),
    ({"planner.max_iterations": 10 ** 30}, "planner.max_iterations"),
    ({"seed": 2 ** 63}, "seed"),
    ({"seed": -1}, "seed"),
    ({"faults.link_delay_steps": 2 ** 64}, "faults.link_delay_steps"),
    ({"uav_ids": [1, 2 ** 63], "uav2": None, f"uav{2 ** 63}": {"initial_state": [-100.0, 0.0, 0.0, 20.0, 0.0]}},
     "uav_ids"),
    ({"duration": 1e9}, "duration"),
    ({"duration": 0.1}, "duration"),
    ({"name": "../../escape"}, "name"),
    ({"name": ".hidden"}, "name"),
    ({"name": "a/b"}, "name"),
    ({"name": "x" * 65}, "name"),
    ({"name": ""}, "name"),
    ({"estimator.model": "singer", "estimator.maneuver_time_constant": 1e4}, "estimator.maneuver_time_constant"),
]


@pytest.mark.parametrize("edits,key", MAGNITUDES, ids=[k for _, k in MAGNITUDES])
def test_magnitudes_and_integers_out_of_range(tmp_path, capsys, edits, key):
    path = edited(tmp_path, edits)
    one_line_error(capsys, ["simulate", "--config", path], path, f"{key}:")


@pytest.mark.parametrize("argv,needle", [
    (["--duration", "0.1"], "at least 2 steps"), (["--duration", "0.7"], "at least 2 steps"),
    (["--duration", "1e9"], f"at most {MAX_STEPS} steps"), (["--duration", "1e308"], "at most"),
    (["--seed", str(2 ** 63)], "int64"),
])
def test_command_line_overrides_have_the_same_bounds(capsys, argv, needle):
    one_line_error(capsys, ["simulate", "--config", PAPER, *argv], argv[0], needle)


def test_the_smallest_mission_runs(tmp_path, capsys):
    assert main(["simulate", "--config", str(PAPER), "--duration", "1.0"]) == 0     # 2 steps


def _paper_text():
    return PAPER.read_text()


def test_yaml_attacks_are_refused_quickly(tmp_path, capsys):
    bomb = "a: &n0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n" + "".join(
        f"n{i}: &n{i} [*n{i - 1}, *n{i - 1}, *n{i - 1}, *n{i - 1}, *n{i - 1}, *n{i - 1}, *n{i - 1}, *n{i - 1}, *n{i - 1}]\n"
        for i in range(1, 10))
    cases = {
        "bomb.yaml": (bomb + _paper_text().replace("    seed: 1\n", "    seed: *n9\n"), "anchors"),
        "alias.yaml": (_paper_text().replace("    seed: 1\n", "    seed: *x\n"), "aliases"),
        "dup.yaml": (_paper_text().replace("    seed: 1\n", "    seed: 1\n    seed: 2\n"), "seed: duplicate key"),
        "dup_nested.yaml": (_paper_text().replace("      horizon: 9 ", "      horizon: 5\n      horizon: 9 "),
                            "planner.horizon: duplicate key"),
        "merge.yaml": (_paper_text().replace("    planner:\n", "    planner:\n      <<: {horizon: 5}\n"), "merge keys"),
        "deep.yaml": ("[" * 200_000, "nested deeper"),
        "longint.yaml": (_paper_text().replace("    seed: 1\n", "    seed: " + "1" * 5000 + "\n"), "cannot be read"),
        "intkey.yaml": (_paper_text().replace("    seed: 1\n", "    seed: 1\n    7: 1\n"), "7: unknown key"),
        "ctrlkey.yaml": (_paper_text().replace("    seed: 1\n", '    seed: 1\n    "a\\x1eb": 1\n'),
                         "'a\\x1eb': unknown key"),      # a control character must not split the line
        "big.yaml": (_paper_text() + "#" * 2_000_000 + "\n", "larger than"),
        "bell.yaml": (_paper_text() + "# a bell: \x07\n", "control character U+0007"),      # in a comment too
        "nul.yaml": (_paper_text().replace("    seed: 1\n", "    seed: 1\x00\n"), "control character U+0000"),
        # YAML 1.1 number forms rcl's parser refuses (only canonical ints and floats): 1:30 was 90
        "base60.yaml": (_paper_text().replace("    seed: 1\n", "    seed: 1:30\n"), "seed: expected an integer"),
        "binary.yaml": (_paper_text().replace("    seed: 1\n", "    seed: 0b101\n"), "seed: expected an integer"),
        "octal.yaml": (_paper_text().replace("    seed: 1\n", "    seed: 010\n"),
                       "seed: unquoted '010' is read by ROS nodes as an integer"),     # rcl reads octal 8
        "underscore.yaml": (_paper_text().replace("    seed: 1\n", "    seed: 1_000\n"), "seed: expected an integer"),
        "empty.yaml": ("", "'/**'"),
    }
    for name, (text, needle) in cases.items():
        path = tmp_path / name
        path.write_text(text)
        started = time.monotonic()
        one_line_error(capsys, ["simulate", "--config", path], path, needle)
        assert time.monotonic() - started < 5.0, name


def test_non_utf8_files(tmp_path, capsys):
    bad = tmp_path / "latin1.yaml"
    bad.write_bytes(_paper_text().replace("paper_2uav", "caf\u00e9").encode("latin-1"))
    one_line_error(capsys, ["simulate", "--config", bad], bad, "not UTF-8")
    faults = tmp_path / "faults.yaml"
    faults.write_bytes(b"faults:\n  link_drop_probability: 0.3 # \xff\n")
    one_line_error(capsys, ["simulate", "--config", PAPER, "--faults", faults], faults, "not UTF-8")


def test_one_loader_for_text_too():
    assert load_yaml_text("a: 1.0e308\nb: 1e5\n", "x") == {"a": 1e308, "b": 1e5}    # floats, as ROS reads them
    assert load_yaml_text("a: [-7, .5, 5., -.inf, 1.0e-3, '0x10', 16:40.0, 1_0.0]", "x") == {
        "a": [-7, 0.5, 5.0, -np.inf, 1e-3, "0x10", "16:40.0", "1_0.0"]}              # canonical forms only
    with pytest.raises(ConfigError, match=r"x: a\.5: unquoted '0x10' is read by ROS nodes as an integer"):
        load_yaml_text("a: [-7, .5, 5., -.inf, 1.0e-3, 0x10]", "x")                # rcl reads 16
    with pytest.raises(ConfigError, match="x: a: duplicate key"):
        load_yaml_text("a: 1\na: 2\n", "x")


def test_hostile_inputs_as_processes(tmp_path):
    """A few of the above through a real process: exit 2, one line, no traceback, in time."""
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("a: &a [x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a]\n" + _paper_text())
    latin = tmp_path / "latin.yaml"
    latin.write_bytes(b"\xe9" + _paper_text().encode())
    cases = [
        (["simulate", "--config", bomb], "anchors"),
        (["simulate", "--config", latin], "not UTF-8"),
        (["simulate", "--config", edited(tmp_path, {"time_step": 5.0}, "ts.yaml")], "time_step:"),
        (["simulate", "--config", edited(tmp_path, {"name": "../../escape"}, "n.yaml")], "name:"),
        (["simulate", "--config", PAPER, "--duration", "1e9"], "--duration:"),
        (["simulate", "--config", edited(tmp_path, {"planner.horizon": 10 ** 30}, "h.yaml")], "planner.horizon:"),
    ]
    for argv, needle in cases:
        result, elapsed = run_cli(argv)
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
        assert len(lines) == 1 and needle in lines[0], lines
        assert elapsed < 30.0


# -- item 13: faults files --------------------------------------------------------------------
@pytest.mark.parametrize("text,needle", [
    ("faults:\n  lost_uavs: [2, 2]\n  loss_times: [10.0, 20.0]\n", "faults.lost_uavs: each id at most once"),
    ("faults:\n  lost_uavs: [2]\n  loss_times: [-5.0]\n", "faults.loss_times: -5 s is before the first step"),
    ("faults:\n  lost_uavs: [1, 2]\n  loss_times: [0.0, 0.0]\n", "faults.loss_times: 0 s is before the first step"),
    # faults that mean nothing in the mission (1000 s of Ts = 0.5 s)
    ("faults:\n  lost_uavs: [2]\n  loss_times: [1.0e-300]\n", "faults.loss_times: 1e-300 s is before the first step"),
    ("faults:\n  lost_uavs: [2]\n  loss_times: [5000.0]\n", "that loss never happens"),
    ("faults:\n  outage_start: 5000.0\n  outage_end: 6000.0\n", "that outage never happens"),
    ("faults:\n  link_delay_steps: 2000\n", "no message would ever arrive"),
    ("faults:\n  link_drop_probabilty: 0.3\n", "faults.link_drop_probabilty: unknown key"),
    ("faults:\n  link_drop_probability: 0.3\nextra: true\n", "extra: unknown key"),
    ("faults:\n  outage_start: 10.0\n  outage_end: 1.0e+308\n", "faults.outage_end:"),
    ("faults:\n  link_delay_steps: 99999999999999999999\n", "faults.link_delay_steps:"),
    ("faults: &f {link_drop_probability: 0.3}\n", "anchors"),
    ("faults:\n  link_delay_steps: 1\n  link_delay_steps: 2\n", "faults.link_delay_steps: duplicate key"),
])
def test_bad_faults_files(tmp_path, capsys, text, needle):
    path = tmp_path / "faults.yaml"
    path.write_text(text)
    one_line_error(capsys, ["simulate", "--config", PAPER, "--faults", path, "--duration", "5.0"], needle)


def test_a_scenario_whose_faults_is_not_a_mapping(tmp_path, capsys):
    path = edited(tmp_path, {"faults": 5})
    faults = tmp_path / "faults.yaml"
    faults.write_text("faults:\n  link_drop_probability: 0.3\n")
    one_line_error(capsys, ["simulate", "--config", path, "--faults", faults], "faults: expected a mapping")


def _reference_due(link, receiver, held, step):
    """Holdings.due as it was: scan back from the newest usable step to the held one + 1."""
    out = {}
    for sender, kinds in held.items():
        for kind, current in kinds.items():
            newest = link.newest_expected(sender, receiver, kind, step, 0 if current is None else current[0] + 1)
            if newest is not None:
                out[(sender, kind)] = newest
    return out


@pytest.mark.parametrize("settings", [
    FaultSettings(link_drop_probability=0.3), FaultSettings(link_drop_probability=1.0),
    FaultSettings(link_drop_probability=0.7, link_delay_steps=3, outage_start=5.0, outage_end=9.0,
                  lost_uavs=(3,), loss_times=(20.0,)),
])
def test_holdings_due_is_the_same_as_the_full_scan(settings):
    link = LinkModel(settings, seed=7, time_step=0.5)
    holdings = Holdings(link, 1, [2, 3])
    rng = np.random.default_rng(0)
    for step in range(120):
        due = holdings.due(step)
        assert due == _reference_due(link, 1, holdings.held, step)
        assert holdings.due(step) == due                    # asked again in the same step (ROS polling)
        for (sender, kind), sent in due.items():
            if rng.random() < 0.8:                          # a ROS node may not have received it yet
                holdings.take(sender, kind, sent, None)


def test_total_link_loss_is_linear_in_the_mission_length(monkeypatch):
    """With every message dropped each (sender, kind, step) is drawn once, not once per later step."""
    calls = {"n": 0}
    original = LinkModel.dropped

    def counting(self, *args):
        calls["n"] += 1
        return original(self, *args)

    monkeypatch.setattr(LinkModel, "dropped", counting)
    link = LinkModel(FaultSettings(link_drop_probability=1.0), seed=1, time_step=0.5)
    holdings = Holdings(link, 1, [2])
    n = 2000
    for step in range(n):
        assert holdings.due(step) == {}
    assert calls["n"] <= len(KINDS) * n


# -- item 15: .plt files and the geolife experiment -------------------------------------------
def write_plt(path: Path, seconds, lat0=40.0, lon0=116.3, moving=True) -> Path:
    base = 39954.9658912037
    lines = [f"{lat0 + (1e-5 * k if moving else 0.0):.6f},{lon0 + (1e-5 * k if moving else 0.0):.6f},0,100,"
             f"{base + t / 86400.0:.10f},2009-05-21,23:10:53" for k, t in enumerate(seconds)]
    path.write_text(HEADER + "\r\n".join(lines) + "\r\n")
    return path


def test_longest_gapless_stretch(tmp_path):
    # fixes 0-9 every 5 s (45 s), a 60 s gap, fixes 10-39 every 2 s (58 s), a 20 s gap, 40-44 every 5 s
    times = [5.0 * k for k in range(10)]
    times += [times[-1] + 60.0 + 2.0 * k for k in range(30)]
    times += [times[-1] + 20.0 + 5.0 * k for k in range(5)]
    path = write_plt(tmp_path / "trip.plt", times)
    assert longest_gapless_stretch(path) == (10, 39)
    with pytest.raises(TrajectoryError, match="no two consecutive fixes"):
        longest_gapless_stretch(write_plt(tmp_path / "gappy.plt", [0.0, 60.0, 120.0]))


@pytest.mark.parametrize("content,needle", [
    (b"\xff\xfe" + HEADER.encode() + b"40.0,116.3,0,100,39954.9,x,y\r\n", "not UTF-8"),
    (HEADER.encode() + b"40.0,116.3,0,100,39954.9,x,y\r\n", "fewer than two fixes"),
    (HEADER.encode() + b"40.0,116.3,0,100,1e300,x,y\r\n40.0,116.3,0,100,2e300,x,y\r\n", "line 7"),
    (HEADER.encode() + b"nonsense\r\n", "line 7"),
])
def test_bad_plt_files_are_one_line_errors(tmp_path, capsys, content, needle):
    path = tmp_path / "bad.plt"
    path.write_bytes(content)
    with pytest.raises(TrajectoryError, match=needle):
        read_plt(path)
    one_line_error(capsys, ["experiment", "geolife", "--quick", "--plt", path, "--out", tmp_path / "out"],
                   path, needle)


def test_geolife_on_another_file_flies_its_longest_gapless_stretch(tmp_path, capsys):
    """A 100-fix trip (shorter than the default's 162 fixes) with a gap: the longest stretch is
    flown, the output says which, the figure titles name the file."""
    times = [5.0 * k for k in range(20)] + [95.0 + 300.0 + 5.0 * k for k in range(80)]
    path = write_plt(tmp_path / "other_trip.plt", times)
    out = tmp_path / "out"
    assert main(["experiment", "geolife", "--quick", "--plt", str(path), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "other_trip.plt: fixes 20 to 99 (the longest stretch without a gap" in err
    import json

    result = json.loads((out / "geolife.json").read_text())
    assert result["fixes"] == [20, 99] and result["file"] == "other_trip.plt"
    assert result["duration_s"] == pytest.approx(395.0, abs=0.5)
    # explicit fixes; and a bad range is a one-line error
    assert main(["experiment", "geolife", "--quick", "--plt", str(path), "--out", str(out),
                 "--first-fix", "0", "--last-fix", "19"]) == 0
    assert json.loads((out / "geolife.json").read_text())["fixes"] == [0, 19]
    capsys.readouterr()
    one_line_error(capsys, ["experiment", "geolife", "--plt", path, "--out", out, "--first-fix", "50",
                            "--last-fix", "10"], "--last-fix")
    one_line_error(capsys, ["experiment", "geolife", "--plt", path, "--out", out, "--first-fix", "500"],
                   "fewer than two fixes")
    one_line_error(capsys, ["experiment", "table2", "--first-fix", "3", "--out", out], "--first-fix")


def test_geolife_titles_name_the_file(tmp_path, monkeypatch):
    from uav_tracking import experiments

    titles = []
    import matplotlib.axes

    original = matplotlib.axes.Axes.set

    def spy(self, **kwargs):
        if "title" in kwargs:
            titles.append(kwargs["title"])
        return original(self, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "set", spy)
    path = write_plt(tmp_path / "named_trip.plt", [5.0 * k for k in range(60)])
    experiments.experiment_geolife(tmp_path, path, quick=True)
    assert len(titles) >= 5 and all("named_trip.plt" in t for t in titles if t.startswith("Fig."))


@pytest.mark.skipif(not GEOLIFE.exists(), reason="the GeoLife sample is not in ../shared/data/geolife "
                                                 "(its licence forbids shipping it with the project)")
def test_the_default_file_keeps_the_configured_stretch():
    from uav_tracking.experiments import geolife_fixes

    assert geolife_fixes(GEOLIFE)[:2] == (160, 1002)
    assert longest_gapless_stretch(GEOLIFE) == (160, 1002)       # the same stretch, by the gap rule


def test_scenario_from_parameters_applies_the_same_rules():
    """The ROS nodes validate through scenario_from_parameters: the same rules hold there."""
    params = paper_parameters()
    params["seed"] = 2 ** 63
    with pytest.raises(ConfigError, match="seed:"):
        scenario_from_parameters(params, "node")
    params = paper_parameters()
    params["faults"] = {"link_delay_steps": 10 ** 20}
    with pytest.raises(ConfigError, match="faults.link_delay_steps:"):
        scenario_from_parameters(params, "node")
    assert faults_module.KINDS == KINDS


@pytest.mark.parametrize("section", ["/**/uav_node", "uav_node", "/uav1/uav_node", "/uav1/*", "/target_sim"])
def test_a_mission_key_in_a_section_for_our_nodes_is_refused_by_the_cli_and_the_nodes(tmp_path, capsys, section):
    """simulate and system read '/**' alone, a node started with the file applied its own section
    too: standoff_radius 600 there flew a different mission without a word; and the same from a
    second --params-file of the node's own (hostile reviews)."""
    from uav_tracking.ros.host import check_params_file

    path = tmp_path / "two_sections.yaml"
    path.write_text(_paper_text() + f"{section}:\n  ros__parameters:\n    standoff_radius: 600.0\n")
    one_line_error(capsys, ["simulate", "--config", path], f"{path}: '{section}': standoff_radius: the mission "
                                                           "is set in the scenario's '/**' only")
    said = f"'{re.escape(section)}': standoff_radius: the mission is set in"
    with pytest.raises(ConfigError, match=said):
        check_params_file(path)
    own = tmp_path / "own.yaml"                        # a second file, the node's own: the same rule
    own.write_text(f"{section}:\n  ros__parameters:\n    standoff_radius: 600.0\n")
    with pytest.raises(ConfigError, match=said):
        check_params_file(own)
    for key in ("uav2:\n      initial_state: [0.0, 0.0, 0.0, 20.0, 0.0]", "planner.horizon: 5",
                "target:\n      initial_velocity: [9.0, 0.0]"):
        path.write_text(_paper_text() + f"{section}:\n  ros__parameters:\n    {key}\n")
        with pytest.raises(ConfigError, match="the mission is set in the scenario's"):
            check_params_file(path)
    # A node's own parameters may sit in its section, beside the mission or in a file of their own.
    path.write_text(_paper_text() + f"{section}:\n  ros__parameters:\n    max_messages_per_second: 5000\n")
    check_params_file(path)
    assert main(["simulate", "--config", str(path), "--duration", "1"]) == 0


def test_a_section_for_another_packages_node_is_not_ours_to_judge(tmp_path):
    """One file for a whole robot: /camera_driver's name is the camera's (refused at first)."""
    from uav_tracking.ros.host import check_params_file

    path = tmp_path / "robot.yaml"
    path.write_text(_paper_text() + "/camera_driver:\n  ros__parameters:\n    name: front_camera\n")
    check_params_file(path)
    assert main(["simulate", "--config", str(path), "--duration", "1"]) == 0
