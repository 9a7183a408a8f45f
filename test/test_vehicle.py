"""The vehicle interface and the wind: the simulated vehicle, odometry, the body-frame radar,
the wind field and what a UAV makes of it."""
from __future__ import annotations

import math

from hypothesis import given, settings as hypothesis_settings, strategies as st
import numpy as np
import pytest

from uav_tracking.core.agent import UavAgent
from uav_tracking.core.kinematics import UavLimits, step
from uav_tracking.core.radar import RadarModel, body_to_world, measure, radar_scan, world_to_body
from uav_tracking.core.vehicle import Odometry, SimulatedVehicle, odometry_of
from uav_tracking.core.wind import WindEstimator, WindField, WindSettings
from uav_tracking.core.wire import planar_motion, quaternion_to_heading, transmitted_heading
from uav_tracking.sim.engine import simulate
from uav_tracking.sim.metrics import compute_metrics
from uav_tracking.sim.scenario import ConfigError, load_scenario

from conftest import CONFIG

LIMITS = UavLimits()


def test_a_lockstep_step_is_one_euler_step_of_eq_1():
    state = np.array([10.0, -20.0, 0.3, 19.0, 0.01])
    vehicle = SimulatedVehicle(state, LIMITS, None, 0.5)
    vehicle.advance([22.0, 0.2], 0.0, 0.5)
    np.testing.assert_array_equal(vehicle.state, step(state, [22.0, 0.2], LIMITS, 0.5))


def test_a_late_tick_integrates_the_whole_gap():
    vehicle = SimulatedVehicle([0.0, 0.0, 0.0, 20.0, 0.0], LIMITS, None, 0.5)
    vehicle.advance([20.0, 0.0], 0.0, 2.0)         # one tick two seconds late
    assert vehicle.state[0] == pytest.approx(40.0, abs=1e-9)
    vehicle.advance([20.0, 0.0], 2.0, 0.013)       # and a short one
    assert vehicle.state[0] == pytest.approx(40.26, abs=1e-9)


def test_commands_outside_eqs_2_3_are_saturated_by_the_vehicle():
    vehicle = SimulatedVehicle([0.0, 0.0, 0.0, 20.0, 0.0], LIMITS, None, 0.5)
    for _ in range(40):
        vehicle.advance([1e6, -1e6], 0.0, 0.5)
    assert vehicle.state[3] <= LIMITS.cruise_speed + LIMITS.max_speed_change + 1e-9
    assert vehicle.state[4] >= -LIMITS.max_turn_rate - 1e-9


def test_ground_velocity_is_airspeed_along_the_heading_plus_wind():
    wind = WindField(WindSettings((3.0, -4.0)), seed=1, grid=0.5)
    vehicle = SimulatedVehicle([0.0, 0.0, math.pi / 2, 20.0, 0.0], LIMITS, wind, 0.5)
    for k in range(20):
        vehicle.advance([20.0, 0.0], 0.5 * k, 0.5)
    np.testing.assert_allclose(vehicle.state[:2], [3.0 * 10, (20.0 - 4.0) * 10], atol=1e-9)
    odom = vehicle.odometry(10.0)
    # Body frame (REP 105): heading north, so body x = north, body y = west.
    np.testing.assert_allclose(odom.body_velocity, [20.0 - 4.0, -3.0], atol=1e-12)


def test_odometry_carries_the_heading_as_the_quaternion_does():
    state = np.array([1.0, 2.0, 2.9, 18.0, 0.1])
    odom = odometry_of(state, 3.0, np.zeros(2))
    assert odom.heading == transmitted_heading(2.9) and odom.body_velocity == (18.0, 0.0)


def test_gusts_are_a_first_order_gauss_markov_process_seeded_and_shared():
    settings = WindSettings((5.0, 0.0), gust_std=1.0, gust_time_constant=10.0)
    a, b = WindField(settings, 7, 0.5), WindField(settings, 7, 0.5)
    times = np.arange(0.0, 20000.0, 0.5)
    samples = np.array([a.at(t) for t in times])
    np.testing.assert_array_equal(samples[:50], [b.at(t) for t in times[:50]])   # every vehicle: one wind
    gusts = samples - [5.0, 0.0]
    assert np.std(gusts[:, 0]) == pytest.approx(1.0, rel=0.1)
    lag = 20                                                     # 10 s = one time constant
    correlation = np.corrcoef(gusts[:-lag, 0], gusts[lag:, 0])[0, 1]
    assert correlation == pytest.approx(math.exp(-1.0), abs=0.08)
    middle = a.at(0.25)                                          # linear between grid points
    np.testing.assert_allclose(middle, 0.5 * (a.at(0.0) + a.at(0.5)))
    assert not np.array_equal(WindField(settings, 8, 0.5).at(3.0), a.at(3.0))


