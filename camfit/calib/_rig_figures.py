"""The figures of an N-camera rig (``camfit calibrate``'s N-camera path): where the cameras are, and what each saw.

- ``rig.png``: the rig from above (x, z) and from the side (z, y) in the reference camera's frame (OpenCV's: x
  right, y down, z forward): each camera's centre −RᵀT and its optical axis Rᵀẑ, labelled with its name and
  model; the board's centre in every kept view; a line between two cameras for the views both saw (their count
  at its middle), the rig's graph.
- ``coverage.png``: one panel per calibrated camera over its image: every corner it saw in a kept view, coloured
  by its reprojection error (``_rig.predicted_pixels``), on one colour scale; its RMS and views in the title.
"""

from __future__ import annotations

import os

import numpy as np

from ..geometry._rotvec import rotvec_to_matrix
from ._figures import _plt, _save, _subplots
from ._rig import RigCalibration, predicted_pixels


def camera_centres(res: RigCalibration) -> dict:
    """{camera: (its centre −RᵀT (3,), its optical axis Rᵀẑ (3,))} in the reference camera's frame."""
    return {n: (-np.asarray(c.R).T @ np.asarray(c.T), np.asarray(c.R)[2]) for n, c in res.cameras.items()}


def shared_views(res: RigCalibration) -> dict:
    """{(camera a, camera b): how many kept views both saw (a corner or more)}, for the pairs with any."""
    w, order = res.observations.weights, res.observations.order
    seen = np.any(np.asarray(w) > 0, -1)                                     # (C, V')
    return {(order[i], order[j]): int(np.sum(seen[i] & seen[j])) for i in range(len(order))
            for j in range(i + 1, len(order)) if np.any(seen[i] & seen[j])}


def rig_figure(res: RigCalibration, path: str) -> str:
    """``rig.png`` (module docstring)."""
    centres = camera_centres(res)
    X, _, _, _, views = res.observations
    Rv = np.asarray(rotvec_to_matrix(np.asarray(res.rvecs)[views]))
    boards = np.asarray(res.tvecs)[views] + np.einsum("vij,j->vi", Rv, np.mean(X, 0))
    pts = np.vstack([c for c, _ in centres.values()] + [boards])
    span = max(float(np.max(np.ptp(pts, 0))), 1e-6)
    fig, axes = _subplots(1, 2, (12.0, 5.4), right=0.3, top=0.6, wspace=0.25)
    for ax, (i, j), title in zip(axes[0], ((0, 2), (2, 1)), ("from above (x, z)", "from the side (z, y; y down)")):
        ax.scatter(boards[:, i], boards[:, j], s=10, c="0.6", label="the board's centre, each view")
        for (a, b), n in shared_views(res).items():
            pa, pb = centres[a][0], centres[b][0]
            ax.plot([pa[i], pb[i]], [pa[j], pb[j]], color="tab:orange", lw=1.0, alpha=0.8)
            ax.text((pa[i] + pb[i]) / 2, (pa[j] + pb[j]) / 2, str(n), color="tab:orange", fontsize=8)
        for name, (c, axis) in centres.items():
            ax.annotate("", xy=(c[i] + 0.2 * span * axis[i], c[j] + 0.2 * span * axis[j]), xytext=(c[i], c[j]),
                        arrowprops=dict(arrowstyle="->", color="tab:blue"))
            ax.plot(c[i], c[j], "o", color="tab:blue")
            ax.text(c[i], c[j], f"  {name} ({res.cameras[name].model})", fontsize=9, va="bottom")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("xyz"[i] + " [board units]")
        ax.set_ylabel("xyz"[j] + " [board units]")
        if j == 1:
            ax.invert_yaxis()
        ax.set_title(title, fontsize=10)
    axes[0][0].legend(loc="best", fontsize=8)
    fig.suptitle(f"The rig in camera {res.reference}'s frame: {len(centres)} cameras (arrow: optical axis), "
                 f"{len(views)} views; a line per pair of cameras that saw a view together (the count)", fontsize=10)
    _save(fig, path, 100)
    _plt().close(fig)
    return path


def coverage_figure(res: RigCalibration, observed: dict, path: str) -> str:
    """``coverage.png`` (module docstring); ``observed`` {camera: (pixels (V', N, 2), seen (V', N))} of the kept
    views (``rig_figures``)."""
    pred = predicted_pixels(res)
    err = {n: np.linalg.norm(pred[n][0] - observed[n][0], axis=-1)[observed[n][1]] for n in pred}
    top = max([float(np.percentile(e, 99)) for e in err.values() if e.size] + [1e-3])
    cols = min(len(pred), 3)
    rows = -(-len(pred) // cols)
    fig, axes = _subplots(rows, cols, (5.0 * cols + 1.0, 4.2 * rows), right=1.1, top=0.6, wspace=0.2, hspace=0.35)
    sc = None
    for ax, name in zip(axes.ravel(), pred):
        cam, (uv, seen) = res.cameras[name], observed[name]
        W, H = cam.image_size
        sc = ax.scatter(uv[seen][:, 0], uv[seen][:, 1], c=err[name], s=6, cmap="viridis", vmin=0, vmax=top)
        ax.set_xlim(-0.5, W - 0.5)
        ax.set_ylim(H - 0.5, -0.5)
        ax.set_aspect("equal")
        ax.add_patch(_plt().Rectangle((-0.5, -0.5), W, H, fill=False, lw=1, color="k"))
        n_views = int(np.sum(np.any(seen, -1)))
        ax.set_title(f"{name} ({cam.model}): RMS {cam.rms_px:.3f} px, {int(seen.sum())} corners, {n_views} views",
                     fontsize=9)
    for ax in axes.ravel()[len(pred):]:
        ax.axis("off")
    cb = fig.colorbar(sc, ax=list(axes.ravel()), fraction=0.03, pad=0.02)
    cb.set_label("reprojection error [px]")
    fig.suptitle("What each camera saw: its corners in the kept views, coloured by reprojection error", fontsize=10)
    _save(fig, path, 100)
    _plt().close(fig)
    return path


def rig_figures(res: RigCalibration, dense, out: str) -> list:
    """``rig.png`` and ``coverage.png`` in the folder ``out`` of a rig and the ``DenseIdCorners`` it ran on."""
    views = np.asarray(res.observations.views)
    observed = {n: (np.asarray(dense.pixels[c])[views], np.asarray(dense.mask[c])[views])
                for c, n in enumerate(dense.cameras) if n in res.cameras}
    return [rig_figure(res, os.path.join(out, "rig.png")), coverage_figure(res, observed, os.path.join(out, "coverage.png"))]


__all__ = ["camera_centres", "coverage_figure", "rig_figure", "rig_figures", "shared_views"]
