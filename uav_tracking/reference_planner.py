"""Row (b) of ``uav-tracking bench``: a plain implementation of the paper's Algorithm 1.

One horizon step at a time: the FIM as H^T R^-1 H with ``np.linalg``, eqs. (24)/(27) with vec
and d vec(H)/dx, the costate recursion with the 5x5 Jacobians of eq. (23). It must reach the same
iterates as :class:`~uav_tracking.core.planner.ObservationPlanner` on the same instance
(:class:`uav_tracking.benchmark.Instance`), which is what test_bench checks.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .core.kinematics import command_jacobian, state_jacobian, step as uav_step
from .core.radar import measurement_jacobian

if TYPE_CHECKING:
    from .benchmark import Instance


def _dvec_h_dp(target, position):
    """d vec(H)/d p (4x2) for H = dh/dx_t of eq. (25) (with the erratum), vec column-stacked."""
    dx, dy = target[0] - position[0], target[1] - position[1]
    rho2 = dx * dx + dy * dy
    rho3, rho4 = rho2 ** 1.5, rho2 * rho2
    d_dd = np.array([                       # rows: H11, H21, H12, H22; columns: d/d(dx), d/d(dy)
        [dy * dy / rho3, -dx * dy / rho3],
        [2 * dx * dy / rho4, (dy * dy - dx * dx) / rho4],
        [-dx * dy / rho3, dx * dx / rho3],
        [(dy * dy - dx * dx) / rho4, -2 * dx * dy / rho4],
    ])
    return -d_dd                            # d = p_t - p


def reference_cost_and_gradient(planner, state, sequence, target_positions, neighbour_positions,
                                neighbour_noises, with_gradient=True):
    """J (eq. 10) and dJ/du (eqs. 19-24, 27, 29), one horizon step at a time."""
    limits, ts, rd = planner.limits, planner.time_step, planner.standoff_radius
    r_inv = np.linalg.inv(planner.noise.covariance)
    states = [np.array(state, float)]
    for command in sequence:
        states.append(uav_step(states[-1], command, limits, ts))
    costs, dl_dx = [], []
    for l, own in enumerate(states):
        target = target_positions[l]
        h_own = measurement_jacobian(target, own[:2])
        m_own = h_own.T @ r_inv @ h_own
        grad = np.zeros(5)
        if np.linalg.norm(target - own[:2]) >= rd:
            total = m_own.copy()
            for positions, noise in zip(neighbour_positions, neighbour_noises):
                h = measurement_jacobian(target, positions[l])
                total += h.T @ np.linalg.inv(noise.covariance) @ h
            det = np.linalg.det(total)
            costs.append(-det)
            if with_gradient:
                weight = (r_inv @ h_own @ np.linalg.inv(total)).flatten(order="F")
                grad[:2] = -2.0 * det * weight @ _dvec_h_dp(target, own[:2])        # eq. (24)
        else:
            det = np.linalg.det(m_own)
            costs.append(det)
            if with_gradient:
                weight = (r_inv @ h_own @ np.linalg.inv(m_own)).flatten(order="F")
                grad[:2] = 2.0 * det * weight @ _dvec_h_dp(target, own[:2])         # eq. (27)
        dl_dx.append(grad)
    total_cost = float(np.sum(costs))
    if not with_gradient:
        return total_cost, None
    horizon = len(sequence)
    b = command_jacobian(limits, ts)
    lam = dl_dx[horizon]                                                         # eq. (19)
    gradient = np.zeros((horizon, 2))
    for l in range(horizon - 1, -1, -1):
        gradient[l] = lam @ b                                                    # eq. (29)
        if l > 0:
            lam = dl_dx[l] + lam @ state_jacobian(states[l], limits, ts)         # eqs. (20), (22)
    return total_cost, gradient


def reference_solve(planner, instance: Instance):
    """Algorithm 1, sequentially: (sequence, cost, iterations)."""
    settings = planner.settings
    args = (instance.problem.target_positions, instance.neighbour_positions, instance.neighbour_noises)
    sequence = instance.warm_start.copy()
    cost, gradient = reference_cost_and_gradient(planner, instance.state, sequence, *args)
    step_length, iterations = settings.initial_step, 0
    while step_length >= settings.termination_step and iterations < settings.max_iterations:
        candidate = sequence - step_length * planner.search_direction(sequence, gradient)
        candidate_cost, _ = reference_cost_and_gradient(planner, instance.state, candidate, *args,
                                                        with_gradient=False)
        iterations += 1
        if candidate_cost < cost:
            sequence = candidate
            cost, gradient = reference_cost_and_gradient(planner, instance.state, sequence, *args)
        else:
            step_length *= 0.5
    projected = np.clip(sequence, planner._lower, planner._upper)
    if not np.array_equal(projected, sequence):
        cost, _ = reference_cost_and_gradient(planner, instance.state, projected, *args, with_gradient=False)
    return projected, cost, iterations
