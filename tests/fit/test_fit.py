"""The fitter (issue 3): exact recovery, agreement with OpenCV, honest uncertainty,
identifiability, robust losses, implicit derivatives, and bad input."""

import contextlib
import dataclasses
import logging

import numpy as np
import pytest

import camfit
from fit_scenes import FRUSTUM_L, FRUSTUM_R, H, W, board_sequence, make_scene

TANS = ("tan_left", "tan_right", "tan_down", "tan_up")


def tangents(fr):
    return np.asarray(fr[:4]) / -fr[4]


def rel_err(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


# 12 points per image, and the stereo rigs with one frustum in 2 poses, as later tests fit them too (mono: the
# free fit of test_every_parameter_fixed_reports_the_fixed_camera; stereo: the solvers' and the implicit
# derivatives' scenes): the same images, point count and model share one compiled fit.
CASES = {
    "mono": dict(scene=dict(stereo=False, n_points=12), model=dict()),
    "stereo_ipd_shared_2poses": dict(scene=dict(stereo=True, n_poses=2, n_points=12), model=dict(stereo="ipd")),
    "stereo_ipd_per_eye_3poses": dict(scene=dict(stereo=True, per_eye=True, n_poses=3),
                                      model=dict(stereo="ipd", frustum="per_eye")),
    "stereo_looking_straight_up_2poses": dict(scene=dict(stereo=True, pitch=np.pi / 2, n_poses=2, n_points=12),
                                              model=dict(stereo="ipd")),
    "stereo_looking_straight_down_2poses": dict(scene=dict(stereo=True, pitch=-np.pi / 2, n_poses=2, n_points=12),
                                                model=dict(stereo="ipd")),
}


@pytest.mark.parametrize("name", list(CASES))
def test_noise_free_recovery(name):
    """Every free parameter recovered to 1e-8 relative with no initial guess (truth from the chain itself)."""
    case = CASES[name]
    rng = np.random.default_rng(3)
    obs, pts, truth = make_scene(rng, **case["scene"])
    res = camfit.fit(camfit.make_problem(pts, obs, (W, H)), camfit.FitModel(**case["model"]))
    d = camfit.result_to_dict(res)
    assert res.converged and res.rms_px < 1e-8
    for k, (e, R) in enumerate(truth["poses"]):
        assert rel_err(d["rig_poses"][k]["position"], e) < 1e-8
        q_true = np.asarray(camfit.geometry.quat_canonical(camfit.quat_from_matrix(R)))
        assert np.max(np.abs(np.array(d["rig_poses"][k]["quaternion_wxyz"]) - q_true)) < 1e-8
    if case["scene"].get("stereo", True):
        assert abs(d["ipd"] - truth["ipd"]) / truth["ipd"] < 1e-8
    g = "mono" if not case["scene"].get("stereo", True) else None
    groups = {"left": FRUSTUM_L, "right": FRUSTUM_R} if case["model"].get("frustum") == "per_eye" else \
        {g or "shared": FRUSTUM_L}
    for gname, fr in groups.items():
        got = [res.param(f"frustum.{gname}.{t}") for t in TANS]
        assert rel_err(got, tangents(fr)) < 1e-8
    # Without depth, n and f cannot be told from 2D projections: the report names them.
    assert {f"frustum.{gname}.near" for gname in groups} <= set(res.unidentifiable)
    assert {f"frustum.{gname}.far" for gname in groups} <= set(res.unidentifiable)


def test_free_stereo_recovery_and_stereocalibrate_parity():
    """Free stereo extrinsics: exact without noise; with noise, the same R, T and intrinsics as
    cv2.stereoCalibrate (distortion fixed to zero) to 1e-6 relative."""
    import cv2

    R_rel = np.asarray(camfit.ypr_to_matrix(0.02, -0.01, 0.015))
    T_rel = np.asarray(camfit.rigid_transform(R_rel, np.array([-0.07, 0.002, 0.001])))
    rng = np.random.default_rng(11)
    obs, pts, truth = board_sequence(rng, n_views=7, stereo=True, free_rel=T_rel, noise=0.25)
    model = camfit.FitModel(stereo="free", frustum="per_eye")
    res = camfit.fit(camfit.make_problem(pts, obs, (W, H)), model)
    d = camfit.result_to_dict(res)
    assert res.converged
    objp = [pts] * 7
    left = [np.array(o["pixels"]).reshape(-1, 1, 2) for o in obs if o["eye"] == "left"]
    right = [np.array(o["pixels"]).reshape(-1, 1, 2) for o in obs if o["eye"] == "right"]
    Kl = np.array(d["eyes"]["left"]["opencv"]["K"])
    Kr = np.array(d["eyes"]["right"]["opencv"]["K"])
    zero = np.zeros(5)
    flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3
             | cv2.CALIB_ZERO_TANGENT_DIST)
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 1000, 1e-16)
    # OpenCV starts from slightly perturbed intrinsics, so its answer is its own.
    Kl0, Kr0 = Kl * [[1.01, 1, 1], [1, 0.99, 1], [1, 1, 1]], Kr * [[0.99, 1, 1], [1, 1.01, 1], [1, 1, 1]]
    out = cv2.stereoCalibrate(objp, left, right, Kl0, zero, Kr0, zero, (W, H), flags=flags, criteria=crit)
    rms_cv, K1, _, K2, _, R_cv, T_cv = out[:7]
    assert rel_err(Kl, K1) < 1e-6 and rel_err(Kr, K2) < 1e-6
    assert rel_err(d["stereo_opencv"]["R"], R_cv) < 1e-6
    assert rel_err(d["stereo_opencv"]["T"], T_cv.ravel()) < 1e-6
    # OpenCV's RMS is over both cameras' points; ours too (same residual set).
    assert abs(d["rms_px"] - rms_cv) < 1e-6
    # And the relative transform is the true one within the noise (0.25 px): loose sanity bound.
    F = np.diag([1.0, -1, -1])
    assert np.max(np.abs(np.array(d["stereo_opencv"]["T"]) - F @ T_rel[:3, 3])) < 2e-3


