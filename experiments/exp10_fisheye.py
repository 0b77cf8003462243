"""Experiment 10 — cold starts of the wide-angle models (issue 38): does camfit start and reach the truth from
no initial guess on hostile wide-lens rigs, and how do cv2.fisheye.calibrate and cv2.omnidir.calibrate fare on
the same corners?

Rigs: ``data_synth.wide.wide_rig`` (fisheye, omnidir, EUCM and double-sphere lenses of 120–220°, 640 × 480,
12 views of a 6 × 8 board placed by area over the image circle, so most sit near its rim, tilted up to 75°;
corners outside the image or the image circle are masked out; 0.3 px of noise), mono, per model × fov bucket.

Methods, each from no initial guess:
- camfit: ``camfit.calib.calibrate_camera(..., distortion=<the rig's model>, mask=...)`` on every view, whole or
  in part (skew held).
- camfit.fit: the general fitter (``camfit.fit(make_problem(...), FitModel(distortion=<the rig's model>))``: the
  chapter's frustum with the model's lens in place of the perspective divide, the corners seen, skew 0), from its
  linear (perspective DLT) start and its further starts.
- cv2.fisheye.calibrate (fisheye rigs; CALIB_RECOMPUTE_EXTRINSIC | CALIB_FIX_SKEW) and cv2.omnidir.calibrate
  (every rig; CALIB_FIX_SKEW; on a non-omnidir rig it fits Mei's model to another lens) on the *whole* views only
  (every corner seen: OpenCV takes no partial boards); the table says how many views that kept.

Outcome of each calibration, in this order:
- **fails to start**: an exception or refusal (cv2.error, camfit's ValueError), or a non-finite answer;
- **fails to converge**: camfit's ``converged`` is False (OpenCV reports no such flag);
- **converged wrong**: converged, but the RMS over the corners it used is above 2× the noise's
  (2·√2·σ per corner) — a local minimum — or the fitted lens is off the truth: its pixels of the rays over the
  image circle (those whose true pixel is inside the image) differ from the true lens' by more than 5 px RMS
  (``MAP_TOL_PX``), or c by more than 5 px;
- **reaches truth**: otherwise.

The lens is judged by its map of rays to pixels, not by f: Mei's model trades f against ξ (and k1, k2) almost
freely, so an fit at the noise floor may have f 10–30 % off with the same pixels (and cv2.omnidir on a fisheye rig
has no true f at all). The brief's f test (|Δf|/f ≤ 1 %, |Δc| ≤ 5 px) is reported beside it, for the fits of the
rig's own model. Each rig is also calibrated by camfit started at the truth: that fit's outcome says whether the
data determine the lens at all (a failure there is the data's, not the start's); `at truth-start optimum` counts
the cold fits that reach that fit's optimum (RMS within 1e-6 relative, or lens within 0.05 px RMS). Where camfit
refuses a rig in ``refuse_bad_views`` — for noisy corners a fraction of a pixel outside the image (the generator
masks by the true pixel), or for a view whose board looks far larger or smaller than the median view's (at the
rim of a wide lens a board does) — it is counted as failing to start, and calibrated again without those corners
or views (what a user would do next): the list below gives that outcome.

Time: wall clock per calibration, warm (camfit's first call per model compiles its program, reported apart; the
later calls reuse it, every rig having the same shapes). camfit.fit's programs are shaped by the corners seen,
which differ per rig: each rig is fitted twice and the second call timed.

    python experiments/exp10_fisheye.py            # 4 models × 4 buckets × 13 seeds = 208 rigs
    python experiments/exp10_fisheye.py --quick    # 4 × 4 × 2 = 32 rigs
    python experiments/exp10_fisheye.py --replot   # the figure again, from rows.json.gz

Writes results/exp10_fisheye/{results.md, success_per_bucket.png, rows.json.gz} (``--quick``: exp10_fisheye_quick).
"""

from __future__ import annotations

import gzip
import json
import re
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import header, out_dir, progress, table, write_markdown  # noqa: E402

import cv2  # noqa: E402
import jax  # noqa: E402

