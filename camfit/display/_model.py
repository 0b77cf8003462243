"""The numbers behind ``calibrate_display``: each display eye's 3×4 matrix, its linear start and its fits.

One chain for every model. A session's eye (a "unit": one eye name in one
wearing) is an eye of the chapter: its orientation R_head_eye (tangent
increments δ on a stored reference quaternion, R = R_ref·Exp(δ)), its centre e
in the head frame and its frustum tangents (l, r, b, t)/|n|, plus for SPAAM's
11-dof matrix a skew s = K[0,1]/K[0,0]. Its OpenCV matrix is

    P = K · [R_cv | t_cv],   (R_cv, t_cv) = eye_to_opencv_frame(eye_transform(e, R)),
    K = frustum_to_intrinsics((l, r, b, t)/|n|, n = −1) with K[0,1] = s·fx,

and a head-frame point X reaches the pixel P·[X; 1] after the divide (OpenCV
pixels throughout; the seed's pixels are flipped at the door).

The "screen" model writes the same units through one screen per eye name: the
screen's axes (x̂ right along its rows, ŷ up, ẑ towards the viewer) are the
eye's axes (the off-axis "generalized perspective projection"), and the screen
is stored as seen from a fixed reference point a (the mean eye of its start):
its four edge tangents t_a = (L, R, B, T)·ι and ι = 1/|n_a|, the inverse of its
distance from a. An eye at q = Rᵀ(e − a) (screen axes) then sees the tangents

    t = (t_a − ι·(q_x, q_x, q_y, q_y)) / (1 + ι·q_z),

(the edges move by −q, the distance grows by q_z), smooth in ι down to the
screen at infinity (ι = 0). With one eye position per screen, moving the
screen along the eye's rays and scaling it keeps every pixel: ι is not
identifiable; two different eye positions triangulate it.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..camera import frustum_to_intrinsics, intrinsics_to_frustum
from ..camera._eye import eye_transform
from ..camera._pixels import eye_to_opencv_frame, flip_pixels, opencv_to_eye_frame
from ..fit._closed_form import decompose_projection, dlt_projection, robust_dlt_projection
from ..fit._model import robust_factor
from ..fit._solvers import solve_least_squares
from ..geometry._quaternion import quat_exp, quat_from_matrix, quat_multiply, quat_normalize, quat_to_matrix

SOLVER = "optimistix.levenberg_marquardt"
MAX_STEPS = 200
TOL = 1e-10
FAR = -100.0            # the far plane written into per-unit frusta (only the tangents reach the pixels)
TINY_DEPTH = 1e-9       # OpenCV depths below this are clamped in the residuals (a point behind the eye)

UNIT_NAMES = ("position.x", "position.y", "position.z", "rotation.x", "rotation.y", "rotation.z",
              "tan_left", "tan_right", "tan_down", "tan_up", "skew")
SCREEN_NAMES = ("rotation.x", "rotation.y", "rotation.z", "tan_left", "tan_right", "tan_down", "tan_up",
                "inverse_distance")


def _unit_frustum(tans):
    """The frustum (l, r, b, t, n, f) with n = −1 of four tangents: its window is the tangents themselves."""
    one = jnp.ones_like(tans[..., :1])
    return jnp.concatenate([tans, -one, FAR * one], -1)


def camera_matrix(R_head_eye, position, tans, skew, image_size):
    """(P_cv (3, 4), T_eye_head (4, 4), K (3, 3)) of an eye; broadcasts over leading axes."""
    T = eye_transform(position, R_head_eye)
    R_cv, t_cv = eye_to_opencv_frame(T)
    K = frustum_to_intrinsics(_unit_frustum(tans), image_size)
    K = K.at[..., 0, 1].set(skew * K[..., 0, 0])
    return K @ jnp.concatenate([R_cv, t_cv[..., None]], -1), T, K


def pixels_of(P, X):
    """P·[X; 1] after the divide, (N, 2) for P (3, 4) and X (N, 3); depths below TINY_DEPTH are clamped."""
    h = X @ P[:, :3].T + P[:, 3]
    w = h[:, 2:3]
    w = jnp.where(w > TINY_DEPTH, w, TINY_DEPTH)
    return h[:, :2] / w


def _rotation(qref, delta):
    return quat_to_matrix(quat_multiply(qref, quat_exp(delta)))


LOSS_CODES = {"linear": 0, "huber": 1, "cauchy": 2}


def _weighted(r, w, loss_code, scale, robust):
    """Residuals (…, N, 2) → the flat weighted vector; ``loss_code`` (traced) picks ρ, so one compiled fit serves
    every loss: ‖r̃‖² = ρ(‖r‖²) by ``camfit.fit._model.robust_factor``."""
    if robust:
        sq = jnp.sum(r * r, -1)
        f = jnp.where(loss_code == 1, robust_factor(sq, "huber", scale),
                      jnp.where(loss_code == 2, robust_factor(sq, "cauchy", scale), jnp.ones_like(sq)))
        r = r * f[..., None]
    return (r * jnp.sqrt(w)[..., None]).reshape(-1)


# ----------------------------------------------------------------------------------------------------------
# per-unit models: "dlt" (skew) and "frustum" (no skew)


def unit_camera(theta, qref, image_size, skew: bool):
    s = theta[10] if skew else jnp.zeros((), theta.dtype)
    return camera_matrix(_rotation(qref, theta[3:6]), theta[0:3], theta[6:10], s, image_size)


def _unit_residuals(theta, args, image_size, skew, robust=True):
    qref, X, uv, w, loss_code, scale = args
    P, _, _ = unit_camera(theta, qref, image_size, skew)
    return _weighted(pixels_of(P, X) - uv, w, loss_code, scale, robust)


def _dlt_eye(P, X, uv, w, image_size):
    """A DLT's eye: (P scaled to a unit last row, θ₀ with skew, q_ref, median OpenCV depth, median pixel error)."""
    K, R_cv, t_cv = decompose_projection(P)
    depth = X @ R_cv[2] + t_cv[2]
    med = jnp.nanmedian(jnp.where(w > 0, depth, jnp.nan))
    R_eh, t_eh = opencv_to_eye_frame(R_cv, t_cv)
    R_he = R_eh.T
    e = -R_he @ t_eh
    tans = intrinsics_to_frustum(K.at[0, 1].set(0.0), image_size, -1.0, FAR)[:4]
    theta = jnp.concatenate([e, jnp.zeros(3, X.dtype), tans, (K[0, 1] / K[0, 0])[None]])
    # P to the scale where its last row is a unit normal (the DLT's own scale is arbitrary).
    P = P / jnp.linalg.norm(P[2, :3]) * jnp.sign(jnp.linalg.det(P[:, :3]))
    h = X @ P[:, :3].T + P[:, 3]
    err = jnp.linalg.norm(h[:, :2] / jnp.where(h[:, 2:3] == 0, 1e-300, h[:, 2:3]) - uv, axis=-1)
    return P, theta, quat_normalize(quat_from_matrix(R_he)), med, jnp.nanmedian(jnp.where(w > 0, err, jnp.nan))


