"""Fast whole stereo calibration from views of a planar board (cv2.stereoCalibrate's model).

``calibrate_stereo_fast`` fits, jointly, both cameras' intrinsics (fx, fy, cx,
cy) and distortion (OpenCV's k1 k2 p1 p2 k3), the board's pose in the left
camera for every view, and the stereo relation p_right = R·p_left + T, from the
board's corners seen by both cameras — the problem cv2.stereoCalibrate solves.
It needs no initial guess (like stereoCalibrate without
CALIB_USE_INTRINSIC_GUESS); given intrinsics it starts from them (like
CALIB_USE_INTRINSIC_GUESS) or holds them (``fix_intrinsics=True``, like
CALIB_FIX_INTRINSIC). It is the specialised fast path of ``camfit.fit`` for this
model (free stereo, per-eye frustum, radtan5 distortion): the same optimum,
reached another way.

- Frames: OpenCV's camera frame (x right, y down, looking down +z) throughout,
  p_left = R_v·X + t_v for view v; the map to camfit's eyes is
  ``camfit.opencv_to_eye`` / F = diag(1, −1, −1) (docs/conventions.md).
- Start (closed form, inside the same compiled call): each image's homography
  (Hartley-normalised DLT); without intrinsics, each camera's focal lengths by
  Zhang's constraints with the principal point at the image centre and no
  distortion (as cv2.calibrateCamera starts); the poses from the homographies;
  the stereo relation as the per-component median over views of the relative
  poses (as cv2.stereoCalibrate starts). With given intrinsics the corners are
  undistorted first (OpenCV's 5 fixed-point steps).
- Refinement: Levenberg–Marquardt (Marquardt's diagonal scaling, Nielsen's
  damping update) on 24 global parameters (9 intrinsics per eye, 6 for R, T)
  and 6 per view. Rotations are updated in the tangent space, R ← Exp(δ)·R.
  The Jacobian is analytic: the distortion's ∂/∂(x, y) and ∂/∂coefficients from
  ``camfit.camera._distortion`` (the one home of the model and of its derivatives), the
  rigid chain written out. One pass over the corners per iteration gives the
  cost, the per-view blocks of JᵀJ and Jᵀr; the normal equations are reduced by
  the Schur complement over the per-view poses (6×6 blocks) to a 24×24 system,
  solved by Cholesky. The loop is camfit's one Levenberg–Marquardt loop
  (``camfit.numerics.levenberg_marquardt``) with its one stopping rule
  (``step_small``, tol = ``xtol``; at the rounding floor, once the steps stop
  shrinking).
- Corners missing from a view (NaN, or ``mask``) get weight 0 in that view.
- Uncertainty: σ of the intrinsics and of R, T from σ²·S⁻¹ at the optimum, S the
  Schur complement (the poses eliminated), as in ``camfit.fit``'s report.
- Compilation: once per (views, corners, dtype, options); everything — start,
  iterations, result — is one XLA executable. It is pure JAX: pixels with a
  leading batch axis calibrate many rigs in one vmapped call.
"""

from __future__ import annotations

import functools
import warnings
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._compile_cache import Stages, call_traced_once, compiled_once, persistent_cache_dir, program_made
from .._checks import check_trailing, is_concrete
from ..camera._distortion import _distort_with_jacobian, undistort_normalized
from ..numerics import (BOARD_PLANAR_RTOL, COLLINEAR_RTOL, CONFIG, NormalEquations, block_solve, levenberg_marquardt,
                        planarity, predicted_decrease, scaled_inverse, scaled_step, schur_complement, solve_damped)
from ..fit._closed_form import (dlt_homography, focal_from_homographies, median_focal_from_homographies, plane_frame,
                                pose_from_homography)
from ..camera._intrinsics import check_K
from ..camera._pixels import check_image_size
from ..camera._stereo import EYES as STEREO_EYES
from ._view_checks import check_view_count, refuse_bad_views, suspect_rigs, untrusted_sigma
from ..geometry._rotvec import matrix_to_rotvec, rotvec_to_matrix
from .._sharding import batch_layout, compute_dtype, finish, per_device, place_batch

EYES = STEREO_EYES[:2]   # ("left", "right")
INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
INTRINSIC_NAMES_8 = INTRINSIC_NAMES + ("k4", "k5", "k6")   # distortion="rational8" (CALIB_RATIONAL_MODEL)
N_GLOBAL = 24  # radtan5: 9 intrinsics per eye, then R (3, tangent), T (3); rational8: 12 per eye (30)
DISTORTION_MODELS = {"none": 5, "radtan5": 5, "rational8": 8}


class FitInputs(NamedTuple):
    """What a joint fit saw besides the pixels, kept with its result so that its JᵀJ can be formed again
    (``_uncertainty.projection_uncertainty``): the board's corners per view, each corner's √weight in the fit
    (0 where unseen or masked), and P of g = P·θ (the flags' held and tied parameters)."""

    object_points: Float[Array, "*B V N 3"]
    weights: Float[Array, "*B V N"]
    tie: Float[Array, "*B G G"]

_DEGENERATE_DOC = ("Why the σ cannot be trusted (a degenerate set of views: ``calib._view_checks.untrusted_sigma``), "
                   "or \"\" where it can; an array of them over a batch; on the host, from the result's fields.")


class StereoCalibration(NamedTuple):
    """What ``calibrate_stereo_fast`` returns (OpenCV's conventions and units of the board).

    - ``K_left``, ``K_right``: (3, 3) camera matrices; ``dist_left``, ``dist_right``: (5,) k1 k2 p1 p2 k3.
    - ``R``, ``T``: p_right = R·p_left + T (as cv2.stereoCalibrate).
    - ``rvecs``, ``tvecs``: (V, 3) board → left camera per view (as cv2.calibrateCamera's).
    - ``rms_px``: √(mean squared corner error) over both cameras' corners (stereoCalibrate's return value).
    - ``per_view_rms_px``: (V, 2) the same per view and camera. (``rms`` and ``per_view_rms``: their old,
      deprecated names.)
    - ``iterations``: Levenberg–Marquardt passes; ``converged``: the step criterion was met.
    - ``stddev_left``, ``stddev_right``: (9,) standard deviations of fx fy cx cy k1 k2 p1 p2 k3;
      ``stddev_R`` (3,) of R's rotation vector (radians, a left perturbation R ← Exp(δ)R),
      ``stddev_T`` (3,) of T: σ²·(JᵀJ)⁻¹ with σ² = Σr² / (2·corners − free parameters) (as
      cv2.calibrateCameraExtended's stdDeviations), the per-view poses eliminated. Held
      parameters have 0.
    - ``observations``: what the fit saw besides the pixels (``FitInputs``), for ``projection_uncertainty``.
    """

    K_left: Float[Array, "*B 3 3"]
    dist_left: Float[Array, "*B 5"]
    K_right: Float[Array, "*B 3 3"]
    dist_right: Float[Array, "*B 5"]
    R: Float[Array, "*B 3 3"]
    T: Float[Array, "*B 3"]
    rvecs: Float[Array, "*B V 3"]
    tvecs: Float[Array, "*B V 3"]
    rms_px: Float[Array, "*B"]
    per_view_rms_px: Float[Array, "*B V 2"]
    iterations: Int[Array, "*B"]
    converged: Bool[Array, "*B"]
    stddev_left: Float[Array, "*B 9"]
    stddev_right: Float[Array, "*B 9"]
    stddev_R: Float[Array, "*B 3"]
    stddev_T: Float[Array, "*B 3"]
    observations: FitInputs | None = None

    rms = property(lambda self: _renamed(self, "rms", "rms_px"), doc="Deprecated: ``rms_px``.")
    per_view_rms = property(lambda self: _renamed(self, "per_view_rms", "per_view_rms_px"),
                            doc="Deprecated: ``per_view_rms_px``.")
    degenerate = property(lambda self: untrusted_sigma(np.stack([self.K_left, self.K_right]), np.stack(
        [self.stddev_left, self.stddev_right]), self.rvecs, EYES), doc=_DEGENERATE_DOC)


def _renamed(result, old: str, new: str):
    """A result's field ``new`` read by its old name ``old``, with a DeprecationWarning naming the new one."""
    warnings.warn(f"{type(result).__name__}.{old} is deprecated; use .{new}", DeprecationWarning, stacklevel=3)
    return getattr(result, new)


