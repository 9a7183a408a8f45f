"""The tracker of an imperfect radar (core/tracking.py): gate, PDA weights, covariance
intersection, M-of-N initiation, loss, and out-of-sequence re-filtering."""
from __future__ import annotations

import math

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest
from scipy.stats import chi2

from uav_tracking.core.estimation import TargetEkf
from uav_tracking.core.motion_models import ConstantVelocity
from uav_tracking.core.radar import RadarNoise, measure, noisy_measurement
from uav_tracking.core.tracking import (Scan, Tracker, TrackerSettings, covariance_intersection,
                                        gate_threshold, mahalanobis_squared, pda_update, pda_weights)

MODEL = ConstantVelocity(noise_density=0.0)
NOISE = RadarNoise(60.0, math.radians(1.0))
UAV = np.array([0.0, 0.0])


def factory():
    return TargetEkf(MODEL, NOISE)


def target_at(t):
    return np.array([2000.0 + 4.0 * t, 400.0 + 3.0 * t])


def scans(n, seed=1, dt=0.5, outlier_at=None, outlier=None):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        z = noisy_measurement(target_at(k * dt), UAV, NOISE, rng)
        if k == outlier_at:
            z = z + outlier
        out.append(Scan(k * dt, z[None, :], UAV))
    return out


@pytest.mark.parametrize("probability", [0.9, 0.99, 0.999, 0.9999])
def test_gate_threshold_is_the_chi_square_quantile(probability):
    assert gate_threshold(probability) == pytest.approx(chi2.ppf(probability, 2), rel=1e-12)
    assert gate_threshold(probability, dof=3) == pytest.approx(chi2.ppf(probability, 3), rel=1e-12)
    assert gate_threshold(1.0) == math.inf


def test_gate_keeps_inside_and_rejects_outside():
    """A detection just inside chi2(P_G) is used, one just outside is counted as gated."""
    tracker = Tracker(factory, TrackerSettings(confirm_hits=1))
    tracker.process(Scan(0.0, np.array([[2000.0, 0.2]]), UAV))
    track = tracker.track
    track.predict(0.5)
    estimate = track.estimate
    predicted = measure(estimate.mean[[0, 2]], UAV)
    jac = np.zeros((2, 4))
    from uav_tracking.core.radar import measurement_jacobian

    jac[:, [0, 2]] = measurement_jacobian(estimate.mean[[0, 2]], UAV)
    s = jac @ estimate.covariance @ jac.T + NOISE.covariance
    gamma = gate_threshold(0.999)
    direction = np.array([1.0, 0.0])
    scale = math.sqrt(gamma / mahalanobis_squared(direction[None, :], s)[0])
    inside = Tracker(factory, TrackerSettings(confirm_hits=1))
    inside.process(Scan(0.0, np.array([[2000.0, 0.2]]), UAV))
    inside.process(Scan(0.5, (predicted + 0.999 * scale * direction)[None, :], UAV))
    assert inside.counts.gated == 0 and inside.counts.updates == 1
    outside = Tracker(factory, TrackerSettings(confirm_hits=1))
    outside.process(Scan(0.0, np.array([[2000.0, 0.2]]), UAV))
    outside.process(Scan(0.5, (predicted + 1.001 * scale * direction)[None, :], UAV))
    assert outside.counts.gated == 1 and outside.counts.updates == 0 and outside.counts.misses == 1


def test_bearing_innovation_is_wrapped_in_the_gate():
    """A detection at bearing +pi - e against a track at -pi + e is close, not 2 pi away."""
    tracker = Tracker(factory, TrackerSettings(confirm_hits=1))
    tracker.process(Scan(0.0, np.array([[1000.0, -math.pi + 0.001]]), UAV))
    tracker.process(Scan(0.5, np.array([[1000.0, math.pi - 0.001]]), UAV))
    assert tracker.counts.gated == 0 and tracker.counts.updates == 1


