"""`camfit calibrate` on OpenCV's 13-pair sample writes a calibration.yml that cv2.FileStorage, cv2.stereoRectify
and cv2.initUndistortRectifyMap take as it is (OpenCV's own names), and a JSON twin with the same content."""

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from camfit.calib import read_opencv_yaml, sample_stereo_9x6, stereo_rectify  # noqa: E402
from camfit.calib._calibrate import load_stored_corners  # noqa: E402

CRIT = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 1000, 1e-15)


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    from camfit.cli.main import main

    out = tmp_path_factory.mktemp("calib13")
    path = str(sample_stereo_9x6() / "corners_9x6_subpix.npz")
    assert main(["calibrate", "--corners", path, "--no-figures", "-o", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def opencv_stereo():
    obj, size, views = load_stored_corners(str(sample_stereo_9x6() / "corners_9x6_subpix.npz"))
    names = sorted(views["left"])
    O = [obj.astype(np.float32)] * len(names)
    L = [views["left"][v].astype(np.float32).reshape(-1, 1, 2) for v in names]
    R = [views["right"][v].astype(np.float32).reshape(-1, 1, 2) for v in names]
    out = cv2.stereoCalibrateExtended(O, L, R, None, None, None, None, size, None, None, flags=0, criteria=CRIT)
    return size, names, out


def test_filestorage_stereorectify_initundistortrectifymap_take_the_file(cli_run, opencv_stereo):
    size, names, out = opencv_stereo
    rms, K1, D1, K2, D2, R, T, E, F = out[:9]
    pve = out[-1]
    fs = cv2.FileStorage(str(cli_run / "calibration.yml"), cv2.FILE_STORAGE_READ)
    n = {k: fs.getNode(k).mat() for k in ("K1", "D1", "K2", "D2", "R", "T", "E", "F", "R1", "R2", "P1", "P2", "Q")}
    W, H = int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real())
    isz = fs.getNode("image_size")
    assert (W, H) == tuple(size) == (int(isz.at(0).real()), int(isz.at(1).real()))
    assert fs.getNode("units").string() == "m"
    rms_file = fs.getNode("rms").real()
    pv = fs.getNode("per_view_errors").mat()
    fs.release()
    # The joint fit is stereoCalibrate's optimum (flags 0), here to 1e-9 px.
    assert abs(rms_file - rms) < 1e-9
    # (OpenCV's perViewErrors come from its last evaluated point, not quite its returned one: 1e-5 here.)
    np.testing.assert_allclose(pv, pve, atol=1e-5)
    # Parameters agree as far as the flat optimum pins them (T to 1e-7 m, R to ~1e-7); E and F are
    # stereoCalibrate's formulas of the file's own R, T, K (F scaled to F[2,2] = 1).
    np.testing.assert_allclose(n["T"], T, atol=1e-7)
    np.testing.assert_allclose(n["E"], E, atol=1e-7)
    np.testing.assert_allclose(n["F"] / np.linalg.norm(n["F"]), F / np.linalg.norm(F), atol=1e-5)
    t = n["T"].ravel()
    np.testing.assert_allclose(n["E"], np.cross(t, n["R"].T).T, atol=1e-15)
    assert n["F"][2, 2] == pytest.approx(1.0, abs=1e-15)
    # The file's keys go straight into OpenCV's rectification and maps.
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(n["K1"], n["D1"], n["K2"], n["D2"], (W, H), n["R"], n["T"])
    for a, b in ((R1, n["R1"]), (R2, n["R2"]), (P1, n["P1"]), (P2, n["P2"]), (Q, n["Q"])):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    m1x, m1y = cv2.initUndistortRectifyMap(n["K1"], n["D1"], n["R1"], n["P1"], (W, H), cv2.CV_32FC1)
    m2x, m2y = cv2.initUndistortRectifyMap(n["K2"], n["D2"], n["R2"], n["P2"], (W, H), cv2.CV_32FC1)
    assert m1x.shape == (H, W) and np.isfinite(m1x).all() and np.isfinite(m2y).all()
    # Rectified: a board corner's rows agree in both images (epipolar lines horizontal), to a fraction of a pixel.
    obj, _, views = load_stored_corners(str(sample_stereo_9x6() / "corners_9x6_subpix.npz"))
    ul = cv2.undistortPoints(views["left"]["01"].reshape(-1, 1, 2), n["K1"], n["D1"], R=n["R1"], P=n["P1"])
    ur = cv2.undistortPoints(views["right"]["01"].reshape(-1, 1, 2), n["K2"], n["D2"], R=n["R2"], P=n["P2"])
    assert np.median(np.abs(ul[:, 0, 1] - ur[:, 0, 1])) < 0.5


def test_json_twin_and_reader_give_the_same_record(cli_run):
    y = read_opencv_yaml(cli_run / "calibration.yml")
    j = read_opencv_yaml(cli_run / "calibration.json")
    assert set(y) == set(j)
    for k in y:
        if isinstance(y[k], np.ndarray):
            np.testing.assert_allclose(np.asarray(j[k], float), np.asarray(y[k], float).reshape(np.shape(j[k])),
                                       rtol=1e-12, err_msg=k)
        else:
            assert y[k] == j[k], k
    # σ in pixels of the same size as OpenCV's own stdDeviations (checked exactly in test_calibrate_flags.py),
    # the OpenXR fov of K1 (angle_left = −atan((cx + ½)/fx) …), the right eye's position −RᵀT in OpenXR axes.
    assert 0.05 < y["std_dev_K1"][0, 0] < 5 and y["std_dev_K1"].shape == (1, 4)
    K1 = y["K1"]
    np.testing.assert_allclose(y["openxr_left_fov"][0], -np.arctan((K1[0, 2] + 0.5) / K1[0, 0]), atol=1e-9)
    np.testing.assert_allclose(y["openxr_left_fov"][2], np.arctan((K1[1, 2] + 0.5) / K1[1, 1]), atol=1e-9)
    c = -y["R"].T @ y["T"].ravel()
    np.testing.assert_allclose(y["openxr_right_position"], c * [1, -1, -1], atol=1e-12)
    assert y["view_names"] == ["01", "02", "03", "04", "05", "06", "07", "08", "09", "11", "12", "13", "14"]


def test_stereo_rectify_is_opencvs(opencv_stereo):
    size, _, out = opencv_stereo
    rms, K1, D1, K2, D2, R, T = out[:7]
    ours = stereo_rectify(K1, D1, K2, D2, size, R, T, alpha=0.0)
    ref = cv2.stereoRectify(K1, D1, K2, D2, tuple(size), R, T, alpha=0.0)
    for a, b in zip(ours[:5], ref[:5]):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="`R`"):
        stereo_rectify(K1, D1, K2, D2, size, 2 * R, T)


