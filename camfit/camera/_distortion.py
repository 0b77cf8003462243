"""OpenCV's lens distortion: radial-tangential (k1, k2, p1, p2, k3) and rational (k4, k5, k6).

Convention: distortion acts where OpenCV applies it, on *normalised* coordinates
(x, y) = (X/Z, Y/Z) of a point in OpenCV's camera frame (+z forward, y down;
camfit's eye frame after the axis flip F = diag(1, −1, −1), see ``_opencv.py``),
after the perspective divide and before the intrinsics K. Coefficients are a
trailing axis of length 4, 5, 8, 12 or 14 in OpenCV's order
``(k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4[, τx, τy]]]])``; missing ones are zero. With
r² = x² + y²::

    radial = (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶)
    x' = x·radial + 2 p1 x y + p2 (r² + 2x²) + s1 r² + s2 r⁴
    y' = y·radial + p1 (r² + 2y²) + 2 p2 x y + s3 r² + s4 r⁴
    (x'', y'') = the tilt homography M(τx, τy) applied to (x', y')  (``_tilt_matrix``)
    u = fx x'' + s y'' + cx,   v = fy y'' + cy

exactly as ``cv2.projectPoints``. (OpenCV reads only fx, fy, cx, cy from K: it
ignores the skew s = K[0, 1]; camfit applies it, so the two agree for s = 0,
the only case OpenCV's calibration produces.) Vectors of 4, 5 or 8 run on 8
coefficients (``_distort``), of 12 or 14 on 14 (``_distort14``, built on it).

Undistortion (the inverse map) is iterative (``undistort_normalized``); the
radial monotonicity check it relies on is ``radial_monotonic_limit``.

``undistort_normalized``'s convergence bound (Newton, float64; measured on 2000 random coefficient
sets × 200 points uniform in a disc of undistorted radius, for each of
three seeds, with k1 ∈ [−0.4, 0.4], k2 ∈ [−0.2, 0.2], p1, p2 ∈ [−0.01,
0.01], k3 ∈ [−0.1, 0.1], k4, k5, k6 ∈ [−0.05, 0.05]; r_limit below is
``radial_monotonic_limit(dist, min_slope=0.2).r_limit``, the radius where
the radial slope d(r·radial)/dr first drops to 0.2):

- r ≤ min(r_limit, 1.0) (up to 45° off the axis): after 6 steps every
  residual |distort(x) − x_d| was ≤ 5e-14, after 8 steps ≤ 1e-15, with
  |x − x_true| ≤ 3e-15.
- r ≤ min(r_limit, 1.5) and |x_d| ≤ 2 (strong pincushion, and rational
  models with a pole just past the disc): after 15 steps (the default)
  every residual was ≤ 3e-15 and |x − x_true| ≤ 8e-15; after 10 steps
  about 1 point in 30000 was still above 1e-12.

So with the default 15 steps the residual is below 1e-14 wherever the
radial slope stays above 0.2 and |x_d| ≤ 2. Closer to the fold (slope → 0)
J tends to singular and Newton slows to linear convergence; and there the
tangential terms can fold the 2D map before the radial fold, so that two
points share one image: with the margin 0 instead of 0.2 (r ≤ 0.9·fold
radius), a few points converged, residual 7e-16 and ``converged`` true, to
the other preimage, 4e-3 away. Nothing is promised beyond the fold, where
the inverse is not unique; check the image with
``radial_monotonic_over_image(..., min_slope=0.2)``.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .._compile_cache import bucket_size
from .._checks import as_float_array, check_trailing, is_concrete
from ._intrinsics import check_K
from ._pixels import check_image_size
from ..geometry._rotvec import rotvec_to_matrix

DIST_FIELDS = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
"""OpenCV's coefficient order (the first 8 of ``distCoeffs``)."""

DIST_MODELS = {
    "none": (),
    "radtan5": DIST_FIELDS[:5],
    "rational8": DIST_FIELDS,
}
"""The distortion models of PROBLEM.json's ``model.distortion`` and their coefficients, in order."""

_DIST_SIZES = (4, 5, 8)

OPENCV_DIST_FIELDS = DIST_FIELDS + ("s1", "s2", "s3", "s4", "tau_x", "tau_y")
"""All 14 of OpenCV's ``distCoeffs``: thin prism s1–s4 (CALIB_THIN_PRISM_MODEL), tilt τx, τy (CALIB_TILTED_MODEL)."""

_DIST_SIZES_14 = (12, 14)


def dist_to_8(dist, name: str = "dist") -> Float[Array, "*batch 8"]:
    """Check a coefficient vector of length 4, 5 or 8 (OpenCV's order) and pad it with zeros to 8."""
    d = as_float_array(name, dist)
    if d.ndim < 1 or d.shape[-1] not in _DIST_SIZES:
        raise ValueError(
            f"argument `{name}` must have a last axis of 4, 5 or 8 coefficients "
            f"(k1, k2, p1, p2[, k3[, k4, k5, k6]]), got shape {tuple(d.shape)}."
        )
    pad = 8 - d.shape[-1]
    if pad:
        d = jnp.concatenate([d, jnp.zeros(d.shape[:-1] + (pad,), d.dtype)], -1)
    return d


def dist_to_model(dist, name: str = "dist") -> Float[Array, "*batch ncoef"]:
    """Check a coefficient vector of 4, 5, 8, 12 or 14 (OpenCV's order) and pad it with zeros to 8 or 14.

    Up to 8 coefficients give the 8 of ``dist_to_8`` (so radtan5 and rational8 run exactly as before);
    12 or 14 give all 14 of ``OPENCV_DIST_FIELDS``, the tilt τx, τy zero when only 12 are given.
    """
    d = as_float_array(name, dist)
    if d.ndim >= 1 and d.shape[-1] in _DIST_SIZES_14:
        if d.shape[-1] == 12:
            d = jnp.concatenate([d, jnp.zeros(d.shape[:-1] + (2,), d.dtype)], -1)
        return d
    if d.ndim < 1 or d.shape[-1] not in _DIST_SIZES:
        raise ValueError(
            f"argument `{name}` must have a last axis of 4, 5, 8, 12 or 14 coefficients "
            f"(k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4[, tau_x, tau_y]]]]), got shape {tuple(d.shape)}."
        )
    return dist_to_8(d, name)


