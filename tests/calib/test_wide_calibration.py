"""Wide-angle calibration on calibrate_rig's engine (calib/_wide_rows.py): the same optimum as cv2.fisheye.calibrate,
cv2.fisheye.stereoCalibrate and cv2.omnidir.calibrate on the same corners, and each model's truth recovered from a
cold start on synthetic rigs (data_synth.wide). Each model compiles one program: a model's tests share its shapes."""

import cv2
import numpy as np
import pytest

from camfit.calib import calibrate_camera, calibrate_stereo
from data_synth.wide import wide_rig

V = 8
BOARD = np.stack([*np.meshgrid(np.arange(7) * 0.04, np.arange(5) * 0.04), np.zeros((5, 7))], -1).reshape(-1, 3)
CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 1000, 1e-16)
FISHEYE_FLAGS = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW


def _poses(rng, max_angle_deg: float):
    """V board poses (R, t) whose centres lie up to ``max_angle_deg`` off the axis, 0.3–0.5 m away."""
    out = []
    for _ in range(V):
        ang, az = np.radians(rng.uniform(0, max_angle_deg)), rng.uniform(0, 2 * np.pi)
        d = np.array([np.sin(ang) * np.cos(az), np.sin(ang) * np.sin(az), np.cos(ang)])
        R = cv2.Rodrigues(rng.normal(size=3) * 0.4)[0]
        out.append((R, d * rng.uniform(0.3, 0.5) - R @ BOARD.mean(0)))
    return out


def _fisheye_views(seed: int, sigma: float, K, D, R_rel=np.eye(3), T_rel=np.zeros(3)):
    """(V, N, 2) corners rendered by cv2.fisheye.projectPoints, with ``sigma`` px of noise, for the camera at
    p = R_rel·p₀ + T_rel of the seeded poses."""
    rng = np.random.default_rng(seed)
    views = [cv2.fisheye.projectPoints(BOARD[None], cv2.Rodrigues(R_rel @ R)[0], R_rel @ t + T_rel, K, D)[0][0]
             for R, t in _poses(rng, 50)]
    return np.array(views) + np.random.default_rng(seed + 100).normal(scale=sigma, size=(V, len(BOARD), 2))


K_FISH = np.array([[230.0, 0, 322], [0, 231, 238], [0, 0, 1]])
D_FISH = np.array([0.02, -0.01, 0.003, -0.001])


@pytest.fixture(scope="module")
def fisheye_cv2():
    img = _fisheye_views(1, 0.3, K_FISH, D_FISH)
    rms, K, D, _, _ = cv2.fisheye.calibrate([BOARD[None]] * V, [v[None] for v in img], (640, 480), None, None,
                                             flags=FISHEYE_FLAGS, criteria=CRITERIA)
    return img, rms, K, D.ravel()


def test_fisheye_equals_cv2_fisheye_calibrate(fisheye_cv2):
    # cv2.fisheye.calibrate's RMS is per corner, √(Σ|r|²/N), as camfit's.
    img, rms, K, D = fisheye_cv2
    res = calibrate_camera(BOARD, img, (640, 480), distortion="fisheye")
    assert res.rms_px == pytest.approx(rms, rel=1e-6)
    np.testing.assert_allclose(res.K, K, atol=1e-4)
    np.testing.assert_allclose(res.D, D, atol=1e-6)
    assert res.D.shape == (4,) and res.xi is None and res.coefficients["alpha"] == 0.0
    assert res.stddev["alpha"] == 0.0 and res.stddev["fx"] > 0


def test_the_general_fitter_takes_fisheye_to_cv2_fisheye_calibrates_optimum(fisheye_cv2):
    # camfit.fit (method="sequential"): the chapter's frustum with cv2.fisheye's lens in place of the perspective
    # divide, from no guess; its RESULT.json gives the K and D cv2.fisheye takes.
    from camfit import result_to_dict

    img, rms, K, D = fisheye_cv2
    res = calibrate_camera(BOARD, img, (640, 480), method="sequential", distortion="fisheye")
    cam = result_to_dict(res)["eyes"]["mono"]["opencv"]
    assert res.converged and res.rms_px == pytest.approx(rms, rel=1e-6)
    np.testing.assert_allclose(cam["K"], K, atol=1e-4)
    np.testing.assert_allclose(cam["dist"], D, atol=1e-6)
    assert list(cam["lens"]) == ["k1", "k2", "k3", "k4"]


