"""Optional compiled kernel of the planner's solve (numba), used when numba is installed.

It runs the same Algorithm 1 as :meth:`~uav_tracking.core.planner.ObservationPlanner.solve`:
the same closed-form 2x2 FIM terms (eqs. 7-9, 24, 27), the costate recursion (eqs. 19-23, 29),
the sign switch (31)-(33), the normalised step (34) and the step halving of section 4.2, one
candidate at a time. Only the order of floating-point sums differs from the numpy version, which
stays the reference: the tests require the same iterations and the same objective to 1e-9 on
captured instances. Compiled once per machine (cached under ``__pycache__``).
"""
from __future__ import annotations

import math

import numpy as np

try:
    from numba import njit
except ImportError:          # pragma: no cover - exercised where numba is absent
    njit = None

AVAILABLE = njit is not None


def _rollout(state, sequence, ts, speed_gain, turn_gain):
    """Positions, headings and speeds over the horizon under eq. (1)."""
    horizon = sequence.shape[0]
    xs = np.empty(horizon + 1)
    ys = np.empty(horizon + 1)
    headings = np.empty(horizon + 1)
    speeds = np.empty(horizon + 1)
    x, y, heading, speed, turn = state[0], state[1], state[2], state[3], state[4]
    for l in range(horizon + 1):
        xs[l], ys[l], headings[l], speeds[l] = x, y, heading, speed
        if l < horizon:
            nx = x + ts * speed * math.cos(heading)
            ny = y + ts * speed * math.sin(heading)
            heading = heading + ts * turn
            speed = speed + speed_gain * (sequence[l, 0] - speed)
            turn = turn + turn_gain * (sequence[l, 1] - turn)
            x, y = nx, ny
    return xs, ys, headings, speeds


def keeps_apart(candidate_closest, current_closest, min_separation):
    """The separation rule of the standoff-geometry option: a step may not bring the closest
    approach below ``min_separation``, nor lower it further once below (scalars or arrays)."""
    return (candidate_closest >= min_separation) | (candidate_closest >= current_closest)


def _closest(xs, ys, neighbours):
    """Smallest distance over the horizon to a neighbour's predicted position (inf without any)."""
    closest = math.inf
    for j in range(neighbours.shape[0]):
        for l in range(xs.shape[0]):
            closest = min(closest, math.hypot(xs[l] - neighbours[j, l, 0], ys[l] - neighbours[j, l, 1]))
    return closest


def _evaluate(state, sequence, targets, others_c, others_x, others_y, a, b, rd2, ts,
              speed_gain, turn_gain, want_gradient, gradient, neighbours):
    """J_i of eq. (10), its gradient (costate, eqs. 19-23, 29) and the closest approach."""
    horizon = sequence.shape[0]
    xs, ys, headings, speeds = _rollout(state, sequence, ts, speed_gain, turn_gain)
    total = 0.0
    gx = np.zeros(horizon + 1)
    gy = np.zeros(horizon + 1)
    for l in range(horizon + 1):
        dx = targets[l, 0] - xs[l]
        dy = targets[l, 1] - ys[l]
        rho2 = dx * dx + dy * dy
        inv = 1.0 / rho2
        cos2 = (dx * dx - dy * dy) * inv
        sin2 = 2.0 * dx * dy * inv
        bearing_term = b * inv
        s = 0.5 * (a - bearing_term)
        big_c = others_c[l] + 0.5 * (a + bearing_term)
        big_x = others_x[l] + s * cos2
        big_y = others_y[l] + s * sin2
        k = bearing_term * inv
        if rho2 >= rd2:
            total += big_x * big_x + big_y * big_y - big_c * big_c
            if want_gradient:
                radial = 2.0 * k * (big_c + big_x * cos2 + big_y * sin2)
                tangential = 4.0 * s * inv * (big_x * sin2 - big_y * cos2)
                gx[l] = -(radial * dx + tangential * dy)
                gy[l] = -(radial * dy - tangential * dx)
        else:
            total += a * bearing_term
            if want_gradient:
                gx[l] = 2.0 * a * k * dx
                gy[l] = 2.0 * a * k * dy
    if want_gradient:
        lam_x, lam_y, lam_heading, lam_speed, lam_turn = gx[horizon], gy[horizon], 0.0, 0.0, 0.0
        speed_decay = 1.0 - speed_gain
        turn_decay = 1.0 - turn_gain
        for l in range(horizon - 1, -1, -1):
            gradient[l, 0] = speed_gain * lam_speed
            gradient[l, 1] = turn_gain * lam_turn
            if l == 0:
                break
            cos_h = math.cos(headings[l])
            sin_h = math.sin(headings[l])
            new_heading = lam_heading + ts * speeds[l] * (cos_h * lam_y - sin_h * lam_x)
            new_speed = speed_decay * lam_speed + ts * (cos_h * lam_x + sin_h * lam_y)
            new_turn = turn_decay * lam_turn + ts * lam_heading
            lam_x += gx[l]
            lam_y += gy[l]
            lam_heading, lam_speed, lam_turn = new_heading, new_speed, new_turn
    return total, _closest(xs, ys, neighbours)


