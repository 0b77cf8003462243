"""The fast batched eye-pose fit (camfit.fit._pose) against the general fitter, OpenCV and the truth.

References: the general fitter, ``camfit.fit_params`` (mono eye, frustum fixed),
``cv2.solvePnP`` (ITERATIVE and SQPNP) on the same pixels, the ground-truth
eyes that made the pixels, and ``camfit.project`` for the fused projection.
Every fit here has the same shapes (B = 8, N = 16), so the fast path compiles
once per dtype.
"""

import cv2
import jax.numpy as jnp
import numpy as np
import pytest

import camfit
from camfit.camera import project_fast
from camfit.fit._pose import fit_pose_batch

W, H = 640, 480
FRUSTUM = np.array([-0.062, 0.055, -0.044, 0.041, -0.1, -100.0])
B, N = 8, 16


def _scene(rng, planar: bool, noise: float):
    """Points (N, 3), the true T_eye_world, OpenCV pixels (N, 2) with noise: a cube of points or a board."""
    if planar:
        g = np.stack(np.meshgrid(np.linspace(-1, 1, 4), np.linspace(-0.8, 0.8, 4)), -1).reshape(-1, 2)
        local = np.concatenate([g, np.zeros((N, 1))], 1)
    else:
        local = rng.uniform(-1, 1, (N, 3))
    R = np.asarray(camfit.rotvec_to_matrix(jnp.asarray(rng.normal(size=3))))
    offset = rng.normal(size=3) * 3
    pts = local @ R.T + offset
    centre = pts.mean(0)
    normal = R[:, 2]
    while True:  # a view direction within 50° of the board's normal (any direction for a cube)
        v = rng.normal(size=3)
        v /= np.linalg.norm(v)
        if not planar or abs(v @ normal) > np.cos(np.radians(50)):
            break
    eye = centre + v * rng.uniform(4.5, 7.0)
    T = camfit.look_at(jnp.asarray(eye), jnp.asarray(centre + rng.normal(size=3) * 0.2),
                       jnp.asarray(rng.normal(size=3)))
    pr = camfit.project(jnp.asarray(pts), T, FRUSTUM, (W, H))
    assert bool(np.all(pr.in_frustum))
    pix = np.asarray(pr.pixels) + rng.normal(size=(N, 2)) * noise
    return pts, np.asarray(T), pix


