"""The fast stereo calibration (issue 7, target 2) against forward-mode derivatives, the general
optimistix fitter, cv2.stereoCalibrate (computed here, in the same run) and a noise-free synthetic rig."""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from camfit.calib import _stereo_fast as fs
from camfit.calib._stereo_fast import calibrate_stereo_fast

CRIT = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 1000, 1e-15)


@pytest.fixture(scope="module")
def corners(stereo_9x6_pairs):
    return stereo_9x6_pairs


def _cv(obj, L, R):
    O = [obj.astype(np.float32).reshape(-1, 1, 3)] * len(L)
    return O, [x.astype(np.float32).reshape(-1, 1, 2) for x in L], [x.astype(np.float32).reshape(-1, 1, 2) for x in R]


@pytest.fixture(scope="module")
def from_scratch(corners):
    obj, size, L, R = corners
    return calibrate_stereo_fast(obj, L, R, size)


def test_jacobian_normal_equations_match_forward_mode(corners, from_scratch):
    """JᵀJ and Jᵀr from the analytic blocks equal those of jax.jacfwd through the tangent update."""
    obj, size, L, R = corners
    X = np.broadcast_to(obj, L.shape[:2] + (3,))
    V = X.shape[0]
    # The calibrated rig, moved off its optimum so that distortion and all terms are non-zero.
    fast = from_scratch
    dist = ([-0.2, 0.1, 1e-3, -2e-3, 0.05], [-0.25, 0.05, -1e-3, 1e-3, -0.02])
    intr = [np.concatenate([np.asarray(K)[[0, 1, 0, 1], [0, 1, 2, 2]], d])      # fx fy cx cy, k1 k2 p1 p2 k3
            for K, d in zip((fast.K_left, fast.K_right), dist)]
    Rv = np.stack([cv2.Rodrigues(np.asarray(v, np.float64))[0] for v in np.asarray(fast.rvecs)])
    params = (*intr, np.asarray(fast.R), np.asarray(fast.T), Rv, np.asarray(fast.tvecs))

    @jax.jit     # one program: forward mode and the analytic blocks
    def both(params, X, L, R):
        def flat(delta):
            p = fs._apply(params, delta[:24], delta[24:].reshape(V, 6))
            rL, rR = fs._residuals(p, X, L, R)
            return jnp.concatenate([rL.reshape(-1), rR.reshape(-1)])

        d0 = jnp.zeros(24 + 6 * V)
        cost, M, g = fs._evaluate(params, X, L, R)
        return jax.jacfwd(flat)(d0), flat(d0), cost, fs._blocks(M, g)

    J, r, cost, (U, W, Vb, gg, gv) = jax.tree.map(np.asarray, both(params, X, L, R))
    H_ref, g_ref = J.T @ J, J.T @ r
    H = np.zeros_like(H_ref)
    H[:24, :24] = U
    for v in range(V):
        s = slice(24 + 6 * v, 30 + 6 * v)
        H[:24, s], H[s, :24], H[s, s] = W[v], W[v].T, Vb[v]
    scale = np.sqrt(np.outer(np.diag(H_ref), np.diag(H_ref)))
    assert float(np.max(np.abs(H - H_ref) / scale)) < 1e-10
    g_all = np.concatenate([gg, gv.reshape(-1)])
    assert float(np.max(np.abs(g_all - g_ref) / np.sqrt(np.diag(H_ref) * cost))) < 1e-10
    assert abs(float(cost) - float(r @ r)) < 1e-10 * float(cost)


