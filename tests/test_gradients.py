"""Gradients of every differentiable function, checked against finite differences.

``jax.test_util.check_grads`` (forward and reverse mode, order 2) compares the
JVPs/VJPs with central differences at random points and at the hard ones: the
identity rotation, angle pi, pitch +-pi/2 (gimbal lock), up nearly and exactly
parallel to the view direction, points near the near plane. Everywhere the
values, ``jax.jacfwd`` and ``jax.jacrev`` are finite and the two Jacobians agree.
Where a function is not differentiable at the hard point itself (the rotation
vector jumps at angle pi, roll is undefined at exactly parallel up), only
finiteness is asserted there, and check_grads runs just beside the point.
"""

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import camfit

RNG = np.random.default_rng(20240601)
SIZE = (640, 480)
FR = np.array([-0.3, 0.5, -0.2, 0.25, -0.4, -30.0])
Y = np.array([0.0, 1.0, 0.0])


def unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def rand_quat():
    return unit(RNG.normal(size=4))


def rand_rot():
    return np.asarray(camfit.quat_to_matrix(rand_quat()))


def rand_rigid():
    return np.asarray(camfit.rigid_transform(rand_rot(), RNG.normal(size=3)))


def finite_tree(tree):
    return all(bool(np.all(np.isfinite(np.asarray(x)))) for x in jax.tree_util.tree_leaves(tree))


def assert_jacobians_finite_and_agree(f, args):
    """Values, jacfwd and jacrev finite, and jacfwd == jacrev (computed in one jitted program)."""
    args = tuple(jnp.asarray(a, dtype=jnp.float64) for a in args)
    argnums = tuple(range(len(args)))
    value, jf, jr = jax.jit(lambda *a: (f(*a), jax.jacfwd(f, argnums=argnums)(*a), jax.jacrev(f, argnums=argnums)(*a)))(*args)
    assert finite_tree(value), "value holds NaN/Inf"
    assert finite_tree(jf), "jacfwd holds NaN/Inf"
    assert finite_tree(jr), "jacrev holds NaN/Inf"
    for a, b in zip(jax.tree_util.tree_leaves(jf), jax.tree_util.tree_leaves(jr)):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)


def stack(points, size):
    """A list of argument tuples -> one tuple of arrays with a leading batch axis of ``size`` (the functions
    broadcast). The list is padded by repeating it: one batch size for all cases lets the cases share
    JAX's compiled kernels, which keeps the file fast."""
    points = [points[i % len(points)] for i in range(max(size, len(points)))]
    return tuple(np.stack([np.asarray(p[i], dtype=np.float64) for p in points]) for i in range(len(points[0])))


# ---- the cases: every differentiable function, at random points and at its hard points.
# ``smooth``: points where the function is differentiable; check_grads runs on all of them at once
# (the functions broadcast over a leading batch axis). ``finite_only``: hard points where no derivative
# exists (a jump or an undefined axis); there, and at the smooth points, values and Jacobians must be
# finite and jacfwd must equal jacrev.


class Case(NamedTuple):
    f: Callable
    smooth: list
    finite_only: list = []
    eps: float | None = None
    jit: bool = False  # check a jitted f: one large compile is cheaper than many small eager ones here


def ypr_tuple(R):
    out = camfit.matrix_to_ypr(R)
    return out.yaw, out.pitch, out.roll


def project_floats(points, T, frustum, ipd):
    """Points (*batch, P, 3) seen by one eye per batch entry."""
    p = camfit.project(points, T[..., None, :, :], frustum[..., None, :], SIZE, ipd=ipd[..., None], which="left")
    return p.pixels, p.pixels_seed, p.ndc, p.depth


def eye_to_opencv_floats(T, frustum, ipd):
    return tuple(camfit.eye_to_opencv(T, frustum, SIZE, ipd=ipd, which="right"))