def test_calibratecamera_parity_multiview_intrinsics():
    """Multi-view intrinsics on a planar board (homography start): equal to cv2.calibrateCamera with
    distortion fixed to zero, to 1e-6 relative (OpenCV run here, same data)."""
    import cv2

    rng = np.random.default_rng(5)
    obs, pts, truth = board_sequence(rng, n_views=8, stereo=False, noise=0.3)
    res = camfit.fit(camfit.make_problem(pts, obs, (W, H)), camfit.FitModel())
    d = camfit.result_to_dict(res)
    assert res.converged
    flags = cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 1000, 1e-15)
    rms, K_cv, _, rvecs, tvecs = cv2.calibrateCamera([pts] * 8, [np.array(o["pixels"]).reshape(-1, 1, 2)
                                                                  for o in obs], (W, H), None, None,
                                                     flags=flags, criteria=crit)
    assert rel_err(d["eyes"]["mono"]["opencv"]["K"], K_cv) < 1e-6
    assert abs(d["rms_px"] - rms) < 1e-8
    for k in range(8):
        p = d["eyes"]["mono"]["opencv"]["poses"][k]
        # Compare rotations, not rotation vectors: near angle π, OpenCV's LM may return |rvec| > π.
        R_ours, R_cv = cv2.Rodrigues(np.array(p["rvec"]))[0], cv2.Rodrigues(rvecs[k])[0]
        assert np.max(np.abs(R_ours - R_cv)) < 1e-6
        assert rel_err(p["tvec"], tvecs[k].ravel()) < 1e-6


@pytest.fixture(scope="module")
def mono_pose_problem():
    """One eye, known intrinsics, 40 points, 0.5 px noise."""
    rng = np.random.default_rng(21)
    obs, pts, truth = make_scene(rng, stereo=False, n_points=40, noise=0.5)
    fixed = {f"frustum.mono.{t}": float(v) for t, v in zip(TANS, tangents(FRUSTUM_L))}
    return obs, pts, truth, camfit.FitModel(fixed=fixed)