def _batch(seed: int, noise: float):
    rng = np.random.default_rng(seed)
    out = [_scene(rng, planar=i >= B // 2, noise=noise) for i in range(B)]
    return tuple(np.stack(x) for x in zip(*out))


@pytest.fixture(scope="module")
def noisy():
    return _batch(7, 0.5)


@pytest.fixture(scope="module")
def noisy_fit(noisy):
    pts, _, pix = noisy
    return fit_pose_batch(pts, pix, frustum=FRUSTUM, image_size=(W, H))


def _K():
    return np.asarray(camfit.frustum_to_intrinsics(FRUSTUM, (W, H)))


def _rot_err_deg(Ra, Rb):
    """Angle of Ra·Rbᵀ, by atan2 of its sine and cosine (arccos alone is blind near zero)."""
    D = np.einsum("bij,bkj->bik", Ra, Rb)
    vee = np.stack([D[:, 2, 1] - D[:, 1, 2], D[:, 0, 2] - D[:, 2, 0], D[:, 1, 0] - D[:, 0, 1]], -1)
    s = np.linalg.norm(vee, axis=-1)
    return np.degrees(np.arctan2(s / 2, (np.trace(D, axis1=1, axis2=2) - 1) / 2))


def _cost(pts, pix, rvec, tvec):
    uv = np.stack([cv2.projectPoints(p, r, t, _K(), None)[0][:, 0] for p, r, t in zip(pts, rvec, tvec)])
    return np.sum((uv - pix) ** 2, axis=(1, 2))


def test_agrees_with_the_optimistix_fitter(noisy, noisy_fit):
    """The general fitter (``camfit.fit_params``: mono, frustum fixed) reaches the same optimum to 1e-8, and the
    RMS there (cv2.projectPoints at its pose) is the fast fit's.

    The general fitter's structure (and so its linear start) is that of one problem, here the cube scenes'; the
    board scenes would need a planar structure of their own, so only the cubes are compared (one program for
    the four).
    """
    pts, _, pix = noisy
    pts, pix = pts[: B // 2], pix[: B // 2]
    prob = camfit.make_problem(pts[0], [{"eye": "mono", "point_index": list(range(N)), "pixels": pix[0].tolist()}],
                               (W, H))
    tans = FRUSTUM[:4] / -FRUSTUM[4]
    fixed = {f"frustum.mono.{k}": float(v) for k, v in zip(("tan_left", "tan_right", "tan_down", "tan_up"), tans)}
    model = camfit.FitModel(stereo="mono", fixed=fixed)
    ref = [camfit.fit_params(prob, model, points=p, pixels=x) for p, x in zip(pts, pix)]
    assert all(bool(r["converged"]) for r in ref)
    pos = np.stack([np.asarray(r["rig_poses"]["position"][0]) for r in ref])
    q = np.stack([np.asarray(r["rig_poses"]["quaternion_wxyz"][0]) for r in ref])
    R_ref = np.asarray(camfit.quat_to_matrix(q))                        # R_world_eye
    assert bool(np.all(noisy_fit.converged))
    fast = noisy_fit._replace(**{k: v[: B // 2] for k, v in noisy_fit._asdict().items()})
    np.testing.assert_allclose(np.asarray(fast.position), pos, rtol=0, atol=1e-8)
    np.testing.assert_allclose(np.asarray(camfit.quat_to_matrix(fast.quaternion)), R_ref, rtol=0, atol=1e-8)
    # OpenCV's camera of the reference eye: its axes flip the eye's y and z.
    flip = np.diag([1.0, -1.0, -1.0])
    R_cv = flip @ np.swapaxes(R_ref, 1, 2)
    rv = np.stack([cv2.Rodrigues(R)[0].ravel() for R in R_cv])
    tv = -np.einsum("bij,bj->bi", R_cv, pos)
    np.testing.assert_allclose(np.asarray(fast.rms_px), np.sqrt(_cost(pts, pix, rv, tv) / N), rtol=1e-8)


def test_exact_recovery_without_noise():
    """Noise-free pixels give back the true eye (cube and board scenes), in camfit's and OpenCV's terms."""
    pts, T_true, pix = _batch(3, 0.0)
    r = fit_pose_batch(pts, pix, _K())
    assert bool(np.all(r.converged))
    np.testing.assert_allclose(np.asarray(r.T_eye_world), T_true, rtol=0, atol=1e-9)
    R_we = np.swapaxes(T_true[:, :3, :3], 1, 2)
    np.testing.assert_allclose(np.asarray(camfit.quat_to_matrix(r.quaternion)), R_we, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(r.position), np.einsum("bij,bj->bi", -R_we, T_true[:, :3, 3]),
                               rtol=0, atol=1e-9)
    assert bool(np.all(np.asarray(r.quaternion)[:, 0] >= 0))
    cam = camfit.eye_to_opencv(jnp.asarray(T_true), FRUSTUM, (W, H))
    np.testing.assert_allclose(np.asarray(r.rvec), np.asarray(cam.rvec), rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(r.tvec), np.asarray(cam.tvec), rtol=0, atol=1e-9)
    assert float(np.max(r.rms_px)) < 1e-8


def test_accuracy_equals_solvepnp(noisy, noisy_fit):
    """0.5 px noise: the cost is never above solvePnP's; the errors against the truth are ITERATIVE's.

    ITERATIVE (Levenberg–Marquardt on the same pixel error) reaches the same optimum,
    so its errors against the truth equal ours problem by problem; SQPNP minimises
    another error, so only the pixel cost is compared with it.
    """
    pts, T_true, pix = noisy
    R_true = np.asarray(camfit.eye_to_opencv(jnp.asarray(T_true), FRUSTUM, (W, H)).R)
    t_true = np.einsum("ij,bj->bi", np.diag([1.0, -1, -1]), T_true[:, :3, 3])
    cost = _cost(pts, pix, np.asarray(noisy_fit.rvec), np.asarray(noisy_fit.tvec))
    np.testing.assert_allclose(np.asarray(noisy_fit.rms_px), np.sqrt(cost / N), rtol=1e-9)
    err_rot = _rot_err_deg(np.asarray(camfit.rotvec_to_matrix(noisy_fit.rvec)), R_true)
    err_t = np.linalg.norm(np.asarray(noisy_fit.tvec) - t_true, axis=1)
    for flag in (cv2.SOLVEPNP_ITERATIVE, cv2.SOLVEPNP_SQPNP):
        sols = [cv2.solvePnP(p, x, _K(), None, flags=flag)[1:] for p, x in zip(pts, pix)]
        rv = np.stack([s[0].ravel() for s in sols])
        tv = np.stack([s[1].ravel() for s in sols])
        assert np.all(cost <= _cost(pts, pix, rv, tv) * (1 + 1e-9))
        if flag == cv2.SOLVEPNP_ITERATIVE:
            err_rot_cv = _rot_err_deg(np.stack([cv2.Rodrigues(v)[0] for v in rv]), R_true)
            err_t_cv = np.linalg.norm(tv - t_true, axis=1)
            np.testing.assert_allclose(err_rot, err_rot_cv, rtol=0, atol=1e-3 * err_rot_cv.max())
            np.testing.assert_allclose(err_t, err_t_cv, rtol=0, atol=1e-3 * err_t_cv.max())
    assert 0.01 < float(np.max(err_rot)) < 2.0    # the noise does move the answer


def test_frustum_seed_pixels_and_shared_points_match_K(noisy, noisy_fit):
    """The same fit from (K, OpenCV pixels) and from (frustum, seed pixels), and with the points given once."""
    pts, _, pix = noisy
    seed = np.asarray(camfit.camera.opencv_to_seed_pixels(pix, (W, H)))
    r = fit_pose_batch(pts, seed, frustum=FRUSTUM, image_size=(W, H), pixel_convention="lavalle")
    np.testing.assert_allclose(np.asarray(r.T_eye_world), np.asarray(noisy_fit.T_eye_world), rtol=0, atol=1e-12)
    with pytest.warns(DeprecationWarning, match="'lavalle'"):   # "seed": the deprecated name of "lavalle"
        old = fit_pose_batch(pts, seed, frustum=FRUSTUM, image_size=(W, H), pixel_convention="seed")
    np.testing.assert_array_equal(np.asarray(old.T_eye_world), np.asarray(r.T_eye_world))
    # One target seen by B eyes: the points given once (N, 3) or per problem (B, N, 3).
    rng = np.random.default_rng(5)
    centre = pts[0].mean(0)
    eyes = [camfit.look_at(jnp.asarray(centre + v / np.linalg.norm(v) * 6.0), jnp.asarray(centre),
                           jnp.array([0.0, 1.0, 0.0])) for v in rng.normal(size=(B, 3))]
    proj = np.stack([camfit.project(jnp.asarray(pts[0]), T, FRUSTUM, (W, H)).pixels for T in eyes])
    assert np.all(np.isfinite(proj))
    a = fit_pose_batch(pts[0], proj, _K())
    b = fit_pose_batch(np.broadcast_to(pts[0], pts.shape), proj, _K())
    np.testing.assert_allclose(np.asarray(a.T_eye_world), np.asarray(b.T_eye_world), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(a.T_eye_world), np.stack(eyes), rtol=0, atol=1e-9)


def test_float32(noisy, noisy_fit):
    """float32 inputs give a float32 fit close to the float64 one (far below the noise's effect)."""
    pts, _, pix = noisy
    r = fit_pose_batch(pts.astype(np.float32), pix.astype(np.float32), _K().astype(np.float32))
    assert r.T_eye_world.dtype == jnp.float32
    assert bool(np.all(r.converged))
    R32 = np.asarray(camfit.quat_to_matrix(r.quaternion), np.float64)
    R64 = np.asarray(camfit.quat_to_matrix(noisy_fit.quaternion))
    assert float(np.max(_rot_err_deg(R32, R64))) < 2e-3
    np.testing.assert_allclose(np.asarray(r.position, np.float64), np.asarray(noisy_fit.position), atol=2e-4)


def test_project_fast_matches_project():
    """Pixels and flags of the fused chain equal camfit.project's, for points in view, out of view and behind."""
    rng = np.random.default_rng(11)
    T = camfit.look_at(jnp.array([0.3, 1.6, 2.0]), jnp.array([0.0, 1.2, -3.0]), jnp.array([0.0, 1.0, 0.0]))
    pts = rng.uniform(-6, 6, (4000, 3)) + np.array([0, 1, -3])
    fast = project_fast(pts, T, FRUSTUM, (W, H))
    ref = camfit.project(jnp.asarray(pts), T, FRUSTUM, (W, H))
    inf_, ref_inf = np.asarray(fast.in_front), np.asarray(ref.in_front)
    np.testing.assert_array_equal(inf_, ref_inf)
    np.testing.assert_array_equal(np.asarray(fast.in_frustum), np.asarray(ref.in_frustum))
    assert 0 < ref_inf.sum() < len(pts) and 0 < np.asarray(ref.in_frustum).sum() < ref_inf.sum()
    np.testing.assert_allclose(np.asarray(fast.pixels)[inf_], np.asarray(ref.pixels)[inf_], rtol=1e-10, atol=1e-9)
    assert np.all(np.isnan(np.asarray(fast.pixels)[~inf_]))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(K=np.eye(3), frustum=FRUSTUM, image_size=(W, H)), "alternatives"),
        (dict(K=np.array([[500.0, 1.0, 320], [0, 500, 240], [0, 0, 1]])), "skew"),
        (dict(frustum=FRUSTUM), "image_size"),
        (dict(K=np.eye(3), pixel_convention="gl"), "`pixel_convention` must be 'opencv' or 'lavalle'"),
        (dict(K=np.eye(3), xtol=float("nan")), "`xtol` must be a finite number"),
        (dict(K=np.eye(3), xtol=-1e-8), "`xtol` must be a finite number"),
        (dict(K=np.eye(3), max_iterations=0), "`max_iterations` must be an integer of at least 1"),
        (dict(K=np.eye(3), max_iterations=2.5), "`max_iterations` must be an integer of at least 1"),
    ],
)
def test_input_errors(kwargs, match):
    pts, pix = np.zeros((2, 8, 3)), np.zeros((2, 8, 2))
    with pytest.raises(ValueError, match=match):
        fit_pose_batch(pts, pix, **kwargs)


def test_shape_errors():
    with pytest.raises(ValueError, match="points_world"):
        fit_pose_batch(np.zeros((2, 7, 3)), np.zeros((2, 8, 2)), np.eye(3))
    with pytest.raises(ValueError, match="at least 4"):
        fit_pose_batch(np.zeros((2, 3, 3)), np.zeros((2, 3, 2)), np.eye(3))
    with pytest.raises(ValueError, match="`pixels` holds an empty batch"):     # was an IndexError
        fit_pose_batch(np.zeros((8, 3)), np.zeros((0, 8, 2)), np.eye(3))


def test_degenerate_points_are_refused_by_name():
    """Issue 12, defect 7: identical or collinear points came back converged with RMS 0."""
    rng = np.random.default_rng(4)
    pix = rng.uniform(0, 400, (B, N, 2))       # the module's shapes: the fit's program is compiled already
    pts = rng.normal(size=(B, N, 3))
    line = pts.copy()
    line[1] = np.outer(np.linspace(-1, 1, N), [0.3, -0.2, 1.0]) + [0, 0, 5.0]
    with pytest.raises(ValueError, match="`points_world` is degenerate in problem 1: its points lie on one line"):
        fit_pose_batch(line, pix, _K())
    with pytest.raises(ValueError, match="`points_world` is degenerate: its points coincide"):
        fit_pose_batch(np.ones((N, 3)), pix, _K())
    same = pix.copy()
    same[0] = same[0, :1]
    with pytest.raises(ValueError, match="`pixels` is degenerate in problem 0: its points coincide"):
        fit_pose_batch(pts, same, _K())
    bad = pix.copy()
    bad[1, 3, 0] = np.inf
    with pytest.raises(ValueError, match="`pixels` holds NaN or infinite"):
        fit_pose_batch(pts, bad, _K())


def test_planar_narrow_view_leaves_the_mirror_minimum():
    """Issue 12, defect 3: fov 5°, 6 planar points. Problem 3 of this batch stopped in the mirror minimum of
    planar PnP (RMS 1.438 px, reported converged; OpenCV's IPPE/SQPNP + LM find 1.0646 px). The second
    planar pose is tried: every problem reported converged is at OpenCV's optimum, problem 3 among them."""
    import json
    from pathlib import Path

    d = json.loads((Path(__file__).parent / "data" / "planar_fov5_batch.json").read_text())
    X, uv, Ks = (np.asarray(d[k]) for k in ("points", "pixels", "K"))
    r = fit_pose_batch(X, uv, Ks)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 200, 1e-12)
    for i in range(len(X)):
        best = np.inf
        for flag in (cv2.SOLVEPNP_IPPE, cv2.SOLVEPNP_SQPNP):
            _, rv, tv = cv2.solvePnP(X[i], uv[i], Ks[i], None, flags=flag)
            rv, tv = cv2.solvePnPRefineLM(X[i], uv[i], Ks[i], None, rv, tv, criteria=crit)
            p = cv2.projectPoints(X[i], rv, tv, Ks[i], None)[0][:, 0]
            best = min(best, float(np.sqrt(np.mean(np.sum((p - uv[i]) ** 2, -1)))))
        if bool(r.converged[i]):
            assert float(r.rms_px[i]) <= best * (1 + 1e-6), i
    assert bool(r.converged[3]) and float(r.rms_px[3]) == pytest.approx(1.0645753, rel=1e-6)


def test_project_fast_lives_in_camera_and_fit_keeps_its_names():
    """``project_fast``'s home is camfit.camera; camfit.fit's and camfit's names are the same function."""
    import camfit.fit

    assert camfit.fit.project_fast is project_fast and camfit.project_fast is project_fast
    assert camfit.fit.FastProjection is camfit.camera.FastProjection
