"""GeoLife .plt reader, ENU conversion and the recorded target (synthetic data; the real file
is read only where it exists: its licence forbids shipping it)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from uav_tracking.sim.engine import simulate
from uav_tracking.sim.scenario import load_scenario
from uav_tracking.sim.trajectory import (MAX_GAP_S, MAX_PLANE_DISTANCE_M, MAX_TARGET_SPEED, RecordedTarget,
                                         TrajectoryError, geodetic_to_enu, longest_gapless_stretch, read_plt)

from conftest import ROOT
from ros_helpers import short_scenario
from test_scenarios_hostile import one_line_error

GEOLIFE = ROOT.parent / "shared" / "data" / "geolife" / "20090521231053.plt"
HEADER = "Geolife trajectory\nWGS 84\nAltitude is in Feet\nReserved 3\n0,2,255,My Track,0,0,2,8421376\n0\n"


def write_plt(path: Path, fixes):
    """fixes: (lat, lon, seconds) rows."""
    base = 39954.9658912037
    lines = [f"{lat},{lon},0,100,{base + t / 86400.0},2009-05-21,23:10:53" for lat, lon, t in fixes]
    path.write_text(HEADER + "\r\n".join(lines) + "\r\n")
    return path


def test_enu_of_small_offsets_matches_the_local_radii():
    lat0, lon0 = 40.0, 116.3
    enu = geodetic_to_enu([40.001, 40.0], [116.3, 116.301], lat0, lon0)
    a, e2 = 6378137.0, 6.69437999014e-3
    s = math.sin(math.radians(lat0))
    meridian = a * (1 - e2) / (1 - e2 * s * s) ** 1.5
    normal = a / math.sqrt(1 - e2 * s * s)
    assert enu[0, 1] == pytest.approx(meridian * math.radians(0.001), rel=1e-4)
    assert enu[0, 0] == pytest.approx(0.0, abs=1e-3)
    assert enu[1, 0] == pytest.approx(normal * math.cos(math.radians(lat0)) * math.radians(0.001), rel=1e-4)


def test_read_and_interpolate_to_the_time_step(tmp_path):
    path = write_plt(tmp_path / "t.plt", [(40.0, 116.3, 0.0), (40.0, 116.301, 5.0), (40.001, 116.301, 15.0)])
    fixes = read_plt(path)
    np.testing.assert_allclose(fixes.times, [0.0, 5.0, 15.0], atol=1e-3)
    target = RecordedTarget.from_plt(path, 0.5)
    assert len(target.samples) == 31
    np.testing.assert_allclose(target.position, [0.0, 0.0], atol=1e-9)
    east = geodetic_to_enu([40.0], [116.301], 40.0, 116.3)[0, 0]
    np.testing.assert_allclose(target.velocity, [east / 5.0, 0.0], rtol=1e-3, atol=1e-3)
    for _ in range(10):
        target.advance()
    np.testing.assert_allclose(target.position[0], east, rtol=1e-3)
    for _ in range(100):
        target.advance()                       # held at the end
    np.testing.assert_allclose(target.velocity, [0.0, 0.0])


def test_bad_files_raise_a_clear_error(tmp_path):
    with pytest.raises(TrajectoryError, match="cannot read"):
        read_plt(tmp_path / "missing.plt")
    bad = tmp_path / "bad.plt"
    bad.write_text(HEADER + "40.0,116.3,0,100,not-a-number,2009-05-21,23:10:53\n")
    with pytest.raises(TrajectoryError, match="line 7"):
        read_plt(bad)


def test_a_jump_faster_than_a_target_may_move_is_refused(tmp_path):
    """1000 km in 1 s (a GPS glitch) would make the target fly at ~1000 km/s."""
    fixes = [(40.0, 116.3 + 0.0001 * k, 5.0 * k) for k in range(10)] + [(49.0, 116.3, 46.0)]
    path = write_plt(tmp_path / "glitch.plt", fixes)
    with pytest.raises(TrajectoryError, match=f"line 17: .* faster than {MAX_TARGET_SPEED:g} m/s"):
        read_plt(path)
    assert len(read_plt(path, 0, 9).times) == 10          # the fixes before the glitch are a track


def test_fixes_beyond_the_tangent_plane_are_refused(tmp_path):
    """A fix 1000+ km from the first kept fix: the ENU plane distorts it by kilometres and, farther,
    folds back (the antipode lands 15 km away)."""
    fixes = [(40.0 + 0.4 * k, 116.3, 60.0 * k) for k in range(30)]         # 44 km a minute (a flight), north
    path = write_plt(tmp_path / "far.plt", fixes)                           # fix 22 is 977 km out, fix 23 1021 km
    assert MAX_PLANE_DISTANCE_M == 1000e3
    with pytest.raises(TrajectoryError, match="line 30: 1021 km from the first selected fix .line 7."):
        read_plt(path)
    assert len(read_plt(path, 0, 22).times) == 23
    assert len(read_plt(path, 7, 29).times) == 23                             # measured from the first kept fix
    antipodes = write_plt(tmp_path / "antipodes.plt", [(10.0, 20.0, 0.0), (-10.0, -160.0, 50000.0)])
    with pytest.raises(TrajectoryError, match="line 8: 1275[0-9] km from the first"):
        read_plt(antipodes)


def test_the_default_stretch_steps_around_a_gps_glitch(tmp_path):
    """A glitch (a fix 9 degrees off for one fix) ends a stretch as a gap does: the experiment's default
    fixes fly the longer side of it, which read_plt accepts."""
    before = [(40.0, 116.3 + 0.0001 * k, 5.0 * k) for k in range(10)]
    after = [(40.0, 116.301 + 0.0001 * k, 55.0 + 5.0 * k) for k in range(30)]
    path = write_plt(tmp_path / "glitch.plt", before + [(49.0, 116.3, 50.0)] + after)
    first, last = longest_gapless_stretch(path)
    assert (first, last) == (11, 40)
    assert len(read_plt(path, first, last).times) == 30


def test_a_gap_that_separates_two_trips_is_refused(tmp_path):
    """Interpolating across 20 000 s without fixes invents a straight drive; a pause of 10 min is kept."""
    trip = [(40.0, 116.3 + 0.0001 * k, 5.0 * k) for k in range(20)]
    later = [(40.001, 116.302 + 0.0001 * k, 95.0 + 20000.0 + 5.0 * k) for k in range(20)]
    path = write_plt(tmp_path / "two_trips.plt", trip + later)
    with pytest.raises(TrajectoryError, match=f"line 27: 20000 s after the previous fix: a gap of more than "
                                              f"{MAX_GAP_S:g} s"):
        read_plt(path)
    assert len(read_plt(path, 0, 19).times) == 20 and len(read_plt(path, 20).times) == 20
    pause = [(lat, lon, t - 20000.0 + 600.0) for lat, lon, t in later]
    assert len(read_plt(write_plt(tmp_path / "pause.plt", trip + pause)).times) == 40


def test_a_header_that_is_not_the_geolife_header_is_refused(tmp_path):
    """With a 1-line header the first 5 fixes would be skipped as header lines."""
    path = write_plt(tmp_path / "t.plt", [(40.0, 116.3 + 0.0001 * k, 5.0 * k) for k in range(20)])
    text = path.read_text()
    path.write_text(text.replace(HEADER, HEADER.splitlines()[0] + "\n"))
    with pytest.raises(TrajectoryError, match="line 2: not the GeoLife header .expected 'WGS 84'"):
        read_plt(path)
    path.write_text(text.replace(HEADER, "\n".join(HEADER.splitlines()[:4]) + "\n"))   # no lines 5 and 6
    with pytest.raises(TrajectoryError, match="line 5: not the GeoLife header"):
        read_plt(path)
    path.write_text("\ufeff" + text)                                      # a byte-order mark is fine
    assert len(read_plt(path).times) == 20


def test_a_last_fix_beyond_the_file_is_refused(tmp_path, capsys):
    path = write_plt(tmp_path / "t.plt", [(40.0, 116.3 + 0.0001 * k, 5.0 * k) for k in range(200)])
    with pytest.raises(TrajectoryError, match="fix 5000, the last selected, is beyond the end of the file "
                                              ".the file has 200 fixes"):
        read_plt(path, 150, 5000)
    assert len(read_plt(path, 150, 199).times) == 50
    one_line_error(capsys, ["experiment", "geolife", "--quick", "--plt", path, "--last-fix", "5000",
                            "--out", tmp_path / "out"], path, "fix 5000", "has 200 fixes")


def test_fix_times_must_increase_as_they_are_used(tmp_path):
    """Times are used rounded to 1 ms: 0.1 ms apart is the same time."""
    path = write_plt(tmp_path / "t.plt", [(40.0, 116.3, 0.0), (40.0, 116.3, 1e-4), (40.0, 116.3001, 5.0)])
    with pytest.raises(TrajectoryError, match="line 8: fix times do not increase"):
        read_plt(path)


@pytest.mark.parametrize("digits", ["\u0660\u0661\u0662\u0663\u0664\u0665\u0666\u0667\u0668\u0669",
                                    "\uff10\uff11\uff12\uff13\uff14\uff15\uff16\uff17\uff18\uff19"])
def test_numbers_in_non_ascii_digits_are_refused(tmp_path, digits):
    """Python's float() reads Arabic-Indic and full-width digits; a GeoLife logger writes ASCII."""
    path = write_plt(tmp_path / "t.plt", [(40.0, 116.3 + 0.0001 * k, 5.0 * k) for k in range(5)])
    fixes = path.read_text()[len(HEADER):]
    path.write_text(HEADER + fixes.translate(str.maketrans("0123456789", digits)))
    with pytest.raises(TrajectoryError, match="line 7: not a GeoLife fix .* ASCII digits"):
        read_plt(path)