def test_the_general_fitters_fisheye_lens_is_differentiable_in_the_pixels(fisheye_cv2):
    # fit_params' implicit derivative through the optimum (second derivatives of the lens' projection) against a
    # central finite difference of two fits, along a random direction of all the pixels.
    import jax
    import jax.numpy as jnp

    from camfit.fit import FitModel, fit_params, make_problem

    img = fisheye_cv2[0][:4]
    obs = [dict(eye="mono", rig_pose=k, point_index=list(range(len(BOARD))), pixels=v.tolist())
           for k, v in enumerate(img)]
    prob = make_problem(BOARD, obs, (640, 480))
    k1 = lambda px: fit_params(prob, FitModel(distortion="fisheye"), pixels=px)["distortion"]["mono"][0]  # noqa: E731
    px0 = jnp.asarray(img.reshape(-1, 2))
    d = jnp.asarray(np.random.default_rng(0).normal(size=px0.shape))
    g = jax.grad(k1)(px0)
    fd = (k1(px0 + 1e-4 * d) - k1(px0 - 1e-4 * d)) / 2e-4
    assert bool(jnp.all(jnp.isfinite(g))) and float(jnp.sum(g * d)) == pytest.approx(float(fd), rel=1e-6)


def test_fisheye_truth_and_fix(fisheye_cv2):
    # Noise-free corners of the same shapes (the same program): the lens itself; k4 held at a given value.
    img = _fisheye_views(1, 0.0, K_FISH, D_FISH)
    res = calibrate_camera(BOARD, img, (640, 480), distortion="fisheye", fix={"k4": D_FISH[3]})
    np.testing.assert_allclose(res.K, K_FISH, atol=1e-6)
    np.testing.assert_allclose(res.D, D_FISH, atol=1e-8)
    assert res.stddev["k4"] == 0.0 and res.rms_px < 1e-8


@pytest.fixture(scope="module")
def fisheye_pair_cv2():
    K1, D1 = np.array([[226.0, 0, 318], [0, 227, 243], [0, 0, 1]]), np.array([0.01, -0.005, 0.002, -0.0005])
    R_rel, T_rel = cv2.Rodrigues(np.array([0.02, -0.1, 0.01]))[0], np.array([-0.1, 0.002, 0.003])
    left = _fisheye_views(2, 0.3, K_FISH, D_FISH)
    right = _fisheye_views(2, 0.3, K1, D1, R_rel, T_rel)
    out = cv2.fisheye.stereoCalibrate([BOARD[None]] * V, [v[None] for v in left], [v[None] for v in right], None,
                                      None, None, None, (640, 480), flags=FISHEYE_FLAGS, criteria=CRITERIA)
    return left, right, out[:7]


def test_fisheye_stereo_equals_cv2_fisheye_stereo_calibrate(fisheye_pair_cv2):
    # cv2.fisheye.stereoCalibrate's RMS is per corner over both images (Σ|r|² over 2VN corners), as camfit's.
    left, right, (rms, KL, DL, KR, DR, R, T) = fisheye_pair_cv2
    res = calibrate_stereo(BOARD, left, right, (640, 480), distortion="fisheye")
    assert res.rms_px == pytest.approx(rms, rel=1e-6)
    for cam, K, D in ((res.left, KL, DL), (res.right, KR, DR)):
        np.testing.assert_allclose(cam.K, K, atol=1e-4)
        np.testing.assert_allclose(cam.D, D.ravel(), atol=1e-6)
    np.testing.assert_allclose(res.R, R, atol=1e-8)
    np.testing.assert_allclose(res.T, T.ravel(), atol=1e-8)


