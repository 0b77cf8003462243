"""Experiment 13 — real multi-camera sessions: does calibrate_rig calibrate OpenCV's own real 3-camera data to
OpenCV's ground truth, and does a real fisheye camera keep every view?

The data: two real 3-camera sessions of OpenCV's test data (``camfit/data/opencv_multiview/``, opencv_extra's
``multiview``): ``3cams-one-line`` (three 1920 × 1080 pinhole cameras in a line, 0.5 m apart) and
``3cams-hetero`` (cam_4 a 2048 × 2048 fisheye on the floor, cam_7 and cam_8 1920 × 1080 pinhole on tripods),
the points of an 8 × 11 asymmetric circle grid (0.04 m) OpenCV's detector found per camera and frame (frames
0–95 and 0–126, as OpenCV's test reads them). Each camera's pose is compared with the pose OpenCV's test
(modules/calib/test/test_multiview_calib.cpp) checks, by its own validateCameraPose: the angle of R_gtᵀR and
|R_gtᵀT_gt − RᵀT|, to pass within 1° and 1 cm (and its RMS bound: 0.3 px for one-line, 1 px for hetero).
3cams-hetero's poses are pairwise (OpenCV's registerCameras): cam_4 relative to cam_7 and cam_8 relative to cam_4.

Methods: camfit's ``calibrate_rig`` (every intrinsic free with the poses; rational8 for a pinhole camera, as
OpenCV's CALIB_RATIONAL_MODEL, fisheye for cam_4), camfit's ``calibrate_rig`` with each camera's intrinsics
held at its own one-camera fit (OpenCV's protocol in its hetero tests), cv2.calibrateMultiview (OpenCV 5.1:
each camera's intrinsics from its own cv2.calibrateCamera, then the poses), and for 3cams-hetero OpenCV's test's
own procedure (cv2.calibrateCamera / cv2.fisheye.calibrate per camera, cv2.registerCameras per pair). 3cams-
one-line's board was held still over several frames (about a third of each camera's frames repeat an earlier
one within 1 px): camfit refuses repeats, so its fits get ``multiview_session(..., drop_repeats=True)``;
OpenCV's get every frame (as its test) and, as a second row, the same views as camfit's. Then the fisheye
camera cam_4 alone: camfit's ``calibrate_camera(distortion="fisheye")`` and cv2.fisheye.calibrate
(CALIB_RECOMPUTE_EXTRINSIC | CALIB_FIX_SKEW as OpenCV's test, and with CALIB_CHECK_COND, dropping the view it
names until it runs), and the pinhole cameras alone (camfit's ``calibrate_camera`` and one-camera
``calibrate_rig``, cv2.calibrateCamera).

    python experiments/exp13_real_multiview.py            # both sessions, each camfit fit timed warm
    python experiments/exp13_real_multiview.py --quick    # 3cams-one-line only
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import header, out_dir, table  # noqa: E402

import cv2  # noqa: E402

from camfit.calib import calibrate_camera, calibrate_rig, multiview_session, sample_multiview  # noqa: E402

PINHOLE, FISHEYE = "rational8", "fisheye"
FISHEYE_FLAGS = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
"""OpenCV's test's flags for the fisheye camera (CALIB_RECOMPUTE_EXTRINSIC + CALIB_FIX_SKEW)."""

NOTES = """\
- Before commit 712a5f2 (calibrate_rig's start: a pinhole camera's focal lengths the median over its views of
  each view's Zhang focal lengths, ``_rig._median_focal``), the 3cams-hetero rig fit with every intrinsic free
  did not converge: RMS 4.87 px after 500 iterations, cam_7 at fx, fy = 2622, 2674 px, its poses 12.9° / 10.8 cm
  and 4.27° / 3.86 cm off (the same fit at commit b64d7a5). Zhang's equations of cam_7's 47 views at
  once gave fx, fy ≈ 9600, 38500 px (each view's own: 160 to 11600 px, median 1015, 982 px; the optimum 1132,
  1125 px), and Levenberg–Marquardt does not come back from there; from 1015, 982 px, or from OpenCV's
  initCameraMatrix2D (2353 px), it ends at cv2.calibrateCamera's optimum in 34–37 iterations.
- camfit's ``calibrate_camera`` (a pinhole model) starts the same way (``_stereo_fast._start_eye``) and still
  fails on cam_7 alone (the table above); only the rig's start was changed.
- 3cams-hetero's "ground truth" is OpenCV's own registerCameras result (OpenCV's protocol reproduces it to
  0.0003° and 0.0001 cm). Every rig fit there raises each camera's RMS above its own fit's (intrinsics free:
  cam_7 / cam_4 / cam_8 0.19 / 0.42 / 0.19 → 0.27 / 0.60 / 0.28 px; held at the one-camera fits: 0.46 / 0.75 /
  0.48 px), where 3cams-one-line's stay at its cameras' own (0.21 / 0.16 / 0.16 px): the hetero cameras' views
  do not fit one rigid rig to the detector's noise, and the poses move with the intrinsics left free. Held at
  the one-camera fits (OpenCV's protocol) they pass, as cv2.calibrateMultiview's do; free they end 1.1–1.3° and
  1.7–2.5 cm from OpenCV's, at a lower RMS (0.46 vs 0.62 px).
- Timings: one shared 2-core machine with other work running; camfit's first calls read compiled programs from
  its persistent cache where an earlier run left them.
"""


def ground_truth() -> dict:
    return json.loads((sample_multiview("3cams-hetero").parent / "opencv_ground_truth.json").read_text())


def pose_error(R, T, R_gt, T_gt) -> tuple[float, float]:
    """OpenCV's validateCameraPose: (angle of R_gtᵀR in degrees, |R_gtᵀT_gt − RᵀT| in cm)."""
    R, T, R_gt, T_gt = (np.asarray(a, np.float64) for a in (R, T, R_gt, T_gt))
    cos_r = (np.trace(R_gt.T @ R) - 1) / 2
    return (float(np.rad2deg(np.arccos(np.clip(cos_r, -1.0, 1.0)))),
            float(100 * np.linalg.norm(R_gt.T @ T_gt.ravel() - R.T @ T.ravel())))


def relative(poses: dict, cam: str, ref: str) -> tuple:
    """(R, T) of ``cam`` relative to ``ref`` (p_cam = R·p_ref + T) from poses {name: (R, T)} in one frame."""
    (Rc, Tc), (Rr, Tr) = poses[cam], poses[ref]
    R = Rc @ Rr.T
    return R, Tc - R @ Tr


def session(name: str, gt: dict, drop_repeats: bool):
    """The session's frames OpenCV's test reads (0 … num_frames − 1; each seen by at least one camera)."""
    m = multiview_session(name, drop_repeats=drop_repeats)
    keep = m.frame_ids < gt[name]["num_frames"]
    return m._replace(pixels=m.pixels[:, keep], mask=m.mask[:, keep], frame_ids=m.frame_ids[keep])


def timed(fn, repeats: int):
    """(result, first call s, last call s): camfit's first call compiles; the last is warm."""
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return out, times[0], times[-1]


def scored(gt: dict, name: str, method: str, poses: dict, rms: float, views: dict, first, warm, note="") -> dict:
    """One row: RMS, each checked pose's errors, pass/fail against OpenCV's tolerances."""
    row = dict(session=name, method=method, rms_px=rms)
    ok = rms <= gt[name]["rms_max"]
    for k, p in enumerate(gt[name]["poses"], 1):
        if p["camera"] in poses and p["reference"] in poses:
            a, d = pose_error(*relative(poses, p["camera"], p["reference"]), p["R"], p["T"])
        else:
            a = d = float("nan")
        row[f"pose{k}"] = f"{p['camera']} wrt {p['reference']}"
        row[f"rot{k}_deg"], row[f"pos{k}_cm"] = a, d
        ok &= bool(a <= gt["angle_tol_deg"] and d <= 100 * gt["pos_tol_m"])
    row["pass"] = "pass" if ok else "FAIL"
    row["views"] = " / ".join(f"{views[c]}" for c in views)
    row["first_s"], row["warm_s"], row["note"] = first, warm, note
    return row


# --- camfit -------------------------------------------------------------------------------------------------

def camfit_rig(m, models: dict, repeats: int, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res, first, warm = timed(lambda: calibrate_rig(m.object_points, m.pixels, m.mask, m.image_sizes,
                                                       camera_names=m.camera_names, distortion=models, **kw), repeats)
    poses = {n: (c.R, c.T) for n, c in res.cameras.items()}
    views = {n: int(np.isfinite(c.per_view_rms_px).sum()) for n, c in res.cameras.items()}
    note = (f"{res.iterations} it" + ("" if res.converged else ", NOT converged") + "; RMS per camera "
            + " / ".join(f"{c.rms_px:.3g}" for c in res.cameras.values()))
    return res, poses, views, first, warm, note


def camfit_mono(m, models: dict, repeats: int) -> dict:
    """Each camera alone by calibrate_rig (one camera): {name: (K, dist, rms, views, first, warm, note)}."""
    out = {}
    for c, n in enumerate(m.camera_names):
        v = m.mask[c].any(-1)
        sub = m._replace(pixels=m.pixels[c:c + 1, v], mask=m.mask[c:c + 1, v], image_sizes=(m.image_sizes[c],),
                         camera_names=(n,))
        res, _, views, first, warm, note = camfit_rig(sub, {n: models[n]}, repeats)
        cam = res.cameras[n]
        out[n] = (cam.K, cam.dist, cam.rms_px, views[n], first, warm, note)
    return out


# --- OpenCV -------------------------------------------------------------------------------------------------

def cv_points(m, c: int) -> tuple[list, list, np.ndarray]:
    v = np.nonzero(m.mask[c].any(-1))[0]
    return [m.object_points.astype(np.float32)] * len(v), [m.pixels[c, k].astype(np.float32) for k in v], v


def cv_mono(m, c: int, model: str, check_cond: bool = False):
    """(rms, K, D, views kept, s, note): cv2.calibrateCamera (CALIB_RATIONAL_MODEL) or cv2.fisheye.calibrate
    (OpenCV's test's flags; with ``check_cond`` also CALIB_CHECK_COND, dropping the view it names until it runs)."""
    obj, img, views = cv_points(m, c)
    t = time.perf_counter()
    if model != FISHEYE:
        rms, K, D, _, _ = cv2.calibrateCamera(obj, img, m.image_sizes[c], None, None, flags=cv2.CALIB_RATIONAL_MODEL)
        return rms, K, D.ravel(), len(img), time.perf_counter() - t, ""
    obj = [o.reshape(-1, 1, 3) for o in obj]
    img = [p.reshape(-1, 1, 2) for p in img]
    flags, dropped = FISHEYE_FLAGS | (cv2.fisheye.CALIB_CHECK_COND if check_cond else 0), []
    while True:
        try:
            rms, K, D, _, _ = cv2.fisheye.calibrate(obj, img, m.image_sizes[c], np.zeros((3, 3)), np.zeros((4, 1)),
                                                    flags=flags)
            break
        except cv2.error as e:
            bad = re.search(r"input array (\d+)", str(e))
            if bad is None:
                raise
            k = int(bad.group(1))
            dropped.append(int(m.frame_ids[views[k]]))
            del obj[k], img[k]
            views = np.delete(views, k)
    note = f"threw {len(dropped)}×, dropped frames {dropped}" if dropped else ""
    return rms, K, D.ravel(), len(img), time.perf_counter() - t, note


def cv_multiview(m, models: dict):
    """cv2.calibrateMultiview (flagsForIntrinsics CALIB_RATIONAL_MODEL, or the fisheye flags)."""
    C, V = m.mask.shape[:2]
    obj = [m.object_points.astype(np.float32)] * V
    ip = [[np.nan_to_num(m.pixels[c, v], nan=-1.0).astype(np.float32) for v in range(V)] for c in range(C)]
    kinds = np.array([cv2.CALIB_MODEL_FISHEYE if models[n] == FISHEYE else cv2.CALIB_MODEL_PINHOLE
                      for n in m.camera_names], np.uint8)
    flags = np.array([FISHEYE_FLAGS if models[n] == FISHEYE else cv2.CALIB_RATIONAL_MODEL for n in m.camera_names],
                     np.int32)
    t = time.perf_counter()
    rms, Ks, Ds, Rs, Ts = cv2.calibrateMultiview(obj, ip, list(m.image_sizes), m.mask.any(-1).astype(np.uint8),
                                                 kinds, None, None, None, None, flagsForIntrinsics=flags)
    s = time.perf_counter() - t
    poses = {n: (cv2.Rodrigues(np.asarray(Rs[c], np.float64))[0], np.ravel(Ts[c]))
             for c, n in enumerate(m.camera_names)}
    return rms, poses, {n: int(m.mask[c].any(-1).sum()) for c, n in enumerate(m.camera_names)}, s


def cv_register(m, a: str, b: str, mono: dict):
    """OpenCV's test's registerCameras of camera ``b`` to ``a`` on the frames both saw, with their mono intrinsics."""
    ia, ib = m.camera_names.index(a), m.camera_names.index(b)
    both = np.nonzero(m.mask[ia].any(-1) & m.mask[ib].any(-1))[0]
    obj = [m.object_points.astype(np.float32).reshape(-1, 1, 3)] * len(both)
    pa = [m.pixels[ia, v].astype(np.float32).reshape(-1, 1, 2) for v in both]
    pb = [m.pixels[ib, v].astype(np.float32).reshape(-1, 1, 2) for v in both]
    kind = {n: cv2.CALIB_MODEL_FISHEYE if mono[n][0] == FISHEYE else cv2.CALIB_MODEL_PINHOLE for n in (a, b)}
    t = time.perf_counter()
    rms, R, T, *_ = cv2.registerCameras(obj, obj, pa, pb, mono[a][1], mono[a][2], kind[a], mono[b][1], mono[b][2],
                                        kind[b], None, None)
    return rms, np.asarray(R, np.float64), np.ravel(T), len(both), time.perf_counter() - t


# --- the sessions -------------------------------------------------------------------------------------------

def run_session(name: str, models: dict, gt: dict, repeats: int) -> tuple[list, list]:
    raw, m = session(name, gt, False), session(name, gt, True)
    repeats_note = "" if raw.mask.sum() == m.mask.sum() else " (repeats dropped)"
    rows, mono_rows = [], []

    res, poses, views, first, warm, note = camfit_rig(m, models, repeats)
    rows.append(scored(gt, name, "camfit calibrate_rig, intrinsics free" + repeats_note, poses, res.rms_px, views,
                       first, warm, note))
    print(rows[-1], flush=True)

    mono = camfit_mono(m, models, repeats)
    for n, (K, d, rms, v, first, warm, note) in mono.items():
        mono_rows.append(dict(session=name, camera=n, model=models[n], method="camfit calibrate_rig (one camera)",
                              rms_px=rms, views=v, fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], first_s=first,
                              warm_s=warm, note=note))
    res, poses, views, first, warm, note = camfit_rig(m, models, repeats, K=[mono[n][0] for n in m.camera_names],
                                                      dist=[mono[n][1] for n in m.camera_names], fix_intrinsics=True)
    rows.append(scored(gt, name, "camfit calibrate_rig, intrinsics held at its one-camera fits" + repeats_note,
                       poses, res.rms_px, views, first, warm, note))
    print(rows[-1], flush=True)

    cvmono = {}
    for c, n in enumerate(m.camera_names):
        rms, K, D, v, s, note = cv_mono(raw, c, models[n])
        cvmono[n] = (models[n], K, D)
        mono_rows.append(dict(session=name, camera=n, model=models[n], method="cv2.fisheye.calibrate" if
                              models[n] == FISHEYE else "cv2.calibrateCamera", rms_px=rms, views=v, fx=K[0, 0],
                              fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], first_s=s, warm_s=s, note=note))
        if models[n] != FISHEYE:
            v = m.mask[c].any(-1)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                t = time.perf_counter()
                r = calibrate_camera(m.object_points, m.pixels[c, v], m.image_sizes[c], distortion=models[n])
                s = time.perf_counter() - t
            mono_rows.append(dict(session=name, camera=n, model=models[n], method="camfit calibrate_camera",
                                  rms_px=r.rms_px, views=int(v.sum()), fx=r.K[0, 0], fy=r.K[1, 1], cx=r.K[0, 2],
                                  cy=r.K[1, 2], first_s=s, warm_s=None,
                                  note=f"{r.iterations} it" + ("" if r.converged else ", NOT converged")))

    for label, data in (("every frame", raw), ("camfit's views", m)) if repeats_note else (("every frame", raw),):
        rms, poses, views, s = cv_multiview(data, models)
        rows.append(scored(gt, name, f"cv2.calibrateMultiview, {label}", poses, rms, views, s, s,
                           "mixed models: documented as unsupported" if FISHEYE in models.values() else ""))
        print(rows[-1], flush=True)

    if FISHEYE in models.values():       # OpenCV's test: registerCameras per pair, with the mono intrinsics
        for k, p in enumerate(gt[name]["poses"], 1):
            rms, R, T, n, s = cv_register(raw, p["reference"], p["camera"], cvmono)
            a, d = pose_error(R, T, p["R"], p["T"])
            ok = a <= gt["angle_tol_deg"] and d <= 100 * gt["pos_tol_m"] and rms <= gt[name]["rms_max"]
            rows.append({"session": name, "method": "cv2 mono + cv2.registerCameras (OpenCV's test)",
                         "rms_px": rms, **{f"pose{j}": f"{q['camera']} wrt {q['reference']}" for j, q in
                                           enumerate(gt[name]["poses"], 1)},
                         f"rot{k}_deg": a, f"pos{k}_cm": d, "pass": "pass" if ok else "FAIL",
                         "views": f"{n} shared", "first_s": s, "warm_s": s, "note": f"pair {k} only"})
            print(rows[-1], flush=True)
    return rows, mono_rows


def fisheye_alone(name: str, cam: str, gt: dict, repeats: int) -> list[dict]:
    """The fisheye camera alone: camfit's calibrate_camera and cv2.fisheye.calibrate, views kept."""
    m = session(name, gt, False)
    c = m.camera_names.index(cam)
    v = m.mask[c].any(-1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r, first, warm = timed(lambda: calibrate_camera(m.object_points, m.pixels[c, v], m.image_sizes[c],
                                                        distortion=FISHEYE), repeats)
    rows = [dict(camera=cam, method='camfit calibrate_camera(distortion="fisheye")', views_in=int(v.sum()),
                 views_kept=int(np.isfinite(r.per_view_rms_px).sum()), rms_px=r.rms_px, fx=r.K[0, 0], fy=r.K[1, 1],
                 cx=r.K[0, 2], cy=r.K[1, 2], first_s=first, warm_s=warm,
                 note=f"{r.iterations} it" + ("" if r.converged else ", NOT converged"))]
    for check, label in ((False, "RECOMPUTE_EXTRINSIC + FIX_SKEW (OpenCV's test)"),
                         (True, "RECOMPUTE_EXTRINSIC + FIX_SKEW + CHECK_COND")):
        rms, K, D, kept, s, note = cv_mono(m, c, FISHEYE, check)
        rows.append(dict(camera=cam, method=f"cv2.fisheye.calibrate {label}", views_in=int(v.sum()), views_kept=kept,
                         rms_px=rms, fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], first_s=s, warm_s=s, note=note))
    for row in rows:
        print(row, flush=True)
    return rows


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="3cams-one-line only")
    ap.add_argument("--repeats", type=int, default=2, help="calls of each camfit fit (the last is timed warm)")
    args = ap.parse_args(argv)
    gt, d, t0 = ground_truth(), out_dir("exp13_real_multiview"), time.process_time()
    sessions = [("3cams-one-line", dict(cam_0=PINHOLE, cam_1=PINHOLE, cam_3=PINHOLE))]
    if not args.quick:
        sessions.append(("3cams-hetero", dict(cam_7=PINHOLE, cam_4=FISHEYE, cam_8=PINHOLE)))
    rows, mono = [], []
    for name, models in sessions:
        r, mr = run_session(name, models, gt, args.repeats)
        rows += r
        mono += mr
    fish = [] if args.quick else fisheye_alone("3cams-hetero", "cam_4", gt, args.repeats)
    (d / "rows.json").write_text(json.dumps(dict(rigs=rows, mono=mono, fisheye=fish), indent=1, default=float) + "\n")
    fmt = {k: ".3g" for k in ("rms_px", "rot1_deg", "pos1_cm", "rot2_deg", "pos2_cm", "first_s", "warm_s")}
    fmt.update({k: ".1f" for k in ("fx", "fy", "cx", "cy")})
    cols = ["session", "method", "rms_px", "pose1", "rot1_deg", "pos1_cm", "pose2", "rot2_deg", "pos2_cm", "pass",
            "views", "first_s", "warm_s", "note"]
    text = ("# Experiment 13: real multi-camera sessions (OpenCV's opencv_extra multiview data)\n\n"
            + header(__file__, argv) + "\n\n" + "\n\n".join(__doc__.split("\n\n")[1:3]) + "\n\n"
            "## Rigs against OpenCV's ground truth\n\n`rotK_deg`, `posK_cm`: validateCameraPose's errors of pose K "
            "(`camera wrt reference`: p_camera = R·p_reference + T); `pass`: every pose within 1° and 1 cm and "
            "the RMS within the test's bound; "
            "`views`: views used per camera; `first_s`: the first call (camfit: with compilation, from the "
            "persistent cache where it had one), `warm_s`: the last of the calls.\n\n"
            + table(rows, cols, fmt)
            + "\n## Each camera alone\n\n" + table(mono, None, fmt)
            + ("\n## The fisheye camera alone (cam_4 of 3cams-hetero)\n\n" + table(fish, None, fmt) if fish else "")
            + "\n## Notes\n\n" + NOTES + f"\n{time.process_time() - t0:.0f} s CPU.\n")
    (d / "results.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main(sys.argv[1:])