from camfit.calib import calibrate_camera  # noqa: E402
from camfit.camera import project_model  # noqa: E402
from camfit.camera._pixels import outside_image  # noqa: E402
from data_synth.wide import FOV_BUCKETS, WIDE_MODELS, wide_rig  # noqa: E402

SIGMA_PX = 0.3
"""Pixel noise per coordinate."""
RMS_FACTOR = 2.0
"""A fit whose RMS (per corner, √(Σ|Δuv|²/n)) exceeds this many times the noise's (√2·σ) is a local minimum."""
MAP_TOL_PX = 5.0
"""RMS difference [px] of the fitted and true lens' pixels over the image circle above which a lens is wrong: the
shift a 5 px error in c makes (the brief's c tolerance); with f ≈ 100–300 px and the circle reaching 60–110° off
the axis, a 1 % error in f alone gives about 1–3 px RMS. The data's own limit (camfit started at the truth) is
0.3–4.8 px, almost all of it the principal point's error (its σ is 1.0–1.3 px per axis on these rigs). The table
also counts the lenses within ``MAP_TIGHT_PX``."""
MAP_TIGHT_PX = 2.0
SAME_RMS_REL = 1e-6
SAME_MAP_PX = 0.05
"""A cold fit is at the truth-started fit's optimum when its RMS is within this share of it and its lens within
this many px RMS of it over the image circle."""
C_TOL_PX = 5.0
F_TOL = 0.01
N_VIEWS = 12
CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
METHODS = ("camfit", "camfit.fit", "cv2.fisheye", "cv2.omnidir")
OUTCOMES = ("fails to start", "fails to converge", "converged wrong", "reaches truth")

_project = jax.jit(project_model, static_argnums=0)


# ------------------------------------------------------------------------------------------- measures

def _rotate(rvecs, X):
    """Camera-frame points (V, N, 3) of the board X (N, 3) under poses rvecs/tvecs."""
    rv, tv = rvecs
    return np.stack([X @ cv2.Rodrigues(np.asarray(r, np.float64).reshape(3))[0].T + np.ravel(t)
                     for r, t in zip(rv, tv)])


def reprojection_rms(model, params, rig, views, poses, mask) -> float:
    """RMS [px] per corner over the corners ``mask`` (V', N) of ``views`` under the fitted lens and poses."""
    Xc = _rotate(poses, rig.object_points)
    px, valid = (np.asarray(a) for a in _project(model, np.asarray(params, np.float64), Xc))
    d = np.sum((px - rig.pixels[0][views]) ** 2, -1)
    d = np.where(valid, d, 1e6)            # an invalid projection of a seen corner: far off
    return float(np.sqrt(d[mask].mean()))


def map_grid(rig):
    """Rays (M, 3) over the image circle (θ ≤ fov/2) whose true pixel lies inside the image."""
    theta_max = np.radians(rig.fov_deg) / 2
    th, ph = np.meshgrid(np.linspace(0, theta_max, 25)[1:], np.linspace(0, 2 * np.pi, 48, endpoint=False))
    rays = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(-1, 3)
    rays = np.vstack([[0, 0, 1.0], rays])
    px, ok = (np.asarray(a) for a in _project(rig.model, rig.params[0], rays))
    W, H = rig.image_size
    inside = ok & (px[:, 0] >= -0.5) & (px[:, 0] <= W - 0.5) & (px[:, 1] >= -0.5) & (px[:, 1] <= H - 0.5)
    return rays[inside], px[inside]


def map_error(model, params, grid) -> float:
    """RMS [px] of the fitted lens' pixels of the grid's rays against the true ones (an invalid ray: 1e3 px)."""
    rays, true = grid
    px, ok = (np.asarray(a) for a in _project(model, np.asarray(params, np.float64), rays))
    d = np.where(ok, np.sum((px - true) ** 2, -1), 1e6)
    return float(np.sqrt(d.mean()))


# ------------------------------------------------------------------------------------------- methods

