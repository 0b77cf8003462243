"""Projection uncertainty of a joint calibration, computed as mrcal computes it (its "mean-pcam" method).

The point seen at a pixel q is unprojected to p_cam (at ``distance`` along the ray, or a direction at infinity).
The world does not know the camera frame: it knows the boards. So p_cam is carried into each board's frame
with the fitted poses, p_v = T_v⁻¹·T_c⁻¹·p_cam, and back with perturbed ones; the reference frame is the mean
over the boards, p_ref' = (1/V)·Σ_v T_v'·p_v, and q' = π_c'(T_c'·p_ref'). Linearised, dq = G·dθ with G over
the camera's intrinsics, its extrinsics (R, T of the right camera) and every board pose, and
Var(q) = σ²·G·(JᵀJ)⁻¹·Gᵀ with the whole solution's JᵀJ: intrinsics, extrinsics and the board poses
(mrcal 2.2, ``mrcal/model_analysis.py``: ``projection_uncertainty``, ``_projection_uncertainty``,
``_projection_uncertainty_rotationonly``, ``_propagate_calibration_uncertainty``). At infinity the
translations drop out.

- JᵀJ: the joint fit's own analytic blocks (``_stereo_fast._evaluate``, ``_normal`` with the flags' P of
  g = P·θ); G·(JᵀJ)⁻¹·Gᵀ from the blocks of its inverse (``numerics.arrow_inverse_blocks``: the Schur
  complement over the board poses, inverted at unit diagonal), without forming the whole inverse
  (``numerics.arrow_covariance``).
- A rig of ``calibrate_rig`` (any number of cameras, any model of ``RIG_MODELS``): JᵀJ by the rig fit's own
  evaluation and scatter (``_rig._evaluate``, ``_rig._rig_blocks``, ``_normal``) from the ``observations`` it
  carries (``_rig.RigInputs``), the ray by the model's ``camera.unproject_model``, ∂q by the fit's rows; the
  frame columns of G are the stereo path's (``frame_columns``).
- σ of a pixel coordinate: the fit's RMS over corners divided by √2 (``rms_px`` is per corner, √(du² + dv²);
  mrcal's per coordinate), with no correction for the degrees of freedom, as mrcal 2.2 estimates it.
- The "naive" number (the intrinsics' marginal covariance through a camera frame held fixed) counts board
  motion a fixed world point never sees, and is several times larger.

Convention: OpenCV's camera frame and pixels (origin at the centre of the top-left pixel), rotations updated
as R ← Exp(δ)·R, the fit's tangent steps; the covariance does not depend on that choice.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..camera._distortion import undistort_normalized
from ..camera._models import unproject_model
from ..geometry._rotvec import rotvec_to_matrix
from ..numerics import arrow_covariance, arrow_inverse_blocks
from . import _rig
from ._stereo_fast import CameraCalibration, StereoCalibration, _d8, _evaluate, _eye_rows, _normal

CAMERAS = ("left", "right")
GRID_FRACTIONS = (0.1, 0.5, 0.9)   # the reported 3 × 3 grid: 10/50/90 % of the width and height, rows from the top
MAP_COLUMNS = 48                   # the dense map's columns over the width (rows in proportion)


def projection_uncertainty(calibration, pixels: Float[Array, "*P 2"], *, camera: str = "left", distance=None,
                           pixel_sigma=None, covariance: bool = False):
    """The worst-direction 1σ [px] of projecting the point seen at each of ``pixels`` (…, 2) (OpenCV pixels of
    ``camera``), mrcal's way (module docstring): √λmax of Var(q) (…,); with ``covariance=True`` Var(q) itself
    (…, 2, 2) [px²].

    ``calibration``: a ``StereoCalibration`` (``camera`` "left" or "right") or ``CameraCalibration``
    (``camera`` "left", the default, or "camera") of ``camfit.calib.calibrate_stereo``/``calibrate_camera``
    (the joint fit); a batch of them (leading axes) gives leading axes to the output. ``distance``: the
    point's range along the ray, in the board's units; None puts it at infinity. ``pixel_sigma``: σ of an
    observed corner coordinate [px]; None takes it from the residuals (``rms_px / √2``). Differentiable in
    the pixels and in the calibration's arrays (jax.grad, jax.jit).

    A ``RigCalibration`` (``camfit.calib.calibrate_rig``: any number of cameras, any model of ``RIG_MODELS``)
    takes ``camera`` as a camera's name or its index in ``calibration.cameras`` (default: the reference); so do
    the wide models' ``WideCameraCalibration`` and ``WideStereoCalibration`` (through their ``rig``)."""
    if isinstance(getattr(calibration, "rig", None), _rig.RigCalibration):   # a wide model's calibrate_camera/stereo
        calibration, camera = calibration.rig, (0 if camera == "left" and "cam0" in calibration.rig.cameras
                                                else camera)
    if isinstance(calibration, _rig.RigCalibration):
        return _rig_uncertainty(calibration, pixels, camera, distance, pixel_sigma, covariance)
    right, mono = _which_camera(calibration, camera)
    if calibration.observations is None:
        raise ValueError("argument `calibration` carries no `observations` (the board and the corners' "
                         "weights): give the result of camfit.calib.calibrate_camera/calibrate_stereo as returned.")
    if jnp.ndim(calibration.rms_px) > 0:   # a batch of rigs: one rig at a time, the pixels shared
        return jax.vmap(lambda c: projection_uncertainty(c, pixels, camera=camera, distance=distance,
                                                         pixel_sigma=pixel_sigma, covariance=covariance))(calibration)
    params = rig_params(calibration)
    pixels = jnp.asarray(pixels, params[0].dtype)
    if pixels.ndim < 1 or pixels.shape[-1] != 2:
        raise ValueError(f"argument `pixels` must have shape (..., 2), got {tuple(pixels.shape)}.")
    sigma = calibration.rms_px / jnp.sqrt(2.0) if pixel_sigma is None else jnp.asarray(pixel_sigma)
    obs = jax.tree.map(lambda a: jnp.asarray(a, params[0].dtype), tuple(calibration.observations))
    parts = _solution_parts(params, obs, mono=mono)
    # The pixels in chunks of CHUNK (the last one padded with the principal point): one compiled program for
    # any number of pixels.
    flat = pixels.reshape(-1, 2)
    n = flat.shape[0]
    intr = params[1] if right else params[0]
    pad = jnp.broadcast_to(intr[2:4], (-n % CHUNK, 2))
    chunks = jnp.concatenate([flat, pad]).reshape(-1, CHUNK, 2)
    dist = 0.0 if distance is None else distance
    cov = jnp.concatenate([_chunk_covariance(params, obs[2], parts, c, sigma, dist, float(right),
                                             finite=distance is not None) for c in chunks])
    cov = cov[:n].reshape(pixels.shape[:-1] + (2, 2))
    return cov if covariance else worst_direction_stddev(cov)


