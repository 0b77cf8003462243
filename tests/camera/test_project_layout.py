"""``camfit.project`` computed per coordinate (one composed 4×4, stacked at the end) keeps its contract.

References: cv2.projectPoints with ``camfit.eye_to_opencv``'s (K, rvec, tvec) for the
pixels; a plain NumPy float64 walk through the chapter's chain (R p + t, T_p (3.45),
T_st (3.47), the divide (3.43), T_vp (3.49), OpenCV's v = (H − 1) − y) for every
output; ``jnp.stack`` for the stacking; the analytic OpenCV pixel map of CONVENTIONS.
"""

import cv2
import jax
import jax.numpy as jnp
import numpy as np

import camfit
from camfit.camera._projection import _affine_rows, _stack_last

SIZE = (640, 480)


def random_eyes(rng, n):
    pos = rng.uniform(-3, 3, (n, 3))
    T = np.asarray(camfit.eye_transform(pos, camfit.quat_to_matrix(rng.normal(size=(n, 4)))))
    near = -rng.uniform(0.05, 1.0, n)
    half_w = -near * rng.uniform(0.3, 1.2, n)
    half_h = -near * rng.uniform(0.3, 1.2, n)
    shift = rng.uniform(-0.3, 0.3, (n, 2)) * -near[:, None]
    fr = np.stack([-half_w + shift[:, 0], half_w + shift[:, 0], -half_h + shift[:, 1], half_h + shift[:, 1],
                   near, near * rng.uniform(20, 500, n)], -1)
    return T, fr


def numpy_chain(points, T, fr, size):
    """The chapter's chain in plain NumPy float64, one eye, no composed matrix."""
    W, H = size
    l, r, b, t, n, f = fr
    p = points @ T[:3, :3].T + T[:3, 3]
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    # T_p then T_st, written out: homogeneous (n x, n y, (n+f) z − f n, z).
    hx, hy, hz, hw = n * x, n * y, (n + f) * z - f * n, z
    cx = 2 / (r - l) * hx - (r + l) / (r - l) * hw
    cy = 2 / (t - b) * hy - (t + b) / (t - b) * hw
    cz = 2 / (n - f) * hz - (n + f) / (n - f) * hw
    ndc = np.stack([cx / hw, cy / hw, cz / hw], -1)
    seed = np.stack([W / 2 * ndc[:, 0] + (W - 1) / 2, H / 2 * ndc[:, 1] + (H - 1) / 2], -1)
    pix = np.stack([seed[:, 0], (H - 1) - seed[:, 1]], -1)
    return pix, seed, ndc, -z


def cv2_pixels(points, T, fr):
    """cv2.projectPoints with the eye's (K, rvec, tvec) from ``camfit.eye_to_opencv``."""
    cam = camfit.eye_to_opencv(T, fr, SIZE)
    K, rvec, tvec = (np.asarray(a, np.float64) for a in (cam.K, cam.rvec, cam.tvec))
    return cv2.projectPoints(np.asarray(points, np.float64), rvec, tvec, K, None)[0][:, 0]


