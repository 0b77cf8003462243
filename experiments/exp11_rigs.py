"""Experiment 11 — N-camera rigs from partial views: does every detected corner lower the parameter error?

Synthetic rigs of C = 2, 3, 4, 6, 8 cameras with truth, on an arc (headset-like: 0.06 m radius, the cameras
30° apart in yaw and ±8° in pitch, looking outwards), 640 × 480 px, f ≈ 400 px, radtan5 distortion, 0.3 px
noise, rendered by cv2.projectPoints. Each view is aimed at one camera (in turn), which sees the 8 × 6 board whole,
often near its image edges (every third view whole in a neighbour too); the other cameras see what falls in their
image (a part, often near their edges; a view far off the nominal scale is not detected, ``SCALE_RANGE``). Each rig
is calibrated twice by ``camfit.calib.calibrate_rig``: with the views each camera saw whole only (what
cv2.calibrateMultiview accepts) and with every corner seen (the mask). The errors against truth: each camera's
focal length (mean |Δfx|, |Δfy|), principal point (|Δc|), and each non-reference camera's rotation (degrees) and
translation (mm) relative to the reference. A fit refused (a camera with too few whole
views, or a graph not connected by whole views) or not converged is counted, not scored.

    python experiments/exp11_rigs.py            # 20 seeds per size
    python experiments/exp11_rigs.py --quick    # 4 seeds, sizes 2, 4, 8
"""

from __future__ import annotations

import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import header, out_dir, table  # noqa: E402

import cv2  # noqa: E402

from camfit.calib import calibrate_rig  # noqa: E402
from camfit.geometry import rotation_angle  # noqa: E402

SIZE = (640, 480)
COLS, ROWS, SQUARE = 8, 6, 0.035
NOISE_PX = 0.3
YAW_STEP_DEG, PITCH_DEG, ARC_RADIUS = 30.0, 8.0, 0.06


def _rot(rv) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(rv, np.float64))[0]


def board() -> np.ndarray:
    X = np.zeros((COLS * ROWS, 3))
    X[:, :2] = np.mgrid[0:COLS, 0:ROWS].T.reshape(-1, 2) * SQUARE
    return X


def rig_truth(C: int, rng) -> dict:
    """Each camera's K, dist and pose p_cam = R·p_ref + T on the arc (camera 0 the reference, at yaw 0)."""
    yaws = np.deg2rad(YAW_STEP_DEG) * (np.arange(C) - (C - 1) / 2.0)
    pitches = np.deg2rad(PITCH_DEG) * (-1.0) ** np.arange(C)
    R_w = [_rot([p, y, 0.0]) for y, p in zip(yaws, pitches)]              # camera → world (a head frame)
    c_w = [ARC_RADIUS * np.array([np.sin(y), 0.0, np.cos(y)]) for y in yaws]
    R = [R_w[c].T @ R_w[0] for c in range(C)]
    T = [R_w[c].T @ (c_w[0] - c_w[c]) for c in range(C)]
    K = [np.array([[f, 0, 320 + rng.normal(0, 6)], [0, f * (1 + rng.normal(0, 0.003)), 240 + rng.normal(0, 6)],
                   [0, 0, 1]]) for f in 400 + rng.normal(0, 15, C)]
    d = [np.array([-0.1 + rng.normal(0, 0.02), 0.02, rng.normal(0, 5e-4), rng.normal(0, 5e-4), 0.0]) for _ in range(C)]
    return dict(K=K, dist=d, R=R, T=T)


def _project(X, Rb, tb, truth, c):
    """Pixels (N, 2) of the board in camera ``c`` and where they are seen (in front, facing it, in the image)."""
    R, T = truth["R"][c] @ Rb, truth["R"][c] @ tb + truth["T"][c]
    p = X @ R.T + T
    facing = (R[:, 2] @ T) < -0.2 * np.linalg.norm(T)                     # the board's normal towards the camera
    uv = cv2.projectPoints(X, cv2.Rodrigues(R)[0], T, truth["K"][c], truth["dist"][c])[0][:, 0]
    inside = (uv[:, 0] > 2) & (uv[:, 0] < SIZE[0] - 3) & (uv[:, 1] > 2) & (uv[:, 1] < SIZE[1] - 3)   # noise stays in
    return uv, inside & (p[:, 2] > 0.1) & facing


