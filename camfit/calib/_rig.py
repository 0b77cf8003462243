"""An N-camera rig calibrated in one fit from views of a planar board, whole or in part (cv2.calibrateMultiview's
model, with partial views).

``calibrate_rig`` fits, jointly, each camera's intrinsics and distortion (its own model, ``RIG_MODELS``), the
board's pose per view in the reference camera (T_ref_board) and each camera's pose relative to the reference
camera (p_cam = R·p_ref + T), from the corners each camera saw of each view (``mask``).

- Frames: OpenCV's camera frame (x right, y down, looking down +z) throughout, as ``calib._stereo_fast``.
- Start (closed form, inside the compiled call): each camera's intrinsics from its own views (Zhang's focal
  lengths from the homographies, of all views at once or the median of each view's own, whichever reprojects
  better, the principal point at the image centre, no distortion: ``_start_eye``); each
  camera's pose relative to its parent in a spanning tree of the rig's graph (cameras linked by the views both
  saw, the tree of most shared views) as the per-component median over their shared views, chained to the
  reference; each view's board pose from the reference camera, or else the camera that saw most of it.
- Refinement: camfit's one Levenberg–Marquardt loop (``numerics.levenberg_marquardt``) on the analytic per-view
  blocks of ``_stereo_fast`` (``_eye_blocks`` per camera, ``_blocks``, ``_normal``, ``_refine_views``): the Schur
  complement over the views' 6 × 6 pose blocks onto the cameras' parameters.
- A camera model is a residual: its intrinsics' names and a ``rows`` function of ``_eye_rows``'s signature (the
  residuals and their Jacobian rows with respect to the point in the camera and to the intrinsics), and a start
  (``RIG_MODELS``).
- One program whatever the number of cameras: the cameras of one model are stacked on a camera axis and go
  through one ``jax.vmap``-ed evaluation (and start, per model and image size), scattered into the global
  normal equations at once (``_Layout``, ``_rig_blocks``); the poses chain along the tree in a ``fori_loop``.
- Uncertainty: σ of each camera's intrinsics and of its R, T from σ²·S⁻¹ at the optimum (``_global_stddev``).
"""

from __future__ import annotations

import functools
import json
import warnings
from pathlib import Path
from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .._compile_cache import compiled_once
from ..camera._intrinsics import check_K
from ..camera._models import camera_model, project_model
from ..camera._omnidir import XI_MOVES, moved_xi
from ..camera._pixels import check_image_size
from ..geometry._rotvec import matrix_to_rotvec, rotvec_to_matrix
from ._stereo_fast import (INTRINSIC_NAMES, _board_frame, _checked_board, _eye_blocks, _eye_rows,
                           _fix_value, _global_stddev, _k_matrix, _refine_views, _start_eye, default_xtol)
from ._view_checks import check_view_count, refuse_bad_views
from ._wide_rows import WIDE_MODELS, model_rows, wide_model


class RigModel(NamedTuple):
    """What the rig fit adds to a camera model of ``camera.CAMERA_MODELS``: its intrinsics (the camera model's
    fields, fx fy cx cy first), ``rows`` (``_eye_rows``'s signature: (p (V, N, 3), intrinsics, uv) → residuals
    (V, N, 2), the rows of ∂uv/∂p and of ∂uv/∂intrinsics), the coefficients it holds at 0, and ``start``
    (``_start_eye``'s signature: its closed-form intrinsics and board poses)."""

    names: tuple
    rows: Callable
    held_at_zero: tuple = ()
    start: Callable = _start_eye


RIG_MODELS = {
    **{name: RigModel(camera_model(name).fields, _eye_rows) for name in ("radtan5", "rational8")},
    "none": RigModel(camera_model("radtan5").fields, _eye_rows, camera_model("radtan5").fields[4:]),  # all held
    "fisheye": RigModel(*wide_model("fisheye")),          # the wide-angle models: calib/_wide_rows.py
    "omnidir": RigModel(*wide_model("omnidir")),
    "eucm": RigModel(*wide_model("eucm")),
    "double_sphere": RigModel(*wide_model("double_sphere")),
    # OpenCV's thin prism and tilted sensor: pinhole starts, rows by forward-mode differentiation of the model
    **{name: RigModel(camera_model(name).fields, model_rows(name)) for name in ("thin_prism", "tilted")},
}
"""The rig's models by name: one line each, ``"name": RigModel(fields, rows, held_at_zero, start)`` with the
fields of ``camera.CAMERA_MODELS[name]`` ("none": radtan5 with its coefficients held at 0, as
``calibrate_stereo``'s ``distortion="none"``)."""

MIN_START_CORNERS = 6
"""Corners a camera must see of a view for the view to give it a homography: its start, and a link of the rig's
graph (fewer still enter the fit, on the pose the other cameras give the view)."""
START_SPREAD = 1e-2
"""The least ratio of the two spreads (eigenvalues of the scatter on the board) of those corners: one row is 0."""


class RigCamera(NamedTuple):
    """One calibrated camera of a rig, in OpenCV's conventions and the board's units.

    ``K`` (3, 3), ``dist`` (D,) in OpenCV's order; ``R``, ``T``: p_cam = R·p_ref + T (the reference camera: I, 0);
    ``rms_px`` over its seen corners; ``per_view_rms_px`` (V,), NaN for a view it saw nothing of; ``stddev`` (4 + D,)
    of its intrinsics (``RIG_MODELS[model].names``), ``stddev_R`` (3,) of R's rotation vector (a left
    perturbation) and ``stddev_T`` (3,): σ²·S⁻¹ with the board poses eliminated (0 where held)."""

    name: str
    model: str
    image_size: tuple
    K: Float[np.ndarray, "3 3"]
    dist: Float[np.ndarray, " D"]
    R: Float[np.ndarray, "3 3"]
    T: Float[np.ndarray, " 3"]
    rms_px: float
    per_view_rms_px: Float[np.ndarray, " V"]
    stddev: Float[np.ndarray, " P"]
    stddev_R: Float[np.ndarray, " 3"]
    stddev_T: Float[np.ndarray, " 3"]


