"""The closed-form focal start (Zhang's constraints with a fixed principal point) against an analytic
answer and against OpenCV's own start, cv2.initCameraMatrix2D."""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from camfit.fit._closed_form import dlt_homography, focal_from_homographies, robust_dlt_homography


def _board_views(K, n_views, seed, noise=0.0):
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(np.arange(9), np.arange(6)), -1).reshape(-1, 2) * 0.025
    obj = np.column_stack([g, np.zeros(len(g))])
    views = []
    while len(views) < n_views:
        rv = rng.normal(0, 0.4, 3) + np.array([np.pi, 0, 0])
        Rv = cv2.Rodrigues(rv)[0]
        dist = K[0, 0] * 0.25 / 500                       # the board fills a similar part of the image
        tv = -Rv @ obj.mean(0) + np.array([0, 0, dist]) + rng.normal(0, 0.01, 3)
        uv = cv2.projectPoints(obj, rv, tv, K, None)[0].reshape(-1, 2)
        if np.all((uv > 0) & (uv < [640, 480])):
            views.append(uv + rng.normal(0, noise, uv.shape))
    return obj, np.stack(views)


@pytest.mark.parametrize("f", [300.0, 600.0, 2000.0])
def test_focal_from_exact_homographies(f):
    """Noise-free views of a camera whose principal point is the image centre: fx, fy exactly."""
    K = np.array([[f, 0, 319.5], [0, 0.98 * f, 239.5], [0, 0, 1]])
    obj, uv = _board_views(K, 6, seed=1)
    Hs = jnp.stack([dlt_homography(jnp.asarray(obj[:, :2]), jnp.asarray(u), jnp.ones(len(u))) for u in uv])
    f0 = 0.5 * (640 + 480) / 2 / np.tan(np.deg2rad(30.0))
    fx, fy, ok = focal_from_homographies(Hs, jnp.ones(len(uv)), 319.5, 239.5, f0)
    assert bool(ok)
    np.testing.assert_allclose([float(fx), float(fy)], [f, 0.98 * f], rtol=1e-7)


def test_focal_agrees_with_opencv_init_camera_matrix():
    K = np.array([[900.0, 0, 320], [0, 905.0, 240], [0, 0, 1]])
    obj, uv = _board_views(K, 10, seed=2, noise=0.3)
    Hs = jnp.stack([dlt_homography(jnp.asarray(obj[:, :2]), jnp.asarray(u), jnp.ones(len(u))) for u in uv])
    # OpenCV's start puts the principal point at (W/2, H/2) (rounded down to pixels: 320, 240).
    K_cv = cv2.initCameraMatrix2D([obj.astype(np.float32)] * len(uv), [u.astype(np.float32) for u in uv],
                                  (640, 480), 0)
    fx, fy, ok = focal_from_homographies(Hs, jnp.ones(len(uv)), float(K_cv[0, 2]), float(K_cv[1, 2]), 500.0)
    assert bool(ok)
    # The same constraints; OpenCV's homographies (findHomography, refined) and row weights differ a little.
    np.testing.assert_allclose([float(fx), float(fy)], [K_cv[0, 0], K_cv[1, 1]], rtol=5e-3)
    np.testing.assert_allclose([float(fx), float(fy)], [900.0, 905.0], rtol=0.05)


def test_robust_homography_reweighs_only_gross_outliers():
    """Clean views (0.3 px noise): the robust start is the plain DLT to rounding (no reweighting of noise).
    One corner moved 80 px: the plain DLT is pulled off, the reweighted one lands within 0.3 px of the
    homography of the other corners (cv2.findHomography on them alone, least squares) at each of them."""
    K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    obj, uv = _board_views(K, 3, seed=4, noise=0.3)
    x2 = jnp.asarray(obj[:, :2])
    w = jnp.ones(len(obj))
    robust = jax.jit(jax.vmap(robust_dlt_homography, in_axes=(None, 0, None)))
    plain = jax.vmap(dlt_homography, in_axes=(None, 0, None))
    np.testing.assert_allclose(np.asarray(robust(x2, jnp.asarray(uv), w)), np.asarray(plain(x2, jnp.asarray(uv), w)),
                               rtol=1e-12)   # (one reweighted round moves H by ~1e-3 relative)
    bad = uv.copy()
    bad[1, 7] += [80.0, -60.0]
    Hr = np.asarray(robust(x2, jnp.asarray(bad), w))[1]
    Hp = np.asarray(plain(x2, jnp.asarray(bad), w))[1]
    keep = np.arange(len(obj)) != 7
    Hcv, _ = cv2.findHomography(obj[keep, :2], bad[1][keep], 0)   # least squares on the other corners

    def transfer(H):
        p = np.column_stack([obj[:, :2], np.ones(len(obj))]) @ H.T
        return p[:, :2] / p[:, 2:]

    ref = transfer(Hcv)[keep]
    assert np.max(np.linalg.norm(transfer(Hr)[keep] - ref, axis=1)) < 0.3     # measured 0.13 px
    assert np.max(np.linalg.norm(transfer(Hp)[keep] - ref, axis=1)) > 3.0     # measured 11.6 px


def test_small_nanmedian_is_numpys_bitwise():
    """The rank-based median of the IRLS start is numpy's nanmedian to the bit: NaNs left out, ties, even
    and odd counts, all-NaN rows (NaN)."""
    from camfit.fit._closed_form import nanmedian_small

    rng = np.random.default_rng(6)
    median = jax.jit(nanmedian_small)
    for trial in range(60):
        n = int(rng.integers(1, 80))
        x = rng.normal(size=(4, n))
        if trial % 3 == 0:
            x = np.round(x, 1)
        x[rng.random(x.shape) < 0.3] = np.nan
        x[0] = np.nan
        # NaN columns up to one of four widths (a NaN is left out, so the median is the same): four
        # compilations, not sixty op-by-op ones.
        width = next(w for w in (1, 8, 32, 80) if w >= n)
        x = np.concatenate([x, np.full((4, width - n), np.nan)], 1)
        with np.errstate(all="ignore"), __import__("warnings").catch_warnings():
            __import__("warnings").simplefilter("ignore", RuntimeWarning)
            ref = np.nanmedian(x, axis=-1)
        np.testing.assert_array_equal(np.asarray(median(jnp.asarray(x))), ref)


def test_plane_frame_axes_are_the_svds():
    """The board's frame from its 3 × 3 scatter: an orthonormal right-handed basis whose third axis is the
    normal numpy's SVD of the centred points gives (to rounding), the points' plane coordinates z ≈ 0."""
    from camfit.fit._closed_form import plane_frame

    rng = np.random.default_rng(7)
    R = cv2.Rodrigues(rng.normal(size=3))[0]
    g = np.stack(np.meshgrid(np.arange(9), np.arange(6)), -1).reshape(-1, 2) * 0.03
    pts = np.column_stack([g, np.zeros(len(g))]) @ R.T + [0.3, -0.2, 1.5]
    c, B = (np.asarray(a) for a in jax.jit(plane_frame)(jnp.asarray(np.tile(pts, (13, 1)))))
    np.testing.assert_allclose(B.T @ B, np.eye(3), atol=1e-14)
    assert abs(np.linalg.det(B) - 1) < 1e-14
    n_svd = np.linalg.svd(pts - pts.mean(0))[2][2]
    assert abs(abs(B[:, 2] @ n_svd) - 1) < 1e-14
    assert np.max(np.abs((pts - c) @ B[:, 2])) < 1e-14
