"""calibration.yml / calibration.json in OpenCV's own names, readable by ``cv2.FileStorage`` as they are.

A *record* is a flat dict {OpenCV name: value}: numpy arrays (written as
``!!opencv-matrix``), numbers, strings and lists of strings (and maps of them:
``projection_uncertainty``). The same record
goes to YAML/XML (``write_opencv_yaml``) and to JSON (``write_opencv_json``);
``read_opencv_yaml`` reads either back to the same dict (matrices and numeric
sequences as float64/int arrays). Stereo records carry the names of
``cv2.stereoCalibrate`` / ``cv2.stereoRectify`` (``K1 D1 K2 D2 R T E F R1 R2
P1 P2 Q``), mono records those of OpenCV's calibration sample
(``camera_matrix``, ``distortion_coefficients``, ``avg_reprojection_error``,
``per_view_reprojection_errors``, ``extrinsic_parameters``). The fields are
listed in docs/formats.md.
"""

from __future__ import annotations

import functools
import json
import os
import warnings
from pathlib import Path

import jax
import numpy as np

from .._json_fields import check_keys
from ..camera import frustum_to_fov, intrinsics_to_frustum
from ..camera._pixels import OPENCV_FLIP, flip_axes
from ..geometry import quat_from_matrix
from ._rectify import essential_fundamental, stereo_rectify
from ._uncertainty import uncertainty_record

INTRINSIC_STDDEV_NAMES = ("fx", "fy", "cx", "cy")
DIST_NAMES_8 = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")

# The top-level fields a calibration.json may hold: ``stereo_record``'s, ``camera_record``'s, the command line's
# extras (``camfit calibrate``, the sequential rig's seed model) and the units comment.
JSON_FIELDS = (
    "_comment", "calibration_tool", "calibration_model", "units", "image_size", "image_width", "image_height",
    "distortion_model", "K1", "D1", "K2", "D2", "R", "T", "E", "F", "R1", "R2", "P1", "P2", "Q", "validPixROI1",
    "validPixROI2", "rectify_alpha", "rms", "rms_1", "rms_2", "nr_of_frames", "per_view_errors", "view_names",
    "std_dev_K1", "std_dev_D1", "std_dev_K2", "std_dev_D2", "std_dev_R", "std_dev_T", "fixed", "converged",
    "iterations", "openxr_reference", "openxr_left_fov", "openxr_left_position", "openxr_left_orientation_xyzw",
    "openxr_right_fov", "openxr_right_position", "openxr_right_orientation_xyzw", "projection_uncertainty",
    "camera_matrix", "distortion_coefficients", "avg_reprojection_error", "per_view_reprojection_errors",
    "std_dev_camera_matrix", "std_dev_distortion_coefficients", "extrinsic_parameters", "openxr_camera_fov",
    "openxr_camera_position", "openxr_camera_orientation_xyzw", "dropped_views", "board_not_found", "seconds",
    "loss", "sigma_untrusted", "seed_ipd_model", "seed_ipd", "seed_ipd_rms")


def _units_comment(units: str) -> str:
    return (f"units: translations (T, tvecs, P2[0,3], Q, camera positions) in {units} (the board's square "
            "size units); K, P1/P2 focal lengths and principal points, RMS errors and the stddevs of fx fy cx cy "
            "in pixels (origin at the centre of the top-left pixel); rotations as matrices or rotation vectors in "
            "radians; distortion coefficients unitless, in the order of the OpenCV function that takes the model "
            "(cv2.calibrateCamera's k1 k2 p1 p2 k3 [k4 k5 k6 [s1 s2 s3 s4 [tau_x tau_y]]], cv2.fisheye's k1 k2 k3 "
            "k4, cv2.omnidir's k1 k2 p1 p2 with xi apart; eucm alpha beta; double_sphere xi alpha)")


@functools.partial(jax.jit, static_argnums=1)
def _fov_of(K, image_size):
    return frustum_to_fov(intrinsics_to_frustum(K, image_size, -0.1, -100.0))


def _fov(K, image_size) -> np.ndarray:
    """OpenXR angles (angle_left, angle_right, angle_up, angle_down) of K over the image, radians (one compiled
    program: eager, its dozens of small operations would each pay JAX's dispatch and cache look-up)."""
    return np.asarray(_fov_of(np.asarray(K, np.float64), tuple(int(v) for v in image_size)), np.float64)


_quat_of = jax.jit(quat_from_matrix)


