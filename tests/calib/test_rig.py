"""The N-camera rig calibration (issue 39) against cv2.calibrateMultiview and cv2.projectPoints (computed here, in
the same run), camfit's own calibrate_stereo (itself equal to cv2.stereoCalibrate, tests/calib/test_fast_stereo.py)
and the truth of synthetic rigs rendered by cv2.projectPoints.

All 3-camera fits share one shape (3 cameras, 10 views, 6 × 5 corners, 640 × 480): one compiled program."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from camfit.calib import calibrate_camera, calibrate_rig, calibrate_stereo, write_rig_calibration
from camfit.calib._calibrate import load_stored_corners
from camfit.calib._rig_figures import shared_views

SIZE = (640, 480)
C, V, COLS, ROWS = 3, 10, 6, 5
CRIT = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 1000, 1e-15)
WELSCH_SCALE = 30.0   # OpenCV 5.1 multiview_calibration.cpp: RBS_FNC_SCALE, weights exp(−e²/30) (RobustExpFunction)


def _rot(rv):
    return cv2.Rodrigues(np.asarray(rv, np.float64))[0]


def _rig(yaw: float, seed: int, noise: float = 0.2):
    """Truth and corners of a 3-camera rig (camera k yawed by k·``yaw``), rendered by cv2.projectPoints and
    rounded to float32 (cv2.calibrateMultiview's input); ``inside``: the corners within each image."""
    rng = np.random.default_rng(seed)
    X = np.zeros((COLS * ROWS, 3))
    X[:, :2] = np.mgrid[0:COLS, 0:ROWS].T.reshape(-1, 2) * 0.04
    K = [np.array([[520 + 30 * c, 0, 320 + 5 * c], [0, (520 + 30 * c) * 1.01, 240 - 4 * c], [0, 0, 1]]) for c in range(C)]
    d = [np.array([-0.25 + 0.03 * c, 0.08, 0.001, -0.0005, -0.01]) for c in range(C)]
    R = [_rot([0.02 * c, -yaw * c, 0.01 * c]) for c in range(C)]
    T = [np.array([0.12 * c, 0.005 * c, 0.01 * c]) for c in range(C)]
    uv = np.zeros((C, V, len(X), 2))
    for v in range(V):
        Rb = _rot(rng.normal(0, 0.35, 3))
        tb = np.array([0.1, 0.0, 0.6]) + rng.normal(0, [0.08, 0.06, 0.1]) - Rb @ X.mean(0)
        for c in range(C):
            p, _ = cv2.projectPoints(X, cv2.Rodrigues(R[c] @ Rb)[0], R[c] @ tb + T[c], K[c], d[c])
            uv[c, v] = p[:, 0] + rng.normal(0, noise, (len(X), 2))
    inside = (uv[..., 0] > 0) & (uv[..., 0] < SIZE[0] - 1) & (uv[..., 1] > 0) & (uv[..., 1] < SIZE[1] - 1)
    f32 = lambda a: a.astype(np.float32).astype(np.float64)  # noqa: E731
    return f32(X), f32(uv), inside, dict(K=K, dist=d, R=R, T=T)


def _sq_errors(res, X, uv):
    """(C, V, N) squared corner errors of a rig result, by cv2.projectPoints."""
    e = np.zeros(uv.shape[:3])
    for c, cam in enumerate(res.cameras.values()):
        for v in range(uv.shape[1]):
            p, _ = cv2.projectPoints(X, cv2.Rodrigues(cam.R @ _rot(res.rvecs[v]))[0], cam.R @ res.tvecs[v] + cam.T,
                                     cam.K, cam.dist)
            e[c, v] = np.sum((p[:, 0] - uv[c, v]) ** 2, -1)
    return e


@pytest.fixture(scope="module")
def whole():
    X, uv, inside, truth = _rig(0.25, seed=4)
    assert inside.all()
    return X, uv, truth


def test_opencv_multiview_problem_gives_its_optimum(whole):
    """cv2.calibrateMultiview (OpenCV 5.1) holds each camera's intrinsics at its own cv2.calibrateCamera and fits
    the poses under Welsch weights exp(−e²/30) (its multiview_calibration.cpp). camfit's rig fit on that problem
    (intrinsics held at OpenCV's, the weights iterated to their fixed point) ends at OpenCV's optimum: RMS to 1e-6
    relative, R, T and board poses to 1e-6; camfit's calibrate_camera gives OpenCV's intrinsics to 1e-4 px."""
    X, uv, _ = whole
    obj = [X.astype(np.float32)] * V
    ip = [[uv[c, v].astype(np.float32) for v in range(V)] for c in range(C)]
    rms, Ks, ds, Rs, Ts, _, rv0, tv0, _ = cv2.calibrateMultiviewExtended(
        obj, ip, [SIZE] * C, np.ones((C, V), np.uint8), np.zeros(C, np.uint8), None, None, None, None, criteria=CRIT)
    w = None
    for _ in range(6):   # the weights settle to 1e-14 in 5 rounds
        res = calibrate_rig(X, uv, None, SIZE, K=list(Ks), dist=[d.ravel() for d in ds], fix_intrinsics=True,
                            weights=w)
        w = np.exp(-_sq_errors(res, X, uv) / WELSCH_SCALE)
    np.testing.assert_allclose(res.rms_px, rms, rtol=1e-6)
    np.testing.assert_allclose(res.rms_px, np.sqrt(_sq_errors(res, X, uv).mean()), rtol=1e-12)
    for c, cam in enumerate(res.cameras.values()):
        np.testing.assert_allclose(cv2.Rodrigues(cam.R)[0].ravel(), np.ravel(Rs[c]), atol=1e-6)
        np.testing.assert_allclose(cam.T, np.ravel(Ts[c]), atol=1e-6)
    np.testing.assert_allclose(res.rvecs, np.asarray(rv0)[..., 0], atol=1e-6)
    np.testing.assert_allclose(res.tvecs, np.asarray(tv0)[..., 0], atol=1e-6)
    mono = calibrate_camera(X, uv[1], SIZE)
    np.testing.assert_allclose(np.asarray(mono.K), Ks[1], atol=1e-4)


def test_joint_fit_lowers_opencvs_rms_and_is_nearer_the_truth(whole):
    """The joint fit (intrinsics free with the poses) is the least-squares optimum: its RMS is below
    cv2.calibrateMultiview's (which holds each camera's mono intrinsics), and it equals the RMS of its own
    parameters by cv2.projectPoints."""
    X, uv, truth = whole
    obj = [X.astype(np.float32)] * V
    ip = [[uv[c, v].astype(np.float32) for v in range(V)] for c in range(C)]
    rms = cv2.calibrateMultiview(obj, ip, [SIZE] * C, np.ones((C, V), np.uint8), np.zeros(C, np.uint8), None, None,
                                 None, None, criteria=CRIT)[0]
    res = calibrate_rig(X, uv, None, SIZE)
    assert res.converged
    assert res.rms_px < rms
    np.testing.assert_allclose(res.rms_px, np.sqrt(_sq_errors(res, X, uv).mean()), rtol=1e-12)
    for c, cam in enumerate(res.cameras.values()):
        np.testing.assert_allclose(cam.T, truth["T"][c], atol=5e-3)


def test_partial_views_recover_the_truth_better_than_whole_views_only():
    """A rig whose side cameras see the board in part in most views: every seen corner (the mask) gives
    intrinsics and poses nearer the truth than the views seen whole only."""
    X, uv, inside, truth = _rig(0.4, seed=2, noise=0.3)
    whole_only = inside & inside.all(-1, keepdims=True)
    assert whole_only.sum() < 0.9 * inside.sum() and inside[0].all()
    errs = {}
    for name, mask in (("partial", inside), ("whole", whole_only)):
        res = calibrate_rig(X, np.where(mask[..., None], uv, np.nan), mask, SIZE)
        cams = list(res.cameras.values())
        errs[name] = (sum(np.abs(np.asarray(cam.K) - truth["K"][c]).sum() for c, cam in enumerate(cams)),
                      sum(np.abs(cam.T - truth["T"][c]).sum() for c, cam in enumerate(cams)))
        # The rig figure's graph (``_rig_figures.shared_views``): per pair, the kept views both cameras saw.
        seen = mask[:, np.asarray(res.observations.views)].any(-1)
        idx = {f"cam{c}": c for c in range(len(mask))}
        assert shared_views(res) == {(a, b): int(np.sum(seen[idx[a]] & seen[idx[b]])) for a, b in shared_views(res)}
        assert len(shared_views(res)) == len(mask) * (len(mask) - 1) // 2
    assert errs["partial"][0] < errs["whole"][0]
    assert errs["partial"][1] < errs["whole"][1]


def test_a_disconnected_rig_names_the_cameras_not_linked(whole):
    """cam2 shares no view with cam0 and cam1: refused before any fit, naming cam2 (cam3 too when named)."""
    X, uv, _ = whole
    mask = np.ones(uv.shape[:3], bool)
    mask[2, :6] = False
    mask[:2, 6:] = False
    with pytest.raises(ValueError, match=r"camera 'cam2' shares no view .* 'cam0'"):
        calibrate_rig(X, uv, mask, SIZE)


def test_two_cameras_equal_calibrate_stereo_and_an_empty_camera_is_named(stereo_9x6_dir, tmp_path):
    """OpenCV's 13 stereo pairs as a rig of three cameras, the third seeing nothing: a warning names it and
    leaves it out, and the two others equal calibrate_stereo's joint fit (itself cv2.stereoCalibrate's optimum);
    calibration.json carries them."""
    obj, size, views = load_stored_corners(str(stereo_9x6_dir / "corners_9x6_subpix.npz"))
    names = sorted(set(views["left"]) & set(views["right"]))
    L = np.stack([views["left"][v] for v in names]).astype(np.float64)
    R = np.stack([views["right"][v] for v in names]).astype(np.float64)
    px = np.stack([L, R, np.full_like(L, np.nan)])
    with pytest.warns(UserWarning, match=r"camera 'top' saw no view .* left out"):
        res = calibrate_rig(obj, px, None, size, camera_names=("left", "right", "top"))
    ref = calibrate_stereo(obj, L, R, size)
    assert res.left_out == ("top",) and list(res.cameras) == ["left", "right"]
    np.testing.assert_allclose(res.rms_px, float(ref.rms_px), rtol=1e-9)
    right = res.cameras["right"]
    np.testing.assert_allclose(res.cameras["left"].K, np.asarray(ref.K_left), atol=1e-4)
    np.testing.assert_allclose(right.K, np.asarray(ref.K_right), atol=1e-4)
    np.testing.assert_allclose(right.dist, np.asarray(ref.dist_right), atol=1e-6)
    np.testing.assert_allclose(right.R, np.asarray(ref.R), atol=1e-6)
    np.testing.assert_allclose(right.T, np.asarray(ref.T), atol=1e-6)
    np.testing.assert_allclose(right.stddev, np.asarray(ref.stddev_right), rtol=1e-4)
    out = json.loads(open(write_rig_calibration(res, tmp_path / "calibration.json")).read())
    cam = out["cameras"]["right"]
    np.testing.assert_allclose(cam["camera_matrix"], np.asarray(ref.K_right), atol=1e-4)
    np.testing.assert_allclose(cam["T"], np.asarray(ref.T), atol=1e-6)
    assert cam["model"] == "radtan5" and cam["image_size"] == list(size) and out["left_out"] == ["top"]