class RigCalibration(NamedTuple):
    """What ``calibrate_rig`` returns: ``cameras`` {name: ``RigCamera``} in the order given (the cameras left out
    are named in ``left_out``), ``reference`` the camera whose frame the poses are in, ``rvecs``/``tvecs`` (V, 3)
    the board's pose per view in it (T_ref_board; NaN for the views in ``views_left_out``, which no camera saw
    enough of), ``rms_px`` over every seen corner, ``iterations``, ``converged`` (False also where a seen corner lies
    outside its camera's valid region at the fit)."""

    cameras: dict
    reference: str
    rvecs: Float[np.ndarray, "V 3"]
    tvecs: Float[np.ndarray, "V 3"]
    rms_px: float
    iterations: int
    converged: bool
    left_out: tuple
    views_left_out: tuple
    observations: "RigInputs | None" = None


class RigInputs(NamedTuple):
    """What the rig fit saw besides the pixels (attached on the host after the compiled fit, as
    ``_stereo_fast.FitInputs``; ``calib.projection_uncertainty`` forms the fit's JᵀJ from it): ``object_points``
    (N, 3), ``weights`` (C, V', N) each corner's √weight in the fit, ``tie`` (G, G) P of g = P·θ, ``order`` the
    cameras' names in the fit's (tree) order, the reference first, ``views`` (V',) the views kept."""

    object_points: Float[np.ndarray, "N 3"]
    weights: Float[np.ndarray, "C V N"]
    tie: Float[np.ndarray, "G G"]
    order: tuple
    views: np.ndarray


# ---------------------------------------------------------------------------------------------
# The cameras' layout: the cameras of one model go through one traced evaluation, stacked on a camera axis


class _Layout(NamedTuple):
    """Where each camera's parameters sit (cameras in tree order, the reference first) in the global vector
    [intr₀ | intr₁ R₁ T₁ | …]: ``groups`` (model, cameras) in the order of first use; per group, ``intr_at``
    (C_g, n) the intrinsics' indices, ``block_at`` (C_g, n + 6) those of [intrinsics | R, T] of each camera's
    blocks (the reference's R, T at ``size``, a slot that is dropped), ``flat_at`` (C_g, n) the intrinsics'
    indices in the cameras' intrinsics laid end to end; ``ext_at`` (C − 1, 6) the indices of R, T; ``inverse``
    the cameras' order in the groups' concatenation; ``size`` G."""

    groups: tuple
    intr_at: tuple
    block_at: tuple
    flat_at: tuple
    ext_at: np.ndarray
    inverse: np.ndarray
    size: int


def _layout(models: tuple) -> _Layout:
    """The ``_Layout`` of cameras with these models (in tree order)."""
    ns = [len(RIG_MODELS[m].names) for m in models]
    glob, ext, off = [], [], 0
    for c, n in enumerate(ns):
        glob.append(np.arange(off, off + n))
        ext.append(np.arange(off + n, off + n + 6) if c else None)
        off += n + (6 if c else 0)
    flat = np.cumsum([0] + ns)
    groups = tuple((m, tuple(c for c, mc in enumerate(models) if mc == m)) for m in dict.fromkeys(models))
    per = lambda f: tuple(np.stack([f(c) for c in cams]) for _, cams in groups)  # noqa: E731
    return _Layout(groups, per(lambda c: glob[c]),
                   per(lambda c: np.concatenate([glob[c], ext[c] if c else np.full(6, off)])),
                   per(lambda c: np.arange(flat[c], flat[c + 1])),
                   np.stack(ext[1:]) if len(models) > 1 else np.zeros((0, 6), np.int64),
                   np.argsort(np.concatenate([cams for _, cams in groups])), off)


def _placed(params):
    """Every camera's R, T (C, 3, 3), (C, 3): p_cam = R·p_ref + T, the reference's I, 0."""
    Rs, Ts = params[1], params[2]
    return (jnp.concatenate([jnp.eye(3, dtype=Rs.dtype)[None], Rs]),
            jnp.concatenate([jnp.zeros((1, 3), Ts.dtype), Ts]))


# ---------------------------------------------------------------------------------------------
# The model on the loop


def _camera_blocks(rows, intrinsics: bool, intr, R, T, uv, w, p_ref, q):
    """One camera's residual rows and blocks over [intrinsics | R, T | pose] (``_eye_blocks``); the reference's
    R, T columns (at I, 0) are formed too and dropped by ``_rig_blocks``."""
    s = jnp.einsum("ij,vnj->vni", R, p_ref)
    return _eye_blocks(rows, s + T, intr, uv, q, (s, R), intrinsics, w)


def _evaluate(params, X, uv, w, layout: _Layout, intrinsics: bool = True):
    """Cost Σr² and each model's cameras' per-view blocks, stacked (C_g, V, n+12, n+12) (``_camera_blocks``
    vmapped over them); ``w`` (C, V, N) the corners' weights."""
    intrs, _, _, Rv, tv = params
    q = jnp.einsum("vij,vnj->vni", Rv, X)                # R_v X
    p_ref = q + tv[:, None, :]
    R, T = _placed(params)
    costs, M, g = [], [], []
    for (model, cams), intr in zip(layout.groups, intrs):
        c = np.asarray(cams)
        fn = functools.partial(_camera_blocks, RIG_MODELS[model].rows, intrinsics)
        rr, Mc, gc = jax.vmap(fn, (0, 0, 0, 0, 0, None, None))(intr, R[c], T[c], uv[c], w[c], p_ref, q)
        costs.append(jnp.sum(rr * rr, axis=(1, 2)))
        M.append(Mc)
        g.append(gc)
    return jnp.sum(jnp.concatenate(costs)[layout.inverse]), (tuple(M), tuple(g))


