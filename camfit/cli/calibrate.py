"""``camfit calibrate``: calibrate a camera or stereo rig from chessboard images or stored corners.

Writes calibration.yml (cv2.FileStorage, OpenCV's own names: K1 D1 K2 D2 R T E F
R1 R2 P1 P2 Q for a rig, camera_matrix / distortion_coefficients for one camera)
and its JSON twin calibration.json, prints the per-view table with the bad views
flagged, and draws the figures. The default is the joint fit of everything
(cv2.stereoCalibrate's / cv2.calibrateCamera's model); ``--method sequential``
gives camfit's general fitter per camera then the rig (and RESULT.json).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings

import numpy as np

from ..calib import (board_object_points, calibrate_camera, calibrate_stereo, calibration_figures,
                     calibration_section, calibration_summary, camera_record, load_stored_corners, run_calibration,
                     stereo_record, write_opencv_json, write_opencv_yaml)
from ..calib._calibrate import find_images, view_key
from ..calib._export import next_view_summary, sequential_record, uncertainty_summary
from ..calib._view_checks import MIN_VIEWS_FREE, board_size_in, corners_outside, refuse_bad_views
from ..calib._views import (corner_residuals, detect_views, flag_views, format_view_table, natural_sorted,
                            right_poses, stack_views)
from ..calib._reweight import combined_errors, reweighted_fit
from ..calib._figure_worker import figure_worker_started, start_figure_worker, stop_figure_worker
from ..calib._figures import fast_calibration_figures, start_calibration_figures, suggested_views_figure
from ..calib._next_view import next_view
from ..calib._uncertainty import start_uncertainty_programs
from ..fit import result_to_dict
from ..fit._solvers import DEFAULT_SOLVER
from . import _calibrate_rig
from ._progress import progress_bar
from .main import InputError, output_errors

EXAMPLES = """examples:
  camfit calibrate --left 'data/left*.jpg' --right 'data/right*.jpg' --board 9x6 --square 0.025 -o calib
  camfit calibrate --corners corners_9x6_subpix.npz -o calib
  camfit calibrate --left 'cam/*.png' --board 9x6 --square 0.025 --fix k3=0 -o calib   (one camera)
  camfit calibrate --corners c.npz --fix cx=303.1 --fix cy=241.7 --fix-aspect-ratio --zero-tangent
  camfit calibrate --left 'cam/*.png' --drop-bad -o calib     (flagged views dropped, then refitted)
  camfit calibrate --corners c.npz --method sequential --seed-ipd   (per-camera fits, and the seed's IPD model)
  camfit calibrate --camera cam0=v/cam0.mp4 --camera cam1=v/cam1.mp4 --every 5 \\
      --board charuco:5x7:0.04:0.03:DICT_5X5_100 --pair-out cam0,cam1 -o rig   (N cameras: docs/rigs.md)
"""

INTRINSICS = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="calibrate a camera / stereo rig from chessboard images or corners",
                       description=__doc__.split("\n\n", 1)[0], epilog=EXAMPLES,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--left", help="glob of left (or single-camera) images")
    p.add_argument("--right", help="glob of right images (optional)")
    p.add_argument("--corners", help="stored corners (.npz or .json, docs/formats.md) instead of images")
    p.add_argument("--lenient", action="store_true",
                   help="ignore unknown fields of a --corners .json with a warning (default: exit 2 naming the field)")
    p.add_argument("--board", default="9x6", help="inner corners COLSxROWS (default 9x6, with --square), or a board "
                   "spec chessboard:…|charuco:…|aprilgrid:…|circles:… (docs/rigs.md)")
    p.add_argument("--square", type=float, default=0.025, help="square size in metres (default 0.025)")
    p.add_argument("--distortion", default="radtan5",
                   choices=("none", "radtan5", "rational8", "thin_prism", "tilted", "fisheye", "omnidir", "eucm",
                            "double_sphere"),
                   help="radtan5: k1 k2 p1 p2 k3 (OpenCV's default); rational8: + k4 k5 k6 (CALIB_RATIONAL_MODEL); "
                        "thin_prism: + s1..s4 (CALIB_THIN_PRISM_MODEL); tilted: + tau_x tau_y (CALIB_TILTED_MODEL); "
                        "the wide models fisheye (cv2.fisheye), omnidir (cv2.omnidir), eucm, double_sphere")
    _register_rig(p)
    p.add_argument("--fix", action="append", default=[], metavar="NAME[=VALUE]",
                   help="hold an intrinsic: fx fy cx cy k1..k6 p1 p2 (optionally left./right.), at VALUE or at its "
                        "start; e.g. --fix k3 (CALIB_FIX_K3), --fix cx=303.1; repeatable")
    p.add_argument("--fix-principal-point", action="store_true", help="CALIB_FIX_PRINCIPAL_POINT (= --fix cx --fix cy)")
    p.add_argument("--fix-focal-length", action="store_true", help="CALIB_FIX_FOCAL_LENGTH (= --fix fx --fix fy)")
    p.add_argument("--fix-aspect-ratio", nargs="?", const=1.0, type=float, default=None, metavar="FX/FY",
                   help="CALIB_FIX_ASPECT_RATIO: fx = ratio·fy (default ratio 1)")
    p.add_argument("--same-focal-length", action="store_true",
                   help="stereo: the right camera's fx, fy equal the left's (the tie of CALIB_SAME_FOCAL_LENGTH)")
    p.add_argument("--zero-tangent", action="store_true", help="CALIB_ZERO_TANGENT_DIST: p1 = p2 = 0")
    p.add_argument("--max-iterations", type=int, default=500, metavar="N",
                   help="most Levenberg-Marquardt steps of the joint fit (default 500, the general fitter's; a "
                        "well-posed fit stops in 10-30; rational8 on OpenCV's 13-pair sample crawls along a "
                        "valley for ~300)")
    p.add_argument("--method", choices=("joint", "sequential"), default="joint",
                   help="joint (default): everything in one fit (camfit.calib.calibrate_stereo / "
                        "calibrate_camera); sequential: camfit's general fitter per camera, then the rig")
    p.add_argument("--fast", action="store_true", help="deprecated: the joint fit, now the default (--method joint)")
    p.add_argument("--seed-ipd", action="store_true",
                   help="with --method sequential: also fit the seed's IPD model (parallel eyes), labelled as such")
    p.add_argument("--loss", default="l2", choices=("l2", "huber", "cauchy"),
                   help="robust loss of the corner errors (joint fit: iteratively reweighted; sequential: camfit's "
                        "general fitter's loss)")
    p.add_argument("--loss-scale", type=float, default=1.0, help="scale of the robust loss in pixels (default 1)")
    p.add_argument("--drop-bad", action="store_true",
                   help="drop the flagged views (RMS far above the median, or outlying corners) and refit")
    p.add_argument("--bad-factor", type=float, default=3.0,
                   help="flag a view whose RMS exceeds this many times the median view RMS (default 3)")
    p.add_argument("--corner-sigma", type=float, default=8.0,
                   help="name a corner whose error exceeds this many robust σ (default 8)")
    p.add_argument("--solver", default=DEFAULT_SOLVER,
                   help=f"solver of --method sequential (default {DEFAULT_SOLVER}, camfit's engine; the others as "
                        "`camfit fit --solver`)")
    p.add_argument("-o", "--out", default="camfit-calib", help="output folder (default camfit-calib)")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--suggest", type=int, default=0, metavar="N",
                   help="print the N board poses that would most shrink the projection uncertainty (joint fit), "
                        "and draw them over the coverage (suggested_views.png)")
    p.set_defaults(func=run)


def _register_rig(p) -> None:
    """The options of an N-camera rig (cli/_calibrate_rig.py)."""
    p.add_argument("--camera", action="append", default=[], metavar="NAME=SOURCE",
                   help="a camera of an N-camera rig: an image glob, a folder or a video; repeatable")
    p.add_argument("--every", type=int, default=1, metavar="K", help="every K-th frame or image (default 1)")
    p.add_argument("--pair", default="auto", choices=("auto", "index", "name"),
                   help="views across cameras by frame index or file name (default: index for videos)")
    p.add_argument("--allow-unequal-frames", action="store_true",
                   help="pair by index cameras whose frame counts differ")
    p.add_argument("--reference", metavar="NAME", help="the camera whose frame holds the rig (default: the first)")
    p.add_argument("--intrinsics", metavar="FILE",
                   help="hold each camera FILE names at its intrinsics there (camfit's calibration.json, e.g. of "
                        "each camera calibrated alone); the rig's poses then carry no uncertainty of them")
    p.add_argument("--camera-model", action="append", default=[], metavar="NAME=MODEL",
                   help="camera NAME's own model (any of --distortion's), the others taking --distortion; "
                        "repeatable, e.g. --camera-model cam_4=fisheye")
    p.add_argument("--pair-out", action="append", default=[], metavar="A,B",
                   help="write stereo_A_B.yml/.json (K1 D1 K2 D2 R T, rectification) for cameras A, B; repeatable "
                        "(default for the cameras left, right: stereo_left_right)")


def _err(*a):
    print(*a, file=sys.stderr)


def _parse_fix(args) -> dict:
    out = {}
    for it in args.fix:
        k, eq, v = it.partition("=")
        k = k.strip()
        if k.rpartition(".")[2] not in INTRINSICS or k.rpartition(".")[0] not in ("", "left", "right"):
            raise InputError(f"option `--fix {it}` names no intrinsic; use one of {', '.join(INTRINSICS)} "
                             "(optionally left./right.), e.g. --fix cx=303.1.")
        if eq:
            try:
                out[k] = float(v)
            except ValueError as err:
                raise InputError(f"option `--fix {it}` has a value that is not a number.") from err
        else:
            out[k] = None
    for flag, names in (("fix_principal_point", ("cx", "cy")), ("fix_focal_length", ("fx", "fy"))):
        if getattr(args, flag):
            for n in names:
                out.setdefault(n, None)
    return out


def _corners_from_images(args, board):
    views, paths, size, blurred = {}, {}, None, {}
    for eye, pattern in (("left", args.left), ("right", args.right)):
        if not pattern:
            continue
        try:
            files = find_images(pattern)
        except ValueError as err:
            raise InputError(f"option `--{eye}`: {err}") from None
        label = eye if args.right else "camera"
        _err(f"detecting {board[0]}×{board[1]} corners in {len(files)} {label} images …")
        det = detect_views(files, board, progress=progress_bar, image_size=size)
        if det.image_size is None:
            raise InputError(f"option `--{eye}`: no image could be read ({len(det.problems)} files: "
                             f"{next(iter(det.problems.values()), 'none')}).")
        size = det.image_size
        for p, why in det.problems.items():
            _err(f"  skipped {p}: {why}")
        if eye == "left":
            _board_hint(det, board)
        for p, why in det.blurred.items():
            _err(f"  {p}: {why}")
            blurred[(label, view_key(p))] = why
        views[eye] = {view_key(p): c for p, c in det.corners.items()}
        paths[eye] = {view_key(p): p for p in det.corners}
    paths["blurred"] = blurred
    return size, views, paths


def _board_hint(det, board) -> None:
    """A warning naming the board size the images show where it is not ``--board``: tried on one image
    without the board where most have none, else on one with it for a larger board (a part of one is found)."""
    found = [p for p, c in det.corners.items() if c is not None]
    missing = [p for p, why in det.problems.items() if why.startswith("board")]
    if not found and not missing:
        return
    probe = missing[0] if len(missing) > len(found) else found[0]
    size = board_size_in(probe, board, larger_only=probe in found)
    if size is None:
        return
    why = (f"the {board[0]}x{board[1]} board was not found in {len(missing)} of {len(det.corners)} images"
           if probe in missing else f"a {board[0]}x{board[1]} board may be part of a larger one")
    _err(f"warning: {why}; {os.path.basename(probe)} shows {size[0]}x{size[1]} inner corners: rerun with "
         f"--board {size[0]}x{size[1]}")


def run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    if _calibrate_rig.wanted(args):
        return _calibrate_rig.run(args)
    fix = _parse_fix(args)
    try:
        cols, rows = (int(v) for v in args.board.lower().split("x"))
    except ValueError as err:
        raise InputError(f"option `--board` must be COLSxROWS such as 9x6, got {args.board!r}.") from err
    if args.seed_ipd and args.method != "sequential":
        raise InputError("option `--seed-ipd` needs `--method sequential` (the seed's IPD model is fitted on the "
                         "per-camera calibrations).")
    method = args.method
    if args.fast and method == "sequential":
        raise InputError("option `--fast` is the joint fit; it cannot go with `--method sequential`.")
    if args.fast:
        msg = "option `--fast` is deprecated; the joint fit is the default (`--method joint`)"
        warnings.warn(msg, DeprecationWarning, stacklevel=2)
        _err(f"warning: {msg}")
    if not args.loss_scale > 0:
        raise InputError(f"option `--loss-scale` must be positive, got {args.loss_scale}.")
    if args.max_iterations < 1:
        raise InputError(f"option `--max-iterations` must be at least 1, got {args.max_iterations}.")
    if not args.no_figures and method != "sequential":
        start_figure_worker()   # forked now, before XLA starts: they draw the figures
    try:
        return _run(args, method, cols, rows, fix)
    finally:
        stop_figure_worker()


def _run(args, method, cols, rows, fix) -> int:
    paths = {}
    try:
        if args.corners:
            if os.path.isdir(args.corners):
                raise InputError(f"option `--corners`: {args.corners!r} is a directory; give the corners file "
                                 "itself (.npz or .json, docs/formats.md).")
            try:
                with warnings.catch_warnings(record=True) as ignored:
                    warnings.simplefilter("always", UserWarning)
                    obj, size, views = load_stored_corners(args.corners, strict=not args.lenient)
            except ValueError as err:
                raise InputError(f"option `--corners`: {err}") from None
            for w in ignored:
                _err(f"warning: {w.message}")
            _check_inside(views, size)
        elif args.left:
            obj = board_object_points(cols, rows, args.square)
            size, views, paths = _corners_from_images(args, (cols, rows))
        else:
            raise InputError("give `--left` (and optionally `--right`) image globs, or `--corners`.")
        with output_errors(args.out):
            os.makedirs(args.out, exist_ok=True)
            if method == "sequential":
                return _run_sequential(args, obj, size, views, fix, paths)
            return _run_joint(args, obj, size, views, fix, paths)
    except ValueError as err:
        raise InputError(str(err)) from err


def _check_inside(views: dict, size) -> None:
    """InputError naming the first stored corner outside ``image_size`` (corners from a larger image, or
    the wrong ``image_size``), by view and corner."""
    stereo = bool(views.get("right"))
    for eye in ("left", "right"):
        for v, c in (views.get(eye) or {}).items():
            if c is None:
                continue
            out = corners_outside(np.asarray(c)[None], size, [f"{eye if stereo else ''}{v}"])
            if out:
                name, k, u, w = out[0]
                raise InputError(f"option `--corners`: view {name} corner {k} at ({u:.1f}, {w:.1f}) px lies outside "
                                 f"the {size[0]}×{size[1]} image of `image_size` ({len(out)} corners of the view "
                                 "do): are the corners from another image size?")


def _refuse_views(obj, size, eyes: dict, names, fix: dict, paths: dict, from_images: bool) -> None:
    """The joint fit's refusals (``refuse_bad_views``) before it, naming each view by its key and, from
    images, its files, and each camera by its option (the fit itself names view indices and its arguments)."""
    stacked = {e: stack_views(obj, eyes[e], names) for e in eyes}
    X = next(iter(stacked.values()))[0]
    stereo = len(eyes) > 1
    files = {v: [os.path.basename(paths[e][v]) for e in eyes if v in paths.get(e, {})] for v in names}
    shown = [f"{v} ({', '.join(files[v])})" if files[v] else v for v in names]
    where = "the images" if from_images else "option `--corners`"
    labels = {e: (f"the {e} images" if from_images else f"{where}, {e} views") if stereo else where for e in eyes}
    labels["views"] = where
    free = [n for n in ("fx", "fy", "cx", "cy") if not {n, f"left.{n}", f"right.{n}"} & set(fix)]
    refuse_bad_views(X[0] if np.all(X == X[:1]) else None, {e: p for e, (_, p) in stacked.items()}, size, free,
                     names=shown, labels=labels)


def _found(views: dict, eye: str) -> dict:
    return {v: c for v, c in (views.get(eye) or {}).items() if c is not None}


def _fit_joint(obj, size, eyes: dict, names, args, fix):
    """The joint fit over ``names``: (result, X, pixels per eye); with ``--loss`` reweighted until the weights
    settle (``calib._reweight.reweighted_fit``: each corner's weight from its error, both images' combined)."""
    out = reweighted_fit(lambda w: _fit_joint_once(obj, size, eyes, names, args, fix, w),
                         lambda fit: combined_errors(_residuals(*fit, len(fit[2]) == 2)), args.loss, args.loss_scale)
    if args.loss != "l2":
        _err(f"  {args.loss} loss (scale {args.loss_scale:g} px): {out.rounds} reweighted fits, "
             f"{int(np.sum(out.weights < 0.999))} corners down-weighted")
    return out.result


def _fit_joint_once(obj, size, eyes: dict, names, args, fix, weights):
    X, L = stack_views(obj, eyes["left"], names)
    kw = dict(fix=fix if any(v is not None for v in fix.values()) else tuple(fix), distortion=args.distortion,
              zero_tangent=args.zero_tangent, max_iterations=args.max_iterations,
              fix_aspect_ratio=False if args.fix_aspect_ratio is None else args.fix_aspect_ratio)
    if "right" in eyes:
        R = stack_views(obj, eyes["right"], names)[1]
        return calibrate_stereo(X, L, R, size, same_focal_length=args.same_focal_length, weights=weights,
                                **kw), X, (L, R)
    if args.same_focal_length:
        raise InputError("option `--same-focal-length` needs a stereo rig (`--right` or right views).")
    if any("." in k for k in fix):
        raise InputError("option `--fix`: one camera takes names without 'left.'/'right.'.")
    return calibrate_camera(X, L, size, weights=weights, **kw), X, (L,)


def _residuals(res, X, pix, stereo: bool) -> dict:
    """Per-corner residual vectors {camera: (V, N, 2)} of a joint result (OpenCV's projection)."""
    if not stereo:
        return {"camera": corner_residuals(res.K, res.dist, res.rvecs, res.tvecs, X, pix[0])}
    rv_r, tv_r = right_poses(res.R, res.T, res.rvecs, res.tvecs)
    return {"left": corner_residuals(res.K_left, res.dist_left, res.rvecs, res.tvecs, X, pix[0]),
            "right": corner_residuals(res.K_right, res.dist_right, rv_r, tv_r, X, pix[1])}


def _errors(res, X, pix, stereo: bool):
    r = _residuals(res, X, pix, stereo)
    return r, {eye: np.linalg.norm(v, axis=-1) for eye, v in r.items()}


def _joint_views(views: dict):
    """(corners per eye, the views fitted, the images without the board) of a joint fit; InputError under 3."""
    left, right = _found(views, "left"), _found(views, "right")
    stereo = bool(views.get("right"))
    missing = [f"{'left' if stereo else ''}{v}" for v, c in (views.get("left") or {}).items() if c is None]
    missing += [f"right{v}" for v, c in (views.get("right") or {}).items() if c is None]
    names = natural_sorted(set(left) & set(right)) if stereo else natural_sorted(left)
    if stereo:
        only = natural_sorted(set(left) ^ set(right))
        if only:
            _err(f"views without the board in both images (left out of the rig): {', '.join(only)}")
    if len(names) < MIN_VIEWS_FREE:
        raise InputError(f"the board was found in {len(names)} {'paired ' if stereo else ''}views; a calibration "
                         f"needs at least {MIN_VIEWS_FREE}.")
    return ({"left": left, "right": right} if stereo else {"left": left}), names, missing


def _fit_and_flag(args, obj, size, eyes: dict, names, fix, paths):
    """The joint fit, its per-view table, and with ``--drop-bad`` the refit without the flagged views:
    (result, X, pixels, residuals, table rows, views fitted, views dropped, the first fit's rows)."""
    stereo = "right" in eyes
    res, X, pix = _fit_joint(obj, size, eyes, names, args, fix)
    resid, errs = _errors(res, X, pix, stereo)
    rows = flag_views(names, errs, view_factor=args.bad_factor, corner_sigma=args.corner_sigma,
                      other=paths.get("blurred"))
    first_rows, dropped = rows, natural_sorted({r.view for r in rows if r.bad}) if args.drop_bad else []
    if dropped:
        if len(names) - len(dropped) < MIN_VIEWS_FREE:
            raise InputError(f"option `--drop-bad` would leave {len(names) - len(dropped)} views; need "
                             f"{MIN_VIEWS_FREE}.")
        names = [v for v in names if v not in dropped]
        _err(f"dropping {len(dropped)} flagged view(s): {', '.join(dropped)}; refitting on {len(names)} …")
        res, X, pix = _fit_joint(obj, size, eyes, names, args, fix)
        resid, errs = _errors(res, X, pix, stereo)
        rows = flag_views(names, errs, view_factor=args.bad_factor, corner_sigma=args.corner_sigma,
                          other=paths.get("blurred"))
    return res, X, pix, resid, rows, names, dropped, first_rows


def _held(args, fix: dict) -> list:
    """The held intrinsics and ties as the record's ``fixed`` list."""
    held = sorted(k if v is None else f"{k}={v:g}" for k, v in fix.items())
    if args.zero_tangent:
        held.append("p1=p2=0")
    if args.fix_aspect_ratio is not None:
        held.append(f"fx/fy={args.fix_aspect_ratio:g}")
    if args.same_focal_length:
        held.append("fx,fy right=left")
    return held


def _run_joint(args, obj, size, views, fix, paths) -> int:
    import time

    eyes, names, missing = _joint_views(views)
    stereo = "right" in eyes
    _refuse_views(obj, size, eyes, names, fix, paths, from_images=not args.corners)
    started = None
    if not args.no_figures:
        started = start_calibration_figures([stack_views(obj, eyes[e], names)[1] for e in eyes], names, size, args.out)
    n_corners = stack_views(obj, eyes["left"], names)[0].shape[-2]
    start_uncertainty_programs(not stereo, len(names), n_corners, args.distortion)   # compiled during the fit
    _err(f"fitting the {'stereo rig (joint fit)' if stereo else 'camera'} on {len(names)} views …")
    t0 = time.perf_counter()
    res, X, pix, resid, rows, names, dropped, first_rows = _fit_and_flag(args, obj, size, eyes, names, fix, paths)
    extra = dict(dropped_views=dropped, board_not_found=missing, seconds=float(time.perf_counter() - t0),
                 loss=args.loss if args.loss == "l2" else f"{args.loss}, scale {args.loss_scale:g} px (reweighted)")
    degenerate = str(res.degenerate)
    if degenerate:
        extra["sigma_untrusted"] = degenerate
    record = stereo_record if stereo else camera_record
    rec = record(res, size, names, units="m", fixed=_held(args, fix), distortion=args.distortion, extra=extra)
    yml = write_opencv_yaml(os.path.join(args.out, "calibration.yml"), rec)
    js = write_opencv_json(os.path.join(args.out, "calibration.json"), rec)
    _print_joint(res, rec, stereo)
    print(uncertainty_summary(res, size))
    if args.suggest > 0:
        suggested = next_view(res, n=args.suggest, image_size=size)
        print(next_view_summary(suggested))
        if not args.no_figures:
            print(f"figure: {suggested_views_figure(suggested, pix, size, os.path.join(args.out, 'suggested_views.png'))}")
    _print_views(rows, missing, dropped, first_rows)
    if not args.no_figures:
        _err("drawing the figures" + (" (in worker processes)" if figure_worker_started() else "") + " …")
        for f in fast_calibration_figures(res, rec, X, pix, resid, args.out, paths, bad_factor=args.bad_factor,
                                          started=started):
            print(f"figure: {f}")
    print(f"wrote {yml} and {js}")
    if degenerate:
        print(f"warning: the σ cannot be trusted (a degenerate set of views): {degenerate}")
    return 0 if bool(res.converged) and not degenerate else 1


def _print_views(rows, missing, dropped, first_rows) -> None:
    if missing:
        print(f"board not found in {len(missing)} image(s): {', '.join(natural_sorted(missing))}")
    if dropped:
        print("flagged and dropped before the refit:")
        print(format_view_table(first_rows, only_flagged=True))
    print("per view (after the fit):")
    print(format_view_table(rows))
    flagged = [r for r in rows if r.bad]
    if flagged:
        print(f"warning: RMS far above the median in view(s) {', '.join(natural_sorted({r.view for r in flagged}))}"
              "; rerun with --drop-bad to drop them and refit")


def _print_joint(res, rec, stereo: bool) -> None:
    cams = (("left", "K1", "D1", "std_dev_K1"), ("right", "K2", "D2", "std_dev_K2")) if stereo else \
        (("camera", "camera_matrix", "distortion_coefficients", "std_dev_camera_matrix"),)
    for eye, kK, kD, kS in cams:
        K, sd = rec[kK], rec[kS].ravel()
        print(f"{eye}: fx={K[0, 0]:.4f}±{sd[0]:.4f} fy={K[1, 1]:.4f}±{sd[1]:.4f} cx={K[0, 2]:.4f}±{sd[2]:.4f} "
              f"cy={K[1, 2]:.4f}±{sd[3]:.4f} px, dist={np.round(rec[kD].ravel(), 6).tolist()}")
    state = f"{'converged' if bool(res.converged) else 'NOT converged'} in {int(res.iterations)} iterations"
    if stereo:
        T = rec["T"].ravel()
        print(f"stereo (joint fit): T = {np.round(T, 6).tolist()} ± {np.round(rec['std_dev_T'].ravel(), 6).tolist()} "
              f"m (baseline {np.linalg.norm(T) * 1000:.3f} mm), RMS {float(res.rms_px):.6f} px, {state}")
    else:
        print(f"camera: RMS {float(res.rms_px):.6f} px, {state}")
    # σ NaN: a combination the views leave undetermined (the joint fit's determined directions).
    sd_dist = ("std_dev_D1", "std_dev_D2") if stereo else ("std_dev_distortion_coefficients",)
    undetermined = [f"{eye}.{name}" for (eye, _, _, kS), kSD in zip(cams, sd_dist)
                    for name, s in zip(INTRINSICS, np.concatenate([rec[kS].ravel()[:4], rec[kSD].ravel()]))
                    if not np.isfinite(s)]
    if undetermined:
        print(f"undetermined by these views (σ NaN): {', '.join(undetermined)}" + (
            "; the fit still drifts along them: fewer coefficients (--distortion radtan5), more or wider views, "
            "or a larger --max-iterations" if not bool(res.converged) else ""))


def _run_sequential(args, obj, size, views, fix, paths) -> int:
    if isinstance(obj, dict):
        raise InputError("per-view board layouts need the joint fit (drop `--method sequential` / `--loss`).")
    bad = [k for k, v in fix.items() if v is None or k.rpartition(".")[2] in ("fx", "fy", "cx", "cy") or "." in k]
    if bad or args.fix_aspect_ratio is not None or args.same_focal_length or args.zero_tangent or args.drop_bad:
        raise InputError("`--method sequential` holds distortion coefficients at values only (--fix k3=0); "
                         "the other flags and --drop-bad are on the joint fit (the default).")
    cal = run_calibration(obj, size, views, distortion=args.distortion, fix=fix, solver=args.solver,
                          progress=_err, seed_ipd=args.seed_ipd, loss=args.loss, loss_scale=args.loss_scale)
    main = cal.stereo_free or cal.left
    d = result_to_dict(main)
    d["calibration"] = calibration_section(cal)
    with open(os.path.join(args.out, "RESULT.json"), "w") as fh:
        json.dump(d, fh, indent=1)
    written = [os.path.join(args.out, "RESULT.json")]
    if cal.right is not None:
        rec = sequential_record(cal, fixed=sorted(fix))
        written.append(write_opencv_yaml(os.path.join(args.out, "calibration.yml"), rec))
        written.append(write_opencv_json(os.path.join(args.out, "calibration.json"), rec))
    print(calibration_summary(cal).replace("left:", "left:" if cal.right is not None else "camera:", 1))
    if cal.not_found:
        print(f"board not found in {len(cal.not_found)} images: {', '.join(natural_sorted(cal.not_found))}")
    n = len(cal.object_points)
    if cal.right is None:
        errs = {"camera": np.linalg.norm(np.asarray(cal.left.residuals_px).reshape(-1, n, 2), axis=-1)}
    else:   # the rig's images alternate left, right per view
        r = np.asarray(cal.stereo_free.residuals_px).reshape(-1, 2, n, 2)
        errs = {"left": np.linalg.norm(r[:, 0], axis=-1), "right": np.linalg.norm(r[:, 1], axis=-1)}
    rows = flag_views(cal.views, errs, view_factor=args.bad_factor, corner_sigma=args.corner_sigma,
                      other=paths.get("blurred"))
    print("per view (after the fit):")
    print(format_view_table(rows))
    if not args.no_figures:
        for f in calibration_figures(cal, args.out, paths):
            print(f"figure: {f}")
    print(f"wrote {' and '.join(written)}")
    ok = cal.left.converged and (cal.right is None or (cal.right.converged and cal.stereo_free.converged))
    return 0 if ok else 1
