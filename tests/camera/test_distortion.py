"""OpenCV's lens distortion (camfit.camera._distortion) against OpenCV itself, computed in the same run.

References: cv2.projectPoints (values and its analytic Jacobian), cv2.undistortPoints
(with converged criteria, and its default 5 iterations), analytic fold radii of the
radial model, dense numerical sampling, finite differences, and jax.test_util.check_grads.
"""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from camfit.camera._distortion import (
    DIST_FIELDS,
    DIST_MODELS,
    dist_to_8,
    distort_normalized,
    max_normalized_radius,
    normalized_to_pixels,
    pixels_to_normalized,
    project_opencv,
    radial_monotonic_limit,
    radial_monotonic_over_image,
    undistort_normalized,
    undistort_pixels,
)

N_CAMS, N_PTS = 200, 50
CONVERGED = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-15)


def random_dist(rng, n, size):
    """Realistic coefficients in OpenCV's order, ``size`` of them (4, 5 or 8)."""
    d = np.zeros((n, 8))
    d[:, 0] = rng.uniform(-0.4, 0.4, n)
    d[:, 1] = rng.uniform(-0.2, 0.2, n)
    d[:, 2:4] = rng.uniform(-0.01, 0.01, (n, 2))
    d[:, 4] = rng.uniform(-0.1, 0.1, n)
    d[:, 5:8] = rng.uniform(-0.05, 0.05, (n, 3))
    return d[:, :size]


def random_K(rng, n):
    K = np.zeros((n, 3, 3))
    K[:, 0, 0] = rng.uniform(300, 1500, n)
    K[:, 1, 1] = K[:, 0, 0] * rng.uniform(0.9, 1.1, n)
    K[:, 0, 2] = rng.uniform(280, 360, n)
    K[:, 1, 2] = rng.uniform(200, 280, n)
    K[:, 2, 2] = 1
    return K


def valid_radius(d, cap=1.0):
    """Undistorted radius inside which the radial slope stays above 0.2 (the documented margin)."""
    return np.minimum(radial_monotonic_limit(d, min_slope=0.2).r_limit, cap)


def points_in_disc(rng, radius, n):
    radius = np.asarray(radius)
    ang = rng.uniform(0, 2 * np.pi, radius.shape + (n,))
    rr = radius[..., None] * np.sqrt(rng.uniform(0, 1, radius.shape + (n,)))
    return np.stack([rr * np.cos(ang), rr * np.sin(ang)], -1)


# ---------------------------------------------------------------------------
# Forward model: parity with cv2.projectPoints


@pytest.mark.parametrize("size", [4, 5, 8])
def test_project_matches_cv2_projectPoints(size):
    rng = np.random.default_rng(size)
    K = random_K(rng, N_CAMS)
    dist = random_dist(rng, N_CAMS, size)
    rvec = rng.normal(size=(N_CAMS, 3)) * rng.uniform(0, 1, (N_CAMS, 1))
    tvec = rng.normal(size=(N_CAMS, 3))
    # Points in the camera frame inside the valid disc (a few behind the camera,
    # which OpenCV projects through the centre too), mapped back to the world.
    xy = points_in_disc(rng, valid_radius(dist), N_PTS)
    z = rng.uniform(0.5, 10, (N_CAMS, N_PTS))
    z[:, :3] *= -1
    X_cam = np.concatenate([xy * z[..., None], z[..., None]], -1)
    R = np.stack([cv2.Rodrigues(r)[0] for r in rvec])
    X_world = np.einsum("cji,cpj->cpi", R, X_cam - tvec[:, None])
    want = np.stack([cv2.projectPoints(X_world[c], rvec[c], tvec[c], K[c], dist[c])[0][:, 0] for c in range(N_CAMS)])
    got = np.asarray(project_opencv(X_world, K[:, None], dist[:, None], rvec[:, None], tvec[:, None]))
    assert got.shape == (N_CAMS, N_PTS, 2)
    assert np.max(np.abs(got - want)) <= 1e-9
    # The same through the camera-frame entry point.
    got_cam = np.asarray(project_opencv(X_cam, K[:, None], dist[:, None]))
    assert np.max(np.abs(got_cam - want)) <= 1e-9


