"""camfit.calib.projection_uncertainty (issue 37) against mrcal's numbers on the shipped sample, a Monte Carlo
of noisy re-calibrations, the naive number it replaces, and finite differences."""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from camfit.calib import (calibrate_camera, calibrate_stereo, projection_uncertainty,
                          read_opencv_yaml, stereo_record, write_opencv_json, write_opencv_yaml)
from camfit.calib import _uncertainty as U
from camfit.calib._export import uncertainty_summary
from camfit.calib._next_view import mean_grid_pixels, next_view

# mrcal 2.2 (Debian's python3-mrcal), issue 37: mrcal-calibrate-cameras --lensmodel LENSMODEL_OPENCV5
# --skip-regularization --skip-outlier-rejection --skip-calobject-warp-solve --pairs on the stored corners
# camfit/data/opencv_stereo_9x6/corners_9x6_subpix.npz, then mrcal.projection_uncertainty(atinfinity=True,
# what='worstdirection-stdev') (method mean-pcam, σ from the residuals) on the 3 × 3 grid at 10/50/90 % of
# width and height, rows from the top.
MRCAL_WORST_PX = {
    "left": [3.020, 0.271, 0.770, 0.427, 0.194, 0.350, 3.469, 0.307, 0.937],
    "right": [0.440, 0.301, 0.666, 0.278, 0.227, 0.507, 0.373, 0.293, 0.629],
}
# camfit's uncertainty.png before issue 37 (the intrinsics' marginal covariance, the camera frame held), the
# issue's table: its centre value for each camera.
NAIVE_CENTRE_PX = {"left": 1.094, "right": 1.209}


def _grid(W, H):
    return np.array([[f * W, g * H] for g in (0.1, 0.5, 0.9) for f in (0.1, 0.5, 0.9)])


@pytest.fixture(scope="module")
def sample(stereo_9x6_pairs):
    obj, size, L, R = stereo_9x6_pairs
    return calibrate_stereo(obj, L, R, size), size, obj, {"left": L, "right": R}


@pytest.mark.parametrize("camera", ["left", "right"])
def test_matches_mrcal_on_the_shipped_sample(sample, camera):
    res, size = sample[:2]
    got = np.asarray(projection_uncertainty(res, _grid(*size), camera=camera))
    np.testing.assert_allclose(got, MRCAL_WORST_PX[camera], rtol=0.02)   # the issue asks 10 %; it is ~0.2 %


def _naive_worst(K, D, rvecs, tvecs, obj, corners, pixels, sigma):
    """The number the old figure drew, in OpenCV alone: the intrinsics' marginal covariance σ²·S⁻¹ (S the
    Schur complement of JᵀJ over this camera's board poses, J from cv2.projectPoints) through a camera frame
    held fixed, for the ray through each pixel."""
    S = np.zeros((9, 9))
    for r, t, uv in zip(rvecs, tvecs, corners):
        J = cv2.projectPoints(obj, r, t, K, D)[1]
        Jp, Ji = J[:, :6], J[:, 6:15]
        S += Ji.T @ Ji - Ji.T @ Jp @ np.linalg.solve(Jp.T @ Jp, Jp.T @ Ji)
    xn = cv2.undistortPoints(pixels.reshape(-1, 1, 2), K, D, criteria=(3, 50, 1e-14)).reshape(-1, 2)
    Jq = cv2.projectPoints(np.column_stack([xn, np.ones(len(xn))]), np.zeros(3), np.zeros(3), K, D)[1]
    Ji = Jq[:, 6:15].reshape(-1, 2, 9)
    cov = sigma ** 2 * np.einsum("nij,jk,nlk->nil", Ji, np.linalg.inv(S), Ji)
    return np.sqrt(np.linalg.eigvalsh(cov)[:, -1])


@pytest.mark.parametrize("camera", ["left", "right"])
def test_the_naive_number_is_larger_everywhere(sample, camera):
    res, size, obj, corners = sample
    rv, tv = np.asarray(res.rvecs), np.asarray(res.tvecs)
    K, D = np.asarray(res.K_left), np.asarray(res.dist_left)
    if camera == "right":
        K, D = np.asarray(res.K_right), np.asarray(res.dist_right)
        R = np.asarray(res.R)
        rv = np.array([cv2.Rodrigues(R @ cv2.Rodrigues(r)[0])[0].ravel() for r in rv])
        tv = tv @ R.T + np.asarray(res.T)
    r = np.stack([cv2.projectPoints(obj, a, b, K, D)[0].reshape(-1, 2) for a, b in zip(rv, tv)]) - corners[camera]
    sigma = np.sqrt(np.sum(r ** 2) / (r.size - 9 - 6 * len(rv)))      # the old figure's: per camera, per coordinate
    naive = _naive_worst(K, D, rv, tv, obj, corners[camera], _grid(*size), sigma)
    np.testing.assert_allclose(naive[4], NAIVE_CENTRE_PX[camera], rtol=0.02)
    # Larger everywhere, 3–6 times at the centre (issue 37); least so at the corners far from every board.
    assert np.all(naive > np.asarray(MRCAL_WORST_PX[camera]))
    assert naive[4] > 3 * MRCAL_WORST_PX[camera][4]