# ---------------------------------------------------------------------------------------------
# The model and its Jacobian


def _d8(intr):
    """OpenCV's 8 distortion coefficients of a 9- or 12-vector of intrinsics (k4..k6 zero for 9)."""
    if intr.shape[-1] == 12:
        return intr[4:12]
    z = jnp.zeros((1,), intr.dtype)
    return jnp.concatenate([intr[4:9], z, z, z])


def _eye_rows(p, intr, uv):
    """Residuals (V, N, 2), and the Jacobian's rows for u and for v as lists of (V, N) arrays:
    ∂/∂p (3 each), ∂/∂intrinsics (9 each)."""
    z = p[..., 2]
    iz = 1.0 / z
    xy = p[..., :2] * iz[..., None]
    x, y = xy[..., 0], xy[..., 1]
    d8 = jnp.broadcast_to(_d8(intr), xy.shape[:-1] + (8,))
    xyd, (j00, j01, j11), (dx, dy) = _distort_with_jacobian(xy, d8)
    fx, fy, cx, cy = intr[0], intr[1], intr[2], intr[3]
    res = jnp.stack([fx * xyd[..., 0] + cx, fy * xyd[..., 1] + cy], -1) - uv
    zero, one = jnp.zeros_like(x), jnp.ones_like(x)
    su, sv = fx * iz, fy * iz
    ju = [j00 * su, j01 * su, -(j00 * x + j01 * y) * su]
    jv = [j01 * sv, j11 * sv, -(j01 * x + j11 * y) * sv]
    n = intr.shape[-1] - 4                        # the coefficients fitted: k1, k2, p1, p2, k3 (, k4, k5, k6)
    iu = [xyd[..., 0], zero, one, zero] + [fx * c for c in dx[:n]]
    iv = [zero, xyd[..., 1], zero, one] + [fy * c for c in dy[:n]]
    return res, (ju, jv), (iu, iv)


def _cross(a, b):
    """a × b for a (V, N, 3) and b a list of three (V, N) components: the list of the three components."""
    return [a[..., 1] * b[2] - a[..., 2] * b[1], a[..., 2] * b[0] - a[..., 0] * b[2], a[..., 0] * b[1] - a[..., 1] * b[0]]


def _evaluate(params, X, uvL, uvR, intrinsics: bool = True, w=None, mono: bool = False):
    """Cost Σr², and the normal equations' blocks: left (V, n+6, n+6) over [intrL n | pose 6], right
    (V, n+12, n+12) over [intrR n | R 3, T 3 | pose 6] (n = 9 intrinsics, 12 for rational8), and their Jᵀr.
    With ``intrinsics=False`` (all held) their columns are not formed and their blocks are zero. ``w`` (V, N):
    1 where the corner is seen in both images, 0 where it is not (its rows are zeroed). ``mono``: the left
    camera alone (the right blocks are zero)."""
    intrL, intrR, Rs, Ts, Rv, tv = params
    if mono:
        return _evaluate_mono(params, X, uvL, intrinsics, w)
    q = jnp.einsum("vij,vnj->vni", Rv, X)                # R_v X
    pl = q + tv[:, None, :]
    s = jnp.einsum("ij,vnj->vni", Rs, pl)                # R p_left
    r_L, ML, gL = _eye_blocks(_eye_rows, pl, intrL, uvL, q, None, intrinsics, w)
    r_R, MR, gR = _eye_blocks(_eye_rows, s + Ts, intrR, uvR, q, (s, Rs), intrinsics, w)
    return jnp.sum(r_L * r_L) + jnp.sum(r_R * r_R), (ML, MR), (gL, gR)


def _eye_blocks(rows, p, intr, uv, q, placed=None, intrinsics: bool = True, w=None):
    """One camera's residual rows (2VN: u then v, times ``w``) and its per-view blocks of JᵀJ (V, k+6, k+6)
    and Jᵀr (V, k+6) over [intrinsics | R 3, T 3 where ``placed`` | the view's pose 6]. ``rows``: the camera
    model's residuals and Jacobian rows (``_eye_rows``'s signature); ``p`` (V, N, 3) the corners in this camera;
    ``q`` = R_v·X the board rotated into the reference camera; ``placed`` = (s = R·p_ref, R) for a camera at
    p = R·p_ref + T, None for the reference camera. Without ``intrinsics`` their columns are zero."""
    r, Jp, Ji = rows(p, intr, uv)
    cols = []
    for k in range(2):                                   # u rows, then v rows
        j, ext, j_ref = Jp[k], [], Jp[k]
        if placed is not None:
            s, R = placed
            j_ref = [sum(j[i] * R[i, m] for i in range(3)) for m in range(3)]   # rows of ∂uv/∂p_ref
            ext = _cross(s, j) + j
        # Tangent updates R ← Exp(δ)R: ∂p/∂δ = −[q]ₓ, so a row r of ∂uv/∂p gives q × r.
        cols.append(jnp.stack((Ji[k] if intrinsics else []) + ext + _cross(q, j_ref) + j_ref, 1))
    A = jnp.concatenate(cols, -1)
    rr = jnp.concatenate([r[..., 0], r[..., 1]], -1)
    if w is not None:
        w2 = jnp.concatenate([w, w], -1)
        A, rr = A * w2[:, None, :], rr * w2
    M = jnp.einsum("vcr,vdr->vcd", A, A)
    g = jnp.einsum("vcr,vr->vc", A, rr)
    if not intrinsics:
        ni = intr.shape[-1]
        M, g = jnp.pad(M, [(0, 0), (ni, 0), (ni, 0)]), jnp.pad(g, [(0, 0), (ni, 0)])
    return rr, M, g


def _evaluate_mono(params, X, uv, intrinsics: bool, w):
    """``_evaluate`` for one camera: the left eye's blocks, the right's zero."""
    intr, _, _, _, Rv, tv = params
    ni = intr.shape[-1]
    q = jnp.einsum("vij,vnj->vni", Rv, X)
    rr, M, g = _eye_blocks(_eye_rows, q + tv[:, None, :], intr, uv, q, None, intrinsics, w)
    V = M.shape[0]
    return (jnp.sum(rr * rr), (M, jnp.zeros((V, ni + 12, ni + 12), M.dtype)),
            (g, jnp.zeros((V, ni + 12), M.dtype)))


def _blocks(M, g):
    """The blocks of JᵀJ = [[U, W], [Wᵀ, blockdiag(V_v)]] and Jᵀr = [g_global; g_v] from the eyes' blocks: each
    eye's (V, k+6, k+6) over [its k global parameters | the view's pose 6], the eyes' global parameters laid
    end to end (two eyes: [intrL | intrR, R, T]; a rig's cameras: ``calib._rig``)."""
    ks = [m.shape[-1] - 6 for m in M]                                          # global parameters per eye
    U = jnp.zeros((sum(ks), sum(ks)), M[0].dtype)
    o = 0
    for m, k in zip(M, ks):
        U = U.at[o:o + k, o:o + k].set(jnp.sum(m[:, :k, :k], 0))
        o += k
    W = jnp.concatenate([m[:, :k, k:] for m, k in zip(M, ks)], 1)             # (V, ng, 6)
    Vb, gv = M[0][:, ks[0]:, ks[0]:], g[0][:, ks[0]:]
    for m, gi, k in zip(M[1:], g[1:], ks[1:]):
        Vb, gv = Vb + m[:, k:, k:], gv + gi[:, k:]
    gg = jnp.concatenate([jnp.sum(gi[:, :k], 0) for gi, k in zip(g, ks)])
    return U, W, Vb, gg, gv


def _residuals(params, X, uvL, uvR):
    intrL, intrR, Rs, Ts, Rv, tv = params
    pl = jnp.einsum("vij,vnj->vni", Rv, X) + tv[:, None, :]
    pr = jnp.einsum("ij,vnj->vni", Rs, pl) + Ts
    return _eye_rows(pl, intrL, uvL)[0], _eye_rows(pr, intrR, uvR)[0]