def test_distort_normalized_is_projectPoints_with_identity_camera():
    rng = np.random.default_rng(1)
    dist = random_dist(rng, 1, 8)[0]
    xy = points_in_disc(rng, valid_radius(dist[None])[0], 300)
    X = np.concatenate([xy, np.ones((300, 1))], -1)
    want = cv2.projectPoints(X, np.zeros(3), np.zeros(3), np.eye(3), dist)[0][:, 0]
    assert np.max(np.abs(np.asarray(distort_normalized(xy, dist)) - want)) <= 1e-14


@jax.jit
def _flat_jacobian(params, X):
    def f(p):
        rv, tv, fx, fy, cx, cy, d = p[:3], p[3:6], *p[6:10], p[10:]
        z, o = jnp.zeros_like(fx), jnp.ones_like(fx)
        Km = jnp.stack([jnp.stack([fx, z, cx]), jnp.stack([z, fy, cy]), jnp.stack([z, z, o])])
        return project_opencv(X, Km, d, rv, tv).reshape(-1)

    return jax.jacfwd(f)(params)


def test_jacobian_matches_cv2_projectPoints_jacobian():
    # OpenCV's analytic Jacobian: columns rvec(3), tvec(3), fx fy, cx cy, dist(8).
    rng = np.random.default_rng(2)
    for _ in range(10):
        K = random_K(rng, 1)[0]
        dist = random_dist(rng, 1, 8)[0]
        rvec, tvec = rng.normal(size=3), rng.normal(size=3) * 0.3
        X = np.concatenate([rng.uniform(-1, 1, (20, 2)), np.ones((20, 1))], -1) * rng.uniform(2, 6, (20, 1))
        X = X - tvec  # keep points in front whatever the rotation: X_cam ≈ R(X_world) + t
        X = np.einsum("ji,pj->pi", cv2.Rodrigues(rvec)[0], X)
        _, J_cv = cv2.projectPoints(X, rvec, tvec, K, dist)

        p0 = np.concatenate([rvec, tvec, [K[0, 0], K[1, 1], K[0, 2], K[1, 2]], dist])
        J = np.asarray(_flat_jacobian(jnp.asarray(p0), jnp.asarray(X)))
        assert J.shape == J_cv.shape == (40, 18)
        assert np.max(np.abs(J - J_cv)) <= 1e-8 * max(1.0, np.max(np.abs(J_cv)))


def test_distortion_derivative_in_both_modes_and_second_order():
    """The written-out derivative of the distortion (its custom JVP) in forward mode, in reverse mode (its
    transpose) and to second order, against central finite differences of the model, 8 coefficients."""
    rng = np.random.default_rng(21)
    dist = jnp.asarray(random_dist(rng, 1, 8)[0])
    xy = jnp.asarray(points_in_disc(rng, valid_radius(dist[None])[0], 7))
    f = lambda a, k: distort_normalized(a, k)  # noqa: E731
    Jf = jax.jacfwd(f, argnums=(0, 1))(xy, dist)
    Jr = jax.jacrev(f, argnums=(0, 1))(xy, dist)
    h = 1e-6
    for arg, (jf, jr) in enumerate(zip(Jf, Jr)):
        x0 = (xy, dist)[arg]
        for i in np.ndindex(x0.shape):
            e = jnp.zeros(x0.shape).at[i].set(h)
            args_p = [xy, dist]
            args_m = [xy, dist]
            args_p[arg], args_m[arg] = x0 + e, x0 - e
            fd = (f(*args_p) - f(*args_m)) / (2 * h)
            np.testing.assert_allclose(jf[(...,) + i], fd, atol=1e-8)
        np.testing.assert_allclose(jr, jf, rtol=1e-13, atol=1e-15)
    # Second order: the Hessian of a scalar through the JVP against finite differences of its gradient.
    s = lambda k: jnp.sum(f(xy, k) ** 2)  # noqa: E731
    H = jax.hessian(s)(dist)
    g = jax.grad(s)
    fdH = np.stack([(g(dist.at[j].add(h)) - g(dist.at[j].add(-h))) / (2 * h) for j in range(8)])
    np.testing.assert_allclose(H, fdH, rtol=1e-5, atol=1e-6 * float(np.max(np.abs(fdH))))