def _synthetic(rng):
    """A camera, 6 views of an 8 × 6 board (3 cm squares) at 35–50 cm, tilted, and their exact corners."""
    K = np.array([[520.0, 0, 318.0], [0, 515.0, 243.0], [0, 0, 1]])
    D = np.array([-0.25, 0.08, 1e-3, -5e-4, 0.0])
    gx, gy = np.meshgrid(np.arange(8), np.arange(6))
    obj = np.stack([gx.ravel() * 0.03, gy.ravel() * 0.03, 0.0 * gx.ravel()], -1)
    rv, tv = rng.normal(0, 0.35, (6, 3)), []
    for r in rv:
        t = np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.06, 0.06), rng.uniform(0.35, 0.5)])
        tv.append(t - cv2.Rodrigues(r)[0] @ obj.mean(0))
    tv = np.array(tv)
    uv = np.stack([cv2.projectPoints(obj, r, t, K, D)[0].reshape(-1, 2) for r, t in zip(rv, tv)])
    return K, D, obj, rv, tv, uv


def test_monte_carlo_spread_of_fixed_world_points(capsys):
    """200 re-calibrations from noisy corners (σ = 0.1 px, one batched call): the spread of the projections of
    points fixed in the boards' mean frame (1 m away along five rays) against the prediction at the truth."""
    rng = np.random.default_rng(0)
    K, D, obj, rv, tv, uv = _synthetic(rng)
    rng = np.random.default_rng(1)
    S, sigma = 200, 0.1
    px = np.concatenate([uv[None], uv[None] + sigma * rng.standard_normal((S,) + uv.shape)])
    res = calibrate_camera(obj, px, (640, 480))
    assert bool(np.all(np.asarray(res.converged)))
    q = np.array([[320.0, 240], [64, 48], [576, 432], [100, 400], [500, 100]])
    truth = jax.tree.map(lambda a: np.asarray(a)[0], res)     # the noise-free corners give the truth back
    pred = np.asarray(projection_uncertainty(truth, q, distance=1.0, pixel_sigma=sigma, covariance=True))
    # The empirical side in OpenCV's own projection: each ray's point at 1 m carried into every true board
    # frame, back through each solve's boards (their mean), and projected by that solve's camera.
    xn = cv2.undistortPoints(q.reshape(-1, 1, 2), K, D, criteria=(3, 50, 1e-14)).reshape(-1, 2)
    p = np.column_stack([xn, np.ones(len(q))])
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    p_board = [(p - t) @ cv2.Rodrigues(r)[0] for r, t in zip(rv, tv)]
    qs = []
    for s in range(1, S + 1):
        Rs = [cv2.Rodrigues(r)[0] for r in np.asarray(res.rvecs[s])]
        p_ref = np.mean([pb @ R.T + t for R, pb, t in zip(Rs, p_board, np.asarray(res.tvecs[s]))], 0)
        qs.append(cv2.projectPoints(p_ref, np.zeros(3), np.zeros(3), np.asarray(res.K[s]),
                                    np.asarray(res.dist[s]))[0].reshape(-1, 2))
    d = np.array(qs) - np.mean(qs, 0)
    emp = np.einsum("sni,snj->nij", d, d) / (S - 1)
    worst_emp, worst_pred = np.sqrt(np.linalg.eigvalsh(emp)[:, -1]), np.sqrt(np.linalg.eigvalsh(pred)[:, -1])
    np.testing.assert_allclose(worst_emp, worst_pred, rtol=0.15)
    np.testing.assert_allclose(np.asarray(jax.jit(U.worst_direction_stddev)(pred)), worst_pred, rtol=1e-12)