CHUNK = 256   # pixels per call of the compiled program


@functools.partial(jax.jit, static_argnames=("mono",))
def _solution_parts(params, observations, *, mono: bool):
    return arrow_inverse_blocks(solution_normal(params, observations, mono))


@functools.partial(jax.jit, static_argnames=("finite",))
def _chunk_covariance(params, tie, parts, pixels, sigma, distance, right, *, finite: bool):
    """Var(q) (CHUNK, 2, 2) = σ²·G·(JᵀJ)⁻¹·Gᵀ of ``projection_uncertainty``: one program serves both cameras."""
    G = query_jacobian(params, tie, pixels, right=right, distance=distance if finite else None)
    return sigma ** 2 * arrow_covariance(G, parts)


def _which_camera(calibration, camera: str) -> tuple[bool, bool]:
    """(the right camera?, a mono calibration?) of ``calibration`` and ``camera``, checked."""
    if isinstance(calibration, CameraCalibration):
        if camera not in ("left", "camera"):
            raise ValueError(f"argument `camera` must be 'camera' (or 'left') for a CameraCalibration, got {camera!r}.")
        return False, True
    if not isinstance(calibration, StereoCalibration):
        raise ValueError("argument `calibration` must be a CameraCalibration or StereoCalibration (the joint fit), "
                         f"got {type(calibration).__name__}.")
    if camera not in CAMERAS:
        raise ValueError(f"argument `camera` must be 'left' or 'right', got {camera!r}.")
    return camera == "right", False


