"""Missions with a radar as it is (issue 12): absurd readings are gated, an absurd first reading
starts no track, and the paper scenario with misses, clutter, outliers, latency and out-of-phase
2 Hz radars still flies; the radar model's draws leave the ideal radar's numbers unchanged."""
from __future__ import annotations

from dataclasses import replace
import math

import numpy as np
import pytest

from uav_tracking.core.radar import RadarModel, clutter_stream, measurement_stream, noisy_measurement, radar_scan
from uav_tracking.sim import engine
from uav_tracking.sim.metrics import compute_metrics
from uav_tracking.sim.scenario import load_scenario

from conftest import CONFIG

PAPER = CONFIG / "paper_2uav.yaml"


def corrupted_run(scenario, step, uavs, offset, monkeypatch):
    """simulate() with ``offset`` added to the detections the given UAVs sense at ``step``."""
    original = engine.sense
    calls = {"n": 0}
    n_uavs = len(scenario.uavs)

    def sense(*args, **kwargs):
        index = calls["n"]
        calls["n"] += 1
        scans = original(*args, **kwargs)
        k, i = divmod(index, n_uavs)
        if k == step and i in uavs:
            scans = [(due, stamp, detections + offset, labels) for due, stamp, detections, labels in scans]
        return scans

    monkeypatch.setattr(engine, "sense", sense)
    agents = []
    build = engine.build_agents
    monkeypatch.setattr(engine, "build_agents", lambda s: agents.extend(build(s)) or agents)
    record = engine.simulate(scenario)
    return record, agents


def fused_errors(record, at_s):
    k = int(np.searchsorted(record.times, at_s))
    return record.estimates[k] - record.target[k], k


@pytest.mark.parametrize("offset,uavs", [((1e7, 0.0), (0,)), ((1e12, 0.0), (0,)),
                                         ((0.0, math.pi / 2), (0, 1))])
def test_an_absurd_reading_moves_the_estimate_less_than_one_sigma(offset, uavs, monkeypatch):
    scenario = load_scenario(PAPER).with_overrides(duration=260.0)
    clean = engine.simulate(scenario)
    record, agents = corrupted_run(scenario, 400, uavs, np.array(offset), monkeypatch)   # t = 200 s
    for at in (200.0, 200.5, 230.0):
        k = int(np.searchsorted(record.times, at))
        sigma = np.sqrt(np.diagonal(record.fused_covariances[k], axis1=1, axis2=2))
        np.testing.assert_array_less(np.abs(record.estimates[k] - clean.estimates[k]), sigma)
    assert sum(agent.tracker.counts.gated for agent in agents) == len(uavs)
    assert all(agent.tracker.counts.track_losses == 0 for agent in agents)


@pytest.mark.parametrize("offset", [(1e7, 0.0), (0.0, math.pi / 2)])
def test_an_absurd_first_reading_starts_no_track(offset, monkeypatch):
    """UAV 1's very first reading is absurd: nobody fuses it, no track starts on it, and the fused
    estimates stay close from the start (the old filter: 984 m RMSE for 20 s)."""
    scenario = load_scenario(PAPER).with_overrides(duration=30.0)
    record, agents = corrupted_run(scenario, 0, (0,), np.array(offset), monkeypatch)
    error = np.linalg.norm(record.estimates - record.target[:, None, :], axis=2)
    assert np.nanmax(error) < 200.0
    local = np.linalg.norm(record.local_estimates[:, 0] - record.target, axis=1)
    assert np.nanmax(local) < 200.0
    assert agents[0].tracker.counts.confirmations == 1


def test_the_ideal_radar_model_draws_what_the_paper_radar_draws():
    model = RadarModel()
    noise, clutter = measurement_stream(3, 1), clutter_stream(3, 1)
    reference = measurement_stream(3, 1)
    for k in range(50):
        target, uav = np.array([2000.0 + 4 * k, 400.0 + 3 * k]), np.array([10.0 * k, 0.0])
        detections, labels = radar_scan(model, target, uav, noise, clutter)
        np.testing.assert_array_equal(detections[0], noisy_measurement(target, uav, model.noise, reference))
        assert labels.tolist() == [True]


