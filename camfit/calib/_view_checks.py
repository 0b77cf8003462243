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

Before one, ``board_size_in`` looks for the chessboard size an image shows among the given size's neighbours
(a board larger than ``--board``, or one not found at all).

After a joint fit, ``untrusted_sigma`` says why its σ cannot be trusted (a degenerate set of views), from the
result alone: it is the results' ``degenerate`` property.
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Float

from ..camera._pixels import outside_image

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
OpenCV's sample: scales 0.79–1.14 of the median by the corners' spread (0.77–1.15 by ``_stretch``), robust σ
0.12 of the log; its median view doubled is named (1.93), its smallest doubled (1.49–1.58) is not, and is named by
``corners_outside``."""

MIN_VIEWS_FREE = 3
"""Distinct views needed when some intrinsic is free (the command line's rule: 2 views fitted fx 9σ off)."""

SIGMA_SHARE_MAX = 0.05
"""σ of fx, fy, cx or cy over the focal length above which the views barely determine the intrinsics and the
linear σ is no guide to the error. Measured (``python experiments/exp12_degenerate_views.py``): ≤ 0.030 on 640
subsets of 3–10 of OpenCV's 13 sample pairs; ≤ 0.048 on synthetic boards all turned about one axis (σ right);
≥ 0.079 on boards tilted ≤ 3°, ≥ 0.36 on fronto-parallel boards (σ NaN or z > 5 in up to 10 % of them)."""

NORMAL_SPREAD_MIN_DEG = 5.0
"""The largest angle between two views' board normals below which the boards are parallel, which leaves the
focal length undetermined (Zhang 2000, §3.3): OpenCV's sample's subsets spread ≥ 7.2°, boards all
parallel 0° (their σ over f down to 0.047, and z > 5 in up to 10 % of the sets; exp10 as above)."""


def _checked(pixels, names) -> tuple[np.ndarray, list[str]]:
    px = np.asarray(pixels, dtype=np.float64)
    if px.ndim != 3 or px.shape[-1] != 2:
        raise ValueError(f"argument `pixels` must have shape (V, N, 2), got {tuple(px.shape)}.")
    names = [str(n) for n in (range(len(px)) if names is None else names)]
    if len(names) != len(px):
        raise ValueError(f"argument `names` names {len(names)} views for the {len(px)} of `pixels`.")
    return px, names


def _close_pairs(px, tol_px: float):
    """(RMS difference (…, V, V) of the corners seen in both views, pairs (later j, earlier i) within
    ``tol_px`` over 4 corners or more) of corners (…, V, N, 2): the test of ``duplicate_views``."""
    m = np.all(np.isfinite(px), -1).astype(np.float64)                  # (…, V, N) seen
    z = np.where(m[..., None] > 0, px, 0.0)
    # Σₙ mᵢmⱼ|zᵢ − zⱼ|² as products of (V, N) matrices (z is 0 where unseen); float64 keeps the cancellation
    # (|z|² ≲ 1e8 per view) far below the threshold's 1 px².
    zz = np.sum(z * z, -1)
    zf = z.reshape(z.shape[:-2] + (-1,))                                 # (…, V, 2N): the cross term by BLAS
    d2 = zz @ np.swapaxes(m, -1, -2) + m @ np.swapaxes(zz, -1, -2) - 2 * (zf @ np.swapaxes(zf, -1, -2))
    n = m @ np.swapaxes(m, -1, -2)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt(np.clip(d2, 0.0, None) / n)
    return rms, np.tril((n >= 4) & (rms <= tol_px), -1)


def duplicate_views(pixels: Float[np.ndarray, "V N 2"], names=None, *, tol_px: float = DUPLICATE_PX
                    ) -> list[tuple[str, str, float]]:
    """(first view, its duplicate, RMS difference px) of every pair of views whose corners seen in both agree
    within ``tol_px`` RMS; each duplicate is paired with the first view it repeats."""
    px, names = _checked(pixels, names)
    close = _close_pairs(px, tol_px)[1]
    out, taken = [], set()
    for j in np.nonzero(np.any(close, 1))[0] if np.any(close) else ():
        for i in range(j):
            if i not in taken and close[j, i]:
                d = px[i] - px[j]                                        # exact, where the products round
                out.append((names[i], names[j], float(np.sqrt(np.nanmean(np.sum(d * d, -1))))))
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
    out = outside_image(px, image_size)
    u, v = px[..., 0], px[..., 1]
    return [(names[i], int(k), float(u[i, k]), float(v[i, k])) for i, k in zip(*np.nonzero(out))]


def views_far_outside(pixels: Float[np.ndarray, "V N 2"], image_size, names=None, *, factor: float = FAR_FACTOR
                      ) -> list[tuple[str, float]]:
    """(view, its largest |coordinate| px) of every view with a coordinate more than ``factor`` image sizes
    outside the image (pixels scaled by mistake, e.g. ×1.5e6): no fit of such a view means anything."""
    px, names = _checked(pixels, names)
    far, lim = _largest(px), factor * max(float(s) for s in image_size)
    return [(names[i], float(far[i])) for i in np.nonzero(far > lim)[0]]


def _largest(px):
    """(…,) the largest |coordinate| of the seen corners of each view (…, N, 2)."""
    return np.max(np.abs(np.where(np.isfinite(px), px, 0.0)), axis=(-2, -1))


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
    odd, ratio = _scale_flags(px, X, sigmas, floor)
    return [(names[i], float(ratio[i])) for i in np.nonzero(odd)[0]]


def _scale_flags(px, X, sigmas: float, floor: float):
    """(the views ``scale_outliers`` names (…, V), each view's scale over the median (…, V)) of corners
    (…, V, N, 2) of the board ``X`` (N, 3) or (…, V, N, 3); none in a set of fewer than 4 measurable views.

    Two measures of a view's scale, each against its own median: the corners' spread (which a board tilted away
    shrinks) and the affine map's largest stretch (``_stretch``, which perspective on a part of the board near
    the image's edge inflates). A view is named only where both are off; its ratio is the one nearer 1."""
    s = np.all(np.isfinite(px), -1)                                      # (…, V, N) seen
    n = s.sum(-1)
    w = s / np.maximum(n, 1)[..., None]
    img = np.where(s[..., None], px, 0.0)
    Xb = np.broadcast_to(X, img.shape[:-1] + (3,))

    def spread(y):   # the mean squared distance of the seen corners from their centroid, per view
        return np.sum(w * np.sum((y - np.einsum("...n,...ni->...i", w, y)[..., None, :]) ** 2, -1), -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        measures = (np.sqrt(spread(img) / np.maximum(spread(Xb), 1e-300)), _stretch(img, Xb, w))
        flags, devs = zip(*(_off_median(np.where((n >= 3) & np.isfinite(m) & (m > 0), np.log(m), np.nan), sigmas,
                                        floor) for m in measures))
    dev = np.where(np.abs(devs[0]) <= np.abs(devs[1]), devs[0], devs[1])
    return flags[0] & flags[1], np.exp(dev)


def _off_median(logs, sigmas: float, floor: float):
    """(where a log scale (…, V) is more than ``sigmas`` robust σ and ``floor`` from its set's median, its
    deviation); none in a set of fewer than 4 measurable views."""
    ok = np.isfinite(logs)
    enough = ok.sum(-1, keepdims=True) >= 4
    logs_ok = np.where(enough & ok, logs, 0.0)                           # a set too small is not measured
    median = np.median if np.all(ok | ~enough) else np.nanmedian         # nanmedian is slow; rarely needed
    med = median(np.where(enough, logs, 0.0), -1, keepdims=True)
    sigma = 1.4826 * median(np.abs(np.where(enough, logs, 0.0) - med), -1, keepdims=True)
    lim = np.maximum(sigmas * sigma, np.log(floor))
    dev = logs_ok - med
    return ok & enough & (np.abs(np.where(ok, dev, 0.0)) > lim), dev


def _stretch(img, X, w):
    """Per view, the largest stretch (σ_max) of the least-squares affine map from the board's corners X (…, N, 3)
    to their pixels (…, N, 2), weights w (…, N): a board tilted away keeps its full scale across the tilt axis,
    where the corners' spread shrinks with the cosine."""
    def centred(y):
        return y - np.einsum("...n,...ni->...i", w, y)[..., None, :]
    Xc, Yc = centred(X), centred(img)
    Sxx = np.einsum("...n,...ni,...nj->...ij", w, Xc, Xc)
    Syx = np.einsum("...n,...ni,...nj->...ij", w, Yc, Xc)
    return np.linalg.svd(Syx @ np.linalg.pinv(Sxx), compute_uv=False)[..., 0]


def _listed(items: list, k: int = 3) -> str:
    return ", ".join(items[:k]) + (f" and {len(items) - k} more" if len(items) > k else "")


def refuse_bad_views(object_points: Float[np.ndarray, "N 3"], pixels: dict, image_size, free_intrinsics,
                     rig: str = "", names=None, labels: dict | None = None) -> None:
    """Refuse, with a ValueError naming the argument and the views, the inputs of a calibration that give
    confident wrong answers: coordinates far outside the image (``views_far_outside``), corners outside it
    (``corners_outside``), duplicate board poses (``duplicate_views``, over every camera's corners together),
    too few views for ``free_intrinsics`` (``check_view_count``) and a view whose scale disagrees with the
    others' (``scale_outliers``; not with ``object_points`` None: boards that differ per view). ``pixels``:
    {argument name: (V, N, 2)}, NaN where a corner is not seen, one entry per camera; ``rig``: where in a batch
    (" of rig 3"), or empty. ``names`` (V,): the views' names in the messages (default: their indices);
    ``labels``: {argument name: what the messages call it} (default "argument `name`"), and "views": what the
    duplicates' message calls them all."""
    W, H = (int(s) for s in image_size)
    label = {a: (labels or {}).get(a, f"argument `{a}`") for a in pixels}
    names = [str(n) for n in (range(len(next(iter(pixels.values())))) if names is None else names)]
    for arg, px in pixels.items():
        far = views_far_outside(px, image_size, names)
        if far:
            raise ValueError(f"{label[arg]}: view{'s' if len(far) > 1 else ''}{rig} "
                             f"{_listed([v for v, _ in far])} hold coordinates up to {far[0][1]:.3g} px, far outside "
                             f"any {W}×{H} image of `image_size`: are the pixels scaled, or in other units?")
    for arg, px in pixels.items():
        out = corners_outside(px, image_size, names)
        if out:
            v, k, u, w = out[0]
            views = list(dict.fromkeys(o[0] for o in out))
            s = "s" if len(views) > 1 else ""
            raise ValueError(f"{label[arg]}: view {v}{rig} corner {k} at ({u:.1f}, {w:.1f}) px lies outside the "
                             f"{W}×{H} image of `image_size` ({len(out)} corners of view{s} {_listed(views)} do): "
                             "are the corners from another image size?")
    both = np.concatenate(list(pixels.values()), axis=1)
    dups = duplicate_views(both, names)
    if dups:
        pairs = [f"{b} repeats {a} ({d:.2g} px RMS)" for a, b, d in dups]
        what = (labels or {}).get("views") or \
            f"argument{'s' if len(pixels) > 1 else ''} {'/'.join(f'`{a}`' for a in pixels)}"
        raise ValueError(f"{what}: view {_listed(pairs)}{rig}: the same board pose within {DUPLICATE_PX:g} px adds "
                         "no information but shrinks the standard deviations; drop the repeats.")
    check_view_count(len(both) - len({d for _, d, _ in dups}), free_intrinsics, argument=next(iter(pixels)))
    for arg, px in pixels.items() if object_points is not None else ():
        odd = scale_outliers(px, object_points, names)
        if odd:
            views = [f"{v} ({s:.2g}× the median view's)" for v, s in odd]
            raise ValueError(f"{label[arg]}: the board of view{'s' if len(odd) > 1 else ''}{rig} {_listed(views)} "
                             "has a size that disagrees with the other views' by far: are its corners from an image "
                             "of another size?")


def suspect_rigs(object_points: Float[np.ndarray, "B V N 3"], pixels: list, image_size, *,
                 one_board: np.ndarray | None = None) -> np.ndarray:
    """(B,) whether ``refuse_bad_views`` may refuse each rig of a batch: the same tests at once over the
    batch (corners ``pixels``: one (B, V, N, 2) per camera, NaN where not seen), so that only those rigs are
    examined one by one; ``one_board`` (B,): the rigs whose views share one board (else no scale test)."""
    W, H = (float(s) for s in image_size)
    bad = np.zeros(pixels[0].shape[0], bool)
    for px in pixels:
        bad |= np.any(outside_image(px, image_size), axis=(-2, -1)) | np.any(_largest(px) > FAR_FACTOR * max(W, H), -1)
        odd = _scale_flags(px, object_points, SCALE_SIGMAS, SCALE_FLOOR)[0]
        bad |= np.any(odd, -1) & (True if one_board is None else one_board)
    bad |= np.any(_close_pairs(np.concatenate(pixels, axis=-2), DUPLICATE_PX)[1], axis=(-2, -1))
    return bad


_SIGMA_NAMES = ("fx", "fy", "cx", "cy")


def untrusted_sigma(K: Float[np.ndarray, "E *B 3 3"], stddev: Float[np.ndarray, "E *B P"],
                    rvecs: Float[np.ndarray, "*B V 3"], eyes=("",)):
    """Why a joint calibration's σ cannot be trusted, or "" where it can: per rig (…) of the cameras' ``K``
    and ``stddev`` (fx fy cx cy first; held ones 0) stacked on a leading axis, one per name in ``eyes``, and
    the board → (first) camera rotation vectors ``rvecs``. A str, or an array of them over a batch.

    The reasons, first found first: σ NaN for fx, fy, cx or cy (the views leave it undetermined); boards
    whose normals spread less than ``NORMAL_SPREAD_MIN_DEG`` with a focal length free (parallel views); a σ
    of fx, fy, cx or cy above ``SIGMA_SHARE_MAX`` of the focal length (near-singular intrinsics block of JᵀJ).
    """
    K, sd = np.asarray(K, np.float64), np.asarray(stddev, np.float64)[..., :4]
    f = K[..., [0, 1, 0, 1], [0, 1, 0, 1]]
    with np.errstate(invalid="ignore", divide="ignore"):
        share = sd / f                                                   # (E, …, 4)
    n = _board_normals(np.asarray(rvecs, np.float64))                     # (…, V, 3)
    cos = np.min(np.abs(np.einsum("...ik,...jk->...ij", n, n)), axis=(-2, -1))
    spread = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    focal_free = np.any(sd[..., :2] > 0, axis=(0, -1))
    out = np.empty(spread.shape, object)
    for b in np.ndindex(spread.shape):
        out[b] = _reason(share[(slice(None),) + b], spread[b], bool(focal_free[b]), eyes)
    return out[()] if out.ndim == 0 else out


def _board_normals(rvecs):
    """(…, V, 3) the board's normals (R's third column) of rotation vectors (…, V, 3), by cv2.Rodrigues: on
    the host, where JAX's eager rotations would compile for each new shape."""
    import cv2  # here: most of camfit never needs OpenCV, and its import is long
    flat = rvecs.reshape(-1, 3)
    return np.array([cv2.Rodrigues(v)[0][:, 2] for v in flat]).reshape(rvecs.shape)


def _reason(share, spread: float, focal_free: bool, eyes) -> str:
    """``untrusted_sigma``'s sentence for one rig: ``share`` (E, 4) σ over f, ``spread`` degrees."""
    label = [f"{e}." if e else "" for e in eyes]
    undetermined = [label[e] + _SIGMA_NAMES[k] for e, k in zip(*np.nonzero(np.isnan(share)))]
    if undetermined:
        return f"σ of {', '.join(undetermined)} is undetermined (NaN): these views do not fix it"
    if focal_free and spread < NORMAL_SPREAD_MIN_DEG:
        return (f"the board's normals differ by at most {spread:.1f}° over the views: parallel boards leave the "
                "focal length undetermined; tilt the board in two directions")
    e, k = np.unravel_index(np.argmax(share), share.shape)
    if share[e, k] > SIGMA_SHARE_MAX:
        return (f"σ of {label[e]}{_SIGMA_NAMES[k]} is {100 * share[e, k]:.0f} % of the focal length: these views "
                "barely determine the intrinsics; add views of the board tilted in other directions")
    return ""


def board_size_in(path, board: tuple[int, int], *, larger_only: bool = False) -> tuple[int, int] | None:
    """The largest chessboard (cols, rows inner corners) that cv2.findChessboardCorners finds in the image at
    ``path`` among the neighbours of ``board`` (each count ±1, at least 3), or None (none, or no image).
    ``larger_only``: only boards at least as large in both counts (the board found may be part of a larger
    one: OpenCV finds an 8 × 6 board inside a 9 × 6)."""
    import cv2  # here: most of camfit never needs OpenCV, and its import is long
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        return None
    c, r = (int(b) for b in board)
    sizes = {(c + i, r + j) for i in (-1, 0, 1) for j in (-1, 0, 1)} - {(c, r)}
    sizes = [s for s in sizes if min(s) >= 3 and (not larger_only or (s[0] >= c and s[1] >= r))]
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    for s in sorted(sizes, key=lambda s: (-s[0] * s[1], s)):
        if cv2.findChessboardCorners(img, s, flags)[0]:
            return s
    return None
