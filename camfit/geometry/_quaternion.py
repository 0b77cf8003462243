"""Unit quaternions (w, x, y, z) as rotations (3.28)-(3.34).

Convention: a quaternion is ``(a, b, c, d) = (w, x, y, z)``, scalar first, as in
the chapter (3.28). Arrays have shape ``(*batch, 4)``; every function broadcasts
over the leading axes.

Non-unit quaternions (the one policy): every function that *reads a quaternion
as a rotation* (``quat_rotate``, ``quat_to_matrix``, ``quat_to_axis_angle``,
``quat_log``, ``quat_slerp``) first normalises it, so ``q`` and ``s·q`` (s ≠ 0)
are the same rotation. The zero quaternion is no rotation: a concrete one raises
``ValueError``; a traced one (inside jit) is read as the identity, with finite
gradients. NaN or infinite components (and angles, points) raise ``ValueError``
naming the argument when concrete; under jit nothing can be checked and NaN in
gives NaN out. The algebraic functions (``quat_multiply``, ``quat_conjugate``)
work on any quaternion, and ``quat_inverse`` is the true inverse q*/|q|².
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._checks import check_finite, check_trailing, concrete_values, is_concrete, safe_norm
from ._valid import check_rotation

Quat = Float[Array, "*batch 4"]


def _split(q):
    return q[..., 0], q[..., 1], q[..., 2], q[..., 3]


def quat_identity(dtype=None) -> Float[Array, "4"]:
    """The identity rotation (1, 0, 0, 0)."""
    return jnp.array([1.0, 0.0, 0.0, 0.0], dtype=dtype)


def quat_multiply(q1: Quat, q2: Quat) -> Quat:
    """Hamilton product ``q1 * q2`` (3.33): rotating by ``q2`` first, then ``q1``."""
    q1 = check_trailing("q1", q1, (4,), finite=True)
    q2 = check_trailing("q2", q2, (4,), finite=True)
    a1, b1, c1, d1 = _split(q1)
    a2, b2, c2, d2 = _split(q2)
    return jnp.stack(
        [
            a1 * a2 - b1 * b2 - c1 * c2 - d1 * d2,
            a1 * b2 + a2 * b1 + c1 * d2 - c2 * d1,
            a1 * c2 + a2 * c1 + b2 * d1 - b1 * d2,
            a1 * d2 + a2 * d1 + b1 * c2 - b2 * c1,
        ],
        axis=-1,
    )


def quat_conjugate(q: Quat) -> Quat:
    """The conjugate (a, −b, −c, −d); for a unit quaternion it is the inverse rotation."""
    q = check_trailing("q", q, (4,), finite=True)
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_inverse(q: Quat) -> Quat:
    """The multiplicative inverse q*/|q|² (equal to the conjugate for a unit quaternion)."""
    q = check_trailing("q", q, (4,), finite=True)
    _reject_zero(q)
    sq = jnp.sum(q * q, -1, keepdims=True)
    sq = jnp.where(sq == 0, jnp.ones_like(sq), sq)
    return quat_conjugate(q) / sq


def _reject_zero(q, name: str = "q") -> None:
    # Exactly zero, component by component: a sum of squares would underflow to 0 for a tiny (valid)
    # quaternion such as 1e-200·q and overflow for a huge one.
    if is_concrete(q) and bool(np.any(np.all(np.asarray(q) == 0, -1))):
        raise ValueError(f"argument `{name}` holds a zero quaternion, which is no rotation.")


def quat_normalize(q: Quat) -> Quat:
    """Scale ``q`` to unit norm (the zero quaternion: see the module's policy).

    ``q`` is first divided by its largest |component|, so the norm neither overflows
    (``[1e160, 1e160, 0, 0]``) nor underflows (``1e-170·q``). NaN or infinite
    components raise ``ValueError`` when concrete; under ``jit`` they give NaN.
    """
    q = check_trailing("q", q, (4,), finite=True)
    _reject_zero(q)
    m = jnp.max(jnp.abs(q), axis=-1, keepdims=True)
    q = q / jnp.where(m == 0, jnp.ones_like(m), jax.lax.stop_gradient(m))
    n, zero = safe_norm(q, keepdims=True)
    ident = jnp.zeros_like(q).at[..., 0].set(1.0)
    return jnp.where(zero, ident, q / jnp.where(zero, jnp.ones_like(n), n))


def quat_canonical(q: Quat) -> Quat:
    """The representative of {q, −q} (the same rotation, Fig. 3.12) with w > 0.

    Where w = 0 exactly, the first non-zero of (x, y, z) is made positive, so the
    choice is unique for every rotation.
    """
    q = check_trailing("q", q, (4,), finite=True)
    w, x, y, z = _split(q)
    lead = jnp.where(w != 0, w, jnp.where(x != 0, x, jnp.where(y != 0, y, z)))
    sign = jnp.where(lead < 0, -1.0, 1.0).astype(q.dtype)
    return q * sign[..., None]


def quat_rotate(q: Quat, p: Float[Array, "*batch 3"]) -> Float[Array, "*batch 3"]:
    """Rotate the point ``p`` by ``q`` as the vector part of q·(0, p)·q⁻¹ (3.34).

    The point enters as the pure quaternion (0, x, y, z) (erratum 2 in
    CONVENTIONS.md: not (x, y, z, 1)).
    """
    q = quat_normalize(q)
    p = check_trailing("p", p, (3,), finite=True)
    p4 = jnp.concatenate([jnp.zeros_like(p[..., :1]), p], -1)
    return quat_multiply(quat_multiply(q, p4), quat_conjugate(q))[..., 1:]


def quat_to_matrix(q: Quat) -> Float[Array, "*batch 3 3"]:
    """The rotation matrix of ``q`` by (3.32), after normalising ``q``."""
    q = quat_normalize(q)
    a, b, c, d = _split(q)
    rows = [
        [2 * (a * a + b * b) - 1, 2 * (b * c - a * d), 2 * (b * d + a * c)],
        [2 * (b * c + a * d), 2 * (a * a + c * c) - 1, 2 * (c * d - a * b)],
        [2 * (b * d - a * c), 2 * (c * d + a * b), 2 * (a * a + d * d) - 1],
    ]
    return jnp.stack([jnp.stack(r, -1) for r in rows], -2)


def quat_from_matrix(R: Float[Array, "*batch 3 3"]) -> Quat:
    """The canonical unit quaternion (w ≥ 0, see ``quat_canonical``) of a rotation matrix, by Shepperd's method.

    Of the four algebraically equal formulas the one with the largest pivot
    (1 + trace, or 1 + 2R_ii − trace) is used, so the square root never sees a
    small or negative number: accurate at angle π and everywhere else, with
    finite gradients. A slightly non-orthogonal ``R`` (within ``ROTATION_TOLERANCE``) gives the quaternion
    of a nearby rotation; a concrete non-rotation (zero, singular, a reflection) raises ``ValueError``.
    """
    R = check_trailing("R", R, (3, 3), finite=True)
    check_rotation("R", R)
    r00, r11, r22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = r00 + r11 + r22
    pivots = jnp.stack([1 + tr, 1 + 2 * r00 - tr, 1 + 2 * r11 - tr, 1 + 2 * r22 - tr], -1)
    k = jnp.argmax(pivots, -1)
    # Each candidate is divided by its own 2*sqrt(pivot); unselected pivots may be
    # <= 0, so they are clamped before the sqrt (the double-where guard).
    s = 2.0 * jnp.sqrt(jnp.maximum(pivots, 1e-30))
    d21 = R[..., 2, 1] - R[..., 1, 2]
    d02 = R[..., 0, 2] - R[..., 2, 0]
    d10 = R[..., 1, 0] - R[..., 0, 1]
    s01 = R[..., 0, 1] + R[..., 1, 0]
    s02 = R[..., 0, 2] + R[..., 2, 0]
    s12 = R[..., 1, 2] + R[..., 2, 1]
    cand = jnp.stack(
        [
            jnp.stack([s[..., 0] / 4, d21 / s[..., 0], d02 / s[..., 0], d10 / s[..., 0]], -1),
            jnp.stack([d21 / s[..., 1], s[..., 1] / 4, s01 / s[..., 1], s02 / s[..., 1]], -1),
            jnp.stack([d02 / s[..., 2], s01 / s[..., 2], s[..., 2] / 4, s12 / s[..., 2]], -1),
            jnp.stack([d10 / s[..., 3], s02 / s[..., 3], s12 / s[..., 3], s[..., 3] / 4], -1),
        ],
        -2,
    )
    q = jnp.take_along_axis(cand, k[..., None, None], axis=-2)[..., 0, :]
    q = quat_canonical(q)  # also unique for half turns (w = 0), where both signs have w ≥ 0
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def quat_from_axis_angle(axis: Float[Array, "*batch 3"], angle: Float[Array, "*batch"]) -> Quat:
    """(3.30): q = (cos θ/2, v sin θ/2). The axis is normalised.

    A zero axis has no direction: with angle 0 (as ``quat_to_axis_angle`` gives the identity) it is the
    identity; with any other concrete angle it raises ``ValueError``; traced, it gives the identity.
    """
    axis = check_trailing("axis", axis, (3,), finite=True)
    angle = jnp.asarray(angle, dtype=axis.dtype)
    check_finite("angle", angle)
    vals = concrete_values((axis, angle))
    if vals is not None:
        a, t = (np.asarray(x) for x in vals)
        if bool(np.any(np.all(a == 0, -1) & (t != 0))):
            raise ValueError("argument `axis` holds a zero vector, which has no direction, for a non-zero `angle`.")
    n, zero = safe_norm(axis, keepdims=True)
    v = jnp.where(zero, jnp.zeros_like(axis), axis / jnp.where(zero, jnp.ones_like(n), n))
    half = jnp.where(zero[..., 0], jnp.zeros_like(angle), 0.5 * angle)   # the identity, a unit quaternion
    return jnp.concatenate([jnp.cos(half)[..., None], v * jnp.sin(half)[..., None]], -1)


def quat_to_axis_angle(q: Quat) -> tuple[Float[Array, "*batch 3"], Float[Array, "*batch"]]:
    """Axis and angle θ ∈ [0, π] of the rotation ``q`` (the robust form of 3.31).

    (3.31)'s θ = 2·acos(a), v = (b,c,d)/√(1−a²) is singular at a = ±1 (erratum 4);
    here θ = 2·atan2(‖(b,c,d)‖, |a|) on the canonical sign. At the identity the
    axis is undefined (Fig. 3.11); it is returned as (0, 0, 0) with θ = 0.
    """
    q = quat_canonical(quat_normalize(q))
    v = q[..., 1:]
    n, zero = safe_norm(v, keepdims=True)
    axis = jnp.where(zero, jnp.zeros_like(v), v / jnp.where(zero, jnp.ones_like(n), n))
    angle = 2.0 * jnp.arctan2(n[..., 0], q[..., 0])
    return axis, angle


def quat_exp(rotvec: Float[Array, "*batch 3"]) -> Quat:
    """Quaternion of the rotation vector ω = θ·v (the exponential map; Rodrigues' vector).

    Uses the series sin(θ/2)/θ ≈ 1/2 − θ²/48 near θ = 0, so value and gradients
    are exact and finite at the identity.
    """
    rotvec = check_trailing("rotvec", rotvec, (3,), finite=True)
    sq = jnp.sum(rotvec * rotvec, -1)
    small = sq < 1e-12
    sq_safe = jnp.where(small, jnp.ones_like(sq), sq)
    theta = jnp.sqrt(sq_safe)
    sinc_half = jnp.where(small, 0.5 - sq / 48.0, jnp.sin(0.5 * theta) / theta)
    cos_half = jnp.where(small, 1.0 - sq / 8.0, jnp.cos(0.5 * theta))
    return jnp.concatenate([cos_half[..., None], rotvec * sinc_half[..., None]], -1)


def quat_log(q: Quat) -> Float[Array, "*batch 3"]:
    """Rotation vector θ·v (θ ∈ [0, π]) of ``q``: the inverse of ``quat_exp``.

    q and −q give the same vector. Near the identity the series
    2·atan2(s, w)/s ≈ (2/w)(1 − s²/(3w²)) keeps gradients finite.
    """
    q = quat_canonical(quat_normalize(q))
    w, v = q[..., 0], q[..., 1:]
    sq = jnp.sum(v * v, -1)
    small = sq < 1e-12
    s = jnp.sqrt(jnp.where(small, jnp.ones_like(sq), sq))
    w_safe = jnp.where(small, w, jnp.ones_like(w))
    factor = jnp.where(
        small,
        2.0 / w_safe * (1.0 - sq / (3.0 * w_safe * w_safe)),
        2.0 * jnp.arctan2(s, w) / s,
    )
    return v * factor[..., None]


def quat_slerp(q0: Quat, q1: Quat, t: Float[Array, "*batch"]) -> Quat:
    """Spherical linear interpolation from ``q0`` (t = 0) to ``q1`` (t = 1) along the shorter arc.

    Computed as q0 · exp(t · log(q0⁻¹ q1)), which is exact for t ∈ [0, 1], finite
    when q0 = ±q1, and takes the short way (q1 is flipped to the hemisphere of q0).
    """
    q0 = check_trailing("q0", q0, (4,), finite=True)
    q1 = check_trailing("q1", q1, (4,), finite=True)
    _reject_zero(q0, "q0")
    _reject_zero(q1, "q1")
    q0 = quat_normalize(q0)
    q1 = quat_normalize(q1)
    t = jnp.asarray(t, dtype=q0.dtype)
    check_finite("t", t)
    rel = quat_multiply(quat_conjugate(q0), q1)
    omega = quat_log(rel)
    return quat_multiply(q0, quat_exp(omega * t[..., None]))