def points_around(rng, T, fr, m):
    """Points in front of the eye over the window and 30% beyond, plus some behind it."""
    l, r, b, t, n, f = fr
    u, v = rng.uniform(-0.3, 1.3, (2, m))
    depth = rng.uniform(-n * 0.5, -f * 1.2, m)
    depth[: m // 5] *= -1                                   # behind the eye
    s = depth / -n
    p_eye = np.stack([(l + (r - l) * u) * s, (b + (t - b) * v) * s, -depth], -1)
    R, tr = T[:3, :3], T[:3, 3]
    return (p_eye - tr) @ R                                  # world = Rᵀ (p_eye − t)


def test_every_output_matches_numpy_chain_and_cv2_for_a_batch_of_eyes():
    rng = np.random.default_rng(7)
    n_eyes, m = 6, 50
    T, fr = random_eyes(rng, n_eyes)
    pts = np.stack([points_around(rng, T[i], fr[i], m) for i in range(n_eyes)])      # (6, 50, 3)
    # Eyes (6, 1, 4, 4) and frusta (6, 1, 6) broadcast over the 50 points of each eye.
    out = jax.jit(lambda p, T, f: camfit.project(p, T, f, SIZE))(pts, T[:, None], fr[:, None])
    assert out.pixels.shape == (n_eyes, m, 2) and out.ndc.shape == (n_eyes, m, 3)
    assert out.depth.shape == out.in_front.shape == out.in_frustum.shape == (n_eyes, m)
    n_inside = 0
    for i in range(n_eyes):
        pix, seed, ndc, depth = numpy_chain(pts[i], T[i], fr[i], SIZE)
        front = depth > 0
        np.testing.assert_array_equal(np.asarray(out.in_front[i]), front)
        inside = front & np.all(np.abs(ndc) <= 1, -1)
        np.testing.assert_array_equal(np.asarray(out.in_frustum[i]), inside)
        np.testing.assert_allclose(np.asarray(out.depth[i]), depth, rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(out.ndc[i])[front], ndc[front], rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(out.pixels_seed[i])[front], seed[front], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(np.asarray(out.pixels[i])[front], pix[front], rtol=1e-12, atol=1e-9)
        assert np.all(np.isnan(np.asarray(out.pixels[i])[~front]))
        assert np.all(np.isnan(np.asarray(out.pixels_seed[i])[~front]))
        assert np.all(np.isnan(np.asarray(out.ndc[i])[~front]))
        uv = cv2_pixels(pts[i][front], T[i], fr[i])
        np.testing.assert_allclose(np.asarray(out.pixels[i])[front], uv, rtol=1e-12, atol=1e-9)
        n_inside += int(inside.sum())
    assert 20 < n_inside < n_eyes * m * 0.8         # the draw really mixes inside, outside and behind


def test_stereo_eye_and_model_frame_match_cv2():
    rng = np.random.default_rng(11)
    T, fr = random_eyes(rng, 1)
    T, fr = T[0], fr[0]
    R_model = camfit.quat_to_matrix(rng.normal(size=4))
    T_world_model = np.asarray(camfit.eye_transform(rng.normal(size=3), R_model))
    E = np.asarray(camfit.camera.stereo_eye_transform(T, 0.064, "right")) @ T_world_model
    p_eye = np.stack([rng.uniform(-0.5, 0.5, 40), rng.uniform(-0.5, 0.5, 40), -rng.uniform(0.5, 5, 40)], -1)
    p_model = (p_eye - E[:3, 3]) @ E[:3, :3]
    out = camfit.project(p_model, T, fr, SIZE, ipd=0.064, which="right", T_world_model=T_world_model)
    np.testing.assert_allclose(np.asarray(out.pixels), cv2_pixels(p_model, E, fr), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(np.asarray(out.depth), -p_eye[:, 2], rtol=0, atol=1e-12)


def test_behind_the_eye_gives_nan_values_and_zero_gradient():
    _, fr = random_eyes(np.random.default_rng(3), 1)
    fr = jnp.asarray(fr[0])
    # An axis-aligned eye at (1, 2, 3), so that z_eye = z − 3 is exact: points in front,
    # behind, and exactly on the eye's plane z = 0.
    T = camfit.look_at(jnp.array([1.0, 2.0, 3.0]), jnp.array([1.0, 2.0, -1.0]), jnp.array([0.0, 1.0, 0.0]))
    p_eye = jnp.array([[0.1, -0.2, -2.0], [0.3, 0.1, 1.5], [0.2, 0.2, 0.0], [-0.1, 0.05, -0.7]])
    pts = p_eye + jnp.array([1.0, 2.0, 3.0])
    out = camfit.project(pts, T, fr, SIZE)
    front = np.array([True, False, False, True])
    np.testing.assert_array_equal(np.asarray(out.in_front), front)
    assert np.all(np.isnan(np.asarray(out.pixels)[~front]))
    assert np.all(np.isfinite(np.asarray(out.pixels)[front]))

    def loss(p, T):
        o = camfit.project(p, T, fr, SIZE)
        return jnp.sum(jnp.where(o.in_front[:, None], o.pixels, 0.0) ** 2) + jnp.sum(
            jnp.where(o.in_front[:, None], o.ndc, 0.0))

    gp, gT = jax.grad(loss, argnums=(0, 1))(pts, T)
    assert np.all(np.isfinite(np.asarray(gp))) and np.all(np.isfinite(np.asarray(gT)))
    np.testing.assert_array_equal(np.asarray(gp)[~front], 0.0)
    assert np.all(np.abs(np.asarray(gp)[front]).sum(-1) > 0)
    # The gradient in front matches central finite differences (float64).
    h, k = 1e-6, 3
    e = jnp.zeros_like(pts).at[k, 0].set(h)
    fd = (loss(pts + e, T) - loss(pts - e, T)) / (2 * h)
    np.testing.assert_allclose(float(gp[k, 0]), float(fd), rtol=1e-6)


def test_float32_stays_float32_and_agrees_with_float64():
    rng = np.random.default_rng(5)
    T, fr = random_eyes(rng, 1)
    pts = points_around(rng, T[0], fr[0], 400)
    o64 = camfit.project(pts, T[0], fr[0], SIZE)
    o32 = jax.jit(lambda p, T, f: camfit.project(p, T, f, SIZE))(
        jnp.asarray(pts, jnp.float32), jnp.asarray(T[0], jnp.float32), jnp.asarray(fr[0], jnp.float32))
    for name in ("pixels", "pixels_seed", "ndc", "depth"):
        assert getattr(o32, name).dtype == jnp.float32, name
    np.testing.assert_array_equal(np.asarray(o32.in_front), np.asarray(o64.in_front))
    inside = np.asarray(o64.in_frustum)
    assert inside.sum() > 50
    np.testing.assert_allclose(np.asarray(o32.pixels)[inside], np.asarray(o64.pixels)[inside], atol=2e-3)
    np.testing.assert_allclose(np.asarray(o32.ndc)[inside], np.asarray(o64.ndc)[inside], atol=1e-5)
    # Flags may differ only within float32 rounding of the frustum's faces.
    differ = np.asarray(o32.in_frustum) != inside
    assert np.all(np.max(np.abs(np.asarray(o64.ndc)[differ]), -1) > 1 - 1e-5)


def test_private_helpers_match_their_references():
    comps = [jnp.arange(6.0).reshape(2, 3) + 10 * i for i in range(3)]
    np.testing.assert_array_equal(np.asarray(_stack_last(comps)), np.asarray(jnp.stack(comps, -1)))
    # CONVENTIONS: OpenCV (u, v) = (x_pix, (H − 1) − y_pix), an affine map with A = diag(1, −1).
    W, H = SIZE
    Ab = _affine_rows(lambda q: camfit.camera.seed_to_opencv_pixels(q, SIZE), 2)
    np.testing.assert_array_equal(Ab, [[1, 0, 0], [0, -1, H - 1]])

