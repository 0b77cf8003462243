"""Rotation vectors (axis · angle, OpenCV's ``rvec``) to and from matrices.

The single home of the rotation-vector ↔ matrix map; it goes through unit
quaternions (``quat_exp``/``quat_log``), so it is finite and differentiable at
the identity and at angle π.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._checks import check_trailing, safe_norm
from ._quaternion import quat_exp, quat_from_matrix, quat_log, quat_to_matrix


def rotvec_to_matrix(rotvec: Float[Array, "*batch 3"]) -> Float[Array, "*batch 3 3"]:
    """Rotation matrix of the rotation vector ω (Rodrigues' formula, = cv2.Rodrigues)."""
    return quat_to_matrix(quat_exp(rotvec))


def matrix_to_rotvec(R: Float[Array, "*batch 3 3"]) -> Float[Array, "*batch 3"]:
    """Rotation vector (angle ∈ [0, π]) of a rotation matrix (= cv2.Rodrigues the other way)."""
    return quat_log(quat_from_matrix(R))


def rotation_angle(R_a: Float[Array, "*batch 3 3"], R_b: Float[Array, "*batch 3 3"] | None = None
                   ) -> Float[Array, "*batch"]:
    """The rotation angle (radians, in [0, π]) of R_a·R_bᵀ, or of R_a alone: the one rotation-error formula.

    θ = atan2(‖vee(D − Dᵀ)‖/2, (tr D − 1)/2), accurate near 0 and near π (where acos of the trace is not).
    numpy in, numpy out; jax arrays otherwise.
    """
    mod = np if isinstance(R_a, np.ndarray) and (R_b is None or isinstance(R_b, np.ndarray)) else jnp
    D = R_a if R_b is None else R_a @ mod.swapaxes(R_b, -1, -2)
    vee = mod.stack([D[..., 2, 1] - D[..., 1, 2], D[..., 0, 2] - D[..., 2, 0], D[..., 1, 0] - D[..., 0, 1]], -1)
    s = np.linalg.norm(vee, axis=-1) if mod is np else safe_norm(vee)[0]   # safe_norm: finite gradient at 0
    return mod.arctan2(s / 2, (D[..., 0, 0] + D[..., 1, 1] + D[..., 2, 2] - 1) / 2)


def rotvec_right_jacobian(rotvec: Float[Array, "*batch 3"]) -> Float[Array, "*batch 3 3"]:
    """The right Jacobian J_r(ω) of the exponential map: Exp(ω + ε) = Exp(ω)·Exp(J_r(ω)·ε) to first order.

    J_r(ω) = I − (1 − cos θ)/θ²·[ω]ₓ + (θ − sin θ)/θ³·[ω]ₓ² (θ = ‖ω‖). So the derivative of R_ref·Exp(ω) with
    respect to ω_k is R_ref·Exp(ω)·[J_r(ω)·e_k]ₓ: the tangent-space update of a rotation. Near θ = 0 the series
    1/2 − θ²/24 and 1/6 − θ²/120 keep value and gradients exact and finite (J_r(0) = I).
    """
    w = check_trailing("rotvec", rotvec, (3,), finite=True)
    sq = jnp.sum(w * w, -1)
    small = sq < 1e-12
    sq_safe = jnp.where(small, jnp.ones_like(sq), sq)
    theta = jnp.sqrt(sq_safe)
    a = jnp.where(small, 0.5 - sq / 24.0, (1.0 - jnp.cos(theta)) / sq_safe)
    b = jnp.where(small, 1.0 / 6.0 - sq / 120.0, (theta - jnp.sin(theta)) / (sq_safe * theta))
    x, y, z = w[..., 0], w[..., 1], w[..., 2]
    zero = jnp.zeros_like(x)
    K = jnp.stack([jnp.stack([zero, -z, y], -1), jnp.stack([z, zero, -x], -1), jnp.stack([-y, x, zero], -1)], -2)
    eye = jnp.eye(3, dtype=w.dtype)
    return eye - a[..., None, None] * K + b[..., None, None] * (K @ K)
