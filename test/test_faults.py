"""Link faults and a lost UAV in the in-process simulator (the ROS run has its own test)."""
from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest

from uav_tracking.core.faults import FaultSettings, LinkModel
from uav_tracking.sim.engine import simulate
from uav_tracking.sim.metrics import bearings, compute_metrics
from uav_tracking.sim.scenario import ConfigError, load_scenario

from conftest import CONFIG


def test_link_model_is_deterministic_and_drops_at_the_configured_rate():
    link = LinkModel(FaultSettings(link_drop_probability=0.3), seed=4, time_step=0.5)
    drops = [link.dropped(2, 1, "state", k) for k in range(4000)]
    assert drops == [LinkModel(FaultSettings(link_drop_probability=0.3), 4, 0.5).dropped(2, 1, "state", k)
                     for k in range(4000)]
    assert np.mean(drops) == pytest.approx(0.3, abs=0.03)
    assert drops != [link.dropped(1, 2, "state", k) for k in range(4000)]        # links are independent


def test_outage_delay_and_loss():
    link = LinkModel(FaultSettings(link_delay_steps=2, outage_start=10.0, outage_end=12.0,
                                   lost_uavs=(3,), loss_times=(30.0,)), seed=1, time_step=0.5)
    assert link.newest_expected(2, 1, "state", 10) == 8
    assert link.newest_expected(2, 1, "sequence", 10) == 7
    assert link.newest_expected(2, 1, "state", 24) == 19          # 20..23 sent during the outage
    assert link.alive(3, 59) and not link.alive(3, 60)
    assert link.newest_expected(3, 1, "state", 100) == 59


@lru_cache(maxsize=None)
def run(n_uavs=2, method="mpc", **faults):
    scenario = load_scenario(CONFIG / f"paper_{n_uavs}uav.yaml").with_overrides(method=method)
    scenario = replace(scenario, faults=FaultSettings(**faults))
    record = simulate(scenario)
    return record, compute_metrics(record, scenario)


def test_thirty_percent_loss_on_every_link():
    _, clean = run()
    _, lossy = run(link_drop_probability=0.3)
    for before, after in zip(clean["uavs"], lossy["uavs"]):
        assert after["arrival_time_s"] <= 100.0
        assert after["mean_distance_error_m"] <= 2.0 * before["mean_distance_error_m"]


@pytest.mark.parametrize("method", ["mpc", "lvfg"])
def test_the_team_re_spreads_without_a_lost_uav(method):
    record, metrics = run(3, method, lost_uavs=(2,), loss_times=(300.0,))
    assert np.all(np.isnan(record.states[600:, 1]))                   # UAV 2 is gone from 300 s
    start = int(500.0 / 0.5)                                           # 200 s after the loss
    phases = bearings(record)[start:]
    difference = np.degrees(np.abs(np.angle(np.exp(1j * (phases[:, 0] - phases[:, 2])))))
    distance = np.linalg.norm(record.states[start:, :, :2] - record.target[start:, None, :], axis=2)
    assert np.max(np.abs(distance[:, [0, 2]] - 500.0)) < 0.05 * 500.0  # both stay on the circle
    assert abs(np.mean(difference) - 90.0) < 10.0
    if method == "lvfg":
        assert np.all(np.abs(difference - 90.0) < 10.0)
    assert metrics["geometry_residual"] is not None


def test_delayed_links_still_fly_within_limits():
    record, metrics = run(link_delay_steps=3, outage_start=50.0, outage_end=70.0)
    assert all(u["arrival_time_s"] < 120.0 for u in metrics["uavs"])
    assert np.all(np.abs(record.commands[:, :, 0] - 20.0) <= 5.0 + 1e-9)


def test_fault_keys_are_validated(tmp_path):
    faults = tmp_path / "faults.yaml"
    faults.write_text("faults:\n  link_drop_probability: 1.5\n")
    with pytest.raises(ConfigError, match="faults.link_drop_probability: must be a probability"):
        load_scenario(CONFIG / "paper_2uav.yaml", faults)
    faults.write_text("faults:\n  lost_uavs: [7]\n  loss_times: [10.0]\n")
    with pytest.raises(ConfigError, match="faults.lost_uavs: 7 is not in uav_ids"):
        load_scenario(CONFIG / "paper_2uav.yaml", faults)
    faults.write_text("faults:\n  link_drop_probability: 0.3\n")
    assert load_scenario(CONFIG / "paper_2uav.yaml", faults).faults.link_drop_probability == 0.3


def test_a_mission_origin_puts_stamps_on_the_mission_time_and_back():
    from uav_tracking.core.wire import MissionOrigin, wall_time_origin_ns

    sim_time = MissionOrigin(0)
    assert sim_time.since_start(7_500_000_000) == 7_500_000_000 and sim_time.stamp_at(3) == 3
    agreed = MissionOrigin(1_797_329_000 * 10**9)
    stamp = 1_797_329_009_250_000_000
    assert agreed.since_start(stamp) == 9_250_000_000 and agreed.stamp_at(9_250_000_000) == stamp
    assert agreed.since_start(stamp - 10 * 10**9) < 0                 # before the agreed start
    # Without an agreed start: floored to whole seconds and whole steps at once.
    assert wall_time_origin_ns(stamp, 500_000_000) == 1_797_329_009 * 10**9
    assert wall_time_origin_ns(stamp, 300_000_000) == 1_797_329_007 * 10**9    # a multiple of 3 s
    assert wall_time_origin_ns(1_797_329_007 * 10**9, 300_000_000) == 1_797_329_007 * 10**9