def rig_params(calibration) -> tuple:
    """The joint fit's parameter tuple (intrL, intrR, R, T, R_v, t_v) of one calibration's arrays (a
    ``CameraCalibration``'s right camera zero and R, T the identity)."""
    dtype = jnp.result_type(float)
    if isinstance(calibration, CameraCalibration):
        K, dist = jnp.asarray(calibration.K, dtype), jnp.asarray(calibration.dist, dtype)
        intr = jnp.concatenate([jnp.stack([K[0, 0], K[1, 1], K[0, 2], K[1, 2]]), dist])
        other = (jnp.zeros_like(intr), jnp.eye(3, dtype=dtype), jnp.zeros(3, dtype))
    else:
        intr = _intrinsics(calibration.K_left, calibration.dist_left, dtype)
        other = (_intrinsics(calibration.K_right, calibration.dist_right, dtype),
                 jnp.asarray(calibration.R, dtype), jnp.asarray(calibration.T, dtype))
    Rv = rotvec_to_matrix(jnp.asarray(calibration.rvecs, dtype))
    return (intr,) + other + (Rv, jnp.asarray(calibration.tvecs, dtype))


def _intrinsics(K, dist, dtype):
    K = jnp.asarray(K, dtype)
    return jnp.concatenate([jnp.stack([K[0, 0], K[1, 1], K[0, 2], K[1, 2]]), jnp.asarray(dist, dtype)])


def solution_normal(params: tuple, observations, mono: bool):
    """The whole solution's JᵀJ as the engine's block normal equations (``NormalEquations``: the V board poses'
    6 × 6 blocks, their coupling W to the free global parameters θ of g = P·θ, the global block), from the joint
    fit's blocks at ``params`` (``_evaluate``, ``_normal``); ``observations`` the fit's (object points,
    weights, P)."""
    X, w, tie = (jnp.asarray(a, params[0].dtype) for a in observations)
    uv = jnp.zeros(X.shape[:-1] + (2,), X.dtype)          # the residuals are not needed, only JᵀJ
    _, M, g = _evaluate(params, X, uv, uv, True, w, mono)
    return _normal(M, g, tie)


def query_jacobian(params: tuple, tie, pixels, *, right, distance=None):
    """G = ∂q/∂[board poses | θ] (…, 2, 6V + G) of the point seen at ``pixels`` (module docstring) by the left
    (``right`` 0) or right (1, a traced number) camera: its intrinsics, its extrinsics (the right camera's R, T;
    the left camera is the reference), and each board pose through the mean of the boards' frames (1/V each)."""
    intrL, intrR, Rs, Ts, Rv, tv = params
    right = jnp.asarray(right, intrL.dtype)
    intr = jnp.where(right > 0, intrR, intrL)
    R_c = jnp.where(right > 0, Rs, jnp.eye(3, dtype=Rs.dtype))
    xd = jnp.stack([(pixels[..., 0] - intr[2]) / intr[0], (pixels[..., 1] - intr[3]) / intr[1]], -1)
    xn = undistort_normalized(xd, jnp.broadcast_to(_d8(intr), xd.shape[:-1] + (8,))).points
    ray = jnp.concatenate([xn, jnp.ones_like(xn[..., :1])], -1)
    finite = distance is not None
    p_cam = distance * ray / jnp.linalg.norm(ray, axis=-1, keepdims=True) if finite else ray
    Jp, Ji = _point_rows(_eye_rows, p_cam, intr)
    poses, ext = frame_columns(p_cam, Jp, R_c, right * Ts, Rv, tv, finite)
    G = jnp.concatenate([Ji * (1.0 - right), Ji * right, ext * right], -1)    # (…, 2, 2·ni + 6)
    return jnp.concatenate([poses, G @ jnp.asarray(tie, G.dtype)], -1)


