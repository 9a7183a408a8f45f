"""EKF (Kalman equations, wrapped bearing, Joseph form) and information fusion, eqs. (5)-(6)."""
import math

import numpy as np
import pytest

from uav_tracking.core.estimation import TargetEkf, TargetEstimate, fuse, is_valid_estimate, kalman_update
from uav_tracking.core.motion_models import ConstantVelocity, Singer
from uav_tracking.core.radar import RadarNoise, measure, noisy_measurement


def test_kalman_update_equals_the_textbook_and_information_forms():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(4, 4))
    p = a @ a.T + 4 * np.eye(4)
    h = rng.normal(size=(2, 4))
    r = np.diag([2.0, 0.5])
    x = rng.normal(size=4)
    nu = rng.normal(size=2)
    mean, cov = kalman_update(x, p, nu, h, r)
    s = h @ p @ h.T + r
    k = p @ h.T @ np.linalg.inv(s)
    np.testing.assert_allclose(mean, x + k @ nu, rtol=1e-12)
    np.testing.assert_allclose(cov, (np.eye(4) - k @ h) @ p, rtol=1e-10, atol=1e-12)
    information = np.linalg.inv(p) + h.T @ np.linalg.inv(r) @ h
    np.testing.assert_allclose(cov, np.linalg.inv(information), rtol=1e-9, atol=1e-12)


def test_linear_prediction_is_the_kalman_prediction():
    model = ConstantVelocity(0.3)
    ekf = TargetEkf(model, RadarNoise())
    ekf.initialise(0.0, np.array([1000.0, 0.2]), [0.0, 0.0])
    before = ekf.estimate.copy()
    ekf.predict(1.5)
    f, q = model.transition(1.5), model.process_noise(1.5)
    np.testing.assert_allclose(ekf.estimate.mean, f @ before.mean)
    np.testing.assert_allclose(ekf.estimate.covariance, f @ before.covariance @ f.T + q, rtol=1e-12)


def test_initialisation_from_the_first_measurement():
    ekf = TargetEkf(ConstantVelocity(), RadarNoise(60.0, math.radians(1.0)), initial_velocity_std=7.0)
    estimate = ekf.step(0.0, np.array([1000.0, math.pi / 2]), np.array([10.0, 20.0]))
    np.testing.assert_allclose(estimate.mean, [10.0, 0.0, 1020.0, 0.0], atol=1e-9)
    # Position variance: range along y, bearing across (x).
    assert estimate.covariance[2, 2] == pytest.approx(3600.0)
    assert estimate.covariance[0, 0] == pytest.approx((1000.0 * math.radians(1.0)) ** 2)
    assert estimate.covariance[1, 1] == pytest.approx(49.0)


def test_bearing_innovation_is_wrapped():
    # Target due west: bearings near +-pi. A measurement at -pi + 0.001 must pull the estimate
    # by 0.002 rad, not by 2 pi.
    ekf = TargetEkf(ConstantVelocity(), RadarNoise(10.0, 0.01))
    ekf.initialise(0.0, np.array([1000.0, math.pi - 0.001]), [0.0, 0.0])
    ekf.update(np.array([1000.0, -math.pi + 0.001]), [0.0, 0.0])
    bearing = measure(ekf.estimate.mean[[0, 2]], [0.0, 0.0])[1]
    assert abs(math.remainder(bearing - math.pi, 2 * math.pi)) < 0.002


@pytest.mark.parametrize("model", [ConstantVelocity(0.01), Singer(20.0, 0.5)])
def test_ekf_tracks_a_moving_target(model):
    rng = np.random.default_rng(1)
    noise = RadarNoise(20.0, math.radians(1.0))
    ekf = TargetEkf(model, noise)
    errors, velocities = [], []
    for k in range(400):
        t = 0.5 * k
        target = np.array([2000.0 + 4.0 * t, 400.0 + 3.0 * t])
        uav = np.array([500.0 * math.cos(0.04 * t), 500.0 * math.sin(0.04 * t)]) + target
        estimate = ekf.step(t, noisy_measurement(target, uav, noise, rng), uav)
        errors.append(np.linalg.norm(estimate.position(model) - target))
        velocities.append(estimate.mean[list(model.velocity_index)])
    assert np.mean(errors[200:]) < 10.0
    np.testing.assert_allclose(np.mean(velocities[200:], axis=0), [4.0, 3.0], atol=0.5)


def test_fusion_of_two_identical_estimates_halves_the_covariance():
    cov = np.array([[4.0, 1.0, 0, 0], [1.0, 3.0, 0, 0], [0, 0, 2.0, 0.5], [0, 0, 0.5, 1.0]])
    estimate = TargetEstimate(1.0, np.array([1.0, 2.0, 3.0, 4.0]), cov)
    fused = fuse([estimate, estimate.copy()])
    np.testing.assert_allclose(fused.covariance, cov / 2, rtol=1e-12)
    np.testing.assert_allclose(fused.mean, estimate.mean, rtol=1e-12)


def test_fusion_weights_by_information():
    a = TargetEstimate(0.0, np.array([0.0, 0.0]), np.diag([1.0, 4.0]))
    b = TargetEstimate(0.0, np.array([3.0, 3.0]), np.diag([2.0, 4.0]))
    fused = fuse([a, b])
    np.testing.assert_allclose(fused.mean, [1.0, 1.5])
    np.testing.assert_allclose(fused.covariance, np.diag([2.0 / 3.0, 2.0]))