def test_mono_pose_matches_solvepnp_iterative(mono_pose_problem):
    import cv2

    obs, pts, truth, model = mono_pose_problem
    res = camfit.fit(camfit.make_problem(pts, obs, (W, H)), model)
    d = camfit.result_to_dict(res)
    K = np.asarray(camfit.frustum_to_intrinsics(FRUSTUM_L, (W, H)))
    ok, rvec, tvec = cv2.solvePnP(pts, np.array(obs[0]["pixels"]), K, None, flags=cv2.SOLVEPNP_ITERATIVE)
    assert ok and res.converged
    pose = d["eyes"]["mono"]["opencv"]["poses"][0]
    assert np.max(np.abs(np.array(pose["rvec"]) - rvec.ravel())) < 1e-6
    assert np.max(np.abs(np.array(pose["tvec"]) - tvec.ravel())) < 1e-6
    np.testing.assert_allclose(d["eyes"]["mono"]["opencv"]["K"], K, rtol=0, atol=1e-12)  # fixed stays fixed


def test_reported_stddev_matches_observed_spread(mono_pose_problem):
    """σ²(JᵀJ)⁻¹ with the dof-corrected σ² against the spread over 300 noisy trials (within 20%)."""
    obs, pts, truth, model = mono_pose_problem
    prob = camfit.make_problem(pts, obs, (W, H))
    res = camfit.fit(prob, model)
    rng = np.random.default_rng(99)
    e, R = truth["poses"][0]
    clean = np.asarray(camfit.project(pts, camfit.eye_transform(e, R), FRUSTUM_L, (W, H)).pixels)
    trials = 300
    pix = clean[None] + rng.normal(size=(trials,) + clean.shape) * 0.5
    # Each trial is the same fit as ``res`` on other pixels: the program compiled for it runs 300 times
    # (a vmapped fit_batch would compile a program of its own, for ~5× the time of the 300 runs).
    fits = [camfit.fit(dataclasses.replace(prob, pixels=p), model, restarts=False) for p in pix]
    assert all(r.converged for r in fits)
    names = list(res.layout.names)
    for c in "xyz":
        i = names.index(f"rig_pose[0].position.{c}")
        observed = np.std([r.theta[i] for r in fits], ddof=1)
        reported = res.stddev[f"rig_pose[0].position.{c}"]
        assert 0.8 < reported / observed < 1.2, (c, reported, observed)


@pytest.fixture(scope="module")
def noisy_stereo():
    rng = np.random.default_rng(8)
    obs, pts, truth = make_scene(rng, stereo=True, n_poses=2, n_points=12, noise=0.5)
    prob = camfit.make_problem(pts, obs, (W, H))
    return prob, camfit.fit(prob, camfit.FitModel())      # camfit's own engine, the default


@pytest.mark.parametrize("solver", [s for s in camfit.SOLVERS if s != "camfit.levenberg_marquardt"])
def test_every_solver_reaches_the_engines_optimum(noisy_stereo, solver):
    """optimistix LM / GN / Dogleg and jaxopt LM / GN reach the engine's optimum (1e-8), all converged."""
    prob, ref = noisy_stereo
    res = camfit.fit(prob, camfit.FitModel(), solver=solver)
    assert ref.converged and res.converged, solver
    assert np.max(np.abs(res.theta - ref.theta)) < 1e-8, solver
    assert abs(res.rms_px - ref.rms_px) < 1e-9 * ref.rms_px