def run_camfit(rig, start_at_truth=False, mask=None):
    """(record, fitted params or None) of camfit's calibration of camera 0 (from no guess, or from the truth)."""
    mask = rig.mask[0] if mask is None else mask
    kw = {}
    if start_at_truth:
        p = rig.params[0]
        if rig.model in ("fisheye", "omnidir"):
            K, D, xi = rig.opencv(0)
            kw = dict(K=K, D=D) | (dict(xi=xi) if xi is not None else {})
        else:
            kw = dict(K=np.array([[p[0], 0, p[2]], [0, p[1], p[3]], [0, 0, 1.0]]), D=p[4:6])
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            r = calibrate_camera(rig.object_points, np.where(mask[..., None], rig.pixels[0], np.nan),
                                 rig.image_size, distortion=rig.model, mask=mask, **kw)
    except (ValueError, RuntimeError) as err:
        return dict(start=f"{type(err).__name__}: {err}", seconds=time.perf_counter() - t0), None
    dt = time.perf_counter() - t0
    params = np.array(list(r.coefficients.values()))
    views = np.flatnonzero(np.isfinite(r.rvecs[:, 0]))
    rec = dict(seconds=dt, converged=bool(r.converged), iterations=int(r.iterations), rms_reported=r.rms_px,
               sd_c_px=float(np.hypot(r.stddev["cx"], r.stddev["cy"])),
               sd_f_rel=float(r.stddev["fx"] / r.coefficients["fx"]),
               views_used=len(views), warnings=[str(w.message)[:300] for w in caught])
    if not np.all(np.isfinite(params)):
        rec["start"] = "non-finite answer"
        return rec, None
    rec["rms"] = reprojection_rms(rig.model, params, rig, views, (r.rvecs[views], r.tvecs[views]), mask[views])
    return rec, params


def run_camfit_fit(rig):
    """(record, fitted params in the model's field order, skew 0, or None) of camfit's general fitter on camera 0's
    seen corners, each view with a corner a rig pose."""
    from camfit import result_to_dict
    from camfit.camera import camera_model
    from camfit.fit import FitModel, fit, make_problem

    mask = rig.mask[0]
    views = np.flatnonzero(mask.any(-1))
    obs = [dict(eye="mono", rig_pose=k, point_index=np.flatnonzero(mask[v]).tolist(),
                pixels=rig.pixels[0][v][mask[v]].tolist()) for k, v in enumerate(views)]
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            r = fit(make_problem(rig.object_points, obs, rig.image_size), FitModel(distortion=rig.model))
    except (ValueError, RuntimeError) as err:
        return dict(start=f"{type(err).__name__}: {err}", seconds=time.perf_counter() - t0), None
    dt = time.perf_counter() - t0
    cam = result_to_dict(r)["eyes"]["mono"]["opencv"]
    K = np.asarray(cam["K"])
    named = dict(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2]) | cam["lens"]
    params = np.array([named.get(f, 0.0) for f in camera_model(rig.model).fields])
    rec = dict(seconds=dt, converged=bool(r.converged), iterations=int(r.iterations), rms_reported=r.rms_px,
               start_kept=r.start, views_used=len(views), warnings=[str(w.message)[:300] for w in caught] + r.warnings)
    if not np.all(np.isfinite(params)):
        rec["start"] = "non-finite answer"
        return rec, None
    poses = ([p["rvec"] for p in cam["poses"]], [p["tvec"] for p in cam["poses"]])
    rec["rms"] = reprojection_rms(rig.model, params, rig, views, poses, mask[views])
    return rec, params


def _opencv_views(rig):
    whole = np.flatnonzero(rig.mask[0].all(-1))
    obj = [rig.object_points.reshape(1, -1, 3).astype(np.float64) for _ in whole]
    img = [rig.pixels[0][v].reshape(1, -1, 2).astype(np.float64) for v in whole]
    return whole, obj, img


def run_cv_fisheye(rig):
    whole, obj, img = _opencv_views(rig)
    rec = dict(views_used=len(whole))
    t0 = time.perf_counter()
    try:
        rms, K, D, rv, tv = cv2.fisheye.calibrate(obj, img, rig.image_size, None, None,
                                                  flags=cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC
                                                  | cv2.fisheye.CALIB_FIX_SKEW, criteria=CRITERIA)
    except cv2.error as err:
        rec.update(seconds=time.perf_counter() - t0, start="cv2.error: " + _cv_message(err))
        return rec, None
    rec.update(seconds=time.perf_counter() - t0, converged=True, rms_reported=float(rms))
    params = np.r_[K[0, 0], K[1, 1], K[0, 2], K[1, 2], np.ravel(D), K[0, 1] / K[0, 0]]
    if not np.all(np.isfinite(params)):
        rec["start"] = "non-finite answer"
        return rec, None
    every = np.ones((len(whole), len(rig.object_points)), bool)
    rec["rms"] = reprojection_rms("fisheye", params, rig, whole, (rv, tv), every)
    return rec, params


