"""Head-mounted display calibration (issue 14) against an analytic screen/eye geometry (Kooima's off-axis
frustum, built in data_synth independently of camfit's display model), camfit's own chain
(``camfit.project``), OpenCV (``cv2.projectPoints``), noise-free synthetic sessions with known truth, and the
numbers of the optimistix fit it replaced (``optimistix_reference.json``).

The sessions share two shapes (3 stereo sessions × 12 alignments; 1 session × ≤ 8) so that the jitted
fits compile once for the whole file.
"""

from __future__ import annotations

import ast
import json
import os
import pathlib
import subprocess
import sys
import warnings

import cv2
import numpy as np
import pytest

import camfit
import data_synth
from camfit.camera._pixels import check_pixel_convention
from camfit.cli.display import read_alignments
from camfit.cli.synth import _pixel_convention
from camfit.display import DisplayScreen, calibrate_display, screens_from_dict
from camfit.fit._formats import problem_from_dict
from data_synth import alignment_sessions, screen_eye

SIZE = (1280, 1024)
HERE = pathlib.Path(__file__).parent


def _ds(seed=3, **kw):
    opts = dict(n_sessions=3, n_alignments=12, noise_px_range=(0.0, 0.0))
    opts.update(kw)
    return alignment_sessions(seed, **opts)


@pytest.fixture(scope="module")
def clean():
    return _ds()


@pytest.fixture(scope="module")
def screen_fit(clean):
    return calibrate_display(clean.sessions, SIZE, model="screen")


def _corners(c):
    return np.stack([c["lower_left"], c["lower_right"], c["upper_left"]])


def test_screen_eye_is_the_composed_chain_of_the_analytic_geometry():
    """A screen from its corners and an eye centre: P, T_eye_head and the frustum equal Kooima's construction,
    and P's pixels equal camfit.project through that chain, to 1e-12."""
    rng = np.random.default_rng(0)
    e_ref = np.array([-0.03, 0.0, 0.0])
    c = data_synth.display_screen(rng, e_ref, image_size=SIZE, side=-1.0)
    scr = DisplayScreen.from_corners(c["lower_left"], c["lower_right"], c["upper_left"], SIZE, e_ref, "left")
    np.testing.assert_allclose(scr.corners[[0, 1, 3]], _corners(c), atol=1e-12)
    np.testing.assert_allclose(scr.pixel_pitch[0], scr.pixel_pitch[1], rtol=1e-12)   # square pixels
    e = e_ref + np.array([0.004, -0.006, 0.008])
    T, fr = screen_eye(c, e, SIZE)
    got = scr.eye_at(e)
    np.testing.assert_allclose(got.T_eye_head, T, atol=1e-12)
    np.testing.assert_allclose(got.frustum[:5], fr[:5], atol=1e-12)
    X = e + rng.uniform([-0.5, -0.4, -2.0], [0.5, 0.4, -0.2], (50, 3))
    chain = np.asarray(camfit.project(X, T, fr, SIZE).pixels)
    np.testing.assert_allclose(got.project(X), chain, atol=1e-12 * 1280)
    lavalle = scr.eye_at(e, pixel_convention="lavalle")
    np.testing.assert_allclose(lavalle.project(X), np.asarray(camfit.project(X, T, fr, SIZE).pixels_seed),
                               atol=1e-12 * 1280)