def test_radar_model_misses_clutter_outliers_and_range():
    rng_noise, rng_clutter = measurement_stream(1, 1), clutter_stream(1, 1)
    model = RadarModel(detection_probability=0.5, clutter_rate=3.0, clutter_window=(500.0, 0.2),
                       outlier_probability=0.1, outlier_scale=20.0)
    target, uav = np.array([2000.0, 0.0]), np.zeros(2)
    detected, clutter, outliers = 0, [], 0
    for _ in range(4000):
        detections, labels = radar_scan(model, target, uav, rng_noise, rng_clutter)
        detected += labels.sum()
        clutter += list(detections[~labels])
        if labels.any() and abs(detections[labels][0, 0] - 2000.0) > 6 * 60.0:
            outliers += 1
    assert 0.47 < detected / 4000 < 0.53
    assert 2.9 < len(clutter) / 4000 < 3.1
    clutter = np.array(clutter)
    assert np.all(np.abs(clutter[:, 0] - 2000.0) <= 500.0) and np.all(np.abs(clutter[:, 1]) <= 0.2)
    assert 0.07 < outliers / detected < 0.11                      # ~10% of detections are outliers
    far = RadarModel(max_range=1000.0)
    assert len(radar_scan(far, target, uav, rng_noise, rng_clutter)[0]) == 0


def test_radars_scan_on_their_own_clock_and_deliver_late():
    """A 0.3 s radar with 0.4 s latency: each step gets the scans delivered in (t_{k-1}, t_k],
    stamped at their sensing time, placed where the UAV was then (interpolated)."""
    from uav_tracking.core.radar import sensing_times_ns

    model = RadarModel(period=0.3, phase=0.1, latency=0.4)
    times = [t for k in range(8) for t in sensing_times_ns(model, 0.5, (k - 1) * 500_000_000, k * 500_000_000)]
    assert times == [100_000_000 + 300_000_000 * n for n in range(12)]
    state0 = np.array([0.0, 0.0, 0.0, 20.0, 0.0])
    state1 = np.array([10.0, 0.0, 0.0, 20.0, 0.0])
    scans = engine.sense(model, 0.5, 1, np.array([100.0, 0.0]), state1, np.array([90.0, 0.0]), state0,
                         measurement_stream(1, 1), clutter_stream(1, 1), measurement_noise=False)
    assert [(due, stamp) for due, stamp, _, _ in scans] == [(1, 100_000_000), (2, 400_000_000)]
    # at 0.1 s the UAV was at x = 2 and the target at x = 92: range 90
    assert scans[0][2][0, 0] == pytest.approx(90.0)


def test_imperfect_radar_scenario_flies():
    """config/imperfect_radar_2uav.yaml (P_D 0.7, 2 false detections a scan, 2% outliers at 30
    sigma, 0.5 s latency, 2 Hz radars out of phase), 300 s, seeds 1-2: both UAVs arrive within
    100 s and keep distance error and RMSE within 2x the ideal radar's; no track is lost for good."""
    for seed in (1, 2):
        imperfect = load_scenario(CONFIG / "imperfect_radar_2uav.yaml").with_overrides(seed=seed, duration=300.0)
        ideal = load_scenario(PAPER).with_overrides(seed=seed, duration=300.0)
        a = compute_metrics(engine.simulate(imperfect), imperfect)
        b = compute_metrics(engine.simulate(ideal), ideal)
        assert all(u["arrival_time_s"] is not None and u["arrival_time_s"] <= 100.0 for u in a["uavs"])
        for ui, ue in zip(a["uavs"], b["uavs"]):
            assert ui["mean_distance_error_m"] <= 2.0 * ue["mean_distance_error_m"]
        assert a["rmse_mean_m"] <= 2.0 * b["rmse_mean_m"]
        assert a["gated_measurements"] > 0
        assert a["track_losses"] == 0 or a["reacquisition_time_s"] is not None


def test_covariance_intersection_fusion_flies_and_is_consistent():
    """With covariance intersection the fused NEES is no larger than the information fusion's."""
    base = load_scenario(PAPER).with_overrides(duration=300.0)
    ci = replace(base, agent=replace(base.agent, estimator=replace(base.agent.estimator,
                                                                    fusion="covariance_intersection")))
    a = compute_metrics(engine.simulate(ci), ci)
    b = compute_metrics(engine.simulate(base), base)
    assert all(u["arrival_time_s"] is not None for u in a["uavs"])
    assert a["nees_fused_mean"] <= b["nees_fused_mean"] + 1e-9