def _point_rows(rows, p_cam, intr):
    """(∂q/∂p_cam (…, 2, 3), ∂q/∂intrinsics (…, 2, n)) of points ``p_cam`` (…, 3) by a camera model's ``rows``
    (``_eye_rows``' signature, the fit's own rows)."""
    flat = p_cam.reshape(1, -1, 3)
    _, (ju, jv), (iu, iv) = rows(flat, intr, jnp.zeros(flat.shape[:-1] + (2,), flat.dtype))
    Jp = jnp.stack([jnp.stack(ju, -1), jnp.stack(jv, -1)], -2)                 # (1, P, 2, 3)
    Ji = jnp.stack([jnp.stack(iu, -1), jnp.stack(iv, -1)], -2)                 # (1, P, 2, n)
    return Jp.reshape(p_cam.shape[:-1] + (2, 3)), Ji.reshape(p_cam.shape[:-1] + (2, Ji.shape[-1]))


def frame_columns(p_cam, Jp, R_c, T_c, Rv, tv, finite: bool):
    """(∂q/∂[board poses] (…, 2, 6V), ∂q/∂[R_c 3, T_c 3] (…, 2, 6)) of the point p_cam (…, 3) of a camera at
    p_cam = R_c·p_ref + T_c (tangent updates R ← Exp(δ)R), ``Jp`` (…, 2, 3) = ∂q/∂p_cam: p_ref the mean of the V
    boards' frames carried back (module docstring); at infinity (not ``finite``) the translations drop out."""
    moved = p_cam - T_c if finite else p_cam                                   # R_c·p_ref
    ext = jnp.concatenate([jnp.cross(moved[..., None, :], Jp), Jp * (1.0 if finite else 0.0)], -1)
    p_ref, J_ref = moved @ R_c, Jp @ R_c                                       # R_cᵀ(p − T_c), ∂q/∂p_ref
    V = Rv.shape[0]
    lever = p_ref[..., None, :] - (tv if finite else jnp.zeros_like(tv))        # (…, V, 3): R_v·p_v
    rot = jnp.cross(lever[..., None, :, :], J_ref[..., :, None, :])            # (…, 2, V, 3)
    shift = jnp.broadcast_to(J_ref[..., :, None, :], rot.shape) * (1.0 if finite else 0.0)
    poses = jnp.concatenate([rot, shift], -1).reshape(p_cam.shape[:-1] + (2, 6 * V)) / V
    return poses, ext


# ---------------------------------------------------------------------------------------------
# A rig of calibrate_rig: its own normal equations (``_rig._evaluate``, ``_rig._rig_blocks``, ``_normal``)


def _rig_camera(calibration, camera) -> int:
    """The index in the fit's (tree) order of ``camera`` (a name, or an index into ``calibration.cameras``;
    None: the reference)."""
    names = list(calibration.cameras)
    if camera is None or camera == "left" and "left" not in names:
        name = calibration.reference
    elif isinstance(camera, (int, np.integer)) and not isinstance(camera, bool) and 0 <= camera < len(names):
        name = names[camera]
    elif isinstance(camera, str) and camera in names:
        name = camera
    else:
        raise ValueError(f"argument `camera` must name a camera of the rig ({', '.join(map(repr, names))}) or be "
                         f"its index (0 … {len(names) - 1}), got {camera!r}.")
    return calibration.observations.order.index(name)


