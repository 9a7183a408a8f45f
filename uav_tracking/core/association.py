"""The validation gate's and the PDA filter's arithmetic for :class:`~.tracking.Tracker`: wrapped
innovations, Mahalanobis distances, the PDA weights and update (Bar-Shalom and Li). The tracker
re-exports them, where they were first."""
from __future__ import annotations

import math

import numpy as np

from .compiled import NOT_COMPILED, estimation as _compiled
from .estimation import innovation_covariance, kalman_update


def wrapped_innovations(detections: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """z_i - h(x) for each detection (rows), the bearing wrapped to (-pi, pi]."""
    innovations = np.asarray(detections, dtype=float) - predicted
    innovations[:, 1] = np.arctan2(np.sin(innovations[:, 1]), np.cos(innovations[:, 1]))
    return innovations


def mahalanobis_squared(innovations: np.ndarray, innovation_covariance: np.ndarray) -> np.ndarray:
    """nu_i^T S^-1 nu_i for each row nu_i."""
    if _compiled is not None:
        try:
            return _compiled.mahalanobis_squared(innovations, innovation_covariance)
        except np.linalg.LinAlgError:
            raise
        except NOT_COMPILED:
            pass
    solved = np.linalg.solve(innovation_covariance, innovations.T)
    return np.einsum("ij,ji->i", innovations, solved)


def pda_weights(distances_squared: np.ndarray, innovation_covariance: np.ndarray,
                detection_probability: float, gate_probability: float,
                clutter_density: float) -> tuple[float, np.ndarray]:
    """(beta_0, beta_i) of the PDA filter for the gated detections.

    beta_i is proportional to P_D N(nu_i; 0, S) and beta_0 (no detection is the target's) to
    lambda (1 - P_D P_G), lambda being the clutter density in measurement space (per m and rad);
    they sum to one. Bar-Shalom, Daum and Huang, "The probabilistic data association filter",
    IEEE Control Systems 2009, eqs. (35)-(37) (the parametric form).
    """
    normaliser = 2.0 * math.pi * math.sqrt(np.linalg.det(innovation_covariance))
    likelihoods = detection_probability * np.exp(-0.5 * distances_squared) / normaliser
    missed = clutter_density * (1.0 - detection_probability * gate_probability)
    total = missed + float(np.sum(likelihoods))
    if total <= 0.0:                       # no clutter and P_D P_G = 1 with nothing gated
        return 1.0, np.zeros_like(likelihoods)
    return missed / total, likelihoods / total


def pda_update(mean, covariance, innovations, jacobian, noise_covariance, beta_0, betas):
    """PDA state update: x+ = x + K sum beta_i nu_i and
    P+ = beta_0 P + (1 - beta_0) P_c + K (sum beta_i nu_i nu_i^T - nu nu^T) K^T,
    P_c the Joseph-form updated covariance of :func:`~.estimation.kalman_update`."""
    combined = betas @ innovations
    updated_mean, updated_cov = kalman_update(mean, covariance, combined, jacobian, noise_covariance)
    s = innovation_covariance(covariance, jacobian, noise_covariance)
    gain = np.linalg.solve(s, jacobian @ covariance).T
    spread = (innovations.T * betas) @ innovations - np.outer(combined, combined)
    cov = beta_0 * covariance + (1.0 - beta_0) * updated_cov + gain @ spread @ gain.T
    return updated_mean, 0.5 * (cov + cov.T)