def test_agrees_with_the_general_optimistix_fitter(corners, from_scratch):
    """Issue 7: the fast path and camfit.fit (optimistix LM, free stereo, per-eye frustum, radtan5)
    reach the same optimum to 1e-8 on the same corners."""
    from camfit.fit._fit import fit
    from camfit.fit._problem import FitModel, make_problem
    from camfit.fit._result import result_to_dict

    obj, size, L, R = corners
    n = len(obj)
    obs = []
    for k, (cl, cr) in enumerate(zip(L, R)):
        obs.append(dict(eye="left", rig_pose=k, point_index=list(range(n)), pixels=cl.tolist()))
        obs.append(dict(eye="right", rig_pose=k, point_index=list(range(n)), pixels=cr.tolist()))
    res = fit(make_problem(obj, obs, size), FitModel(stereo="free", frustum="per_eye", distortion="radtan5"),
              max_steps=500)
    assert res.converged and from_scratch.converged
    d = result_to_dict(res)
    fast = from_scratch
    for eye, K, D in (("left", fast.K_left, fast.dist_left), ("right", fast.K_right, fast.dist_right)):
        e = d["eyes"][eye]["opencv"]
        np.testing.assert_allclose(np.asarray(K), np.array(e["K"]), rtol=1e-8, atol=1e-8 * 500)
        np.testing.assert_allclose(np.asarray(D), np.array(e["dist"])[:5], rtol=0, atol=1e-8)
    np.testing.assert_allclose(np.asarray(fast.R), np.array(d["stereo_opencv"]["R"]), rtol=0, atol=1e-8)
    np.testing.assert_allclose(np.asarray(fast.T), np.array(d["stereo_opencv"]["T"]).ravel(), rtol=0,
                               atol=1e-8 * 0.0836)
    assert abs(float(fast.rms_px) - res.rms_px) < 1e-10
    # The reported uncertainties: the same σ²·(JᵀJ)⁻¹ as the general fitter's report, where both use the
    # same parameters (distortion coefficients; T, whose OpenCV axes differ from the eye's by signs only).
    for e, sd in (("left", fast.stddev_left), ("right", fast.stddev_right)):
        for j, c in enumerate(("k1", "k2", "p1", "p2", "k3")):
            np.testing.assert_allclose(float(sd[4 + j]), res.stddev[f"distortion.{e}.{c}"], rtol=1e-6)
    for j, c in enumerate("xyz"):
        np.testing.assert_allclose(float(fast.stddev_T[j]), res.stddev[f"stereo.translation.{c}"], rtol=1e-6)


def test_from_scratch_matches_stereocalibrate(corners, from_scratch):
    """cv2.stereoCalibrate with flags=0 (its own start, everything free), run to its tightest criteria."""
    obj, size, L, R = corners
    O, Lc, Rc = _cv(obj, L, R)
    rms, K1, D1, K2, D2, Rcv, Tcv = cv2.stereoCalibrate(O, Lc, Rc, None, None, None, None, size, flags=0,
                                                        criteria=CRIT)[:7]
    fast = from_scratch
    # The same optimum: equal RMS (camfit's not above OpenCV's) and the same rig.
    assert float(fast.rms_px) <= rms + 1e-12
    assert abs(float(fast.rms_px) - rms) < 1e-10
    assert np.max(np.abs(np.asarray(fast.T) - Tcv.ravel())) < 1e-7          # metres (baseline 8.4 cm)
    assert np.max(np.abs(np.asarray(fast.R) - Rcv)) < 1e-6
    # OpenCV stops short along the intrinsics' weakest direction; within 0.01 px there.
    assert np.max(np.abs(np.asarray(fast.K_left) - K1)) < 1e-2
    assert np.max(np.abs(np.asarray(fast.K_right) - K2)) < 1e-2
    assert fast.per_view_rms_px.shape == (len(L), 2)
    np.testing.assert_allclose(float(jnp.sqrt(jnp.mean(fast.per_view_rms_px ** 2))), float(fast.rms_px), rtol=1e-12)


