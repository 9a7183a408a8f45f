"""Target state estimation: the local EKF of each UAV and information fusion, eqs. (5)-(6)."""
from __future__ import annotations

from dataclasses import dataclass
import functools
import math

import numpy as np

from .compiled import NOT_COMPILED, estimation as _compiled
from .motion_models import LinearMotionModel
from .radar import RadarNoise, measure, measurement_jacobian


@dataclass(frozen=True)
class TargetEstimate:
    """A Gaussian estimate of the target state at time ``stamp`` (s).

    ``tentative``: from a track not yet confirmed by M-of-N initiation (see :mod:`.tracking`).
    Frozen: the nodes of one process share the estimate read from one message (``SizeLimit``),
    so none may change it for the others (its arrays are read-only there too).
    """

    stamp: float
    mean: np.ndarray
    covariance: np.ndarray
    tentative: bool = False

    def position(self, model: LinearMotionModel) -> np.ndarray:
        return self.mean[model.position_selector]

    def copy(self) -> "TargetEstimate":
        return TargetEstimate(self.stamp, self.mean.copy(), self.covariance.copy(), self.tentative)


def predicted(estimate: TargetEstimate, model: LinearMotionModel, stamp: float) -> TargetEstimate:
    """The estimate propagated to ``stamp`` (later than its own): x = F x, P = F P F^T + Q(dt),
    symmetrised; ``tentative`` kept. The one prediction of the EKF, the tracker and the fusion."""
    dt = stamp - estimate.stamp
    transition = model.transition(dt)
    if _compiled is not None:
        try:
            mean, cov = _compiled.predict(estimate.mean, estimate.covariance, transition, model.process_noise(dt))
        except NOT_COMPILED:
            pass
        else:
            return TargetEstimate(stamp, mean, cov, estimate.tentative)
    cov = transition @ estimate.covariance @ transition.T + model.process_noise(dt)
    return TargetEstimate(stamp, transition @ estimate.mean, 0.5 * (cov + cov.T), estimate.tentative)


def finest_sigma(noises, standoff_radius: float) -> float:
    """The finest position noise (m) of these radars at the standoff radius: the smallest of
    sigma_range and r_d sigma_bearing."""
    return min(min(noise.sigma_range, standoff_radius * noise.sigma_bearing) for noise in noises)


def resolvable_std(finest_sigma: float, time_step: float) -> tuple[float, float, float]:
    """The smallest position, velocity and acceleration standard deviations (m, m/s, m/s^2) a
    measurement of noise ``finest_sigma`` (m) can still move: below sqrt(eps) sigma a variance
    gives the Kalman gain of a measurement (and its weight beside an estimate in the fusion)
    exactly zero in floating point; a velocity (acceleration) below it over one step of
    ``time_step``, the same (eps = 2.2e-16)."""
    resolvable = math.sqrt(np.finfo(float).eps) * finest_sigma
    return resolvable, resolvable / time_step, resolvable / time_step ** 2


@dataclass(frozen=True)
class VarianceFloor:
    """The smallest variance of each state an estimate may claim (:func:`variance_floor`)."""

    values: np.ndarray               # (dim,), read-only
    compiled: object = None          # the same, held by the compiled estimator (None: not built)


def variance_floor(model: LinearMotionModel, finest_sigma: float, time_step: float) -> VarianceFloor:
    """The position variances of :func:`resolvable_std` (0 for the other states of ``model``): a
    position more certain than that is no radar's (k measurements of noise sigma leave about
    sigma^2 / k, so an EKF would need 1e15 of them to get there) and would drown every other
    estimate in the fusion. Velocities and accelerations get no floor: their variances follow the
    motion model as much as the radar (a Singer model's acceleration settles near its
    ``acceleration_variance``, which may be tiny, and without process noise a velocity's keeps
    falling), so a legitimate estimate may go below any such bound."""
    position = resolvable_std(finest_sigma, time_step)[0] ** 2
    values = np.zeros(model.dim)
    values[list(model.position_index)] = position
    values.flags.writeable = False
    return VarianceFloor(values, None if _compiled is None else _compiled.VarianceFloor(values))


def is_valid_estimate(estimate: TargetEstimate, dim: int, floor: VarianceFloor | None = None) -> bool:
    """Finite mean and a symmetric positive-definite covariance of the right size, and with
    ``floor``, no variance below it."""
    mean = np.asarray(estimate.mean)
    cov = np.asarray(estimate.covariance)
    if mean.shape != (dim,) or cov.shape != (dim, dim):
        return False
    if _compiled is not None and (floor is None or floor.compiled is not None):
        try:
            arrays_valid = _compiled.is_valid_arrays(mean, cov, None if floor is None else floor.compiled)
        except NOT_COMPILED:
            pass
        else:
            return arrays_valid and math.isfinite(estimate.stamp)
    if not (np.isfinite(mean).all() and np.isfinite(cov).all() and math.isfinite(estimate.stamp)):
        return False
    if floor is not None and not (np.diagonal(cov) >= floor.values).all():
        return False
    # np.allclose(cov, cov.T, rtol=1e-9, atol=1e-9 max(1, max|P|)) for finite P, written out
    # (allclose's own checks cost more than the whole test); entries near 1e308 overflow to inf,
    # which means "not symmetric".
    with np.errstate(over="ignore", invalid="ignore"):
        magnitude = np.abs(cov)
        tolerance = 1e-9 * max(1.0, float(magnitude.max()))
        symmetric = bool((np.abs(cov - cov.T) <= tolerance + 1e-9 * magnitude.T).all())
    if not symmetric:
        return False
    try:
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        return False
    return True


