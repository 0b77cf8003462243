"""Experiment 4 — solvers side by side: optimistix LM / GN / Dogleg, jaxopt LM / GN, and OpenCV.

Three problems, each drawn afresh for every trial by data_synth, all solved
from the same pixels:

- **pnp**: one camera, known intrinsics, 30 points: the pose (6 unknowns).
  OpenCV: ``cv2.solvePnP`` (SOLVEPNP_ITERATIVE, and SOLVEPNP_SQPNP).
- **calib**: one camera, a 6×9 chessboard in 10 views: intrinsics (zero skew,
  zero distortion) and 10 poses (64 unknowns). OpenCV: ``cv2.calibrateCamera``
  with CALIB_FIX_K1…K6 | CALIB_ZERO_TANGENT_DIST.
- **stereo**: a headset (mirrored per-eye frusta), the board in 10 views:
  both eyes' intrinsics, the free right-from-left R, T, and the poses
  (camfit model ``stereo="free"``, ``frustum="per_eye"``). OpenCV:
  ``calibrateCamera`` per eye (the start), then ``cv2.stereoCalibrate`` with
  CALIB_USE_INTRINSIC_GUESS and distortion fixed to zero.

camfit runs ``camfit.fit`` with no initial guess (its linear start) and each
solver; OpenCV runs with its default termination criteria. Times are wall
clock per problem on this machine, camfit's after a first call that compiles
(reported apart), and include camfit's covariance/identifiability report.

    python experiments/exp4_solvers.py [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time

import _common
import cv2
import numpy as np

import camfit
import data_synth

SOLVERS = list(camfit.SOLVERS)
ZERO_DIST = (cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_FIX_K4 | cv2.CALIB_FIX_K5
             | cv2.CALIB_FIX_K6 | cv2.CALIB_ZERO_TANGENT_DIST)
W_PNP, H_PNP = 1280, 960
N_PNP = 30
SIGMA = 0.5
N_VIEWS = 10
FAIL = {"pnp": "rotation error > 1°", "calib": "|fx error| > 2 %", "stereo": "baseline error > 5 mm"}


# ----------------------------------------------------------------------------- problems

def pnp_problems(n, seed0=100):
    """Mono pose problems with one fixed camera (so one fitter model, one compile)."""
    frustum = data_synth.camera_frustum(np.random.default_rng(seed0))
    tans = frustum[:4] / -frustum[4]
    K = np.asarray(camfit.frustum_to_intrinsics(frustum, (W_PNP, H_PNP)))
    out = []
    for s in range(n):
        rng = np.random.default_rng(seed0 + 1 + s)
        pose = data_synth.random_rig_pose(rng)
        pts = data_synth.random_points(rng, N_PNP, 0.9 * tans, (1.0, 5.0), pose.T_world_eye)
        pr = camfit.project(pts, pose.T_eye_world, frustum, (W_PNP, H_PNP))
        pix = np.asarray(pr.pixels) + rng.normal(0, SIGMA, (N_PNP, 2))
        out.append(dict(points=pts, pixels=pix, K=K, R=pose.R_world_eye, e=pose.position, tans=tans,
                        problem=camfit.make_problem(pts, [dict(eye="mono", rig_pose=0, point_index=list(range(N_PNP)),
                                                               pixels=pix)], (W_PNP, H_PNP))))
    fixed = {f"frustum.mono.{k}": float(v) for k, v in zip(("tan_left", "tan_right", "tan_down", "tan_up"), tans)}
    return out, camfit.FitModel(fixed=fixed)


def board_problems(n, eyes, seed0):
    """Board sequences with every corner seen in every image (one structure, one compile per solver)."""
    out, seed = [], seed0
    while len(out) < n:
        ds = data_synth.generate("calibration-board", seed, n_poses=N_VIEWS, eyes=eyes, pixel_sigma=SIGMA,
                                 stereo="free")
        seed += 1
        rows, cols = ds.truth["scene"]["rows"], ds.truth["scene"]["cols"]
        if len(ds.pixels) != rows * cols * len(ds.problem["observations"]):
            continue
        out.append(ds)
    return out, seed


def board_frame_points(ds):
    sc = ds.truth["scene"]
    return data_synth.chessboard_corners(sc["rows"], sc["cols"], sc["square"]).astype(np.float64)


# ----------------------------------------------------------------------------- errors

def rot_err_deg(R_a, R_b):
    return float(np.degrees(np.linalg.norm(np.asarray(camfit.matrix_to_rotvec(R_a.T @ R_b)))))


def pnp_errors(trial, R_world_eye, e):
    return dict(rot=rot_err_deg(R_world_eye, trial["R"]), pos=1e3 * float(np.linalg.norm(e - trial["e"])))


def camfit_pose(d):
    p = d["rig_poses"][0]
    return np.asarray(camfit.quat_to_matrix(np.array(p["quaternion_wxyz"]))), np.array(p["position"])


def cv_pose_to_eye(rvec, tvec):
    """World → OpenCV camera (rvec, tvec) → (R_world_eye, eye centre) in camfit's axes."""
    R_cv = np.asarray(camfit.rotvec_to_matrix(np.asarray(rvec, float).ravel()))
    R_eye_world = np.diag([1.0, -1, -1]) @ R_cv
    return R_eye_world.T, -R_cv.T @ np.asarray(tvec, float).ravel()


