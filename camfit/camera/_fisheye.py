"""The Kannala–Brandt fisheye model with k1–k4, exactly as OpenCV's ``cv2.fisheye``.

Convention: points in OpenCV's camera frame (x right, y down, z forward), pixels in OpenCV's convention
(pixel centres at integers). Parameters are a trailing axis of ``FISHEYE_FIELDS``,
(fx, fy, cx, cy, k1, k2, k3, k4, alpha), alpha being cv2.fisheye's skew. With θ the angle of the point
from the optical axis and ρ = √(X² + Y²)::

    θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)
    (x', y') = θ_d · (X, Y) / ρ
    u = fx (x' + alpha y') + cx,   v = fy y' + cy

OpenCV takes θ = atan(r) of the normalised r = ρ/Z; here θ = atan2(ρ, Z), the same for Z > 0 and also
defined beyond 90° off the axis (lenses wider than 180°). On the axis (ρ → 0) θ_d/ρ is replaced by its
series (1 − ρ²/(3Z²))/Z, so values and gradients stay finite there (the double-where guard).

The inverse (``fisheye_unproject``, ``fisheye_undistort_points``) solves θ_d(θ) = |(x', y')| for θ by
Newton's method, as cv2.fisheye.undistortPoints does; its derivatives are those of the exact inverse
(implicit function theorem), not of the iterations.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .._checks import check_trailing
from ._distortion import _apply_K, _intrinsic_matrix, _remove_K

FISHEYE_FIELDS = ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4", "alpha")
"""cv2.fisheye's intrinsics, in the order of its Jacobian's columns (f, c, k, then the skew alpha)."""

FISHEYE_ITERATIONS = 20
"""Newton steps of the inverse θ_d ↦ θ (cv2.fisheye.undistortPoints takes at most 10)."""

_AXIS_RATIO = 1e-4
"""ρ/Z below which θ/ρ is its two-term series (the series' error, (ρ/Z)⁴/5, is below float64's eps)."""


def _inputs(params, values, name: str, n: int):
    """``params`` (…, 9) and ``values`` (…, n) checked and in one float dtype."""
    p = check_trailing("params", params, (9,))
    v = check_trailing(name, values, (n,))
    dtype = jnp.result_type(p.dtype, v.dtype)
    return [p[..., i].astype(dtype) for i in range(9)], v.astype(dtype)


def _theta_poly(t2, k):
    """θ_d/θ = 1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸ and its derivative dθ_d/dθ, of t2 = θ²."""
    poly = 1 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3])))
    dpoly = 1 + t2 * (3 * k[0] + t2 * (5 * k[1] + t2 * (7 * k[2] + t2 * 9 * k[3])))
    return poly, dpoly


def _fisheye_normalized(points, k):
    """(x', y') of camera-frame points and the mask where the model is valid (θ_d increasing in θ)."""
    X, Y, Z = points[..., 0], points[..., 1], points[..., 2]
    rho2 = X * X + Y * Y
    near_axis = (Z > 0) & (rho2 <= (_AXIS_RATIO * Z) ** 2)
    degenerate = (rho2 == 0) & ~near_axis  # the origin, or behind the camera on its axis
    rho = jnp.sqrt(jnp.where(near_axis | degenerate, jnp.ones_like(rho2), rho2))
    theta = jnp.arctan2(rho, Z)
    z_safe = jnp.where(near_axis, Z, jnp.ones_like(Z))
    ratio = jnp.where(near_axis, (1 - rho2 / (3 * z_safe * z_safe)) / z_safe, theta / rho)  # θ/ρ
    poly, dpoly = _theta_poly(jnp.where(near_axis, rho2 / (z_safe * z_safe), theta * theta), k)
    scale = ratio * poly
    valid = ~degenerate & (dpoly > 0)
    return jnp.stack([X * scale, Y * scale], -1), valid


def fisheye_project(params: Float[Array, "*batch 9"], points_cam: Float[Array, "*batch 3"]
                    ) -> tuple[Float[Array, "*batch 2"], Bool[Array, "*batch"]]:
    """Pixels of camera-frame points as cv2.fisheye.projectPoints computes them, and where the model is valid.

    ``params`` holds ``FISHEYE_FIELDS``. ``valid`` is false at the origin, behind the camera on its axis, and
    where θ_d stops increasing with θ (dθ_d/dθ ≤ 0, past the lens' fold). Values and gradients are finite
    everywhere, on the optical axis included.
    """
    (fx, fy, cx, cy, k1, k2, k3, k4, alpha), X = _inputs(params, points_cam, "points_cam", 3)
    xy, valid = _fisheye_normalized(X, (k1, k2, k3, k4))
    return _apply_K(xy, _intrinsic_matrix(fx, fy, cx, cy, fx * alpha)), valid


def fisheye_distort_points(xy_undistorted: Float[Array, "*batch 2"], params: Float[Array, "*batch 9"]
                           ) -> Float[Array, "*batch 2"]:
    """cv2.fisheye.distortPoints: undistorted normalised points (X/Z, Y/Z) → distorted pixels."""
    xy = check_trailing("xy_undistorted", xy_undistorted, (2,))
    return fisheye_project(params, jnp.concatenate([xy, jnp.ones_like(xy[..., :1])], -1))[0]


@partial(jax.custom_jvp, nondiff_argnums=(2,))
def _solve_theta(theta_d, k, iterations):
    """θ with θ·poly(θ) = θ_d, by Newton from θ = θ_d, kept in [0, π]."""

    def step(_, theta):
        poly, dpoly = _theta_poly(theta * theta, k)
        good = dpoly > 0
        fix = (theta * poly - theta_d) / jnp.where(good, dpoly, jnp.ones_like(dpoly))
        return jnp.clip(jnp.where(good, theta - fix, 0.5 * theta), 0, jnp.pi)

    return jax.lax.fori_loop(0, iterations, step, theta_d)


@_solve_theta.defjvp
def _solve_theta_jvp(iterations, primals, tangents):
    # Implicit function theorem on θ·poly(θ, k) = θ_d: dθ = (dθ_d − Σ θ^(2i+3) dk_i) / θ_d′(θ).
    theta_d, k = primals
    dtheta_d, dk = tangents
    theta = _solve_theta(theta_d, k, iterations)
    _, dpoly = _theta_poly(theta * theta, k)
    t2 = theta * theta
    dk_term = theta * t2 * (dk[0] + t2 * (dk[1] + t2 * (dk[2] + t2 * dk[3])))
    return theta, (dtheta_d - dk_term) / jnp.where(dpoly > 0, dpoly, jnp.ones_like(dpoly))


def fisheye_unproject(params: Float[Array, "*batch 9"], pixels: Float[Array, "*batch 2"]
                      ) -> tuple[Float[Array, "*batch 3"], Bool[Array, "*batch"]]:
    """Unit rays in the camera frame of distorted pixels, and where the inverse is valid and converged.

    The skew is removed exactly (y' = (v − cy)/fy, x' = (u − cx)/fx − alpha y'); then θ solves
    θ_d(θ) = |(x', y')| (``FISHEYE_ITERATIONS`` Newton steps) and the ray is (sin θ (x', y')/θ_d, cos θ).
    ``valid``: θ_d(θ) matches to 1000 eps·max(1, θ_d) on the increasing branch of θ_d. Near the axis sin θ/θ_d
    and cos θ are their series, so values and gradients are finite at the principal point.
    """
    (fx, fy, cx, cy, k1, k2, k3, k4, alpha), px = _inputs(params, pixels, "pixels", 2)
    dtype = px.dtype
    m = _remove_K(px, _intrinsic_matrix(fx, fy, cx, cy, fx * alpha))
    r2 = jnp.sum(m * m, -1)
    near = r2 < _AXIS_RATIO ** 2
    theta_d = jnp.sqrt(jnp.where(near, jnp.ones_like(r2), r2))
    k = tuple(jnp.broadcast_to(c, r2.shape) for c in (k1, k2, k3, k4))
    theta = _solve_theta(jnp.broadcast_to(theta_d, r2.shape), k, FISHEYE_ITERATIONS)
    s = jnp.where(near, 1 - (k1 + 1 / 6) * r2, jnp.sin(theta) / theta_d)
    c = jnp.where(near, 1 - r2 / 2, jnp.cos(theta))
    poly, dpoly = _theta_poly(theta * theta, k)
    err = jnp.abs(jax.lax.stop_gradient(theta * poly - theta_d))
    valid = near | ((err <= 1000 * jnp.finfo(dtype).eps * jnp.maximum(1, theta_d)) & (dpoly > 0))
    return jnp.concatenate([m * s[..., None], c[..., None]], -1), valid


def fisheye_undistort_points(pixels: Float[Array, "*batch 2"], params: Float[Array, "*batch 9"]
                             ) -> tuple[Float[Array, "*batch 2"], Bool[Array, "*batch"]]:
    """cv2.fisheye.undistortPoints (no R, no P): distorted pixels → undistorted normalised (X/Z, Y/Z).

    ``valid`` adds θ < 90° to ``fisheye_unproject``'s (a point at or past 90° has no normalised image).
    (OpenCV ignores the skew here; this is the exact inverse of ``fisheye_project``, equal for alpha = 0.)
    """
    ray, valid = fisheye_unproject(params, pixels)
    front = ray[..., 2] > 0
    z = jnp.where(front, ray[..., 2], jnp.ones_like(ray[..., 2]))
    return ray[..., :2] / z[..., None], valid & front
