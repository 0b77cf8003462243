"""Figures of a fit's report (PNG): residual vectors over the image per eye, RMS per image, residual histogram."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..camera._pixels import check_pixel_convention, flip_pixels


def report_figures(result: dict, problem: dict | None, rep: dict, out: Path) -> list[str]:
    """Write the report's PNG figures into ``out``; return their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = np.asarray(result["residuals_px"], float).reshape(-1, 2)
    norms = np.linalg.norm(res, axis=1)
    outl = np.zeros(len(res), bool)
    outl[np.asarray(result.get("outliers") or [], int)] = True
    files = [_histogram(plt, norms, result["rms_px"], out)]
    if problem is None:
        return files
    W, H = (int(v) for v in problem["image_size"])
    lavalle_px = check_pixel_convention(problem.get("pixel_convention", "opencv")) == "lavalle"
    obs = problem["observations"]
    px = np.concatenate([np.asarray(o["pixels"], float).reshape(-1, 2) for o in obs])
    if lavalle_px:
        px = flip_pixels(px, H)
    eye_of = np.concatenate([[o["eye"]] * len(o["point_index"]) for o in obs])
    inl = norms[~outl]
    typical = float(np.median(inl)) if len(inl) else 1.0
    for eye in sorted(set(eye_of.tolist())):
        files.append(_residual_arrows(plt, px, res, outl, eye_of == eye, typical, W, H, out / f"residuals_{eye}.png",
                                      eye))
    files.append(_rms_bars(plt, rep["per_image"], out))
    return files


def _save(plt, fig, f: Path) -> str:
    fig.tight_layout()
    fig.savefig(f, dpi=110)
    plt.close(fig)
    return str(f)


def _histogram(plt, norms, rms_px: float, out: Path) -> str:
    """The histogram of the residuals' lengths."""
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.hist(norms, bins=min(50, max(10, len(norms) // 5)), color="0.4")
    ax.set_xlabel("|predicted − observed| (px)")
    ax.set_ylabel("observations")
    ax.set_title(f"residual lengths (RMS {rms_px:.3g} px)")
    return _save(plt, fig, out / "residual_hist.png")


def _residual_arrows(plt, px, res, outl, m, typical: float, W: int, H: int, f: Path, eye: str) -> str:
    """One eye's residuals as arrows at its observed pixels ``px[m]`` (OpenCV), the median inlier's 3 % of the
    image; flagged outliers as red crosses."""
    scale = 0.03 * max(W, H) / max(typical, 1e-12)
    fig, ax = plt.subplots(figsize=(6, 6 * H / W if W >= H else 6 * H / W))
    ax.set_xlim(-0.5, W - 0.5)
    ax.set_ylim(H - 0.5, -0.5)
    ax.set_aspect("equal")
    ok = m & ~outl
    ax.quiver(px[ok, 0], px[ok, 1], res[ok, 0] * scale, res[ok, 1] * scale, angles="xy", scale_units="xy",
              scale=1, width=0.003, color="tab:blue")
    ax.plot(px[m, 0], px[m, 1], ".", ms=2, color="0.3")
    if np.any(m & outl):
        ax.plot(px[m & outl, 0], px[m & outl, 1], "x", color="tab:red", ms=5, label="flagged outlier")
        ax.legend(loc="lower right", fontsize=8)
    ax.set_title(f"{eye} eye: residuals (predicted − observed) × {scale:.3g}\n"
                 f"arrow of {0.03 * max(W, H):.0f} px = {typical:.3g} px (median)", fontsize=9)
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px, down)")
    return _save(plt, fig, f)


def _rms_bars(plt, pim: list, out: Path) -> str:
    """The reprojection RMS of each image, coloured by eye."""
    colors = {"left": "tab:blue", "right": "tab:orange", "mono": "tab:green"}
    fig, ax = plt.subplots(figsize=(max(4.0, 0.35 * len(pim) + 1.5), 3.2))
    ax.bar([p["image"] for p in pim], [p["rms_px"] for p in pim], color=[colors[p["eye"]] for p in pim])
    from matplotlib.patches import Patch

    ax.legend(handles=[Patch(color=c, label=e) for e, c in colors.items() if any(p["eye"] == e for p in pim)],
              fontsize=8)
    ax.set_xticks([p["image"] for p in pim] if len(pim) <= 30 else ax.get_xticks())
    ax.set_xlabel("image (PROBLEM.json order)")
    ax.set_ylabel("RMS (px)")
    ax.set_title("reprojection RMS per image")
    return _save(plt, fig, out / "rms_per_image.png")
