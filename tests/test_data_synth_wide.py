"""data_synth.wide: wide-lens rigs projected as OpenCV projects their truth.

References: cv2.fisheye.projectPoints and cv2.omnidir.projectPoints of the truth (object points, board pose,
stereo R, T, the lens' K, D, xi); the angle of a ray off the optical axis, atan2(√(x² + y²), z), written out
here; Kannala–Brandt's equation (beyond 90°, where cv2.fisheye cannot project); OpenCV's image bounds (pixel centres 0 … W − 1).
"""

import cv2
import numpy as np
import pytest

import data_synth


def opencv_pixels(rig, camera, view):
    """cv2's projection of view ``view``'s board into ``camera``."""
    Rb = cv2.Rodrigues(rig.board_rvecs[view])[0]
    R, t = rig.R[camera] @ Rb, rig.R[camera] @ rig.board_tvecs[view] + rig.T[camera]
    rvec = cv2.Rodrigues(R)[0]
    K, D, xi = rig.opencv(camera)
    X = rig.object_points.reshape(-1, 1, 3)
    if rig.model == "fisheye":
        return cv2.fisheye.projectPoints(X, rvec, t, K, D)[0].reshape(-1, 2), X.reshape(-1, 3) @ R.T + t
    return cv2.omnidir.projectPoints(X, rvec, t, K, xi, D)[0].reshape(-1, 2), X.reshape(-1, 3) @ R.T + t


def kannala_brandt(X, K, D):
    rho = np.hypot(X[:, 0], X[:, 1])
    theta = np.arctan2(rho, X[:, 2])
    theta_d = theta * (1 + D[0] * theta**2 + D[1] * theta**4 + D[2] * theta**6 + D[3] * theta**8)
    return (X[:, :2] * (theta_d / rho)[:, None]) * np.diag(K)[:2] + K[:2, 2]


@pytest.mark.parametrize("model, bucket", [("fisheye", (200.0, 220.0)), ("omnidir", (120.0, 150.0))])
def test_stereo_rig_pixels_equal_cv2_projections_and_honour_the_fov(model, bucket):
    rig = data_synth.wide_rig(model, 4, fov_bucket=bucket, stereo=True, n_views=6, pixel_sigma=0.3)
    assert bucket[0] <= rig.fov_deg <= bucket[1]
    theta_max = np.radians(rig.fov_deg) / 2
    W, H = rig.image_size
    widest = 0.0
    for c in range(2):
        K, D, xi = rig.opencv(c)
        for v in range(rig.board_rvecs.shape[0]):
            want, X = opencv_pixels(rig, c, v)
            m = rig.mask[c, v]
            front = m & (X[:, 2] > 0)   # cv2.fisheye projects only points in front of the camera's plane
            np.testing.assert_allclose(rig.pixels_true[c, v][front], want[front], atol=1e-7, rtol=0)
            if model == "fisheye":   # beyond 90°: Kannala–Brandt's equation with θ = atan2(ρ, z)
                want[m] = kannala_brandt(X[m], K, D)
            np.testing.assert_allclose(rig.pixels_true[c, v][m], want[m], atol=1e-7, rtol=0)
            theta = np.arctan2(np.hypot(X[:, 0], X[:, 1]), X[:, 2])
            assert np.all(theta[m] <= theta_max + 1e-12) and m.mean() >= 0.5
            u, vv = want[m].T
            assert np.all((u >= -0.5) & (u <= W - 0.5) & (vv >= -0.5) & (vv <= H - 0.5))
            assert np.all(np.isnan(rig.pixels[c, v][~m]))
            noise = rig.pixels[c, v][m] - want[m]
            assert 0.05 < noise.std() < 1.0
            widest = max(widest, theta[m].max())
    assert widest > 0.8 * theta_max   # boards reach towards the rim of the image circle


def test_same_seed_same_rig_and_every_model_draws():
    a = data_synth.wide_rig("eucm", 9, fov_deg=200.0, n_views=3)
    b = data_synth.wide_rig("eucm", 9, fov_deg=200.0, n_views=3)
    c = data_synth.wide_rig("double_sphere", 9, fov_deg=200.0, n_views=3)
    np.testing.assert_array_equal(a.pixels_true, b.pixels_true)
    assert a.fov_deg == 200.0 and a.params.shape == (1, 6) and c.params.shape == (1, 6)
    with pytest.raises(ValueError, match="fov_bucket"):
        data_synth.wide_rig("fisheye", 0, fov_bucket=(100.0, 130.0))
    with pytest.raises(ValueError, match="no OpenCV form"):
        a.opencv(0)