def _solve(state, warm, targets, others_c, others_x, others_y, a, b, rd2, ts, speed_gain, turn_gain,
           cruise, max_change, max_turn, normalised, initial_step, termination_step, max_iterations,
           neighbours, min_separation):
    horizon = warm.shape[0]
    sequence = warm.copy()
    gradient = np.empty((horizon, 2))
    candidate = np.empty((horizon, 2))
    cost, closest = _evaluate(state, sequence, targets, others_c, others_x, others_y, a, b, rd2, ts,
                              speed_gain, turn_gain, True, gradient, neighbours)
    eta_speed = max_change / max_turn
    step_length = initial_step
    iterations = 0
    accepted = 0
    while step_length >= termination_step and iterations < max_iterations:
        scale = 1.0
        if not normalised:
            scale = 0.0
            for l in range(horizon):
                scale = max(scale, abs(gradient[l, 0]), abs(gradient[l, 1]))
            if scale == 0.0:
                scale = 1.0
        for l in range(horizon):
            switch_v = 1.0 if max_change - abs(sequence[l, 0] - cruise) >= 0.0 else -1.0
            switch_w = 1.0 if max_turn - abs(sequence[l, 1]) >= 0.0 else -1.0
            gv = gradient[l, 0] * switch_v
            gw = gradient[l, 1] * switch_w
            if normalised:
                dv = eta_speed * (1.0 if gv > 0.0 else (-1.0 if gv < 0.0 else 0.0))
                dw = 1.0 if gw > 0.0 else (-1.0 if gw < 0.0 else 0.0)
            else:
                dv = gv / scale
                dw = gw / scale
            candidate[l, 0] = sequence[l, 0] - step_length * dv
            candidate[l, 1] = sequence[l, 1] - step_length * dw
        candidate_cost, candidate_closest = _evaluate(state, candidate, targets, others_c, others_x, others_y,
                                                      a, b, rd2, ts, speed_gain, turn_gain, False, gradient,
                                                      neighbours)
        iterations += 1
        if candidate_cost < cost and _keeps_apart(candidate_closest, closest, min_separation):
            sequence[:, :] = candidate
            cost, closest = _evaluate(state, sequence, targets, others_c, others_x, others_y, a, b, rd2, ts,
                                      speed_gain, turn_gain, True, gradient, neighbours)
            accepted += 1
        else:
            step_length *= 0.5
    return sequence, cost, iterations, accepted


def _geometry_evaluate(state, sequence, targets, others_re, others_im, weight, ts, speed_gain, turn_gain,
                       want_gradient, gradient, neighbours):
    """sum_l |Z_l|^2, its gradient with respect to the speed commands (geometry pass), and the
    closest approach to a neighbour's predicted position over the horizon."""
    horizon = sequence.shape[0]
    xs, ys, headings, speeds = _rollout(state, sequence, ts, speed_gain, turn_gain)
    closest = _closest(xs, ys, neighbours)
    total = 0.0
    gx = np.zeros(horizon + 1)
    gy = np.zeros(horizon + 1)
    for l in range(horizon + 1):
        dx = targets[l, 0] - xs[l]
        dy = targets[l, 1] - ys[l]
        rho2 = dx * dx + dy * dy
        e_re = (dx * dx - dy * dy) / rho2
        e_im = 2.0 * dx * dy / rho2
        z_re = others_re[l] + weight * e_re
        z_im = others_im[l] + weight * e_im
        total += z_re * z_re + z_im * z_im
        if want_gradient:
            k = -4.0 * weight * (z_re * e_im - z_im * e_re) / rho2
            gx[l] = k * dy
            gy[l] = -k * dx
    if want_gradient:
        lam_x, lam_y, lam_speed = gx[horizon], gy[horizon], 0.0
        speed_decay = 1.0 - speed_gain
        for l in range(horizon - 1, -1, -1):
            gradient[l] = speed_gain * lam_speed
            if l == 0:
                break
            cos_h = math.cos(headings[l])
            sin_h = math.sin(headings[l])
            lam_speed = speed_decay * lam_speed + ts * (cos_h * lam_x + sin_h * lam_y)
            lam_x += gx[l]
            lam_y += gy[l]
    return total, closest


