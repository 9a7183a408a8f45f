"""Fixed-wing UAV kinematics, eq. (1), with the command limits of eqs. (2)-(3).

State ``x = [x, y, heading, speed, turn_rate]`` in an ENU plane (metres, radians, m/s, rad/s);
command ``u = [speed_command, turn_rate_command]``.
"""
from __future__ import annotations

from dataclasses import dataclass
import functools
import math

import numpy as np

from . import compiled

STATE_SIZE = 5
_TWO_PI = 2.0 * math.pi
X, Y, HEADING, SPEED, TURN_RATE = range(STATE_SIZE)


@dataclass(frozen=True)
class UavLimits:
    """Airframe parameters and command limits of one UAV.

    ``cruise_speed`` is v_c (the nominal speed v_0 of eq. 2), ``max_speed_change`` is
    Delta v_max, ``max_turn_rate`` is omega_max (rad/s); the time constants tau_v and tau_omega
    model actuator lag in eq. (1).
    """

    cruise_speed: float = 20.0
    max_speed_change: float = 5.0
    max_turn_rate: float = math.radians(30.0)
    speed_time_constant: float = 1.0
    turn_rate_time_constant: float = 0.5

    def cruise_command(self) -> np.ndarray:
        """[v_c, 0]: straight ahead at cruise speed, what a UAV flies before its first command."""
        return np.array([self.cruise_speed, 0.0])

    def clip(self, command: np.ndarray) -> np.ndarray:
        """Project commands (shape ``(..., 2)``) onto the box of eqs. (2)-(3)."""
        return self.clip_changed(command)[0]

    def clip_changed(self, command: np.ndarray) -> tuple[np.ndarray, bool]:
        """(:meth:`clip` of ``command``, whether that changed any entry; a NaN counts as changed)."""
        command = np.asarray(command, dtype=float)
        box = self._compiled_box
        if box is not None and command.ndim and command.shape[-1] == 2:
            # One C call for numpy's four (the same numbers: test_models.py).
            out, changed = compiled.clip_commands_kernel(command.reshape(-1, 2), *box)
            return out.reshape(command.shape), changed
        return self.clip_numpy(command)

    @functools.cached_property
    def _compiled_box(self):
        """(lowest speed, highest speed, fastest turn) for the compiled clip, or None where numpy
        clips: without the kernel, or at a zero or non-finite bound (no valid airframe has one),
        where numpy's pick between signed zeros or NaNs is its loop's own (review)."""
        bounds = (self.cruise_speed - self.max_speed_change, self.cruise_speed + self.max_speed_change,
                  self.max_turn_rate)
        if compiled.clip_commands_kernel is None or not all(math.isfinite(b) and b != 0.0 for b in bounds):
            return None
        return bounds

    def clip_numpy(self, command: np.ndarray) -> tuple[np.ndarray, bool]:
        """:meth:`clip_changed` in numpy (where the kernel is not built; the tests' reference)."""
        command = np.asarray(command, dtype=float)
        out = np.empty_like(command)
        # np.minimum(np.maximum(...)) is np.clip (NaN stays NaN) without its dispatch overhead.
        np.minimum(np.maximum(command[..., 0], self.cruise_speed - self.max_speed_change),
                   self.cruise_speed + self.max_speed_change, out=out[..., 0])
        np.minimum(np.maximum(command[..., 1], -self.max_turn_rate), self.max_turn_rate, out=out[..., 1])
        return out, bool(np.count_nonzero(out != command))

    def within(self, command: np.ndarray, tolerance: float = 1e-9) -> bool:
        """True when every command satisfies eqs. (2) and (3)."""
        command = np.asarray(command, dtype=float)
        return bool(np.all(np.abs(command[..., 0] - self.cruise_speed)
                           <= self.max_speed_change + tolerance)
                    and np.all(np.abs(command[..., 1]) <= self.max_turn_rate + tolerance))

    def turning_radius(self, speed: float) -> float:
        """r_turn = v / omega_max (section 4.4)."""
        return speed / self.max_turn_rate