def calib_errors(K, K_true):
    return dict(fx=float(K[0][0] - K_true[0][0]), fy=float(K[1][1] - K_true[1][1]),
                cx=float(K[0][2] - K_true[0][2]), cy=float(K[1][2] - K_true[1][2]),
                fx_rel=float(abs(K[0][0] - K_true[0][0]) / K_true[0][0]))


def stereo_errors(R, T, Kl, Kr, truth):
    Rt = np.asarray(truth["stereo_opencv"]["R"])
    Tt = np.asarray(truth["stereo_opencv"]["T"])
    e = calib_errors(Kl, truth["eyes"]["left"]["opencv"]["K"])
    er = calib_errors(Kr, truth["eyes"]["right"]["opencv"]["K"])
    return dict(baseline=1e3 * float(abs(np.linalg.norm(T) - np.linalg.norm(Tt))),
                T=1e3 * float(np.linalg.norm(np.ravel(T) - Tt)), R=rot_err_deg(np.asarray(R), Rt),
                fx=max(abs(e["fx"]), abs(er["fx"])), fx_rel=max(e["fx_rel"], er["fx_rel"]))


# ----------------------------------------------------------------------------- runners

def run_camfit(kind, trials, model, solver):
    recs = []
    t_compile = None
    for i, tr in enumerate(trials):
        prob = tr["problem"] if kind == "pnp" else tr.fit_problem()[0]
        t = time.perf_counter()
        res = camfit.fit(prob, model, solver=solver)
        d = camfit.result_to_dict(res)
        dt = time.perf_counter() - t
        if i == 0:   # the first call compiles; time it again warm
            t_compile = dt
            t = time.perf_counter()
            res = camfit.fit(prob, model, solver=solver)
            d = camfit.result_to_dict(res)
            dt = time.perf_counter() - t
        if kind == "pnp":
            err = pnp_errors(tr, *camfit_pose(d))
        elif kind == "calib":
            err = calib_errors(d["eyes"]["mono"]["opencv"]["K"], tr.truth["eyes"]["mono"]["opencv"]["K"])
        else:
            err = stereo_errors(d["stereo_opencv"]["R"], d["stereo_opencv"]["T"], d["eyes"]["left"]["opencv"]["K"],
                                d["eyes"]["right"]["opencv"]["K"], tr.truth)
        recs.append(dict(ok=res.converged, iters=res.iterations, seconds=dt, rms=res.rms_px, **err))
    return recs, t_compile


