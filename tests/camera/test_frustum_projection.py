"""Projection (3.39)-(3.49), the chain (3.41)/(3.51), stereo (3.50)-(3.52), and frustum <-> fov <-> K.

References: the chapter's matrices and stated values (z = n and z = f kept by
(3.46), the box corners mapped to (+-1, +-1, +-1) by (3.47), pixel centres of
(3.49), the left eye at -t/2), OpenXR's angle definitions (atan of the near-plane
window over |n|), and the pinhole formulas of OpenCV's camera matrix.
"""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camfit

FR = np.array([-0.3, 0.5, -0.2, 0.25, -0.4, -30.0])  # asymmetric (l, r, b, t, n, f)
SIZE = (640, 480)


def test_orthographic_drops_z():
    p = np.array([[1.0, 2.0, -3.0], [-0.5, 0.1, 7.0]])
    np.testing.assert_array_equal(camfit.camera.orthographic_project(p), p[:, :2])


def test_perspective_3_40_and_screen_at_minus_one():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(20, 3))
    p[:, 2] = -rng.uniform(0.5, 10, 20)
    d = -2.5
    np.testing.assert_allclose(camfit.camera.perspective_project(p, d), d * p[:, :2] / p[:, 2:], atol=1e-14)
    # The screen z = -1 of Fig. 3.17: x' = -x/z, y' = -y/z.
    np.testing.assert_allclose(camfit.camera.perspective_project(p, -1.0), -p[:, :2] / p[:, 2:], atol=1e-14)
    # (3.39): every point lambda * p on the line through the origin lands on the same image point.
    np.testing.assert_allclose(camfit.camera.perspective_project(3.7 * p, -1.0), camfit.camera.perspective_project(p, -1.0), atol=1e-14)
    # A point straight ahead lands at the screen's centre; aspect ratio is kept.
    np.testing.assert_allclose(camfit.camera.perspective_project(np.array([0.0, 0.0, -4.0]), -1.0), [0, 0], atol=0)
    img = np.asarray(camfit.camera.perspective_project(np.array([2.0, 1.0, -4.0]), -1.0))
    assert img[0] / img[1] == pytest.approx(2.0, rel=1e-15)


def test_T_p_3_45_and_depth_kept_at_near_and_far_3_46():
    n, f = -0.4, -30.0
    Tp = np.asarray(camfit.camera.perspective_matrix(n, f))
    np.testing.assert_array_equal(Tp, [[n, 0, 0, 0], [0, n, 0, 0], [0, 0, n + f, -f * n], [0, 0, 1, 0]])
    for z in (n, f):
        v = Tp @ np.array([0.3, -0.2, z, 1.0])
        assert v[2] == pytest.approx((n + f) * z - f * n, rel=1e-15)  # (3.46)
        out = np.asarray(camfit.camera.homogeneous_divide(v))
        assert out[2] == pytest.approx(z, rel=1e-14)  # z = n and z = f are kept
        np.testing.assert_allclose(out[:2], n * np.array([0.3, -0.2]) / z, rtol=1e-14)  # (3.44): d = n
    # Between the planes depth order is kept (not the distance).
    zs = np.linspace(n, f, 50)
    mapped = ((n + f) * zs - f * n) / zs
    assert np.all(np.diff(mapped) < 0)


def test_homogeneous_divide_3_43():
    v = np.array([2.0, -4.0, 6.0, -2.0])
    np.testing.assert_array_equal(camfit.camera.homogeneous_divide(v), [-1.0, 2.0, -3.0])