def step(state: np.ndarray, command: np.ndarray, limits: UavLimits, time_step: float) -> np.ndarray:
    """One Euler step x_{k+1} = x_k + Ts f_d(x_k, u_k) of eq. (1)."""
    return rollout(state, np.asarray(command, dtype=float).reshape(1, 2), limits, time_step)[1]


def rollout(state: np.ndarray, commands: np.ndarray, limits: UavLimits,
            time_step: float) -> np.ndarray:
    """States x_k .. x_{k+N} (shape ``(N+1, 5)``) under the commands u_k .. u_{k+N-1}, eq. (1).

    Plain float arithmetic, in C when the compiled kernel is built (the same operations in the
    same order: the tests compare the two bit for bit); it runs several times every step.
    """
    speed_gain = time_step / limits.speed_time_constant
    turn_gain = time_step / limits.turn_rate_time_constant
    commands = np.asarray(commands, dtype=float)
    if compiled.rollout_kernel is not None and commands.ndim == 2:
        return compiled.rollout_kernel(np.asarray(state, dtype=float), commands, float(time_step),
                                       speed_gain, turn_gain)
    return rollout_python(state, commands, speed_gain, turn_gain, time_step)


def rollout_python(state, commands, speed_gain: float, turn_gain: float, time_step: float) -> np.ndarray:
    """:func:`rollout` in Python (where the compiled kernel is not built; the tests' reference)."""
    x, y, heading, speed, turn_rate = (float(v) for v in state)
    rows = [(x, y, heading, speed, turn_rate)]
    for speed_command, turn_command in np.asarray(commands, dtype=float).tolist():
        x, y, heading, speed, turn_rate = (
            x + time_step * speed * math.cos(heading),
            y + time_step * speed * math.sin(heading),
            heading + time_step * turn_rate,
            speed + speed_gain * (speed_command - speed),
            turn_rate + turn_gain * (turn_command - turn_rate),
        )
        rows.append((x, y, heading, speed, turn_rate))
    return np.array(rows)


def state_jacobian(state: np.ndarray, limits: UavLimits, time_step: float) -> np.ndarray:
    """df/dx of the discrete model, eq. (23)."""
    _, _, heading, speed, _ = state
    jac = np.eye(STATE_SIZE)
    jac[X, HEADING] = -speed * math.sin(heading) * time_step
    jac[X, SPEED] = math.cos(heading) * time_step
    jac[Y, HEADING] = speed * math.cos(heading) * time_step
    jac[Y, SPEED] = math.sin(heading) * time_step
    jac[HEADING, TURN_RATE] = time_step
    jac[SPEED, SPEED] = 1.0 - time_step / limits.speed_time_constant
    jac[TURN_RATE, TURN_RATE] = 1.0 - time_step / limits.turn_rate_time_constant
    return jac


def command_jacobian(limits: UavLimits, time_step: float) -> np.ndarray:
    """df/du of the discrete model (constant): only speed and turn rate respond."""
    jac = np.zeros((STATE_SIZE, 2))
    jac[SPEED, 0] = time_step / limits.speed_time_constant
    jac[TURN_RATE, 1] = time_step / limits.turn_rate_time_constant
    return jac


def wrap_angle(angle):
    """Wrap angles to (-pi, pi]."""
    if isinstance(angle, float):
        # One angle (a Python or numpy float), in a tenth of numpy's time: Python's % is np.mod's
        # operation (fmod, then the divisor's sign), so the numbers are the same (test_models.py).
        wrapped = float((angle + math.pi) % _TWO_PI - math.pi)
        return math.pi if wrapped == -math.pi else wrapped
    wrapped = np.mod(np.asarray(angle, dtype=float) + math.pi, _TWO_PI) - math.pi
    wrapped = np.where(wrapped == -math.pi, math.pi, wrapped)
    return wrapped if np.ndim(wrapped) else float(wrapped)


def interpolate_heading(start: float, end: float, fraction: float) -> float:
    """The heading a ``fraction`` of the way from ``start`` to ``end`` along the shorter turn."""
    if fraction == 0.0:
        return start
    return start + fraction * float(wrap_angle(end - start))
