"""Seeded wide-lens rigs: fisheye, omnidir, EUCM and double-sphere cameras of 120–220° seeing chessboards near
the image border and at grazing angles, mono or stereo, with the truth.

Convention: OpenCV's. Object points are a board's corners in its own frame (z = 0, origin at a corner, x
along a row); a view's pose (``board_rvecs``, ``board_tvecs``) maps them into camera 0, X₀ = R X + t; camera c
sees X_c = R_c X₀ + T_c (``R[0]`` = I, ``T[0]`` = 0; for a stereo rig ``R[1]``, ``T[1]`` are cv2.stereoCalibrate's
R, T). Pixels are OpenCV's, projected by ``camfit.camera.project_model`` (equal to cv2.fisheye.projectPoints
and cv2.omnidir.projectPoints for those models) in float64.

A lens is drawn for its field of view: ``fov_deg`` is the full angle of its image circle, a circle of
``circle_radius`` px about the principal point that fills 90–115 % of the image's half-height (so a wide image
crops it at the top and bottom). A corner is masked out where the model is not valid, where it falls outside
the image, or outside the image circle (a real circular fisheye is black there). Boards are placed by area over
the image circle, so most lie near its rim, each tilted up to ``grazing_deg`` from facing the camera.

    rig = wide_rig("fisheye", seed=3, fov_bucket=(180, 200), stereo=True)
    K, D, xi = rig.opencv(0)            # as cv2.fisheye takes them (xi is None but for omnidir)
"""

from __future__ import annotations

import dataclasses

import cv2
import jax
import numpy as np

from camfit.camera import project_model
from camfit.camera._pixels import outside_image

WIDE_MODELS = ("fisheye", "omnidir", "eucm", "double_sphere")
"""The wide-angle models a rig's lens can have (``camfit.camera.CAMERA_MODELS``' names)."""

FOV_BUCKETS = ((120.0, 150.0), (150.0, 180.0), (180.0, 200.0), (200.0, 220.0))
"""Fields of view [deg] that exp10 reports by: a rig's ``fov_deg`` is drawn uniformly inside one."""

_LENS_TRIES = 200
"""Draws of a lens' terms (or of a board's pose, per view) before a rig gives up with a ``ValueError``."""

_project = jax.jit(project_model, static_argnums=0)


@dataclasses.dataclass(frozen=True)
class WideRig:
    """One seeded wide-lens rig and its views (C cameras, V views, N corners a board).

    ``params`` (C, n) are each camera's ``CAMERA_MODELS[model].fields``; ``pixels`` (C, V, N, 2) are
    ``pixels_true`` plus ``pixel_sigma`` px of noise, NaN where ``mask`` (C, V, N) is false.
    """

    model: str
    seed: int
    fov_deg: float
    image_size: tuple
    params: np.ndarray
    circle_radius: np.ndarray
    object_points: np.ndarray
    board_rvecs: np.ndarray
    board_tvecs: np.ndarray
    R: np.ndarray
    T: np.ndarray
    pixels_true: np.ndarray
    pixels: np.ndarray
    mask: np.ndarray

    @property
    def stereo(self) -> bool:
        return self.params.shape[0] == 2

    def opencv(self, camera: int = 0):
        """(K, D, xi) of a camera as cv2.fisheye (D = k1…k4, xi None) or cv2.omnidir (D = k1, k2, p1, p2) take them."""
        p = self.params[camera]
        if self.model == "fisheye":
            return np.array([[p[0], p[8] * p[0], p[2]], [0, p[1], p[3]], [0, 0, 1]]), p[4:8].copy(), None
        if self.model == "omnidir":
            return np.array([[p[0], p[4], p[2]], [0, p[1], p[3]], [0, 0, 1]]), p[6:10].copy(), float(p[5])
        raise ValueError(f"a {self.model!r} rig has no OpenCV form (only fisheye and omnidir have one).")


def _off_axis_rays(theta, phi=0.0):
    """Unit rays (…, 3) at angle ``theta`` from the optical axis and azimuth ``phi``."""
    theta, phi = np.broadcast_arrays(np.asarray(theta, float), np.asarray(phi, float))
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)


