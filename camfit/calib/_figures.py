"""Calibration figures (PNG): residual vectors over the image, per-view RMS, detected vs reprojected corners
(the sequential path, ``calibration_figures``); and those of the joint fit (``fast_calibration_figures``):
residuals per view with a scale key, the residual histogram against the fitted noise, the coverage of the image
by the corners, the distortion map, the projection-uncertainty map (mrcal's method, ``_uncertainty``), per-view
RMS in natural order, and the rectification/epipolar check of a rig."""

from __future__ import annotations

import os

import numpy as np

from ._figure_worker import draw_split, submit
from ._uncertainty import _convex_hull, uncertainty_maps
from ._views import natural_key, right_poses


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
        ax.set_title(title, y=1.0)
    ax.legend()
    _save(fig, path, 90)
    _plt().close(fig)
    return path


def calibration_figures(cal, out, paths=None) -> list[str]:
    """Write residuals.png, per_view_rms.png and corners_view.png of a ``Calibration`` into ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    res = cal.stereo_free or cal.left
    eyes = ("left", "right") if cal.stereo_free is not None else ("mono",)
    n = len(cal.object_points)
    img_eye = np.array(res.structure.image_eye)
    r = res.residuals_px
    per_view = {eye: [float(np.sqrt(np.mean(np.sum(r[i * n:(i + 1) * n] ** 2, 1))))
                      for i in np.nonzero(img_eye == _EYE_CODE[eye])[0]] for eye in eyes}
    return [_residual_vectors_figure(cal, res, eyes, os.path.join(out, "residuals.png")),
            per_view_rms_figure(cal.views, per_view, res.rms_px, os.path.join(out, "per_view_rms.png")),
            _worst_view_figure(cal, res, eyes[0], paths, os.path.join(out, "corners_view.png"))]


_EYE_CODE = {"left": 0, "right": 1, "mono": 2}


def _eye_views(cal, eye: str):
    return {"left": cal.left_views, "right": cal.right_views, "mono": cal.left_views}[eye]


def _residual_vectors_figure(cal, res, eyes: tuple, path: str) -> str:
    """The residual vectors of every view over the image, one panel per eye, coloured by view."""
    import matplotlib.pyplot as plt

    W, H = cal.image_size
    n = len(cal.object_points)
    r, st = res.residuals_px, res.structure
    img_eye = np.array(st.image_eye)
    fig, axes = plt.subplots(1, len(eyes), figsize=(6 * len(eyes), 4.8), constrained_layout=True, squeeze=False)
    scale = 0.05 * W / max(float(np.max(np.linalg.norm(r, axis=1))), 1e-12)
    for ax, eye in zip(axes[0], eyes):
        for i in np.nonzero(img_eye == _EYE_CODE[eye])[0]:
            obs = np.asarray(_eye_views(cal, eye)[st.image_pose[i]])
            rr = r[i * n:(i + 1) * n]
            ax.quiver(obs[:, 0], obs[:, 1], rr[:, 0] * scale, rr[:, 1] * scale, angles="xy", scale_units="xy",
                      scale=1, width=0.002, color=f"C{st.image_pose[i] % 10}")
        ax.set_xlim(0, W)
        ax.set_ylim(H, 0)
        ax.set_aspect("equal")
        ax.set_title(f"{eye}: residuals × {scale:.0f} (colour = view)", y=1.0)
        ax.set_xlabel("u [px]")
        ax.set_ylabel("v [px]")
    fig.suptitle(f"camfit calibrate — RMS {res.rms_px:.4f} px")
    _save(fig, path, 90)
    _plt().close(fig)
    return path


def _worst_view_figure(cal, res, eye: str, paths, out_path: str) -> str:
    """Detected against reprojected corners on the worst view of ``eye``, over its image when ``paths`` has it."""
    import matplotlib.pyplot as plt

    W, H = cal.image_size
    n = len(cal.object_points)
    r, st = res.residuals_px, res.structure
    idx = np.nonzero(np.array(st.image_eye) == _EYE_CODE[eye])[0]
    worst = max(idx, key=lambda i: float(np.sum(r[i * n:(i + 1) * n] ** 2)))
    view = cal.views[st.image_pose[worst]]
    obs = np.asarray(_eye_views(cal, eye)[st.image_pose[worst]])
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
    ax.set_title(f"view {view} ({eye}): detected vs reprojected corners", y=1.0)
    ax.legend()
    _save(fig, out_path, 90)
    _plt().close(fig)
    return out_path


# Every title here is placed at y=1.0 (``set_title(..., y=1.0)``) rather than automatically: matplotlib would
# measure the top axis's tick labels of each panel to place it (up to 40 % of a figure's drawing), and these
# axes have none at the top, so the place is the same (the PNGs are byte-identical).


def _save(fig, path, dpi: int) -> None:
    """``fig.savefig`` as PNG with zlib level 1: 20-35 % of these figures' time was level 6's compression (files
    ~1.3× larger)."""
    fig.savefig(path, dpi=dpi, pil_kwargs={"compress_level": 1})


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _subplots(nrows, ncols, figsize, *, left=0.75, right=0.2, bottom=0.6, top=0.45, wspace=0.3, hspace=0.3,
              **kw):
    """``plt.subplots`` with fixed margins in inches (left, right, bottom, top) and gaps as fractions of a
    panel: constrained layout draws every tick label to size them, a large part of the figures' time
    (BENCHMARKS.md), and these figures' contents are known in advance. Returns (fig, axes (nrows, ncols))."""
    fig, axes = _plt().subplots(nrows, ncols, figsize=figsize, squeeze=False, **kw)
    w, h = figsize
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h, wspace=wspace,
                        hspace=hspace)
    return fig, axes


