"""Calibration on OpenCV's own stereo chessboard data (stored sub-pixel corners), against
cv2.calibrateCamera / cv2.stereoCalibrate computed here in the same run (issue 4's evidence)."""

import json

import numpy as np
import pytest

import camfit
from camfit.calib._calibrate import load_stored_corners, run_calibration
from camfit.calib import calibration_section


@pytest.fixture(scope="module")
def data(stereo_9x6_dir):
    obj, size, views = load_stored_corners(str(stereo_9x6_dir / "corners_9x6_subpix.npz"))
    cal = run_calibration(obj, size, views, distortion="radtan5", progress=lambda m: None)
    return obj, size, views, cal


@pytest.fixture(scope="module")
def opencv(data):
    import cv2

    obj, size, views, _ = data
    names = sorted(views["left"])
    objp = [obj.astype(np.float32)] * len(names)
    out = {}
    for eye in ("left", "right"):
        imgp = [views[eye][v].astype(np.float32).reshape(-1, 1, 2) for v in names]
        out[eye] = cv2.calibrateCamera(objp, imgp, tuple(size), None, None)   # OpenCV's default flags
    L = [views["left"][v].astype(np.float32).reshape(-1, 1, 2) for v in names]
    R = [views["right"][v].astype(np.float32).reshape(-1, 1, 2) for v in names]
    out["stereo"] = cv2.stereoCalibrate(objp, L, R, out["left"][1], out["left"][2], out["right"][1],
                                        out["right"][2], tuple(size), flags=cv2.CALIB_FIX_INTRINSIC)
    return out


@pytest.mark.parametrize("eye", ["left", "right"])
def test_intrinsics_and_distortion_match_calibratecamera(data, opencv, eye):
    sec = calibration_section(data[3])
    rms, K, dist, _, _ = opencv[eye]
    ours = sec[eye]
    K_ours = np.array(ours["K"])
    for (i, j) in [(0, 0), (1, 1), (0, 2), (1, 2)]:
        assert abs(K_ours[i, j] - K[i, j]) < 0.05, (eye, i, j, K_ours[i, j], K[i, j])
    assert np.max(np.abs(np.array(ours["dist"]) - dist.ravel()[:5])) < 1e-3
    assert abs(ours["rms_px"] - rms) < 1e-3


def test_stereo_translation_matches_stereocalibrate(data, opencv):
    sec = calibration_section(data[3])
    rms, *_, R, T = opencv["stereo"][:7]
    T_ours = np.array(sec["stereo"]["free"]["T"])
    assert np.max(np.abs(T_ours - T.ravel())) < 1e-4            # 0.1 mm
    assert np.max(np.abs(np.array(sec["stereo"]["free"]["R"]) - R)) < 1e-5
    assert abs(sec["stereo"]["free"]["rms_px"] - rms) < 1e-3
    # The reference folder's numbers (OpenCV 5.1.0 on the same corners): baseline 83.62 mm.
    assert abs(np.linalg.norm(T_ours) * 1000 - 83.62) < 0.01


def test_seed_ipd_model_is_reported_beside_free_extrinsics(data):
    sec = calibration_section(data[3])
    free, seed = sec["stereo"]["free"], sec["stereo"]["seed_ipd"]
    # The seed's rig (parallel eyes offset on x̂) is a special case of the free one: never a better fit.
    assert seed["rms_px"] >= free["rms_px"] - 1e-9
    # Its IPD is close to the free baseline's x component (the rig is nearly parallel).
    assert abs(seed["ipd_m"] - abs(free["T"][0])) < 0.005


def test_reference_file_agrees(data, stereo_9x6_dir):
    """The numbers stored in the folder were OpenCV 5.1.0's; ours agree with them too."""
    ref = json.loads((stereo_9x6_dir / "MEASURED_opencv_5.1.0.json").read_text())
    sec = calibration_section(data[3])
    K_ref = np.array(ref["left_9x6"]["K_default"])
    np.testing.assert_allclose(np.array(sec["left"]["K"]), K_ref, atol=0.05)


def test_radial_model_monotonic_over_the_image(data):
    """OpenCV's fitted left model (k3 = 0.25) — the check runs on each camera and reports the radius."""
    sec = calibration_section(data[3])
    for eye in ("left", "right"):
        c = sec[eye]
        assert c["image_max_radius_normalized"] > 0.5
        if c["radial_monotonic"]:
            assert c["radial_limit_normalized"] is None or c["radial_limit_normalized"] > c["image_max_radius_normalized"]
        else:
            assert c["radial_limit_normalized"] <= c["image_max_radius_normalized"]


def test_fix_k3_matches_calib_fix_k3(data):
    import cv2

    obj, size, views, _ = data
    from camfit.calib._calibrate import calibrate_camera

    names = sorted(views["left"])
    res = calibrate_camera(obj, [views["left"][v] for v in names], size, fix={"k3": 0.0})
    rms, K, dist, _, _ = cv2.calibrateCamera([obj.astype(np.float32)] * len(names),
                                             [views["left"][v].astype(np.float32).reshape(-1, 1, 2) for v in names],
                                             tuple(size), None, None, flags=cv2.CALIB_FIX_K3)
    assert res.param("distortion.mono.k3") == 0.0
    assert abs(res.param("distortion.mono.k1") - dist.ravel()[0]) < 1e-3
    assert abs(res.rms_px - rms) < 1e-3