def test_pda_weights_hand_computed():
    """S = diag(4, 1), innovations (2, 0) and (0, 2): d^2 = 1 and 4. With P_D 0.9, P_G 0.999 and
    lambda 0.01: L_1 = 0.9 e^-0.5 / (2 pi 2) = 0.0434390, L_2 = 0.9 e^-2 / (4 pi) = 0.0096928,
    beta_0 ~ lambda (1 - 0.8991) = 0.001009; normalised by their sum 0.0541408."""
    s = np.diag([4.0, 1.0])
    innovations = np.array([[2.0, 0.0], [0.0, 2.0]])
    distances = mahalanobis_squared(innovations, s)
    np.testing.assert_allclose(distances, [1.0, 4.0])
    beta_0, betas = pda_weights(distances, s, 0.9, 0.999, 0.01)
    assert beta_0 == pytest.approx(0.018636442, rel=1e-7)
    np.testing.assert_allclose(betas, [0.802337796, 0.179025761], rtol=1e-7)
    assert beta_0 + betas.sum() == pytest.approx(1.0)


def test_pda_update_reduces_to_the_kalman_update_with_one_sure_detection():
    from uav_tracking.core.estimation import kalman_update

    rng = np.random.default_rng(3)
    a = rng.standard_normal((4, 4))
    cov = a @ a.T + 4 * np.eye(4)
    h = rng.standard_normal((2, 4))
    r = np.diag([2.0, 0.5])
    nu = np.array([[0.3, -0.2]])
    expected = kalman_update(np.zeros(4), cov, nu[0], h, r)
    got = pda_update(np.zeros(4), cov, nu, h, r, 0.0, np.array([1.0]))
    np.testing.assert_allclose(got[0], expected[0], atol=1e-12)
    np.testing.assert_allclose(got[1], expected[1], atol=1e-12)
    # With beta_0 = 1 nothing changes.
    same = pda_update(np.zeros(4), cov, nu, h, r, 1.0, np.array([0.0]))
    np.testing.assert_allclose(same[1], cov, atol=1e-12)


def test_covariance_intersection_one_dimension_keeps_the_better_estimate():
    """In one dimension det = trace = P and 1/P = w/a + (1-w)/b is linear in w: the optimum is the
    estimate with the smaller variance, exactly."""
    mean, cov, weights = covariance_intersection([np.array([1.0]), np.array([3.0])],
                                                 [np.array([[4.0]]), np.array([[9.0]])])
    np.testing.assert_allclose(weights, [1.0, 0.0])
    assert cov[0, 0] == pytest.approx(4.0) and mean[0] == pytest.approx(1.0)


def test_covariance_intersection_diagonal_closed_form():
    """P_1 = diag(a1, a2), P_2 = diag(b1, b2): det P^-1 = (al1 + g1 w)(al2 + g2 w), al_i = 1/b_i,
    g_i = 1/a_i - 1/b_i, maximal at w* = -(g1 al2 + g2 al1) / (2 g1 g2)."""
    a, b = (1.0, 10.0), (8.0, 2.0)
    al = [1 / b[0], 1 / b[1]]
    g = [1 / a[0] - 1 / b[0], 1 / a[1] - 1 / b[1]]
    w_star = -(g[0] * al[1] + g[1] * al[0]) / (2 * g[0] * g[1])
    mean, cov, weights = covariance_intersection([np.zeros(2), np.ones(2)], [np.diag(a), np.diag(b)])
    assert weights[0] == pytest.approx(w_star, abs=1e-6)
    np.testing.assert_allclose(np.linalg.inv(cov), np.diag([w_star / a[0] + (1 - w_star) / b[0],
                                                           w_star / a[1] + (1 - w_star) / b[1]]),
                               rtol=1e-6)
    # Consistent for any correlation: P_CI - P_true >= 0 for two fully correlated copies.
    _, same, _ = covariance_intersection([np.zeros(2), np.zeros(2)], [np.diag(a), np.diag(a)])
    assert np.all(np.linalg.eigvalsh(same - np.diag(a)) >= -1e-9)