def test_identifiability_ipd_with_one_eye_and_depth_fits_near_far():
    rng = np.random.default_rng(4)
    obs, pts, truth = make_scene(rng, stereo=True, n_points=12)
    left_only = [o for o in obs if o["eye"] == "left"]
    res = camfit.fit(camfit.make_problem(pts, left_only, (W, H)), camfit.FitModel(stereo="ipd"))
    assert "ipd" in res.unidentifiable and res.stddev["ipd"] is None
    assert res.rank < res.n_free + 2
    # With observed depth (NDC z after T_can), n and f become identifiable and are recovered.
    e, R = truth["poses"][0]
    T = camfit.eye_transform(e, R)
    for o in obs:
        pr = camfit.project(pts, T, FRUSTUM_L, (W, H), ipd=truth["ipd"], which=o["eye"])
        o["ndc_z"] = np.asarray(pr.ndc)[:, 2].tolist()
    res = camfit.fit(camfit.make_problem(pts, obs, (W, H)), camfit.FitModel(stereo="ipd"))
    assert res.unidentifiable == []
    assert abs(res.param("frustum.shared.near") - FRUSTUM_L[4]) < 1e-8
    assert abs(res.param("frustum.shared.far") - FRUSTUM_L[5]) / 100 < 1e-8


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_robust_losses_reject_outliers(loss):
    rng = np.random.default_rng(12)
    obs, pts, truth = make_scene(rng, stereo=False, n_points=40, noise=0.3)
    bad = np.sort(rng.choice(40, 5, replace=False))
    px = np.array(obs[0]["pixels"])
    px[bad] += rng.choice([-1, 1], (5, 2)) * 25.0
    obs[0]["pixels"] = px.tolist()
    prob = camfit.make_problem(pts, obs, (W, H))
    fixed = {f"frustum.mono.{t}": float(v) for t, v in zip(TANS, tangents(FRUSTUM_L))}
    robust = camfit.fit(prob, camfit.FitModel(loss=loss, loss_scale=1.0, fixed=fixed))
    plain = camfit.fit(prob, camfit.FitModel(fixed=fixed))
    e = truth["poses"][0][0]
    err_r = np.linalg.norm(camfit.result_to_dict(robust)["rig_poses"][0]["position"] - e)
    err_p = np.linalg.norm(camfit.result_to_dict(plain)["rig_poses"][0]["position"] - e)
    assert robust.converged and err_r < 0.3 * err_p
    assert set(robust.outliers.tolist()) == set(bad.tolist())


