"""Projection: orthographic, perspective (3.40), T_p, T_st, T_can, T_vp (3.45)-(3.49),
the homogeneous divide (3.43) and the whole chain (3.41, 3.51).

The chain: ``T = T_vp · T_can · T_left|right · T_eye · T_rb`` with
``T_can = T_st · T_p``. After the divide, z = n maps to ndc z = +1 and z = f to
−1 (the seed's sign, the opposite of OpenGL). ``T_vp`` puts pixel centres at
integers 0…m−1 with (0, 0) the *bottom-left* pixel (the seed's pixels); the
OpenCV pixels (top-left origin, v down) come from ``camfit.seed_to_opencv_pixels``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ._checks import as_float_array, broadcast_named, check_trailing, is_concrete
from ._frustum import check_frustum
from ._rigid import transform_points
from ._stereo import stereo_offset

Mat4 = Float[Array, "*batch 4 4"]


def check_image_size(image_size) -> tuple[int, int]:
    """Check that ``image_size`` is (W, H), two positive integers."""
    try:
        W, H = (int(v) for v in np.asarray(image_size).reshape(-1))
    except (TypeError, ValueError) as err:
        raise ValueError(f"argument `image_size` must be two integers (W, H), got {image_size!r}.") from err
    if np.asarray(image_size).size != 2 or not np.allclose(np.asarray(image_size, dtype=float), [W, H]):
        raise ValueError(f"argument `image_size` must be two integers (W, H), got {image_size!r}.")
    if W <= 0 or H <= 0:
        raise ValueError(f"argument `image_size` must be positive, got {(W, H)}.")
    return W, H


def orthographic_project(points_eye: Float[Array, "*batch 3"]) -> Float[Array, "*batch 2"]:
    """Orthographic projection onto the eye's xy plane: (x, y, z) → (x, y) (§3.4)."""
    p = check_trailing("points_eye", points_eye, (3,))
    return p[..., :2]


def perspective_project(points_eye: Float[Array, "*batch 3"], d) -> Float[Array, "*batch 2"]:
    """Perspective projection (3.40) onto the plane z = d: x' = d·x/z, y' = d·y/z.

    With d = −1 this is the screen of Fig. 3.17, x' = −x/z. Points with z = 0
    have no image; their result is NaN-free only in the gradient sense
    (use ``project`` for flagged, safe projection).
    """
    p = check_trailing("points_eye", points_eye, (3,))
    d = jnp.asarray(d, dtype=p.dtype)
    return d[..., None] * p[..., :2] / p[..., 2:3]


def perspective_matrix(near, far) -> Mat4:
    """T_p (3.45): [[n,0,0,0],[0,n,0,0],[0,0,n+f,−fn],[0,0,1,0]]."""
    n = as_float_array("near", near)
    f = jnp.asarray(far, dtype=n.dtype)
    n, f = broadcast_named(near=n, far=f)
    z, o = jnp.zeros_like(n), jnp.ones_like(n)
    rows = [[n, z, z, z], [z, n, z, z], [z, z, n + f, -f * n], [z, z, o, z]]
    return jnp.stack([jnp.stack(r, -1) for r in rows], -2)


def box_to_cube_matrix(frustum) -> Mat4:
    """T_st (3.47): maps the box [l,r]×[b,t]×[f,n] to the cube [−1,1]³ (scale, then translate).

    On its own it is the canonical transform of an orthographic projection.
    """
    fr = check_frustum(frustum)
    l, r, b, t, n, f = (fr[..., i] for i in range(6))
    z, o = jnp.zeros_like(l), jnp.ones_like(l)
    rows = [
        [2 / (r - l), z, z, -(r + l) / (r - l)],
        [z, 2 / (t - b), z, -(t + b) / (t - b)],
        [z, z, 2 / (n - f), -(n + f) / (n - f)],
        [z, z, z, o],
    ]
    return jnp.stack([jnp.stack(rw, -1) for rw in rows], -2)


def canonical_view_matrix(frustum) -> Mat4:
    """T_can = T_st · T_p (3.48)."""
    fr = check_frustum(frustum)
    return box_to_cube_matrix(fr) @ perspective_matrix(fr[..., 4], fr[..., 5])


def viewport_matrix(image_size, dtype=None) -> Float[Array, "4 4"]:
    """T_vp (3.49) for an m × n-pixel display: x_pix = (m/2)·x + (m−1)/2, likewise y."""
    W, H = check_image_size(image_size)
    return jnp.array(
        [[W / 2, 0, 0, (W - 1) / 2], [0, H / 2, 0, (H - 1) / 2], [0, 0, 1, 0], [0, 0, 0, 1]],
        dtype=dtype or jnp.result_type(float),
    )