def _dist8_or_zeros(dist, dtype) -> jax.Array:
    if dist is None:
        return jnp.zeros((8,), dtype)
    return dist_to_model(dist)


def _broadcast(xy: jax.Array, d8: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Broadcast points (*a, 2) and coefficients (*b, 8 or 14) to one batch shape and one float dtype."""
    batch = jnp.broadcast_shapes(xy.shape[:-1], d8.shape[:-1])
    dtype = jnp.result_type(xy.dtype, d8.dtype)
    return (jnp.broadcast_to(xy, batch + (2,)).astype(dtype),
            jnp.broadcast_to(d8, batch + d8.shape[-1:]).astype(dtype))


def _radial_parts(r2, d8):
    k1, k2, k3, k4, k5, k6 = (d8[..., i] for i in (0, 1, 4, 5, 6, 7))
    num = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
    dnum = k1 + r2 * (2 * k2 + r2 * 3 * k3)
    dden = k4 + r2 * (2 * k5 + r2 * 3 * k6)
    return num, den, dnum, dden


def _safe_den(den):
    # A vanishing denominator is a pole of the rational model; replace it before the
    # division (double-where) so values stay finite and gradients NaN-free.
    return jnp.where(den == 0, jnp.ones_like(den), den)


@jax.custom_jvp
def _distort(xy, d8):
    """The model on broadcast arrays, written as cv2.projectPoints computes it."""
    return _distort_parts(xy, d8)[0]


def _distort_parts(xy, d8):
    """``_distort``'s value and its intermediate terms (for the derivatives, which share them)."""
    x, y = xy[..., 0], xy[..., 1]
    p1, p2 = d8[..., 2], d8[..., 3]
    r2 = x * x + y * y
    num, den, dnum, dden = _radial_parts(r2, d8)
    sden = _safe_den(den)
    radial = num / sden
    a1 = 2 * x * y
    a2 = r2 + 2 * x * x
    a3 = r2 + 2 * y * y
    xd = x * radial + p1 * a1 + p2 * a2
    yd = y * radial + p1 * a3 + p2 * a1
    return jnp.stack([xd, yd], -1), (x, y, p1, p2, r2, num, den, dnum, dden, sden, radial, a1, a2, a3)


@_distort.defjvp
def _distort_jvp(primals, tangents):
    """The derivative written out (``_distort_with_jacobian``): forward mode through the polynomial would trace
    it op by op, once per tangent column (the fitter's Jacobian has 3 + 4 + 8 of them per observation)."""
    xy, d8 = primals
    txy, td = tangents
    out, (j00, j01, j11), (dx, dy) = _distort_with_jacobian(xy, d8)
    tx, ty = txy[..., 0], txy[..., 1]
    txd = j00 * tx + j01 * ty + sum(c * td[..., j] for j, c in enumerate(dx))
    tyd = j01 * tx + j11 * ty + sum(c * td[..., j] for j, c in enumerate(dy))
    return out, jnp.stack([txd, tyd], -1)


def _distort_with_jacobian(xy, d8):
    """The model on broadcast arrays and its analytic derivatives: ((x', y') (…, 2), ∂(x', y')/∂(x, y) as
    ``_jacobian_xy``'s (J00, J01, J11), and ∂x'/∂c, ∂y'/∂c for the 8 coefficients c in OpenCV's order as two
    lists of 8 arrays). The one home of the coefficients' derivatives (the fitter's forward mode through
    ``_distort``, the joint stereo calibration's analytic Jacobian)."""
    out, (x, y, p1, p2, r2, num, den, dnum, dden, sden, radial, a1, a2, a3) = _distort_parts(xy, d8)
    jxy = _jacobian_xy_of(x, y, p1, p2, num, den, dnum, dden, sden, radial)
    r4 = r2 * r2
    r6 = r4 * r2
    g = [r2 / sden, r4 / sden, r6 / sden]          # ∂radial/∂(k1, k2, k3); ∂/∂(k4, k5, k6) = −radial·g
    dx = [x * g[0], x * g[1], a1, a2, x * g[2]] + [-(x * radial) * gi for gi in g]
    dy = [y * g[0], y * g[1], a3, a1, y * g[2]] + [-(y * radial) * gi for gi in g]
    return out, jxy, (dx, dy)


def _jacobian_xy(xy, d8):
    """∂(x', y')/∂(x, y), analytic (it is symmetric: J01 = J10). Returns (J00, J01, J11)."""
    _, (x, y, p1, p2, r2, num, den, dnum, dden, sden, radial, *_) = _distort_parts(xy, d8)
    return _jacobian_xy_of(x, y, p1, p2, num, den, dnum, dden, sden, radial)


def _jacobian_xy_of(x, y, p1, p2, num, den, dnum, dden, sden, radial):
    dradial = (dnum * den - num * dden) / (sden * sden)  # d radial / d r²
    j00 = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
    j01 = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
    j11 = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
    return j00, j01, j11


# ---------------------------------------------------------------------------
# The 14-coefficient model: thin prism and tilted sensor on top of the 8


def _tilt_rotation(tau: Float[Array, "*batch 2"]) -> Float[Array, "*batch 3 3"]:
    """R = R_y(τy)·R_x(τx), the sensor's tilt as OpenCV's computeTiltProjectionMatrix writes it."""
    cx_, sx_ = jnp.cos(tau[..., 0]), jnp.sin(tau[..., 0])
    cy_, sy_ = jnp.cos(tau[..., 1]), jnp.sin(tau[..., 1])
    o, z = jnp.ones_like(cx_), jnp.zeros_like(cx_)
    rx = jnp.stack([o, z, z, z, cx_, sx_, z, -sx_, cx_], -1).reshape(tau.shape[:-1] + (3, 3))
    ry = jnp.stack([cy_, z, -sy_, z, o, z, sy_, z, cy_], -1).reshape(tau.shape[:-1] + (3, 3))
    return ry @ rx


def _tilt_matrix(tau: Float[Array, "*batch 2"]) -> Float[Array, "*batch 3 3"]:
    """OpenCV's matTilt, M = P_z·R, with P_z the projection of the tilted plane back to z = 1."""
    r = _tilt_rotation(tau)
    r22, z, o = r[..., 2, 2], jnp.zeros_like(r[..., 2, 2]), jnp.ones_like(r[..., 2, 2])
    pz = jnp.stack([r22, z, -r[..., 0, 2], z, r22, -r[..., 1, 2], z, z, o], -1).reshape(r.shape)
    return pz @ r


def _tilt_inverse(tau: Float[Array, "*batch 2"]) -> Float[Array, "*batch 3 3"]:
    """OpenCV's invMatTilt, M⁻¹ = Rᵀ·P_z⁻¹ (cv2.undistortPoints' untilt)."""
    r = _tilt_rotation(tau)
    r22 = r[..., 2, 2]
    # R22 = cos τx cos τy vanishes only at a 90° tilt; replaced there so values stay finite.
    inv = 1 / jnp.where(r22 == 0, jnp.ones_like(r22), r22)
    z, o = jnp.zeros_like(inv), jnp.ones_like(inv)
    pz_inv = jnp.stack([inv, z, inv * r[..., 0, 2], z, inv, inv * r[..., 1, 2], z, z, o], -1).reshape(r.shape)
    return jnp.swapaxes(r, -1, -2) @ pz_inv


def _homography_apply(m, q):
    """(x, y) of M·(q, 1), with 1/w read as 1 where w = 0 (as OpenCV), and 1/w."""
    h = jnp.einsum("...ij,...j->...i", m, jnp.concatenate([q, jnp.ones_like(q[..., :1])], -1))
    w = h[..., 2]
    zero = w == 0
    inv_w = jnp.where(zero, jnp.ones_like(w), 1 / jnp.where(zero, jnp.ones_like(w), w))
    return h[..., :2] * inv_w[..., None], h, inv_w


def _prism(xy, d14):
    """x', y' of the 12 untilted coefficients: the 8's model plus s1 r² + s2 r⁴, s3 r² + s4 r⁴."""
    out8 = _distort_parts(xy, d14[..., :8])[0]
    r2 = xy[..., 0] * xy[..., 0] + xy[..., 1] * xy[..., 1]
    s1, s2, s3, s4 = (d14[..., i] for i in range(8, 12))
    return out8 + jnp.stack([r2 * (s1 + s2 * r2), r2 * (s3 + s4 * r2)], -1)


def _prism_jacobian_xy(xy, d14):
    """∂(x', y')/∂(x, y) of ``_prism`` (not symmetric): (J00, J01, J10, J11)."""
    a00, a01, a11 = _jacobian_xy(xy, d14[..., :8])
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    gx = 2 * (d14[..., 8] + 2 * d14[..., 9] * r2)
    gy = 2 * (d14[..., 10] + 2 * d14[..., 11] * r2)
    return a00 + x * gx, a01 + y * gx, a01 + x * gy, a11 + y * gy


@jax.custom_jvp
def _distort14(xy, d14):
    """The 14-coefficient model on broadcast arrays, as cv2.projectPoints computes it."""
    return _homography_apply(_tilt_matrix(d14[..., 12:14]), _prism(xy, d14))[0]


@_distort14.defjvp
def _distort14_jvp(primals, tangents):
    xy, d14 = primals
    txy, td = tangents
    out, (j00, j01, j10, j11), (dx, dy) = _distort14_with_jacobian(xy, d14)
    tx, ty = txy[..., 0], txy[..., 1]
    txd = j00 * tx + j01 * ty + sum(c * td[..., j] for j, c in enumerate(dx))
    tyd = j10 * tx + j11 * ty + sum(c * td[..., j] for j, c in enumerate(dy))
    return out, jnp.stack([txd, tyd], -1)


def _distort14_with_jacobian(xy, d14):
    """``_distort_with_jacobian`` for 14 coefficients: ((x'', y''), ∂/∂(x, y) as (J00, J01, J10, J11), and
    ∂x''/∂c, ∂y''/∂c for the 14 coefficients as two lists of 14), by the chain rule through the 8's derivatives,
    the prism terms and the tilt homography."""
    out8, (a00, a01, a11), (dx8, dy8) = _distort_with_jacobian(xy, d14[..., :8])
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    r4 = r2 * r2
    q = out8 + jnp.stack([r2 * (d14[..., 8] + d14[..., 9] * r2), r2 * (d14[..., 10] + d14[..., 11] * r2)], -1)
    gx = 2 * (d14[..., 8] + 2 * d14[..., 9] * r2)
    gy = 2 * (d14[..., 10] + 2 * d14[..., 11] * r2)
    zero = jnp.zeros_like(r2)
    dq = list(zip(dx8, dy8)) + [(r2, zero), (r4, zero), (zero, r2), (zero, r4)]
    tau = d14[..., 12:14]
    m = _tilt_matrix(tau)
    out, h, inv_w = _homography_apply(m, q)
    # ∂out/∂q = (M[:2, :2] − out ⊗ M[2, :2]) / w
    a = [[(m[..., i, j] - out[..., i] * m[..., 2, j]) * inv_w for j in range(2)] for i in range(2)]
    jq = ((a00 + x * gx, a01 + y * gx), (a01 + x * gy, a11 + y * gy))
    jac = tuple(a[i][0] * jq[0][k] + a[i][1] * jq[1][k] for i in range(2) for k in range(2))
    dx = [a[0][0] * u + a[0][1] * v for u, v in dq]
    dy = [a[1][0] * u + a[1][1] * v for u, v in dq]
    for k in range(2):
        dm = jax.jvp(_tilt_matrix, (tau,), (jnp.zeros_like(tau).at[..., k].set(1),))[1]
        dh = jnp.einsum("...ij,...j->...i", dm, jnp.concatenate([q, jnp.ones_like(q[..., :1])], -1))
        dx.append((dh[..., 0] - out[..., 0] * dh[..., 2]) * inv_w)
        dy.append((dh[..., 1] - out[..., 1] * dh[..., 2]) * inv_w)
    return out, jac, (dx, dy)


def _distort_any(xy, d):
    """The model for 8 coefficients (``_distort``) or 14 (``_distort14``), by the static length of ``d``."""
    return _distort(xy, d) if d.shape[-1] == 8 else _distort14(xy, d)


def distort_normalized(xy: Float[Array, "*batch 2"], dist: Float[Array, "*batch ncoef"]) -> Float[Array, "*batch 2"]:
    """Apply OpenCV's distortion to normalised camera coordinates (x, y) = (X/Z, Y/Z).

    ``dist`` holds 4, 5, 8, 12 or 14 coefficients in OpenCV's order (k1, k2, p1, p2, k3,
    k4, k5, k6, s1, s2, s3, s4, τx, τy), the rest taken as zero; it broadcasts against ``xy``. The formula
    is the module's (that of cv2.projectPoints). It is a polynomial/rational map:
    values and gradients are finite everywhere, r = 0 included (on an exact pole
    of the rational denominator the value is meaningless but finite).
    """
    xy = check_trailing("xy", xy, (2,))
    xy, d8 = _broadcast(xy, dist_to_model(dist))
    return _distort_any(xy, d8)


# ---------------------------------------------------------------------------
# Undistortion


class Undistortion(NamedTuple):
    """Result of ``undistort_normalized`` / ``undistort_pixels``.

    - ``points``: the undistorted points (normalised coordinates, or pixels of
      the new camera matrix ``P`` in ``undistort_pixels``).
    - ``residual``: |distort(points) − input|, the error of the inverse: in
      normalised units for ``undistort_normalized``, in pixels of K (the input
      pixels re-projected) for ``undistort_pixels``. Computed before R and P.
    - ``converged``: residual ≤ tol and the answer lies on the model's
      unfolded sheet (numerator and denominator of ``radial`` positive, the
      2×2 Jacobian of the distortion positive definite), not on a folded copy
      beyond a fold or a pole. It cannot tell two preimages on the sheet apart
      (see the bound in ``undistort_normalized``).
    """

    points: Float[Array, "*batch 2"]
    residual: Float[Array, "*batch"]
    converged: Bool[Array, "*batch"]


NEWTON_ITERATIONS = 15
"""Default number of Newton steps in ``undistort_normalized`` (see its convergence bound)."""

OPENCV_ITERATIONS = 5
"""cv2.undistortPoints's default count (criteria COUNT, 5): the default for method='fixed_point'."""


_BACKTRACK = (1.0, 0.5, 0.25, 0.125, 0.0625, 0.03125)


def _on_sheet(x, d8):
    """True where x lies on the unfolded sheet: radial's numerator and denominator are
    positive (before any pole or sign change) and J is positive definite (J is
    symmetric: iff J00 > 0 and det J > 0)."""
    r2 = jnp.sum(x * x, -1)
    num, den, _, _ = _radial_parts(r2, d8)
    j00, j01, j10, j11 = _sheet_jacobian(x, d8)
    det = j00 * j11 - j01 * j10
    return (num > 0) & (den > 0) & (j00 > 0) & (det > 0) & jnp.isfinite(det), (j00, j01, j10, j11, det)


def _sheet_distort(x, d):
    """What the inverse solves for: the 8's model, or for 14 coefficients the untilted 12 (the tilt is undone first)."""
    return _distort(x, d) if d.shape[-1] == 8 else _prism(x, d)


def _sheet_jacobian(x, d):
    """``_sheet_distort``'s ∂/∂(x, y) as (J00, J01, J10, J11); J10 is J01 for the 8's symmetric Jacobian."""
    if d.shape[-1] == 8:
        j00, j01, j11 = _jacobian_xy(x, d)
        return j00, j01, j01, j11
    return _prism_jacobian_xy(x, d)


@partial(jax.jit, static_argnums=2)
def _newton_solve(xd, d8, iterations):
    def step(_, x):
        r = _sheet_distort(x, d8) - xd
        f2 = jnp.sum(r * r, -1)
        pd, (j00, j01, j10, j11, det) = _on_sheet(x, d8)
        sdet = jnp.where(pd, det, jnp.ones_like(det))
        dx = jnp.stack([j11 * r[..., 0] - j01 * r[..., 1], j00 * r[..., 1] - j10 * r[..., 0]], -1) / sdet[..., None]
        pd = pd & jnp.all(jnp.isfinite(dx), -1)
        dx = jnp.where(pd[..., None], dx, 0)
        # Backtracking: the longest of the steps 1, 1/2, ..., 1/32 that lowers the
        # residual and stays on the unfolded sheet (all candidates in one batch).
        t = jnp.asarray(_BACKTRACK, x.dtype).reshape((-1,) + (1,) * x.ndim)
        cand = x[None] - t * dx[None]
        rc = _sheet_distort(cand, d8[None]) - xd[None]
        good = (jnp.sum(rc * rc, -1) < f2[None]) & _on_sheet(cand, d8[None])[0]
        first = jnp.argmax(good, 0)  # the first (longest) good step
        new = jnp.take_along_axis(cand, first[None, ..., None], 0)[0]
        found = jnp.any(good, 0)
        # Off the sheet (beyond a fold or a pole) a Newton step runs away from the
        # principal solution, and at the fold itself (J nearly singular) no step
        # helps: then pull the iterate half-way to the centre, where J ≈ I. (A
        # Newton direction always lowers the residual for a short enough step, so
        # "no step helps" with a small step means the residual is at rounding level.)
        small = jnp.sum(dx * dx, -1) <= 1e-6 * (1 + jnp.sum(x * x, -1))
        keep = pd & (found | small)
        return jnp.where(keep[..., None], new, 0.5 * x)

    return jax.lax.fori_loop(0, iterations, step, _initial_guess(xd, d8))


def _initial_guess(xd, d8):
    """Newton's start: one step of OpenCV's iteration from x_d, kept on the unfolded sheet.

    x₀ = (x_d − δ_tangential(x_d)) / radial(x_d). For a radial profile that is
    monotonic (barrel or pincushion) x₀ lies between x_d and the solution.
    Where that point is off the sheet (beyond a fold or a pole: see
    ``_on_sheet``), the start is x_d·2⁻ʲ for the smallest j ≤ 12 that is on it.
    """
    x, y = xd[..., 0], xd[..., 1]
    p1, p2 = d8[..., 2], d8[..., 3]
    r2 = x * x + y * y
    num, den, _, _ = _radial_parts(r2, d8)
    good = (num > 0) & (den > 0)
    icdist = jnp.where(good, den, 1) / jnp.where(good, num, 1)
    gx = x - 2 * p1 * x * y - p2 * (r2 + 2 * x * x)
    gy = y - p1 * (r2 + 2 * y * y) - 2 * p2 * x * y
    if d8.shape[-1] == 14:
        gx, gy = gx - r2 * (d8[..., 8] + d8[..., 9] * r2), gy - r2 * (d8[..., 10] + d8[..., 11] * r2)
    g = jnp.stack([gx * icdist, gy * icdist], -1)
    good = good & jnp.all(jnp.isfinite(g), -1) & _on_sheet(g, d8)[0]
    scale = (2.0 ** -jnp.arange(13)).astype(xd.dtype).reshape((-1,) + (1,) * xd.ndim)
    cand = xd[None] * scale
    on = _on_sheet(cand, d8[None])[0]
    first = jnp.where(jnp.any(on, 0), jnp.argmax(on, 0), 12)  # the least-shrunk x_d on the sheet
    start = jnp.take_along_axis(cand, first[None, ..., None], 0)[0]
    return jnp.where(good[..., None], g, start)


@partial(jax.jit, static_argnums=2)
def _fixed_point_solve(xd, d8, iterations):
    """cv2.undistortPoints' iteration: x ← (x₀ − δ_tangential(x)) / radial(x), stopping at radial < 0."""
    k = d8
    x0, y0 = xd[..., 0], xd[..., 1]

    def step(_, carry):
        x, y, failed = carry
        r2 = x * x + y * y
        num, den, _, _ = _radial_parts(r2, k)
        icdist = den / jnp.where(num == 0, jnp.ones_like(num), num)
        bad = (icdist < 0) | (num == 0)
        dx = 2 * k[..., 2] * x * y + k[..., 3] * (r2 + 2 * x * x)
        dy = k[..., 2] * (r2 + 2 * y * y) + 2 * k[..., 3] * x * y
        if k.shape[-1] == 14:  # cv2.undistortPoints' thin-prism terms
            dx, dy = dx + k[..., 8] * r2 + k[..., 9] * r2 * r2, dy + k[..., 10] * r2 + k[..., 11] * r2 * r2
        nx, ny = (x0 - dx) * icdist, (y0 - dy) * icdist
        # OpenCV resets to the distorted point and stops when radial turns negative.
        failed_now = failed | bad
        nx = jnp.where(failed_now, x0, jnp.where(failed, x, nx))
        ny = jnp.where(failed_now, y0, jnp.where(failed, y, ny))
        return nx, ny, failed_now

    x, y, _ = jax.lax.fori_loop(0, iterations, step, (x0, y0, jnp.zeros(x0.shape, bool)))
    return jnp.stack([x, y], -1)


@partial(jax.custom_jvp, nondiff_argnums=(2, 3))
def _undistort_core(xd, d8, iterations, method):
    # The solvers are jitted on flat arrays; eager calls pad them to a power of two
    # (at least 64 points), so different batch shapes share few compilations.
    batch = xd.shape[:-1]
    n = int(np.prod(batch, dtype=np.int64))
    size = bucket_size(n, 64) if is_concrete(xd) and is_concrete(d8) else n
    flat_x = jnp.zeros((size, 2), xd.dtype).at[:n].set(xd.reshape(n, 2))
    nd = d8.shape[-1]
    flat_d = jnp.zeros((size, nd), d8.dtype).at[:n].set(d8.reshape(n, nd))
    solve = _newton_solve if method == "newton" else _fixed_point_solve
    return solve(flat_x, flat_d, iterations)[:n].reshape(batch + (2,))


@_undistort_core.defjvp
def _undistort_core_jvp(iterations, method, primals, tangents):
    # Implicit function theorem on distort(x, d) = x_d:
    #   J_x dx = dx_d − (∂distort/∂d) dd,
    # exact for the true inverse (so exact up to the residual of the iteration).
    xd, d8 = primals
    dxd, dd8 = tangents
    x = _undistort_core(xd, d8, iterations, method)
    _, ddist = jax.jvp(lambda d: _sheet_distort(x, d), (d8,), (dd8,))
    rhs = dxd - ddist
    j00, j01, j10, j11 = _sheet_jacobian(x, d8)
    det = j00 * j11 - j01 * j10
    sdet = jnp.where(det == 0, jnp.ones_like(det), det)
    dx = jnp.stack([j11 * rhs[..., 0] - j01 * rhs[..., 1], j00 * rhs[..., 1] - j10 * rhs[..., 0]], -1) / sdet[..., None]
    return x, dx


def _check_solver(method: str, iterations) -> int:
    if method not in ("newton", "fixed_point"):
        raise ValueError(f"argument `method` must be 'newton' or 'fixed_point', got {method!r}.")
    if iterations is None:
        return NEWTON_ITERATIONS if method == "newton" else OPENCV_ITERATIONS
    if not isinstance(iterations, (int, np.integer)) or isinstance(iterations, bool) or iterations < 0:
        raise ValueError(f"argument `iterations` must be a non-negative integer, got {iterations!r}.")
    return int(iterations)


def _default_tol(dtype, xd):
    eps = jnp.finfo(dtype).eps
    return 100 * eps * jnp.maximum(1.0, jnp.linalg.norm(xd, axis=-1))


def undistort_normalized(
    xy_distorted: Float[Array, "*batch 2"],
    dist: Float[Array, "*batch ncoef"],
    *,
    iterations: int | None = None,
    method: str = "newton",
    tol=None,
) -> Undistortion:
    """Invert ``distort_normalized``: the normalised point x with distort(x) = ``xy_distorted``.

    Methods:

    - ``"newton"`` (default): Newton's method on distort(x) − x_d = 0 with the
      analytic 2×2 Jacobian J (symmetric), a backtracking line search (steps
      1, 1/2, …, 1/32 that lower the residual), and a guard that keeps the
      iterate on the model's unfolded sheet: numerator and denominator of
      ``radial`` positive and J positive definite. Off the sheet (beyond a
      fold or a pole, where Newton would converge to a folded copy of the
      answer, or run away) the iterate is pulled half-way to the centre. It
      starts from one step of OpenCV's iteration, which for a monotonic
      radial profile lies between x_d and the answer.
    - ``"fixed_point"``: OpenCV's iteration (cv2.undistortPoints with criteria
      COUNT), x ← (x_d − δ_tangential(x)) / radial(x), including OpenCV's reset
      to x_d when radial(x) < 0. It converges linearly, slowly for strong
      distortion, and diverges for some lenses where Newton does not; with
      ``iterations=5`` (its default) it reproduces cv2.undistortPoints' default.

    With the default 15 steps Newton's residual is below 1e-14 wherever the radial slope stays above 0.2 and
    |x_d| ≤ 2; nothing is promised beyond the fold, where the inverse is not unique (the measured bound: this
    module's docstring). Check an image with ``radial_monotonic_over_image(..., min_slope=0.2)``.

    Derivatives (jax.grad/jvp/jacfwd, any order) are those of the exact inverse
    by the implicit function theorem, dx = J⁻¹(dx_d − ∂distort/∂dist · d dist),
    not of the unrolled iterations; they are exact to the residual and finite at
    r = 0. ``tol`` (default 100·eps·max(1, |x_d|)) only sets ``converged``.
    """
    xd = check_trailing("xy_distorted", xy_distorted, (2,))
    xd, d8 = _broadcast(xd, dist_to_model(dist))
    x = _undistort_core(_untilt(xd, d8), d8, _check_solver(method, iterations), method)
    return _undistortion(x, xd, d8, tol)


def _untilt(xd, d):
    """The tilt undone in closed form (OpenCV's invMatTilt) before the iterative inverse of the rest; 8: as is."""
    return xd if d.shape[-1] == 8 else _homography_apply(_tilt_inverse(d[..., 12:14]), xd)[0]


def _undistortion(x, xd, d8, tol, scale=None):
    xs = jax.lax.stop_gradient(x)
    err = _distort_any(xs, d8) - xd
    if scale is not None:
        err = scale(err)
    residual = jnp.sqrt(jnp.sum(err * err, -1))
    tol = _default_tol(x.dtype, xd) if tol is None else jnp.asarray(tol, x.dtype)
    converged = (residual <= tol) & _on_sheet(xs, d8)[0]
    return Undistortion(x, jax.lax.stop_gradient(residual), converged)


# ---------------------------------------------------------------------------
# Intrinsics and whole-camera helpers


def normalized_to_pixels(xy: Float[Array, "*batch 2"], K: Float[Array, "*batch 3 3"]) -> Float[Array, "*batch 2"]:
    """Pixels u = fx x + s y + cx, v = fy y + cy of normalised (distorted) coordinates."""
    xy = check_trailing("xy", xy, (2,))
    K = check_K(K, allow_skew=True)
    return _apply_K(xy, K)


def _intrinsic_matrix(fx, fy, cx, cy, skew=None) -> jax.Array:
    """K (…, 3, 3) of broadcast arrays fx, fy, cx, cy and skew s = K[0, 1] (0 when None), for ``_apply_K``."""
    fx, fy, cx, cy = jnp.broadcast_arrays(fx, fy, cx, cy)
    s = jnp.zeros_like(fx) if skew is None else jnp.broadcast_to(skew, fx.shape).astype(fx.dtype)
    z, o = jnp.zeros_like(fx), jnp.ones_like(fx)
    return jnp.stack([fx, s, cx, z, fy, cy, z, z, o], -1).reshape(fx.shape + (3, 3))


def _apply_K(xy, K):
    x, y = xy[..., 0], xy[..., 1]
    u = K[..., 0, 0] * x + K[..., 0, 1] * y + K[..., 0, 2]
    v = K[..., 1, 1] * y + K[..., 1, 2]
    return jnp.stack([u, v], -1)


def pixels_to_normalized(pixels: Float[Array, "*batch 2"], K: Float[Array, "*batch 3 3"]) -> Float[Array, "*batch 2"]:
    """The inverse of ``normalized_to_pixels``: y = (v − cy)/fy, x = (u − cx − s y)/fx."""
    p = check_trailing("pixels", pixels, (2,))
    K = check_K(K, allow_skew=True)
    return _remove_K(p, K)


def _remove_K(p, K):
    y = (p[..., 1] - K[..., 1, 2]) / K[..., 1, 1]
    x = (p[..., 0] - K[..., 0, 2] - K[..., 0, 1] * y) / K[..., 0, 0]
    return jnp.stack([x, y], -1)


def project_opencv(
    points: Float[Array, "*batch 3"],
    K: Float[Array, "*batch 3 3"],
    dist: Float[Array, "*batch ncoef"] | None = None,
    rvec: Float[Array, "*batch 3"] | None = None,
    tvec: Float[Array, "*batch 3"] | None = None,
) -> Float[Array, "*batch 2"]:
    """Pixels of 3D points as cv2.projectPoints computes them, differentiable in every argument.

    Without ``rvec``/``tvec`` the points are in OpenCV's camera frame; with them
    they are world points mapped by X_cam = Rodrigues(rvec)·X + tvec (give both
    or neither). Then (x, y) = (X/Z, Y/Z), the distortion (``dist``: 4, 5, 8,
    12 or 14 coefficients, None for none), and K. Like OpenCV, points with Z < 0 are
    projected through the centre as well (there is no visibility test here), and
    Z = 0 is read as 1/Z = 1, so values and gradients stay finite.
    """
    X = check_trailing("points", points, (3,))
    K = check_K(K, allow_skew=True)
    if (rvec is None) != (tvec is None):
        raise ValueError("arguments `rvec` and `tvec` must be given together (or neither).")
    if rvec is not None:
        R = rotvec_to_matrix(check_trailing("rvec", rvec, (3,)))
        t = check_trailing("tvec", tvec, (3,))
        batch = jnp.broadcast_shapes(X.shape[:-1], R.shape[:-2], t.shape[:-1])
        R = jnp.broadcast_to(R, batch + (3, 3))
        X = jnp.einsum("...ij,...j->...i", R, jnp.broadcast_to(X, batch + (3,))) + jnp.broadcast_to(t, batch + (3,))
    return _project_camera(X, K, _dist8_or_zeros(dist, X.dtype))


def _project_camera(X, K, d8):
    """Pixels of camera-frame points: the perspective divide (1/Z read as 1 at Z = 0), the distortion, K."""
    z = X[..., 2]
    zero = z == 0
    inv_z = jnp.where(zero, jnp.ones_like(z), 1 / jnp.where(zero, jnp.ones_like(z), z))
    xy = X[..., :2] * inv_z[..., None]
    xy, d8 = _broadcast(xy, d8)
    return _apply_K(_distort_any(xy, d8), K.astype(xy.dtype))


def undistort_pixels(
    pixels: Float[Array, "*batch 2"],
    K: Float[Array, "*batch 3 3"],
    dist: Float[Array, "*batch ncoef"] | None = None,
    *,
    R: Float[Array, "*batch 3 3"] | None = None,
    P: Float[Array, "*batch 3 N"] | None = None,
    iterations: int | None = None,
    method: str = "newton",
    tol=None,
) -> Undistortion:
    """cv2.undistortPoints: distorted pixels → undistorted normalised points (or pixels of ``P``).

    (x_d, y_d) = K⁻¹(u, v); x = ``undistort_normalized``(x_d); then, as OpenCV,
    [X, Y, W] = P[:, :3]·R·[x, y, 1] and the result is (X/W, Y/W), with R and P
    the identity when omitted (so without P the result is normalised, and with
    P = K it is pixels of the undistorted image). ``P`` may be 3×3 or 3×4 (its
    last column is ignored, as OpenCV does). ``residual`` is in pixels of K:
    |K·distort(x) − (u, v)|. With ``method="fixed_point"`` and the default 5
    iterations this is cv2.undistortPoints' default; the default Newton answer
    is the converged one (see ``undistort_normalized``). ``tol`` is in pixels
    (default 100·eps·max(1, |x_d|) scaled by max(|fx|, |fy|)).
    """
    p = check_trailing("pixels", pixels, (2,))
    K = check_K(K, allow_skew=True).astype(jnp.result_type(p.dtype, K.dtype))
    p = p.astype(K.dtype)
    xd = _remove_K(p, K)
    d8 = _dist8_or_zeros(dist, xd.dtype)
    xd, d8 = _broadcast(xd, d8)
    if tol is None:
        f = jnp.maximum(jnp.abs(K[..., 0, 0]), jnp.abs(K[..., 1, 1]))
        tol = _default_tol(xd.dtype, xd) * f
    x = _undistort_core(_untilt(xd, d8), d8, _check_solver(method, iterations), method)
    # Residual in pixels of K: K's linear part applied to the normalised error.
    Kb = jnp.broadcast_to(K, xd.shape[:-1] + (3, 3))

    def to_px(e):
        return jnp.stack([Kb[..., 0, 0] * e[..., 0] + Kb[..., 0, 1] * e[..., 1], Kb[..., 1, 1] * e[..., 1]], -1)

    und = _undistortion(x, xd, d8, tol, scale=to_px)
    if R is None and P is None:
        return und
    M = jnp.eye(3, dtype=x.dtype)
    if R is not None:
        M = check_trailing("R", R, (3, 3)).astype(x.dtype)
    if P is not None:
        Pm = as_float_array("P", P)
        if Pm.ndim < 2 or Pm.shape[-2] != 3 or Pm.shape[-1] not in (3, 4):
            raise ValueError(f"argument `P` must have shape (*batch, 3, 3) or (*batch, 3, 4), got {tuple(Pm.shape)}.")
        M = Pm[..., :3].astype(x.dtype) @ M
    h = jnp.einsum("...ij,...j->...i", M, jnp.concatenate([x, jnp.ones_like(x[..., :1])], -1))
    return Undistortion(h[..., :2] / h[..., 2:3], und.residual, und.converged)


# ---------------------------------------------------------------------------
# Monotonicity of the radial model


class RadialMonotonicity(NamedTuple):
    """Result of ``radial_monotonic_limit`` / ``radial_monotonic_over_image`` (NumPy, per coefficient set).

    - ``monotonic``: the radial map g(r) = r·radial(r) is increasing, with slope
      g′ > ``min_slope``, over the range asked about.
    - ``r_limit``: the smallest undistorted radius r > 0 where g′(r) = min_slope
      (with the default 0: the fold, where g stops being monotonic) or where the
      rational denominator vanishes (a pole); ``inf`` when there is none.
    - ``rd_limit``: g(r_limit), the largest distorted radius reached before
      r_limit (``inf`` for a pole approached from below or when r_limit is
      ``inf``): image points at a distorted radius below it have exactly one
      undistorted preimage with r < r_limit (radially).
    - ``r_max``: what was checked against: the undistorted ``r_max`` given to
      ``radial_monotonic_limit``, or the *distorted* corner radius of the image
      for ``radial_monotonic_over_image``.
    """

    monotonic: np.ndarray
    r_limit: np.ndarray
    rd_limit: np.ndarray
    r_max: np.ndarray


def _radial_limit(k: np.ndarray, min_slope: float) -> tuple[float, float]:
    """(r_limit, rd_limit) of one coefficient set, in float64."""
    k1, k2, _, _, k3, k4, k5, k6 = (float(v) for v in k)
    P = np.polynomial.Polynomial
    N, D = P([1.0, k1, k2, k3]), P([1.0, k4, k5, k6])
    s = P([0.0, 1.0])
    # g′(r) = G(s) / D(s)², with s = r² and G = N·D + 2s (N′D − N D′) (primes: d/ds).
    # g′ > m  ⟺  G − m·D² > 0 wherever D ≠ 0; at s = 0 it is 1 − m > 0.
    slope = N * D + 2 * s * (N.deriv() * D - N * D.deriv()) - min_slope * D * D

    def first_positive_root(poly):
        poly = poly.trim()
        if poly.degree() < 1:
            return np.inf
        roots = poly.roots()
        real = roots[(np.abs(roots.imag) <= 1e-7 * np.maximum(1.0, np.abs(roots.real))) & (roots.real > 0)].real
        if real.size == 0:
            return np.inf
        root = float(real.min())
        dp = poly.deriv()
        for _ in range(3):  # polish (roots of a degree-6 polynomial lose a few digits)
            d = dp(root)
            if d == 0 or not np.isfinite(d):
                break
            root = root - poly(root) / d
        return root

    s_fold, s_pole = first_positive_root(slope), first_positive_root(D)
    if np.isinf(s_fold) and np.isinf(s_pole):
        return np.inf, np.inf
    if s_pole <= s_fold:  # g rises to +inf at the pole (else g′ would have vanished first)
        return float(np.sqrt(s_pole)), np.inf
    r = float(np.sqrt(s_fold))
    return r, r * float(N(s_fold)) / float(D(s_fold))


def _concrete_dist(dist) -> np.ndarray:
    d8 = dist_to_8(dist)
    if not is_concrete(d8):
        raise ValueError("argument `dist` must be concrete (not traced under jit/vmap/grad) for this NumPy check.")
    d = np.asarray(d8, dtype=np.float64)
    if not np.all(np.isfinite(d)):
        raise ValueError("argument `dist` holds NaN or infinite values.")
    return d


def radial_monotonic_limit(dist: Float[Array, "*batch ncoef"], r_max=np.inf, *, min_slope: float = 0.0) -> RadialMonotonicity:
    """Where the radial model g(r) = r·radial(r) stops being monotonic, and whether it is up to ``r_max``.

    The limit is the smallest positive root of g′(r) − ``min_slope`` (a
    polynomial of degree ≤ 6 in r² after clearing the denominator), found with
    NumPy's polynomial roots and polished, or the first pole of the rational
    denominator. For k1 < 0 alone it is r = sqrt(−1/(3 k1)). ``r_max`` is an
    *undistorted* normalised radius; ``dist`` may be batched (the result has its
    batch shape). NumPy only: not traceable.

    The tangential terms are not part of this radial check. They are small for
    real lenses, but where g′ gets small (a slope comparable to 6·|p1|, 6·|p2|)
    they can fold the 2D map before the radial fold: use ``min_slope`` (e.g.
    0.2) for a margin; ``Undistortion.converged`` checks the full 2D Jacobian
    per point.
    """
    d = _concrete_dist(dist)
    m = float(min_slope)
    if not 0.0 <= m < 1.0:
        raise ValueError(f"argument `min_slope` must be in [0, 1) (the slope at r = 0 is 1), got {min_slope!r}.")
    rmax = np.asarray(r_max, dtype=np.float64)
    batch = d.shape[:-1]
    r_lim = np.empty(batch)
    rd_lim = np.empty(batch)
    for idx in np.ndindex(batch):
        r_lim[idx], rd_lim[idx] = _radial_limit(d[idx], m)
    rmax_b = np.broadcast_to(rmax, np.broadcast_shapes(batch, rmax.shape))
    return RadialMonotonicity(np.asarray((r_lim > rmax_b) | np.isinf(r_lim)), r_lim, rd_lim, rmax_b)


def max_normalized_radius(K: Float[Array, "*batch 3 3"], image_size) -> Float[Array, "*batch"]:
    """Largest normalised radius |K⁻¹(u, v, 1)| over the image's four corners.

    The corners are the outer pixel edges, (−0.5, −0.5) and (W − 0.5, H − 0.5) in
    OpenCV's pixels (pixel centres at integers). These are *distorted*
    coordinates: the radius a pixel has before undistortion.
    """
    W, H = check_image_size(image_size)
    K = check_K(K, allow_skew=True)
    corners = jnp.asarray([[-0.5, -0.5], [W - 0.5, -0.5], [-0.5, H - 0.5], [W - 0.5, H - 0.5]], K.dtype)
    corners = jnp.broadcast_to(corners, K.shape[:-2] + (4, 2))
    xy = _remove_K(corners, K[..., None, :, :])
    return jnp.max(jnp.sqrt(jnp.sum(xy * xy, -1)), -1)


def radial_monotonic_over_image(dist: Float[Array, "*batch ncoef"], K: Float[Array, "*batch 3 3"],
                                image_size, *, min_slope: float = 0.0) -> RadialMonotonicity:
    """Is the radial model unfolded over the whole image? ``monotonic`` = rd_limit > corner radius.

    The image corners' distorted radius (``max_normalized_radius``) must lie
    below the fold's distorted radius ``rd_limit``: then every pixel has a
    unique undistorted preimage on the monotonic branch (radially), which is
    where ``undistort_normalized``'s bound holds. ``r_max`` in the result is the
    corner radius (distorted).
    """
    res = radial_monotonic_limit(dist, min_slope=min_slope)
    rd_img = np.asarray(max_normalized_radius(K, image_size), dtype=np.float64)
    shape = np.broadcast_shapes(res.rd_limit.shape, rd_img.shape)
    rd_img = np.broadcast_to(rd_img, shape)
    rd_lim = np.broadcast_to(res.rd_limit, shape)
    return RadialMonotonicity(np.asarray((rd_lim > rd_img) | np.isinf(rd_lim)), np.broadcast_to(res.r_limit, shape), rd_lim, rd_img)