SCALE_RANGE = (0.8, 1.25)
"""A camera's view of the board is kept where its apparent scale is within this factor of the nominal f/z at
0.65 m (a detector misses far or grazing boards; calibrate_rig refuses views far off the others' scale)."""


def _scale_ok(X, uv, seen) -> bool:
    """Whether the seen corners' spread over the board's (the scale check's measure) is within ``SCALE_RANGE``."""
    if seen.sum() < 4:
        return True
    y, x = uv[seen], X[seen]
    ratio = np.sqrt(np.sum((y - y.mean(0)) ** 2) / np.sum((x - x.mean(0)) ** 2)) / (400 / 0.65)
    return SCALE_RANGE[0] < ratio < SCALE_RANGE[1]


def views(X, truth, V: int, rng) -> tuple:
    """(pixels (C, V, N, 2) with noise, seen (C, V, N)): view v aimed at camera v mod C, seen whole there,
    its centre anywhere in that image (edges included); every third view seen whole by a neighbour too."""
    C = len(truth["K"])
    uv, seen = np.full((C, V, len(X), 2), np.nan), np.zeros((C, V, len(X)), bool)
    for v in range(V):
        a = v % C
        for _ in range(200):
            z = rng.uniform(0.55, 0.7)
            px = rng.uniform([60, 50], [SIZE[0] - 60, SIZE[1] - 50])
            ray = np.linalg.solve(truth["K"][a], [px[0], px[1], 1.0])
            Rb_a = _rot(rng.normal(0, 0.3, 3)) @ _rot([np.pi, 0, 0])          # facing camera a, tilted
            tb_a = ray * z - Rb_a @ X.mean(0)
            Ra, Ta = truth["R"][a], truth["T"][a]
            Rb, tb = Ra.T @ Rb_a, Ra.T @ (tb_a - Ta)                          # board → reference camera
            need = (a,) if v % 3 < 2 or C == 1 else (a, a + 1 if a + 1 < C else a - 1)   # a third in an overlap
            if all(_project(X, Rb, tb, truth, k)[1].all() and _scale_ok(X, *_project(X, Rb, tb, truth, k))
                   for k in need):
                break
        for c in range(C):
            u, s = _project(X, Rb, tb, truth, c)
            uv[c, v], seen[c, v] = u + rng.normal(0, NOISE_PX, u.shape), s & _scale_ok(X, u, s)
    return uv, seen


def errors(res, truth) -> dict:
    """Mean errors over the cameras: focal (px), principal point (px), rotation (deg), translation (mm)."""
    cams = list(res.cameras.values())
    f = [np.mean(np.abs(np.diag(c.K)[:2] - np.diag(truth["K"][k])[:2])) for k, c in enumerate(cams)]
    pp = [np.linalg.norm(c.K[:2, 2] - truth["K"][k][:2, 2]) for k, c in enumerate(cams)]
    rot = [np.rad2deg(rotation_angle(c.R, truth["R"][k])) for k, c in enumerate(cams) if k]
    tr = [1e3 * np.linalg.norm(c.T - truth["T"][k]) for k, c in enumerate(cams) if k]
    return dict(focal_px=float(np.mean(f)), pp_px=float(np.mean(pp)), rot_deg=float(np.mean(rot)),
                trans_mm=float(np.mean(tr)))