def homogeneous_divide(v: Float[Array, "*batch 4"]) -> Float[Array, "*batch 3"]:
    """(v₁, v₂, v₃, v₄) → (v₁/v₄, v₂/v₄, v₃/v₄) (3.43)."""
    v = check_trailing("v", v, (4,))
    return v[..., :3] / v[..., 3:4]


def chain_matrix(T_eye_world: Mat4, frustum, image_size, *, T_world_model: Mat4 | None = None,
                 ipd=None, which: str = "cyclopean") -> Mat4:
    """The whole chain T = T_vp · T_can · T_left|right · T_eye · T_rb (3.41, 3.51) as one 4×4 matrix.

    ``T_world_model`` is T_rb (model → world; identity when omitted); ``ipd`` and
    ``which`` choose the stereo eye (3.50, 3.52).
    """
    E = _eye_from_world(T_eye_world, ipd, which)
    fr = check_frustum(frustum)
    T = viewport_matrix(image_size, E.dtype) @ canonical_view_matrix(fr).astype(E.dtype) @ E
    if T_world_model is not None:
        T = T @ check_trailing("T_world_model", T_world_model, (4, 4))
    return T


def _eye_from_world(T_eye_world, ipd, which):
    E = check_trailing("T_eye_world", T_eye_world, (4, 4))
    if which != "cyclopean":
        if ipd is None:
            raise ValueError(f"argument `ipd` is required for which={which!r}.")
        E = stereo_offset(ipd, which).astype(E.dtype) @ E
    elif ipd is not None:
        stereo_offset(ipd, which)  # validates `which` only
    return E


class Projection(NamedTuple):
    """Result of ``project``.

    - ``pixels``: OpenCV pixels (u, v), origin at the centre of the top-left
      pixel, v down. NaN where ``in_front`` is False: a point behind the eye has
      no image and is never silently projected.
    - ``pixels_seed``: the seed's pixels of (3.49), origin bottom-left (NaN likewise).
    - ``ndc``: canonical coordinates after T_can and the divide, z ∈ [−1, 1]
      inside the frustum (+1 on the near plane); NaN where not in front.
    - ``depth``: −z in the eye frame (positive in front of the eye).
    - ``in_front``: z_eye < 0 (the eye looks down −z).
    - ``in_frustum``: in front and inside [−1, 1]³ after T_can (between the near
      and far planes and inside the window).
    """

    pixels: Float[Array, "*batch 2"]
    pixels_seed: Float[Array, "*batch 2"]
    ndc: Float[Array, "*batch 3"]
    depth: Float[Array, "*batch"]
    in_front: Bool[Array, "*batch"]
    in_frustum: Bool[Array, "*batch"]


def project(points_world: Float[Array, "*batch 3"], T_eye_world: Mat4, frustum, image_size, *,
            ipd=None, which: str = "cyclopean", T_world_model: Mat4 | None = None) -> Projection:
    """Project points through the whole chain (3.41)/(3.51), with visibility flags.

    ``points_world`` are in the model frame when ``T_world_model`` (T_rb) is given,
    in the world frame otherwise. Broadcasts the eye and frustum over the points'
    leading axes. Values and gradients are NaN-free for every point in front of
    the eye; points behind it get NaN pixels (with zero gradient) and
    ``in_front = False``.
    """
    from ._opencv import seed_to_opencv_pixels

    W, H = check_image_size(image_size)
    pts = check_trailing("points_world", points_world, (3,))
    E = _eye_from_world(T_eye_world, ipd, which)
    if T_world_model is not None:
        E = E @ check_trailing("T_world_model", T_world_model, (4, 4))
    fr = check_frustum(frustum).astype(pts.dtype)
    p_eye = transform_points(E.astype(pts.dtype), pts)
    z = p_eye[..., 2]
    in_front = z < 0
    # Homogeneous coordinates after T_can (3.45, 3.47); w = z (last row of T_p).
    C = canonical_view_matrix(fr)
    v = jnp.einsum("...ij,...j->...i", C[..., :3, :3], p_eye) + C[..., :3, 3]
    w_safe = jnp.where(in_front, z, -jnp.ones_like(z))
    ndc = v / w_safe[..., None]
    inside = jnp.all(jnp.abs(ndc) <= 1.0, axis=-1)
    nan = jnp.asarray(jnp.nan, dtype=pts.dtype)
    ndc = jnp.where(in_front[..., None], ndc, nan)
    x_pix = (W / 2) * ndc[..., 0] + (W - 1) / 2
    y_pix = (H / 2) * ndc[..., 1] + (H - 1) / 2
    seed = jnp.stack([x_pix, y_pix], -1)
    return Projection(
        pixels=seed_to_opencv_pixels(seed, (W, H)),
        pixels_seed=seed,
        ndc=ndc,
        depth=-z,
        in_front=in_front,
        in_frustum=in_front & inside,
    )
