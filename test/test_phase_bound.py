"""The phase-keeping bound (sim/phase_bound.py) against brute force: dense grids, scipy minimisers,
simulated orbits and a feasible phase-error strategy; and its report section."""
import math

import numpy as np
import pytest
from scipy.optimize import minimize, minimize_scalar

from uav_tracking.core.kinematics import UavLimits, rollout
from uav_tracking.sim import phase_bound as pb
from uav_tracking.sim.scenario import load_scenario

from conftest import CONFIG

PROBLEM = pb.OrbitProblem()                 # Table 2: V = 5, v_c = 20 +- 5, r_d = 500, 90 deg
TARGET_VELOCITY = np.array([4.0, 3.0])


def team_cost_by_vectors(theta, s, offsets=(0.0, math.pi / 2), velocity=TARGET_VELOCITY):
    """Independent of the module: airspeeds as norms of v_t + s t(theta + phi_i)."""
    return sum(abs(np.hypot(velocity[0] - s * math.sin(theta + phi), velocity[1] + s * math.cos(theta + phi)) - 20.0)
               for phi in offsets)


def test_the_problem_comes_from_the_paper_scenario():
    problem = pb.OrbitProblem.from_scenario(load_scenario(CONFIG / "paper_2uav.yaml"))
    assert problem == PROBLEM
    assert PROBLEM.speed_range == (10.0, 30.0)


def test_airspeed_is_the_norm_of_the_ground_velocity():
    heading = math.atan2(3.0, 4.0)
    for theta in np.linspace(0, 2 * math.pi, 13):
        for s in (-25.0, 10.0, 20.0, 30.0):
            direct = np.hypot(4.0 - s * math.sin(theta), 3.0 + s * math.cos(theta))
            assert pb.airspeed(PROBLEM, theta - heading, s) == pytest.approx(direct, abs=1e-12)


def test_instantaneous_minimum_matches_a_brute_force_minimisation():
    rng = np.random.default_rng(3)
    psi = rng.uniform(0, 2 * math.pi, 40)
    cost, speed = pb.instantaneous_minimum(PROBLEM, psi, constrained=False)
    heading = math.atan2(3.0, 4.0)
    for p, c, s in zip(psi, cost, speed):
        def f(v, p=p):
            return team_cost_by_vectors(p + heading, v)

        dense = min(f(v) for v in np.linspace(10.0, 30.0, 20001))
        local = min(minimize_scalar(f, bounds=(a, a + 0.5), method="bounded", options={"xatol": 1e-10}).fun
                    for a in np.arange(10.0, 30.0, 0.5))
        assert c == pytest.approx(min(dense, local), abs=2e-4)
        assert f(s) == pytest.approx(c, abs=1e-9)
    # With eq. (2) on both airspeeds every angle stays feasible, and never cheaper.
    constrained, _ = pb.instantaneous_minimum(PROBLEM, psi)
    assert np.isfinite(constrained).all() and (constrained >= cost - 1e-12).all()


def test_the_optimal_orbit_against_a_numeric_minimisation_of_the_long_run_rate():
    orbit = pb.optimal_orbit(PROBLEM)
    greedy = pb.greedy_orbit(PROBLEM, constrained=False)
    # Brute force: s piecewise constant on 24 arcs, rate = (integral of c / s) / (integral of 1 / s).
    arcs, sub = 24, 60
    psi = (np.arange(arcs * sub) + 0.5) * 2 * math.pi / (arcs * sub)

    def rate(x):
        s = np.repeat(np.clip(x, 10.0, 30.0), sub)
        c = np.abs(pb.airspeed(PROBLEM, psi, s) - 20.0) + np.abs(pb.airspeed(PROBLEM, psi + math.pi / 2, s) - 20.0)
        return float(np.sum(c / s) / np.sum(1.0 / s))

    found = minimize(rate, np.full(arcs, 20.0), method="Powell", options={"xtol": 1e-4, "ftol": 1e-9}).fun
    assert orbit["rate_mps"] <= found                       # certified: nothing beats it
    assert orbit["rate_mps"] <= orbit["orbit_rate_mps"] <= greedy["rate_mps"]
    assert found == pytest.approx(orbit["orbit_rate_mps"], rel=0.02)
    assert orbit["orbit_rate_mps"] - orbit["rate_mps"] < 0.02 * orbit["rate_mps"]
    assert orbit["constrained_feasible_everywhere"] and orbit["constrained_rate_mps"] >= orbit["orbit_rate_mps"]


def test_clockwise_orbits_cost_the_same():
    heading = math.atan2(3.0, 4.0)
    psi = np.linspace(0, 2 * math.pi, 360, endpoint=False)
    ccw, _ = pb.instantaneous_minimum(PROBLEM, psi, constrained=False)
    cw = [min(team_cost_by_vectors(p + heading, -v) for v in np.linspace(10.0, 30.0, 4001)) for p in psi]
    assert np.mean(cw) == pytest.approx(np.mean(ccw), abs=1e-3)


