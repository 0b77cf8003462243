"""The planarity test of a point set, its one home: the singular values s₁ ≥ s₂ ≥ s₃ of the centred points
(N, 3) say whether they lie on a line (s₂/s₁) or a plane (s₃/s₁). Each use has its own threshold, named here
with the reason it differs.

- ``COLLINEAR_RTOL``: s₂/s₁ at or below it, the points lie on one line (or coincide): they fix no pose and no
  homography (the general fitter and the fast calibrations refuse them).
- ``PLANAR_RTOL``: s₃/s₁ below it, the general fitter treats the points as exactly planar (a homography start,
  four points an image): only the rounding of given plane coordinates is left out of the plane.
- ``BOARD_PLANAR_RTOL``: s₃/s₁ above it, the fast calibrations refuse the points as no board: they are
  measured corners of a plane, whose coordinates carry more than rounding, so the bound is looser.
- ``NEAR_PLANAR``: s₃/s₁ below it, the general fitter's linear start is doubtful (the 3-D DLT is then
  ill-conditioned) and further starts are tried.
- ``HOMOGRAPHY_START_RATIO``: the batched pose fit's default ``planar_ratio``, inside its program and in
  other units (λ_min / tr of the scatter, λ = s²: about s₃/s₁ below 0.1): where it also tries the homography
  start, scored against the DLT's, so a generous bound costs only time.
"""

from __future__ import annotations

import numpy as np

COLLINEAR_RTOL = 1e-9
PLANAR_RTOL = 1e-9
BOARD_PLANAR_RTOL = 1e-6
NEAR_PLANAR = 0.05
HOMOGRAPHY_START_RATIO = 1e-2


def planarity(points) -> tuple[np.ndarray, np.ndarray]:
    """(s₂/s₁, s₃/s₁) of the centred points (…, N, 3) (numpy, over any leading axes; N ≥ 3): how far they are
    from a line and from a plane (module docstring)."""
    x = np.asarray(points, np.float64)
    s = np.linalg.svd(x - x.mean(-2, keepdims=True), compute_uv=False)
    top = np.maximum(s[..., 0], 1e-300)
    return s[..., 1] / top, s[..., 2] / top
