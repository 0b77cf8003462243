"""The numbers behind ``calibrate_display``: each display eye's 3×4 matrix, its linear start and its fits.

One chain for every model. A session's eye (a "unit": one eye name in one
wearing) is an eye of the chapter: its orientation R_head_eye (tangent
increments δ on a stored reference quaternion, R = R_ref·Exp(δ)), its centre e
in the head frame and its frustum tangents (l, r, b, t)/|n|, plus for SPAAM's
11-dof matrix a skew s = K[0,1]/K[0,0]. Its OpenCV matrix is

    P = K · [R_cv | t_cv],   (R_cv, t_cv) = eye_to_opencv_frame(eye_transform(e, R)),
    K = frustum_to_intrinsics((l, r, b, t)/|n|, n = −1) with K[0,1] = s·fx,

and a head-frame point X reaches the pixel P·[X; 1] after the divide (OpenCV
pixels throughout; LaValle's are flipped at the door).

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
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ..camera import frustum_to_intrinsics, intrinsics_to_frustum
from ..camera._eye import eye_transform
from ..camera._pixels import eye_to_opencv_frame, flip_pixels, opencv_to_eye_frame
from ..fit._closed_form import decompose_projection, dlt_projection, robust_dlt_projection
from ..fit._model import robust_factor
from ..geometry._quaternion import quat_exp, quat_from_matrix, quat_multiply, quat_normalize, quat_to_matrix

FAR = -100.0            # the far plane written into per-unit frusta (only the tangents reach the pixels)
TINY_DEPTH = 1e-9       # OpenCV depths below this are clamped in the residuals (a point behind the eye)

UNIT_NAMES = ("position.x", "position.y", "position.z", "rotation.x", "rotation.y", "rotation.z",
              "tan_left", "tan_right", "tan_down", "tan_up", "skew")
SCREEN_NAMES = ("rotation.x", "rotation.y", "rotation.z", "tan_left", "tan_right", "tan_down", "tan_up",
                "inverse_distance")
LOSS_CODES = {"linear": 0, "huber": 1, "cauchy": 2}


class EyeCamera(NamedTuple):
    P: Float[Array, "*b 3 4"]             # OpenCV pixels of homogeneous head-frame points
    T_eye_head: Float[Array, "*b 4 4"]
    K: Float[Array, "*b 3 3"]


class ScreenCameras(NamedTuple):
    P: Float[Array, "U 3 4"]
    T_eye_head: Float[Array, "U 4 4"]
    K: Float[Array, "U 3 3"]
    tangents: Float[Array, "U 4"]         # (l, r, b, t)/|n| of each unit's eye
    distance: Float[Array, " U"]          # |n|: from each eye to its screen plane


class DltEye(NamedTuple):
    """One linear start of a unit: SPAAM's DLT and the eye it decomposes into."""

    P: Float[Array, "3 4"]                # scaled to a unit last row
    theta: Float[Array, " 11"]            # UNIT_NAMES, rotation δ = 0 on ``qref``
    qref: Float[Array, " 4"]              # R_head_eye of the decomposition
    median_depth: Float[Array, ""]        # OpenCV depth of the alignments (negative: behind the eye)
    median_error: Float[Array, ""]        # px, of the DLT's own pixels


class UnitStart(NamedTuple):
    plain: DltEye                         # SPAAM's DLT
    robust: DltEye                        # the Cauchy-reweighted DLT (``robust_dlt_projection``)
    flipped_depth: Float[Array, ""]       # the median depth of the DLT of the pixels upside down (mirror test)


class UnitOutputs(NamedTuple):
    camera: EyeCamera
    residuals: Float[Array, "N 2"]        # predicted − observed, OpenCV pixels
    jacobian: Float[Array, "2N p"]        # of the weighted, unscaled residuals (the statistics')


class ScreenOutputs(NamedTuple):
    cameras: ScreenCameras
    residuals: Float[Array, "U N 2"]
    jacobian: Float[Array, "m p"]         # pixel rows then the prior rows, unscaled


class ScreenData(NamedTuple):
    """What the screen model's residuals read besides θ: the screens' references, the alignments, the prior."""

    screens: Float[Array, "S 8"]          # the rows held fixed (with ``fixed``; else the start's, unused)
    qrefs: Float[Array, "S 4"]            # each screen's reference rotation
    anchors: Float[Array, "S 3"]          # each screen's reference point a (head frame)
    unit_screen: Int[Array, " U"]        # the screen of each unit
    X: Float[Array, "U N 3"]
    uv: Float[Array, "U N 2"]             # OpenCV pixels
    w: Float[Array, "U N"]                # 1 for an alignment, 0 for padding
    prior: Float[Array, "U 3"]            # 1/σ of the prior on each eye centre (screen axes; 0: none)
    centre: Float[Array, "U 3"]           # the prior's centre


class EyeStart(NamedTuple):
    position: Float[Array, " 3"]
    conditioning: Float[Array, ""]        # s_min/s_max of the linear system (0: the alignments lie on one ray)