def _lens_terms(model: str, rng) -> list:
    """The terms after fx, fy, cx, cy of a plausible lens of ``model``, drawn from ``rng``."""
    u = rng.uniform
    if model == "fisheye":
        return [u(-0.05, 0.05), u(-0.01, 0.01), u(-0.003, 0.003), u(-0.001, 0.001), 0.0]
    if model == "omnidir":
        return [0.0, u(0.8, 1.6), u(-0.05, 0.05), u(-0.01, 0.01), u(-1e-3, 1e-3), u(-1e-3, 1e-3)]
    if model == "eucm":
        return [u(0.5, 0.7), u(0.8, 1.2)]
    return [u(-0.2, 0.3), u(0.5, 0.7)]


def _radius_curve(model: str, unit_params, theta_max: float):
    """Radii (and validity) of rays at 0…θ_max off the axis, in 4 azimuths, under a lens with f = 1, c = 0."""
    theta = np.linspace(0, theta_max, 129)
    rays = _off_axis_rays(theta[:, None], np.array([0, 0.5, 1.0, 1.5]) * np.pi)
    px, valid = _project(model, unit_params, rays)
    return np.linalg.norm(np.asarray(px), axis=-1), np.asarray(valid)


def draw_lens(model: str, rng, fov_deg: float, image_size) -> tuple[np.ndarray, float]:
    """The parameters (n,) of a lens of ``model`` whose image circle is ``fov_deg`` wide, and that circle's
    radius [px]: valid, with the radius increasing in the angle off the axis, out to the circle."""
    W, H = image_size
    theta_max = np.radians(fov_deg) / 2
    for _ in range(_LENS_TRIES):
        terms = _lens_terms(model, rng)
        unit = np.array([1.0, 1.0, 0.0, 0.0] + terms)
        r, valid = _radius_curve(model, unit, theta_max)
        if valid.all() and np.all(np.diff(r, axis=0) > 0):
            break
    else:
        raise ValueError(f"argument `fov_deg` {fov_deg} is wider than {_LENS_TRIES} draws of a {model} lens allow.")
    radius = rng.uniform(0.9, 1.15) * min(W, H) / 2
    fx = radius / r[-1, 0]
    fy = fx * (1 + rng.uniform(-0.01, 0.01))
    cx, cy = (W - 1) / 2 + rng.uniform(-0.02, 0.02) * W, (H - 1) / 2 + rng.uniform(-0.02, 0.02) * H
    return np.array([fx, fy, cx, cy] + terms), float(radius)


def _board_points(rows: int, cols: int, square: float) -> np.ndarray:
    jj, ii = np.meshgrid(np.arange(cols), np.arange(rows))
    return np.stack([jj.ravel() * square, ii.ravel() * square, np.zeros(rows * cols)], -1)


def _board_pose(rng, theta_max: float, grazing_deg: float, centre_board, distance):
    """(rvec, tvec) of a board whose centre lies at an area-uniform point of the image circle, its normal
    tilted by up to ``grazing_deg`` from the line of sight (its z axis points away from the camera)."""
    theta = theta_max * np.sqrt(rng.uniform(0, 0.95 ** 2))
    sight = _off_axis_rays(theta, rng.uniform(0, 2 * np.pi))
    axis = np.cross(sight, rng.normal(size=3))
    tilt = cv2.Rodrigues(axis / np.linalg.norm(axis) * np.radians(rng.uniform(0, grazing_deg)))[0]
    normal = tilt @ sight
    ex = np.cross(rng.normal(size=3), normal)
    ex /= np.linalg.norm(ex)
    Rb = np.stack([ex, np.cross(normal, ex), normal], -1)
    t = sight * rng.uniform(*distance) - Rb @ centre_board
    return cv2.Rodrigues(Rb)[0].ravel(), t


def _stereo_pose(rng):
    """(R, T) of a second camera 6–15 cm to the right of the first, turned up to 15° about each axis."""
    R = cv2.Rodrigues(np.radians(rng.uniform(-15, 15, 3)) * np.array([0.3, 1.0, 0.3]))[0]
    centre = np.array([rng.uniform(0.06, 0.15), rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01)])
    return R, -R @ centre


def _observe(model, params, theta_max, X_cam, image_size):
    """Pixels (…, 2) of camera-frame points and the mask: valid, inside the image and within the image circle
    (at most θ_max off the axis)."""
    px, valid = (np.asarray(a) for a in _project(model, params, X_cam))
    theta = np.arctan2(np.linalg.norm(X_cam[..., :2], axis=-1), X_cam[..., 2])
    return px, valid & ~outside_image(px, image_size) & (theta <= theta_max)