def test_gradients_match_finite_differences(sample):
    """jax.grad of the centre's σ with respect to the pixel and to fx of the left camera."""
    res, size = sample[:2]

    def f(q, fx):
        return projection_uncertainty(res._replace(K_left=jnp.asarray(res.K_left).at[0, 0].set(fx)), q)

    q0, fx0 = np.array([200.0, 150.0]), float(np.asarray(res.K_left)[0, 0])
    gq, gf = jax.grad(f, argnums=(0, 1))(q0, fx0)
    h = 1e-3                                   # the differences on the host: no eager program per step
    fd_q = [(float(f(q0 + h * e, fx0)) - float(f(q0 - h * e, fx0))) / (2 * h) for e in np.eye(2)]
    fd_f = (float(f(q0, fx0 + h)) - float(f(q0, fx0 - h))) / (2 * h)
    np.testing.assert_allclose(np.asarray(gq), np.asarray(fd_q), rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(float(gf), float(fd_f), rtol=1e-5)
    assert np.all(np.isfinite(np.asarray(jax.jit(jax.grad(U.worst_direction_stddev))(jnp.eye(2)))))


def test_the_calibration_files_carry_the_grid(sample, tmp_path):
    """calibration.yml/.json: projection_uncertainty {camera: {pixels (9, 2), stddev_px (9,)}} on the issue's
    grid, read back as written; the printed line gives the centre values of mrcal's table."""
    res, size = sample[:2]
    rec = stereo_record(res, size, [f"{i:02d}" for i in range(len(res.rvecs))])
    for path in (write_opencv_yaml(tmp_path / "c.yml", rec), write_opencv_json(tmp_path / "c.json", rec)):
        back = read_opencv_yaml(path)["projection_uncertainty"]
        for camera in ("left", "right"):
            np.testing.assert_array_equal(np.asarray(back[camera]["pixels"]), [
                [64, 48], [320, 48], [576, 48], [64, 240], [320, 240], [576, 240], [64, 432], [320, 432], [576, 432]])
            np.testing.assert_allclose(np.asarray(back[camera]["stddev_px"]), MRCAL_WORST_PX[camera], rtol=0.02)
    line = uncertainty_summary(res, size)
    assert "left 0.194 px at the centre" in line and "right 0.227 px at the centre" in line


@pytest.fixture
def kept_cache(tmp_path):
    """A persistent cache folder for camfit's kept programs (``call_traced_once``): the suite's own, or under
    CAMFIT_NO_CACHE=1 one of this test's for its duration."""
    from camfit import _compile_cache

    if _compile_cache.persistent_cache_dir() is not None:
        yield
        return
    jax.config.update("jax_compilation_cache_dir", str(tmp_path))
    try:
        yield
    finally:
        jax.config.update("jax_compilation_cache_dir", None)


def test_the_record_runs_kept_programs(sample, kept_cache):
    """The record's programs are kept as traced programs (``call_traced_once``, ``jax.export``), so that a later
    process neither traces nor compiles them: none fell back to a program traced in every process (as one whose
    output ``jax.export`` cannot serialize would)."""
    from camfit import _compile_cache

    res, size = sample[:2]
    U.uncertainty_record(res, size)
    ours = [(k[0], v) for k, v in _compile_cache._EXPORTS.items() if "uncertainty" in k[0]]
    plain = (U._once(U._joint_solution(False)), U._once(U._joint_covariances(False)))
    assert len(ours) >= 2 and not [k for k, v in ours if any(v is p for p in plain)]


def test_programs_started_before_the_fit_are_the_ones_run(sample, kept_cache):
    """``start_uncertainty_programs`` (which ``camfit calibrate`` starts beside its fit) makes, from the shapes
    alone, the very programs ``projection_uncertainty`` then runs: the call traces and compiles nothing, where
    without them it traces its two programs (this test's first half)."""
    import logging

    from camfit import _compile_cache

    res, size = sample[:2]
    q = np.array([[200.0, 150.0]])

    def counted():
        """(the left camera's worst-direction σ at q, the programs traced and compiled meanwhile)."""
        seen = []
        handler = logging.Handler(logging.DEBUG)
        handler.emit = lambda r: seen.append(r.getMessage())
        log = logging.getLogger("jax")      # jax_log_compiles' records reach it from each of jax's modules
        log.addHandler(handler)
        try:
            with jax.log_compiles(True):
                return float(np.asarray(projection_uncertainty(res, q))[0]), seen
        finally:
            log.removeHandler(handler)

    def forget():
        for k in [k for k in _compile_cache._EXPORTS if "uncertainty" in k[0]]:
            del _compile_cache._EXPORTS[k]

    forget()
    want, seen = counted()
    assert any(m.startswith("Finished tracing") for m in seen)
    forget()
    V, N = np.shape(res.observations[1])
    U.start_uncertainty_programs(False, V, N, "radtan5").join()
    got, seen = counted()
    assert seen == [] and got == want


def test_next_view_equals_refitting_with_the_view_added(sample):
    """A candidate's score (JᵀJ grown by its predicted corners, no fit) equals the mean uncertainty of the
    calibration re-fitted with that view's noise-free corners added, σ held; a board that leaves the image
    ranks last (no view)."""
    res, size, obj, corners = sample
    rv, tv = np.asarray(res.rvecs), np.asarray(res.tvecs)
    cand = (np.stack([rv[0], rv[3] + 0.3, rv[5]]), np.stack([tv[0] + [0.05, 0.0, 0.0], tv[3], tv[5] + [5.0, 0, 0]]))
    best = next_view(res, cand, n=3, image_size=size)
    assert np.isinf(best.mean_stddev_px[-1]) and best.mean_stddev_px[0] < best.current_px
    L2 = np.concatenate([corners["left"], best.corners[:1, 0]])
    R2 = np.concatenate([corners["right"], best.corners[:1, 1]])
    refit = calibrate_stereo(obj, L2, R2, size)
    sigma = float(res.rms_px) / np.sqrt(2.0)
    mean = np.mean([np.asarray(projection_uncertainty(refit, mean_grid_pixels(size), camera=c, pixel_sigma=sigma))
                    for c in ("left", "right")])
    np.testing.assert_allclose(best.mean_stddev_px[0], mean, rtol=1e-6)


def test_refuses_what_it_cannot_serve(sample):
    res, size = sample[:2]
    with pytest.raises(ValueError, match="`camera`"):
        projection_uncertainty(res, [[1.0, 2.0]], camera="middle")
    with pytest.raises(ValueError, match="`pixels`"):
        projection_uncertainty(res, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="observations"):
        projection_uncertainty(res._replace(observations=None), [[1.0, 2.0]])


# --- RigCalibration (calibrate_rig): any number of cameras, any model of RIG_MODELS --------------------------


def test_a_two_camera_rig_equals_the_stereo_path(sample):
    """calibrate_rig on the shipped sample's pairs (the shapes of tests/calib/test_rig.py: one compiled program)
    reaches calibrate_stereo's optimum: the same uncertainty, both cameras, at infinity and at 2 m, to 1e-6; by
    name or index."""
    from camfit.calib import calibrate_rig

    res, size, obj, corners = sample
    rig = calibrate_rig(obj, np.stack([corners["left"], corners["right"]]), None, size,
                        camera_names=("left", "right"))
    q = _grid(*size)
    for camera in ("left", "right"):
        for distance in (None, 2.0):
            want = np.asarray(projection_uncertainty(res, q, camera=camera, distance=distance, covariance=True))
            got = np.asarray(projection_uncertainty(rig, q, camera=camera, distance=distance, covariance=True))
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6 * np.abs(want).max())
    np.testing.assert_allclose(np.asarray(projection_uncertainty(rig, q, camera=1)),
                               np.asarray(projection_uncertainty(res, q, camera="right")), rtol=1e-6)
    with pytest.raises(ValueError, match="`camera`"):
        projection_uncertainty(rig, q, camera="top")
    with pytest.raises(ValueError, match="observations"):
        projection_uncertainty(rig._replace(observations=None), q)


