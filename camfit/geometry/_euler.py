"""Yaw, pitch and roll (3.16)-(3.19) and the way back from a matrix, with gimbal lock (3.27).

Convention (the chapter's): roll γ is about z (3.16), pitch β about x (3.17),
yaw α about y (3.18), all counter-clockwise, and R(α, β, γ) = R_y(α) R_x(β) R_z(γ)
(3.19): roll is applied first, yaw last. β ∈ [−π/2, π/2].
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .._checks import as_float_array, broadcast_named, check_trailing

Mat3 = Float[Array, "*batch 3 3"]


def _stack3(rows):
    return jnp.stack([jnp.stack(r, -1) for r in rows], -2)


def rotation_roll(gamma: Float[Array, "*batch"]) -> Mat3:
    """R_z(γ), roll about the z axis (3.16)."""
    g = as_float_array("gamma", gamma)
    c, s, o, z = jnp.cos(g), jnp.sin(g), jnp.ones_like(g), jnp.zeros_like(g)
    return _stack3([[c, -s, z], [s, c, z], [z, z, o]])


def rotation_pitch(beta: Float[Array, "*batch"]) -> Mat3:
    """R_x(β), pitch about the x axis (3.17)."""
    b = as_float_array("beta", beta)
    c, s, o, z = jnp.cos(b), jnp.sin(b), jnp.ones_like(b), jnp.zeros_like(b)
    return _stack3([[o, z, z], [z, c, -s], [z, s, c]])


def rotation_yaw(alpha: Float[Array, "*batch"]) -> Mat3:
    """R_y(α), yaw about the y axis (3.18)."""
    a = as_float_array("alpha", alpha)
    c, s, o, z = jnp.cos(a), jnp.sin(a), jnp.ones_like(a), jnp.zeros_like(a)
    return _stack3([[c, z, s], [z, o, z], [-s, z, c]])


def ypr_to_matrix(yaw, pitch, roll) -> Mat3:
    """R(α, β, γ) = R_y(α) R_x(β) R_z(γ) (3.19); the three angles broadcast together."""
    yaw, pitch, roll = broadcast_named(
        yaw=as_float_array("yaw", yaw), pitch=as_float_array("pitch", pitch), roll=as_float_array("roll", roll)
    )
    return rotation_yaw(yaw) @ rotation_pitch(pitch) @ rotation_roll(roll)


class YawPitchRoll(NamedTuple):
    """Angles of (3.19) recovered from a matrix.

    ``gimbal_lock`` is True where |β| is within ``tol`` of π/2 (3.27). There only
    one combination is determined — α − γ at β = +π/2 and α + γ at β = −π/2 — so
    the roll γ is reported as 0 and the yaw carries the whole combination.
    """

    yaw: Float[Array, "*batch"]
    pitch: Float[Array, "*batch"]
    roll: Float[Array, "*batch"]
    gimbal_lock: Bool[Array, "*batch"]


def _safe_atan2(y, x):
    zero = (y == 0) & (x == 0)
    return jnp.where(zero, jnp.zeros_like(y), jnp.arctan2(jnp.where(zero, 1.0, y), jnp.where(zero, 1.0, x)))


def gimbal_tolerance(dtype) -> float:
    """The default ``tol`` of ``matrix_to_ypr``: 1e-9 in float64, 1e-4 in float32, 1e-2 in 16-bit floats.

    A matrix built at β = ±π/2 has cos β at the rounding level of its dtype (about
    4e-8 in float32, from cos(float32(π/2))), so a fixed 1e-9 would miss the lock
    outside float64; the tolerances sit a few orders above each rounding level.
    """
    bits = jnp.finfo(dtype).bits
    return 1e-9 if bits >= 64 else (1e-4 if bits >= 32 else 1e-2)


def matrix_to_ypr(R: Mat3, tol: float | None = None) -> YawPitchRoll:
    """Yaw, pitch, roll of a rotation matrix, with gimbal lock detected and reported.

    From (3.19): R[1,2] = −sin β, R[0,2] = sin α cos β, R[2,2] = cos α cos β,
    R[1,0] = cos β sin γ, R[1,1] = cos β cos γ. When cos β ≤ ``tol`` (default
    ``gimbal_tolerance(R.dtype)``: 1e-9 in float64, 1e-4 in float32) (gimbal
    lock, 3.27) the matrix reduces to one angle: at β = π/2 it is
    [[cos(α−γ), sin(α−γ), 0], …] and the code returns γ = 0, α = atan2(R01, R00);
    at β = −π/2, α = atan2(−R01, R00). Values and gradients are finite everywhere.
    """
    R = check_trailing("R", R, (3, 3), finite=True)
    tol = gimbal_tolerance(R.dtype) if tol is None else float(tol)
    cb_sq = R[..., 1, 0] ** 2 + R[..., 1, 1] ** 2
    lock = cb_sq <= tol * tol
    cb = jnp.sqrt(jnp.where(lock, jnp.ones_like(cb_sq), cb_sq))
    cb = jnp.where(lock, jnp.zeros_like(cb), cb)
    pitch = _safe_atan2(-R[..., 1, 2], cb)
    yaw_free = _safe_atan2(R[..., 0, 2], R[..., 2, 2])
    roll_free = _safe_atan2(R[..., 1, 0], R[..., 1, 1])
    up = R[..., 1, 2] < 0  # sin β > 0
    yaw_lock = jnp.where(up, _safe_atan2(R[..., 0, 1], R[..., 0, 0]), _safe_atan2(-R[..., 0, 1], R[..., 0, 0]))
    yaw = jnp.where(lock, yaw_lock, yaw_free)
    roll = jnp.where(lock, jnp.zeros_like(roll_free), roll_free)
    return YawPitchRoll(yaw, pitch, roll, lock)
