"""The wide-angle camera models on the rig's engine: residual rows of ``_stereo_fast._eye_rows``'s signature for
"fisheye", "omnidir", "eucm" and "double_sphere", and a start for them that needs no initial guess.

- Rows: the model's pixels from ``camera.project_model`` (the one home of each projection), their derivatives
  with respect to the camera-frame point and the intrinsics by forward-mode differentiation per corner
  (``jax.jacfwd``). A corner where the model is not valid gets zero residual and zero rows (weight 0).
- Start (``wide_start``): the equidistant lens r = f·θ about the image centre, f chosen on a grid of fields of
  view by how well each view's rays fit a plane's homography (a DLT on the unit sphere, valid past 90° off the
  axis), then each model's terms fitted to that lens' radius curve in closed form (``_lens_terms``).
  cv2.fisheye.calibrate's own start (a pinhole homography of undistorted points) fails on such views ("Too few
  image points can be undistorted").
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..camera._models import OPENCV_D, SKEW, camera_model, project_model, unproject_model
from ..fit._closed_form import _hom, _normaliser, _null_vector, _polar

WIDE_MODELS = ("fisheye", "omnidir", "eucm", "double_sphere")
"""The wide-angle models the rig's registry takes from this module (``camera.CAMERA_MODELS``' names)."""


def _pixels_of(name: str):
    """The pixels (2,) of one camera-frame point (3,) under ``name`` with intrinsics (n,)."""
    return lambda p, intr: project_model(name, intr, p).pixels


def model_rows(name: str):
    """The rows function of model ``name`` (``_eye_rows``' signature): (p (V, N, 3), intr (n,), uv (V, N, 2)) →
    residuals (V, N, 2), (∂u/∂p, ∂v/∂p) as lists of 3 (V, N) arrays, (∂u/∂intr, ∂v/∂intr) as lists of n."""
    camera_model(name)
    jac = jax.vmap(jax.vmap(jax.jacfwd(_pixels_of(name), argnums=(0, 1)), (0, None)), (0, None))

    def rows(p, intr, uv):
        px, valid = project_model(name, intr, p)
        Jp, Ji = jac(p, intr)                                  # (V, N, 2, 3), (V, N, 2, n)
        m = valid.astype(p.dtype)
        res = (px - uv) * m[..., None]
        Jp, Ji = Jp * m[..., None, None], Ji * m[..., None, None]
        return (res, ([Jp[..., 0, i] for i in range(3)], [Jp[..., 1, i] for i in range(3)]),
                ([Ji[..., 0, i] for i in range(Ji.shape[-1])], [Ji[..., 1, i] for i in range(Ji.shape[-1])]))

    return rows


START_HALF_FOV = (0.35, 2.4)
"""The half fields of view [rad] (20°–137°) the start's grid of equidistant lenses spans, the image circle's
radius being half the image's shorter side."""
START_GRID = 64
"""Lenses on that grid (log-spaced focal lengths): neighbours differ by 3 %, well inside LM's reach."""
START_SHAPE = {"fisheye": (0.0,) * 5, "omnidir": (0.0, 1.0, 0.0, 0.0, 0.0, 0.0), "eucm": (0.5, 1.0),
               "double_sphere": (0.0, 0.5)}
"""Each model's terms at the start: the equidistant lens (fisheye), the unified model with ξ = 1 (omnidir; the
same lens is EUCM's α = 1/2, β = 1 and the double sphere's ξ = 0, α = 1/2), valid out to 180° off the axis."""


def _sphere_homography(x2, rays, w):
    """H (3, 3), sign fixed, with rays ∝ H·[x; 1] for plane coordinates x2 (N, 2) and unit rays (N, 3): the
    DLT of the three rows of ray × H·[x; 1] = 0 (valid for rays at and past 90° off the axis)."""
    T = _normaliser(x2, w)
    xn = _hom(x2) @ T.T
    z = jnp.zeros_like(xn)
    q1, q2, q3 = (rays[:, i:i + 1] for i in range(3))
    ra = jnp.concatenate([z, -q3 * xn, q2 * xn], -1)
    rb = jnp.concatenate([q3 * xn, z, -q1 * xn], -1)
    rc = jnp.concatenate([-q2 * xn, q1 * xn, z], -1)
    H = _null_vector(jnp.concatenate([ra, rb]), jnp.concatenate([rc, jnp.zeros_like(rc)]),
                     jnp.concatenate([w, w])).reshape(3, 3) @ T
    return H * jnp.where(jnp.sum(w * jnp.sum(rays * (_hom(x2) @ H.T), -1)) < 0, -1.0, 1.0)


def _plane_pose(H):
    """The pose (R, t) of the plane z = 0 whose rays are H·[x; 1] (sign fixed: the plane may lie behind z = 0)."""
    lam = 2.0 / (jnp.linalg.norm(H[:, 0]) + jnp.linalg.norm(H[:, 1]))
    r1, r2 = lam * H[:, 0], lam * H[:, 1]
    return _polar(jnp.stack([r1, r2, jnp.cross(r1, r2)], -1)), lam * H[:, 2]


def _equidistant(f, W, H, dtype):
    """fisheye's parameters of the equidistant lens r = f·θ about the image centre."""
    return jnp.asarray([f, f, (W - 1) / 2.0, (H - 1) / 2.0, 0.0, 0.0, 0.0, 0.0, 0.0], dtype)


def _view_fit(name: str, intr, x2, uv, w):
    """Each view's plane homography of the rays of ``uv`` under ``intr`` and its reprojection error Σw·|Δuv|²."""
    rays, valid = unproject_model(name, intr, uv)
    wv = w * valid

    def one(x, r, u, ww):
        Hv = _sphere_homography(x, r, ww)
        px, ok = project_model(name, intr, _hom(x) @ Hv.T)
        return Hv, jnp.sum(ww * ok * jnp.sum((px - u) ** 2, -1)) + jnp.sum(ww * ~ok) * 1e12
    return jax.vmap(one)(x2, rays, uv, wv)


def _best_focal(x2, uv, w, W, H):
    """The equidistant lens' f on ``START_GRID`` whose rays fit the views' planes best (``_view_fit``)."""
    R0 = 0.5 * min(W, H)
    fs = R0 / jnp.exp(jnp.linspace(np.log(START_HALF_FOV[0]), np.log(START_HALF_FOV[1]), START_GRID, dtype=uv.dtype))
    cost = jax.lax.map(lambda f: jnp.sum(_view_fit("fisheye", _equidistant(f, W, H, uv.dtype), x2, uv, w)[1]), fs)
    return fs[jnp.argmin(cost)]


def _shape_focal(name: str, f, theta_max, dtype):
    """The focal length of ``name`` at ``START_SHAPE``'s terms whose radius curve best fits r = f·θ (least
    squares over 0…θ_max)."""
    theta = jnp.linspace(0.0, 1.0, 33, dtype=dtype)[1:] * theta_max
    rays = jnp.stack([jnp.sin(theta), jnp.zeros_like(theta), jnp.cos(theta)], -1)
    unit = jnp.asarray((1.0, 1.0, 0.0, 0.0) + START_SHAPE[name], dtype)
    g = project_model(name, unit, rays).pixels[:, 0]
    return f * jnp.sum(theta * g) / jnp.sum(g * g)


def wide_start(name: str):
    """The rig's start for model ``name`` (``_stereo_fast._start_eye``'s signature): the intrinsics and each
    view's board pose from the views alone (module docstring); entries of ``start_from`` taken from ``intr0``."""
    def start(x2, c, B, uv, intr0, have_intrinsics, W, H, w=None, start_from=None, view_w=None):
        w = jnp.ones(uv.shape[:2], uv.dtype) if w is None else w
        w = w * (1.0 if view_w is None else view_w[:, None])
        f = _best_focal(x2, uv, w, W, H)
        cx, cy = (W - 1) / 2.0, (H - 1) / 2.0
        r = jnp.sqrt((uv[..., 0] - cx) ** 2 + (uv[..., 1] - cy) ** 2)
        theta_max = jnp.clip(jnp.max(jnp.where(w > 0, r, 0.0)) / f, 0.2, 3.0)
        fm = _shape_focal(name, f, theta_max, uv.dtype)
        intr = jnp.asarray([0.0, 0.0, cx, cy] + list(START_SHAPE[name]), uv.dtype).at[:2].set(fm)
        if have_intrinsics:
            intr = intr0
        elif start_from is not None:
            intr = jnp.where(start_from, intr0, intr)
        Hs, _ = _view_fit(name, intr, x2, uv, w)
        Rp, tp = jax.vmap(_plane_pose)(Hs)
        R = Rp @ jnp.swapaxes(B, -1, -2)
        return intr, R, tp - jnp.einsum("vij,vj->vi", R, c)
    return start


def wide_model(name: str) -> tuple:
    """(the intrinsics' names, the rows function, the coefficients held at 0, the start) of model ``name``: the
    rig registry's entry for it."""
    return camera_model(name).fields, model_rows(name), (), wide_start(name)


# ---------------------------------------------------------------------------------------------
# What a user reads: OpenCV's K, D and xi of each model


RIG_PATH_MODELS = WIDE_MODELS + ("thin_prism", "tilted")
"""The models ``calibrate_camera``/``calibrate_stereo`` fit as cameras of ``calibrate_rig`` (its rows by
``model_rows``): the wide-angle ones and OpenCV's 12- and 14-coefficient pinhole models."""


class WideCamera(NamedTuple):
    """One calibrated wide-angle camera: ``K`` (3, 3) with the skew, ``D`` (``OPENCV_D[model]``), ``xi`` (omnidir;
    None otherwise), ``coefficients`` {name: value} of every intrinsic (``CAMERA_MODELS[model].fields``), their
    ``stddev`` {name: σ} (0 where held), ``rms_px`` over its corners and ``per_view_rms_px`` (V,)."""

    model: str
    K: np.ndarray
    D: np.ndarray
    xi: float | None
    coefficients: dict
    stddev: dict
    rms_px: float
    per_view_rms_px: np.ndarray


WideCameraCalibration = NamedTuple("WideCameraCalibration", [
    *WideCamera.__annotations__.items(), ("rvecs", np.ndarray), ("tvecs", np.ndarray), ("iterations", int),
    ("converged", bool), ("rig", object)])
WideCameraCalibration.__new__.__defaults__ = (None,)
WideCameraCalibration.__doc__ = """``calibrate_camera``'s answer for a wide model: ``WideCamera``'s fields, then
``rvecs``/``tvecs`` (V, 3) board → camera (NaN for a view left out), ``iterations``, ``converged``, and ``rig``,
the ``RigCalibration`` it was read from (``projection_uncertainty`` takes it)."""


class WideStereoCalibration(NamedTuple):
    """``calibrate_stereo``'s answer for a wide model: the two ``WideCamera``s, ``R``, ``T`` (p_right = R·p_left + T,
    cv2.fisheye.stereoCalibrate's) and their σ (``stddev_R`` of R's rotation vector, ``stddev_T``), the board's
    pose per view in the left camera, ``rms_px`` over every corner of both, ``iterations``, ``converged``, and
    ``rig``, the ``RigCalibration`` it was read from (``projection_uncertainty`` takes it)."""

    left: WideCamera
    right: WideCamera
    R: np.ndarray
    T: np.ndarray
    stddev_R: np.ndarray
    stddev_T: np.ndarray
    rvecs: np.ndarray
    tvecs: np.ndarray
    rms_px: float
    iterations: int
    converged: bool
    rig: object = None


def wide_camera(model: str, intrinsics, stddev, rms_px: float, per_view_rms_px) -> WideCamera:
    """A ``WideCamera`` of a camera's fitted intrinsics (``CAMERA_MODELS[model].fields`` order) and their σ."""
    fields = camera_model(model).fields
    c = dict(zip(fields, (float(v) for v in intrinsics)))
    skew = c["alpha"] * c["fx"] if model == "fisheye" else c.get("s", 0.0)
    K = np.array([[c["fx"], skew, c["cx"]], [0.0, c["fy"], c["cy"]], [0.0, 0.0, 1.0]])
    return WideCamera(model, K, np.array([c[n] for n in OPENCV_D[model]]), c.get("xi") if model == "omnidir" else None,
                      c, dict(zip(fields, (float(v) for v in stddev))), float(rms_px), np.asarray(per_view_rms_px))


def rig_start(model: str, K, D, xi, name: str) -> tuple:
    """(K without skew, the rig's coefficients after fx fy cx cy) of a start given as OpenCV's K, D (and xi):
    the rig's ``K``/``dist`` for one camera, or (None, None)."""
    if K is None:
        if D is not None or xi is not None:
            raise ValueError(f"argument `D{name}`/`xi{name}` needs `K{name}`: give the camera matrix too.")
        return None, None
    K = np.array(K, np.float64)
    if K.shape != (3, 3) or K[0, 0] <= 0:
        raise ValueError(f"argument `K{name}` must be a 3 × 3 camera matrix with fx > 0, got {K.tolist()}.")
    fields = camera_model(model).fields
    c = dict(zip(fields, camera_model(model).defaults))
    c.update(zip(OPENCV_D[model], np.zeros(len(OPENCV_D[model])) if D is None else np.ravel(D).astype(float)))
    if D is not None and np.size(D) != len(OPENCV_D[model]):
        raise ValueError(f"argument `D{name}` must hold {len(OPENCV_D[model])} coefficients "
                         f"({', '.join(OPENCV_D[model])}) for {model}, got {np.size(D)}.")
    if model == "omnidir":
        c.update(s=K[0, 1], xi=1.0 if xi is None else float(xi))
    elif model == "fisheye":
        c.update(alpha=K[0, 1] / K[0, 0])
    K[0, 1] = 0.0
    return K, np.array([c[f] for f in fields[4:]])


def wide_fix(model: str, fix, fix_skew: bool):
    """The rig's ``fix`` for a wide model: ``fix`` (names or name → value) and the skew where ``fix_skew``."""
    skew = SKEW.get(model)
    if isinstance(fix, dict):
        return {**({skew: None} if fix_skew and skew else {}), **fix}
    return tuple(fix or ()) + ((skew,) if fix_skew and skew and skew not in (fix or ()) else ())


__all__ = ["OPENCV_D", "RIG_PATH_MODELS", "SKEW", "WIDE_MODELS", "WideCamera", "WideCameraCalibration", "WideStereoCalibration",
           "model_rows", "rig_start", "wide_camera", "wide_fix", "wide_model", "wide_start"]