def test_per_view_board_layouts_in_a_json_corners_file(tmp_path):
    """A view whose board is given in its own layout (axes swapped, corners in another order) is the same
    observation: `camfit calibrate --corners c.json` (one camera) gives the fit of the shared layout."""
    import json

    from camfit.calib import calibrate_camera
    from camfit.cli.main import main

    obj, size, views = load_stored_corners(str(sample_stereo_9x6() / "corners_9x6_subpix.npz"))
    names = sorted(views["left"])
    perm = np.random.default_rng(0).permutation(len(obj))
    layouts = {v: obj.tolist() for v in names}
    cam = {v: views["left"][v].tolist() for v in names}
    layouts["03"] = obj[perm][:, [1, 0, 2]].tolist()          # x ↔ y, shuffled
    cam["03"] = views["left"]["03"][perm].tolist()
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"image_size": list(size), "object_points": layouts, "camera": cam}))
    assert main(["calibrate", "--corners", str(path), "--no-figures", "-o", str(tmp_path / "out")]) == 0
    y = read_opencv_yaml(tmp_path / "out" / "calibration.yml")
    ref = calibrate_camera(obj, np.stack([views["left"][v] for v in names]), size)
    assert abs(y["avg_reprojection_error"] - float(ref.rms_px)) < 1e-10
    np.testing.assert_allclose(y["camera_matrix"], np.asarray(ref.K), atol=1e-6)
    assert y["view_names"] == names


def test_json_twin_writes_undetermined_sigmas_as_null_and_reads_them_back(tmp_path):
    """A σ the data do not determine is NaN in the record: the JSON twin holds null there (strict JSON, which
    Python's own parser reads with NaN refused), the YAML .nan, and both read back to the same NaN."""
    import json

    from camfit.calib import write_opencv_json, write_opencv_yaml

    sd = np.array([[0.17, np.nan, 2e-4, np.inf]])
    rec = {"image_width": 640, "image_height": 480, "std_dev_D1": sd, "rms": 0.44}
    js, yml = write_opencv_json(tmp_path / "c.json", rec), write_opencv_yaml(tmp_path / "c.yml", rec)
    raw = json.loads((tmp_path / "c.json").read_text(), parse_constant=lambda c: pytest.fail(f"JSON has {c}"))
    assert raw["std_dev_D1"] == [[0.17, None, 2e-4, None]]
    back_js, back_yml = read_opencv_yaml(js), read_opencv_yaml(yml)
    np.testing.assert_array_equal(back_js["std_dev_D1"], [[0.17, np.nan, 2e-4, np.nan]])
    assert np.isnan(np.asarray(back_yml["std_dev_D1"], np.float64)[0, 1])