def _unit_start_one(X, uv, w, image_size):
    """Two linear starts of one unit, SPAAM's plain DLT and a Cauchy-reweighted one (``robust_dlt_projection``),
    each as ``_dlt_eye``, and the median depth of the plain DLT of the pixels flipped upside down (the mirror test)."""
    plain = _dlt_eye(dlt_projection(X, uv, w), X, uv, w, image_size)
    robust = _dlt_eye(robust_dlt_projection(X, uv, w), X, uv, w, image_size)
    uv_f = flip_pixels(uv, image_size[1])
    flipped = _dlt_eye(dlt_projection(X, uv_f, w), X, uv_f, w, image_size)
    return plain, robust, flipped[3]


@functools.lru_cache(maxsize=64)
def unit_start_fn(image_size):
    return jax.jit(jax.vmap(lambda X, uv, w: _unit_start_one(X, uv, w, image_size)))


@functools.lru_cache(maxsize=64)
def unit_solve_fn(image_size, skew):
    def one(theta0, qref, X, uv, w, loss_code, scale):
        fn = functools.partial(_unit_residuals, image_size=image_size, skew=skew)
        x, ok, steps, code = solve_least_squares(lambda t, a: fn(t, a), theta0, (qref, X, uv, w, loss_code, scale),
                                                 SOLVER, MAX_STEPS, TOL)
        return x, ok, steps

    return jax.jit(jax.vmap(one, in_axes=(0, 0, 0, 0, 0, None, None)))


@functools.lru_cache(maxsize=64)
def unit_outputs_fn(image_size, skew):
    def one(theta, qref, X, uv, w):
        P, T, K = unit_camera(theta, qref, image_size, skew)
        r = pixels_of(P, X) - uv
        J = jax.jacfwd(lambda t: _unit_residuals(t, (qref, X, uv, w, 0, 1.0), image_size, skew, False))(theta)
        return P, T, K, r, J

    return jax.jit(jax.vmap(one))


# ----------------------------------------------------------------------------------------------------------
# the "screen" model


def screen_unit_tangents(tans_a, inv_d, q):
    """The tangents seen from an eye at q (screen axes, relative to the reference point) of a screen (t_a, ι)."""
    shift = jnp.stack([q[..., 0], q[..., 0], q[..., 1], q[..., 1]], -1)
    return (tans_a - inv_d[..., None] * shift) / (1.0 + inv_d * q[..., 2])[..., None]


