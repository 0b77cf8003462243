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
- Programs: on concrete values two kept programs per structure (``call_traced_once``), the solution's (the
  parameters, (JᵀJ)⁻¹'s blocks, the predicted corners) and the covariances of CHUNK pixels a call (one program
  for both cameras, or every camera of a rig's model, at a range or at infinity), fed arrays prepared on the host
  with numpy: no eager JAX operation runs per call, and a later process traces and compiles nothing. Under a
  caller's trace (jax.grad, jax.jit, jax.vmap) the same functions trace into it.

Convention: OpenCV's camera frame and pixels (origin at the centre of the top-left pixel), rotations updated
as R ← Exp(δ)·R, the fit's tangent steps; the covariance does not depend on that choice.
"""

from __future__ import annotations

import functools
import hashlib
import threading
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._checks import any_traced, is_concrete
from .._compile_cache import call_traced_once, prepare_traced_once, program_key, program_options
from ..camera._distortion import undistort_normalized
from ..camera._models import unproject_model
from ..geometry._rotvec import rotvec_to_matrix
from ..numerics import arrow_covariance, arrow_inverse_blocks
from . import _rig
from ._stereo_fast import (DISTORTION_MODELS, CameraCalibration, StereoCalibration, _d8, _evaluate, _eye_rows, _normal,
                           global_size)

CAMERAS = ("left", "right")
GRID_FRACTIONS = (0.1, 0.5, 0.9)   # the reported 3 × 3 grid: 10/50/90 % of the width and height, rows from the top
MAP_COLUMNS = 48                   # the dense map's columns over the width (rows in proportion)
CHUNK = 256                        # pixels per call of the compiled program (the last chunk padded)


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
    the wide models' ``WideCameraCalibration`` and ``WideStereoCalibration`` (through their ``rig``).

    On concrete values it runs two kept programs of its structure (``_per_pixel``), traced and compiled once;
    under a caller's trace it traces into it."""
    if isinstance(getattr(calibration, "rig", None), _rig.RigCalibration):   # a wide model's calibrate_camera/stereo
        calibration, camera = calibration.rig, (0 if camera == "left" and "cam0" in calibration.rig.cameras
                                                else camera)
    if isinstance(calibration, _rig.RigCalibration):
        return _rig_uncertainty(calibration, pixels, camera, distance, pixel_sigma, covariance)
    right, mono = _which_camera(calibration, camera)
    if calibration.observations is None:
        raise ValueError("argument `calibration` carries no `observations` (the board and the corners' "
                         "weights): give the result of camfit.calib.calibrate_camera/calibrate_stereo as returned.")
    if np.ndim(calibration.rms_px) > 0:   # a batch of rigs: one rig at a time, the pixels shared
        return jax.vmap(lambda c: projection_uncertainty(c, pixels, camera=camera, distance=distance,
                                                         pixel_sigma=pixel_sigma, covariance=covariance))(calibration)
    dtype = _float()
    pixels = _pixel_array(pixels, dtype)
    data = (_fields(calibration, dtype), _host(tuple(calibration.observations), dtype))
    rest = (_sigma(calibration.rms_px, pixel_sigma, dtype), *_range(distance, dtype), np.asarray(float(right), dtype))
    keys = (program_key("camfit.uncertainty.solution", mono), program_key("camfit.projection_uncertainty", mono))
    return _per_pixel(_joint_solution(mono), _joint_covariances(mono), keys, data, rest, pixels, covariance)