def test_fixed_intrinsics_match_stereocalibrate_fix_intrinsic(corners):
    obj, size, L, R = corners
    O, Lc, Rc = _cv(obj, L, R)
    cl = cv2.calibrateCamera(O, Lc, size, None, None)
    cr = cv2.calibrateCamera(O, Rc, size, None, None)
    out = cv2.stereoCalibrateExtended(O, Lc, Rc, cl[1].copy(), cl[2].copy(), cr[1].copy(), cr[2].copy(), size,
                                      None, None, flags=cv2.CALIB_FIX_INTRINSIC, criteria=CRIT)
    rms, Rcv, Tcv, rvecs, tvecs, per_view = out[0], out[5], out[6], out[9], out[10], out[11]
    fast = calibrate_stereo_fast(obj, L, R, size, K_left=cl[1], dist_left=cl[2].ravel(), K_right=cr[1],
                                 dist_right=cr[2].ravel(), fix_intrinsics=True)
    assert bool(fast.converged)
    np.testing.assert_array_equal(np.asarray(fast.K_left), cl[1])
    np.testing.assert_array_equal(np.asarray(fast.dist_right), cr[2].ravel())
    assert float(np.max(np.abs(fast.stddev_left))) == 0.0 and float(np.min(fast.stddev_T)) > 0
    assert abs(float(fast.rms_px) - rms) < 1e-10
    assert np.max(np.abs(np.asarray(fast.T) - Tcv.ravel())) < 1e-8
    assert np.max(np.abs(np.asarray(fast.R) - Rcv)) < 1e-8
    # The board pose in the left camera per view, and the per-view RMS of each camera.
    assert np.max(np.abs(np.asarray(fast.rvecs) - np.stack([r.ravel() for r in rvecs]))) < 1e-7
    assert np.max(np.abs(np.asarray(fast.tvecs) - np.stack([t.ravel() for t in tvecs]))) < 1e-8
    np.testing.assert_allclose(np.asarray(fast.per_view_rms_px), per_view, rtol=0, atol=1e-6)   # OpenCV: float32 sums


def test_noise_free_synthetic_rig_is_recovered_with_k3_fixed():
    """Pixels from cv2.projectPoints of a known rig (k3 = 0); calibrate from scratch with fix=('k3',). (The
    sample's board and number of views: ``fix`` is an argument of the program, not a static option, so this is
    the program ``from_scratch`` compiled.)"""
    rng = np.random.default_rng(3)
    cols, rows, sq = 9, 6, 0.025
    g = np.stack(np.meshgrid(np.arange(cols), np.arange(rows)), -1).reshape(-1, 2) * sq
    obj = np.column_stack([g, np.zeros(len(g))])
    K1 = np.array([[610.0, 0, 318.0], [0, 605.0, 243.0], [0, 0, 1]])
    K2 = np.array([[590.0, 0, 325.0], [0, 596.0, 236.0], [0, 0, 1]])
    D1 = np.array([-0.21, 0.09, 8e-4, -5e-4, 0.0])
    D2 = np.array([-0.18, 0.05, -6e-4, 3e-4, 0.0])
    rs, Ts = np.array([0.01, -0.03, 0.005]), np.array([-0.065, 0.001, 0.002])
    Rs = cv2.Rodrigues(rs)[0]
    L, R, rv_true, tv_true = [], [], [], []
    for _ in range(13):
        rv = rng.normal(0, 0.3, 3) + np.array([np.pi, 0, 0])
        Rv = cv2.Rodrigues(rv)[0]
        tv = -Rv @ obj.mean(0) + np.array([0.0, 0.0, 0.45]) + rng.normal(0, 0.02, 3)   # board centre ahead
        L.append(cv2.projectPoints(obj, rv, tv, K1, D1)[0].reshape(-1, 2))
        rr = cv2.Rodrigues(Rs @ Rv)[0]
        R.append(cv2.projectPoints(obj, rr, Rs @ tv + Ts, K2, D2)[0].reshape(-1, 2))
        rv_true.append(cv2.Rodrigues(Rv)[0].ravel())
        tv_true.append(tv)
    L, R = np.stack(L), np.stack(R)
    assert np.all((L > 0) & (L < [640, 480])) and np.all((R > 0) & (R < [640, 480]))
    fast = calibrate_stereo_fast(obj, L, R, (640, 480), fix=("k3",))
    assert bool(fast.converged)
    assert float(fast.rms_px) < 1e-9
    np.testing.assert_allclose(np.asarray(fast.K_left), K1, rtol=1e-8, atol=1e-7)
    np.testing.assert_allclose(np.asarray(fast.K_right), K2, rtol=1e-8, atol=1e-7)
    np.testing.assert_allclose(np.asarray(fast.dist_left), D1, rtol=0, atol=1e-8)
    np.testing.assert_allclose(np.asarray(fast.dist_right), D2, rtol=0, atol=1e-8)
    assert float(fast.dist_left[4]) == 0.0 and float(fast.dist_right[4]) == 0.0
    np.testing.assert_allclose(np.asarray(fast.R), Rs, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(fast.T), Ts, rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(fast.tvecs), np.stack(tv_true), rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(fast.rvecs), np.stack(rv_true), rtol=0, atol=1e-9)