def _rig_blocks(M, g, layout: _Layout):
    """``_stereo_fast._blocks`` of ``_evaluate``'s stacked blocks: (U, W, V_v, g_global, g_v) over the global
    vector of ``layout``, each model's cameras scattered into place at once."""
    G, V = layout.size, M[0].shape[1]
    U, W, gg = jnp.zeros((G + 1, G + 1), M[0].dtype), jnp.zeros((V, G + 1, 6), M[0].dtype), jnp.zeros(G + 1, M[0].dtype)
    Vb = gv = 0.0
    for m, gi, at in zip(M, g, layout.block_at):
        k = at.shape[1]
        U = U.at[at[:, :, None], at[:, None, :]].add(jnp.sum(m[:, :, :k, :k], 1))
        W = W.at[:, at].add(jnp.swapaxes(m[:, :, :k, k:], 0, 1))
        gg = gg.at[at].add(jnp.sum(gi[:, :, :k], 1))
        Vb, gv = Vb + jnp.sum(m[:, :, k:, k:], 0), gv + jnp.sum(gi[:, :, k:], 0)
    return U[:G, :G], W[:, :G], Vb, gg[:G], gv


def _residuals(params, X, uv, layout: _Layout):
    """Each camera's residuals (C, V, N, 2) (0 where its model cannot project the corner), and where it can
    (C, V, N) (``camera.project_model``'s ``valid``)."""
    intrs, _, _, Rv, tv = params
    p_ref = jnp.einsum("vij,vnj->vni", Rv, X) + tv[:, None, :]
    R, T = _placed(params)
    out, ok = [], []
    for (model, cams), intr in zip(layout.groups, intrs):
        c, rows = np.asarray(cams), RIG_MODELS[model].rows
        name = "radtan5" if model == "none" else model

        def one(i, R_, T_, u):
            p = jnp.einsum("ij,vnj->vni", R_, p_ref) + T_
            return rows(p, i, u)[0], project_model(name, i, p).valid

        r, v = jax.vmap(one)(intr, R[c], T[c], uv[c])
        out.append(r)
        ok.append(v)
    return jnp.concatenate(out)[layout.inverse], jnp.concatenate(ok)[layout.inverse]


def _apply(params, dg, dv, layout: _Layout):
    """The step: each camera's intrinsics and tangent R, T from the global one, R ← Exp(δ)R, the views' poses."""
    intrs, Rs, Ts, Rv, tv = params
    e = dg[layout.ext_at]
    return (tuple(i + dg[at] for i, at in zip(intrs, layout.intr_at)), rotvec_to_matrix(e[:, :3]) @ Rs,
            Ts + e[:, 3:], rotvec_to_matrix(dv[:, :3]) @ Rv, tv + dv[:, 3:])


def _coordinates(params, layout: _Layout):
    """The (global, per-view) coordinates of the step test: rotations are tangent steps (their coordinate 0)."""
    intrs, _, Ts, _, tv = params
    glob = jnp.zeros(layout.size, tv.dtype).at[layout.ext_at[:, 3:]].set(Ts)
    for i, at in zip(intrs, layout.intr_at):
        glob = glob.at[at].set(i)
    return glob, jnp.concatenate([jnp.zeros_like(tv), tv], -1)


# ---------------------------------------------------------------------------------------------
# The closed-form start


def _start_cameras(start, size: tuple, x2, c, B, span, uv, w, good, intr0, start_from):
    """The start (``start``: ``_start_eye``'s signature) of cameras of one model and image size, vmapped over
    them: a view a camera did not use (``good`` 0) gives it a stand-in homography (the board's plane
    coordinates laid into the image) with weight 0 in Zhang's equations."""
    W, H = size
    stand_in = jnp.asarray([(W - 1) / 2.0, (H - 1) / 2.0], uv.dtype) + x2 / span * (0.25 * min(W, H))

    def one(uv_k, w_k, good_k, i0, sf):
        use = good_k[:, None] > 0
        uv_k, w_k = jnp.where(use[..., None], uv_k, stand_in), jnp.where(use, w_k, 1.0)
        return start(x2, c, B, uv_k, i0, False, W, H, w_k, sf, good_k)
    return jax.vmap(one)(uv, w, good, intr0, start_from)


def _chained(Rcb, tcb, good, parent):
    """Each camera's pose relative to the reference (C, 3, 3), (C, 3): relative to its parent the per-component
    median over the views both saw, chained along the tree (each camera after its parent)."""
    R_rel = Rcb @ jnp.swapaxes(Rcb[parent], -1, -2)                     # camera parent → camera k, per view
    t_rel = tcb - jnp.einsum("cvij,cvj->cvi", R_rel, tcb[parent])
    shared = (good * good[parent] > 0)[..., None]
    R_link = rotvec_to_matrix(jnp.nanmedian(jnp.where(shared, matrix_to_rotvec(R_rel), jnp.nan), axis=1))
    t_link = jnp.nanmedian(jnp.where(shared, t_rel, jnp.nan), axis=1)

    def link(k, RT):
        R_ref, T_ref = RT
        p = parent[k]
        return R_ref.at[k].set(R_link[k] @ R_ref[p]), T_ref.at[k].set(R_link[k] @ T_ref[p] + t_link[k])
    C = Rcb.shape[0]
    return jax.lax.fori_loop(1, C, link, (jnp.broadcast_to(jnp.eye(3, dtype=tcb.dtype), (C, 3, 3)),
                                          jnp.zeros((C, 3), tcb.dtype)))