def test_the_general_fitter_takes_a_fisheye_pair_to_cv2_fisheye_stereo_calibrates_optimum(fisheye_pair_cv2):
    # camfit.fit with every parameter free (stereo="free", a frustum and lens per eye), from no guess.
    from camfit import result_to_dict
    from camfit.fit import FitModel, fit, make_problem

    left, right, (rms, KL, DL, KR, DR, R, T) = fisheye_pair_cv2
    obs = [dict(eye=e, rig_pose=k, point_index=list(range(len(BOARD))), pixels=v[k].tolist())
           for k in range(V) for e, v in (("left", left), ("right", right))]
    res = fit(make_problem(BOARD, obs, (640, 480)), FitModel(stereo="free", frustum="per_eye", distortion="fisheye"))
    out = result_to_dict(res)
    assert res.converged and res.rms_px == pytest.approx(rms, rel=1e-6)
    for eye, K, D in (("left", KL, DL), ("right", KR, DR)):
        np.testing.assert_allclose(out["eyes"][eye]["opencv"]["K"], K, atol=1e-4)
        np.testing.assert_allclose(out["eyes"][eye]["opencv"]["dist"], D.ravel(), atol=1e-6)
    np.testing.assert_allclose(out["stereo_opencv"]["R"], R, atol=1e-8)
    np.testing.assert_allclose(np.ravel(out["stereo_opencv"]["T"]), T.ravel(), atol=1e-8)


def test_a_fisheye_pair_file_goes_into_cv2_fisheye_stereo_rectify_as_it_is(fisheye_pair_cv2, tmp_path, capsys):
    # `camfit calibrate --distortion fisheye --fix alpha` on the pair's corners: stereo_left_right.yml read by
    # cv2.FileStorage holds cv2.fisheye.stereoCalibrate's R and T, D1/D2 are 1 × 4, and cv2.fisheye.stereoRectify
    # of the file's own K1 D1 K2 D2 R T gives the file's R1 R2 P1 P2 Q.
    import json

    from camfit.cli.main import main

    left, right, (_, _, _, _, _, R, T) = fisheye_pair_cv2
    corners = tmp_path / "pair.json"
    corners.write_text(json.dumps(dict(image_size=[640, 480], object_points=BOARD.tolist(),
                                       left={f"{k:02d}": v.tolist() for k, v in enumerate(left)},
                                       right={f"{k:02d}": v.tolist() for k, v in enumerate(right)})))
    code = main(["calibrate", "--corners", str(corners), "--distortion", "fisheye", "--fix", "alpha", "--no-figures",
                 "-o", str(tmp_path / "out")])
    assert code == 0, capsys.readouterr().err
    fs = cv2.FileStorage(str(tmp_path / "out" / "stereo_left_right.yml"), cv2.FILE_STORAGE_READ)
    m = {k: fs.getNode(k).mat() for k in ("K1", "D1", "K2", "D2", "R", "T", "R1", "R2", "P1", "P2", "Q")}
    assert fs.getNode("distortion_model").string() == "fisheye" and m["D1"].shape == m["D2"].shape == (1, 4)
    np.testing.assert_allclose(m["R"], R, atol=1e-8)
    np.testing.assert_allclose(m["T"].ravel(), T.ravel(), atol=1e-8)
    out = cv2.fisheye.stereoRectify(m["K1"], m["D1"], m["K2"], m["D2"], (640, 480), m["R"], m["T"],
                                    flags=cv2.CALIB_ZERO_DISPARITY)
    for name, v in zip(("R1", "R2", "P1", "P2", "Q"), out):
        np.testing.assert_allclose(m[name], v, atol=1e-12, err_msg=name)


K_OMNI = np.array([[330.0, 0, 322], [0, 331, 238], [0, 0, 1]])
XI_OMNI, D_OMNI = 1.1, np.array([-0.02, 0.005, 1e-4, -2e-4])


def _omnidir_views(seed: int, sigma: float):
    rng = np.random.default_rng(seed)
    views = [cv2.omnidir.projectPoints(BOARD[None], cv2.Rodrigues(R)[0], t, K_OMNI, XI_OMNI, D_OMNI)[0][0]
             for R, t in _poses(rng, 75)]
    return np.array(views) + np.random.default_rng(seed + 100).normal(scale=sigma, size=(V, len(BOARD), 2))


