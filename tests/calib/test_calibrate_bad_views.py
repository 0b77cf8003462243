"""Bad views found and named: rendered chessboard images (a known K), three views with shifted corners and one
blurred image (σ = 4 px); camfit names those four, and after dropping them its K is within 0.1 px of the clean
set's. Files that are not images, a folder and an image of another size are reported as such and skipped."""

import os

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from camfit.calib import board_object_points, calibrate_camera, detect_views, flag_views, format_view_table  # noqa
from camfit.calib._views import corner_errors, natural_sorted  # noqa: E402

K_TRUE = np.array([[600.0, 0, 322.0], [0, 600.0, 236.0], [0, 0, 1]])
SIZE = (640, 480)
BOARD = (9, 6)
SQUARE = 0.025
N_VIEWS = 24


def _render(rvec, tvec, rng):
    """A 9 × 6 chessboard seen by K_TRUE (no distortion), 4× supersampled, with mild noise."""
    s, m = 40, 40                                               # texture: 40 px squares, 40 px margin
    tex = np.full(((BOARD[1] + 1) * s + 2 * m, (BOARD[0] + 1) * s + 2 * m), 255, np.uint8)
    for r in range(BOARD[1] + 1):
        for c in range(BOARD[0] + 1):
            if (r + c) % 2 == 0:
                tex[m + r * s:m + (r + 1) * s, m + c * s:m + (c + 1) * s] = 0
    # board metres → texture pixels: inner corner (0, 0) sits at (m + s, m + s)
    k = s / SQUARE
    A = np.array([[k, 0, m + s - 0.5], [0, k, m + s - 0.5], [0, 0, 1]])
    R = cv2.Rodrigues(np.asarray(rvec, float))[0]
    H = K_TRUE @ np.column_stack([R[:, 0], R[:, 1], tvec]) @ np.linalg.inv(A)
    # 4× supersampled: the small pixel u's centre is at 4u + 1.5 in the big image (INTER_AREA averages 4 × 4).
    big = cv2.warpPerspective(tex, np.array([[4, 0, 1.5], [0, 4, 1.5], [0, 0, 1]]) @ H, (SIZE[0] * 4, SIZE[1] * 4),
                              flags=cv2.INTER_LINEAR, borderValue=128)
    img = cv2.resize(big, SIZE, interpolation=cv2.INTER_AREA).astype(float) + rng.normal(0, 1.0, SIZE[::-1])
    return np.clip(img, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def image_set(tmp_path_factory):
    rng = np.random.default_rng(7)
    d = tmp_path_factory.mktemp("bad_views")
    poses = []
    for i in range(N_VIEWS):
        # Tilted up to 43° (focal length well determined: σ_fx ≈ 0.07 px), the board's centre near the axis.
        rv = np.array([rng.uniform(-0.75, 0.75), rng.uniform(-0.75, 0.75), rng.uniform(-0.2, 0.2)])
        R = cv2.Rodrigues(rv)[0]
        tv = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(0.3, 0.4)]) - R @ [0.1, 0.0625, 0]
        poses.append((rv, tv))
        cv2.imwrite(str(d / f"cam{i + 1}.png"), _render(rv, tv, rng))
    blurred = d / "cam7.png"
    img = cv2.imread(str(blurred), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(d / "clean_cam7.png"), img)
    cv2.imwrite(str(blurred), cv2.GaussianBlur(img, (0, 0), 4.0))
    return d


@pytest.fixture(scope="module")
def detected(image_set):
    paths = natural_sorted(str(p) for p in image_set.glob("cam*.png"))
    return paths, detect_views(paths, BOARD)


def _shift(pix, names, obj):
    """Corners 5–12.6 px off in views cam3, cam6, cam11 (a detector's mismatches, as in the issue's real set)."""
    rng = np.random.default_rng(1)
    bad = pix.copy()
    for v in [names.index(n) for n in ("cam3", "cam6", "cam11")]:
        j = rng.choice(len(obj), 12, replace=False)
        ang = rng.uniform(0, 2 * np.pi, 12)
        bad[v, j] += rng.uniform(5, 12.6, 12)[:, None] * np.c_[np.cos(ang), np.sin(ang)]
    return bad