def _start(X, uv, w, good, parent, source, intr0, start_from, models: tuple, sizes: tuple, layout: _Layout):
    """Each camera's intrinsics and board poses from its own views (``_start_cameras``, once per model and image
    size), the cameras' poses chained to the reference along the spanning tree ``parent`` (C,) (``_chained``),
    each view's board pose from its ``source`` camera (V,)."""
    x2, c, B = _board_frame(X)
    C, V = good.shape
    span = jnp.max(jnp.abs(x2), axis=(1, 2), keepdims=True)
    flat = np.cumsum([0] + [len(RIG_MODELS[m].names) for m in models])
    parts = []
    for model, size in dict.fromkeys(zip(models, sizes)):
        cams = np.array([k for k in range(C) if (models[k], sizes[k]) == (model, size)])
        at = np.stack([np.arange(flat[k], flat[k + 1]) for k in cams])
        parts.append((cams, _start_cameras(RIG_MODELS[model].start, size, x2, c, B, span, uv[cams], w[cams],
                                           good[cams], intr0[at], start_from[at])))
    order = np.argsort(np.concatenate([cams for cams, _ in parts]))
    Rcb, tcb = (jnp.concatenate([out[j] for _, out in parts])[order] for j in (1, 2))   # (C, V, …) board → camera
    intrs = []
    for model, cams in layout.groups:
        mine = [(cs, out[0]) for cs, out in parts if models[cs[0]] == model]
        listed = list(np.concatenate([cs for cs, _ in mine]))
        intrs.append(jnp.concatenate([i for _, i in mine])[np.array([listed.index(k) for k in cams])])
    R_ref, T_ref = _chained(Rcb, tcb, good, parent)
    views = jnp.arange(V)
    Rs_b, ts_b, Rs_c, Ts_c = Rcb[source, views], tcb[source, views], R_ref[source], T_ref[source]
    Rv = jnp.swapaxes(Rs_c, -1, -2) @ Rs_b
    tv = jnp.einsum("vji,vj->vi", Rs_c, ts_b - Ts_c)
    return tuple(intrs), R_ref[1:], T_ref[1:], Rv, tv


def _core(X, uv, w, wfit, good, parent, source, intr0, tie, start_from, *, models: tuple, sizes: tuple,
          max_iterations: int, xtol: float):
    """Start, refinement and statistics in one program: ``w`` (C, V, N) is 1 where a camera saw a corner,
    ``wfit`` its √weight in the fit; held, given and fixed intrinsics are arrays (``tie``, ``intr0``,
    ``start_from``), so one program serves every flag."""
    layout = _layout(models)
    V = uv.shape[1]
    Xv = jnp.broadcast_to(X, (V,) + X.shape)
    params = _start(Xv, uv, w, good, parent, source, intr0, start_from, models, sizes, layout)
    blocks = functools.partial(_rig_blocks, layout=layout)

    def evaluate(p):
        return _evaluate(p, Xv, uv, wfit, layout)

    params, it, ok, normal = _refine_views(evaluate, functools.partial(_apply, layout=layout),
                                           functools.partial(_coordinates, layout=layout), params, tie,
                                           max_iterations, xtol, anderson="rational8" in models, blocks=blocks)
    r, valid = _residuals(params, Xv, uv, layout)
    counted = w * valid.astype(w.dtype)                                 # the RMS is over the corners projected
    e = jnp.sum(r * r, -1) * counted                                    # (C, V, N)
    w_views = jnp.swapaxes(w, 0, 1).reshape(V, -1)                      # one row pair per seen corner
    sd = _global_stddev(normal, tie, w_views, mono=True, blocks=blocks)
    lost = jnp.sum(w - counted, (1, 2))                                 # (C,) seen corners the model cannot project
    return params, matrix_to_rotvec(params[3]), it, ok, jnp.sum(e, -1), jnp.sum(counted, -1), sd, lost


# ---------------------------------------------------------------------------------------------
# The host side: checks, the rig's graph, the flags, the result


def _per_camera(argument: str, value, names: tuple, one: bool) -> tuple:
    """``value`` for each camera: the same for all (``one``), a mapping by camera name, or a sequence of C."""
    if one:
        return (value,) * len(names)
    if isinstance(value, dict):
        missing = [n for n in names if n not in value]
        if missing:
            raise ValueError(f"argument `{argument}` gives nothing for camera {missing[0]!r}.")
        return tuple(value[n] for n in names)
    value = tuple(value)
    if len(value) != len(names):
        raise ValueError(f"argument `{argument}` has {len(value)} entries for the {len(names)} cameras of `pixels`.")
    return value


def _cameras(C: int, camera_names, distortion, image_sizes) -> tuple:
    """(names, models, image sizes (W, H)) of the C cameras, checked."""
    names = tuple(f"cam{c}" for c in range(C)) if camera_names is None else tuple(str(n) for n in camera_names)
    if len(names) != C:
        raise ValueError(f"argument `camera_names` names {len(names)} cameras for the {C} of `pixels`.")
    if len(set(names)) != C:
        raise ValueError("argument `camera_names` must name each camera once.")
    models = _per_camera("distortion", distortion, names, isinstance(distortion, str))
    for n, m in zip(names, models):
        if m not in RIG_MODELS:
            raise ValueError(f"argument `distortion` gives camera {n!r} the model {m!r}; use one of "
                             f"{', '.join(RIG_MODELS)}.")
    one = not isinstance(image_sizes, dict) and np.asarray(image_sizes, dtype=object).shape == (2,)
    sizes = tuple(check_image_size(s) for s in _per_camera("image_sizes", image_sizes, names, one))
    return names, models, sizes


