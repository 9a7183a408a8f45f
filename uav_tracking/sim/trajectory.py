"""Recorded target trajectories: the GeoLife ``.plt`` reader and a target that replays a track.

GeoLife format (user guide of the Microsoft Research GeoLife GPS Trajectories 1.3): 6 header
lines, then ``latitude, longitude, 0, altitude_ft, days_since_1899-12-30, date, time``.
Positions are converted to local ENU metres about the first kept fix (WGS 84, geodetic ->
ECEF -> ENU; the altitude is dropped since the target moves on the ground plane) and
interpolated linearly to the time step; the velocity is the slope of each interpolated segment.
The selected fixes must make that model mean something: no faster than a target may be, close
enough to the first kept fix for the tangent plane, no gap long enough to hide a trip; a shorter
gap (a pause of the logger) is bridged as a straight drive, which :func:`bridged_gaps_warning`
says in one line.
The data's licence forbids redistributing it or anything derived from it: this module reads a
file the user names and writes nothing.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from pathlib import Path
import re

import numpy as np

from .scenario import LIST_BOUNDS, MAX_STEPS, ConfigError, read_text_file

WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3
SECONDS_PER_DAY = 86400.0
MAX_PLT_BYTES = 32 * 1024 * 1024   # a GeoLife file holds ~65 bytes per fix: 500 000 fixes
MAX_DAYS = 1e6                     # days since 1899-12-30: up to the year 4637
GAP_S = 10.0                       # a gap: more than this between two fixes (GeoLife logs every 1-5 s)
# A gap longer than this (s) within the selected fixes is refused: it separates two trips (trip
# segmentations of GeoLife split at 10-20 min), and interpolating across it invents a straight
# drive. Shorter gaps (GAP_S to MAX_GAP_S) are where the logger paused, mostly standing still.
MAX_GAP_S = 20 * 60.0
# The fastest a target may move (m/s), between two selected fixes: the bound on a
# constant-velocity target's initial_velocity. Faster is a GPS glitch, not a vehicle.
MAX_TARGET_SPEED = LIST_BOUNDS["target.initial_velocity"][0]
# The farthest a selected fix may be from the first kept fix (m, straight-line). The tangent plane
# misplaces a fix at distance s by about s^3 / (6 R^2): 0.5 m at 50 km, 4 m at 100 km (GPS's own
# error), 4 km at 1000 km, and beyond a quarter of the Earth it folds back (the antipode lands
# 15 km away). GeoLife holds city trips of tens of km but also trains and flights: 1000 km keeps
# them, distorted by at most a few km, and refuses the fold.
MAX_PLANE_DISTANCE_M = 1000e3
TIME_DECIMALS = 3                  # fix times are used rounded to 1 ms (GeoLife times are whole seconds)
# lines 1-4 of a GeoLife file (OziExplorer's track format, with GeoLife's own first line; line 2
# names the datum the conversion assumes); line 5 holds 8 track properties
# ("0,2,255,My Track,0,0,2,8421376"), line 6 a point count (GeoLife writes 0)
PLT_HEADER = ("Geolife trajectory", "WGS 84", "Altitude is in Feet", "Reserved 3")
TRACK_PROPERTIES = 8
# a number in a fix: ASCII digits only (Python's float() also takes Arabic-Indic or full-width
# digits, underscores, "nan" and "inf", none of which a GeoLife logger writes)
DECIMAL = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?", re.ASCII)


class TrajectoryError(ConfigError):
    """A trajectory file that cannot be read (the reason names the file and the line)."""


@dataclass(frozen=True)
class Fixes:
    times: np.ndarray        # s since the first kept fix
    latitudes: np.ndarray    # deg
    longitudes: np.ndarray   # deg
    line_numbers: np.ndarray  # of each fix in its file (1-based)


def _check_header(path, lines) -> None:
    """Refuse a file whose first 6 lines are not a GeoLife header: the fixes start at line 7, so
    a shorter header would silently drop the first fixes and shift every fix index."""
    if len(lines) < 6:
        raise TrajectoryError(f"{path}: {len(lines)} lines, but a GeoLife file starts with 6 header lines")
    header = [lines[0].removeprefix("\ufeff").strip()] + [line.strip() for line in lines[1:6]]
    for number, (line, expected) in enumerate(zip(header, PLT_HEADER), start=1):
        if line != expected:
            raise TrajectoryError(f"{path}: line {number}: not the GeoLife header (expected {expected!r}, "
                                  f"got {line[:60]!r}; fixes start at line 7)")
    if len(header[4].split(",")) != TRACK_PROPERTIES:
        raise TrajectoryError(f"{path}: line 5: not the GeoLife header (expected {TRACK_PROPERTIES} track "
                              f"properties such as '0,2,255,My Track,0,0,2,8421376', got {header[4][:60]!r}; "
                              "fixes start at line 7)")
    if not (header[5].isascii() and header[5].isdigit()):
        raise TrajectoryError(f"{path}: line 6: not the GeoLife header (expected a point count such as '0', "
                              f"got {header[5][:60]!r}; fixes start at line 7)")


def _number(field: str) -> float:
    """A decimal number written in ASCII (surrounding spaces allowed); ValueError otherwise."""
    if not DECIMAL.fullmatch(field.strip()):
        raise ValueError(field)
    return float(field)


def _all_fixes(path) -> list:
    """(seconds, latitude, longitude, line number) of every fix of a GeoLife ``.plt`` file."""
    path = Path(path)
    try:
        lines = read_text_file(path, max_bytes=MAX_PLT_BYTES).splitlines()
    except TrajectoryError:
        raise
    except ConfigError as error:
        raise TrajectoryError(str(error)) from None
    _check_header(path, lines)
    rows = []
    for number, line in enumerate(lines[6:], start=7):
        if not line.strip():
            continue
        fields = line.split(",")
        try:
            latitude, longitude, days = _number(fields[0]), _number(fields[1]), _number(fields[4])
        except (IndexError, ValueError):
            raise TrajectoryError(f"{path}: line {number}: not a GeoLife fix (latitude,longitude,0,altitude,days,"
                                  f"date,time, the numbers in ASCII digits): {line[:60]!r}") from None
        if not (abs(latitude) <= 90 and abs(longitude) <= 180):
            raise TrajectoryError(f"{path}: line {number}: latitude/longitude out of range")
        if not 0.0 <= days <= MAX_DAYS:
            raise TrajectoryError(f"{path}: line {number}: the date (days since 1899-12-30) must be "
                                  f"within [0, {MAX_DAYS:g}], got {fields[4][:30]!r}")
        rows.append((days * SECONDS_PER_DAY, latitude, longitude, number))
    return rows


def read_plt(path, first_fix: int = 0, last_fix: int | None = None) -> Fixes:
    """The fixes ``first_fix`` .. ``last_fix`` (0-based, inclusive; None or -1: the last) of a GeoLife
    ``.plt`` file; a range beyond the file, or fixes the model cannot follow (see
    :func:`_check_track`), are refused."""
    path = Path(path)
    every = _all_fixes(path)
    count = f"the file has {len(every)} {'fix' if len(every) == 1 else 'fixes'}, numbered from 0"
    to_the_end = last_fix is None or last_fix < 0
    if not to_the_end and last_fix >= len(every):
        raise TrajectoryError(f"{path}: fix {last_fix}, the last selected, is beyond the end of the file ({count})")
    rows = every[first_fix: None if to_the_end else last_fix + 1]
    if len(rows) < 2:
        last = "the last" if to_the_end else last_fix
        raise TrajectoryError(f"{path}: fewer than two fixes in the selected range (fixes {first_fix} to "
                              f"{last}; {count})")
    data = np.array(rows)
    # The day fractions carry about 1e-5 s of rounding; GeoLife times are whole seconds.
    times = np.round(data[:, 0] - data[0, 0], TIME_DECIMALS)
    line_numbers = data[:, 3].astype(int)
    _check_track(path, times, data[:, 1], data[:, 2], line_numbers)
    return Fixes(times, data[:, 1], data[:, 2], line_numbers)


def bridged_gaps_warning(path, fixes: Fixes, flown_s: float = math.inf) -> str | None:
    """One line on the gaps of more than GAP_S (up to MAX_GAP_S: longer ones are refused) between
    the fixes a mission of ``flown_s`` seconds flies, or None: the target is interpolated across
    each as a straight drive at constant speed, which the logger did not record (a pause, a tunnel)."""
    steps = np.diff(fixes.times)
    gaps = np.flatnonzero((steps > GAP_S) & (fixes.times[:-1] < flown_s))
    if not gaps.size:
        return None
    longest = int(gaps[np.argmax(steps[gaps])])
    lines = fixes.line_numbers
    count = f"{gaps.size} gap{'s' if gaps.size != 1 else ''}"
    return (f"{path}: {count} of more than {GAP_S:g} s between the fixes flown (the first before line "
            f"{lines[gaps[0] + 1]}), the longest {steps[longest]:.0f} s before line {lines[longest + 1]}: the target "
            "is interpolated across them as a straight drive at constant speed")


def _check_track(path, times, latitudes, longitudes, line_numbers) -> None:
    """Refuse selected fixes that make the recorded target meaningless, naming the first offending
    fix's line: times (s, as used: rounded to 1 ms) that do not increase; a step faster than
    MAX_TARGET_SPEED; a fix farther than MAX_PLANE_DISTANCE_M from the first, where the tangent
    plane no longer holds; a gap longer than MAX_GAP_S."""
    steps = np.diff(times)                                                 # s
    if (k := _first(steps <= 0.0)) is not None:
        raise TrajectoryError(f"{path}: line {line_numbers[k + 1]}: fix times do not increase "
                              f"({steps[k]:g} s after the previous fix, times rounded to 1 ms)")
    points = geodetic_to_ecef(latitudes, longitudes)
    distances = _step_distances(points)                                    # m, between consecutive fixes
    speeds = distances / steps                                             # m/s
    ranges = np.linalg.norm(points - points[0], axis=1)                    # m, from the first kept fix
    if (k := _first(speeds > MAX_TARGET_SPEED)) is not None:
        raise TrajectoryError(f"{path}: line {line_numbers[k + 1]}: {distances[k] / 1000.0:.3g} km in {steps[k]:g} s "
                              f"from the previous fix ({speeds[k]:.3g} m/s): faster than {MAX_TARGET_SPEED:g} m/s, "
                              "the bound on a target's speed (target.initial_velocity): a GPS glitch, not a vehicle")
    if (k := _first(ranges > MAX_PLANE_DISTANCE_M)) is not None:
        raise TrajectoryError(f"{path}: line {line_numbers[k]}: {ranges[k] / 1000.0:.0f} km from the first selected "
                              f"fix (line {line_numbers[0]}): beyond {MAX_PLANE_DISTANCE_M / 1000.0:g} km the local "
                              "tangent plane distorts fixes by kilometres, and farther it folds back; choose "
                              "first_fix/last_fix")
    if (k := _first(steps > MAX_GAP_S)) is not None:
        raise TrajectoryError(f"{path}: line {line_numbers[k + 1]}: {steps[k]:.0f} s after the previous fix: a gap "
                              f"of more than {MAX_GAP_S:g} s separates two trips, and interpolating across it "
                              "invents a straight drive; choose first_fix/last_fix within one trip")


def _first(mask) -> int | None:
    """The index of the first True of ``mask`` (None if there is none)."""
    hits = np.flatnonzero(mask)
    return int(hits[0]) if hits.size else None


def _step_distances(points) -> np.ndarray:
    """(n - 1,) m between consecutive ECEF points, straight through the Earth."""
    return np.linalg.norm(np.diff(points, axis=0), axis=1)


def longest_gapless_stretch(path, gap_s: float = GAP_S) -> tuple[int, int]:
    """(first, last) fix indices (0-based, inclusive) of the longest stretch in time with no more
    than ``gap_s`` between consecutive fixes (ties: the earliest) and no step faster than a target
    may be. A gap is where the logger stopped (GeoLife logs every 1-5 s): interpolating across it
    invents a straight drive; a too fast step is a GPS glitch, which :func:`read_plt` refuses."""
    rows = _all_fixes(path)
    if len(rows) < 2:
        raise TrajectoryError(f"{path}: fewer than two fixes (the file has {len(rows)})")
    data = np.array(rows)
    times = np.round(data[:, 0] - data[0, 0], TIME_DECIMALS)          # as read_plt uses them
    steps = np.diff(times)
    distances = _step_distances(geodetic_to_ecef(data[:, 1], data[:, 2]))
    with np.errstate(divide="ignore", invalid="ignore"):
        glitch = distances > MAX_TARGET_SPEED * steps        # a GPS glitch: faster than a target may be
    best, start = (0.0, 0, 0), 0
    for k, step in enumerate(steps, start=1):
        if not 0.0 < step <= gap_s or glitch[k - 1]:   # a gap, a time that does not increase, a glitch
            start = k
            continue
        span = times[k] - times[start]
        if span > best[0]:
            best = (span, start, k)
    if best[0] == 0.0:
        raise TrajectoryError(f"{path}: no two consecutive fixes within {gap_s:g} s of each other")
    return best[1], best[2]


def geodetic_to_ecef(latitudes, longitudes) -> np.ndarray:
    """Earth-centred, Earth-fixed x, y, z (m) of WGS 84 points at zero height, shape ``(n, 3)``."""
    lat, lon = np.radians(latitudes), np.radians(longitudes)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    return np.stack([n * np.cos(lat) * np.cos(lon), n * np.cos(lat) * np.sin(lon),
                     n * (1.0 - WGS84_E2) * np.sin(lat)], axis=-1)


def geodetic_to_enu(latitudes, longitudes, origin_latitude, origin_longitude) -> np.ndarray:
    """East, north (m) of WGS 84 points at zero height about an origin, shape ``(n, 2)``."""
    d = (geodetic_to_ecef(np.asarray(latitudes), np.asarray(longitudes))
         - geodetic_to_ecef(origin_latitude, origin_longitude))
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
