"""The next view: which board pose, added to a joint calibration, shrinks its projection uncertainty most.

A hypothetical view adds one block to the whole solution's JᵀJ: the board's corners as the fitted model predicts
them at that pose (no pixels, no re-fit), its 6 pose parameters coupled to the intrinsics (and R, T). So each
candidate is scored by the mean over the image (``MEAN_GRID``, every camera) of mrcal's projection uncertainty
(``_uncertainty``: a point at infinity, 1σ in the worst direction) with JᵀJ grown by that block, the reference
frame the mean over V + 1 boards, and σ of a corner coordinate as the fit's. A board must lie wholly inside
every image and in front of every camera (a chessboard is found whole or not at all); a candidate that does
not counts as no view. Cf. Peng & Sturm, "Calibration Wizard", ICCV 2019 (the same rule on another model).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..camera._pixels import check_image_size
from ..geometry._rotvec import matrix_to_rotvec, rotvec_to_matrix
from ..numerics import arrow_covariance, arrow_inverse_blocks
from ._stereo_fast import CameraCalibration, _evaluate, _eye_rows, _normal
from ._uncertainty import query_jacobian, rig_params, worst_direction_stddev

MEAN_GRID = (12, 9)           # columns, rows: the pixels (cell centres) whose mean uncertainty a view is scored by
CANDIDATE_GRID = (5, 4)       # default candidates: board centres on the rays through these image cells …
CANDIDATE_TILTS_DEG = (-40.0, 0.0, 40.0)   # … tilted about the board's x and y axes by these angles …
CANDIDATE_RANGES = (0.7, 1.0, 1.4)         # … at these multiples of the median distance of the fitted boards
BATCH = 32                                 # candidates scored at once


class NextView(NamedTuple):
    """``next_view``'s answer, best first: ``rvecs``/``tvecs`` (n, 3) board → left camera (as the calibration's
    own), ``mean_stddev_px`` (n,) the mean projection uncertainty [px] with that view added, ``current_px`` the
    mean without it, ``corners`` (n, E, N, 2) the board's predicted corners in each camera (OpenCV pixels)."""

    rvecs: np.ndarray
    tvecs: np.ndarray
    mean_stddev_px: np.ndarray
    current_px: float
    corners: np.ndarray


def next_view(calibration, candidates=None, *, n: int = 1, image_size) -> NextView:
    """The ``n`` board poses among ``candidates`` that most shrink the calibration's mean projection
    uncertainty over the image (module docstring), best first.

    ``calibration``: a ``CameraCalibration`` or ``StereoCalibration`` of the joint fit (one rig); ``image_size``
    (W, H) its images'. ``candidates``: board poses in the left (reference) camera's frame, board → camera as
    the calibration's ``rvecs``/``tvecs``: a pair (rvecs (C, 3), tvecs (C, 3)) or an array (C, 6) [rvec, tvec];
    None samples the field of view (``default_candidates``). The board is the calibration's (its first view's
    corners)."""
    W, H = check_image_size(image_size)
    if calibration.observations is None or np.ndim(calibration.rms_px) != 0:
        raise ValueError("argument `calibration` must be one rig's result of camfit.calib.calibrate_camera/"
                         "calibrate_stereo as returned (with its `observations`).")
    rv, tv = default_candidates(calibration, (W, H)) if candidates is None else _candidate_poses(candidates)
    if int(n) < 1:
        raise ValueError(f"argument `n` must be at least 1, got {n}.")
    params = rig_params(calibration)
    obs = tuple(jnp.asarray(a, params[0].dtype) for a in calibration.observations)
    mono = isinstance(calibration, CameraCalibration)
    sigma = calibration.rms_px / jnp.sqrt(2.0)
    grid = jnp.asarray(mean_grid_pixels((W, H)), params[0].dtype)
    current, scores, corners = _scores(params, obs, sigma, grid, jnp.asarray(rv), jnp.asarray(tv),
                                       jnp.asarray([W, H], params[0].dtype), mono=mono)
    scores = np.asarray(scores)
    best = np.argsort(np.where(np.isfinite(scores), scores, np.inf), kind="stable")[:int(n)]
    return NextView(np.asarray(rv)[best], np.asarray(tv)[best], scores[best], float(current),
                    np.asarray(corners)[best])


def mean_grid_pixels(image_size) -> np.ndarray:
    """(M, 2) the cell centres of a ``MEAN_GRID`` over the image (W, H): where the mean uncertainty is taken."""
    W, H = image_size
    nu, nv = MEAN_GRID
    uu, vv = np.meshgrid((np.arange(nu) + 0.5) * W / nu - 0.5, (np.arange(nv) + 0.5) * H / nv - 0.5)
    return np.stack([uu.ravel(), vv.ravel()], -1)


def mean_uncertainty(calibration, image_size) -> float:
    """The mean over ``mean_grid_pixels`` and the cameras of the projection uncertainty [px] (a point at
    infinity, worst direction, σ from the residuals): what ``next_view`` lowers."""
    return next_view(calibration, _no_candidates(calibration), image_size=image_size).current_px


def _no_candidates(calibration):
    return np.asarray(calibration.rvecs)[:1], np.asarray(calibration.tvecs)[:1]