def rig_fit_params(calibration) -> tuple:
    """The rig fit's parameter tuple (intrinsics stacked per model group, R (C−1, 3, 3), T (C−1, 3), R_v, t_v)
    of a ``RigCalibration`` and its static models (tree order)."""
    obs = calibration.observations
    cams = [calibration.cameras[n] for n in obs.order]
    models = tuple(c.model for c in cams)
    dtype = jnp.result_type(float)
    intr = [jnp.concatenate([jnp.stack([c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2]]), jnp.asarray(c.dist)])
            .astype(dtype) for c in cams]
    layout = _rig._layout(models)
    intrs = tuple(jnp.stack([intr[k] for k in ks]) for _, ks in layout.groups)
    Rs = jnp.asarray(np.reshape([c.R for c in cams[1:]], (-1, 3, 3)), dtype)
    Ts = jnp.asarray(np.reshape([c.T for c in cams[1:]], (-1, 3)), dtype)
    views = np.asarray(obs.views)
    Rv = rotvec_to_matrix(jnp.asarray(np.asarray(calibration.rvecs)[views], dtype))
    return (intrs, Rs, Ts, Rv, jnp.asarray(np.asarray(calibration.tvecs)[views], dtype)), models


def rig_solution_normal(params: tuple, observations, models: tuple):
    """The whole rig solution's JᵀJ as block normal equations (``solution_normal`` for ``calibrate_rig``): the
    rig fit's own evaluation and scatter (``_rig._evaluate``, ``_rig._rig_blocks``) through ``_normal``."""
    layout = _rig._layout(models)
    X, w, tie = (jnp.asarray(a, params[3].dtype) for a in observations[:3])
    Xv = jnp.broadcast_to(X, (w.shape[1],) + X.shape)
    uv = jnp.zeros(w.shape + (2,), X.dtype)              # the residuals are not needed, only JᵀJ
    _, (M, g) = _rig._evaluate(params, Xv, uv, w, layout)
    return _normal(M, g, tie, functools.partial(_rig._rig_blocks, layout=layout))


def rig_query_jacobian(params: tuple, tie, pixels, *, camera: int, models: tuple, distance=None):
    """``query_jacobian`` for camera ``camera`` (tree order) of a rig: G (…, 2, 6V + G) over [board poses | θ],
    the ray by the model's unprojection (``camera.unproject_model``), ∂q by the fit's rows (``RIG_MODELS``)."""
    layout = _rig._layout(models)
    g, j = next((gi, list(ks).index(camera)) for gi, (_, ks) in enumerate(layout.groups) if camera in ks)
    model = models[camera]
    intr = params[0][g][j]
    R, T = _rig._placed(params)
    ray = unproject_model("radtan5" if model == "none" else model, intr, pixels).rays
    finite = distance is not None
    p_cam = distance * ray if finite else ray
    Jp, Ji = _point_rows(_rig.RIG_MODELS[model].rows, p_cam, intr)
    poses, ext = frame_columns(p_cam, Jp, R[camera], T[camera], params[3], params[4], finite)
    at = layout.block_at[g][j]                                                 # [intrinsics | R, T] (ref: dropped)
    Gg = jnp.zeros(pixels.shape[:-1] + (2, layout.size + 1), Ji.dtype).at[..., at].set(
        jnp.concatenate([Ji, ext], -1))[..., :layout.size]
    return jnp.concatenate([poses, Gg @ jnp.asarray(tie, Gg.dtype)], -1)


@functools.partial(jax.jit, static_argnames=("models",))
def _rig_parts(params, observations, *, models: tuple):
    return arrow_inverse_blocks(rig_solution_normal(params, observations, models))


@functools.partial(jax.jit, static_argnames=("camera", "models", "finite"))
def _rig_chunk_covariance(params, tie, parts, pixels, sigma, distance, *, camera: int, models: tuple, finite: bool):
    G = rig_query_jacobian(params, tie, pixels, camera=camera, models=models, distance=distance if finite else None)
    return sigma ** 2 * arrow_covariance(G, parts)