def test_skew_is_applied_as_K_times_distorted_point():
    # OpenCV ignores K[0,1]; camfit applies it: u = K·(x', y', 1) with (x', y') from OpenCV.
    rng = np.random.default_rng(3)
    dist = random_dist(rng, 1, 5)[0]
    K = np.array([[700.0, 12.5, 330.0], [0, 690.0, 250.0], [0, 0, 1]])
    X = np.concatenate([rng.uniform(-0.6, 0.6, (40, 2)), np.ones((40, 1))], -1) * 3
    xd = cv2.projectPoints(X, np.zeros(3), np.zeros(3), np.eye(3), dist)[0][:, 0]
    want = (K @ np.concatenate([xd, np.ones((40, 1))], -1).T).T[:, :2]
    got = np.asarray(project_opencv(X, K, dist))
    assert np.max(np.abs(got - want)) <= 1e-9
    back = np.asarray(pixels_to_normalized(normalized_to_pixels(xd, K), K))
    assert np.max(np.abs(back - xd)) <= 1e-14


# ---------------------------------------------------------------------------
# Undistortion: parity with cv2.undistortPoints, round trips, the bound


@pytest.mark.parametrize("size", [4, 5, 8])
def test_undistort_pixels_matches_converged_cv2_undistortPoints(size):
    rng = np.random.default_rng(10 + size)
    n_cams = 60
    K = random_K(rng, n_cams)
    dist = random_dist(rng, n_cams, size)
    xy_true = points_in_disc(rng, valid_radius(dist), N_PTS)
    pix = np.asarray(project_opencv(np.concatenate([xy_true, np.ones(xy_true.shape[:-1] + (1,))], -1),
                                    K[:, None], dist[:, None]))
    ours = undistort_pixels(pix, K[:, None], dist[:, None], P=K[:, None])
    assert bool(np.all(ours.converged)) and float(np.max(ours.residual)) <= 1e-9
    true_px = np.asarray(normalized_to_pixels(xy_true, K[:, None]))
    assert np.max(np.abs(np.asarray(ours.points) - true_px)) <= 1e-9
    cv_out = np.stack([cv2.undistortPoints(pix[c][:, None], K[c], dist[c], P=K[c], criteria=CONVERGED)[:, 0]
                       for c in range(n_cams)])
    # OpenCV's fixed point does not converge everywhere; compare where it did (its
    # own answer re-projects onto the input), and require that to be almost all.
    cv_norm = np.asarray(pixels_to_normalized(cv_out, K[:, None]))
    cv_reproj = np.asarray(project_opencv(np.concatenate([cv_norm, np.ones(cv_norm.shape[:-1] + (1,))], -1),
                                          K[:, None], dist[:, None]))
    ok = np.linalg.norm(cv_reproj - pix, axis=-1) <= 1e-9
    assert ok.mean() >= 0.95
    assert np.max(np.abs(np.asarray(ours.points) - cv_out)[ok]) <= 1e-6


def test_undistort_pixels_normalised_output_and_R_P_match_cv2():
    rng = np.random.default_rng(20)
    K = random_K(rng, 1)[0]
    dist = random_dist(rng, 1, 8)[0]
    pix = rng.uniform([0, 0], [640, 480], (200, 2))
    cv_norm = cv2.undistortPoints(pix[:, None], K, dist, criteria=CONVERGED)[:, 0]
    ours = undistort_pixels(pix, K, dist)
    assert np.max(np.abs(np.asarray(ours.points) - cv_norm)) <= 1e-9
    R = cv2.Rodrigues(np.array([0.05, -0.03, 0.02]))[0]
    P = np.array([[650.0, 0, 300, -40.0], [0, 650.0, 240, 0], [0, 0, 1, 0]])
    cv_rp = cv2.undistortPoints(pix[:, None], K, dist, R=R, P=P, criteria=CONVERGED)[:, 0]
    ours_rp = undistort_pixels(pix, K, dist, R=R, P=P)
    assert np.max(np.abs(np.asarray(ours_rp.points) - cv_rp)) <= 1e-6


def test_fixed_point_method_reproduces_cv2_default():
    rng = np.random.default_rng(21)
    K = random_K(rng, 1)[0]
    for size in (4, 5, 8):
        dist = random_dist(rng, 1, size)[0]
        pix = rng.uniform([0, 0], [640, 480], (300, 2))
        cv_default = cv2.undistortPoints(pix[:, None], K, dist)[:, 0]
        ours = undistort_pixels(pix, K, dist, method="fixed_point")
        assert np.max(np.abs(np.asarray(ours.points) - cv_default)) <= 1e-12