def k_matrix(fx, fy, cx, cy):
    """K with zero skew built from its four parameters (K's skew entry is not a free parameter)."""
    z, o = jnp.zeros_like(fx), jnp.ones_like(fx)
    return jnp.stack([jnp.stack([fx, z, cx], -1), jnp.stack([z, fy, cy], -1), jnp.stack([z, z, o], -1)], -2)


def intrinsics_to_frustum_params(fx, fy, cx, cy, near, far):
    return camfit.intrinsics_to_frustum(k_matrix(fx, fy, cx, cy), SIZE, near, far)


def opencv_to_eye_floats(fx, fy, cx, cy, rvec, tvec, near, far, ipd):
    return camfit.opencv_to_eye(k_matrix(fx, fy, cx, cy), rvec, tvec, SIZE, near, far, ipd=ipd, which="left")


def k_params(fr):
    K = np.asarray(camfit.frustum_to_intrinsics(fr, SIZE))
    return K[0, 0], K[1, 1], K[0, 2], K[1, 2]


IDQ = np.array([1.0, 0.0, 0.0, 0.0])
PI_AXIS = unit([0.3, -0.5, 0.8])
PI_Q = np.concatenate([[0.0], PI_AXIS])  # angle pi
PI_R = np.asarray(camfit.quat_to_matrix(PI_Q))
NEAR_PI_Q = np.asarray(camfit.geometry.quat_exp((np.pi - 1e-3) * PI_AXIS))
NEAR_PI_R = np.asarray(camfit.quat_to_matrix(NEAR_PI_Q))
FR2 = np.array([-1.0, 1.0, -0.75, 0.75, -1.0, -100.0])  # centred
T_EYE = np.asarray(camfit.look_at(np.array([0.5, 1.0, 2.0]), np.array([0.0, 0.2, -1.0]), Y))
T_EYE2 = rand_rigid()
CAM = camfit.eye_to_opencv(T_EYE, FR, SIZE, ipd=0.064, which="left")
CAM2 = camfit.eye_to_opencv(T_EYE2, FR2, SIZE, ipd=0.07, which="left")
LOCK_UP = np.asarray(camfit.ypr_to_matrix(0.4, np.pi / 2, -0.3))
LOCK_DOWN = np.asarray(camfit.ypr_to_matrix(0.4, -np.pi / 2, -0.3))
EXACT_LOCK = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # R_x(pi/2) with exact zeros
DOWN_E, DOWN_TARGET = np.array([0.2, 2.0, -0.1]), np.array([0.2, -1.0, -0.1])  # looking straight down world y
NEARLY_UP = [np.array([1e-3, 1.0, 5e-4]), np.array([-1e-3, 1.0, -5e-4])]
_q1, _q2 = rand_quat(), rand_quat()


def near_plane_points():
    """Points in front of T_EYE: random, on and just beside the near plane (1 +- 1e-9), and close to the eye."""
    n, l, t = FR[4], FR[0], FR[3]
    p_eye = np.array(
        [
            [0.3, -0.2, -2.0], [-1.0, 0.5, -7.0],
            [0.1, -0.05, n * (1 - 1e-9)], [l, t, n], [0.1, 0.1, n * (1 + 1e-9)],
            [0.001, 0.002, n * 0.01],
        ]
    )
    return np.asarray(camfit.transform_points(camfit.rigid_inverse(T_EYE), p_eye))


def rand3():
    return RNG.normal(size=3)


