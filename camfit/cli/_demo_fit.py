"""The fitting half of ``camfit demo``: recover the rig from its projections, with no initial guess."""

from __future__ import annotations

import os
import sys

import numpy as np

from ..camera import eye_transform, project
from ..fit import FitModel, fit, make_problem, result_to_dict
from ..geometry import ypr_to_matrix
from .main import output_errors

NOISE_PX = 0.3
POSE_TOL = 1e-6


def fit_report(scene: dict, args, out=sys.stdout) -> bool:
    import jax

    jax.config.update("jax_enable_x64", True)
    rng = np.random.default_rng(args.seed)
    W, H = scene["image_size"]
    Ts, obs = _observations(scene, rng)
    problem = make_problem(scene["points"], obs, (W, H))
    print(f"\nFit: {len(Ts)} rig poses × 2 eyes, {problem.structure.n_obs} observations with {NOISE_PX} px noise, "
          "no initial guess (linear start, then Levenberg–Marquardt in tangent space)", file=out)
    res = fit(problem, FitModel(stereo="ipd", frustum="shared"))
    d = result_to_dict(res)
    print(f"  status: {'converged' if res.converged else 'NOT converged'} in {res.iterations} iterations; "
          f"RMS {res.rms_px:.4f} px (noise {NOISE_PX} px)", file=out)
    rows = _parameter_rows(scene, Ts, res, d)
    print(f"  {'parameter':24s} {'truth':>12s} {'estimate':>12s} {'std dev':>10s} {'error':>10s} {'err/std':>8s}",
          file=out)
    for name, t, est, sd in rows:
        print(f"  {name:24s} {t:12.5f} {est:12.5f} {sd:10.5f} {est - t:10.5f} {(est - t) / sd:8.2f}", file=out)
    print("  not identifiable from 2D projections: " + ", ".join(res.unidentifiable) +
          " (only l/|n|, r/|n|, b/|n|, t/|n| reach the image; n and f stay at their given values)", file=out)
    worst, rms_cv = _opencv_check(obs, scene["points"], d)
    print(f"  OpenCV check: cv2.projectPoints of the fitted cameras gives RMS {rms_cv:.6f} px "
          f"(camfit {res.rms_px:.6f}); per-image cv2.solvePnP differs from the joint stereo fit by at most "
          f"{worst:.2e} (rotation entries / metres) — the noise, as expected for a joint fit", file=out)
    ok = res.converged and abs(rms_cv - res.rms_px) < 1e-9
    errs = [(est - t) / sd for _, t, est, sd in rows]
    ok = ok and max(abs(e) for e in errs) < 5
    print(f"  fit check {'PASS' if ok else 'FAIL'} (converged, OpenCV reprojection equal to 1e-9 px, "
          "every error within 5 standard deviations)", file=out)
    fig_path = os.path.join(args.out, "demo_residuals.png")
    with output_errors(args.out, "--out"):
        os.makedirs(args.out, exist_ok=True)
        _figure(obs, res, (W, H), fig_path)
    print(f"  residual figure: {fig_path}", file=out)
    return ok


def _observations(scene: dict, rng):
    """Three rig poses (the head turns and moves a little between them; the IPD and frustum stay) and each
    eye's noisy pixels of the points in its frustum: (T_eye_world per pose, observations)."""
    W, H = scene["image_size"]
    frustum, ipd, pts = scene["frustum"], scene["ipd"], scene["points"]
    T0 = np.asarray(scene["T"])
    Ts = [T0]
    for _ in range(2):
        dR = np.asarray(ypr_to_matrix(*rng.uniform(-0.12, 0.12, 3)))
        R = T0[:3, :3].T @ dR
        e = -T0[:3, :3].T @ T0[:3, 3] + rng.normal(size=3) * 0.05
        Ts.append(np.asarray(eye_transform(e, R)))
    obs = []
    for k, T in enumerate(Ts):
        for which in ("left", "right"):
            pr = project(pts, T, frustum, (W, H), ipd=ipd, which=which)
            keep = np.nonzero(np.asarray(pr.in_frustum))[0]
            px = np.asarray(pr.pixels)[keep] + rng.normal(size=(len(keep), 2)) * NOISE_PX
            obs.append(dict(eye=which, rig_pose=k, point_index=keep.tolist(), pixels=px.tolist()))
    return Ts, obs


