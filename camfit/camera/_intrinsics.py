"""The one home of OpenCV's camera matrix K: its check, and K ↔ frustum.

For W × H pixels and the frustum tangents l/|n|, r/|n|, b/|n|, t/|n| (what the
image can tell; ``tan_left, tan_right, tan_down, tan_up``):

- fx = W/(r−l)·|n|, fy = H/(t−b)·|n|,
- cx = (W−1)/2 − W·(r+l)/(2(r−l)), cy = (H−1)/2 + H·(t+b)/(2(t−b)).

The pixel-centre offsets (W−1)/2 and (H−1)/2 come from the seed's viewport
(3.49) and the pixel flip (``_pixels.py``). Only the tangents reach the image,
so going back from K needs the near and far planes as extra inputs.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._checks import check_trailing, is_concrete
from ._frustum import check_frustum
from ._pixels import check_image_size


def check_K(K, name: str = "K", *, allow_skew: bool = False, batch: bool = True):
    """Check a camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0; return it as an array.

    ``allow_skew`` lets s = K[0, 1] be non-zero (the distortion functions apply it; a frustum cannot
    represent it). Values are checked only when concrete (outside jit); numpy in, numpy out.
    """
    if isinstance(K, np.ndarray) and K.dtype.kind == "f" and K.shape[-2:] == (3, 3):
        k = K
    else:
        K = check_trailing(name, K, (3, 3))
        k = np.asarray(K, dtype=np.float64) if is_concrete(K) else None
    if not batch and K.ndim != 2:
        raise ValueError(f"argument `{name}` must have shape (3, 3), got {tuple(K.shape)}.")
    if k is not None and k.ndim == 2 and _plain_k_ok(k.tolist(), allow_skew):
        return K      # one valid K, checked on Python floats (cheaper than the numpy checks below)
    if k is not None:
        if not np.all(np.isfinite(k)):
            raise ValueError(f"argument `{name}` holds NaN or infinite values.")
        if np.any(k[..., 1, 0] != 0) or np.any(k[..., 2, :] != np.array([0.0, 0.0, 1.0])):
            raise ValueError(f"argument `{name}` must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] "
                             "(upper triangular with last row 0, 0, 1).")
        if not allow_skew and np.any(k[..., 0, 1] != 0):
            raise ValueError(f"argument `{name}` has a non-zero skew K[0,1], which a frustum cannot represent.")
        if np.any(k[..., 0, 0] <= 0) or np.any(k[..., 1, 1] <= 0):
            raise ValueError(f"argument `{name}` must have positive focal lengths fx, fy.")
    return K


def _plain_k_ok(k: list, allow_skew: bool) -> bool:
    """``check_K``'s conditions on one K as nested lists of floats (the fast path; False: let the numpy checks
    name what is wrong)."""
    (fx, s, cx), (a, fy, cy), last = k
    return (all(math.isfinite(v) for v in (fx, s, cx, a, fy, cy, *last)) and a == 0 and last == [0.0, 0.0, 1.0]
            and (allow_skew or s == 0) and fx > 0 and fy > 0)


def _k_of_window(l, r, b, t, an, W: int, H: int):
    """K of the window [l, r] × [b, t] at distance |n| = an: the formula of this module's docstring. numpy in
    (every argument a numpy array or float), numpy out, with no array dispatch; jax arrays otherwise."""
    xp = np if all(isinstance(v, (np.ndarray, np.floating, float, int)) for v in (l, r, b, t, an)) else jnp
    fx = W * an / (r - l)
    fy = H * an / (t - b)
    cx = (W - 1) / 2 - W * (r + l) / (2 * (r - l))
    cy = (H - 1) / 2 + H * (t + b) / (2 * (t - b))
    z, o = xp.zeros_like(fx), xp.ones_like(fx)
    return xp.stack([xp.stack([fx, z, cx], -1), xp.stack([z, fy, cy], -1), xp.stack([z, z, o], -1)], -2)


def _window_of_k(K, an, W: int, H: int):
    """(l, r, b, t) at distance |n| = an of K: the inverse of ``_k_of_window`` (skew ignored)."""
    fx, fy, cx, cy = K[..., 0, 0], K[..., 1, 1], K[..., 0, 2], K[..., 1, 2]
    width = W * an / fx
    rpl = ((W - 1) / 2 - cx) * 2 * an / fx
    height = H * an / fy
    tpb = (cy - (H - 1) / 2) * 2 * an / fy
    return (rpl - width) / 2, (rpl + width) / 2, (tpb - height) / 2, (tpb + height) / 2


def tangents_to_intrinsics(tan4: Float[Array, "*batch 4"], image_size) -> Float[Array, "*batch 3 3"]:
    """OpenCV's K (zero skew) of the frustum tangents (tan_left, tan_right, tan_down, tan_up) on W × H pixels
    (numpy in, numpy out; jax arrays otherwise)."""
    W, H = check_image_size(image_size)
    return _k_of_window(*(tan4[..., i] for i in range(4)), 1.0, W, H)


def intrinsics_to_tangents(K: Float[Array, "*batch 3 3"], image_size) -> Float[Array, "*batch 4"]:
    """The frustum tangents (tan_left, tan_right, tan_down, tan_up) of OpenCV's K on W × H pixels (skew ignored)."""
    W, H = check_image_size(image_size)
    return jnp.stack(_window_of_k(K, 1.0, W, H), -1)


def frustum_to_intrinsics(frustum, image_size) -> Float[Array, "*batch 3 3"]:
    """OpenCV's camera matrix K (zero skew) of a frustum on a W × H image."""
    W, H = check_image_size(image_size)
    fr = check_frustum(frustum)
    return _k_of_window(*(fr[..., i] for i in range(4)), -fr[..., 4], W, H)


def intrinsics_to_frustum(K: Float[Array, "*batch 3 3"], image_size, near, far) -> Float[Array, "*batch 6"]:
    """The frustum (l, r, b, t, n, f) of OpenCV's K for given near/far planes (f < n < 0).

    The inverse of ``frustum_to_intrinsics``. K must have zero skew and fx, fy > 0.
    """
    W, H = check_image_size(image_size)
    K = jnp.asarray(check_K(K))
    n = jnp.broadcast_to(jnp.asarray(near, dtype=K.dtype), K.shape[:-2])
    f = jnp.broadcast_to(jnp.asarray(far, dtype=K.dtype), K.shape[:-2])
    return check_frustum(jnp.stack([*_window_of_k(K, -n, W, H), n, f], -1))
