"""``camfit calibrate``: calibrate a camera or stereo rig from chessboard images or stored corners.

Writes RESULT.json (the format of ``camfit fit``, plus a ``calibration`` section
with each camera's own fit and the stereo models side by side), an OpenCV-style
calibration.yml, and figures: residual vectors over the image, per-view RMS
bars, and detected vs reprojected corners on one image.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from ..calib import (board_object_points, calibrate_stereo_fast, calibration_figures, calibration_section,
                     calibration_summary, detect_corners, fast_calibration_dict, find_images, load_stored_corners,
                     per_view_rms_figure, run_calibration, view_key, write_calibration_yaml, write_fast_yaml)
from ..fit import result_to_dict
from ._progress import progress_bar
from .main import InputError

EXAMPLES = """examples:
  camfit calibrate --left 'data/left*.jpg' --right 'data/right*.jpg' --board 9x6 --square 0.025 -o calib
  camfit calibrate --corners corners_9x6_subpix.npz -o calib
  camfit calibrate --left 'cam/*.png' --board 9x6 --square 0.025 --fix k3=0 -o calib   (one camera)
  camfit calibrate --corners corners_9x6_subpix.npz --fast -o calib      (joint stereo fit in seconds)
"""


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="calibrate a camera / stereo rig from chessboard images or corners",
                       description=__doc__.split("\n\n", 1)[0], epilog=EXAMPLES,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--left", help="glob of left (or single-camera) images")
    p.add_argument("--right", help="glob of right images (optional)")
    p.add_argument("--corners", help="stored corners (.npz or .json) instead of images")
    p.add_argument("--board", default="9x6", help="inner corners COLSxROWS (default 9x6)")
    p.add_argument("--square", type=float, default=0.025, help="square size in metres (default 0.025)")
    p.add_argument("--distortion", default="radtan5", choices=("none", "radtan5", "rational8"))
    p.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE",
                   help="hold a coefficient fixed, e.g. k3=0 (as CALIB_FIX_K3); repeatable")
    p.add_argument("--solver", default="optimistix.levenberg_marquardt")
    p.add_argument("-o", "--out", default="camfit-calib", help="output folder (default camfit-calib)")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--fast", action="store_true",
                   help="stereo only: one joint fit of everything (camfit.calibrate_stereo_fast, "
                        "cv2.stereoCalibrate's model, radtan5) instead of the per-camera fits, the free and the "
                        "seed-IPD stereo fits; seconds instead of about a minute of compilation")
    p.set_defaults(func=run)


def _parse_fix(items):
    out = {}
    for it in items:
        if "=" not in it:
            raise InputError(f"option `--fix {it}` must be NAME=VALUE, e.g. k3=0.")
        k, v = it.split("=", 1)
        try:
            out[k.strip()] = float(v)
        except ValueError as err:
            raise InputError(f"option `--fix {it}` has a value that is not a number.") from err
    return out


def _corners_from_images(args, board):

    views = {}
    size = None
    for eye, pattern in (("left", args.left), ("right", args.right)):
        if not pattern:
            continue
        paths = find_images(pattern)
        print(f"detecting {board[0]}×{board[1]} corners in {len(paths)} {eye} images …", file=sys.stderr)
        found = detect_corners(paths, board, progress=progress_bar)
        s = found.pop("__image_size__")
        if s is None:
            raise InputError(f"option `--{eye}`: no image could be read.")
        if size is not None and s != size:
            raise InputError(f"option `--{eye}`: images are {s[0]}×{s[1]}, the left ones {size[0]}×{size[1]}.")
        size = s
        views[eye] = {view_key(p): c for p, c in found.items()}
        views.setdefault("paths", {})[eye] = {view_key(p): p for p in found}
    return size, views


def run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)

    fix = _parse_fix(args.fix)
    try:
        cols, rows = (int(v) for v in args.board.lower().split("x"))
    except ValueError as err:
        raise InputError(f"option `--board` must be COLSxROWS such as 9x6, got {args.board!r}.") from err
    paths = {}
    try:
        if args.corners:
            obj, size, views = load_stored_corners(args.corners)
        elif args.left:
            obj = board_object_points(cols, rows, args.square)
            size, views = _corners_from_images(args, (cols, rows))
            paths = views.pop("paths", {})
        else:
            raise InputError("give `--left` (and optionally `--right`) image globs, or `--corners`.")
        if args.fast:
            return _run_fast(args, obj, size, views, fix)
        cal = run_calibration(obj, size, views, distortion=args.distortion, fix=fix, solver=args.solver,
                              progress=lambda m: print(m, file=sys.stderr))
    except ValueError as err:
        raise InputError(str(err)) from err
    os.makedirs(args.out, exist_ok=True)
    main = cal.stereo_free or cal.left
    d = result_to_dict(main)
    d["calibration"] = calibration_section(cal)
    with open(os.path.join(args.out, "RESULT.json"), "w") as fh:
        json.dump(d, fh, indent=1)
    write_calibration_yaml(cal, os.path.join(args.out, "calibration.yml"))
    print(calibration_summary(cal))
    if cal.not_found:
        print(f"board not found in {len(cal.not_found)} images: {', '.join(cal.not_found)}")
    if not args.no_figures:
        for f in calibration_figures(cal, args.out, paths):
            print(f"figure: {f}")
    print(f"wrote {os.path.join(args.out, 'RESULT.json')} and {os.path.join(args.out, 'calibration.yml')}")
    ok = cal.left.converged and (cal.right is None or (cal.right.converged and cal.stereo_free.converged))
    return 0 if ok else 1


def _run_fast(args, obj, size, views, fix) -> int:
    """``--fast``: the joint stereo calibration of ``camfit.calibrate_stereo_fast``."""
    import time

    import jax


    if args.distortion != "radtan5":
        raise InputError("option `--fast` fits OpenCV's 5-coefficient model: use it with --distortion radtan5.")
    bad = [k for k, v in fix.items() if v != 0.0]
    if bad:
        raise InputError(f"option `--fast` holds coefficients at 0 only (the start); got --fix {bad[0]}={fix[bad[0]]}.")
    left = {v: c for v, c in views.get("left", {}).items() if c is not None}
    right = {v: c for v, c in views.get("right", {}).items() if c is not None}
    pairs = sorted(set(left) & set(right))
    if len(pairs) < 3:
        raise InputError(f"option `--fast` needs a stereo pair of views with the board in both images in at least 3 "
                         f"views; found {len(pairs)}.")
    L = np.stack([left[v] for v in pairs]).astype(np.float64)
    R = np.stack([right[v] for v in pairs]).astype(np.float64)
    print(f"fitting the stereo rig jointly on {len(pairs)} paired views (fast path) …", file=sys.stderr)
    t0 = time.perf_counter()
    res = jax.block_until_ready(calibrate_stereo_fast(obj, L, R, size, fix=tuple(fix)))
    t1 = time.perf_counter()
    jax.block_until_ready(calibrate_stereo_fast(obj, L, R, size, fix=tuple(fix)))
    t2 = time.perf_counter()
    os.makedirs(args.out, exist_ok=True)
    out = fast_calibration_dict(res, pairs, size, fix, {"first_call_with_compilation": t1 - t0, "second_call": t2 - t1})
    with open(os.path.join(args.out, "calibration.json"), "w") as fh:
        json.dump(out, fh, indent=1)
    write_fast_yaml(out, os.path.join(args.out, "calibration.yml"))
    for eye in ("left", "right"):
        K, sd = out[eye]["K"], out[eye]["stddev"]
        print(f"{eye}: fx={K[0][0]:.4f}±{sd['fx']:.4f} fy={K[1][1]:.4f}±{sd['fy']:.4f} "
              f"cx={K[0][2]:.4f}±{sd['cx']:.4f} cy={K[1][2]:.4f}±{sd['cy']:.4f} dist={np.round(out[eye]['dist'], 6).tolist()}")
    T = out["stereo"]["T"]
    print(f"stereo: T = {np.round(T, 6).tolist()} ± {np.round(out['stereo']['stddev_T'], 6).tolist()} "
          f"(baseline {out['stereo']['baseline']:.6f} in the board's units), RMS {res.rms:.6f} px, "
          f"{'converged' if res.converged else 'NOT converged'} in {int(res.iterations)} iterations")
    print(f"time: {t1 - t0:.2f} s with compilation, {1000 * (t2 - t1):.1f} ms once compiled")
    if not args.no_figures:
        pv = np.asarray(res.per_view_rms)
        f = per_view_rms_figure(pairs, {"left": pv[:, 0].tolist(), "right": pv[:, 1].tolist()}, float(res.rms),
                                os.path.join(args.out, "per_view_rms.png"), "camfit calibrate --fast: joint stereo fit")
        print(f"figure: {f}")
    print(f"wrote {os.path.join(args.out, 'calibration.json')} and {os.path.join(args.out, 'calibration.yml')}")
    return 0 if bool(res.converged) else 1


