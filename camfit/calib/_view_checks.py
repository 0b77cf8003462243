"""Host-side checks of a calibration's views before any fit: the inputs that give confident wrong answers.

Each function takes the corners of one camera as ``pixels`` (V, N, 2) OpenCV pixels, NaN where a corner was
not seen, with ``names`` (V,) naming the views, and returns what it found (empty when nothing): the caller
decides whether to refuse, warn or drop. Nothing is printed and nothing is fitted.

- ``duplicate_views``: pairs of views whose corners agree within ``DUPLICATE_PX`` (the same board pose: a
  copied file, or a board that did not move), which add no information but shrink the standard deviations.
- ``distinct_view_count`` and ``check_view_count``: too few distinct views for free intrinsics.
- ``corners_outside``: corners outside the image (``image_size``), named by view and corner.
- ``views_far_outside``: coordinates far outside any image of that size (pixels scaled by mistake).
- ``scale_outliers``: a view whose board looks far larger or smaller than the others' (corners from an
  image of another size).
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Float

DUPLICATE_PX = 1.0
"""RMS corner difference (px) at or below which two views are one board pose: separate captures of a handheld
board differ by tens of pixels (OpenCV's 13-pair sample: 16.7 px at the closest pair); a copy by 0, a board
left still by the detector's noise (≲ 0.1 px)."""

FAR_FACTOR = 10.0
"""A coordinate beyond this many image sizes from the image is from no image of that size."""

SCALE_SIGMAS = 4.0
"""A view's log board scale this many robust σ from the median is named by ``scale_outliers`` …"""
SCALE_FLOOR = 1.5
"""… and only if it is also more than this factor from the median (a set of near-equal scales has a tiny σ).
OpenCV's sample: scales 0.79–1.14 of the median, robust σ 0.12 of the log; its median view doubled is named
(2.0), its smallest doubled (1.58) is not, and is named by ``corners_outside``."""

MIN_VIEWS_FREE = 3
"""Distinct views needed when some intrinsic is free (the command line's rule: 2 views fitted fx 9σ off)."""


def _checked(pixels, names) -> tuple[np.ndarray, list[str]]:
    px = np.asarray(pixels, dtype=np.float64)
    if px.ndim != 3 or px.shape[-1] != 2:
        raise ValueError(f"argument `pixels` must have shape (V, N, 2), got {tuple(px.shape)}.")
    names = [str(n) for n in (range(len(px)) if names is None else names)]
    if len(names) != len(px):
        raise ValueError(f"argument `names` names {len(names)} views for the {len(px)} of `pixels`.")
    return px, names


def duplicate_views(pixels: Float[np.ndarray, "V N 2"], names=None, *, tol_px: float = DUPLICATE_PX
                    ) -> list[tuple[str, str, float]]:
    """(first view, its duplicate, RMS difference px) of every pair of views whose corners seen in both agree
    within ``tol_px`` RMS; each duplicate is paired with the first view it repeats."""
    px, names = _checked(pixels, names)
    seen = np.all(np.isfinite(px), -1)                                   # (V, N)
    both = seen[:, None] & seen[None]                                    # (V, V, N)
    d2 = np.where(both, np.sum((np.nan_to_num(px)[:, None] - np.nan_to_num(px)[None]) ** 2, -1), 0.0)
    n = both.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt(d2.sum(-1) / n)
    out, taken = [], set()
    for j in range(len(px)):
        for i in range(j):
            if i not in taken and n[i, j] >= 4 and rms[i, j] <= tol_px:
                out.append((names[i], names[j], float(rms[i, j])))
                taken.add(j)
                break
    return out


def distinct_view_count(pixels: Float[np.ndarray, "V N 2"], names=None, *, tol_px: float = DUPLICATE_PX) -> int:
    """The number of views once every duplicate (``duplicate_views``) is counted once."""
    px, names = _checked(pixels, names)
    return len(px) - len({dup for _, dup, _ in duplicate_views(px, names, tol_px=tol_px)})


def check_view_count(n_distinct: int, free_intrinsics, *, argument: str = "pixels") -> None:
    """Refuse fewer than ``MIN_VIEWS_FREE`` distinct views when ``free_intrinsics`` (names such as "fx", "k3")
    is not empty, and fewer than 1 otherwise, naming what to change (``fix=`` or more views)."""
    free = list(free_intrinsics)
    need = MIN_VIEWS_FREE if free else 1
    if n_distinct < need:
        raise ValueError(f"argument `{argument}` holds {n_distinct} distinct view{'s' if n_distinct != 1 else ''}; "
                         f"{need} are needed with {', '.join(free)} free: add views of other board poses, or hold "
                         "the intrinsics with `fix=`.")


def corners_outside(pixels: Float[np.ndarray, "V N 2"], image_size, names=None) -> list[tuple[str, int, float, float]]:
    """(view, corner index, u, v) of every seen corner outside the image: OpenCV pixel centres are at
    0 … W − 1, so the image spans [−0.5, W − 0.5] × [−0.5, H − 0.5]."""
    px, names = _checked(pixels, names)
    W, H = (float(s) for s in image_size)
    u, v = px[..., 0], px[..., 1]
    with np.errstate(invalid="ignore"):
        out = (u < -0.5) | (u > W - 0.5) | (v < -0.5) | (v > H - 0.5)
    return [(names[i], int(k), float(u[i, k]), float(v[i, k])) for i, k in zip(*np.nonzero(out))]


def views_far_outside(pixels: Float[np.ndarray, "V N 2"], image_size, names=None, *, factor: float = FAR_FACTOR
                      ) -> list[tuple[str, float]]:
    """(view, its largest |coordinate| px) of every view with a coordinate more than ``factor`` image sizes
    outside the image (pixels scaled by mistake, e.g. ×1.5e6): no fit of such a view means anything."""
    px, names = _checked(pixels, names)
    W, H = (float(s) for s in image_size)
    lim = factor * max(W, H)
    with np.errstate(invalid="ignore"):
        far = np.nanmax(np.abs(np.where(np.isfinite(px), px, 0.0)), axis=(1, 2))
    return [(names[i], float(far[i])) for i in np.nonzero(far > lim)[0]]


def scale_outliers(pixels: Float[np.ndarray, "V N 2"], object_points: Float[np.ndarray, "N 3"], names=None, *,
                   sigmas: float = SCALE_SIGMAS, floor: float = SCALE_FLOOR) -> list[tuple[str, float]]:
    """(view, its board scale over the median scale) of every view whose apparent board size disagrees with
    the others': |log ratio| above both ``sigmas`` robust σ (1.4826·MAD of the logs) and log ``floor``.

    A view's scale is the RMS distance of its seen corners from their centroid over the same for those corners
    on the board, so views that miss corners compare fairly. Needs 4 views or more (else returns [])."""
    px, names = _checked(pixels, names)
    X = np.asarray(object_points, dtype=np.float64)
    if X.ndim != 2 or X.shape[0] != px.shape[1]:
        raise ValueError(f"argument `object_points` must have shape ({px.shape[1]}, 3), got {tuple(X.shape)}.")
    scales = np.full(len(px), np.nan)
    for i, p in enumerate(px):
        s = np.all(np.isfinite(p), -1)
        if s.sum() >= 3:
            img = p[s] - p[s].mean(0)
            obj = X[s] - X[s].mean(0)
            scales[i] = np.sqrt(np.mean(np.sum(img ** 2, -1)) / max(np.mean(np.sum(obj ** 2, -1)), 1e-300))
    ok = np.isfinite(scales) & (scales > 0)
    if ok.sum() < 4:
        return []
    logs = np.log(scales[ok])
    med = np.median(logs)
    sigma = 1.4826 * np.median(np.abs(logs - med))
    lim = max(sigmas * sigma, np.log(floor))
    idx = np.nonzero(ok)[0]
    return [(names[i], float(np.exp(l - med))) for i, l in zip(idx, logs) if abs(l - med) > lim]
