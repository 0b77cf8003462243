"""The wide-angle camera models (camera/_fisheye, _omnidir, _double_sphere, _models) and OpenCV's 12/14
coefficient pinhole model (camera/_distortion) against references from elsewhere.

References: cv2.projectPoints (12/14 coefficients), cv2.undistortPoints, cv2.fisheye.projectPoints /
distortPoints / undistortPoints, cv2.omnidir.projectPoints / undistortPoints (values and the Jacobians cv2
returns), the closed forms of Usenko et al., "The Double Sphere Camera Model", 3DV 2018 (written out in plain
numpy below), central finite differences, and round trips.
"""

from functools import partial

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from camfit.camera import CAMERA_MODELS, project_model, project_opencv, undistort_pixels, unproject_model
from camfit.geometry._rotvec import rotvec_to_matrix

CONVERGED = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-15)
project = jax.jit(project_model, static_argnums=0)
unproject = jax.jit(unproject_model, static_argnums=0)

WIDE = {  # one realistic parameter set per model, fx = 300 px
    "fisheye": np.array([300.0, 310, 320, 240, 0.05, -0.02, 0.01, -0.003, 0.01]),
    "omnidir": np.array([300.0, 310, 320, 240, 0.5, 1.1, -0.1, 0.02, 0.001, -0.002]),
    "eucm": np.array([300.0, 310, 320, 240, 0.6, 1.1]),
    "double_sphere": np.array([300.0, 310, 320, 240, -0.2, 0.6]),
    "thin_prism": np.r_[300.0, 310, 320, 240, -0.1, 0.02, 0.001, -0.002, 0.0, 0, 0, 0, 0.002, -0.001, 0.001, 0.0005],
    "tilted": np.r_[300.0, 310, 320, 240, -0.1, 0.02, 0.001, -0.002, 0.0, 0, 0, 0, 0.002, -0.001, 0.001, 0.0005,
                    0.02, -0.01],
}


def sphere_points(rng, n, max_theta):
    """Points at angles θ ∈ [0, max_theta) from the axis, at distances 1–3."""
    th, ph = rng.uniform(0, max_theta, n), rng.uniform(0, 2 * np.pi, n)
    return np.c_[np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)] * rng.uniform(1, 3, n)[:, None]


def world_of(X, rvec, tvec):
    """World points that (rvec, tvec) maps onto the camera-frame points X."""
    return (X - tvec) @ np.asarray(rotvec_to_matrix(rvec))


def rel_err(a, b):
    return float(np.max(np.abs(a - b) / (np.abs(b) + 1e-9 * np.abs(b).max())))


RVEC, TVEC = np.array([0.1, -0.05, 0.02]), np.array([0.01, 0.02, 0.03])


# ---------------------------------------------------------------------------
# Parity with OpenCV


@pytest.mark.parametrize("n", [12, 14])
def test_12_and_14_coefficients_match_cv2_projectPoints_and_undistortPoints(n):
    rng = np.random.default_rng(n)
    K = np.array([[700.0, 0, 320], [0, 690, 240], [0, 0, 1]])
    d = np.r_[rng.uniform(-0.1, 0.1, 8), rng.uniform(-0.01, 0.01, 4), 0.05, -0.03][:n]
    X = np.c_[rng.uniform(-1, 1, (400, 2)), rng.uniform(1.5, 3, 400)]
    Xw = world_of(X, RVEC, TVEC)
    px, J = cv2.projectPoints(Xw, RVEC, TVEC, K, d)
    assert np.max(np.abs(np.asarray(jax.jit(project_opencv)(Xw, K, d, RVEC, TVEC)) - px[:, 0])) <= 1e-9

    def f(q):  # cv2's columns: rvec, tvec, fx, fy, cx, cy, the coefficients
        Kq = jnp.array([[q[6], 0, q[8]], [0, q[7], q[9]], [0, 0, 1.0]])
        return project_opencv(Xw, Kq, q[10:], q[:3], q[3:6])

    Jo = np.asarray(jax.jit(jax.jacfwd(f))(jnp.asarray(np.r_[RVEC, TVEC, 700, 690, 320, 240, d]))).reshape(J.shape)
    assert rel_err(Jo, J) <= 1e-7
    und = undistort_pixels(px[:, 0], K, d)
    cv = cv2.undistortPoints(px, K, d, criteria=CONVERGED)[:, 0]
    assert np.max(np.abs(np.asarray(und.points) - cv)) <= 1e-10 and bool(np.all(und.converged))
    fixed = undistort_pixels(px[:, 0], K, d, method="fixed_point")  # OpenCV's default 5 steps
    assert np.max(np.abs(np.asarray(fixed.points) - cv2.undistortPoints(px, K, d)[:, 0])) <= 1e-12


