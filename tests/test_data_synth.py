"""data_synth: seeded, flagged, and projected exactly as OpenCV projects the truth.

References: cv2.projectPoints of TRUTH.json's (K, rvec, tvec); the image
bounds (pixel centres 0…W−1); the depth formula of (3.45)-(3.47) written out
here; Dodgson (2004) for the adult IPD range and mean.
"""

import json

import cv2
import numpy as np
import pytest

import camfit
import data_synth
from camfit.fit import problem_from_dict as parse_problem


def _json(ds):
    return json.dumps(ds.problem), json.dumps(ds.truth)


def test_same_seed_same_data_other_seed_other_data():
    a = data_synth.generate("stereo-rig", 5, n_points=20, outlier_fraction=0.1)
    b = data_synth.generate("stereo-rig", 5, n_points=20, outlier_fraction=0.1)
    c = data_synth.generate("stereo-rig", 6, n_points=20, outlier_fraction=0.1)
    assert _json(a) == _json(b)
    assert not np.allclose(a.points, c.points)
    assert a.ipd != c.ipd


def test_ipd_drawn_from_the_adult_range():
    ipds = np.array([data_synth.sample_ipd(np.random.default_rng(s)) for s in range(400)])
    assert ipds.min() >= 0.054 and ipds.max() <= 0.074
    assert abs(ipds.mean() - 0.063) < 0.0008      # Dodgson (2004): mean ≈ 63 mm
    assert 0.0025 < ipds.std() < 0.0045
    for s in range(3):
        t = data_synth.generate("stereo-rig", s, n_points=10).truth
        assert 0.054 <= t["ipd"] <= 0.074
        # The eyes sit ∓ipd/2 along the cyclopean x̂: their centres are ipd apart.
        L, R = (np.array(t["eyes"][e]["opencv"]["poses"][0]["position"]) for e in ("left", "right"))
        np.testing.assert_allclose(np.linalg.norm(R - L), t["ipd"], rtol=1e-12)


@pytest.mark.parametrize("kind, opts", [
    ("stereo-rig", dict(pitch_deg=90.0)),
    ("stereo-rig", dict(pitch_deg=-90.0, frustum="shared")),
    ("mono", dict(n_poses=2)),
    ("calibration-board", dict(n_poses=3)),
    ("mesh", dict(mesh="torus")),
])
def test_pixels_equal_camfit_project_and_cv2_projectpoints_of_the_truth(kind, opts):
    ds = data_synth.generate(kind, 11, pixel_sigma=0.0, **opts)
    t = ds.truth
    W, H = ds.image_size
    np.testing.assert_array_equal(ds.pixels, ds.pixels_true)
    for i, ob in enumerate(ds.problem["observations"]):
        eye, k = ob["eye"], ob["rig_pose"]
        idx = np.array(ob["point_index"])
        X = ds.points[idx]
        cam = t["eyes"][eye]["opencv"]
        uv, _ = cv2.projectPoints(X, np.array(cam["poses"][k]["rvec"]), np.array(cam["poses"][k]["tvec"]),
                                  np.array(cam["K"]), np.zeros(5))
        np.testing.assert_allclose(np.asarray(ob["pixels"]), uv[:, 0, :], atol=1e-7, rtol=0)
        pr = camfit.project(X, ds.T_eye_world(k), ds.frusta[eye], (W, H), ipd=ds.ipd,
                            which="cyclopean" if eye == "mono" else eye)
        np.testing.assert_allclose(np.asarray(ob["pixels"]), np.asarray(pr.pixels), atol=1e-9, rtol=0)
        # Kept points are in the image: pixel centres 0 … W−1 (edges at ±0.5).
        px = np.asarray(ob["pixels"])
        assert np.all((px > -0.5) & (px < [W - 0.5, H - 0.5]))


@pytest.mark.parametrize("pitch, up", [(90.0, 1.0), (-90.0, -1.0)])
def test_rig_looks_straight_up_or_down(pitch, up):
    ds = data_synth.generate("stereo-rig", 3, pitch_deg=pitch, n_points=30)
    R = np.asarray(camfit.quat_to_matrix(ds.rig_quaternions[0]))
    np.testing.assert_allclose(R @ [0, 0, -1.0], [0, up, 0], atol=1e-12)   # the eye looks down its −z
    assert np.all(up * (ds.points[:, 1] - ds.rig_positions[0, 1]) > 0)
    assert abs(ds.truth["rig_poses"][0]["ypr_deg"][1] - pitch) < 1e-9


