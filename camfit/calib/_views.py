"""The views of a calibration: images read and their problems named, corners assembled for the fast fits,
natural ordering of view names, and the bad-view analysis (per-view RMS, worst corner, why flagged).

Library code: nothing printed; the CLI prints the reports (``camfit calibrate``).
"""

from __future__ import annotations

import os
import re
from typing import NamedTuple

import numpy as np

from ..numerics import LOSSES, irls_weights

EYE_LABELS = ("left", "right")
MONO_LABEL = "camera"


def natural_key(name: str):
    """Sort key that orders '2' before '10' (runs of digits compared as numbers): 1, 2, …, 10."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", str(name))]


def natural_sorted(names) -> list:
    """``names`` in natural order (``natural_key``)."""
    return sorted(names, key=natural_key)


class Detection(NamedTuple):
    """What ``detect_views`` found: ``corners`` {path: (N, 2) or None}, ``image_size`` (W, H) of the first
    readable image (None if none), ``problems`` {path: reason} for every path without corners (unreadable
    file, not an image, a folder, another size, board not found), ``sharpness`` {path: variance of the
    Laplacian over the board's bounding box} where the board was found, ``blurred`` {path: reason} for
    boards far less sharp than the median (below ``blur_factor`` × it)."""

    corners: dict
    image_size: tuple | None
    problems: dict
    sharpness: dict
    blurred: dict


def detect_views(paths, board: tuple[int, int], progress=None, image_size=None,
                 blur_factor: float = 0.25) -> Detection:
    """Chessboard corners of each image (OpenCV's detector, then cornerSubPix 11×11), with each failure named.

    A path that is a folder, cannot be opened, is not an image, or has another size than the first image
    (or ``image_size``) is skipped with its reason; the run goes on. ``progress(i, n, path)`` is called per
    image.
    """
    import cv2

    corners, problems, sharp = {}, {}, {}
    size = tuple(image_size) if image_size is not None else None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)
    paths = list(paths)
    for i, p in enumerate(paths):
        p = str(p)
        corners[p] = None
        if os.path.isdir(p):
            problems[p] = "a folder, not an image"
        elif not os.path.isfile(p):
            problems[p] = "no such file"
        elif not os.access(p, os.R_OK):
            problems[p] = "unreadable (no read permission)"
        else:
            img = cv2.imread(p, cv2.IMREAD_GRAYSCALE)
            if img is None:
                problems[p] = "not an image OpenCV can decode"
            elif size is not None and (img.shape[1], img.shape[0]) != size:
                problems[p] = f"{img.shape[1]}×{img.shape[0]} pixels, the others {size[0]}×{size[1]}: skipped"
            else:
                size = size or (img.shape[1], img.shape[0])
                found, c = cv2.findChessboardCorners(img, tuple(board), cv2.CALIB_CB_ADAPTIVE_THRESH |
                                                     cv2.CALIB_CB_NORMALIZE_IMAGE)
                if found:
                    c = cv2.cornerSubPix(img, c, (11, 11), (-1, -1), crit)
                    corners[p] = c.reshape(-1, 2).astype(np.float64)
                    x0, y0 = np.floor(corners[p].min(0)).astype(int)
                    x1, y1 = np.ceil(corners[p].max(0)).astype(int) + 1
                    roi = img[max(y0, 0):y1, max(x0, 0):x1]
                    sharp[p] = float(cv2.Laplacian(roi, cv2.CV_64F).var())
                else:
                    problems[p] = f"board ({board[0]}×{board[1]} inner corners) not found"
        if progress:
            progress(i + 1, len(paths), p)
    blurred = {}
    if len(sharp) >= 3:
        med = float(np.median(list(sharp.values())))
        blurred = {p: f"blurred: sharpness {v:.0f}, {v / med:.2f} × the median {med:.0f}"
                   for p, v in sharp.items() if v < blur_factor * med}
    return Detection(corners, size, problems, sharp, blurred)


def stack_views(object_points, corners: dict, names) -> tuple[np.ndarray, np.ndarray]:
    """(X (V, N, 3), pixels (V, N, 2)) of the views ``names`` for the fast fits. ``object_points``: one board
    (N, 3) for all views, or {view: (N_v, 3)} (per-view layouts, e.g. a view whose board axes are swapped);
    views with fewer corners are padded with NaN pixels (left out by the fits) on copies of their first point."""
    names = list(names)
    if isinstance(object_points, dict):
        missing = [v for v in names if v not in object_points]
        if missing:
            raise ValueError(f"argument `object_points` has no board layout for view {missing[0]!r}.")
        objs = [np.asarray(object_points[v], np.float64) for v in names]
    else:
        objs = [np.asarray(object_points, np.float64)] * len(names)
    pix = [np.asarray(corners[v], np.float64).reshape(-1, 2) for v in names]
    for v, o, c in zip(names, objs, pix):
        if o.ndim != 2 or o.shape[1] != 3 or len(o) != len(c):
            raise ValueError(f"view {v!r}: {len(c)} corners for a board of {o.shape[0] if o.ndim == 2 else '?'} "
                             "points.")
    n = max(len(o) for o in objs)
    X = np.stack([np.concatenate([o, np.repeat(o[:1], n - len(o), 0)]) for o in objs])
    P = np.stack([np.concatenate([c, np.full((n - len(c), 2), np.nan)]) for c in pix])
    return X, P


class ViewReport(NamedTuple):
    """One row of the bad-view table: ``view``, ``eye``, ``rms`` px, ``worst`` corner index and its error px,
    ``flags`` (reasons, empty when the view is fine), ``bad``: its RMS is far above the median (the views
    ``--drop-bad`` drops; outlying corners alone are named, not dropped)."""

    view: str
    eye: str
    rms: float
    worst_corner: int
    worst_error: float
    flags: tuple
    bad: bool


def corner_residuals(K, dist, rvecs, tvecs, X, pixels) -> np.ndarray:
    """(V, N, 2) reprojection residuals, predicted − observed [px], of each corner under OpenCV's projection
    (cv2.projectPoints); NaN where the corner is missing."""
    import cv2

    K = np.asarray(K, np.float64)
    d = np.asarray(dist, np.float64).ravel()
    rvecs, tvecs = np.asarray(rvecs, np.float64), np.asarray(tvecs, np.float64)   # one transfer, not one per view
    out = np.full(np.asarray(pixels).shape[:2] + (2,), np.nan)
    for v in range(len(out)):
        p = cv2.projectPoints(np.asarray(X[v], np.float64), rvecs[v], tvecs[v], K, d)[0].reshape(-1, 2)
        out[v] = p - np.asarray(pixels[v])
    return out


def corner_errors(K, dist, rvecs, tvecs, X, pixels) -> np.ndarray:
    """(V, N) reprojection error norms [px] of each corner (``corner_residuals``); NaN where missing."""
    return np.linalg.norm(corner_residuals(K, dist, rvecs, tvecs, X, pixels), axis=-1)


def right_poses(R, T, rvecs, tvecs) -> tuple[np.ndarray, np.ndarray]:
    """Board → right camera poses (rvecs, tvecs) of a rig p_right = R·p_left + T from the left camera's."""
    import cv2

    R, T = np.asarray(R, np.float64), np.asarray(T, np.float64).ravel()
    rv, tv = [], []
    for r, t in zip(np.asarray(rvecs, np.float64), np.asarray(tvecs, np.float64)):
        rv.append(cv2.Rodrigues(R @ cv2.Rodrigues(r)[0])[0].ravel())
        tv.append(R @ t + T)
    return np.array(rv), np.array(tv)


def flag_views(names, errors: dict, *, view_factor: float = 3.0, corner_sigma: float = 8.0,
               min_rms: float = 0.0, other: dict | None = None) -> list[ViewReport]:
    """The bad-view analysis of per-corner errors ``errors`` {eye: (V, N) px}.

    A view is flagged when its RMS is above ``view_factor`` × the median view RMS (and above ``min_rms``), and
    a corner when its error is above ``corner_sigma`` × the robust per-axis σ of the corners (the median error
    norm over all views / 1.1774, the median of a 2-D Gaussian's norm being 1.1774σ); the reasons name the
    numbers. ``other`` {(eye, view) or view: reason} flags views for reasons found elsewhere (e.g. a blurred
    image, ``Detection.blurred``). Rows come in the order of ``names``, one per view and eye.
    """
    other = other or {}
    rows = []
    all_err = np.concatenate([np.ravel(e) for e in errors.values()])
    all_err = all_err[np.isfinite(all_err)]
    scale = float(np.median(all_err)) / 1.1774 if all_err.size else 0.0
    for eye, e in errors.items():
        e = np.asarray(e, np.float64)
        rms = np.sqrt(np.nanmean(e ** 2, axis=1))
        med = float(np.median(rms))
        for i, v in enumerate(names):
            flags = []
            bad = bool(rms[i] > view_factor * med and rms[i] > min_rms)
            if bad:
                flags.append(f"RMS {rms[i]:.3f} px > {view_factor:g} × median {med:.3f} px")
            why = other.get((eye, v), other.get(v))
            if why:
                flags.append(why)
                bad = True
            ev = np.where(np.isfinite(e[i]), e[i], -1.0)
            j = int(np.argmax(ev))
            n_bad = int(np.sum(ev > corner_sigma * scale)) if scale > 0 else 0
            if n_bad:
                flags.append(f"{n_bad} corner(s) > {corner_sigma:g}σ = {corner_sigma * scale:.3f} px")
            rows.append(ViewReport(str(v), eye, float(rms[i]), j, float(ev[j]), tuple(flags), bad))
    return rows


def format_view_table(rows: list[ViewReport], only_flagged: bool = False) -> str:
    """The printed table: view, eye, RMS, worst corner (index: error), why flagged."""
    rows = [r for r in rows if r.flags or not only_flagged]
    if not rows:
        return ""
    w = max(4, max(len(r.view) for r in rows))
    lines = [f"{'view':<{w}}  {'camera':<6}  {'RMS px':>8}  {'worst corner':>18}  why flagged"]
    for r in rows:
        worst = f"#{r.worst_corner}: {r.worst_error:.3f} px"
        lines.append(f"{r.view:<{w}}  {r.eye:<6}  {r.rms:8.4f}  {worst:>18}  {'; '.join(r.flags) or '-'}")
    return "\n".join(lines)


def robust_weights(errors, loss: str, scale: float = 1.0) -> np.ndarray:
    """Weights of the squared residuals that make least squares minimise a robust loss of the corner errors
    (iteratively reweighted least squares, ``numerics.irls_weights``): "huber" min(1, s/e), "cauchy"
    1/(1 + (e/s)²), "l2" 1; NaN → 0."""
    e = np.asarray(errors, np.float64)
    if loss not in LOSSES:
        raise ValueError(f"argument `loss` must be 'l2', 'huber' or 'cauchy', got {loss!r}.")
    if not scale > 0:
        raise ValueError(f"argument `scale` must be positive, got {scale}.")
    return irls_weights(e, loss, scale)
