"""Quaternions (w, x, y, z): (3.28)-(3.34), the table of Fig. 3.11 and erratum 1/2/4.

References: the chapter's table and formulas, the scalar/vector form of the
Hamilton product, scipy.spatial.transform.Rotation (scalar-last by default:
``scalar_first=True`` is passed), kornia (w, x, y, z, torch float64) and
cv2.Rodrigues.
"""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch
from kornia.geometry import conversions as kc
from kornia.geometry.quaternion import Quaternion as KQuaternion
from scipy.spatial.transform import Rotation, Slerp

import camfit

S = 1 / np.sqrt(2)

# Fig. 3.11: quaternion, axis, angle, the text's description.
FIG_3_11 = [
    ((1, 0, 0, 0), None, 0.0, "identity"),
    ((0, 1, 0, 0), (1, 0, 0), np.pi, "pitch"),
    ((0, 0, 1, 0), (0, 1, 0), np.pi, "yaw"),
    ((0, 0, 0, 1), (0, 0, 1), np.pi, "roll"),
    ((S, S, 0, 0), (1, 0, 0), np.pi / 2, "pitch"),
    ((S, 0, S, 0), (0, 1, 0), np.pi / 2, "yaw"),
    ((S, 0, 0, S), (0, 0, 1), np.pi / 2, "roll"),
]
SINGLE_AXIS = {"pitch": camfit.geometry.rotation_pitch, "yaw": camfit.geometry.rotation_yaw, "roll": camfit.geometry.rotation_roll}


def random_quats(n, seed):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def to_torch(x):
    return torch.from_numpy(np.array(x, dtype=np.float64, copy=True))


def same_rotation_quat(a, b, atol):
    """q and -q are one rotation: compare up to sign."""
    a, b = np.asarray(a), np.asarray(b)
    d = np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1))
    assert np.all(d <= atol), d.max()


@pytest.mark.parametrize("q,axis,angle,what", FIG_3_11, ids=[f"{r[3]}-{r[2]:.3f}" for r in FIG_3_11])
def test_fig_3_11_table(q, axis, angle, what):
    q = np.asarray(q, dtype=float)
    got_axis, got_angle = camfit.geometry.quat_to_axis_angle(q)
    assert float(got_angle) == pytest.approx(angle, abs=1e-15)
    if axis is None:  # "undefined" axis: returned as zeros, the identity matrix
        np.testing.assert_array_equal(got_axis, np.zeros(3))
        np.testing.assert_allclose(camfit.quat_to_matrix(q), np.eye(3), atol=1e-15)
        return
    np.testing.assert_allclose(got_axis, axis, atol=1e-15)
    np.testing.assert_allclose(camfit.quat_from_axis_angle(np.asarray(axis, float), angle), q, atol=1e-15)
    # The description ("yaw by pi/2", ...) is the single-axis matrix of (3.16)-(3.18).
    np.testing.assert_allclose(camfit.quat_to_matrix(q), SINGLE_AXIS[what](angle), atol=1e-15)


def test_quat_to_matrix_is_formula_3_32():
    for a, b, c, d in random_quats(20, 0):
        text = np.array(
            [
                [2 * (a * a + b * b) - 1, 2 * (b * c - a * d), 2 * (b * d + a * c)],
                [2 * (b * c + a * d), 2 * (a * a + c * c) - 1, 2 * (c * d - a * b)],
                [2 * (b * d - a * c), 2 * (c * d + a * b), 2 * (a * a + d * d) - 1],
            ]
        )
        np.testing.assert_allclose(camfit.quat_to_matrix(np.array([a, b, c, d])), text, atol=1e-15)


@pytest.mark.parametrize("axis_index,single", [(0, "pitch"), (1, "yaw"), (2, "roll")])
def test_3_30_and_3_32_agree_with_single_axis_matrices(axis_index, single):
    axis = np.eye(3)[axis_index]
    for angle in np.linspace(-3.0, 3.0, 7):
        q = camfit.quat_from_axis_angle(axis, angle)
        np.testing.assert_allclose(q, [np.cos(angle / 2), *(axis * np.sin(angle / 2))], atol=1e-15)  # (3.30)
        np.testing.assert_allclose(camfit.quat_to_matrix(q), SINGLE_AXIS[single](angle), atol=1e-15)


