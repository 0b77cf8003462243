"""2D rotations (3.13) and the classification of linear maps by (3.9)-(3.11)."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._checks import as_float_array


def rotation_2d(theta: Float[Array, "*batch"]) -> Float[Array, "*batch 2 2"]:
    """The 2D rotation by ``theta`` radians counter-clockwise (3.13).

    ``[[cos θ, −sin θ], [sin θ, cos θ]]``; broadcasts over the shape of ``theta``.
    """
    theta = as_float_array("theta", theta)
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack([jnp.stack([c, -s], -1), jnp.stack([s, c], -1)], -2)


class LinearMapKind(NamedTuple):
    """What a square linear map does, by the chapter's three rules.

    ``kind`` is one of ``"rotation"``, ``"reflection"``, ``"scaling"``,
    ``"shear"``, ``"singular"``. ``unit_columns`` is rule (3.9) (no stretched
    axis), ``orthogonal_columns`` rule (3.10) (no shear), ``determinant`` the
    value that (3.11) requires to be +1 (−1 is a mirror).
    """

    kind: str
    unit_columns: bool
    orthogonal_columns: bool
    determinant: float


def classify_linear_map(M, atol: float = 1e-9) -> LinearMapKind:
    """Classify a concrete 2×2 or 3×3 matrix as rotation, reflection, scaling, shear or singular.

    The rules are the chapter's: columns of unit length (3.9), pairwise
    orthogonal columns (3.10, 3.15) and determinant +1 (3.11). A matrix whose
    determinant is 0 (within ``atol``) is *singular*; one whose columns are not
    orthogonal is a *shear*; orthogonal columns of non-unit length are a
    *scaling*; orthonormal columns with determinant −1 are a *reflection*;
    orthonormal columns with determinant +1 are a *rotation*.
    """
    M = np.asarray(as_float_array("M", M), dtype=np.float64)
    if M.ndim != 2 or M.shape not in ((2, 2), (3, 3)):
        raise ValueError(f"argument `M` must be a 2×2 or 3×3 matrix, got shape {M.shape}.")
    det = float(np.linalg.det(M))
    gram = M.T @ M
    unit = bool(np.allclose(np.diag(gram), 1.0, atol=atol, rtol=0))
    off = gram - np.diag(np.diag(gram))
    ortho = bool(np.allclose(off, 0.0, atol=atol, rtol=0))
    if abs(det) <= atol:
        kind = "singular"
    elif not ortho:
        kind = "shear"
    elif not unit:
        kind = "scaling"
    elif det < 0:
        kind = "reflection"
    else:
        kind = "rotation"
    return LinearMapKind(kind, unit, ortho, det)
