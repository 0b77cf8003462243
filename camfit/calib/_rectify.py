"""Stereo rectification and the epipolar geometry of a calibrated rig, in OpenCV's conventions.

``stereo_rectify`` is ``cv2.stereoRectify`` itself (the one home of Bouguet's
rectification; camfit does not re-derive it), called with float64 arrays and
returning named fields. ``essential_fundamental`` gives E = [T]ₓR and
F = K₂⁻ᵀ E K₁⁻¹ scaled to F[2, 2] = 1, as ``cv2.stereoCalibrate`` returns them.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..camera._pixels import check_image_size


class Rectification(NamedTuple):
    """``cv2.stereoRectify``'s outputs: rotations R1, R2 (camera → rectified camera), projections P1, P2
    (3 × 4, rectified camera → rectified pixels), the disparity-to-depth map Q (4 × 4) and the valid pixel
    rectangles roi1, roi2 (x, y, w, h)."""

    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray
    roi1: tuple
    roi2: tuple


def _mat(name: str, a, shape) -> np.ndarray:
    try:
        m = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"argument `{name}` is not a numeric array: {err}") from err
    if shape is not None and m.shape != shape:
        m = m.reshape(shape) if m.size == int(np.prod(shape)) else m
        if m.shape != shape:
            raise ValueError(f"argument `{name}` must have shape {shape}, got {np.shape(a)}.")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"argument `{name}` holds NaN or infinite values.")
    return m


def _dist(name: str, d) -> np.ndarray:
    m = _mat(name, d, None).ravel()
    if m.size not in (4, 5, 8, 12, 14):
        raise ValueError(f"argument `{name}` must hold 4, 5, 8, 12 or 14 coefficients (OpenCV's), got {m.size}.")
    return m.reshape(1, -1)


def stereo_rectify(K1, D1, K2, D2, image_size, R, T, *, alpha: float = -1.0, zero_disparity: bool = True,
                   new_image_size=None) -> Rectification:
    """Bouguet's rectification of a calibrated rig (``cv2.stereoRectify`` with the same arguments).

    ``R``, ``T``: p₂ = R·p₁ + T (``cv2.stereoCalibrate``'s). ``alpha``: −1 OpenCV's default scaling,
    0 only valid pixels, 1 all source pixels. ``zero_disparity``: CALIB_ZERO_DISPARITY (OpenCV's default),
    the principal points made equal.
    """
    import cv2  # here: most commands never need OpenCV, and its import is long
    W, H = check_image_size(image_size)
    K1, K2 = _mat("K1", K1, (3, 3)), _mat("K2", K2, (3, 3))
    D1, D2 = _dist("D1", D1), _dist("D2", D2)
    R = _mat("R", R, (3, 3))
    T = _mat("T", T, (3, 1))
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError("argument `R` must be a rotation matrix.")
    new = (0, 0) if new_image_size is None else tuple(int(v) for v in check_image_size(new_image_size))
    flags = cv2.CALIB_ZERO_DISPARITY if zero_disparity else 0
    R1, R2, P1, P2, Q, roi1, roi2 = cv2.stereoRectify(K1, D1, K2, D2, (int(W), int(H)), R, T, flags=flags,
                                                      alpha=float(alpha), newImageSize=new)
    return Rectification(R1, R2, P1, P2, Q, tuple(int(v) for v in roi1), tuple(int(v) for v in roi2))


def essential_fundamental(K1, K2, R, T) -> tuple[np.ndarray, np.ndarray]:
    """E = [T]ₓ·R and F = K₂⁻ᵀ·E·K₁⁻¹ / (its [2, 2]) of p₂ = R·p₁ + T, as ``cv2.stereoCalibrate`` returns them."""
    K1, K2 = _mat("K1", K1, (3, 3)), _mat("K2", K2, (3, 3))
    R, t = _mat("R", R, (3, 3)), _mat("T", T, (3, 1)).ravel()
    Tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    E = Tx @ R
    F = np.linalg.inv(K2).T @ E @ np.linalg.inv(K1)
    if abs(F[2, 2]) > 0:
        F = F / F[2, 2]
    return E, F