def _xr_pose(R_ref_eye_cv, c_ref_cv) -> tuple[np.ndarray, np.ndarray]:
    """OpenXR pose (position, orientation x y z w) of an eye whose OpenCV camera has orientation R (camera →
    reference OpenCV camera) and centre c in the reference camera, both in OpenXR axes (x right, y up, z back):
    the flip F = diag(1, −1, −1) on both sides."""
    F = OPENCV_FLIP
    R_xr = F @ np.asarray(R_ref_eye_cv, np.float64) @ F
    q = np.asarray(_quat_of(R_xr), np.float64)           # w x y z
    return np.asarray(flip_axes(np.asarray(c_ref_cv, np.float64))), np.array([q[1], q[2], q[3], q[0]])


def _stddev_split(sd, n_dist):
    sd = np.asarray(sd, np.float64).ravel()
    return sd[:4].reshape(1, 4), sd[4:4 + n_dist].reshape(1, -1)


def stereo_record(res, image_size, views, *, units: str = "m", method: str = "joint",
                  fixed=(), distortion: str | None = None, alpha: float = -1.0, extra: dict | None = None) -> dict:
    """The record of a stereo calibration ``res`` (``StereoCalibration`` of ``calibrate_stereo``, or any
    object with its fields K_left, dist_left, K_right, dist_right, R, T, rms_px, per_view_rms_px and the stddevs):
    OpenCV's names, the rectification of ``cv2.stereoRectify`` (``alpha``), E and F, σ in pixels, per-view
    RMS [left, right], and each eye's OpenXR fov and pose (reference: the left eye, OpenXR axes)."""
    W, H = (int(v) for v in image_size)
    K1, K2 = np.asarray(res.K_left, np.float64), np.asarray(res.K_right, np.float64)
    D1, D2 = np.asarray(res.dist_left, np.float64).reshape(1, -1), np.asarray(res.dist_right, np.float64).reshape(1, -1)
    R, T = np.asarray(res.R, np.float64), np.asarray(res.T, np.float64).reshape(3, 1)
    E, F = essential_fundamental(K1, K2, R, T)
    rect = stereo_rectify(K1, D1, K2, D2, (W, H), R, T, alpha=alpha)
    pv = np.asarray(res.per_view_rms_px, np.float64).reshape(-1, 2)
    n_dist = D1.shape[1]
    sK1, sD1 = _stddev_split(res.stddev_left, n_dist)
    sK2, sD2 = _stddev_split(res.stddev_right, n_dist)
    names = {"joint": "joint stereo fit of both cameras and R, T (camfit.calib.calibrate_stereo_fast; "
                      "cv2.stereoCalibrate's model without CALIB_FIX_INTRINSIC)",
             "sequential": "sequential: each camera alone, then R, T with the intrinsics held (camfit.fit; "
                           "cv2.calibrateCamera then cv2.stereoCalibrate with CALIB_FIX_INTRINSIC)"}
    rec = dict(calibration_tool="camfit", calibration_model=names.get(method, method), units=units,
               image_size=np.array([W, H]), image_width=W, image_height=H,
               distortion_model=distortion or ("rational8" if n_dist == 8 else "radtan5"),
               K1=K1, D1=D1, K2=K2, D2=D2, R=R, T=T, E=E, F=F,
               R1=rect.R1, R2=rect.R2, P1=rect.P1, P2=rect.P2, Q=rect.Q,
               validPixROI1=np.array(rect.roi1), validPixROI2=np.array(rect.roi2), rectify_alpha=float(alpha),
               rms=float(res.rms_px), rms_1=float(np.sqrt(np.mean(pv[:, 0] ** 2))),
               rms_2=float(np.sqrt(np.mean(pv[:, 1] ** 2))), nr_of_frames=len(views),
               per_view_errors=pv, view_names=[str(v) for v in views],
               std_dev_K1=sK1, std_dev_D1=sD1, std_dev_K2=sK2, std_dev_D2=sD2,
               std_dev_R=np.asarray(res.stddev_R, np.float64).reshape(1, 3),
               std_dev_T=np.asarray(res.stddev_T, np.float64).reshape(1, 3),
               fixed=[str(f) for f in fixed], converged=int(bool(res.converged)), iterations=int(res.iterations))
    pos_r, q_r = _xr_pose(R.T, -R.T @ T.ravel())
    rec.update(openxr_reference="left eye (OpenXR axes: x right, y up, z backward)",
               openxr_left_fov=_fov(K1, (W, H)), openxr_left_position=np.zeros(3),
               openxr_left_orientation_xyzw=np.array([0.0, 0.0, 0.0, 1.0]),
               openxr_right_fov=_fov(K2, (W, H)), openxr_right_position=pos_r, openxr_right_orientation_xyzw=q_r)
    if getattr(res, "observations", None) is not None:   # a joint fit's result: mrcal's projection uncertainty
        rec["projection_uncertainty"] = uncertainty_record(res, (W, H))
    rec.update(extra or {})
    return rec