@pytest.fixture(scope="module")
def sets(image_set, detected):
    """(obj, names, detected corners, the clean set, K of the clean set): the clean set is the same views with
    the unblurred cam7 and no shifted corners."""
    paths, det = detected
    obj = board_object_points(*BOARD, SQUARE)
    paths = [p for p in paths if det.corners[p] is not None]
    names = [os.path.basename(p)[:-4] for p in paths]
    pix = np.stack([det.corners[p] for p in paths])
    clean = pix.copy()
    clean[names.index("cam7")] = detect_views([str(image_set / "clean_cam7.png")], BOARD).corners[
        str(image_set / "clean_cam7.png")]
    return obj, names, pix, clean, np.asarray(calibrate_camera(obj, clean, SIZE).K)


def test_bad_views_are_named_and_dropping_them_recovers_k(image_set, detected, sets):
    paths, det = detected
    obj, names, pix, clean, K_clean = sets
    assert all("not found" in why for why in det.problems.values()) and len(det.problems) <= 2
    assert set(det.blurred) == {str(image_set / "cam7.png")}
    assert np.max(np.abs(K_clean - K_TRUE)) < 1.0                   # the renderer is right
    bad = _shift(pix, names, obj)
    res = calibrate_camera(obj, bad, SIZE)
    err = corner_errors(res.K, res.dist, res.rvecs, res.tvecs, np.broadcast_to(obj, bad.shape[:2] + (3,)), bad)
    other = {os.path.basename(p)[:-4]: why for p, why in det.blurred.items()}
    rows = flag_views(names, {"camera": err}, other=other)
    flagged = {r.view for r in rows if r.bad}
    assert flagged == {"cam3", "cam6", "cam11", "cam7"}
    table = format_view_table(rows, only_flagged=True)
    assert "blurred" in table and "RMS" in table and "cam11" in table
    # Dropped and refitted: K within 0.1 px of the clean set's.
    keep = [i for i, n in enumerate(names) if n not in flagged]
    K_kept = np.asarray(calibrate_camera(obj, bad[keep], SIZE).K)
    assert np.max(np.abs(K_kept - K_clean)) < 0.1, (K_kept, K_clean)
    # Without dropping, the shifted corners pull K away.
    assert np.max(np.abs(np.asarray(res.K) - K_clean)) > 0.1


def test_cli_names_unreadable_files_and_goes_on(image_set, tmp_path, capsys):
    from camfit.cli.main import main

    d = tmp_path / "imgs"
    d.mkdir()
    for i in range(1, 6):
        os.symlink(image_set / f"cam{i}.png", d / f"img{i}.png")
    (d / "img_readme.png").write_text("not an image\n")
    (d / "img_folder.png").mkdir()
    small = cv2.resize(cv2.imread(str(image_set / "cam8.png")), (320, 240))
    cv2.imwrite(str(d / "img_small.png"), small)
    rc = main(["calibrate", "--left", str(d / "img*.png"), "--board", "9x6", "--square", "0.025", "--no-figures",
               "-o", str(tmp_path / "out")])
    cap = capsys.readouterr()
    assert rc == 0
    assert "img_readme.png: not an image" in cap.err
    assert "img_folder.png: a folder" in cap.err
    assert "img_small.png: 320×240 pixels" in cap.err
    assert "camera:" in cap.out and "left" not in cap.out.split("per view")[0]
    fs = cv2.FileStorage(str(tmp_path / "out" / "calibration.yml"), cv2.FILE_STORAGE_READ)
    K = fs.getNode("camera_matrix").mat()
    n = fs.getNode("nr_of_frames").real()
    fs.release()
    assert n == 5 and np.max(np.abs(K - K_TRUE)) < 3.0


def test_views_sort_naturally():
    assert natural_sorted(["view10", "view2", "view1", "view11"]) == ["view1", "view2", "view10", "view11"]
    assert natural_sorted(["14", "02", "1"]) == ["1", "02", "14"]


