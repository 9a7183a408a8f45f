"""Fusing neighbours' estimates that may disagree (beyond the paper's information fusion, eq. 5-6).

- :func:`gate_threshold`: the chi-square gate of these tests and of the tracker's validation gate;
- :func:`consistent_estimates`: which of the estimates a UAV holds agree with each other (a
  chi-square gate on position differences), so that a track started on clutter is fused by
  nobody;
- :func:`covariance_intersection`: the fusion that stays consistent whatever the correlation
  between the estimates (Julier and Uhlmann 1997).

All three are re-exported by :mod:`.tracking`, where they were first.
"""
from __future__ import annotations

import functools
import math

import numpy as np

from .compiled import NOT_COMPILED, estimation as _compiled
from .motion_models import index_selectors


@functools.lru_cache(maxsize=64)
def gate_threshold(probability: float, dof: int = 2) -> float:
    """gamma with P(chi2_dof <= gamma) = probability; +inf for probability 1 (no gate).

    For two degrees of freedom the chi-square quantile has the closed form -2 ln(1 - P).
    Cached: every fusion asks it of the same probability.
    """
    if probability >= 1.0:
        return math.inf
    if dof == 2:
        return -2.0 * math.log1p(-probability)
    from scipy.stats import chi2

    return float(chi2.ppf(probability, dof))


@functools.lru_cache(maxsize=64)
def _pairs(n: int) -> tuple:
    """(a, b) index arrays of the pairs a < b of n estimates (read-only)."""
    first, second = np.triu_indices(n, 1)
    first.flags.writeable = second.flags.writeable = False
    return first, second


def consistent_estimates(estimates, gate_probability: float, position_index) -> list:
    """The estimates fit to fuse: those that agree with each other.

    Two estimates agree when their positions pass d^T (P_a + P_b)^-1 d <= chi2_2(P_G) (d the
    position difference, P the position covariances). A tentative estimate is kept only if it
    agrees with another one: one UAV's first detection is confirmed by a neighbour's, so a team
    that sees the target at once fuses at once, while a lone outlier is fused by nobody. If the
    confirmed ones do not all agree (a track started on clutter), the anchor is the estimate that
    agrees with the most others, then the most certain (smallest det of its position covariance),
    then the first (this UAV's own); only the estimates that agree with it are kept. Every runner
    applies the same rule to the same estimates, so it is deterministic.
    """
    if len(estimates) < 2 and not any(e.tentative for e in estimates):
        return list(estimates)
    gamma = gate_threshold(gate_probability)
    n = len(estimates)
    agree = None
    # Every pair at once (a team of 20 holds 190 pairs): one batched solve, one LAPACK call per pair.
    first, second = _pairs(n)
    stamps = [e.stamp for e in estimates]
    compiled = False
    if stamps.count(stamps[0]) != n:                # estimates of different times are never compared
        stamps = np.array(stamps)
        same = stamps[first] == stamps[second]
        first, second = first[same], second[same]
    elif _compiled is not None:
        try:
            agree = _compiled.position_agreement(np.array([e.mean for e in estimates]),
                                                 np.array([e.covariance for e in estimates]),
                                                 position_index[0], position_index[1], gamma)
            compiled = True
        except NOT_COMPILED:
            pass
    if agree is None:
        agree = np.eye(n, dtype=bool)
    if first.size and not compiled:
        index, block = index_selectors(tuple(position_index))
        positions = np.array([e.mean for e in estimates])[:, index]
        covariances = np.array([e.covariance for e in estimates])[:, block[0], block[1]]
        differences = positions[first] - positions[second]
        solved = np.linalg.solve(covariances[first] + covariances[second], differences[..., None])[..., 0]
        agree[first, second] = agree[second, first] = np.einsum("ij,ij->i", differences, solved) <= gamma
    # (np.count_nonzero: what .sum() and .all() say of these small bool arrays, without a ufunc reduction)
    tentative = [e.tentative for e in estimates]
    if np.count_nonzero(agree) == n * n and not any(tentative):
        return list(estimates)          # the common case: all confirmed, all agree (what follows says so too)
    usable = [k for k in range(n) if not tentative[k] or np.count_nonzero(agree[k]) > 1]
    confirmed = [k for k in usable if not tentative[k]]
    among = agree if len(usable) == n else agree[np.ix_(usable, usable)]
    if np.count_nonzero(among) == among.size:
        return [estimates[k] for k in usable]

    block = index_selectors(tuple(position_index))[1]

    def certainty(k):
        return float(np.linalg.det(estimates[k].covariance[block]))

    pool = confirmed or usable
    anchor = min(pool, key=lambda k: (-int(agree[k, usable].sum()), certainty(k), k))
    return [estimates[k] for k in usable if agree[anchor, k]]


def covariance_intersection(means, covariances, criterion: str = "determinant"):
    """Covariance intersection of n estimates: P^-1 = sum w_i P_i^-1, x = P sum w_i P_i^-1 x_i,
    with weights w on the simplex minimising det(P) or trace(P) (Julier and Uhlmann 1997).

    Consistent whatever the (unknown) correlation between the estimates. Returns (x, P, w).
    For two estimates the weight is found by a bounded scalar search; for more, by Nelder-Mead
    on a softmax parametrisation started from equal weights (deterministic).
    """
    from scipy.optimize import minimize, minimize_scalar

    means = [np.asarray(m, dtype=float) for m in means]
    informations = [np.linalg.inv(np.asarray(c, dtype=float)) for c in covariances]
    n = len(means)

    def combine(weights):
        information = sum(w * inverse for w, inverse in zip(weights, informations))
        return information

    def cost(weights):
        information = combine(weights)
        if criterion == "trace":
            return float(np.trace(np.linalg.inv(information)))
        sign, logdet = np.linalg.slogdet(information)
        return -logdet if sign > 0 else math.inf

    if n == 1:
        weights = np.ones(1)
    elif n == 2:
        found = minimize_scalar(lambda w: cost((w, 1.0 - w)), bounds=(0.0, 1.0), method="bounded",
                                options={"xatol": 1e-9})
        w = float(found.x)
        # The optimum may sit on the boundary: compare with the two single estimates.
        candidates = [(cost((w, 1.0 - w)), w), (cost((1.0, 0.0)), 1.0), (cost((0.0, 1.0)), 0.0)]
        weights = np.array([min(candidates)[1], 1.0 - min(candidates)[1]])
    else:
        def softmax(z):
            e = np.exp(z - np.max(z))
            return e / np.sum(e)

        found = minimize(lambda z: cost(softmax(np.concatenate([[0.0], z]))), np.zeros(n - 1),
                         method="Nelder-Mead", options={"xatol": 1e-8, "fatol": 1e-12, "maxiter": 2000})
        weights = softmax(np.concatenate([[0.0], found.x]))
    information = combine(weights)
    covariance = np.linalg.inv(information)
    covariance = 0.5 * (covariance + covariance.T)
    vector = sum(w * inverse @ m for w, inverse, m in zip(weights, informations, means))
    return covariance @ vector, covariance, weights
