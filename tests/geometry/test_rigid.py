"""Rigid transforms: translation (3.3), T_rb (3.20)-(3.22), inverse (3.23)-(3.26), composition.

References: the chapter's block forms written out with numpy, numpy.linalg.inv,
scipy rotations, and the text's own Fig. 3.8 (translate-then-rotate differs from
rotate-then-translate).
"""

import numpy as np
from scipy.spatial.transform import Rotation

import camfit


def random_rigid(seed):
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    t = rng.normal(size=3) * 3
    return R, t


def test_translation_3_3():
    t = np.array([-8.0, -7.0, 2.5])  # the shift of Fig. 3.4 (plus a z part)
    T = np.asarray(camfit.geometry.translation_matrix(t))
    expected = np.eye(4)
    expected[:3, 3] = t
    np.testing.assert_array_equal(T, expected)
    p = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(camfit.transform_points(T, p), p + t, atol=1e-15)


def test_T_rb_block_form_3_21_and_action_3_20_3_22():
    R, t = random_rigid(0)
    T = np.asarray(camfit.rigid_transform(R, t))
    np.testing.assert_array_equal(T[:3, :3], R)
    np.testing.assert_array_equal(T[:3, 3], t)
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
    np.testing.assert_array_equal(camfit.geometry.rigid_rotation(T), R)
    np.testing.assert_array_equal(camfit.geometry.rigid_translation(T), t)
    p = np.random.default_rng(1).normal(size=(10, 3))
    via_320 = p @ R.T + t  # (3.20): R p + t
    via_322 = (np.concatenate([p, np.ones((10, 1))], -1) @ T.T)[:, :3]  # (3.22): T (x, y, z, 1)
    np.testing.assert_allclose(camfit.transform_points(T, p), via_320, atol=1e-14)
    np.testing.assert_allclose(via_322, via_320, atol=1e-14)


def test_T_rb_rotates_first_then_translates_fig_3_8():
    # Fig. 3.8: a unit square, translate x_t = 2 and rotate pi/4, in the two orders.
    R = np.asarray(camfit.geometry.rotation_roll(np.pi / 4))
    trans = camfit.geometry.translation_matrix(np.array([2.0, 0.0, 0.0]))
    rot = camfit.rigid_transform(R, np.zeros(3))
    corner = np.array([1.0, 1.0, 0.0])
    rotate_then_translate = np.asarray(camfit.transform_points(camfit.geometry.compose(trans, rot), corner))
    translate_then_rotate = np.asarray(camfit.transform_points(camfit.geometry.compose(rot, trans), corner))
    np.testing.assert_allclose(rotate_then_translate, [2.0, np.sqrt(2), 0.0], atol=1e-15)
    np.testing.assert_allclose(translate_then_rotate, R @ np.array([3.0, 1.0, 0.0]), atol=1e-15)
    assert np.linalg.norm(rotate_then_translate - translate_then_rotate) > 1.0
    # T_rb = trans @ rot, i.e. (3.21) rotates first.
    np.testing.assert_allclose(camfit.rigid_transform(R, np.array([2.0, 0, 0])), camfit.geometry.compose(trans, rot), atol=1e-15)


def test_inverse_3_26_and_the_wrong_order_3_23():
    R, t = random_rigid(2)
    T = np.asarray(camfit.rigid_transform(R, t))
    inv = np.asarray(camfit.rigid_inverse(T))
    np.testing.assert_allclose(inv @ T, np.eye(4), atol=1e-14)
    np.testing.assert_allclose(T @ inv, np.eye(4), atol=1e-14)
    np.testing.assert_allclose(inv, np.linalg.inv(T), atol=1e-14)
    # (3.26) written out: [R^T | 0] times translate(-t).
    rot_t = np.eye(4)
    rot_t[:3, :3] = R.T
    text_326 = rot_t @ np.asarray(camfit.geometry.translation_matrix(-t))
    np.testing.assert_allclose(inv, text_326, atol=1e-14)
    # (3.23), [R^T | -t], undoes rotation and translation in the wrong order (erratum 5): not an inverse.
    text_323 = np.eye(4)
    text_323[:3, :3] = R.T
    text_323[:3, 3] = -t
    residual = text_323 @ T - np.eye(4)
    assert np.abs(residual).max() > 0.1
    np.testing.assert_allclose(residual[:3, 3], R.T @ t - t, atol=1e-14)  # exactly the misplaced rotation


def test_inverse_of_product_reverses_order_3_24_3_25():
    A, B, C = (np.asarray(camfit.rigid_transform(*random_rigid(s))) for s in (3, 4, 5))
    ABC = np.asarray(camfit.geometry.compose(A, B, C))
    np.testing.assert_allclose(ABC, A @ B @ C, atol=1e-13)
    inv = np.asarray(camfit.geometry.compose(camfit.rigid_inverse(C), camfit.rigid_inverse(B), camfit.rigid_inverse(A)))
    np.testing.assert_allclose(camfit.rigid_inverse(ABC), inv, atol=1e-13)
    np.testing.assert_allclose(ABC @ inv, np.eye(4), atol=1e-13)  # (3.25)
    wrong = np.asarray(camfit.geometry.compose(camfit.rigid_inverse(A), camfit.rigid_inverse(B), camfit.rigid_inverse(C)))
    assert np.abs(ABC @ wrong - np.eye(4)).max() > 0.1


def test_compose_applies_right_to_left():
    A, B = (np.asarray(camfit.rigid_transform(*random_rigid(s))) for s in (6, 7))
    p = np.array([0.3, -1.0, 2.0])
    once = camfit.transform_points(camfit.geometry.compose(A, B), p)
    twice = camfit.transform_points(A, camfit.transform_points(B, p))  # "read right to left", §3.2
    np.testing.assert_allclose(once, twice, atol=1e-14)
    np.testing.assert_array_equal(camfit.geometry.compose(A), A)


def test_rigid_transform_preserves_distances():
    R, t = random_rigid(8)
    p = np.random.default_rng(9).normal(size=(6, 3))
    q = np.asarray(camfit.transform_points(camfit.rigid_transform(R, t), p))
    d = lambda x: np.linalg.norm(x[:, None] - x[None], axis=-1)  # noqa: E731
    np.testing.assert_allclose(d(q), d(p), atol=1e-13)