def orbit_odometry(wind, seconds=200.0, dt=0.5, radius=500.0, speed=20.0):
    """Odometry of a UAV flying a circle at airspeed ``speed`` in a constant ``wind``."""
    rate = speed / radius
    out = []
    for k in range(int(seconds / dt)):
        heading = rate * k * dt
        state = [0.0, 0.0, heading, speed, rate]
        out.append(odometry_of(state, k * dt, wind))
    return out


def test_the_estimated_wind_converges_as_the_uav_turns():
    wind = np.array([4.0, -2.5])
    estimator = WindEstimator(WindSettings(compensation="estimated"))
    for odom in orbit_odometry(wind):
        estimator.update(odom.stamp, odom.heading, odom.body_velocity[1])
    np.testing.assert_allclose(estimator.estimate, wind, atol=0.05)
    heading = 1.0
    forward = 20.0 + math.cos(heading) * wind[0] + math.sin(heading) * wind[1]
    assert estimator.airspeed(heading, forward) == pytest.approx(20.0, abs=0.05)


def test_calm_air_keeps_the_estimate_exactly_zero_and_known_is_the_forecast():
    estimator = WindEstimator(WindSettings())
    for odom in orbit_odometry(np.zeros(2)):
        estimator.update(odom.stamp, odom.heading, odom.body_velocity[1])
    assert not estimator.estimate.any() and estimator.airspeed(0.3, 19.5) == 19.5
    known = WindEstimator(WindSettings((5.0, 1.0), compensation="known"))
    known.update(0.0, 0.0, 10.0)
    np.testing.assert_array_equal(known.estimate, [5.0, 1.0])
    none = WindEstimator(WindSettings((5.0, 1.0), compensation="none"))
    assert not none.estimate.any()


def _wind_filter_as_matrices(settings, odometry):
    """WindEstimator.update as it was written, on the 2x2 covariance throughout (bbdbafb): the
    reference for the estimator that holds it as one variance while it is a multiple of I."""
    from uav_tracking.core.wind import INITIAL_WIND_STD, ODOMETRY_VELOCITY_STD

    estimator = WindEstimator(settings)
    walk, estimate = estimator._walk, np.zeros(2)
    covariance, last, out = INITIAL_WIND_STD ** 2 * np.eye(2), None, []
    for stamp, heading, cross in odometry:
        if last is not None and stamp > last:
            covariance = covariance + walk * (stamp - last) * np.eye(2)
        last = stamp if last is None else max(stamp, last)
        if not (cross == 0.0 and not estimate.any()):
            h = np.array([-math.sin(heading), math.cos(heading)])
            gain = covariance @ h / (float(h @ covariance @ h) + ODOMETRY_VELOCITY_STD ** 2)
            estimate = estimate + gain * (cross - float(h @ estimate))
            covariance = covariance - np.outer(gain, h @ covariance)
        out.append((estimate, covariance))
    return out


@hypothesis_settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([0.0, 0.1, 0.5, 1.0, -0.5, 3.7]), st.floats(-7.0, 7.0),
                          st.one_of(st.just(0.0), st.floats(-30.0, 30.0))), max_size=30),
       st.sampled_from([0.0, 1.5]))
def test_the_wind_filter_holding_one_variance_in_calm_air_gives_the_matrix_filters_numbers(steps, gust_std):
    """While the covariance is v I (calm air, no cross velocity yet) the estimator holds v alone:
    the estimate and covariance are the matrix filter's, bit for bit, before and after the first
    cross velocity (stamps repeated and going back included)."""
    settings = WindSettings(gust_std=gust_std, compensation="estimated")
    stamp, odometry = 0.0, []
    for dt, heading, cross in steps:
        stamp += dt
        odometry.append((stamp, heading, cross))
    estimator = WindEstimator(settings)
    for (stamp, heading, cross), (estimate, covariance) in zip(odometry, _wind_filter_as_matrices(settings, odometry)):
        estimator.update(stamp, heading, cross)
        assert estimator.estimate.tobytes() == estimate.tobytes()
        assert estimator.covariance.tobytes() == covariance.tobytes()