@pytest.mark.parametrize("policy", ["constant", "greedy", "optimal"])
def test_flown_locked_orbits_never_beat_the_bound(policy):
    duration, ts = 912.0, 0.5
    orbit = pb.optimal_orbit(PROBLEM)
    grid = PROBLEM.psi
    greedy_cost, greedy_speed = pb.instantaneous_minimum(PROBLEM, grid, constrained=False)
    speeds = {"constant": lambda p: 20.0,
              "greedy": lambda p: np.interp(p, grid, greedy_speed, period=2 * math.pi),
              "optimal": lambda p: np.interp(p, grid, orbit["orbit_speed_mps"], period=2 * math.pi)}[policy]
    for start in (0.0, 1.0, 2.5, 4.0):
        psi, spent = start, 0.0
        for _ in range(int(duration / ts)):
            s = speeds(psi % (2 * math.pi))
            spent += ts * (abs(pb.airspeed(PROBLEM, psi, s) - 20.0) + abs(pb.airspeed(PROBLEM, psi + math.pi / 2, s) - 20.0))
            psi += s * ts / PROBLEM.standoff_radius
        assert spent >= pb.locked_lower_bound(PROBLEM, duration)
        if policy == "optimal":
            assert spent == pytest.approx(orbit["orbit_rate_mps"] * duration, rel=0.05)


def test_the_phase_error_bound_holds_for_a_feasible_strategy_and_falls_with_the_error():
    duration = 912.0
    errors = np.radians([0.0, 0.05, 0.23, 1.0, 3.0, 30.0])
    bound = pb.phase_error_bound(PROBLEM, errors, duration)
    assert bound[0] == pytest.approx(pb.locked_lower_bound(PROBLEM, duration))
    assert (np.diff(bound) <= 1e-9).all() and bound[-1] == 0.0
    for box in np.radians([0.1, 0.5, 2.0, 8.0]):
        strategy = pb.phase_box_strategy(PROBLEM, box, duration)
        assert strategy["mean_phase_error_rad"] <= box + 1e-12
        assert strategy["consumption_m"] >= pb.phase_error_bound(PROBLEM, strategy["mean_phase_error_rad"], duration)[0]


def test_the_approach_bound_holds_for_a_simulated_approach():
    from uav_tracking.sim.engine import simulate
    from uav_tracking.sim.metrics import compute_metrics

    scenario = load_scenario(CONFIG / "paper_2uav.yaml", settings=["safety.enabled=false"]).with_overrides(duration=120.0)
    record = simulate(scenario)
    metrics = compute_metrics(record, scenario)
    for i, uav in enumerate(metrics["uavs"]):
        k = int(round(uav["arrival_time_s"] / scenario.time_step))
        spent = float(np.sum(np.abs(record.commands[:k, i, 0] - 20.0)) * scenario.time_step)
        least = pb.approach_lower_bound(scenario.uavs[i].initial_state[:2], [2000.0, 400.0], [4.0, 3.0],
                                        uav["arrival_time_s"], 500.0, 20.0)
        assert 150.0 < least <= spent
    # A UAV already at the circle owes nothing.
    assert pb.approach_lower_bound([0.0, 0.0], [500.0, 0.0], [0.0, 0.0], 10.0, 500.0, 20.0) == 0.0


def test_commands_cost_at_least_the_airspeeds_less_the_lag_margin():
    limits = UavLimits()
    margin = pb.command_lag_margin(limits.speed_time_constant, 0.5, limits.max_speed_change)
    rng = np.random.default_rng(5)
    for _ in range(20):
        commands = np.column_stack([rng.uniform(15.0, 25.0, 200) if rng.random() < 0.5
                                    else 20.0 + 5.0 * np.sign(np.sin(np.arange(200) * rng.uniform(0.1, 3.0))),
                                    np.zeros(200)])
        speeds = rollout(np.array([0.0, 0.0, 0.0, rng.uniform(15.0, 25.0), 0.0]), commands, limits, 0.5)[:, 3]
        assert 0.5 * np.sum(np.abs(commands[:, 0] - 20.0)) >= 0.5 * np.sum(np.abs(speeds[1:] - 20.0)) - margin - 1e-9
    with pytest.raises(ValueError):
        pb.command_lag_margin(0.2, 0.5, 5.0)


def test_the_report_section_says_whether_the_paper_holds_together(tmp_path):
    from uav_tracking.experiments import experiment_phase_bound, report_phase_bound

    result = experiment_phase_bound(tmp_path)
    paper = result["rows"][0]
    assert paper["name"] == "paper MPC" and paper["below_bound"]
    reported = paper["reported_per_uav"]
    assert paper["bound_per_uav"] > 1.3 * sum(reported) / len(reported)
    text = "\n".join(report_phase_bound(result))
    assert "## The phase-keeping bound" in text and "cannot hold together" in text
    assert (tmp_path / "phase_bound.png").stat().st_size > 10_000