def test_screen_model_recovers_screens_eyes_and_ipd(clean, screen_fit):
    r = screen_fit
    assert r.converged and r.unidentifiable == [] and r.rank == r.n_free == 2 * 8 + 6 * 3
    for eye in ("left", "right"):
        np.testing.assert_allclose(r.screens[eye].corners[[0, 1, 3]], _corners(clean.screens[eye]), atol=1e-8)
    for i, s in enumerate(r.sessions):
        for eye, e in s.items():
            np.testing.assert_allclose(e.eye_position, clean.eye_positions[i][eye], atol=1e-10)
            X = clean.sessions[i][eye]["points"]
            # P is the composed chain of the result's own eye and frustum …
            chain = np.asarray(camfit.project(X, e.T_eye_head, e.frustum, SIZE).pixels)
            np.testing.assert_allclose(e.project(X), chain, atol=1e-12 * 1280)
            # … and the analytic one of the truth.
            T, fr = clean.truth_eye(i, eye)
            np.testing.assert_allclose(e.frustum[:5], fr[:5], atol=1e-9)
            assert e.rms_px < 1e-8
        assert abs(r.ipd[i] - np.linalg.norm(clean.eye_positions[i]["left"] - clean.eye_positions[i]["right"])) < 1e-10
    assert abs(r.ipd[0] - clean.ipd) < 0.011     # the sessions' eyes moved by ≤ 1 cm (and slipped) from nominal


def test_frustum_and_dlt_models_match_opencv_and_the_truth(clean):
    held = alignment_sessions(3, n_sessions=3, n_alignments=24, noise_px_range=(0.0, 0.0))   # same truth, more points
    for model in ("frustum", "dlt"):
        r = calibrate_display(clean.sessions, SIZE, model=model)
        assert r.converged and r.unidentifiable == []
        for i, s in enumerate(r.sessions):
            for eye, e in s.items():
                X = held.sessions[i][eye]["points"][12:]
                np.testing.assert_allclose(e.project(X), held.pixels_true[i][eye][12:], atol=1e-7)
                np.testing.assert_allclose(e.eye_position, clean.eye_positions[i][eye], atol=1e-9)
                assert abs(e.skew) < 1e-10
                cv, _ = cv2.projectPoints(X, e.rvec, e.tvec, e.K, None)
                np.testing.assert_allclose(cv.reshape(-1, 2), e.project(X), atol=1e-8)
                fov = np.asarray(camfit.camera.frustum_to_fov(clean.truth_eye(i, eye)[1]))
                np.testing.assert_allclose(e.fov, fov, atol=1e-10)
        np.testing.assert_allclose(r.ipd, [np.linalg.norm(p["left"] - p["right"]) for p in clean.eye_positions],
                                   atol=1e-9)


def test_recalibration_from_two_alignments_with_the_screen_fixed(clean, screen_fit):
    """A new wearing (eyes moved) from 2 alignments per eye, the screens held: the eyes and pixels of the truth,
    in both pixel conventions, and through the screens' JSON."""
    new = alignment_sessions(3, n_sessions=4, n_alignments=8, noise_px_range=(0.0, 0.0))
    i = 3                                                    # a wearing the screen fit never saw
    for conv in ("opencv", "lavalle"):
        pix = {e: (v["pixels"] if conv == "opencv" else np.asarray(camfit.camera.opencv_to_seed_pixels(v["pixels"], SIZE)))
               for e, v in new.sessions[i].items()}
        sess = [{e: {"points": v["points"][:2], "pixels": pix[e][:2]} for e, v in new.sessions[i].items()}]
        screens = screen_fit.screens if conv == "opencv" else screens_from_dict(screen_fit.to_dict())
        r = calibrate_display(sess, SIZE, model="screen", screen=screens, pixel_convention=conv, eye_prior=False)
        assert r.converged and r.screens_fixed and r.n_free == 6
        for eye in ("left", "right"):
            e = r.sessions[0][eye]
            np.testing.assert_allclose(e.eye_position, new.eye_positions[i][eye], atol=1e-9)
            np.testing.assert_allclose(e.project(new.sessions[i][eye]["points"][2:]), pix[eye][2:], atol=1e-6)
        assert abs(r.ipd[0] - np.linalg.norm(new.eye_positions[i]["left"] - new.eye_positions[i]["right"])) < 1e-9
    # The prior of the wearings the screens saw (centre, spread, noise floor 0.1 px) moves a noise-free fit from
    # 2 alignments by a fraction of a millimetre (along the eye axis, which 2 alignments pin down least).
    scr = screen_fit.screens["left"]
    spread = np.std([clean.eye_positions[j]["left"] @ scr.R_head_screen for j in range(3)], axis=0, ddof=1)
    np.testing.assert_allclose(scr.eye_spread, np.sqrt(spread ** 2 + 1e-6), rtol=1e-6)
    r = calibrate_display(sess, SIZE, model="screen", screen=screens, pixel_convention=conv)
    for eye in ("left", "right"):
        np.testing.assert_allclose(r.sessions[0][eye].eye_position, new.eye_positions[i][eye], atol=5e-4)