def test_the_radar_reports_bearings_in_the_body_frame():
    target, uav, heading = np.array([1000.0, 1000.0]), np.array([0.0, 0.0]), math.radians(30.0)
    detections, _ = radar_scan(RadarModel(), target, uav, np.random.default_rng(1), np.random.default_rng(2),
                               noise_free=True, heading=heading)
    world = measure(target, uav)
    assert detections[0, 1] == pytest.approx(math.radians(45.0 - 30.0), abs=1e-12)
    np.testing.assert_allclose(body_to_world(detections, heading)[0], world, atol=1e-12)
    wrapped = world_to_body(np.array([[100.0, 3.0]]), -1.0)     # 3 + 1 rad wraps to -2.28
    assert -math.pi < wrapped[0, 1] <= math.pi


def test_the_agent_turns_body_bearings_into_the_world_frame_with_its_heading():
    scenario = load_scenario(CONFIG / "paper_2uav.yaml")
    agent = UavAgent(scenario.uavs[0].profile, scenario.team, scenario.agent)
    odom = Odometry(0.0, (0.0, 0.0), math.radians(60.0), (20.0, 0.0), 0.0)
    state = agent.vehicle_state(odom)
    target = np.array([1500.0, 800.0])
    world = measure(target, state[:2])
    agent.observe(0.0, [(0.0, world_to_body(world[None, :], state[2]))], state)
    agent.observe(0.5, [(0.5, world_to_body(world[None, :], state[2]))], state)
    np.testing.assert_allclose(agent.local_estimate.mean[[0, 2]], target, atol=1.0)


def test_malformed_odometry_is_refused_and_counted():
    scenario = load_scenario(CONFIG / "paper_2uav.yaml")
    agent = UavAgent(scenario.uavs[0].profile, scenario.team, scenario.agent)
    assert agent.vehicle_state(Odometry(0.0, (math.nan, 0.0), 0.0, (20.0, 0.0), 0.0)) is None
    assert agent.vehicle_state("not odometry") is None
    assert agent.rejected.by_reason["malformed_odometry"] == 2


@pytest.mark.parametrize("settings,fragment", [
    (["wind.velocity=[16.0, 0.0]"], "wind.velocity"),            # the slowest airspeed is 15 m/s
    (["wind.velocity=[10.0, 0.0]", "wind.gust_std=2.0"], "gusts"),
    (["wind.compensation=guess"], "wind.compensation"),
    (["wind.gust_std=-1.0"], "wind.gust_std"),
])
def test_a_wind_no_uav_could_fly_in_is_refused(settings, fragment):
    with pytest.raises(ConfigError, match=fragment.replace("(", r"\(")):
        load_scenario(CONFIG / "paper_2uav.yaml", settings=settings)


@pytest.mark.parametrize("compensation", ["estimated", "known"])
def test_in_wind_with_compensation_both_uavs_arrive_and_hold_the_circle(compensation):
    scenario = load_scenario(CONFIG / "paper_2uav.yaml", settings=[
        "wind.velocity=[5.0, 0.0]", "wind.gust_std=1.0", f"wind.compensation={compensation}",
        "duration=400.0"]).with_overrides(seed=1)
    metrics = compute_metrics(simulate(scenario), scenario)
    for uav in metrics["uavs"]:
        assert uav["arrival_time_s"] is not None and uav["arrival_time_s"] <= 100.0
        assert uav["mean_distance_error_m"] <= (2.0 if compensation == "estimated" else 4.0)


def test_without_compensation_the_wind_carries_the_uavs_off_the_circle():
    scenario = load_scenario(CONFIG / "paper_2uav.yaml", settings=[
        "wind.velocity=[5.0, 0.0]", "wind.compensation=none", "duration=400.0"]).with_overrides(seed=1)
    metrics = compute_metrics(simulate(scenario), scenario)
    assert min(uav["mean_distance_error_m"] for uav in metrics["uavs"]) > 5.0


