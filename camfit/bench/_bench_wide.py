"""``bench_fisheye``: one fisheye camera, ``calib.calibrate_camera(..., distortion="fisheye")`` against
``cv2.fisheye.calibrate`` (CALIB_RECOMPUTE_EXTRINSIC | CALIB_FIX_SKEW, its default criteria: 100 iterations or a
step below DBL_EPSILON) on the same corners, warm, side by side in one run (``best_of_alternating``).

The corners come from a rig the caller draws with ``data_synth.wide.wide_rig`` (camfit imports no data_synth;
``camfit bench calibrate`` draws it): camera 0's whole views (cv2.fisheye takes no partial board) whose corners
all lie within ``MAX_ANGLE_DEG`` of the optical axis, chosen from the rig's true board poses. Nearer the rim of
a wide lens, cv2.fisheye's own start often refuses a view ("Too few image points can be undistorted to estimate
the initial pose"), where camfit's starts (experiments/results/exp10_fisheye).

A ratio of the two times means something only where both reach the same optimum: the record says whether their
RMS agree to ``SAME_OPTIMUM_RTOL`` relative (cv2.fisheye's RMS is per corner, √(Σ|r|²/N), as camfit's).
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from ..calib import calibrate_camera
from ._bench import best_of_alternating

FLAGS = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
"""cv2.fisheye.calibrate's flags here: the board poses recomputed each iteration, the skew held (as camfit's)."""

MAX_ANGLE_DEG = 60.0
"""The largest angle off the optical axis [deg] of a corner in a view the bench keeps."""

SAME_OPTIMUM_RTOL = 1e-6
"""Relative difference of the two RMS values below which both fits reached the same optimum."""


def first_call(fn) -> tuple:
    """(``fn()``, its wall-clock seconds): a first call, timed apart from the warm ones (camfit compiles in it)."""
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def views_within(rig, n_views: int, max_angle_deg: float = MAX_ANGLE_DEG) -> np.ndarray:
    """Indices of the first ``n_views`` views of ``rig`` (a ``data_synth.wide.WideRig``) that camera 0 sees
    whole, with every corner at most ``max_angle_deg`` off its axis (by the rig's true board poses)."""
    R = np.stack([cv2.Rodrigues(np.asarray(r, np.float64))[0] for r in rig.board_rvecs])
    X = np.einsum("vij,nj->vni", R, rig.object_points) + np.asarray(rig.board_tvecs)[:, None]
    angle = np.degrees(np.arctan2(np.linalg.norm(X[..., :2], axis=-1), X[..., 2])).max(-1)
    keep = np.flatnonzero(np.asarray(rig.mask[0]).all(-1) & (angle <= max_angle_deg))
    if len(keep) < n_views:
        raise ValueError(f"argument `n_views` {n_views}: the rig holds {len(keep)} whole views within "
                         f"{max_angle_deg}° of the axis; draw more views.")
    return keep[:n_views]


def bench_fisheye(rig, n_views: int = 20, repeats: int = 3, source: str = "", progress=None) -> dict:
    """Warm wall and CPU seconds of camfit's fisheye calibration and of cv2.fisheye.calibrate on ``n_views``
    views of ``rig`` (``views_within``), both from no initial guess, with both RMS values and whether they
    agree (``same_optimum``); ``source`` says how the rig was drawn. Where cv2.fisheye refuses the views, the
    record holds its error in ``opencv_error`` and no ratio. camfit runs in float64 (JAX's x64, turned on here:
    the same-optimum test is a float64 claim)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    say = progress or (lambda msg: None)
    views = views_within(rig, n_views)
    X = np.asarray(rig.object_points, np.float64)
    px = np.asarray(rig.pixels[0], np.float64)[views]
    size = tuple(int(v) for v in rig.image_size)
    obj, img = [X[None]] * len(views), [p[None] for p in px]
    fns = {"camfit": lambda: calibrate_camera(X, px, size, distortion="fisheye"),
           "opencv": lambda: cv2.fisheye.calibrate(obj, img, size, None, None, flags=FLAGS)}
    rec = {"model": "fisheye (Kannala-Brandt k1-k4, skew held)", "source": source, "fov_deg": float(rig.fov_deg),
           "views": len(views), "corners_per_view": len(X), "max_angle_deg": MAX_ANGLE_DEG,
           "image_size": list(size), "opencv_flags": "CALIB_RECOMPUTE_EXTRINSIC | CALIB_FIX_SKEW",
           "opencv_criteria": "default (COUNT+EPS, 100, DBL_EPSILON)", "same_optimum_rtol": SAME_OPTIMUM_RTOL}
    say(f"fisheye: {len(views)} views, first calls")
    res, rec["camfit_first_call_s"] = first_call(fns["camfit"])
    try:
        cv, rec["opencv_first_call_s"] = first_call(fns["opencv"])
    except cv2.error as err:
        rec["opencv_error"] = " ".join(ln.strip("> ").strip() for ln in str(err).splitlines() if ln.strip())
        del fns["opencv"]
    say(f"fisheye: {len(views)} views, warm ({repeats} rounds)")
    t = best_of_alternating(fns, repeats, block=1)
    rec.update({f"{k}_{m}": t[k][m] for k in t for m in t[k]}, camfit_rms_px=float(res.rms_px),
               camfit_converged=bool(res.converged), camfit_iterations=int(res.iterations),
               truth_f_px=[float(v) for v in rig.params[0][:2]], camfit_f_px=[float(res.K[0, 0]), float(res.K[1, 1])])
    if "opencv" in t:
        rms_cv, K_cv, D_cv = float(cv[0]), cv[1], np.ravel(cv[2])
        rel = abs(rec["camfit_rms_px"] - rms_cv) / rms_cv
        rec.update(opencv_rms_px=rms_cv, opencv_f_px=[float(K_cv[0, 0]), float(K_cv[1, 1])],
                   rms_relative_difference=rel, same_optimum=bool(rel <= SAME_OPTIMUM_RTOL),
                   max_abs_diff_vs_opencv={"K": float(np.abs(res.K - K_cv).max()),
                                           "D": float(np.abs(res.D - D_cv).max())},
                   speedup=t["opencv"]["wall_s"] / t["camfit"]["wall_s"],
                   cpu_speedup=t["opencv"]["cpu_s"] / t["camfit"]["cpu_s"])
    return rec