CASES = {
    "rotation_2d": Case(camfit.geometry.rotation_2d, [(0.7,), (0.0,), (np.pi,), (-2.0,)]),
    "rotation_roll": Case(camfit.geometry.rotation_roll, [(-1.2,), (0.0,), (np.pi,), (np.pi / 2,)]),
    "rotation_pitch": Case(camfit.geometry.rotation_pitch, [(0.4,), (0.0,), (np.pi,), (-np.pi / 2,)]),
    "rotation_yaw": Case(camfit.geometry.rotation_yaw, [(2.1,), (0.0,), (np.pi,), (np.pi / 2,)]),
    "ypr_to_matrix": Case(camfit.ypr_to_matrix, [(0.3, -0.5, 1.9), (0.0, 0.0, 0.0), (0.4, np.pi / 2, -0.3), (-2.0, 1.0, 3.0)]),
    "matrix_to_ypr": Case(
        ypr_tuple,
        [(np.asarray(camfit.ypr_to_matrix(0.3, -0.5, 1.9)),), (np.eye(3),),
         (np.asarray(camfit.ypr_to_matrix(0.7, np.pi / 2 - 1e-3, -1.1)),),
         (np.asarray(camfit.ypr_to_matrix(0.7, -np.pi / 2 + 1e-3, -1.1)),)],
        [(LOCK_UP,), (LOCK_DOWN,), (EXACT_LOCK,), (EXACT_LOCK.T,)],
        eps=1e-7,
    ),
    "quat_multiply": Case(camfit.quat_multiply, [(rand_quat(), 2 * rand_quat()), (IDQ, IDQ), (PI_Q, rand_quat()), (rand_quat(), rand_quat())]),
    "quat_conjugate": Case(camfit.geometry.quat_conjugate, [(rand_quat(),), (IDQ,), (PI_Q,), (3 * rand_quat(),)]),
    "quat_inverse": Case(camfit.geometry.quat_inverse, [(1.5 * rand_quat(),), (IDQ,), (PI_Q,), (0.5 * rand_quat(),)]),
    "quat_normalize": Case(camfit.geometry.quat_normalize, [(0.7 * rand_quat(),), (IDQ,), (PI_Q,), (4 * rand_quat(),)]),
    "quat_canonical": Case(
        camfit.geometry.quat_canonical,
        [(_q1 * np.sign(_q1[0]),), (-_q2 * np.sign(_q2[0]),), (IDQ,), (-IDQ,)],
        [(np.array([0.0, -0.6, 0.8, 0.0]),), (PI_Q,)],
    ),
    "quat_rotate": Case(camfit.quat_rotate, [(1.3 * rand_quat(), rand3()), (IDQ, rand3()), (PI_Q, rand3()), (rand_quat(), rand3())]),
    "quat_to_matrix": Case(camfit.quat_to_matrix, [(0.8 * rand_quat(),), (IDQ,), (PI_Q,), (-rand_quat(),)]),
    "quat_from_matrix": Case(
        camfit.quat_from_matrix, [(rand_rot(),), (np.eye(3),), (NEAR_PI_R,), (rand_rot(),)],
        [(PI_R,), (np.diag([1.0, -1.0, -1.0]),)], eps=1e-6,
    ),
    "quat_from_matrix_to_matrix_at_pi": Case(
        lambda R: camfit.quat_to_matrix(camfit.quat_from_matrix(R)),
        [(PI_R,), (np.diag([1.0, -1.0, -1.0]),), (np.diag([-1.0, 1.0, -1.0]),), (rand_rot(),)],
    ),
    "quat_from_axis_angle": Case(
        camfit.quat_from_axis_angle, [(rand3(), 1.1), (PI_AXIS, np.pi), (rand3(), 0.0), (2 * PI_AXIS, -np.pi)],
        [(np.zeros(3), 0.0)],
    ),
    "quat_to_axis_angle": Case(
        camfit.geometry.quat_to_axis_angle, [(rand_quat(),), (NEAR_PI_Q,), (-rand_quat(),), (2 * rand_quat(),)],
        [(IDQ,), (PI_Q,)], eps=1e-6,
    ),
    "quat_exp": Case(camfit.geometry.quat_exp, [(rand3(),), (np.zeros(3),), (np.pi * PI_AXIS,), (1e-7 * rand3(),)]),
    "quat_log": Case(camfit.geometry.quat_log, [(1.2 * rand_quat(),), (IDQ,), (NEAR_PI_Q,), (-rand_quat(),)], [(PI_Q,)], eps=1e-6),
    "quat_slerp": Case(
        camfit.quat_slerp,
        [(rand_quat(), rand_quat(), 0.3), (_q1, _q1, 0.4), (_q2, -_q2, 0.7), (IDQ, _q2, 0.5)],
        [(IDQ, PI_Q, 0.5)],  # half a turn apart: two arcs equally short, no derivative
    ),
    "rotvec_to_matrix": Case(camfit.rotvec_to_matrix, [(rand3(),), (np.zeros(3),), (np.pi * PI_AXIS,), (1e-7 * rand3(),)]),
    # The angle has a kink at the identity (|θ|) and at π: pairs of random rotations lie strictly between.
    "rotation_angle": Case(camfit.geometry.rotation_angle, [(rand_rot(), rand_rot()), (rand_rot(), rand_rot()),
                                                   (rand_rot(), rand_rot()), (rand_rot(), rand_rot())]),
    "matrix_to_rotvec": Case(camfit.matrix_to_rotvec, [(rand_rot(),), (np.eye(3),), (NEAR_PI_R,), (rand_rot(),)], [(PI_R,)], eps=1e-6),
    "translation_matrix": Case(camfit.geometry.translation_matrix, [(rand3(),), (np.zeros(3),), (rand3(),), (rand3(),)]),
    "rigid_transform": Case(camfit.rigid_transform, [(rand_rot(), rand3()), (np.eye(3), np.zeros(3)), (PI_R, rand3()), (rand_rot(), rand3())]),
    "rigid_rotation": Case(camfit.geometry.rigid_rotation, [(rand_rigid(),), (np.eye(4),)]),
    "rigid_translation": Case(camfit.geometry.rigid_translation, [(rand_rigid(),), (np.eye(4),)]),
    "rigid_inverse": Case(camfit.rigid_inverse, [(rand_rigid(),), (np.eye(4),), (rand_rigid(),), (rand_rigid(),)]),
    "compose": Case(camfit.geometry.compose, [(rand_rigid(), rand_rigid()), (np.eye(4), rand_rigid()), (rand_rigid(), rand_rigid()), (T_EYE, T_EYE2)]),
    "transform_points": Case(camfit.transform_points, [(rand_rigid(), rand3()), (np.eye(4), rand3()), (rand_rigid(), rand3()), (T_EYE, rand3())]),
    "eye_transform": Case(camfit.eye_transform, [(rand3(), rand_rot()), (np.zeros(3), np.eye(3)), (rand3(), PI_R), (rand3(), rand_rot())]),
    "look_at_rotation": Case(
        camfit.camera.look_at_rotation,
        [(rand3(), rand3() + 3, rand3()), (rand3(), rand3() - 3, Y), (DOWN_E, DOWN_TARGET, NEARLY_UP[0]), (DOWN_E, DOWN_TARGET, NEARLY_UP[1])],
        [(DOWN_E, DOWN_TARGET, Y), (DOWN_E, DOWN_TARGET, -Y), (DOWN_E, DOWN_TARGET, 3 * Y), (DOWN_E, DOWN_TARGET, np.zeros(3))],
        eps=1e-7,
    ),
    "look_at": Case(
        camfit.look_at,
        [(rand3(), rand3() + 3, rand3()), (rand3(), rand3() - 3, Y), (DOWN_E, DOWN_TARGET, NEARLY_UP[0]), (DOWN_E, DOWN_TARGET, NEARLY_UP[1])],
        [(DOWN_E, DOWN_TARGET, Y), (DOWN_E, DOWN_TARGET, -Y), (DOWN_E, DOWN_TARGET, 3 * Y), (DOWN_E, DOWN_TARGET, np.zeros(3))],
        eps=1e-7,
    ),
    "frustum_to_fov": Case(camfit.camera.frustum_to_fov, [(FR,), (FR2,)]),
    "fov_to_frustum": Case(camfit.fov_to_frustum, [(np.asarray(camfit.camera.frustum_to_fov(FR)), -0.4, -30.0), (np.asarray(camfit.camera.frustum_to_fov(FR2)), -1.0, -100.0)]),
    "perspective_project": Case(camfit.camera.perspective_project, [(np.array([0.3, -0.2, -2.0]), -0.4), (np.array([1.0, 0.5, -7.0]), -1.0)]),
    "orthographic_project": Case(camfit.camera.orthographic_project, [(rand3(),), (rand3(),)]),
    "perspective_matrix": Case(camfit.camera.perspective_matrix, [(-0.4, -30.0), (-1.0, -100.0)]),
    "box_to_cube_matrix": Case(camfit.camera.box_to_cube_matrix, [(FR,), (FR2,)]),
    "canonical_view_matrix": Case(camfit.camera.canonical_view_matrix, [(FR,), (FR2,)]),
    "homogeneous_divide": Case(camfit.camera.homogeneous_divide, [(np.array([1.0, -2.0, 0.5, -3.0]),), (np.array([0.1, 0.2, 0.3, 1e-3]),)], eps=1e-7),
    "chain_matrix": Case(
        lambda T, fr, T_rb, ipd: camfit.camera.chain_matrix(T, fr, SIZE, T_world_model=T_rb, ipd=ipd, which="right"),
        [(T_EYE, FR, rand_rigid(), 0.064), (T_EYE2, FR2, np.eye(4), 0.07)],
    ),
    "project": Case(project_floats, [(near_plane_points(), T_EYE, FR, 0.064)], eps=1e-7, jit=True),
    "stereo_offset": Case(lambda ipd: camfit.camera.stereo_offset(ipd, "left"), [(0.064,), (0.05,)]),
    "stereo_eye_transform": Case(lambda T, ipd: camfit.camera.stereo_eye_transform(T, ipd, "right"), [(T_EYE, 0.07), (T_EYE2, 0.064)]),
    "eye_from_world": Case(lambda T, ipd: camfit.camera.eye_from_world(T, ipd, "left"), [(T_EYE, 0.07), (T_EYE2, 0.064)]),
    "eye_to_opencv_frame": Case(camfit.camera.eye_to_opencv_frame, [(T_EYE,), (T_EYE2,)]),
    "opencv_to_eye_frame": Case(camfit.camera.opencv_to_eye_frame, [(rand_rot(), rand3()), (PI_R, rand3())]),
    "frustum_to_intrinsics": Case(lambda fr: camfit.frustum_to_intrinsics(fr, SIZE), [(FR,), (FR2,)]),
    "intrinsics_to_frustum": Case(intrinsics_to_frustum_params, [(*k_params(FR), -0.4, -30.0), (*k_params(FR2), -1.0, -100.0)]),
    "eye_to_opencv": Case(eye_to_opencv_floats, [(T_EYE, FR, 0.064), (T_EYE2, FR2, 0.07)]),
    "opencv_to_eye": Case(
        opencv_to_eye_floats,
        [(*k_params(FR), CAM.rvec, CAM.tvec, -0.4, -30.0, 0.064), (*k_params(FR2), CAM2.rvec, CAM2.tvec, -1.0, -100.0, 0.07)],
    ),
    "seed_to_opencv_pixels": Case(lambda p: camfit.camera.seed_to_opencv_pixels(p, SIZE), [(np.array([10.0, 20.0]),), (np.array([-3.0, 500.0]),)]),
    "opencv_to_seed_pixels": Case(lambda p: camfit.camera.opencv_to_seed_pixels(p, SIZE), [(np.array([10.0, 20.0]),), (np.array([-3.0, 500.0]),)]),
}