def test_noisy_ipd_within_its_standard_deviation_and_screen_distance_identifiable_from_any_eye_motion():
    noisy = _ds(seed=5, noise_px_range=(2.0, 2.0), tail_dof=None)
    r = calibrate_display(noisy.sessions, SIZE, model="screen")
    assert r.converged
    for i in range(3):
        true = np.linalg.norm(noisy.eye_positions[i]["left"] - noisy.eye_positions[i]["right"])
        assert abs(r.ipd[i] - true) < 4 * r.ipd_stddev[i]
        assert r.ipd_stddev[i] < 0.01
    # The same eye in every wearing: moving a screen along the eye's rays and scaling it changes no pixel.
    still = _ds(seed=5, shift_range_m=(0.0, 0.0), slip_every=0)
    r = calibrate_display(still.sessions, SIZE, model="screen")
    assert {"screen.left.inverse_distance", "screen.right.inverse_distance"} <= set(r.unidentifiable)
    assert r.screens["left"].stddev["inverse_distance"] is None
    assert max(e.rms_px for s in r.sessions for e in s.values()) < 1e-6   # it still fits every alignment
    # Eyes that moved only along the screen (untilted screens, shifts in x and y): two wearings triangulate the
    # screen, so its distance is identifiable without any difference in depth.
    lateral = _ds(seed=5, tilt_deg=0.0, slip_every=0, shifts=[[0, 0, 0], [0.004, 0, 0], [0, 0.004, 0]])
    r = calibrate_display(lateral.sessions, SIZE, model="screen")
    assert r.unidentifiable == [] and r.rank == r.n_free
    for eye in ("left", "right"):
        np.testing.assert_allclose(r.screens[eye].corners[[0, 1, 3]], _corners(lateral.screens[eye]), atol=1e-7)


def test_robust_loss_downweights_a_gross_misalignment(clean):
    sess = [{e: {"points": v["points"], "pixels": v["pixels"].copy()} for e, v in s.items()} for s in clean.sessions]
    sess[0]["left"]["pixels"][4] += [150.0, -120.0]
    err = {}
    for loss in ("linear", "huber"):
        r = calibrate_display(sess, SIZE, model="frustum", loss=loss, loss_scale=3.0)
        err[loss] = np.linalg.norm(r.sessions[0]["left"].eye_position - clean.eye_positions[0]["left"])
    assert err["huber"] < 0.2 * err["linear"]