def _fov_of(rng, fov_deg, fov_bucket) -> float:
    if fov_deg is not None:
        lo = hi = float(fov_deg)
    else:
        lo, hi = (float(v) for v in (fov_bucket if fov_bucket is not None else (120.0, 220.0)))
    if not 120.0 <= lo <= hi <= 220.0:
        raise ValueError(f"argument `fov_deg` or `fov_bucket` must lie in 120–220°, got {fov_deg or fov_bucket!r}.")
    return float(rng.uniform(lo, hi)) if hi > lo else lo


def _views(rng, model, cameras, theta_max, obj, image_size, n_views, grazing_deg, distance, min_visible):
    """Board poses (V, 3), (V, 3) and every camera's pixels (C, V, N, 2) and mask (C, V, N), ``cameras`` being
    (params, R, T) each; every view shows at least ``min_visible`` of the board to every camera."""
    centre = obj.mean(0)
    rvecs, tvecs, pix, masks = [], [], [], []
    for _ in range(n_views * _LENS_TRIES):
        rv, tv = _board_pose(rng, theta_max, grazing_deg, centre, distance)
        X0 = obj @ cv2.Rodrigues(rv)[0].T + tv
        seen = [_observe(model, p, theta_max, X0 @ R.T + T, image_size) for p, R, T in cameras]
        if min(m.mean() for _, m in seen) >= min_visible:
            rvecs.append(rv), tvecs.append(tv)
            pix.append([px for px, _ in seen]), masks.append([m for _, m in seen])
        if len(rvecs) == n_views:
            return np.array(rvecs), np.array(tvecs), np.array(pix).swapaxes(0, 1), np.array(masks).swapaxes(0, 1)
    raise ValueError(f"argument `min_visible` {min_visible} left fewer than {n_views} views in reach.")


def wide_rig(model: str, seed: int = 0, *, fov_deg: float | None = None, fov_bucket=None, stereo: bool = False,
             n_views: int = 12, board=(6, 8), square: float = 0.04, image_size=(640, 480),
             pixel_sigma: float = 0.0, grazing_deg: float = 75.0, distance=(0.25, 0.8),
             min_visible: float = 0.5) -> WideRig:
    """A seeded rig of one (mono) or two (``stereo``) cameras with a ``model`` lens and ``n_views`` views.

    The field of view is ``fov_deg``, else uniform in ``fov_bucket`` (lo, hi) [deg], else in 120–220°; both
    cameras of a stereo rig have it, with lenses of their own. ``board`` is (rows, cols) of inner corners
    ``square`` m apart, its centre ``distance`` (lo, hi) m from camera 0; every view shows at least
    ``min_visible`` of its corners to every camera. The same arguments always give the same rig.
    """
    if model not in WIDE_MODELS:
        raise ValueError(f"argument `model` must be one of {WIDE_MODELS}, got {model!r}.")
    rng = np.random.default_rng(seed)
    W, H = (int(v) for v in image_size)
    fov = _fov_of(rng, fov_deg, fov_bucket)
    with jax.enable_x64(True):
        lenses = [draw_lens(model, rng, fov, (W, H)) for _ in range(2 if stereo else 1)]
        poses = [(np.eye(3), np.zeros(3))] + ([_stereo_pose(rng)] if stereo else [])
        obj = _board_points(int(board[0]), int(board[1]), float(square))
        cameras = [(p, R, T) for (p, _), (R, T) in zip(lenses, poses)]
        rvecs, tvecs, true, mask = _views(rng, model, cameras, np.radians(fov) / 2, obj, (W, H), int(n_views),
                                          grazing_deg, distance, min_visible)
    noisy = true + rng.normal(scale=pixel_sigma, size=true.shape) if pixel_sigma > 0 else true.copy()
    mask = mask & ~outside_image(noisy, (W, H))     # a detector reports no corner outside the image
    noisy[~mask] = np.nan
    return WideRig(model, int(seed), fov, (W, H), np.array([p for p, _ in lenses]),
                   np.array([radius for _, radius in lenses]), obj, rvecs, tvecs, np.array([R for R, _ in poses]),
                   np.array([T for _, T in poses]), true, noisy, mask)