def _unit_frustum(tans):
    """The frustum (l, r, b, t, n, f) with n = −1 of four tangents: its window is the tangents themselves."""
    one = jnp.ones_like(tans[..., :1])
    return jnp.concatenate([tans, -one, FAR * one], -1)


def camera_matrix(R_head_eye: Float[Array, "*b 3 3"], position: Float[Array, "*b 3"], tans: Float[Array, "*b 4"],
                  skew: Float[Array, "*b"], image_size) -> EyeCamera:
    """The eye's P_cv (3, 4), T_eye_head (4, 4) and K (3, 3); broadcasts over leading axes."""
    T = eye_transform(position, R_head_eye)
    R_cv, t_cv = eye_to_opencv_frame(T)
    K = frustum_to_intrinsics(_unit_frustum(tans), image_size)
    K = K.at[..., 0, 1].set(skew * K[..., 0, 0])
    return EyeCamera(K @ jnp.concatenate([R_cv, t_cv[..., None]], -1), T, K)


def pixels_of(P: Float[Array, "3 4"], X: Float[Array, "N 3"]) -> Float[Array, "N 2"]:
    """P·[X; 1] after the divide, (N, 2) for P (3, 4) and X (N, 3); depths below TINY_DEPTH are clamped."""
    h = X @ P[:, :3].T + P[:, 3]
    w = h[:, 2:3]
    w = jnp.where(w > TINY_DEPTH, w, TINY_DEPTH)
    return h[:, :2] / w


def rotation(qref: Float[Array, "*b 4"], delta: Float[Array, "*b 3"]) -> Float[Array, "*b 3 3"]:
    """R = R(q_ref)·Exp(δ): the rotation of a tangent increment on its reference quaternion."""
    return quat_to_matrix(quat_multiply(qref, quat_exp(delta)))


def robust_scaled(r: Float[Array, "*b 2"], loss_code, scale) -> Float[Array, "*b 2"]:
    """Residuals (…, 2) scaled so that ‖r̃‖² = ρ(‖r‖²) (``camfit.fit._model.robust_factor``); ``loss_code``
    (traced) picks ρ, so one compiled fit serves every loss."""
    sq = jnp.sum(r * r, -1)
    f = jnp.where(loss_code == 1, robust_factor(sq, "huber", scale),
                  jnp.where(loss_code == 2, robust_factor(sq, "cauchy", scale), jnp.ones_like(sq)))
    return r * f[..., None]


# ----------------------------------------------------------------------------------------------------------
# per-unit models: "dlt" (skew) and "frustum" (no skew)


def unit_camera(theta: Float[Array, " p"], qref: Float[Array, " 4"], image_size, skew: bool) -> EyeCamera:
    """A unit's eye θ (``UNIT_NAMES``; the skew only with ``skew``) as its camera."""
    s = theta[10] if skew else jnp.zeros((), theta.dtype)
    return camera_matrix(rotation(qref, theta[3:6]), theta[0:3], theta[6:10], s, image_size)


def unit_alignment_residual(theta: Float[Array, " p"], qref: Float[Array, " 4"], X: Float[Array, " 3"],
                            uv: Float[Array, " 2"], loss_code, scale, image_size, skew: bool) -> Float[Array, " 2"]:
    """One alignment's robust-scaled pixel residual (2,) of a unit's eye θ: what the fit minimises."""
    r = pixels_of(unit_camera(theta, qref, image_size, skew).P, X[None])[0] - uv
    return robust_scaled(r, loss_code, scale)


def _dlt_eye(P, X, uv, w, image_size) -> DltEye:
    """A DLT's eye: P scaled to a unit last row, θ₀ with skew, q_ref, median OpenCV depth and pixel error."""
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
    return DltEye(P, theta, quat_normalize(quat_from_matrix(R_he)), med,
                  jnp.nanmedian(jnp.where(w > 0, err, jnp.nan)))


def _unit_start_one(X, uv, w, image_size) -> UnitStart:
    plain = _dlt_eye(dlt_projection(X, uv, w), X, uv, w, image_size)
    robust = _dlt_eye(robust_dlt_projection(X, uv, w), X, uv, w, image_size)
    uv_f = flip_pixels(uv, image_size[1])
    flipped = _dlt_eye(dlt_projection(X, uv_f, w), X, uv_f, w, image_size)
    return UnitStart(plain, robust, flipped.median_depth)


@functools.lru_cache(maxsize=64)
def unit_start_fn(image_size):
    """The units' linear starts (``UnitStart``, vmapped over units): SPAAM's DLT, a Cauchy-reweighted one and the
    mirror test's depth."""
    return jax.jit(jax.vmap(lambda X, uv, w: _unit_start_one(X, uv, w, image_size)))


@functools.lru_cache(maxsize=64)
def unit_outputs_fn(image_size, skew):
    """``UnitOutputs`` at the optimum, vmapped over units."""
    def one(theta, qref, X, uv, w):
        cam = unit_camera(theta, qref, image_size, skew)

        def weighted(t):
            return ((pixels_of(unit_camera(t, qref, image_size, skew).P, X) - uv) * jnp.sqrt(w)[:, None]).reshape(-1)

        return UnitOutputs(cam, pixels_of(cam.P, X) - uv, jax.jacfwd(weighted)(theta))

    return jax.jit(jax.vmap(one))