def test_omnidir_equals_cv2_omnidir_calibrate():
    # cv2.omnidir.calibrate's RMS is per corner; it fits only the views its initialisation accepts (idx: all 8
    # here). ξ, f and k1, k2 trade off along a flat valley with two minima on these views: ξ = 0.92, f = 300
    # (RMS 0.40118, where camfit's cold start alone stops) and ξ = 1.92, f = 460 (RMS 0.40023, OpenCV's). From a
    # cold start camfit's further starts (``camera._omnidir.XI_MOVES``) reach the lower one; started from OpenCV's
    # answer camfit stays on it.
    img = _omnidir_views(3, 0.3)
    rms, K, xi, D, _, _, idx = cv2.omnidir.calibrate([BOARD[None]] * V, [v[None] for v in img], (640, 480), None,
                                                     None, None, cv2.omnidir.CALIB_FIX_SKEW, CRITERIA)
    used = np.ravel(idx)
    assert used.tolist() == list(range(V))
    res = calibrate_camera(BOARD, img, (640, 480), distortion="omnidir", K=K, xi=float(np.ravel(xi)[0]), D=D)
    assert res.rms_px == pytest.approx(rms, rel=1e-6)
    np.testing.assert_allclose(res.K, K, atol=1e-4)
    assert res.xi == pytest.approx(float(np.ravel(xi)[0]), abs=1e-6)
    np.testing.assert_allclose(res.D, np.ravel(D), atol=1e-6)
    cold = calibrate_camera(BOARD, img, (640, 480), distortion="omnidir")
    assert cold.converged and cold.rms_px <= rms * (1 + 1e-6) and cold.xi == pytest.approx(res.xi, abs=1e-4)


def test_the_general_fitter_takes_omnidir_to_cv2_omnidir_calibrates_optimum():
    # camfit.fit from no guess: its linear start (ξ = 0) stops in the valley's upper minimum, and its further
    # starts at ξ + 1 and ξ/2 (``fit._fit._xi_starts``) reach OpenCV's lower one; the warning names them.
    from camfit import result_to_dict

    img = _omnidir_views(3, 0.3)
    rms, K, xi, D, _, _, _ = cv2.omnidir.calibrate([BOARD[None]] * V, [v[None] for v in img], (640, 480), None,
                                                   None, None, cv2.omnidir.CALIB_FIX_SKEW, CRITERIA)
    res = calibrate_camera(BOARD, img, (640, 480), method="sequential", distortion="omnidir")
    cam = result_to_dict(res)["eyes"]["mono"]["opencv"]
    assert res.converged and res.start == "ξ + 1 start" and res.rms_px == pytest.approx(rms, rel=1e-6)
    np.testing.assert_allclose(cam["K"], K, atol=1e-4)
    assert cam["xi"] == pytest.approx(float(np.ravel(xi)[0]), abs=1e-6) == cam["lens"]["xi"]
    np.testing.assert_allclose(cam["dist"], np.ravel(D), atol=1e-6)


def test_omnidir_truth_with_xi_fixed():
    # ξ held at its true value (fix takes ξ like any coefficient): the lens is recovered from a cold start.
    res = calibrate_camera(BOARD, _omnidir_views(3, 0.0), (640, 480), distortion="omnidir", fix={"xi": XI_OMNI})
    np.testing.assert_allclose(res.K, K_OMNI, atol=1e-6)
    np.testing.assert_allclose(res.D, D_OMNI, atol=1e-8)
    assert res.xi == XI_OMNI and res.stddev["xi"] == 0.0


def test_the_general_fitter_holds_xi_and_recovers_the_lens():
    # FitModel(fixed={"xi": ...}) (an alias of every eye's ξ): no ξ starts, the lens to 1e-9 px from no guess.
    from camfit import result_to_dict
    from camfit.fit import FitModel, fit, make_problem

    img = _omnidir_views(3, 0.0)
    obs = [dict(eye="mono", rig_pose=k, point_index=list(range(len(BOARD))), pixels=v.tolist())
           for k, v in enumerate(img)]
    res = fit(make_problem(BOARD, obs, (640, 480)), FitModel(distortion="omnidir", fixed={"xi": XI_OMNI}))
    cam = result_to_dict(res)["eyes"]["mono"]["opencv"]
    assert res.converged and res.start == "linear start" and cam["xi"] == XI_OMNI
    assert "distortion.mono.xi" not in res.stddev and res.rms_px < 1e-9
    np.testing.assert_allclose(cam["K"], K_OMNI, atol=1e-9)
    np.testing.assert_allclose(cam["dist"], D_OMNI, atol=1e-12)