def start_uncertainty_programs(mono: bool, n_views: int, n_corners: int, distortion: str):
    """Trace and compile, in a thread of their own, the two programs ``projection_uncertainty`` runs for a joint
    calibration of ``n_views`` views of ``n_corners`` corners (``calibrate_camera`` where ``mono``, else
    ``calibrate_stereo``; float64 or float32 as JAX runs) with ``distortion``: a command starts them before its
    fit, whose compilation they then overlap. Nothing without the persistent cache. Returns the thread."""
    sds = jax.ShapeDtypeStruct
    dtype, V, N, nd = _float(), int(n_views), int(n_corners), DISTORTION_MODELS[distortion]
    cam, poses = (sds((3, 3), dtype), sds((nd,), dtype)), (sds((V, 3), dtype), sds((V, 3), dtype))
    fields = cam + poses if mono else cam + cam + (sds((3, 3), dtype), sds((3,), dtype)) + poses
    ng = global_size(4 + nd)
    obs = (sds((V, N, 3), dtype), sds((V, N), dtype), sds((ng, ng), dtype))
    scalar = sds((), dtype)

    def prepare():
        opts = program_options("once")
        out = prepare_traced_once(_once(_joint_solution(mono)), program_key("camfit.uncertainty.solution", mono),
                                  fields, obs, options=opts)
        if out is not None:
            prepare_traced_once(_once(_joint_covariances(mono)), program_key("camfit.projection_uncertainty", mono),
                                out[0], out[1], obs[2], scalar, scalar, scalar, scalar, sds((CHUNK, 2), dtype),
                                options=opts)

    thread = threading.Thread(target=prepare, name="camfit-uncertainty", daemon=True)
    thread.start()
    return thread


def _range(distance, dtype) -> tuple:
    """(distance, finite) of a query as two arrays (0, 0 at infinity): one program serves both."""
    return _array(0.0 if distance is None else distance, dtype), np.asarray(float(distance is not None), dtype)


@functools.lru_cache(maxsize=None)
def _joint_solution(mono: bool):
    """(fields, observations) → (the fit's parameters ``_params``, (JᵀJ)⁻¹'s blocks, the predicted corners
    (C, V, N, 2) ``_corners``) of a joint fit: the blocks of its whole solution's ``solution_normal`` by
    ``arrow_inverse_blocks``, a plain tuple (``jax.export`` serializes no NamedTuple it was not told of)."""
    def solution(fields, obs):
        params = _params(fields, mono)
        blocks = tuple(arrow_inverse_blocks(solution_normal(params, obs, mono)))
        return params, blocks, _corners(params, obs[0], mono)

    return solution


@functools.lru_cache(maxsize=None)
def _joint_covariances(mono: bool):
    """(parameters, blocks, P, σ, distance, finite, right, pixels (P, 2)) → (Var(q) (P, 2, 2), its √λmax (P,)) of
    a joint fit (``query_jacobian``): one program for both cameras, at a range or at infinity."""
    def covariances(params, blocks, tie, sigma, distance, finite, right, pixels):
        G = query_jacobian(params, tie, pixels, right=right, distance=distance, finite=finite)
        return _covariance(G, blocks, sigma)

    return covariances


def _covariance(G, blocks, sigma) -> tuple:
    """(σ²·G·(JᵀJ)⁻¹·Gᵀ (P, 2, 2), its √λmax (P,)) of G (P, 2, n) and (JᵀJ)⁻¹'s ``blocks``."""
    cov = sigma ** 2 * arrow_covariance(G, blocks)
    return cov, worst_direction_stddev(cov)


def _per_pixel(solution, covariances, keys: tuple, data: tuple, rest: tuple, pixels, covariance: bool):
    """Var(q) (…, 2, 2), or without ``covariance`` its √λmax (…,), at ``pixels`` (…, 2): ``solution(*data)`` the
    parameters and (JᵀJ)⁻¹'s blocks, ``covariances(params, blocks, P, *rest, pixels (P, 2))``
    (``_joint_covariances``' signature), ``keys`` their programs' keys. Traced into the caller where anything is
    traced; else each a kept program (``_kept``), the second on CHUNK pixels a call (the last chunk padded)."""
    lead, flat = pixels.shape[:-1], pixels.reshape(-1, 2)
    pick = 0 if covariance else 1
    if any_traced(data, rest, pixels):
        out = _jitted(_whole(solution, covariances))(data, rest, flat)[pick]
        return out.reshape(lead + out.shape[1:])
    params, blocks = _kept(solution, keys[0], *data)[:2]
    tie = data[1][2]
    out = np.concatenate([np.asarray(_kept(covariances, keys[1], params, blocks, tie, *rest, chunk)[pick])
                          for chunk in _padded(flat).reshape(-1, CHUNK, 2)])
    return jax.device_put(out[:flat.shape[0]].reshape(lead + out.shape[1:]))   # a jax array, as under a trace