@pytest.mark.parametrize("name", list(CASES))
def test_gradients(name):
    case = CASES[name]
    f = jax.jit(case.f) if case.jit else case.f
    check_grads(f, stack(case.smooth, 4), order=2, modes=("fwd", "rev"), eps=case.eps)
    assert_jacobians_finite_and_agree(case.f, stack(case.smooth + case.finite_only, 8))


FOUNDATION = tuple(f"{pkg}.{m}" for pkg, mods in (("geometry", ("_rotation2d", "_euler", "_quaternion", "_rotvec", "_rigid")),
                                                  ("camera", ("_eye", "_frustum", "_projection", "_stereo", "_opencv", "_pixels")))
                   for m in mods)


def test_every_public_differentiable_function_has_a_case():
    not_differentiable = {  # integer/str inputs or concrete-only checks
        "classify_linear_map", "check_frustum", "make_frustum", "viewport_matrix", "quat_identity",
        "gimbal_tolerance",   # a dtype in, a float out
    }
    public = {
        name for sub in (camfit.geometry, camfit.camera) for name in sub.__all__
        if callable(obj := getattr(sub, name)) and not isinstance(obj, type)
        and getattr(obj, "__module__", "").removeprefix("camfit.") in FOUNDATION
    }
    assert len(public) > 40
    missing = public - not_differentiable - set(CASES)
    assert not missing, f"functions without a gradient check: {sorted(missing)}"


