"""Experiment 5 — real data: the stereo calibration of OpenCV's stereo sample (camfit/data/opencv_stereo_9x6) beside OpenCV's.

Two inputs: the stored sub-pixel corners (OpenCV 5.1.0's detector, the folder's
README), and the JPEG images themselves (corners detected here by this
machine's OpenCV). For each, camfit's calibration (`camfit.calib._calibrate`) and
OpenCV's (cv2.calibrateCamera default flags per camera, then
cv2.stereoCalibrate with CALIB_FIX_INTRINSIC), both run here, side by side.
Writes results/exp5_real_data/{results.md, residuals.png, per_view_rms.png, corners_view.png}.

    python experiments/exp5_real_data.py            # both inputs
    python experiments/exp5_real_data.py --quick    # stored corners only
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import header, out_dir, progress, table, write_markdown  # noqa: E402

import camfit  # noqa: E402,F401
from camfit.calib import (board_object_points, calibration_figures, calibration_section,  # noqa: E402
                          detect_corners, load_stored_corners, run_calibration, sample_stereo_9x6)
from camfit.calib._calibrate import view_key  # noqa: E402

DATA = sample_stereo_9x6()


def opencv_calibration(obj, size, views):
    import cv2

    names = sorted(set(views["left"]) & set(views["right"]))
    objp = [obj.astype(np.float32)] * len(names)
    L = [views["left"][v].astype(np.float32).reshape(-1, 1, 2) for v in names]
    R = [views["right"][v].astype(np.float32).reshape(-1, 1, 2) for v in names]
    t = time.perf_counter()
    cl = cv2.calibrateCamera(objp, L, tuple(size), None, None)
    cr = cv2.calibrateCamera(objp, R, tuple(size), None, None)
    st = cv2.stereoCalibrate(objp, L, R, cl[1], cl[2], cr[1], cr[2], tuple(size), flags=cv2.CALIB_FIX_INTRINSIC)
    return dict(left=cl, right=cr, stereo=st, seconds=time.perf_counter() - t)


def compare(label, obj, size, views):
    progress(f"[{label}] camfit calibration …")
    t = time.perf_counter()
    cal = run_calibration(obj, size, views, progress=progress)
    secs = time.perf_counter() - t
    sec = calibration_section(cal)
    cv = opencv_calibration(obj, size, views)
    rows = []
    for eye in ("left", "right"):
        K, dist, rms = np.array(sec[eye]["K"]), np.array(sec[eye]["dist"]), sec[eye]["rms_px"]
        Kc, dc, rc = cv[eye][1], cv[eye][2].ravel()[:5], cv[eye][0]
        for nm, a, b in (("fx", K[0, 0], Kc[0, 0]), ("fy", K[1, 1], Kc[1, 1]), ("cx", K[0, 2], Kc[0, 2]),
                         ("cy", K[1, 2], Kc[1, 2])):
            rows.append(dict(quantity=f"{eye} {nm} [px]", camfit=a, opencv=b, difference=a - b))
        for j, nm in enumerate(("k1", "k2", "p1", "p2", "k3")):
            rows.append(dict(quantity=f"{eye} {nm}", camfit=dist[j], opencv=dc[j], difference=dist[j] - dc[j]))
        rows.append(dict(quantity=f"{eye} RMS [px]", camfit=rms, opencv=rc, difference=rms - rc))
    T, Tc = np.array(sec["stereo"]["free"]["T"]), cv["stereo"][6].ravel()
    for j, c in enumerate("xyz"):
        rows.append(dict(quantity=f"stereo T_{c} [mm]", camfit=T[j] * 1e3, opencv=Tc[j] * 1e3,
                         difference=(T[j] - Tc[j]) * 1e3))
    rows.append(dict(quantity="stereo RMS [px]", camfit=sec["stereo"]["free"]["rms_px"], opencv=cv["stereo"][0],
                     difference=sec["stereo"]["free"]["rms_px"] - cv["stereo"][0]))
    rows.append(dict(quantity="seed IPD model: t [mm]", camfit=sec["stereo"]["seed_ipd"]["ipd_m"] * 1e3,
                     opencv=None, difference=None))
    rows.append(dict(quantity="seed IPD model: RMS [px]", camfit=sec["stereo"]["seed_ipd"]["rms_px"], opencv=None,
                     difference=None))
    note = (f"views used: {len(cal.views)}; board not found in: {', '.join(cal.not_found) or 'none'}. "
            f"camfit took {secs:.1f} s (including JAX compilation); OpenCV {cv['seconds']:.2f} s.")
    return cal, rows, note


def main(argv):
    quick = "--quick" in argv
    d = out_dir("exp5_real_data")
    obj, size, views = load_stored_corners(str(DATA / "corners_9x6_subpix.npz"))
    sections = []
    cal, rows, note = compare("stored corners", obj, size, views)
    fmt = {"camfit": ".6g", "opencv": ".6g", "difference": ".2e"}
    sections.append(("From the stored corners (OpenCV 5.1.0 detector)", table(rows, fmt=fmt) + "\n" + note + "\n"))
    figs = calibration_figures(cal, str(d), {"left": {v: str(DATA / f"left{v}.jpg") for v in cal.views}})
    if not quick:
        progress("detecting corners in the JPEG images …")
        objb = board_object_points(9, 6, 0.025)
        det = {}
        for eye in ("left", "right"):
            found = detect_corners(sorted(DATA.glob(f"{eye}*.jpg")), (9, 6))
            found.pop("__image_size__")
            det[eye] = {view_key(p): c for p, c in found.items()}
        cal2, rows2, note2 = compare("JPEG images", objb, size, det)
        sections.append(("End to end from the JPEG images (corners detected here)",
                         table(rows2, fmt=fmt) + "\n" + note2 + "\n"))
    sections.append(("Figures", "\n".join(f"![{Path(f).stem}]({Path(f).name})" for f in figs) + "\n"))
    write_markdown(d, "Experiment 5 — real data: opencv_stereo_9x6 beside OpenCV", header(__file__, argv), sections)
    progress(f"wrote {d / 'results.md'}")


if __name__ == "__main__":
    main(sys.argv[1:])