@pytest.mark.parametrize("size", [4, 5, 8])
def test_round_trips_inside_the_valid_region(size):
    rng = np.random.default_rng(30 + size)
    dist = random_dist(rng, 100, size)[:, None]
    x = points_in_disc(rng, valid_radius(dist[:, 0]), 40)
    xd = distort_normalized(x, dist)
    back = undistort_normalized(xd, dist)
    assert np.max(np.abs(np.asarray(back.points) - x)) <= 1e-12
    # distort ∘ undistort on distorted points: inside the image of the valid disc,
    # which holds the disc of radius min |distort(boundary)|.
    ang = np.linspace(0, 2 * np.pi, 721)
    rim = valid_radius(dist[:, 0])[:, None, None] * np.stack([np.cos(ang), np.sin(ang)], -1)
    rd_min = np.min(np.linalg.norm(np.asarray(distort_normalized(rim, dist)), axis=-1), -1)
    xd2 = points_in_disc(rng, rd_min, 40)
    und = undistort_normalized(xd2, dist)
    assert bool(np.all(und.converged))
    assert np.max(np.abs(np.asarray(distort_normalized(und.points, dist)) - xd2)) <= 1e-12


def test_documented_convergence_bound():
    # The bound stated in undistort_normalized's docstring, on a fresh sample.
    rng = np.random.default_rng(40)
    dist = random_dist(rng, 300, 8)[:, None]
    x = points_in_disc(rng, valid_radius(dist[:, 0], 1.0), 40)
    xd = distort_normalized(x, dist)
    res8 = undistort_normalized(xd, dist, iterations=8)
    assert float(np.max(res8.residual)) <= 1e-14
    x = points_in_disc(rng, valid_radius(dist[:, 0], 1.5), 40)
    xd = np.asarray(distort_normalized(x, dist))
    keep = np.linalg.norm(xd, axis=-1) <= 2
    res = undistort_normalized(xd, dist)
    assert keep.mean() > 0.8
    assert float(np.max(np.asarray(res.residual)[keep])) <= 1e-14
    assert np.max(np.abs(np.asarray(res.points) - x)[keep]) <= 1e-12


def test_newton_beats_opencv_iteration_on_strong_distortion():
    # Barrel k1 = -0.4, k2 = 0.05 near the image edge: OpenCV's 5 default steps are
    # visibly off, Newton is exact.
    dist = np.array([-0.4, 0.05, 0.0, 0.0, 0.0])
    x = np.array([[0.7, 0.5], [0.0, 0.8]])
    xd = distort_normalized(x, dist)
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    pix = np.asarray(normalized_to_pixels(xd, K))
    cv5 = cv2.undistortPoints(pix[:, None], K, dist)[:, 0]
    assert np.max(np.abs(cv5 - x)) * 800 > 0.1
    assert np.max(np.abs(np.asarray(undistort_normalized(xd, dist).points) - x)) <= 1e-14


def test_converged_flag_is_false_beyond_the_fold():
    # k1 = -0.3 alone: g(r) = r - 0.3 r³ peaks at r = sqrt(1/0.9), g = 0.7027...: a
    # distorted radius above that has no preimage.
    dist = np.array([-0.3, 0.0, 0.0, 0.0])
    rd_fold = np.sqrt(1 / 0.9) * (1 - 0.3 / 0.9)
    xd = np.array([[0.5 * rd_fold, 0.0], [0.0, 0.95 * rd_fold], [0.8, 0.0], [0.6, 0.6]])
    und = undistort_normalized(xd, dist)
    assert list(np.asarray(und.converged)) == [True, True, False, False]
    assert float(und.residual[2]) > 1e-3


def test_float32_is_kept_and_accurate():
    rng = np.random.default_rng(50)
    dist = random_dist(rng, 1, 8)[0].astype(np.float32)
    x = points_in_disc(rng, 0.8 * valid_radius(dist[None].astype(np.float64))[0], 100).astype(np.float32)
    xd = distort_normalized(x, dist)
    und = undistort_normalized(xd, dist)
    assert xd.dtype == jnp.float32 and und.points.dtype == jnp.float32
    assert np.max(np.abs(np.asarray(und.points) - x)) <= 2e-6
    assert bool(np.all(und.converged))


