"""``camfit bench pose|project|stereo|fit|scaling|calibrate|compile``: parses, calls ``camfit.bench`` and prints.

What each kind measures, and how it is timed, is in ``camfit/bench/_bench.py``,
``camfit/bench/_bench_fit.py``, ``camfit/bench/_bench_rig.py`` and ``camfit/bench/_bench_wide.py`` (the library
these commands call).
"""

from __future__ import annotations

import json
import os
import sys

from ..bench import (bench_calibrate, bench_compile, bench_fit, bench_pose, bench_project, bench_scaling,
                     bench_stereo, calibrate_summary_lines, compile_summary_lines, fit_summary_lines, summary_lines)
from .main import InputError


def register(sub) -> None:
    import argparse

    p = sub.add_parser("bench", help="benchmarks against OpenCV, measured in one run (prints JSON)",
                       description=__doc__.split("\n\n", 1)[0],
                       epilog="examples:\n  camfit bench pose --batch 1000 --points 50 --json\n"
                              "  camfit bench project --points 1000000 --json\n"
                              "  camfit bench stereo --json\n"
                              "  camfit bench fit --json\n"
                              "  camfit bench pose --batch 10000 --devices 2 --json\n"
                              "  camfit bench scaling --out-dir benchmarks/results\n"
                              "  camfit bench calibrate --views 50,200,1000 --json\n"
                              "  camfit bench compile --json",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    kinds = p.add_subparsers(dest="bench_kind", metavar="KIND")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--repeats", type=int, default=5,
                        help="timed runs per method; the best is kept (5; fit: 30 rounds of 3 calls each, camfit and "
                             "OpenCV in turn)")
    common.add_argument("--seed", type=int, default=0)
    common.add_argument("--json", action="store_true", help="print the JSON record (default: a summary)")
    common.add_argument("--cache-dir", default=None,
                        help="opt-in: JAX's persistent compilation cache in this folder (later runs skip compiling)")
    pose = kinds.add_parser("pose", parents=[common], help="batched eye-pose fits against cv2.solvePnP")
    pose.add_argument("--batch", type=int, default=1000)
    pose.add_argument("--points", type=int, default=50)
    pose.add_argument("--noise", type=float, default=0.5, help="pixel noise sigma (0.5)")
    pose.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    pose.add_argument("--devices", type=int, default=None, metavar="N",
                      help="also the batch split over N devices (on a CPU: N forced host devices), with the "
                           "speed-up over one device (docs/scaling.md)")
    proj = kinds.add_parser("project", parents=[common], help="projection throughput against cv2.projectPoints")
    proj.add_argument("--points", type=int, default=1_000_000)
    proj.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    st = kinds.add_parser("stereo", parents=[common], help="whole stereo calibration against cv2.stereoCalibrate")
    st.add_argument("--corners", default=None,
                    help="stored corners (.npz/.json as `camfit calibrate --corners`); default: OpenCV's 9x6 "
                         "stereo sample shipped with camfit")
    st.add_argument("--batch", type=int, default=0,
                    help="also B noisy copies of the rig in one camfit call against a loop of cv2.stereoCalibrate")
    st.add_argument("--noise", type=float, default=0.2, help="pixel noise sigma added for --batch (0.2)")
    st.add_argument("--devices", type=int, default=None, metavar="N",
                    help="with --batch: the rigs also split over N devices, with the speed-up over one device")
    ft = kinds.add_parser("fit", parents=[common],
                          help="camfit's general fitter (seed stereo rig, mono board) against stereoCalibrate and "
                               "calibrateCamera")
    ft.add_argument("--noise", type=float, default=0.3, help="pixel noise sigma (0.3)")
    ft.set_defaults(repeats=30)   # a fit takes milliseconds: 5 runs leave the best to the machine's noise
    sc = kinds.add_parser("scaling", parents=[common], help="time against batch size and points (PNG plots)")
    sc.add_argument("--batches", default="1,10,100,1000,10000", help="batch sizes at --scaling-points points")
    sc.add_argument("--points-list", default="10,100,1000,10000", help="points per problem at --scaling-batch")
    sc.add_argument("--scaling-points", type=int, default=50)
    sc.add_argument("--scaling-batch", type=int, default=100)
    sc.add_argument("--out-dir", default=None, help="write scaling.png (and scaling.json) here")
    ca = kinds.add_parser("calibrate", parents=[common],
                          help="N-camera rig calibration against cv2.calibrateMultiview by number of views, and a "
                               "fisheye camera against cv2.fisheye.calibrate")
    ca.add_argument("--cameras", type=int, default=4, help="cameras of the rig (4)")
    ca.add_argument("--views", default="50,200,1000", help="numbers of views of the rig (50,200,1000)")
    ca.add_argument("--opencv-max-views", type=int, default=200, metavar="N",
                    help="run cv2.calibrateMultiview up to N views only (200): its time grows faster than linearly")
    ca.add_argument("--fisheye-views", type=int, default=20, metavar="V",
                    help="views of the 150° fisheye camera (20; 0: no fisheye row)")
    ca.set_defaults(repeats=3)   # OpenCV's rig takes seconds a call at 200 views
    cp = kinds.add_parser("compile", help="the first answer: the README's tour and two commands in fresh processes, "
                                          "empty cache then warm (per program: trace, lower, compile, HLO size)")
    cp.add_argument("--json", action="store_true", help="print the JSON record (default: a summary)")
    cp.add_argument("--no-cli", action="store_true", help="the Python tour only (not `camfit fit`/`calibrate`)")
    p.set_defaults(func=run, bench_parser=p)


