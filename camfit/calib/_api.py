"""camfit's two calibration entry points, ``calibrate_camera`` and ``calibrate_stereo``, each with ``method=``.

- ``method="joint"`` (the default): every parameter in one fit, intrinsics, distortion, the board's pose per
  view and (for a rig) R, T together: cv2.calibrateCamera's / cv2.stereoCalibrate's problem, with OpenCV's
  flags (``camfit/calib/_stereo_fast.py``). Returns ``CameraCalibration`` / ``StereoCalibration``.
- ``method="sequential"``: camfit's general fitter (``camfit.fit``): each camera alone, then the rig with
  both cameras' intrinsics held (cv2.stereoCalibrate with CALIB_FIX_INTRINSIC); ``stereo="ipd"`` fits the
  seed's rig of parallel eyes instead of free R, T (``camfit/calib/_calibrate.py``). Returns ``FitResult``.

The old names ``calibrate_camera_fast`` / ``calibrate_stereo_fast`` (the joint fit) and the old positional
call of ``calibrate_stereo`` with two mono ``FitResult``s (the sequential rig) keep working for one release,
with a DeprecationWarning that names the new spelling.
"""

from __future__ import annotations

import inspect
import warnings

import numpy as np

from ._calibrate import sequential_camera, sequential_stereo
from ._rig import calibrate_rig
from ._stereo_fast import CameraCalibration, StereoCalibration
from ._stereo_fast import calibrate_camera_fast as _joint_camera
from ._stereo_fast import calibrate_stereo_fast as _joint_stereo
from ._view_checks import refuse_bad_views
from ._wide_rows import (RIG_PATH_MODELS, WideCameraCalibration, WideStereoCalibration, rig_start, wide_camera,
                         wide_fix)

METHODS = ("joint", "sequential")


def _options(fn, skip: int) -> frozenset:
    """The keyword options of ``fn`` after its first ``skip`` positional arguments, private ones left out."""
    names = list(inspect.signature(fn).parameters)[skip:]
    return frozenset(n for n in names if not n.startswith("_"))


_OPTIONS = {
    ("camera", "joint"): _options(_joint_camera, 3),
    ("camera", "sequential"): _options(sequential_camera, 3),
    ("stereo", "joint"): _options(_joint_stereo, 4),
    ("stereo", "sequential"): _options(sequential_stereo, 4) | {"fix"},
}


def _method(kind: str, method: str | None, options: dict) -> str:
    """``method``, or where it is not given and an option is the sequential fit's alone (an old call of the
    general fitter, which had the plain name before), "sequential" with a DeprecationWarning."""
    if method is not None:
        return method
    old = sorted(set(options) - _OPTIONS[kind, "joint"])
    if old and set(old) <= _OPTIONS[kind, "sequential"]:
        warnings.warn(f"calibrate_{kind}(..., {old[0]}=...) without `method` is deprecated (the default is now "
                      f"the joint fit); use camfit.calib.calibrate_{kind}(..., method='sequential', "
                      f"{old[0]}=...)", DeprecationWarning, stacklevel=3)
        return "sequential"
    return "joint"


def _check(kind: str, method: str, options: dict) -> None:
    if method not in METHODS:
        raise ValueError(f"argument `method` must be one of {', '.join(map(repr, METHODS))}, got {method!r}.")
    for name in options:
        if name not in _OPTIONS[kind, method]:
            other = [m for m in METHODS if m != method and name in _OPTIONS[kind, m]]
            where = f"an option of method={other[0]!r}, not of method={method!r}" if other else "no option"
            raise ValueError(f"argument `{name}` is {where} of calibrate_{kind}.")


def calibrate_camera(object_points, pixels, image_size, *, method: str | None = None, **options):
    """One camera from V views of a planar board (cv2.calibrateCamera's model).

    ``object_points`` (N, 3) or (V, N, 3); ``pixels`` (V, N, 2) OpenCV pixels (or a list of V (N, 2)
    arrays); ``image_size`` (W, H). ``method="joint"`` (default) takes the options of the joint fit
    (``K``, ``dist``, ``fix``, ``fix_aspect_ratio``, ``zero_tangent``, ``distortion``, ``max_iterations``,
    ``xtol``, ``dtype``, ``mask``, ``weights``) and returns a ``CameraCalibration``, whose ``degenerate`` says
    why its σ cannot be trusted (views that leave fx, fy, cx, cy undetermined or barely determined, boards all
    parallel), or is "" where it can;
    ``method="sequential"`` takes camfit's general fitter's (``distortion``, ``fix`` as name → value,
    ``solver``, ``max_steps``, ``loss``, ``loss_scale``) and returns a ``FitResult``.
    """
    if options.get("distortion") in RIG_PATH_MODELS and method in (None, "joint"):
        return _wide_camera(object_points, pixels, image_size, **options)
    method = _method("camera", method, options)
    _check("camera", method, options)
    if method == "sequential":
        _sequential_checks(object_points, {"pixels": pixels}, image_size, held=False)
        return sequential_camera(object_points, list(pixels), image_size, **options)
    return _joint_camera(object_points, pixels, image_size, **options)