def _checked_arrays(object_points, pixels, mask):
    """(the board (N, 3), the pixels (C, V, N, 2) with NaN where unseen, seen (C, V, N)): a corner is seen where
    its pixels are finite and ``mask`` is True."""
    try:
        uv = np.asarray(pixels, np.float64)
        X = np.asarray(object_points, np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"arguments `object_points`/`pixels` must be arrays of numbers: {err}") from err
    if uv.ndim != 4 or uv.shape[-1] != 2:
        raise ValueError(f"argument `pixels` must have shape (C, V, N, 2), got {tuple(uv.shape)}.")
    C, V, N = uv.shape[:3]
    if X.shape != (N, 3):
        raise ValueError(f"argument `object_points` must have shape ({N}, 3) to match the pixels, got {tuple(X.shape)}.")
    _checked_board(X, (V, N, 2), (), np, np.float64)
    seen = np.all(np.isfinite(uv), -1)
    if mask is not None:
        m = np.asarray(mask)
        if m.shape != (C, V, N):
            raise ValueError(f"argument `mask` must have shape {(C, V, N)}, got {tuple(m.shape)}.")
        seen &= m.astype(bool)
    return X, np.where(seen[..., None], uv, np.nan), seen


def _usable(X, seen) -> np.ndarray:
    """(C, V): the camera saw at least ``MIN_START_CORNERS`` corners of the view, spread over the board
    (``START_SPREAD``): enough for a homography, its start."""
    Xc = X - X.mean(0)
    x2 = Xc @ np.linalg.svd(Xc, full_matrices=False)[2][:2].T          # the board's plane coordinates (N, 2)
    w = seen.astype(np.float64)
    n = w.sum(-1)
    mean = np.einsum("cvn,ni->cvi", w, x2) / np.maximum(n, 1)[..., None]
    d = x2 - mean[..., None, :]                                          # (C, V, N, 2)
    ev = np.linalg.eigvalsh(np.einsum("cvn,cvni,cvnj->cvij", w, d, d))
    return (n >= MIN_START_CORNERS) & (ev[..., 0] > START_SPREAD * np.maximum(ev[..., 1], 1e-300))


def _named_views(idx, view_names=None, most: int = 12) -> str:
    """"view 3" or "views a, b, … and 40 more (52 views)": the views at ``idx``, by ``view_names`` where given."""
    names = [str(view_names[i]) if view_names is not None else str(i) for i in idx]
    shown = ", ".join(names[:most]) + (f", … and {len(names) - most} more ({len(names)} views)" if len(names) > most
                                       else "")
    return f"view{'s' if len(names) > 1 else ''} {shown}"


def _rig_tree(good, names: tuple, ref: int) -> tuple:
    """(the cameras in the tree's order, the reference first; each one's parent, an index into that order; the
    cameras left out): the spanning tree of most shared views (Prim's), from the reference. A camera with no
    usable view is named in a warning and left out; one not linked to the reference is refused."""
    has = good.any(1)
    if not has[ref]:
        raise ValueError(f"argument `reference`: camera {names[ref]!r} saw no view with {MIN_START_CORNERS} corners "
                         "spread over the board; choose another reference camera.")
    empty = tuple(n for n, h in zip(names, has) if not h)
    if empty:
        warnings.warn(f"calibrate_rig: camera{'s' if len(empty) > 1 else ''} {', '.join(map(repr, empty))} saw no "
                      f"view with {MIN_START_CORNERS} corners spread over the board: left out of the calibration.",
                      stacklevel=3)
    shared = good.astype(np.int64) @ good.T.astype(np.int64)           # (C, C) views both cameras used
    order, parent = [ref], {ref: ref}
    while True:
        links = [(shared[a, b], -b, a, b) for a in order for b in range(len(names))
                 if b not in parent and has[b] and shared[a, b] > 0]
        if not links:
            break
        _, _, a, b = max(links)
        parent[b] = a
        order.append(b)
    unlinked = [names[c] for c in range(len(names)) if has[c] and c not in parent]
    if unlinked:
        raise ValueError(f"argument `mask`: camera{'s' if len(unlinked) > 1 else ''} {', '.join(map(repr, unlinked))} "
                         f"share{'' if len(unlinked) > 1 else 's'} no view with the cameras linked to the reference "
                         f"{names[ref]!r} ({', '.join(repr(names[c]) for c in order)}): the rig's graph is not "
                         "connected; add views both sides see, or calibrate the parts apart.")
    return order, [order.index(parent[c]) for c in order], empty


def _view_sources(good, seen) -> tuple:
    """(the views kept: some camera can start from them; each kept view's source camera, an index into the
    cameras given in tree order: the reference where it can, else the camera that saw most corners)."""
    kept = np.nonzero(good.any(0))[0]
    n = np.where(good, seen.sum(-1), -1)[:, kept]                      # (C, V_kept)
    source = np.where(good[0, kept], 0, np.argmax(n, 0))
    return kept, source.astype(np.int32)


def _fix_values(fix, names: tuple, models: tuple) -> dict:
    """{(camera, parameter): value, or None to hold it at its start} of ``fix``: names, or a mapping name →
    value; a name is a camera's parameter ("k3": every camera's; "cam1.k3": one camera's)."""
    items = fix.items() if isinstance(fix, dict) else ((f, None) for f in (fix or ()))
    values = {}
    for name, value in items:
        if not isinstance(name, str):
            raise ValueError(f"argument `fix` must hold parameter names (strings), got {name!r}.")
        cam, _, coef = name.rpartition(".")
        if cam and cam not in names:
            raise ValueError(f"argument `fix` names {name!r}, but the rig has no camera {cam!r} "
                             f"({', '.join(map(repr, names))}).")
        targets = [c for c in ([names.index(cam)] if cam else range(len(names)))
                   if coef in RIG_MODELS[models[c]].names]
        if not targets:
            raise ValueError(f"argument `fix` names {name!r}; use one of a camera model's parameters (radtan5: "
                             f"{', '.join(INTRINSIC_NAMES)}), optionally prefixed by a camera's name and '.'.")
        for c in targets:
            values[c, coef] = _fix_value(name, value)
    return values