def _camera_names(n_cameras: int) -> tuple:
    """The panel names of a joint calibration's cameras: ("left", "right") for a rig, ("camera",) alone."""
    return ("left", "right") if n_cameras == 2 else ("camera",)


def _cameras(res, rec, pix):
    """[(name, K, dist, rvecs, tvecs, pixels)] of a joint result and its OpenCV-named record."""
    names = _camera_names(2 if "K1" in rec else 1)
    if "K1" in rec:
        rv, tv = right_poses(res.R, res.T, res.rvecs, res.tvecs)
        return [(names[0], rec["K1"], rec["D1"].ravel(), np.asarray(res.rvecs), np.asarray(res.tvecs), pix[0]),
                (names[1], rec["K2"], rec["D2"].ravel(), rv, tv, pix[1])]
    return [(names[0], rec["camera_matrix"], rec["distortion_coefficients"].ravel(), np.asarray(res.rvecs),
             np.asarray(res.tvecs), pix[0])]


def _view_colours(n):
    plt = _plt()
    cmap = plt.get_cmap("tab20" if n <= 20 else "turbo")
    return [cmap(i if n <= 20 else i / max(n - 1, 1)) for i in range(n)]


def _image_axes(ax, W, H, title):
    ax.set_xlim(-0.5, W - 0.5)
    ax.set_ylim(H - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")
    ax.set_title(title, fontsize=10, y=1.0)
    ax.add_patch(_plt().Rectangle((-0.5, -0.5), W, H, fill=False, lw=1, color="k"))


def residuals_figure(cams, residuals, views, W, H, path) -> str:
    """Residual vectors at the corners, coloured by their length, with a scale key in pixels."""
    fig, axes = _subplots(1, len(cams), (6.6 * len(cams), 5.0), right=0.1, wspace=0.22)
    allr = np.concatenate([np.linalg.norm(r, axis=-1).ravel() for r in residuals.values()])
    allr = allr[np.isfinite(allr)]
    p95 = float(np.percentile(allr, 95)) if allr.size else 1.0
    scale = 0.04 * W / max(p95, 1e-12)            # the 95th-percentile residual is drawn 4 % of the width long
    key = float(np.round(p95, 1 if p95 < 1 else 0)) or p95
    for ax, (name, K, D, rv, tv, px) in zip(axes[0], cams):
        r = residuals[name]
        ok = np.all(np.isfinite(px), -1) & np.all(np.isfinite(r), -1)
        mag = np.linalg.norm(r, axis=-1)
        top = max(float(np.percentile(allr, 99)), 1e-12)
        q = ax.quiver(px[ok][:, 0], px[ok][:, 1], r[ok][:, 0], r[ok][:, 1], np.minimum(mag[ok], top), angles="xy",
                      scale_units="xy", scale=1 / scale, width=0.003, cmap="viridis", clim=(0, top))
        ax.quiverkey(q, 0.06, 0.04, key, f"{key:g} px", labelpos="E", coordinates="axes", color="r")
        fig.colorbar(q, ax=ax, shrink=0.8, label="residual length [px] (colour capped at the 99th percentile)")
        rms = float(np.sqrt(np.nanmean(np.sum(r ** 2, -1))))
        _image_axes(ax, W, H, f"{name}: residuals drawn × {scale:.0f} (red key: {key:g} px), RMS {rms:.3f} px, "
                              f"{len(views)} views")
    _save(fig, path, 100)
    _plt().close(fig)
    return path


def residuals_per_view_figure(cams, residuals, views, W, H, path) -> str:
    """One small panel per view and camera: that view's residual vectors, all panels at one scale (key in the
    first), the view's RMS in its title; views in natural order.

    The panels are drawn in one Matplotlib axes, each image offset in its (u, v) coordinates, with one quiver
    for all arrows and one collection for the frames: an axes per panel cost most of this figure's time
    (BENCHMARKS.md)."""
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Rectangle

    order = sorted(range(len(views)), key=lambda i: natural_key(views[i]))
    ncam = len(cams)
    ncol = min(len(views), 7 if ncam == 1 else 4) * ncam
    per_row = ncol // ncam
    nrow = int(np.ceil(len(views) / per_row))
    allr = np.concatenate([np.linalg.norm(r, axis=-1).ravel() for r in residuals.values()])
    allr = allr[np.isfinite(allr)]
    p95 = float(np.percentile(allr, 95)) if allr.size else 1.0
    scale = 0.06 * W / max(p95, 1e-12)
    key = float(np.round(p95, 1 if p95 < 1 else 0)) or p95
    red = 3 * float(np.median(allr)) if allr.size else np.inf   # a panel whose RMS is above this is drawn red
    gx, gy = 0.12 * W, 0.28 * H                   # the gaps between panels (a title sits in gy)
    cw, ch = W + gx, H + gy                       # one panel's cell in the axes' pixel coordinates
    fig_w = 2.3 * ncol
    fig, axes = _subplots(1, 1, (fig_w, (fig_w - 0.2) * nrow * ch / (ncol * cw) + 0.55), left=0.1, right=0.1,
                          bottom=0.05, top=0.5)
    ax = axes[0, 0]
    arrows, colours, frames = [], [], []
    for k, i in enumerate(order):
        for c, (name, K, D, rv, tv, px) in enumerate(cams):
            u0, v0 = ((k % per_row) * ncam + c) * cw, (k // per_row) * ch + gy    # the panel's image origin
            r, p = residuals[name][i], px[i]
            ok = np.all(np.isfinite(p), -1) & np.all(np.isfinite(r), -1)
            rms = float(np.sqrt(np.mean(np.sum(r[ok] ** 2, -1))))
            arrows.append(np.concatenate([p[ok] + (u0, v0), r[ok]], 1))
            colours += ["C0" if rms <= red else "C3"] * int(ok.sum())
            frames.append(Rectangle((u0 - 0.5, v0 - 0.5), W, H))
            ax.text(u0 + W / 2, v0 - 0.5 - 0.04 * H, f"{views[i]} {name}: {rms:.3f} px", fontsize=8, ha="center",
                    va="bottom")
    a = np.concatenate(arrows) if arrows else np.zeros((0, 4))
    q = ax.quiver(a[:, 0], a[:, 1], a[:, 2], a[:, 3], angles="xy", scale_units="xy", scale=1 / scale, units="xy",
                  width=0.008 * W, color=colours or "C0")
    ax.add_collection(PatchCollection(frames, facecolor="none", edgecolor="k", linewidth=0.8))
    if len(a):
        ax.quiverkey(q, 0.06 * W, gy + 0.9 * H, key, f"{key:g} px", labelpos="E", coordinates="data", color="k",
                     fontproperties={"size": 7})
    ax.set_xlim(-0.5 - gx / 2, ncol * cw - 0.5 - gx / 2)
    ax.set_ylim(nrow * ch + 0.02 * H, 0)
    ax.set_aspect("equal")
    ax.set_axis_off()
    fig.suptitle(f"residuals per view, all drawn × {scale:.0f} (red: RMS above 3 × the median corner error)",
                 fontsize=10)
    _save(fig, path, 90)
    _plt().close(fig)
    return path


def histogram_figure(residuals, n_free, path) -> str:
    """Histogram of the residual components against the Gaussian of the fitted noise σ = √(Σr² / dof)."""
    fig, axes = _subplots(1, len(residuals), (5.5 * len(residuals), 3.8), wspace=0.25)
    comps = {k: v[np.all(np.isfinite(v), -1)] for k, v in residuals.items()}
    m = sum(2 * len(c) for c in comps.values())
    ssr = sum(float(np.sum(c ** 2)) for c in comps.values())
    sigma = np.sqrt(ssr / max(m - n_free, 1))
    for ax, (name, c) in zip(axes[0], comps.items()):
        x = c.ravel()
        lim = max(5 * sigma, float(np.percentile(np.abs(x), 99.5)))
        bins = np.linspace(-lim, lim, 61)
        ax.hist(c[:, 0], bins, density=True, alpha=0.55, histtype="stepfilled", label="u residuals")
        ax.hist(c[:, 1], bins, density=True, alpha=0.55, histtype="stepfilled", label="v residuals")
        g = np.linspace(-lim, lim, 400)
        ax.plot(g, np.exp(-0.5 * (g / sigma) ** 2) / (sigma * np.sqrt(2 * np.pi)), "k", lw=1.5,
                label=f"fitted noise N(0, σ = {sigma:.3f} px)")
        ax.set_yscale("log")
        ax.set_ylim(1e-3 / sigma, None)
        ax.set_xlabel("residual [px]")
        ax.set_ylabel("density")
        out = float(np.mean(np.abs(x) > 3 * sigma))
        ax.set_title(f"{name}: {x.size} components, {100 * out:.1f} % beyond 3σ (Gaussian: 0.3 %)", fontsize=10, y=1.0)
        ax.legend(fontsize=8)
    _save(fig, path, 100)
    _plt().close(fig)
    return path


def coverage_figure(corners, views, W, H, path) -> str:
    """The corners of every view over the image (one colour per view, each board's outline), and the share of
    a 10 × 8 grid of cells that holds a corner. ``corners``: [(camera name, (V, N, 2) pixels)]; it needs no
    fit (``start_calibration_figures`` draws it during one)."""
    fig, axes = _subplots(1, len(corners), (6.8 * len(corners), 5.0), right=1.05, wspace=0.3)
    cols = _view_colours(len(views))
    for ax, (name, px) in zip(axes[0], corners):
        cells = np.zeros((8, 10), bool)
        for i, v in enumerate(views):
            p = px[i][np.all(np.isfinite(px[i]), -1)]
            ax.plot(p[:, 0], p[:, 1], ".", ms=3, color=cols[i], label=str(v))
            if len(p) >= 3:
                import cv2

                hull = cv2.convexHull(p.astype(np.float32)).reshape(-1, 2)
                ax.fill(hull[:, 0], hull[:, 1], color=cols[i], alpha=0.08, lw=0.6, ec=cols[i])
            ci = np.clip((p[:, 0] / W * 10).astype(int), 0, 9)
            cj = np.clip((p[:, 1] / H * 8).astype(int), 0, 7)
            cells[cj, ci] = True
        for k in range(1, 10):
            ax.axvline(k * W / 10, color="0.85", lw=0.5, zorder=0)
        for k in range(1, 8):
            ax.axhline(k * H / 8, color="0.85", lw=0.5, zorder=0)
        _image_axes(ax, W, H, f"{name}: corner coverage, {100 * cells.mean():.0f} % of the 10 × 8 cells hold a corner")
        if len(views) <= 30:
            ax.legend(fontsize=6, ncol=2, loc="upper left", bbox_to_anchor=(1.0, 1.0), title="view", markerscale=3)
    _save(fig, path, 100)
    _plt().close(fig)
    return path


def _pixel_grid(W, H, n=24):
    us, vs = np.linspace(0, W - 1, n), np.linspace(0, H - 1, max(int(n * H / W), 2))
    return np.meshgrid(us, vs)


def distortion_figure(cams, W, H, path) -> str:
    """How far the lens moves each pixel: |distorted − ideal| [px] over the image (contours) and its direction."""
    import cv2

    fig, axes = _subplots(1, len(cams), (6.6 * len(cams), 5.0), right=0.1, wspace=0.22)
    for ax, (name, K, D, rv, tv, px) in zip(axes[0], cams):
        uu, vv = _pixel_grid(W, H, 60)
        q = np.stack([uu.ravel(), vv.ravel()], -1)
        ideal = cv2.undistortPoints(q.reshape(-1, 1, 2), np.asarray(K), np.asarray(D), P=np.asarray(K),
                                    criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)).reshape(-1, 2)
        d = q - ideal
        mag = np.linalg.norm(d, axis=1).reshape(uu.shape)
        cs = ax.contourf(uu, vv, mag, levels=14, cmap="magma")
        ax.contour(uu, vv, mag, levels=cs.levels[::2], colors="w", linewidths=0.4)
        fig.colorbar(cs, ax=ax, shrink=0.8, label="distortion |distorted − ideal| [px]")
        g = slice(None, None, 6)
        ax.quiver(uu[g, g], vv[g, g], d.reshape(uu.shape + (2,))[g, g, 0], d.reshape(uu.shape + (2,))[g, g, 1],
                  color="c", angles="xy", width=0.003)
        ax.plot(K[0, 2], K[1, 2], "w+", ms=12, mew=2)
        _image_axes(ax, W, H, f"{name}: distortion map (max {np.nanmax(mag):.1f} px; + principal point)")
    _save(fig, path, 100)
    _plt().close(fig)
    return path


UNCERTAINTY_LEVELS = (0.05, 0.07, 0.1, 0.15, 0.2, 0.3, 0.5, 0.7, 1.0, 1.5, 2.0, 3.0, 5.0, 7.0, 10.0, 15.0, 20.0, 30.0)


def uncertainty_figure(maps: dict, sigma: float, W, H, path) -> str:
    """Projection uncertainty over the image, mrcal's method (``_uncertainty.uncertainty_maps``): for the point
    at infinity seen at each pixel, the 1σ of its projection in the worst direction, one panel per camera on
    one shared logarithmic colour scale, contour lines labelled in pixels, and the region the board's corners
    cover (their convex hull) outlined. ``sigma``: the corners' noise per coordinate it assumes [px]."""
    from matplotlib.colors import BoundaryNorm

    known = [m.stddev for m in maps.values() if np.all(np.isfinite(m.stddev))] or [np.array([0.1, 1.0])]
    top, low = max(float(np.max(s)) for s in known), min(float(np.min(s)) for s in known)
    lev = [x for x in UNCERTAINTY_LEVELS if low / 1.5 <= x <= top * 1.5]
    lev = [lev[0] / 1.5] * (lev[0] > low) + lev + [top * 1.01] * (lev[-1] < top)
    norm = BoundaryNorm(lev, 256)
    fig, axes = _subplots(1, len(maps), (6.2 * len(maps) + 1.2, 5.3), right=1.3, top=0.9, wspace=0.18)
    cs = _plt().cm.ScalarMappable(norm=norm, cmap="viridis")
    for ax, (name, m) in zip(axes[0], maps.items()):
        hull = np.vstack([m.hull, m.hull[:1]])
        if not np.all(np.isfinite(m.stddev)):   # a NaN covariance: say so, draw no made-up map
            ax.text(W / 2, H / 2, "undetermined: the views leave some of\nthe model's parameters undetermined",
                    ha="center", va="center", fontsize=10)
            ax.plot(hull[:, 0], hull[:, 1], color="k", lw=1.2, ls="--")
            _image_axes(ax, W, H, f"{name}: projection uncertainty undetermined")
            continue
        cs = ax.contourf(m.u, m.v, m.stddev, levels=lev, cmap="viridis", norm=norm, extend="neither")
        lines = ax.contour(m.u, m.v, m.stddev, levels=lev, colors="k", linewidths=0.5)
        ax.clabel(lines, fmt=lambda x: f"{x:g}", fontsize=7)
        ax.plot(hull[:, 0], hull[:, 1], color="w", lw=1.6, ls="--", label="the corners' region (convex hull)")
        worst = float(np.max(m.stddev[m.inside])) if np.any(m.inside) else float("nan")
        ax.legend(loc="lower left", fontsize=7, framealpha=0.8)
        _image_axes(ax, W, H, f"{name}: {m.grid_stddev[4]:.3g} px at the centre, at most {worst:.3g} px "
                              "inside the corners' region")
    cb = fig.colorbar(cs, ax=list(axes[0]), fraction=0.04, pad=0.02, ticks=lev)
    cb.set_ticklabels([f"{x:.3g}" for x in lev])
    cb.set_label("projection uncertainty, 1σ in the worst direction [px]")
    fig.suptitle("Projection uncertainty (mrcal's method: the whole solution's covariance, board poses included, "
                 f"\nin the frame the boards define), a point at infinity, corner noise σ = {sigma:.3f} px per "
                 "coordinate", fontsize=10)
    _save(fig, path, 100)
    _plt().close(fig)
    return path


def suggested_views_figure(suggested, pixels, image_size, path) -> str:
    """The corners of the fitted views (grey) and the outlines of the suggested next boards (``next_view``),
    numbered in rank, one panel per camera. ``pixels``: each camera's corners (V, N, 2)."""
    W, H = image_size
    fig, axes = _subplots(1, len(pixels), (6.4 * len(pixels), 5.0), right=0.2, wspace=0.25)
    for e, (ax, px) in enumerate(zip(axes[0], pixels)):
        p = np.asarray(px, np.float64).reshape(-1, 2)
        ax.plot(p[:, 0], p[:, 1], ".", ms=2, color="0.6", label="corners of the fitted views")
        for i, c in enumerate(suggested.corners[:, e]):
            hull = _convex_hull(c)
            hull = np.vstack([hull, hull[:1]])                 # the board's outline: its corners' convex hull
            ax.plot(hull[:, 0], hull[:, 1], color=f"C{i % 10}", lw=1.5,
                    label=f"{i + 1}: → {suggested.mean_stddev_px[i]:.3f} px")
            ax.text(*c.mean(0), str(i + 1), color=f"C{i % 10}", ha="center", va="center", fontsize=11)
        ax.legend(fontsize=7, loc="upper right", title="next board (mean uncertainty after)", title_fontsize=7)
        _image_axes(ax, W, H, f"{_camera_names(len(pixels))[e]}: suggested next views (now "
                              f"{suggested.current_px:.3f} px mean, mrcal's method)")
    _save(fig, path, 100)
    _plt().close(fig)
    return path


def per_view_figure(views, per_view: dict, overall: float, path, bad_factor=3.0, title=None) -> str:
    """Per-view RMS bars in natural order (1, 2, …, 10), one colour per camera, the overall RMS and the
    flagging threshold (``bad_factor`` × the median) drawn; flagged bars hatched."""

    order = sorted(range(len(views)), key=lambda i: natural_key(views[i]))
    names = [str(views[i]) for i in order]
    fig, axes = _subplots(1, 1, (max(6, 0.45 * len(views) + 2.5), 3.8), bottom=0.7 if len(names) > 12 else 0.55)
    ax = axes[0, 0]
    width = 0.8 / len(per_view)
    for j, (eye, rms) in enumerate(per_view.items()):
        vals = np.asarray(rms)[order]
        thr = bad_factor * float(np.median(vals))
        bars = ax.bar(np.arange(len(vals)) + j * width, vals, width, label=eye, color=f"C{j}")
        for b, v in zip(bars, vals):
            if v > thr:
                b.set_hatch("//")
                b.set_edgecolor("r")
        ax.axhline(thr, color=f"C{j}", lw=0.8, ls=":", label=f"{eye}: flag above {bad_factor:g} × median = {thr:.3f}")
    ax.set_xticks(np.arange(len(names)) + width * (len(per_view) - 1) / 2)
    ax.set_xticklabels(names, rotation=45 if len(names) > 12 else 0)
    ax.axhline(overall, color="k", lw=0.8, ls="--", label=f"overall {overall:.3f} px")
    ax.set_ylabel("RMS reprojection error [px]")
    ax.set_xlabel("view")
    ax.set_title(title or "per-view RMS (hatched: flagged)", fontsize=10, y=1.0)
    ax.legend(fontsize=7)
    _save(fig, path, 100)
    _plt().close(fig)
    return path


def epipolar_figure(rec, pix, views, path, image_paths=None) -> str:
    """Rectification check of a rig: each corner's row in the rectified left and right images should agree
    (vertical disparity 0); with the images at hand, one rectified pair with horizontal lines."""
    import cv2

    plt = _plt()
    W, H = int(rec["image_width"]), int(rec["image_height"])
    K1, D1, K2, D2 = rec["K1"], rec["D1"], rec["K2"], rec["D2"]
    R1, R2, P1, P2 = rec["R1"], rec["R2"], rec["P1"], rec["P2"]
    dv, uu = [], []
    for L, R in zip(pix[0], pix[1]):
        ok = np.all(np.isfinite(L), -1) & np.all(np.isfinite(R), -1)
        ul = cv2.undistortPoints(L[ok].reshape(-1, 1, 2), K1, D1, R=R1, P=P1).reshape(-1, 2)
        ur = cv2.undistortPoints(R[ok].reshape(-1, 1, 2), K2, D2, R=R2, P=P2).reshape(-1, 2)
        dv.append(ul[:, 1] - ur[:, 1])
        uu.append(ul[:, 0])
    lp = (image_paths or {}).get("left", {})
    rp = (image_paths or {}).get("right", {})
    pair = next((v for v in views if v in lp and v in rp and os.path.isfile(lp[v]) and os.path.isfile(rp[v])), None)
    rows = 2 if pair is not None else 1
    fig = plt.figure(figsize=(11, 4.0 * rows))
    h = 4.0 * rows
    fig.subplots_adjust(left=0.8 / 11, right=1 - 0.2 / 11, bottom=0.6 / h, top=1 - 0.4 / h, hspace=0.25)
    if pair is not None:
        ax = fig.add_subplot(rows, 1, 1)
        m1 = cv2.initUndistortRectifyMap(K1, D1, R1, P1, (W, H), cv2.CV_32FC1)
        m2 = cv2.initUndistortRectifyMap(K2, D2, R2, P2, (W, H), cv2.CV_32FC1)
        a = cv2.remap(cv2.imread(lp[pair], cv2.IMREAD_GRAYSCALE), *m1, cv2.INTER_LINEAR)
        b = cv2.remap(cv2.imread(rp[pair], cv2.IMREAD_GRAYSCALE), *m2, cv2.INTER_LINEAR)
        ax.imshow(np.hstack([a, b]), cmap="gray")
        for y in np.linspace(20, H - 20, 16):
            ax.axhline(y, color="lime", lw=0.5)
        ax.set_title(f"view {pair} rectified (cv2.initUndistortRectifyMap with the file's K, D, R1/R2, P1/P2): "
                     "the same point on the same row", fontsize=10, y=1.0)
        ax.set_axis_off()
    ax = fig.add_subplot(rows, 1, rows)
    cols = _view_colours(len(views))
    for i, v in enumerate(views):
        ax.plot(uu[i], dv[i], ".", ms=3, color=cols[i], label=str(v))
    allv = np.concatenate(dv)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xlabel("rectified u (left) [px]")
    ax.set_ylabel("v_left − v_right [px]")
    ax.set_title(f"vertical disparity of every corner after rectification: RMS {np.sqrt(np.mean(allv ** 2)):.3f} px, "
                 f"max |·| {np.max(np.abs(allv)):.3f} px", fontsize=10, y=1.0)
    ax.legend(fontsize=6, ncol=min(len(views), 13), loc="upper center", title="view")
    _save(fig, path, 100)
    _plt().close(fig)
    return path


def start_calibration_figures(pix, views, size, out):
    """Before the fit of a joint calibration: hand the figure that needs the corners only (coverage.png) to
    ``camfit calibrate``'s workers, to be drawn while this process fits. Returns the handle for
    ``fast_calibration_figures(..., started=)`` (None without workers). ``pix``: the corners (V, N, 2) per
    camera (left, right or the one camera) in the order of ``views``."""
    corners = [(n, np.asarray(p, np.float64)) for n, p in zip(_camera_names(len(pix)), pix)]
    fut = submit(coverage_figure, corners, list(views), int(size[0]), int(size[1]), os.path.join(out, "coverage.png"))
    return None if fut is None else (tuple(views), fut)


def fast_calibration_figures(res, rec, X, pix, residuals, out, paths=None, bad_factor: float = 3.0,
                             started=None) -> list[str]:
    """The figures of a joint calibration (``camfit calibrate``'s default) into ``out``: residuals.png,
    residuals_per_view.png, residual_histogram.png, coverage.png, distortion.png, uncertainty.png, per_view_rms.png and, for a rig,
    epipolar.png. ``residuals``: {camera: (V, N, 2)} predicted − observed; ``paths``: {eye: {view: image}};
    ``started``: ``start_calibration_figures``' handle (its coverage is kept if drawn from the same views)."""
    W, H = int(rec["image_width"]), int(rec["image_height"])
    views = list(rec["view_names"])
    cams = _cameras(res, rec, pix)
    X = np.asarray(X, np.float64)
    sd = {"left": np.asarray(res.stddev_left), "right": np.asarray(res.stddev_right)} if "K1" in rec else \
        {"camera": np.asarray(res.stddev)}
    held = {k: v == 0 for k, v in sd.items()}
    n_free = int(sum(np.sum(~h) for h in held.values())) + 6 * len(views) + (6 if "K1" in rec else 0)
    pv = {name: np.sqrt(np.nanmean(np.sum(r ** 2, -1), axis=1)) for name, r in residuals.items()}
    residuals = {k: np.asarray(v) for k, v in residuals.items()}
    # Longest first, as the workers take them in this order (BENCHMARKS.md has each figure's time).
    jobs = [(histogram_figure, (residuals, n_free, os.path.join(out, "residual_histogram.png"))),
            (uncertainty_figure, (uncertainty_maps(res, (W, H)), float(res.rms_px) / np.sqrt(2.0), W, H,
                                  os.path.join(out, "uncertainty.png"))),
            (distortion_figure, (cams, W, H, os.path.join(out, "distortion.png"))),
            (residuals_figure, (cams, residuals, views, W, H, os.path.join(out, "residuals.png")))]
    if "K1" in rec:
        jobs.append((epipolar_figure, (rec, pix, views, os.path.join(out, "epipolar.png"), paths)))
    jobs += [(residuals_per_view_figure, (cams, residuals, views, W, H, os.path.join(out, "residuals_per_view.png"))),
             (per_view_figure, (views, pv, float(res.rms_px), os.path.join(out, "per_view_rms.png"), bad_factor)),
             (coverage_figure, ([(c[0], c[5]) for c in cams], views, W, H, os.path.join(out, "coverage.png")))]
    early = {}
    if started is not None:
        if started[0] == tuple(views):
            early = {coverage_figure: started[1]}
        else:   # views were dropped after it started: draw it again, once the old one is written
            try:
                started[1].result()
            except Exception:  # noqa: BLE001 - redrawn below either way
                pass
    return draw_split(jobs, early)
