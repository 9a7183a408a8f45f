"""GeoLife .plt reader, ENU conversion and the recorded target (synthetic data; the real file
is read only where it exists: its licence forbids shipping it)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from uav_tracking.sim.engine import simulate
from uav_tracking.sim.scenario import load_scenario
from uav_tracking.sim.trajectory import RecordedTarget, TrajectoryError, geodetic_to_enu, read_plt

from conftest import ROOT
from ros_helpers import short_scenario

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
    fixes = read_plt(GEOLIFE, 160, 1002)
    assert len(fixes.times) == 843
    assert fixes.times[-1] / 60.0 == pytest.approx(68.1, abs=0.2)
    enu = geodetic_to_enu(fixes.latitudes, fixes.longitudes, fixes.latitudes[0], fixes.longitudes[0])
    length = np.sum(np.linalg.norm(np.diff(enu, axis=0), axis=1))
    assert length / 1000.0 == pytest.approx(40.0, abs=1.0)
    assert enu[-1, 0] > 15000.0 and enu[-1, 1] > 8000.0          # the airport lies north-east