@pytest.mark.parametrize("kwargs, match", [
    (dict(K_left=np.eye(3)), "K_left` and `K_right"),
    (dict(dist_left=np.zeros(5)), "dist_left"),
    (dict(fix_intrinsics=True), "fix_intrinsics"),
    (dict(fix=("k7",)), "fix"),
    (dict(fix=("middle.k1",)), "fix"),
    (dict(max_iterations=0), "max_iterations"),
    (dict(dtype="int32"), "dtype"),
])
def test_bad_options_name_the_argument(corners, kwargs, match):
    obj, size, L, R = corners
    with pytest.raises(ValueError, match=match):
        calibrate_stereo_fast(obj, L, R, size, **kwargs)


def test_bad_arrays_name_the_argument(corners):
    obj, size, L, R = corners
    with pytest.raises(ValueError, match="pixels_right"):
        calibrate_stereo_fast(obj, L, R[:, :10], size)
    with pytest.raises(ValueError, match="object_points"):
        calibrate_stereo_fast(obj[:10], L, R, size)
    bent = obj.copy()
    bent[5, 2] = 0.05
    with pytest.raises(ValueError, match="planar"):
        calibrate_stereo_fast(bent, L, R, size)
    Ln = L.copy()
    Ln[2, 3:, 0] = np.nan                  # view 2 keeps 3 corners
    with pytest.raises(ValueError, match="view 2 has 3 corners"):
        calibrate_stereo_fast(obj, Ln, R, size)
    with pytest.raises(ValueError, match="mask"):
        calibrate_stereo_fast(obj, L, R, size, mask=np.ones((3, 3), bool))
    with pytest.raises(ValueError, match="K_left"):
        calibrate_stereo_fast(obj, L, R, size, K_left=np.diag([-1.0, 1, 1]), K_right=np.eye(3))


def test_a_batch_of_rigs_equals_one_call_per_rig(corners, from_scratch):
    """Pixels (B, V, N, 2): B rigs in one vmapped call give each rig's own optimum."""
    obj, size, L, R = corners
    rng = np.random.default_rng(7)
    # Perturbed corners rounded to float32, so that OpenCV (which takes float32) sees the same data.
    LB = np.stack([L, L + rng.normal(0, 0.3, L.shape)]).astype(np.float32).astype(np.float64)
    RB = np.stack([R, R + rng.normal(0, 0.3, R.shape)]).astype(np.float32).astype(np.float64)
    batch = calibrate_stereo_fast(obj, LB, RB, size)
    assert batch.K_left.shape == (2, 3, 3) and batch.rvecs.shape == (2, len(L), 3)
    assert bool(np.all(np.asarray(batch.converged)))
    # Rig 0 is the unperturbed data: the same optimum as the single call (and so as OpenCV's, above).
    np.testing.assert_allclose(np.asarray(batch.K_left[0]), np.asarray(from_scratch.K_left), rtol=1e-9)
    np.testing.assert_allclose(np.asarray(batch.T[0]), np.asarray(from_scratch.T), rtol=0, atol=1e-10)
    # Rig 1 against cv2.stereoCalibrate on the perturbed corners.
    O, Lc, Rc = _cv(obj, LB[1], RB[1])
    rms, *_ = cv2.stereoCalibrate(O, Lc, Rc, None, None, None, None, size, flags=0, criteria=CRIT)
    assert float(batch.rms_px[1]) <= rms + 1e-12 and abs(float(batch.rms_px[1]) - rms) < 1e-9
    with pytest.raises(ValueError, match="K_left"):
        calibrate_stereo_fast(obj, LB, RB, size, K_left=np.stack([np.eye(3)] * 3), K_right=np.eye(3))


def test_inside_the_callers_jit_gives_the_same_fit(corners, from_scratch):
    obj, size, L, R = corners
    f = jax.jit(lambda a, b: calibrate_stereo_fast(obj, a, b, size))
    res = f(jnp.asarray(L), jnp.asarray(R))
    np.testing.assert_allclose(np.asarray(res.K_left), np.asarray(from_scratch.K_left), rtol=1e-9)
    assert abs(float(res.rms_px) - float(from_scratch.rms_px)) < 1e-12


