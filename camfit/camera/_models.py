"""One interface to every camera model, for a calibrator: ``project_model`` and ``unproject_model`` by name.

Convention: points in OpenCV's camera frame (x right, y down, z forward), pixels in OpenCV's convention
(pixel centres at integers), as cv2 has them; camfit's eye frame and pixel flips are ``_pixels.py``'s.
Each model's parameters are one trailing axis, in the order of ``CAMERA_MODELS[name].fields``; every model
starts with fx, fy, cx, cy. ``defaults`` is the model at its lens terms' neutral values (a pinhole, or for
``fisheye`` the equidistant lens) with fx = fy = 1, cx = cy = 0.

The pinhole models are OpenCV's: "pinhole" (no distortion), "radtan5", "rational8", "thin_prism" (12
coefficients) and "tilted" (14), all from ``_distortion.py``; the wide-angle models are "fisheye"
(``_fisheye.py``), "omnidir" (``_omnidir.py``), "eucm" and "double_sphere" (``_double_sphere.py``).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .._checks import check_trailing, safe_norm
from ._distortion import OPENCV_DIST_FIELDS, _dist8_or_zeros, _intrinsic_matrix, _project_camera, undistort_pixels
from ._double_sphere import (
    DOUBLE_SPHERE_FIELDS,
    EUCM_FIELDS,
    double_sphere_project,
    double_sphere_unproject,
    eucm_project,
    eucm_unproject,
)
from ._fisheye import FISHEYE_FIELDS, fisheye_project, fisheye_unproject
from ._omnidir import OMNIDIR_FIELDS, omnidir_project, omnidir_unproject


class ModelProjection(NamedTuple):
    """``project_model``'s answer: OpenCV pixels (…, 2) and where the model is valid (…)."""

    pixels: Float[Array, "*batch 2"]
    valid: Bool[Array, "*batch"]


class ModelUnprojection(NamedTuple):
    """``unproject_model``'s answer: unit rays in OpenCV's camera frame (…, 3) and where they are valid (…)."""

    rays: Float[Array, "*batch 3"]
    valid: Bool[Array, "*batch"]


class CameraModel(NamedTuple):
    """A model of ``CAMERA_MODELS``: its parameter names, their neutral values and its two maps."""

    fields: tuple[str, ...]
    defaults: tuple[float, ...]
    project: Callable
    unproject: Callable

    @property
    def size(self) -> int:
        """The number of parameters."""
        return len(self.fields)


_K_FIELDS = ("fx", "fy", "cx", "cy")


def _pinhole(ncoef: int) -> CameraModel:
    """An OpenCV pinhole model with the first ``ncoef`` of the 14 coefficients (0, 5, 8, 12 or 14)."""

    def split(params):
        p = check_trailing("params", params, (4 + ncoef,))
        K = _intrinsic_matrix(p[..., 0], p[..., 1], p[..., 2], p[..., 3])
        return K, (p[..., 4:] if ncoef else None)

    def project(params, points_cam):
        K, dist = split(params)
        X = check_trailing("points_cam", points_cam, (3,))
        pixels = _project_camera(X, K, _dist8_or_zeros(dist, X.dtype))
        return pixels, jnp.broadcast_to(X[..., 2] > 0, pixels.shape[:-1])

    def unproject(params, pixels):
        K, dist = split(params)
        und = undistort_pixels(pixels, K, dist)
        ray = jnp.concatenate([und.points, jnp.ones_like(und.points[..., :1])], -1)
        return ray / safe_norm(ray)[0][..., None], und.converged

    fields = _K_FIELDS + OPENCV_DIST_FIELDS[:ncoef]
    return CameraModel(fields, (1.0, 1.0, 0.0, 0.0) + (0.0,) * ncoef, project, unproject)


CAMERA_MODELS: dict[str, CameraModel] = {
    "pinhole": _pinhole(0),
    "radtan5": _pinhole(5),
    "rational8": _pinhole(8),
    "thin_prism": _pinhole(12),
    "tilted": _pinhole(14),
    "fisheye": CameraModel(FISHEYE_FIELDS, (1.0, 1.0, 0.0, 0.0) + (0.0,) * 5, fisheye_project, fisheye_unproject),
    "omnidir": CameraModel(OMNIDIR_FIELDS, (1.0, 1.0, 0.0, 0.0) + (0.0,) * 6, omnidir_project, omnidir_unproject),
    "eucm": CameraModel(EUCM_FIELDS, (1.0, 1.0, 0.0, 0.0, 0.0, 1.0), eucm_project, eucm_unproject),
    "double_sphere": CameraModel(DOUBLE_SPHERE_FIELDS, (1.0, 1.0, 0.0, 0.0, 0.0, 0.0), double_sphere_project,
                                 double_sphere_unproject),
}
"""Every camera model by name: its parameter names (fields), neutral values (defaults), project and unproject."""


SKEW = {"fisheye": "alpha", "omnidir": "s"}
"""The skew's name per model (cv2.fisheye's alpha = K[0,1]/fx, cv2.omnidir's s = K[0,1])."""
OPENCV_D = {"fisheye": ("k1", "k2", "k3", "k4"), "omnidir": ("k1", "k2", "p1", "p2"), "eucm": ("alpha", "beta"),
            "double_sphere": ("xi", "alpha"), "thin_prism": CAMERA_MODELS["thin_prism"].fields[4:],
            "tilted": CAMERA_MODELS["tilted"].fields[4:]}
"""Each model's distortion coefficients D in a calibration file: 1×4 as cv2.fisheye and cv2.omnidir take them
(omnidir's ξ apart, as ``xi``), EUCM's (α, β), the double sphere's (ξ, α); OpenCV's 12 and 14 pinhole
coefficients (CALIB_THIN_PRISM_MODEL, CALIB_TILTED_MODEL) in cv2.calibrateCamera's order."""


def camera_model(name: str) -> CameraModel:
    """The entry of ``CAMERA_MODELS`` called ``name``; a ``ValueError`` names the known ones otherwise."""
    if name not in CAMERA_MODELS:
        raise ValueError(f"argument `name` must be one of {sorted(CAMERA_MODELS)}, got {name!r}.")
    return CAMERA_MODELS[name]


def project_model(name: str, params: Float[Array, "*batch n"], points_cam: Float[Array, "*batch 3"]
                  ) -> ModelProjection:
    """OpenCV pixels of camera-frame points under the model ``name`` with ``params``, and the valid mask.

    Pure, batched over leading axes (``params`` broadcasts against ``points_cam``), differentiable, with finite
    values and gradients everywhere (invalid points get finite, meaningless pixels: mask them).
    """
    return ModelProjection(*camera_model(name).project(params, points_cam))


def unproject_model(name: str, params: Float[Array, "*batch n"], pixels: Float[Array, "*batch 2"]
                    ) -> ModelUnprojection:
    """Unit rays (OpenCV's camera frame) of OpenCV pixels under the model ``name``, and the valid mask."""
    return ModelUnprojection(*camera_model(name).unproject(params, pixels))
