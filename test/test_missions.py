"""Scenario-level checks of the in-process simulator against the paper (Table 2, Figs. 12-13)."""
from functools import lru_cache

import numpy as np
import pytest

from uav_tracking.sim.engine import simulate
from uav_tracking.sim.metrics import compute_metrics
from uav_tracking.sim.record import read_trace
from uav_tracking.sim.scenario import load_scenario

from conftest import CONFIG

PAPER_TABLE2_MPC = {1: (944.5, 36.5), 2: (887.0, 37.6)}   # speed, turn consumption per UAV


@lru_cache(maxsize=None)
def mission(n_uavs=2, method="mpc", seed=1, duration=None):
    scenario = load_scenario(CONFIG / f"paper_{n_uavs}uav.yaml").with_overrides(method, seed, duration)
    record = simulate(scenario)
    return scenario, record, compute_metrics(record, scenario)


def test_mpc_paper_scenario_matches_table2():
    _, _, metrics = mission()
    for uav in metrics["uavs"]:
        assert 70.0 <= uav["arrival_time_s"] <= 100.0
        speed, turn = PAPER_TABLE2_MPC[uav["id"]]
        assert abs(uav["speed_consumption"] - speed) <= 0.3 * speed
        assert abs(uav["turn_consumption"] - turn) <= 0.3 * turn
        assert uav["mean_distance_error_m"] < 5.0


def test_applied_commands_respect_eqs_2_and_3_in_the_trace(tmp_path):
    scenario, record, _ = mission()
    path = tmp_path / "trace.csv"
    record.write_trace(path)
    for uav_id, rows in read_trace(path).items():
        limits = next(u.profile.limits for u in scenario.uavs if u.profile.uav_id == uav_id)
        assert np.all(np.abs(rows[:, 7] - limits.cruise_speed) <= limits.max_speed_change + 1e-12)
        assert np.all(np.abs(rows[:, 8]) <= limits.max_turn_rate + 1e-12)


def test_lvfg_arrives_later_and_keeps_phase():
    _, _, mpc = mission()
    _, _, lvfg = mission(method="lvfg")
    for fast, slow in zip(mpc["uavs"], lvfg["uavs"]):
        assert slow["arrival_time_s"] >= fast["arrival_time_s"] + 60.0
    assert lvfg["mean_phase_error_deg"] <= 2.0


def test_larger_teams_arrive_and_improve_the_crlb():
    crlb = []
    for n in (2, 3, 4, 5):
        _, _, metrics = mission(n)
        assert all(u["arrival_time_s"] is not None and u["arrival_time_s"] <= 120.0
                   for u in metrics["uavs"]), metrics["uavs"]
        assert metrics["geometry_residual"] is not None
        crlb.append(metrics["crlb_mean_m2"])
    assert all(b < a for a, b in zip(crlb, crlb[1:])), crlb


def test_same_seed_same_numbers_other_seed_other_numbers():
    scenario = load_scenario(CONFIG / "paper_2uav.yaml").with_overrides(seed=5, duration=60.0)
    first, second = simulate(scenario), simulate(scenario)
    np.testing.assert_array_equal(first.states, second.states)
    np.testing.assert_array_equal(first.estimates, second.estimates)
    other = simulate(scenario.with_overrides(seed=6))
    assert not np.array_equal(first.estimates, other.estimates)


def test_metrics_json_fields():
    _, _, metrics = mission()
    for key in ("method", "seed", "n_uavs", "duration_s", "uavs", "mean_phase_error_deg",
                "geometry_residual", "crlb_mean_m2", "rmse_mean_m", "solve_time_ms", "iterations",
                "rejected_measurements"):
        assert key in metrics
    assert set(metrics["solve_time_ms"]) == {"mean", "p99", "max"}
    assert sum(metrics["iterations"]["histogram"]) > 0
    assert metrics["duration_s"] == pytest.approx(1000.0)
    assert metrics["rmse_mean_m"] < 20.0
    # The UAVs start 100 m apart and spread to about 90 deg on the 500 m circle.
    assert 0.0 < metrics["min_separation_m"] <= 100.0 + 1e-9
    assert metrics["min_separation_after_arrival_m"] > 300.0


def test_min_separation_skips_a_lost_uav():
    from types import SimpleNamespace

    from uav_tracking.sim.metrics import min_separation

    states = np.zeros((3, 3, 5))
    states[:, 1, 0] = [50.0, 40.0, 30.0]
    states[:, 2, 0] = [500.0, np.nan, np.nan]      # UAV 3 lost after the first step
    assert min_separation(SimpleNamespace(states=states)) == pytest.approx(30.0)
    assert min_separation(SimpleNamespace(states=states[:, [0, 2]]), 1) is None
    assert min_separation(SimpleNamespace(states=states[:, :1])) is None


def test_standoff_geometry_option_holds_the_optimal_arrangement():
    """Beyond the paper (issue 7): the option keeps the MPC's arrival and drives the phases to
    sum_j s_j e^{2i beta_j} = 0."""
    from dataclasses import replace

    scenario = load_scenario(CONFIG / "paper_3uav.yaml").with_overrides(duration=300.0)
    scenario = replace(scenario, agent=replace(scenario.agent, planner=replace(
        scenario.agent.planner, objective="standoff_geometry")))
    metrics = compute_metrics(simulate(scenario), scenario)
    _, _, faithful = mission(3)
    assert all(u["arrival_time_s"] <= 100.0 for u in metrics["uavs"])
    assert metrics["geometry_residual"] < 0.1 < faithful["geometry_residual"]


def test_mixed_sensors_weighted_residual():
    """With different radars the optimal arrangement weighs each by s_j: the weighted residual,
    not the plain one, is what the standoff_geometry option drives to 0."""
    from dataclasses import replace

    base = load_scenario(CONFIG / "mixed_sensors_3uav.yaml").with_overrides(duration=400.0)
    option = replace(base, agent=replace(base.agent, planner=replace(base.agent.planner,
                                                                      objective="standoff_geometry")))
    faithful = compute_metrics(simulate(base), base)
    geometry = compute_metrics(simulate(option), option)
    # 400 s here (0.044 over the full 1000 s, README): the arrangement is still settling.
    assert geometry["weighted_geometry_residual"] < 0.5 * faithful["weighted_geometry_residual"]
    assert geometry["weighted_geometry_residual"] < geometry["geometry_residual"]


def test_standoff_geometry_option_keeps_its_minimum_separation_on_the_circle():
    """Five equal radars: the optimal set includes two UAVs at one point (bearings enter as
    e^{2i beta}); unconstrained, the pass parks two together. With planner.min_separation (100 m)
    nobody comes that close once the team is on the circle."""
    from dataclasses import replace

    from uav_tracking.sim.metrics import min_separation

    base = load_scenario(CONFIG / "paper_5uav.yaml").with_overrides(duration=400.0)
    settled = int(200.0 / base.time_step)

    def closest_after_settling(separation, layer=False):
        scenario = replace(base, agent=replace(
            base.agent, planner=replace(base.agent.planner, objective="standoff_geometry",
                                        min_separation=separation),
            safety=replace(base.agent.safety, enabled=layer)))
        return min_separation(simulate(scenario), settled)

    assert closest_after_settling(0.0) < 50.0
    assert closest_after_settling(100.0) >= 100.0
    # The separation layer alone (no rule in the planner) keeps them apart too.
    assert closest_after_settling(0.0, layer=True) >= 90.0