def test_broadcasting_matches_per_element_loop():
    rng = np.random.default_rng(60)
    dist = random_dist(rng, 3, 5).reshape(3, 1, 5)
    x = rng.uniform(-0.5, 0.5, (3, 4, 2))
    out = np.asarray(distort_normalized(x, dist))
    assert out.shape == (3, 4, 2)
    for i in range(3):
        for j in range(4):
            assert np.allclose(out[i, j], np.asarray(distort_normalized(x[i, j], dist[i, 0])), rtol=0, atol=1e-15)
    und = undistort_normalized(out, dist)
    assert und.points.shape == (3, 4, 2) and und.residual.shape == (3, 4) and und.converged.shape == (3, 4)


# ---------------------------------------------------------------------------
# The radial monotonicity check


@pytest.mark.parametrize("k1", [-0.05, -0.3, -0.8])
def test_fold_radius_of_k1_alone_is_analytic(k1):
    res = radial_monotonic_limit(np.array([k1, 0, 0, 0, 0]))
    r = np.sqrt(-1 / (3 * k1))
    assert abs(float(res.r_limit) - r) <= 1e-12 * r
    assert abs(float(res.rd_limit) - r * (1 + k1 * r * r)) <= 1e-12
    assert not bool(res.monotonic)
    assert bool(radial_monotonic_limit(np.array([k1, 0, 0, 0]), r_max=0.99 * r).monotonic)
    # With a slope margin m: 1 + 3 k1 r² = m.
    m = 0.2
    res_m = radial_monotonic_limit(np.array([k1, 0, 0, 0]), min_slope=m)
    assert abs(float(res_m.r_limit) - np.sqrt((m - 1) / (3 * k1))) <= 1e-12


def test_pole_of_rational_model_is_reported():
    # k4 < 0 alone: g = r / (1 + k4 r²) rises monotonically to a pole at r = sqrt(-1/k4).
    res = radial_monotonic_limit(np.array([0, 0, 0, 0, 0, -0.25, 0, 0]))
    assert abs(float(res.r_limit) - 2.0) <= 1e-12 and np.isinf(res.rd_limit)


def test_benign_lens_is_monotonic_everywhere():
    for d in ([0.1, 0.02, 0.001, -0.001, 0.003], [0.0, 0.0, 0.0, 0.0], [0.2, 0.0, 0, 0, 0.0, 0.1, 0.0, 0.0]):
        res = radial_monotonic_limit(np.array(d))
        assert np.isinf(res.r_limit) and bool(res.monotonic)


def test_fold_radius_matches_dense_sampling():
    rng = np.random.default_rng(70)
    dist = random_dist(rng, 40, 8)
    dist[:, 0] = rng.uniform(-0.4, -0.1, 40)  # barrel: a fold within r < 2 for most
    res = radial_monotonic_limit(dist)
    r = np.linspace(0, 3, 300001)
    for d, r_lim in zip(dist, res.r_limit):
        s = r * r
        num = 1 + s * (d[0] + s * (d[1] + s * d[4]))
        den = 1 + s * (d[5] + s * (d[6] + s * d[7]))
        g = r * num / den
        bad = (np.diff(g) <= 0) | (den[1:] <= 0)
        first = r[1:][bad][0] if bad.any() else np.inf
        if np.isinf(first):
            assert r_lim > 3
        else:
            assert abs(r_lim - first) <= 2e-5


def test_max_normalized_radius_matches_cv2_and_over_image_check():
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    corners = np.array([[-0.5, -0.5], [639.5, -0.5], [-0.5, 479.5], [639.5, 479.5]])
    want = np.max(np.linalg.norm(cv2.undistortPoints(corners[:, None], K, None)[:, 0], axis=-1))
    assert abs(float(max_normalized_radius(K, (640, 480))) - want) <= 1e-14
    # Barrel k1 = -0.4: fold at distorted radius sqrt(1/1.2)·(2/3) = 0.6086 < 0.8 (image corner).
    strong = radial_monotonic_over_image(np.array([-0.4, 0, 0, 0]), K, (640, 480))
    assert not bool(strong.monotonic) and abs(float(strong.r_max) - 0.8) <= 1e-12
    mild = radial_monotonic_over_image(np.array([-0.1, 0, 0, 0]), K, (640, 480))
    assert bool(mild.monotonic)
    batched = radial_monotonic_over_image(np.array([[-0.4, 0, 0, 0], [-0.1, 0, 0, 0]]), K, (640, 480))
    assert list(batched.monotonic) == [False, True]


