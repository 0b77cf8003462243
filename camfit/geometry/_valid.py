"""Host-side checks that a matrix is a rotation, or a 4×4 a rigid transform (concrete values only).

Under ``jit``/``vmap`` the values are tracers and nothing is checked, so the functions that call these stay
traceable; under ``grad`` the values are known and checked. Each failure is one ``ValueError`` sentence naming
the argument and the first offending entry of the batch.
"""

from __future__ import annotations

import numpy as np

from .._checks import concrete_values

ROTATION_TOLERANCE = 1e-3
"""Largest |RᵀR − I| entry accepted as a rotation: rounding (float32 ≈ 1e-7, six printed digits ≈ 1e-6) passes,
a zero, reflected, singular or scaled matrix (1.01·R is off by 0.02) does not."""


def _host(x) -> np.ndarray | None:
    vals = concrete_values((x,))
    return None if vals is None else np.asarray(vals[0], dtype=np.float64)


def _where(batch_shape: tuple, flat_index: int) -> str:
    return "" if not batch_shape else f"[{', '.join(map(str, np.unravel_index(flat_index, batch_shape)))}]"


def check_rotation(name: str, R, *, tol: float = ROTATION_TOLERANCE, block: str = "") -> None:
    """Raise if a concrete ``R`` (*batch, 3, 3) is not a rotation: orthonormal to ``tol`` and det = +1.

    ``block`` names the part of the argument that was checked (e.g. "'s rotation block").
    """
    a = _host(R)
    if a is None or a.size == 0:
        return
    with np.errstate(all="ignore"):
        err = np.max(np.abs(np.swapaxes(a, -1, -2) @ a - np.eye(3)), axis=(-2, -1))
        det = np.linalg.det(a)
    bad = ~((err <= tol) & (det > 0))
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        e, d = float(err.reshape(-1)[i]), float(det.reshape(-1)[i])
        raise ValueError(f"argument `{name}`{_where(a.shape[:-2], i)}{block} must be a rotation matrix "
                         f"(orthonormal with determinant +1), got determinant {d:.3g} and |RᵀR − I| up to {e:.3g}.")


def check_rigid(name: str, T, *, tol: float = ROTATION_TOLERANCE) -> None:
    """Raise if a concrete ``T`` (*batch, 4, 4) is not a rigid transform [[R, t], [0, 1]] with R a rotation."""
    a = _host(T)
    if a is None or a.size == 0:
        return
    bottom = a[..., 3, :] != np.array([0.0, 0.0, 0.0, 1.0])
    if np.any(bottom):
        i = int(np.flatnonzero(np.any(bottom, -1))[0])
        raise ValueError(f"argument `{name}`{_where(a.shape[:-2], i)} must be a rigid transform whose last row "
                         f"is (0, 0, 0, 1), got {a.reshape(-1, 4, 4)[i, 3].tolist()}.")
    check_rotation(name, a[..., :3, :3], tol=tol, block="'s rotation block")


def check_invertible(name: str, T) -> None:
    """Raise if a concrete 4×4 ``T`` has a singular (or zero) linear block or a last row other than (0, 0, 0, 1):
    the weaker check, for transforms that may scale."""
    a = _host(T)
    if a is None or a.size == 0:
        return
    with np.errstate(all="ignore"):
        lin = a[..., :3, :3]
        scale = np.max(np.abs(lin), axis=(-2, -1))
        det = np.linalg.det(lin)
    bad = np.any(a[..., 3, :] != np.array([0.0, 0.0, 0.0, 1.0]), -1) | ~(np.abs(det) > 1e-12 * scale ** 3)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"argument `{name}`{_where(a.shape[:-2], i)} must be an invertible affine transform "
                         f"(last row (0, 0, 0, 1), non-singular 3×3 block), got determinant "
                         f"{float(det.reshape(-1)[i]):.3g} and last row {a.reshape(-1, 4, 4)[i, 3].tolist()}.")