def test_cli_calibrate_fast_writes_the_joint_fit(stereo_9x6_dir, corners, from_scratch, tmp_path, capsys):
    """`camfit calibrate --corners …` (the joint fit, the default): calibration.yml/json (OpenCV's names, issue 13)
    hold the fast path's optimum, whose RMS is cv2.stereoCalibrate's (flags 0) computed here; bad options exit 2 naming the option."""
    from camfit.cli.main import main

    path = str(stereo_9x6_dir / "corners_9x6_subpix.npz")
    assert main(["calibrate", "--corners", path, "--no-figures", "-o", str(tmp_path)]) == 0
    fsr = cv2.FileStorage(str(tmp_path / "calibration.yml"), cv2.FILE_STORAGE_READ)
    np.testing.assert_allclose(fsr.getNode("K1").mat(), np.asarray(from_scratch.K_left), rtol=1e-9)
    np.testing.assert_allclose(fsr.getNode("T").mat().ravel(), np.asarray(from_scratch.T), rtol=0, atol=1e-10)
    rms_yml = fsr.getNode("rms").real()
    fsr.release()
    obj, size, L, R = corners
    O, Lc, Rc = _cv(obj, L, R)
    rms = cv2.stereoCalibrate(O, Lc, Rc, None, None, None, None, size, flags=0, criteria=CRIT)[0]
    assert abs(rms_yml - rms) < 1e-9
    import json

    d = json.loads((tmp_path / "calibration.json").read_text())
    assert d["converged"] and len(d["view_names"]) == len(L)
    assert d["std_dev_D1"][0][0] == pytest.approx(float(from_scratch.stddev_left[4]), rel=1e-9)
    assert "undetermined" not in capsys.readouterr().out        # radtan5: every σ finite
    assert main(["calibrate", "--corners", path, "--fix", "q3=0.1", "-o", str(tmp_path)]) == 2
    assert "--fix q3=0.1" in capsys.readouterr().err


def test_float32_stays_float32_and_near_the_float64_optimum(corners, from_scratch):
    obj, size, L, R = corners
    res = calibrate_stereo_fast(obj, L, R, size, dtype="float32")
    assert res.K_left.dtype == jnp.float32 and res.rms_px.dtype == jnp.float32 and res.stddev_T.dtype == jnp.float32
    assert bool(res.converged)
    np.testing.assert_allclose(np.asarray(res.K_left), np.asarray(from_scratch.K_left), rtol=0, atol=0.02)
    np.testing.assert_allclose(np.asarray(res.T), np.asarray(from_scratch.T), rtol=0, atol=1e-6)
    assert abs(float(res.rms_px) - float(from_scratch.rms_px)) < 1e-5


def test_missing_corners_match_stereocalibrate_on_the_seen_subsets(corners):
    """Corners hidden in one image (NaN) or masked out are left out of that view in both images:
    the same fit as cv2.stereoCalibrate given only the corners seen in both, view by view."""
    obj, size, L, R = corners
    L, R = L.copy(), R.copy()
    L[0, :12] = np.nan                       # hidden in the left image
    R[3, 40:] = np.nan                       # hidden in the right image
    mask = np.ones(L.shape[:2], bool)
    mask[7, ::3] = False                     # masked out
    fast = calibrate_stereo_fast(obj, L, R, size, mask=mask)
    seen = np.all(np.isfinite(L), -1) & np.all(np.isfinite(R), -1) & mask
    O = [obj[s].astype(np.float32).reshape(-1, 1, 3) for s in seen]
    Lc = [L[v][s].astype(np.float32).reshape(-1, 1, 2) for v, s in enumerate(seen)]
    Rc = [R[v][s].astype(np.float32).reshape(-1, 1, 2) for v, s in enumerate(seen)]
    rms, K1, D1, K2, D2, Rcv, Tcv = cv2.stereoCalibrate(O, Lc, Rc, None, None, None, None, size, flags=0,
                                                        criteria=CRIT)[:7]
    assert bool(fast.converged)
    assert float(fast.rms_px) <= rms + 1e-12 and abs(float(fast.rms_px) - rms) < 1e-10
    assert np.max(np.abs(np.asarray(fast.T) - Tcv.ravel())) < 1e-7
    assert np.max(np.abs(np.asarray(fast.K_left) - K1)) < 1e-2
    # Per-view RMS over the seen corners only.
    e = np.linalg.norm(cv2.projectPoints(obj[seen[0]], np.asarray(fast.rvecs[0]), np.asarray(fast.tvecs[0]),
                                         np.asarray(fast.K_left), np.asarray(fast.dist_left))[0].reshape(-1, 2)
                       - L[0][seen[0]], axis=1)
    np.testing.assert_allclose(float(fast.per_view_rms_px[0, 0]), np.sqrt(np.mean(e ** 2)), rtol=1e-9)


