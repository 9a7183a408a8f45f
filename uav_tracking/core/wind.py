"""Wind: the field the vehicles fly in and what a UAV knows of it.

Ground velocity = airspeed along the heading + wind (eq. 1 with a moving air mass). The field is
uniform in space: a mean ``velocity`` [east, north] (m/s) plus optional gusts, a first-order
Gauss-Markov process per component with standard deviation ``gust_std`` and time constant
``gust_time_constant``, drawn from its own stream seeded from the scenario seed (so every vehicle
of a mission, in one process or in many, sees the same wind at the same time). The process is
sampled exactly on a grid of ``grid`` seconds (a_n = e^{-grid/tau}:
g_n = a g_{n-1} + sqrt(1 - a^2) sigma eps_n, g_0 stationary) and linear between grid points.

What a UAV uses (``compensation``): ``none`` (it ignores the wind), ``known`` (the mean velocity,
as if forecast; not the gusts) or ``estimated`` (:class:`WindEstimator`, from its odometry).
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

COMPENSATIONS = ("none", "known", "estimated")
WIND_STREAM = 7_000_003          # keeps the gust draws apart from every radar stream

# The estimator's model (WindEstimator): odometry velocity noise and the random walk of the wind.
ODOMETRY_VELOCITY_STD = 0.1      # m/s, one odometry message's cross-heading velocity
WIND_WALK_STD = 0.05             # m/s per sqrt(s): how fast the mean wind may drift
INITIAL_WIND_STD = 10.0          # m/s: the prior on each component before any odometry


@dataclass(frozen=True)
class WindSettings:
    velocity: tuple[float, float] = (0.0, 0.0)
    gust_std: float = 0.0
    gust_time_constant: float = 10.0
    compensation: str = "estimated"

    @property
    def calm(self) -> bool:
        return self.velocity == (0.0, 0.0) and self.gust_std == 0.0


class WindField:
    """The wind at time t (s) of one mission: mean + gusts sampled on a fixed grid."""

    def __init__(self, settings: WindSettings, seed: int, grid: float):
        self.settings = settings
        self.mean = np.array(settings.velocity, dtype=float)
        self.grid = float(grid)
        self._rng = np.random.default_rng([int(seed), WIND_STREAM])
        self._gusts: list[np.ndarray] = []
        self._decay = math.exp(-self.grid / settings.gust_time_constant) if settings.gust_std > 0 else 0.0

    def _gust(self, n: int) -> np.ndarray:
        sigma = self.settings.gust_std
        while len(self._gusts) <= n:
            draw = self._rng.standard_normal(2)
            if not self._gusts:
                self._gusts.append(sigma * draw)
            else:
                a = self._decay
                self._gusts.append(a * self._gusts[-1] + math.sqrt(1.0 - a * a) * sigma * draw)
        return self._gusts[n]

    def at(self, t: float) -> np.ndarray:
        if self.settings.gust_std <= 0.0:
            return self.mean
        position = max(0.0, float(t)) / self.grid
        n = int(math.floor(position))
        fraction = position - n
        gust = self._gust(n) if fraction == 0.0 else (1.0 - fraction) * self._gust(n) + fraction * self._gust(n + 1)
        return self.mean + gust


_IDENTITY = np.eye(2)
_IDENTITY.flags.writeable = False


class WindEstimator:
    """What one UAV believes the wind is (``compensation``), updated from each odometry message.

    ``estimated``: the airspeed is along the heading, so the ground velocity across the heading
    (the body-frame ``v_y`` of the odometry, REP 105) is the wind's cross component alone:
    z = n(psi)^T w + noise with n = (-sin psi, cos psi). A two-state Kalman filter (random-walk
    wind, :data:`WIND_WALK_STD`, plus the gusts' variance rate 2 sigma_g^2 / tau_g; measurement
    noise :data:`ODOMETRY_VELOCITY_STD`) recovers both components as the UAV turns; the airspeed
    is then the ground velocity along the heading minus the estimated wind along it. On a straight
    leg only the cross component is observed and the along component keeps its last value.
    """

    def __init__(self, settings: WindSettings):
        if settings.compensation not in COMPENSATIONS:
            raise ValueError(f"wind.compensation must be one of {COMPENSATIONS}, not {settings.compensation!r}")
        self.settings = settings
        self.mode = settings.compensation
        self.estimate = (np.array(settings.velocity, dtype=float) if self.mode == "known"
                         else np.zeros(2))
        # The covariance is v I until the first measurement that moves the estimate: held as the
        # float v till then (v + walk dt is that matrix's diagonal to the bit; it stays diagonal).
        self._variance = INITIAL_WIND_STD ** 2
        self._covariance: np.ndarray | None = None
        self._last_stamp: float | None = None
        walk = WIND_WALK_STD ** 2
        if settings.gust_std > 0.0:
            walk += 2.0 * settings.gust_std ** 2 / settings.gust_time_constant
        self._walk = walk

    @property
    def estimate(self) -> np.ndarray:
        """The wind velocity (m/s, ENU) this UAV uses; read-only (assign a new array to change it)."""
        return self._estimate

    @estimate.setter
    def estimate(self, value) -> None:
        value = np.array(value, dtype=float)        # its own copy, read-only
        value.flags.writeable = False
        self._estimate = value
        self.calm = not value.any()           # read every step by the agent: computed once here

    @property
    def covariance(self) -> np.ndarray:
        """The 2x2 covariance of the estimate."""
        if self._covariance is None:
            return np.diag([self._variance, self._variance])
        return self._covariance

    def update(self, stamp: float, heading: float, cross_velocity: float) -> np.ndarray:
        """Take one odometry message's heading and cross-heading ground velocity; the estimate."""
        if self.mode != "estimated":
            return self.estimate
        if self._last_stamp is not None and stamp > self._last_stamp:
            growth = self._walk * (stamp - self._last_stamp)          # the random walk's, times I
            if self._covariance is None:
                self._variance = self._variance + growth
            else:
                self._covariance = self._covariance + growth * _IDENTITY
        self._last_stamp = stamp if self._last_stamp is None else max(stamp, self._last_stamp)
        if cross_velocity == 0.0 and self.calm:
            return self.estimate         # calm air: stays exactly zero (the paper's numbers)
        covariance = self.covariance
        h = np.array([-math.sin(heading), math.cos(heading)])
        innovation_variance = float(h @ covariance @ h) + ODOMETRY_VELOCITY_STD ** 2
        gain = covariance @ h / innovation_variance
        self.estimate = self.estimate + gain * (cross_velocity - float(h @ self.estimate))
        self._covariance = covariance - np.outer(gain, h @ covariance)
        return self.estimate

    def airspeed(self, heading: float, along_velocity: float) -> float:
        """The airspeed from the ground velocity along the heading."""
        if self.calm:
            return float(along_velocity)
        return float(along_velocity - (math.cos(heading) * self.estimate[0] + math.sin(heading) * self.estimate[1]))