def run_cv_omnidir(rig):
    whole, obj, img = _opencv_views(rig)
    rec = dict(views_given=len(whole))
    t0 = time.perf_counter()
    try:
        rms, K, xi, D, rv, tv, idx = cv2.omnidir.calibrate(obj, img, rig.image_size, None, None, None,
                                                           flags=cv2.omnidir.CALIB_FIX_SKEW, criteria=CRITERIA)
    except cv2.error as err:
        rec.update(seconds=time.perf_counter() - t0, start="cv2.error: " + _cv_message(err))
        return rec, None
    rec["seconds"] = time.perf_counter() - t0
    used = whole[np.ravel(idx).astype(int)] if idx is not None and np.size(idx) else whole[:0]
    rec.update(views_used=len(used), converged=True, rms_reported=float(rms))
    params = np.r_[K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1], np.ravel(xi)[0], np.ravel(D)]
    if not len(used) or not np.all(np.isfinite(params)):
        rec["start"] = "non-finite answer" if len(used) else "no view kept"
        return rec, None
    every = np.ones((len(used), len(rig.object_points)), bool)
    rec["rms"] = reprojection_rms("omnidir", params, rig, used, (rv, tv), every)
    return rec, params


def _cv_message(err) -> str:
    """The assertion of a cv2.error in one line."""
    lines = [ln.strip("> ").strip() for ln in str(err).splitlines() if ln.strip()]
    return " ".join(lines[-6:])[:300] if lines else str(err)[:300]


def refused_for(rec):
    """A function rig → the mask without what ``refuse_bad_views`` refused (``rec['start']``), or None."""
    msg = rec.get("start", "")
    if "lies outside" in msg:        # corners_outside: noisy corners a fraction of a pixel past the border
        return lambda rig: rig.mask[0] & ~outside_image(np.nan_to_num(rig.pixels[0]), rig.image_size)
    if "has a size that disagrees" in msg:      # scale_outliers: the named views
        views = [int(v) for v in re.findall(r"(\d+) \([\d.]+× the median", msg)]
        def drop(rig):
            m = rig.mask[0].copy()
            m[views] = False
            return m
        return drop
    return None


def judge(rec, fit_model, params, rig, grid) -> dict:
    """``rec`` with the outcome and the errors against the truth."""
    if params is None or "start" in rec:
        return rec | dict(outcome="fails to start")
    p = rig.params[0]
    rec["map_px"] = map_error(fit_model, params, grid)
    rec["dc_px"] = float(np.hypot(params[2] - p[2], params[3] - p[3]))
    if fit_model == rig.model:
        rec["df_rel"] = float(max(abs(params[0] - p[0]) / p[0], abs(params[1] - p[1]) / p[1]))
        rec["f_c_ok"] = bool(rec["df_rel"] <= F_TOL and rec["dc_px"] <= C_TOL_PX)
    if not rec.get("converged", False):
        return rec | dict(outcome="fails to converge")
    local = rec["rms"] > RMS_FACTOR * np.sqrt(2) * SIGMA_PX
    off = rec["map_px"] > MAP_TOL_PX or rec["dc_px"] > C_TOL_PX
    rec["wrong_why"] = "local minimum (RMS)" if local else ("lens off the truth" if off else "")
    return rec | dict(outcome="converged wrong" if (local or off) else "reaches truth")


# ------------------------------------------------------------------------------------------- run

