"""Rigid-body transforms as 4×4 homogeneous matrices (3.3), (3.21)-(3.26).

Naming: ``T_a_b`` maps points written in frame ``b`` to frame ``a``; so
``T_eye_world @ p_world = p_eye`` and ``T_a_b @ T_b_c = T_a_c``.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from .._checks import check_trailing

Mat4 = Float[Array, "*batch 4 4"]


def translation_matrix(t: Float[Array, "*batch 3"]) -> Mat4:
    """The homogeneous translation by ``t`` (3.3 in matrix form; the right factor of 3.26)."""
    t = check_trailing("t", t, (3,))
    eye = jnp.broadcast_to(jnp.eye(3, dtype=t.dtype), t.shape[:-1] + (3, 3))
    return rigid_transform(eye, t)


def rigid_transform(R: Float[Array, "*batch 3 3"], t: Float[Array, "*batch 3"]) -> Mat4:
    """T_rb = [[R, t], [0, 1]] (3.21): rotate by ``R`` first, then translate by ``t`` (3.20)."""
    R = check_trailing("R", R, (3, 3))
    t = check_trailing("t", t, (3,))
    batch = jnp.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    dtype = jnp.result_type(R.dtype, t.dtype)
    R = jnp.broadcast_to(R, batch + (3, 3)).astype(dtype)
    t = jnp.broadcast_to(t, batch + (3,)).astype(dtype)
    top = jnp.concatenate([R, t[..., None]], -1)
    bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], dtype=dtype), batch + (1, 4))
    return jnp.concatenate([top, bottom], -2)


def rigid_rotation(T: Mat4) -> Float[Array, "*batch 3 3"]:
    """The rotation block R of a rigid transform."""
    T = check_trailing("T", T, (4, 4))
    return T[..., :3, :3]


def rigid_translation(T: Mat4) -> Float[Array, "*batch 3"]:
    """The translation column t of a rigid transform."""
    T = check_trailing("T", T, (4, 4))
    return T[..., :3, 3]


def rigid_inverse(T: Mat4) -> Mat4:
    """Closed-form inverse of a rigid transform (3.26): [[Rᵀ, −Rᵀt], [0, 1]].

    Undo the translation first, then the rotation. (3.23), [[Rᵀ, −t], [0, 1]],
    is the wrong order, as the chapter itself says (erratum 5).
    """
    T = check_trailing("T", T, (4, 4))
    Rt = jnp.swapaxes(T[..., :3, :3], -1, -2)
    t = T[..., :3, 3]
    return rigid_transform(Rt, -jnp.einsum("...ij,...j->...i", Rt, t))


def compose(*transforms: Mat4) -> Mat4:
    """Product T₁ T₂ … Tₖ of homogeneous transforms (applied right to left, §3.2)."""
    if not transforms:
        raise ValueError("argument `transforms` must hold at least one 4×4 matrix.")
    out = check_trailing("transforms[0]", transforms[0], (4, 4))
    for i, T in enumerate(transforms[1:], 1):
        out = out @ check_trailing(f"transforms[{i}]", T, (4, 4))
    return out


def transform_points(T: Mat4, points: Float[Array, "*batch 3"]) -> Float[Array, "*batch 3"]:
    """Apply an affine 4×4 transform to 3D points (3.22): R p + t, broadcasting T over the points."""
    T = check_trailing("T", T, (4, 4))
    points = check_trailing("points", points, (3,))
    return jnp.einsum("...ij,...j->...i", T[..., :3, :3], points) + T[..., :3, 3]
