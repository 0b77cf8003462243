"""Mei's unified omnidirectional model with ξ, k1, k2, p1, p2 and skew s, exactly as ``cv2.omnidir``.

Convention: points in OpenCV's camera frame (x right, y down, z forward), pixels in OpenCV's convention.
Parameters are a trailing axis of ``OMNIDIR_FIELDS``, (fx, fy, cx, cy, s, xi, k1, k2, p1, p2). As
cv2.omnidir.projectPoints: the point goes onto the unit sphere, X_s = X/|X|; it is projected from
(0, 0, −ξ), x_u = (X_s, Y_s)/(Z_s + ξ); OpenCV's radial-tangential distortion with (k1, k2, p1, p2) acts on
x_u (``_distortion._distort``, the one home of that formula); then u = fx x' + s y' + cx, v = fy y' + cy.

The projection is valid where Z_s > −w, w = ξ for ξ ≤ 1 and 1/ξ for ξ > 1 (past it the ray leaves the
sphere's visible side; Usenko et al. 2018, the unified model). The inverse undoes the distortion with
``undistort_normalized`` (Newton: cv2.omnidir.undistortPoints' 20 fixed-point steps converge to the same
point) and lifts x_u onto the sphere in closed form.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .._checks import check_trailing, safe_norm
from ._distortion import _apply_K, _broadcast, _distort, _intrinsic_matrix, _remove_K, undistort_normalized

OMNIDIR_FIELDS = ("fx", "fy", "cx", "cy", "s", "xi", "k1", "k2", "p1", "p2")
"""cv2.omnidir's intrinsics: K's fx, fy, cx, cy and skew s, then ξ and the distortion (k1, k2, p1, p2)."""

XI_MOVES = (("ξ + 1", lambda xi: xi + 1.0), ("ξ/2", lambda xi: 0.5 * xi))
"""The further starts of a fit of Mei's model, by name: ξ moved so (``moved_xi``). ξ and f trade along a valley
with more than one minimum: on tests/calib/test_wide_calibration.py's views the cold start stops at ξ 0.92 (RMS
0.40118 px) and ξ + 1 reaches cv2.omnidir.calibrate's lower ξ 1.92 (0.40023 px)."""


def moved_xi(xi: float, move) -> tuple[float, float]:
    """(ξ', s) of a further start: ξ' = ``move``(ξ), at least 0, and s = (1 + ξ')/(1 + ξ), the factor on the focal
    lengths (and skew) that keeps the lens near the axis the same (there x_u ≈ (X, Y)/((1 + ξ) Z))."""
    xi_new = max(float(move(xi)), 0.0)
    return xi_new, (1.0 + xi_new) / (1.0 + float(xi))


def _inputs(params, values, name: str, n: int):
    p = check_trailing("params", params, (10,))
    v = check_trailing(name, values, (n,))
    dtype = jnp.result_type(p.dtype, v.dtype)
    p = p.astype(dtype)
    d8 = jnp.concatenate([p[..., 6:10], jnp.zeros(p.shape[:-1] + (4,), dtype)], -1)
    return _intrinsic_matrix(p[..., 0], p[..., 1], p[..., 2], p[..., 3], p[..., 4]), p[..., 5], d8, v.astype(dtype)


def _visible_bound(xi):
    """w of the valid region Z_s > −w: ξ for ξ ≤ 1, 1/ξ beyond (the double-where guard keeps 1/ξ finite)."""
    big = xi > 1
    return jnp.where(big, 1 / jnp.where(big, xi, jnp.ones_like(xi)), xi)


def omnidir_project(params: Float[Array, "*batch 10"], points_cam: Float[Array, "*batch 3"]
                    ) -> tuple[Float[Array, "*batch 2"], Bool[Array, "*batch"]]:
    """Pixels of camera-frame points as cv2.omnidir.projectPoints computes them, and where the model is valid.

    Outside the valid region (and at the origin) the pixels are finite but meaningless; gradients are finite
    everywhere.
    """
    K, xi, d8, X = _inputs(params, points_cam, "points_cam", 3)
    norm, zero = safe_norm(X)
    Xs = X / jnp.where(zero, jnp.ones_like(norm), norm)[..., None]
    den = Xs[..., 2] + xi
    valid = ~zero & (Xs[..., 2] > -_visible_bound(xi)) & (den > 0)
    xu = Xs[..., :2] / jnp.where(valid, den, jnp.ones_like(den))[..., None]
    xu, d8 = _broadcast(xu, d8)
    return _apply_K(_distort(xu, d8), K), valid


def omnidir_unproject(params: Float[Array, "*batch 10"], pixels: Float[Array, "*batch 2"]
                      ) -> tuple[Float[Array, "*batch 3"], Bool[Array, "*batch"]]:
    """Unit rays of distorted pixels (the point on Mei's unit sphere), and where the inverse is valid.

    x_u = the undistorted normalised point; r² = |x_u|²; the sphere's point is
    η (x_u, 1) − (0, 0, ξ) with η = (ξ + √(1 + (1 − ξ²) r²)) / (1 + r²), defined where 1 + (1 − ξ²) r² ≥ 0.
    ``valid`` also needs the undistortion to have converged. On the valid region's rim the square root's
    gradient is replaced by 0, so gradients stay finite.
    """
    K, xi, d8, px = _inputs(params, pixels, "pixels", 2)
    und = undistort_normalized(_remove_K(px, K), d8)
    xu = und.points
    r2 = jnp.sum(xu * xu, -1)
    disc = 1 + (1 - xi * xi) * r2
    inside = disc > 0
    root = jnp.where(inside, jnp.sqrt(jnp.where(inside, disc, jnp.ones_like(disc))), 0)
    eta = (xi + root) / (1 + r2)
    ray = jnp.concatenate([xu * eta[..., None], (eta - xi)[..., None]], -1)
    return ray, (disc >= 0) & und.converged