def test_fisheye_matches_cv2_fisheye():
    p = WIDE["fisheye"]
    K = np.array([[p[0], p[0] * p[8], p[2]], [0, p[1], p[3]], [0, 0, 1]])
    X = sphere_points(np.random.default_rng(1), 400, 1.45)
    X[0] = [0, 0, 2]  # on the axis
    Xw = world_of(X, RVEC, TVEC)
    px, J = cv2.fisheye.projectPoints(Xw[:, None], RVEC, TVEC, K, p[4:8], alpha=p[8])
    ours = project("fisheye", p, X)
    assert np.max(np.abs(np.asarray(ours.pixels) - px[:, 0])) <= 1e-9 and bool(np.all(ours.valid))

    def f(q):  # cv2's columns: f, c, k, rvec, tvec, alpha
        Xc = jnp.asarray(Xw) @ rotvec_to_matrix(q[8:11]).T + q[11:14]
        return project_model("fisheye", jnp.r_[q[:8], q[14]], Xc).pixels

    Jo = np.asarray(jax.jit(jax.jacfwd(f))(jnp.asarray(np.r_[p[:8], RVEC, TVEC, p[8]]))).reshape(J.shape)
    assert rel_err(Jo, J) <= 1e-7
    xn = X[:, :2] / X[:, 2:]
    cvd = cv2.fisheye.distortPoints(xn[:, None], K, p[4:8], alpha=p[8])[:, 0]
    assert np.max(np.abs(np.asarray(project("fisheye", p, np.c_[xn, np.ones(len(xn))]).pixels) - cvd)) <= 1e-9
    # cv2.fisheye.undistortPoints ignores the skew: compare with alpha = 0.
    p0 = p.copy()
    p0[8] = 0
    px0 = np.asarray(project("fisheye", p0, X).pixels)
    cvu = cv2.fisheye.undistortPoints(px0[:, None], K * [[1, 0, 1], [1, 1, 1], [1, 1, 1]], p0[4:8])[:, 0]
    rays = np.asarray(unproject("fisheye", p0, px0).rays)
    assert np.max(np.abs(rays[:, :2] / rays[:, 2:] - cvu)) <= 1e-9


def test_omnidir_matches_cv2_omnidir():
    p = WIDE["omnidir"]
    K = np.array([[p[0], p[4], p[2]], [0, p[1], p[3]], [0, 0, 1]])
    X = sphere_points(np.random.default_rng(2), 400, 1.7)  # up to 97° off the axis
    Xw = world_of(X, RVEC, TVEC)
    px, J = cv2.omnidir.projectPoints(Xw[:, None], RVEC, TVEC, K, p[5], p[6:])
    ours = project("omnidir", p, X)
    assert np.max(np.abs(np.asarray(ours.pixels) - px[:, 0])) <= 1e-9 and bool(np.all(ours.valid))

    def f(q):  # cv2's columns: rvec, tvec, fx, fy, s, cx, cy, xi, k1, k2, p1, p2
        Xc = jnp.asarray(Xw) @ rotvec_to_matrix(q[0:3]).T + q[3:6]
        return project_model("omnidir", q[jnp.array([6, 7, 9, 10, 8, 11, 12, 13, 14, 15])], Xc).pixels

    Jo = np.asarray(jax.jit(jax.jacfwd(f))(jnp.asarray(np.r_[RVEC, TVEC, p[[0, 1, 4, 2, 3, 5]], p[6:]])))
    Jo = Jo.reshape(J.shape)
    assert rel_err(Jo, J) <= 1e-7
    # cv2.omnidir.undistortPoints returns the ray's perspective image (x/z, y/z).
    cvu = cv2.omnidir.undistortPoints(px, K, p[6:], np.array([p[5]]), np.eye(3))[:, 0]
    rays = np.asarray(unproject("omnidir", p, px[:, 0]).rays)
    assert np.max(np.abs(rays[:, :2] / rays[:, 2:] - cvu)) <= 1e-9