def _normal(M, g, tie=None, blocks=_blocks):
    """The eyes' blocks as the engine's ``NormalEquations``: the views are its pose blocks (U = the views' 6 × 6
    blocks, W (V, 6, ng)), the intrinsics and R, T its shared block. With ``tie`` (P of g = P·θ, (ng, ng): a
    held parameter's column zero, a tied one's — e.g. fx = a·fy — spread over its rows) the shared block is
    over the free parameters θ: PᵀUP (a zero column's diagonal set to 1, so its step is 0), PᵀW, Pᵀg. ``blocks``
    assembles (U, W, V_v, g_global, g_v) from (M, g) (``_blocks``; a rig's cameras stacked per model: ``_rig``)."""
    U, W, Vb, gg, gv = blocks(M, g)
    if tie is not None:
        P = jnp.asarray(tie, U.dtype)
        held = (~jnp.any(P != 0, axis=0)).astype(U.dtype)
        U, W, gg = P.T @ U @ P + jnp.diag(held), jnp.einsum("ji,vjk->vik", P, W), P.T @ gg
    return NormalEquations(Vb, jnp.swapaxes(W, -1, -2), U, gv, gg, jnp.zeros((), U.dtype))


def _damped_step(M, g, lam, tie, blocks=_blocks):
    """The LM step (the engine's damped Schur-complement solve, ``numerics.solve_damped``, over the per-view
    6 × 6 blocks) in the global parameters g = P·θ, and its predicted decrease of Σr²."""
    ne = _normal(M, g, tie, blocks)
    dv, dtheta = solve_damped(ne, lam, jnp.ones(ne.bp.shape, bool))
    return jnp.asarray(tie, dtheta.dtype) @ dtheta, dv, predicted_decrease(ne, (dv, dtheta))


def _apply(params, dg, dv):
    intrL, intrR, Rs, Ts, Rv, tv = params
    ni = intrL.shape[-1]
    Rs = rotvec_to_matrix(dg[2 * ni:2 * ni + 3]) @ Rs
    Rv = rotvec_to_matrix(dv[:, :3]) @ Rv
    return (intrL + dg[:ni], intrR + dg[ni:2 * ni], Rs, Ts + dg[2 * ni + 3:2 * ni + 6], Rv, tv + dv[:, 3:])


def _refine(params, X, uvL, uvR, free, max_iterations: int, xtol: float, w=None, mono: bool = False,
            intrinsics: bool = True, anderson: bool = False):
    """Levenberg–Marquardt from ``params`` on camfit's one loop (``numerics.levenberg_marquardt``): the
    analytic one-pass normal equations (``_evaluate``), the Schur-complement step (``_damped_step``) and the
    tangent update (``_apply``); it stops on ``step_small`` with tol = ``xtol``. Returns the parameters, the
    iterations, whether it converged, and (cost, M, g) at the solution."""
    def evaluate(p):
        cost, M, g = _evaluate(p, X, uvL, uvR, intrinsics, w, mono)
        return cost, (M, g)

    def coordinates(p):
        # Rotations are tangent steps about the current rotation (their coordinate is 0).
        intrL, intrR, _, Ts, _, tv = p
        return (jnp.concatenate([intrL, intrR, jnp.zeros(3, Ts.dtype), Ts]),
                jnp.concatenate([jnp.zeros_like(tv), tv], -1))

    return _refine_views(evaluate, _apply, coordinates, params, free, max_iterations, xtol, anderson)


def _refine_views(evaluate, apply, coordinates, params, free, max_iterations: int, xtol: float,
                  anderson: bool = False, blocks=_blocks):
    """camfit's one loop on a fit laid out as ``_blocks``' eyes: ``evaluate(p) -> (cost, (M, g))`` the eyes'
    blocks, ``apply(p, δglobal, δviews)``, ``coordinates(p)`` the (global, per-view) coordinates of the step
    test; ``free`` is P of g = P·θ; ``blocks`` as ``_normal``'s. Returns ``_refine``'s (parameters, iterations,
    converged, (cost, M, g))."""
    def solve(normal, lam):
        dg, dv, pred = _damped_step(*normal, lam, free, blocks)
        return (dg, dv), pred

    def measure(p, step):
        x_g, x_v = coordinates(p)
        return jnp.maximum(scaled_step(step[0], x_g), scaled_step(step[1], x_v))

    def predict(normal, step):
        # The undamped model's decrease for any step in the global parameters (a combination of steps in
        # range(P): the tied parameters' blocks need no reduction).
        return predicted_decrease(_normal(*normal, blocks=blocks), step[::-1])

    def units(p):   # ``measure``'s
        return jax.tree.map(lambda x: 1.0 / (1.0 + jnp.abs(x)), coordinates(p))

    out = levenberg_marquardt(evaluate, solve, lambda p, st: apply(p, *st), measure, params,
                              max_steps=max_iterations, tol=xtol, start_in_loop=True,
                              anderson=(CONFIG.anderson_memory, predict, units) if anderson else None)
    return out.x, out.steps, out.converged, (out.cost,) + tuple(out.normal)


# ---------------------------------------------------------------------------------------------
# The closed-form start


def _board_frame(X):
    """Plane coordinates (V, N, 2) of each view's board and the map back: X = c + B·[x, y, 0]."""
    c, B = jax.vmap(plane_frame)(X)
    x2 = jnp.einsum("vni,vij->vnj", X - c[:, None, :], B)[..., :2]
    return x2, c, B


def _homographies(x2, uv, w=None):
    return jax.vmap(dlt_homography)(x2, uv, jnp.ones(uv.shape[:2], uv.dtype) if w is None else w)


def _poses(Hs, K, c, B):
    """Board → camera poses (V, 3, 3), (V, 3) from the homographies of the plane coordinates and K."""
    Rp, tp = jax.vmap(pose_from_homography)(Hs, jnp.broadcast_to(K, Hs.shape))
    R = Rp @ jnp.swapaxes(B, -1, -2)
    return R, tp - jnp.einsum("vij,vj->vi", R, c)


def _k_matrix(i):
    z, o = jnp.zeros_like(i[0]), jnp.ones_like(i[0])
    return jnp.stack([jnp.stack([i[0], z, i[2]]), jnp.stack([z, i[1], i[3]]), jnp.stack([z, z, o])])


def _start_eye(x2, c, B, uv, intr0, have_intrinsics: bool, W, H, w=None, start_from=None, view_w=None):
    """One camera's intrinsics (9- or 12-vector) and per-view poses from the closed form; ``start_from``
    (booleans, or None): entries taken from ``intr0`` instead (values given for held parameters); ``view_w``
    (V,): each view's weight in Zhang's focal lengths (None: 1; 0 for a view the camera did not see)."""
    if have_intrinsics:
        # Undistort the corners with the given model (OpenCV's 5 fixed-point steps suffice for a start),
        # then the homographies of normalised points give the poses with K = I.
        xd = jnp.stack([(uv[..., 0] - intr0[2]) / intr0[0], (uv[..., 1] - intr0[3]) / intr0[1]], -1)
        xn = undistort_normalized(xd, jnp.broadcast_to(_d8(intr0), xd.shape[:-1] + (8,)), method="fixed_point",
                                  iterations=5).points
        R, t = _poses(_homographies(x2, xn, w), jnp.eye(3, dtype=uv.dtype), c, B)
        return intr0, R, t
    # Zhang's constraints with the principal point at the image centre and no distortion.
    Hs = _homographies(x2, uv, w)
    cx, cy = (W - 1) / 2.0, (H - 1) / 2.0
    f0 = float(0.5 * (W + H) / 2 / np.tan(np.deg2rad(30.0)))   # a Python float: keeps float32 float32
    fx, fy = _start_focal(x2, c, B, uv, Hs, cx, cy, f0, w, view_w)
    intr = jnp.concatenate([jnp.stack([fx, fy, jnp.asarray(cx, uv.dtype), jnp.asarray(cy, uv.dtype)]),
                            jnp.zeros((intr0.shape[-1] - 4,), uv.dtype)])
    intr = jnp.where(start_from, intr0, intr) if start_from is not None else intr
    R, t = _poses(Hs, _k_matrix(intr), c, B)
    return intr, R, t