def run_opencv(kind, trials, method):
    recs = []
    for tr in trials:
        if kind == "pnp":
            flag = {"solvePnP ITERATIVE": cv2.SOLVEPNP_ITERATIVE, "solvePnP SQPNP": cv2.SOLVEPNP_SQPNP}[method]
            t = time.perf_counter()
            ok, rvec, tvec = cv2.solvePnP(tr["points"], tr["pixels"], tr["K"], None, flags=flag)
            dt = time.perf_counter() - t
            uv, _ = cv2.projectPoints(tr["points"], rvec, tvec, tr["K"], None)
            rms = float(np.sqrt(np.mean(np.sum((uv[:, 0] - tr["pixels"]) ** 2, 1))))
            recs.append(dict(ok=bool(ok), iters=None, seconds=dt, rms=rms,
                             **pnp_errors(tr, *cv_pose_to_eye(rvec, tvec))))
            continue
        objp = board_frame_points(tr)
        W, H = tr.image_size
        ims = {e: [] for e in ("left", "right", "mono")}
        for ob in tr.problem["observations"]:
            ims[ob["eye"]].append(np.asarray(ob["pixels"], np.float64).reshape(-1, 1, 2))
        if kind == "calib":
            t = time.perf_counter()
            rms, K, *_ = cv2.calibrateCamera([objp] * len(ims["mono"]), ims["mono"], (W, H), None, None,
                                             flags=ZERO_DIST)
            dt = time.perf_counter() - t
            recs.append(dict(ok=True, iters=None, seconds=dt, rms=float(rms),
                             **calib_errors(K, tr.truth["eyes"]["mono"]["opencv"]["K"])))
        else:
            n = len(ims["left"])
            t = time.perf_counter()
            _, Kl, Dl, *_ = cv2.calibrateCamera([objp] * n, ims["left"], (W, H), None, None, flags=ZERO_DIST)
            _, Kr, Dr, *_ = cv2.calibrateCamera([objp] * n, ims["right"], (W, H), None, None, flags=ZERO_DIST)
            out = cv2.stereoCalibrate([objp] * n, ims["left"], ims["right"], Kl, Dl, Kr, Dr, (W, H),
                                      flags=cv2.CALIB_USE_INTRINSIC_GUESS | ZERO_DIST)
            dt = time.perf_counter() - t
            rms, K1, _, K2, _, R, T = out[:7]
            recs.append(dict(ok=True, iters=None, seconds=dt, rms=float(rms),
                             **stereo_errors(R, T, K1, K2, tr.truth)))
    return recs


def failed(kind, r):
    if not r["ok"] or not np.isfinite(r["rms"]):
        return True
    if kind == "pnp":
        return r["rot"] > 1.0
    if kind == "calib":
        return r["fx_rel"] > 0.02
    return r["baseline"] > 5.0