# ---- extra checks at the hard points, against analytic derivatives


def test_matrix_to_ypr_gradient_in_gimbal_lock():
    # On the locked set only alpha - gamma (beta = pi/2) or alpha + gamma (beta = -pi/2) is seen: yaw carries it.
    # (Batches of 4, like the cases above, so that the compiled kernels are shared.)
    beta = jnp.array([np.pi / 2, -np.pi / 2, np.pi / 2, -np.pi / 2])

    def yaw_of(alpha, gamma):
        return camfit.matrix_to_ypr(camfit.ypr_to_matrix(alpha, beta, gamma)).yaw

    args = (np.array([0.4, 0.4, -2.0, 3.0]), np.array([-0.3, -0.3, 1.0, 0.1]))
    assert np.all(np.asarray(camfit.matrix_to_ypr(camfit.ypr_to_matrix(args[0], beta, args[1])).gimbal_lock))
    check_grads(yaw_of, args, order=2, modes=("fwd", "rev"))
    ones = np.ones(4)
    d_alpha = np.asarray(jax.jvp(yaw_of, args, (ones, 0 * ones))[1])
    d_gamma = np.asarray(jax.jvp(yaw_of, args, (0 * ones, ones))[1])
    np.testing.assert_allclose(d_alpha, [1.0, 1.0, 1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(d_gamma, [-1.0, 1.0, -1.0, 1.0], atol=1e-12)


def test_exp_log_derivative_at_identity():
    # d quat_exp / d omega at 0 is [0; I/2]; d quat_log / d q at 1 maps (0, v) to 2 v.
    # Batches of 4: row k of the tangent is the unit vector e_(k mod 3), so row k of the output is column k of J.
    tangent = np.eye(3)[[0, 1, 2, 0]]
    dq = np.asarray(jax.jvp(camfit.geometry.quat_exp, (np.zeros((4, 3)),), (tangent,))[1])
    np.testing.assert_allclose(dq, np.concatenate([np.zeros((4, 1)), 0.5 * tangent], -1), atol=1e-15)
    dw = np.asarray(jax.jvp(camfit.geometry.quat_log, (np.tile(IDQ, (4, 1)),), (np.concatenate([np.zeros((4, 1)), tangent], -1),))[1])
    np.testing.assert_allclose(dw, 2 * tangent, atol=1e-15)


def test_look_at_parallel_fallback_ignores_up():
    # In the fallback (up exactly parallel) the eye's axes do not depend on up at all.
    e, target, up = stack([(DOWN_E, DOWN_TARGET, Y), (DOWN_E, DOWN_TARGET, -2 * Y)], 4)
    d_up = np.asarray(jax.jvp(camfit.camera.look_at_rotation, (e, target, up), (0 * e, 0 * target, RNG.normal(size=(4, 3))))[1])
    np.testing.assert_array_equal(d_up, 0.0)