def valid_estimates(estimates, dim: int, floor: VarianceFloor | None = None) -> list[bool]:
    """:func:`is_valid_estimate` of each estimate, the answers the same, in one batched test of
    the float ones of the right shapes; the others are tested alone. Compiled, each is tested
    alone: that costs less. (The agent now checks its neighbours' estimates with
    ``_estimation.estimate_checks``; the tests hold this one to the compiled code.)"""
    if _compiled is not None or floor is not None:
        return [is_valid_estimate(estimate, dim, floor) for estimate in estimates]
    out = [False] * len(estimates)
    batch = []
    for k, estimate in enumerate(estimates):
        mean, cov = np.asarray(estimate.mean), np.asarray(estimate.covariance)
        if mean.dtype == np.float64 and cov.dtype == np.float64 and mean.shape == (dim,) \
                and cov.shape == (dim, dim) and isinstance(estimate.stamp, float):
            batch.append(k)
        else:
            out[k] = is_valid_estimate(estimate, dim)
    if len(batch) < 2:
        for k in batch:
            out[k] = is_valid_estimate(estimates[k], dim)
        return out
    means = np.array([estimates[k].mean for k in batch])
    covs = np.array([estimates[k].covariance for k in batch])
    with np.errstate(over="ignore", invalid="ignore"):
        finite = np.isfinite(means).all(axis=1) & np.isfinite(covs).all(axis=(1, 2)) \
            & np.array([math.isfinite(estimates[k].stamp) for k in batch])
        magnitude = np.abs(covs)
        tolerance = 1e-9 * np.maximum(1.0, magnitude.max(axis=(1, 2)))
        symmetric = (np.abs(covs - covs.transpose(0, 2, 1))
                     <= tolerance[:, None, None] + 1e-9 * magnitude.transpose(0, 2, 1)).all(axis=(1, 2))
    rows = np.flatnonzero(finite & symmetric)
    candidates = [batch[row] for row in rows]
    try:
        if candidates:
            np.linalg.cholesky(covs[rows])
        for k in candidates:
            out[k] = True
    except np.linalg.LinAlgError:          # one of them is not positive definite: test each
        for k in candidates:
            out[k] = is_valid_estimate(estimates[k], dim)
    return out


def kalman_update(mean, covariance, innovation, jacobian, noise_covariance):
    """Kalman measurement update with the Joseph-form covariance (symmetrised).

    K = P H^T (H P H^T + R)^-1, x+ = x + K nu, P+ = (I - K H) P (I - K H)^T + K R K^T.
    """
    if _compiled is not None:
        try:
            return _compiled.kalman_update(mean, covariance, innovation, jacobian, noise_covariance)
        except np.linalg.LinAlgError:
            raise
        except NOT_COMPILED:
            pass
    s = jacobian @ covariance @ jacobian.T + noise_covariance      # (the compiled code did not take these)
    gain = np.linalg.solve(s, jacobian @ covariance).T
    i_kh = _identity(len(mean)) - gain @ jacobian
    cov = i_kh @ covariance @ i_kh.T + gain @ noise_covariance @ gain.T
    return mean + gain @ innovation, 0.5 * (cov + cov.T)


def innovation_covariance(covariance, jacobian, noise_covariance) -> np.ndarray:
    """S = H P H^T + R."""
    if _compiled is not None:
        try:
            return _compiled.innovation_covariance(covariance, jacobian, noise_covariance)
        except NOT_COMPILED:
            pass
    return jacobian @ covariance @ jacobian.T + noise_covariance


@functools.lru_cache(maxsize=8)
def _identity(size: int) -> np.ndarray:
    out = np.eye(size)
    out.flags.writeable = False
    return out


