"""Calibration on OpenCV's own stereo chessboard data (stored sub-pixel corners), against
cv2.calibrateCamera / cv2.stereoCalibrate computed here in the same run (issue 4's evidence)."""

import json

import jax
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
    from camfit.calib import calibrate_camera

    names = sorted(views["left"])
    res = calibrate_camera(obj, [views["left"][v] for v in names], size, method="sequential", fix={"k3": 0.0})
    rms, K, dist, _, _ = cv2.calibrateCamera([obj.astype(np.float32)] * len(names),
                                             [views["left"][v].astype(np.float32).reshape(-1, 1, 2) for v in names],
                                             tuple(size), None, None, flags=cv2.CALIB_FIX_K3)
    assert res.param("distortion.mono.k3") == 0.0
    assert abs(res.param("distortion.mono.k1") - dist.ravel()[0]) < 1e-3
    assert abs(res.rms_px - rms) < 1e-3


def test_method_sequential_is_run_calibrations_fit_and_the_old_call_warns(data):
    # camfit.calib.calibrate_camera / calibrate_stereo with method="sequential" are the fits run_calibration
    # makes (the same numbers); the general fitter's old spellings still give them, with a warning.
    from camfit.calib import calibrate_camera, calibrate_stereo

    obj, size, views, cal = data
    mono = calibrate_camera(obj, cal.left_views, size, method="sequential")
    np.testing.assert_array_equal(mono.theta, cal.left.theta)
    rig = calibrate_stereo(obj, cal.left_views, cal.right_views, size, method="sequential", left=cal.left,
                           right=cal.right)
    np.testing.assert_array_equal(rig.theta, cal.stereo_free.theta)
    with pytest.warns(DeprecationWarning, match=r"use camfit\.calib\.calibrate_stereo\(.*method='sequential', "
                                                r"left=left, right=right\)"):
        old = calibrate_stereo(obj, cal.left_views, cal.right_views, size, cal.left, cal.right)
    np.testing.assert_array_equal(old.theta, cal.stereo_free.theta)
    with pytest.warns(DeprecationWarning, match=r"method='sequential', solver=\.\.\."):
        old = calibrate_camera(obj, cal.left_views, size, solver="camfit.levenberg_marquardt")
    np.testing.assert_array_equal(old.theta, cal.left.theta)


def test_joint_is_the_default_and_the_fast_names_warn_with_the_same_result(data):
    from camfit.calib import _stereo_fast, calibrate_camera, calibrate_stereo

    obj, size, views, cal = data
    L, R = np.stack(cal.left_views), np.stack(cal.right_views)
    new = calibrate_stereo(obj, L, R, size)
    assert isinstance(new, camfit.calib.StereoCalibration)
    ref = _stereo_fast.calibrate_stereo_fast(obj, L, R, size)
    with pytest.warns(DeprecationWarning, match=r"calibrate_stereo_fast is deprecated; use camfit\.calib\."
                                                r"calibrate_stereo"):
        old = camfit.calib.calibrate_stereo_fast(obj, L, R, size)
    # Every array of the results, the inputs they carry (observations) included.
    leaves = jax.tree.leaves
    for a, b, c in zip(leaves(new), leaves(ref), leaves(old), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(np.asarray(c), np.asarray(b))
    mono = calibrate_camera(obj, L, size)
    with pytest.warns(DeprecationWarning, match=r"use camfit\.calib\.calibrate_camera"):
        old = camfit.calib.calibrate_camera_fast(obj, L, size)
    for a, b in zip(leaves(mono), leaves(old), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_method_takes_only_its_own_options(data):
    from camfit.calib import calibrate_camera, calibrate_stereo

    obj, size, views, cal = data
    with pytest.raises(ValueError, match="argument `method` must be one of 'joint', 'sequential'"):
        calibrate_camera(obj, cal.left_views, size, method="bundle")
    with pytest.raises(ValueError, match="argument `solver` is an option of method='sequential', not of "
                                         "method='joint'"):
        calibrate_camera(obj, cal.left_views, size, method="joint", solver="camfit.levenberg_marquardt")
    with pytest.raises(ValueError, match="argument `K_left` is an option of method='joint'"):
        calibrate_stereo(obj, cal.left_views, cal.right_views, size, method="sequential", K_left=np.eye(3))
    with pytest.raises(ValueError, match="argument `colour` is no option of calibrate_stereo"):
        calibrate_stereo(obj, cal.left_views, cal.right_views, size, colour=1)