# ---------------------------------------------------------------------------
# EUCM and double sphere against the paper's closed forms (plain numpy)


def paper_w1(a):
    return a / (1 - a) if a <= 0.5 else (1 - a) / a


@np.errstate(invalid="ignore")  # outside Θ the closed form's root is NaN (the mask excludes it)
def paper_eucm(p, X, px):
    fx, fy, cx, cy, a, b = p
    x, y, z = X.T
    d = np.sqrt(b * (x**2 + y**2) + z**2)
    den = a * d + (1 - a) * z
    proj = np.c_[fx * x / den + cx, fy * y / den + cy]
    mx, my = (px[:, 0] - cx) / fx, (px[:, 1] - cy) / fy
    r2 = mx**2 + my**2
    mz = (1 - b * a**2 * r2) / (a * np.sqrt(1 - (2 * a - 1) * b * r2) + 1 - a)
    ray = np.c_[mx, my, mz] / np.sqrt(mx**2 + my**2 + mz**2)[:, None]
    theta_ok = r2 <= 1 / (b * (2 * a - 1)) if a > 0.5 else np.ones(len(r2), bool)
    return proj, z > -paper_w1(a) * d, ray, theta_ok


@np.errstate(invalid="ignore")
def paper_double_sphere(p, X, px):
    fx, fy, cx, cy, xi, a = p
    x, y, z = X.T
    d1 = np.sqrt(x**2 + y**2 + z**2)
    d2 = np.sqrt(x**2 + y**2 + (xi * d1 + z) ** 2)
    den = a * d2 + (1 - a) * (xi * d1 + z)
    proj = np.c_[fx * x / den + cx, fy * y / den + cy]
    w1 = paper_w1(a)
    w2 = (w1 + xi) / np.sqrt(2 * w1 * xi + xi**2 + 1)
    mx, my = (px[:, 0] - cx) / fx, (px[:, 1] - cy) / fy
    r2 = mx**2 + my**2
    mz = (1 - a**2 * r2) / (a * np.sqrt(1 - (2 * a - 1) * r2) + 1 - a)
    s = (mz * xi + np.sqrt(mz**2 + (1 - xi**2) * r2)) / (mz**2 + r2)
    ray = np.c_[s * mx, s * my, s * mz - xi]
    theta_ok = r2 <= 1 / (2 * a - 1) if a > 0.5 else np.ones(len(r2), bool)
    return proj, z > -w2 * d1, ray, theta_ok


@pytest.mark.parametrize("name,paper", [("eucm", paper_eucm), ("double_sphere", paper_double_sphere)])
def test_eucm_and_double_sphere_follow_the_paper(name, paper):
    rng = np.random.default_rng(3)
    X = sphere_points(rng, 500, np.pi)  # the whole sphere: both sides of Ω's boundary
    px = np.c_[rng.uniform(-400, 1000, 500), rng.uniform(-400, 900, 500)]  # both sides of Θ's
    for p in (WIDE[name], np.r_[WIDE[name][:4], 0.3, 0.8] if name == "eucm" else np.r_[WIDE[name][:4], 0.1, 0.4]):
        proj, omega, ray, theta_ok = paper(p, X, px)
        ours = project(name, p, X)
        back = unproject(name, p, px)
        assert np.array_equal(np.asarray(ours.valid), omega) and 0 < omega.mean() < 1
        assert np.max(np.abs(np.asarray(ours.pixels) - proj)[omega]) <= 1e-9
        assert np.array_equal(np.asarray(back.valid), theta_ok)
        assert np.max(np.abs(np.asarray(back.rays) - ray)[theta_ok]) <= 1e-12


