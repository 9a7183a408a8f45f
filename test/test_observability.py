"""FIM (eq. 7), measurement Jacobian (eq. 25 with its erratum) and the performance function
(eqs. 8-9) with its gradients (eqs. 24, 27), all against direct formulas and finite differences."""
import math

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from uav_tracking.core.observability import (crlb_trace, fim, geometry_residual,
                                             performance_and_gradient, team_fim)
from uav_tracking.core.radar import RadarNoise, measure, measurement_jacobian

NOISE = RadarNoise(60.0, math.radians(1.0))


def direct_fim(target, uav, noise):
    h = measurement_jacobian(target, uav)
    return h.T @ np.linalg.inv(noise.covariance) @ h


@pytest.mark.parametrize("uav", [[0.0, 0.0], [1900.0, 350.0], [2600.0, 1100.0], [2000.0, -300.0]])
def test_measurement_jacobian_matches_finite_differences(uav):
    target = np.array([2000.0, 400.0])
    h = 1e-4
    numeric = np.column_stack([
        (measure(target + d, uav) - measure(target - d, uav)) / (2 * h)
        for d in (np.array([h, 0.0]), np.array([0.0, h]))])
    np.testing.assert_allclose(measurement_jacobian(target, uav), numeric, rtol=1e-7, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.floats(-5e3, 5e3), st.floats(-5e3, 5e3), st.floats(1.0, 100.0), st.floats(0.001, 0.1))
def test_closed_form_fim_equals_ht_rinv_h(x, y, sigma_range, sigma_bearing):
    target = np.array([123.0, -45.0])
    uav = np.array([x, y])
    if np.hypot(*(target - uav)) < 1.0:
        return
    noise = RadarNoise(sigma_range, sigma_bearing)
    closed = fim(target, uav, noise.range_information, noise.bearing_information)
    direct = direct_fim(target, uav, noise)
    np.testing.assert_allclose(closed, direct, rtol=1e-9, atol=1e-12 * np.abs(direct).max())
    rho = np.hypot(*(target - uav))
    assert np.linalg.det(direct) == pytest.approx(
        noise.range_information * noise.bearing_information / rho ** 2, rel=1e-6)


def test_team_fim_and_crlb():
    target = np.array([0.0, 0.0])
    uavs = np.array([[500.0, 0.0], [0.0, 500.0], [-300.0, -400.0]])
    noises = [RadarNoise(60.0, 0.02), RadarNoise(10.0, 0.01), RadarNoise(30.0, 0.05)]
    direct = sum(direct_fim(target, u, n) for u, n in zip(uavs, noises))
    a = [n.range_information for n in noises]
    b = [n.bearing_information for n in noises]
    np.testing.assert_allclose(team_fim(target, uavs, a, b), direct, rtol=1e-10)
    assert crlb_trace(target, uavs, a, b) == pytest.approx(np.trace(np.linalg.inv(direct)), rel=1e-10)


def test_geometry_residual_is_zero_for_uniform_bearing_spacing():
    for n in (2, 3, 4, 5):
        angles = np.arange(n) * math.pi / n + 0.3
        uavs = 500.0 * np.column_stack([np.cos(angles), np.sin(angles)])
        assert geometry_residual([0.0, 0.0], uavs) == pytest.approx(0.0, abs=1e-12)
    assert geometry_residual([0.0, 0.0], [[500.0, 0.0], [400.0, 0.0]]) == pytest.approx(1.0)


def stage_costs(targets, own, others, rd):
    """Eqs. (8)-(9) computed from the FIM matrices directly."""
    out = []
    for target, position in zip(targets, own):
        own_fim = direct_fim(target, position, NOISE)
        if np.hypot(*(target - position)) >= rd:
            total = own_fim + sum(direct_fim(target, p, n) for p, n in others)
            out.append(-np.linalg.det(total))
        else:
            out.append(np.linalg.det(own_fim))
    return np.array(out)


def others_terms(targets, others):
    from uav_tracking.core.planner import PlanningProblem

    return PlanningProblem.build(targets, [np.tile(p, (len(targets), 1)) for p, _ in others],
                                 [n for _, n in others])


@pytest.mark.parametrize("own", [
    [[0.0, 0.0], [1500.0, 200.0]],            # outside the standoff circle
    [[1800.0, 350.0], [2100.0, 500.0]],       # inside
    [[2490.0, 400.0], [2000.0, 950.0]],       # near the circle, outside
])
def test_performance_function_and_gradient(own):
    rd = 500.0
    targets = np.array([[2000.0, 400.0], [2002.0, 401.5]])
    own = np.array(own)
    others = [(np.array([2000.0, -300.0]), RadarNoise(30.0, 0.03)),
              (np.array([1200.0, 900.0]), NOISE)]
    problem = others_terms(targets, others)
    costs, grads = performance_and_gradient(targets, own, NOISE.range_information,
                                            NOISE.bearing_information, problem.others_c,
                                            problem.others_x, problem.others_y, rd)
    np.testing.assert_allclose(costs, stage_costs(targets, own, others, rd), rtol=1e-9)
    h = 1e-3
    for axis in range(2):
        delta = np.zeros_like(own)
        delta[:, axis] = h
        plus = stage_costs(targets, own + delta, others, rd)
        minus = stage_costs(targets, own - delta, others, rd)
        np.testing.assert_allclose(grads[:, axis], (plus - minus) / (2 * h), rtol=1e-5,
                                   atol=1e-9 * np.abs(costs).max())