def _start_focal(x2, c, B, uv, Hs, cx, cy, f0: float, w, view_w):
    """The start's fx, fy: Zhang's focal lengths of all the views at once, or the median of each view's own,
    whichever reprojects the corners better (pinhole, principal point at the centre, no distortion). Solved at
    once, a few ill-conditioned views can put them far off, and the fit does not come back from there."""
    vw = jnp.ones(Hs.shape[0], uv.dtype) if view_w is None else view_w
    fa, ga, _ = focal_from_homographies(Hs, vw, cx, cy, f0)
    fm, gm, ok = median_focal_from_homographies(Hs, vw > 0, cx, cy, f0)
    X = c[:, None, :] + jnp.einsum("vij,vnj->vni", B[:, :, :2], x2)
    wc = jnp.ones(uv.shape[:2], uv.dtype) if w is None else w

    def cost(fx, fy):
        K = jnp.array([[1.0, 0, cx], [0, 1.0, cy], [0, 0, 1.0]], uv.dtype).at[0, 0].set(fx).at[1, 1].set(fy)
        R, t = _poses(Hs, K, c, B)
        Xc = jnp.einsum("vij,vnj->vni", R, X) + t[:, None, :]
        z = jnp.where(jnp.abs(Xc[..., 2]) > 1e-12, Xc[..., 2], 1e-12)
        d = jnp.stack([fx * Xc[..., 0] / z + cx, fy * Xc[..., 1] / z + cy], -1) - uv
        e = jnp.sum(vw[:, None] * wc * jnp.sum(d * d, -1))
        return jnp.where(jnp.isfinite(e), e, jnp.inf)

    median = ok & (cost(fm, gm) < cost(fa, ga))
    return jnp.where(median, fm, fa), jnp.where(median, gm, ga)


def _on_ties(intr, tie):
    """The start moved onto the flags' constraints: each tied parameter set from its free one (fx = a·fy,
    fx_right = fx_left); held and free parameters unchanged."""
    n = intr.shape[-1]
    P = jnp.asarray(tie, intr.dtype)[:n, :n]
    tied = jnp.any(P != 0, axis=1) & (jnp.diagonal(P) == 0)
    master = (jnp.diagonal(P) != 0).astype(intr.dtype)
    return jnp.where(tied, P @ (intr * master), intr)


def _start(X, uvL, uvR, intr0, have_intrinsics: bool, W, H, w=None, start_from=None, tie=None):
    x2, c, B = _board_frame(X)
    ni = intr0.shape[-1] // 2
    sl, sr = (None, None) if start_from is None else (start_from[:ni], start_from[ni:])
    intrL, RL, tL = _start_eye(x2, c, B, uvL, intr0[:ni], have_intrinsics, W, H, w, sl)
    intrR, RR, tR = _start_eye(x2, c, B, uvR, intr0[ni:], have_intrinsics, W, H, w, sr)
    if tie is not None:
        both = _on_ties(jnp.concatenate([intrL, intrR]), tie)
        intrL, intrR = both[:ni], both[ni:]
    Rrel = RR @ jnp.swapaxes(RL, -1, -2)
    trel = tR - jnp.einsum("vij,vj->vi", Rrel, tL)
    Rs = rotvec_to_matrix(jnp.median(matrix_to_rotvec(Rrel), axis=0))
    Ts = jnp.median(trel, axis=0)
    return (intrL, intrR, Rs, Ts, RL, tL)


def _core(X, uvL, uvR, intr0, w, free, start_from, *, have_intrinsics, W, H, max_iterations, xtol, masked=True,
          mono=False, intrinsics=True):
    """The joint fit of one rig (``StereoCalibration``): its three stages (``_stages``) in one program."""
    stages = _stage_functions(have_intrinsics=have_intrinsics, W=W, H=H, max_iterations=max_iterations, xtol=xtol,
                              masked=masked, mono=mono, intrinsics=intrinsics)
    args, prior = (X, uvL, uvR, intr0, w, free, start_from), ()
    for stage in stages:
        prior += (stage(args, prior),)
    return StereoCalibration(*prior[-1])


def _stage_functions(*, have_intrinsics, W, H, max_iterations, xtol, masked, mono, intrinsics) -> tuple:
    """The joint fit as (start, refine, report), each ``stage(args, prior)`` (``_compile_cache.Stages``) of the
    arguments ``_prepared`` assembles and the earlier stages' outputs (plain tuples of arrays)."""

    def start(args, _):
        # ``free``: P of g = P·θ (the flags: held, tied, free global parameters) and ``start_from``: the entries
        # of ``intr0`` that replace the closed-form start (values given for held parameters) — arrays, so that
        # one executable serves every flag. A corner missing from a view (NaN in either image) has weight 0; its
        # pixels are replaced by the image centre (double-where: nothing NaN enters the arithmetic).
        # ``masked=False`` (every corner seen, known on the host) leaves the weights out of the iterations.
        X, uvL, uvR, intr0, w, free, start_from = args
        seen, wfit = _fitted_weights(uvL, uvR, w)          # √weights of the seen corners (1 without ``weights``)
        centre = jnp.asarray([(W - 1) / 2.0, (H - 1) / 2.0], uvL.dtype)
        uvL, uvR = jnp.where(seen[..., None], uvL, centre), jnp.where(seen[..., None], uvR, centre)
        params = _start(X, uvL, uvR, intr0, have_intrinsics, W, H, wfit if masked else None, start_from, free)
        return uvL, uvR, seen.astype(uvL.dtype), wfit, tuple(params)   # seen (1) or not (0): what statistics count

    def refine(args, prior):
        X, free = args[0], args[5]
        uvL, uvR, _, wfit, params = prior[0]
        # Anderson steps for the rational model only: its k4–k6 valley is slow, while radtan5's short fits gain
        # nothing and would pay more compilation per program (BENCHMARKS.md).
        rational = params[0].shape[-1] == 12          # 4 + 8 coefficients, as ``_d8`` tells them
        params, it, ok, normal = _refine(params, X, uvL, uvR, free, max_iterations, xtol, wfit if masked else None,
                                         mono, intrinsics, anderson=rational)
        return tuple(params), it, ok, normal

    def report(args, prior):
        X, free = args[0], args[5]
        uvL, uvR, w, _, _ = prior[0]
        params, it, ok, normal = prior[1]
        return _report(params, it, ok, normal, X, uvL, uvR, w, free, mono)

    return start, refine, report


def _report(params, it, ok, normal, X, uvL, uvR, w, free, mono: bool) -> tuple:
    """``StereoCalibration``'s fields (a plain tuple) at the fit's end: the RMS per corner coordinate, per view,
    and the σ of the global parameters (``_global_stddev``)."""
    intrL, intrR, Rs, Ts, Rv, tv = params
    ni = intrL.shape[-1]
    rL, rR = _residuals(params, X, uvL, uvR)
    eL, eR = jnp.sum(rL * rL, -1) * w, jnp.sum(rR * rR, -1) * w           # (V, N)
    if mono:
        eR = jnp.zeros_like(eR)
    n_view = jnp.maximum(jnp.sum(w, -1), 1.0)
    rms = jnp.sqrt((jnp.sum(eL) + jnp.sum(eR)) / ((1 if mono else 2) * jnp.sum(w)))
    per_view = jnp.sqrt(jnp.stack([jnp.sum(eL, -1) / n_view, jnp.sum(eR, -1) / n_view], -1))
    sd = _global_stddev(normal, free, w, mono)
    return (_k_matrix(intrL), intrL[4:], _k_matrix(intrR), intrR[4:], Rs, Ts, matrix_to_rotvec(Rv), tv, rms, per_view,
            it, ok, sd[:ni], sd[ni:2 * ni], sd[2 * ni:2 * ni + 3], sd[2 * ni + 3:2 * ni + 6])


@functools.lru_cache(maxsize=64)
def _staged(static: tuple) -> Stages:
    """The joint fit's three stages (``_stage_functions``) for ``static`` (``_prepared``'s options, sorted items) as
    a ``Stages`` program, each stage vmapped over a batch of rigs where ``batched``."""
    opts = {k: v for k, v in static if k != "batched"}
    stages = _stage_functions(**opts)
    if dict(static)["batched"]:
        stages = tuple(jax.vmap(f) for f in stages)
    return Stages(stages, runs=("once", "often", "once"))


def _fitted_weights(uvL, uvR, w, xp=jnp):
    """(seen (…, V, N), each corner's √weight in the fit): a corner missing (NaN) from either image or with
    weight 0 is unseen and weighs 0."""
    seen = xp.all(xp.isfinite(uvL), -1) & xp.all(xp.isfinite(uvR), -1) & (w > 0)
    return seen, xp.where(seen, w, 0.0).astype(uvL.dtype)


