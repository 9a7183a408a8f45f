"""Recorded target trajectories: the GeoLife ``.plt`` reader and a target that replays a track.

GeoLife format (user guide of the Microsoft Research GeoLife GPS Trajectories 1.3): 6 header
lines, then ``latitude, longitude, 0, altitude_ft, days_since_1899-12-30, date, time``.
Positions are converted to local ENU metres about the first kept fix (WGS 84, geodetic ->
ECEF -> ENU; the altitude is dropped since the target moves on the ground plane) and
interpolated linearly to the time step; the velocity is the slope of each interpolated segment.
The data's licence forbids redistributing it or anything derived from it: this module reads a
file the user names and writes nothing.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from pathlib import Path

import numpy as np

from .scenario import MAX_STEPS, ConfigError, read_text_file

WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3
SECONDS_PER_DAY = 86400.0
MAX_PLT_BYTES = 32 * 1024 * 1024   # a GeoLife file holds ~65 bytes per fix: 500 000 fixes
MAX_DAYS = 1e6                     # days since 1899-12-30: up to the year 4637
GAP_S = 10.0                       # a gap: more than this between two fixes (GeoLife logs every 1-5 s)


class TrajectoryError(ConfigError):
    """A trajectory file that cannot be read (the reason names the file and the line)."""


@dataclass(frozen=True)
class Fixes:
    times: np.ndarray        # s since the first kept fix
    latitudes: np.ndarray    # deg
    longitudes: np.ndarray   # deg


def _all_fixes(path) -> list:
    """(seconds, latitude, longitude) of every fix of a GeoLife ``.plt`` file."""
    path = Path(path)
    try:
        lines = read_text_file(path, max_bytes=MAX_PLT_BYTES).splitlines()
    except TrajectoryError:
        raise
    except ConfigError as error:
        raise TrajectoryError(str(error)) from None
    rows = []
    for number, line in enumerate(lines[6:], start=7):
        if not line.strip():
            continue
        fields = line.split(",")
        try:
            latitude, longitude, days = float(fields[0]), float(fields[1]), float(fields[4])
        except (IndexError, ValueError):
            raise TrajectoryError(f"{path}: line {number}: not a GeoLife fix: {line[:60]!r}") from None
        if not (abs(latitude) <= 90 and abs(longitude) <= 180):
            raise TrajectoryError(f"{path}: line {number}: latitude/longitude out of range")
        if not 0.0 <= days <= MAX_DAYS:
            raise TrajectoryError(f"{path}: line {number}: the date (days since 1899-12-30) must be "
                                  f"within [0, {MAX_DAYS:g}], got {fields[4][:30]!r}")
        rows.append((days * SECONDS_PER_DAY, latitude, longitude))
    return rows


def read_plt(path, first_fix: int = 0, last_fix: int | None = None) -> Fixes:
    """The fixes ``first_fix`` .. ``last_fix`` (0-based, inclusive) of a GeoLife ``.plt`` file."""
    path = Path(path)
    every = _all_fixes(path)
    rows = every[first_fix: None if last_fix is None or last_fix < 0 else last_fix + 1]
    if len(rows) < 2:
        last = "the last" if last_fix is None or last_fix < 0 else last_fix
        raise TrajectoryError(f"{path}: fewer than two fixes in the selected range (fixes {first_fix} to "
                              f"{last}; the file has {len(every)}, numbered from 0)")
    data = np.array(rows)
    if np.any(np.diff(data[:, 0]) <= 0):
        raise TrajectoryError(f"{path}: fix times do not increase")
    # The day fractions carry about 1e-5 s of rounding; GeoLife times are whole seconds.
    return Fixes(np.round(data[:, 0] - data[0, 0], 3), data[:, 1], data[:, 2])


def longest_gapless_stretch(path, gap_s: float = GAP_S) -> tuple[int, int]:
    """(first, last) fix indices (0-based, inclusive) of the longest stretch in time with no more
    than ``gap_s`` between consecutive fixes (ties: the earliest). A gap is where the logger
    stopped (GeoLife logs every 1-5 s): interpolating across it invents a straight drive."""
    rows = _all_fixes(path)
    times = np.array([row[0] for row in rows])
    if len(times) < 2:
        raise TrajectoryError(f"{path}: fewer than two fixes (the file has {len(times)})")
    steps = np.diff(times)
    best, start = (0.0, 0, 0), 0
    for k, step in enumerate(steps, start=1):
        if not 0.0 < step <= gap_s:          # a gap (or a time that does not increase) ends a stretch
            start = k
            continue
        span = times[k] - times[start]
        if span > best[0]:
            best = (span, start, k)
    if best[0] == 0.0:
        raise TrajectoryError(f"{path}: no two consecutive fixes within {gap_s:g} s of each other")
    return best[1], best[2]


def geodetic_to_enu(latitudes, longitudes, origin_latitude, origin_longitude) -> np.ndarray:
    """East, north (m) of WGS 84 points at zero height about an origin, shape ``(n, 2)``."""
    def ecef(lat, lon):
        lat, lon = np.radians(lat), np.radians(lon)
        n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
        return np.stack([n * np.cos(lat) * np.cos(lon), n * np.cos(lat) * np.sin(lon),
                         n * (1.0 - WGS84_E2) * np.sin(lat)], axis=-1)

    d = ecef(np.asarray(latitudes), np.asarray(longitudes)) - ecef(origin_latitude, origin_longitude)
    lat0, lon0 = math.radians(origin_latitude), math.radians(origin_longitude)
    east = -math.sin(lon0) * d[..., 0] + math.cos(lon0) * d[..., 1]
    north = (-math.sin(lat0) * math.cos(lon0) * d[..., 0] - math.sin(lat0) * math.sin(lon0) * d[..., 1]
             + math.cos(lat0) * d[..., 2])
    return np.stack([east, north], axis=-1)


class RecordedTarget:
    """A target that follows a recorded track sampled every ``time_step`` (held at its end)."""

    def __init__(self, times, positions, time_step: float):
        times = np.asarray(times, dtype=float)
        positions = np.asarray(positions, dtype=float)
        self.samples = np.arange(0.0, times[-1] + 1e-9, time_step)
        self.positions = np.column_stack([np.interp(self.samples, times, positions[:, 0]),
                                          np.interp(self.samples, times, positions[:, 1])])
        velocities = np.diff(self.positions, axis=0) / time_step
        self.velocities = np.vstack([velocities, np.zeros((1, 2))])
        self.index = 0

    @classmethod
    def from_plt(cls, path, time_step: float, first_fix: int = 0, last_fix: int | None = None):
        fixes = read_plt(path, first_fix, last_fix)
        if fixes.times[-1] / time_step > MAX_STEPS:
            raise TrajectoryError(f"{path}: the selected fixes span {fixes.times[-1]:.0f} s: at most {MAX_STEPS} "
                                  f"time steps ({MAX_STEPS * time_step:g} s); choose first_fix/last_fix")
        positions = geodetic_to_enu(fixes.latitudes, fixes.longitudes, fixes.latitudes[0], fixes.longitudes[0])
        return cls(fixes.times, positions, time_step)

    @property
    def duration(self) -> float:
        return float(self.samples[-1])

    @property
    def position(self) -> np.ndarray:
        return self.positions[min(self.index, len(self.positions) - 1)]

    @property
    def velocity(self) -> np.ndarray:
        return self.velocities[self.index] if self.index < len(self.velocities) else np.zeros(2)

    def advance(self) -> None:
        self.index += 1