def test_a_fisheye_camera_equals_the_dense_computation():
    """A fisheye camera (calibrate_rig's one-camera fit, as calibrate_camera(distortion="fisheye") runs it, the
    skew held; the shapes of tests/calib/test_wide_calibration.py) against σ²·G·(JᵀJ)⁻¹·Gᵀ formed densely: J of
    every residual and G of the query by jax.jacfwd through camera.project_model, over the free intrinsics and
    every board pose, to 1e-6."""
    from camfit.calib import calibrate_rig
    from camfit.camera._models import project_model, unproject_model
    from camfit.geometry._rotvec import rotvec_to_matrix

    rng = np.random.default_rng(1)
    board = np.stack([*np.meshgrid(np.arange(7) * 0.04, np.arange(5) * 0.04), np.zeros((5, 7))], -1).reshape(-1, 3)
    K = np.array([[230.0, 0, 322], [0, 231, 238], [0, 0, 1]])
    D = np.array([0.02, -0.01, 0.003, -0.001])
    views = []
    for _ in range(8):
        ang, az = np.radians(rng.uniform(0, 50)), rng.uniform(0, 2 * np.pi)
        d = np.array([np.sin(ang) * np.cos(az), np.sin(ang) * np.sin(az), np.cos(ang)])
        R = cv2.Rodrigues(rng.normal(size=3) * 0.4)[0]
        t = d * rng.uniform(0.3, 0.5) - R @ board.mean(0)
        views.append(cv2.fisheye.projectPoints(board[None], cv2.Rodrigues(R)[0], t, K, D)[0][0])
    img = np.array(views) + np.random.default_rng(101).normal(scale=0.3, size=(8, len(board), 2))
    rig = calibrate_rig(board, img[None], None, (640, 480), distortion="fisheye", fix=("alpha",))
    assert rig.converged
    cam = rig.cameras["cam0"]
    intr0 = jnp.asarray(np.r_[cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2], cam.dist])
    free = np.arange(8)                                               # alpha (the 9th) held
    Rv0, tv0 = jax.jit(rotvec_to_matrix)(jnp.asarray(rig.rvecs)), jnp.asarray(rig.tvecs)
    X = jnp.asarray(board)

    def unpack(theta):
        intr = intr0.at[free].add(theta[:8])
        d = theta[8:].reshape(-1, 6)
        return intr, rotvec_to_matrix(d[:, :3]) @ Rv0, tv0 + d[:, 3:]

    def residuals(theta):
        intr, Rv, tv = unpack(theta)
        p = jnp.einsum("vij,nj->vni", Rv, X) + tv[:, None]
        return (project_model("fisheye", intr, p).pixels - img).ravel()

    # The dense side jitted, each a program of its own (not hundreds of eager ones).
    theta0 = jnp.zeros(8 + 6 * 8)
    J = jax.jit(jax.jacfwd(residuals))(theta0)
    sigma = rig.rms_px / np.sqrt(2.0)
    C = jax.jit(lambda J: sigma ** 2 * jnp.linalg.inv(J.T @ J))(J)
    q = np.array([[322.0, 238], [64, 48], [576, 432], [100, 400], [500, 100]])
    rays = jax.jit(lambda q: unproject_model("fisheye", intr0, q).rays)(jnp.asarray(q))
    for distance in (None, 1.0):
        def query(theta, ray):
            intr, Rv, tv = unpack(theta)
            if distance is None:                                       # a direction: the rotations alone
                p = jnp.mean(jnp.einsum("vij,vkj,k->vi", Rv, Rv0, ray), 0)
            else:
                p_v = jnp.einsum("vji,vj->vi", Rv0, distance * ray - tv0)
                p = jnp.mean(jnp.einsum("vij,vj->vi", Rv, p_v) + tv, 0)
            return project_model("fisheye", intr, p).pixels

        def dense(rays, C):
            G = jax.vmap(lambda r: jax.jacfwd(query)(theta0, r))(rays)
            return jnp.einsum("nip,pq,njq->nij", G, C, G)

        want = np.asarray(jax.jit(dense)(rays, C))
        got = np.asarray(projection_uncertainty(rig, q, distance=distance, covariance=True))
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6 * np.abs(want).max())
    # The public call's result (a WideCameraCalibration, the same fit inside) gives the same answer.
    from camfit.calib import calibrate_camera

    wide = calibrate_camera(board, img, (640, 480), distortion="fisheye")
    np.testing.assert_allclose(np.asarray(projection_uncertainty(wide, q, distance=1.0, covariance=True)), want,
                               rtol=1e-6, atol=1e-6 * np.abs(want).max())


