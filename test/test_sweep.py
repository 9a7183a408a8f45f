"""`uav-tracking sweep`: the grid, the tidy CSV, the figures, and bad --set values refused first."""
from __future__ import annotations

import csv
import json
import subprocess
import sys

import pytest

from conftest import CONFIG, ROOT

CLI = [sys.executable, "-m", "uav_tracking.cli"]
PAPER = str(CONFIG / "paper_2uav.yaml")


def _sweep(out, *settings, runs=2, extra=()):
    command = [*CLI, "sweep", "--config", PAPER, *(a for s in settings for a in ("--set", s)),
               "--runs", str(runs), "--out", str(out), "--workers", "2", *extra]
    return subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    """A 2 x 2 grid (duration x method), 2 runs each, of the 2-UAV paper scenario."""
    out = tmp_path_factory.mktemp("sweep")
    done = _sweep(out, "duration=20.0,30.0", "method=mpc,lvfg")
    assert done.returncode == 0, done.stderr[-3000:]
    with (out / "sweep.csv").open(newline="") as handle:
        reader = csv.DictReader(handle)
        rows = list(reader)
        columns = reader.fieldnames
    return out, done, columns, rows


def test_one_row_per_run_and_uav_with_the_keys_and_every_metric(grid):
    out, done, columns, rows = grid
    assert len(rows) == 2 * 2 * 2 * 2                      # durations x methods x seeds x UAVs
    assert columns[:4] == ["duration", "method", "seed", "uav_id"]
    for name in ("arrival_time_s", "mean_distance_error_m", "speed_consumption", "turn_consumption",
                 "nees_fused_mean", "separation_violations_s", "team_crlb_mean_m2", "team_rmse_mean_m",
                 "team_min_separation_m", "team_duration_s", "team_iterations_mean", "team_method"):
        assert name in columns, name
    assert all(c not in columns for c in ("uavs", "id", "missing_topics", "team_seed"))
    points = {(r["duration"], r["method"], r["seed"], r["uav_id"]) for r in rows}
    assert len(points) == len(rows)
    assert {r["seed"] for r in rows} == {"1", "2"} and {r["uav_id"] for r in rows} == {"1", "2"}
    assert "16 rows" in done.stdout


def test_values_follow_the_swept_keys(grid):
    _, _, _, rows = grid
    for row in rows:
        assert float(row["team_duration_s"]) == float(row["duration"])
        assert row["team_method"] == row["method"]
    by = {(r["duration"], r["method"], r["seed"], r["uav_id"]): r for r in rows}
    for duration in ("20.0", "30.0"):
        for seed in ("1", "2"):
            for uav in ("1", "2"):
                mpc, lvfg = by[duration, "mpc", seed, uav], by[duration, "lvfg", seed, uav]
                assert mpc["turn_consumption"] != lvfg["turn_consumption"]
            # team metrics repeat on each UAV row of a run; per-UAV ones differ between the UAVs
            one, two = by[duration, "mpc", seed, "1"], by[duration, "mpc", seed, "2"]
            assert one["team_crlb_mean_m2"] == two["team_crlb_mean_m2"]
            assert one["speed_consumption"] != two["speed_consumption"]
        # a longer mission consumes more; another seed gives another run
        assert float(by["30.0", "mpc", "1", "1"]["turn_consumption"]) > float(by["20.0", "mpc", "1", "1"]["turn_consumption"])
    assert by["20.0", "mpc", "1", "1"]["team_crlb_mean_m2"] != by["20.0", "mpc", "2", "1"]["team_crlb_mean_m2"]


def test_a_row_equals_the_same_mission_simulated_alone(grid, tmp_path):
    _, _, _, rows = grid
    path = tmp_path / "m.json"
    done = subprocess.run([*CLI, "simulate", "--config", PAPER, "--set", "duration=30.0", "--method", "lvfg",
                           "--seed", "2", "--json", str(path)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    metrics = json.loads(path.read_text())
    for uav in metrics["uavs"]:
        row = next(r for r in rows if (r["duration"], r["method"], r["seed"], r["uav_id"]) == ("30.0", "lvfg", "2", str(uav["id"])))
        for key in ("speed_consumption", "turn_consumption", "nees_local_mean"):
            assert float(row[key]) == uav[key], key
        assert float(row["team_crlb_mean_m2"]) == metrics["crlb_mean_m2"]
        assert row["arrival_time_s"] == ("" if uav["arrival_time_s"] is None else str(uav["arrival_time_s"]))


def test_a_figure_per_numeric_metric_and_none_for_timings(grid):
    out, _, columns, _ = grid
    figures = {p.stem for p in (out / "figures").glob("*.png")}
    assert {"speed_consumption", "turn_consumption", "team_crlb_mean_m2", "team_rmse_mean_m"} <= figures
    assert not any(name.startswith("timing_") for name in figures)
    assert "team_method" not in figures and "seed" not in figures
    assert all(name in columns for name in figures)
    assert all((out / "figures" / f"{name}.png").stat().st_size > 1000 for name in figures)


@pytest.mark.parametrize("settings,named", [
    (["duration=20.0,30.0", "planner.bogus=1,2"], "planner.bogus"),
    (["duration=20.0,abc"], "duration"),
    (["duration=20.0,30"], "duration"),                   # an integer where the file needs a float
    (["method=mpc,lvfg", "method=mpc"], "method"),
    (["seed=1,2"], "seed"),
    (["duration=20.0,,30.0"], "duration"),
    (["nonsense"], "--set"),
])
def test_a_bad_key_or_value_exits_2_naming_it_before_any_run(tmp_path, settings, named):
    out = tmp_path / "out"
    done = _sweep(out, *settings)
    assert done.returncode == 2, done.stderr[-2000:]
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("uav-tracking: error: "), lines
    assert named in lines[0]
    assert not (out / "sweep.csv").exists()


def test_a_sweep_needs_a_set():
    done = subprocess.run([*CLI, "sweep", "--config", PAPER, "--runs", "1", "--out", "out/x"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "--set" in done.stderr


def test_values_split_at_top_level_commas_only():
    from uav_tracking.sim.scenario import ConfigError
    from uav_tracking.sim.sweep import parse_axes, split_values

    assert split_values("k", "1.0, 2.0,3.0") == ["1.0", "2.0", "3.0"]
    assert split_values("k", "[1, 2],[3, 4]") == ["[1, 2]", "[3, 4]"]
    assert split_values("k", "'a,b',c") == ["'a,b'", "c"]
    assert parse_axes(["a=1,2", "b.c=x"]) == [("a", ["1", "2"]), ("b.c", ["x"])]
    for bad in (["a=1,1"], ["a=1", "a=2"], ["=1"], []):
        with pytest.raises(ConfigError):
            parse_axes(bad)
