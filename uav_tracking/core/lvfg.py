"""Lyapunov vector-field guidance (LVFG) with phase keeping: the paper's baseline.

The guidance field of Frew, Lawrence and Morris (2008), for the UAV position r = p - p_t relative to
the target, standoff radius r_d and orbit direction d (+1 counter-clockwise, -1 clockwise):

    f(r) = -1 / (|r| (|r|^2 + r_d^2)) * [ x (|r|^2 - r_d^2) + d * 2 y |r| r_d,
                                          y (|r|^2 - r_d^2) - d * 2 x |r| r_d ]

is a unit vector field that converges to the circle. Moving-target compensation: the desired
ground velocity is v_d = s f(r) + v_t, so the motion relative to the target follows the field at
the relative speed s. The UAV flies the heading of v_d with the saturated turn-rate law
omega = sat(k_psi * wrap(psi_d - psi) + dpsi_d/dt) and the speed |v_d| (saturated to eq. 2).

Phase keeping through speed: every UAV but the last in id order holds a phase lead ``spacing``
over the next one by its relative speed, s = v_c - k_phase * phase_error; the last UAV flies
s = v_c. On the circle every UAV then circles at the same angular rate s / r_d whatever the
target's motion, which is what keeps the spacing (with a reference UAV at constant airspeed, as
in the paper's Table 2, the spacing cannot be held around a moving target within eq. 2).
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from .kinematics import UavLimits, wrap_angle


@dataclass(frozen=True)
class LvfgSettings:
    heading_gain: float = 0.5          # k_psi (1/s)
    phase_gain: float = 10.0           # k_phase (m/s per rad of phase error)
    phase_spacing_deg: float | None = None   # None: 180/N degrees
    orbit_direction: int = 1           # +1 counter-clockwise, -1 clockwise


def guidance_field(relative_position, standoff_radius: float, direction: int) -> np.ndarray:
    """The unit Lyapunov guidance vector field f(r) of Frew et al. (2008)."""
    x, y = relative_position
    return np.array(_field(x, y, standoff_radius, direction))


def _field(x, y, standoff_radius, direction) -> tuple[float, float]:
    """f(r) at r = (x, y), as two floats (numpy's numbers: the same IEEE operations)."""
    r = math.hypot(x, y)
    if r < 1e-9:
        return 1.0, 0.0
    r2, rd2 = r * r, standoff_radius * standoff_radius
    scale = -1.0 / (r * (r2 + rd2))
    return (scale * (x * (r2 - rd2) + direction * 2.0 * y * r * standoff_radius),
            scale * (y * (r2 - rd2) - direction * 2.0 * x * r * standoff_radius))


def desired_velocity(relative_position, target_velocity, standoff_radius: float, direction: int,
                     relative_speed: float) -> np.ndarray:
    """v_d = s f(r) + v_t: the ground velocity that moves along the field relative to the target."""
    return relative_speed * guidance_field(relative_position, standoff_radius, direction) + target_velocity


def guidance_command(state, target_position, target_velocity, standoff_radius: float,
                     direction: int, limits: UavLimits, heading_gain: float,
                     relative_speed: float | None = None) -> np.ndarray:
    """[speed, turn rate] commands of the LVFG law, saturated to eqs. (2)-(3).

    Also the turn-rate fallback of the MPC's consistent circular direction (section 4.4). On
    Python floats: :func:`desired_velocity`'s operations one component at a time (a third of the
    cost of numpy's two-element arrays, the same numbers).
    """
    x, y, heading, speed, _ = np.asarray(state, dtype=float).tolist()
    tx, ty = np.asarray(target_position, dtype=float).tolist()
    wx, wy = np.asarray(target_velocity, dtype=float).tolist()
    s = limits.cruise_speed if relative_speed is None else relative_speed

    def heading_of(px, py):                 # the heading of v_d at the relative position (px, py)
        fx, fy = _field(px, py, standoff_radius, direction)
        return math.atan2(s * fy + wy, s * fx + wx)

    rx, ry = x - tx, y - ty
    fx, fy = _field(rx, ry, standoff_radius, direction)
    wanted_x, wanted_y = s * fx + wx, s * fy + wy
    psi_d = math.atan2(wanted_y, wanted_x)
    # Rate of psi_d along the relative motion, by a central difference over +-h seconds.
    vx, vy = speed * math.cos(heading) - wx, speed * math.sin(heading) - wy
    h = 1e-3
    psi_d_rate = wrap_angle(heading_of(rx + h * vx, ry + h * vy) - heading_of(rx - h * vx, ry - h * vy)) / (2.0 * h)
    turn = heading_gain * wrap_angle(psi_d - heading) + psi_d_rate
    return limits.clip(np.array([math.hypot(wanted_x, wanted_y), turn]))


def phase_spacing(settings: LvfgSettings, n_uavs: int) -> float:
    """Desired phase lead (rad) of each UAV over the next: 180/N degrees unless configured."""
    degrees = settings.phase_spacing_deg if settings.phase_spacing_deg is not None else 180.0 / n_uavs
    return math.radians(degrees)


def relative_speed(own_position, partner_position, target_position, direction: int,
                   spacing: float, limits: UavLimits, phase_gain: float) -> float:
    """Phase keeping: the relative speed s that closes the error to a lead of ``spacing``."""
    own_phase = math.atan2(own_position[1] - target_position[1], own_position[0] - target_position[0])
    partner_phase = math.atan2(partner_position[1] - target_position[1],
                               partner_position[0] - target_position[0])
    error = wrap_angle(direction * (own_phase - partner_phase) - spacing)
    return float(limits.cruise_speed - phase_gain * error)


def orbit_direction(state, target_position, target_velocity) -> int:
    """+1 if the UAV circles the target counter-clockwise (relative tangential velocity), else -1."""
    # As Python floats (numpy's IEEE numbers, a fifth of the cost of its scalars).
    x, y, heading, speed, _ = np.asarray(state, dtype=float).tolist()
    tx, ty = np.asarray(target_position, dtype=float).tolist()
    wx, wy = np.asarray(target_velocity, dtype=float).tolist()
    rx, ry = x - tx, y - ty
    vx = speed * math.cos(heading) - wx
    vy = speed * math.sin(heading) - wy
    return 1 if rx * vy - ry * vx >= 0.0 else -1