def _global_stddev(normal, free, w, mono=False, blocks=_blocks):
    """σ of the global parameters: √diag of σ²·P·S_θ⁻¹·Pᵀ, S_θ the Schur complement of JᵀJ over the poses in the
    free parameters θ of g = P·θ (``free`` = P; ``normal``: the cost and normal equations at the optimum, from
    ``_refine``). Held parameters get 0, tied ones their share (σ_fx = a·σ_fy)."""
    cost, M, g = normal
    ne = _normal(M, g, free, blocks)
    P = jnp.asarray(free, ne.V.dtype)
    S = schur_complement(ne.V, ne.W, block_solve(ne.U, ne.W))
    # The inverse over the directions the data determine (``numerics.scaled_inverse``). Where S is numerically
    # singular (e.g. rational8 on 13 views at its optimum, whose numerator and denominator coefficients nearly
    # cancel), a parameter with more than 5 % of its weight in the null directions is not determined: σ NaN
    # for it alone (T and R, outside them, keep theirs).
    Sinv, share_null = scaled_inverse(S)                                     # share per free parameter θ
    undetermined = (jnp.abs(P) > 0).astype(S.dtype) @ (share_null > 0.05).astype(S.dtype) > 0
    n_free = jnp.sum(jnp.any(P != 0, axis=0))
    dof = (2 if mono else 4) * jnp.sum(w) - (n_free + 6 * w.shape[0])
    sigma2 = cost / jnp.maximum(dof, 1.0)
    return jnp.where(undetermined, jnp.nan, jnp.sqrt(jnp.clip(jnp.diagonal(P @ Sinv @ P.T) * sigma2, 0.0, None)))




def _compiled(args, static: dict, sharding=None):
    """The executable for these shapes, options and batch layout (XLA's default options: the per-computation
    CPU options of ``camfit.fit._pose`` are slower here, BENCHMARKS.md). ``sharding``: the batch layout
    (``camfit._sharding``) of every argument, and of the results."""
    platform = jax.default_backend() if isinstance(args[1], np.ndarray) else next(iter(args[1].devices())).platform
    key = tuple((a.shape, np.dtype(a.dtype)) for a in args) + (platform, sharding) + tuple(sorted(static.items()))
    def lower():
        core = functools.partial(_core, **{k: v for k, v in static.items() if k != "batched"})
        core = jax.vmap(core) if static["batched"] else core
        kw = {}
        if sharding is not None:
            core, kw = per_device(core, sharding), dict(in_shardings=sharding, out_shardings=sharding)
        return jax.jit(core, **kw).lower(*args)

    return compiled_once(("camfit.calibrate_stereo_fast",) + key, lower)


def _fix_indices(fix, n_dist: int) -> dict:
    """{index in the 2·(4 + n_dist) intrinsics: value or None (held at its start)} of ``fix`` (names, or a
    mapping name → value; a name is fx fy cx cy k1 k2 p1 p2 k3 [k4 k5 k6], optionally 'left.'/'right.')."""
    names = INTRINSIC_NAMES_8 if n_dist == 8 else INTRINSIC_NAMES
    ni = 4 + n_dist
    items = fix.items() if isinstance(fix, dict) else ((f, None) for f in fix)
    out = {}
    for name, value in items:
        if not isinstance(name, str):
            raise TypeError(f"argument `fix` must hold parameter names (strings), got {name!r}.")
        eye, _, coef = name.rpartition(".")
        if coef not in names or eye not in ("", *EYES):
            more = "" if n_dist == 8 or coef not in INTRINSIC_NAMES_8 else " (k4 k5 k6 need distortion='rational8')"
            raise ValueError(f"argument `fix` names {name!r}; use one of {', '.join(names)}, optionally prefixed "
                             f"by 'left.' or 'right.'{more}.")
        value = _fix_value(name, value)
        j = names.index(coef)
        for e, eye_name in enumerate(EYES):
            if eye in ("", eye_name):
                out[ni * e + j] = value
    return out


def _fix_value(name: str, value):
    """The value ``fix`` gives the parameter ``name`` as a float (None: held at its start), checked finite."""
    if value is None:
        return None
    try:
        value = float(value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"argument `fix` gives {name!r} the value {value!r}, not a number.") from err
    if not np.isfinite(value):
        raise ValueError(f"argument `fix` gives {name!r} a value that is not finite.")
    return value


def global_size(ni: int) -> int:
    """The joint fit's global parameters: two cameras' ``ni`` intrinsics, R and T (a mono fit holds the rest)."""
    return 2 * ni + 6


def _tie_matrix(ni: int, held, *, fix_intrinsics: bool = False, aspect=None, same_focal_length: bool = False,
                mono: bool = False) -> np.ndarray:
    """P of g = P·θ over the ng = 2·ni + 6 global parameters (an array passed to the executable): held parameters
    (``held`` indices, ``fix_intrinsics``, the right eye and R, T of ``mono``) have zero columns and rows;
    ``aspect`` (a_left, a_right) ties fx = a·fy per eye (CALIB_FIX_ASPECT_RATIO); ``same_focal_length`` ties the
    right eye's fx, fy to the left's (CALIB_SAME_FOCAL_LENGTH)."""
    ng = global_size(ni)
    link = {i: (i, 1.0) for i in range(ng)}                 # g_i = coef · g_master
    held = set(held)
    if fix_intrinsics:
        held |= set(range(2 * ni))
    if mono:
        held |= set(range(ni, ng))
    if same_focal_length:
        for j in (0, 1):
            link[ni + j] = (j, 1.0)
    if aspect is not None:
        for e in (0, 1):
            link[ni * e] = (ni * e + 1, float(aspect[e]))
    P = np.zeros((ng, ng))
    for i in range(ng):
        m, c = i, 1.0
        for _ in range(4):                                  # follow the chain fx_R → fx_L → a·fy_L
            m2, c2 = link[m]
            if m2 == m:
                break
            m, c = m2, c * c2
        if i in held or m in held:
            continue
        P[i, m] = c
    return P


def _array(name: str, x, trailing: tuple, xp, dtype):
    """``x`` as an array of ``dtype`` (numpy on the host where concrete, else jnp) with the trailing shape."""
    if xp is np:
        try:
            a = np.asarray(x)
        except (TypeError, ValueError) as err:
            raise ValueError(f"argument `{name}` is not an array: {err}") from err
        if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            raise ValueError(f"argument `{name}` must hold real numbers, got dtype {a.dtype}.")
    else:
        a = check_trailing(name, x, trailing)
    if a.ndim < len(trailing) or tuple(a.shape[a.ndim - len(trailing):]) != tuple(trailing):
        raise ValueError(f"argument `{name}` must have shape (..., {', '.join(map(str, trailing))}), "
                         f"got {tuple(a.shape)}.")
    return a.astype(dtype)


def _intrinsics_vector(K, dist, name: str, dtype, batch: tuple, xp, n_dist: int = 5):
    """(*batch, 4 + n_dist) fx fy cx cy k1 k2 p1 p2 k3 [k4 k5 k6] from K (3, 3) or (B, 3, 3) and dist
    (4,)/(5,)[/(8,) for n_dist = 8] or (B, …), missing coefficients zero."""
    K = _array(f"K_{name}", K, (3, 3), xp, dtype)
    d = xp.asarray(dist if dist is not None else np.zeros(5)).astype(dtype)
    ok = (4, 5, 8) if n_dist == 8 else (4, 5)
    if d.ndim == 0 or d.shape[-1] not in ok:
        raise ValueError(f"argument `dist_{name}` must hold {', '.join(map(str, ok))} coefficients (k1 k2 p1 p2 "
                         f"[k3{' [k4 k5 k6]' if n_dist == 8 else ''}]), got shape {tuple(d.shape)}.")
    if d.ndim == 2 and d.shape[0] == 1 and batch != (1,):
        d = d[0]                                              # OpenCV's (1, 5)
    if d.shape[-1] < n_dist:
        d = xp.concatenate([d, xp.zeros(d.shape[:-1] + (n_dist - d.shape[-1],), dtype)], -1)
    for arg, lead in ((f"K_{name}", K.shape[:-2]), (f"dist_{name}", d.shape[:-1])):
        if tuple(lead) not in ((), batch):
            raise ValueError(f"argument `{arg}` has batch shape {tuple(lead)}; the pixels' is {batch} "
                             "(or give one for all).")
    if xp is np:
        check_K(K, f"K_{name}")
    k4 = xp.stack([K[..., 0, 0], K[..., 1, 1], K[..., 0, 2], K[..., 1, 2]], -1)
    return xp.concatenate([xp.broadcast_to(k4, batch + (4,)), xp.broadcast_to(d, batch + (n_dist,))], -1)


