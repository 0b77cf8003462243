"""Property tests (hypothesis) of the foundation, and batching over leading axes.

Properties: round trips quat <-> matrix, rotvec <-> matrix, ypr <-> matrix (away
from gimbal lock), frustum <-> fov <-> K; T^-1 T = I; q and -q give one matrix;
the canonical sign is unique. Batching: every function gives, on inputs of batch
shape (), (1,) and (3, 1, 2), and on broadcast shapes (3, 1) x (1, 2), what a
Python loop over the single elements gives.
"""

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import camfit

SETTINGS = settings(max_examples=50, deadline=None)
SIZE = (640, 480)

unit_floats = st.floats(-1.0, 1.0, allow_nan=False)
quats = arrays(np.float64, 4, elements=unit_floats).filter(lambda q: np.linalg.norm(q) > 0.1)
vec3 = arrays(np.float64, 3, elements=st.floats(-10.0, 10.0, allow_nan=False))
rotvecs = arrays(np.float64, 3, elements=st.floats(-3.0, 3.0, allow_nan=False)).filter(
    lambda w: np.linalg.norm(w) < np.pi - 1e-2
)


@st.composite
def frusta(draw):
    left = draw(st.floats(-1.3, 1.2))
    right = draw(st.floats(left + 0.05, 1.35))
    down = draw(st.floats(-1.3, 1.2))
    up = draw(st.floats(down + 0.05, 1.35))
    near = -draw(st.floats(1e-3, 5.0))
    far = near * draw(st.floats(1.01, 1e4))
    an = -near
    return np.array([an * np.tan(left), an * np.tan(right), an * np.tan(down), an * np.tan(up), near, far])


def assert_rotation(R, atol=1e-12):
    R = np.asarray(R)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=atol)
    assert abs(np.linalg.det(R) - 1.0) < atol


@SETTINGS
@given(quats)
def test_quat_matrix_round_trip(q):
    R = np.asarray(camfit.quat_to_matrix(q))
    assert_rotation(R)
    back = np.asarray(camfit.quat_from_matrix(R))
    u = np.asarray(camfit.geometry.quat_normalize(q))
    if abs(u[0]) > 1e-8:  # the canonical sign is decided by w; a w this small does not survive in R
        np.testing.assert_allclose(back, camfit.geometry.quat_canonical(u), atol=1e-12)
    else:
        assert min(np.abs(back - u).max(), np.abs(back + u).max()) < 1e-12
    assert back[0] >= 0
    np.testing.assert_allclose(camfit.quat_to_matrix(back), R, atol=1e-13)


@SETTINGS
@given(quats)
def test_q_and_minus_q_give_one_matrix(q):
    np.testing.assert_array_equal(np.asarray(camfit.quat_to_matrix(-q)), np.asarray(camfit.quat_to_matrix(q)))
    p = np.array([0.3, -1.0, 2.0])
    np.testing.assert_allclose(camfit.quat_rotate(-q, p), camfit.quat_rotate(q, p), atol=1e-14)


@SETTINGS
@given(quats)
def test_canonical_sign_unique(q):
    c = np.asarray(camfit.geometry.quat_canonical(q))
    np.testing.assert_array_equal(np.asarray(camfit.geometry.quat_canonical(-q)), c)
    np.testing.assert_array_equal(np.asarray(camfit.geometry.quat_canonical(c)), c)
    lead = c[np.flatnonzero(c)[0]]  # w, or the first non-zero of x, y, z when w = 0
    assert lead > 0
    assert c[0] >= 0


@SETTINGS
@given(rotvecs)
def test_rotvec_matrix_round_trip(w):
    R = np.asarray(camfit.rotvec_to_matrix(w))
    assert_rotation(R)
    np.testing.assert_allclose(camfit.matrix_to_rotvec(R), w, atol=1e-10)
    np.testing.assert_allclose(camfit.geometry.quat_log(camfit.geometry.quat_exp(w)), w, atol=1e-12)