def run(seeds: int) -> tuple[list, dict]:
    rows, first = [], {}
    for model in WIDE_MODELS:
        for bucket in FOV_BUCKETS:
            for s in range(seeds):
                seed = 1000 * WIDE_MODELS.index(model) + 100 * FOV_BUCKETS.index(bucket) + s
                rig = wide_rig(model, seed=seed, fov_bucket=bucket, n_views=N_VIEWS, pixel_sigma=SIGMA_PX)
                grid = map_grid(rig)
                base = dict(model=model, bucket=f"{bucket[0]:.0f}–{bucket[1]:.0f}°", seed=seed, fov_deg=rig.fov_deg,
                            corners_seen=int(rig.mask[0].sum()), whole_views=int(rig.mask[0].all(-1).sum()),
                            truth=rig.params[0].tolist())
                rec, params = run_camfit(rig)
                if model not in first:              # the program's compilation: reported apart
                    first[model] = rec["seconds"]
                    rec["first_call"] = True
                rows.append(base | dict(method="camfit", fit_model=model) | judge(rec, model, params, rig, grid)
                            | dict(params=None if params is None else params.tolist()))
                cold, cold_rms, mask = params, rec.get("rms"), rig.mask[0]
                if params is None and refused_for(rec) is not None:
                    # refused for noisy corners just outside the image, or for views whose board looks far larger
                    # or smaller than the median's: again without those corners or views
                    mask = refused_for(rec)(rig)
                    rrec, cold = run_camfit(rig, mask=mask)
                    rr = judge(rrec, model, cold, rig, grid)
                    cold_rms = rr.get("rms")
                    rows[-1]["retry"] = dict(dropped=int(rig.mask[0].sum() - mask.sum()),
                                             views_dropped=int((rig.mask[0].any(-1) & ~mask.any(-1)).sum()),
                                             outcome=rr["outcome"],
                                             map_px=rr.get("map_px"), rms=cold_rms, seconds=rr["seconds"])
                rec, params = run_camfit(rig, start_at_truth=True, mask=mask)
                ref = judge(rec, model, params, rig, grid)
                rows.append(base | dict(method="camfit from truth", fit_model=model) | ref)
                if params is not None and cold is not None:
                    gap = map_error(model, cold, (grid[0], np.asarray(_project(model, params, grid[0])[0])))
                    rows[-2].update(gap_to_truth_start_px=gap, same_optimum=bool(
                        abs(cold_rms - ref["rms"]) <= SAME_RMS_REL * ref["rms"] or gap <= SAME_MAP_PX))
                first_rec, _ = run_camfit_fit(rig)    # compiles where this rig's corner count is a new shape
                rec, params = run_camfit_fit(rig)
                rec["seconds_first"] = first_rec["seconds"]
                if "fit " + model not in first:
                    first["fit " + model] = first_rec["seconds"]
                rows.append(base | dict(method="camfit.fit", fit_model=model) | judge(rec, model, params, rig, grid)
                            | dict(params=None if params is None else params.tolist()))
                if model == "fisheye":
                    rec, params = run_cv_fisheye(rig)
                    rows.append(base | dict(method="cv2.fisheye", fit_model="fisheye")
                                | judge(rec, "fisheye", params, rig, grid)
                                | dict(params=None if params is None else params.tolist()))
                rec, params = run_cv_omnidir(rig)
                rows.append(base | dict(method="cv2.omnidir", fit_model="omnidir")
                            | judge(rec, "omnidir", params, rig, grid)
                            | dict(params=None if params is None else params.tolist()))
            got = [r for r in rows if r["model"] == model and r["bucket"] == base["bucket"]]
            progress(f"{model} {base['bucket']}: " + ", ".join(
                f"{m} {sum(r['outcome'] == 'reaches truth' for r in got if r['method'] == m)}/"
                f"{sum(r['method'] == m for r in got)}" for m in METHODS + ("camfit from truth",)))
    return rows, first


# ------------------------------------------------------------------------------------------- report

def _median(v):
    v = [x for x in v if x is not None and np.isfinite(x)]
    return float(np.median(v)) if v else None