def test_degenerate_boards_and_views_are_refused(corners):
    """Issue 12, defect 7: a collinear board gave 24 NaN values (and NaN tokens in calibration.json)."""
    obj, size, L, R = corners
    line = obj.copy()
    line[:, 1] = 0.0                        # every corner on the board's x axis
    with pytest.raises(ValueError, match="`object_points` is degenerate: .* one line"):
        calibrate_stereo_fast(line, L, R, size)
    with pytest.raises(ValueError, match="`object_points` is degenerate"):
        calibrate_stereo_fast(np.zeros_like(obj), L, R, size)
    Rl = R.copy()
    Rl[1, :, 1] = 200.0                     # view 1 of the right camera squashed onto a row
    with pytest.raises(ValueError, match="`pixels_right`: the corners of view 1 lie on one line"):
        calibrate_stereo_fast(obj, L, Rl, size)


def test_bad_views_are_refused_before_compiling_and_once_the_program_is_made(corners, from_scratch, monkeypatch,
                                                                            tmp_path):
    """The views' checks (``_refuse_bad_views``) run before a program is made for new shapes (a refused call
    compiles nothing), and after the dispatch where the program is made (the host checks while the device
    fits): both refuse a repeated view with the same message."""
    from camfit import _compile_cache as cc

    obj, size, L, R = corners
    if cc.persistent_cache_dir() is None:   # the suite with CAMFIT_NO_CACHE=1: this test's own cache, the sample fitted
        monkeypatch.setattr(cc, "persistent_cache_dir", lambda: tmp_path)
        monkeypatch.setattr(fs, "persistent_cache_dir", lambda: tmp_path)
        calibrate_stereo_fast(obj, L, R, size)
    L2, R2 = L.copy(), R.copy()
    L2[3], R2[3] = L2[2], R2[2]                         # view 3 repeats view 2
    found = []
    monkeypatch.setattr(fs, "program_made", lambda *a: found.append(cc.program_made(*a)) or found[-1])
    made = len(cc._EXPORTS)
    with pytest.raises(ValueError, match="view 3 repeats 2"):
        calibrate_stereo_fast(obj, L2[:12], R2[:12], size)   # 12 views: shapes not fitted before
    assert len(cc._EXPORTS) == made
    with pytest.raises(ValueError, match="view 3 repeats 2"):
        calibrate_stereo_fast(obj, L2, R2, size)         # the sample's shapes: its program is made
    assert len(cc._EXPORTS) == made
    assert found == [False, True]