def test_bad_input_gets_a_clear_error(clean, screen_fit):
    s0 = clean.sessions[0]
    few = [{"left": {"points": s0["left"]["points"][:5], "pixels": s0["left"]["pixels"][:5]}}]
    with pytest.raises(ValueError, match=r"sessions\[0\]\['left'\]` has 5 alignments; model 'dlt' needs at least 6"):
        calibrate_display(few, SIZE, model="dlt")
    with pytest.raises(ValueError, match="has 1 alignments; model 'screen' needs at least 2"):
        calibrate_display([{"left": {"points": s0["left"]["points"][:1], "pixels": s0["left"]["pixels"][:1]}}],
                          SIZE, model="screen", screen=screen_fit.screens)
    # All alignments on one ray: the same pixel, points along its line of sight.
    e = clean.eye_positions[0]["left"]
    d = s0["left"]["points"][0] - e
    ray = {"points": e + np.linspace(0.3, 1.5, 8)[:, None] * d, "pixels": np.repeat(s0["left"]["pixels"][:1], 8, 0)}
    with pytest.raises(ValueError, match="one ray"):
        calibrate_display([{"left": ray}], SIZE, model="frustum")
    with pytest.raises(ValueError, match="one ray"):
        calibrate_display([{"left": ray, "right": ray}], SIZE, model="screen", screen=screen_fit.screens)
    # Seed pixels passed as OpenCV ones: the image is upside down, a mirror image of any camera.
    flipped = [{e: {"points": v["points"], "pixels": np.asarray(camfit.camera.opencv_to_seed_pixels(v["pixels"], SIZE))}
                for e, v in s.items()} for s in clean.sessions]
    with pytest.raises(ValueError, match="the data fit a mirror image: is `pixel_convention` right"):
        calibrate_display(flipped, SIZE, model="dlt")
    new = alignment_sessions(3, n_sessions=4, n_alignments=8, noise_px_range=(0.0, 0.0))
    flipped = [{e: {"points": v["points"], "pixels": np.asarray(camfit.camera.opencv_to_seed_pixels(v["pixels"], SIZE))}
                for e, v in new.sessions[3].items()}]
    with pytest.raises(ValueError, match="mirror image"):
        calibrate_display(flipped, SIZE, model="screen", screen=screen_fit.screens)
    with pytest.raises(ValueError, match="unknown eye 'centre'"):
        calibrate_display([{"centre": s0["left"]}], SIZE, model="dlt")
    nan = {"points": s0["left"]["points"].copy(), "pixels": s0["left"]["pixels"]}
    nan["points"][2, 1] = np.nan
    with pytest.raises(ValueError, match=r"\['points'\]` holds NaN"):
        calibrate_display([{"left": nan}], SIZE, model="dlt")
    with pytest.raises(ValueError, match=r"must have shape \(N, 2\)"):
        calibrate_display([{"left": {"points": s0["left"]["points"], "pixels": s0["left"]["points"]}}], SIZE,
                          model="dlt")
    with pytest.raises(ValueError, match="argument `model`"):
        calibrate_display(clean.sessions, SIZE, model="spaam")
    with pytest.raises(ValueError, match="no screen for eye 'right'"):
        calibrate_display(clean.sessions, SIZE, model="screen", screen={"left": screen_fit.screens["left"]})


def test_the_engine_fit_equals_the_optimistix_fit_it_replaced():
    """Noisy sessions (2–5 px, Student-t tails), linear and robust losses: camfit's engine reaches the optimum the
    optimistix Levenberg–Marquardt reached (its recorded numbers), to far below the noise; it also converges
    where optimistix stopped at 200 steps (frustum, Huber: sessions[0]['left'])."""
    ref = json.loads((HERE / "optimistix_reference.json").read_text())
    noisy = alignment_sessions(5, n_sessions=3, n_alignments=12)
    for case in ("screen_linear", "screen_cauchy", "frustum_huber", "dlt_linear"):
        want = ref[case]
        r = calibrate_display(noisy.sessions, SIZE, **want["options"])
        assert r.converged, case
        for i, s in enumerate(r.sessions):
            for eye, e in s.items():
                np.testing.assert_allclose(e.eye_position, want["eye_position"][i][eye], atol=1e-8, err_msg=case)
                np.testing.assert_allclose(e.rms_px, want["rms_px"][i][eye], atol=1e-6, err_msg=case)
        np.testing.assert_allclose(r.ipd, want["ipd"], atol=1e-8, err_msg=case)
        for eye, sc in want["screens"].items():
            np.testing.assert_allclose(r.screens[eye].tangents, sc["tangents"], atol=1e-8, err_msg=case)
            np.testing.assert_allclose(r.screens[eye].inverse_distance, sc["inverse_distance"], atol=1e-6,
                                       err_msg=case)
            q, q_ref = r.screens[eye].quaternion_wxyz, np.asarray(sc["quaternion_wxyz"])
            np.testing.assert_allclose(q * np.sign(q @ q_ref), q_ref, atol=1e-8, err_msg=case)


