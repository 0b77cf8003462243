"""``bench_rig``: the N-camera rig calibration (``calib.calibrate_rig``) against cv2.calibrateMultiview on the same
whole-board observations of a synthetic rig, warm, side by side in one run (``best_of_alternating``)."""

from __future__ import annotations

import cv2
import numpy as np

from ..calib import calibrate_rig
from ._bench import best_of_alternating

IMAGE_SIZE = (640, 480)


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


def bench_rig(cameras: int = 4, views=(50, 200, 1000), repeats: int = 3) -> list[dict]:
    """Warm wall and CPU seconds of ``calibrate_rig`` and of cv2.calibrateMultiview (default criteria) on the same
    observations, per number of views; with both RMS values (camfit's is the joint optimum, below OpenCV's,
    which holds each camera's own calibrateCamera intrinsics), and each one's milliseconds per view."""
    rows = []
    for V in views:
        X, uv = rig_views(cameras, V)
        obj, ip = [X] * V, [[uv[c, v] for v in range(V)] for c in range(cameras)]
        ones, models = np.ones((cameras, V), np.uint8), np.zeros(cameras, np.uint8)
        fns = {"camfit": lambda: calibrate_rig(X, uv, None, IMAGE_SIZE),
               "opencv": lambda: cv2.calibrateMultiview(obj, ip, [IMAGE_SIZE] * cameras, ones, models, None, None,
                                                        None, None)}
        rms = {"camfit": fns["camfit"]().rms_px, "opencv": fns["opencv"]()[0]}   # also the warm-up (compile)
        t = best_of_alternating(fns, repeats, block=1)
        rows.append({"cameras": cameras, "views": V, **{f"{k}_{m}": t[k][m] for k in t for m in t[k]},
                     "camfit_rms_px": float(rms["camfit"]), "opencv_rms_px": float(rms["opencv"]),
                     "speedup": t["opencv"]["wall_s"] / t["camfit"]["wall_s"],
                     # Milliseconds per view: constant where the cost grows linearly in views.
                     **{f"{k}_ms_per_view": 1e3 * t[k]["wall_s"] / V for k in t}})
    return rows