def camera_record(res, image_size, views, *, units: str = "m", fixed=(), distortion: str | None = None,
                  extra: dict | None = None) -> dict:
    """The record of one camera (``CameraCalibration`` of ``calibrate_camera``, or any object with K,
    dist, rvecs, tvecs, rms_px, per_view_rms_px, stddev, converged, iterations) in the names of OpenCV's calibration
    sample, with σ in pixels, per-view RMS, and the camera's OpenXR fov (pose: the identity)."""
    W, H = (int(v) for v in image_size)
    K = np.asarray(res.K, np.float64)
    D = np.asarray(res.dist, np.float64).reshape(1, -1)
    sK, sD = _stddev_split(res.stddev, D.shape[1])
    ext = np.concatenate([np.asarray(res.rvecs, np.float64), np.asarray(res.tvecs, np.float64)], -1)
    rec = dict(calibration_tool="camfit", calibration_model="one camera (camfit.calib.calibrate_camera_fast; "
               "cv2.calibrateCamera's model)", units=units, image_size=np.array([W, H]), image_width=W,
               image_height=H, distortion_model=distortion or ("rational8" if D.shape[1] == 8 else "radtan5"),
               nr_of_frames=len(views), camera_matrix=K, distortion_coefficients=D,
               avg_reprojection_error=float(res.rms_px),
               per_view_reprojection_errors=np.asarray(res.per_view_rms_px, np.float64).reshape(-1, 1),
               view_names=[str(v) for v in views], std_dev_camera_matrix=sK, std_dev_distortion_coefficients=sD,
               extrinsic_parameters=ext, fixed=[str(f) for f in fixed], converged=int(bool(res.converged)),
               iterations=int(res.iterations),
               openxr_reference="the camera (OpenXR axes: x right, y up, z backward)",
               openxr_camera_fov=_fov(K, (W, H)), openxr_camera_position=np.zeros(3),
               openxr_camera_orientation_xyzw=np.array([0.0, 0.0, 0.0, 1.0]))
    if getattr(res, "observations", None) is not None:
        rec["projection_uncertainty"] = uncertainty_record(res, (W, H))
    rec.update(extra or {})
    return rec


def _is_numeric_array(v) -> bool:
    return isinstance(v, np.ndarray) and v.dtype.kind in "fiu"


def write_opencv_yaml(path, record: dict) -> str:
    """Write ``record`` with ``cv2.FileStorage`` (YAML for .yml/.yaml, XML for .xml): arrays as
    ``!!opencv-matrix`` (1-D arrays as flow sequences), numbers, strings, lists of strings as sequences;
    a comment at the top names the units (and the field ``units`` holds them)."""
    import cv2  # here: most commands never need OpenCV, and its import is long
    path = str(path)
    if Path(path).suffix.lower() not in (".yml", ".yaml", ".xml"):
        raise ValueError(f"argument `path` must end in .yml, .yaml or .xml, got {path!r}.")
    if not isinstance(record, dict):
        raise TypeError(f"argument `record` must be a dict, got {type(record).__name__}.")
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_WRITE)
    if not fs.isOpened():
        raise ValueError(f"argument `path`: cannot write {path!r}.")
    try:
        fs.writeComment(_units_comment(record.get("units", "the board's units")))
        for k, v in record.items():
            _write_field(fs, k, v)
    finally:
        fs.release()
    return path


def _write_field(fs, k: str, v) -> None:
    """One field of ``write_opencv_yaml``'s record; a dict is a map of such fields."""
    import cv2
    if isinstance(v, bool):
        fs.write(k, int(v))
    elif isinstance(v, (int, np.integer)):
        fs.write(k, int(v))
    elif isinstance(v, (float, np.floating)):
        fs.write(k, float(v))
    elif isinstance(v, str):
        fs.write(k, v)
    elif _is_numeric_array(v) and v.ndim == 1:
        fs.startWriteStruct(k, cv2.FileNode_SEQ | cv2.FileNode_FLOW)
        for x in v:
            fs.write("", int(x) if v.dtype.kind in "iu" else float(x))
        fs.endWriteStruct()
    elif _is_numeric_array(v) and v.ndim == 2:
        fs.write(k, np.ascontiguousarray(v, np.float64))
    elif isinstance(v, (list, tuple)) and all(isinstance(s, str) for s in v):
        fs.startWriteStruct(k, cv2.FileNode_SEQ)
        for s in v:
            fs.write("", s)
        fs.endWriteStruct()
    elif isinstance(v, dict):
        fs.startWriteStruct(k, cv2.FileNode_MAP)
        for kk, vv in v.items():
            _write_field(fs, str(kk), vv)
        fs.endWriteStruct()
    else:
        raise ValueError(f"argument `record` field {k!r} has a value of type {type(v).__name__} that "
                         "FileStorage cannot hold here.")


