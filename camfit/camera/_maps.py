"""Undistortion and rectification maps for every camera model, and a new camera matrix for a wide lens.

Convention: OpenCV's camera frame and pixels, as ``_models.py``. A map sends each pixel (j, i) of the rectified
image to the source pixel that ``cv2.remap`` reads there: the rectified pixel's ray (``rectified_rays``) is
turned into the camera's frame by Rᵀ (R maps the camera's frame to the rectified one, as cv2's R) and projected
with ``project_model``. The rectified projections are cv2.omnidir's, with (a, b) = new_K⁻¹ (j, i, 1) (skew
included) and the ray of a pixel:

- "perspective": (a, b, 1), a pinhole image;
- "cylindrical": (cos a, sin a, b): a is the azimuth about the rectified z axis and b = z/√(x² + y²);
- "longlat": (−cos a, −sin a cos b, sin a sin b): a is the angle from −x (longitude) and b the angle about x
  from −y (latitude); (π/2, π/2) looks down the rectified z axis.

A pixel whose ray lies outside the model's valid region maps to (−1, −1), outside any image, as cv2 maps the
pixels it cannot project. Where cv2 differs on purpose: cv2.fisheye's map ignores the skew alpha and sends a
ray at or behind the camera's plane (z ≤ 0) to ±inf, and cv2's pinhole map ignores the sign of z; here every
ray is projected by the model as it is, so a fisheye lens wider than 180° is mapped over its whole field.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._checks import check_trailing
from .._sharding import to_host
from ._distortion import _remove_K
from ._intrinsics import check_K
from ._models import camera_model, project_model, unproject_model
from ._pixels import check_image_size

RECTIFIED_PROJECTIONS = ("perspective", "cylindrical", "longlat")
"""The rectified images a map can make, as cv2.omnidir's RECTIFY_PERSPECTIVE, RECTIFY_CYLINDRICAL, RECTIFY_LONGLATI."""

_unproject = jax.jit(unproject_model, static_argnums=0)

_UNMAPPED = -1.0
"""The source pixel of a rectified pixel whose ray the model cannot project (outside every image)."""


def _check_projection(projection) -> str:
    if not isinstance(projection, str) or projection not in RECTIFIED_PROJECTIONS:
        raise ValueError(f"argument `projection` must be one of {RECTIFIED_PROJECTIONS}, got {projection!r}.")
    return projection


def _rays_of(ab, projection: str):
    """Rays (…, 3) of the rectified coordinates (a, b) (…, 2) under ``projection`` (see the module's docstring)."""
    a, b = ab[..., 0], ab[..., 1]
    if projection == "perspective":
        return jnp.stack([a, b, jnp.ones_like(a)], -1)
    if projection == "cylindrical":
        return jnp.stack([jnp.cos(a), jnp.sin(a), b], -1)
    return jnp.stack([-jnp.cos(a), -jnp.sin(a) * jnp.cos(b), jnp.sin(a) * jnp.sin(b)], -1)


def _coords_of(rays: np.ndarray, projection: str) -> np.ndarray:
    """The inverse of ``_rays_of`` on numpy rays (…, 3) (any length; a perspective ray needs z > 0)."""
    x, y, z = rays[..., 0], rays[..., 1], rays[..., 2]
    if projection == "perspective":
        return np.stack([x / z, y / z], -1)
    if projection == "cylindrical":
        return np.stack([np.arctan2(y, x), z / np.hypot(x, y)], -1)
    norm = np.linalg.norm(rays, axis=-1)
    return np.stack([np.arccos(np.clip(-x / norm, -1, 1)), np.arctan2(z, -y)], -1)


def _grid_rays(K, W: int, H: int, projection: str):
    """(H, W, 3) rays of the OpenCV pixel centres (j, i) of a W × H rectified image with camera matrix K."""
    jj, ii = jnp.meshgrid(jnp.arange(W, dtype=K.dtype), jnp.arange(H, dtype=K.dtype))
    return _rays_of(_remove_K(jnp.stack([jj, ii], -1), K), projection)


