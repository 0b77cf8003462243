"""The one home of the map between camfit's eyes and OpenCV's cameras.

OpenCV's camera looks down +z with y down; its pixel (0, 0) is the centre of
the top-left pixel. camfit's eye looks down −z with y up (Fig. 3.14) and the
seed's pixel (0, 0) is the bottom-left one (3.49). For W × H pixels and the
eye-space transform E = T_left|right · T_eye (4×4):

- F = diag(1, −1, −1); R_cv = F·E[:3,:3]; t_cv = F·E[:3,3]; rvec = log(R_cv).
- fx = W·|n|/(r−l), fy = H·|n|/(t−b),
  cx = (W−1)/2 − W·(r+l)/(2(r−l)), cy = (H−1)/2 + H·(t+b)/(2(t−b)).
- u_cv = x_pix, v_cv = (H−1) − y_pix.

Only l/|n|, r/|n|, b/|n|, t/|n| reach the image, so going back from K needs the
near and far planes as extra inputs.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._checks import check_trailing, is_concrete
from ._frustum import check_frustum
from ._pixels import check_image_size, eye_to_opencv_frame, opencv_to_eye_frame
from ._stereo import eye_from_world
from ..geometry._rigid import rigid_inverse, rigid_transform
from ..geometry._rotvec import matrix_to_rotvec, rotvec_to_matrix
from ._stereo import stereo_offset

def frustum_to_intrinsics(frustum, image_size) -> Float[Array, "*batch 3 3"]:
    """OpenCV's camera matrix K (zero skew) of a frustum on a W × H image."""
    W, H = check_image_size(image_size)
    fr = check_frustum(frustum)
    l, r, b, t, n = (fr[..., i] for i in range(5))
    an = -n
    fx = W * an / (r - l)
    fy = H * an / (t - b)
    cx = (W - 1) / 2 - W * (r + l) / (2 * (r - l))
    cy = (H - 1) / 2 + H * (t + b) / (2 * (t - b))
    z, o = jnp.zeros_like(fx), jnp.ones_like(fx)
    return jnp.stack([jnp.stack([fx, z, cx], -1), jnp.stack([z, fy, cy], -1), jnp.stack([z, z, o], -1)], -2)


def intrinsics_to_frustum(K: Float[Array, "*batch 3 3"], image_size, near, far) -> Float[Array, "*batch 6"]:
    """The frustum (l, r, b, t, n, f) of OpenCV's K for given near/far planes (f < n < 0).

    The inverse of ``frustum_to_intrinsics``. K must have zero skew and
    fx, fy > 0.
    """
    W, H = check_image_size(image_size)
    K = check_trailing("K", K, (3, 3))
    if is_concrete(K):
        k = np.asarray(K, dtype=np.float64)
        if np.any(k[..., 0, 1] != 0):
            raise ValueError("argument `K` has a non-zero skew K[0,1], which a frustum cannot represent.")
        if np.any(k[..., 0, 0] <= 0) or np.any(k[..., 1, 1] <= 0):
            raise ValueError("argument `K` must have positive focal lengths fx, fy.")
    fx, fy, cx, cy = K[..., 0, 0], K[..., 1, 1], K[..., 0, 2], K[..., 1, 2]
    n = jnp.broadcast_to(jnp.asarray(near, dtype=K.dtype), fx.shape)
    f = jnp.broadcast_to(jnp.asarray(far, dtype=K.dtype), fx.shape)
    an = -n
    width = W * an / fx
    rpl = ((W - 1) / 2 - cx) * 2 * an / fx
    height = H * an / fy
    tpb = (cy - (H - 1) / 2) * 2 * an / fy
    fr = jnp.stack([(rpl - width) / 2, (rpl + width) / 2, (tpb - height) / 2, (tpb + height) / 2, n, f], -1)
    return check_frustum(fr)


class OpenCVCamera(NamedTuple):
    """An eye in OpenCV's terms: ``K`` (3×3), ``rvec`` and ``tvec`` (world → camera), and ``R`` = Rodrigues(rvec)."""

    K: Float[Array, "*batch 3 3"]
    rvec: Float[Array, "*batch 3"]
    tvec: Float[Array, "*batch 3"]
    R: Float[Array, "*batch 3 3"]


def eye_to_opencv(T_eye_world, frustum, image_size, *, ipd=None, which: str = "cyclopean") -> OpenCVCamera:
    """OpenCV's (K, rvec, tvec) of an eye: the axis flip F = diag(1, −1, −1) and the pixel-origin change.

    ``T_eye_world`` is the cyclopean eye's T_eye; ``ipd`` and ``which`` pick the
    left or right eye (3.50, 3.52). With the result, ``cv2.projectPoints`` gives
    the same pixels as ``project(...).pixels``.
    """
    E = eye_from_world(T_eye_world, ipd, which)
    R_cv, t_cv = eye_to_opencv_frame(E)
    return OpenCVCamera(frustum_to_intrinsics(frustum, image_size), matrix_to_rotvec(R_cv), t_cv, R_cv)


def opencv_to_eye(K, rvec, tvec, image_size, near, far, *, ipd=None, which: str = "cyclopean"):
    """The inverse of ``eye_to_opencv``: returns ``(T_eye_world, frustum)`` of the cyclopean eye.

    (With ``which="cyclopean"`` the OpenCV camera is the eye itself; with
    ``"left"``/``"right"`` and ``ipd`` it is that eye, and the cyclopean eye is
    recovered by undoing T_left/T_right.)
    """
    rvec = check_trailing("rvec", rvec, (3,))
    tvec = check_trailing("tvec", tvec, (3,))
    E = rigid_transform(*opencv_to_eye_frame(rotvec_to_matrix(rvec), tvec))
    if which != "cyclopean":
        if ipd is None:
            raise ValueError(f"argument `ipd` is required for which={which!r}.")
        E = rigid_inverse(stereo_offset(ipd, which).astype(E.dtype)) @ E
    return E, intrinsics_to_frustum(K, image_size, near, far)