def test_the_paper_scenario_is_calm_and_keeps_its_numbers():
    scenario = load_scenario(CONFIG / "paper_2uav.yaml").with_overrides(seed=1, duration=120.0)
    assert scenario.agent.wind.calm
    estimated = simulate(scenario)
    none = simulate(load_scenario(CONFIG / "paper_2uav.yaml", settings=["wind.compensation=none"]).with_overrides(
        seed=1, duration=120.0))
    np.testing.assert_array_equal(estimated.states, none.states)    # calm air: the estimator changes nothing


def test_a_state_carried_forward_flies_eq_1_and_drifts_with_the_wind_used():
    from uav_tracking.core.vehicle import carried_forward

    state = np.array([0.0, 0.0, 0.5, 20.0, 0.1])
    np.testing.assert_array_equal(carried_forward(state, [21.0, 0.0], LIMITS, 0.3, np.zeros(2)),
                                  step(state, [21.0, 0.0], LIMITS, 0.3))
    drifted = carried_forward(state, [21.0, 0.0], LIMITS, 0.3, np.array([2.0, -1.0]))
    np.testing.assert_allclose(drifted[:2] - step(state, [21.0, 0.0], LIMITS, 0.3)[:2], [0.6, -0.3])
    np.testing.assert_array_equal(carried_forward(state, [21.0, 0.0], LIMITS, 0.0, np.zeros(2)), state)
    odom = odometry_of([0.0, 0.0, math.pi / 2, 20.0, 0.1], 0.0, np.array([3.0, 0.0]))
    np.testing.assert_allclose(odom.world_rates(), [3.0, 20.0, 0.1], atol=1e-12)


# -- a banked or pitched vehicle (a real fixed wing turns banked) --------------------------------
def _euler_quaternion(yaw, pitch, roll):
    """(x, y, z, w) of the ZYX rotation Rz(yaw) Ry(pitch) Rx(roll), body to ENU."""
    cy, sy, cp, sp, cr, sr = (f(0.5 * a) for a in (yaw, pitch, roll) for f in (math.cos, math.sin))
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def _rotation(yaw, pitch, roll):
    def rz(a):
        return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])

    def ry(a):
        return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])

    def rx(a):
        return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])

    return rz(yaw) @ ry(pitch) @ rx(roll)


def _heading_of(rotation):
    """The horizontal direction of the body's x-z plane (perpendicular to the body y axis's
    horizontal part), forward."""
    return math.atan2(-rotation[0, 1], rotation[1, 1])


ANGLE = st.floats(-math.pi, math.pi)
BANK = st.floats(-1.2, 1.2)              # up to about 70 degrees of bank
PITCH = st.floats(-0.6, 0.6)
SPEED = st.floats(-40.0, 40.0)
RATE = st.floats(-0.5, 0.5)


@given(ANGLE, st.tuples(SPEED, SPEED, SPEED), st.tuples(RATE, RATE, RATE))
def test_a_yaw_only_attitude_is_read_as_written_bit_for_bit(yaw, linear, angular):
    z, w = math.sin(0.5 * yaw), math.cos(0.5 * yaw)
    assert planar_motion((0.0, 0.0, z, w), linear, angular) == (quaternion_to_heading(z, w), linear[:2], angular[2])


@hypothesis_settings(max_examples=300, deadline=None)
@given(ANGLE, PITCH, BANK, st.tuples(SPEED, SPEED, SPEED), st.booleans())
def test_a_banked_attitude_gives_the_heading_of_its_plane_of_symmetry_and_the_ground_velocity(
        yaw, pitch, roll, body_velocity, negated):
    """The heading is horizontal, in the body's x-z plane and forward; (u, v) the ENU velocity's
    horizontal part along it and to its left (rotations built independently, as matrices); q and
    -q are one attitude."""
    quaternion = _euler_quaternion(yaw, pitch, roll)
    if negated:
        quaternion = tuple(-c for c in quaternion)
    heading, (along, left), _ = planar_motion(quaternion, body_velocity, (0.0, 0.0, 0.0))
    rotation = _rotation(yaw, pitch, roll)
    ahead = np.array([math.cos(heading), math.sin(heading), 0.0])
    assert abs(ahead @ rotation[:, 1]) < 1e-9 and ahead @ rotation[:, 0] > 0.0
    world = rotation @ np.array(body_velocity)
    np.testing.assert_allclose([along, left], _rotation(-heading, 0.0, 0.0)[:2, :2] @ world[:2], atol=1e-9)