def _given_intrinsics(K, dist, names: tuple, models: tuple) -> list:
    """Each camera's given intrinsics (fx fy cx cy and its model's coefficients, missing ones 0), or None."""
    if K is None:
        if dist is not None:
            raise ValueError("argument `dist` needs `K`: give the cameras' matrices too.")
        return [None] * len(names)
    Ks = _per_camera("K", K, names, False)
    ds = (None,) * len(names) if dist is None else _per_camera("dist", dist, names, False)
    out = []
    for n, m, k, d in zip(names, models, Ks, ds):
        if k is None:
            out.append(None)
            continue
        k = check_K(np.asarray(k, np.float64), f"K[{n!r}]")
        nd = len(RIG_MODELS[m].names) - 4
        d = np.zeros(0) if d is None else np.asarray(d, np.float64).ravel()
        if d.size > nd:
            raise ValueError(f"argument `dist` gives camera {n!r} {d.size} coefficients; its model {m} has {nd}.")
        out.append(np.concatenate([[k[0, 0], k[1, 1], k[0, 2], k[1, 2]], d, np.zeros(nd - d.size)]))
    return out


def _held(values: dict, names: tuple, models: tuple, given: list, fix_intrinsics: bool) -> tuple:
    """(the intrinsics' start values (ΣN,), which replace the closed-form start (ΣN,), P (G, G) of g = P·θ,
    each camera's free intrinsics' names) of ``_fix_values``' ``values``, the ``given`` intrinsics (held all
    with ``fix_intrinsics``) and each model's coefficients held at 0."""
    intr0, start_from, free, free_names = [], [], [], []
    for c, m in enumerate(models):
        model = RIG_MODELS[m]
        if fix_intrinsics and given[c] is None:
            raise ValueError(f"argument `fix_intrinsics=True` holds the given intrinsics: `K` has none for camera "
                             f"{names[c]!r}.")
        held = [fix_intrinsics or (c, coef) in values or coef in model.held_at_zero for coef in model.names]
        for j, coef in enumerate(model.names):
            v = values.get((c, coef), 0.0 if coef in model.held_at_zero else None)
            v = given[c][j] if v is None and given[c] is not None else v
            intr0.append(0.0 if v is None else v)
            start_from.append(v is not None)
        free += [not h for h in held] + [True] * (6 if c else 0)
        free_names.append([coef for coef, h in zip(model.names, held) if not h])
    return np.array(intr0), np.array(start_from), np.diag(np.array(free, np.float64)), free_names


def _run(args, static: dict):
    """The compiled program for these shapes and options (compiled once per process)."""
    key = ("camfit.calibrate_rig",) + tuple((a.shape, np.dtype(a.dtype)) for a in args) + tuple(sorted(static.items()))
    return compiled_once(key, lambda: jax.jit(functools.partial(_core, **static)).lower(*args))(*args)