def _rig_uncertainty(calibration, pixels, camera, distance, pixel_sigma, covariance: bool):
    """``projection_uncertainty`` of a ``RigCalibration``."""
    if calibration.observations is None:
        raise ValueError("argument `calibration` carries no `observations` (the board, the corners' weights, the "
                         "flags): give the result of camfit.calib.calibrate_rig as returned.")
    k = _rig_camera(calibration, camera)
    params, models = rig_fit_params(calibration)
    dtype = params[3].dtype
    pixels = jnp.asarray(pixels, dtype)
    if pixels.ndim < 1 or pixels.shape[-1] != 2:
        raise ValueError(f"argument `pixels` must have shape (..., 2), got {tuple(pixels.shape)}.")
    obs = tuple(jnp.asarray(a, dtype) for a in calibration.observations[:3])
    sigma = jnp.asarray(calibration.rms_px / np.sqrt(2.0) if pixel_sigma is None else pixel_sigma, dtype)
    parts = _rig_parts(params, obs, models=models)
    flat = pixels.reshape(-1, 2)
    n = flat.shape[0]
    cam = calibration.cameras[calibration.observations.order[k]]
    pad = jnp.broadcast_to(jnp.asarray(cam.K[:2, 2], dtype), (-n % CHUNK, 2))
    chunks = jnp.concatenate([flat, pad]).reshape(-1, CHUNK, 2)
    dist = jnp.asarray(0.0 if distance is None else distance, dtype)
    cov = jnp.concatenate([_rig_chunk_covariance(params, obs[2], parts, c, sigma, dist, camera=k, models=models,
                                                 finite=distance is not None) for c in chunks])
    cov = cov[:n].reshape(pixels.shape[:-1] + (2, 2))
    return cov if covariance else worst_direction_stddev(cov)


def worst_direction_stddev(cov: Float[Array, "*P 2 2"]) -> Float[Array, "*P"]:
    """√λmax of 2 × 2 covariances (mrcal's ``worst_direction_stdev``): √((a + c)/2 + √((a − c)²/4 + b²)),
    NaN-free with its gradient where the two eigenvalues meet (double-where guard)."""
    a, b, c = cov[..., 0, 0], 0.5 * (cov[..., 0, 1] + cov[..., 1, 0]), cov[..., 1, 1]
    d2 = 0.25 * (a - c) ** 2 + b * b
    tiny = jnp.finfo(cov.dtype).tiny
    root = jnp.where(d2 > tiny, jnp.sqrt(jnp.where(d2 > tiny, d2, 1.0)), 0.0)
    lam = 0.5 * (a + c) + root
    return jnp.where(lam > tiny, jnp.sqrt(jnp.where(lam > tiny, lam, 1.0)), 0.0)


class UncertaintyMap(NamedTuple):
    """One camera's projection uncertainty (1σ worst direction [px], a point at infinity) over its image:
    ``grid`` (9, 2) pixels of the 3 × 3 grid (``GRID_FRACTIONS``, rows from the top) and ``grid_stddev`` (9,);
    the dense map ``stddev`` (ny, nx) at ``u`` (nx,) × ``v`` (ny,); ``hull`` (k, 2) the convex hull of the
    board's corners as the fit predicts them in this camera (the region the data cover); ``inside`` (ny, nx)
    the map's pixels within it."""

    grid: np.ndarray
    grid_stddev: np.ndarray
    u: np.ndarray
    v: np.ndarray
    stddev: np.ndarray
    hull: np.ndarray
    inside: np.ndarray


def camera_names(calibration) -> tuple:
    """The cameras' names in a calibration's records and figures: ("left", "right"), or ("camera",) alone."""
    return ("camera",) if isinstance(calibration, CameraCalibration) else CAMERAS