def test_T_st_3_47_maps_box_corners_to_cube():
    l, r, b, t, n, f = FR
    Tst = np.asarray(camfit.camera.box_to_cube_matrix(FR))
    expected = np.array(
        [
            [2 / (r - l), 0, 0, -(r + l) / (r - l)],
            [0, 2 / (t - b), 0, -(t + b) / (t - b)],
            [0, 0, 2 / (n - f), -(n + f) / (n - f)],
            [0, 0, 0, 1],
        ]
    )
    np.testing.assert_allclose(Tst, expected, rtol=1e-15)
    for (x, sx), (y, sy), (z, sz) in itertools.product(((l, -1), (r, 1)), ((b, -1), (t, 1)), ((f, -1), (n, 1))):
        np.testing.assert_allclose(Tst @ np.array([x, y, z, 1.0]), [sx, sy, sz, 1.0], atol=1e-14)
    # A centred frustum has no translation in x and y.
    sym = np.asarray(camfit.camera.box_to_cube_matrix(np.array([-1.0, 1.0, -0.5, 0.5, -1.0, -10.0])))
    assert sym[0, 3] == 0 and sym[1, 3] == 0


def test_T_can_3_48_maps_frustum_corners_to_cube_near_plus_one():
    l, r, b, t, n, f = FR
    Tcan = np.asarray(camfit.camera.canonical_view_matrix(FR))
    np.testing.assert_allclose(Tcan, np.asarray(camfit.camera.box_to_cube_matrix(FR)) @ np.asarray(camfit.camera.perspective_matrix(n, f)), rtol=1e-15)
    for z in (n, f):
        s = z / n  # the window grows linearly with depth
        for (x, sx), (y, sy) in itertools.product(((l, -1), (r, 1)), ((b, -1), (t, 1))):
            out = np.asarray(camfit.camera.homogeneous_divide(Tcan @ np.array([x * s, y * s, z, 1.0])))
            np.testing.assert_allclose(out, [sx, sy, 1.0 if z == n else -1.0], atol=1e-13)


def test_T_vp_3_49_pixel_centres():
    m, npx = 1920, 1080
    Tvp = np.asarray(camfit.camera.viewport_matrix((m, npx)))
    np.testing.assert_array_equal(Tvp, [[m / 2, 0, 0, (m - 1) / 2], [0, npx / 2, 0, (npx - 1) / 2], [0, 0, 1, 0], [0, 0, 0, 1]])
    # The centre of pixel i spans ndc x in [2i/m - 1, 2(i+1)/m - 1]; its midpoint maps to the integer i.
    for i in (0, 1, 959, 1919):
        x_ndc = (2 * i + 1) / m - 1
        assert (Tvp @ np.array([x_ndc, 0, 0, 1]))[0] == pytest.approx(i, abs=1e-12)
    # The image edges x = -1 and x = +1 are half a pixel outside the first and last centres.
    assert (Tvp @ np.array([-1.0, -1.0, 0, 1]))[:2] == pytest.approx([-0.5, -0.5])
    assert (Tvp @ np.array([1.0, 1.0, 0, 1]))[:2] == pytest.approx([m - 0.5, npx - 0.5])


def test_seed_and_opencv_pixels():
    seed = np.array([[0.0, 0.0], [10.0, 479.0]])  # bottom-left and top row
    cv = np.asarray(camfit.camera.seed_to_opencv_pixels(seed, SIZE))
    np.testing.assert_array_equal(cv, [[0.0, 479.0], [10.0, 0.0]])
    np.testing.assert_array_equal(camfit.camera.opencv_to_seed_pixels(cv, SIZE), seed)


def eye_and_points(seed=0, n=30):
    rng = np.random.default_rng(seed)
    e = rng.normal(size=3)
    T = np.asarray(camfit.look_at(e, e + rng.normal(size=3), np.array([0.0, 1.0, 0.0])))
    p_eye = np.stack([rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), -rng.uniform(0.5, 20, n)], -1)
    return T, np.asarray(camfit.transform_points(camfit.rigid_inverse(T), p_eye))