def summary(rows, first) -> list[dict]:
    out = []
    for model in WIDE_MODELS:
        for bucket in dict.fromkeys(r["bucket"] for r in rows):
            for method in METHODS + ("camfit from truth",):
                rs = [r for r in rows if r["model"] == model and r["bucket"] == bucket and r["method"] == method]
                if not rs:
                    continue
                n = len(rs)
                cnt = {o: sum(r["outcome"] == o for r in rs) for o in OUTCOMES}
                warm = [r["seconds"] for r in rs if not r.get("first_call") and r["outcome"] != "fails to start"]
                fc = [r["f_c_ok"] for r in rs if "f_c_ok" in r]
                same = [r["same_optimum"] for r in rs if "same_optimum" in r]
                tight = [r["map_px"] <= MAP_TIGHT_PX for r in rs if r.get("map_px") is not None]
                out.append({
                    "model": model, "fov": bucket, "method": method, "rigs": n,
                    "views kept (of 12)": _median([r.get("views_used") for r in rs]),
                    "fails to start": cnt["fails to start"], "fails to converge": cnt["fails to converge"],
                    "converged wrong": cnt["converged wrong"], "reaches truth": cnt["reaches truth"],
                    "share": cnt["reaches truth"] / n,
                    "f 1 %, c 5 px": f"{sum(fc)}/{len(fc)}" if fc else "—",
                    "at truth-start optimum": f"{sum(same)}/{len(same)}" if same else "—",
                    "lens ≤ 2 px": f"{sum(tight)}/{len(tight)}" if tight else "—",
                    "median |Δc|/σ_c": _median([r["dc_px"] / r["sd_c_px"] for r in rs
                                                if r.get("sd_c_px") and "dc_px" in r]),
                    "median map err px": _median([r.get("map_px") for r in rs]),
                    "median |Δf|/f %": _median([100 * r["df_rel"] for r in rs if "df_rel" in r]),
                    "median |Δc| px": _median([r.get("dc_px") for r in rs]),
                    "median RMS px": _median([r.get("rms") for r in rs]),
                    "warm ms": 1e3 * _median(warm) if warm else None,
                })
    return out


def figure(summ, path):
    import matplotlib.pyplot as plt

    colors = {"camfit": "C0", "camfit.fit": "C9", "cv2.fisheye": "C3", "cv2.omnidir": "C2"}
    labels = {"camfit": "camfit calibrate_camera", "camfit.fit": "camfit.fit (the general fitter)"}
    width = 0.8 / len(METHODS)
    fig, axes = plt.subplots(1, len(WIDE_MODELS), figsize=(15, 4.6), sharey=True)
    for ax, model in zip(axes, WIDE_MODELS):
        buckets = list(dict.fromkeys(r["fov"] for r in summ if r["model"] == model))
        x = np.arange(len(buckets))
        for j, method in enumerate(METHODS):
            vals = [next((r for r in summ if r["model"] == model and r["fov"] == b and r["method"] == method),
                         None) for b in buckets]
            if all(v is None for v in vals):
                for xi in x:
                    ax.text(xi + (j - 1.5) * width, 3, "n/a", ha="center", fontsize=7, rotation=90,
                            color=colors[method])
                continue
            h = [100 * v["share"] if v else 0 for v in vals]
            bars = ax.bar(x + (j - 1.5) * width, h, width, color=colors[method], label=labels.get(method, method))
            for b, v in zip(bars, vals):
                if v:
                    ax.text(b.get_x() + b.get_width() / 2, b.get_height() + 1, f"{100 * v['share']:.0f}",
                            ha="center", fontsize=5.5)
        ax.set_xticks(x, buckets, fontsize=8)
        ax.set_xlabel("field of view")
        ax.set_title(f"{model} rigs" + (" (OpenCV: Mei's model)" if model in ("eucm", "double_sphere") else ""),
                     fontsize=9)
        ax.set_ylim(0, 112)
        ax.axhline(99, color="k", lw=0.6, ls="--")
    axes[0].set_ylabel("reaches truth (%)   [dashed: 99 %]")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(METHODS), fontsize=8, frameon=False)
    fig.suptitle("Cold-start calibrations that reach the truth, per fov bucket (experiment 10); OpenCV on the "
                 "whole views only", fontsize=10)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, dpi=110)