def fit(X, uv, mask, C: int):
    """``calibrate_rig`` on the corners of ``mask``, or None where it refuses (or leaves a camera out)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            res = calibrate_rig(X, np.where(mask[..., None], uv, np.nan), mask, SIZE)
    except (ValueError, UserWarning):
        return None
    return res if len(res.cameras) == C and res.converged else None


def run_size(C: int, seeds: int) -> list[dict]:
    """Both fits of ``seeds`` rigs of C cameras: one row per (seed, condition), errors or None."""
    X, rows = board(), []
    for seed in range(seeds):
        rng = np.random.default_rng(1000 * C + seed)
        truth = rig_truth(C, rng)
        uv, seen = views(X, truth, 4 * C + 4, rng)
        whole = seen & seen.all(-1, keepdims=True)
        for cond, mask in (("whole boards only", whole), ("every corner", seen)):
            res = fit(X, uv, mask, C)
            rows.append(dict(cameras=C, seed=seed, condition=cond, corners=int(mask.sum()),
                             **(errors(res, truth) if res is not None else {})))
    return rows


def summary(rows: list[dict]) -> list[dict]:
    out = []
    for C in sorted({r["cameras"] for r in rows}):
        both = {r["seed"] for r in rows if r["cameras"] == C and "focal_px" in r}
        both = [s for s in both if all("focal_px" in r for r in rows if r["cameras"] == C and r["seed"] == s)]
        for cond in ("whole boards only", "every corner"):
            mine = [r for r in rows if r["cameras"] == C and r["condition"] == cond]
            ok = [r for r in mine if r["seed"] in both]
            med = {k: float(np.median([r[k] for r in ok])) if ok else None
                   for k in ("focal_px", "pp_px", "rot_deg", "trans_mm")}
            out.append(dict(cameras=C, condition=cond, seeds=len(mine), failed=sum("focal_px" not in r for r in mine),
                            scored=len(ok), corners=float(np.mean([r["corners"] for r in mine])), **med))
    return out


def figure(summ: list[dict], path: Path) -> None:
    import matplotlib.pyplot as plt

    keys = (("focal_px", "focal length error [px]"), ("pp_px", "principal point error [px]"),
            ("rot_deg", "rotation error [deg]"), ("trans_mm", "translation error [mm]"))
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.6))
    for ax, (k, label) in zip(axes, keys):
        for cond, style in (("whole boards only", "o--"), ("every corner", "s-")):
            pts = [(r["cameras"], r[k]) for r in summ if r["condition"] == cond and r[k] is not None]
            if pts:
                ax.plot(*zip(*pts), style, label=cond)
        ax.set_xlabel("cameras")
        ax.set_ylabel(label + " (median)")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle("Synthetic rigs (arc, 30° apart): whole-board views only vs every detected corner, vs truth")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str]) -> None:
    quick = "--quick" in argv
    sizes, seeds = ((2, 4, 8), 4) if quick else ((2, 3, 4, 6, 8), 20)
    d, rows, t0 = out_dir("exp11_rigs"), [], time.process_time()
    for C in sizes:
        rows += run_size(C, seeds)
        print(f"{C} cameras done ({time.process_time() - t0:.0f} s CPU)", flush=True)
    summ = summary(rows)
    (d / "rows.json").write_text(json.dumps(rows, indent=1) + "\n")
    figure(summ, d / "errors.png")
    fmt = {k: ".3g" for k in ("focal_px", "pp_px", "rot_deg", "trans_mm")}
    fmt["corners"] = ".0f"
    (d / "results.md").write_text(
        "# Experiment 11: N-camera rigs, whole-board views vs every corner\n\n" + header(__file__, argv) + "\n\n"
        + (__doc__.split("\n\n")[1]) + "\n\nMedians over the seeds where both fits ran (errors are means over a "
        "rig's cameras); `failed`: fits calibrate_rig refused (a camera with too few whole views, or cameras not "
        "linked by whole views) or that did not converge in 500 iterations (all of these with every corner: a start "
        f"from partial views far from the optimum); {time.process_time() - t0:.0f} s CPU.\n\n"
        + table(summ, fmt=fmt) + "\n![errors](errors.png)\n")
    print((d / "results.md").read_text())


if __name__ == "__main__":
    main(sys.argv[1:])