def test_axis_angle_3_31_where_the_text_formula_is_valid():
    for a, b, c, d in random_quats(20, 1):
        q = np.array([a, b, c, d]) * np.sign(a)  # a in (0, 1): 3.31 is well defined
        axis, angle = camfit.geometry.quat_to_axis_angle(q)
        assert float(angle) == pytest.approx(2 * np.arccos(q[0]), abs=1e-12)
        np.testing.assert_allclose(axis, q[1:] / np.sqrt(1 - q[0] ** 2), atol=1e-12)


def test_axis_angle_near_identity_beats_3_31_erratum_4():
    theta = 1e-9
    q = np.array([np.cos(theta / 2), np.sin(theta / 2), 0.0, 0.0])
    text_angle = 2 * np.arccos(q[0])  # cos(5e-10) rounds to 1: the text's formula says 0
    assert text_angle == 0.0
    axis, angle = camfit.geometry.quat_to_axis_angle(q)
    assert float(angle) == pytest.approx(theta, rel=1e-12)
    np.testing.assert_allclose(axis, [1, 0, 0], atol=1e-15)


def test_hamilton_product_3_33_scalar_vector_form():
    q1s, q2s = random_quats(20, 2) * 1.7, random_quats(20, 3) * 0.6  # any quaternions, not only unit
    for q1, q2 in zip(q1s, q2s):
        a1, v1, a2, v2 = q1[0], q1[1:], q2[0], q2[1:]
        expected = np.concatenate([[a1 * a2 - v1 @ v2], a1 * v2 + a2 * v1 + np.cross(v1, v2)])
        np.testing.assert_allclose(camfit.quat_multiply(q1, q2), expected, atol=1e-14)


def test_hamilton_product_matches_kornia_and_composes_rotations():
    q1, q2 = random_quats(30, 4), random_quats(30, 5)
    ours = np.asarray(camfit.quat_multiply(q1, q2))
    theirs = (KQuaternion(to_torch(q1)) * KQuaternion(to_torch(q2))).data.numpy()
    np.testing.assert_allclose(ours, theirs, atol=1e-15)
    # R(q1 * q2) = R(q1) R(q2): rotate by q2 first (scipy composes r1 * r2 the same way).
    ref = (Rotation.from_quat(q1, scalar_first=True) * Rotation.from_quat(q2, scalar_first=True)).as_matrix()
    np.testing.assert_allclose(camfit.quat_to_matrix(ours), ref, atol=1e-14)


