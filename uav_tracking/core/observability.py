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

    ``own_positions``: shape ``(..., n_steps, 2)`` (leading axes: a batch of candidate paths);
    ``target_positions``: ``(n_steps, 2)``; ``others_*``: the summed closed-form FIM terms of the
    other UAVs at each step, ``(n_steps,)``.
    Outside the standoff circle L = -det(sum_j M_j); inside, L = +det(M_i) = a b / rho^2.
    Returns ``(costs (..., n_steps), gradients (..., n_steps, 2) or None)``.
    """
    a = own_range_information
    b = own_bearing_information
    dx = target_positions[:, 0] - own_positions[..., 0]            # target minus UAV
    dy = target_positions[:, 1] - own_positions[..., 1]
    dx2, dy2 = dx * dx, dy * dy
    rho2 = dx2 + dy2
    inv_rho2 = 1.0 / rho2
    cos2 = (dx2 - dy2) * inv_rho2
    sin2 = 2.0 * dx * dy * inv_rho2
    bearing_term = b * inv_rho2
    s = 0.5 * (a - bearing_term)
    big_c = others_c + 0.5 * (a + bearing_term)
    big_x = others_x + s * cos2
    big_y = others_y + s * sin2
    outside = rho2 >= standoff_radius * standoff_radius
    det_own = a * bearing_term
    costs = np.where(outside, big_y * big_y + big_x * big_x - big_c * big_c, det_own)
    if not with_gradient:
        return costs, None
    # With respect to the UAV position p (d = p_t - p): d(1/rho^2)/dp = 2 d / rho^4,
    # d(2 beta)/dp = 2 (dy, -dx) / rho^2, so dc/dp = -ds/dp = b d / rho^4 and
    # d(s cos 2beta)/dp = ds cos2 - s sin2 d(2beta), d(s sin 2beta)/dp = ds sin2 + s cos2 d(2beta).
    k = b * inv_rho2 * inv_rho2                                     # b / rho^4
    two_s = 2.0 * s * inv_rho2
    # d(det_team)/dp = 2 (C dc - X dX - Y dY), with dc = k d and
    # dX = -k d cos2 - two_s sin2 (dy, -dx), dY = -k d sin2 + two_s cos2 (dy, -dx)
    radial = 2.0 * k * (big_c + big_x * cos2 + big_y * sin2)        # coefficient of d
    tangential = 2.0 * two_s * (big_x * sin2 - big_y * cos2)        # coefficient of (dy, -dx)
    grad_team_x = radial * dx + tangential * dy
    grad_team_y = radial * dy - tangential * dx
    grad_own = 2.0 * a * k
    gradients = np.stack([np.where(outside, -grad_team_x, grad_own * dx),
                          np.where(outside, -grad_team_y, grad_own * dy)], axis=-1)
    return costs, gradients


def standoff_terms(range_information, bearing_information, standoff_radius):
    """s_j(r_d) = (a_j - b_j / r_d^2) / 2: the weight of a radar in the team FIM at the standoff range.

    At fixed ranges r_d, det(sum_j M_j) = C^2 - |sum_j s_j e^{2i beta_j}|^2 with C constant, so the
    information-optimal arrangement is any with sum_j s_j e^{2i beta_j} = 0: for equal radars the
    bearings spread evenly over 180 deg; for unequal ones each UAV weighs by its own s_j.
    """
    return 0.5 * (np.asarray(range_information) - np.asarray(bearing_information) / standoff_radius ** 2)


def geometry_cost_and_gradient(target_positions, own_positions, own_weight, others_z, with_gradient=True):
    """L_l = |Z_l|^2, Z_l = others_z_l + s e^{2i beta_l}: minus det of the team FIM at the standoff
    range, up to its constant C^2 (a function of the bearings only), and dL_l/d(own position).

    With d = p_t - p: e^{2i beta} = d / conj(d), d(2 beta)/dp = 2 (dy, -dx) / rho^2, so
    dL/dp = -4 s Im(conj(Z) e^{2i beta}) (dy, -dx) / rho^2. Batched over leading axes like
    :func:`performance_and_gradient`.
    """
    dx = target_positions[:, 0] - own_positions[..., 0]
    dy = target_positions[:, 1] - own_positions[..., 1]
    rho2 = dx * dx + dy * dy
    e2 = ((dx * dx - dy * dy) + 2j * dx * dy) / rho2
    z = others_z + own_weight * e2
    costs = (z.real * z.real + z.imag * z.imag)
    if not with_gradient:
        return costs, None
    k = -4.0 * own_weight * (z.real * e2.imag - z.imag * e2.real) / rho2      # Im(conj(z) e2) = zr e2i - zi e2r
    return costs, np.stack([k * dy, -k * dx], axis=-1)
