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

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .._checks import any_traced, as_float_array, broadcast_named, check_trailing
from ..geometry._valid import check_invertible, check_rigid
from ._frustum import check_frustum
from ._pixels import check_image_size, seed_to_opencv_pixels
from ._stereo import check_eye_inputs, eye_from_world

Mat4 = Float[Array, "*batch 4 4"]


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
    E = eye_from_world(T_eye_world, ipd, which)
    fr = check_frustum(frustum)
    T = viewport_matrix(image_size, E.dtype) @ canonical_view_matrix(fr).astype(E.dtype) @ E
    if T_world_model is not None:
        T = T @ check_trailing("T_world_model", T_world_model, (4, 4))
    return T


class Projection(NamedTuple):
    """Result of ``project``.

    - ``pixels``: OpenCV pixels (u, v), origin at the centre of the top-left
      pixel, v down. NaN where ``in_front`` is False: a point behind the eye has
      no image and is never silently projected.
    - ``pixels_seed``: the seed's pixels of (3.49), origin bottom-left (NaN likewise).
    - ``ndc``: canonical coordinates after T_can and the divide, z ∈ [−1, 1]
      inside the frustum (+1 on the near plane); NaN where not in front.
    - ``depth``: −z in the eye frame (positive in front of the eye).
    - ``in_front``: z_eye < 0 (the eye looks down −z); a point within √tiny of the
      eye's plane (1.5e-154 in float64, 1.1e-19 in float32) counts as not in front,
      so gradients stay finite.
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

    NaN or infinite inputs (points, transforms, ``ipd``) raise ``ValueError``
    naming the argument when concrete; under ``jit`` nothing can be checked, and a
    NaN input gives NaN pixels with ``in_front``/``in_frustum`` False. A concrete
    ``T_eye_world`` must be rigid (its rotation block a rotation to
    ``ROTATION_TOLERANCE``, last row (0, 0, 0, 1)); a concrete ``T_world_model`` may
    scale but must be invertible.
    """
    W, H = check_image_size(image_size)
    pts = check_trailing("points_world", points_world, (3,), finite=True, host=True)
    T = check_eye_inputs(T_eye_world, ipd, which)
    Twm = None if T_world_model is None else check_trailing("T_world_model", T_world_model, (4, 4), finite=True,
                                                              host=True)
    fr = check_frustum(frustum)
    check_rigid("T_eye_world", T)       # values known (not under jit): a zero or scaled T gives NaN or wrong pixels
    if Twm is not None:
        check_invertible("T_world_model", Twm)   # a model transform may scale, but not collapse
    if any_traced(pts, T, fr, ipd, Twm):   # inside the caller's jit/vmap/grad: traced with it
        return _project(pts, T, fr, ipd, Twm, W=W, H=H, which=which)
    # Concrete inputs, checked above: one compiled program per shape, not one per operation.
    return _project_jit(pts, T, fr, None if ipd is None else as_float_array("ipd", ipd), Twm, W=W, H=H,
                        which=which)


def _project(pts, T_eye_world, fr, ipd, T_world_model, *, W: int, H: int, which: str) -> Projection:
    """``project`` on checked inputs."""
    pts = jnp.asarray(pts)
    E = eye_from_world(T_eye_world, ipd, which)
    if T_world_model is not None:
        E = E @ jnp.asarray(T_world_model)
    fr = fr.astype(pts.dtype)
    # One 4×4, T_can·T_eye(·T_rb): rows 0–2 give the homogeneous canonical
    # coordinates (3.45, 3.47); row 3 is (0, 0, 1, 0)·E, so w is z in the eye frame.
    M = canonical_view_matrix(fr) @ E.astype(pts.dtype)
    # Each coordinate as its own (*batch) array: XLA then runs every output as one
    # vectorised loop over the points (an einsum over the size-3 axis does not).
    x, y, z = pts[..., 0], pts[..., 1], pts[..., 2]
    v0, v1, v2, w = (_affine_row(M[..., i, :], x, y, z) for i in range(4))
    # In front: z_eye < −√tiny (1.5e-154 in float64, 1.1e-19 in float32). Closer to the eye's plane,
    # 1/w² overflows and the gradient would be inf/NaN; such a point is treated as not in front.
    in_front = w < -float(np.sqrt(np.finfo(pts.dtype).tiny))
    w_safe = jnp.where(in_front, w, -jnp.ones_like(w))      # double-where: never 1/0
    nan = jnp.asarray(jnp.nan, dtype=pts.dtype)
    # v/w, not v·(1/w): 1/w of a point beyond 1e307 is subnormal and XLA flushes it to zero, which
    # put such points at the image centre.
    ndc = [jnp.where(in_front, vi / w_safe, nan) for vi in (v0, v1, v2)]
    inside = (jnp.abs(ndc[0]) <= 1.0) & (jnp.abs(ndc[1]) <= 1.0) & (jnp.abs(ndc[2]) <= 1.0)
    # T_vp (3.49) rows x, y on (ndc, 1), then the OpenCV pixel map: both from their own homes.
    with jax.ensure_compile_time_eval():
        vp_rows = np.asarray(viewport_matrix((W, H)), np.float64)[:2]
    seed = _apply_affine_rows(vp_rows, ndc)
    pixels = _apply_affine_rows(_affine_rows(lambda q: seed_to_opencv_pixels(q, (W, H)), 2), seed)
    return Projection(
        pixels=_stack_last(pixels),
        pixels_seed=_stack_last(seed),
        ndc=_stack_last(ndc),
        depth=-w,
        in_front=in_front,
        in_frustum=in_front & inside,
    )


_project_jit = jax.jit(_project, static_argnames=("W", "H", "which"))


def _affine_rows(f, k: int) -> np.ndarray:
    """[A | b], shape (m, k + 1), of an affine map f on (k,) vectors, read off at e_j and 0."""
    with jax.ensure_compile_time_eval():
        at = np.asarray(f(jnp.asarray(np.vstack([np.eye(k), np.zeros((1, k))]))), np.float64)
    b = at[-1]
    return np.column_stack([(at[:-1] - b).T, b])


def _affine_row(m: Float[Array, "*batch 4"], x, y, z):
    """One row of a 4×4 applied to (x, y, z, 1), each coordinate its own array."""
    return m[..., 0] * x + m[..., 1] * y + m[..., 2] * z + m[..., 3]


def _apply_affine_rows(Ab: np.ndarray, comps: list) -> list:
    """out_i = Σ_j A_ij·comps_j + b_i for a constant [A | b], skipping zero terms.

    Skipping keeps identities and sign flips exact (and costs nothing per point);
    the coefficients enter as Python floats so float32 inputs stay float32.
    """
    out = []
    for row in Ab:
        acc = None
        for a, c in zip(row[:-1], comps):
            if a != 0:
                term = c if a == 1 else float(a) * c
                acc = term if acc is None else acc + term
        if acc is None:
            acc = jnp.full_like(comps[0], float(row[-1]))
        elif row[-1] != 0:
            acc = acc + float(row[-1])
        out.append(acc)
    return out


def _stack_last(comps: list) -> Array:
    """``jnp.stack(comps, -1)`` written as selects on the last index.

    On XLA's CPU backend these selects fuse into the producers' loops, where a
    concatenate along a size-2/3 trailing axis does not (BENCHMARKS.md, Target 3).
    """
    k = len(comps)
    idx = jnp.arange(k)
    out = comps[-1][..., None]
    for j in range(k - 2, -1, -1):
        out = jnp.where(idx == j, comps[j][..., None], out)
    return out