def screen_cameras(screens, qrefs, anchors, positions, unit_screen, image_size):
    """P, T, K of every unit (U, …) and its tangents and distance |n| to its screen plane, for screens (S, 8)."""
    R = _rotation(qrefs, screens[:, 0:3])[unit_screen]                   # (U, 3, 3) R_head_screen = R_head_eye
    q = jnp.einsum("uji,uj->ui", R, positions - anchors[unit_screen])     # Rᵀ(e − a)
    inv_d = screens[unit_screen, 7]
    tans = screen_unit_tangents(screens[unit_screen, 3:7], inv_d, q)
    P, T, K = camera_matrix(R, positions, tans, jnp.zeros_like(inv_d), image_size)
    return P, T, K, tans, (1.0 + inv_d * q[:, 2]) / inv_d


def _split_screen(theta, n_screens, fixed, screens_fixed):
    if fixed:
        return screens_fixed, theta.reshape(-1, 3)
    return theta[: 8 * n_screens].reshape(n_screens, 8), theta[8 * n_screens:].reshape(-1, 3)


def _screen_residuals(theta, args, image_size, n_screens, fixed, robust=True):
    """Pixel residuals of every unit, then its 3 prior rows ``prior·Rᵀ(e − c)`` (zero where ``prior`` is 0)."""
    screens_fixed, qrefs, anchors, unit_screen, X, uv, w, loss_code, scale, prior, centre = args
    screens, positions = _split_screen(theta, n_screens, fixed, screens_fixed)
    P, _, _, _, _ = screen_cameras(screens, qrefs, anchors, positions, unit_screen, image_size)
    pix = jax.vmap(pixels_of)(P, X)
    R = _rotation(qrefs, screens[:, 0:3])[unit_screen]
    q = jnp.einsum("uji,uj->ui", R, positions - centre)
    return jnp.concatenate([_weighted(pix - uv, w, loss_code, scale, robust), (prior * q).reshape(-1)])


@functools.lru_cache(maxsize=64)
def screen_solve_fn(image_size, n_screens, fixed):
    fn = functools.partial(_screen_residuals, image_size=image_size, n_screens=n_screens, fixed=fixed)

    def solve(theta0, args):
        x, ok, steps, _ = solve_least_squares(lambda t, a: fn(t, a), theta0, args, SOLVER, MAX_STEPS, TOL)
        return x, ok, steps

    return jax.jit(solve)


@functools.lru_cache(maxsize=64)
def screen_outputs_fn(image_size, n_screens, fixed):
    def out(theta, args):
        screens_fixed, qrefs, anchors, unit_screen, X, uv, w = args[:7]
        screens, positions = _split_screen(theta, n_screens, fixed, screens_fixed)
        P, T, K, tans, dist = screen_cameras(screens, qrefs, anchors, positions, unit_screen, image_size)
        r = jax.vmap(pixels_of)(P, X) - uv
        J = jax.jacfwd(lambda t: _screen_residuals(t, args, image_size, n_screens, fixed, False))(theta)
        return P, T, K, tans, dist, r, J

    return jax.jit(out)


def _eye_start_one(R, anchor, tans_a, inv_d, X, uv, w, image_size):
    """Linear start of one eye's centre for a known screen: 2 equations per alignment, 3 unknowns.

    With p = Rᵀ(X − a) and (x_s, y_s) the alignment's pixel as tangents of the screen seen from a:
    q_x(1 + ι p_z) + q_z(x_s − ι p_x) = p_x + x_s p_z, likewise for y. Returns (e, s_min/s_max of the system).
    """
    K = frustum_to_intrinsics(_unit_frustum(tans_a), image_size)
    xs = (uv[:, 0] - K[0, 2]) / K[0, 0]
    ys = -(uv[:, 1] - K[1, 2]) / K[1, 1]
    p = (X - anchor) @ R
    z = jnp.zeros_like(xs)
    a1 = jnp.stack([1 + inv_d * p[:, 2], z, xs - inv_d * p[:, 0]], -1)
    a2 = jnp.stack([z, 1 + inv_d * p[:, 2], ys - inv_d * p[:, 1]], -1)
    A = jnp.concatenate([a1 * w[:, None], a2 * w[:, None]], 0)
    b = jnp.concatenate([(p[:, 0] + xs * p[:, 2]) * w, (p[:, 1] + ys * p[:, 2]) * w], 0)
    cs = jnp.maximum(jnp.linalg.norm(A, axis=0), 1e-300)
    s = jnp.linalg.svd(A / cs, compute_uv=False)
    q = jnp.linalg.lstsq(A / cs, b)[0] / cs
    return anchor + R @ q, s[-1] / s[0]


@functools.lru_cache(maxsize=64)
def eye_start_fn(image_size):
    return jax.jit(jax.vmap(lambda R, a, t, i, X, uv, w: _eye_start_one(R, a, t, i, X, uv, w, image_size)))


@functools.lru_cache(maxsize=16)
def screen_cameras_fn(image_size):
    return jax.jit(lambda s, q, a, e, us: screen_cameras(s, q, a, e, us, image_size))


def screen_matrix_rotation(screens, qrefs):
    """R_head_screen (S, 3, 3) of screen parameter rows."""
    return np.asarray(_rotation(jnp.asarray(qrefs), jnp.asarray(screens)[:, 0:3]))