def _to_json(v):
    """A record's value as JSON: arrays as nested lists, a non-finite number (a σ the data do not determine is
    NaN) as null — strict JSON has no NaN; ``read_opencv_yaml`` reads it back as NaN."""
    if isinstance(v, np.ndarray):
        if v.dtype.kind == "f" and not np.all(np.isfinite(v)):
            return np.where(np.isfinite(v), v, None).tolist()
        return v.tolist()
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if np.isfinite(v) else None
    if isinstance(v, tuple):
        return list(v)
    if isinstance(v, dict):
        return {k: _to_json(x) for k, x in v.items()}
    return v


def write_opencv_json(path, record: dict) -> str:
    """The JSON twin of ``write_opencv_yaml``: the same keys and values (matrices as nested lists), and the
    units comment as the field ``_comment``."""
    if not isinstance(record, dict):
        raise TypeError(f"argument `record` must be a dict, got {type(record).__name__}.")
    out = {"_comment": _units_comment(record.get("units", "the board's units"))}
    out.update({k: _to_json(v) for k, v in record.items()})
    with open(path, "w") as fh:
        json.dump(out, fh, indent=1, allow_nan=False)
    return str(path)


def _from_json(v):
    if isinstance(v, list) and v and all(isinstance(s, str) for s in v):
        return list(v)
    if isinstance(v, list):
        a = np.asarray(v)
        if a.dtype == object:              # numbers with nulls (non-finite values, ``_to_json``)
            try:
                a = np.asarray(v, np.float64)
            except (TypeError, ValueError):
                return v
        if a.dtype.kind in "fiu":
            return a.astype(np.float64) if a.ndim == 2 else a
    if isinstance(v, bool):
        return int(v)
    return v


def _node(n):
    if n.isInt():
        return int(n.real())
    if n.isReal():
        return float(n.real())
    if n.isString():
        return n.string()
    if n.isMap():
        m = n.mat() if n.getNode("dt").isString() else None    # an !!opencv-matrix, or a map of fields
        if m is not None:
            return np.asarray(m, np.float64).reshape(int(n.getNode("rows").real()), int(n.getNode("cols").real()))
        # A map's fields as plain lists (as JSON reads them), so that both files read back equal.
        return {k: (lambda x: x.tolist() if isinstance(x, np.ndarray) else x)(_node(n.getNode(k))) for k in n.keys()}
    if n.isSeq():
        items = [_node(n.at(i)) for i in range(n.size())]
        if items and all(isinstance(s, str) for s in items):
            return items
        if all(isinstance(x, (int, float)) for x in items):
            return np.asarray(items)
        return items
    return None


def read_opencv_yaml(path, strict: bool = True) -> dict:
    """Read a calibration file written by ``write_opencv_yaml`` (.yml/.yaml/.xml, via ``cv2.FileStorage``) or
    ``write_opencv_json`` (.json) back to its record: matrices as float64 arrays, numeric sequences as arrays,
    lists of strings as lists, a map's fields (``projection_uncertainty``) as nested lists. Any FileStorage file of top-level fields reads (e.g. OpenCV's own
    intrinsics.yml). A .json holds the fields of ``JSON_FIELDS`` only: another is a ValueError naming it
    (``strict``), or with ``strict=False`` a warning."""
    import cv2  # here: most commands never need OpenCV, and its import is long
    path = str(path)
    if not os.path.isfile(path):
        raise ValueError(f"argument `path`: calibration file {path!r} does not exist.")
    if Path(path).suffix.lower() == ".json":
        try:
            d = json.loads(Path(path).read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"argument `path`: {path!r} is not valid JSON: {err}") from err
        if not isinstance(d, dict):
            raise ValueError(f"argument `path`: {path!r} must hold a JSON object.")
        try:
            unknown = check_keys(d, JSON_FIELDS, strict=strict)
        except ValueError as err:
            raise ValueError(f"argument `path`: {path!r}: {err}") from None
        for k in unknown:
            warnings.warn(f"calibration file {path!r}: field `{k}` is not a known field; ignored.", UserWarning,
                          stacklevel=2)
        return {k: _from_json(v) for k, v in d.items() if k != "_comment" and k not in unknown}
    try:
        fs = cv2.FileStorage(path, cv2.FILE_STORAGE_READ)
    except cv2.error as err:
        raise ValueError(f"argument `path`: cv2.FileStorage cannot read {path!r}.") from err
    if not fs.isOpened():
        raise ValueError(f"argument `path`: cv2.FileStorage cannot read {path!r}.")
    try:
        root = fs.root()
        return {k: _node(root.getNode(k)) for k in root.keys()}
    finally:
        fs.release()
