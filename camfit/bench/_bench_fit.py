"""``camfit bench fit``: camfit's general fitter (its own engine) against OpenCV on the same observations.

Settings (each drawn here, seeded: a 9 × 6 board of 25 mm squares seen in V views, every corner inside
every image, Gaussian pixel noise):

- ``stereo_ipd_3``, ``stereo_ipd_20``: a headset (the seed's rig: parallel eyes ∓IPD/2 apart, one frustum
  per eye, no distortion) in 3 and 20 rig poses. camfit fits the seed's model (``stereo="ipd"``, rig poses,
  IPD, both frusta: what only camfit fits) with no initial guess; OpenCV fits the same observations with
  ``cv2.stereoCalibrate`` (distortion held at zero, its default termination; its model has 5 more
  unknowns: R and T in place of the IPD). The RMS check is on the common model: camfit's
  ``stereo="free"`` against ``stereoCalibrate`` with tight termination (equal to 1e-9 relative).
- ``mono_board``: one camera with OpenCV's 5-coefficient distortion in 13 views: ``camfit.fit``
  (``distortion="radtan5"``) against ``cv2.calibrateCamera`` (default flags); RMS equal to 1e-9 relative
  (both with tight termination for that check).

Times are warm, wall clock, the best call of ``repeats`` rounds in each of which camfit and OpenCV run three
times each in turn (``best_of_alternating``: a burst of load falls on both, and each side's later calls in a
block run back to back), with camfit's covariance / identifiability report included; ``compile_s`` is
camfit's first call on the structure. The calls up to the tier-up (``_compile_cache.TIER_UP_CALLS``: the
stages compiled again to run often) and that compilation come before the timing. ``speedup_vs_*`` =
OpenCV's time over camfit's.
"""

from __future__ import annotations

import os
import time

import numpy as np

from ..calib import board_object_points
from ..camera import eye_to_opencv_frame, frustum_to_intrinsics, look_at, project
from ..fit import FitModel, fit, make_problem
from ._bench import _enable_cache, best_of_alternating, machine_info, warm_to_tier_up

IMAGE_SIZE = (640, 480)
BOARD = (9, 6)
SQUARE = 0.025
IPD = 0.064
FRUSTA = {"left": (-0.058, 0.047, -0.040, 0.038, -0.1, -100.0), "right": (-0.047, 0.058, -0.040, 0.038, -0.1, -100.0)}
MONO_DIST = np.array([-0.28, 0.09, 0.0012, -0.0004, -0.012])
BLOCK = 3   # calls of each side per round, back to back (``best_of_alternating``)


def _views(rng, n_views: int, eyes, noise: float, dist=None):
    """Board views with every corner inside every eye's image: (object points (N, 3), {eye: [(N, 2)]})."""
    import cv2

    obj = board_object_points(*BOARD, SQUARE)
    centre = obj.mean(0)
    out = {e: [] for e in eyes}
    while len(out[eyes[0]]) < n_views:
        d = rng.uniform(0.35, 0.6)
        direction = rng.normal(size=3) * np.array([0.35, 0.35, 0.0]) + np.array([0.0, 0.0, 1.0])
        eye_pos = centre + d * direction / np.linalg.norm(direction)
        up = np.array([rng.normal(0, 0.3), 1.0, 0.0])
        T = np.asarray(look_at(eye_pos, centre + rng.normal(0, 0.02, 3), up))
        views = {}
        for e in eyes:
            if dist is None:
                pr = project(obj, T, np.array(FRUSTA[e]), IMAGE_SIZE, ipd=IPD if e != "mono" else None,
                             which=e if e != "mono" else "cyclopean")
                px = np.asarray(pr.pixels)
                ok = bool(np.all(np.asarray(pr.in_frustum)))
            else:
                K = np.asarray(frustum_to_intrinsics(np.array(FRUSTA["left"]), IMAGE_SIZE))
                R_cv, t_cv = eye_to_opencv_frame(T)
                px = cv2.projectPoints(obj, cv2.Rodrigues(R_cv)[0], t_cv, K, dist)[0][:, 0]
                ok = bool(np.all((px > 0) & (px < np.array(IMAGE_SIZE) - 1)) and np.all((obj @ R_cv.T + t_cv)[:, 2] > 0))
            if not ok:
                break
            views[e] = px + rng.normal(0, noise, px.shape)
        if len(views) == len(eyes):
            for e in eyes:
                out[e].append(views[e])
    return obj, out


