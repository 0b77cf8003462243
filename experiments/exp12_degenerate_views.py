"""Experiment 10 — when can a joint calibration's σ be trusted? The measurements behind the joint results'
``degenerate`` flag (``camfit/calib/_view_checks.py``: ``SIGMA_SHARE_MAX``, ``NORMAL_SPREAD_MIN_DEG``).

Real views: random subsets of V = 3…10 of OpenCV's 13 sample pairs (``camfit.calib.sample_stereo_9x6()``),
each calibrated as a stereo rig (one batched call per V); z = |θ − θ₁₃| / σ(θ) over fx fy cx cy of both
cameras and T, against the 13-pair calibration. Per V: the share with max z > 5, max z, the largest σ over
the focal length (σ_share), the smallest spread of the board normals, and the share the flag names.

Synthetic views (cv2.projectPoints, K = 600 px, 0.3 px noise, one camera, 4 and 8 views): boards tilted
freely ("good"), fronto-parallel, all turned about the x or the y axis only, all parallel, tilted ≤ 3°.

    python experiments/exp12_degenerate_views.py            # 80 subsets per V, 20 synthetic sets per kind
    python experiments/exp12_degenerate_views.py --quick    # 20 and 5
"""

from __future__ import annotations

import itertools
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import header, out_dir, table  # noqa: E402

import cv2  # noqa: E402

import camfit.calib as cc  # noqa: E402
from camfit.calib._calibrate import load_stored_corners  # noqa: E402
from camfit.calib._view_checks import _board_normals  # noqa: E402
from camfit.calib._views import natural_sorted, stack_views  # noqa: E402

K_SYN = np.array([[600.0, 0, 322], [0, 600.0, 236], [0, 0, 1]])
SIZE = (640, 480)


def sample():
    obj, size, views = load_stored_corners(str(cc.sample_stereo_9x6() / "corners_9x6_subpix.npz"))
    names = natural_sorted(views["left"])
    X, L = stack_views(obj, views["left"], names)
    return X, L, stack_views(obj, views["right"], names)[1], size


def _stereo_params(r):
    K = (np.asarray(r.K_left), np.asarray(r.K_right))
    p = [k[..., i, j] for k in K for i, j in ((0, 0), (1, 1), (0, 2), (1, 2))]
    sd = [np.asarray(s)[..., i] for s in (r.stddev_left, r.stddev_right) for i in range(4)]
    return np.stack(p, -1), np.stack(sd, -1), np.asarray(r.T), np.asarray(r.stddev_T)


def spread_deg(rvecs):
    n = _board_normals(np.asarray(rvecs, np.float64))
    return np.degrees(np.arccos(np.clip(np.min(np.abs(np.einsum("...ik,...jk->...ij", n, n)), (-2, -1)), -1, 1)))


def real_subsets(per_v: int, rng) -> list:
    X, L, R, size = sample()
    p0, _, T0, _ = _stereo_params(cc.calibrate_stereo(X, L, R, size))
    rows = []
    for V in range(3, 11):
        combos = list(itertools.combinations(range(13), V))
        S = np.array([combos[i] for i in rng.choice(len(combos), per_v, replace=False)])
        r = cc.calibrate_stereo(X[S], L[S], R[S], size)
        p, sd, T, sdT = _stereo_params(r)
        z = np.max(np.c_[np.abs(p - p0) / sd, np.abs(T - T0) / sdT], -1)
        share = np.max(sd / np.concatenate([p[:, :2], p[:, :2], p[:, 4:6], p[:, 4:6]], -1), -1)
        flagged = np.asarray(r.degenerate) != ""
        rows.append([V, per_v, f"{np.mean(z > 5):.3f}", f"{z.max():.2f}", f"{np.median(z):.2f}", f"{share.max():.4f}",
                     f"{spread_deg(r.rvecs).min():.1f}", f"{np.mean(flagged):.3f}"])
    return rows


def synthetic_views(kind: str, V: int, X, rng):
    out = []
    for _ in range(V):
        a, z = rng.uniform(-0.6, 0.6), rng.uniform(-0.3, 0.3)
        rv = {"good": [a, rng.uniform(-0.6, 0.6), z / 1.5], "fronto": [0, 0, z], "x axis": [a, 0, 0],
              "y axis": [0, a, 0], "small tilt": [a / 12, rng.uniform(-0.05, 0.05), z]}.get(kind)
        if kind == "parallel":   # one tilt, turned about the board's own normal only
            rv = cv2.Rodrigues(cv2.Rodrigues(np.array([0.4, 0.2, 0.0]))[0] @ cv2.Rodrigues(np.array([0, 0, z]))[0])[0]
        rv = np.asarray(rv, float).ravel()
        Rm = cv2.Rodrigues(rv)[0]
        tv = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.02, 0.02), rng.uniform(0.33, 0.45)]) - Rm @ [0.1, 0.0625, 0]
        uv = cv2.projectPoints(X, rv, tv, K_SYN, np.zeros(5))[0][:, 0]
        out.append(uv + rng.normal(0, 0.3, uv.shape))
    return np.array(out)


def synthetic(per_kind: int, rng) -> list:
    X = np.asarray(cc.board_object_points(9, 6, 0.025), float)
    rows = []
    for kind in ("good", "fronto", "x axis", "y axis", "parallel", "small tilt"):
        for V in (4, 8):
            P = np.array([synthetic_views(kind, V, X, rng) for _ in range(per_kind)])
            try:
                r = cc.calibrate_camera(X, P, SIZE)
            except ValueError as err:
                rows.append([kind, V, per_kind, f"refused: {str(err)[:60]}…", "", "", "", ""])
                continue
            K, sd = np.asarray(r.K), np.asarray(r.stddev)[:, :4]
            p = np.stack([K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2]], -1)
            with np.errstate(invalid="ignore"):
                z = np.max(np.abs(p - [600, 600, 322, 236]) / sd, -1)
                share = sd / np.c_[p[:, :2], p[:, :2]]
            flagged = np.asarray(r.degenerate) != ""
            rows.append([kind, V, per_kind, f"{np.mean(~(z <= 5)):.2f}", f"{np.nanmin(share.max(-1)):.3g}",
                         f"{np.nanmax(share.max(-1)):.3g}", f"{spread_deg(r.rvecs).min():.1f}", f"{np.mean(flagged):.2f}"])
    return rows


def main(quick: bool) -> None:
    import jax
    jax.config.update("jax_enable_x64", True)
    rng = np.random.default_rng(9)
    real = real_subsets(20 if quick else 80, rng)
    syn = synthetic(5 if quick else 20, rng)
    d = out_dir("exp12_degenerate_views")
    cols_r = ["V", "subsets", "share z > 5", "max z", "median z", "max σ/f", "min normal spread °", "share flagged"]
    cols_s = ["kind", "V", "sets", "share z > 5 or σ NaN", "min σ/f", "max σ/f", "min normal spread °",
              "share flagged"]
    md = ["# Experiment 10: degenerate views", "", header(__file__, ["--quick"] if quick else []), "", "## Subsets of OpenCV's 13 sample pairs (stereo, against the 13-pair fit)", "",
          table([dict(zip(cols_r, r)) for r in real], cols_r), "",
          "## Synthetic sets (one camera, K = 600 px, 0.3 px noise, against the truth)", "",
          table([dict(zip(cols_s, r)) for r in syn], cols_s), ""]
    (d / "results.md").write_text("\n".join(md))
    print("\n".join(md))


if __name__ == "__main__":
    main("--quick" in sys.argv)