# ---------------------------------------------------------------------------
# Round trips, finite differences, the axis and the validity boundary


@pytest.mark.parametrize("name", sorted(WIDE))
def test_unproject_of_project_is_the_ray(name):
    wide = {"eucm": 1.9, "double_sphere": 1.9, "fisheye": 1.7}  # fisheye's lens folds near 1.8 rad
    X = sphere_points(np.random.default_rng(4), 400, wide.get(name, 1.2))
    X[0] = [0, 0, 1.5]
    p = WIDE[name]
    fwd = project(name, p, X)
    back = unproject(name, p, fwd.pixels)
    ok = np.asarray(fwd.valid & back.valid)
    assert ok.mean() > 0.95 and ok[0]
    assert np.max(np.abs(np.asarray(back.rays) - X / np.linalg.norm(X, axis=1)[:, None])[ok]) <= 1e-10


@partial(jax.jit, static_argnums=0)
def _fd_and_jac(name, p, X):
    """Central differences (step 1e-6 relative) and jacfwd of the pixels in the parameters and the points."""
    f = lambda q, Y: project_model(name, q, Y).pixels
    h = 1e-6 * jnp.maximum(jnp.abs(p), 1.0)
    E = jnp.eye(p.shape[0]) * h[:, None]
    fd_p = (jax.vmap(lambda e: f(p + e, X))(E) - jax.vmap(lambda e: f(p - e, X))(E)) / (2 * h[:, None, None])
    E3 = jnp.eye(3) * 1e-6
    fd_x = (jax.vmap(lambda e: f(p, X + e))(E3) - jax.vmap(lambda e: f(p, X - e))(E3)) / 2e-6
    jp = jax.vmap(jax.jacfwd(f), (None, 0))(p, X)
    jx = jax.vmap(jax.jacfwd(f, 1), (None, 0))(p, X)
    return fd_p, fd_x, jp, jx


@pytest.mark.parametrize("name", ["fisheye", "omnidir", "eucm", "double_sphere", "tilted"])
def test_gradients_match_finite_differences(name):
    X = sphere_points(np.random.default_rng(5), 50, 1.2)
    fd_p, fd_x, jp, jx = (np.asarray(a) for a in _fd_and_jac(name, jnp.asarray(WIDE[name]), jnp.asarray(X)))
    assert np.max(np.abs(np.moveaxis(fd_p, 0, -1) - jp)) <= 1e-5 * max(1.0, np.abs(jp).max())
    assert np.max(np.abs(np.moveaxis(fd_x, 0, -1) - jx)) <= 1e-5 * max(1.0, np.abs(jx).max())


def boundary_points(name, p):
    """Points with ρ = 1 on the rim of the model's valid region Ω (computed from its definition)."""
    if name == "fisheye":  # the fold of θ_d: 1 + 3 k1 θ² = 0 for k1 alone
        t = np.sqrt(1 / 0.6)
        return np.array([[np.sin(t), 0, np.cos(t)]]), np.r_[p[:4], -0.2, 0, 0, 0, 0]
    if name == "omnidir":  # Z_s = −1/ξ (ξ > 1)
        w = 1 / p[5]
        return np.array([[1.0, 0, -w / np.sqrt(1 - w * w)]]), p
    if name == "eucm":
        w, b = paper_w1(p[4]), p[5]
        return np.array([[1.0, 0, -np.sqrt(w * w * b / (1 - w * w))]]), p
    w1 = paper_w1(p[5])
    w2 = (w1 + p[4]) / np.sqrt(2 * w1 * p[4] + p[4] ** 2 + 1)
    return np.array([[1.0, 0, -w2 / np.sqrt(1 - w2 * w2)]]), p


def _rim_pixels(name, p):
    """Pixels on the rim of the unprojection's valid region Θ (fisheye has none: a pixel off the axis)."""
    if name == "omnidir":
        r = 1 / np.sqrt(p[5] ** 2 - 1)
    elif name == "eucm":
        r = 1 / np.sqrt(p[5] * (2 * p[4] - 1))
    elif name == "double_sphere":
        r = 1 / np.sqrt(2 * p[5] - 1)
    else:
        r = 0.5
    return np.array([p[2] + p[0] * r, p[3]])


