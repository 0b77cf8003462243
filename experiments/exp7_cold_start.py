"""Experiment 7 — cold starts on hard problems: does a fit reach the optimum, and is a wrong answer ever
called converged?

An independent generator of hard problems (not tests/fit_scenes.py, not camfit's synth): points are
drawn in the camera frame as pixels and depths (or as rays meeting a tilted plane), then moved to the
world by a random eye pose with the view direction chosen by kind; pixels are made with OpenCV's
cv2.projectPoints, and noise is added.

Pose problems (``camfit.fit_pose_batch``, known intrinsics, no guess), 13 kinds: pitch ±90°, roll
180°, fov 120°, fov 5°, 6–8 points, near-planar, points in one image corner, noise 2 px, planar
board, fov 5° + planar, fov 5° + near-planar, fov 120° + planar, mixed. The optimum of a problem is the
lowest cost found by any method (camfit; OpenCV's SQPNP, ITERATIVE and IPPE (planar), each refined by
solvePnPRefineLM; and solvePnPRefineLM started at the true pose). A fit *reaches the optimum* when its
RMS is within 1 % of the optimum's. OpenCV's rate is SQPNP + solvePnPRefineLM's on the same data.

Stereo rigs (``camfit.fit``: unknown IPD, shared frustum, rig poses; no guess), 8 kinds: 6 points per
eye, near-planar scene, wide fov (110°), narrow fov (8°), a board seen from 3 poses, pitch ±90°,
2 poses of 12 points, mixed hard. A fit reaches the optimum when its RMS is within 1.05× the RMS at the
true parameters (the issue's criterion). OpenCV's rate, where
it can solve the problem (the board kind: cv2.stereoCalibrate with zero distortion, its own start),
is the share whose RMS is within 1.05× of stereoCalibrate started at the truth.

"Wrong and converged": reported converged but not at the optimum. Writes
results/exp7_cold_start/{results.md, rate_per_kind.png, records.json}.

    python experiments/exp7_cold_start.py                # 2080 pose problems, 504 stereo rigs
    python experiments/exp7_cold_start.py --quick        # 260 pose problems, 48 stereo rigs
    python experiments/exp7_cold_start.py --only pose    # one part; the other's section is kept from the last run
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import header, out_dir, progress, table  # noqa: E402

import cv2  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import camfit  # noqa: E402
from camfit.fit._pose import fit_pose_batch  # noqa: E402

SIZE = (640, 480)
W, H = SIZE
F_CV = np.diag([1.0, -1.0, -1.0])


# ------------------------------------------------------------------------------------------- generator

def k_of_fov(fov_deg: float) -> np.ndarray:
    """OpenCV K of a horizontal field of view on W × H, square pixels, principal point near the centre."""
    f = (W / 2) / np.tan(np.radians(fov_deg) / 2)
    return np.array([[f, 0, (W - 1) / 2 + 3.0], [0, f, (H - 1) / 2 - 2.0], [0, 0, 1.0]])


def random_rotation(rng) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return np.asarray(camfit.quat_to_matrix(q))


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def camera_pose(rng, view: str):
    """R_cv (world → OpenCV camera) and the camera centre, for a view kind.

    "any": a uniformly random rotation; "pitch90": the camera looks straight up or down the world's y
    axis (gimbal lock of yaw/pitch/roll); "roll180": upside down about its optical axis.
    """
    if view == "pitch90":
        # OpenCV camera z (optical axis) along world ±y, random rotation about it.
        s = rng.choice([-1.0, 1.0])
        R_wc = np.array([[1, 0, 0], [0, 0, -s], [0, s, 0]]) @ rot_z(rng.uniform(-np.pi, np.pi))
        R_cv = R_wc.T
    elif view == "roll180":
        base = np.asarray(camfit.ypr_to_matrix(rng.uniform(-np.pi, np.pi), rng.uniform(-0.4, 0.4), np.pi))
        R_cv = F_CV @ base.T          # seed eye (R_world_eye = base) → OpenCV camera
    else:
        R_cv = random_rotation(rng)
    centre = rng.normal(size=3) * 2.0
    return R_cv, centre


def pixels_in(rng, n, region: str):
    if region == "corner":     # one image corner: a quarter of the width and height
        return np.column_stack([rng.uniform(0, W / 4, n), rng.uniform(0, H / 4, n)])
    return np.column_stack([rng.uniform(0.03 * W, 0.97 * W, n), rng.uniform(0.03 * H, 0.97 * H, n)])


def points_camera(rng, K, n, shape: str, region: str, depth=4.0):
    """n points in the OpenCV camera frame, all in front and inside the image."""
    uv = pixels_in(rng, n, region)
    rays = np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(n)])
    if shape == "volume":
        d = depth * rng.uniform(0.75, 1.35, n)
        return rays * d[:, None]
    # A plane through (0, 0, depth)-ish, its normal within 60° of the optical axis.
    tilt = rng.uniform(0, np.radians(60))
    az = rng.uniform(-np.pi, np.pi)
    nrm = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)])
    p0 = rays[0] * 0 + np.array([rays[:, 0].mean(), rays[:, 1].mean(), 1.0]) * depth
    t = (p0 @ nrm) / (rays @ nrm)
    P = rays * t[:, None]
    if shape == "near_planar":
        ext = np.linalg.svd(P - P.mean(0), compute_uv=False)[0] / np.sqrt(n)
        P = P + np.outer(rng.normal(size=n) * 0.01 * ext, nrm)
    return P


POSE_KINDS = {
    # name: (fov°, n points (lo, hi), shape, region, view, noise px (lo, hi))
    "pitch ±90°": (60, (10, 20), "volume", "full", "pitch90", (0.5, 2.0)),
    "roll 180°": (60, (10, 20), "volume", "full", "roll180", (0.5, 2.0)),
    "fov 120°": (120, (10, 20), "volume", "full", "any", (0.5, 2.0)),
    "fov 5°": (5, (10, 20), "volume", "full", "any", (0.5, 2.0)),
    "6–8 points": (60, (6, 8), "volume", "full", "any", (0.5, 2.0)),
    "near-planar": (60, (10, 20), "near_planar", "full", "any", (0.5, 2.0)),
    "one corner": (60, (10, 20), "volume", "corner", "any", (0.5, 2.0)),
    "noise 2 px": (60, (10, 20), "volume", "full", "any", (2.0, 2.0)),
    "planar": (60, (6, 20), "planar", "full", "any", (0.5, 2.0)),
    "fov 5° planar": (5, (6, 20), "planar", "full", "any", (0.5, 2.0)),
    "fov 5° near-planar": (5, (6, 20), "near_planar", "full", "any", (0.5, 2.0)),
    "fov 120° planar": (120, (6, 20), "planar", "full", "any", (0.5, 2.0)),
    "mixed hard": (None, (6, 8), None, None, None, (0.5, 2.0)),
}


def pose_problem(rng, kind: str):
    fov, (nlo, nhi), shape, region, view, (slo, shi) = POSE_KINDS[kind]
    if kind == "mixed hard":
        fov = float(rng.choice([5, 10, 120]))
        shape = str(rng.choice(["planar", "near_planar", "volume"]))
        region = str(rng.choice(["full", "corner"]))
        view = str(rng.choice(["pitch90", "roll180", "any"]))
    n = int(rng.choice(sorted({nlo, (nlo + nhi) // 2, nhi})))   # few point counts: few compilations
    K = k_of_fov(fov)
    Pc = points_camera(rng, K, n, shape, region)
    R_cv, centre = camera_pose(rng, view)
    t_cv = -R_cv @ centre
    X = (Pc - t_cv) @ R_cv          # world points: Pc = R_cv X + t_cv
    rvec = cv2.Rodrigues(R_cv)[0]
    uv = cv2.projectPoints(X, rvec, t_cv, K, None)[0][:, 0]
    noise = rng.uniform(slo, shi)
    return dict(X=X, uv=uv + rng.normal(size=uv.shape) * noise, K=K, rvec=rvec[:, 0], tvec=t_cv,
                planar=shape == "planar", noise=noise)


def _cv_cost(X, uv, K, rvec, tvec):
    p = cv2.projectPoints(X, np.asarray(rvec, np.float64), np.asarray(tvec, np.float64), K, None)[0][:, 0]
    c = float(np.sum((p - uv) ** 2))
    return c if np.isfinite(c) else np.inf


def _cv_refine(X, uv, K, rvec, tvec):
    r, t = cv2.solvePnPRefineLM(X, uv, K, None, np.asarray(rvec, np.float64).reshape(3, 1).copy(),
                                np.asarray(tvec, np.float64).reshape(3, 1).copy(),
                                criteria=(cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 200, 1e-12))
    return r[:, 0], t[:, 0]


def opencv_pose(X, uv, K, flag):
    try:
        ok, r, t = cv2.solvePnP(X, uv, K, None, flags=flag)
    except cv2.error:
        return np.inf
    if not ok:
        return np.inf
    r, t = _cv_refine(X, uv, K, r, t)
    return _cv_cost(X, uv, K, r, t)


def run_pose(n_per_kind: int, seed: int = 7):
    rng = np.random.default_rng(seed)
    rows, records = [], []
    for kind in POSE_KINDS:
        probs = [pose_problem(rng, kind) for _ in range(n_per_kind)]
        by_n: dict[int, list[int]] = {}
        for i, p in enumerate(probs):
            by_n.setdefault(len(p["X"]), []).append(i)
        rms = np.zeros(n_per_kind)
        conv = np.zeros(n_per_kind, bool)
        for n, idx in by_n.items():
            X = np.stack([probs[i]["X"] for i in idx])
            uv = np.stack([probs[i]["uv"] for i in idx])
            K = np.stack([probs[i]["K"] for i in idx])
            r = fit_pose_batch(jnp.asarray(X), jnp.asarray(uv), jnp.asarray(K))
            rms[idx] = np.asarray(r.rms_px)
            conv[idx] = np.asarray(r.converged)
            rv, tv = np.asarray(r.rvec), np.asarray(r.tvec)
            for j, i in enumerate(idx):
                probs[i]["camfit_cost"] = _cv_cost(probs[i]["X"], probs[i]["uv"], probs[i]["K"], rv[j], tv[j])
        for i, p in enumerate(probs):
            X, uv, K = p["X"], p["uv"], p["K"]
            n = len(X)
            c_sq = opencv_pose(X, uv, K, cv2.SOLVEPNP_SQPNP)
            c_it = opencv_pose(X, uv, K, cv2.SOLVEPNP_ITERATIVE) if (n >= 6 or p["planar"]) else np.inf
            c_ip = opencv_pose(X, uv, K, cv2.SOLVEPNP_IPPE) if p["planar"] else np.inf
            c_tr = _cv_cost(X, uv, K, *_cv_refine(X, uv, K, p["rvec"], p["tvec"]))
            best = min(c_sq, c_it, c_ip, c_tr, p["camfit_cost"])
            ref = np.sqrt(best / n)
            ok = rms[i] <= 1.01 * ref + 1e-9
            cv_ok = np.sqrt(c_sq / n) <= 1.01 * ref + 1e-9
            records.append(dict(kind=kind, ok=bool(ok), converged=bool(conv[i]), cv_ok=bool(cv_ok),
                                rms=float(rms[i]), ref=float(ref)))
        rec = [r for r in records if r["kind"] == kind]
        rows.append(dict(kind=kind, problems=len(rec), camfit=np.mean([r["ok"] for r in rec]),
                         opencv=np.mean([r["cv_ok"] for r in rec]),
                         not_converged=sum(not r["converged"] for r in rec),
                         wrong_converged=sum(r["converged"] and not r["ok"] for r in rec)))
        progress(f"pose {kind}: {rows[-1]}")
    return rows, records


# ------------------------------------------------------------------------------------------- stereo

STEREO_KINDS = {
    # name: (fov°, points, shape, poses, view, noise (lo, hi))
    "6 points per eye": (70, 6, "volume", 1, "any", (0.3, 1.0)),
    "near-planar scene": (70, 16, "near_planar", 1, "any", (0.3, 1.0)),
    "wide fov 110°": (110, 16, "volume", 1, "any", (0.3, 1.0)),
    "narrow fov 8°": (8, 16, "volume", 1, "any", (0.3, 1.0)),
    "board, 3 poses": (70, 20, "planar", 3, "any", (0.3, 1.0)),
    "pitch ±90°": (70, 16, "volume", 1, "pitch90", (0.3, 1.0)),
    "2 poses, 12 points": (70, 12, "volume", 2, "any", (0.3, 1.0)),
    "mixed hard": (None, 8, None, 1, None, (0.3, 1.0)),
}


def stereo_rig(rng, kind: str):
    """Observations (list of dicts), points, truth (ipd, K, rig poses) of one stereo rig."""
    fov, n, shape, n_poses, view, (slo, shi) = STEREO_KINDS[kind]
    if kind == "mixed hard":
        fov = float(rng.choice([8, 70, 110]))
        shape = str(rng.choice(["volume", "near_planar"]))
        view = str(rng.choice(["pitch90", "roll180", "any"]))
    K = k_of_fov(fov)
    K[0, 2] += rng.uniform(-15, 15)
    K[1, 2] += rng.uniform(-15, 15)
    ipd = rng.uniform(0.055, 0.075)
    depth = 2.0 if fov >= 20 else 8.0
    noise = rng.uniform(slo, shi)
    for _ in range(100):
        # The target in the left camera's frame of pose 0, then every pose looks at it from elsewhere.
        Pc = points_camera(rng, K, n, shape, "full", depth=depth)
        R_cv, centre = camera_pose(rng, view)
        t_cv = -R_cv @ centre
        X = (Pc - t_cv) @ R_cv
        poses = [(R_cv, t_cv)]
        for _ in range(n_poses - 1):
            Rd = np.asarray(camfit.rotvec_to_matrix(rng.normal(size=3) * 0.25))
            c0 = X.mean(0)
            R2 = Rd @ R_cv
            # keep the target's centroid at the same camera-frame place
            t2 = (R_cv @ c0 + t_cv) - R2 @ c0
            poses.append((R2, t2))
        obs, fine = [], True
        for k, (R, t) in enumerate(poses):
            for eye, sx in (("left", 0.0), ("right", -ipd)):
                # The right camera sits ipd to the right of the left: p_right = p_left − (ipd, 0, 0).
                tt = t + np.array([sx, 0, 0])
                p = X @ R.T + tt
                uv = cv2.projectPoints(X, cv2.Rodrigues(R)[0], tt, K, None)[0][:, 0]
                if np.any(p[:, 2] <= 0.05) or np.any(uv < 0) or np.any(uv[:, 0] > W - 1) or np.any(uv[:, 1] > H - 1):
                    fine = False
                uv = uv + rng.normal(size=uv.shape) * noise
                obs.append(dict(eye=eye, rig_pose=k, point_index=list(range(n)), pixels=uv.tolist()))
        if fine:
            return dict(obs=obs, X=X, K=K, ipd=ipd, poses=poses, planar=shape == "planar", noise=noise)
    raise RuntimeError(f"could not place a rig of kind {kind!r}")


def _rms_at_truth(rig):
    """RMS at the true parameters (pixels from cv2.projectPoints of the true cameras)."""
    K = rig["K"]
    res_pix = []
    for ob in rig["obs"]:
        R, t = rig["poses"][ob["rig_pose"]]
        tt = t + (np.array([-rig["ipd"], 0, 0]) if ob["eye"] == "right" else 0)
        uv = cv2.projectPoints(rig["X"], cv2.Rodrigues(R)[0], tt, K, None)[0][:, 0]
        res_pix.append(uv - np.asarray(ob["pixels"]))
    r = np.concatenate(res_pix)
    return float(np.sqrt(np.mean(np.sum(r ** 2, -1))))


def run_stereo(n_per_kind: int, seed: int = 11):
    rng = np.random.default_rng(seed)
    rows, records = [], []
    for kind in STEREO_KINDS:
        t0 = time.perf_counter()
        for i in range(n_per_kind):
            rig = stereo_rig(rng, kind)
            truth_rms = _rms_at_truth(rig)
            cv_ok = opencv_stereo_ok(rig) if rig["planar"] else None
            try:
                res = camfit.fit(camfit.make_problem(rig["X"], rig["obs"], SIZE), camfit.FitModel())
            except ValueError as err:   # refused by name: not at the optimum, and not called converged
                records.append(dict(kind=kind, ok=False, converged=False, cv_ok=cv_ok, rms=float("nan"),
                                    truth=truth_rms, start=f"refused: {err}"))
                continue
            ok = res.rms_px <= 1.05 * truth_rms
            records.append(dict(kind=kind, ok=bool(ok), converged=bool(res.converged), cv_ok=cv_ok,
                                rms=float(res.rms_px), truth=truth_rms, start=res.start))
        rec = [r for r in records if r["kind"] == kind]
        cv = [r["cv_ok"] for r in rec if r["cv_ok"] is not None]
        rows.append(dict(kind=kind, rigs=len(rec), camfit=np.mean([r["ok"] for r in rec]),
                         opencv=np.mean(cv) if cv else None,
                         not_converged=sum(not r["converged"] for r in rec),
                         wrong_converged=sum(r["converged"] and not r["ok"] for r in rec),
                         seconds=time.perf_counter() - t0))
        progress(f"stereo {kind}: {rows[-1]}")
    return rows, records


def opencv_stereo_ok(rig) -> bool:
    """cv2.stereoCalibrate (zero distortion, its own start) within 1.05× of its run started at the truth."""
    X = rig["X"].astype(np.float32)
    # stereoCalibrate wants the board in its own plane z = 0.
    c = X.mean(0)
    _, _, Vt = np.linalg.svd(X - c)
    Xb = ((X - c) @ Vt.T).astype(np.float32)
    Xb[:, 2] = 0
    objs = [Xb] * len(rig["poses"])
    L = [np.asarray(o["pixels"], np.float32) for o in rig["obs"] if o["eye"] == "left"]
    R = [np.asarray(o["pixels"], np.float32) for o in rig["obs"] if o["eye"] == "right"]
    flags = (cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
             | cv2.CALIB_SAME_FOCAL_LENGTH)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 200, 1e-12)
    try:
        own = cv2.stereoCalibrate(objs, L, R, None, None, None, None, SIZE, flags=flags, criteria=crit)[0]
    except cv2.error:
        return False
    K = rig["K"]
    z = np.zeros(5)
    try:
        ref = cv2.stereoCalibrate(objs, L, R, K.copy(), z.copy(), K.copy(), z.copy(), SIZE,
                                  flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS, criteria=crit)[0]
    except cv2.error:
        return False
    return bool(own <= 1.05 * ref)


# ------------------------------------------------------------------------------------------- main

def figure(pose_rows, stereo_rows, path):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 5.5), gridspec_kw=dict(width_ratios=[13, 8]))
    for ax, rows, title in ((axes[0], pose_rows, "pose problems (fit_pose_batch)"),
                            (axes[1], stereo_rows, "stereo rigs (camfit.fit)")):
        names = [r["kind"] for r in rows]
        x = np.arange(len(rows))
        ax.bar(x - 0.2, [100 * r["camfit"] for r in rows], 0.4, label="camfit")
        ax.bar(x + 0.2, [100 * r["opencv"] if r["opencv"] is not None else 0 for r in rows], 0.4,
               label="OpenCV")
        for xi, r in zip(x, rows):
            if r["opencv"] is None:
                ax.text(xi + 0.2, 81, "n/a", ha="center", fontsize=7, rotation=90)
            if r["wrong_converged"]:
                ax.text(xi - 0.2, 101, str(r["wrong_converged"]), ha="center", color="red", fontsize=8)
        for xi, r in zip(x, rows):
            ax.text(xi - 0.2, min(100 * r["camfit"], 99.6) - 0.6, f"{100 * r['camfit']:.1f}", ha="center",
                    va="top", fontsize=6, rotation=90, color="white")
        ax.set_xticks(x, names, rotation=60, ha="right", fontsize=8)
        ax.set_ylim(80, 101.5)
        target = 99.5 if rows is pose_rows else 99
        ax.axhline(target, color="k", lw=0.6, ls="--")
        ax.set_ylabel("reach the optimum (%)  [axis from 80 %; dashed: the target]")
        ax.set_title(title)
        ax.legend(loc="lower left", fontsize=8)
    fig.suptitle("Cold starts on hard problems (experiment 7); a red number above a bar: wrong answers reported "
                 "converged", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _kept_part(out: Path, part: str):
    """The rows, records and "Made by" line of ``part`` ("pose" or "stereo") from the last run's files in
    ``out`` (``--only`` reruns the other part and keeps this one as it is)."""
    old = json.loads((out / "records.json").read_text())
    made_by = old.get(f"{part}_made_by")
    if made_by is None:   # files written before the line was kept in records.json: the results' own line
        made_by = next(line for line in (out / "results.md").read_text().splitlines() if line.startswith("Made by"))
    return old[f"{part}_rows"], old[part], made_by


def main(argv):
    quick = "--quick" in argv
    only = argv[argv.index("--only") + 1] if "--only" in argv else None
    if only not in (None, "pose", "stereo"):
        raise SystemExit(f"--only takes pose or stereo, got {only!r}")
    n_pose = 20 if quick else 160
    n_stereo = 6 if quick else 63
    out = out_dir("exp7_cold_start" + ("_quick" if quick else ""))
    made_by = header(__file__, argv)
    t0 = time.perf_counter()
    if only == "stereo":
        pose_rows, pose_rec, pose_made_by = _kept_part(out, "pose")
    else:
        (pose_rows, pose_rec), pose_made_by = run_pose(n_pose), made_by
    t1 = time.perf_counter()
    if only == "pose":
        stereo_rows, stereo_rec, stereo_made_by = _kept_part(out, "stereo")
    else:
        (stereo_rows, stereo_rec), stereo_made_by = run_stereo(n_stereo), made_by
    t2 = time.perf_counter()
    (out / "records.json").write_text(json.dumps(dict(pose_rows=pose_rows, stereo_rows=stereo_rows,
                                                      pose=pose_rec, stereo=stereo_rec, pose_made_by=pose_made_by,
                                                      stereo_made_by=stereo_made_by), default=float))
    figure(pose_rows, stereo_rows, out / "rate_per_kind.png")
    n_p, n_s = len(pose_rec), len(stereo_rec)
    ok_p = sum(r["ok"] for r in pose_rec)
    ok_s = sum(r["ok"] for r in stereo_rec)
    wc_p = sum(r["converged"] and not r["ok"] for r in pose_rec)
    wc_s = sum(r["converged"] and not r["ok"] for r in stereo_rec)
    cvp = [r["cv_ok"] for r in pose_rec]
    cvs = [r["cv_ok"] for r in stereo_rec if r["cv_ok"] is not None]
    pct = lambda v: f"{100 * v:.2f} %"  # noqa: E731
    secs_p = "" if only == "stereo" else f" ({t1 - t0:.0f} s with the OpenCV references)"
    secs_s = "" if only == "pose" else f" ({t2 - t1:.0f} s)"
    kept = [] if only is None else [
        f"Only the {only} part was run (the line above); the {'stereo' if only == 'pose' else 'pose'} section is "
        f"kept from an earlier run: {stereo_made_by if only == 'pose' else pose_made_by}", ""]
    text = [
        "# Experiment 7 — cold starts on hard problems", "", made_by, "", *kept,
        __doc__.split("\n\n", 1)[1].split("\n    python")[0], "",
        "## Summary", "",
        f"- pose problems: **{ok_p}/{n_p} = {pct(ok_p / n_p)}** reach the optimum (OpenCV SQPNP + LM: "
        f"{pct(np.mean(cvp))}); wrong answers reported converged: **{wc_p}**; not converged: "
        f"{sum(not r['converged'] for r in pose_rec)}{secs_p}.",
        f"- stereo rigs: **{ok_s}/{n_s} = {pct(ok_s / n_s)}** reach the optimum (OpenCV stereoCalibrate on "
        f"the board kind: {pct(np.mean(cvs)) if cvs else 'n/a'}); wrong answers reported converged: "
        f"**{wc_s}**; not converged: {sum(not r['converged'] for r in stereo_rec)}{secs_s}.", "",
        "## Pose problems", "",
        table(pose_rows, fmt=dict(camfit=pct, opencv=pct)), "",
        "## Stereo rigs", "",
        table(stereo_rows, fmt=dict(camfit=pct, opencv=lambda v: pct(v), seconds=".0f")), "",
        "Which start won (stereo; `FitResult.start`; more starts are tried only where the linear start's "
        "result is doubtful):", "",
    ]
    starts: dict[str, int] = {}
    for r in stereo_rec:
        key = r["start"]
        starts[key] = starts.get(key, 0) + 1
    text += [f"- {v} × {k}" for k, v in sorted(starts.items(), key=lambda kv: -kv[1])]
    bad = [r for r in pose_rec + stereo_rec if r["converged"] and not r["ok"]]
    if bad:
        text += ["", "Wrong answers reported converged:", ""]
        text += [f"- {r['kind']}: RMS {r['rms']:.4g} px, optimum {r.get('ref', r.get('truth')):.4g} px" for r in bad]
    text += ["", "![rate per kind](rate_per_kind.png)", ""]
    (out / "results.md").write_text("\n".join(text))
    print("\n".join(text))


if __name__ == "__main__":
    main(sys.argv[1:])