# ----------------------------------------------------------------------------------------------------------
# the "screen" model


def screen_unit_tangents(tans_a: Float[Array, "*b 4"], inv_d: Float[Array, "*b"], q: Float[Array, "*b 3"]
                         ) -> Float[Array, "*b 4"]:
    """The tangents seen from an eye at q (screen axes, relative to the reference point) of a screen (t_a, ι)."""
    shift = jnp.stack([q[..., 0], q[..., 0], q[..., 1], q[..., 1]], -1)
    return (tans_a - inv_d[..., None] * shift) / (1.0 + inv_d * q[..., 2])[..., None]


def screen_cameras(screens: Float[Array, "S 8"], qrefs: Float[Array, "S 4"], anchors: Float[Array, "S 3"],
                   positions: Float[Array, "U 3"], unit_screen: Int[Array, " U"], image_size) -> ScreenCameras:
    """Every unit's camera (U, …), tangents and distance |n| to its screen plane, for screen rows (S, 8)."""
    R = rotation(qrefs, screens[:, 0:3])[unit_screen]                     # (U, 3, 3) R_head_screen = R_head_eye
    q = jnp.einsum("uji,uj->ui", R, positions - anchors[unit_screen])     # Rᵀ(e − a)
    inv_d = screens[unit_screen, 7]
    tans = screen_unit_tangents(screens[unit_screen, 3:7], inv_d, q)
    cam = camera_matrix(R, positions, tans, jnp.zeros_like(inv_d), image_size)
    return ScreenCameras(*cam, tans, (1.0 + inv_d * q[:, 2]) / inv_d)


def eye_prior_rows(screens: Float[Array, "S 8"], qrefs: Float[Array, "S 4"], positions: Float[Array, "U 3"],
                   unit_screen: Int[Array, " U"], prior: Float[Array, "U 3"], centre: Float[Array, "U 3"]
                   ) -> Float[Array, "U 3"]:
    """The prior's rows ``prior·Rᵀ(e − c)`` (U, 3) in each eye's screen axes (zero where ``prior`` is 0)."""
    R = rotation(qrefs, screens[:, 0:3])[unit_screen]
    return prior * jnp.einsum("uji,uj->ui", R, positions - centre)


def split_screen(theta, n_screens, fixed, screens_fixed):
    """(screen rows (S, 8), eye centres (U, 3)) of the screen model's flat θ (the rows alone when not ``fixed``)."""
    if fixed:
        return screens_fixed, theta.reshape(-1, 3)
    return theta[: 8 * n_screens].reshape(n_screens, 8), theta[8 * n_screens:].reshape(-1, 3)


@functools.lru_cache(maxsize=64)
def screen_outputs_fn(image_size, n_screens, fixed):
    """``ScreenOutputs`` at the optimum θ for the screen fit's ``ScreenData``."""
    def pixel_residuals(theta, d):
        screens, positions = split_screen(theta, n_screens, fixed, d.screens)
        cams = screen_cameras(screens, d.qrefs, d.anchors, positions, d.unit_screen, image_size)
        return cams, jax.vmap(pixels_of)(cams.P, d.X) - d.uv

    def weighted(theta, d):
        screens, positions = split_screen(theta, n_screens, fixed, d.screens)
        r = pixel_residuals(theta, d)[1] * jnp.sqrt(d.w)[..., None]
        prior = eye_prior_rows(screens, d.qrefs, positions, d.unit_screen, d.prior, d.centre)
        return jnp.concatenate([r.reshape(-1), prior.reshape(-1)])

    def out(theta, d):
        cams, r = pixel_residuals(theta, d)
        return ScreenOutputs(cams, r, jax.jacfwd(weighted)(theta, d))

    return jax.jit(out)


def _eye_start_one(R, anchor, tans_a, inv_d, X, uv, w, image_size) -> EyeStart:
    """Linear start of one eye's centre for a known screen: 2 equations per alignment, 3 unknowns.

    With p = Rᵀ(X − a) and (x_s, y_s) the alignment's pixel as tangents of the screen seen from a:
    q_x(1 + ι p_z) + q_z(x_s − ι p_x) = p_x + x_s p_z, likewise for y.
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
    return EyeStart(anchor + R @ q, s[-1] / s[0])


@functools.lru_cache(maxsize=64)
def eye_start_fn(image_size):
    """``EyeStart`` of every unit for its known screen, vmapped over units."""
    return jax.jit(jax.vmap(lambda R, a, t, i, X, uv, w: _eye_start_one(R, a, t, i, X, uv, w, image_size)))


@functools.lru_cache(maxsize=16)
def screen_cameras_fn(image_size):
    return jax.jit(lambda s, q, a, e, us: screen_cameras(s, q, a, e, us, image_size))


def screen_matrix_rotation(screens, qrefs):
    """R_head_screen (S, 3, 3) of screen parameter rows."""
    return np.asarray(rotation(jnp.asarray(qrefs), jnp.asarray(screens)[:, 0:3]))
