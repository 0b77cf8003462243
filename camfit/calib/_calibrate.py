"""Chessboard calibration: corners from images (or stored corners), per-eye intrinsics and
distortion, rig poses, and the stereo relation (the seed's IPD model and free extrinsics side by side).

The fits (``method="sequential"`` of ``camfit.calib.calibrate_camera`` / ``calibrate_stereo``, and
``run_calibration``) are camfit's general fitter (``camfit.fit``): a homography start, then
Levenberg–Marquardt over the same parameters as cv2.calibrateCamera (fx, fy, cx,
cy as frustum tangents, k1 k2 p1 p2 k3 [k4 k5 k6], one pose per view) and
cv2.stereoCalibrate (CALIB_FIX_INTRINSIC: the left pose per view and R, T).
"""

from __future__ import annotations

import dataclasses
import glob
import os
import re
import warnings
from pathlib import Path

import numpy as np

from .. import _json_fields as J
from ..fit._fit import FitResult, fit
from ..fit._model import dist_slots
from ..fit._problem import FitModel, make_problem
from ._views import detect_views, natural_sorted

TANS = ("tan_left", "tan_right", "tan_down", "tan_up")


def board_object_points(cols: int, rows: int, square: float) -> np.ndarray:
    """Inner-corner coordinates of a cols × rows board in its own frame (z = 0), OpenCV's order."""
    if cols < 2 or rows < 2:
        raise ValueError(f"argument `board` must have at least 2 × 2 inner corners, got {cols} × {rows}.")
    if not square > 0:
        raise ValueError(f"argument `square` must be positive, got {square}.")
    g = np.stack(np.meshgrid(np.arange(cols), np.arange(rows)), -1).reshape(-1, 2) * float(square)
    return np.column_stack([g, np.zeros(len(g))])


def detect_corners(paths, board: tuple[int, int], progress=None) -> dict:
    """Corners of each image (OpenCV detector + cornerSubPix 11×11), or None where the board is not found.

    Returns {path: (N, 2) array or None}; also the image size of the first readable image as key
    ``"__image_size__"``. Images that cannot be read or have another size than the first get None
    (``camfit.calib.detect_views`` names each one's reason).
    """
    det = detect_views(paths, board, progress=progress)
    out = dict(det.corners)
    out["__image_size__"] = det.image_size
    return out


def view_key(path: str) -> str:
    """The view's name shared by its left and right image: the file stem without 'left'/'right'."""
    stem = Path(path).stem
    return re.sub(r"(?i)(left|right|_l$|_r$)", "", stem)


def _number_array(x, field: str, width: int) -> np.ndarray:
    """A JSON list of [..] rows of ``width`` numbers as an (N, width) array; ValueError naming the field."""
    try:
        a = np.asarray(x, np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"field `{field}` must be a list of [{', '.join('xyz'[:width] if width == 3 else 'uv')}] "
                         "rows of numbers.") from None
    if a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"field `{field}` must be a list of rows of {width} numbers, got shape {a.shape}.")
    return a