def test_covariance_intersection_three_estimates_minimises_the_determinant():
    rng = np.random.default_rng(5)
    covs = []
    for _ in range(3):
        m = rng.standard_normal((2, 2))
        covs.append(m @ m.T + 0.5 * np.eye(2))
    _, cov, weights = covariance_intersection([np.zeros(2)] * 3, covs)
    best = np.linalg.det(cov)
    assert weights.sum() == pytest.approx(1.0) and np.all(weights >= 0)
    for trial in rng.dirichlet(np.ones(3), 300):
        info = sum(w * np.linalg.inv(c) for w, c in zip(trial, covs))
        assert best <= 1.0 / np.linalg.det(info) * (1 + 1e-6)


def test_nearest_on_a_perfect_radar_equals_the_plain_ekf_from_confirmation():
    """2-of-3 initiation: the track is confirmed on the second scan and from then on equals the
    plain EKF started on the first scan, bit for bit."""
    data = scans(40)
    tracker = Tracker(factory)
    plain = factory()
    for k, scan in enumerate(data):
        tracker.process(scan)
        reference = plain.step(scan.stamp, scan.detections[0], UAV)
        if k == 0:
            assert tracker.estimate is None
        else:
            np.testing.assert_array_equal(tracker.estimate.mean, reference.mean)
            np.testing.assert_array_equal(tracker.estimate.covariance, reference.covariance)
    assert tracker.counts.confirmations == 1 and tracker.counts.gated == 0


@pytest.mark.parametrize("outlier", [np.array([1e7, 0.0]), np.array([1e12, 0.0]),
                                     np.array([0.0, math.pi / 2])])
def test_an_absurd_reading_is_gated_and_moves_nothing(outlier):
    clean = Tracker(factory)
    hit = Tracker(factory)
    for scan, bad in zip(scans(60), scans(60, outlier_at=40, outlier=outlier)):
        clean.process(scan)
        hit.process(bad)
        if scan.stamp == 20.0:
            sigma = np.sqrt(np.diag(clean.estimate.covariance))
            np.testing.assert_array_less(np.abs(hit.estimate.mean - clean.estimate.mean), sigma)
    assert hit.counts.gated == 1 and hit.counts.track_losses == 0


@pytest.mark.parametrize("outlier", [np.array([1e7, 0.0]), np.array([0.0, math.pi / 2])])
def test_an_absurd_first_reading_does_not_start_the_track(outlier):
    tracker = Tracker(factory)
    for scan in scans(10, outlier_at=0, outlier=outlier):
        tracker.process(scan)
    position = tracker.estimate.mean[[0, 2]]
    assert np.linalg.norm(position - target_at(4.5)) < 200.0
    assert tracker.counts.confirmations == 1


def test_m_of_n_initiation():
    """Two hits within three scans confirm; one hit then two empty scans deletes the candidate."""
    settings = TrackerSettings(confirm_hits=2, confirm_window=3)
    empty = np.empty((0, 2))
    z = scans(6)
    tracker = Tracker(factory, settings)
    tracker.process(z[0])
    tracker.process(Scan(0.5, empty, UAV))
    assert tracker.track is None and len(tracker.tentative) == 1
    tracker.process(z[2])                  # second hit in the third scan: confirmed
    assert tracker.track is not None
    lone = Tracker(factory, settings)
    lone.process(z[0])
    lone.process(Scan(0.5, empty, UAV))
    lone.process(Scan(1.0, empty, UAV))
    assert lone.track is None and lone.tentative == []


def test_loss_after_consecutive_misses_and_reacquisition():
    settings = TrackerSettings(max_misses=4)
    tracker = Tracker(factory, settings)
    z = scans(30)
    for k, scan in enumerate(z):
        tracker.process(Scan(scan.stamp, np.empty((0, 2)), UAV) if 10 <= k < 14 else scan)
        if k == 13:
            assert tracker.track is None and tracker.counts.track_losses == 1
    assert tracker.track is not None
    assert tracker.counts.reacquisition_times == [pytest.approx(z[15].stamp - z[13].stamp)]


