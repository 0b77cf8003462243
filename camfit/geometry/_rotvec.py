"""Rotation vectors (axis · angle, OpenCV's ``rvec``) to and from matrices.

The single home of the rotation-vector ↔ matrix map; it goes through unit
quaternions (``quat_exp``/``quat_log``), so it is finite and differentiable at
the identity and at angle π.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._checks import safe_norm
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