def load_stored_corners(path: str, strict: bool = True):
    """(object_points, image_size, {"left": {view: corners}, "right": {...}}) from .npz or .json
    (docs/formats.md, "Stored corners").

    .npz: keys ``left01`` … / ``right01`` … (N×2, OpenCV pixels), ``object_points_m`` and
    ``image_size`` (the layout of camfit's sample ``corners_9x6_subpix.npz``); a view with its own board
    layout has ``object_points_m_<view>``. .json: {"image_size": [W, H], "object_points": [[x,y,z], …] or
    {view: [[x,y,z], …]} (a layout per view, e.g. a view whose board axes are swapped), "left": {view:
    [[u,v], …]}, "right": {…}} ("camera" for one camera is read as "left"). ``object_points`` is returned
    as one (N, 3) array, or as {view: (N_v, 3)} when the views have their own layouts. ``strict``: an unknown
    top-level field of a .json is a ValueError naming it (as PROBLEM.json's); ``strict=False`` warns.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"corners file {path!r} does not exist.")
    if p.suffix == ".npz":
        obj, per_view, size, views = _read_npz(p, path)
    elif p.suffix == ".json":
        try:
            obj, per_view, size, views = _read_json(path, strict)
        except ValueError as err:
            msg = str(err)
            raise ValueError(msg if msg.startswith("corners file") else f"corners file {path!r}: {msg}") from None
    else:
        raise ValueError(f"corners file {path!r} must be .npz or .json.")
    _check_layouts(path, obj, per_view, views)
    if per_view:
        all_views = set(views["left"]) | set(views["right"])
        obj = {v: per_view.get(v, obj) for v in all_views}
    return obj, size, views


def _read_npz(p: Path, path: str):
    """(object points or None, {view: its own layout}, image size, corners per eye) of a stored .npz."""
    views, per_view = {"left": {}, "right": {}}, {}
    d = np.load(p)
    if "object_points_m" not in d or "image_size" not in d:
        raise ValueError(f"corners file {path!r} lacks `object_points_m` or `image_size`.")
    obj = np.asarray(d["object_points_m"], np.float64)
    size = tuple(int(v) for v in d["image_size"])
    for k in d.files:
        m = re.fullmatch(r"(left|right|camera)(.*)", k)
        if m:
            c = np.asarray(d[k], np.float64)
            if c.size % 2:
                raise ValueError(f"corners file {path!r}: array `{k}` holds {c.size} numbers, not (u, v) pairs.")
            views["right" if m.group(1) == "right" else "left"][m.group(2)] = c.reshape(-1, 2)
        m = re.fullmatch(r"object_points_m_(.+)", k)
        if m:
            per_view[m.group(1)] = np.asarray(d[k], np.float64)
    return obj, per_view, size, views


CORNERS_FIELDS = ("image_size", "object_points", "left", "right", "camera")


def _read_json(path: str, strict: bool = True):
    """As ``_read_npz`` for a stored .json; ValueError naming the field (``strict``: an unknown one too; else a
    ``UserWarning``)."""
    views, per_view = {"left": {}, "right": {}}, {}
    d = J.load_json(path, "corners")
    for field in J.check_keys(d, CORNERS_FIELDS, strict=strict):
        warnings.warn(f"corners field `{field}` is not a known field and is ignored.", UserWarning, stacklevel=3)
    o = J.require(d, "object_points", "object_points")
    size = J.image_size(J.require(d, "image_size", "image_size"))
    if isinstance(o, dict):
        per_view = {str(v): _number_array(x, f"object_points.{v}", 3) for v, x in o.items()}
        obj = None
    else:
        obj = _number_array(o, "object_points", 3)
    for key in ("left", "right", "camera"):
        if d.get(key) is not None and not isinstance(d[key], dict):
            raise ValueError(f"field `{key}` must be an object of view name → corners.")
    if d.get("camera") and (d.get("left") or d.get("right")):
        raise ValueError("give `camera` (one camera) or `left`/`right`, not both.")
    for eye, key in (("left", "left"), ("right", "right"), ("left", "camera")):
        for v, c in (d.get(key) or {}).items():
            views[eye][str(v)] = _number_array(c, f"{key}.{v}", 2)
    return obj, per_view, size, views


def _check_layouts(path: str, obj, per_view: dict, views: dict) -> None:
    """Every view's corners match its board layout (its own, or the shared one) and are finite."""
    if obj is not None:
        if obj.ndim != 2 or obj.shape[1] != 3:
            raise ValueError(f"corners file {path!r}: object points must be (N, 3), got {obj.shape}.")
    for v, o in per_view.items():
        if o.ndim != 2 or o.shape[1] != 3 or not np.all(np.isfinite(o)):
            raise ValueError(f"corners file {path!r}: object points of view {v!r} must be (N, 3) and finite.")
    for eye in views:
        for v, c in views[eye].items():
            o = per_view.get(v, obj)
            if o is None:
                raise ValueError(f"corners file {path!r}: view {v!r} has no object points.")
            if c.shape != (len(o), 2) or not np.all(np.isfinite(c)):
                raise ValueError(f"corners file {path!r}: view {eye}{v} must hold {len(o)} finite (u, v) corners.")


def _model_for(distortion, fixed=None, stereo="mono", frustum="shared", loss="l2", loss_scale=1.0):
    return FitModel(stereo=stereo, frustum=frustum, distortion=distortion, fixed=dict(fixed or {}), loss=loss,
                    loss_scale=float(loss_scale))


def sequential_camera(object_points, views: list, image_size, *, distortion: str = "radtan5", fix: dict | None = None,
                      solver: str = "camfit.levenberg_marquardt", max_steps: int = 500, loss: str = "l2",
                      loss_scale: float = 1.0) -> FitResult:
    """One camera from many views of a board (cv2.calibrateCamera's model) with camfit's general fitter
    (``camfit.calib.calibrate_camera(..., method="sequential")``). ``fix``: distortion coefficients held at a
    value, e.g. {"k3": 0} (the joint fit takes every OpenCV flag). ``loss``: "l2", "huber" or "cauchy" (scale
    ``loss_scale`` px), a robust loss against bad corners."""
    obs = [dict(eye="mono", rig_pose=k, point_index=list(range(len(object_points))), pixels=np.asarray(c).tolist())
           for k, c in enumerate(views)]
    prob = make_problem(object_points, obs, image_size)
    return fit(prob, _model_for(distortion, fix, loss=loss, loss_scale=loss_scale), solver=solver,
               max_steps=max_steps)


def intrinsics_of(res: FitResult, group: str, eye: str) -> dict:
    """The fitted tangents and distortion of a mono fit, renamed for a stereo fit's group/eye."""
    out = {f"frustum.{group}.{t}": res.param(f"frustum.mono.{t}") for t in TANS}
    if res.layout.dist is not None:
        for c in dist_slots(res.model.distortion):
            out[f"distortion.{eye}.{c}"] = res.param(f"distortion.mono.{c}")
    return out


