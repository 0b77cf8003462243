"""Hard cold starts of ``fit_pose_batch`` (issue 36, experiment 7's hostile inputs), against OpenCV.

A board of six points seen in one corner of a 5° view (nearly an affine camera) is planar PnP's worst case:
the homography's pose takes the plane's tilt from perspective terms that the noise buries, its start is tens
of degrees off, and Levenberg–Marquardt crawls in the valley between the two poses an affine camera cannot
tell apart. Before the affine pair of starts (``_pose._affine_pair``, both refined: ``_flat_starts``), these
stopped unconverged above the optimum, or converged to the other, worse, minimum (the wrong answer that
experiment 7 found called converged: RMS 0.482 px against 0.469 px).

Reference: the least cost of cv2.solvePnP (SQPNP and IPPE) and of the truth, each refined by
cv2.solvePnPRefineLM; the fit must reach it within 1 % of RMS (experiment 7's criterion).
"""

import cv2
import jax.numpy as jnp
import numpy as np
import pytest

from camfit.fit._pose import fit_pose_batch

W, H = 640, 480


def _narrow_corner_board(seed: int):
    """Six points on a plane tilted up to 60° from the view, seen in the top-left quarter of a 5° view at
    depth 4, from a random pose; OpenCV pixels with 0.5–2 px noise. Returns points, pixels, K, rvec, tvec."""
    rng = np.random.default_rng(seed)
    f = (W / 2) / np.tan(np.radians(5.0) / 2)
    K = np.array([[f, 0, (W - 1) / 2 + 3.0], [0, f, (H - 1) / 2 - 2.0], [0, 0, 1.0]])
    uv = np.column_stack([rng.uniform(0, W / 4, 6), rng.uniform(0, H / 4, 6)])
    rays = np.column_stack([(uv - K[:2, 2]) / f, np.ones(6)])
    tilt, az = rng.uniform(0, np.radians(60)), rng.uniform(-np.pi, np.pi)
    normal = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)])
    on_axis = np.array([rays[:, 0].mean(), rays[:, 1].mean(), 1.0]) * 4.0
    in_camera = rays * ((on_axis @ normal) / (rays @ normal))[:, None]
    rng.normal(size=4)   # unused: keeps the draws of the search the seeds below come from
    R = cv2.Rodrigues(rng.normal(size=3))[0]
    t = -R @ (rng.normal(size=3) * 2.0)
    points = (in_camera - t) @ R
    rvec = cv2.Rodrigues(R)[0]
    pixels = cv2.projectPoints(points, rvec, t, K, None)[0][:, 0]
    assert np.all(in_camera[:, 2] > 0)
    return points, pixels + rng.normal(size=(6, 2)) * rng.uniform(0.5, 2.0), K, rvec[:, 0], t


def _refined_rms(points, pixels, K, rvec, tvec) -> float:
    r, t = cv2.solvePnPRefineLM(points, pixels, K, None, np.reshape(rvec, (3, 1)).astype(np.float64),
                                np.reshape(tvec, (3, 1)).astype(np.float64),
                                criteria=(cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 200, 1e-12))
    p = cv2.projectPoints(points, r, t, K, None)[0][:, 0]
    return float(np.sqrt(np.mean(np.sum((p - pixels) ** 2, -1))))


def _optimum_rms(points, pixels, K, rvec, tvec) -> float:
    best = [_refined_rms(points, pixels, K, rvec, tvec)]
    for flag in (cv2.SOLVEPNP_SQPNP, cv2.SOLVEPNP_IPPE):
        ok, r, t = cv2.solvePnP(points, pixels, K, None, flags=flag)
        if ok:
            best.append(_refined_rms(points, pixels, K, r, t))
    return min(best)


# Seeds the fit missed before: 285 stopped at RMS 1.27 px (optimum 0.624), 316 at 0.687 (optimum 0.663, the
# other minimum, like experiment 7's false convergence).
@pytest.mark.parametrize("seed", [285, 316])
def test_narrow_view_board_reaches_the_optimum(seed):
    points, pixels, K, rvec, tvec = _narrow_corner_board(seed)
    best = _optimum_rms(points, pixels, K, rvec, tvec)
    res = fit_pose_batch(jnp.asarray(points), jnp.asarray(pixels)[None], jnp.asarray(K))
    rms = float(res.rms_px[0])
    assert rms <= 1.01 * best, (rms, best, bool(res.converged[0]))
