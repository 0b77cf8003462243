"""``camfit synth KIND --seed N -o DIR``: write a seeded synthetic PROBLEM.json and its TRUTH.json.

KIND is one of stereo-rig, mono, calibration-board, mesh. The same seed and
options always give the same files. PROBLEM.json is the input of ``camfit
fit``; TRUTH.json holds the ground truth in RESULT.json's terms (for ``camfit
report --truth``). The generator is the ``data_synth`` package.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from ..camera._pixels import check_pixel_convention
from .main import InputError, output_errors

EPILOG = """examples:
  camfit synth stereo-rig --seed 1 -o run1            # a headset and 60 points
  camfit fit run1/PROBLEM.json -o run1/RESULT.json
  camfit report run1/RESULT.json --truth run1/TRUTH.json
  camfit synth stereo-rig --seed 2 --pitch 90 --noise 1 --outliers 0.05 -o up   # looking straight up
  camfit synth mono --points 30 --depth -o mono          # also observe NDC depth
  camfit synth calibration-board --poses 12 --board 10x7 --square 0.03 -o board
  camfit synth mesh --mesh torus --poses 3 --stereo free -o torus
"""


FLAGS = {"n_points": "--points", "n_poses": "--poses", "image_size": "--image", "pixel_sigma": "--noise",
         "outlier_fraction": "--outliers", "outside_fraction": "--outside", "behind_fraction": "--behind",
         "depth_sigma": "--depth-noise", "pitch_deg": "--pitch", "ipd": "--ipd", "eyes": "--eyes",
         "near": "--near", "far": "--far", "square": "--square", "kind": "KIND", "seed": "--seed"}


def _pixel_convention(text: str) -> str:
    """``--pixel-convention``: opencv or lavalle (seed, its old name, still accepted with a warning)."""
    try:
        return check_pixel_convention(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError("must be opencv or lavalle") from err


def _board(text: str):
    """``--board COLSxROWS`` (as ``camfit calibrate --board`` and OpenCV's pattern size) as data_synth's
    (rows, cols)."""
    try:
        c, r = (int(v) for v in text.lower().split("x"))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"must be COLSxROWS like 9x6, got {text!r}") from err
    if r < 2 or c < 2:
        raise argparse.ArgumentTypeError(f"needs at least 2x2 corners, got {text!r}")
    return r, c


def register(sub) -> None:
    p = sub.add_parser("synth", help="write a seeded synthetic PROBLEM.json and TRUTH.json",
                       description="Write a seeded synthetic PROBLEM.json and its TRUTH.json.\n\n"
                                   + __doc__.split("\n\n", 1)[1],
                       epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("kind", choices=("stereo-rig", "mono", "calibration-board", "mesh"), help="what to generate")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for PROBLEM.json and TRUTH.json")
    p.add_argument("--points", type=int, help="number of scene points (default 60; not for board/mesh)")
    p.add_argument("--poses", type=int, help="rig poses (default 1; calibration-board 8)")
    p.add_argument("--noise", type=float, default=0.5, metavar="PX", help="pixel noise σ in px (default 0.5)")
    p.add_argument("--outliers", type=float, default=0.0, metavar="FRAC",
                   help="fraction of observations replaced by random pixels (default 0)")
    p.add_argument("--outside", type=float, default=0.0, metavar="FRAC",
                   help="extra points outside the view, as a fraction of the scene (flagged; dropped unless "
                        "--keep-outside)")
    p.add_argument("--behind", type=float, default=0.0, metavar="FRAC",
                   help="extra points behind the eye (flagged and always dropped)")
    p.add_argument("--keep-outside", action="store_true", help="keep observations outside the view (flagged)")
    p.add_argument("--depth", action="store_true", help="also observe NDC depth (ndc_z), making n and f fittable")
    p.add_argument("--depth-noise", type=float, default=1e-4, metavar="SIGMA", help="σ of ndc_z (default 1e-4)")
    p.add_argument("--ipd", type=float, metavar="METRES", help="IPD (default: drawn from the adult 54–74 mm)")
    p.add_argument("--pitch", type=float, metavar="DEG", help="pitch of the first rig pose, −90…90 (default: drawn)")
    p.add_argument("--eyes", choices=("stereo", "mono"), help="a headset or one camera (board and mesh kinds)")
    p.add_argument("--frustum", choices=("per_eye", "shared"), default="per_eye",
                   help="mirrored per-eye frusta like a headset (default) or one shared frustum")
    p.add_argument("--stereo", choices=("ipd", "free"), default="ipd",
                   help="the model written to PROBLEM.json (default ipd)")
    p.add_argument("--image", type=int, nargs=2, metavar=("W", "H"), help="image size (default 1440 1600; mono "
                                                                        "1280 960)")
    p.add_argument("--board", type=_board, default=(6, 9), metavar="COLSxROWS",
                   help="inner corners, columns first as `camfit calibrate --board` (default 9x6)")
    p.add_argument("--square", type=float, default=0.05, metavar="METRES", help="board square (default 0.05)")
    p.add_argument("--mesh", choices=("icosphere", "torus", "cube"), default="icosphere", help="mesh shape")
    p.add_argument("--near", type=float, default=-0.1, help="true near plane n < 0 (default −0.1)")
    p.add_argument("--far", type=float, default=-100.0, help="true far plane f < n (default −100)")
    p.add_argument("--pixel-convention", type=_pixel_convention, default="opencv", metavar="{opencv,lavalle}",
                   help="pixels of PROBLEM.json: OpenCV's (default) or the book's (3.49), origin bottom-left "
                        "(seed: the deprecated name of lavalle)")
    p.add_argument("--json", action="store_true", help="print a JSON summary instead of text")
    p.set_defaults(func=run)


def options_from_args(args) -> dict:
    return dict(n_points=args.points, n_poses=args.poses, image_size=tuple(args.image) if args.image else None,
                pixel_sigma=args.noise, outlier_fraction=args.outliers, outside_fraction=args.outside,
                behind_fraction=args.behind, keep_outside=args.keep_outside, depth=args.depth,
                depth_sigma=args.depth_noise, ipd=args.ipd, pitch_deg=args.pitch, eyes=args.eyes,
                frustum=args.frustum, stereo=args.stereo, board=args.board, square=args.square, mesh=args.mesh,
                near=args.near, far=args.far, pixel_convention=args.pixel_convention)


def run(args) -> int:
    import data_synth

    if args.seed < 0:
        raise InputError(f"option `--seed` must be a non-negative integer, got {args.seed}.")
    for flag in ("--noise", "--depth-noise", "--outliers", "--outside", "--behind", "--ipd", "--pitch", "--square",
                 "--near", "--far"):
        v = getattr(args, flag[2:].replace("-", "_"))
        if v is not None and not math.isfinite(v):   # named here: the generator's own names are not the options
            raise InputError(f"option `{flag}` must be a finite number, got {v}.")
    if args.noise < 0:
        raise InputError(f"option `--noise` must be a non-negative number of pixels, got {args.noise}.")
    if args.kind in ("calibration-board", "mesh") and args.points is not None:
        raise InputError(f"option `--points` does not apply to kind {args.kind} (its points are the "
                         f"{'board corners' if args.kind == 'calibration-board' else 'mesh vertices'}).")
    try:
        ds = data_synth.generate(args.kind, args.seed, **options_from_args(args))
    except ValueError as err:
        msg = str(err)
        for name, flag in FLAGS.items():
            msg = msg.replace(f"argument `{name}`", f"option `{flag}`").replace(f"`{name}`", f"`{flag}`")
        raise InputError(msg.replace("argument `", "option `").replace("arguments `", "options `")) from err
    with output_errors(args.output):
        prob_path, truth_path = ds.write(args.output)
    t = ds.truth
    n_drop = {}
    for d in t["dropped"]:
        n_drop[d["reason"]] = n_drop.get(d["reason"], 0) + len(d["point_index"])
    summary = {"problem": str(prob_path), "truth": str(truth_path), "kind": args.kind, "seed": args.seed,
               "points": int(len(ds.points)), "images": len(ds.problem["observations"]),
               "rig_poses": ds.n_poses, "observations": int(len(ds.pixels)),
               "outliers": int(ds.outlier.sum()), "outside_kept": int(ds.outside.sum()), "dropped": n_drop,
               "ipd": t["ipd"], "pitch_deg": t["rig_poses"][0]["ypr_deg"][1]}
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
        return 0
    ipd = f", IPD {t['ipd'] * 1000:.2f} mm" if t["ipd"] is not None else ""
    print(f"{args.kind} (seed {args.seed}): {summary['points']} points, {summary['rig_poses']} rig pose(s), "
          f"{summary['images']} images, {summary['observations']} observations{ipd}")
    ypr = t["rig_poses"][0]["ypr_deg"]
    print(f"first rig pose: position {[round(v, 4) for v in t['rig_poses'][0]['position']]} m, "
          f"yaw/pitch/roll {[round(v, 2) for v in ypr]}°")
    for eye, e in t["eyes"].items():
        fov = {k.replace("angle_", ""): round(float(v) * 180 / 3.141592653589793, 2) for k, v in e["fov"].items()}
        print(f"{eye} eye fov°: {fov}")
    extras = [f"{summary['outliers']} outliers"] if summary["outliers"] else []
    extras += [f"{v} {k} dropped" for k, v in n_drop.items()]
    if summary["outside_kept"]:
        extras.append(f"{summary['outside_kept']} outside the view kept (flagged)")
    if extras:
        print("flags: " + ", ".join(extras) + " (details in TRUTH.json)")
    print(f"wrote {prob_path} and {truth_path}")
    print(f"next: camfit fit {prob_path} -o {prob_path.parent / 'RESULT.json'}")
    return 0
