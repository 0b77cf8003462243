"""``bench_rig``: the N-camera rig calibration (``calib.calibrate_rig``) against cv2.calibrateMultiview on the same
whole-board observations of a synthetic rig, warm, side by side in one run (``best_of_alternating``);
``bench_calibrate``: the record of ``camfit bench calibrate`` (issues 38 and 39), the rig at several numbers of
views with each library's growth in time against views, and one fisheye camera (``_bench_wide.bench_fisheye``)."""

from __future__ import annotations

import os

import cv2
import numpy as np

from ..calib import calibrate_rig
from ._bench import _enable_cache, best_of_alternating, machine_info
from ._bench_wide import bench_fisheye, first_call

IMAGE_SIZE = (640, 480)
LINEAR_SLOPE = 1.15
"""The largest growth exponent (``growth_exponent``) the record calls linear."""


def rig_views(cameras: int, views: int, seed: int = 0, noise_px: float = 0.2) -> tuple:
    """(board (N, 3), pixels (C, V, N, 2)) of a 9 × 6 board seen whole by ``cameras`` cameras side by side (5 cm
    apart, yawed 0.05 rad each), rendered by cv2.projectPoints with radtan5 distortion and rounded to float32."""
    rng = np.random.default_rng(seed)
    X = np.zeros((54, 3))
    X[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 0.025
    uv = np.zeros((cameras, views, len(X), 2))
    for v in range(views):
        Rb = cv2.Rodrigues(rng.normal(0, 0.25, 3))[0]
        tb = np.array([0.025 * cameras, 0.0, 0.8]) + rng.normal(0, [0.03, 0.03, 0.06]) - Rb @ X.mean(0)
        for c in range(cameras):
            R = cv2.Rodrigues(np.array([0.0, -0.05 * c, 0.0]))[0]
            K = np.array([[600.0 + 10 * c, 0, 320], [0, 600.0 + 10 * c, 240], [0, 0, 1]])
            p, _ = cv2.projectPoints(X, cv2.Rodrigues(R @ Rb)[0], R @ tb + [0.05 * c, 0, 0], K,
                                     np.array([-0.2, 0.05, 0.0, 0.0, 0.0]))
            uv[c, v] = p[:, 0] + rng.normal(0, noise_px, (len(X), 2))
    return X.astype(np.float32), uv.astype(np.float32)


def bench_rig(cameras: int = 4, views=(50, 200, 1000), repeats: int = 3, opencv_max_views: int | None = None,
              seed: int = 0, progress=None) -> list[dict]:
    """Warm wall and CPU seconds of ``calibrate_rig`` and of cv2.calibrateMultiview (default criteria) on the same
    observations, per number of views, each library's first call timed apart (camfit compiles in it); with both
    RMS values (camfit's is the joint optimum, below OpenCV's, which holds each camera's own calibrateCamera
    intrinsics), and each one's milliseconds per view. OpenCV runs only up to ``opencv_max_views`` views (None:
    at every size); a row without it has ``opencv_run`` False. camfit runs in float64 (JAX's x64, turned on here:
    without it ``calibrate_rig`` computes in float32)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    say = progress or (lambda msg: None)
    rows = []
    for V in views:
        X, uv = rig_views(cameras, V, seed)
        obj, ip = [X] * V, [[uv[c, v] for v in range(V)] for c in range(cameras)]
        ones, models = np.ones((cameras, V), np.uint8), np.zeros(cameras, np.uint8)
        fns = {"camfit": lambda: calibrate_rig(X, uv, None, IMAGE_SIZE),
               "opencv": lambda: cv2.calibrateMultiview(obj, ip, [IMAGE_SIZE] * cameras, ones, models, None, None,
                                                        None, None)}
        if opencv_max_views is not None and V > opencv_max_views:
            del fns["opencv"]
        say(f"rig: {cameras} cameras x {V} views, first calls ({', '.join(fns)})")
        first = {k: first_call(fn) for k, fn in fns.items()}
        say(f"rig: {cameras} cameras x {V} views, warm ({repeats} rounds)")
        t = best_of_alternating(fns, repeats, block=1)
        res = first["camfit"][0]
        row = {"cameras": cameras, "views": V, "opencv_run": "opencv" in fns,
               **{f"{k}_{m}": t[k][m] for k in t for m in t[k]},
               **{f"{k}_first_call_s": first[k][1] for k in first},
               "camfit_rms_px": float(res.rms_px), "camfit_converged": bool(res.converged),
               "camfit_iterations": int(res.iterations),
               # Milliseconds per view: constant where the cost grows linearly in views.
               **{f"{k}_ms_per_view": 1e3 * t[k]["wall_s"] / V for k in t}}
        if "opencv" in fns:
            row.update(opencv_rms_px=float(first["opencv"][0][0]),
                       speedup=t["opencv"]["wall_s"] / t["camfit"]["wall_s"],
                       cpu_speedup=t["opencv"]["cpu_s"] / t["camfit"]["cpu_s"])
        rows.append(row)
    return rows


def growth_exponent(sizes, seconds) -> float | None:
    """The slope of log(seconds) against log(sizes), fitted by least squares: 1 where the time grows linearly
    in the size, 2 where quadratically; None below two distinct sizes."""
    if len(set(sizes)) < 2:
        return None
    return float(np.polyfit(np.log(np.asarray(sizes, float)), np.log(np.asarray(seconds, float)), 1)[0])


def bench_calibrate(cameras: int = 4, views=(50, 200, 1000), opencv_max_views: int | None = 200, repeats: int = 3,
                    fisheye_rig=None, fisheye_views: int = 20, fisheye_source: str = "", seed: int = 0,
                    cache_dir=None, progress=None) -> dict:
    """The record of ``camfit bench calibrate --json``: ``bench_rig``'s rows with camfit's growth exponent over
    every size (``camfit_linear``: at most ``LINEAR_SLOPE``) and OpenCV's over the sizes it ran, and, given a
    ``fisheye_rig`` (a ``data_synth.wide.WideRig``, drawn as ``fisheye_source`` says), ``bench_fisheye``'s."""
    _enable_cache(cache_dir)
    rec = {"benchmark": "calibrate", "machine": machine_info(), "repeats": repeats,
           "timing": "warm: the best call of `repeats` rounds, camfit then OpenCV in each; first calls apart",
           "rig": _rig_record(bench_rig(cameras, views, repeats, opencv_max_views, seed, progress), opencv_max_views)}
    rig = rec["rig"]
    rec["speedup_vs_calibratemultiview"] = {str(r["views"]): r["speedup"] for r in rig["rows"] if r["opencv_run"]}
    rec["camfit_linear"] = rig["camfit_linear"]
    if fisheye_rig is not None:
        rec["fisheye"] = bench_fisheye(fisheye_rig, fisheye_views, repeats, fisheye_source, progress)
        rec["speedup_vs_fisheye_calibrate"] = rec["fisheye"].get("speedup")
        rec["fisheye_same_optimum"] = rec["fisheye"].get("same_optimum", False)
    rec["machine"]["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    return rec


def _rig_record(rows: list[dict], opencv_max_views) -> dict:
    """``bench_rig``'s rows with each library's growth exponent and what the record says of the sizes OpenCV
    did not run."""
    ran = [r for r in rows if r["opencv_run"]]
    camfit = growth_exponent([r["views"] for r in rows], [r["camfit_wall_s"] for r in rows])
    opencv = growth_exponent([r["views"] for r in ran], [r["opencv_wall_s"] for r in ran])
    skipped = sorted(r["views"] for r in rows if not r["opencv_run"])
    note = None
    if skipped:
        grows = (f"its time grows as views^{opencv:.2f} over {min(r['views'] for r in ran)}–"
                 f"{max(r['views'] for r in ran)} views" if opencv is not None else
                 "its growth needs two sizes it ran")
        note = f"not run above {opencv_max_views} views ({', '.join(map(str, skipped))}): {grows}"
    return {"model": "radtan5 per camera, board pose per view, each camera's pose in the first's",
            "image_size": list(IMAGE_SIZE), "board": [9, 6], "noise_px": 0.2,
            "opencv": "cv2.calibrateMultiview, default criteria (each camera's intrinsics held at its own "
                      "calibrateCamera result)", "rows": rows, "opencv_max_views": opencv_max_views,
            "camfit_growth_exponent": camfit, "camfit_growth_exponent_cpu":
                growth_exponent([r["views"] for r in rows], [r["camfit_cpu_s"] for r in rows]),
            "camfit_linear": camfit is not None and camfit <= LINEAR_SLOPE, "linear_slope": LINEAR_SLOPE,
            "opencv_growth_exponent": opencv, "opencv_not_run": note,
            "camfit_rms_not_above_opencv":
                all(r["camfit_rms_px"] <= r["opencv_rms_px"] + 1e-12 for r in ran) if ran else None}


def calibrate_summary_lines(rec: dict) -> list[str]:
    m, rig = rec["machine"], rec["rig"]
    lines = [f"camfit bench calibrate — {m['cpu_model']} ({m['nproc']} cores), load {m['load_average']} → "
             f"{m['load_average_end']}"]
    for r in rig["rows"]:
        cv = (f"cv2.calibrateMultiview {r['opencv_wall_s']:8.3f} s (first {r['opencv_first_call_s']:.2f} s) → "
              f"{r['speedup']:.1f}×; RMS {r['camfit_rms_px']:.4f} / {r['opencv_rms_px']:.4f} px"
              if r["opencv_run"] else f"OpenCV not run; RMS {r['camfit_rms_px']:.4f} px")
        lines.append(f"  rig {r['cameras']} × {r['views']:5d} views: camfit {r['camfit_wall_s']:8.3f} s "
                     f"({r['camfit_ms_per_view']:.2f} ms/view, first call {r['camfit_first_call_s']:.1f} s)  {cv}")
    g = rig["camfit_growth_exponent"]
    lines.append(f"  camfit grows as views^{g:.2f} ({'linear' if rig['camfit_linear'] else 'NOT linear'}, "
                 f"limit {rig['linear_slope']})" if g is not None else "  camfit growth: needs two sizes")
    if rig["opencv_not_run"]:
        lines.append(f"  OpenCV {rig['opencv_not_run']}")
    f = rec.get("fisheye")
    if f:
        cv = (f"cv2.fisheye.calibrate {1e3 * f['opencv_wall_s']:.1f} ms → {f['speedup']:.1f}×; RMS "
              f"{f['camfit_rms_px']:.9f} / {f['opencv_rms_px']:.9f} px "
              f"({'same optimum' if f['same_optimum'] else 'NOT the same optimum'})"
              if "opencv_wall_s" in f else f"cv2.fisheye.calibrate failed: {f['opencv_error']}")
        lines.append(f"  fisheye {f['fov_deg']:.0f}°, {f['views']} views: camfit {1e3 * f['camfit_wall_s']:.1f} ms "
                     f"(first call {f['camfit_first_call_s']:.1f} s)  {cv}")
    return lines