class TargetEkf:
    """EKF on range-bearing measurements for a linear target motion model.

    Started from the first valid measurement (polar to Cartesian, with the converted covariance
    for the position and ``initial_velocity_std`` / ``initial_acceleration_std`` for the rest, or
    an explicit ``initial_covariance``). The bearing innovation is wrapped to (-pi, pi] and the
    covariance update uses the Joseph form.
    """

    def __init__(self, model: LinearMotionModel, noise: RadarNoise,
                 initial_velocity_std: float = 10.0, initial_acceleration_std: float = 1.0,
                 initial_covariance: np.ndarray | None = None):
        self.model = model
        self.noise = noise
        self.initial_velocity_std = initial_velocity_std
        self.initial_acceleration_std = initial_acceleration_std
        self.initial_covariance = None if initial_covariance is None else np.asarray(initial_covariance, float)
        self.estimate: TargetEstimate | None = None
        self._position_index = list(model.position_index)

    @property
    def started(self) -> bool:
        return self.estimate is not None

    def initialise(self, stamp: float, measurement: np.ndarray, uav_position) -> TargetEstimate:
        rho, beta = measurement
        position = np.array([uav_position[0] + rho * math.cos(beta),
                             uav_position[1] + rho * math.sin(beta)])
        mean = np.zeros(self.model.dim)
        mean[self._position_index] = position
        if self.initial_covariance is not None:
            cov = self.initial_covariance.copy()
        else:
            jac = np.array([[math.cos(beta), -rho * math.sin(beta)],
                            [math.sin(beta), rho * math.cos(beta)]])
            position_cov = jac @ self.noise.covariance @ jac.T
            cov = np.zeros((self.model.dim, self.model.dim))
            axis = self.model.axis_size
            for i_axis in range(2):
                base = i_axis * axis
                cov[base + 1, base + 1] = self.initial_velocity_std ** 2
                if axis == 3:
                    cov[base + 2, base + 2] = self.initial_acceleration_std ** 2
            cov[np.ix_(self._position_index, self._position_index)] = position_cov
        self.estimate = TargetEstimate(stamp, mean, cov)
        return self.estimate

    def predict(self, stamp: float) -> TargetEstimate | None:
        """Propagate the estimate to ``stamp`` (no-op before the first measurement)."""
        if self.estimate is None:
            return None
        if stamp - self.estimate.stamp > 0.0:
            self.estimate = predicted(self.estimate, self.model, stamp)
        return self.estimate

    def update(self, measurement: np.ndarray, uav_position) -> TargetEstimate:
        """Measurement update with a wrapped bearing innovation and the Joseph form."""
        estimate = self.estimate
        if _compiled is not None:
            try:
                mean, cov = _compiled.ekf_update(estimate.mean, estimate.covariance, self._position_index[0],
                                                 self._position_index[1], uav_position, measurement,
                                                 self.noise.covariance)
            except np.linalg.LinAlgError:
                raise
            except NOT_COMPILED:
                pass
            else:
                self.estimate = TargetEstimate(estimate.stamp, mean, cov)
                return self.estimate
        position = estimate.mean[self._position_index]
        jac_pos = measurement_jacobian(position, uav_position)
        jac = np.zeros((2, self.model.dim))
        jac[:, self._position_index] = jac_pos
        innovation = np.asarray(measurement, dtype=float) - measure(position, uav_position)
        innovation[1] = math.atan2(math.sin(innovation[1]), math.cos(innovation[1]))
        mean, cov = kalman_update(estimate.mean, estimate.covariance, innovation, jac,
                                  self.noise.covariance)
        self.estimate = TargetEstimate(estimate.stamp, mean, cov)
        return self.estimate

    def step(self, stamp: float, measurement, uav_position) -> TargetEstimate | None:
        """Predict to ``stamp`` and update with ``measurement`` if given (start on the first one)."""
        if self.estimate is None:
            if measurement is None:
                return None
            return self.initialise(stamp, measurement, uav_position).copy()
        self.predict(stamp)
        if measurement is not None:
            self.update(measurement, uav_position)
        return self.estimate.copy()


def fuse(estimates: list[TargetEstimate]) -> TargetEstimate:
    """Information fusion of eqs. (5)-(6): P_F = (sum P_j^-1)^-1, x_F = P_F sum P_j^-1 x_j.

    All estimates must share a stamp; a single estimate is returned unchanged (copied).
    """
    if len(estimates) == 1:
        return estimates[0].copy()
    first = estimates[0]
    if _compiled is not None and first.mean.dtype == np.float64 and first.covariance.dtype == np.float64:
        try:     # (the sums below take estimate 0's dtype: float64 only)
            mean, cov = _compiled.fuse(np.array([e.mean for e in estimates]),
                                       np.array([e.covariance for e in estimates]))
        except np.linalg.LinAlgError:
            raise
        except NOT_COMPILED:
            pass
        else:
            return TargetEstimate(first.stamp, mean, cov)
    information = np.zeros_like(estimates[0].covariance)
    information_vector = np.zeros_like(estimates[0].mean)
    # One batched inverse (LAPACK on each matrix, as one call each did: the same numbers).
    inverses = np.linalg.inv(np.array([estimate.covariance for estimate in estimates]))
    for estimate, inverse in zip(estimates, inverses):
        information += inverse
        information_vector += inverse @ estimate.mean
    cov = np.linalg.inv(information)
    cov = 0.5 * (cov + cov.T)
    return TargetEstimate(estimates[0].stamp, cov @ information_vector, cov)
