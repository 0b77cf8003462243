"""Yaw, pitch, roll (3.16)-(3.19) and gimbal lock (3.27).

References: the matrices written out from the chapter, the closed form of (3.27),
and scipy.spatial.transform.Rotation (intrinsic 'YXZ' = R_y R_x R_z).
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import camfit


def Rz_text(g):  # (3.16)
    return np.array([[np.cos(g), -np.sin(g), 0], [np.sin(g), np.cos(g), 0], [0, 0, 1]])


def Rx_text(b):  # (3.17)
    return np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])


def Ry_text(a):  # (3.18)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


ANGLES = [0.0, 0.4, -1.3, np.pi / 2, np.pi, 2.7]


@pytest.mark.parametrize("angle", ANGLES)
def test_single_axis_matrices_match_text(angle):
    np.testing.assert_allclose(camfit.geometry.rotation_roll(angle), Rz_text(angle), atol=1e-15)
    np.testing.assert_allclose(camfit.geometry.rotation_pitch(angle), Rx_text(angle), atol=1e-15)
    np.testing.assert_allclose(camfit.geometry.rotation_yaw(angle), Ry_text(angle), atol=1e-15)


def test_single_axis_matrices_fix_their_axis():
    # Roll leaves z, pitch x, yaw y unchanged (§3.2).
    a = 0.77
    np.testing.assert_allclose(camfit.geometry.rotation_roll(a) @ np.array([0, 0, 1.0]), [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(camfit.geometry.rotation_pitch(a) @ np.array([1.0, 0, 0]), [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(camfit.geometry.rotation_yaw(a) @ np.array([0, 1.0, 0]), [0, 1, 0], atol=1e-15)


def test_ypr_is_Ry_Rx_Rz_3_19():
    rng = np.random.default_rng(1)
    for a, b, g in rng.uniform(-np.pi, np.pi, (20, 3)):
        np.testing.assert_allclose(camfit.ypr_to_matrix(a, b, g), Ry_text(a) @ Rx_text(b) @ Rz_text(g), atol=1e-14)


def test_ypr_order_matters():
    # The text: yaw pi/2 then pitch pi/2 differs from pitch then yaw.
    A = np.asarray(camfit.geometry.rotation_yaw(np.pi / 2) @ camfit.geometry.rotation_pitch(np.pi / 2))
    B = np.asarray(camfit.geometry.rotation_pitch(np.pi / 2) @ camfit.geometry.rotation_yaw(np.pi / 2))
    assert np.max(np.abs(A - B)) > 0.5


def test_ypr_matches_scipy_intrinsic_YXZ():
    rng = np.random.default_rng(2)
    abg = rng.uniform(-np.pi, np.pi, (50, 3))
    abg[:, 1] /= 2
    ref = Rotation.from_euler("YXZ", abg).as_matrix()  # intrinsic Y, then X', then Z''
    np.testing.assert_allclose(camfit.ypr_to_matrix(abg[:, 0], abg[:, 1], abg[:, 2]), ref, atol=1e-14)
    # ... which is extrinsic z, then x, then y: R_y R_x R_z applied right to left.
    ref_ext = Rotation.from_euler("zxy", abg[:, ::-1]).as_matrix()
    np.testing.assert_allclose(ref, ref_ext, atol=1e-14)


def test_matrix_to_ypr_matches_scipy_away_from_lock():
    rng = np.random.default_rng(3)
    abg = rng.uniform(-np.pi, np.pi, (50, 3))
    abg[:, 1] = rng.uniform(-1.5, 1.5, 50)
    R = Rotation.from_euler("YXZ", abg).as_matrix()
    out = camfit.matrix_to_ypr(R)
    ref = Rotation.from_matrix(R).as_euler("YXZ")
    assert not np.any(np.asarray(out.gimbal_lock))
    np.testing.assert_allclose(out.yaw, ref[:, 0], atol=1e-12)
    np.testing.assert_allclose(out.pitch, ref[:, 1], atol=1e-12)
    np.testing.assert_allclose(out.roll, ref[:, 2], atol=1e-12)
    np.testing.assert_allclose(out.yaw, abg[:, 0], atol=1e-12)
    np.testing.assert_allclose(out.roll, abg[:, 2], atol=1e-12)


@pytest.mark.parametrize("alpha,gamma", [(0.3, 1.1), (-2.0, 0.5), (2.9, -2.9), (0.0, 0.0)])
def test_gimbal_lock_3_27(alpha, gamma):
    R = np.asarray(camfit.ypr_to_matrix(alpha, np.pi / 2, gamma))
    d = alpha - gamma
    closed_form = np.array([[np.cos(d), np.sin(d), 0], [0, 0, -1], [-np.sin(d), np.cos(d), 0]])
    np.testing.assert_allclose(R, closed_form, atol=1e-15)
    # Another (alpha, gamma) with the same difference gives the same matrix: one DOF lost.
    np.testing.assert_allclose(camfit.ypr_to_matrix(alpha + 0.8, np.pi / 2, gamma + 0.8), R, atol=1e-14)
    out = camfit.matrix_to_ypr(R)
    assert bool(out.gimbal_lock)
    assert float(out.pitch) == pytest.approx(np.pi / 2, abs=1e-12)
    assert float(out.roll) == 0.0
    assert wrap(float(out.yaw) - float(out.roll) - d) == pytest.approx(0.0, abs=1e-12)
    # The recovered angles rebuild the same matrix.
    np.testing.assert_allclose(camfit.ypr_to_matrix(out.yaw, out.pitch, out.roll), R, atol=1e-14)


def test_gimbal_lock_minus_half_pi_keeps_alpha_plus_gamma():
    alpha, gamma = 0.9, -0.2
    R = np.asarray(camfit.ypr_to_matrix(alpha, -np.pi / 2, gamma))
    s = alpha + gamma
    np.testing.assert_allclose(R, [[np.cos(s), -np.sin(s), 0], [0, 0, 1], [-np.sin(s), -np.cos(s), 0]], atol=1e-15)
    out = camfit.matrix_to_ypr(R)
    assert bool(out.gimbal_lock)
    assert float(out.pitch) == pytest.approx(-np.pi / 2, abs=1e-12)
    assert wrap(float(out.yaw) + float(out.roll) - s) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(camfit.ypr_to_matrix(out.yaw, out.pitch, out.roll), R, atol=1e-14)


def test_near_lock_is_not_flagged():
    out = camfit.matrix_to_ypr(camfit.ypr_to_matrix(0.3, np.pi / 2 - 1e-6, 0.2))
    assert not bool(out.gimbal_lock)
    assert float(out.yaw) == pytest.approx(0.3, abs=1e-8)
    assert float(out.roll) == pytest.approx(0.2, abs=1e-8)


@pytest.mark.parametrize("pitch", [np.pi / 2, -np.pi / 2])
def test_gimbal_lock_is_found_in_float32(pitch):
    """Issue 12, defect 6: in float32 cos β at β = ±π/2 is ~4e-8 (cos(float32(π/2))), above a fixed 1e-9;
    the default tolerance follows the dtype, and the one combination (3.27) is still recovered."""
    R = camfit.ypr_to_matrix(np.float32(0.3), np.float32(pitch), np.float32(0.2))
    assert R.dtype == np.float32
    out = camfit.matrix_to_ypr(R)
    assert bool(out.gimbal_lock) and out.yaw.dtype == np.float32
    combo = 0.3 - 0.2 if pitch > 0 else 0.3 + 0.2
    assert float(out.yaw) == pytest.approx(combo, abs=1e-5)
    assert float(out.roll) == 0.0
    # float32 one step (1e-3) from the lock is not locked; float64 keeps its 1e-9.
    assert not bool(camfit.matrix_to_ypr(camfit.ypr_to_matrix(np.float32(0.3), np.float32(pitch * (1 - 1e-3)),
                                                               np.float32(0.2))).gimbal_lock)
    assert camfit.geometry.gimbal_tolerance(np.float64) == 1e-9
