"""The eye transform (3.35)-(3.36) and look-at (3.37)-(3.38), with erratum 3.

References: (3.36) and (3.38) written out with numpy, and the gluLookAt formula of
the OpenGL reference page (f = normalize(center - eye), s = f x up, u = s x f,
M = [s; u; -f] translate(-eye)), which is the same map with the normalisation.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import camfit


def glu_look_at(eye, center, up):
    """gluLookAt as specified by the OpenGL 2.1 reference page (s normalised)."""
    f = (center - eye) / np.linalg.norm(center - eye)
    s = np.cross(f, up)
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    M = np.eye(4)
    M[0, :3], M[1, :3], M[2, :3] = s, u, -f
    T = np.eye(4)
    T[:3, 3] = -eye
    return M @ T


def test_T_eye_is_3_36():
    R = Rotation.random(random_state=0).as_matrix()
    e = np.array([1.0, -2.0, 0.5])
    T = np.asarray(camfit.eye_transform(e, R))
    left = np.eye(4)
    left[:3, :3] = R.T  # rows x^T, y^T, z^T
    right = np.eye(4)
    right[:3, 3] = -e
    np.testing.assert_allclose(T, left @ right, atol=1e-15)
    # The eye sits at the origin of its frame and its own axes become the unit axes.
    np.testing.assert_allclose(camfit.transform_points(T, e), np.zeros(3), atol=1e-15)
    for k in range(3):
        np.testing.assert_allclose(camfit.transform_points(T, e + R[:, k]), np.eye(3)[k], atol=1e-15)
    np.testing.assert_allclose(T, camfit.rigid_inverse(camfit.rigid_transform(R, e)), atol=1e-15)


def test_look_at_is_3_37_3_38_with_normalisation():
    rng = np.random.default_rng(1)
    for _ in range(20):
        e, p = rng.normal(size=3) * 3, rng.normal(size=3) * 3
        u = rng.normal(size=3)
        c = (p - e) / np.linalg.norm(p - e)  # (3.37)
        z = -c
        x = np.cross(u, z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)  # (3.38), with x normalised
        R = np.asarray(camfit.camera.look_at_rotation(e, p, u))
        np.testing.assert_allclose(R, np.stack([x, y, z], -1), atol=1e-14)
        T = np.asarray(camfit.look_at(e, p, u))
        np.testing.assert_allclose(T, camfit.eye_transform(e, R), atol=1e-14)
        np.testing.assert_allclose(T, glu_look_at(e, p, u), atol=1e-14)
        # The target lands on the eye's -z axis, so at the centre of the screen.
        np.testing.assert_allclose(camfit.transform_points(T, p), [0, 0, -np.linalg.norm(p - e)], atol=1e-13)


def test_erratum_3_unnormalised_x_is_not_unit():
    e, p = np.zeros(3), np.array([0.0, -1.0, -1.0])  # looking down and forward: c not perpendicular to up
    u = np.array([0.0, 1.0, 0.0])
    c = (p - e) / np.linalg.norm(p - e)
    text_x = np.cross(u, -c)  # (3.38) as printed
    assert abs(np.linalg.norm(text_x) - 1 / np.sqrt(2)) < 1e-15  # not a unit vector
    R = np.asarray(camfit.camera.look_at_rotation(e, p, u))
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(R[:, 0], text_x / np.linalg.norm(text_x), atol=1e-15)
    # y is z x x, the part of u perpendicular to c (the text's "correction").
    y_expected = u - (u @ c) * c
    np.testing.assert_allclose(R[:, 1], y_expected / np.linalg.norm(y_expected), atol=1e-15)


def test_look_at_with_up_perpendicular_keeps_up_as_y():
    R = np.asarray(camfit.camera.look_at_rotation(np.zeros(3), np.array([0.0, 0.0, -5.0]), np.array([0.0, 1.0, 0.0])))
    np.testing.assert_allclose(R, np.eye(3), atol=1e-15)  # the eye of Fig. 3.14 itself
    R = np.asarray(camfit.camera.look_at_rotation(np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 2.0])))
    np.testing.assert_allclose(R[:, 1], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(R[:, 2], [-1, 0, 0], atol=1e-15)


@pytest.mark.parametrize(
    "target,up,x_expected",
    [
        ((0.0, -3.0, 0.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0)),  # straight down, up = +y (documented: x = +x)
        ((0.0, 3.0, 0.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0)),  # straight up
        ((0.0, 0.0, -2.0), (0.0, 0.0, 5.0), (1.0, 0.0, 0.0)),  # up antiparallel along z
        ((4.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),  # along x: least aligned is y (x before y on ties)
        ((0.0, 0.0, -2.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)),  # zero up: like the parallel case
    ],
)
def test_look_at_up_parallel_is_defined_and_a_rotation(target, up, x_expected):
    R = np.asarray(camfit.camera.look_at_rotation(np.zeros(3), np.array(target), np.array(up)))
    assert np.all(np.isfinite(R))
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-15)
    c = np.array(target) / np.linalg.norm(target)
    np.testing.assert_allclose(R[:, 2], -c, atol=1e-15)  # still looks at the target
    np.testing.assert_allclose(R[:, 0], x_expected, atol=1e-15)


def test_look_at_nearly_parallel_uses_the_up_vector():
    # Just off parallel, the true (normalised) cross product decides, however small.
    up = np.array([1e-6, 1.0, 0.0])
    R = np.asarray(camfit.camera.look_at_rotation(np.zeros(3), np.array([0.0, -1.0, 0.0]), up))
    x = np.cross(up, [0.0, 1.0, 0.0])
    np.testing.assert_allclose(R[:, 0], x / np.linalg.norm(x), atol=1e-9)
    np.testing.assert_allclose(R[:, 0], [0.0, 0.0, 1.0], atol=1e-9)


def test_look_at_batched_over_eyes():
    rng = np.random.default_rng(2)
    e, p, u = rng.normal(size=(5, 3)), rng.normal(size=(5, 3)), np.array([0.0, 1.0, 0.0])
    T = np.asarray(camfit.look_at(e, p, u))
    assert T.shape == (5, 4, 4)
    for i in range(5):
        np.testing.assert_allclose(T[i], glu_look_at(e[i], p[i], u), atol=1e-14)
