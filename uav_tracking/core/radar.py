"""Range-bearing radar, eq. (4), with per-UAV noise (UAVs may carry different sensors)."""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np


@dataclass(frozen=True)
class RadarNoise:
    """Standard deviations of one UAV's radar: range sigma_rho (m) and bearing sigma_beta (rad)."""

    sigma_range: float = 60.0
    sigma_bearing: float = math.radians(1.0)

    @property
    def covariance(self) -> np.ndarray:
        """R = diag(sigma_rho^2, sigma_beta^2)."""
        return np.diag([self.sigma_range ** 2, self.sigma_bearing ** 2])

    @property
    def range_information(self) -> float:
        """1 / sigma_rho^2."""
        return 1.0 / self.sigma_range ** 2

    @property
    def bearing_information(self) -> float:
        """1 / sigma_beta^2."""
        return 1.0 / self.sigma_bearing ** 2

    def scaled(self, factor: float) -> "RadarNoise":
        return RadarNoise(self.sigma_range * factor, self.sigma_bearing * factor)


def measure(target_position, uav_position) -> np.ndarray:
    """Noise-free h(x_t, x_i) = [rho, beta] of eq. (4); beta = atan2(dy, dx) in (-pi, pi]."""
    dx = target_position[0] - uav_position[0]
    dy = target_position[1] - uav_position[1]
    return np.array([math.hypot(dx, dy), math.atan2(dy, dx)])


def measurement_jacobian(target_position, uav_position) -> np.ndarray:
    """dh/dx_t (2x2), eq. (25) with the erratum: the range row is (dx/rho, dy/rho)."""
    dx = target_position[0] - uav_position[0]
    dy = target_position[1] - uav_position[1]
    rho2 = dx * dx + dy * dy
    rho = math.sqrt(rho2)
    return np.array([[dx / rho, dy / rho], [-dy / rho2, dx / rho2]])


def noisy_measurement(target_position, uav_position, noise: RadarNoise,
                      rng: np.random.Generator) -> np.ndarray:
    """One measurement with Gaussian noise drawn from ``rng`` (range first, then bearing)."""
    clean = measure(target_position, uav_position)
    draw = rng.standard_normal(2)
    bearing = clean[1] + noise.sigma_bearing * draw[1]
    return np.array([clean[0] + noise.sigma_range * draw[0],
                     math.atan2(math.sin(bearing), math.cos(bearing))])


def measurement_stream(seed: int, uav_id: int) -> np.random.Generator:
    """The radar noise stream of one UAV, seeded from (scenario seed, UAV id)."""
    return np.random.default_rng([int(seed), int(uav_id)])