@hypothesis_settings(max_examples=300, deadline=None)
@given(ANGLE, BANK, st.floats(-0.3, 0.3), st.floats(15.0, 40.0))
def test_level_flight_without_sideslip_reads_as_its_course_whatever_the_bank_and_angle_of_attack(
        course, roll, attack, speed):
    """Flying level at ``course``, banked, the nose ``attack`` above the velocity: heading =
    course, u = the speed, v = 0 (the Euler yaw, the nose's direction, is off by about
    alpha sin(phi), which a wind estimator would read as a cross wind)."""
    from scipy.spatial.transform import Rotation

    rotation = _rotation(course, 0.0, roll) @ _rotation(0.0, -attack, 0.0)   # nose up by attack

    x, y, z, w = Rotation.from_matrix(rotation).as_quat()
    body_velocity = rotation.T @ (speed * np.array([math.cos(course), math.sin(course), 0.0]))
    heading, (along, left), _ = planar_motion((x, y, z, w), tuple(body_velocity), (0.0, 0.0, 0.0))
    assert math.isclose(math.remainder(heading - course, 2 * math.pi), 0.0, abs_tol=1e-9)
    assert math.isclose(along, speed, rel_tol=1e-9) and abs(left) < 1e-9


@hypothesis_settings(max_examples=300, deadline=None)
@given(ANGLE, PITCH, BANK, st.tuples(RATE, RATE, RATE))
def test_the_yaw_rate_of_a_banked_attitude_matches_finite_differences_of_the_heading(yaw, pitch, roll, rates):
    """The heading's rate from the body rates (p, q, r) against the heading of the attitude flown
    for +-dt about them (R(t + dt) = R(t) exp([omega]x dt), body rates: right-multiplied)."""
    from scipy.linalg import expm

    p, q, r = rates
    skew = np.array([[0.0, -r, q], [r, 0.0, -p], [-q, p, 0.0]])
    rotation, dt = _rotation(yaw, pitch, roll), 1e-5
    ahead, behind = rotation @ expm(skew * dt), rotation @ expm(-skew * dt)
    finite = math.remainder(_heading_of(ahead) - _heading_of(behind), 2 * math.pi) / (2 * dt)
    _, _, yaw_rate = planar_motion(_euler_quaternion(yaw, pitch, roll), (20.0, 0.0, 0.0), rates)
    assert math.isclose(yaw_rate, finite, rel_tol=1e-6, abs_tol=1e-7)


def test_a_coordinated_turn_banked_reads_as_the_planar_turn():
    """Banked 30 degrees left (right wing up: roll -30 in FLU) in a level left turn at 0.1 rad/s on
    heading 1 rad, 20 m/s (body rates q = w sin(phi), r = w cos(phi)): the planar state is that turn."""
    phi, omega = math.radians(-30.0), 0.1
    heading, (along, left), yaw_rate = planar_motion(_euler_quaternion(1.0, 0.0, phi), (20.0, 0.0, 0.0),
                                                     (0.0, omega * math.sin(phi), omega * math.cos(phi)))
    assert math.isclose(heading, 1.0) and math.isclose(along, 20.0) and abs(left) < 1e-12
    assert math.isclose(yaw_rate, omega)


def test_a_quaternion_off_unit_by_float32_rounding_reads_as_the_unit_one():
    unit = _euler_quaternion(0.7, 0.2, -0.5)
    scaled = tuple(c * (1.0 + 5e-7) for c in unit)
    for got, expected in zip(planar_motion(scaled, (20.0, 1.0, -0.5), (0.01, 0.02, 0.1)),
                             planar_motion(unit, (20.0, 1.0, -0.5), (0.01, 0.02, 0.1))):
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)


def test_an_attitude_banked_90_degrees_has_no_heading():
    with pytest.raises(ValueError, match="banked 90 degrees"):
        planar_motion(_euler_quaternion(0.3, 0.0, math.pi / 2), (20.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    heading, _, _ = planar_motion(_euler_quaternion(0.3, math.pi / 2, 0.0), (20.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert math.isclose(heading, 0.3)                    # pitched vertical: the plane of symmetry still says
