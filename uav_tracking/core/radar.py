"""Range-bearing radar, eq. (4), with per-UAV noise (UAVs may carry different sensors)."""
from __future__ import annotations

from dataclasses import dataclass
import functools
import math

import numpy as np

from . import compiled
from .wire import nanoseconds


@dataclass(frozen=True)
class RadarNoise:
    """Standard deviations of one UAV's radar: range sigma_rho (m) and bearing sigma_beta (rad)."""

    sigma_range: float = 60.0
    sigma_bearing: float = math.radians(1.0)

    @functools.cached_property
    def covariance(self) -> np.ndarray:
        """R = diag(sigma_rho^2, sigma_beta^2) (read-only; computed once: every EKF update uses it)."""
        out = np.diag([self.sigma_range ** 2, self.sigma_bearing ** 2])
        out.flags.writeable = False
        return out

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


CLUTTER_STREAM = 9_000_011      # keeps detection, outlier and clutter draws apart from the noise stream


@dataclass(frozen=True)
class RadarModel:
    """A radar as it is: misses, clutter, gross outliers, a range limit, latency, its own clock.

    - ``detection_probability`` P_D: the target is detected in a scan with this probability;
    - ``clutter_rate``: false detections per scan (Poisson), uniform over ``clutter_window`` =
      (half-width in m of range, half-width in rad of bearing) around the true target's range
      and bearing (range clipped at 0; a bearing half-width of pi is the whole circle), so the
      clutter density in measurement space is rate / (2 w_rho * 2 w_beta) per m and rad;
    - ``outlier_probability``, ``outlier_scale``: a detection of the target whose error is
      ``outlier_scale`` times sigma (the same Gaussian draw, scaled);
    - ``max_range``: no detection of anything beyond it;
    - ``latency`` (s): a scan is delivered this long after its sensing time (and stamped at it);
    - ``period``, ``phase`` (s): scans at phase + n * period (None: the planning step Ts).

    The target detection's noise is always drawn from the UAV's noise stream (two normals per
    scan, as the ideal radar does), so an ideal RadarModel gives today's measurements exactly;
    the detection, outlier and clutter draws come from a separate stream (:func:`clutter_stream`).
    """

    noise: RadarNoise = RadarNoise()
    detection_probability: float = 1.0
    clutter_rate: float = 0.0
    clutter_window: tuple[float, float] = (1500.0, math.pi)
    outlier_probability: float = 0.0
    outlier_scale: float = 30.0
    max_range: float = math.inf
    latency: float = 0.0
    period: float | None = None
    phase: float = 0.0

    @property
    def clutter_density(self) -> float:
        """lambda: false detections per m of range and per rad of bearing."""
        if self.clutter_rate <= 0.0:
            return 0.0
        return self.clutter_rate / (4.0 * self.clutter_window[0] * self.clutter_window[1])

    @property
    def ideal(self) -> bool:
        return (self.detection_probability >= 1.0 and self.clutter_rate == 0.0
                and self.outlier_probability == 0.0 and math.isinf(self.max_range))


def clutter_stream(seed: int, uav_id: int) -> np.random.Generator:
    """The stream of one UAV's detection, outlier and clutter draws."""
    return np.random.default_rng([int(seed), int(uav_id), CLUTTER_STREAM])


def world_to_body(detections: np.ndarray, heading: float) -> np.ndarray:
    """Bearings of eq. (4) (world frame, from east) as an airborne radar reports them: relative to
    the body x-axis (REP 103: x forward, counter-clockwise positive), wrapped to (-pi, pi]."""
    return _turned(detections, -heading)


def body_to_world(detections: np.ndarray, heading: float) -> np.ndarray:
    """The inverse of :func:`world_to_body`: body-frame bearings back to eq. (4)'s world bearing."""
    return _turned(detections, heading)


def _turned(detections, angle: float) -> np.ndarray:
    """[range, bearing] rows with ``angle`` added to each bearing, wrapped to (-pi, pi]
    (x - h and x + (-h) are the same float: both frames share this one rule)."""
    if compiled.turned_kernel is not None:
        try:
            return compiled.turned_kernel(np.asarray(detections, dtype=float).reshape(-1, 2), angle)
        except compiled.NOT_COMPILED:
            pass
    out = np.array(detections, dtype=float).reshape(-1, 2)
    if len(out) and angle != 0.0:
        bearing = out[:, 1] + angle
        out[:, 1] = np.arctan2(np.sin(bearing), np.cos(bearing))
    return out


def radar_scan(model: RadarModel, target_position, uav_position, noise_rng: np.random.Generator,
               clutter_rng: np.random.Generator, noise_free: bool = False, heading: float = 0.0):
    """One scan: (detections (m, 2) of [range, bearing], is_target (m,) booleans), the bearing
    relative to the body x-axis of a UAV with this ``heading`` (:func:`world_to_body`).

    The target's detection (if any) comes first, then the clutter. Draw order per scan: two
    normals from ``noise_rng`` (always); from ``clutter_rng``, only for the features in use: one
    uniform for the detection, one for the outlier, a Poisson count and two uniforms per false
    detection.
    """
    clean = measure(target_position, uav_position)
    draw = noise_rng.standard_normal(2) if not noise_free else np.zeros(2)
    detected = True
    if model.detection_probability < 1.0:
        detected = clutter_rng.random() < model.detection_probability
    scale = 1.0
    if model.outlier_probability > 0.0 and clutter_rng.random() < model.outlier_probability:
        scale = model.outlier_scale
    detections, is_target = [], []
    rho = clean[0] + scale * model.noise.sigma_range * draw[0]
    if detected and clean[0] <= model.max_range and rho > 0.0:     # no radar reports a range <= 0
        bearing = clean[1] + scale * model.noise.sigma_bearing * draw[1]
        detections.append((rho, math.atan2(math.sin(bearing), math.cos(bearing))))
        is_target.append(True)
    if model.clutter_rate > 0.0:
        half_range, half_bearing = model.clutter_window
        for _ in range(int(clutter_rng.poisson(model.clutter_rate))):
            rho = clean[0] + clutter_rng.uniform(-half_range, half_range)
            beta = clean[1] + clutter_rng.uniform(-half_bearing, half_bearing)
            if 0.0 < rho <= model.max_range:
                detections.append((rho, math.atan2(math.sin(beta), math.cos(beta))))
                is_target.append(False)
    return world_to_body(np.array(detections, dtype=float).reshape(-1, 2), heading), np.array(is_target, dtype=bool)


def sensing_times_ns(model: RadarModel, time_step: float, after_ns: int, until_ns: int) -> list[int]:
    """The radar's sensing times t in (after_ns, until_ns], t >= 0, in integer nanoseconds:
    phase + n * period (period None: the planning step), n >= 0."""
    period_ns = nanoseconds(time_step if model.period is None else model.period)
    phase_ns = nanoseconds(model.phase)
    first = max(0, -((-(after_ns + 1 - phase_ns)) // period_ns))       # ceil((after + 1 - phase) / period)
    out = []
    t = phase_ns + first * period_ns
    while t <= until_ns:
        if t > after_ns:
            out.append(t)
        t += period_ns
    return out


def delivery_step(sense_ns: int, latency: float, time_step_ns: int) -> int:
    """The first planning step whose time is at or after the scan's delivery (sense + latency)."""
    delivered = sense_ns + nanoseconds(latency)
    return -(-delivered // time_step_ns)