# ---------------------------------------------------------------------------
# Gradients


def _K(kparams):
    fx, fy, cx, cy = kparams
    z, o = jnp.zeros_like(fx), jnp.ones_like(fx)
    return jnp.stack([jnp.stack([fx, z, cx]), jnp.stack([z, fy, cy]), jnp.stack([z, z, o])])


@jax.jit
def _chain(points, kparams, dist, rvec, tvec):
    return project_opencv(points, _K(kparams), dist, rvec, tvec)


@jax.jit
def _undistort_norm(xd, dist):
    return undistort_normalized(xd, dist).points


@jax.jit
def _undistort_px(pix, dist, kparams):
    K = _K(kparams)
    return undistort_pixels(pix, K, dist, P=K).points


def test_check_grads_through_distorted_projection():
    rng = np.random.default_rng(80)
    dist = jnp.asarray(random_dist(rng, 1, 8)[0])
    pts = jnp.asarray(np.concatenate([rng.uniform(-1, 1, (6, 2)), rng.uniform(3, 5, (6, 1))], -1))
    args = (pts, jnp.array([700.0, 690.0, 320.0, 240.0]), dist, jnp.array([0.1, -0.2, 0.05]), jnp.array([0.1, 0.0, 0.2]))
    # One flat parameter vector (points, fx fy cx cy, dist, rvec, tvec): fewer compilations.
    cuts = np.cumsum([a.size for a in args])[:-1]

    @jax.jit
    def flat_chain(theta):
        parts = jnp.split(theta, cuts)
        return _chain(*(p.reshape(a.shape) for p, a in zip(parts, args)))

    check_grads(flat_chain, (jnp.concatenate([a.reshape(-1) for a in args]),), order=2, modes=("fwd", "rev"),
                atol=1e-5, rtol=1e-5)


def test_check_grads_through_undistortion():
    rng = np.random.default_rng(81)
    dist = jnp.asarray(random_dist(rng, 1, 8)[0])
    xd = jnp.asarray(rng.uniform(-0.5, 0.5, (5, 2)))
    check_grads(_undistort_norm, (xd, dist), order=2, modes=("fwd", "rev"))


def test_undistort_pixels_jacobian_is_K_Jinv_Kinv():
    # With P = K: out = K·undistort(K⁻¹·pix), so d out/d pix = A·J⁻¹·A⁻¹ with A = K[:2, :2]
    # and J the distortion's Jacobian at the answer (from distort_normalized).
    rng = np.random.default_rng(83)
    dist = jnp.asarray(random_dist(rng, 1, 8)[0])
    kp = jnp.array([700.0, 690.0, 320.0, 240.0])
    pix = jnp.asarray(rng.uniform([0, 0], [640, 480], (3, 2)))
    G = np.asarray(jax.jit(jax.jacfwd(_undistort_px))(pix, dist, kp))  # (3, 2, 3, 2)
    A = np.asarray(_K(kp))[:2, :2]
    x = np.asarray(undistort_pixels(pix, _K(kp), dist).points)
    for i in range(3):
        J = np.asarray(jax.jacfwd(distort_normalized)(x[i], dist))
        assert np.max(np.abs(G[i, :, i, :] - A @ np.linalg.inv(J) @ np.linalg.inv(A))) <= 1e-12
        assert np.all(G[i, :, (i + 1) % 3, :] == 0)