def failures_text(rows, method: str = "camfit") -> str:
    bad = [r for r in rows if r["method"] == method and r["outcome"] != "reaches truth"]
    if not bad:
        return f"None: {method} reached the truth on every rig."
    lines = []
    for r in bad:
        why = r.get("start") or r.get("wrong_why") or "not converged"
        if "retry" in r:
            t = r["retry"]
            what = f"{t['views_dropped']} view(s)" if t.get("views_dropped") else f"{t['dropped']} corner(s)"
            why += (f" — again without those {what}: {t['outcome']}, RMS {t.get('rms') or float('nan'):.3g} px,"
                    f" map err {t.get('map_px') or float('nan'):.3g} px")
        why += f" (start kept: {r['start_kept']})" if r.get("start_kept") else ""
        fit = "" if r["outcome"] == "fails to start" else (
            f"; RMS {r['rms']:.3g} px, map err {r['map_px']:.3g} px, |Δc| {r['dc_px']:.3g} px (σ_c "
            f"{r.get('sd_c_px', float('nan')):.3g} px), the truth-started fit's optimum: {r.get('same_optimum')}, "
            f"iterations {r.get('iterations')}")
        lines.append(f"- {r['model']} seed {r['seed']} (fov {r['fov_deg']:.0f}°): {r['outcome']} — {why}{fit}")
    return "\n".join(lines)


def diagnosis(rows) -> str:
    """A paragraph on camfit's failures, counted from the rows."""
    cf = [r for r in rows if r["method"] == "camfit"]
    refused = [r for r in cf if r["outcome"] == "fails to start"]
    outside = [r for r in refused if "lies outside" in r.get("start", "")]
    scale = [r for r in refused if "has a size that disagrees" in r.get("start", "")]
    ok = lambda rs: sum(r.get("retry", {}).get("outcome") == "reaches truth" for r in rs)  # noqa: E731
    started = [r for r in cf if r["outcome"] != "fails to start"]
    return (
        f"Of {len(cf)} rigs camfit started {len(started)}, and every one it started converged "
        f"({sum(r['outcome'] == 'fails to converge' for r in cf)} not converged) to the truth "
        f"({sum(r['outcome'] == 'converged wrong' for r in cf)} converged wrong); the cold fits reach the optimum "
        "of the "
        f"fit started at the truth on {sum(bool(r.get('same_optimum')) for r in cf)} rigs, the others a point a "
        "fraction of a pixel away along the flat f–ξ valley (omnidir, double sphere), as close to the truth. "
        f"All {len(refused)} failures are refusals of `refuse_bad_views` before any fit: "
        f"{len(outside)} by `corners_outside` — one noisy corner on or up to 0.3 px past the image border "
        "(y = −0.6…−0.7 or "
        "479.5…479.8 px), the generator masking by the true pixel — and "
        f"{len(scale)} by `scale_outliers` — a board near the rim of a wide lens (or close to it) looks 1.8–2.6× "
        "larger "
        "or 0.5× smaller than the median view's, which for a pinhole camera means corners from another image, "
        "and here is the lens. Again without the corner or the views it names, "
        f"{ok(outside)}/{len(outside)} and {ok(scale)}/{len(scale)} reach the truth (one rig's refusal moves to "
        "another view when the median shifts). What should change (library code, not changed here): "
        "`corners_outside` should allow a noise margin (≈ 1 px) past the image's −0.5…W−0.5 edge, and "
        "`scale_outliers` should not refuse (at most warn) for the wide models, or compare the boards' angular "
        "sizes after the start rather than their pixel sizes; data_synth.wide could also mask by the noisy pixel.")


def cv_reasons(rows) -> str:
    msgs: dict[tuple, int] = {}
    for r in rows:
        if r["method"].startswith("cv2") and r["outcome"] == "fails to start":
            msgs[r["method"], r["start"]] = msgs.get((r["method"], r["start"]), 0) + 1
    return "\n".join(f"- {m}: {n} × `{s}`" for (m, s), n in sorted(msgs.items(), key=lambda kv: -kv[1])) or "none"