def test_stddevs_of_a_singular_fit_name_the_undetermined_parameters():
    """Normal equations with two identical columns (the left k1 and k2 seen alike by every corner: the data
    fix only their sum). Their σ are NaN; every other global σ equals the one of the dense Jacobian with the
    k2 column left out (numpy, the whole JᵀJ inverted and its global block read), for the same σ²."""
    from camfit.calib._stereo_fast import _global_stddev

    rng = np.random.default_rng(5)
    V, n, ni = 4, 30, 9
    gl, gr = np.arange(ni), ni + np.arange(ni + 6)              # left intrinsics; right intrinsics, R and T
    cols = 2 * ni + 6 + 6 * V
    rows_l, rows_r, ML, MR = [], [], [], []
    for v in range(V):
        pose = 2 * ni + 6 + 6 * v + np.arange(6)
        JL = rng.normal(size=(2 * n, ni + 6))
        JL[:, 5] = JL[:, 4]                                     # left k2's column = left k1's
        JR = rng.normal(size=(2 * n, ni + 12))
        ML.append(JL.T @ JL)
        MR.append(JR.T @ JR)
        for J, idx, out in ((JL, np.concatenate([gl, pose]), rows_l), (JR, np.concatenate([gr, pose]), rows_r)):
            full = np.zeros((len(J), cols))
            full[:, idx] = J
            out.append(full)
    cost = 12.5
    w = np.ones((V, n))
    normal = (np.asarray(cost), (np.stack(ML), np.stack(MR)), (np.zeros((V, ni + 6)), np.zeros((V, ni + 12))))
    sd = np.asarray(jax.jit(_global_stddev)(normal, np.eye(2 * ni + 6), w))     # one program, as in the fit's
    assert np.all(np.isnan(sd[[4, 5]])) and np.all(np.isfinite(np.delete(sd, [4, 5])))
    J = np.concatenate(rows_l + rows_r)
    keep = np.delete(np.arange(cols), 5)
    C = np.linalg.inv(J[:, keep].T @ J[:, keep])
    dof = 4 * V * n - (2 * ni + 6 + 6 * V)
    ref = np.sqrt(np.diag(C)[:2 * ni + 5] * cost / dof)         # globals without k2
    np.testing.assert_allclose(np.delete(sd, [4, 5]), np.delete(ref, 4), rtol=1e-8)


def test_anderson_steps_reach_the_plain_loops_optimum(corners, from_scratch, monkeypatch):
    """The joint calibration with Anderson steps (by default rational8's only) and without, on OpenCV's 13
    pairs: radtan5 ends at the same RMS (to 1e-12 relative) and the same intrinsics (to 1e-6 relative: xtol is
    1e-8); on rational8, whose k4–k6 trade against k1–k3 along a nearly flat valley, both end in that valley
    (RMS within 1 %)."""
    from camfit import _compile_cache

    obj, size, L, R = corners
    # The defaults: radtan5 without Anderson steps (``from_scratch``), rational8 with them.
    p5, a8 = from_scratch, calibrate_stereo_fast(obj, L, R, size, distortion="rational8")
    # Each the other way (radtan5 with, rational8 without): programs the executables' key does not tell from
    # the defaults' (traced afresh).
    monkeypatch.setattr(_compile_cache, "_EXECUTABLES", {})
    refine = fs._refine
    monkeypatch.setattr(fs, "_refine", lambda *a, **k: refine(*a, **{**k, "anderson": not k["anderson"]}))
    a5, p8 = (calibrate_stereo_fast(obj, L, R, size, distortion=d) for d in ("radtan5", "rational8"))
    np.testing.assert_allclose(float(a5.rms_px), float(p5.rms_px), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(a5.K_left), np.asarray(p5.K_left), rtol=1e-6)
    # rational8's path is chaotic (rounding alone moved the plain loop's end from RMS 0.43745 to 0.43850 between
    # runs of the suite; 237 plain steps against 134 in one process, BENCHMARKS.md session 15): only the valley.
    np.testing.assert_allclose(float(a8.rms_px), float(p8.rms_px), rtol=1e-2)


def test_rms_fields_are_rms_px_and_the_old_names_warn(corners, from_scratch):
    """Issue 35: the joint results name their RMS ``rms_px`` and ``per_view_rms_px`` (as FitResult does); the
    old names still read the same values, with a DeprecationWarning naming the new one."""
    res = from_scratch
    assert "rms_px" in res._fields and "rms" not in res._fields
    with pytest.warns(DeprecationWarning, match=r"StereoCalibration\.rms is deprecated; use \.rms_px"):
        assert float(res.rms) == float(res.rms_px)
    with pytest.warns(DeprecationWarning, match=r"per_view_rms is deprecated; use \.per_view_rms_px"):
        np.testing.assert_array_equal(np.asarray(res.per_view_rms), np.asarray(res.per_view_rms_px))
    cam = fs.calibrate_camera_fast(corners[0], corners[2], corners[1])
    with pytest.warns(DeprecationWarning, match=r"CameraCalibration\.rms is deprecated"):
        assert float(cam.rms) == float(cam.rms_px)
    assert cam.per_view_rms_px.shape == (len(corners[2]),)