@partial(jax.jit, static_argnums=0)
def _values_and_gradients(name, p, X, px):
    """Pixels, rays and their derivatives in the parameters and the inputs, for each row of (p, X, px)."""
    f = lambda q, Y: project_model(name, q, Y).pixels
    g = lambda q, u: unproject_model(name, q, u).rays
    one = lambda fn: (fn(p, X if fn is f else px), jax.vmap(jax.jacfwd(fn, 0))(p, X if fn is f else px),
                      jax.vmap(jax.jacrev(fn, 1))(p, X if fn is f else px))
    return one(f) + one(g)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("name", ["fisheye", "omnidir", "eucm", "double_sphere"])
def test_values_and_gradients_finite_on_the_axis_and_the_rim(name, dtype):
    p0 = WIDE[name].copy()
    if name == "omnidir":
        p0[6:] = 0  # no distortion: the rim of Θ is then at r² = 1/(ξ² − 1) exactly
    rim, p_rim = boundary_points(name, p0)
    p = jnp.asarray(np.stack([p0, p_rim]), dtype)
    X = jnp.asarray(np.r_[[[0.0, 0, 2]], rim], dtype)
    px = jnp.asarray(np.stack([p0[2:4], _rim_pixels(name, p0)]), dtype)
    out = _values_and_gradients(name, p, X, px)
    for a in out:
        assert a.dtype == dtype and bool(jnp.all(jnp.isfinite(a)))
    # On the axis: the principal point, the ray (0, 0, 1), and ∂(u, v)/∂(X, Y) = [[fx, s], [0, fy]]/(Z m), with
    # m = 1 + ξ for the models that project from (0, 0, −ξ) (omnidir, double sphere) and 1 otherwise (analytic).
    m, s = (1.0, 0.0)
    if name == "omnidir":
        m, s = 1 + p0[5], p0[4]
    elif name == "double_sphere":
        m = 1 + p0[4]
    elif name == "fisheye":
        s = p0[0] * p0[8]
    assert np.allclose(out[0][0], p0[2:4], atol=1e-3) and np.allclose(out[3][0], [0, 0, 1], atol=1e-6)
    assert np.allclose(np.asarray(out[2][0])[:, :2], np.array([[p0[0], s], [0, p0[1]]]) / (2 * m), rtol=1e-5)
    # The rim is where the mask changes: a point 1 mrad further off the axis is outside.
    t = np.arctan2(rim[0, 0], rim[0, 2]) + 1e-3
    assert not bool(project_model(name, p[1], jnp.asarray([np.sin(t), 0, np.cos(t)], dtype)).valid)


def test_registry_lists_every_model_and_refuses_others():
    assert {"pinhole", "radtan5", "rational8", "thin_prism", "tilted", "fisheye", "omnidir", "eucm",
            "double_sphere"} == set(CAMERA_MODELS)
    for name, m in CAMERA_MODELS.items():
        assert m.fields[:4] == ("fx", "fy", "cx", "cy") and len(m.defaults) == m.size == len(m.fields)
    assert CAMERA_MODELS["tilted"].fields[-6:] == ("s1", "s2", "s3", "s4", "tau_x", "tau_y")
    # The neutral values are a pinhole with fx = 1: pixels X/Z (analytic), except fisheye's equidistant lens.
    X = np.array([[0.3, -0.2, 1.5]])
    for name in set(CAMERA_MODELS) - {"fisheye"}:
        out = project(name, np.asarray(CAMERA_MODELS[name].defaults), X).pixels
        assert np.max(np.abs(np.asarray(out) - X[:, :2] / X[:, 2:])) <= 1e-15
    with pytest.raises(ValueError, match="`name`"):
        project_model("kannala", WIDE["fisheye"], X)
    with pytest.raises(ValueError, match="`params`"):
        project_model("fisheye", WIDE["omnidir"], X)