def _candidate_poses(candidates):
    """(rvecs (C, 3), tvecs (C, 3)) of ``candidates``, checked."""
    if isinstance(candidates, (tuple, list)) and len(candidates) == 2:
        rv, tv = (np.asarray(c, np.float64) for c in candidates)
    else:
        a = np.asarray(candidates, np.float64)
        if a.ndim != 2 or a.shape[-1] != 6:
            raise ValueError(f"argument `candidates` must be (rvecs, tvecs) or an array (C, 6), got shape {a.shape}.")
        rv, tv = a[:, :3], a[:, 3:]
    if rv.ndim != 2 or rv.shape != tv.shape or rv.shape[-1] != 3 or len(rv) == 0:
        raise ValueError(f"argument `candidates` must hold C ≥ 1 rvecs and tvecs of shape (C, 3), got "
                         f"{rv.shape} and {tv.shape}.")
    if not (np.all(np.isfinite(rv)) and np.all(np.isfinite(tv))):
        raise ValueError("argument `candidates` must be finite.")
    return rv, tv


def default_candidates(calibration, image_size) -> tuple[np.ndarray, np.ndarray]:
    """Board poses over the left camera's field of view: the board's centre on the ray through each cell of a
    ``CANDIDATE_GRID`` over the image, at ``CANDIDATE_RANGES`` × the fitted boards' median distance, facing
    the camera and tilted by ``CANDIDATE_TILTS_DEG`` about its x and y axes. (rvecs (C, 3), tvecs (C, 3))."""
    W, H = image_size
    X = np.asarray(calibration.observations.object_points, np.float64)[0]
    centre = X.mean(0)
    K = np.asarray(calibration.K if isinstance(calibration, CameraCalibration) else calibration.K_left)
    rv_fit, tv_fit = np.asarray(calibration.rvecs), np.asarray(calibration.tvecs)
    R_fit = np.asarray(rotvec_to_matrix(jnp.asarray(rv_fit)))
    depth = float(np.median(np.linalg.norm(np.einsum("vij,j->vi", R_fit, centre) + tv_fit, axis=-1)))
    nu, nv = CANDIDATE_GRID
    uu, vv = np.meshgrid((np.arange(nu) + 0.5) * W / nu, (np.arange(nv) + 0.5) * H / nv)
    rays = np.linalg.solve(K, np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)])).T
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    a = np.deg2rad(np.asarray(CANDIDATE_TILTS_DEG))
    tilts = [np.asarray(rotvec_to_matrix(jnp.array([ax, 0.0, 0.0]))) @ np.asarray(rotvec_to_matrix(
        jnp.array([0.0, ay, 0.0]))) for ax in a for ay in a]
    Rs = np.array([Rt for _ in CANDIDATE_RANGES for _ in rays for Rt in tilts])
    c = np.array([s * depth * ray for s in CANDIDATE_RANGES for ray in rays for _ in tilts])
    return np.asarray(matrix_to_rotvec(jnp.asarray(Rs))), c - np.einsum("cij,j->ci", Rs, centre)


@functools.partial(jax.jit, static_argnames=("mono",))
def _scores(params, obs, sigma, grid, rv, tv, size, *, mono: bool):
    """(the mean uncertainty now, with each candidate added (C,) — inf where the board is not wholly seen —,
    the candidates' predicted corners (C, E, N, 2))."""
    X, w, tie = obs
    uv = jnp.zeros(X.shape[:-1] + (2,), X.dtype)
    _, M, g = _evaluate(params, X, uv, uv, True, w, mono)
    board = X[0]
    cams = (0.0,) if mono else (0.0, 1.0)

    def mean_with(M_all, g_all, Rv, tv_all):
        parts = arrow_inverse_blocks(_normal(M_all, g_all, tie))
        p = params[:4] + (Rv, tv_all)
        worst = [worst_direction_stddev(sigma ** 2 * arrow_covariance(query_jacobian(p, tie, grid, right=r), parts))
                 for r in cams]
        return jnp.mean(jnp.stack(worst))

    def one(r, t):
        R = rotvec_to_matrix(r)
        corners, seen = _predicted(params, R, t, board, size, mono)
        p1 = params[:4] + (R[None], t[None])
        _, Mc, gc = _evaluate(p1, board[None], uv[:1], uv[:1], True, jnp.ones((1, board.shape[0]), X.dtype), mono)
        cat = lambda a, b: jnp.concatenate([a, b])                                         # noqa: E731
        score = mean_with(jax.tree.map(cat, M, Mc), jax.tree.map(cat, g, gc), cat(params[4], R[None]),
                          cat(params[5], t[None]))
        return jnp.where(seen, score, jnp.inf), corners

    # In batches of BATCH candidates (the last padded with copies of the first): the memory stays bounded.
    C = rv.shape[0]
    pad = lambda a: jnp.concatenate([a, jnp.broadcast_to(a[:1], (-C % BATCH,) + a.shape[1:])])    # noqa: E731
    scores, corners = jax.lax.map(lambda rt: jax.vmap(one)(*rt),
                                  (pad(rv).reshape(-1, BATCH, 3), pad(tv).reshape(-1, BATCH, 3)))
    return (mean_with(M, g, params[4], params[5]), scores.reshape(-1)[:C],
            corners.reshape((-1,) + corners.shape[2:])[:C])


def _predicted(params, R, t, board, size, mono: bool):
    """(the board's corners at pose (R, t) in each camera (E, N, 2), whether all of them lie in front of
    every camera and inside its image (W, H) = ``size``)."""
    intrL, intrR, Rs, Ts = params[:4]
    p = board @ R.T + t
    cams = [(p, intrL)] + ([] if mono else [(p @ Rs.T + Ts, intrR)])
    uv = jnp.stack([_eye_rows(q, intr, jnp.zeros(q.shape[:-1] + (2,), q.dtype))[0] for q, intr in cams])
    front = jnp.all(jnp.stack([q[..., 2] > 0 for q, _ in cams]))
    inside = jnp.all((uv >= -0.5) & (uv <= size - 0.5))
    return uv, front & inside


__all__ = ["NextView", "default_candidates", "mean_uncertainty", "next_view"]
