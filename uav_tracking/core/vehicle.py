"""The vehicle interface: what a vehicle reports (odometry) and obeys (a command), and the
simulated vehicle that integrates eq. (1) in the wind.

A UAV's agent never integrates an airframe: it reads its vehicle's :class:`Odometry` (pose in
the world frame ENU, velocity in the body frame as REP 105 says: ``body_velocity`` = the ground
velocity expressed along the body x (forward) and y (left) axes) and sends a command
[airspeed u_v, turn rate u_omega] within eqs. (2)-(3). The in-process simulator and the
``vehicle_sim`` node both fly a :class:`SimulatedVehicle`; anything that publishes odometry and
obeys the command can replace it.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from .kinematics import HEADING, SPEED, TURN_RATE, UavLimits, step
from .wind import WindField
from .wire import transmitted_heading


@dataclass(frozen=True)
class Odometry:
    """One odometry report at ``stamp`` (s)."""

    stamp: float
    position: tuple[float, float]          # world frame (ENU), m
    heading: float                         # rad, counter-clockwise from east
    body_velocity: tuple[float, float]     # ground velocity along body x and y, m/s
    yaw_rate: float                        # rad/s

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.stamp, *self.position, self.heading,
                                                *self.body_velocity, self.yaw_rate))

    def world_rates(self) -> np.ndarray:
        """[vx, vy, yaw rate]: the ground velocity in the world frame, and the turn rate."""
        c, s = math.cos(self.heading), math.sin(self.heading)
        forward, left = self.body_velocity
        return np.array([c * forward - s * left, s * forward + c * left, self.yaw_rate])


CALM = np.zeros(2)                  # no wind (read-only: every calm-air vehicle shares it)
CALM.flags.writeable = False


def carried_forward(state, command, limits: UavLimits, dt: float, wind) -> np.ndarray:
    """A UAV's believed state ``dt`` s later under ``command`` (eq. 1) and the ``wind`` it uses:
    a real-time node's state between its odometry and its tick."""
    if dt <= 0.0:
        return np.asarray(state, dtype=float)
    ahead = step(state, command, limits, dt)
    if wind[0] != 0.0 or wind[1] != 0.0:          # calm air: the air path is the ground path
        ahead[:2] += dt * np.asarray(wind, dtype=float)
    return ahead


def max_flight_ns(time_step_ns: int) -> int:
    """The longest a vehicle flies at once, 10 s or 4 steps (ns): a longer gap since its last
    flight is a jump of the clock, not time it flew."""
    return max(10_000_000_000, 4 * int(time_step_ns))


def flight_start_ns(flown_ns: int, until_ns: int, time_step_ns: int) -> int:
    """Where a flight from the vehicle's time ``flown_ns`` to ``until_ns`` starts: ``flown_ns``,
    or after a jump of the clock the last :func:`max_flight_ns` of it (the vehicle cannot have
    flown through the jump)."""
    return max(int(flown_ns), int(until_ns) - max_flight_ns(time_step_ns))


def body_velocity(state, wind) -> tuple[float, float]:
    """The ground velocity (airspeed along the heading + wind) along the body x and y axes."""
    heading = float(state[HEADING])
    forward, left = float(state[SPEED]), 0.0
    if wind[0] != 0.0 or wind[1] != 0.0:
        c, s = math.cos(heading), math.sin(heading)
        forward += c * wind[0] + s * wind[1]
        left = -s * wind[0] + c * wind[1]
    return forward, left


def odometry_of(state, stamp: float, wind) -> Odometry:
    """The odometry of a vehicle in ``state`` [x, y, heading, airspeed, turn rate] in ``wind``,
    as a receiver reads it: the heading through the yaw quaternion that carries it
    (:func:`~uav_tracking.core.wire.transmitted_heading`)."""
    return Odometry(stamp, (float(state[0]), float(state[1])), transmitted_heading(float(state[HEADING])),
                    body_velocity(state, wind), float(state[TURN_RATE]))


class SimulatedVehicle:
    """A fixed-wing UAV flying eq. (1) in a :class:`~uav_tracking.core.wind.WindField`.

    :meth:`advance` integrates the newest command over any elapsed time: in pieces of at most
    ``max_step`` (the scenario's Ts, so a lockstep step is exactly one Euler step of eq. 1, as
    before the vehicle split), the wind at the start of each piece added to the ground velocity.
    """

    def __init__(self, initial_state, limits: UavLimits, wind: WindField | None, max_step: float):
        self.state = np.asarray(initial_state, dtype=float).copy()
        self.limits = limits
        self.wind = wind
        self.max_step = float(max_step)

    def wind_at(self, t: float) -> np.ndarray:
        return CALM if self.wind is None else self.wind.at(t)

    def advance(self, command, start: float, duration: float) -> np.ndarray:
        """Fly ``command`` (clipped to eqs. 2-3) from time ``start`` for ``duration`` s."""
        if not duration > 0.0:
            return self.state
        command = self.limits.clip(np.asarray(command, dtype=float))
        pieces = max(1, math.ceil(duration / self.max_step - 1e-9))
        dt = duration / pieces
        for piece in range(pieces):
            self.state = carried_forward(self.state, command, self.limits, dt, self.wind_at(start + piece * dt))
        return self.state

    def odometry(self, stamp: float) -> Odometry:
        return odometry_of(self.state, stamp, self.wind_at(stamp))