@SETTINGS
@given(st.floats(-3.1, 3.1), st.floats(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3), st.floats(-3.1, 3.1))
def test_ypr_matrix_round_trip_away_from_lock(alpha, beta, gamma):
    R = np.asarray(camfit.ypr_to_matrix(alpha, beta, gamma))
    assert_rotation(R)
    out = camfit.matrix_to_ypr(R)
    assert not bool(out.gimbal_lock)
    np.testing.assert_allclose([out.yaw, out.pitch, out.roll], [alpha, beta, gamma], atol=1e-9)


@SETTINGS
@given(frusta())
def test_frustum_fov_intrinsics_round_trips(fr):
    fov = camfit.camera.frustum_to_fov(fr)
    np.testing.assert_allclose(camfit.fov_to_frustum(fov, fr[4], fr[5]), fr, rtol=1e-14, atol=1e-15 * np.abs(fr).max())
    K = camfit.frustum_to_intrinsics(fr, SIZE)
    np.testing.assert_allclose(camfit.intrinsics_to_frustum(K, SIZE, fr[4], fr[5]), fr, rtol=1e-13, atol=1e-14 * np.abs(fr[:4]).max())


@SETTINGS
@given(quats, vec3)
def test_rigid_inverse_times_T_is_identity(q, t):
    T = camfit.rigid_transform(camfit.quat_to_matrix(q), t)
    inv = camfit.rigid_inverse(T)
    np.testing.assert_allclose(inv @ T, np.eye(4), atol=1e-13)
    np.testing.assert_allclose(T @ inv, np.eye(4), atol=1e-13)


@SETTINGS
@given(vec3, vec3, vec3)
def test_look_at_is_a_rotation_looking_at_the_target(e, p, u):
    if np.linalg.norm(p - e) < 1e-3:
        p = e + np.array([0.0, 0.0, -1.0])
    R = np.asarray(camfit.camera.look_at_rotation(e, p, u))
    assert_rotation(R, atol=1e-12)
    np.testing.assert_allclose(R[:, 2], -(p - e) / np.linalg.norm(p - e), atol=1e-12)


# ---- batching: one jitted program evaluates every function, so each batch shape compiles once.

def _quat(rng, b):
    return rng.normal(size=b + (4,))


def _rot(rng, b):
    return np.asarray(camfit.quat_to_matrix(_quat(rng, b)))


def _rigid(rng, b):
    return np.asarray(camfit.rigid_transform(_rot(rng, b), rng.normal(size=b + (3,))))


def _frustum(rng, b):
    l = -rng.uniform(0.1, 1.0, b)
    r = rng.uniform(0.1, 1.0, b)
    bot = -rng.uniform(0.1, 1.0, b)
    t = rng.uniform(0.1, 1.0, b)
    n = -rng.uniform(0.1, 1.0, b)
    return np.stack([l, r, bot, t, n, n * 10], -1)


def _points_in_front(rng, b):
    T = _rigid(rng, b)
    p_eye = np.concatenate([rng.uniform(-0.5, 0.5, b + (2,)), -rng.uniform(1, 5, b + (1,))], -1)
    return T, np.asarray(camfit.transform_points(camfit.rigid_inverse(T), p_eye))


def batch_inputs(b, seed=0):
    """One input set of batch shape ``b`` for every function in BATCHED."""
    rng = np.random.default_rng(seed)
    T, pts = _points_in_front(rng, b)
    fr = _frustum(rng, b)
    return {
        "theta": rng.normal(size=b), "a": rng.normal(size=b), "b": rng.normal(size=b), "c": rng.normal(size=b),
        "q1": _quat(rng, b), "q2": _quat(rng, b), "p": rng.normal(size=b + (3,)), "w": rng.normal(size=b + (3,)),
        "R": _rot(rng, b), "T1": _rigid(rng, b), "T2": _rigid(rng, b), "e": rng.normal(size=b + (3,)),
        "target": rng.normal(size=b + (3,)) + 5, "up": rng.normal(size=b + (3,)), "fr": fr,
        "fov": np.asarray(camfit.camera.frustum_to_fov(fr)), "ipd": rng.uniform(0.05, 0.08, b), "T": T, "pts": pts,
        "v4": np.concatenate([rng.normal(size=b + (3,)), rng.uniform(1, 2, b + (1,))], -1),
        "pix": rng.uniform(0, 400, b + (2,)), "K": np.asarray(camfit.frustum_to_intrinsics(fr, SIZE)),
        "t01": rng.uniform(0, 1, b),
    }


