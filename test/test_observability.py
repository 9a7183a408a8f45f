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


def test_geometry_cost_gradient_matches_finite_differences():
    from uav_tracking.core.observability import geometry_cost_and_gradient, standoff_terms

    targets = np.array([[2000.0, 400.0], [2003.0, 402.0], [2006.0, 404.0]])
    own = np.array([[2500.0, 380.0], [2480.0, 560.0], [1700.0, 10.0]])
    weight = float(standoff_terms(NOISE.range_information, NOISE.bearing_information, 500.0))
    others = np.array([0.3 + 0.1j, -0.2 + 0.4j, 0.05 - 0.3j]) * abs(weight)
    costs, grads = geometry_cost_and_gradient(targets, own, weight, others)
    h = 1e-3
    for axis in range(2):
        delta = np.zeros_like(own)
        delta[:, axis] = h
        plus, _ = geometry_cost_and_gradient(targets, own + delta, weight, others, False)
        minus, _ = geometry_cost_and_gradient(targets, own - delta, weight, others, False)
        np.testing.assert_allclose(grads[:, axis], (plus - minus) / (2 * h), rtol=1e-5,
                                   atol=1e-9 * np.abs(costs).max())


@pytest.mark.parametrize("sigmas", [[(60.0, 1.0)] * 3, [(60.0, 1.0)] * 5,
                                    [(60.0, 0.7), (60.0, 1.0), (30.0, 1.5), (60.0, 2.0)],
                                    [(10.0, 0.5), (60.0, 1.0), (60.0, 2.0)]])
def test_the_optimal_geometry_satisfies_the_weighted_closure(sigmas):
    """At equal ranges, det of the team FIM is largest where |sum_i s_i e^{2i beta_i}| is smallest:
    0 (a closed polygon of sides |s_i|) when no |s_i| exceeds the sum of the others, else
    2 max|s_i| - sum|s_i| (the dominant radar alone, the others opposite it)."""
    from scipy.optimize import minimize

    from uav_tracking.core.observability import standoff_terms

    rd = 500.0
    noises = [RadarNoise(r, math.radians(b)) for r, b in sigmas]
    a = [n.range_information for n in noises]
    b = [n.bearing_information for n in noises]

    def minus_det(bearings):
        uavs = rd * np.column_stack([np.cos(np.r_[0.0, bearings]), np.sin(np.r_[0.0, bearings])])
        return -np.linalg.det(team_fim([0.0, 0.0], uavs, a, b))

    best = min((minimize(minus_det, start, method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-30,
                                                                          "maxiter": 20000})
                for start in np.random.default_rng(0).uniform(0, math.pi, (8, len(sigmas) - 1))),
               key=lambda r: r.fun)
    weights = np.abs(standoff_terms(a, b, rd))
    closure = abs(np.sum(weights * np.exp(2j * np.r_[0.0, best.x])))
    bound = max(0.0, 2 * weights.max() - weights.sum())
    assert closure == pytest.approx(bound, abs=1e-4 * weights.sum())