@functools.lru_cache(maxsize=None)
def _whole(solution, covariances):
    """``_per_pixel``'s two programs as one function, to trace into a caller's trace: CHUNK pixels at a time
    where there are more (``jax.lax.map``, the last chunk padded with copies of the first pixel)."""
    def run(data, rest, pixels):
        params, blocks = solution(*data)[:2]

        def chunk(q):
            return covariances(params, blocks, data[1][2], *rest, q)

        n = pixels.shape[0]
        if n <= CHUNK:
            return chunk(pixels)
        padded = jnp.concatenate([pixels, jnp.broadcast_to(pixels[:1], (-n % CHUNK, 2))])
        return jax.tree.map(lambda a: a.reshape((-1,) + a.shape[2:])[:n],
                            jax.lax.map(chunk, padded.reshape(-1, CHUNK, 2)))

    return run


_jitted = functools.lru_cache(maxsize=None)(jax.jit)   # under a caller's trace: jitted without options (it nests)


@functools.lru_cache(maxsize=None)
def _once(program):
    return jax.jit(program, compiler_options=program_options("once") or None)


def _kept(program, key: str, *args):
    """``program(*args)`` on concrete values: jitted with the options of a program run once per call, and kept
    with its traced program (``call_traced_once``), so that a later process neither traces nor compiles it."""
    return call_traced_once(_once(program), key, *args, options=program_options("once"))