def test_chain_3_41_is_the_product_and_matches_project():
    T, p = eye_and_points(1)
    R_rb = camfit.quat_to_matrix(np.array([0.9, 0.1, -0.3, 0.2]))
    T_rb = np.asarray(camfit.rigid_transform(R_rb, np.array([0.1, 0.2, -0.3])))
    p_model = np.asarray(camfit.transform_points(camfit.rigid_inverse(T_rb), p))
    M = np.asarray(camfit.camera.chain_matrix(T, FR, SIZE, T_world_model=T_rb))
    product = np.asarray(camfit.camera.viewport_matrix(SIZE)) @ np.asarray(camfit.camera.canonical_view_matrix(FR)) @ T @ T_rb
    np.testing.assert_allclose(M, product, rtol=1e-13, atol=1e-13)
    h = np.concatenate([p_model, np.ones((len(p), 1))], -1) @ M.T
    pix = np.asarray(camfit.camera.homogeneous_divide(h))[:, :2]
    proj = camfit.project(p_model, T, FR, SIZE, T_world_model=T_rb)
    np.testing.assert_allclose(proj.pixels_seed, pix, atol=1e-9)
    np.testing.assert_allclose(proj.pixels, camfit.camera.seed_to_opencv_pixels(pix, SIZE), atol=1e-9)
    world = camfit.project(p, T, FR, SIZE)  # T_rb applied first = the world points
    for field in ("pixels", "ndc", "depth"):
        np.testing.assert_allclose(getattr(proj, field), getattr(world, field), atol=1e-9)


def test_project_is_the_pinhole_model():
    # Independent of the matrices: x_pix = (W/2) * ndc_x + (W-1)/2 with ndc_x from the window at depth |z|.
    T, p = eye_and_points(2)
    l, r, b, t, n, f = FR
    q = np.asarray(camfit.transform_points(T, p))
    xs, ys = n * q[:, 0] / q[:, 2], n * q[:, 1] / q[:, 2]  # on the near plane (3.40, d = n)
    x_pix = SIZE[0] / 2 * (2 * (xs - l) / (r - l) - 1) + (SIZE[0] - 1) / 2
    y_pix = SIZE[1] / 2 * (2 * (ys - b) / (t - b) - 1) + (SIZE[1] - 1) / 2
    proj = camfit.project(p, T, FR, SIZE)
    np.testing.assert_allclose(proj.pixels_seed, np.stack([x_pix, y_pix], -1), atol=1e-9)
    np.testing.assert_allclose(proj.depth, -q[:, 2], atol=1e-14)
    assert np.all(np.asarray(proj.in_front))


