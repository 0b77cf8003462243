"""camfit's eyes as OpenCV's cameras and back: (K, rvec, tvec) of an eye, and the eye of (K, rvec, tvec).

OpenCV's camera looks down +z with y down; its pixel (0, 0) is the centre of
the top-left pixel. camfit's eye looks down −z with y up (Fig. 3.14) and the
seed's pixel (0, 0) is the bottom-left one (3.49). For the eye-space transform
E = T_left|right · T_eye (4×4): R_cv = F·E[:3,:3], t_cv = F·E[:3,3],
rvec = log(R_cv), K from the frustum. The flips live in ``_pixels.py``, K ↔
frustum in ``_intrinsics.py``; this module only composes them.
"""

from __future__ import annotations

from typing import NamedTuple

from jaxtyping import Array, Float

from .._checks import check_trailing
from ._intrinsics import frustum_to_intrinsics, intrinsics_to_frustum
from ._pixels import eye_to_opencv_frame, opencv_to_eye_frame
from ._stereo import eye_from_world
from ..geometry._rigid import rigid_inverse, rigid_transform
from ..geometry._rotvec import matrix_to_rotvec, rotvec_to_matrix
from ._stereo import stereo_offset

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