def test_a_recorded_target_drives_the_simulator(tmp_path, paper_config):
    fixes = [(40.0 + 0.0001 * k, 116.3, 5.0 * k) for k in range(30)]
    path = write_plt(tmp_path / "t.plt", fixes)
    scenario_file = short_scenario(paper_config, tmp_path / "s.yaml", duration=60.0)
    import yaml

    document = yaml.safe_load(open(scenario_file))
    document["/**"]["ros__parameters"]["target"] = {"model": "recorded", "trajectory_file": str(path)}
    # the track starts at the origin: UAV 1 may not start on it (range 0, see scenario._check_starts)
    document["/**"]["ros__parameters"]["uav1"]["initial_state"] = [0.0, -200.0, 0.0, 20.0, 0.0]
    scenario_file.write_text(yaml.safe_dump(document))
    record = simulate(load_scenario(scenario_file))
    assert record.target[0] == pytest.approx([0.0, 0.0], abs=1e-9)
    assert record.target[-1][1] == pytest.approx(11.1 * 119 * 0.5 / 5.0 * 1.0, rel=0.02)


@pytest.mark.skipif(not GEOLIFE.exists(), reason="the GeoLife sample is not in ../shared/data/geolife "
                                                 "(its licence forbids shipping it with the project)")
def test_the_real_geolife_stretch_from_pickup_to_the_airport():
    assert len(read_plt(GEOLIFE).times) == 1021               # the whole file passes every check too
    fixes = read_plt(GEOLIFE, 160, 1002)
    assert len(fixes.times) == 843
    assert fixes.times[-1] / 60.0 == pytest.approx(68.1, abs=0.2)
    enu = geodetic_to_enu(fixes.latitudes, fixes.longitudes, fixes.latitudes[0], fixes.longitudes[0])
    length = np.sum(np.linalg.norm(np.diff(enu, axis=0), axis=1))
    assert length / 1000.0 == pytest.approx(40.0, abs=1.0)
    assert enu[-1, 0] > 15000.0 and enu[-1, 1] > 8000.0          # the airport lies north-east