BATCHED = {
    "rotation_2d": lambda x: camfit.geometry.rotation_2d(x["theta"]),
    "rotation_roll": lambda x: camfit.geometry.rotation_roll(x["a"]),
    "rotation_pitch": lambda x: camfit.geometry.rotation_pitch(x["b"]),
    "rotation_yaw": lambda x: camfit.geometry.rotation_yaw(x["c"]),
    "ypr_to_matrix": lambda x: camfit.ypr_to_matrix(x["a"], x["b"], x["c"]),
    "matrix_to_ypr": lambda x: tuple(camfit.matrix_to_ypr(x["R"])),
    "quat_multiply": lambda x: camfit.quat_multiply(x["q1"], x["q2"]),
    "quat_conjugate": lambda x: camfit.geometry.quat_conjugate(x["q1"]),
    "quat_inverse": lambda x: camfit.geometry.quat_inverse(x["q1"]),
    "quat_normalize": lambda x: camfit.geometry.quat_normalize(x["q1"]),
    "quat_canonical": lambda x: camfit.geometry.quat_canonical(x["q1"]),
    "quat_rotate": lambda x: camfit.quat_rotate(x["q1"], x["p"]),
    "quat_to_matrix": lambda x: camfit.quat_to_matrix(x["q1"]),
    "quat_from_matrix": lambda x: camfit.quat_from_matrix(x["R"]),
    "quat_from_axis_angle": lambda x: camfit.quat_from_axis_angle(x["p"], x["a"]),
    "quat_to_axis_angle": lambda x: camfit.geometry.quat_to_axis_angle(x["q1"]),
    "quat_exp": lambda x: camfit.geometry.quat_exp(x["w"]),
    "quat_log": lambda x: camfit.geometry.quat_log(x["q1"]),
    "quat_slerp": lambda x: camfit.quat_slerp(x["q1"], x["q2"], x["t01"]),
    "rotvec_to_matrix": lambda x: camfit.rotvec_to_matrix(x["w"]),
    "matrix_to_rotvec": lambda x: camfit.matrix_to_rotvec(x["R"]),
    "translation_matrix": lambda x: camfit.geometry.translation_matrix(x["p"]),
    "rigid_transform": lambda x: camfit.rigid_transform(x["R"], x["p"]),
    "rigid_inverse": lambda x: camfit.rigid_inverse(x["T1"]),
    "rigid_rotation": lambda x: camfit.geometry.rigid_rotation(x["T1"]),
    "rigid_translation": lambda x: camfit.geometry.rigid_translation(x["T1"]),
    "compose": lambda x: camfit.geometry.compose(x["T1"], x["T2"]),
    "transform_points": lambda x: camfit.transform_points(x["T1"], x["p"]),
    "eye_transform": lambda x: camfit.eye_transform(x["e"], x["R"]),
    "look_at_rotation": lambda x: camfit.camera.look_at_rotation(x["e"], x["target"], x["up"]),
    "look_at": lambda x: camfit.look_at(x["e"], x["target"], x["up"]),
    "frustum_to_fov": lambda x: camfit.camera.frustum_to_fov(x["fr"]),
    "fov_to_frustum": lambda x: camfit.fov_to_frustum(x["fov"], x["fr"][..., 4], x["fr"][..., 5]),
    "perspective_project": lambda x: camfit.camera.perspective_project(x["p"], x["a"]),
    "orthographic_project": lambda x: camfit.camera.orthographic_project(x["p"]),
    "perspective_matrix": lambda x: camfit.camera.perspective_matrix(x["fr"][..., 4], x["fr"][..., 5]),
    "box_to_cube_matrix": lambda x: camfit.camera.box_to_cube_matrix(x["fr"]),
    "canonical_view_matrix": lambda x: camfit.camera.canonical_view_matrix(x["fr"]),
    "homogeneous_divide": lambda x: camfit.camera.homogeneous_divide(x["v4"]),
    "chain_matrix": lambda x: camfit.camera.chain_matrix(x["T"], x["fr"], SIZE, T_world_model=x["T2"], ipd=x["ipd"], which="left"),
    "project": lambda x: tuple(camfit.project(x["pts"], x["T"], x["fr"], SIZE, ipd=x["ipd"], which="right")),
    "stereo_offset": lambda x: camfit.camera.stereo_offset(x["ipd"], "left"),
    "stereo_eye_transform": lambda x: camfit.camera.stereo_eye_transform(x["T"], x["ipd"], "right"),
    "frustum_to_intrinsics": lambda x: camfit.frustum_to_intrinsics(x["fr"], SIZE),
    "intrinsics_to_frustum": lambda x: camfit.intrinsics_to_frustum(x["K"], SIZE, x["fr"][..., 4], x["fr"][..., 5]),
    "eye_to_opencv": lambda x: tuple(camfit.eye_to_opencv(x["T"], x["fr"], SIZE, ipd=x["ipd"], which="left")),
    "opencv_to_eye": lambda x: camfit.opencv_to_eye(x["K"], x["w"], x["p"], SIZE, x["fr"][..., 4], x["fr"][..., 5], ipd=x["ipd"], which="right"),
    "seed_to_opencv_pixels": lambda x: camfit.camera.seed_to_opencv_pixels(x["pix"], SIZE),
    "opencv_to_seed_pixels": lambda x: camfit.camera.opencv_to_seed_pixels(x["pix"], SIZE),
}

