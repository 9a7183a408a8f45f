"""Fisher information of range-bearing radars and the paper's performance function.

For one radar with range information a = 1/sigma_rho^2 and bearing information b = 1/sigma_beta^2 at
range rho and bearing beta, the FIM of eq. (7), M = H^T R^-1 H, has the closed form

    M = c I + s K(2 beta),   c = (a + b/rho^2)/2,   s = (a - b/rho^2)/2,
    K(theta) = [[cos theta, sin theta], [sin theta, -cos theta]],

so the team FIM is  sum_j M_j = C I + [[X, Y], [Y, -X]]  with C = sum c_j, X + iY = sum s_j e^{2i beta_j}
and  det(sum_j M_j) = C^2 - X^2 - Y^2.  A single radar has det M = a b / rho^2. These 2x2 identities
make the performance function of eqs. (8)-(10) and its gradients eqs. (24)-(27) cheap and exact;
the tests check them against H^T R^-1 H and finite differences.
"""
from __future__ import annotations

import numpy as np


def fim_terms(target_positions: np.ndarray, uav_positions: np.ndarray,
              range_information, bearing_information):
    """(c, s cos 2beta, s sin 2beta) per radar (broadcast over leading axes).

    ``target_positions`` and ``uav_positions`` have shape ``(..., 2)``.
    """
    d = np.asarray(target_positions, dtype=float) - np.asarray(uav_positions, dtype=float)
    rho2 = d[..., 0] ** 2 + d[..., 1] ** 2
    bearing_term = bearing_information / rho2
    c = 0.5 * (range_information + bearing_term)
    s = 0.5 * (range_information - bearing_term)
    # cos 2beta = (dx^2 - dy^2)/rho^2, sin 2beta = 2 dx dy / rho^2
    cos2 = (d[..., 0] ** 2 - d[..., 1] ** 2) / rho2
    sin2 = 2.0 * d[..., 0] * d[..., 1] / rho2
    return c, s * cos2, s * sin2


def fim(target_position, uav_position, range_information: float,
        bearing_information: float) -> np.ndarray:
    """M = H^T R^-1 H of eq. (7) for one radar (2x2)."""
    c, x, y = fim_terms(target_position, uav_position, range_information, bearing_information)
    return np.array([[c + x, y], [y, c - x]])


def team_fim(target_position, uav_positions, range_information, bearing_information) -> np.ndarray:
    """sum_j M_j for radars at ``uav_positions`` (shape ``(n, 2)``)."""
    c, x, y = fim_terms(target_position, uav_positions, np.asarray(range_information),
                        np.asarray(bearing_information))
    c, x, y = np.sum(c), np.sum(x), np.sum(y)
    return np.array([[c + x, y], [y, c - x]])


def crlb_trace(target_position, uav_positions, range_information, bearing_information) -> float:
    """trace((sum_j M_j)^-1): the position CRLB (m^2) of the team at the given target position."""
    c, x, y = fim_terms(target_position, uav_positions, np.asarray(range_information),
                        np.asarray(bearing_information))
    c, x, y = np.sum(c), np.sum(x), np.sum(y)
    return float(2.0 * c / (c * c - x * x - y * y))


def geometry_residual(target_position, uav_positions) -> float:
    """|sum_i exp(2j beta_i)| / N: zero for the optimal arrangement of equal radars at equal ranges."""
    d = np.asarray(target_position, dtype=float) - np.asarray(uav_positions, dtype=float)
    bearings = np.arctan2(-d[..., 1], -d[..., 0])
    return float(np.abs(np.exp(2j * bearings).sum()) / len(bearings))


def performance_and_gradient(target_positions: np.ndarray, own_positions: np.ndarray,
                             own_range_information: float, own_bearing_information: float,
                             others_c: np.ndarray, others_x: np.ndarray, others_y: np.ndarray,
                             standoff_radius: float, with_gradient: bool = True):
    """Stage costs L_l of eqs. (8)-(9) and dL_l/d(own position) of eqs. (24) and (27).

    ``target_positions`` and ``own_positions``: shape ``(n_steps, 2)``; ``others_*``: the summed
    closed-form FIM terms of the other UAVs at each step (shape ``(n_steps,)``).
    Outside the standoff circle L = -det(sum_j M_j); inside, L = +det(M_i) = a b / rho^2.
    Returns ``(costs, gradients)`` with gradients of shape ``(n_steps, 2)`` (or None).
    """
    a = own_range_information
    b = own_bearing_information
    d = target_positions - own_positions            # target minus UAV
    dx, dy = d[:, 0], d[:, 1]
    rho2 = dx * dx + dy * dy
    rho = np.sqrt(rho2)
    inv_rho2 = 1.0 / rho2
    cos2 = (dx * dx - dy * dy) * inv_rho2
    sin2 = 2.0 * dx * dy * inv_rho2
    c = 0.5 * (a + b * inv_rho2)
    s = 0.5 * (a - b * inv_rho2)
    big_c = others_c + c
    big_x = others_x + s * cos2
    big_y = others_y + s * sin2
    det_team = big_c * big_c - big_x * big_x - big_y * big_y
    det_own = a * b * inv_rho2
    outside = rho >= standoff_radius
    costs = np.where(outside, -det_team, det_own)
    if not with_gradient:
        return costs, None
    # Derivatives with respect to the UAV position p (d = p_t - p):
    # d rho/dp = -d/rho; d beta/dp = -(-dy, dx)/rho^2; d(1/rho^2)/dp = 2 d / rho^4.
    inv_rho4 = inv_rho2 * inv_rho2
    d_inv_rho2 = 2.0 * d * inv_rho4[:, None]                           # (n, 2)
    dc = 0.5 * b * d_inv_rho2
    ds = -0.5 * b * d_inv_rho2
    perp = np.stack([-dy, dx], axis=1) * inv_rho2[:, None]            # d beta / d(p_t - p)
    dbeta = -perp
    dcos2 = -2.0 * sin2[:, None] * dbeta
    dsin2 = 2.0 * cos2[:, None] * dbeta
    dx_term = ds * cos2[:, None] + s[:, None] * dcos2
    dy_term = ds * sin2[:, None] + s[:, None] * dsin2
    grad_team = 2.0 * (big_c[:, None] * dc - big_x[:, None] * dx_term - big_y[:, None] * dy_term)
    grad_own = a * b * d_inv_rho2
    gradients = np.where(outside[:, None], -grad_team, grad_own)
    return costs, gradients