def test_headset_frusta_are_mirrored_and_asymmetric():
    t = data_synth.generate("stereo-rig", 8, n_points=10).truth
    L, R = t["eyes"]["left"]["fov"], t["eyes"]["right"]["fov"]
    assert L["angle_left"] == pytest.approx(-R["angle_right"], abs=1e-12)
    assert L["angle_right"] == pytest.approx(-R["angle_left"], abs=1e-12)
    assert -L["angle_left"] > L["angle_right"] + np.deg2rad(4)    # outer half-angle > inner one
    K = np.array(t["eyes"]["left"]["opencv"]["K"])
    assert K[0, 2] > (t["image_size"][0] - 1) / 2 + 50               # so the left eye's cx is off-centre


def test_outliers_outside_and_behind_are_flagged():
    n = 40
    ds = data_synth.generate("stereo-rig", 2, n_points=n, pixel_sigma=0.0, outlier_fraction=0.1,
                             outside_fraction=0.25, behind_fraction=0.1, keep_outside=True)
    W, H = ds.image_size
    n_out, n_behind = round(0.25 * n), round(0.1 * n)
    assert len(ds.points) == n + n_out + n_behind
    behind = [d for d in ds.truth["dropped"] if d["reason"] == "behind"]
    assert [len(d["point_index"]) for d in behind] == [n_behind, n_behind]      # both eyes
    assert all(min(d["point_index"]) >= n + n_out for d in behind)
    assert ds.outside.sum() == 2 * n_out
    px = ds.pixels_true
    in_image = np.all((px > -0.5) & (px < [W - 0.5, H - 0.5]), axis=1)
    np.testing.assert_array_equal(in_image, ~ds.outside)
    M = len(ds.pixels)
    assert ds.outlier.sum() == round(0.1 * M)
    moved = np.any(ds.pixels != ds.pixels_true, axis=1)
    np.testing.assert_array_equal(moved, ds.outlier)
    # Dropped by default: the same seed without keep_outside has no outside rows, and says so.
    d2 = data_synth.generate("stereo-rig", 2, n_points=n, pixel_sigma=0.0, outside_fraction=0.25)
    assert not d2.outside.any()
    assert sum(len(d["point_index"]) for d in d2.truth["dropped"] if d["reason"] == "outside") == 2 * n_out


def test_pixel_noise_has_the_requested_sigma():
    ds = data_synth.generate("mono", 4, n_points=400, pixel_sigma=0.7)
    r = ds.pixels - ds.pixels_true
    assert abs(r.std() - 0.7) < 0.07 and abs(r.mean()) < 0.07


def test_observed_depth_follows_the_canonical_view_transform():
    near, far = -0.2, -30.0
    ds = data_synth.generate("mono", 9, n_points=25, depth=True, depth_sigma=0.0, near=near, far=far)
    z = (ds.points @ ds.T_eye_world(0)[:3, :3].T + ds.T_eye_world(0)[:3, 3])[ds.obs_point, 2]
    # (3.45) then (3.47) in z, and the divide by w = z: z_ndc = (2/(n−f))·(n + f − f·n/z) − (n+f)/(n−f).
    expect = (2 / (near - far)) * (near + far - far * near / z) - (near + far) / (near - far)
    np.testing.assert_allclose(ds.ndc_z, expect, atol=1e-12)
    assert np.all(np.abs(ds.ndc_z) <= 1)


@pytest.mark.parametrize("convention", ["opencv", "lavalle"])
def test_problem_json_round_trips_through_camfit_fit_parse(tmp_path, convention):
    ds = data_synth.generate("calibration-board", 1, n_poses=2, pixel_sigma=0.0, depth=True,
                             pixel_convention=convention)
    p, t = ds.write(tmp_path)
    problem, model = parse_problem(json.loads(p.read_text()))
    np.testing.assert_array_equal(problem.points, ds.points)
    np.testing.assert_allclose(problem.pixels, ds.pixels_true, atol=1e-9, rtol=0)   # always OpenCV inside
    np.testing.assert_allclose(problem.depth, ds.ndc_z, atol=0)
    st = problem.structure
    assert st.planar and st.has_depth and st.n_poses == 2 and st.n_images == 4
    assert st.image_eye == (0, 1, 0, 1) and st.obs_point == tuple(ds.obs_point)
    assert model.stereo == "ipd" and model.frustum == "per_eye"
    back = data_synth.load(tmp_path)
    for name in ("points", "pixels", "pixels_true", "ndc_z", "obs_point", "obs_image", "outlier"):
        np.testing.assert_array_equal(getattr(back, name), getattr(ds, name))
    assert back.truth == json.loads(t.read_text())


def test_bad_options_raise_value_errors_that_name_them():
    with pytest.raises(ValueError, match="pitch_deg"):
        data_synth.generate("mono", 0, pitch_deg=120.0)
    with pytest.raises(ValueError, match="kind"):
        data_synth.generate("hologram", 0)
    with pytest.raises(ValueError, match="colour"):
        data_synth.generate("mono", 0, colour="red")