def sequential_stereo(object_points, left_views: list, right_views: list, image_size, left: FitResult,
                      right: FitResult, *, stereo: str = "free", distortion: str = "radtan5",
                      solver: str = "camfit.levenberg_marquardt", max_steps: int = 500, loss: str = "l2",
                      loss_scale: float = 1.0) -> FitResult:
    """The rig from paired views with both cameras' intrinsics and distortion held at their own
    calibrations (cv2.stereoCalibrate with CALIB_FIX_INTRINSIC; ``camfit.calib.calibrate_stereo(...,
    method="sequential")``): ``stereo="free"`` fits R, T between the eyes; ``stereo="ipd"`` fits the seed's
    rig (parallel eyes ∓t/2 apart)."""
    n = len(object_points)
    obs = []
    for k, (cl, cr) in enumerate(zip(left_views, right_views)):
        obs.append(dict(eye="left", rig_pose=k, point_index=list(range(n)), pixels=np.asarray(cl).tolist()))
        obs.append(dict(eye="right", rig_pose=k, point_index=list(range(n)), pixels=np.asarray(cr).tolist()))
    fixed = {**intrinsics_of(left, "left", "left"), **intrinsics_of(right, "right", "right")}
    prob = make_problem(object_points, obs, image_size)
    return fit(prob, _model_for(distortion, fixed, stereo=stereo, frustum="per_eye", loss=loss,
                                loss_scale=loss_scale), solver=solver, max_steps=max_steps)


@dataclasses.dataclass
class Calibration:
    image_size: tuple
    object_points: np.ndarray
    views: list                      # view names used (paired for stereo)
    left_views: list
    right_views: list | None
    left: FitResult
    right: FitResult | None
    stereo_free: FitResult | None
    stereo_ipd: FitResult | None
    not_found: list


def run_calibration(object_points, image_size, corners: dict, *, distortion="radtan5", fix=None,
                    solver="camfit.levenberg_marquardt", progress=None, seed_ipd: bool = True, loss: str = "l2",
                    loss_scale: float = 1.0) -> Calibration:
    """The sequential calibration from corners {"left": {view: (N,2)}, "right": {...}} (right optional): each
    camera alone, then the rig with the intrinsics held (free R, T; and the seed's IPD model when
    ``seed_ipd``). ``loss``: a robust loss for every fit (see ``sequential_camera``).

    ``progress``: an optional callable taking one line of text per stage (the CLI prints them to stderr).
    """
    rl = dict(loss=loss, loss_scale=loss_scale)
    progress = progress or (lambda _msg: None)
    left = {v: c for v, c in corners.get("left", {}).items() if c is not None}
    right = {v: c for v, c in corners.get("right", {}).items() if c is not None}
    eye = "left" if corners.get("right") else ""                  # one camera: the view's own name
    not_found = [f"{eye}{v}" for v, c in corners.get("left", {}).items() if c is None] + \
                [f"right{v}" for v, c in corners.get("right", {}).items() if c is None]
    if len(left) < 3:
        raise ValueError(f"argument `corners` has the board in only {len(left)} left views; calibration needs 3.")
    names_l = natural_sorted(left)
    cam = "left camera" if right else "camera"
    progress(f"fitting the {cam} on {len(names_l)} views ({distortion}) …")
    res_l = sequential_camera(object_points, [left[v] for v in names_l], image_size, distortion=distortion, fix=fix,
                              solver=solver, **rl)
    progress(f"  {cam}: RMS {res_l.rms_px:.4f} px, {'converged' if res_l.converged else 'NOT converged'}")
    if not right:
        return Calibration(image_size, object_points, names_l, [left[v] for v in names_l], None, res_l, None, None,
                           None, not_found)
    names_r = natural_sorted(right)
    progress(f"fitting the right camera on {len(names_r)} views …")
    res_r = sequential_camera(object_points, [right[v] for v in names_r], image_size, distortion=distortion,
                              fix=fix, solver=solver, **rl)
    progress(f"  right: RMS {res_r.rms_px:.4f} px, {'converged' if res_r.converged else 'NOT converged'}")
    pairs = natural_sorted(set(left) & set(right))
    if len(pairs) < 1:
        raise ValueError("arguments `left`/`right` share no view with the board found in both images.")
    lv, rv = [left[v] for v in pairs], [right[v] for v in pairs]
    progress(f"fitting the stereo rig on {len(pairs)} paired views: free R, T"
             + (" and the seed's IPD model …" if seed_ipd else " …"))
    free = sequential_stereo(object_points, lv, rv, image_size, res_l, res_r, stereo="free", distortion=distortion,
                             solver=solver, **rl)
    ipd = None
    if seed_ipd:
        ipd = sequential_stereo(object_points, lv, rv, image_size, res_l, res_r, stereo="ipd",
                                distortion=distortion, solver=solver, **rl)
    progress(f"  free extrinsics: RMS {free.rms_px:.4f} px"
             + (f"; seed IPD model: RMS {ipd.rms_px:.4f} px" if ipd is not None else ""))
    return Calibration(image_size, object_points, pairs, lv, rv, res_l, res_r, free, ipd, not_found)


def find_images(pattern: str) -> list[str]:
    paths = sorted(glob.glob(os.path.expanduser(pattern)))
    if not paths:
        raise ValueError(f"the image glob {pattern!r} matches no file.")
    return paths
