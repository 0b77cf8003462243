"""Calibration figures (PNG): residual vectors over the image, per-view RMS, detected vs reprojected corners."""

from __future__ import annotations

import os

import numpy as np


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


def calibration_figures(cal, out, paths=None) -> list[str]:
    """Write residuals.png, per_view_rms.png and corners_view.png of a ``Calibration`` into ``out``."""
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


def fast_calibration_figures(res, rec, X, pix, errors, out, paths=None) -> list[str]:
    """The figures of a joint calibration (``camfit calibrate``'s default) into ``out``; see the module."""
    views = list(rec["view_names"])
    pv = {eye: np.sqrt(np.nanmean(e ** 2, axis=1)).tolist() for eye, e in errors.items()}
    return [per_view_rms_figure(views, pv, float(res.rms), os.path.join(out, "per_view_rms.png"),
                                "camfit calibrate: per-view RMS")]
