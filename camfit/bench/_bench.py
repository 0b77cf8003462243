"""Benchmarks: camfit against OpenCV, measured side by side in one process (library code behind ``camfit bench``).

- ``bench_pose``: B eye-pose problems (N known points each, Gaussian pixel noise, known
  intrinsics, no initial guess): ``camfit``'s batched fast fit against a loop of
  ``cv2.solvePnP`` (SOLVEPNP_ITERATIVE and SOLVEPNP_SQPNP) on the same pixels,
  with the errors of every method against the ground truth.
- ``bench_project``: points through the whole chain with the in-front / in-frustum
  flags (``camfit.project`` jitted, and the fused ``project_fast``) against
  ``cv2.projectPoints``.
- ``bench_stereo``: whole stereo calibration (both cameras' intrinsics and distortion,
  the board pose per view, R and T) on OpenCV's own stereo sample corners:
  ``camfit.calib.calibrate_stereo`` (the joint fit) against ``cv2.stereoCalibrate``.
- ``bench_scaling``: time per problem against the batch size and against the points
  per problem, plotted (PNG).

Timings: each figure is the best of ``repeats`` runs, in wall-clock time and
in this process's CPU time (all threads); on a shared, loaded machine the
CPU-time ratios are the steadier ones. The compile time is reported apart.
Each function returns a JSON-ready record; ``summary_lines`` makes it readable.
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np

from .._compile_cache import TIER_UP_CALLS, enable_persistent_cache, wait_for_tier_up
from ..calib import calibrate_stereo, load_stored_corners, sample_stereo_9x6
from ..camera import eye_to_opencv, eye_to_opencv_frame, frustum_to_intrinsics, look_at, project
from ..fit import fit_pose_batch, project_fast
from ..geometry import rotation_angle, rotvec_to_matrix
from .._sharding import request_devices, shard_batch

FRUSTUM = (-0.062, 0.055, -0.044, 0.041, -0.1, -100.0)
IMAGE_SIZE = (640, 480)


def machine_info() -> dict:
    import cv2
    import jax

    model = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    dev = jax.devices()[0]
    return {"nproc": os.cpu_count(), "cpu_model": model, "load_average": [round(x, 2) for x in os.getloadavg()],
            "jax": jax.__version__, "opencv": cv2.__version__, "opencv_threads": cv2.getNumThreads(),
            "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}", "python": platform.python_version()}


def warm_to_tier_up(fn) -> None:
    """Call ``fn`` (after its first call) up to the tier-up of its staged programs (``_compile_cache.TIER_UP_CALLS``)
    and wait for that compilation, so that the timed calls run the programs a user's loop runs."""
    for _ in range(TIER_UP_CALLS - 1):
        fn()
    wait_for_tier_up()


def best_of(fn, repeats: int) -> dict:
    """Run ``fn`` ``repeats`` times; the best wall-clock and CPU (process, all threads) seconds."""
    return best_of_alternating({"fn": fn}, repeats, block=1)["fn"]


def best_of_alternating(fns: dict, repeats: int, block: int = 3) -> dict:
    """``best_of`` for several callables side by side: ``repeats`` rounds, each running every one of ``fns``
    (name → callable) ``block`` times in a row in turn, so that a burst of load on the machine falls on all of
    them alike rather than on whichever ran during it. Within a block the later calls are warm (back to back,
    as ``best_of``'s): a call right after another library's runs on cold caches and sleeping worker threads, and
    is slower for it (BENCHMARKS.md). Returns name → ``best_of``'s record over all its calls."""
    walls = {k: [] for k in fns}
    cpus = {k: [] for k in fns}
    for _ in range(max(1, repeats)):
        for k, fn in fns.items():
            for _ in range(max(1, block)):
                c0, t0 = time.process_time(), time.perf_counter()
                fn()
                walls[k].append(time.perf_counter() - t0)
                cpus[k].append(time.process_time() - c0)
    return {k: {"wall_s": min(walls[k]), "cpu_s": min(cpus[k])} for k in fns}


def _enable_cache(cache_dir) -> None:
    if cache_dir:
        enable_persistent_cache(cache_dir)


# ---------------------------------------------------------------------------------------------
# Synthetic pose problems