def test_out_of_sequence_scans_equal_filtering_in_order():
    """Scans delivered late (each one swapped with its successor) are re-filtered from the buffer:
    the result equals filtering them in stamp order."""
    ordered = scans(30)
    late = list(ordered)
    for k in range(5, 25, 4):
        late[k], late[k + 1] = late[k + 1], late[k]
    in_order, shuffled = Tracker(factory), Tracker(factory)
    for scan in ordered:
        in_order.process(scan)
    for scan in late:
        shuffled.process(scan)
    np.testing.assert_allclose(shuffled.estimate.mean, in_order.estimate.mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(shuffled.estimate.covariance, in_order.estimate.covariance, atol=1e-9)
    assert shuffled.counts.late_refiltered == 5 and shuffled.counts.late_dropped == 0


def test_the_late_scan_buffer_holds_the_estimates_read_only_and_refilters_bit_for_bit():
    """The buffer holds each scan's estimates without copying them, read-only (no one can change
    what a restore goes back to); the re-filtered track is the in-order one to the bit."""
    ordered = scans(20)
    late = list(ordered)
    late[8], late[9] = late[9], late[8]
    in_order, shuffled = Tracker(factory), Tracker(factory)
    for scan in ordered:
        in_order.process(scan)
    for scan in late[:9]:
        shuffled.process(scan)
    held = [snapshot[0] for _, snapshot in shuffled._buffer if snapshot[0] is not None]
    assert held and all(not e.mean.flags.writeable and not e.covariance.flags.writeable for e in held)
    with pytest.raises(ValueError):
        held[-1].mean[0] = 0.0
    for scan in late[9:]:
        shuffled.process(scan)
    assert shuffled.counts.late_refiltered == 1
    assert shuffled.estimate.mean.tobytes() == in_order.estimate.mean.tobytes()
    assert shuffled.estimate.covariance.tobytes() == in_order.estimate.covariance.tobytes()


def test_too_late_scans_are_dropped_and_counted():
    tracker = Tracker(factory, TrackerSettings(oos_window=1.0))
    z = scans(12)
    for scan in z[:10]:
        tracker.process(scan)
    before = tracker.estimate.mean.copy()
    tracker.process(Scan(1.0, z[2].detections, UAV))      # 3.5 s late
    assert tracker.counts.late_dropped == 1
    np.testing.assert_array_equal(tracker.estimate.mean, before)


def test_pda_with_clutter_stays_on_the_target():
    rng = np.random.default_rng(11)
    settings = TrackerSettings(association="pda", detection_probability=0.9,
                               clutter_density=2.0 / (3000.0 * 2 * math.pi))
    tracker = Tracker(factory, settings)
    for k in range(200):
        t = k * 0.5
        truth = target_at(t)
        detections = []
        if rng.random() < 0.9:
            detections.append(noisy_measurement(truth, UAV, NOISE, rng))
        for _ in range(rng.poisson(2.0)):
            detections.append([measure(truth, UAV)[0] + rng.uniform(-1500, 1500), rng.uniform(-math.pi, math.pi)])
        tracker.process(Scan(t, np.array(detections).reshape(-1, 2), UAV))
    assert tracker.track is not None
    assert np.linalg.norm(tracker.estimate.mean[[0, 2]] - target_at(99.5)) < 100.0


def test_consistent_estimates_drop_the_one_that_disagrees():
    from uav_tracking.core.estimation import TargetEstimate
    from uav_tracking.core.tracking import consistent_estimates

    def estimate(x, tentative=False, sigma=20.0):
        return TargetEstimate(1.0, np.array([x, 0.0, 0.0, 0.0]), np.diag([sigma ** 2, 1.0, sigma ** 2, 1.0]),
                              tentative)

    index = (0, 2)
    good, near, far = estimate(0.0), estimate(15.0), estimate(5000.0)
    assert consistent_estimates([good, near], 0.999, index) == [good, near]
    assert consistent_estimates([far, good, near], 0.999, index) == [good, near]     # the majority
    # Two that disagree: the more certain one is the anchor.
    assert consistent_estimates([estimate(5000.0, sigma=80.0), good], 0.999, index) == [good]
    # A tentative estimate is fused only when another agrees with it.
    assert consistent_estimates([estimate(0.0, tentative=True)], 0.999, index) == []
    lone = estimate(10.0, tentative=True)
    assert consistent_estimates([lone, good], 0.999, index) == [lone, good]
    assert consistent_estimates([estimate(4000.0, tentative=True), good], 0.999, index) == [good]


def _consistent_by_pairs(estimates, gamma, index):
    """The agreement rule one pair at a time (the form consistent_estimates had before it was
    batched): the reference for the batched one."""
    n = len(estimates)
    if n < 2 and not any(e.tentative for e in estimates):
        return list(estimates)
    agree = np.eye(n, dtype=bool)
    for a in range(n):
        for b in range(a + 1, n):
            if estimates[a].stamp == estimates[b].stamp:
                d = estimates[a].mean[index] - estimates[b].mean[index]
                joint = estimates[a].covariance[np.ix_(index, index)] + estimates[b].covariance[np.ix_(index, index)]
                agree[a, b] = agree[b, a] = float(d @ np.linalg.solve(joint, d)) <= gamma
    usable = [k for k in range(n) if not estimates[k].tentative or agree[k].sum() > 1]
    confirmed = [k for k in usable if not estimates[k].tentative]
    if all(agree[a, b] for a in usable for b in usable):
        return [estimates[k] for k in usable]
    certainty = lambda k: float(np.linalg.det(estimates[k].covariance[np.ix_(index, index)]))  # noqa: E731
    anchor = min(confirmed or usable, key=lambda k: (-int(agree[k, usable].sum()), certainty(k), k))
    return [estimates[k] for k in usable if agree[anchor, k]]


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 12), st.integers(0, 2 ** 32 - 1))
def test_the_batched_agreement_test_keeps_what_the_pairwise_one_keeps(n, seed):
    from uav_tracking.core.estimation import TargetEstimate
    from uav_tracking.core.fusion import consistent_estimates, gate_threshold

    rng = np.random.default_rng(seed)
    estimates = []
    for _ in range(n):
        root = rng.standard_normal((4, 4)) * rng.uniform(1.0, 60.0)
        centre = rng.choice([0.0, 0.0, 0.0, 400.0])                 # a quarter are outliers
        estimates.append(TargetEstimate(float(rng.choice([1.0, 1.0, 1.5])),
                                        rng.normal(centre, 30.0, 4), root @ root.T + np.eye(4),
                                        bool(rng.random() < 0.3)))
    index = [0, 2]
    assert consistent_estimates(estimates, 0.999, (0, 2)) == _consistent_by_pairs(
        estimates, gate_threshold(0.999), index)