def test_conjugate_inverse_and_identity():
    q = np.array([0.3, -1.2, 0.5, 2.0])  # not unit
    np.testing.assert_array_equal(camfit.geometry.quat_conjugate(q), [0.3, 1.2, -0.5, -2.0])
    np.testing.assert_allclose(camfit.quat_multiply(q, camfit.geometry.quat_inverse(q)), [1, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(camfit.quat_multiply(camfit.geometry.quat_inverse(q), q), [1, 0, 0, 0], atol=1e-15)
    u = q / np.linalg.norm(q)
    np.testing.assert_allclose(camfit.geometry.quat_inverse(u), camfit.geometry.quat_conjugate(u), atol=1e-15)
    np.testing.assert_array_equal(camfit.geometry.quat_identity(), [1, 0, 0, 0])
    np.testing.assert_allclose(camfit.geometry.quat_normalize(q), u, atol=1e-15)


def test_rotate_3_34_equals_matrix_and_scipy():
    q = random_quats(40, 6)
    p = np.random.default_rng(7).normal(size=(40, 3))
    ours = np.asarray(camfit.quat_rotate(q, p))
    np.testing.assert_allclose(ours, np.einsum("nij,nj->ni", np.asarray(camfit.quat_to_matrix(q)), p), atol=1e-14)
    np.testing.assert_allclose(ours, Rotation.from_quat(q, scalar_first=True).apply(p), atol=1e-14)


def test_erratum_1_worked_example_after_3_34():
    p = np.array([1.0, 0.0, 0.0])
    text_claim = np.array([0.0, 1.0, 0.0])
    # The text's q = (0,0,1,0) is yaw by pi (Fig. 3.11), which sends (1,0,0) to (-1,0,0).
    q_text = np.array([0.0, 0.0, 1.0, 0.0])
    got = np.asarray(camfit.quat_rotate(q_text, p))
    np.testing.assert_allclose(got, [-1.0, 0.0, 0.0], atol=1e-15)
    assert np.linalg.norm(got - text_claim) > 1.4  # sqrt(2) away from the claim  # the claimed (0,1,0) is wrong
    np.testing.assert_allclose(got, camfit.geometry.rotation_yaw(np.pi) @ p, atol=1e-15)
    # Yaw by pi/2 is (1/sqrt2, 0, 1/sqrt2, 0); it sends (1,0,0) to (0,0,-1), like R_y(pi/2) (3.18) and (3.32).
    q_yaw = np.array([S, 0.0, S, 0.0])
    got = np.asarray(camfit.quat_rotate(q_yaw, p))
    np.testing.assert_allclose(got, [0.0, 0.0, -1.0], atol=1e-15)
    np.testing.assert_allclose(got, camfit.geometry.rotation_yaw(np.pi / 2) @ p, atol=1e-15)
    np.testing.assert_allclose(got, camfit.quat_to_matrix(q_yaw) @ p, atol=1e-15)
    assert np.linalg.norm(got - text_claim) > 1.4  # sqrt(2) away from the claim


def test_erratum_2_point_enters_as_pure_quaternion():
    # The text's p = (x, y, z, 1), read as the quaternion (a, b, c, d) = (1, 0, 0, 1), does not give the
    # rotated point in its first three slots; the pure quaternion (0, x, y, z) does, in its vector part.
    q = np.array([0.0, 0.0, 1.0, 0.0])
    qi = np.asarray(camfit.geometry.quat_conjugate(q))
    text_way = np.asarray(camfit.quat_multiply(camfit.quat_multiply(q, [1.0, 0.0, 0.0, 1.0]), qi))
    np.testing.assert_allclose(text_way, [1.0, 0.0, 0.0, -1.0], atol=1e-15)  # neither (0,1,0,1) nor the point
    pure = np.asarray(camfit.quat_multiply(camfit.quat_multiply(q, [0.0, 1.0, 0.0, 0.0]), qi))
    np.testing.assert_allclose(pure, [0.0, -1.0, 0.0, 0.0], atol=1e-15)


def test_matrix_conversions_match_scipy_and_kornia():
    q = random_quats(200, 8)
    R_ref = Rotation.from_quat(q, scalar_first=True).as_matrix()
    np.testing.assert_allclose(camfit.quat_to_matrix(q), R_ref, atol=1e-14)
    np.testing.assert_allclose(camfit.quat_to_matrix(q), kc.quaternion_to_rotation_matrix(to_torch(q)).numpy(), atol=1e-14)
    back = np.asarray(camfit.quat_from_matrix(R_ref))
    np.testing.assert_allclose(back, Rotation.from_matrix(R_ref).as_quat(canonical=True, scalar_first=True), atol=1e-14)
    same_rotation_quat(back, kc.rotation_matrix_to_quaternion(to_torch(R_ref)).numpy(), atol=1e-12)
    assert np.all(back[:, 0] >= 0)


def test_quat_from_matrix_at_angle_pi_and_near_it():
    # Half turns (trace = -1) are where trace-based formulas lose all precision.
    axes = np.random.default_rng(9).normal(size=(50, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    for angle in (np.pi, np.pi - 1e-7):
        rv = axes * angle
        R = Rotation.from_rotvec(rv).as_matrix()
        q = np.asarray(camfit.quat_from_matrix(R))
        same_rotation_quat(q, Rotation.from_rotvec(rv).as_quat(scalar_first=True), atol=1e-14)
        np.testing.assert_allclose(camfit.quat_to_matrix(q), R, atol=1e-14)
    np.testing.assert_allclose(camfit.quat_from_matrix(np.diag([1.0, -1.0, -1.0])), [0, 1, 0, 0], atol=1e-16)
    np.testing.assert_allclose(camfit.quat_from_matrix(np.diag([-1.0, 1.0, -1.0])), [0, 0, 1, 0], atol=1e-16)
    np.testing.assert_allclose(camfit.quat_from_matrix(np.diag([-1.0, -1.0, 1.0])), [0, 0, 0, 1], atol=1e-16)


def test_axis_angle_matches_kornia_and_scipy():
    q = random_quats(100, 10)
    axis, angle = camfit.geometry.quat_to_axis_angle(q)
    rv = np.asarray(axis) * np.asarray(angle)[:, None]
    np.testing.assert_allclose(rv, Rotation.from_quat(q, scalar_first=True).as_rotvec(), atol=1e-13)
    np.testing.assert_allclose(rv, kc.quaternion_to_axis_angle(to_torch(q * np.sign(q[:, :1]))).numpy(), atol=1e-13)
    q_back = camfit.quat_from_axis_angle(axis, angle)
    same_rotation_quat(q_back, kc.axis_angle_to_quaternion(to_torch(rv)).numpy(), atol=1e-14)
    same_rotation_quat(q_back, q, atol=1e-14)


def test_rotation_vectors_match_scipy_kornia_and_rodrigues():
    rng = np.random.default_rng(11)
    rv = rng.normal(size=(100, 3))
    rv *= (rng.uniform(0, np.pi, 100) / np.linalg.norm(rv, axis=-1))[:, None]  # angles in [0, pi)
    R = np.asarray(camfit.rotvec_to_matrix(rv))
    np.testing.assert_allclose(R, Rotation.from_rotvec(rv).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(R, kc.axis_angle_to_rotation_matrix(to_torch(rv)).numpy(), atol=1e-13)
    for i in range(0, 100, 10):
        R_cv, _ = cv2.Rodrigues(rv[i])
        np.testing.assert_allclose(R[i], R_cv, atol=1e-14)
        rv_cv, _ = cv2.Rodrigues(R[i])
        np.testing.assert_allclose(camfit.matrix_to_rotvec(R[i]), rv_cv[:, 0], atol=1e-12)
    back = np.asarray(camfit.matrix_to_rotvec(R))
    np.testing.assert_allclose(back, rv, atol=1e-12)
    np.testing.assert_allclose(back, Rotation.from_matrix(R).as_rotvec(), atol=1e-12)
    np.testing.assert_allclose(back, kc.rotation_matrix_to_axis_angle(to_torch(R)).numpy(), atol=1e-7)
    # exp/log are the same map on quaternions (kornia's log is the half-angle vector).
    np.testing.assert_allclose(camfit.geometry.quat_exp(rv), Rotation.from_rotvec(rv).as_quat(scalar_first=True), atol=1e-14)
    np.testing.assert_allclose(camfit.geometry.quat_log(camfit.geometry.quat_exp(rv)), rv, atol=1e-12)
    q = np.asarray(camfit.geometry.quat_exp(rv))
    np.testing.assert_allclose(camfit.geometry.quat_log(q), 2 * kc.quaternion_exp_to_log(to_torch(q)).numpy(), atol=1e-12)


def test_exp_log_at_and_near_identity():
    np.testing.assert_array_equal(camfit.geometry.quat_exp(np.zeros(3)), [1, 0, 0, 0])
    np.testing.assert_array_equal(camfit.geometry.quat_log(np.array([1.0, 0, 0, 0])), np.zeros(3))
    for s in (1e-3, 1e-7, 1e-10):
        rv = np.array([s, -2 * s, 0.5 * s])
        np.testing.assert_allclose(camfit.geometry.quat_exp(rv), Rotation.from_rotvec(rv).as_quat(scalar_first=True), rtol=0, atol=1e-16)
        np.testing.assert_allclose(camfit.geometry.quat_log(camfit.geometry.quat_exp(rv)), rv, rtol=1e-12, atol=0)


def test_log_of_minus_q_is_log_of_q():
    q = random_quats(50, 12)
    np.testing.assert_allclose(camfit.geometry.quat_log(-q), camfit.geometry.quat_log(q), atol=1e-14)
    np.testing.assert_allclose(camfit.quat_to_matrix(-q), camfit.quat_to_matrix(q), atol=1e-15)


def test_canonical_sign():
    q = random_quats(50, 13)
    c = np.asarray(camfit.geometry.quat_canonical(q))
    assert np.all(c[:, 0] > 0)
    np.testing.assert_array_equal(np.asarray(camfit.geometry.quat_canonical(-q)), c)
    # w = 0: the first non-zero of (x, y, z) is made positive.
    np.testing.assert_array_equal(camfit.geometry.quat_canonical(np.array([0.0, -0.6, 0.8, 0.0])), [0.0, 0.6, -0.8, 0.0])
    np.testing.assert_array_equal(camfit.geometry.quat_canonical(np.array([0.0, 0.0, 0.0, -1.0])), [0.0, 0.0, 0.0, 1.0])


def test_slerp_matches_scipy_and_kornia():
    q0, q1 = random_quats(20, 14), random_quats(20, 15)
    ts = np.array([0.0, 0.1, 0.35, 0.5, 0.9, 1.0])
    ours = np.asarray(camfit.quat_slerp(q0[:, None], q1[:, None], ts))  # (20, 6, 4), all pairs at once
    k35 = KQuaternion(to_torch(q0)).slerp(KQuaternion(to_torch(q1)), 0.35).data.numpy()
    for i in range(20):
        key = Rotation.from_quat(np.stack([q0[i], q1[i]]), scalar_first=True)
        ref = Slerp([0.0, 1.0], key)(ts).as_quat(scalar_first=True)  # scipy takes the short arc too
        same_rotation_quat(ours[i], ref, atol=1e-13)
        same_rotation_quat(ours[i, 2], k35[i], atol=1e-12)
    # Endpoints, and q1 and -q1 give the same path (the shorter arc).
    np.testing.assert_allclose(ours[:, 0], q0, atol=1e-15)
    same_rotation_quat(ours[:, -1], q1, atol=1e-15)
    same_rotation_quat(camfit.quat_slerp(q0[:, None], -q1[:, None], ts), ours, atol=1e-14)


def test_slerp_constant_angular_speed():
    # slerp moves along one great circle at constant speed: angle(q0, q(t)) = t * angle(q0, q1).
    q0, q1 = random_quats(2, 16)
    total = Rotation.from_quat(q1, scalar_first=True) * Rotation.from_quat(q0, scalar_first=True).inv()
    for t in (0.2, 0.6):
        qt = np.asarray(camfit.quat_slerp(q0, q1, t))
        part = Rotation.from_quat(qt, scalar_first=True) * Rotation.from_quat(q0, scalar_first=True).inv()
        assert part.magnitude() == pytest.approx(t * total.magnitude(), abs=1e-13)


@pytest.mark.parametrize("scale", [1e160, 1e300, 1e-170, 1e-300])
def test_normalise_without_overflow_or_underflow(scale):
    """Issue 12, defect 5: [1e160, 1e160, 0, 0] used to square to inf and give −I (det −1). Scaled by its
    largest component first, s·q is the rotation of q for every finite s ≠ 0 (scipy as the reference)."""
    q = np.array([1.0, 1.0, 0.0, 0.0])
    ref = Rotation.from_quat(q, scalar_first=True).as_matrix()
    R = np.asarray(camfit.quat_to_matrix(scale * q))
    np.testing.assert_allclose(R, ref, atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(camfit.geometry.quat_normalize(scale * q), q / np.sqrt(2), atol=1e-16)
    q4 = np.array([0.5, -0.1, 0.7, 0.2])
    np.testing.assert_allclose(camfit.quat_rotate(scale * q4, [1.0, 2.0, 3.0]),
                               Rotation.from_quat(q4, scalar_first=True).apply([1.0, 2.0, 3.0]), atol=1e-14)


@pytest.mark.parametrize("rv", [[0.0, 0.0, 0.0], [3e-8, -1e-8, 2e-8], [0.3, -0.5, 0.2], [1.2, 2.0, -0.7],
                                [np.pi - 1e-4, 0.0, 0.0]])
def test_rotvec_right_jacobian_against_finite_differences_of_scipy(rv):
    """R(ω)ᵀ·∂R/∂ω_k = [J_r(ω)·e_k]ₓ, with ∂R/∂ω_k by central differences of scipy's Rotation.from_rotvec."""
    from camfit.geometry._rotvec import rotvec_right_jacobian

    rv = np.asarray(rv, float)
    J = np.asarray(rotvec_right_jacobian(jnp.asarray(rv)))
    R = Rotation.from_rotvec(rv).as_matrix()
    h = 1e-6
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        dR = (Rotation.from_rotvec(rv + e).as_matrix() - Rotation.from_rotvec(rv - e).as_matrix()) / (2 * h)
        S = R.T @ dR
        np.testing.assert_allclose(S + S.T, 0.0, atol=1e-8)          # skew-symmetric: a tangent at R
        np.testing.assert_allclose([S[2, 1], S[0, 2], S[1, 0]], J[:, k], atol=1e-8)
    g = jax.grad(lambda w: jnp.sum(rotvec_right_jacobian(w) ** 2))(jnp.asarray(rv))
    assert np.all(np.isfinite(np.asarray(g)))