def pose_problems(batch: int, points: int, noise: float, seed: int = 0):
    """B scenes: N points in a randomly placed and turned cube, seen from 4–8 m, all inside the view.

    Returns ``(points (B, N, 3), pixels (B, N, 2) OpenCV, T_eye_world (B, 4, 4), K (3, 3))``.
    """
    import jax.numpy as jnp

    rng = np.random.default_rng(seed)
    pts = np.empty((batch, points, 3))
    pix = np.empty((batch, points, 2))
    T = np.empty((batch, 4, 4))
    todo = np.arange(batch)
    while len(todo):
        m = len(todo)
        local = rng.uniform(-1, 1, (m, points, 3))
        R = np.asarray(rotvec_to_matrix(jnp.asarray(rng.normal(size=(m, 3)))))
        p = np.einsum("bij,bnj->bni", R, local) + rng.normal(size=(m, 1, 3)) * 3
        c = p.mean(1)
        v = rng.normal(size=(m, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        eye = c + v * rng.uniform(4.0, 8.0, (m, 1))
        Tm = np.asarray(look_at(jnp.asarray(eye), jnp.asarray(c + rng.normal(size=(m, 3)) * 0.2),
                                jnp.asarray(rng.normal(size=(m, 3)))))
        pr = project(jnp.asarray(p), jnp.asarray(Tm)[:, None], jnp.asarray(FRUSTUM), IMAGE_SIZE)
        ok = np.all(np.asarray(pr.in_frustum), axis=1)
        idx = todo[ok]
        pts[idx], T[idx] = p[ok], Tm[ok]
        pix[idx] = np.asarray(pr.pixels)[ok] + rng.normal(size=(int(ok.sum()), points, 2)) * noise
        todo = todo[~ok]
    K = np.asarray(frustum_to_intrinsics(jnp.asarray(FRUSTUM), IMAGE_SIZE))
    return pts, pix, T, K


def _rotation_error_deg(Ra, Rb):
    return np.degrees(rotation_angle(np.asarray(Ra, np.float64), np.asarray(Rb, np.float64)))


def _errors(R_cv, t_cv, T_true, pts, pix, K):
    """Rotation error (deg), eye-position error (world units) and pixel RMS of OpenCV-style poses."""
    import cv2

    R_true, _ = eye_to_opencv_frame(np.asarray(T_true, np.float64))
    pos_true = -np.einsum("bji,bj->bi", T_true[:, :3, :3], T_true[:, :3, 3])
    pos = -np.einsum("bji,bj->bi", R_cv, t_cv)
    rms = np.array([np.sqrt(np.mean(np.sum((cv2.projectPoints(p, cv2.Rodrigues(R)[0], t, K, None)[0][:, 0] - x) ** 2,
                                                  -1)))
                    for p, x, R, t in zip(pts, pix, R_cv, t_cv)])
    return _rotation_error_deg(R_cv, R_true), np.linalg.norm(pos - pos_true, axis=1), rms


def _summary(x) -> dict:
    return {"max": float(np.max(x)), "mean": float(np.mean(x)), "median": float(np.median(x))}


# ---------------------------------------------------------------------------------------------
# The benchmarks


def bench_pose(batch: int = 1000, points: int = 50, noise: float = 0.5, repeats: int = 5, seed: int = 0,
               dtype: str = "float64", cache_dir=None, opencv: bool = True, devices: int | None = None) -> dict:
    """Target 1 of issue 7: camfit's batched fit against a loop of cv2.solvePnP; see the module docstring.

    ``compile_s``: the first call (the compile and one run). ``devices`` (N): also the same batch split over N
    devices (``_devices_record``)."""
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    _enable_cache(cache_dir)
    devs = request_devices(devices) if devices else None
    info = machine_info()
    pts, pix, T_true, K = pose_problems(batch, points, noise, seed)
    dt = jnp.float64 if dtype == "float64" else jnp.float32
    P, X, Kj = jnp.asarray(pts, dt), jnp.asarray(pix, dt), jnp.asarray(K, dt)
    jax.block_until_ready((P, X, Kj))

    c0, t0 = time.process_time(), time.perf_counter()
    res = jax.block_until_ready(fit_pose_batch(P, X, Kj))
    compile_s, compile_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    t_cf = best_of(lambda: jax.block_until_ready(fit_pose_batch(P, X, Kj)), repeats)

    R_cf, _ = eye_to_opencv_frame(np.asarray(res.T_eye_world, np.float64))   # OpenCV's R
    err = {"camfit": _errors(R_cf, np.asarray(res.tvec, np.float64), T_true, pts, pix, K)}
    times = {"camfit": t_cf}
    if opencv:
        _solvepnp(pts, pix, K, T_true, repeats, times, err)
    rec = _pose_record(batch, points, noise, dtype, times, err, res, repeats, info)
    rec.update(compile_s=compile_s, compile_cpu_s=compile_cpu_s, compile_cache=bool(cache_dir))
    if devs is not None:
        rec["devices"] = _devices_record(lambda *a, **k: fit_pose_batch(*a, **k), (P, X), (Kj,), devs, repeats,
                                         t_cf, res)
        rec["speedup_over_one_device"] = rec["devices"]["speedup_over_one_device"]
    rec["machine"]["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    return rec


def _solvepnp(pts, pix, K, T_true, repeats: int, times: dict, err: dict) -> None:
    """cv2.solvePnP (SOLVEPNP_ITERATIVE and SOLVEPNP_SQPNP) in a loop over the problems, into ``times``/``err``."""
    import cv2

    for name, flag in (("iterative", cv2.SOLVEPNP_ITERATIVE), ("sqpnp", cv2.SOLVEPNP_SQPNP)):
        out = [None] * len(pts)

        def loop(flag=flag, out=out):
            for i in range(len(pts)):
                out[i] = cv2.solvePnP(pts[i], pix[i], K, None, flags=flag)

        times[name] = best_of(loop, max(1, min(repeats, 3)))
        R = np.stack([cv2.Rodrigues(o[1])[0] for o in out])
        t = np.stack([o[2].ravel() for o in out])
        err[name] = _errors(R, t, T_true, pts, pix, K)


def _pose_record(batch, points, noise, dtype, times: dict, err: dict, res, repeats, info) -> dict:
    """``bench_pose``'s record: time per problem and errors of each method, camfit's convergence."""
    us = {k: v["wall_s"] / batch * 1e6 for k, v in times.items()}
    cpu_us = {k: v["cpu_s"] / batch * 1e6 for k, v in times.items()}
    rec = {
        "benchmark": "pose", "batch": batch, "points": points, "noise_px": noise, "dtype": dtype,
        "intrinsics": "known K (frustum %s on %dx%d)" % (list(FRUSTUM), *IMAGE_SIZE), "initial_guess": "none",
        "us_per_problem": us, "cpu_us_per_problem": cpu_us,
        "max_rotation_error_deg": {k: float(v[0].max()) for k, v in err.items()},
        "max_translation_error": {k: float(v[1].max()) for k, v in err.items()},
        "rotation_error_deg": {k: _summary(v[0]) for k, v in err.items()},
        "translation_error": {k: _summary(v[1]) for k, v in err.items()},
        "translation_error_units": "eye-position error in world units (the scene is in metres, eyes 4-8 m away)",
        "rms_px": {k: _summary(v[2]) for k, v in err.items()},
        "camfit_converged": float(np.mean(np.asarray(res.converged))),
        "camfit_passes_histogram": np.bincount(np.asarray(res.iterations)).tolist(),
        "repeats": repeats, "machine": info,
    }
    for k in ("iterative", "sqpnp"):
        if k in times:
            rec[f"speedup_vs_solvepnp_{k}"] = us[k] / us["camfit"]
            rec[f"cpu_speedup_vs_solvepnp_{k}"] = cpu_us[k] / cpu_us["camfit"]
            rec[f"camfit_rms_not_above_{k}"] = float(np.mean(err["camfit"][2] <= err[k][2] * (1 + 1e-9)))
    return rec


def _devices_record(fn, batched: tuple, shared: tuple, devs: list, repeats: int, one: dict, one_res) -> dict:
    """``fn(*batched, *shared)`` with the batch split over ``devs`` (``camfit.shard_batch``, or ``devices=``
    where the batch does not split evenly): compile time, time per problem, and the speed-up over the
    one-device time ``one`` (``best_of``'s record) of the same call; the largest difference from the
    one-device result ``one_res``."""
    import jax

    B = int(np.shape(batched[0])[0])
    n = len(devs)
    if B % n == 0:
        args, kw = tuple(shard_batch(tuple(batched), devs)) + tuple(shared), {}
    else:
        args, kw = tuple(batched) + tuple(shared), {"devices": devs}
    c0, t0 = time.process_time(), time.perf_counter()
    res = jax.block_until_ready(fn(*args, **kw))
    compile_s, compile_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    t = best_of(lambda: jax.block_until_ready(fn(*args, **kw)), repeats)
    diff = max(float(np.max(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64)), initial=0.0))
               for a, b in zip(jax.tree.leaves(res), jax.tree.leaves(one_res)))
    leaf = jax.tree.leaves(res)[0]
    return {"count": n, "device": f"{devs[0].platform}:{getattr(devs[0], 'device_kind', '')}",
            "layout": "shard_batch" if not kw else "devices= (padded to a multiple of the devices)",
            "result_layout": str(getattr(leaf.sharding, "spec", leaf.sharding)),
            "us_per_problem": t["wall_s"] / B * 1e6, "cpu_us_per_problem": t["cpu_s"] / B * 1e6,
            "one_device_us_per_problem": one["wall_s"] / B * 1e6, "one_device_cpu_us_per_problem": one["cpu_s"] / B * 1e6,
            "speedup_over_one_device": one["wall_s"] / t["wall_s"],
            "compile_s": compile_s, "compile_cpu_s": compile_cpu_s, "max_abs_diff_vs_one_device": diff}


def stereo_corners_default() -> str:
    """The corners of OpenCV's stereo sample (13 pairs, 9 × 6 board) shipped in camfit/data."""
    return str(sample_stereo_9x6() / "corners_9x6_subpix.npz")


def bench_stereo(corners: str | None = None, repeats: int = 20, cache_dir=None, batch: int = 0, noise: float = 0.2,
                 seed: int = 0, devices: int | None = None) -> dict:
    """Target 2 of issue 7: whole stereo calibration, camfit's joint fit against cv2.stereoCalibrate.

    Three settings, each timed for both on the same corners (OpenCV's default criteria, 30 iterations /
    1e-6): from scratch (cv2: flags 0, which runs its own intrinsic start), intrinsics free from a guess
    (cv2: CALIB_USE_INTRINSIC_GUESS; camfit: K and distortion as starts), intrinsics fixed (cv2:
    CALIB_FIX_INTRINSIC; camfit: ``fix_intrinsics=True``); the guesses are cv2.calibrateCamera's.
    With ``batch`` > 0, also ``batch`` rigs from the same corners with Gaussian ``noise`` (px) added
    (rounded to float32, as OpenCV takes them): one batched camfit call from scratch against a loop of
    cv2.stereoCalibrate (flags 0). ``devices`` (N, with ``batch``): also that batch split over N devices
    (time per rig and speed-up over one device).
    """
    import jax

    if devices and batch < 1:
        raise ValueError("argument `devices` splits the batch of rigs over devices: give `batch` as well.")
    jax.config.update("jax_enable_x64", True)
    _enable_cache(cache_dir)
    devs = request_devices(devices) if devices else None
    info = machine_info()
    path = corners or stereo_corners_default()
    obj, size, names, L, R = _stereo_views(path)
    O, Lc, Rc, settings = _stereo_settings(obj, L, R, size)
    out = {name: _stereo_setting(obj, L, R, size, kw, (O, Lc, Rc, cvkw), repeats)
           for name, (kw, cvkw) in settings.items()}
    rec = {"benchmark": "stereo", "corners": os.path.basename(path), "views": len(names), "corners_per_view": len(obj),
           "image_size": list(size), "model": "fx fy cx cy k1 k2 p1 p2 k3 per camera, board pose per view, R T",
           "opencv_criteria": "default (COUNT+EPS, 30, 1e-6)", "settings": out, "repeats": repeats,
           "speedup_vs_stereocalibrate_intrinsics_free": out["intrinsics_free"]["speedup"],
           "speedup_vs_stereocalibrate_intrinsics_fixed": out["intrinsics_fixed"]["speedup"],
           "camfit_from_scratch_vs_stereocalibrate_guess":
               out["intrinsics_free"]["opencv_ms"] / out["from_scratch"]["camfit_ms"],
           "machine": info}
    if batch > 0:
        rec["batch"] = _stereo_batch(obj, L, R, size, O, batch, noise, seed, max(1, repeats // 5), devs)
        if "devices" in rec["batch"]:
            rec["speedup_over_one_device"] = rec["batch"]["devices"]["speedup_over_one_device"]
    rec["machine"]["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    return rec


def _stereo_views(path: str):
    """(board, image size, paired view names, left corners (V, N, 2), right corners) of a corners file."""
    obj, size, views = load_stored_corners(path)
    names = sorted(set(views["left"]) & set(views["right"]))
    if len(names) < 3:
        raise ValueError(f"corners file {path!r} holds {len(names)} paired views; the benchmark needs 3.")
    L = np.stack([views["left"][v] for v in names]).astype(np.float64)
    R = np.stack([views["right"][v] for v in names]).astype(np.float64)
    return obj, size, names, L, R


def _stereo_settings(obj, L, R, size):
    """OpenCV's inputs (float32 lists) and the three settings: name → (camfit's options, stereoCalibrate's)."""
    import cv2

    O = [obj.astype(np.float32).reshape(-1, 1, 3)] * len(L)
    Lc = [x.astype(np.float32).reshape(-1, 1, 2) for x in L]
    Rc = [x.astype(np.float32).reshape(-1, 1, 2) for x in R]
    cal_l = cv2.calibrateCamera(O, Lc, size, None, None)
    cal_r = cv2.calibrateCamera(O, Rc, size, None, None)
    guess = dict(K_left=cal_l[1].copy(), dist_left=cal_l[2].ravel()[:5].copy(), K_right=cal_r[1].copy(),
                 dist_right=cal_r[2].ravel()[:5].copy())
    given = dict(cameraMatrix1=cal_l[1], distCoeffs1=cal_l[2], cameraMatrix2=cal_r[1], distCoeffs2=cal_r[2])
    return O, Lc, Rc, {
        "from_scratch": ({}, dict(cameraMatrix1=None, distCoeffs1=None, cameraMatrix2=None, distCoeffs2=None,
                                  flags=0)),
        "intrinsics_free": (guess, dict(given, flags=cv2.CALIB_USE_INTRINSIC_GUESS)),
        "intrinsics_fixed": ({**guess, "fix_intrinsics": True}, dict(given, flags=cv2.CALIB_FIX_INTRINSIC)),
    }


def _stereo_setting(obj, L, R, size, kw: dict, opencv: tuple, repeats: int) -> dict:
    """One setting of ``bench_stereo``: camfit (options ``kw``) and stereoCalibrate (``opencv``: its board,
    corners and options) timed on the same corners, and how far their answers are apart."""
    import cv2
    import jax

    O, Lc, Rc, cvkw = opencv
    c0, t0 = time.process_time(), time.perf_counter()
    res = jax.block_until_ready(calibrate_stereo(obj, L, R, size, **kw))
    compile_s, compile_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    warm_to_tier_up(lambda: jax.block_until_ready(calibrate_stereo(obj, L, R, size, **kw)))
    t_cf = best_of(lambda: jax.block_until_ready(calibrate_stereo(obj, L, R, size, **kw)), repeats)

    def cv_run():
        # stereoCalibrate writes its results into the camera matrices it is given: pass copies.
        args = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in cvkw.items()}
        return cv2.stereoCalibrate(O, Lc, Rc, imageSize=size, **args)

    rms_cv, K1, D1, K2, D2, Rcv, Tcv = cv_run()[:7]
    t_cv = best_of(cv_run, repeats)
    a = {k: np.asarray(getattr(res, k)) for k in ("K_left", "dist_left", "K_right", "dist_right", "R", "T")}
    return {
        "camfit_ms": t_cf["wall_s"] * 1e3, "camfit_cpu_ms": t_cf["cpu_s"] * 1e3,
        "opencv_ms": t_cv["wall_s"] * 1e3, "opencv_cpu_ms": t_cv["cpu_s"] * 1e3,
        "speedup": t_cv["wall_s"] / t_cf["wall_s"], "cpu_speedup": t_cv["cpu_s"] / t_cf["cpu_s"],
        "compile_s": compile_s, "compile_cpu_s": compile_cpu_s,
        "camfit_rms_px": float(res.rms_px), "opencv_rms_px": float(rms_cv),
        "camfit_iterations": int(res.iterations), "camfit_converged": bool(res.converged),
        "max_abs_diff_vs_opencv": {
            "K": float(max(np.abs(a["K_left"] - K1).max(), np.abs(a["K_right"] - K2).max())),
            "dist": float(max(np.abs(a["dist_left"] - D1.ravel()[:5]).max(),
                              np.abs(a["dist_right"] - D2.ravel()[:5]).max())),
            "R": float(np.abs(a["R"] - Rcv).max()),
            "T": float(np.abs(a["T"] - Tcv.ravel()).max()),
        },
        "camfit": {k: v.tolist() for k, v in a.items()},
    }


def _stereo_batch(obj, L, R, size, O, batch: int, noise: float, seed: int, repeats: int, devs) -> dict:
    """``batch`` noisy copies of the rig: one batched camfit call against a loop of stereoCalibrate."""
    import cv2
    import jax

    rng = np.random.default_rng(seed)
    LB = (L + rng.normal(0, noise, (batch,) + L.shape)).astype(np.float32).astype(np.float64)
    RB = (R + rng.normal(0, noise, (batch,) + R.shape)).astype(np.float32).astype(np.float64)
    c0, t0 = time.process_time(), time.perf_counter()
    resb = jax.block_until_ready(calibrate_stereo(obj, LB, RB, size))
    compile_s, compile_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    t_cf = best_of(lambda: jax.block_until_ready(calibrate_stereo(obj, LB, RB, size)), repeats)
    rms_cv = np.zeros(batch)

    def cv_loop():
        for b in range(batch):
            Lb = [x.astype(np.float32).reshape(-1, 1, 2) for x in LB[b]]
            Rb = [x.astype(np.float32).reshape(-1, 1, 2) for x in RB[b]]
            rms_cv[b] = cv2.stereoCalibrate(O, Lb, Rb, None, None, None, None, size, flags=0)[0]

    t_cv = best_of(cv_loop, 1)
    rms_cf = np.asarray(resb.rms_px)
    rec = {
        "batch": batch, "noise_px": noise, "camfit_ms_per_rig": t_cf["wall_s"] * 1e3 / batch,
        "camfit_cpu_ms_per_rig": t_cf["cpu_s"] * 1e3 / batch,
        "opencv_ms_per_rig": t_cv["wall_s"] * 1e3 / batch, "opencv_cpu_ms_per_rig": t_cv["cpu_s"] * 1e3 / batch,
        "speedup": t_cv["wall_s"] / t_cf["wall_s"], "cpu_speedup": t_cv["cpu_s"] / t_cf["cpu_s"],
        "compile_s": compile_s, "compile_cpu_s": compile_cpu_s,
        "camfit_converged": float(np.mean(np.asarray(resb.converged))),
        "camfit_rms_not_above_opencv": float(np.mean(rms_cf <= rms_cv + 1e-12)),
        "max_rms_excess_over_opencv_px": float(np.max(rms_cf - rms_cv)),
        "camfit_iterations_histogram": np.bincount(np.asarray(resb.iterations)).tolist(),
    }
    if devs is not None:
        d = _devices_record(lambda L_, R_, **k: calibrate_stereo(obj, L_, R_, size, **k), (LB, RB), (), devs,
                            repeats, t_cf, resb)
        d["ms_per_rig"], d["one_device_ms_per_rig"] = d["us_per_problem"] / 1e3, d["one_device_us_per_problem"] / 1e3
        rec["devices"] = d
    return rec


def bench_project(points: int = 1_000_000, repeats: int = 5, seed: int = 0, dtype: str = "float64",
                  cache_dir=None) -> dict:
    """Target 3 of issue 7: projection throughput through the whole chain with the flags."""
    import cv2
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    _enable_cache(cache_dir)
    info = machine_info()
    rng = np.random.default_rng(seed)
    T = look_at(jnp.array([0.4, 1.6, 2.5]), jnp.array([0.0, 1.2, -4.0]), jnp.array([0.0, 1.0, 0.0]))
    pts = rng.uniform(-8, 8, (points, 3)) + np.array([0.0, 1.0, -6.0])   # some behind, some outside the view
    dt = jnp.float64 if dtype == "float64" else jnp.float32
    P = jnp.asarray(pts, dt)
    Tj = T.astype(dt)
    fr = jnp.asarray(FRUSTUM, dt)
    full = jax.jit(lambda p, T, f: project(p, T, f, IMAGE_SIZE))
    fast = jax.jit(lambda p, T, f: project_fast(p, T, f, IMAGE_SIZE))
    rec = {"benchmark": "project", "points": points, "dtype": dtype, "repeats": repeats}
    times, comp = {}, {}
    for name, fn in (("camfit.project", full), ("camfit.project_fast", fast)):
        c0, t0 = time.process_time(), time.perf_counter()
        out = jax.block_until_ready(fn(P, Tj, fr))
        comp[name] = {"first_call_s": time.perf_counter() - t0, "first_call_cpu_s": time.process_time() - c0}
        times[name] = best_of(lambda fn=fn: jax.block_until_ready(fn(P, Tj, fr)), repeats)
        rec[f"{name}_in_front"] = int(np.sum(np.asarray(out.in_front)))
        rec[f"{name}_in_frustum"] = int(np.sum(np.asarray(out.in_frustum)))
    cam = eye_to_opencv(T, jnp.asarray(FRUSTUM), IMAGE_SIZE)
    K, rvec, tvec = (np.asarray(x, np.float64) for x in (cam.K, cam.rvec, cam.tvec))
    box = {}
    times["cv2.projectPoints"] = best_of(
        lambda: box.__setitem__("uv", cv2.projectPoints(pts, rvec, tvec, K, None)[0]), max(1, min(repeats, 3)))
    seen = np.asarray(fast(P, Tj, fr).in_frustum)      # pixels inside the image (far from the z = 0 blow-up)
    uv_cv = box["uv"][seen, 0]
    diff = {k: float(np.max(np.abs(np.asarray(fn(P, Tj, fr).pixels, np.float64)[seen] - uv_cv)))
            for k, fn in (("camfit.project", full), ("camfit.project_fast", fast))}
    rate = {k: points / v["wall_s"] for k, v in times.items()}
    cpu_rate = {k: points / v["cpu_s"] for k, v in times.items()}
    rec.update({
        "points_per_s": rate, "cpu_points_per_s": cpu_rate,
        "speedup_vs_projectpoints": {k: rate[k] / rate["cv2.projectPoints"] for k in rate if k.startswith("camfit")},
        "cpu_speedup_vs_projectpoints": {k: cpu_rate[k] / cpu_rate["cv2.projectPoints"]
                                         for k in rate if k.startswith("camfit")},
        "first_call": comp, "max_pixel_difference_vs_opencv_in_frustum": diff,
        "note": "cv2.projectPoints returns pixels only (no in-front / in-frustum flags); camfit computes the flags too",
        "machine": info,
    })
    rec["machine"]["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    return rec


def bench_scaling(batches=(1, 10, 100, 1000, 10000), points_list=(10, 100, 1000, 10000), scaling_points: int = 50,
                  scaling_batch: int = 100, repeats: int = 5, seed: int = 0, out_dir=None, cache_dir=None) -> dict:
    """Target 4 of issue 7: time per problem against the batch size and against the points per problem."""
    import cv2
    import jax
    import jax.numpy as jnp


    jax.config.update("jax_enable_x64", True)
    _enable_cache(cache_dir)
    info = machine_info()

    def one(batch, points):
        pts, pix, _, K = pose_problems(batch, points, 0.5, seed)
        P, X, Kj = jnp.asarray(pts), jnp.asarray(pix), jnp.asarray(K)
        c0, t0 = time.process_time(), time.perf_counter()
        jax.block_until_ready(fit_pose_batch(P, X, Kj))
        first = time.perf_counter() - t0, time.process_time() - c0
        # Short runs need more repeats to be seen at all.
        reps = max(repeats, min(200, int(2e5 // max(batch * points, 1))))
        t = best_of(lambda: jax.block_until_ready(fit_pose_batch(P, X, Kj)), reps)
        row = {"batch": batch, "points": points, "first_call_s": first[0], "first_call_cpu_s": first[1],
               "camfit_us": t["wall_s"] / batch * 1e6, "camfit_cpu_us": t["cpu_s"] / batch * 1e6}
        m = max(1, min(batch, int(2e4 // points), 500))   # OpenCV's cost per problem does not depend on B
        for name, flag in (("iterative", cv2.SOLVEPNP_ITERATIVE), ("sqpnp", cv2.SOLVEPNP_SQPNP)):
            def loop(flag=flag):
                for i in range(m):
                    cv2.solvePnP(pts[i], pix[i], K, None, flags=flag)
            tt = best_of(loop, 3)
            row[f"{name}_us"] = tt["wall_s"] / m * 1e6
            row[f"{name}_cpu_us"] = tt["cpu_s"] / m * 1e6
        return row

    by_batch = [one(b, scaling_points) for b in batches]
    by_points = [one(scaling_batch, n) for n in points_list]
    rec = {"benchmark": "scaling", "by_batch": by_batch, "by_points": by_points, "repeats": repeats,
           "scaling_points": scaling_points, "scaling_batch": scaling_batch, "machine": info}
    rec["machine"]["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    if out_dir:
        os.makedirs(out_dir, exist_ok=True)
        # Recorded relative to the working directory, so no machine path lands in a committed record.
        rec["plot"] = os.path.relpath(plot_scaling(rec, os.path.join(out_dir, "scaling.png")))
    return rec


def plot_scaling(rec: dict, path: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    styles = (("camfit", "camfit fit_pose_batch", "C0", "o"), ("iterative", "cv2 SOLVEPNP_ITERATIVE", "C3", "s"),
              ("sqpnp", "cv2 SOLVEPNP_SQPNP", "C2", "^"))
    for ax, key, rows, label in ((axes[0], "batch", rec["by_batch"], f"batch size B ({rec['scaling_points']} points)"),
                                 (axes[1], "points", rec["by_points"],
                                  f"points per problem N (batch {rec['scaling_batch']})")):
        x = np.array([r[key] for r in rows])
        for name, lab, col, mk in styles:
            ax.loglog(x, [r[f"{name}_cpu_us"] for r in rows], marker=mk, color=col, label=lab + " (CPU time)")
            ax.loglog(x, [r[f"{name}_us"] for r in rows], marker=mk, color=col, ls=":", alpha=0.6,
                      label=lab + " (wall)")
        if key == "points":
            y0 = rows[-1]["camfit_cpu_us"]
            ax.loglog(x, y0 * x / x[-1], color="0.5", ls="--", label="∝ N (linear)")
        ax.set_xlabel(label)
        ax.set_ylabel("µs per problem")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_title("time per problem vs batch size")
    axes[1].set_title("time per problem vs points")
    axes[1].legend(fontsize=7, loc="upper left")
    m = rec["machine"]
    fig.suptitle(f"camfit vs OpenCV pose fits, {m['cpu_model']} ({m['nproc']} cores), load {m['load_average'][0]}",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------
# Command line


def _devices_lines(d, what: str) -> list[str]:
    if not d:
        return []
    return [f"  on {d['count']} devices ({d['device']}, {d['layout']}): {d['us_per_problem']:.2f} us/{what} "
            f"(one device {d['one_device_us_per_problem']:.2f}): {d['speedup_over_one_device']:.2f}x; compile "
            f"{d['compile_s']:.1f} s; max |difference| from one device {d['max_abs_diff_vs_one_device']:.1e}"]


def summary_lines(rec: dict) -> list[str]:
    if rec["benchmark"] == "pose":
        us, cu = rec["us_per_problem"], rec["cpu_us_per_problem"]
        lines = [f"pose: {rec['batch']} problems x {rec['points']} points, {rec['noise_px']} px noise, {rec['dtype']}",
                 f"  compile {rec['compile_s']:.2f} s (CPU {rec['compile_cpu_s']:.2f} s)"]
        for k in us:
            lines.append(f"  {k:10s} {us[k]:9.2f} us/problem (CPU {cu[k]:8.2f})  max rot err "
                         f"{rec['max_rotation_error_deg'][k]:.4f} deg  "
                         f"max pos err {rec['max_translation_error'][k]:.5f}")
        for k in ("iterative", "sqpnp"):
            if f"speedup_vs_solvepnp_{k}" in rec:
                lines.append(f"  speedup vs solvePnP {k}: {rec[f'speedup_vs_solvepnp_{k}']:.1f}x wall, "
                             f"{rec[f'cpu_speedup_vs_solvepnp_{k}']:.1f}x CPU time")
        lines += _devices_lines(rec.get("devices"), "problem")
        return lines
    if rec["benchmark"] == "stereo":
        lines = [f"stereo calibration: {rec['views']} views x {rec['corners_per_view']} corners x 2 cameras "
                 f"({rec['corners']})"]
        for k, v in rec["settings"].items():
            lines.append(f"  {k:17s} camfit {v['camfit_ms']:7.2f} ms (CPU {v['camfit_cpu_ms']:6.2f})  "
                         f"cv2.stereoCalibrate {v['opencv_ms']:7.2f} ms (CPU {v['opencv_cpu_ms']:6.2f})  "
                         f"{v['speedup']:.1f}x wall, {v['cpu_speedup']:.1f}x CPU  "
                         f"RMS {v['camfit_rms_px']:.9f} / {v['opencv_rms_px']:.9f} px  compile {v['compile_s']:.1f} s")
        if "batch" in rec:
            b = rec["batch"]
            lines.append(f"  batch of {b['batch']} rigs ({b['noise_px']} px noise): camfit {b['camfit_ms_per_rig']:.2f} "
                         f"ms/rig, cv2.stereoCalibrate loop {b['opencv_ms_per_rig']:.2f} ms/rig: {b['speedup']:.1f}x "
                         f"wall, {b['cpu_speedup']:.1f}x CPU; RMS not above OpenCV's on "
                         f"{100 * b['camfit_rms_not_above_opencv']:.0f}%")
            lines += _devices_lines(b.get("devices"), "rig")
        return lines
    if rec["benchmark"] == "project":
        lines = [f"project: {rec['points']} points, {rec['dtype']}"]
        for k, v in rec["points_per_s"].items():
            lines.append(f"  {k:20s} {v / 1e6:9.1f} M points/s (CPU {rec['cpu_points_per_s'][k] / 1e6:.1f})")
        for k, v in rec["speedup_vs_projectpoints"].items():
            lines.append(f"  speedup {k} vs cv2.projectPoints: {v:.1f}x wall, "
                         f"{rec['cpu_speedup_vs_projectpoints'][k]:.1f}x CPU time")
        return lines
    lines = ["scaling (us per problem, CPU time; camfit / iterative / sqpnp)"]
    for r in rec["by_batch"] + rec["by_points"]:
        lines.append(f"  B={r['batch']:6d} N={r['points']:6d}: {r['camfit_cpu_us']:10.2f} "
                     f"{r['iterative_cpu_us']:10.2f} {r['sqpnp_cpu_us']:10.2f}")
    if "plot" in rec:
        lines.append(f"  plot: {rec['plot']}")
    return lines