def rectified_rays(new_K: Float[Array, "3 3"], size, projection: str = "perspective") -> Float[Array, "H W 3"]:
    """The rays (H, W, 3), in the rectified frame, of the pixels of a W × H rectified image with ``new_K``.

    ``projection`` is one of ``RECTIFIED_PROJECTIONS``; the rays are those of the module's docstring (unit
    rays for "longlat", not normalised otherwise).
    """
    K = jnp.asarray(check_K(new_K, "new_K", allow_skew=True, batch=False))
    W, H = check_image_size(size)
    return _grid_rays(K, W, H, _check_projection(projection))


@partial(jax.jit, static_argnames=("model", "projection", "shape"))
def _map_program(params, R, new_K, *, model: str, projection: str, shape: tuple):
    H, W = shape
    pixels, valid = project_model(model, params, _grid_rays(new_K, W, H, projection) @ R)   # rᵀ R = (Rᵀ r)ᵀ: the rays in the camera's frame
    pixels = jnp.where(valid[..., None], pixels, _UNMAPPED).astype(jnp.float32)
    return pixels[..., 0], pixels[..., 1]


def _check_R(R, dtype):
    if R is None:
        return jnp.eye(3, dtype=dtype)
    R = check_trailing("R", R, (3, 3), finite=True)
    if R.ndim != 2:
        raise ValueError(f"argument `R` must be one 3×3 rotation, got shape {tuple(R.shape)}.")
    return R.astype(dtype)


def _check_params(model: str, params):
    p = check_trailing("params", params, (camera_model(model).size,), finite=True)
    if p.ndim != 1:
        raise ValueError(f"argument `params` must be one camera's {camera_model(model).size} parameters, "
                         f"got shape {tuple(p.shape)}.")
    return p


def undistort_rectify_map(model: str, params: Float[Array, " n"], R: Float[Array, "3 3"] | None,
                          new_K: Float[Array, "3 3"], size, *, projection: str = "perspective"
                          ) -> tuple[np.ndarray, np.ndarray]:
    """(map_x, map_y), float32 (H, W) arrays for ``cv2.remap``: the source pixel of each rectified pixel.

    ``model`` names an entry of ``CAMERA_MODELS`` and ``params`` its parameters; ``R`` (None: identity) rotates
    the camera's frame into the rectified one; ``new_K`` is the rectified image's camera matrix and ``size``
    its (W, H). Equal to cv2.fisheye.initUndistortRectifyMap (fisheye, alpha = 0, rays in front of the
    camera), cv2.omnidir.initUndistortRectifyMap with RECTIFY_PERSPECTIVE / RECTIFY_CYLINDRICAL /
    RECTIFY_LONGLATI (``projection``) and cv2.initUndistortRectifyMap (the pinhole models); rays outside the
    model's valid region map to −1.
    """
    p = _check_params(model, params)
    K = jnp.asarray(check_K(new_K, "new_K", allow_skew=True, batch=False))
    dtype = jnp.result_type(p.dtype, K.dtype)
    W, H = check_image_size(size)
    maps = _map_program(p.astype(dtype), _check_R(R, dtype), K.astype(dtype), model=model,
                        projection=_check_projection(projection), shape=(H, W))
    return to_host(maps)


_EDGE_STEPS = 64
"""Points on each segment from the principal point to an edge midpoint, where ``estimate_new_K`` trims it
(then refined by ``_EDGE_BISECTIONS`` halvings)."""

_EDGE_BISECTIONS = 40
"""Halvings of the last scan step, which put a trimmed edge point within 2⁻⁴⁰ of the segment of its limit."""

_MAX_OFF_AXIS_DEG = {"perspective": 80.0, "longlat": 89.0, "cylindrical": 180.0}
"""The widest angle off the rectified z axis that ``estimate_new_K`` lets a view reach: a perspective view's
tangents grow without bound towards 90°, and longlat's latitude is undefined at its poles (±x, 90° off) and
jumps behind the rectified plane."""


def _edge_rays(model: str, params, q: np.ndarray, R: np.ndarray, projection: str):
    """Rotated rays (…, 3) of pixels ``q`` (…, 2) and whether each may frame a rectified view of ``projection``."""
    rays, valid = to_host(_unproject(model, params, jnp.asarray(q, params.dtype)))
    rays = rays @ R.T
    cos_max = np.cos(np.radians(_MAX_OFF_AXIS_DEG[projection]))
    return rays, valid & (rays[..., 2] >= cos_max * np.linalg.norm(rays, axis=-1))


