"""The eye transform (3.35)-(3.36) and look-at (3.37)-(3.38).

Convention: the eye looks down its own −z axis, x right, y up (Fig. 3.14).
``R_world_eye`` (the chapter's R_eye, 3.35) has the eye's axes x̂, ŷ, ẑ written
in world coordinates as its columns. ``T_eye_world = R_world_eyeᵀ · translate(−e)``
(3.36) maps world points to eye coordinates.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._checks import any_traced, check_trailing, is_concrete, safe_norm
from ..geometry._rigid import rigid_transform

Vec3 = Float[Array, "*batch 3"]


def eye_transform(position: Vec3, R_world_eye: Float[Array, "*batch 3 3"]) -> Float[Array, "*batch 4 4"]:
    """T_eye (3.36): world → eye, for the eye at ``position`` with orientation ``R_world_eye``."""
    e = check_trailing("position", position, (3,), finite=True)
    R = check_trailing("R_world_eye", R_world_eye, (3, 3), finite=True)
    Rt = jnp.swapaxes(R, -1, -2)
    return rigid_transform(Rt, -jnp.einsum("...ij,...j->...i", Rt, e))


def _unit(v, fallback):
    n, zero = safe_norm(v, keepdims=True)
    return jnp.where(zero, fallback, v / jnp.where(zero, jnp.ones_like(n), n))


def _check_distinct(e, p) -> None:
    """Refuse a concrete ``target`` equal to ``position`` (no look direction)."""
    if is_concrete(p) and is_concrete(e):
        d = np.asarray(p, dtype=np.float64) - np.asarray(e, dtype=np.float64)
        if np.any(np.sum(d * d, -1) == 0):
            raise ValueError("arguments `target` and `position` coincide, so the look direction has zero length.")


def look_at_rotation(position: Vec3, target: Vec3, up: Vec3) -> Float[Array, "*batch 3 3"]:
    """R_world_eye for an eye at ``position`` looking at ``target`` with ``up`` (3.37)-(3.38).

    ĉ = (p − e)/‖p − e‖, ẑ = −ĉ, x̂ = (û × ẑ)/‖û × ẑ‖ (the normalisation the
    text omits, erratum 3), ŷ = ẑ × x̂.

    Degenerate cases, with defined values and finite gradients:

    - ``up`` parallel to the view direction (‖û × ẑ‖ ≤ 1e-9·‖û‖, where roll is
      undefined): x̂ is taken from the world axis least aligned with ẑ
      (x before y before z on ties), made orthogonal to ẑ, so that, e.g., an eye
      looking straight down with up = +y gets x̂ = +x.
    - ``target == position``: a concrete input raises ``ValueError``; under
      tracing the eye looks down world −z.
    - a zero ``up``: treated like the parallel case.
    - NaN or infinite inputs: a concrete input raises ``ValueError`` naming the
      argument; under tracing NaN in gives NaN out.
    """
    e = check_trailing("position", position, (3,), finite=True)
    p = check_trailing("target", target, (3,), finite=True)
    u = check_trailing("up", up, (3,), finite=True)
    _check_distinct(e, p)
    e, p, u = jnp.broadcast_arrays(e, p, u)
    minus_z = jnp.zeros_like(e).at[..., 2].set(-1.0)
    c = _unit(p - e, minus_z)
    z = -c
    x_raw = jnp.cross(u, z)
    u_norm, _ = safe_norm(u, keepdims=True)
    x_norm, _ = safe_norm(x_raw, keepdims=True)
    degenerate = x_norm <= 1e-9 * u_norm
    # Fallback axis: the world basis vector least aligned with z.
    k = jnp.argmin(jnp.abs(z), axis=-1)
    a = jnp.eye(3, dtype=z.dtype)[k]
    x_alt = a - jnp.sum(a * z, -1, keepdims=True) * z
    x_src = jnp.where(degenerate, x_alt, x_raw)
    x = _unit(x_src, jnp.zeros_like(x_src).at[..., 0].set(1.0))
    y = jnp.cross(z, x)
    return jnp.stack([x, y, z], -1)


def look_at(position: Vec3, target: Vec3, up: Vec3) -> Float[Array, "*batch 4 4"]:
    """T_eye_world of an eye at ``position`` looking at ``target`` (3.36)-(3.38)."""
    if any_traced(position, target, up):
        return _look_at(position, target, up)
    e, p, u = (check_trailing(n, v, (3,), finite=True, host=True)
               for n, v in (("position", position), ("target", target), ("up", up)))
    _check_distinct(e, p)
    # Concrete inputs, checked above: one compiled program per shape, not one per operation.
    return _look_at_jit(e, p, u)


def _look_at(position, target, up):
    return eye_transform(position, look_at_rotation(position, target, up))


_look_at_jit = jax.jit(_look_at)
