"""Non-rotations are refused by name (issue 36): a zero axis, a zero, singular, scaled or reflected matrix, a
zero or scaled ``T_eye_world``. Concrete values raise ``ValueError``; traced ones (jit) are not checked and stay
NaN-free. References: scipy.spatial.transform.Rotation for the rotations that must still pass."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import camfit

FR = np.array([-0.3, 0.5, -0.2, 0.25, -0.4, -30.0])
SIZE = (64, 48)
PTS = np.array([[0.1, 0.2, -2.0], [-0.3, 0.1, -5.0]])

NOT_ROTATIONS = {
    "zeros": np.zeros((3, 3)),
    "reflection diag(1, 1, -1)": np.diag([1.0, 1.0, -1.0]),
    "scaled 2·I": 2.0 * np.eye(3),
    "scaled 1.01·R": 1.01 * Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix(),
    "singular rank 2": np.diag([1.0, 1.0, 0.0]),
    "point reflection -I": -np.eye(3),
}


@pytest.mark.parametrize("R", list(NOT_ROTATIONS.values()), ids=list(NOT_ROTATIONS))
@pytest.mark.parametrize("fn", [camfit.quat_from_matrix, camfit.matrix_to_rotvec], ids=["quat", "rotvec"])
def test_non_rotation_matrices_raise_naming_R(fn, R):
    with pytest.raises(ValueError, match=r"argument `R` must be a rotation matrix"):
        fn(R)


def test_batch_names_the_first_bad_entry():
    R = np.stack([np.eye(3), Rotation.from_rotvec([0, 0, 1.0]).as_matrix(), np.diag([1.0, -1.0, 1.0])])
    with pytest.raises(ValueError, match=r"`R`\[2\]"):
        camfit.quat_from_matrix(R)


def test_rotations_with_rounding_still_pass_and_agree_with_scipy():
    rng = np.random.default_rng(0)
    R = Rotation.random(50, random_state=1).as_matrix()
    R_noisy = R + 1e-6 * rng.standard_normal(R.shape)       # six printed digits
    q = np.asarray(camfit.quat_from_matrix(R_noisy))
    ref = Rotation.from_matrix(R_noisy).as_quat(scalar_first=True)
    ref *= np.where(ref[:, :1] < 0, -1.0, 1.0)
    np.testing.assert_allclose(q, ref, atol=1e-5)
    R32 = np.asarray(camfit.quat_to_matrix(np.float32(Rotation.random(20, random_state=2).as_quat())))
    camfit.quat_from_matrix(R32)                               # float32 rounding passes


def test_traced_non_rotation_is_not_checked_and_stays_finite():
    q = jax.jit(camfit.quat_from_matrix)(jnp.zeros((3, 3)))
    assert np.all(np.isfinite(np.asarray(q)))
    with pytest.raises(ValueError, match="`R`"):       # grad knows the values: they are checked
        jax.grad(lambda R: camfit.quat_from_matrix(R).sum())(jnp.zeros((3, 3)))


def test_zero_axis_with_non_zero_angle_raises():
    with pytest.raises(ValueError, match="argument `axis` holds a zero vector"):
        camfit.quat_from_axis_angle(np.zeros(3), 1.0)
    with pytest.raises(ValueError, match="`axis`"):
        camfit.quat_from_axis_angle(np.array([[1.0, 0, 0], [0, 0, 0]]), np.array([0.5, 0.5]))


def test_zero_axis_with_zero_angle_is_the_identity_round_trip():
    axis, angle = camfit.geometry.quat_to_axis_angle(np.array([1.0, 0, 0, 0]))
    np.testing.assert_array_equal(np.asarray(camfit.quat_from_axis_angle(axis, angle)), [1.0, 0, 0, 0])


def test_traced_zero_axis_gives_the_unit_identity_with_finite_gradients():
    f = jax.jit(camfit.quat_from_axis_angle)
    np.testing.assert_allclose(np.asarray(f(jnp.zeros(3), 1.0)), [1.0, 0, 0, 0])   # was (0.878, 0, 0, 0)
    g = jax.grad(lambda a, t: jax.jit(camfit.quat_from_axis_angle)(a, t).sum(), argnums=(0, 1))(jnp.zeros(3), 1.0)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in g)
    # Away from zero the value is (3.30): agrees with scipy.
    q = np.asarray(camfit.quat_from_axis_angle(np.array([0.0, 2.0, 0.0]), 1.0))
    np.testing.assert_allclose(q, Rotation.from_rotvec([0, 1.0, 0]).as_quat(scalar_first=True), atol=1e-15)


def _T(R, t=(0.0, 0.0, 0.0)):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


@pytest.mark.parametrize("T", [np.zeros((4, 4)), _T(np.zeros((3, 3))), _T(2.0 * np.eye(3)),
                               _T(np.diag([1.0, 1.0, -1.0])), np.diag([1.0, 1.0, 1.0, 0.0])],
                         ids=["zeros", "zero block", "scaled", "reflection", "last row zero"])
def test_project_refuses_a_non_rigid_T_eye_world(T):
    with pytest.raises(ValueError, match="argument `T_eye_world`"):
        camfit.project(PTS, T, FR, SIZE)


def test_project_T_world_model_may_scale_but_not_collapse():
    S = np.diag([2.0, 2.0, 2.0, 1.0])
    scaled = camfit.project(PTS, np.eye(4), FR, SIZE, T_world_model=S).pixels
    np.testing.assert_allclose(np.asarray(scaled), np.asarray(camfit.project(2 * PTS, np.eye(4), FR, SIZE).pixels))
    with pytest.raises(ValueError, match="argument `T_world_model`"):
        camfit.project(PTS, np.eye(4), FR, SIZE, T_world_model=np.zeros((4, 4)))


def test_project_names_the_bad_eye_of_a_batch():
    T = np.stack([np.eye(4), np.zeros((4, 4))])[:, None]
    with pytest.raises(ValueError, match=r"`T_eye_world`\[1, 0\]"):
        camfit.project(PTS, T, FR, SIZE)


def test_project_under_jit_is_not_checked():
    pr = jax.jit(lambda T: camfit.project(PTS, T, FR, SIZE))(jnp.zeros((4, 4)))
    assert not np.any(np.asarray(pr.in_front))        # no image, flagged; not checkable under jit
