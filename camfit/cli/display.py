"""``camfit display ALIGNMENTS.json -o RESULT.json``: calibrate a head-mounted display from alignments.

Each alignment is a tracked 3D point (head frame, metres) and the display pixel
the wearer saw it under; the sessions (wearings) and their eyes are in
ALIGNMENTS.json (docs/formats.md). Models: "screen" (default: one screen per
eye shared by all sessions, an eye centre per session), "frustum" (the
chapter's eye per session) and "dlt" (SPAAM's 3×4 per session). With
``--screen PREVIOUS_RESULT.json`` the screens of a previous "screen" result are
held and only the eye centres are fitted (re-calibration from 2–4 alignments).
RESULT.json holds per eye the 3×4 matrix P, OpenCV's K, R, t, the OpenXR fov
and pose, and the IPD per session.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings

import numpy as np

from .. import _json_fields as J
from ..camera._pixels import check_pixel_convention
from ..display import calibrate_display, screens_from_dict
from .main import InputError, output_errors

EXAMPLES = """examples:
  camfit display alignments.json -o display.json                       (screens + eyes from all sessions)
  camfit display rewear.json --screen display.json -o rewear_result.json (eyes only, screens held)
  camfit display alignments.json --model dlt -o spaam.json              (SPAAM's 3×4 per session)
"""


def register(sub) -> None:
    p = sub.add_parser("display", help="calibrate a head-mounted display's eyes from alignments (SPAAM, screen)",
                       description=__doc__.split("\n\n", 1)[0], epilog=EXAMPLES,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("alignments", help="ALIGNMENTS.json")
    p.add_argument("-o", "--output", help="write the display RESULT.json here")
    p.add_argument("--model", choices=("screen", "frustum", "dlt"), default=None,
                   help="default: the file's `model`, else 'screen'")
    p.add_argument("--screen", metavar="PREVIOUS_RESULT.json",
                   help="hold the screens of a previous 'screen' result (re-calibration)")
    p.add_argument("--no-eye-prior", action="store_true",
                   help="with --screen: fit the alignments alone, without the prior on the eye centre from the "
                        "wearings the screen was fitted on")
    p.add_argument("--loss", choices=("linear", "huber", "cauchy"), default=None,
                   help="default: the file's `loss`, else 'linear'")
    p.add_argument("--loss-scale", type=float, default=None, help="robust loss scale in px (default 5)")
    p.add_argument("--json", action="store_true", help="print RESULT.json to stdout instead of a summary")
    p.add_argument("--lenient", action="store_true",
                   help="ignore unknown ALIGNMENTS.json / screen fields with a warning (default: exit 2 naming the "
                        "field)")
    p.set_defaults(func=run)


ALIGNMENTS_FIELDS = ("image_size", "pixel_convention", "sessions", "model", "loss", "loss_scale")


def read_alignments(doc: dict, strict: bool = True) -> tuple[list, tuple, str]:
    """(sessions, image_size, pixel_convention) of an ALIGNMENTS.json document; ``strict``: an unknown field is
    an error naming it and the nearest known one, else a ``UserWarning``."""
    unknown = J.check_keys(doc, ALIGNMENTS_FIELDS, strict=strict)
    size = J.image_size(J.require(doc, "image_size", "image_size"))
    conv = check_pixel_convention(J.choice(doc.get("pixel_convention", "opencv"), ("opencv", "lavalle", "seed"),
                                           "pixel_convention"))
    raw = J.require(doc, "sessions", "sessions")
    if not isinstance(raw, list) or not raw:
        raise InputError("field `sessions` must be a non-empty list of sessions.")
    sessions = []
    for i, s in enumerate(raw):
        if not isinstance(s, dict) or not s:
            raise InputError(f"field `sessions[{i}]` must be an object from eye name to alignments.")
        out = {}
        for eye, a in s.items():
            f = f"sessions[{i}].{eye}"
            if eye not in ("left", "right", "mono"):
                raise InputError(f"field `sessions[{i}]` names an unknown eye {eye!r} (use left, right or mono).")
            unknown += J.check_keys(a, ("points", "pixels"), f, strict=strict)
            pts = J.vectors(J.require(a, "points", f"{f}.points"), 3, f"{f}.points")
            pix = J.vectors(J.require(a, "pixels", f"{f}.pixels"), 2, f"{f}.pixels")
            if len(pts) != len(pix):
                raise InputError(f"field `{f}` has {len(pts)} points but {len(pix)} pixels.")
            out[eye] = {"points": np.array(pts), "pixels": np.array(pix)}
        sessions.append(out)
    for field in unknown:
        warnings.warn(f"ALIGNMENTS field `{field}` is not a known field and is ignored.", UserWarning, stacklevel=2)
    return sessions, size, conv


def summary(d: dict) -> str:
    st = d["status"]
    lines = [f"model {d['model']!r}: {'converged' if st['converged'] else 'NOT converged'} "
             f"(rank {d['rank']} of {d['n_free']} free parameters)"]
    for i, s in enumerate(d["sessions"]):
        for eye in ("left", "right", "mono"):
            if eye in s:
                e = s[eye]
                fov = [round(float(np.degrees(v)), 2) for v in e["fov"].values()]
                lines.append(f"session {i} {eye}: RMS {e['rms_px']:.3f} px over {e['n_alignments']} alignments, "
                             f"eye at {np.round(np.array(e['eye_position']) * 1000, 2).tolist()} mm, "
                             f"fov° (l, r, u, d) {fov}")
        if s.get("ipd") is not None:
            sd = s.get("ipd_stddev")
            lines.append(f"session {i} IPD: {s['ipd'] * 1000:.2f} mm" + (f" ± {sd * 1000:.2f} mm" if sd else ""))
    for eye, sc in (d.get("screens") or {}).items():
        dd = sc["derived"]
        dist = "unknown" if dd["distance_m"] is None else f"{dd['distance_m']:.3f} m"
        sd = sc["stddev"].get("distance")
        lines.append(f"screen {eye}: {dist}" + (f" ± {sd:.3f} m" if sd else "") + " from the reference eye"
                     + ("" if dd["pixel_pitch_m"] is None else
                        f", pixel pitch {dd['pixel_pitch_m'][0] * 1000:.4f} × {dd['pixel_pitch_m'][1] * 1000:.4f} mm"))
    if d["unidentifiable"]:
        lines.append("not identifiable from these data: " + ", ".join(d["unidentifiable"]))
    for w in st["warnings"]:
        lines.append("warning: " + w)
    return "\n".join(lines)


def run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    doc = J.load_json(args.alignments, "ALIGNMENTS.json")
    strict = not args.lenient
    with warnings.catch_warnings(record=True) as ignored:
        warnings.simplefilter("always", UserWarning)
        sessions, size, conv = read_alignments(doc, strict)
        if args.screen:
            screens_doc = J.load_json(args.screen, "previous RESULT.json")
            screens = screens_from_dict(screens_doc, "screens", strict=strict)
    for w in ignored:
        print(f"warning: {w.message}", file=sys.stderr)
    model = args.model or J.choice(doc.get("model", "screen"), ("screen", "frustum", "dlt"), "model")
    loss = args.loss or J.choice(doc.get("loss", "linear"), ("linear", "huber", "cauchy"), "loss")
    scale = args.loss_scale if args.loss_scale is not None else J.number(doc.get("loss_scale", 5.0), "loss_scale")
    if not args.screen:
        screens = None
    elif model != "screen":
        raise InputError(f"option `--screen` needs model 'screen', got {model!r}.")
    res = calibrate_display(sessions, size, model=model, pixel_convention=conv, screen=screens, loss=loss,
                            loss_scale=scale, eye_prior=not args.no_eye_prior)
    d = res.to_dict()
    text = json.dumps(d, indent=1)
    if args.output:
        with output_errors(args.output), open(args.output, "w") as f:
            f.write(text + "\n")
    if args.json:
        print(text)
    else:
        print(summary(d))
        if args.output:
            print(f"wrote {args.output}", file=sys.stderr)
    return 0