def _parameter_rows(scene: dict, Ts, res, d: dict) -> list:
    """(name, truth, estimate, standard deviation) of the IPD, the frustum's tangents and each eye position."""
    frustum, ipd = scene["frustum"], scene["ipd"]
    tans_true = np.asarray(frustum[:4]) / -frustum[4]
    rows = [("ipd [mm]", ipd * 1e3, d["ipd"] * 1e3, res.stddev["ipd"] * 1e3)]
    for name, sym, tv in zip(("tan_left", "tan_right", "tan_down", "tan_up"), "lrbt", tans_true):
        key = f"frustum.shared.{name}"
        rows.append((f"{name} = {sym}/|n|", tv, res.param(key), res.stddev[key]))
    for k, T in enumerate(Ts):
        e_true = -T[:3, :3].T @ T[:3, 3]
        for c, i in zip("xyz", range(3)):
            key = f"rig_pose[{k}].position.{c}"
            rows.append((f"pose {k} e_{c} [mm]", e_true[i] * 1e3, d["rig_poses"][k]["position"][i] * 1e3,
                         res.stddev[key] * 1e3))
    return rows


def _opencv_check(obs, pts, d: dict):
    """(largest difference of a per-image cv2.solvePnP from the fitted poses, cv2.projectPoints' RMS of the
    fitted cameras)."""
    import cv2

    worst = 0.0
    for ob in obs:
        eye = d["eyes"]["left" if ob["eye"] == "left" else "right"]
        K = np.array(eye["opencv"]["K"])
        ours = eye["opencv"]["poses"][ob["rig_pose"]]
        ok, rvec, tvec = cv2.solvePnP(pts[ob["point_index"]], np.array(ob["pixels"]), K, None,
                                      rvec=np.array(ours["rvec"]), tvec=np.array(ours["tvec"]),
                                      useExtrinsicGuess=False, flags=cv2.SOLVEPNP_ITERATIVE)
        R_cv = cv2.Rodrigues(rvec)[0]
        R_us = cv2.Rodrigues(np.array(ours["rvec"]))[0]
        worst = max(worst, float(np.max(np.abs(R_cv - R_us))), float(np.max(np.abs(tvec.ravel() - ours["tvec"]))))
    # Each eye's pose is fitted jointly with the other eye and the IPD, so it differs from a
    # per-image solvePnP by the noise; the honest check is the joint cost: OpenCV reprojects our
    # cameras to the same residuals.
    rms_cv = []
    for ob in obs:
        eye = d["eyes"][ob["eye"]]
        p = eye["opencv"]["poses"][ob["rig_pose"]]
        uv, _ = cv2.projectPoints(pts[ob["point_index"]], np.array(p["rvec"]), np.array(p["tvec"]),
                                  np.array(eye["opencv"]["K"]), None)
        rms_cv.append(np.sum((uv[:, 0] - np.array(ob["pixels"])) ** 2, 1))
    return worst, float(np.sqrt(np.mean(np.concatenate(rms_cv))))


def _figure(obs, res, size, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    W, H = size
    fig, axes = plt.subplots(1, 2, figsize=(12, 5), constrained_layout=True)
    start = 0
    r = res.residuals_px
    scale = 0.06 * W / max(float(np.max(np.linalg.norm(r, axis=1))), 1e-12)
    for ob in obs:
        n = len(ob["point_index"])
        ax = axes[0 if ob["eye"] == "left" else 1]
        px = np.array(ob["pixels"])
        rr = r[start:start + n]
        ax.quiver(px[:, 0], px[:, 1], rr[:, 0] * scale, rr[:, 1] * scale, angles="xy", scale_units="xy", scale=1,
                  width=0.003, color=f"C{ob['rig_pose']}", label=f"rig pose {ob['rig_pose']}")
        start += n
    for ax, name in zip(axes, ("left", "right")):
        ax.set_xlim(0, W)
        ax.set_ylim(H, 0)
        ax.set_aspect("equal")
        ax.set_title(f"{name} eye: residuals (predicted − observed) × {scale:.0f}")
        ax.set_xlabel("u [px]")
        ax.set_ylabel("v [px]")
        ax.legend(loc="lower right", fontsize=8)
    fig.suptitle(f"camfit demo fit — RMS {res.rms_px:.3f} px")
    fig.savefig(path, dpi=90)
    plt.close(fig)