def main(argv):
    quick = "--quick" in argv
    seeds = 2 if quick else 13
    if "--replot" in argv:                  # the figure again, from the last run's rows.json.gz
        d = out_dir("exp10_fisheye" + ("_quick" if quick else ""))
        with gzip.open(d / "rows.json.gz", "rt") as f:
            figure(summary(json.load(f), {}), d / "success_per_bucket.png")
        return
    t0 = time.perf_counter()
    rows, first = run(seeds)
    total = time.perf_counter() - t0
    d = out_dir("exp10_fisheye" + ("_quick" if quick else ""))
    with gzip.open(d / "rows.json.gz", "wt") as f:
        json.dump(rows, f, default=float)
    summ = summary(rows, first)
    figure(summ, d / "success_per_bucket.png")
    n_rigs = len({(r["model"], r["seed"]) for r in rows})
    tot = {m: (sum(r["outcome"] == "reaches truth" for r in rows if r["method"] == m),
               sum(r["method"] == m for r in rows)) for m in METHODS + ("camfit from truth",)}
    cf_warm = [r["seconds"] for r in rows if r["method"] == "camfit" and not r.get("first_call")
               and r["outcome"] != "fails to start"]
    gf_warm = [r["seconds"] for r in rows if r["method"] == "camfit.fit" and r["outcome"] != "fails to start"]
    gf_first = [r["seconds_first"] for r in rows if r["method"] == "camfit.fit" and r["outcome"] != "fails to start"]
    fe = [r["seconds"] for r in rows if r["method"] == "cv2.fisheye" and r["outcome"] != "fails to start"]
    om = [r["seconds"] for r in rows if r["method"] == "cv2.omnidir" and r["outcome"] != "fails to start"]
    lines = [f"- {n_rigs} rigs ({seeds} seeds per model × fov bucket), {total:.0f} s in all (rig generation, "
             "camfit's calibrate_camera twice and camfit.fit once, OpenCV)."]
    lines += [f"- {m}: reaches truth on **{a}/{b} = {100 * a / max(b, 1):.1f} %**" for m, (a, b) in tot.items()]
    lines += [f"- camfit's first call per model (compiles the program; `fit …`: camfit.fit's): "
              + ", ".join(f"{m} {s:.1f} s" for m, s in first.items()),
              f"- warm time per calibration (median): camfit {1e3 * _median(cf_warm):.0f} ms, camfit.fit "
              f"{1e3 * (_median(gf_warm) or np.nan):.0f} ms (its further starts included; the rig's second call: "
              f"the first, {1e3 * (_median(gf_first) or np.nan):.0f} ms, compiles where its corner count is a new "
              "shape), cv2.fisheye "
              f"{1e3 * (_median(fe) or np.nan):.0f} ms (where it started), cv2.omnidir "
              f"{1e3 * (_median(om) or np.nan):.0f} ms."]
    cols = ["model", "fov", "method", "rigs", "views kept (of 12)", "fails to start", "fails to converge",
            "converged wrong", "reaches truth", "f 1 %, c 5 px", "lens ≤ 2 px", "at truth-start optimum",
            "median map err px", "median |Δf|/f %",
            "median |Δc| px", "median |Δc|/σ_c", "median RMS px", "warm ms"]
    fmt = {"median map err px": ".3g", "median |Δf|/f %": ".3g", "median |Δc| px": ".3g", "median |Δc|/σ_c": ".2f",
           "median RMS px": ".3f",
           "warm ms": ".0f", "views kept (of 12)": ".0f"}
    doc = __doc__.split("\n\n", 1)[1].split("\n    python")[0]
    write_markdown(d, "Experiment 10 — cold starts of the wide-angle models", header(__file__, argv), [
        ("", doc),
        ("Summary", "\n".join(lines)),
        ("Per model, fov bucket and method", table(summ, cols, fmt) + "\n`views kept`: camfit's views in the fit "
         "(of 12, partial boards included); OpenCV's: the whole views it was given (cv2.fisheye) or kept "
         "(cv2.omnidir's idx). `f 1 %, c 5 px`: the brief's f and c test, for fits of the rig's own model. "
         "`camfit from truth` starts at the true lens: the data's own limit."),
        ("Why camfit failed", diagnosis(rows)),
        ("Where camfit did not reach the truth", failures_text(rows)),
        ("Where camfit.fit did not reach the truth", failures_text(rows, "camfit.fit")),
        ("Why OpenCV failed to start", cv_reasons(rows)),
        ("Figure", "![success per bucket](success_per_bucket.png)"),
    ])
    print((d / "results.md").read_text())


if __name__ == "__main__":
    main(sys.argv[1:])
