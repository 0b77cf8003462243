"""What a calibration writes: the RESULT.json ``calibration`` section, calibration.yml (cv2.FileStorage),
calibration.json of the joint fast path, and the printed summaries (``uncertainty_summary``: mrcal's projection
uncertainty)."""

from __future__ import annotations

import numpy as np

from ..camera._distortion import radial_monotonic_over_image
from ..fit._result import result_to_dict
from ._opencv_yaml import stereo_record
from ._stereo_fast import INTRINSIC_NAMES
from ._uncertainty import uncertainty_maps


def camera_section(res) -> dict:
    """K, distortion, RMS, standard deviations and the radial-monotonicity check of one fitted camera."""
    e = result_to_dict(res)["eyes"]["mono"]
    mono = radial_monotonic_over_image(np.array(e["opencv"]["dist"]), np.array(e["opencv"]["K"]),
                                       res.structure.image_size)
    r_limit = float(np.asarray(mono.r_limit))
    return dict(K=e["opencv"]["K"], dist=e["opencv"]["dist"], rms_px=res.rms_px, converged=res.converged,
                iterations=res.iterations, stddev={k: v for k, v in res.stddev.items() if not k.startswith("rig")},
                radial_monotonic=bool(np.asarray(mono.monotonic)),
                radial_limit_normalized=None if not np.isfinite(r_limit) else r_limit,
                image_max_radius_normalized=float(np.asarray(mono.r_max)))


def calibration_section(cal) -> dict:
    """The ``calibration`` section of RESULT.json: each camera, the stereo relation (free R, T and seed IPD)."""
    out = dict(image_size=list(cal.image_size), views=list(cal.views), not_found=cal.not_found,
               left=camera_section(cal.left))
    if cal.right is not None:
        out["right"] = camera_section(cal.right)
        free = result_to_dict(cal.stereo_free)
        out["stereo"] = dict(
            free=dict(label="sequential: each camera alone, then free R, T with the intrinsics held",
                      rms_px=cal.stereo_free.rms_px, R=free["stereo_opencv"]["R"], T=free["stereo_opencv"]["T"],
                      baseline_m=free["ipd"]))
        if cal.stereo_ipd is not None:
            ipd = result_to_dict(cal.stereo_ipd)
            out["stereo"]["seed_ipd"] = dict(
                label="the seed's IPD model: parallel eyes offset on x only (not a calibration of a real rig)",
                rms_px=cal.stereo_ipd.rms_px, ipd_m=ipd["ipd"], stddev_m=cal.stereo_ipd.stddev.get("ipd"))
    return out


def write_calibration_yaml(cal, path) -> str:
    """calibration.yml (cv2.FileStorage) of a ``Calibration``."""
    import cv2  # here: most commands never need OpenCV, and its import is long
    sec = calibration_section(cal)
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", int(cal.image_size[0]))
    fs.write("image_height", int(cal.image_size[1]))
    fs.write("camera_matrix_left", np.array(sec["left"]["K"]))
    fs.write("dist_coeffs_left", np.array(sec["left"]["dist"]).reshape(1, -1))
    fs.write("rms_left", float(sec["left"]["rms_px"]))
    if "right" in sec:
        fs.write("camera_matrix_right", np.array(sec["right"]["K"]))
        fs.write("dist_coeffs_right", np.array(sec["right"]["dist"]).reshape(1, -1))
        fs.write("rms_right", float(sec["right"]["rms_px"]))
        fs.write("R", np.array(sec["stereo"]["free"]["R"]))
        fs.write("T", np.array(sec["stereo"]["free"]["T"]).reshape(3, 1))
        fs.write("rms_stereo", float(sec["stereo"]["free"]["rms_px"]))
        if "seed_ipd" in sec["stereo"]:
            fs.write("seed_ipd_m", float(sec["stereo"]["seed_ipd"]["ipd_m"]))
            fs.write("rms_seed_ipd", float(sec["stereo"]["seed_ipd"]["rms_px"]))
    fs.release()
    return path


def calibration_summary(cal) -> str:
    """The readable lines ``camfit calibrate`` prints for a ``Calibration``."""
    sec = calibration_section(cal)
    lines = []
    for eye in ("left", "right"):
        if eye in sec:
            c = sec[eye]
            K = c["K"]
            lines.append(f"{eye}: fx={K[0][0]:.4f} fy={K[1][1]:.4f} cx={K[0][2]:.4f} cy={K[1][2]:.4f} "
                         f"dist={np.round(c['dist'], 6).tolist()} RMS {c['rms_px']:.4f} px")
            mono = ("monotonic over the image" if c["radial_monotonic"] else
                    f"NOT monotonic: r·radial(r) turns back at normalised radius {c['radial_limit_normalized']:.4f}")
            lines.append(f"      radial model {mono} (image corners reach r = {c['image_max_radius_normalized']:.4f})")
    if "stereo" in sec:
        f = sec["stereo"]["free"]
        lines.append(f"stereo (sequential fit), free R,T:   T = {np.round(f['T'], 6).tolist()} m (baseline "
                     f"{f['baseline_m'] * 1000:.3f} mm), RMS {f['rms_px']:.4f} px")
        if "seed_ipd" in sec["stereo"]:
            s = sec["stereo"]["seed_ipd"]
            lines.append(f"seed IPD model (on request; eyes parallel, offset on x̂ only): t = {s['ipd_m'] * 1000:.3f} mm,"
                         f" RMS {s['rms_px']:.4f} px")
    return "\n".join(lines)


