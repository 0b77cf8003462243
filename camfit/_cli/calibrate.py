"""``camfit calibrate``: calibrate a camera or stereo rig from chessboard images or stored corners.

Writes RESULT.json (the format of ``camfit fit``, plus a ``calibration`` section
with each camera's own fit and the stereo models side by side), an OpenCV-style
calibration.yml, and figures: residual vectors over the image, per-view RMS
bars, and detected vs reprojected corners on one image.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from .main import InputError

EXAMPLES = """examples:
  camfit calibrate --left 'data/left*.jpg' --right 'data/right*.jpg' --board 9x6 --square 0.025 -o calib
  camfit calibrate --corners corners_9x6_subpix.npz -o calib
  camfit calibrate --left 'cam/*.png' --board 9x6 --square 0.025 --fix k3=0 -o calib   (one camera)
  camfit calibrate --corners corners_9x6_subpix.npz --fast -o calib      (joint stereo fit in seconds)
"""


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="calibrate a camera / stereo rig from chessboard images or corners",
                       description=__doc__.split("\n\n", 1)[0], epilog=EXAMPLES,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--left", help="glob of left (or single-camera) images")
    p.add_argument("--right", help="glob of right images (optional)")
    p.add_argument("--corners", help="stored corners (.npz or .json) instead of images")
    p.add_argument("--board", default="9x6", help="inner corners COLSxROWS (default 9x6)")
    p.add_argument("--square", type=float, default=0.025, help="square size in metres (default 0.025)")
    p.add_argument("--distortion", default="radtan5", choices=("none", "radtan5", "rational8"))
    p.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE",
                   help="hold a coefficient fixed, e.g. k3=0 (as CALIB_FIX_K3); repeatable")
    p.add_argument("--solver", default="optimistix.levenberg_marquardt")
    p.add_argument("-o", "--out", default="camfit-calib", help="output folder (default camfit-calib)")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--fast", action="store_true",
                   help="stereo only: one joint fit of everything (camfit.calibrate_stereo_fast, "
                        "cv2.stereoCalibrate's model, radtan5) instead of the per-camera fits, the free and the "
                        "seed-IPD stereo fits; seconds instead of about a minute of compilation")
    p.set_defaults(func=run)


def _parse_fix(items):
    out = {}
    for it in items:
        if "=" not in it:
            raise InputError(f"option `--fix {it}` must be NAME=VALUE, e.g. k3=0.")
        k, v = it.split("=", 1)
        try:
            out[k.strip()] = float(v)
        except ValueError as err:
            raise InputError(f"option `--fix {it}` has a value that is not a number.") from err
    return out


def _corners_from_images(args, board):
    from .._calibrate import detect_corners, find_images, progress_bar, view_key

    views = {}
    size = None
    for eye, pattern in (("left", args.left), ("right", args.right)):
        if not pattern:
            continue
        paths = find_images(pattern)
        print(f"detecting {board[0]}×{board[1]} corners in {len(paths)} {eye} images …", file=sys.stderr)
        found = detect_corners(paths, board, progress=progress_bar)
        s = found.pop("__image_size__")
        if s is None:
            raise InputError(f"option `--{eye}`: no image could be read.")
        if size is not None and s != size:
            raise InputError(f"option `--{eye}`: images are {s[0]}×{s[1]}, the left ones {size[0]}×{size[1]}.")
        size = s
        views[eye] = {view_key(p): c for p, c in found.items()}
        views.setdefault("paths", {})[eye] = {view_key(p): p for p in found}
    return size, views


def run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    from .._calibrate import board_object_points, load_stored_corners, run_calibration
    from .._fit_report import result_to_dict

    fix = _parse_fix(args.fix)
    try:
        cols, rows = (int(v) for v in args.board.lower().split("x"))
    except ValueError as err:
        raise InputError(f"option `--board` must be COLSxROWS such as 9x6, got {args.board!r}.") from err
    paths = {}
    try:
        if args.corners:
            obj, size, views = load_stored_corners(args.corners)
        elif args.left:
            obj = board_object_points(cols, rows, args.square)
            size, views = _corners_from_images(args, (cols, rows))
            paths = views.pop("paths", {})
        else:
            raise InputError("give `--left` (and optionally `--right`) image globs, or `--corners`.")
        if args.fast:
            return _run_fast(args, obj, size, views, fix)
        cal = run_calibration(obj, size, views, distortion=args.distortion, fix=fix, solver=args.solver,
                              progress=lambda m: print(m, file=sys.stderr))
    except ValueError as err:
        raise InputError(str(err)) from err
    os.makedirs(args.out, exist_ok=True)
    main = cal.stereo_free or cal.left
    d = result_to_dict(main)
    d["calibration"] = calibration_section(cal)
    with open(os.path.join(args.out, "RESULT.json"), "w") as fh:
        json.dump(d, fh, indent=1)
    write_yaml(cal, os.path.join(args.out, "calibration.yml"))
    print(summary(cal))
    if cal.not_found:
        print(f"board not found in {len(cal.not_found)} images: {', '.join(cal.not_found)}")
    if not args.no_figures:
        for f in figures(cal, args.out, paths):
            print(f"figure: {f}")
    print(f"wrote {os.path.join(args.out, 'RESULT.json')} and {os.path.join(args.out, 'calibration.yml')}")
    ok = cal.left.converged and (cal.right is None or (cal.right.converged and cal.stereo_free.converged))
    return 0 if ok else 1


def _camera(res):
    from .._fit_report import result_to_dict

    from .._distortion import radial_monotonic_over_image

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
    from .._fit_report import result_to_dict

    out = dict(image_size=list(cal.image_size), views=list(cal.views), not_found=cal.not_found,
               left=_camera(cal.left))
    if cal.right is not None:
        out["right"] = _camera(cal.right)
        free = result_to_dict(cal.stereo_free)
        ipd = result_to_dict(cal.stereo_ipd)
        out["stereo"] = dict(
            free=dict(rms_px=cal.stereo_free.rms_px, R=free["stereo_opencv"]["R"], T=free["stereo_opencv"]["T"],
                      baseline_m=free["ipd"]),
            seed_ipd=dict(rms_px=cal.stereo_ipd.rms_px, ipd_m=ipd["ipd"], stddev_m=cal.stereo_ipd.stddev.get("ipd")),
        )
    return out


def _run_fast(args, obj, size, views, fix) -> int:
    """``--fast``: the joint stereo calibration of ``camfit.calibrate_stereo_fast``."""
    import time

    import cv2
    import jax

    from .._fast_stereo import INTRINSIC_NAMES, calibrate_stereo_fast

    if args.distortion != "radtan5":
        raise InputError("option `--fast` fits OpenCV's 5-coefficient model: use it with --distortion radtan5.")
    bad = [k for k, v in fix.items() if v != 0.0]
    if bad:
        raise InputError(f"option `--fast` holds coefficients at 0 only (the start); got --fix {bad[0]}={fix[bad[0]]}.")
    left = {v: c for v, c in views.get("left", {}).items() if c is not None}
    right = {v: c for v, c in views.get("right", {}).items() if c is not None}
    pairs = sorted(set(left) & set(right))
    if len(pairs) < 3:
        raise InputError(f"option `--fast` needs a stereo pair of views with the board in both images in at least 3 "
                         f"views; found {len(pairs)}.")
    L = np.stack([left[v] for v in pairs]).astype(np.float64)
    R = np.stack([right[v] for v in pairs]).astype(np.float64)
    print(f"fitting the stereo rig jointly on {len(pairs)} paired views (fast path) …", file=sys.stderr)
    t0 = time.perf_counter()
    res = jax.block_until_ready(calibrate_stereo_fast(obj, L, R, size, fix=tuple(fix)))
    t1 = time.perf_counter()
    jax.block_until_ready(calibrate_stereo_fast(obj, L, R, size, fix=tuple(fix)))
    t2 = time.perf_counter()
    os.makedirs(args.out, exist_ok=True)
    out = {"model": "joint stereo calibration (camfit.calibrate_stereo_fast; cv2.stereoCalibrate's model)",
           "image_size": list(size), "views": pairs, "fixed_at_zero": sorted(fix), "rms_px": float(res.rms),
           "converged": bool(res.converged), "iterations": int(res.iterations),
           "per_view_rms_px": {v: np.asarray(res.per_view_rms[i]).tolist() for i, v in enumerate(pairs)},
           "seconds": {"first_call_with_compilation": t1 - t0, "second_call": t2 - t1}}
    for eye, K, D, sd in (("left", res.K_left, res.dist_left, res.stddev_left),
                          ("right", res.K_right, res.dist_right, res.stddev_right)):
        out[eye] = {"K": np.asarray(K).tolist(), "dist": np.asarray(D).tolist(),
                    "stddev": dict(zip(INTRINSIC_NAMES, np.asarray(sd).tolist()))}
    out["stereo"] = {"R": np.asarray(res.R).tolist(), "T": np.asarray(res.T).tolist(),
                     "baseline": float(np.linalg.norm(np.asarray(res.T))),
                     "stddev_rotvec_rad": np.asarray(res.stddev_R).tolist(), "stddev_T": np.asarray(res.stddev_T).tolist()}
    with open(os.path.join(args.out, "calibration.json"), "w") as fh:
        json.dump(out, fh, indent=1)
    fs = cv2.FileStorage(os.path.join(args.out, "calibration.yml"), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", int(size[0]))
    fs.write("image_height", int(size[1]))
    for eye in ("left", "right"):
        fs.write(f"camera_matrix_{eye}", np.array(out[eye]["K"]))
        fs.write(f"dist_coeffs_{eye}", np.array(out[eye]["dist"]).reshape(1, -1))
    fs.write("R", np.array(out["stereo"]["R"]))
    fs.write("T", np.array(out["stereo"]["T"]).reshape(3, 1))
    fs.write("rms_stereo", float(res.rms))
    fs.release()
    for eye in ("left", "right"):
        K, sd = out[eye]["K"], out[eye]["stddev"]
        print(f"{eye}: fx={K[0][0]:.4f}±{sd['fx']:.4f} fy={K[1][1]:.4f}±{sd['fy']:.4f} "
              f"cx={K[0][2]:.4f}±{sd['cx']:.4f} cy={K[1][2]:.4f}±{sd['cy']:.4f} dist={np.round(out[eye]['dist'], 6).tolist()}")
    T = out["stereo"]["T"]
    print(f"stereo: T = {np.round(T, 6).tolist()} ± {np.round(out['stereo']['stddev_T'], 6).tolist()} "
          f"(baseline {out['stereo']['baseline']:.6f} in the board's units), RMS {res.rms:.6f} px, "
          f"{'converged' if res.converged else 'NOT converged'} in {int(res.iterations)} iterations")
    print(f"time: {t1 - t0:.2f} s with compilation, {1000 * (t2 - t1):.1f} ms once compiled")
    if not args.no_figures:
        pv = np.asarray(res.per_view_rms)
        f = per_view_rms_figure(pairs, {"left": pv[:, 0].tolist(), "right": pv[:, 1].tolist()}, float(res.rms),
                                os.path.join(args.out, "per_view_rms.png"), "camfit calibrate --fast: joint stereo fit")
        print(f"figure: {f}")
    print(f"wrote {os.path.join(args.out, 'calibration.json')} and {os.path.join(args.out, 'calibration.yml')}")
    return 0 if bool(res.converged) else 1


def write_yaml(cal, path):
    import cv2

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
        fs.write("seed_ipd_m", float(sec["stereo"]["seed_ipd"]["ipd_m"]))
        fs.write("rms_seed_ipd", float(sec["stereo"]["seed_ipd"]["rms_px"]))
    fs.release()


def summary(cal) -> str:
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
        f, s = sec["stereo"]["free"], sec["stereo"]["seed_ipd"]
        lines.append(f"stereo, free R,T:   T = {np.round(f['T'], 6).tolist()} m (baseline {f['baseline_m'] * 1000:.3f} mm),"
                     f" RMS {f['rms_px']:.4f} px")
        lines.append(f"stereo, seed IPD:   t = {s['ipd_m'] * 1000:.3f} mm (eyes parallel, offset on x̂ only), "
                     f"RMS {s['rms_px']:.4f} px")
    return "\n".join(lines)


def per_view_rms_figure(views: list, per_view: dict, overall: float, path: str, title: str | None = None) -> str:
    """Bars of the RMS error per view, one colour per eye ({eye: [rms per view]}), with the overall RMS."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(6, 0.5 * len(views) + 2), 3.6), constrained_layout=True)
    width = 0.8 / len(per_view)
    for j, (eye, rms) in enumerate(per_view.items()):
        ax.bar(np.arange(len(rms)) + j * width, rms, width, label=eye)
    ax.set_xticks(np.arange(len(views)) + width * (len(per_view) - 1) / 2)
    ax.set_xticklabels(views, rotation=45)
    ax.axhline(overall, color="k", lw=0.8, ls="--", label=f"overall {overall:.3f} px")
    ax.set_ylabel("RMS reprojection error [px]")
    ax.set_xlabel("view")
    if title:
        ax.set_title(title)
    ax.legend()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def figures(cal, out, paths=None) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    W, H = cal.image_size
    res = cal.stereo_free or cal.left
    eyes = ("left", "right") if cal.stereo_free is not None else ("mono",)
    per_eye_views = {"left": cal.left_views, "right": cal.right_views, "mono": cal.left_views}
    n = len(cal.object_points)
    r = res.residuals_px
    st = res.structure
    img_eye = np.array(st.image_eye)
    files = []
    # 1. Residual vectors over the image.
    fig, axes = plt.subplots(1, len(eyes), figsize=(6 * len(eyes), 4.8), constrained_layout=True, squeeze=False)
    scale = 0.05 * W / max(float(np.max(np.linalg.norm(r, axis=1))), 1e-12)
    for ax, eye in zip(axes[0], eyes):
        code = {"left": 0, "right": 1, "mono": 2}[eye]
        for i in np.nonzero(img_eye == code)[0]:
            obs = np.asarray(per_eye_views[eye][st.image_pose[i]])
            rr = r[i * n:(i + 1) * n]
            ax.quiver(obs[:, 0], obs[:, 1], rr[:, 0] * scale, rr[:, 1] * scale, angles="xy", scale_units="xy",
                      scale=1, width=0.002, color=f"C{st.image_pose[i] % 10}")
        ax.set_xlim(0, W)
        ax.set_ylim(H, 0)
        ax.set_aspect("equal")
        ax.set_title(f"{eye}: residuals × {scale:.0f} (colour = view)")
        ax.set_xlabel("u [px]")
        ax.set_ylabel("v [px]")
    fig.suptitle(f"camfit calibrate — RMS {res.rms_px:.4f} px")
    files.append(os.path.join(out, "residuals.png"))
    fig.savefig(files[-1], dpi=90)
    plt.close(fig)
    # 2. Per-view RMS bars.
    per_view = {}
    for eye in eyes:
        code = {"left": 0, "right": 1, "mono": 2}[eye]
        per_view[eye] = [float(np.sqrt(np.mean(np.sum(r[i * n:(i + 1) * n] ** 2, 1))))
                         for i in np.nonzero(img_eye == code)[0]]
    files.append(per_view_rms_figure(cal.views, per_view, res.rms_px, os.path.join(out, "per_view_rms.png")))
    # 3. Detected vs reprojected corners on one image (the worst view of the first eye).
    eye = eyes[0]
    code = {"left": 0, "right": 1, "mono": 2}[eye]
    idx = np.nonzero(img_eye == code)[0]
    worst = max(idx, key=lambda i: float(np.sum(r[i * n:(i + 1) * n] ** 2)))
    view = cal.views[st.image_pose[worst]]
    obs = np.asarray(per_eye_views[eye][st.image_pose[worst]])
    pred = obs + r[worst * n:(worst + 1) * n]
    fig, ax = plt.subplots(figsize=(7, 5.6), constrained_layout=True)
    path = (paths or {}).get("left" if eye != "right" else "right", {}).get(view)
    if path and os.path.exists(path):
        import cv2

        ax.imshow(cv2.imread(path, cv2.IMREAD_GRAYSCALE), cmap="gray")
    ax.plot(obs[:, 0], obs[:, 1], "o", mfc="none", mec="lime", ms=8, label="detected")
    ax.plot(pred[:, 0], pred[:, 1], "+", color="red", ms=8, label="reprojected")
    ax.set_xlim(0, W)
    ax.set_ylim(H, 0)
    ax.set_title(f"view {view} ({eye}): detected vs reprojected corners")
    ax.legend()
    files.append(os.path.join(out, "corners_view.png"))
    fig.savefig(files[-1], dpi=90)
    plt.close(fig)
    return files