def _problem(obj, views, eyes):
    n = len(obj)
    obs = [dict(eye=e, rig_pose=k, point_index=list(range(n)), pixels=views[e][k])
           for k in range(len(views[eyes[0]])) for e in eyes]
    return make_problem(obj, obs, IMAGE_SIZE)


def _first_fit(prob, model):
    """The first fit and its seconds (its compilation), then the calls up to the tier-up
    (``_compile_cache.TIER_UP_CALLS``), so that the timed calls all run the programs a user's loop runs."""
    t0 = time.perf_counter()
    res = fit(prob, model)
    dt = time.perf_counter() - t0
    warm_to_tier_up(lambda: fit(prob, model))
    return res, dt


def _side_by_side(prob, model, opencv, repeats):
    """(camfit's, OpenCV's) ``best_of`` records, timed in alternation (``best_of_alternating``)."""
    t = best_of_alternating({"camfit": lambda: fit(prob, model), "opencv": opencv}, repeats, BLOCK)
    return t["camfit"], t["opencv"]


def bench_fit(repeats: int = 30, seed: int = 0, noise: float = 0.3, cache_dir=None, stereo_views=(3, 20),
              mono_views: int = 13) -> dict:
    """The record of ``camfit bench fit --json`` (module docstring); ``stereo_views``: the rig-pose counts."""
    import jax

    jax.config.update("jax_enable_x64", True)   # the fitter's float64 (the RMS check is a float64 claim)
    _enable_cache(cache_dir)
    rec = {"kind": "fit", "machine": machine_info(), "repeats": repeats, "calls_per_round": BLOCK,
           "timing": "best call; each round runs camfit then OpenCV, calls_per_round calls each", "noise_px": noise,
           "image_size": list(IMAGE_SIZE), "board": list(BOARD), "settings": {}}
    rng = np.random.default_rng(seed)
    for n_views in stereo_views:
        rec["settings"][f"stereo_ipd_{n_views}"] = _stereo_setting(rng, n_views, noise, repeats)
    rec["settings"]["mono_board"] = _mono_setting(rng, mono_views, noise, repeats)
    s = rec["settings"]
    rec["speedup_vs_stereocalibrate"] = min(s[k]["speedup_vs_stereocalibrate"] for k in s if k.startswith("stereo"))
    rec["speedup_vs_calibratecamera"] = s["mono_board"]["speedup_vs_calibratecamera"]
    rec["ms_per_fit"] = {k: v["ms_per_fit"] for k, v in s.items()}
    rec["compile_s"] = {k: v["compile_s"] for k, v in s.items()}
    rec["rms_px"] = {k: v["rms_px"] for k, v in s.items()}
    rec["machine"]["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    return rec


def _zero_distortion(cv2) -> int:
    """OpenCV's flags that hold its distortion at zero (the seed's rig has none)."""
    return cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST


def _tight(cv2) -> tuple:
    """OpenCV's tight termination, for the common model's RMS."""
    return (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 1000, 1e-15)


def _stereo_setting(rng, n_views: int, noise: float, repeats: int) -> dict:
    """The seed's rig on ``n_views`` rig poses: camfit's fit against stereoCalibrate, and both on the common
    (free R, T) model."""
    import cv2

    zero = _zero_distortion(cv2)
    obj, views = _views(rng, n_views, ("left", "right"), noise)
    prob = _problem(obj, views, ("left", "right"))
    seed_model = FitModel(stereo="ipd", frustum="per_eye")
    res, compile_s = _first_fit(prob, seed_model)
    # float64 for OpenCV too: float32 pixels alone move the RMS by ~1e-7 relative.
    o32 = [obj] * n_views
    L = [v.reshape(-1, 1, 2) for v in views["left"]]
    R = [v.reshape(-1, 1, 2) for v in views["right"]]
    K0 = np.asarray(frustum_to_intrinsics(np.array(FRUSTA["left"]), IMAGE_SIZE))

    def stereo_cv(crit=None):
        kw = {} if crit is None else {"criteria": crit}
        # OpenCV's stereoCalibrate needs a start for the intrinsics of a 3-view set (its own
        # initialisation takes ≥ 4 views' homographies reliably): calibrateCamera per eye, as its
        # documentation recommends, counted in OpenCV's time.
        _, Kl, Dl, _, _ = cv2.calibrateCamera(o32, L, IMAGE_SIZE, K0.copy(), None,
                                              flags=zero | cv2.CALIB_USE_INTRINSIC_GUESS)
        _, Kr, Dr, _, _ = cv2.calibrateCamera(o32, R, IMAGE_SIZE, K0.copy(), None,
                                              flags=zero | cv2.CALIB_USE_INTRINSIC_GUESS)
        return cv2.stereoCalibrate(o32, L, R, Kl, Dl, Kr, Dr, IMAGE_SIZE,
                                   flags=zero | cv2.CALIB_USE_INTRINSIC_GUESS, **kw)

    t, t_cv = _side_by_side(prob, seed_model, stereo_cv, repeats)
    rms_cv_tight = stereo_cv(_tight(cv2))[0]
    free = fit(prob, FitModel(stereo="free", frustum="per_eye"))
    return {
        "views": n_views, "observations": int(prob.structure.n_obs),
        "camfit_model": "stereo ipd, frustum per_eye (seed's rig)", "ms_per_fit": 1e3 * t["wall_s"],
        "compile_s": compile_s, "rms_px": res.rms_px, "converged": res.converged, "iterations": res.iterations,
        "ipd_mm": 1e3 * res.param("ipd"), "opencv_ms": 1e3 * t_cv["wall_s"],
        "speedup_vs_stereocalibrate": t_cv["wall_s"] / t["wall_s"],
        "common_model_rms_px": {"camfit_free": free.rms_px, "stereocalibrate_tight": float(rms_cv_tight),
                                "relative_difference": abs(free.rms_px - rms_cv_tight) / rms_cv_tight}}


def _mono_setting(rng, mono_views: int, noise: float, repeats: int) -> dict:
    """One camera with radtan5 distortion on ``mono_views`` board views: camfit against calibrateCamera."""
    import cv2

    obj, views = _views(rng, mono_views, ("mono",), noise, dist=MONO_DIST)
    prob = _problem(obj, views, ("mono",))
    model = FitModel(stereo="mono", distortion="radtan5")
    res, compile_s = _first_fit(prob, model)
    o32 = [obj] * mono_views
    M = [v.reshape(-1, 1, 2) for v in views["mono"]]
    t, t_cv = _side_by_side(prob, model, lambda: cv2.calibrateCamera(o32, M, IMAGE_SIZE, None, None), repeats)
    rms_cv_tight = cv2.calibrateCamera(o32, M, IMAGE_SIZE, None, None, criteria=_tight(cv2))[0]
    return {
        "views": mono_views, "observations": int(prob.structure.n_obs), "camfit_model": "mono, radtan5",
        "ms_per_fit": 1e3 * t["wall_s"], "compile_s": compile_s, "rms_px": res.rms_px,
        "converged": res.converged, "iterations": res.iterations, "opencv_ms": 1e3 * t_cv["wall_s"],
        "speedup_vs_calibratecamera": t_cv["wall_s"] / t["wall_s"],
        "common_model_rms_px": {"camfit": res.rms_px, "calibratecamera_tight": float(rms_cv_tight),
                                "relative_difference": abs(res.rms_px - rms_cv_tight) / rms_cv_tight}}


def fit_summary_lines(rec: dict) -> list[str]:
    lines = [f"camfit bench fit — {rec['machine']['cpu_model']} ({rec['machine']['nproc']} cores), "
             f"load {rec['machine']['load_average']}"]
    for name, s in rec["settings"].items():
        sp = s.get("speedup_vs_stereocalibrate", s.get("speedup_vs_calibratecamera"))
        lines.append(f"  {name:15s} camfit {s['ms_per_fit']:8.2f} ms (compile {s['compile_s']:.1f} s, RMS "
                     f"{s['rms_px']:.4f} px, {'converged' if s['converged'] else 'NOT converged'})  OpenCV "
                     f"{s['opencv_ms']:8.2f} ms  → {sp:.2f}×; common-model RMS rel. diff "
                     f"{s['common_model_rms_px']['relative_difference']:.1e}")
    return lines
