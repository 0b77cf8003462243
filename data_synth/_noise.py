"""What goes wrong with observations: pixel noise, outliers, points out of view or behind the eye.

Every corruption is flagged, so a test or an experiment knows which
observations are clean. Points out of view and behind the eye are found by
camfit's own projection (``camfit.project``: ``in_front``, ``in_frustum``);
a point behind the eye has no image (its pixels are NaN) and is always
dropped from a PROBLEM.json, a point in front but outside the view can be
dropped (what a detector would do) or kept with its flag.
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Bool, Float


def _rng(rng) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _fraction(name: str, x) -> float:
    x = float(x)
    if not 0.0 <= x <= 1.0:
        raise ValueError(f"argument `{name}` must lie in [0, 1], got {x}.")
    return x


def add_pixel_noise(rng, pixels: Float[np.ndarray, "*batch 2"], sigma: float) -> Float[np.ndarray, "*batch 2"]:
    """Pixels plus independent Gaussian noise of standard deviation ``sigma`` px on u and v."""
    rng = _rng(rng)
    if not (np.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"argument `sigma` must be a non-negative number of pixels, got {sigma!r}.")
    p = np.asarray(pixels, dtype=np.float64)
    return p + rng.normal(0.0, 1.0, p.shape) * float(sigma)


def add_outliers(rng, pixels: Float[np.ndarray, "M 2"], fraction: float, image_size
                 ) -> tuple[Float[np.ndarray, "M 2"], Bool[np.ndarray, " M"]]:
    """Replace round(fraction·M) observations, chosen at random, by pixels uniform over the image.

    Returns ``(pixels, outlier_mask)``. The image spans [−0.5, W − 0.5] ×
    [−0.5, H − 0.5] in OpenCV pixels (pixel centres at integers).
    """
    rng = _rng(rng)
    fraction = _fraction("fraction", fraction)
    p = np.array(pixels, dtype=np.float64, copy=True)
    W, H = (int(v) for v in image_size)
    k = int(round(fraction * len(p)))
    mask = np.zeros(len(p), bool)
    if k:
        idx = rng.choice(len(p), size=k, replace=False)
        mask[idx] = True
        p[idx] = rng.uniform([-0.5, -0.5], [W - 0.5, H - 0.5], (k, 2))
    return p, mask


def stray_points(rng, n: int, tangents, depth_range, where: str) -> Float[np.ndarray, "N 3"]:
    """``n`` points in an eye frame that the eye cannot see: ``where`` = "outside" or "behind".

    "outside": in front of the eye, but with a direction beyond the window
    ``tangents`` = (tan_left, tan_right, tan_down, tan_up) by 10–60 % of its
    width on a random side. "behind": behind the eye (z > 0), at the depths
    of ``depth_range``.
    """
    rng = _rng(rng)
    tl, tr, td, tu = (float(v) for v in np.asarray(tangents, np.float64).reshape(4))
    d = np.exp(rng.uniform(np.log(depth_range[0]), np.log(depth_range[1]), n))
    a = rng.uniform(tl, tr, n)
    b = rng.uniform(td, tu, n)
    if where == "behind":
        return np.stack([a * d, b * d, d], -1)
    if where != "outside":
        raise ValueError(f"argument `where` must be 'outside' or 'behind', got {where!r}.")
    side = rng.integers(0, 4, n)
    over_h = rng.uniform(0.1, 0.6, n) * (tr - tl)
    over_v = rng.uniform(0.1, 0.6, n) * (tu - td)
    a = np.where(side == 0, tl - over_h, np.where(side == 1, tr + over_h, a))
    b = np.where(side == 2, td - over_v, np.where(side == 3, tu + over_v, b))
    return np.stack([a * d, b * d, -d], -1)


def visibility_flags(projection, image_size=None) -> dict:
    """Flags of a ``camfit.camera.Projection``: ``behind`` (not in front of the eye), ``outside`` (in front, not
    in the frustum: beyond the window or the near/far planes) and ``visible`` (in the frustum)."""
    front = np.asarray(projection.in_front)
    inside = np.asarray(projection.in_frustum)
    return {"behind": ~front, "outside": front & ~inside, "visible": inside}