@contextlib.contextmanager
def _count_programs():
    """Counts the programs JAX traces and compiles inside the block (``jax_log_compiles``' records)."""
    import jax

    counts = {"traced": 0, "compiled": 0}

    class Counter(logging.Handler):
        def emit(self, record):
            msg = record.getMessage()
            counts["traced"] += msg.startswith("Finished tracing")
            counts["compiled"] += msg.startswith("Finished XLA compilation")

    handler, loggers = Counter(logging.DEBUG), [logging.getLogger(n) for n in ("jax._src.pjit",
                                                                              "jax._src.interpreters.pxla")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.addHandler(handler)
        lg.setLevel(logging.DEBUG)
    try:
        with jax.log_compiles(True):
            yield counts
    finally:
        for lg, lv in zip(loggers, levels):
            lg.removeHandler(handler)
            lg.setLevel(lv)


def test_implicit_derivatives_match_finite_differences():
    """d(fitted ipd, position)/d(pixels) and /d(observation weights) by implicit differentiation
    (``camfit.fit_params``, forward and reverse mode, under jit and over values) against central differences."""
    import jax
    import jax.numpy as jnp

    rng = np.random.default_rng(2)
    obs, pts, truth = make_scene(rng, stereo=True, n_poses=2, n_points=12, noise=0.5)
    prob = camfit.make_problem(pts, obs, (W, H))
    model = camfit.FitModel()

    def out(pix, w):
        p = camfit.fit_params(prob, model, pixels=pix, weights=w)
        return jnp.stack([p["ipd"], p["rig_poses"]["position"][0, 0]])

    f = jax.jit(out)
    pix0 = jnp.asarray(prob.pixels)
    w0 = jnp.ones(prob.structure.n_obs)

    def value(pix, w):
        """``f`` at (pix, w): the primal output of its forward-mode program (one compiled program gives the
        values and the derivatives)."""
        return np.asarray(jax.jvp(f, (pix, w), (jnp.zeros_like(pix), jnp.zeros_like(w)))[0])

    direction = jnp.asarray(rng.normal(size=pix0.shape))
    _, jvp = jax.jvp(f, (pix0, w0), (direction, jnp.zeros_like(w0)))
    # Reverse mode over values, in the pixels and the weights at once.
    g, g_w = jax.grad(lambda p, w: camfit.fit_params(prob, model, pixels=p, weights=w)["ipd"], (0, 1))(pix0, w0)
    # ``fit_params`` keeps one jitted program per structure: the gradient of a new lambda around it neither
    # traces nor compiles anything again, and gives the same values.
    with _count_programs() as counts:
        g2, g2_w = jax.grad(lambda q, v: camfit.fit_params(prob, model, pixels=q, weights=v)["ipd"],
                            (0, 1))(pix0, w0)
    assert counts == {"traced": 0, "compiled": 0}, counts
    np.testing.assert_array_equal(np.asarray(g2), np.asarray(g))
    np.testing.assert_array_equal(np.asarray(g2_w), np.asarray(g_w))
    # A step of 0.01 px: the fit is linear in the pixels at that scale (noise is 0.5 px), and the
    # solver's own convergence error (~1e-11) stays far below h·(derivative).
    h = 1e-2
    fd = (value(pix0 + h * direction, w0) - value(pix0 - h * direction, w0)) / (2 * h)
    np.testing.assert_allclose(np.asarray(jvp), fd, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(float(jnp.sum(g * direction)), fd[0], rtol=1e-5, atol=1e-9)
    # The weights (the same compiled programs): a direction of ±0.5 on each, steps of 1e-2. The fit's own
    # convergence error, ~1e-9 m on a 12-point rig's position, must stay far below 2h·derivative: under
    # the suite's XLA options the difference quotient's error was up to 3e-4 (relative) at h = 3e-4, 1.2e-4
    # at 1e-3 and 4e-5 at 3e-3, whichever rounding the compiled fit had; at 1e-2 it is 5e-6, the O(h²) term
    # (measured with one rig pose; with two, the quotients here are within 5 % of these tolerances).
    wdir = jnp.asarray(rng.uniform(-0.5, 0.5, w0.shape))
    _, jvp_w = jax.jvp(f, (pix0, w0), (jnp.zeros_like(pix0), wdir))
    hw = 1e-2
    fd_w = (value(pix0, w0 + hw * wdir) - value(pix0, w0 - hw * wdir)) / (2 * hw)
    assert np.all(np.abs(fd_w) > 1e-7)                 # the fit does depend on the weights
    np.testing.assert_allclose(np.asarray(jvp_w), fd_w, rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(float(jnp.sum(g_w * wdir)), fd_w[0], rtol=1e-4, atol=1e-9)
    # Over values (not under jit), a first derivative comes from the optimum's sensitivities, computed by a
    # program of their own: the same as the rule traced under jit, for both arguments at once.
    _, jvp_values = jax.jvp(out, (pix0, w0), (direction, wdir))
    _, jvp_traced = jax.jvp(f, (pix0, w0), (direction, wdir))
    np.testing.assert_allclose(np.asarray(jvp_values), np.asarray(jvp_traced), rtol=1e-9, atol=1e-15)
    # The named parameters are the fit's own (the primal of the differentiated function), to the solver's
    # convergence: the two compiled programs round differently (seen 4e-13 on the IPD, 3e-9 m on a
    # 12-point rig's position, its least well-determined parameter).
    primal = value(pix0, w0)
    res = camfit.fit(prob, model)
    assert abs(primal[0] - res.param("ipd")) < 1e-9 and abs(primal[1] - res.param("rig_pose[0].position.x")) < 1e-7
    with pytest.raises(ValueError, match="fixed"):
        camfit.fit_params(prob, model, fixed={"ipd": 0.06})


def test_fixed_parameters_are_held():
    rng = np.random.default_rng(6)
    obs, pts, truth = make_scene(rng, stereo=True, n_points=12, noise=0.5)
    res = camfit.fit(camfit.make_problem(pts, obs, (W, H)), camfit.FitModel(fixed={"ipd": 0.07}))
    assert res.param("ipd") == 0.07 and "ipd" not in res.stddev


def test_every_parameter_fixed_reports_the_fixed_camera():
    """A model with nothing left to fit (every parameter of a mono fit fixed at that fit's values): the report
    is the free fit's residuals at those values, rank 0 and an empty covariance, not an error (an empty
    candidate set once crashed the report's inverse)."""
    obs, pts, _ = make_scene(np.random.default_rng(2), stereo=False, n_points=12, noise=0.5)
    prob = camfit.make_problem(pts, obs, (W, H))
    free = camfit.fit(prob, camfit.FitModel())      # mono data: a mono fit (the program of noise_free[mono])
    fixed = {free.layout.names[i]: float(free.theta[i]) for i in free.layout.free_index}
    res = camfit.fit(prob, camfit.FitModel(fixed=fixed))
    assert res.converged and res.n_free == 0 and res.rank == 0 and res.covariance.shape == (0, 0)
    assert res.unidentifiable == ["frustum.mono.near", "frustum.mono.far"]
    np.testing.assert_allclose(res.rms_px, free.rms_px, rtol=1e-12)


@pytest.mark.parametrize("mutate, message", [
    (lambda o, p: o[0].update(point_index=[0, 1, 99] + o[0]["point_index"][3:]), "out of range"),
    (lambda o, p: o[0]["pixels"][2].__setitem__(0, float("nan")), "pixels"),
    (lambda o, p: o[0].update(pixels=o[0]["pixels"][:-1]), "pixels"),
    (lambda o, p: o[0].update(eye="center"), "eye"),
])
def test_bad_problems_are_refused_with_the_field_named(mutate, message):
    rng = np.random.default_rng(3)
    obs, pts, _ = make_scene(rng, stereo=False, n_points=12)
    mutate(obs, pts)
    with pytest.raises(ValueError, match=message):
        camfit.make_problem(pts, obs, (W, H))


def test_degenerate_and_underdetermined_problems():
    pts = np.column_stack([np.linspace(0, 1, 10), np.zeros(10), -np.ones(10) * 3])
    obs = [dict(eye="mono", rig_pose=0, point_index=list(range(10)), pixels=[[1.0, 2.0]] * 10)]
    with pytest.raises(ValueError, match="line"):
        camfit.make_problem(pts, obs, (W, H))
    rng = np.random.default_rng(3)
    obs, pts, _ = make_scene(rng, stereo=False, n_points=5)
    with pytest.raises(ValueError, match="at least 6"):
        camfit.fit(camfit.make_problem(pts, obs, (W, H)), camfit.FitModel())


def test_gross_outliers_do_not_break_the_linear_start():
    """A stereo board sequence with 3% outliers (data_synth seed 3), Huber loss: the Cauchy-reweighted
    homography start keeps the fit on track (with the plain DLT start this case diverged to
    RMS 4e9 px; checked by setting IRLS_ROUNDS = 0)."""
    import data_synth
    from camfit.fit import problem_from_dict as parse_problem

    ds = data_synth.generate("calibration-board", 3, outlier_fraction=0.03)
    prob, model = parse_problem(ds.problem)
    res = camfit.fit(prob, dataclasses.replace(model, loss="huber", loss_scale=2.0), restarts=False)
    d = camfit.result_to_dict(res)
    assert res.converged
    assert abs(d["ipd"] - ds.truth["ipd"]) < 3 * res.stddev["ipd"]
    K, K_true = np.array(d["eyes"]["left"]["opencv"]["K"]), np.array(ds.truth["eyes"]["left"]["opencv"]["K"])
    assert np.max(np.abs(K - K_true)) < 5.0