def default_xtol(dtype) -> float:
    """The step (``step_small``'s units: |δᵢ| / (1 + |xᵢ|)) below which a fit has converged. That last step is
    taken, and the Gauss–Newton error after it is of the order of its square: 1e-8 leaves the RMS equal to
    OpenCV's to the last digits (BENCHMARKS.md)."""
    return 1e-8 if jnp.dtype(dtype) == jnp.float64 else 1e-4


def calibrate_stereo_fast(object_points: Float[Array, "*BV N 3"], pixels_left: Float[Array, "*B V N 2"],
                          pixels_right: Float[Array, "*B V N 2"], image_size, *, K_left=None, dist_left=None,
                          K_right=None, dist_right=None, fix_intrinsics: bool = False,
                          fix: Sequence[str] | dict = (), fix_aspect_ratio: bool | float = False,
                          same_focal_length: bool = False, zero_tangent: bool = False, distortion: str = "radtan5",
                          max_iterations: int = 500, xtol: float | None = None, dtype=None,
                          mask=None, devices=None, weights=None, _mono: bool = False) -> StereoCalibration:
    """Calibrate a stereo rig from V views of a planar board; see the module docstring.

    ``object_points``: the board's N corners, (N, 3) (the same board in every
    view) or (V, N, 3), planar. ``pixels_left``/``pixels_right``: (V, N, 2) the
    corners in OpenCV pixels (origin at the centre of the top-left pixel). A
    corner not seen in one image of a view (a partly hidden board) is NaN
    there, or False in ``mask`` (V, N); it is then left out of that view in both
    images (every view needs 4 corners seen in both). ``weights`` (V, N), ≥ 0:
    per-corner weights of the squared residuals (for a robust loss by iterative
    reweighting, ``camfit calibrate --loss``); the RMS values stay unweighted. ``image_size``: (W, H). Without
    ``K_left``/``K_right`` the intrinsics start from the closed form (distortion
    zero); with them (and optional ``dist_left``/``dist_right``, 4 or 5
    coefficients) the fit starts there, and ``fix_intrinsics=True`` holds them.
    ``fix``: intrinsic names held at their start, e.g. ``("k3",)`` (both eyes,
    = CALIB_FIX_K3) or ``("right.p1",)``, or a mapping name → value held at that
    value, e.g. ``{"cx": 303.1, "cy": 241.7}`` (CALIB_FIX_PRINCIPAL_POINT with
    that guess); ``("fx", "fy")`` is CALIB_FIX_FOCAL_LENGTH. The other flags:
    ``fix_aspect_ratio`` (CALIB_FIX_ASPECT_RATIO: fx = a·fy with a = fx/fy of the
    given K, 1 without; or a number a), ``same_focal_length``
    (CALIB_SAME_FOCAL_LENGTH: the right eye's fx, fy equal the left's),
    ``zero_tangent`` (CALIB_ZERO_TANGENT_DIST: p1 = p2 = 0), ``distortion``:
    "radtan5" (k1 k2 p1 p2 k3, OpenCV's default), "rational8" (+ k4 k5 k6,
    CALIB_RATIONAL_MODEL; dist and the stddevs then have 8 and 12 entries) or
    "none" (all held at 0). ``dtype``: float64 (the default
    where JAX has x64 enabled, on a CPU; corners from cv2.cornerSubPix are float32 but
    are computed on in float64 then) or float32 (the default on a GPU or TPU,
    where float64 is slow; BENCHMARKS.md gives its error). Compiled once per (shapes,
    dtype, options). It may be called inside the caller's ``jax.jit``/``jax.vmap``
    (then traced into it); it is not reverse-mode differentiable (the
    iterations are a ``lax.while_loop``): for derivatives of a fit with respect
    to the observations use ``camfit.fit_arrays`` (implicit differentiation).

    Bad views are refused with a ValueError naming the view (``calib._view_checks.refuse_bad_views``, on
    concrete inputs only): they gave converged fits with σ far below the error.

    Batches: pixels (B, V, N, 2) calibrate B rigs in one call (one compiled
    ``jax.vmap``; each rig stops on its own criterion, the call when all have);
    ``object_points`` then (N, 3), (V, N, 3) or (B, V, N, 3), and each of
    ``K_*``/``dist_*`` one for all or (B, 3, 3)/(B, 5). The result's fields get
    the leading B. Devices (docs/scaling.md): pixels laid out over several
    devices along B (``camfit.shard_batch``) are calibrated where they lie, the
    results laid out the same way; ``devices`` lays B rigs of any number out
    over them (padded with copies of the last rig, cut back to B).
    """
    args, static, xp, batch, checks = _prepared(
        object_points, pixels_left, pixels_right, image_size, (K_left, dist_left, K_right, dist_right),
        fix_intrinsics=fix_intrinsics, fix=fix, fix_aspect_ratio=fix_aspect_ratio,
        same_focal_length=same_focal_length, zero_tangent=zero_tangent, distortion=distortion,
        max_iterations=max_iterations, xtol=xtol, dtype=dtype, mask=mask, devices=devices, weights=weights, mono=_mono)
    res = _calibrate(args, static, xp, batch, devices, (pixels_left, pixels_right), checks)
    # The inputs the fit's JᵀJ needs again, attached on the host: the compiled program is unchanged.
    X, uvL, uvR, _, wts, tie, _ = args
    return res._replace(observations=FitInputs(X, _fitted_weights(uvL, uvR, wts, xp)[1], tie))


def _prepared(object_points, pixels_left, pixels_right, image_size, given_intrinsics: tuple, *, fix_intrinsics,
              fix, fix_aspect_ratio, same_focal_length, zero_tangent, distortion, max_iterations, xtol, dtype, mask,
              devices, weights, mono):
    """``calibrate_stereo_fast``'s arguments checked and assembled for ``_core``: (its array arguments, its
    static options, numpy or jax.numpy (the inputs concrete or not), the batch shape, the views' checks still to
    run (``_refuse_bad_views``; a no-op where the inputs are not concrete))."""
    K_left, dist_left, K_right, dist_right = given_intrinsics
    # Checks and argument assembly on the host (numpy) where the inputs are concrete: eager jnp ops
    # would cost more than the compiled fit itself.
    given = (object_points, pixels_left, pixels_right, K_left, dist_left, K_right, dist_right, mask, weights)
    xp = np if all(is_concrete(a) for a in given if a is not None) else jnp
    dtype = np.dtype(compute_dtype(jnp.result_type(float), dtype, devices, pixels_left))   # float32 on GPU/TPU
    if dtype not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise ValueError(f"argument `dtype` must be float32 or float64, got {dtype}.")
    uvL, uvR, batch = _checked_pixels(pixels_left, pixels_right, xp, dtype)
    X = _checked_board(object_points, uvL.shape, batch, xp, dtype)
    wts, masked = _corner_weights(mask, weights, uvL, uvR, batch, xp, dtype)
    X = xp.broadcast_to(X, uvL.shape[:-1] + (3,))
    W, H = check_image_size(image_size)
    have = K_left is not None or K_right is not None
    if have and (K_left is None or K_right is None):
        raise ValueError("arguments `K_left` and `K_right` go together: give both or neither.")
    if not have and (dist_left is not None or dist_right is not None):
        raise ValueError("arguments `dist_left`/`dist_right` need `K_left`/`K_right`.")
    if fix_intrinsics and not have:
        raise ValueError("argument `fix_intrinsics=True` needs `K_left` and `K_right`.")
    if distortion not in DISTORTION_MODELS:
        raise ValueError(f"argument `distortion` must be one of {', '.join(DISTORTION_MODELS)}, got {distortion!r}.")
    n_dist = DISTORTION_MODELS[distortion]
    ni = 4 + n_dist
    intr0, fixed, start_from = _intrinsics_start((K_left, dist_left, K_right, dist_right), fix, zero_tangent,
                                                 distortion, dtype, batch, xp)
    aspect = _aspect_ratios(fix_aspect_ratio, (K_left, K_right) if have else None, xp, fixed, ni)
    if int(max_iterations) < 1:
        raise ValueError(f"argument `max_iterations` must be at least 1, got {max_iterations}.")
    tie = _tie_matrix(ni, fixed, fix_intrinsics=fix_intrinsics, aspect=aspect,
                      same_focal_length=bool(same_focal_length), mono=bool(mono))
    checks = functools.partial(_refuse_bad_views, X, uvL, uvR, wts, (W, H), tie, ni, batch, mono) if xp is np \
        else (lambda: None)
    static = dict(intrinsics=bool(np.any(tie[:2 * ni])), have_intrinsics=bool(have), W=int(W), H=int(H),
                  batched=bool(batch), masked=masked, mono=bool(mono),
                  max_iterations=int(max_iterations), xtol=float(default_xtol(dtype) if xtol is None else xtol))
    tie = xp.broadcast_to(xp.asarray(tie.astype(dtype)), batch + tie.shape)
    start_from = xp.broadcast_to(xp.asarray(start_from), batch + start_from.shape)
    args = (X, uvL, uvR, intr0, wts, tie, start_from)
    if devices is not None and (not batch or xp is jnp):
        raise ValueError("argument `devices` lays out a batch of rigs (pixels (B, V, N, 2)) outside any "
                         "jit/vmap of the caller's.")
    return args, static, xp, batch, checks