# ---------------------------------------------------------------------------------------------
# Machine and timing


def _ints(text: str, field: str) -> tuple[int, ...]:
    try:
        vals = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError as err:
        raise InputError(f"argument `{field}` must be comma-separated integers, got {text!r}.") from err
    if not vals or min(vals) < 1:
        raise InputError(f"argument `{field}` must list positive integers, got {text!r}.")
    return vals


def run(args) -> int:
    kind = getattr(args, "bench_kind", None)
    if kind is None:
        args.bench_parser.print_help()
        return 2
    if kind == "compile":
        rec = bench_compile(cli=not args.no_cli, progress=lambda msg: print(f"camfit bench compile: {msg}",
                                                                            file=sys.stderr, flush=True))
        _print(rec, args.json, compile_summary_lines)
        return 0
    if getattr(args, "repeats", 1) < 1:
        raise InputError("argument `--repeats` must be at least 1.")
    try:
        rec = RUNS[kind](args)
    except ValueError as err:   # InputError is not a ValueError: it passes as it is
        if kind not in ("pose", "stereo"):
            raise
        raise InputError(str(err)) from err
    _print(rec, args.json, {"fit": fit_summary_lines, "calibrate": calibrate_summary_lines}.get(kind, summary_lines))
    return 0


def _print(rec: dict, as_json: bool, summary) -> None:
    if as_json:
        json.dump(rec, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        print("\n".join(summary(rec)))


def _pose(args) -> dict:
    if args.batch < 1:
        raise InputError("argument `--batch` must be at least 1.")
    if args.points < 6:
        raise InputError("argument `--points` must be at least 6 (non-planar targets).")
    if not args.noise >= 0:
        raise InputError("argument `--noise` must be non-negative.")
    if args.devices is not None and args.devices < 1:
        raise InputError("argument `--devices` must be at least 1.")
    return bench_pose(args.batch, args.points, args.noise, args.repeats, args.seed, args.dtype, args.cache_dir,
                      devices=args.devices)


def _stereo(args) -> dict:
    if args.batch < 0 or not args.noise >= 0:
        raise InputError("arguments `--batch` and `--noise` must be non-negative.")
    if args.devices is not None and (args.devices < 1 or args.batch < 1):
        raise InputError("argument `--devices` must be at least 1 and needs `--batch`.")
    return bench_stereo(args.corners, max(args.repeats, 1), args.cache_dir, args.batch, args.noise, args.seed,
                        devices=args.devices)


def _fit(args) -> dict:
    if not args.noise > 0:
        raise InputError("argument `--noise` must be positive.")
    return bench_fit(args.repeats, args.seed, args.noise, args.cache_dir)


def _project(args) -> dict:
    if args.points < 1:
        raise InputError("argument `--points` must be at least 1.")
    return bench_project(args.points, args.repeats, args.seed, args.dtype, args.cache_dir)


def _scaling(args) -> dict:
    batches = _ints(args.batches, "--batches")
    pts = _ints(args.points_list, "--points-list")
    if min(pts) < 6 or args.scaling_points < 6:
        raise InputError("argument `--points-list` must hold at least 6 points per problem.")
    rec = bench_scaling(batches, pts, args.scaling_points, args.scaling_batch, args.repeats, args.seed,
                        args.out_dir, args.cache_dir)
    if args.out_dir:
        with open(os.path.join(args.out_dir, "scaling.json"), "w") as f:
            json.dump(rec, f, indent=1)
    return rec


FISHEYE_RIG = dict(fov_deg=150.0, board=(5, 7), min_visible=1.0, pixel_sigma=0.3)
"""The fisheye row's rig (``data_synth.wide.wide_rig("fisheye", seed, n_views=…, **FISHEYE_RIG)``): a 150° lens, a
5 × 7 board seen whole in every view, 0.3 px of noise."""


def _calibrate(args) -> dict:
    views = _ints(args.views, "--views")
    if args.cameras < 2:
        raise InputError("argument `--cameras` must be at least 2 (a rig).")
    if args.opencv_max_views < 0:
        raise InputError("argument `--opencv-max-views` must be non-negative.")
    if args.fisheye_views != 0 and args.fisheye_views < 4:
        raise InputError("argument `--fisheye-views` must be 0 (no fisheye row) or at least 4.")
    rig, source = None, ""
    if args.fisheye_views:
        # Three times the views asked for: bench_fisheye keeps those whose corners lie near enough the axis.
        import data_synth.wide

        n = 3 * args.fisheye_views + 10
        rig = data_synth.wide.wide_rig("fisheye", args.seed, n_views=n, **FISHEYE_RIG)
        source = (f"data_synth.wide.wide_rig('fisheye', {args.seed}, n_views={n}, "
                  + ", ".join(f"{k}={v!r}" for k, v in FISHEYE_RIG.items()) + ")")
    return bench_calibrate(args.cameras, views, args.opencv_max_views, args.repeats, rig, args.fisheye_views, source,
                           args.seed, args.cache_dir,
                           progress=lambda msg: print(f"camfit bench calibrate: {msg}", file=sys.stderr, flush=True))


RUNS = {"pose": _pose, "stereo": _stereo, "fit": _fit, "project": _project, "scaling": _scaling,
        "calibrate": _calibrate}