def _camera_result(name, model, size, k, params, sd, sd_at: int, e, n, views, V: int) -> RigCamera:
    """Camera ``k`` (in tree order) of the fit's output as a ``RigCamera``."""
    intrs, Rs, Ts = params[:3]
    intr = np.asarray(intrs[k])
    ni = intr.shape[-1]
    per_view = np.full(V, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        per_view[views] = np.where(n > 0, np.sqrt(e / np.maximum(n, 1)), np.nan)
    R, T = (np.eye(3), np.zeros(3)) if k == 0 else (np.asarray(Rs[k - 1]), np.asarray(Ts[k - 1]))
    ext = np.zeros(6) if k == 0 else sd[sd_at + ni:sd_at + ni + 6]
    return RigCamera(name, model, tuple(size), np.asarray(_k_matrix(intr)), intr[4:], R, T,
                     float(np.sqrt(e.sum() / max(n.sum(), 1))), per_view, sd[sd_at:sd_at + ni], ext[:3], ext[3:])


def _weights(weights, seen) -> np.ndarray:
    """Each corner's √weight in the fit (C, V, N): 0 where unseen, √``weights`` (≥ 0, 1 by default) elsewhere."""
    if weights is None:
        return seen.astype(np.float64)
    wv = np.asarray(weights, np.float64)
    if wv.shape != seen.shape:
        raise ValueError(f"argument `weights` must have shape {seen.shape}, got {tuple(wv.shape)}.")
    if not (np.all(np.isfinite(wv)) and np.all(wv >= 0)):
        raise ValueError("argument `weights` must be finite and non-negative.")
    return np.where(seen, np.sqrt(wv), 0.0)


def _prepared(object_points, pixels, mask, image_sizes, reference, distortion, fix, camera_names, K, dist,
              fix_intrinsics, weights, view_names=None) -> tuple:
    """``calibrate_rig``'s inputs checked, the rig's tree found and the program's arguments assembled: (args,
    names, models, sizes, the tree's order, the views kept, the reference's index, the cameras left out)."""
    X, uv, seen = _checked_arrays(object_points, pixels, mask)
    C, V, N = seen.shape
    if view_names is not None and len(view_names) != V:
        raise ValueError(f"argument `view_names` must name the {V} views of `pixels`, got {len(view_names)} names.")
    names, models, sizes = _cameras(C, camera_names, distortion, image_sizes)
    ref = names.index(reference) if isinstance(reference, str) and reference in names else reference
    if not isinstance(ref, (int, np.integer)) or not 0 <= ref < C:
        raise ValueError(f"argument `reference` must be a camera's index (0 … {C - 1}) or name, got {reference!r}.")
    values, given = _fix_values(fix, names, models), _given_intrinsics(K, dist, names, models)
    wfit = _weights(weights, seen)
    for c in range(C):
        # A board near the rim of a wide lens looks up to a few times larger or smaller than at the centre, so
        # the wide models skip the pinhole scale test (object_points None).
        refuse_bad_views(None if models[c] in WIDE_MODELS else X, {f"pixels[{c}] ({names[c]})": uv[c]},
                         sizes[c], [])
    good = _usable(X, seen)
    order, parent, empty = _rig_tree(good, names, int(ref))
    views, source = _view_sources(good[order], seen[order])
    if len(views) < V:
        left = _named_views(sorted(set(range(V)) - set(views)), view_names)
        warnings.warn(f"calibrate_rig: {left} gave no camera {MIN_START_CORNERS} corners spread over the board: left "
                      "out of the fit.", stacklevel=3)
    intr0, start_from, tie, free_names = _held(
        {(order.index(c), coef): v for (c, coef), v in values.items() if c in order},
        tuple(names[c] for c in order), tuple(models[c] for c in order), [given[c] for c in order],
        bool(fix_intrinsics))
    for k, c in enumerate(order):
        check_view_count(int(good[c, views].sum()), free_names[k], argument=f"pixels[{c}] ({names[c]})")
    centre = np.array([[(W - 1) / 2.0, (H - 1) / 2.0] for W, H in sizes])[order][:, None, None]
    s = seen[order][:, views]
    args = (X, np.where(s[..., None], uv[order][:, views], centre), s.astype(np.float64),
            wfit[order][:, views], good[order][:, views].astype(np.float64), np.array(parent, np.int32), source,
            intr0, tie, start_from)
    return args, names, models, sizes, order, views, int(ref), empty


def calibrate_rig(object_points: Float[np.ndarray, "N 3"], pixels: Float[np.ndarray, "C V N 2"],
                  mask: Bool[np.ndarray, "C V N"] | None, image_sizes, *, reference: int | str = 0,
                  distortion: str | Sequence[str] | dict = "radtan5", fix: Sequence[str] | dict | None = None,
                  camera_names: Sequence[str] | None = None, K=None, dist=None, fix_intrinsics: bool = False,
                  weights=None, max_iterations: int = 500, xtol: float | None = None,
                  view_names: Sequence[str] | None = None) -> RigCalibration:
    """Calibrate a rig of C cameras from V views of a planar board seen whole or in part (module docstring).

    ``object_points`` (N, 3): the board's corners (the union of the ids); ``pixels`` (C, V, N, 2): OpenCV pixels
    of each corner in each camera and view; ``mask`` (C, V, N): True where that camera saw that corner in that
    view (None: where the pixels are finite). ``image_sizes``: one (W, H), or one per camera (a sequence or a
    mapping by name). ``reference``: the camera (index or name) whose frame holds the poses. ``distortion``: a
    model of ``RIG_MODELS`` for every camera, or one per camera. ``fix``: intrinsics held at their start
    ("k3" for every camera, "cam1.k3" for one), or a mapping name → value. ``K``/``dist``: intrinsics to start
    from, per camera (a sequence or a mapping by name; None for a camera starts it from the closed form);
    ``fix_intrinsics=True`` holds them. ``weights`` (C, V, N) ≥ 0: per-corner weights of the squared residuals
    (a robust loss by reweighting); the RMS values stay unweighted. ``view_names`` (V,): the views' names, for
    the warnings (default their indices). Float64 throughout where JAX's x64 is on (a warning says so where it
    is off).

    A camera that saw no view well enough to start from (``MIN_START_CORNERS``, ``START_SPREAD``) is named in a
    warning and left out (``RigCalibration.left_out``); cameras not linked to the reference by shared views
    are refused with a ValueError naming them; a view no camera can start from is left out of the fit
    (``views_left_out``, its pose NaN). Each camera's corners go through ``refuse_bad_views`` first.
    """
    if not jax.config.jax_enable_x64:
        warnings.warn("calibrate_rig: JAX's x64 is off, so the fit runs in float32; "
                      "call jax.config.update('jax_enable_x64', True) first for float64", stacklevel=2)
    fit = functools.partial(_fit, object_points, pixels, mask, image_sizes, reference, distortion, fix,
                            camera_names, fix_intrinsics=fix_intrinsics, weights=weights,
                            max_iterations=max_iterations, xtol=xtol, view_names=view_names)
    res = fit(K, dist)
    if (K is None and dist is None and not fix_intrinsics and not _holds_xi(fix)
            and any(c.model == "omnidir" for c in res.cameras.values())):
        res = _omnidir_restarts(res, fit)
    return res


def _fit(object_points, pixels, mask, image_sizes, reference, distortion, fix, camera_names, K, dist, *,
         fix_intrinsics, weights, max_iterations, xtol, view_names=None) -> tuple:
    """``calibrate_rig``'s one fit from the start ``K``, ``dist``: its ``RigCalibration``."""
    args, names, models, sizes, order, views, ref, empty = _prepared(
        object_points, pixels, mask, image_sizes, reference, distortion, fix, camera_names, K, dist,
        fix_intrinsics, weights, view_names)
    V = np.shape(pixels)[1]
    static = dict(models=tuple(models[c] for c in order), sizes=tuple(sizes[c] for c in order),
                  max_iterations=int(max_iterations), xtol=float(default_xtol(np.float64) if xtol is None else xtol))
    params, rv, it, ok, e, n, sd, lost = jax.device_get(_run(args, static))
    for k in np.nonzero(lost)[0]:
        warnings.warn(f"calibrate_rig: {int(lost[k])} seen corner(s) of camera {names[order[k]]!r} lie outside its "
                      f"{models[order[k]]} model's valid region at the fit; its RMS leaves them out, and the fit is "
                      "not converged (a model that cannot project a corner the camera saw is not that camera)",
                      stacklevel=3)
    intrs = [None] * len(order)
    for (_, group), stacked in zip(_layout(static["models"]).groups, params[0]):
        for j, k in enumerate(group):
            intrs[k] = stacked[j]
    params, sd, cams, at = (tuple(intrs),) + tuple(params[1:]), np.asarray(sd), {}, 0
    for k, c in enumerate(order):
        cams[names[c]] = _camera_result(names[c], models[c], sizes[c], k, params, sd, at, e[k], n[k], views, V)
        at += len(RIG_MODELS[models[c]].names) + (6 if k else 0)
    rvecs, tvecs = np.full((V, 3), np.nan), np.full((V, 3), np.nan)
    rvecs[views], tvecs[views] = rv, np.asarray(params[4])
    rms = float(np.sqrt(e.sum() / n.sum())) if n.sum() > 0 else float("nan")   # no corner projected: no fit
    res = RigCalibration({nm: cams[nm] for nm in names if nm in cams}, names[ref], rvecs, tvecs,
                         rms, int(it), bool(ok) and np.isfinite(rms) and not np.any(lost), empty,
                         tuple(int(v) for v in sorted(set(range(V)) - set(views))),
                         RigInputs(args[0], args[3], args[8], tuple(names[c] for c in order), np.asarray(views)))
    return res


def _holds_xi(fix) -> bool:
    """Whether ``fix`` (names, or a mapping) holds some camera's ξ."""
    return any(str(k).split(".")[-1] == "xi" for k in (fix or ()))


def _omnidir_restarts(res: RigCalibration, rerun) -> RigCalibration:
    """The lowest-RMS converged fit of ``res`` and ``rerun(K, dist)`` (``_fit``) from each of
    ``camera._omnidir.XI_MOVES`` (every calibrated camera started at its fit, each omnidir camera's ξ moved by
    ``moved_xi``, its distortion at 0); a converged one replaces ``res`` where ``res`` is not converged."""
    best, said = res, []
    at = RIG_MODELS["omnidir"].names.index("xi") - 4
    for _, move in XI_MOVES:
        K0, d0 = {}, {}
        for name, cam in res.cameras.items():
            K, d = np.array(cam.K, np.float64), np.array(cam.dist, np.float64)
            if cam.model == "omnidir":
                xi, scale = moved_xi(d[at], move)
                K[:2, :2] *= scale
                d = np.r_[d[:at] * scale, xi, np.zeros(len(d) - at - 1)]
            K0[name], d0[name] = K, d
        with warnings.catch_warnings(record=True) as caught:   # a further start's warnings: only if it is kept
            warnings.simplefilter("always")
            other = rerun(K0, d0)
        # A converged fit projects every seen corner (``_fit``), so its RMS is over them all; an RMS of a fit that
        # left out corners Mei's model cannot see is not comparable with it.
        if other.converged and (not best.converged or other.rms_px < best.rms_px * (1.0 - 1e-9)):
            best, said = other, caught
    for w in said:
        warnings.warn(w.message, w.category, stacklevel=3)
    return best


def predicted_pixels(res: RigCalibration) -> dict:
    """{camera: (pixels (V', N, 2), valid (V', N))} of the board's corners in each kept view as the fit projects
    them (OpenCV pixels), in the fit's (tree) order ``res.observations.order``."""
    X, _, _, order, views = res.observations
    Rv = np.asarray(rotvec_to_matrix(jnp.asarray(res.rvecs[views])))
    p_ref = np.einsum("vij,nj->vni", Rv, X) + res.tvecs[views][:, None]
    out = {}
    for name in order:
        cam = res.cameras[name]
        intr = np.r_[cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2], cam.dist]
        p = p_ref @ np.asarray(cam.R).T + np.asarray(cam.T)
        uv, valid = project_model("radtan5" if cam.model == "none" else cam.model, jnp.asarray(intr), jnp.asarray(p))
        out[name] = (np.asarray(uv), np.asarray(valid))
    return out