def test_an_undetermined_covariance_is_nan_not_zero(tmp_path):
    """A covariance with no Cholesky factor (NaN, as a fit whose coefficients the views leave undetermined gives)
    is reported NaN, not 0 px (rational8 on OpenCV's sample once printed "0.000 px"); the figure says so in its
    panel and still draws the determined camera."""
    from camfit.calib._figures import uncertainty_figure

    cov = np.array([np.full((2, 2), np.nan), [[4.0, 0.0], [0.0, 1.0]], np.zeros((2, 2))])
    np.testing.assert_array_equal(np.asarray(jax.jit(U.worst_direction_stddev)(cov)), [np.nan, 2.0, 0.0])
    u, v = np.linspace(0, 639, 4), np.linspace(0, 479, 3)
    good = U.UncertaintyMap(np.zeros((9, 2)), np.full(9, 0.2), u, v, np.full((3, 4), 0.2) + u / 1000,
                            np.array([[100.0, 100], [500, 100], [300, 400]]), np.ones((3, 4), bool))
    bad = good._replace(grid_stddev=np.full(9, np.nan), stddev=np.full((3, 4), np.nan))
    path = uncertainty_figure({"left": bad, "right": good}, 0.1, 640, 480, str(tmp_path / "u.png"))
    assert (tmp_path / "u.png").stat().st_size > 10_000 and path.endswith("u.png")