def test_nees_series_and_band():
    from uav_tracking.experiments import nees_band
    from uav_tracking.sim.metrics import nees_series, nees_upper_bound

    rng = np.random.default_rng(4)
    k, n = 4000, 2
    a = rng.standard_normal((k, n, 2, 2))
    cov = a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(2)
    errors = np.einsum("knij,knj->kni", np.linalg.cholesky(cov), rng.standard_normal((k, n, 2)))
    truth = rng.uniform(-100, 100, (k, 2))
    nees = nees_series(truth[:, None, :] + errors, cov, truth)
    direct = np.einsum("kni,knij,knj->kn", errors, np.linalg.inv(cov), errors)
    np.testing.assert_allclose(nees, direct, rtol=1e-9)
    assert abs(nees.mean() - 2.0) < 0.1                      # consistent errors: E[NEES] = dof
    assert np.mean(nees > nees_upper_bound()) == pytest.approx(0.025, abs=0.006)
    low, high = nees_band(20)
    assert low == pytest.approx(chi2.ppf(0.025, 40) / 20) and high == pytest.approx(chi2.ppf(0.975, 40) / 20)
    assert np.isnan(nees_series(np.full((1, 1, 2), np.nan), np.full((1, 1, 2, 2), np.nan), np.zeros((1, 2)))).all()