def test_stereo_offsets_3_50_3_52():
    t = 0.064
    np.testing.assert_array_equal(camfit.camera.stereo_offset(t, "left"), [[1, 0, 0, t / 2], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    np.testing.assert_array_equal(camfit.camera.stereo_offset(t, "right"), [[1, 0, 0, -t / 2], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    np.testing.assert_array_equal(camfit.camera.stereo_offset(t, "cyclopean"), np.eye(4))


def test_left_eye_sits_at_minus_half_ipd_on_cyclopean_x():
    t = 0.064
    T, p = eye_and_points(3)
    R_world_eye = np.asarray(camfit.geometry.rigid_rotation(T)).T
    e = np.asarray(camfit.geometry.rigid_translation(camfit.rigid_inverse(T)))
    x_hat = R_world_eye[:, 0]
    for which, sign in (("left", -1), ("right", +1)):
        E = np.asarray(camfit.camera.stereo_eye_transform(T, t, which))
        centre = e + sign * t / 2 * x_hat
        np.testing.assert_allclose(camfit.transform_points(E, centre), np.zeros(3), atol=1e-15)
        # The eye at that centre with the cyclopean orientation sees exactly the same pixels (3.51).
        moved = camfit.eye_transform(centre, R_world_eye)
        np.testing.assert_allclose(E, moved, atol=1e-15)
        a = camfit.project(p, T, FR, SIZE, ipd=t, which=which).pixels
        np.testing.assert_allclose(a, camfit.project(p, moved, FR, SIZE).pixels, atol=1e-9)
        M = np.asarray(camfit.camera.chain_matrix(T, FR, SIZE, ipd=t, which=which))
        np.testing.assert_allclose(M, np.asarray(camfit.camera.chain_matrix(moved, FR, SIZE)), atol=1e-12)
    # Left eye: the model moves right, so a point straight ahead of the cyclopean eye lands right of centre.
    ahead = e - 5.0 * R_world_eye[:, 2]
    lx = float(camfit.project(ahead, T, FR, SIZE, ipd=t, which="left").ndc[0])
    cx = float(camfit.project(ahead, T, FR, SIZE).ndc[0])
    assert lx > cx


def test_in_front_in_frustum_and_behind_the_eye():
    T = np.eye(4)
    l, r, b, t, n, f = FR
    pts = np.array(
        [
            [0.0, 0.0, -1.0],  # inside
            [0.0, 0.0, 2.0],  # behind the eye
            [0.0, 0.0, 0.0],  # at the eye
            [0.0, 0.0, n * 0.999],  # in front, nearer than the near plane
            [0.0, 0.0, n * 1.001],  # just beyond the near plane
            [0.0, 0.0, f * 1.001],  # beyond the far plane
            [r * 1.011, 0.0, n * 1.01],  # right of the window
            [l * 1.009, b * 1.009, n * 1.01],  # just inside the bottom-left corner
        ]
    )
    proj = camfit.project(pts, T, FR, SIZE)
    np.testing.assert_array_equal(proj.in_front, [True, False, False, True, True, True, True, True])
    np.testing.assert_array_equal(proj.in_frustum, [True, False, False, False, True, False, False, True])
    bad = ~np.asarray(proj.in_front)
    assert np.all(np.isnan(np.asarray(proj.pixels)[bad])) and np.all(np.isnan(np.asarray(proj.pixels_seed)[bad]))
    assert np.all(np.isnan(np.asarray(proj.ndc)[bad]))
    assert np.all(np.isfinite(np.asarray(proj.pixels)[~bad]))
    np.testing.assert_allclose(proj.depth, -pts[:, 2])


def test_gradients_finite_for_in_front_points_beside_points_behind():
    T = np.eye(4)
    pts = np.array([[0.1, 0.2, -2.0], [0.3, 0.1, 1.0], [-0.2, 0.0, -0.5], [0.0, 0.0, 0.0]])

    def loss(p):
        proj = camfit.project(p, T, FR, SIZE)
        return jnp.sum(jnp.where(proj.in_front[:, None], proj.pixels, 0.0) ** 2)

    # One compiled program: the gradient of the loss and the full Jacobian of the pixels.
    grads = jax.jit(lambda p: (jax.grad(loss)(p), jax.jacrev(lambda q: camfit.project(q, T, FR, SIZE).pixels)(p)))
    g, J = (np.asarray(a) for a in grads(pts))
    assert np.all(np.isfinite(g))
    np.testing.assert_array_equal(g[[1, 3]], 0.0)
    assert np.all(np.abs(g[[0, 2]]).sum(-1) > 0)
    # The Jacobian of the pixels is finite for every point, including those behind the eye.
    assert np.all(np.isfinite(J))
    # ...and the in-front gradient equals the one computed without the points behind
    # (each point's term depends on that point only; replace the points behind by in-front ones).
    g_alone, _ = grads(pts[[0, 2, 0, 2]])
    np.testing.assert_allclose(g[[0, 2]], np.asarray(g_alone)[:2], rtol=1e-13)
    # Against finite differences, for an in-front point.
    h = 1e-6
    for k in range(3):
        d = np.zeros_like(pts)
        d[2, k] = h
        fd = (float(loss(pts + d)) - float(loss(pts - d))) / (2 * h)
        assert fd == pytest.approx(g[2, k], rel=1e-6, abs=1e-3)


# ---- frustum <-> field-of-view angles (OpenXR) <-> OpenCV intrinsics

def random_frusta(n, seed):
    rng = np.random.default_rng(seed)
    near = -rng.uniform(0.01, 2.0, n)
    ang = np.stack([-rng.uniform(-0.3, 1.3, n), rng.uniform(0, 1.3, n), rng.uniform(0, 1.3, n), -rng.uniform(-0.3, 1.3, n)], -1)
    ang[:, 1] = np.maximum(ang[:, 1], ang[:, 0] + 0.05)
    ang[:, 2] = np.maximum(ang[:, 2], ang[:, 3] + 0.05)
    an = -near
    fr = np.stack([an * np.tan(ang[:, 0]), an * np.tan(ang[:, 1]), an * np.tan(ang[:, 3]), an * np.tan(ang[:, 2]), near, near * rng.uniform(2, 1000, n)], -1)
    return fr, ang


def test_fov_angles_are_openxr_definitions():
    fr, ang = random_frusta(200, 4)
    fov = np.asarray(camfit.camera.frustum_to_fov(fr))
    l, r, b, t, n = fr[:, 0], fr[:, 1], fr[:, 2], fr[:, 3], fr[:, 4]
    np.testing.assert_allclose(fov, np.stack([np.arctan(l / -n), np.arctan(r / -n), np.arctan(t / -n), np.arctan(b / -n)], -1), rtol=1e-15)
    np.testing.assert_allclose(fov, ang, rtol=1e-14, atol=1e-15)
    # A symmetric 90-degree frustum: angleLeft = -pi/4, angleRight = pi/4.
    np.testing.assert_allclose(camfit.camera.frustum_to_fov(np.array([-1.0, 1.0, -1.0, 1.0, -1.0, -9.0])), [-np.pi / 4, np.pi / 4, np.pi / 4, -np.pi / 4], rtol=1e-15)
    assert camfit.camera.FOV_FIELDS == ("angle_left", "angle_right", "angle_up", "angle_down")
    assert camfit.camera.FRUSTUM_FIELDS == ("l", "r", "b", "t", "n", "f")


def test_frustum_fov_round_trip_exact():
    fr, _ = random_frusta(500, 5)
    back = np.asarray(camfit.fov_to_frustum(camfit.camera.frustum_to_fov(fr), fr[:, 4], fr[:, 5]))
    np.testing.assert_allclose(back, fr, rtol=1e-15, atol=0)
    fov = np.asarray(camfit.camera.frustum_to_fov(fr))
    again = np.asarray(camfit.camera.frustum_to_fov(camfit.fov_to_frustum(fov, fr[:, 4], fr[:, 5])))
    np.testing.assert_allclose(again, fov, rtol=4e-15, atol=1e-17)


def test_intrinsics_are_pinhole_and_round_trip_exact():
    fr, _ = random_frusta(500, 6)
    K = np.asarray(camfit.frustum_to_intrinsics(fr, SIZE))
    W, H = SIZE
    l, r, b, t, n = fr[:, 0], fr[:, 1], fr[:, 2], fr[:, 3], fr[:, 4]
    np.testing.assert_allclose(K[:, 0, 0], W * -n / (r - l), rtol=1e-15)
    np.testing.assert_allclose(K[:, 1, 1], H * -n / (t - b), rtol=1e-15)
    np.testing.assert_allclose(K[:, 0, 2], (W - 1) / 2 - W * (r + l) / (2 * (r - l)), rtol=1e-14)
    np.testing.assert_allclose(K[:, 1, 2], (H - 1) / 2 + H * (t + b) / (2 * (t - b)), rtol=1e-14)
    np.testing.assert_array_equal(K[:, 2], np.broadcast_to([0.0, 0.0, 1.0], (500, 3)))
    np.testing.assert_array_equal(K[:, 0, 1], 0.0)
    back = np.asarray(camfit.intrinsics_to_frustum(K, SIZE, n, fr[:, 5]))
    np.testing.assert_allclose(back, fr, rtol=1e-14, atol=1e-15 * np.abs(fr).max())
    # fov -> frustum -> K -> frustum -> fov
    fov = np.asarray(camfit.camera.frustum_to_fov(fr))
    fov2 = np.asarray(camfit.camera.frustum_to_fov(camfit.intrinsics_to_frustum(camfit.frustum_to_intrinsics(camfit.fov_to_frustum(fov, n, fr[:, 5]), SIZE), SIZE, n, fr[:, 5])))
    np.testing.assert_allclose(fov2, fov, rtol=1e-14, atol=1e-15)


def test_window_edges_land_on_image_edges():
    # The left edge of the window (x = l on the near plane) is the left image edge u = -0.5 (OpenCV, K).
    l, r, b, t, n, f = FR
    K = np.asarray(camfit.frustum_to_intrinsics(FR, SIZE))
    W, H = SIZE
    for x, y, u_want, v_want in ((l, t, -0.5, -0.5), (r, b, W - 0.5, H - 0.5)):
        # OpenCV camera coordinates: X = x, Y = -y, Z = -z (the flip diag(1, -1, -1)).
        u = K[0, 0] * x / -n + K[0, 2]
        v = K[1, 1] * -y / -n + K[1, 2]
        assert (u, v) == pytest.approx((u_want, v_want), abs=1e-12)


def test_huge_and_tiny_depths():
    """Issue 12, defect 13. A point at 1e308·(0.2, 0.1, −1) used to land on the image centre with
    in_frustum True (1/w is subnormal, flushed to zero): it projects where 1·(0.2, 0.1, −1) does (the
    chain is homogeneous; that pixel from cv2.projectPoints) and lies beyond the far plane. A point in
    front of the eye closer than √tiny to its plane is not in front, with finite (zero) gradients."""
    import cv2

    K = np.asarray(camfit.frustum_to_intrinsics(FR, SIZE))
    d = np.array([0.2, 0.1, -1.0])
    ref = cv2.projectPoints(d * np.array([1, -1, -1.0]), np.zeros(3), np.zeros(3), K, None)[0][0, 0]
    pr = camfit.project(1e308 * d, np.eye(4), FR, SIZE)
    np.testing.assert_allclose(np.asarray(pr.pixels), ref, rtol=1e-12)
    assert bool(pr.in_front) and not bool(pr.in_frustum)
    for dtype, z in ((np.float64, -1e-301), (np.float32, np.float32(-1e-21))):
        pts = jnp.asarray([[0.0, 0.0, z], [0.01, 0.02, -1.0]], dtype)
        pr = camfit.project(pts, jnp.eye(4, dtype=dtype), FR.astype(dtype), SIZE)
        assert not bool(pr.in_front[0]) and bool(pr.in_front[1])
        g = jax.grad(lambda p: jnp.nansum(camfit.project(p, jnp.eye(4, dtype=dtype), FR.astype(dtype),
                                                          SIZE).pixels))(pts)
        assert np.all(np.isfinite(np.asarray(g)))


@pytest.mark.parametrize("K, problem", [
    ([[500.0, 0, 320], [0, 480, 240], [0, 0, 1]], None),
    ([[500.0, 0.5, 320], [0, 480, 240], [0, 0, 1]], "skew"),
    ([[500.0, 0, 320], [1e-12, 480, 240], [0, 0, 1]], "upper triangular"),
    ([[500.0, 0, 320], [0, 480, 240], [0, 1e-12, 1]], "upper triangular"),
    ([[500.0, 0, 320], [0, 480, 240], [0, 0, 2]], "upper triangular"),
    ([[-500.0, 0, 320], [0, 480, 240], [0, 0, 1]], "positive focal"),
    ([[500.0, 0, 320], [0, 0.0, 240], [0, 0, 1]], "positive focal"),
    ([[np.nan, 0, 320], [0, 480, 240], [0, 0, 1]], "NaN"),
    ([[500.0, 0, np.inf], [0, 480, 240], [0, 0, 1]], "NaN"),
])
def test_check_K_one_matrix_agrees_with_the_batched_check(K, problem):
    """``check_K``'s fast path for one 3 × 3 K (Python floats) accepts and refuses exactly what its numpy
    checks of a batch do, with the same message."""
    from camfit.camera._intrinsics import check_K

    one, batch = np.array(K), np.array([K, [[400.0, 0, 300], [0, 400, 200], [0, 0, 1]]])
    if problem is None:
        assert check_K(one) is one and check_K(batch) is batch
        return
    with pytest.raises(ValueError, match=problem) as e1:
        check_K(one)
    with pytest.raises(ValueError, match=problem) as e2:
        check_K(batch)
    assert str(e1.value) == str(e2.value)