def uncertainty_summary(res, image_size, maps: dict | None = None) -> str:
    """The line ``camfit calibrate`` prints for a joint fit's result ``res``: each camera's projection uncertainty
    (mrcal's method, ``_uncertainty.uncertainty_maps``) at the image centre and the worst inside the region its
    board corners cover."""
    maps = uncertainty_maps(res, image_size) if maps is None else maps
    parts = [f"{name} {m.grid_stddev[4]:.3f} px at the centre, at most "
             f"{float(np.max(m.stddev[m.inside])) if np.any(m.inside) else float('nan'):.3f} px inside the corners' "
             "region" if np.all(np.isfinite(m.stddev)) else
             f"{name} undetermined (the views leave some of the model's parameters undetermined, their σ NaN: "
             "hold them with --fix or choose a model with fewer coefficients)" for name, m in maps.items()]
    return "projection uncertainty (mrcal's method; 1σ, worst direction, a point at infinity): " + "; ".join(parts)


def next_view_summary(suggested) -> str:
    """The lines ``camfit calibrate --suggest N`` prints: each suggested board pose (``_next_view.NextView``,
    board → left camera) and the mean projection uncertainty it would leave."""
    lines = [f"suggested next views (mean projection uncertainty now {suggested.current_px:.3f} px; board → left "
             "camera, rvec [rad], tvec [board units]):"]
    for i, (r, t, m) in enumerate(zip(suggested.rvecs, suggested.tvecs, suggested.mean_stddev_px), 1):
        lines.append(f"  {i}: rvec {np.round(r, 3).tolist()} tvec {np.round(t, 3).tolist()} -> {m:.3f} px")
    return "\n".join(lines)


def fast_calibration_dict(res, pairs, size, fix, seconds) -> dict:
    """calibration.json of the joint stereo fit (``calibrate_stereo``): K, dist, σ, R, T, per-view RMS."""
    out = {"model": "joint stereo calibration (camfit.calibrate_stereo_fast; cv2.stereoCalibrate's model)",
           "image_size": list(size), "views": pairs, "fixed_at_zero": sorted(fix), "rms_px": float(res.rms_px),
           "converged": bool(res.converged), "iterations": int(res.iterations),
           "per_view_rms_px": {v: np.asarray(res.per_view_rms_px[i]).tolist() for i, v in enumerate(pairs)},
           "seconds": seconds}
    for eye, K, D, sd in (("left", res.K_left, res.dist_left, res.stddev_left),
                          ("right", res.K_right, res.dist_right, res.stddev_right)):
        out[eye] = {"K": np.asarray(K).tolist(), "dist": np.asarray(D).tolist(),
                    "stddev": dict(zip(INTRINSIC_NAMES, np.asarray(sd).tolist()))}
    out["stereo"] = {"R": np.asarray(res.R).tolist(), "T": np.asarray(res.T).tolist(),
                     "baseline": float(np.linalg.norm(np.asarray(res.T))),
                     "stddev_rotvec_rad": np.asarray(res.stddev_R).tolist(), "stddev_T": np.asarray(res.stddev_T).tolist()}
    return out


def write_fast_yaml(out: dict, path) -> str:
    """calibration.yml (cv2.FileStorage) of ``fast_calibration_dict``'s record."""
    import cv2  # here: most commands never need OpenCV, and its import is long
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", int(out["image_size"][0]))
    fs.write("image_height", int(out["image_size"][1]))
    for eye in ("left", "right"):
        fs.write(f"camera_matrix_{eye}", np.array(out[eye]["K"]))
        fs.write(f"dist_coeffs_{eye}", np.array(out[eye]["dist"]).reshape(1, -1))
    fs.write("R", np.array(out["stereo"]["R"]))
    fs.write("T", np.array(out["stereo"]["T"]).reshape(3, 1))
    fs.write("rms_stereo", float(out["rms_px"]))
    fs.release()
    return path


class _SequentialStereo:
    """The fields ``stereo_record`` reads, from a sequential ``Calibration`` (σ of the intrinsics: NaN, the
    general fitter reports them in frustum-tangent units; the joint fit gives them in pixels)."""

    def __init__(self, cal):
        sec = calibration_section(cal)
        n = len(cal.object_points)
        r = np.asarray(cal.stereo_free.residuals_px).reshape(-1, n, 2)
        e = np.sqrt(np.mean(np.sum(r ** 2, -1), -1)).reshape(-1, 2)   # images alternate left, right per view
        self.K_left, self.dist_left = np.array(sec["left"]["K"]), np.array(sec["left"]["dist"])
        self.K_right, self.dist_right = np.array(sec["right"]["K"]), np.array(sec["right"]["dist"])
        self.R, self.T = np.array(sec["stereo"]["free"]["R"]), np.array(sec["stereo"]["free"]["T"])
        self.rms_px, self.per_view_rms_px = cal.stereo_free.rms_px, e
        nd = len(self.dist_left)
        self.stddev_left = self.stddev_right = np.full(4 + nd, np.nan)
        self.stddev_R = self.stddev_T = np.full(3, np.nan)
        self.converged, self.iterations = cal.stereo_free.converged, cal.stereo_free.iterations


def sequential_record(cal, *, units: str = "m", fixed=(), alpha: float = -1.0) -> dict:
    """The OpenCV-named record (``stereo_record``) of a sequential stereo ``Calibration``."""
    extra = {}
    if cal.stereo_ipd is not None:
        extra = dict(seed_ipd_model="parallel eyes offset on x only (the seed's model; on request)",
                     seed_ipd=float(result_to_dict(cal.stereo_ipd)["ipd"]), seed_ipd_rms=float(cal.stereo_ipd.rms_px))
    return stereo_record(_SequentialStereo(cal), cal.image_size, cal.views, units=units, method="sequential",
                         fixed=fixed, alpha=alpha, extra=extra)
