"""The view frustum (l, r, b, t, n, f) of §3.5 and its field-of-view angles (OpenXR).

Convention (the seed's): the eye looks down −z, so the near and far planes are
z = n and z = f with **f < n < 0**. The frustum's window on the near plane spans
x ∈ [l, r], y ∈ [b, t]. A frustum is an array ``(*batch, 6)`` in the order
``(l, r, b, t, n, f)``; field-of-view angles are ``(*batch, 4)`` in OpenXR's
order ``(angle_left, angle_right, angle_up, angle_down)`` with
angle_left = atan(l/|n|) (negative when the frustum reaches left of the axis),
angle_right = atan(r/|n|), angle_up = atan(t/|n|), angle_down = atan(b/|n|).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._checks import any_traced, check_trailing, is_concrete

Frustum = Float[Array, "*batch 6"]
FovAngles = Float[Array, "*batch 4"]

FRUSTUM_FIELDS = ("l", "r", "b", "t", "n", "f")
FOV_FIELDS = ("angle_left", "angle_right", "angle_up", "angle_down")


def make_frustum(l, r, b, t, n, f) -> Frustum:
    """Stack the six planes into a frustum array (validated when concrete)."""
    planes = (l, r, b, t, n, f)
    if any_traced(*planes):
        parts = jnp.broadcast_arrays(*[jnp.asarray(v, dtype=jnp.result_type(float)) for v in planes])
        return check_frustum(jnp.stack(parts, -1))
    # Concrete planes: stacked on the host, one transfer (no compiled program per operation).
    arrays = []
    for name, v in zip("lrbtnf", planes):
        try:
            arrays.append(np.asarray(v, dtype=jnp.result_type(float)))
        except (TypeError, ValueError) as err:
            raise ValueError(f"argument `{name}` must be a number or an array of numbers, got {v!r}.") from err
    try:
        parts = np.broadcast_arrays(*arrays)
    except ValueError as err:
        raise ValueError("arguments `l`, `r`, `b`, `t`, `n`, `f` have shapes that do not broadcast together: "
                         f"{[a.shape for a in arrays]}.") from err
    return check_frustum(jnp.asarray(np.stack(parts, -1)))


def check_frustum(frustum, name: str = "frustum") -> Frustum:
    """Check shape ``(*batch, 6)`` and, for concrete values, l < r, b < t and f < n < 0."""
    fr = check_trailing(name, frustum, (6,))
    if is_concrete(fr):
        a = np.asarray(fr, dtype=np.float64)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"argument `{name}` holds NaN or infinite values.")
        l, r, b, t, n, f = np.moveaxis(a, -1, 0)
        if np.any(n >= 0):
            raise ValueError(f"argument `{name}` must have n < 0 (the eye looks down −z), got n = {n.max()}.")
        if np.any(f >= n):
            raise ValueError(f"argument `{name}` must have f < n (the far plane beyond the near one).")
        if np.any(l >= r):
            raise ValueError(f"argument `{name}` must have l < r.")
        if np.any(b >= t):
            raise ValueError(f"argument `{name}` must have b < t.")
    return fr


def frustum_to_fov(frustum: Frustum) -> FovAngles:
    """OpenXR angles (left, right, up, down) of a frustum; only l/|n|, r/|n|, b/|n|, t/|n| matter."""
    fr = check_frustum(frustum)
    l, r, b, t, n = fr[..., 0], fr[..., 1], fr[..., 2], fr[..., 3], fr[..., 4]
    an = -n
    return jnp.stack([jnp.arctan(l / an), jnp.arctan(r / an), jnp.arctan(t / an), jnp.arctan(b / an)], -1)


def fov_to_frustum(fov: FovAngles, near, far) -> Frustum:
    """The frustum with the given OpenXR angles and near/far planes (n, f < 0): l = |n|·tan(angle_left), …"""
    fov = check_trailing("fov", fov, (4,))
    near = jnp.asarray(near, dtype=fov.dtype)
    far = jnp.asarray(far, dtype=fov.dtype)
    if is_concrete(fov):
        a = np.asarray(fov, dtype=np.float64)
        if np.any(np.abs(a) >= np.pi / 2):
            raise ValueError("argument `fov` must hold angles strictly between −π/2 and π/2.")
        if np.any(a[..., 0] >= a[..., 1]) or np.any(a[..., 3] >= a[..., 2]):
            raise ValueError("argument `fov` must have angle_left < angle_right and angle_down < angle_up.")
    an = -near
    left, right, up, down = fov[..., 0], fov[..., 1], fov[..., 2], fov[..., 3]
    n_b, f_b = jnp.broadcast_arrays(jnp.broadcast_to(near, left.shape), jnp.broadcast_to(far, left.shape))
    return check_frustum(
        jnp.stack([an * jnp.tan(left), an * jnp.tan(right), an * jnp.tan(down), an * jnp.tan(up), n_b, f_b], -1)
    )