def _edge_coords(model: str, params, image_size, R, projection: str) -> np.ndarray:
    """The rectified coordinates (a, b) (4, 2) of the image's four edge midpoints, as cv2.fisheye takes them,
    each moved in towards the principal point to the last point that may frame the view, where it may not."""
    W, H = image_size
    edges = np.array([[W // 2, 0], [W, H // 2], [W // 2, H], [0, H // 2]], np.float64)
    centre = np.asarray(params[2:4], np.float64)
    R = np.asarray(R, np.float64)
    t = np.linspace(0.0, 1.0, _EDGE_STEPS + 1)
    keep = np.logical_and.accumulate(
        _edge_rays(model, params, centre + t[None, :, None] * (edges - centre)[:, None], R, projection)[1], axis=1)
    if not np.all(keep[:, 0]):
        raise ValueError("argument `params` puts the principal point outside the model's valid region (or, with "
                         f"`R`, more than {_MAX_OFF_AXIS_DEG[projection]}° off the rectified axis).")
    lo = t[keep.sum(1) - 1]
    hi = np.minimum(lo + t[1], 1.0)
    for _ in range(_EDGE_BISECTIONS if not np.all(lo == 1.0) else 0):
        mid = (lo + hi) / 2
        ok = _edge_rays(model, params, centre + mid[:, None] * (edges - centre), R, projection)[1]
        lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
    rays = _edge_rays(model, params, centre + lo[:, None] * (edges - centre), R, projection)[0]
    return _coords_of(rays, projection)


def estimate_new_K(model: str, params: Float[Array, " n"], image_size, R: Float[Array, "3 3"] | None = None, *,
                   balance: float = 0.0, new_size=None, fov_scale: float = 1.0,
                   projection: str = "perspective") -> np.ndarray:
    """A camera matrix (3, 3) for the rectified image of a wide lens, as
    cv2.fisheye.estimateNewCameraMatrixForUndistortRectify chooses it, for any model and ``projection``.

    The four edge midpoints of ``image_size`` are unprojected, rotated by ``R`` and taken to the rectified
    coordinates (a, b); a midpoint outside the model's valid region (a circular fisheye's dark border) or
    further off the rectified axis than the view can reach (80° for "perspective", 89° for "longlat") is moved in towards the principal point
    to the last point that is not (cv2 takes it as it is; the two agree where no midpoint moves). The
    principal point puts their mean at the image's centre, and the focal length is ``balance`` (clipped to
    [0, 1]) of the way from the largest one (0: only valid pixels, the edges cropped) to the smallest (1: all
    four edges in view), divided by ``fov_scale``, with the lens' aspect fx/fy.
    ``new_size`` scales the result to another (W, H).
    """
    p = _check_params(model, params)
    W, H = check_image_size(image_size)
    Rm = np.eye(3) if R is None else np.asarray(_check_R(R, p.dtype), np.float64)
    pts = _edge_coords(model, p, (W, H), Rm, _check_projection(projection))
    aspect = float(p[0] / p[1])
    pts[:, 1] *= aspect
    cn = pts.mean(0)
    lo, hi = pts.min(0), pts.max(0)
    fs = np.array([W * 0.5 / (cn[0] - lo[0]), W * 0.5 / (hi[0] - cn[0]),
                   H * 0.5 * aspect / (cn[1] - lo[1]), H * 0.5 * aspect / (hi[1] - cn[1])])
    b = min(max(float(balance), 0.0), 1.0)
    f = (b * fs.min() + (1 - b) * fs.max()) / (fov_scale if fov_scale > 0 else 1.0)
    new_f = np.array([f, f / aspect])
    new_c = (np.array([W, H * aspect]) * 0.5 - cn * f) / np.array([1.0, aspect])
    if new_size is not None:
        scale = np.array(check_image_size(new_size), np.float64) / np.array([W, H])
        new_f, new_c = new_f * scale, new_c * scale
    return np.array([[new_f[0], 0, new_c[0]], [0, new_f[1], new_c[1]], [0, 0, 1.0]])