def test_undistort_gradient_is_inverse_jacobian_and_finite_differences():
    rng = np.random.default_rng(82)
    dist = random_dist(rng, 1, 8)[0]
    x = np.array([0.4, -0.3])
    xd = np.asarray(distort_normalized(x, dist))
    J_dist = np.asarray(jax.jacfwd(distort_normalized)(x, dist))
    J_und, G = jax.jit(jax.jacrev(_undistort_norm, argnums=(0, 1)))(xd, dist)
    assert np.max(np.abs(np.asarray(J_und) - np.linalg.inv(J_dist))) <= 1e-12
    # d x / d dist by central differences of the converged inverse (one batched call).
    h = 1e-6
    shifted = undistort_normalized(np.broadcast_to(xd, (16, 2)), np.concatenate([dist + h * np.eye(8), dist - h * np.eye(8)]))
    fd = ((np.asarray(shifted.points[:8]) - np.asarray(shifted.points[8:])) / (2 * h)).T
    assert np.max(np.abs(np.asarray(G) - fd)) <= 1e-8


def test_no_nan_at_the_centre():
    zero = jnp.zeros((1, 2))
    d = jnp.array([-0.3, 0.1, 0.01, -0.01, 0.02, 0.01, 0.0, 0.0])
    J = jax.jit(jax.jacfwd(distort_normalized, argnums=(0, 1)))(zero[0], d)
    assert np.array_equal(np.asarray(J[0]), np.eye(2))
    H = jax.jit(jax.hessian(lambda a, k: jnp.sum(distort_normalized(a, k)), argnums=(0, 1)))(zero[0], d)
    und = undistort_normalized(zero, d)
    assert float(jnp.max(jnp.abs(und.points))) == 0.0 and bool(und.converged[0])
    g = jax.jit(jax.grad(lambda a, k: jnp.sum(_undistort_norm(a, k) ** 2 + _undistort_norm(a, k)), argnums=(0, 1)))
    Gu = g(zero, d)
    assert np.array_equal(np.asarray(Gu[0]), np.ones((1, 2)))  # d/dx (x² + x) at 0 with dx/dx_d = I
    # A point on the optical axis and a point at z = 0 (read as 1/z = 1, as OpenCV does).
    Jp = jax.jit(jax.jacrev(_chain, argnums=(0, 1, 2, 3, 4)))(
        jnp.array([[0.0, 0.0, 2.0], [0.3, 0.2, 0.0]]), jnp.array([700.0, 690.0, 320.0, 240.0]), d, jnp.zeros(3), jnp.zeros(3))
    for tree in (J, H, Gu, Jp):
        for leaf in jax.tree_util.tree_leaves(tree):
            assert bool(jnp.all(jnp.isfinite(leaf)))


# ---------------------------------------------------------------------------
# Input errors and tables


@pytest.mark.parametrize("n", [0, 1, 3, 6, 7, 9, 13, 15])
def test_wrong_dist_length_names_dist(n):
    with pytest.raises(ValueError, match="`dist`"):
        distort_normalized(np.zeros(2), np.zeros(n))
    with pytest.raises(ValueError, match="`dist`"):
        undistort_normalized(np.zeros(2), np.zeros(n))
    with pytest.raises(ValueError, match="`dist`"):
        project_opencv(np.ones(3), np.eye(3), np.zeros(n))
    with pytest.raises(ValueError, match="`dist`"):
        undistort_pixels(np.ones(2), np.eye(3), np.zeros(n))
    with pytest.raises(ValueError, match="`dist`"):
        radial_monotonic_limit(np.zeros(n))


def test_other_bad_inputs():
    with pytest.raises(ValueError, match="`xy`"):
        distort_normalized(np.zeros(3), np.zeros(5))
    with pytest.raises(ValueError, match="`method`"):
        undistort_normalized(np.zeros(2), np.zeros(5), method="secant")
    with pytest.raises(ValueError, match="`iterations`"):
        undistort_normalized(np.zeros(2), np.zeros(5), iterations=-1)
    with pytest.raises(ValueError, match="`tvec`"):
        project_opencv(np.ones(3), np.eye(3), None, rvec=np.zeros(3))
    with pytest.raises(ValueError, match="`K`"):
        project_opencv(np.ones(3), np.ones((3, 3)), None)
    with pytest.raises(ValueError, match="`min_slope`"):
        radial_monotonic_limit(np.zeros(4), min_slope=1.0)


def test_coefficient_tables_follow_opencv_order():
    assert DIST_FIELDS == ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
    assert DIST_MODELS["radtan5"] == DIST_FIELDS[:5] and DIST_MODELS["none"] == ()
    assert np.array_equal(np.asarray(dist_to_8(np.arange(1.0, 5.0))), [1, 2, 3, 4, 0, 0, 0, 0])
