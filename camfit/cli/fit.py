"""``camfit fit PROBLEM.json -o RESULT.json``: fit eye pose, IPD and frustum to observed pixels.

No initial guess is needed. The formats of PROBLEM.json and RESULT.json are in
docs/formats.md.
"""

from __future__ import annotations

import json
import sys
import warnings

import numpy as np

from .. import _json_fields as J
from ..fit import fit, problem_from_dict, result_to_dict
from .main import InputError, output_errors


def register(sub) -> None:
    p = sub.add_parser("fit", help="fit eye pose, IPD and frustum to observed 2D projections",
                       description=__doc__.split("\n\n", 1)[0],
                       epilog="examples:\n  camfit fit problem.json -o result.json\n"
                              "  camfit fit problem.json --solver jaxopt.levenberg_marquardt --json",
                       formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    p.add_argument("problem", help="PROBLEM.json")
    p.add_argument("-o", "--output", help="write RESULT.json here")
    p.add_argument("--solver", default="camfit.levenberg_marquardt",
                   help="camfit.levenberg_marquardt (default: camfit's engine), optimistix.levenberg_marquardt, "
                        "optimistix.gauss_newton, optimistix.dogleg, jaxopt.levenberg_marquardt, jaxopt.gauss_newton")
    p.add_argument("--max-steps", type=int, default=200)
    p.add_argument("--json", action="store_true", help="print RESULT.json to stdout instead of a summary")
    p.add_argument("--lenient", action="store_true",
                   help="ignore unknown PROBLEM.json fields with a warning (default: exit 2 naming the field)")
    p.set_defaults(func=run)


def summary(d: dict) -> str:
    st = d["status"]
    lines = [f"status: {'converged' if st['converged'] else 'NOT converged'} after {st['iterations']} iterations "
             f"({st['reason']}, {st['solver']})",
             f"RMS reprojection error: {d['rms_px']:.6g} px   (rank {d['rank']} of {d['n_free']} free parameters)"]
    if d.get("ipd") is not None:
        sd = d["stddev"].get("ipd") if st["converged"] else None
        lines.append(f"IPD: {d['ipd'] * 1000:.4f} mm" + (f" ± {sd * 1000:.4f} mm" if sd else ""))
    if not st["converged"]:
        lines.append("standard deviations: none (they are not valid for a fit that did not converge)")
    for name, e in d["eyes"].items():
        K = e["opencv"]["K"]
        head = f"{name} eye: fx={K[0][0]:.4f} fy={K[1][1]:.4f} cx={K[0][2]:.4f} cy={K[1][2]:.4f}"
        if "lens" in e["opencv"]:   # a wide lens: its terms, since the tangents' angles are not its field of view
            lens = " ".join(f"{k}={v:.6g}" for k, v in e["opencv"]["lens"].items())
            lines.append(f"{head}  {d['model']['distortion']} lens {lens}")
            continue
        fov = {k: round(float(np.degrees(v)), 4) for k, v in e["fov"].items()}
        lines.append(f"{head}  fov° {fov}")
    for k, p in enumerate(d["rig_poses"]):
        lines.append(f"rig pose {k}: position {np.round(p['position'], 6).tolist()}, "
                     f"q_wxyz {np.round(p['quaternion_wxyz'], 6).tolist()}")
    if d["unidentifiable"]:
        lines.append("not identifiable from these data: " + ", ".join(d["unidentifiable"]))
    for w in st["warnings"]:
        lines.append("warning: " + w)
    if d["outliers"]:
        lines.append(f"outliers: {len(d['outliers'])} observations (indices in RESULT.json)")
    return "\n".join(lines)


def run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    if args.max_steps < 1:
        raise InputError(f"option `--max-steps` must be at least 1, got {args.max_steps}.")
    doc = J.load_json(args.problem, "PROBLEM")
    try:
        with warnings.catch_warnings(record=True) as ignored:
            warnings.simplefilter("always", UserWarning)
            problem, model = problem_from_dict(doc, strict=not args.lenient)
        for w in ignored:
            if issubclass(w.category, UserWarning):
                print(f"warning: {w.message}", file=sys.stderr)
        res = fit(problem, model, solver=args.solver, max_steps=args.max_steps)
    except ValueError as err:
        raise InputError(f"PROBLEM file {args.problem!r}: {err}") from err
    d = result_to_dict(res)
    if args.output:
        with output_errors(args.output), open(args.output, "w") as fh:
            json.dump(d, fh, indent=1)
    if args.json:
        json.dump(d, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(summary(d))
        if args.output:
            print(f"wrote {args.output}")
    return 0 if res.converged else 1