def test_robust_loss_on_the_joint_fit_resists_shifted_corners(sets, tmp_path, capsys):
    """`camfit calibrate --corners … --loss cauchy`: the shifted corners of three views are down-weighted
    (iteratively reweighted joint fit) and K lands near the clean set's, without dropping any view."""
    import json

    from camfit.calib import read_opencv_yaml
    from camfit.cli.main import main

    obj, names, _, clean, K_clean = sets
    bad = _shift(clean, names, obj)
    f = tmp_path / "bad.json"
    f.write_text(json.dumps({"image_size": list(SIZE), "object_points": obj.tolist(),
                             "camera": {n: bad[i].tolist() for i, n in enumerate(names)}}))
    K_l2 = np.asarray(calibrate_camera(obj, bad, SIZE).K)
    assert main(["calibrate", "--corners", str(f), "--loss", "cauchy", "--loss-scale", "0.5", "--no-figures",
                 "-o", str(tmp_path / "o")]) == 0
    assert "corners down-weighted" in capsys.readouterr().err
    y = read_opencv_yaml(tmp_path / "o" / "calibration.yml")
    err_robust = np.max(np.abs(y["camera_matrix"] - K_clean))
    assert err_robust < 0.1 < np.max(np.abs(K_l2 - K_clean)), (err_robust, np.max(np.abs(K_l2 - K_clean)))
    assert y["loss"].startswith("cauchy")


# ---------------------------------------------------------------------------------------------
# Issue 36: the joint calibration refuses the views that gave confident wrong answers (OpenCV's 13-pair sample)


@pytest.fixture(scope="module")
def stereo_sample():
    from camfit.calib import load_stored_corners, sample_stereo_9x6

    obj, size, views = load_stored_corners(str(sample_stereo_9x6() / "corners_9x6_subpix.npz"))
    names = sorted(views["left"])
    L = np.stack([views["left"][v] for v in names]).astype(np.float64)
    R = np.stack([views["right"][v] for v in names]).astype(np.float64)
    return obj, tuple(size), L, R


def test_copies_of_one_view_are_refused_by_name(stereo_sample):
    """All 13 views copies of view 0 came back converged, fx 943 ± 40 (truth 535.7 ± 0.7)."""
    from camfit.calib import calibrate_camera, calibrate_stereo

    obj, size, L, R = stereo_sample
    with pytest.raises(ValueError, match=r"`pixels_left`/`pixels_right`: view 1 repeats 0 \(0 px RMS\), 2 repeats 0"):
        calibrate_stereo(obj, np.repeat(L[:1], 13, 0), np.repeat(R[:1], 13, 0), size)
    near = L.copy()
    near[7] = L[2] + np.random.default_rng(0).normal(0, 0.1, L[2].shape)   # the board left still: noise only
    with pytest.raises(ValueError, match=r"argument `pixels`: view 7 repeats 2 \(0\.1\d* px RMS\)"):
        calibrate_camera(obj, near, size)
    batch = np.stack([L, L])
    batch[1, 5], Rb = batch[1, 3], np.stack([R, R])
    Rb[1, 5] = Rb[1, 3]
    with pytest.raises(ValueError, match="view 5 repeats 3 .* of rig 1: the same board pose"):
        calibrate_stereo(obj, batch, Rb, size)


def test_too_few_views_for_free_intrinsics_is_refused_as_the_cli_does(stereo_sample):
    """2 views with free intrinsics fitted fx 473 ± 6.8 (9σ off); the CLI refuses them. Held intrinsics need
    only the views R, T need."""
    from camfit.calib import calibrate_camera, calibrate_stereo
    from camfit.calib._view_checks import MIN_VIEWS_FREE

    obj, size, L, R = stereo_sample
    assert MIN_VIEWS_FREE == 3
    with pytest.raises(ValueError, match=r"`pixels_left` holds 2 distinct views; 3 are needed with fx, fy, cx, cy, "
                                         r"k1, k2, p1, p2, k3 free: .* `fix=`"):
        calibrate_stereo(obj, L[:2], R[:2], size)
    with pytest.raises(ValueError, match=r"`pixels` holds 2 distinct views; 3 are needed with k1, k2, p1, p2, k3 "
                                         "free"):
        calibrate_camera(obj, L[:2], size, fix={"fx": 535.7, "fy": 535.7, "cx": 320.0, "cy": 240.0})
    full = calibrate_stereo(obj, L, R, size)
    held = calibrate_stereo(obj, L[:2], R[:2], size, K_left=full.K_left, dist_left=full.dist_left,
                            K_right=full.K_right, dist_right=full.dist_right, fix_intrinsics=True)
    assert bool(held.converged)
    # R, T from 2 views with the 13 views' intrinsics: the baseline within 1 mm of the full fit's (83.45 mm).
    assert abs(np.linalg.norm(np.asarray(held.T)) - np.linalg.norm(np.asarray(full.T))) < 1.0


