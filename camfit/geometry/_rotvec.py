"""Rotation vectors (axis · angle, OpenCV's ``rvec``) to and from matrices.

The single home of the rotation-vector ↔ matrix map; it goes through unit
quaternions (``quat_exp``/``quat_log``), so it is finite and differentiable at
the identity and at angle π.
"""

from __future__ import annotations

from jaxtyping import Array, Float

from ._quaternion import quat_exp, quat_from_matrix, quat_log, quat_to_matrix


def rotvec_to_matrix(rotvec: Float[Array, "*batch 3"]) -> Float[Array, "*batch 3 3"]:
    """Rotation matrix of the rotation vector ω (Rodrigues' formula, = cv2.Rodrigues)."""
    return quat_to_matrix(quat_exp(rotvec))


def matrix_to_rotvec(R: Float[Array, "*batch 3 3"]) -> Float[Array, "*batch 3"]:
    """Rotation vector (angle ∈ [0, π]) of a rotation matrix (= cv2.Rodrigues the other way)."""
    return quat_log(quat_from_matrix(R))