ALL = jax.jit(lambda x: {name: f(x) for name, f in BATCHED.items()})


def index(tree, i):
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[i], tree)


@pytest.mark.parametrize("batch", [(), (1,), (3, 1, 2)], ids=str)
def test_every_function_batches_like_a_loop(batch):
    x = batch_inputs(batch, seed=len(batch))
    out = ALL(x)
    for i in np.ndindex(batch):
        single = ALL(index(x, i))  # batch shape (): the same compiled program every time
        for name in BATCHED:
            got, want = index(out[name], i), single[name]
            for g, w in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
                assert g.shape == np.shape(w), name
                np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12, err_msg=name)


def test_broadcasting_between_batch_shapes():
    rng = np.random.default_rng(5)
    q1, q2 = rng.normal(size=(3, 1, 4)), rng.normal(size=(1, 2, 4))
    pts = rng.normal(size=(1, 2, 3))
    T = _rigid(rng, (3, 1))
    fr = _frustum(rng, (3, 1))
    T_eye, _ = _points_in_front(rng, (3, 1))

    def f(q1, q2, T, pts, T_eye, fr):
        p = camfit.project(pts, T_eye, fr, SIZE)
        return (camfit.quat_multiply(q1, q2), camfit.quat_rotate(q1, pts), camfit.transform_points(T, pts),
                p.pixels, p.in_front)

    f = jax.jit(f)  # one program for the (3,1) x (1,2) shapes, one for single elements
    prod, rot, moved, pix, front = (np.asarray(a) for a in f(q1, q2, T, pts, T_eye, fr))
    assert prod.shape == (3, 2, 4) and rot.shape == (3, 2, 3) and moved.shape == (3, 2, 3)
    assert pix.shape == (3, 2, 2) and front.shape == (3, 2)
    for i in range(3):
        for j in range(2):
            single = f(q1[i, 0], q2[0, j], T[i, 0], pts[0, j], T_eye[i, 0], fr[i, 0])
            for got, want in zip((prod, rot, moved, pix, front), single):
                np.testing.assert_allclose(got[i, j], want, rtol=1e-13, atol=1e-13)