def _geometry_solve(state, start, targets, others_re, others_im, weight, ts, speed_gain, turn_gain,
                    lower, upper, eta_speed, initial_step, termination_step, max_iterations, good_enough,
                    neighbours, min_separation):
    horizon = start.shape[0]
    sequence = start.copy()
    gradient = np.empty(horizon)
    candidate = np.empty((horizon, 2))
    cost, closest = _geometry_evaluate(state, sequence, targets, others_re, others_im, weight, ts, speed_gain,
                                       turn_gain, True, gradient, neighbours)
    step_length = initial_step
    iterations = 0
    accepted = 0
    while step_length >= termination_step and iterations < max_iterations and cost > good_enough:
        for l in range(horizon):
            g = gradient[l]
            direction = 1.0 if g > 0.0 else (-1.0 if g < 0.0 else 0.0)
            candidate[l, 0] = min(max(sequence[l, 0] - step_length * eta_speed * direction, lower), upper)
            candidate[l, 1] = sequence[l, 1]
        candidate_cost, candidate_closest = _geometry_evaluate(
            state, candidate, targets, others_re, others_im, weight, ts, speed_gain, turn_gain, False,
            gradient, neighbours)
        iterations += 1
        if candidate_cost < cost and _keeps_apart(candidate_closest, closest, min_separation):
            sequence[:, :] = candidate
            cost, closest = _geometry_evaluate(state, sequence, targets, others_re, others_im, weight, ts,
                                               speed_gain, turn_gain, True, gradient, neighbours)
            accepted += 1
        else:
            step_length *= 0.5
    return sequence, cost, iterations, accepted


_keeps_apart = keeps_apart     # the kernels' copy (compiled below); planner.py uses the Python one

if AVAILABLE:
    _keeps_apart = njit(cache=True, fastmath=False)(keeps_apart)
    _rollout = njit(cache=True, fastmath=False)(_rollout)
    _evaluate = njit(cache=True, fastmath=False)(_evaluate)
    _closest = njit(cache=True, fastmath=False)(_closest)
    solve_kernel = njit(cache=True, fastmath=False)(_solve)
    _geometry_evaluate = njit(cache=True, fastmath=False)(_geometry_evaluate)
    geometry_kernel = njit(cache=True, fastmath=False)(_geometry_solve)
else:                        # pragma: no cover
    solve_kernel = geometry_kernel = None

_warm = False


def warm_up() -> None:
    """Compile (or load from the cache) once per process, so no planning step pays for it."""
    global _warm
    if _warm or not AVAILABLE:
        return
    horizon = 2
    targets = np.array([[1000.0, 0.0]] * (horizon + 1))
    zeros = np.zeros(horizon + 1)
    solve_kernel(np.array([0.0, 0.0, 0.0, 20.0, 0.0]), np.array([[20.0, 0.0]] * horizon), targets, zeros,
                 zeros, zeros, 1.0, 1.0, 250000.0, 0.5, 0.5, 1.0, 20.0, 5.0, 0.5, True, 0.02, 0.001, 10,
                 np.zeros((0, horizon + 1, 2)), 0.0)
    geometry_kernel(np.array([0.0, 0.0, 0.0, 20.0, 0.0]), np.array([[20.0, 0.0]] * horizon), targets, zeros,
                    zeros, -0.005, 0.5, 0.5, 1.0, 15.0, 25.0, 10.0, 0.02, 0.001, 10, 0.0,
                    np.zeros((1, horizon + 1, 2)), 100.0)
    _warm = True