def grid_pixels(image_size) -> np.ndarray:
    """(9, 2) the 3 × 3 grid at 10/50/90 % of width W and height H (OpenCV pixels), rows from the top."""
    W, H = image_size
    return np.array([[f * W, g * H] for g in GRID_FRACTIONS for f in GRID_FRACTIONS], np.float64)


def uncertainty_maps(calibration, image_size, *, columns: int = MAP_COLUMNS) -> dict:
    """{camera name: ``UncertaintyMap``} of one joint calibration over its image ``image_size`` (W, H): the grid
    and the dense map in one call per camera (one program for every camera of the rig), on the host."""
    W, H = (int(x) for x in image_size)
    u = np.linspace(0.0, W - 1.0, columns)
    v = np.linspace(0.0, H - 1.0, max(int(round(columns * H / W)), 2))
    uu, vv = np.meshgrid(u, v)
    grid = grid_pixels((W, H))
    pixels = np.concatenate([grid, np.stack([uu.ravel(), vv.ravel()], -1)])
    corners = predicted_corners(calibration)
    out = {}
    for name, corner_px in zip(camera_names(calibration), corners):
        worst = np.asarray(projection_uncertainty(calibration, pixels, camera="left" if name == "camera" else name))
        hull = _convex_hull(corner_px)
        out[name] = UncertaintyMap(grid, worst[:9], u, v, worst[9:].reshape(uu.shape), hull,
                                   _inside_convex(np.stack([uu, vv], -1), hull))
    return out


def predicted_corners(calibration) -> list:
    """Each camera's seen board corners (M, 2) as the fit predicts them (OpenCV pixels), on the host."""
    params = rig_params(calibration)
    intrL, intrR, Rs, Ts, Rv, tv = params
    X, w, _ = (jnp.asarray(a, intrL.dtype) for a in calibration.observations)
    p_left = jnp.einsum("vij,vnj->vni", Rv, X) + tv[:, None, :]
    seen = np.asarray(w) > 0
    cams = [(p_left, intrL)] + ([] if isinstance(calibration, CameraCalibration) else
                                [(jnp.einsum("ij,vnj->vni", Rs, p_left) + Ts, intrR)])
    return [np.asarray(_eye_rows(p, intr, jnp.zeros(p.shape[:-1] + (2,), p.dtype))[0])[seen] for p, intr in cams]


def _convex_hull(points: np.ndarray) -> np.ndarray:
    """The convex hull (k, 2) of 2-D points, counter-clockwise (Andrew's monotone chain)."""
    pts = sorted(map(tuple, np.asarray(points, np.float64).tolist()))

    def chain(seq):
        out = []
        for p in seq:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])) <= 0:
                out.pop()
            out.append(p)
        return out[:-1]

    return np.array(chain(pts) + chain(pts[::-1]))


def _inside_convex(points: np.ndarray, hull: np.ndarray) -> np.ndarray:
    """Whether each of ``points`` (…, 2) lies inside the counter-clockwise convex polygon ``hull`` (k, 2)."""
    edge = np.roll(hull, -1, 0) - hull
    rel = points[..., None, :] - hull
    return np.all(edge[:, 0] * rel[..., 1] - edge[:, 1] * rel[..., 0] >= 0, -1)


def uncertainty_record(calibration, image_size, maps: dict | None = None) -> dict:
    """The calibration files' ``projection_uncertainty``: {camera: {"pixels": (9, 2), "stddev_px": (9,)}} on the
    3 × 3 grid (``grid_pixels``), mrcal's method, a point at infinity."""
    maps = uncertainty_maps(calibration, image_size) if maps is None else maps
    return {name: {"pixels": m.grid, "stddev_px": m.grid_stddev} for name, m in maps.items()}


__all__ = ["UncertaintyMap", "grid_pixels", "projection_uncertainty", "uncertainty_maps", "worst_direction_stddev"]