def summarise(kind, method, recs, t_compile):
    fails = [failed(kind, r) for r in recs]
    good = [r for r, f in zip(recs, fails) if not f] or recs
    med = lambda k: float(np.median([abs(r[k]) for r in good]))  # noqa: E731
    row = {"problem": kind, "method": method, "trials": len(recs), "failures": int(sum(fails)),
           "not converged": int(sum(not r["ok"] for r in recs)),
           "median RMS (px)": float(np.median([r["rms"] for r in recs])),
           "median iters": None if recs[0]["iters"] is None else float(np.median([r["iters"] for r in recs])),
           "median ms": 1e3 * float(np.median([r["seconds"] for r in recs])),
           "compile s": t_compile}
    if kind == "pnp":
        row.update({"median rot err (deg)": med("rot"), "median pos err (mm)": med("pos")})
    elif kind == "calib":
        row.update({"median |fx err| (px)": med("fx"), "median |cx err| (px)": med("cx")})
    else:
        row.update({"median baseline err (mm)": med("baseline"), "median R err (deg)": med("R"),
                    "median max |fx err| (px)": med("fx")})
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="4 trials per problem instead of 20")
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    n = 4 if args.quick else 20
    d = _common.out_dir("exp4_solvers")
    t0 = time.perf_counter()
    pnp, pnp_model = pnp_problems(n)
    calib, nxt = board_problems(n, "mono", 200)
    stereo, _ = board_problems(n, "stereo", nxt + 100)
    problems = {"pnp": (pnp, pnp_model, ["solvePnP ITERATIVE", "solvePnP SQPNP"]),
                "calib": (calib, camfit.FitModel(), ["calibrateCamera"]),
                "stereo": (stereo, camfit.FitModel(stereo="free", frustum="per_eye"),
                           ["calibrateCamera ×2 + stereoCalibrate"])}
    rows, raw = [], {}
    for kind, (trials, model, cv_methods) in problems.items():
        for s in SOLVERS:
            _common.progress(f"exp4: {kind} × camfit {s} ({len(trials)} trials) …")
            recs, tc = run_camfit(kind, trials, model, s)
            rows.append(summarise(kind, f"camfit {s}", recs, tc))
            raw[(kind, s)] = recs
        for m in cv_methods:
            recs = run_opencv(kind, trials, m)
            rows.append(summarise(kind, f"OpenCV {m}", recs, None))
            raw[(kind, m)] = recs
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(2, 3, figsize=(17, 8))
    keys = {"pnp": ("rot", "rotation error (deg)"), "calib": ("fx", "|fx error| (px)"),
            "stereo": ("baseline", "baseline error (mm)")}
    for j, kind in enumerate(problems):
        methods = [m for (k, m) in raw if k == kind]
        labels = [m.replace("optimistix.", "optx ").replace("levenberg_marquardt", "LM")
                  .replace("gauss_newton", "GN").replace("jaxopt.", "jaxopt ").replace(" + stereoCalibrate", "+stereo")
                  for m in methods]
        k, lab = keys[kind]
        data = [[max(abs(r[k]), 1e-12) for r in raw[(kind, m)]] for m in methods]
        axs[0, j].boxplot(data, showfliers=True)
        axs[0, j].set_yscale("log")
        axs[0, j].set_title(f"{kind}: accuracy")
        axs[0, j].set_ylabel(lab)
        tms = [[1e3 * r["seconds"] for r in raw[(kind, m)]] for m in methods]
        axs[1, j].boxplot(tms, showfliers=True)
        axs[1, j].set_yscale("log")
        axs[1, j].set_title(f"{kind}: wall time per problem (camfit warm)")
        axs[1, j].set_ylabel("ms")
        for ax in (axs[0, j], axs[1, j]):
            ax.set_xticks(range(1, len(labels) + 1))
            ax.set_xticklabels(labels, rotation=35, ha="right", fontsize=8)
            ax.grid(alpha=0.3, which="both", axis="y")
    fig.tight_layout()
    fig.savefig(d / "solvers.png", dpi=110)
    plt.close(fig)
    text = (f"{n} trials per problem, pixel noise σ = {SIGMA} px, drawn by data_synth (pnp: {N_PNP} points 1–5 m "
            f"away from a {W_PNP}×{H_PNP} camera at a random pose; calib/stereo: `calibration-board` with "
            f"{N_VIEWS} views, only sequences where every corner is seen in every image). "
            "Failure: not converged, or " + "; ".join(f"{k}: {v}" for k, v in FAIL.items()) + ". "
            "Errors are medians over the non-failed trials. camfit's times are warm (`camfit.fit` + "
            "`result_to_dict`, which includes the linear start, the solve and the covariance report); 'compile s' "
            "is its first call. OpenCV reports no iteration count. Both run on the same 2 shared CPU cores, so "
            "times are only comparable within this table.")
    out_rows = {}
    for r in rows:
        out_rows.setdefault(r["problem"], []).append(r)
    sections = [("Setup", text)]
    for kind, rr in out_rows.items():
        cols = list(rr[0])
        sections.append((kind, _common.table(rr, cols, {c: ".3g" for c in cols if c not in ("problem", "method")})))
    sections.append(("Figure", "![solvers](solvers.png)"))
    _common.write_markdown(d, "Experiment 4: solvers side by side", _common.header(__file__, argv), sections)
    _common.progress(f"exp4 done in {time.perf_counter() - t0:.0f} s → {d}")


if __name__ == "__main__":
    main()