def _padded(flat: np.ndarray) -> np.ndarray:
    """Pixels (n, 2) padded with copies of the first to a multiple of CHUNK (at least one chunk)."""
    n = flat.shape[0]
    first = flat[:1] if n else np.zeros((1, 2), flat.dtype)
    return np.concatenate([flat, np.broadcast_to(first, (CHUNK * max(1, -(-n // CHUNK)) - n, 2))])


def _float():
    """The dtype of camfit's arrays here: float64 where JAX runs in 64 bits, else float32."""
    return np.dtype(jnp.result_type(float))


def _host(tree, dtype):
    """Each array of ``tree`` in ``dtype`` (``_array``)."""
    return jax.tree.map(lambda a: _array(a, dtype), tree)


def _array(a, dtype):
    """``a`` in ``dtype``: a numpy array on the host, a traced one left to the trace."""
    return np.asarray(a, dtype) if is_concrete(a) else jnp.asarray(a, dtype)


def _pixel_array(pixels, dtype):
    pixels = _array(pixels, dtype)
    if pixels.ndim < 1 or pixels.shape[-1] != 2:
        raise ValueError(f"argument `pixels` must have shape (..., 2), got {tuple(pixels.shape)}.")
    return pixels


def _sigma(rms_px, pixel_sigma, dtype):
    """σ of a corner coordinate: ``pixel_sigma``, else the fit's RMS per corner over √2 (module docstring)."""
    return _array(rms_px, dtype) / np.sqrt(2.0) if pixel_sigma is None else _array(pixel_sigma, dtype)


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
    return _params(_fields(calibration, _float()), isinstance(calibration, CameraCalibration))


_FIELDS = {True: ("K", "dist", "rvecs", "tvecs"),
           False: ("K_left", "dist_left", "K_right", "dist_right", "R", "T", "rvecs", "tvecs")}


def _fields(calibration, dtype) -> tuple:
    """The arrays ``_params`` reads of a calibration (``_FIELDS``), in ``dtype`` (``_host``)."""
    return tuple(_host(getattr(calibration, n), dtype) for n in _FIELDS[isinstance(calibration, CameraCalibration)])


def _params(fields: tuple, mono: bool) -> tuple:
    """``rig_params`` of a calibration's arrays ``fields`` (``_fields``): traceable."""
    if mono:
        K, dist, rvecs, tvecs = fields
        intr = _intrinsics(K, dist)
        other = (jnp.zeros_like(intr), jnp.eye(3, dtype=intr.dtype), jnp.zeros(3, intr.dtype))
    else:
        K, dist, K_right, dist_right, R, T, rvecs, tvecs = fields
        intr = _intrinsics(K, dist)
        other = (_intrinsics(K_right, dist_right), jnp.asarray(R), jnp.asarray(T))
    return (intr,) + other + (rotvec_to_matrix(jnp.asarray(rvecs)), jnp.asarray(tvecs))


def _intrinsics(K, dist):
    """The fit's intrinsics vector [fx, fy, cx, cy, distortion…] of K and the distortion coefficients."""
    return jnp.concatenate([jnp.stack([K[0, 0], K[1, 1], K[0, 2], K[1, 2]]), jnp.asarray(dist)])


def solution_normal(params: tuple, observations, mono: bool):
    """The whole solution's JᵀJ as the engine's block normal equations (``NormalEquations``: the V board poses'
    6 × 6 blocks, their coupling W to the free global parameters θ of g = P·θ, the global block), from the joint
    fit's blocks at ``params`` (``_evaluate``, ``_normal``); ``observations`` the fit's (object points,
    weights, P)."""
    X, w, tie = (jnp.asarray(a, params[0].dtype) for a in observations)
    uv = jnp.zeros(X.shape[:-1] + (2,), X.dtype)          # the residuals are not needed, only JᵀJ
    _, M, g = _evaluate(params, X, uv, uv, True, w, mono)
    return _normal(M, g, tie)


def query_jacobian(params: tuple, tie, pixels, *, right, distance=None, finite=None):
    """G = ∂q/∂[board poses | θ] (…, 2, 6V + G) of the point seen at ``pixels`` (module docstring) by the left
    (``right`` 0) or right (1, a traced number) camera: its intrinsics, its extrinsics (the right camera's R, T;
    the left camera is the reference), and each board pose through the mean of the boards' frames (1/V each).
    ``finite``: whether the point is at ``distance`` or at infinity (a traced 0 or 1 too; None: ``distance``
    given)."""
    intrL, intrR, Rs, Ts, Rv, tv = params
    right = jnp.asarray(right, intrL.dtype)
    intr = jnp.where(right > 0, intrR, intrL)
    R_c = jnp.where(right > 0, Rs, jnp.eye(3, dtype=Rs.dtype))
    xd = jnp.stack([(pixels[..., 0] - intr[2]) / intr[0], (pixels[..., 1] - intr[3]) / intr[1]], -1)
    xn = undistort_normalized(xd, jnp.broadcast_to(_d8(intr), xd.shape[:-1] + (8,))).points
    ray = jnp.concatenate([xn, jnp.ones_like(xn[..., :1])], -1)
    finite, distance = _at_range(finite, distance, ray.dtype)
    p_cam = jnp.where(finite > 0, distance * ray / jnp.linalg.norm(ray, axis=-1, keepdims=True), ray)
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


def frame_columns(p_cam, Jp, R_c, T_c, Rv, tv, finite):
    """(∂q/∂[board poses] (…, 2, 6V), ∂q/∂[R_c 3, T_c 3] (…, 2, 6)) of the point p_cam (…, 3) of a camera at
    p_cam = R_c·p_ref + T_c (tangent updates R ← Exp(δ)R), ``Jp`` (…, 2, 3) = ∂q/∂p_cam: p_ref the mean of the V
    boards' frames carried back (module docstring); at infinity (``finite`` False or 0, a traced number too) the
    translations drop out (their terms times 0, exactly the finite formula's without them)."""
    f = jnp.asarray(finite, p_cam.dtype)
    moved = p_cam - f * T_c                                                    # R_c·p_ref
    ext = jnp.concatenate([jnp.cross(moved[..., None, :], Jp), Jp * f], -1)
    p_ref, J_ref = moved @ R_c, Jp @ R_c                                       # R_cᵀ(p − T_c), ∂q/∂p_ref
    V = Rv.shape[0]
    lever = p_ref[..., None, :] - f * tv                                       # (…, V, 3): R_v·p_v
    rot = jnp.cross(lever[..., None, :, :], J_ref[..., :, None, :])            # (…, 2, V, 3)
    shift = jnp.broadcast_to(J_ref[..., :, None, :], rot.shape) * f
    poses = jnp.concatenate([rot, shift], -1).reshape(p_cam.shape[:-1] + (2, 6 * V)) / V
    return poses, ext


def _at_range(finite, distance, dtype) -> tuple:
    """(``finite`` as a number, 1 or 0, ``distance`` as a number, 0 at infinity) of a query's arguments."""
    finite = distance is not None if finite is None else finite
    return jnp.asarray(finite, dtype), jnp.asarray(0.0 if distance is None else distance, dtype)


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
    arrays, models = _rig_arrays(calibration, _float())
    return _rig_params(arrays), models


def _rig_arrays(calibration, dtype) -> tuple:
    """The arrays ``_rig_params`` reads of a ``RigCalibration`` (numpy: intrinsics stacked per model group, R, T,
    the kept views' rvecs, tvecs), and the static models (tree order)."""
    obs = calibration.observations
    cams = [calibration.cameras[n] for n in obs.order]
    models = tuple(c.model for c in cams)
    intr = [np.concatenate([[c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2]], np.asarray(c.dist)]).astype(dtype)
            for c in cams]
    intrs = tuple(np.stack([intr[k] for k in ks]) for _, ks in _rig._layout(models).groups)
    Rs = np.asarray(np.reshape([c.R for c in cams[1:]], (-1, 3, 3)), dtype)
    Ts = np.asarray(np.reshape([c.T for c in cams[1:]], (-1, 3)), dtype)
    views = np.asarray(obs.views)
    return (intrs, Rs, Ts, np.asarray(np.asarray(calibration.rvecs)[views], dtype),
            np.asarray(np.asarray(calibration.tvecs)[views], dtype)), models


def _rig_params(arrays: tuple) -> tuple:
    """``rig_fit_params``' tuple of ``_rig_arrays``' arrays (the views' rotation matrices of their rvecs):
    traceable."""
    intrs, Rs, Ts, rvecs, tvecs = arrays
    return (tuple(jnp.asarray(i) for i in intrs), jnp.asarray(Rs), jnp.asarray(Ts),
            rotvec_to_matrix(jnp.asarray(rvecs)), jnp.asarray(tvecs))


def rig_solution_normal(params: tuple, observations, models: tuple):
    """The whole rig solution's JᵀJ as block normal equations (``solution_normal`` for ``calibrate_rig``): the
    rig fit's own evaluation and scatter (``_rig._evaluate``, ``_rig._rig_blocks``) through ``_normal``."""
    layout = _rig._layout(models)
    X, w, tie = (jnp.asarray(a, params[3].dtype) for a in observations[:3])
    Xv = jnp.broadcast_to(X, (w.shape[1],) + X.shape)
    uv = jnp.zeros(w.shape + (2,), X.dtype)              # the residuals are not needed, only JᵀJ
    _, (M, g) = _rig._evaluate(params, Xv, uv, w, layout)
    return _normal(M, g, tie, functools.partial(_rig._rig_blocks, layout=layout))


def rig_query_jacobian(params: tuple, tie, pixels, *, camera: int, models: tuple, distance=None, finite=None):
    """``query_jacobian`` for camera ``camera`` (tree order) of a rig: G (…, 2, 6V + G) over [board poses | θ],
    the ray by the model's unprojection (``camera.unproject_model``), ∂q by the fit's rows (``RIG_MODELS``)."""
    return _rig_query(params, tie, pixels, *_group_of(models, camera), models, distance, finite)


def _group_of(models: tuple, camera: int) -> tuple:
    """(g, j): camera ``camera`` (tree order) is the j-th camera of the rig's model group g (``_rig._layout``)."""
    return next((g, list(ks).index(camera)) for g, (_, ks) in enumerate(_rig._layout(models).groups) if camera in ks)


def _rig_query(params: tuple, tie, pixels, group: int, j, models: tuple, distance, finite):
    """``rig_query_jacobian`` of the j-th camera (a traced index too: one program for every camera of a model) of
    the model group ``group``."""
    layout = _rig._layout(models)
    model, cams = layout.groups[group]
    intr = params[0][group][j]
    R, T = _rig._placed(params)
    c = np.asarray(cams)[j] if isinstance(j, (int, np.integer)) else jnp.asarray(cams)[j]
    ray = unproject_model("radtan5" if model == "none" else model, intr, pixels).rays
    finite, distance = _at_range(finite, distance, ray.dtype)
    p_cam = jnp.where(finite > 0, distance * ray, ray)
    Jp, Ji = _point_rows(_rig.RIG_MODELS[model].rows, p_cam, intr)
    poses, ext = frame_columns(p_cam, Jp, R[c], T[c], params[3], params[4], finite)
    at = layout.block_at[group][j] if isinstance(j, (int, np.integer)) else jnp.asarray(layout.block_at[group])[j]
    Gg = jnp.zeros(pixels.shape[:-1] + (2, layout.size + 1), Ji.dtype).at[..., at].set(   # [intrinsics | R, T]
        jnp.concatenate([Ji, ext], -1))[..., :layout.size]                                # (the ref's: dropped)
    return jnp.concatenate([poses, Gg @ jnp.asarray(tie, Gg.dtype)], -1)


@functools.lru_cache(maxsize=None)
def _rig_solution(models: tuple):
    """``_joint_solution`` of a rig: (arrays, observations) → (parameters ``_rig_params``, (JᵀJ)⁻¹'s blocks of
    ``rig_solution_normal``)."""
    def solution(arrays, obs):
        params = _rig_params(arrays)
        return params, tuple(arrow_inverse_blocks(rig_solution_normal(params, obs, models)))

    return solution


@functools.lru_cache(maxsize=None)
def _rig_covariances(models: tuple, group: int):
    """``_joint_covariances`` of the cameras of a rig's model group ``group``: (parameters, blocks, P, σ, distance,
    finite, j, pixels (P, 2)) → (Var(q) (P, 2, 2), its √λmax (P,)) of its j-th camera (``_rig_query``)."""
    def covariances(params, blocks, tie, sigma, distance, finite, j, pixels):
        return _covariance(_rig_query(params, tie, pixels, group, j, models, distance, finite), blocks, sigma)

    return covariances


def _rig_uncertainty(calibration, pixels, camera, distance, pixel_sigma, covariance: bool):
    """``projection_uncertainty`` of a ``RigCalibration``."""
    if calibration.observations is None:
        raise ValueError("argument `calibration` carries no `observations` (the board, the corners' weights, the "
                         "flags): give the result of camfit.calib.calibrate_rig as returned.")
    k = _rig_camera(calibration, camera)
    dtype = _float()
    arrays, models = _rig_arrays(calibration, dtype)
    pixels = _pixel_array(pixels, dtype)
    data = (arrays, _host(tuple(calibration.observations[:3]), dtype))
    group, j = _group_of(models, k)
    rest = (_sigma(calibration.rms_px, pixel_sigma, dtype), *_range(distance, dtype), np.asarray(j, np.int32))
    keys = (program_key("camfit.uncertainty.rig_solution", models),
            program_key("camfit.projection_uncertainty.rig", models, group))
    return _per_pixel(_rig_solution(models), _rig_covariances(models, group), keys, data, rest, pixels, covariance)


def worst_direction_stddev(cov: Float[Array, "*P 2 2"]) -> Float[Array, "*P"]:
    """√λmax of 2 × 2 covariances (mrcal's ``worst_direction_stdev``): √((a + c)/2 + √((a − c)²/4 + b²)),
    NaN-free with its gradient where the two eigenvalues meet (double-where guard); NaN where ``cov`` is (a fit
    whose parameters the data leave undetermined: its (JᵀJ)⁻¹ has no Cholesky factor), never a silent 0."""
    a, b, c = cov[..., 0, 0], 0.5 * (cov[..., 0, 1] + cov[..., 1, 0]), cov[..., 1, 1]
    d2 = 0.25 * (a - c) ** 2 + b * b
    tiny = jnp.finfo(cov.dtype).tiny
    root = jnp.where(d2 > tiny, jnp.sqrt(jnp.where(d2 > tiny, d2, 1.0)), 0.0)
    lam = 0.5 * (a + c) + root
    return jnp.where(lam > tiny, jnp.sqrt(jnp.where(lam > tiny, lam, 1.0)), jnp.where(jnp.isnan(lam), lam, 0.0))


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
    and the dense map in one call per camera (the same kept programs for every camera of the rig), on the host.
    The last answer is kept by a digest of all it was computed from (the command line asks twice: the files'
    record and the printed line)."""
    W, H = (int(x) for x in image_size)
    u = np.linspace(0.0, W - 1.0, columns)
    v = np.linspace(0.0, H - 1.0, max(int(round(columns * H / W)), 2))
    uu, vv = np.meshgrid(u, v)
    grid = grid_pixels((W, H))
    pixels = np.concatenate([grid, np.stack([uu.ravel(), vv.ravel()], -1)])
    names, dtype = camera_names(calibration), _float()
    key = (type(calibration).__name__, _digest((_fields(calibration, dtype), _host(
        tuple(calibration.observations), dtype), _array(calibration.rms_px, dtype), pixels)))
    if _LAST_MAPS.get("key") != key:
        worst = [np.asarray(projection_uncertainty(calibration, pixels, camera="left" if n == "camera" else n))
                 for n in names]
        _LAST_MAPS.update(key=key, value=(worst, predicted_corners(calibration)))
    out = {}
    for name, worst, corner_px in zip(names, *_LAST_MAPS["value"]):
        hull = _convex_hull(corner_px)
        out[name] = UncertaintyMap(grid, worst[:9].copy(), u, v, worst[9:].reshape(uu.shape).copy(), hull,
                                   _inside_convex(np.stack([uu, vv], -1), hull))
    return out


_LAST_MAPS: dict = {}   # uncertainty_maps' last answers ("value") and the digest of its inputs ("key")


def _digest(tree) -> str:
    """A digest of the numpy arrays of ``tree``: their dtypes, shapes and bytes."""
    h = hashlib.sha256()
    for a in jax.tree.leaves(tree):
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def predicted_corners(calibration) -> list:
    """Each camera's seen board corners (M, 2) as the fit predicts them (OpenCV pixels), on the host."""
    mono, dtype = isinstance(calibration, CameraCalibration), _float()
    obs = _host(tuple(calibration.observations), dtype)
    uv = _kept(_joint_solution(mono), program_key("camfit.uncertainty.solution", mono), _fields(calibration, dtype),
               obs)[2]
    seen = np.asarray(obs[1]) > 0
    return [c[seen] for c in np.asarray(uv)]


def _corners(params: tuple, X, mono: bool):
    """The board corners X (V, N, 3) as the fit at ``params`` projects them in each camera (C, V, N, 2)."""
    intrL, intrR, Rs, Ts, Rv, tv = params
    p_left = jnp.einsum("vij,vnj->vni", Rv, X) + tv[:, None, :]
    cams = [(p_left, intrL)] + ([] if mono else [(jnp.einsum("ij,vnj->vni", Rs, p_left) + Ts, intrR)])
    return jnp.stack([_eye_rows(p, intr, jnp.zeros(p.shape[:-1] + (2,), p.dtype))[0] for p, intr in cams])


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