def _listed(a) -> list:
    """An array as nested lists for JSON, NaN as null."""
    return [None if not np.isfinite(v) else float(v) for v in a] if np.ndim(a) == 1 else [_listed(r) for r in a]


def rig_calibration_dict(res: RigCalibration) -> dict:
    """The calibration.json form of a rig: ``cameras: {name: {model, image_size, camera_matrix,
    distortion_coefficients, R, T (p_cam = R·p_ref + T), rms, per_view_errors, stddev}}`` with the reference,
    the overall RMS and the cameras left out (docs/formats.md's names; NaN as null)."""
    cameras = {}
    for name, cam in res.cameras.items():
        sd = dict(zip(RIG_MODELS[cam.model].names, _listed(cam.stddev)))
        cameras[name] = {"model": cam.model, "image_size": [int(v) for v in cam.image_size],
                         "camera_matrix": _listed(cam.K), "distortion_coefficients": _listed(cam.dist),
                         "R": _listed(cam.R), "T": _listed(cam.T), "rms": float(cam.rms_px),
                         "per_view_errors": _listed(cam.per_view_rms_px),
                         "stddev": {**sd, "R": _listed(cam.stddev_R), "T": _listed(cam.stddev_T)}}
    return {"reference": res.reference, "rms": float(res.rms_px), "iterations": int(res.iterations),
            "converged": bool(res.converged), "left_out": list(res.left_out), "cameras": cameras}


def write_rig_calibration(res: RigCalibration, path) -> str:
    """Write ``rig_calibration_dict(res)`` as JSON to ``path``; returns the path written."""
    path = Path(path)
    path.write_text(json.dumps(rig_calibration_dict(res), indent=2) + "\n")
    return str(path)


__all__ = ["RIG_MODELS", "RigCalibration", "RigCamera", "RigInputs", "RigModel", "calibrate_rig", "predicted_pixels",
           "rig_calibration_dict", "write_rig_calibration"]