def _refuse_bad_views(X, uvL, uvR, wts, image_size, tie, ni: int, batch: tuple, mono: bool) -> None:
    """``_view_checks.refuse_bad_views`` on each rig of concrete inputs: corners outside the image, duplicate
    views, too few views for the intrinsics left free by ``tie`` (P of g = P·θ), a view of another scale."""
    names = INTRINSIC_NAMES_8 if ni == 12 else INTRINSIC_NAMES
    used = np.any(np.asarray(tie)[:ni if mono else 2 * ni] != 0, axis=1)
    free = list(dict.fromkeys(names[j % ni] for j in np.nonzero(used)[0]))   # each name once, for both eyes
    V, N = uvL.shape[-3:-1]
    seen = (wts > 0).reshape(-1, V, N, 1)
    Xs = np.broadcast_to(X, seen.shape[:1] + (V, N, 3))
    uvs = [np.where(seen, uv.reshape(-1, V, N, 2), np.nan) for uv in ((uvL,) if mono else (uvL, uvR))]
    one_board = np.all(Xs == Xs[:, :1], axis=(1, 2, 3))
    # The rigs are screened at once (``suspect_rigs``), and only the suspect ones examined for the message.
    rigs = np.nonzero(suspect_rigs(Xs, uvs, image_size, one_board=one_board))[0]
    for b in rigs:
        pixels = {"pixels": uvs[0][b]} if mono else {"pixels_left": uvs[0][b], "pixels_right": uvs[1][b]}
        refuse_bad_views(Xs[b, 0] if one_board[b] else None, pixels, image_size, free,
                         rig=f" of rig {b}" if batch else "")
    check_view_count(V, free, argument="pixels" if mono else "pixels_left")


def _checked_pixels(pixels_left, pixels_right, xp, dtype):
    """The two images' corners as arrays of ``dtype`` (V, N, 2) or (B, V, N, 2), checked; and the batch shape."""
    uvL = _array("pixels_left", pixels_left, (2,), xp, dtype)
    uvR = _array("pixels_right", pixels_right, (2,), xp, dtype)
    if uvL.ndim not in (3, 4):
        raise ValueError(f"argument `pixels_left` must have shape (V, N, 2) or (B, V, N, 2), got {tuple(uvL.shape)}.")
    if uvR.shape != uvL.shape:
        raise ValueError(f"argument `pixels_right` must have the shape of `pixels_left` {tuple(uvL.shape)}, "
                         f"got {tuple(uvR.shape)}.")
    V, N = uvL.shape[-3:-1]
    if V < 2:
        raise ValueError(f"argument `pixels_left` holds {V} view; a calibration needs at least 2 (3 or more "
                         "for free intrinsics).")
    if N < 4:
        raise ValueError(f"argument `pixels_left` holds {N} corners per view; a homography needs at least 4.")
    return uvL, uvR, tuple(uvL.shape[:-3])


def _checked_board(object_points, shape, batch: tuple, xp, dtype):
    """The board's corners (N, 3), (V, N, 3) or (B, V, N, 3) for pixels of ``shape``, checked planar
    (``numerics.planarity``, ``BOARD_PLANAR_RTOL``) and not on one line where concrete."""
    V, N = shape[-3:-1]
    X = _array("object_points", object_points, (3,), xp, dtype)
    if X.shape not in ((N, 3), (V, N, 3), batch + (V, N, 3)):
        raise ValueError(f"argument `object_points` must have shape ({N}, 3) or ({V}, {N}, 3) to match the "
                         f"pixels, got {tuple(X.shape)}.")
    if xp is np:
        if not np.all(np.isfinite(X)):
            raise ValueError("argument `object_points` must be finite.")
        line, plane = planarity(X.reshape(-1, N, 3))
        if np.any(line <= COLLINEAR_RTOL):
            # A board whose corners coincide or lie on one line has no homography: the fit returned NaN.
            raise ValueError("argument `object_points` is degenerate: the board's corners lie on one line "
                             "(or coincide).")
        if np.any(plane > BOARD_PLANAR_RTOL):
            raise ValueError("argument `object_points` must be planar (a board); use camfit.fit for 3D targets.")
    return X


def _corner_weights(mask, weights, uvL, uvR, batch: tuple, xp, dtype):
    """(√weight per corner (*B, V, N): 0 where masked, the square root of ``weights``; whether any corner has a
    weight other than 1 or is unseen — unknown, so True, where not concrete). Concrete corners are checked:
    every view needs 4 seen in both images, spread over each image."""
    V, N = uvL.shape[-3:-1]
    if mask is None:
        wts = xp.ones(batch + (V, N), dtype)
    else:
        wts = xp.asarray(mask)
        if tuple(wts.shape) not in ((V, N), batch + (V, N)):
            raise ValueError(f"argument `mask` must have shape ({V}, {N}) or {batch + (V, N)}, got {tuple(wts.shape)}.")
        wts = xp.broadcast_to(wts.astype(bool).astype(dtype), batch + (V, N))
    masked = True
    if xp is np:
        seen = (wts > 0) & np.all(np.isfinite(uvL), -1) & np.all(np.isfinite(uvR), -1)
        masked = not bool(np.all(seen))
        _check_seen(seen, uvL, uvR, batch)
    if weights is not None:
        # Per-corner weights of the squared residuals (IRLS for a robust loss): their square roots
        # multiply the rows, on top of the mask.
        wv = xp.asarray(weights).astype(dtype)
        if tuple(wv.shape) not in ((V, N), batch + (V, N)):
            raise ValueError(f"argument `weights` must have shape ({V}, {N}) or {batch + (V, N)}, got "
                             f"{tuple(wv.shape)}.")
        if xp is np and not (np.all(np.isfinite(wv)) and np.all(wv >= 0)):
            raise ValueError("argument `weights` must be finite and non-negative.")
        wts = wts * xp.sqrt(xp.broadcast_to(wv, batch + (V, N)))
        masked = True
    return wts, masked


def _check_seen(seen, uvL, uvR, batch: tuple) -> None:
    """Refuse a view with fewer than 4 corners ``seen`` in both images, or whose seen corners lie on one line
    in an image (no homography: the fit returned NaN)."""
    V, N = uvL.shape[-3:-1]
    n_seen = seen.reshape(-1, V, N).sum(-1)
    if np.any(n_seen < 4):
        b, v = np.argwhere(n_seen < 4)[0]
        where = f"view {v}" + (f" of rig {b}" if batch else "")
        raise ValueError(f"arguments `pixels_left`/`pixels_right`: {where} has {n_seen[b, v]} corners seen in "
                         "both images (finite, not masked); a view needs at least 4.")
    for name, uv in (("pixels_left", uvL), ("pixels_right", uvR)):
        w = seen.reshape(-1, V, N).astype(np.float64)
        u = np.where(seen[..., None], uv, 0.0).reshape(-1, V, N, 2).astype(np.float64)
        c = (u * w[..., None]).sum(2, keepdims=True) / w.sum(-1)[..., None, None]
        y = (u - c) * w[..., None]
        ev = np.linalg.eigvalsh(np.einsum("bvni,bvnj->bvij", y, y))
        flat = ev[..., 0] <= 1e-14 * np.maximum(ev[..., 1], np.finfo(np.float64).tiny)
        if np.any(flat):
            b, v = np.argwhere(flat)[0]
            where = f"view {v}" + (f" of rig {b}" if batch else "")
            raise ValueError(f"argument `{name}`: the corners of {where} lie on one line (or coincide); "
                             "a view of a board needs corners spread over the image.")