def test_estimate_validation():
    good = TargetEstimate(0.0, np.zeros(4), np.eye(4))
    assert is_valid_estimate(good, 4)
    assert not is_valid_estimate(TargetEstimate(0.0, np.zeros(3), np.eye(3)), 4)
    assert not is_valid_estimate(TargetEstimate(0.0, np.array([0, np.nan, 0, 0]), np.eye(4)), 4)
    assert not is_valid_estimate(TargetEstimate(0.0, np.zeros(4), -np.eye(4)), 4)
    asym = np.eye(4)
    asym[0, 1] = 0.5
    assert not is_valid_estimate(TargetEstimate(0.0, np.zeros(4), asym), 4)


def test_estimate_validation_of_huge_entries_warns_nothing(recwarn):
    """Near 1e308 the symmetry test overflows; that must read as "not symmetric", silently (a node
    receiving such a message drops and counts it)."""
    huge = np.array([[1e308, 1e308], [-1e308, 1e308]])
    assert not is_valid_estimate(TargetEstimate(0.0, np.zeros(2), huge), 2)
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


def _candidates(rng, n):
    """Estimates of every kind the check meets: valid, wrong shape, non-finite (mean, covariance,
    stamp), asymmetric, indefinite, near-overflow, integer stamps, lists instead of arrays."""
    out = []
    for k in range(n):
        a = rng.normal(size=(4, 4)) * 10.0 ** rng.integers(-3, 4)
        cov, mean, stamp = a @ a.T + 1e-6 * np.eye(4), rng.normal(size=4), float(k)
        kind = rng.integers(0, 10)
        if kind == 1:
            cov = cov.copy(); cov[0, 1] += abs(cov[0, 1]) * 1e-3 + 1e-3      # asymmetric
        elif kind == 2:
            cov = -cov                                                          # negative definite
        elif kind == 3:
            mean = mean.copy(); mean[rng.integers(0, 4)] = rng.choice([np.nan, np.inf])
        elif kind == 4:
            cov = cov.copy(); cov[2, 2] = np.nan
        elif kind == 5:
            stamp = math.inf
        elif kind == 6:
            cov = np.eye(3)                                                     # wrong shape
        elif kind == 7:
            cov = np.full((4, 4), 1e308)                                        # overflows the test
        elif kind == 8:
            cov, mean, stamp = cov.tolist(), mean.tolist(), k                  # lists, an int stamp
        elif kind == 9:
            v = rng.normal(size=4)
            cov = np.outer(v, v)                                                # singular: not PD
        out.append(TargetEstimate(stamp, mean, cov))
    return out


@pytest.mark.parametrize("seed", range(20))
def test_the_batched_estimate_check_answers_as_the_check_of_each(seed):
    from uav_tracking.core.estimation import valid_estimates

    rng = np.random.default_rng(seed)
    for n in (0, 1, 2, 3, 7, 19):
        estimates = _candidates(rng, n)
        with np.errstate(all="ignore"):
            expected = [is_valid_estimate(e, 4) for e in estimates]
        assert valid_estimates(estimates, 4) == expected


def test_fusion_with_its_batched_inverse_gives_the_same_bits_as_one_inverse_each():
    rng = np.random.default_rng(3)
    estimates = []
    for _ in range(6):
        a = rng.normal(size=(4, 4))
        estimates.append(TargetEstimate(1.0, rng.normal(size=4), a @ a.T + np.eye(4)))
    information, vector = np.zeros((4, 4)), np.zeros(4)
    for e in estimates:                  # eqs. (5)-(6) one matrix at a time, as fuse() had it
        inverse = np.linalg.inv(e.covariance)
        information += inverse
        vector += inverse @ e.mean
    cov = np.linalg.inv(information)
    cov = 0.5 * (cov + cov.T)
    fused = fuse(estimates)
    assert np.array_equal(fused.covariance, cov) and np.array_equal(fused.mean, cov @ vector)


@pytest.mark.parametrize("seed", range(10))
def test_the_variance_floor_answers_alike_compiled_and_in_numpy(monkeypatch, seed):
    """is_valid_estimate with a floor: the compiled test and numpy's refuse the same estimates,
    among them covariances scaled below the floor on one diagonal entry or all."""
    from uav_tracking.core import estimation
    from uav_tracking.core.estimation import variance_floor
    from uav_tracking.core.motion_models import ConstantVelocity

    assert estimation._compiled is not None, "the compiled estimator is not built"
    rng = np.random.default_rng(seed)
    floor = variance_floor(ConstantVelocity(), 10.0, 0.5)
    estimates = _candidates(rng, 12)
    for k in range(8):
        a = rng.normal(size=(4, 4))
        cov = a @ a.T + np.eye(4)
        if k % 2:
            cov = cov * 10.0 ** rng.uniform(-330, -12)           # all below (or zero)
        else:
            cov[k % 4, k % 4] = floor.values[k % 4] * rng.choice([0.5, 1.0, 2.0])   # at, below or above one
        estimates.append(TargetEstimate(float(k), rng.normal(size=4), cov))
    with np.errstate(all="ignore"):
        compiled = [estimation.is_valid_estimate(e, 4, floor) for e in estimates]
        monkeypatch.setattr(estimation, "_compiled", None)
        expected = [estimation.is_valid_estimate(e, 4, floor) for e in estimates]
        without = [estimation.is_valid_estimate(e, 4) for e in estimates]
    assert compiled == expected
    assert any(w and not c for w, c in zip(without, compiled))      # the floor refused some valid ones
