"""The extended unified (EUCM, α, β) and double sphere (ξ, α) models of Usenko, Demmel and Cremers,
"The Double Sphere Camera Model", 3DV 2018 (Basalt's models; valid beyond 180°).

Convention: points in OpenCV's camera frame (x right, y down, z forward), pixels in OpenCV's convention.
Parameters are a trailing axis of ``EUCM_FIELDS`` (fx, fy, cx, cy, alpha, beta) or ``DOUBLE_SPHERE_FIELDS``
(fx, fy, cx, cy, xi, alpha). Projection and unprojection are the paper's closed forms (its eqs. for EUCM in
§3.3 and for the double sphere in §3.5), each with its validity region: Ω for projection (a point is valid
where z > −w d) and Θ for unprojection (r² ≤ 1/(β(2α − 1)) when α > 1/2). Outside them values are finite but
meaningless, and gradients are finite everywhere (the double-where guard on every division and root).
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .._checks import check_trailing, safe_norm
from ._distortion import _apply_K, _intrinsic_matrix, _remove_K

EUCM_FIELDS = ("fx", "fy", "cx", "cy", "alpha", "beta")
"""The extended unified model's intrinsics (α ∈ [0, 1], β > 0; α = 0 is the pinhole)."""

DOUBLE_SPHERE_FIELDS = ("fx", "fy", "cx", "cy", "xi", "alpha")
"""The double sphere model's intrinsics (ξ ∈ [−1, 1], α ∈ [0, 1]; ξ = α = 0 is the pinhole)."""


def _inputs(params, values, name: str, n: int):
    p = check_trailing("params", params, (6,))
    v = check_trailing(name, values, (n,))
    dtype = jnp.result_type(p.dtype, v.dtype)
    p = p.astype(dtype)
    return _intrinsic_matrix(p[..., 0], p[..., 1], p[..., 2], p[..., 3]), p[..., 4], p[..., 5], v.astype(dtype)


def _safe_div(num, den, ok):
    """num/den where ``ok``, num elsewhere (den replaced before the division, so no gradient is NaN)."""
    return num / jnp.where(ok, den, jnp.ones_like(den))


def _safe_sqrt(a):
    """√a for a > 0, and 0 (with a zero gradient) for a ≤ 0."""
    pos = a > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, a, jnp.ones_like(a))), 0)


def _w1(alpha):
    """The paper's w₁: α/(1 − α) for α ≤ 1/2, (1 − α)/α beyond."""
    low = alpha <= 0.5
    return jnp.where(low, _safe_div(alpha, 1 - alpha, low), _safe_div(1 - alpha, alpha, ~low))


def _pixels_of(X, den, valid, K):
    xy = X[..., :2] / jnp.where(valid, den, jnp.ones_like(den))[..., None]
    return _apply_K(xy, K)


def eucm_project(params: Float[Array, "*batch 6"], points_cam: Float[Array, "*batch 3"]
                 ) -> tuple[Float[Array, "*batch 2"], Bool[Array, "*batch"]]:
    """EUCM: u = fx x/(α d + (1 − α) z) + cx (and v), d = √(β(x² + y²) + z²); valid on Ω = {z > −w₁ d}."""
    K, alpha, beta, X = _inputs(params, points_cam, "points_cam", 3)
    x, y, z = X[..., 0], X[..., 1], X[..., 2]
    d = _safe_sqrt(beta * (x * x + y * y) + z * z)
    den = alpha * d + (1 - alpha) * z
    valid = (z > -_w1(alpha) * d) & (den > 0)
    return _pixels_of(X, den, valid, K), valid


def eucm_unproject(params: Float[Array, "*batch 6"], pixels: Float[Array, "*batch 2"]
                   ) -> tuple[Float[Array, "*batch 3"], Bool[Array, "*batch"]]:
    """EUCM's inverse: m_z = (1 − β α² r²)/(α √(1 − (2α − 1) β r²) + 1 − α), ray = (m_x, m_y, m_z)/|·|.

    Valid on Θ: r² ≤ 1/(β(2α − 1)) for α > 1/2, everywhere for α ≤ 1/2.
    """
    K, alpha, beta, px = _inputs(params, pixels, "pixels", 2)
    m = _remove_K(px, K)
    r2 = jnp.sum(m * m, -1)
    arg = 1 - (2 * alpha - 1) * beta * r2
    den = alpha * _safe_sqrt(arg) + 1 - alpha
    mz = _safe_div(1 - beta * alpha * alpha * r2, den, den != 0)
    ray = jnp.concatenate([m, mz[..., None]], -1)
    norm, zero = safe_norm(ray)
    return ray / jnp.where(zero, jnp.ones_like(norm), norm)[..., None], (arg >= 0) & (den != 0)


def double_sphere_project(params: Float[Array, "*batch 6"], points_cam: Float[Array, "*batch 3"]
                          ) -> tuple[Float[Array, "*batch 2"], Bool[Array, "*batch"]]:
    """Double sphere: d₁ = |X|, d₂ = |(x, y, ξ d₁ + z)|, u = fx x/(α d₂ + (1 − α)(ξ d₁ + z)) + cx (and v).

    Valid on Ω = {z > −w₂ d₁}, w₂ = (w₁ + ξ)/√(2 w₁ ξ + ξ² + 1).
    """
    K, xi, alpha, X = _inputs(params, points_cam, "points_cam", 3)
    x, y, z = X[..., 0], X[..., 1], X[..., 2]
    d1 = safe_norm(X)[0]
    zs = xi * d1 + z
    d2 = _safe_sqrt(x * x + y * y + zs * zs)
    den = alpha * d2 + (1 - alpha) * zs
    w1 = _w1(alpha)
    w2 = (w1 + xi) / _safe_sqrt(2 * w1 * xi + xi * xi + 1)
    valid = (z > -w2 * d1) & (den > 0)
    return _pixels_of(X, den, valid, K), valid


def double_sphere_unproject(params: Float[Array, "*batch 6"], pixels: Float[Array, "*batch 2"]
                            ) -> tuple[Float[Array, "*batch 3"], Bool[Array, "*batch"]]:
    """The double sphere's inverse, a unit ray: m_z = (1 − α² r²)/(α √(1 − (2α − 1) r²) + 1 − α), then
    (m_z ξ + √(m_z² + (1 − ξ²) r²))/(m_z² + r²) · (m_x, m_y, m_z) − (0, 0, ξ).

    Valid on Θ: r² ≤ 1/(2α − 1) for α > 1/2 (everywhere for α ≤ 1/2), and m_z² + (1 − ξ²) r² ≥ 0.
    """
    K, xi, alpha, px = _inputs(params, pixels, "pixels", 2)
    m = _remove_K(px, K)
    r2 = jnp.sum(m * m, -1)
    arg = 1 - (2 * alpha - 1) * r2
    den = alpha * _safe_sqrt(arg) + 1 - alpha
    mz = _safe_div(1 - alpha * alpha * r2, den, den != 0)
    disc = mz * mz + (1 - xi * xi) * r2
    q = mz * mz + r2
    scale = _safe_div(mz * xi + _safe_sqrt(disc), q, q > 0)
    ray = jnp.concatenate([m * scale[..., None], (mz * scale - xi)[..., None]], -1)
    return ray, (arg >= 0) & (den != 0) & (disc >= 0) & (q > 0)
