"""The figure of a wide lens: its distortion over the whole image circle, with the model's valid region.

Left, the angle off the optical axis of each radius in the image (along x and y from the principal point)
up to where the model stops being valid or folds (the radius stops growing with the angle), beside the equidistant lens r = f θ and the pinhole r = f tan θ, with the image's extent marked. Right, over
the image, how far the model moves each pixel from where the reference lens would put its ray: the
equidistant image (u, v) = c + f θ (x, y)/ρ for the wide models, the pinhole image c + f (x, y)/z for
OpenCV's pinhole models; the model's valid region is outlined in red and the circles of equal angle off the
axis are drawn every 30°.
"""

from __future__ import annotations

import jax
import numpy as np

from ..camera import project_model, unproject_model
from ..camera._models import camera_model
from ..camera._pixels import check_image_size
from ._figures import _plt, _save, _subplots

_PINHOLE_MODELS = ("pinhole", "radtan5", "rational8", "thin_prism", "tilted")
"""The models whose reference image is the pinhole's (the others are compared with the equidistant lens)."""

_ROUND_TRIP_PX = 0.01
"""A pixel is inside the valid region where unproject then project returns it to within this many pixels."""

_project = jax.jit(project_model, static_argnums=0)
_unproject = jax.jit(unproject_model, static_argnums=0)


def _angle_panel(ax, model: str, p: np.ndarray, W: int, H: int) -> None:
    """θ off the axis against the radius r [px] along +x and +y, with the references and the image's extent."""
    theta = np.radians(np.linspace(0, 180, 721))[1:]
    f = p[0]
    for phi, axis, colour in ((0.0, "x", "C0"), (np.pi / 2, "y", "C1")):
        rays = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
        px, valid = (np.asarray(a) for a in _project(model, p, rays))
        r = np.linalg.norm(px - p[2:4], axis=-1)
        good = np.logical_and.accumulate(valid & (np.diff(r, prepend=0.0) > 0))   # up to an invalid ray or the fold
        ax.plot(np.where(good, r, np.nan), np.degrees(theta), color=colour, lw=2, label=f"{model} along +{axis}")
        if not good.all():
            ax.axhline(np.degrees(theta[~good][0]), color=colour, ls=":", lw=1)
    ax.plot(f * theta, np.degrees(theta), "k--", lw=1, label="equidistant r = f θ")
    near = theta < np.radians(80)
    ax.plot(f * np.tan(theta[near]), np.degrees(theta[near]), "k:", lw=1, label="pinhole r = f tan θ")
    for extent, name in ((max(p[2], W - 1 - p[2]), "image edge x"), (max(p[3], H - 1 - p[3]), "image edge y"),
                         (np.hypot(max(p[2], W - 1 - p[2]), max(p[3], H - 1 - p[3])), "image corner")):
        ax.axvline(extent, color="0.6", lw=0.8)
        ax.text(extent, 178, f"{name} ", rotation=90, va="top", ha="right", fontsize=7, color="0.4")
    ax.set_xlim(0, 1.15 * np.hypot(W, H) / 2)
    ax.set_ylim(0, 180)
    ax.set_xlabel("radius from the principal point [px]")
    ax.set_ylabel("angle off the optical axis θ [deg]")
    ax.set_title("angle off the axis vs radius (dotted: where the model stops being valid or folds)", y=1.0, fontsize=10)
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)


def _displacement(model: str, p: np.ndarray, W: int, H: int, n: int = 160):
    """Grid (uu, vv), |pixel − reference pixel| [px] (NaN outside the valid region), the valid mask and θ [deg]."""
    uu, vv = np.meshgrid(np.linspace(0, W - 1, n), np.linspace(0, H - 1, max(2, round(n * H / W))))
    q = np.stack([uu, vv], -1)
    rays, ok = (np.asarray(a) for a in _unproject(model, p, q))
    back, ok_back = (np.asarray(a) for a in _project(model, p, rays))
    valid = ok & ok_back & (np.linalg.norm(back - q, axis=-1) < _ROUND_TRIP_PX)
    rho = np.hypot(rays[..., 0], rays[..., 1])
    theta = np.arctan2(rho, rays[..., 2])
    with np.errstate(invalid="ignore", divide="ignore"):
        if model in _PINHOLE_MODELS:
            scale = 1 / rays[..., 2]
            valid &= rays[..., 2] > 0
        else:
            scale = np.where(rho > 0, theta / np.where(rho > 0, rho, 1), 1.0)
        ref = rays[..., :2] * scale[..., None] * p[:2] + p[2:4]
    mag = np.where(valid, np.linalg.norm(q - ref, axis=-1), np.nan)
    return uu, vv, mag, valid, np.degrees(theta)


def _displacement_panel(fig, ax, model: str, p: np.ndarray, W: int, H: int) -> None:
    uu, vv, mag, valid, theta = _displacement(model, p, W, H)
    reference = "pinhole" if model in _PINHOLE_MODELS else "equidistant"
    top = np.nanmax(mag) if np.any(valid) else 1.0
    from matplotlib.ticker import MaxNLocator

    cs = ax.contourf(uu, vv, mag, levels=MaxNLocator(14).tick_values(0, max(top, 1e-6)), cmap="magma")
    fig.colorbar(cs, ax=ax, shrink=0.85, label=f"|model − {reference}| [px]")
    if not valid.all():
        ax.contour(uu, vv, valid.astype(float), levels=[0.5], colors="r", linewidths=1.5)
    th = np.where(valid, theta, np.nan)
    lines = ax.contour(uu, vv, th, levels=np.arange(30, 180, 30), colors="w", linewidths=0.7, linestyles="--")
    ax.clabel(lines, fmt="%d°", fontsize=7)
    ax.plot(p[2], p[3], "w+", ms=10, mew=1.5)
    ax.set_xlim(-0.5, W - 0.5)
    ax.set_ylim(H - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")
    ax.set_title(f"displacement from the {reference} image, max {top:.1f} px\n"
                 "red: the model's valid region; white: θ every 30°", y=1.0, fontsize=10)


def distortion_figure_wide(model: str, params, image_size, path: str, *, title: str | None = None) -> str:
    """Draw the distortion of a lens of ``model`` (a ``CAMERA_MODELS`` name, with ``params``) over its whole
    image circle on a (W, H) ``image_size`` image, with the model's valid region outlined; write a PNG at
    ``path`` and return it."""
    p = np.asarray(params, np.float64)
    if p.shape != (camera_model(model).size,):
        raise ValueError(f"argument `params` must be the {camera_model(model).size} parameters of {model!r}, "
                         f"got shape {p.shape}.")
    W, H = check_image_size(image_size)
    fig, axes = _subplots(1, 2, (13.4, 5.4), right=0.3, wspace=0.25, top=0.7)
    _angle_panel(axes[0, 0], model, p, W, H)
    _displacement_panel(fig, axes[0, 1], model, p, W, H)
    fig.suptitle(title or f"{model} lens: distortion over the image circle", fontsize=12)
    _save(fig, path, 100)
    _plt().close(fig)
    return path