def test_display_imports_no_optimistix():
    for path in sorted((HERE.parents[1] / "camfit" / "display").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] + [getattr(node, "module", None) or ""]
                assert not any("optimistix" in n or "_solvers" in n for n in names), (path.name, node.lineno)
    code = "import sys, camfit.display; assert 'optimistix' not in sys.modules, 'optimistix imported'"
    env = dict(os.environ, CAMFIT_NO_CACHE="1", PYTHONPATH=str(HERE.parents[1]))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr


def test_pixel_convention_seed_is_the_deprecated_name_of_lavalle(screen_fit):
    e = screen_fit.screens["left"].reference_eye
    with pytest.warns(DeprecationWarning, match="pixel_convention='seed' is deprecated; use 'lavalle'"):
        old = screen_fit.screens["left"].eye_at(e, pixel_convention="seed")
    new = screen_fit.screens["left"].eye_at(e, pixel_convention="lavalle")
    assert old.pixel_convention == new.pixel_convention == "lavalle"
    np.testing.assert_array_equal(old.P, new.P)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert check_pixel_convention("opencv") == "opencv" and check_pixel_convention("lavalle") == "lavalle"
    with pytest.raises(ValueError, match="argument `pixel_convention` must be 'opencv' or 'lavalle', got 'gl'"):
        calibrate_display([{"left": {"points": np.zeros((6, 3)), "pixels": np.zeros((6, 2))}}], SIZE, model="dlt",
                          pixel_convention="gl")
    with pytest.raises(ValueError, match="argument `convention` must be"):
        check_pixel_convention(None, "convention")


def test_pixel_convention_lavalle_everywhere_it_is_read():
    """make_problem, PROBLEM.json, ALIGNMENTS.json and ``camfit synth --pixel-convention`` take "lavalle" (and
    "seed", warning): the same problem as OpenCV's pixels flipped upside down."""
    pts = np.array([[0.0, 0.0, -2.0], [0.3, 0.1, -2.5], [-0.2, 0.4, -3.0], [0.1, -0.3, -1.5]])
    uv = np.array([[600.5, 500.25], [700.0, 450.0], [550.0, 300.0], [640.0, 620.0]])
    obs = lambda px: [{"eye": "mono", "rig_pose": 0, "point_index": [0, 1, 2, 3], "pixels": px.tolist()}]  # noqa: E731
    flipped = np.column_stack([uv[:, 0], SIZE[1] - 1 - uv[:, 1]])   # v_lavalle = (H − 1) − v
    want = camfit.make_problem(pts, obs(uv), SIZE).pixels
    np.testing.assert_array_equal(camfit.make_problem(pts, obs(flipped), SIZE, pixel_convention="lavalle").pixels, want)
    with pytest.warns(DeprecationWarning, match="use 'lavalle'"):
        np.testing.assert_array_equal(camfit.make_problem(pts, obs(flipped), SIZE, pixel_convention="seed").pixels, want)
    doc = {"image_size": list(SIZE), "pixel_convention": "lavalle", "points": pts.tolist(), "observations": obs(flipped)}
    np.testing.assert_array_equal(problem_from_dict(doc)[0].pixels, want)
    with pytest.raises(ValueError, match="field `pixel_convention` must be one of 'opencv', 'lavalle', 'seed'"):
        problem_from_dict(dict(doc, pixel_convention="gl"))
    al = {"image_size": list(SIZE), "pixel_convention": "seed",
          "sessions": [{"left": {"points": pts.tolist(), "pixels": flipped.tolist()}}]}
    with pytest.warns(DeprecationWarning, match="use 'lavalle'"):
        assert read_alignments(al)[2] == "lavalle"
    assert _pixel_convention("lavalle") == "lavalle" and _pixel_convention("opencv") == "opencv"
    with pytest.raises(Exception, match="must be opencv or lavalle"):
        _pixel_convention("gl")
