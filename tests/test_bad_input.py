"""Bad input: wrong shapes raise ValueError naming the argument; the non-unit quaternion policy;
bad frusta; look-at with a zero-length view; float32 inputs stay float32.

The quaternion policy is the one documented in camfit/_quaternion.py: functions
that read a quaternion as a rotation normalise it first; the zero quaternion
raises ValueError when concrete and is read as the identity (with finite
gradients) under tracing.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camfit

FR = np.array([-0.3, 0.5, -0.2, 0.25, -0.4, -30.0])
SIZE = (64, 48)
Q = np.array([0.5, -0.1, 0.7, 0.2])
P = np.array([0.1, 0.2, -2.0])
K = np.asarray(camfit.frustum_to_intrinsics(FR, SIZE))
I4, I3 = np.eye(4), np.eye(3)

WRONG_SHAPES = [
    ("quat_multiply q1", lambda: camfit.quat_multiply(np.ones(3), Q), "q1"),
    ("quat_multiply q2", lambda: camfit.quat_multiply(Q, np.ones(5)), "q2"),
    ("quat_conjugate", lambda: camfit.geometry.quat_conjugate(np.ones((2, 3))), "q"),
    ("quat_inverse", lambda: camfit.geometry.quat_inverse(np.ones(3)), "q"),
    ("quat_normalize", lambda: camfit.geometry.quat_normalize(np.ones(2)), "q"),
    ("quat_canonical", lambda: camfit.geometry.quat_canonical(np.ones(3)), "q"),
    ("quat_rotate q", lambda: camfit.quat_rotate(np.ones(3), P), "q"),
    ("quat_rotate p", lambda: camfit.quat_rotate(Q, np.ones(4)), "p"),
    ("quat_to_matrix", lambda: camfit.quat_to_matrix(np.ones((4, 1))), "q"),
    ("quat_from_matrix", lambda: camfit.quat_from_matrix(np.ones((3, 4))), "R"),
    ("quat_from_axis_angle", lambda: camfit.quat_from_axis_angle(np.ones(4), 1.0), "axis"),
    ("quat_to_axis_angle", lambda: camfit.geometry.quat_to_axis_angle(np.ones(3)), "q"),
    ("quat_exp", lambda: camfit.geometry.quat_exp(np.ones(4)), "rotvec"),
    ("quat_log", lambda: camfit.geometry.quat_log(np.ones(3)), "q"),
    ("quat_slerp q0", lambda: camfit.quat_slerp(np.ones(3), Q, 0.5), "q0"),
    ("quat_slerp q1", lambda: camfit.quat_slerp(Q, np.ones(5), 0.5), "q1"),
    ("rotvec_to_matrix", lambda: camfit.rotvec_to_matrix(np.ones(4)), "rotvec"),
    ("matrix_to_rotvec", lambda: camfit.matrix_to_rotvec(np.ones(3)), "R"),
    ("matrix_to_ypr", lambda: camfit.matrix_to_ypr(I4), "R"),
    ("ypr_to_matrix broadcast", lambda: camfit.ypr_to_matrix(np.zeros(2), np.zeros(3), 0.0), "pitch"),
    ("rotation_2d not numbers", lambda: camfit.geometry.rotation_2d("half a turn"), "theta"),
    ("classify_linear_map", lambda: camfit.geometry.classify_linear_map(I4), "M"),
    ("translation_matrix", lambda: camfit.geometry.translation_matrix(np.ones(4)), "t"),
    ("rigid_transform R", lambda: camfit.rigid_transform(I4, P), "R"),
    ("rigid_transform t", lambda: camfit.rigid_transform(I3, np.ones(2)), "t"),
    ("rigid_inverse", lambda: camfit.rigid_inverse(I3), "T"),
    ("rigid_rotation", lambda: camfit.geometry.rigid_rotation(I3), "T"),
    ("rigid_translation", lambda: camfit.geometry.rigid_translation(np.ones(4)), "T"),
    ("compose", lambda: camfit.geometry.compose(I4, I3), "transforms[1]"),
    ("compose empty", lambda: camfit.geometry.compose(), "transforms"),
    ("transform_points T", lambda: camfit.transform_points(I3, P), "T"),
    ("transform_points points", lambda: camfit.transform_points(I4, np.ones(4)), "points"),
    ("eye_transform position", lambda: camfit.eye_transform(np.ones(2), I3), "position"),
    ("eye_transform R", lambda: camfit.eye_transform(P, I4), "R_world_eye"),
    ("look_at position", lambda: camfit.look_at(np.ones(4), P, P), "position"),
    ("look_at target", lambda: camfit.look_at(P, np.ones(2), P), "target"),
    ("look_at up", lambda: camfit.look_at(P, -P, np.ones(2)), "up"),
    ("frustum_to_fov", lambda: camfit.camera.frustum_to_fov(FR[:5]), "frustum"),
    ("fov_to_frustum", lambda: camfit.fov_to_frustum(np.ones(3), -1.0, -2.0), "fov"),
    ("box_to_cube_matrix", lambda: camfit.camera.box_to_cube_matrix(np.ones(7)), "frustum"),
    ("canonical_view_matrix", lambda: camfit.camera.canonical_view_matrix(FR[None, :4]), "frustum"),
    ("perspective_matrix broadcast", lambda: camfit.camera.perspective_matrix(-np.ones(2), -np.ones(3)), "far"),
    ("perspective_project", lambda: camfit.camera.perspective_project(np.ones(2), -1.0), "points_eye"),
    ("orthographic_project", lambda: camfit.camera.orthographic_project(np.ones(4)), "points_eye"),
    ("homogeneous_divide", lambda: camfit.camera.homogeneous_divide(np.ones(3)), "v"),
    ("viewport_matrix", lambda: camfit.camera.viewport_matrix((640,)), "image_size"),
    ("project points", lambda: camfit.project(np.ones(2), I4, FR, SIZE), "points_world"),
    ("project T", lambda: camfit.project(P, I3, FR, SIZE), "T_eye_world"),
    ("project frustum", lambda: camfit.project(P, I4, FR[:5], SIZE), "frustum"),
    ("project image_size", lambda: camfit.project(P, I4, FR, (64, 48, 3)), "image_size"),
    ("project image_size float", lambda: camfit.project(P, I4, FR, (64.5, 48)), "image_size"),
    ("project image_size zero", lambda: camfit.project(P, I4, FR, (0, 48)), "image_size"),
    ("project which", lambda: camfit.project(P, I4, FR, SIZE, ipd=0.06, which="middle"), "which"),
    ("project ipd missing", lambda: camfit.project(P, I4, FR, SIZE, which="left"), "ipd"),
    ("project T_world_model", lambda: camfit.project(P, I4, FR, SIZE, T_world_model=I3), "T_world_model"),
    ("chain_matrix T", lambda: camfit.camera.chain_matrix(np.ones((4, 3)), FR, SIZE), "T_eye_world"),
    ("chain_matrix T_world_model", lambda: camfit.camera.chain_matrix(I4, FR, SIZE, T_world_model=I3), "T_world_model"),
    ("stereo_offset which", lambda: camfit.camera.stereo_offset(0.064, "center"), "which"),
    ("stereo_eye_transform T", lambda: camfit.camera.stereo_eye_transform(I3, 0.064, "left"), "T_cyc_world"),
    ("frustum_to_intrinsics", lambda: camfit.frustum_to_intrinsics(FR[:4], SIZE), "frustum"),
    ("intrinsics_to_frustum K", lambda: camfit.intrinsics_to_frustum(K[:2], SIZE, -1.0, -2.0), "K"),
    ("eye_to_opencv T", lambda: camfit.eye_to_opencv(I3, FR, SIZE), "T_eye_world"),
    ("eye_to_opencv frustum", lambda: camfit.eye_to_opencv(I4, FR[:3], SIZE), "frustum"),
    ("opencv_to_eye rvec", lambda: camfit.opencv_to_eye(K, np.ones(4), P, SIZE, -1.0, -2.0), "rvec"),
    ("opencv_to_eye tvec", lambda: camfit.opencv_to_eye(K, P, np.ones(2), SIZE, -1.0, -2.0), "tvec"),
    ("opencv_to_eye ipd missing", lambda: camfit.opencv_to_eye(K, P, P, SIZE, -1.0, -2.0, which="right"), "ipd"),
    ("seed_to_opencv_pixels", lambda: camfit.camera.seed_to_opencv_pixels(np.ones(3), SIZE), "pixels_seed"),
    ("opencv_to_seed_pixels", lambda: camfit.camera.opencv_to_seed_pixels(np.ones((2, 1)), SIZE), "pixels"),
]


@pytest.mark.parametrize("what,call,arg", WRONG_SHAPES, ids=[w[0] for w in WRONG_SHAPES])
def test_bad_shapes_raise_value_error_naming_the_argument(what, call, arg):
    with pytest.raises(ValueError) as info:
        call()
    assert f"`{arg}`" in str(info.value)


def test_non_numbers_are_rejected_by_name():
    with pytest.raises(ValueError, match="`q`"):
        camfit.quat_to_matrix(np.array([1j, 0, 0, 0]))
    with pytest.raises(ValueError, match="`points_world`"):
        camfit.project(np.array([True, False, True]), I4, FR, SIZE)


# ---- the non-unit quaternion policy


@pytest.mark.parametrize("scale", [1e-3, 0.5, 3.0, -2.0, 1e4])
def test_non_unit_quaternions_are_normalised(scale):
    u = Q / np.linalg.norm(Q)
    q = scale * Q
    np.testing.assert_allclose(camfit.quat_to_matrix(q), camfit.quat_to_matrix(u), atol=1e-14)
    np.testing.assert_allclose(camfit.quat_rotate(q, P), camfit.quat_rotate(u, P), atol=1e-14)
    np.testing.assert_allclose(camfit.geometry.quat_log(q), camfit.geometry.quat_log(u), atol=1e-14)
    axis, angle = camfit.geometry.quat_to_axis_angle(q)
    axis_u, angle_u = camfit.geometry.quat_to_axis_angle(u)
    np.testing.assert_allclose(axis, axis_u, atol=1e-14)
    assert float(angle) == pytest.approx(float(angle_u), abs=1e-14)
    # slerp starts at q0's sign (-q is the same rotation), so compare the rotations.
    np.testing.assert_allclose(
        camfit.quat_to_matrix(camfit.quat_slerp(q, 2 * q[::-1], 0.3)),
        camfit.quat_to_matrix(camfit.quat_slerp(u, u[::-1], 0.3)), atol=1e-14,
    )
    np.testing.assert_allclose(np.linalg.norm(camfit.geometry.quat_normalize(q)), 1.0, atol=1e-15)


def test_algebraic_functions_keep_the_norm():
    # quat_multiply and quat_conjugate work on any quaternion; quat_inverse is q*/|q|^2.
    a, b = 2.0 * Q, np.array([0.0, 3.0, 0.0, 4.0])
    assert np.linalg.norm(camfit.quat_multiply(a, b)) == pytest.approx(np.linalg.norm(a) * np.linalg.norm(b), rel=1e-14)
    np.testing.assert_allclose(camfit.geometry.quat_inverse(b), np.asarray(camfit.geometry.quat_conjugate(b)) / 25.0, atol=1e-16)


ZERO_Q_CALLS = [
    ("quat_normalize", lambda z: camfit.geometry.quat_normalize(z), "q"),
    ("quat_inverse", lambda z: camfit.geometry.quat_inverse(z), "q"),
    ("quat_to_matrix", lambda z: camfit.quat_to_matrix(z), "q"),
    ("quat_rotate", lambda z: camfit.quat_rotate(z, P), "q"),
    ("quat_to_axis_angle", lambda z: camfit.geometry.quat_to_axis_angle(z), "q"),
    ("quat_log", lambda z: camfit.geometry.quat_log(z), "q"),
    ("quat_slerp q0", lambda z: camfit.quat_slerp(z, Q, 0.5), "q0"),
    ("quat_slerp q1", lambda z: camfit.quat_slerp(Q, z, 0.5), "q1"),
]


@pytest.mark.parametrize("what,call,arg", ZERO_Q_CALLS, ids=[c[0] for c in ZERO_Q_CALLS])
def test_zero_quaternion_raises_when_concrete(what, call, arg):
    with pytest.raises(ValueError, match=f"`{arg}` holds a zero quaternion"):
        call(np.zeros(4))
    with pytest.raises(ValueError, match="zero quaternion"):  # one zero in a batch is enough
        call(np.stack([Q, np.zeros(4)]))


def test_zero_quaternion_under_tracing_is_the_identity_with_finite_gradients():
    def traced(z):
        g = jax.grad(lambda q: jnp.sum(camfit.quat_to_matrix(q) ** 2) + jnp.sum(camfit.quat_rotate(q, P)))(z)
        return camfit.quat_to_matrix(z), camfit.geometry.quat_normalize(z), camfit.quat_rotate(z, P), g

    R, u, p, g = (np.asarray(a) for a in jax.jit(traced)(jnp.zeros(4)))
    np.testing.assert_array_equal(R, np.eye(3))
    np.testing.assert_array_equal(u, [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(p, P)
    assert np.all(np.isfinite(g))


# ---- bad frusta

BAD_FRUSTA = {
    "n = 0": [-1, 1, -1, 1, 0.0, -10],
    "n > 0 (OpenGL's positive distance)": [-1, 1, -1, 1, 0.1, 10],
    "l = r": [0.5, 0.5, -1, 1, -1, -10],
    "l > r": [1, -1, -1, 1, -1, -10],
    "b = t": [-1, 1, 0.2, 0.2, -1, -10],
    "b > t": [-1, 1, 1, -1, -1, -10],
    "f = n": [-1, 1, -1, 1, -1, -1],
    "f beyond the eye side of n": [-1, 1, -1, 1, -1, -0.5],
    "NaN": [-1, 1, -1, np.nan, -1, -10],
    "inf": [-1, np.inf, -1, 1, -1, -10],
}


@pytest.mark.parametrize("fr", list(BAD_FRUSTA.values()), ids=list(BAD_FRUSTA))
def test_bad_frustum_raises(fr):
    fr = np.array(fr, dtype=float)
    for call in (
        lambda: camfit.camera.check_frustum(fr),
        lambda: camfit.make_frustum(*fr),
        lambda: camfit.camera.frustum_to_fov(fr),
        lambda: camfit.frustum_to_intrinsics(fr, SIZE),
        lambda: camfit.project(P, I4, fr, SIZE),
        lambda: camfit.camera.box_to_cube_matrix(np.stack([FR, fr])),  # one bad frustum in a batch
    ):
        with pytest.raises(ValueError, match="`frustum`"):
            call()


def test_bad_fov_and_intrinsics_raise():
    with pytest.raises(ValueError, match="`fov`"):
        camfit.fov_to_frustum(np.array([-0.5, np.pi / 2, 0.5, -0.5]), -1.0, -10.0)  # 90 degrees to one side
    with pytest.raises(ValueError, match="`fov`"):
        camfit.fov_to_frustum(np.array([0.5, -0.5, 0.5, -0.5]), -1.0, -10.0)  # left > right
    with pytest.raises(ValueError, match="`frustum`"):
        camfit.fov_to_frustum(np.array([-0.5, 0.5, 0.5, -0.5]), 1.0, 10.0)  # OpenGL-style positive near/far
    skewed = K.copy()
    skewed[0, 1] = 0.1
    with pytest.raises(ValueError, match="`K`"):
        camfit.intrinsics_to_frustum(skewed, SIZE, -1.0, -10.0)
    flipped = K.copy()
    flipped[1, 1] = -flipped[1, 1]
    with pytest.raises(ValueError, match="`K`"):
        camfit.intrinsics_to_frustum(flipped, SIZE, -1.0, -10.0)


# ---- look-at with a zero-length view direction


def test_look_at_target_equal_to_position_raises():
    e = np.array([1.0, 2.0, 3.0])
    for call in (camfit.look_at, camfit.camera.look_at_rotation):
        with pytest.raises(ValueError, match="`target`.*`position`"):
            call(e, e.copy(), np.array([0.0, 1.0, 0.0]))
        with pytest.raises(ValueError, match="`target`"):  # one eye of a batch
            call(np.stack([e, e]), np.stack([e + 1, e]), np.array([0.0, 1.0, 0.0]))
    # Under tracing the look direction falls back to world -z (documented), with finite values.
    R = jax.jit(camfit.camera.look_at_rotation)(e, e, jnp.array([0.0, 1.0, 0.0]))
    np.testing.assert_allclose(R, np.eye(3), atol=1e-15)


# ---- float32 in, float32 out

F32 = np.float32


def f32(x):
    return np.asarray(x, dtype=F32)


def test_float32_inputs_stay_float32_eager():
    T = f32(camfit.look_at(np.array([0.1, 0.2, 1.0]), np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0])))
    proj = camfit.project(f32([[0.1, 0.0, -1.0], [0.0, 0.1, -3.0]]), T, f32(FR), SIZE, ipd=F32(0.064), which="left")
    for field in ("pixels", "pixels_seed", "ndc", "depth"):
        assert getattr(proj, field).dtype == jnp.float32, field
    # float32 agrees with float64 to float32 precision.
    ref = camfit.project(np.array([[0.1, 0.0, -1.0], [0.0, 0.1, -3.0]]), np.asarray(T, float), FR, SIZE, ipd=0.064, which="left")
    np.testing.assert_allclose(proj.pixels, ref.pixels, atol=1e-3)
    cam = camfit.eye_to_opencv(T, f32(FR), SIZE, ipd=F32(0.064), which="right")
    assert all(x.dtype == jnp.float32 for x in cam)


FLOAT32_CALLS = {
    "rotation_2d": lambda: camfit.geometry.rotation_2d(F32(0.3)),
    "ypr_to_matrix": lambda: camfit.ypr_to_matrix(F32(0.1), F32(0.2), F32(0.3)),
    "matrix_to_ypr": lambda: tuple(camfit.matrix_to_ypr(f32(I3)))[:3],
    "quat_multiply": lambda: camfit.quat_multiply(f32(Q), f32(Q)),
    "quat_inverse": lambda: camfit.geometry.quat_inverse(f32(Q)),
    "quat_canonical": lambda: camfit.geometry.quat_canonical(f32(-Q)),
    "quat_rotate": lambda: camfit.quat_rotate(f32(Q), f32(P)),
    "quat_to_matrix": lambda: camfit.quat_to_matrix(f32(Q)),
    "quat_from_matrix": lambda: camfit.quat_from_matrix(f32(I3)),
    "quat_from_axis_angle": lambda: camfit.quat_from_axis_angle(f32(P), F32(1.0)),
    "quat_to_axis_angle": lambda: camfit.geometry.quat_to_axis_angle(f32(Q)),
    "quat_exp": lambda: camfit.geometry.quat_exp(f32(P)),
    "quat_log": lambda: camfit.geometry.quat_log(f32(Q)),
    "quat_slerp": lambda: camfit.quat_slerp(f32(Q), f32(Q[::-1]), F32(0.3)),
    "rotvec_to_matrix": lambda: camfit.rotvec_to_matrix(f32(P)),
    "matrix_to_rotvec": lambda: camfit.matrix_to_rotvec(f32(I3)),
    "translation_matrix": lambda: camfit.geometry.translation_matrix(f32(P)),
    "rigid_transform": lambda: camfit.rigid_transform(f32(I3), f32(P)),
    "rigid_inverse": lambda: camfit.rigid_inverse(f32(I4)),
    "compose": lambda: camfit.geometry.compose(f32(I4), f32(I4)),
    "transform_points": lambda: camfit.transform_points(f32(I4), f32(P)),
    "eye_transform": lambda: camfit.eye_transform(f32(P), f32(I3)),
    "look_at_rotation": lambda: camfit.camera.look_at_rotation(f32(P), f32(-P), f32([0, 1, 0])),
    "frustum_to_fov": lambda: camfit.camera.frustum_to_fov(f32(FR)),
    "fov_to_frustum": lambda: camfit.fov_to_frustum(f32([-0.5, 0.5, 0.4, -0.4]), F32(-1.0), F32(-10.0)),
    "perspective_project": lambda: camfit.camera.perspective_project(f32(P), F32(-1.0)),
    "perspective_matrix": lambda: camfit.camera.perspective_matrix(F32(-1.0), F32(-10.0)),
    "box_to_cube_matrix": lambda: camfit.camera.box_to_cube_matrix(f32(FR)),
    "canonical_view_matrix": lambda: camfit.camera.canonical_view_matrix(f32(FR)),
    "homogeneous_divide": lambda: camfit.camera.homogeneous_divide(f32([1, 2, 3, 4])),
    "viewport_matrix": lambda: camfit.camera.viewport_matrix(SIZE, dtype=jnp.float32),
    "chain_matrix": lambda: camfit.camera.chain_matrix(f32(I4), f32(FR), SIZE, ipd=F32(0.06), which="left"),
    "stereo_offset": lambda: camfit.camera.stereo_offset(F32(0.064), "right"),
    "frustum_to_intrinsics": lambda: camfit.frustum_to_intrinsics(f32(FR), SIZE),
    "intrinsics_to_frustum": lambda: camfit.intrinsics_to_frustum(f32(K), SIZE, F32(-0.4), F32(-30.0)),
    "opencv_to_eye": lambda: camfit.opencv_to_eye(f32(K), f32(P), f32(P), SIZE, F32(-0.4), F32(-30.0)),
    "seed_to_opencv_pixels": lambda: camfit.camera.seed_to_opencv_pixels(f32([1, 2]), SIZE),
}


def test_float32_inputs_stay_float32_everywhere():
    # One traced program over all the calls (cheap to compile once); the dtypes are those of eager calls.
    outs = jax.jit(lambda: {name: call() for name, call in FLOAT32_CALLS.items()})()
    for name, out in outs.items():
        for leaf in jax.tree_util.tree_leaves(out):
            assert leaf.dtype == jnp.float32, name


# ---- issue 12: NaN / infinite inputs are refused by name outside jit (defect 11); negative IPD (defect 2)

NAN3 = np.array([0.1, np.nan, -2.0])
INF4 = np.array([1.0, 0.0, np.inf, 0.0])
NON_FINITE = [
    ("look_at position", lambda: camfit.look_at(NAN3, P, np.array([0, 1.0, 0])), "position"),
    ("look_at target", lambda: camfit.look_at(P, NAN3, np.array([0, 1.0, 0])), "target"),
    ("look_at up", lambda: camfit.look_at(P, -P, np.array([0, np.inf, 0])), "up"),
    ("eye_transform position", lambda: camfit.eye_transform(NAN3, I3), "position"),
    ("project points", lambda: camfit.project(NAN3, I4, FR, SIZE), "points_world"),
    ("project T", lambda: camfit.project(P, np.where(I4 == 1, np.inf, 0), FR, SIZE), "T_eye_world"),
    ("project T_world_model", lambda: camfit.project(P, I4, FR, SIZE, T_world_model=I4 * np.nan), "T_world_model"),
    ("project ipd", lambda: camfit.project(P, I4, FR, SIZE, ipd=np.nan, which="left"), "ipd"),
    ("quat_multiply", lambda: camfit.quat_multiply(Q, INF4), "q2"),
    ("quat_conjugate", lambda: camfit.geometry.quat_conjugate(INF4), "q"),
    ("quat_inverse", lambda: camfit.geometry.quat_inverse(INF4), "q"),
    ("quat_normalize", lambda: camfit.geometry.quat_normalize(INF4), "q"),
    ("quat_canonical", lambda: camfit.geometry.quat_canonical(INF4), "q"),
    ("quat_rotate q", lambda: camfit.quat_rotate(INF4, P), "q"),
    ("quat_rotate p", lambda: camfit.quat_rotate(Q, NAN3), "p"),
    ("quat_to_matrix", lambda: camfit.quat_to_matrix(INF4), "q"),
    ("quat_from_matrix", lambda: camfit.quat_from_matrix(I3 * np.nan), "R"),
    ("quat_from_axis_angle axis", lambda: camfit.quat_from_axis_angle(NAN3, 1.0), "axis"),
    ("quat_from_axis_angle angle", lambda: camfit.quat_from_axis_angle(P, np.inf), "angle"),
    ("quat_to_axis_angle", lambda: camfit.geometry.quat_to_axis_angle(INF4), "q"),
    ("quat_exp", lambda: camfit.geometry.quat_exp(NAN3), "rotvec"),
    ("quat_log", lambda: camfit.geometry.quat_log(INF4), "q"),
    ("quat_slerp q0", lambda: camfit.quat_slerp(INF4, Q, 0.5), "q0"),
    ("quat_slerp t", lambda: camfit.quat_slerp(Q, Q, np.nan), "t"),
    ("matrix_to_ypr", lambda: camfit.matrix_to_ypr(I3 * np.nan), "R"),
]


@pytest.mark.parametrize("what,call,arg", NON_FINITE, ids=[w[0] for w in NON_FINITE])
def test_non_finite_inputs_raise_naming_the_argument(what, call, arg):
    with pytest.raises(ValueError, match=f"`{arg}` holds NaN or infinite"):
        call()


def test_non_finite_under_jit_gives_nan_not_a_number():
    """Under jit nothing can be checked: NaN in gives NaN out (documented), never a plausible value."""
    out = jax.jit(camfit.quat_to_matrix)(jnp.asarray(INF4))
    assert not np.any(np.isfinite(np.asarray(out)[1:]))
    pr = jax.jit(lambda p: camfit.project(p, I4, FR, SIZE))(jnp.asarray(NAN3))
    assert np.all(np.isnan(np.asarray(pr.pixels))) and not bool(pr.in_frustum)
    T = jax.jit(camfit.look_at)(jnp.asarray(NAN3), jnp.asarray(P), jnp.array([0, 1.0, 0]))
    assert np.any(np.isnan(np.asarray(T)))


def test_negative_ipd_is_refused_by_project():
    """Defect 2: the CLI refused `ipd` < 0 but `camfit.project(..., ipd=-0.06)` returned pixels."""
    with pytest.raises(ValueError, match="`ipd` must not be negative"):
        camfit.project(P, I4, FR, SIZE, ipd=-0.06, which="left")
    with pytest.raises(ValueError, match="`ipd` must not be negative"):
        camfit.camera.chain_matrix(I4, FR, SIZE, ipd=-0.06, which="right")


# ---- issue 12: the command line refuses bad input by name: exit 2, one line, nothing written, no traceback

def _problem_doc():
    from fit_scenes import H, W, make_scene

    obs, pts, _ = make_scene(np.random.default_rng(5), stereo=True, n_points=12, noise=0.3)
    return {"image_size": [W, H], "points": np.asarray(pts).tolist(), "observations": obs}


def _result_doc():
    eye = {"fov": {"angle_left": -0.5, "angle_right": 0.5, "angle_up": 0.4, "angle_down": -0.4},
           "opencv": {"K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]]}, "frustum": {"n": -0.1, "f": -100}}
    return {"status": {"converged": True, "warnings": []}, "rms_px": 0.5, "ipd": 0.064,
            "rig_poses": [{"position": [0, 0, 0], "quaternion_wxyz": [1, 0, 0, 0]}],
            "eyes": {"left": eye, "right": eye}, "residuals_px": [[0.1, 0.2]] * 24, "stddev": {}, "outliers": []}


def _mutated(doc, path, value):
    import copy

    d = copy.deepcopy(doc)
    node = d
    for k in path[:-1]:
        node = node[k]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


def _flip_rows(doc):
    H = doc["image_size"][1]
    obs = [dict(o, pixels=[[u, (H - 1) - v] for u, v in o["pixels"]]) for o in doc["observations"]]
    return dict(doc, observations=obs)


PROBLEM_CASES = [   # (id, PROBLEM.json → bad PROBLEM.json, words the message must hold)
    ("fixed ipd text", lambda d: _mutated(d, ["fixed"], {"ipd": "abc"}), ["PROBLEM file", "`fixed.ipd`"]),
    ("fixed ipd negative", lambda d: _mutated(d, ["fixed"], {"ipd": -0.064}), ["`fixed.ipd`", "negative"]),
    ("fixed frustum reversed", lambda d: _mutated(d, ["fixed"], {"frustum.shared.tan_left": 0.5,
                                                                 "frustum.shared.tan_right": -0.5}),
     ["`fixed.frustum.shared.tan_left`"]),
    ("image size zero", lambda d: _mutated(d, ["image_size"], [0, 0]), ["`image_size`"]),
    ("observation not an object", lambda d: _mutated(d, ["observations", 1], "left"), ["`observations[1]`"]),
    ("identical pixels", lambda d: _mutated(d, ["observations", 0, "pixels"], [[3.0, 4.0]] * 12),
     ["`observations[0].pixels`", "same point"]),
    ("image listed twice", lambda d: dict(d, observations=d["observations"] + d["observations"][:1]),
     ["`observations[2]`", "repeats"]),
    ("rows flipped", _flip_rows, ["mirror image", "`pixel_convention`"]),
    ("top level a list", lambda d: [d], ["PROBLEM file", "JSON object"]),
]


@pytest.mark.parametrize("what,mutate,words", PROBLEM_CASES, ids=[c[0] for c in PROBLEM_CASES])
def test_cli_fit_refuses_bad_problems_by_name(tmp_path, capsys, what, mutate, words):
    import json

    from camfit.cli.main import main

    (tmp_path / "PROBLEM.json").write_text(json.dumps(mutate(_problem_doc())))
    out = tmp_path / "out" / "RESULT.json"
    out.parent.mkdir()
    assert main(["fit", str(tmp_path / "PROBLEM.json"), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err and "internal error" not in err
    for w in words:
        assert w in err, (w, err)
    assert not any(out.parent.iterdir())


REPORT_CASES = [   # (id, files to write, extra argv, words)
    ("status not an object", {"RESULT.json": lambda r, p: _mutated(r, ["status"], "ok")}, [], ["`status`"]),
    ("rms_px a string", {"RESULT.json": lambda r, p: _mutated(r, ["rms_px"], "0.5")}, [], ["`rms_px`"]),
    ("rig_poses missing", {"RESULT.json": lambda r, p: _mutated(r, ["rig_poses"], KeyError)}, [], ["`rig_poses`"]),
    ("truth is a PROBLEM.json", {"RESULT.json": lambda r, p: r, "T.json": lambda r, p: p}, ["--truth", "{d}/T.json"],
     ["TRUTH file", "PROBLEM.json"]),
    ("malformed PROBLEM beside", {"RESULT.json": lambda r, p: r,
                                  "PROBLEM.json": lambda r, p: _mutated(p, ["observations", 0], {"eye": "left"})},
     [], ["PROBLEM file", "`observations[0].point_index`"]),
    ("check-z negative", {"RESULT.json": lambda r, p: r, "T.json": lambda r, p: r},
     ["--truth", "{d}/T.json", "--check-z", "-1"], ["`--check-z`"]),
]


@pytest.mark.parametrize("what,files,argv,words", REPORT_CASES, ids=[c[0] for c in REPORT_CASES])
def test_cli_report_refuses_bad_input_and_writes_nothing(tmp_path, capsys, what, files, argv, words):
    import json

    from camfit.cli.main import main

    r, p = _result_doc(), _problem_doc()
    for name, make in files.items():
        (tmp_path / name).write_text(json.dumps(make(r, p)))
    before = sorted(x.name for x in tmp_path.iterdir())
    code = main(["report", str(tmp_path / "RESULT.json")] + [a.format(d=tmp_path) for a in argv])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "internal error" not in err
    for w in words:
        assert w in err, (w, err)
    assert sorted(x.name for x in tmp_path.iterdir()) == before


def test_cli_files_that_are_not_json_or_obj(tmp_path, capsys):
    """Binary files, directories, corners files with wrong fields, random bytes as .obj, a bad option."""
    import json

    from camfit.cli.main import main

    rng = np.random.default_rng(0)
    (tmp_path / "bin.json").write_bytes(bytes(rng.integers(128, 256, 300, dtype=np.uint8)))
    (tmp_path / "rnd.obj").write_bytes(bytes(rng.integers(0, 256, 300, dtype=np.uint8)))
    (tmp_path / "c_list.json").write_text("[1, 2]")
    (tmp_path / "c_int.json").write_text(json.dumps({"image_size": ["a", 480], "object_points": [[0, 0, 0]] * 4}))
    (tmp_path / "c_shape.json").write_text(json.dumps({"image_size": [640, 480], "object_points": [[0, 0, 0]] * 4,
                                                       "left": {"01": [1, 2, 3]}}))
    out = tmp_path / "out"
    cases = [
        (["fit", str(tmp_path / "bin.json")], ["PROBLEM file", "not UTF-8"]),
        (["report", str(tmp_path / "bin.json")], ["RESULT file", "not UTF-8"]),
        (["fit", str(tmp_path)], ["is a directory"]),
        (["mesh", str(tmp_path / "rnd.obj")], ["rnd.obj", "not an OBJ file"]),
        (["calibrate", "--corners", str(tmp_path / "c_list.json"), "-o", str(out)], ["`--corners`", "JSON object"]),
        (["calibrate", "--corners", str(tmp_path / "c_int.json"), "-o", str(out)], ["c_int.json", "`image_size[0]`"]),
        (["calibrate", "--corners", str(tmp_path / "c_shape.json"), "-o", str(out)], ["c_shape.json", "`left.01`"]),
        (["synth", "stereo-rig", "--noise", "-1", "-o", str(out)], ["`--noise`"]),
        (["fit", str(tmp_path / "bin.json"), "--max-steps", "0"], ["`--max-steps`"]),
        (["calibrate", "--corners", str(tmp_path / "c_list.json"), "--max-iterations", "0", "-o", str(out)],
         ["`--max-iterations`", "at least 1"]),
        (["project", str(tmp_path)], ["SCENE file", "is a directory"]),
        (["project", str(tmp_path / "scene.json")], ["`ipd`", "negative"]),
        (["bench", "pose", "--batch", "0"], ["`--batch`"]),
    ]
    (tmp_path / "scene.json").write_text(json.dumps({
        "image_size": [64, 48], "eye": {"position": [0, 0, 0], "quaternion_wxyz": [1, 0, 0, 0]},
        "frustum": {"l": -1, "r": 1, "b": -1, "t": 1, "n": -0.1, "f": -10}, "ipd": -0.06, "which": "left",
        "points": [[0, 0, -1]]}))
    for argv, words in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "internal error" not in err, err
        for w in words:
            assert w in err, (w, err)
        assert not out.exists()


def test_calibration_json_fields_are_strict_unless_lenient(tmp_path):
    """calibration.json read back (``read_opencv_yaml``): a field outside ``JSON_FIELDS`` (a typo of
    ``avg_reprojection_error``) is a ValueError naming it with the nearest field; ``strict=False`` warns and
    drops it. Every field ``camera_record``/``stereo_record`` write is in the set (their keys, listed here)."""
    from camfit.calib import write_opencv_json
    from camfit.calib._opencv_yaml import JSON_FIELDS

    rec = {"image_width": 640, "image_height": 480, "avg_reprojection_eror": 0.41, "rms": 0.44}
    path = write_opencv_json(tmp_path / "c.json", rec)
    with pytest.raises(ValueError, match=r"field `avg_reprojection_eror` is not a known field \(did you mean "
                                         r"`avg_reprojection_error`\?\)") as err:
        camfit.read_opencv_yaml(path)
    assert "c.json" in str(err.value)
    with pytest.warns(UserWarning, match="field `avg_reprojection_eror`"):
        back = camfit.read_opencv_yaml(path, strict=False)
    assert back == {"image_width": 640, "image_height": 480, "rms": 0.44}
    # The writers' fields (camfit/calib/_opencv_yaml.py's stereo_record and camera_record, docs/formats.md).
    written = {"K1", "D1", "K2", "D2", "R", "T", "E", "F", "R1", "R2", "P1", "P2", "Q", "camera_matrix",
               "distortion_coefficients", "avg_reprojection_error", "per_view_reprojection_errors",
               "extrinsic_parameters", "std_dev_camera_matrix", "projection_uncertainty", "sigma_untrusted"}
    assert written <= set(JSON_FIELDS)


def test_cli_calibrate_names_views_by_their_files(tmp_path, capsys):
    """`camfit calibrate` names a refused view by its key and its image files, and the camera by its option,
    not by the fit's 0-based view index and argument name (OpenCV's sample: pair 05 a copy of pair 03)."""
    import os

    from camfit.calib import sample_stereo_9x6
    from camfit.cli.main import main

    d = tmp_path / "imgs"
    d.mkdir()
    for i in ("01", "02", "03", "04"):
        for eye in ("left", "right"):
            os.symlink(sample_stereo_9x6() / f"{eye}{i}.jpg", d / f"{eye}{i}.jpg")
            (d / f"{eye}05.jpg").unlink(missing_ok=True)
            os.symlink(sample_stereo_9x6() / f"{eye}03.jpg", d / f"{eye}05.jpg")
    code = main(["calibrate", "--left", str(d / "left*.jpg"), "--right", str(d / "right*.jpg"), "--no-figures",
                 "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and "the images: view 05 (left05.jpg, right05.jpg) repeats 03 (left03.jpg, right03.jpg)" in err
    assert "pixels_left" not in err and "view 4 " not in err, err


def test_board_size_hint_names_the_size_opencv_finds(tmp_path, capsys):
    """The sample is a 9×6 board (OpenCV's own sample, its README): ``board_size_in`` finds 9×6 from 10×7 and
    from 8×5 (larger only) with cv2.findChessboardCorners; `camfit calibrate --board 10x7`, which finds no
    board, suggests it and exits 2."""
    import os

    from camfit.calib import sample_stereo_9x6
    from camfit.calib._view_checks import board_size_in
    from camfit.cli.main import main

    left01 = sample_stereo_9x6() / "left01.jpg"
    assert board_size_in(left01, (10, 7)) == (9, 6)
    assert board_size_in(left01, (8, 5), larger_only=True) == (9, 6)
    assert board_size_in(left01, (9, 6), larger_only=True) is None
    for i in ("01", "02", "03"):
        os.symlink(sample_stereo_9x6() / f"left{i}.jpg", tmp_path / f"left{i}.jpg")
    code = main(["calibrate", "--left", str(tmp_path / "left*.jpg"), "--board", "10x7", "--no-figures",
                 "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and "not found in 3 of 3 images; left01.jpg shows 9x6 inner corners: rerun with --board 9x6" \
        in err, err