def calibrate_stereo(object_points, pixels_left, pixels_right, image_size, *old_positional,
                     method: str | None = None, **options):
    """A stereo rig from V paired views of a planar board (cv2.stereoCalibrate's model).

    ``pixels_left``/``pixels_right``: (V, N, 2) OpenCV pixels of the same corners. ``method="joint"``
    (default) fits both cameras and R, T at once with the joint fit's options (``K_left``, ``dist_left``,
    ``K_right``, ``dist_right``, ``fix_intrinsics``, ``fix``, ``fix_aspect_ratio``, ``same_focal_length``,
    ``zero_tangent``, ``distortion``, ``max_iterations``, ``xtol``, ``dtype``, ``mask``, ``devices``,
    ``weights``) and returns a ``StereoCalibration`` (``degenerate``: as ``calibrate_camera``'s, over both
    cameras). ``method="sequential"`` holds each camera's
    intrinsics at its own calibration, ``left=``/``right=`` (``FitResult``s of
    ``calibrate_camera(..., method="sequential")``; fitted here when not given, with ``fix``), and fits
    the rig with camfit's general fitter (``stereo="free"``: R, T; ``"ipd"``: the seed's parallel eyes);
    also ``distortion``, ``solver``, ``max_steps``, ``loss``, ``loss_scale``. It returns a ``FitResult``.
    """
    if old_positional:
        if len(old_positional) != 2 or method is not None:
            raise TypeError("calibrate_stereo takes 4 positional arguments; give the mono calibrations as "
                            "`left=`/`right=` with method='sequential'.")
        warnings.warn("calibrate_stereo(object_points, left_views, right_views, image_size, left, right) is "
                      "deprecated; use camfit.calib.calibrate_stereo(object_points, left_views, right_views, "
                      "image_size, method='sequential', left=left, right=right)", DeprecationWarning, stacklevel=2)
        options.update(left=old_positional[0], right=old_positional[1])
        method = "sequential"
    if options.get("distortion") in RIG_PATH_MODELS and method in (None, "joint"):
        return _wide_stereo(object_points, pixels_left, pixels_right, image_size, **options)
    method = _method("stereo", method, options)
    _check("stereo", method, options)
    if method == "joint":
        return _joint_stereo(object_points, pixels_left, pixels_right, image_size, **options)
    _sequential_checks(object_points, {"pixels_left": pixels_left, "pixels_right": pixels_right}, image_size,
                       held=options.get("left") is not None and options.get("right") is not None)
    fix = options.pop("fix", None)
    mono = {k: options[k] for k in ("distortion", "solver", "max_steps", "loss", "loss_scale") if k in options}
    for eye, pixels in (("left", pixels_left), ("right", pixels_right)):
        if options.get(eye) is None:
            options[eye] = sequential_camera(object_points, list(pixels), image_size, fix=fix, **mono)
    return sequential_stereo(object_points, list(pixels_left), list(pixels_right), image_size, **options)


def _one_board(object_points):
    """The rig's board (N, 3) of ``object_points`` (N, 3), or (V, N, 3) holding one board V times."""
    X = np.asarray(object_points, np.float64)
    if X.ndim == 3 and np.all(X == X[:1]):
        X = X[0]
    if X.ndim != 2:
        raise ValueError("argument `object_points` must be one board (N, 3) for a wide-angle model (or V copies).")
    return X


def _stacked(arrays, n: int):
    """(n, …) of ``arrays`` (a sequence of n arrays or None), or None."""
    return None if arrays is None or any(a is None for a in arrays) else np.stack([np.asarray(a) for a in arrays])


def _per_eye(a):
    """(2, V, N) of a mask or weights given for both images (V, N) or per image (2, V, N), or None."""
    return None if a is None else np.broadcast_to(np.asarray(a), (2,) + np.shape(a)[-2:])


