"""The fused projection: the whole chain T_vp·T_can·T_eye (3.41) as one 4×4 matrix applied to each point, with
the in-front / in-frustum flags, for throughput (``camfit.project`` returns every intermediate as well)."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .._checks import check_trailing
from ._pixels import check_image_size, flip_rows
from ._projection import canonical_view_matrix


class FastProjection(NamedTuple):
    """What ``project_fast`` returns: OpenCV pixels (NaN behind the eye) and the two flags of ``camfit.project``."""

    pixels: Float[Array, "*batch 2"]
    in_front: Bool[Array, "*batch"]
    in_frustum: Bool[Array, "*batch"]


def project_fast(points_world: Float[Array, "*batch 3"], T_eye_world: Float[Array, "4 4"], frustum,
                 image_size) -> FastProjection:
    """The whole chain T_vp·T_can·T_eye (3.41) as one 4×4 matrix applied to each point, with the flags.

    One eye (``T_eye_world`` (4, 4): for a stereo eye pass its own
    T_left|right·T_eye) and one frustum (6,), any number of points. Agrees with
    ``camfit.project(...).pixels``, ``.in_front`` and ``.in_frustum``;
    ``in_frustum`` is tested before the divide, |v_i| ≤ |w| for the three
    canonical coordinates with w = z_eye < 0. The pixels are OpenCV's (NaN
    behind the eye): the seed's pixel rows, flipped by ``_pixels.flip_rows``.
    """
    W, H = check_image_size(image_size)
    pts = check_trailing("points_world", points_world, (3,))
    E = check_trailing("T_eye_world", T_eye_world, (4, 4)).astype(pts.dtype)
    if E.shape != (4, 4):
        raise ValueError(f"argument `T_eye_world` must be one 4×4 transform, got shape {tuple(E.shape)}.")
    C = canonical_view_matrix(frustum).astype(pts.dtype)
    if C.shape != (4, 4):
        raise ValueError("argument `frustum` must be one frustum (l, r, b, t, n, f).")
    M = C @ E                                   # rows 0-2: canonical v, row 3: w = z_eye
    # The viewport (3.49) as rows on the homogeneous point: x_pix·w = (W/2)·v₀ + ((W−1)/2)·w, likewise y_pix.
    Px = (W / 2) * M[0] + ((W - 1) / 2) * M[3]
    Py = (H / 2) * M[1] + ((H - 1) / 2) * M[3]
    x, y, z = pts[..., 0], pts[..., 1], pts[..., 2]

    def row(r):
        return r[0] * x + r[1] * y + r[2] * z + r[3]

    w = row(M[3])
    in_front = w < 0
    aw = -w
    inside = (jnp.abs(row(M[0])) <= aw) & (jnp.abs(row(M[1])) <= aw) & (jnp.abs(row(M[2])) <= aw)
    w_safe = jnp.where(in_front, w, -jnp.ones_like(w))
    nan = jnp.asarray(jnp.nan, pts.dtype)
    u = jnp.where(in_front, row(Px) / w_safe, nan)
    v = jnp.where(in_front, flip_rows(row(Py) / w_safe, H), nan)
    return FastProjection(jnp.stack([u, v], -1), in_front, in_front & inside)