@pytest.mark.parametrize("model", ["eucm", "double_sphere"])
def test_truth_from_a_cold_start(model):
    # A 180–200° lens with boards near the image circle's rim, noise-free: the truth, from no initial guess.
    rig = wide_rig(model, seed=1, fov_bucket=(180, 200), n_views=V, board=(5, 7))
    res = calibrate_camera(rig.object_points, rig.pixels[0], rig.image_size, distortion=model)
    np.testing.assert_allclose([res.coefficients[f] for f in res.coefficients], rig.params[0], rtol=1e-7, atol=1e-7)
    assert res.rms_px < 1e-8 and res.converged


@pytest.mark.parametrize("model", ["eucm", "double_sphere"])
def test_the_general_fitter_reaches_the_truth_from_a_cold_start(model):
    # camfit.fit on the same rigs (the corners a camera sees, masked ones left out): the truth from no guess.
    # (Some double-sphere rigs end in a second minimum a few 1e-5 px above the truth, as calibrate_camera's.)
    from camfit import result_to_dict
    from camfit.fit import FitModel, fit, make_problem

    rig = wide_rig(model, seed=1, fov_bucket=(180, 200), n_views=V, board=(5, 7))
    obs = [dict(eye="mono", rig_pose=v, point_index=np.nonzero(m)[0].tolist(), pixels=px[m].tolist())
           for v, (px, m) in enumerate(zip(rig.pixels[0], rig.mask[0]))]
    res = fit(make_problem(rig.object_points, obs, rig.image_size), FitModel(distortion=model))
    cam = result_to_dict(res)["eyes"]["mono"]["opencv"]
    K = np.array(cam["K"])
    got = [K[0, 0], K[1, 1], K[0, 2], K[1, 2], *cam["lens"].values()]
    np.testing.assert_allclose(got, rig.params[0], rtol=1e-7, atol=1e-7)
    assert res.rms_px < 1e-8 and res.converged and not res.warnings


def test_corners_outside_the_models_valid_region_are_named_and_not_counted():
    """exp10's omnidir rig 1204 (180–200°): started at ξ + 1 from its cold fit, the rig fit ends with seen corners
    outside Mei's valid region (200 of them in one run, more under the suite's XLA options: the path is chaotic),
    which it then cannot project: a warning names the camera and the count, the count is a host recount's, and
    the RMS is over the corners it projects, and the fit is not converged (a camera saw those corners). The cold
    call, whose further starts include that one, keeps the better fit and says nothing."""
    import re
    import warnings

    from data_synth.wide import wide_rig

    from camfit.calib import calibrate_rig
    from camfit.calib._rig import predicted_pixels

    rig = wide_rig("omnidir", seed=1204, fov_bucket=(180.0, 200.0), n_views=12, pixel_sigma=0.3)
    px = np.where(rig.mask[..., None], rig.pixels, np.nan)[:1]
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        cold = calibrate_camera(rig.object_points, px[0], rig.image_size, distortion="omnidir", mask=rig.mask[0])
    assert cold.converged and cold.rms_px < 0.45 and not [w for w in said if "valid region" in str(w.message)]
    cam = cold.rig.cameras["cam0"]
    K, d = np.array(cam.K), np.array(cam.dist)
    scale = (2.0 + d[1]) / (1.0 + d[1])
    K[:2, :2] *= scale
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        other = calibrate_rig(rig.object_points, px, rig.mask[:1], rig.image_size, distortion="omnidir", K=[K],
                              dist=[np.r_[d[0] * scale, d[1] + 1.0, np.zeros(len(d) - 2)]], fix=("s",))
    named = [re.search(r"(\d+) seen corner\(s\) of camera 'cam0' lie outside its omnidir model's valid region",
                       str(w.message)) for w in said]
    named = [int(m.group(1)) for m in named if m]
    views = np.asarray(other.observations.views)
    uv, valid = predicted_pixels(other)["cam0"]
    seen = rig.mask[0][views]
    assert named == [int((seen & ~valid).sum())] and named[0] > 0
    assert not other.converged
    err = np.sum((uv - px[0][views]) ** 2, -1)[seen & valid]
    if err.size:
        assert other.rms_px == pytest.approx(float(np.sqrt(np.mean(err))), rel=1e-9)
    else:
        assert np.isnan(other.rms_px)