def _wide_camera(object_points, pixels, image_size, *, distortion: str, K=None, D=None, xi=None, fix=(),
                 fix_skew: bool = True, mask=None, weights=None, max_iterations: int = 500,
                 xtol=None) -> WideCameraCalibration:
    """``calibrate_camera`` for a wide-angle model: one camera of ``calibrate_rig`` (the skew held unless
    ``fix_skew=False``; ``K``, ``D``, ``xi``: a start, as cv2.fisheye/cv2.omnidir take them)."""
    K0, d0 = rig_start(distortion, K, D, xi, "")
    res = calibrate_rig(_one_board(object_points), np.asarray(pixels, np.float64)[None], _stacked([mask], 1)
                        if mask is not None else None, image_size, distortion=distortion,
                        fix=wide_fix(distortion, fix, fix_skew), K=None if K0 is None else [K0],
                        dist=None if K0 is None else [d0], weights=None if weights is None else _stacked([weights], 1),
                        max_iterations=max_iterations, xtol=xtol)
    c = res.cameras["cam0"]
    return WideCameraCalibration(*wide_camera(distortion, np.r_[c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2], c.dist],
                                              c.stddev, c.rms_px, c.per_view_rms_px),
                                 res.rvecs, res.tvecs, res.iterations, res.converged, res)


def _wide_stereo(object_points, pixels_left, pixels_right, image_size, *, distortion: str, K_left=None,
                 D_left=None, xi_left=None, K_right=None, D_right=None, xi_right=None, fix=(),
                 fix_skew: bool = True, fix_intrinsics: bool = False, mask=None, weights=None,
                 max_iterations: int = 500, xtol=None) -> WideStereoCalibration:
    """``calibrate_stereo`` for a wide-angle model: the two cameras "left" and "right" of ``calibrate_rig``
    (``fix`` names "k1" for both, "left.k1" for one; ``mask``/``weights`` (V, N) for both images, or (2, V, N))."""
    starts = [rig_start(distortion, K_left, D_left, xi_left, "_left"),
              rig_start(distortion, K_right, D_right, xi_right, "_right")]
    res = calibrate_rig(_one_board(object_points), np.stack([np.asarray(pixels_left, np.float64),
                                                             np.asarray(pixels_right, np.float64)]),
                        _per_eye(mask), image_size, distortion=distortion, fix=wide_fix(distortion, fix, fix_skew),
                        camera_names=("left", "right"), K=_stacked([k for k, _ in starts], 2),
                        dist=_stacked([d for _, d in starts], 2), fix_intrinsics=fix_intrinsics,
                        weights=_per_eye(weights), max_iterations=max_iterations, xtol=xtol)
    cams = [res.cameras[n] for n in ("left", "right")]
    left, right = (wide_camera(distortion, np.r_[c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2], c.dist], c.stddev,
                               c.rms_px, c.per_view_rms_px) for c in cams)
    return WideStereoCalibration(left, right, cams[1].R, cams[1].T, cams[1].stddev_R, cams[1].stddev_T, res.rvecs,
                                 res.tvecs, res.rms_px, res.iterations, res.converged, res)


def calibrate_camera_fast(*args, **kwargs) -> CameraCalibration:
    """Deprecated: ``camfit.calib.calibrate_camera`` (its default ``method="joint"``) is this fit."""
    warnings.warn("camfit.calib.calibrate_camera_fast is deprecated; use camfit.calib.calibrate_camera "
                  "(method='joint', the default)", DeprecationWarning, stacklevel=2)
    return _joint_camera(*args, **kwargs)


def calibrate_stereo_fast(*args, **kwargs) -> StereoCalibration:
    """Deprecated: ``camfit.calib.calibrate_stereo`` (its default ``method="joint"``) is this fit."""
    warnings.warn("camfit.calib.calibrate_stereo_fast is deprecated; use camfit.calib.calibrate_stereo "
                  "(method='joint', the default)", DeprecationWarning, stacklevel=2)
    return _joint_stereo(*args, **kwargs)


def _sequential_checks(object_points, pixels: dict, image_size, *, held: bool) -> None:
    """The joint fit's refusals (``_view_checks.refuse_bad_views``) for the sequential method's views, where
    they stack into (V, N, 2) arrays of one board: the intrinsics (fx fy cx cy) are free unless ``held``."""
    try:
        X = np.asarray(object_points, np.float64)
        px = {k: np.asarray(v, np.float64) for k, v in pixels.items()}
    except (TypeError, ValueError):
        return                                   # ragged or not numbers: the fitter's own checks name it
    if X.ndim != 2 or any(p.ndim != 3 or p.shape[1:] != (len(X), 2) for p in px.values()):
        return
    if len({p.shape for p in px.values()}) != 1:
        return
    refuse_bad_views(X, px, image_size, [] if held else ["fx", "fy", "cx", "cy"])
