"""Robust losses, their one home: ρ(s) of a squared error s = ‖r‖², the residual scale √(ρ(s)/s) that makes
least squares minimise Σρ (the fitters' residuals), and the weight ρ'(s) of iteratively reweighted least
squares (the joint calibration's reweighting).

With scale c: "huber" ρ(s) = s for s ≤ c², 2c√s − c² beyond (ρ' = min(1, c/‖r‖)); "cauchy"
ρ(s) = c²·log(1 + s/c²) (ρ' = 1/(1 + s/c²)); "l2" ρ(s) = s (ρ' = 1).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

LOSSES = ("l2", "huber", "cauchy")


def robust_rho(sq, loss: str, c: float):
    """ρ(s) of squared errors ``sq`` (> 0; module docstring)."""
    if loss == "l2":
        return sq
    c2 = c * c
    if loss == "huber":
        return jnp.where(sq <= c2, sq, 2 * c * jnp.sqrt(sq) - c2)
    return c2 * jnp.log1p(sq / c2)   # cauchy


def robust_factor(sq, loss: str, c: float):
    """sqrt(ρ(s)/s) for s = ‖r‖²: scaling a residual by it makes ‖r̃‖² = ρ(‖r‖²) exactly (1 at s = 0, its limit)."""
    if loss == "l2":
        return jnp.ones_like(sq)
    small = sq < 1e-30
    s = jnp.where(small, jnp.ones_like(sq), sq)      # double where: no 0/0 in the value or its gradient
    return jnp.where(small, jnp.ones_like(sq), jnp.sqrt(robust_rho(s, loss, c) / s))


def irls_weights(errors, loss: str, scale: float):
    """ρ'(e²) of error norms ``errors`` (numpy in, numpy out; jax in, jax out): the weights of the squared
    residuals whose weighted least squares has the robust loss's optimum at its fixed point; NaN → 0."""
    xp = np if isinstance(errors, (np.ndarray, float, int)) else jnp
    e = errors
    if loss == "huber":
        w = xp.where(e <= scale, 1.0, scale / xp.maximum(e, 1e-300))
    elif loss == "cauchy":
        w = 1.0 / (1.0 + (e / scale) ** 2)
    else:
        w = xp.ones_like(e)
    return xp.where(xp.isfinite(e), w, 0.0)
