"""The observation-driven MPC planner: Algorithm 1 of the paper.

Each UAV optimises only its own control sequence U_i = {u_l, l = k .. k+N_r-1}; the target and the
neighbours are extrapolated once per solve (Step 3) and held fixed during the iterations.

- Performance function: J_i = sum_{l=k}^{k+N_r} L_{i,l}, eqs. (8)-(10), see :mod:`.observability`.
- Gradient: costate recursion eqs. (19)-(20), (22)-(23); dJ/du_l = lambda_{l+1}^T df/du, eq. (29).
- Saturation: the sign switch of eqs. (31)-(33) reverses the direction of a command outside its
  box (a command on its limit counts as inside); the returned sequence is projected on the box.
- Step: normalised sign step of eq. (34) with eta = [dv_max / w_max, 1], or, with normalisation
  off, the plain gradient step of eq. (28) with the gradient scaled so its largest component is
  one (our reading: the paper does not say how the raw gradient is scaled, and unscaled it is
  ~1e-7, so Delta^0 = 0.02 would not move the commands at all).
- Step length: halved when J does not decrease, terminated when below epsilon (section 4.2).
- Warm start: the last sequence shifted by one with its last command repeated (section 4.3).
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from .kinematics import UavLimits, rollout
from .observability import fim_terms, performance_and_gradient
from .radar import RadarNoise


@dataclass(frozen=True)
class PlannerSettings:
    """Algorithm 1 settings (Table 1: N_r = 9, Delta^0 = 0.02, epsilon = 0.001)."""

    horizon: int = 9
    initial_step: float = 0.02
    termination_step: float = 0.001
    max_iterations: int = 200
    gradient_normalization: bool = True
    consistent_direction: bool = True
    orbit_direction: str = "auto"          # auto (first UAV to arrive decides), ccw or cw


@dataclass
class SolveResult:
    sequence: np.ndarray          # (N_r, 2), within the command limits
    cost: float                   # J_i of the returned (projected) sequence
    iterations: int               # loop passes of Steps 3-7 (evaluations of J)
    accepted: int                 # iterations that decreased J


def initial_sequence(limits: UavLimits, horizon: int) -> np.ndarray:
    """u^0_l = [v_c, 0] for every step, eq. (35)."""
    out = np.zeros((horizon, 2))
    out[:, 0] = limits.cruise_speed
    return out


def shift_sequence(sequence: np.ndarray) -> np.ndarray:
    """U^0_{k+1} = {u*_{k+1}, ..., u*_{k+N_r-1}, u*_{k+N_r-1}} (section 4.3)."""
    return np.concatenate([sequence[1:], sequence[-1:]], axis=0)


class ObservationPlanner:
    """Algorithm 1 for one UAV with fixed airframe, sensor and settings."""

    def __init__(self, limits: UavLimits, noise: RadarNoise, settings: PlannerSettings,
                 time_step: float, standoff_radius: float):
        self.limits = limits
        self.noise = noise
        self.settings = settings
        self.time_step = time_step
        self.standoff_radius = standoff_radius
        self._eta = np.array([limits.max_speed_change / limits.max_turn_rate, 1.0])
        self._lower = np.array([limits.cruise_speed - limits.max_speed_change, -limits.max_turn_rate])
        self._upper = np.array([limits.cruise_speed + limits.max_speed_change, limits.max_turn_rate])

    # -- pieces of one iteration ---------------------------------------------------------------
    def cost(self, state, sequence, problem) -> float:
        """J_i of eq. (10) for a candidate sequence."""
        positions = rollout(state, sequence, self.limits, self.time_step)[:, :2]
        costs, _ = performance_and_gradient(
            problem.target_positions, positions, self.noise.range_information,
            self.noise.bearing_information, problem.others_c, problem.others_x, problem.others_y,
            self.standoff_radius, with_gradient=False)
        return float(costs.sum())

    def cost_and_gradient(self, state, sequence, problem):
        """J_i and dJ_i/du_l for every l, by the costate recursion of eqs. (19)-(23), (29)."""
        states = rollout(state, sequence, self.limits, self.time_step)
        positions = states[:, :2]
        headings = states[:, 2].tolist()
        speeds = states[:, 3].tolist()
        costs, grads = performance_and_gradient(
            problem.target_positions, positions, self.noise.range_information,
            self.noise.bearing_information, problem.others_c, problem.others_x, problem.others_y,
            self.standoff_radius)
        ts = self.time_step
        speed_decay = 1.0 - ts / self.limits.speed_time_constant
        turn_decay = 1.0 - ts / self.limits.turn_rate_time_constant
        speed_gain = ts / self.limits.speed_time_constant
        turn_gain = ts / self.limits.turn_rate_time_constant
        gx = grads[:, 0].tolist()
        gy = grads[:, 1].tolist()
        horizon = len(sequence)
        # lambda_{k+N} = dL_{k+N}/dx (eq. 19): only the position part is non-zero.
        lam_x, lam_y, lam_heading, lam_speed, lam_turn = gx[horizon], gy[horizon], 0.0, 0.0, 0.0
        gradient = np.empty((horizon, 2))
        for l in range(horizon - 1, -1, -1):
            gradient[l, 0] = speed_gain * lam_speed     # lambda_{l+1}^T df/du (eq. 29)
            gradient[l, 1] = turn_gain * lam_turn
            if l == 0:
                break
            # lambda_l = dL_l/dx_l + (df/dx_l)^T lambda_{l+1} (eqs. 20, 22, 23)
            heading, speed = headings[l], speeds[l]
            cos_h, sin_h = math.cos(heading), math.sin(heading)
            new_heading = lam_heading + ts * speed * (-sin_h * lam_x + cos_h * lam_y)
            new_speed = speed_decay * lam_speed + ts * (cos_h * lam_x + sin_h * lam_y)
            new_turn = turn_decay * lam_turn + ts * lam_heading
            lam_x += gx[l]
            lam_y += gy[l]
            lam_heading, lam_speed, lam_turn = new_heading, new_speed, new_turn
        return float(costs.sum()), gradient

    def search_direction(self, sequence: np.ndarray, gradient: np.ndarray) -> np.ndarray:
        """The per-command step direction of eqs. (31)-(34) (before multiplying by Delta)."""
        limits = self.limits
        inside_speed = limits.max_speed_change - np.abs(sequence[:, 0] - limits.cruise_speed) >= 0.0
        inside_turn = limits.max_turn_rate - np.abs(sequence[:, 1]) >= 0.0
        switch = np.column_stack([np.where(inside_speed, 1.0, -1.0), np.where(inside_turn, 1.0, -1.0)])
        modified = gradient * switch                                    # eq. (31)
        if self.settings.gradient_normalization:
            return self._eta * np.sign(modified)                         # eq. (34)
        scale = float(np.max(np.abs(modified)))
        return modified / scale if scale > 0.0 else modified            # eq. (28), scaled

    # -- the solve -----------------------------------------------------------------------------
    def solve(self, state: np.ndarray, warm_start: np.ndarray, problem) -> SolveResult:
        """Steps 3-7 of Algorithm 1 from the warm-start sequence."""
        settings = self.settings
        sequence = np.array(warm_start, dtype=float)
        cost, gradient = self.cost_and_gradient(state, sequence, problem)
        step_length = settings.initial_step
        iterations = accepted = 0
        while step_length >= settings.termination_step and iterations < settings.max_iterations:
            candidate = sequence - step_length * self.search_direction(sequence, gradient)
            candidate_cost = self.cost(state, candidate, problem)
            iterations += 1
            if candidate_cost < cost:
                sequence = candidate
                cost, gradient = self.cost_and_gradient(state, sequence, problem)
                accepted += 1
            else:
                step_length *= 0.5
        projected = np.clip(sequence, self._lower, self._upper)
        if not np.array_equal(projected, sequence):
            cost = self.cost(state, projected, problem)
        return SolveResult(projected, cost, iterations, accepted)


@dataclass
class PlanningProblem:
    """What one solve holds fixed: the extrapolated target and the neighbours' FIM terms."""

    target_positions: np.ndarray     # (N_r+1, 2)
    others_c: np.ndarray             # (N_r+1,)
    others_x: np.ndarray
    others_y: np.ndarray

    @classmethod
    def build(cls, target_positions: np.ndarray, neighbour_positions: list[np.ndarray],
              neighbour_noises: list[RadarNoise]) -> "PlanningProblem":
        """Sum the neighbours' closed-form FIM terms at the extrapolated target (Step 3)."""
        steps = len(target_positions)
        others = np.zeros((3, steps))
        for positions, noise in zip(neighbour_positions, neighbour_noises):
            c, x, y = fim_terms(target_positions, positions, noise.range_information,
                                noise.bearing_information)
            others += (c, x, y)
        return cls(np.asarray(target_positions, float), others[0], others[1], others[2])
