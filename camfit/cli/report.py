"""``camfit report RESULT.json``: a readable summary of a fit, its errors against a truth, and figures.

Prints the status, the RMS, what the data cannot determine, and every fitted
quantity in working units (IPD and positions in mm, angles in degrees, K in
pixels) with its standard deviation; with ``--truth TRUTH.json`` (as written by
``camfit synth``) also the truth, the error and the error in standard
deviations. Writes REPORT.md and PNG figures (residual vectors over the image
per eye, RMS per image, a histogram of residual lengths) into the output folder.
The figures that place residuals on the image need the PROBLEM.json the fit
read: ``--problem``, or PROBLEM.json beside RESULT.json.

Exit codes: 0 the report was made; 1 the fit had not converged, or an error is
beyond ``--check-z`` standard deviations; 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from pathlib import Path

from ..fit import build_report, markdown_report, problem_from_dict, report_figures, text_report
from .. import _json_fields as J
from ..fit._formats import RESULT_FIELDS, STATUS_FIELDS, check_result_dict, check_truth_dict, read_checked
from .main import InputError, output_errors

EPILOG = """examples:
  camfit report run1/RESULT.json                         # summary + figures beside RESULT.json
  camfit report run1/RESULT.json --truth run1/TRUTH.json -o run1/report
  camfit report run1/RESULT.json --truth run1/TRUTH.json --json > report.json
  camfit report run1/RESULT.json --truth run1/TRUTH.json --check-z 5   # exit 1 if an error > 5 sd
"""

def register(sub) -> None:
    p = sub.add_parser("report", help="summarise a RESULT.json (errors against a TRUTH.json) with figures",
                       description=__doc__.split("\n\n", 1)[1], epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("result", help="RESULT.json written by camfit fit")
    p.add_argument("--truth", help="TRUTH.json written by camfit synth")
    p.add_argument("--problem", help="the PROBLEM.json the fit read (default: PROBLEM.json beside RESULT.json)")
    p.add_argument("-o", "--output", metavar="DIR", help="folder for REPORT.md and figures (default: beside "
                                                        "RESULT.json)")
    p.add_argument("--json", action="store_true", help="print the report as JSON instead of text")
    p.add_argument("--lenient", action="store_true",
                   help="ignore unknown RESULT.json / PROBLEM.json fields with a warning (default: exit 2 naming the "
                        "field)")
    p.add_argument("--no-figures", action="store_true", help="write no PNG figures")
    p.add_argument("--check-z", type=float, metavar="Z",
                   help="exit 1 when some |error| exceeds Z standard deviations (needs --truth)")
    p.set_defaults(func=run)


# ----------------------------------------------------------------------------- command

def _check_problem(doc: dict, strict: bool = True) -> dict:
    with warnings.catch_warnings(record=True) as ignored:
        warnings.simplefilter("always", UserWarning)
        problem_from_dict(doc, strict=strict)          # every field checked as `camfit fit` checks it
    for w in ignored:
        print(f"warning: {w.message}", file=sys.stderr)
    return doc


def _check_result(doc: dict, strict: bool = True) -> dict:
    check_result_dict(doc, strict=strict)
    if not strict:
        unknown = J.check_keys(doc, RESULT_FIELDS, strict=False)
        unknown += J.check_keys(doc["status"], STATUS_FIELDS, "status", strict=False)
        for field in unknown:
            print(f"warning: RESULT field `{field}` is not a known field and is ignored.", file=sys.stderr)
    return doc


def run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)   # as `camfit fit`: the report's rotations in float64, no truncation
    # Everything is read and checked before anything is written (a bad input writes nothing).
    if args.check_z is not None and not (math.isfinite(args.check_z) and args.check_z > 0):
        raise InputError(f"option `--check-z` must be a positive number of standard deviations, got {args.check_z}.")
    strict = not args.lenient
    result = read_checked(args.result, "RESULT", lambda d: _check_result(d, strict))
    truth = read_checked(args.truth, "TRUTH", check_truth_dict) if args.truth else None
    if args.check_z is not None and truth is None:
        raise InputError("option `--check-z` needs `--truth`.")
    prob_path = Path(args.problem) if args.problem else Path(args.result).resolve().parent / "PROBLEM.json"
    problem = None
    if args.problem or prob_path.is_file():
        problem = read_checked(str(prob_path), "PROBLEM", lambda d: _check_problem(d, strict))
    try:
        rep = build_report(result, truth, problem)
    except (KeyError, TypeError, IndexError) as err:
        raise InputError(f"RESULT file {args.result!r} and its TRUTH/PROBLEM files do not fit together "
                         f"(field {err}).") from None
    out = Path(args.output) if args.output else Path(args.result).resolve().parent
    with output_errors(out):
        out.mkdir(parents=True, exist_ok=True)
        rep["figures"] = [] if args.no_figures else report_figures(result, problem, rep, out)
        (out / "REPORT.md").write_text(markdown_report(rep, args.result))
    rep["files"] = [str(out / "REPORT.md")] + rep["figures"]
    bad_z = []
    if args.check_z is not None:
        bad_z = [r["quantity"] for r in rep["quantities"] if r["z"] is not None and abs(r["z"]) > args.check_z]
        bad_z += [p["name"] for p in rep.get("parameters", []) if p["z"] is not None and abs(p["z"]) > args.check_z]
        rep["check_z"] = {"z": args.check_z, "failed": bad_z}
    if args.json:
        json.dump(rep, sys.stdout, default=float)
        sys.stdout.write("\n")
    else:
        print(text_report(rep, args.result))
        if problem is None:
            print("(no PROBLEM.json found beside RESULT.json: pass --problem for residuals on the image and per image)")
        print("wrote " + ", ".join(rep["files"]))
        if bad_z:
            print(f"check failed: |error| > {args.check_z:g} sd for " + ", ".join(bad_z))
    converged = bool(result["status"].get("converged"))
    return 0 if (converged and not bad_z) else 1