def _intrinsics_start(given: tuple, fix, zero_tangent: bool, distortion: str, dtype, batch: tuple, xp):
    """(the intrinsics' start (*B, 2·ni): the given K and dist, or zeros, with the values ``fix`` gives;
    ``_fix_indices``' held entries, with p1 = p2 = 0 for ``zero_tangent`` and the coefficients 0 for "none";
    which entries replace the closed-form start (2·ni,) booleans)."""
    K_left, dist_left, K_right, dist_right = given
    n_dist = DISTORTION_MODELS[distortion]
    ni = 4 + n_dist
    if K_left is not None:
        intr0 = xp.concatenate([_intrinsics_vector(K_left, dist_left, "left", dtype, batch, xp, n_dist),
                                _intrinsics_vector(K_right, dist_right, "right", dtype, batch, xp, n_dist)], -1)
    else:
        intr0 = xp.zeros(batch + (2 * ni,), dtype)
    fixed = _fix_indices(fix, n_dist)
    if zero_tangent:
        fixed.update({j: 0.0 for e in (0, 1) for j in (ni * e + 6, ni * e + 7)})
    if distortion == "none":
        fixed.update({ni * e + j: 0.0 for e in (0, 1) for j in range(4, ni)})
    start_from = np.zeros(2 * ni, bool)
    if any(v is not None for v in fixed.values()):
        idx = sorted(k for k, v in fixed.items() if v is not None)
        vals = np.array([fixed[k] for k in idx], dtype)
        if xp is np:
            intr0 = np.array(intr0, dtype)
            intr0[..., idx] = vals
        else:
            intr0 = intr0.at[..., jnp.asarray(idx)].set(jnp.asarray(vals))
        start_from[idx] = True
    return intr0, fixed, start_from


def _aspect_ratios(fix_aspect_ratio, K, xp, fixed: dict, ni: int):
    """(a_left, a_right) of CALIB_FIX_ASPECT_RATIO (fx = a·fy: True takes a from the given ``K`` = (K_left,
    K_right), 1 without; a number is a for both), or None."""
    if fix_aspect_ratio is False or fix_aspect_ratio is None:
        return None
    if fix_aspect_ratio is True:
        if K is not None and xp is not np:
            raise ValueError("argument `fix_aspect_ratio=True` takes the ratio from `K_left`/`K_right`, which "
                             "must then be concrete; give the ratio as a number.")
        aspect = (tuple(float(np.asarray(k)[..., 0, 0].ravel()[0] / np.asarray(k)[..., 1, 1].ravel()[0]) for k in K)
                  if K is not None else (1.0, 1.0))
    else:
        a = float(fix_aspect_ratio)
        if not (np.isfinite(a) and a > 0):
            raise ValueError(f"argument `fix_aspect_ratio` must be True or a positive ratio fx/fy, got {a}.")
        aspect = (a, a)
    for e in (0, 1):
        if ni * e in fixed and ni * e + 1 not in fixed:
            raise ValueError("argument `fix_aspect_ratio` ties fx to fy: hold both or neither.")
    return aspect


def _calibrate(args, static: dict, xp, batch: tuple, devices, pixels, checks) -> StereoCalibration:
    """Run the core on the assembled arguments: traced into the caller's jit/vmap, or compiled once (kept
    with its traced program where the persistent cache is on), or laid out over devices. ``checks()`` (the
    views', which raise) runs before the program is made, or, where it is made already, while it runs."""
    if xp is jnp:   # called under the caller's own jit/vmap: trace the core into it
        core = functools.partial(_core, **{k: v for k, v in static.items() if k != "batched"})
        return (jax.vmap(core) if batch else core)(*args)
    # Rigs laid out over devices (the inputs' layout, or ``devices``): padded to a multiple of them with
    # copies of the last rig, each device calibrates its part, the results keep the layout (cut back to B).
    layout = batch_layout(batch[0], devices, *pixels) if batch else None
    if layout is None:
        if persistent_cache_dir() is not None:
            # The persistent cache is on (the command line): keep the traced program too, so that a later
            # process neither traces nor compiles it.
            # In stages: each compiles in a thread while the next is traced (``Stages``).
            key = repr(("camfit.calibrate_stereo_fast.stages", tuple(sorted(static.items()))))
            host = tuple(np.asarray(a) for a in args)
            made = program_made(key, *host)
            if not made:   # bad views are refused before anything is compiled for them
                checks()
            out = call_traced_once(_staged(tuple(sorted(static.items()))), key, *host)
            if made:       # the host checks the views while the device fits (JAX dispatches asynchronously)
                checks()
            return StereoCalibration(*out[-1])
        checks()
        return _compiled(args, static)(*args)
    checks()
    args = place_batch(layout, args)
    return finish(layout, _compiled(args, static, layout.sharding)(*args))


class CameraCalibration(NamedTuple):
    """What ``calibrate_camera_fast`` returns (cv2.calibrateCamera's outputs and units): ``K`` (3, 3), ``dist``
    (5,) or (8,), ``rvecs``/``tvecs`` (V, 3) board → camera, ``rms_px`` (calibrateCamera's return value),
    ``per_view_rms_px`` (V,) (``rms``, ``per_view_rms``: their deprecated names),
    ``iterations``, ``converged``, ``stddev`` (9,)/(12,) of fx fy cx cy (pixels) and the
    coefficients (σ²·(JᵀJ)⁻¹, the poses eliminated, as calibrateCameraExtended's; held ones 0),
    ``observations`` (``FitInputs``: what the fit saw besides the pixels)."""

    K: Float[Array, "*B 3 3"]
    dist: Float[Array, "*B D"]
    rvecs: Float[Array, "*B V 3"]
    tvecs: Float[Array, "*B V 3"]
    rms_px: Float[Array, "*B"]
    per_view_rms_px: Float[Array, "*B V"]
    iterations: Int[Array, "*B"]
    converged: Bool[Array, "*B"]
    stddev: Float[Array, "*B P"]
    observations: FitInputs | None = None

    rms = property(lambda self: _renamed(self, "rms", "rms_px"), doc="Deprecated: ``rms_px``.")
    per_view_rms = property(lambda self: _renamed(self, "per_view_rms", "per_view_rms_px"),
                            doc="Deprecated: ``per_view_rms_px``.")
    degenerate = property(lambda self: untrusted_sigma(np.asarray(self.K)[None], np.asarray(self.stddev)[None],
                                                       self.rvecs), doc=_DEGENERATE_DOC)


def calibrate_camera_fast(object_points: Float[Array, "*BV N 3"], pixels: Float[Array, "*B V N 2"], image_size, *,
                          K=None, dist=None, fix: Sequence[str] | dict = (), fix_aspect_ratio: bool | float = False,
                          zero_tangent: bool = False, distortion: str = "radtan5", max_iterations: int = 500,
                          xtol: float | None = None, dtype=None, mask=None, weights=None) -> CameraCalibration:
    """One camera from V views of a planar board (cv2.calibrateCamera's model), on the engine of
    ``calibrate_stereo_fast`` with the second camera left out: the same arguments and flags (``fix`` names or
    name → value, ``fix_aspect_ratio``, ``zero_tangent``, ``distortion``), without the eye prefixes."""
    if isinstance(fix, dict):
        bad = [k for k in fix if "." in str(k)]
    else:
        bad = [k for k in fix if "." in str(k)]
    if bad:
        raise ValueError(f"argument `fix` names {bad[0]!r}: one camera takes names without 'left.'/'right.'.")
    px = pixels
    res = calibrate_stereo_fast(object_points, px, px, image_size, K_left=K, dist_left=dist,
                                K_right=None if K is None else K, dist_right=None if K is None else dist, fix=fix,
                                fix_aspect_ratio=fix_aspect_ratio, zero_tangent=zero_tangent, distortion=distortion,
                                max_iterations=max_iterations, xtol=xtol, dtype=dtype, mask=mask, weights=weights,
                                _mono=True)
    return CameraCalibration(res.K_left, res.dist_left, res.rvecs, res.tvecs, res.rms_px, res.per_view_rms_px[..., 0],
                             res.iterations, res.converged, res.stddev_left, res.observations)


__all__ = ["CameraCalibration", "FitInputs", "StereoCalibration", "calibrate_camera_fast", "calibrate_stereo_fast"]
