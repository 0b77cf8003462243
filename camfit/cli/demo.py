"""``camfit demo``: the main job.

Builds a stereo pair of eyes with look-at, projects a model through the whole
chain (3.51) and checks every pixel against ``cv2.projectPoints``; then fits
the rig (eye pose, IPD, frustum) back from those projections with no initial
guess and checks the fit against OpenCV. Prints a short report; exit code 1 if
a check fails.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from ..camera import eye_to_opencv, look_at, project
from ._demo_fit import fit_report

PARITY_TOL_PX = 1e-9


def register(sub) -> None:
    p = sub.add_parser("demo", help="project a model through a stereo rig, check against OpenCV, fit it back",
                       description=__doc__.split("\n\n", 1)[0],
                       epilog="example: camfit demo --out camfit-out")
    p.add_argument("--out", default="camfit-out", help="folder for the figure (default: camfit-out)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the scene (default 0)")
    p.add_argument("--no-fit", action="store_true", help="only the projection parity part")
    p.set_defaults(func=run)


def demo_model() -> np.ndarray:
    """A model to look at: the vertices of a unit cube's surface grid and an inner ring (metres)."""
    g = np.linspace(-0.5, 0.5, 5)
    pts = []
    for a in g:
        for b in g:
            for c in (-0.5, 0.5):
                pts += [(a, b, c), (a, c, b), (c, a, b)]
    pts = np.unique(np.round(np.array(pts), 12), axis=0)
    return pts * 0.6 + np.array([0.0, 1.2, -1.0])


def parity_report(out=sys.stdout):
    import cv2
    import jax

    jax.config.update("jax_enable_x64", True)
    W, H = 1280, 1024
    ipd = 0.064
    frustum = np.array([-0.11, 0.09, -0.095, 0.085, -0.1, -50.0])  # asymmetric, like a headset eye
    e = np.array([0.25, 1.65, 0.9])
    T = look_at(e, np.array([0.0, 1.2, -1.0]), np.array([0.0, 1.0, 0.0]))
    pts = demo_model()
    worst = 0.0
    lines = []
    cams = {}
    for which in ("left", "right"):
        pr = project(pts, T, frustum, (W, H), ipd=ipd, which=which)
        cam = eye_to_opencv(T, frustum, (W, H), ipd=ipd, which=which)
        uv, _ = cv2.projectPoints(pts, np.asarray(cam.rvec), np.asarray(cam.tvec), np.asarray(cam.K), None)
        diff = float(np.max(np.abs(uv[:, 0, :] - np.asarray(pr.pixels))))
        worst = max(worst, diff)
        cams[which] = cam
        lines.append(f"  {which:5s} eye: {int(np.sum(pr.in_frustum))}/{len(pts)} points in the frustum, "
                     f"max |camfit − cv2.projectPoints| = {diff:.2e} px")
    print(f"camfit demo — stereo rig at e = {e.tolist()} looking at the model, IPD {ipd * 1000:.1f} mm, "
          f"{W}×{H} px", file=out)
    print("Projection through T_vp·T_can·T_left|right·T_eye (3.51) vs OpenCV:", file=out)
    for ln in lines:
        print(ln, file=out)
    np.set_printoptions(precision=6, suppress=True)
    for which, cam in cams.items():
        print(f"  OpenCV {which}: K = {np.asarray(cam.K).round(4).tolist()}", file=out)
        print(f"               rvec = {np.asarray(cam.rvec).round(6).tolist()}, "
              f"tvec = {np.asarray(cam.tvec).round(6).tolist()}", file=out)
    ok = worst <= PARITY_TOL_PX
    print(f"  parity {'PASS' if ok else 'FAIL'} (tolerance {PARITY_TOL_PX:g} px)", file=out)
    return ok, dict(T=T, frustum=frustum, ipd=ipd, image_size=(W, H), points=pts)


def run(args) -> int:
    t0 = time.perf_counter()
    ok, scene = parity_report()
    if not args.no_fit:
        ok = fit_report(scene, args) and ok
    print(f"done in {time.perf_counter() - t0:.1f} s", file=sys.stdout)
    return 0 if ok else 1