def test_a_view_from_another_image_size_is_named(stereo_sample):
    """One view's corners doubled (as if from a 1280 × 960 image) fitted fx 733 ± 6.8 (29σ off): refused by
    view and corner; halved (from 320 × 240, inside the image) it is named by its scale."""
    from camfit.calib import calibrate_camera, calibrate_stereo

    obj, size, L, R = stereo_sample
    big = L.copy()
    big[5] *= 2.0
    with pytest.raises(ValueError, match=r"`pixels_left`: view 5 corner 0 at \(1177\.8, 277\.5\) px lies outside the "
                                         r"640×480 image of `image_size` \(54 corners of view 5 do\)"):
        calibrate_stereo(obj, big, R, size)
    small = L.copy()
    small[5] *= 0.5
    with pytest.raises(ValueError, match=r"`pixels`: the board of view 5 \(0\.43× the median view's\) has a size "
                                         "that disagrees"):
        calibrate_camera(obj, small, size)
    # The same corners, halved, are a sound calibration of a 320 × 240 camera: half the focal length.
    half = calibrate_camera(obj, L * 0.5, (320, 240))
    full = calibrate_camera(obj, L, size)
    assert bool(half.converged)
    np.testing.assert_allclose(float(half.K[0, 0]), 0.5 * float(full.K[0, 0]), rtol=1e-3)


def test_pixels_far_outside_any_image_are_refused(stereo_sample):
    """Pixel coordinates × 1.5e6 came back converged with RMS 9.7e6 px, cx 4.7e8 and σ NaN."""
    from camfit.calib import calibrate_stereo

    obj, size, L, R = stereo_sample
    with pytest.raises(ValueError, match=r"`pixels_left`: views 0, 1, 2 and 10 more hold coordinates up to 7\.71e\+08 px, "
                                         "far outside any 640×480 image"):
        calibrate_stereo(obj, L * 1.5e6, R * 1.5e6, size)


def test_the_view_checks_are_skipped_under_the_callers_jit(stereo_sample):
    """Traced inputs (the caller's jit) have no values to check: the copies are fitted, as before."""
    import jax

    from camfit.calib import calibrate_camera

    obj, size, L, _ = stereo_sample
    copies = np.concatenate([L[:4], L[:1]])
    res = jax.jit(lambda p: calibrate_camera(obj, p, size, max_iterations=3))(copies)
    assert res.K.shape == (3, 3)
    with pytest.raises(ValueError, match="view 4 repeats 0"):
        calibrate_camera(obj, copies, size, max_iterations=3)


def test_the_sequential_method_refuses_the_same_views(stereo_sample):
    """method="sequential" (camfit's general fitter) meets the same refusals before it fits."""
    from camfit.calib import calibrate_camera, calibrate_stereo

    obj, size, L, R = stereo_sample
    with pytest.raises(ValueError, match="view 1 repeats 0"):
        calibrate_camera(obj, np.repeat(L[:1], 5, 0), size, method="sequential")
    with pytest.raises(ValueError, match="`pixels_left`: views 0, 1, 2 and 10 more hold coordinates"):
        calibrate_stereo(obj, L * 1.5e6, R * 1.5e6, size, method="sequential")
    with pytest.raises(ValueError, match="`pixels` holds 2 distinct views; 3 are needed with fx, fy, cx, cy free"):
        calibrate_camera(obj, L[:2], size, method="sequential")
