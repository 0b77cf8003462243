"""Undistortion and rectification maps (camera/_maps) against OpenCV's.

References: cv2.fisheye.initUndistortRectifyMap, cv2.omnidir.initUndistortRectifyMap (RECTIFY_PERSPECTIVE,
RECTIFY_CYLINDRICAL, RECTIFY_LONGLATI), cv2.initUndistortRectifyMap (5 and 14 coefficients),
cv2.fisheye.estimateNewCameraMatrixForUndistortRectify, and cv2.remap of an image drawn from a known function.
Maps are 160 × 120, so each model's program compiles once and small.
"""

import cv2
import numpy as np
import pytest

from camfit.camera import estimate_new_K, undistort_rectify_map

SIZE = (160, 120)
R = cv2.Rodrigues(np.array([0.1, -0.05, 0.08]))[0]
P = np.array([[40.0, 0, 85], [0, 42, 58], [0, 0, 1]])
ANGULAR_K = np.array([[SIZE[0] / np.pi, 0, 0], [0, SIZE[1] / np.pi, 0], [0, 0, 1]])   # omnidir's sample: 180°
FISHEYE = np.array([70.0, 72, 80, 60, 0.05, -0.02, 0.01, -0.003, 0.0])
OMNIDIR = np.array([70.0, 72, 80, 60, 0.5, 1.1, -0.1, 0.02, 0.001, -0.002])
DIST14 = np.array([-0.1, 0.02, 0.001, -0.002, 0.003, 0.01, -0.004, 0.002, 0.002, -0.001, 0.001, 0.0005, 0.02, -0.01])
TOL = 1e-3   # px, the tolerance


def K_of(p, skew=0.0):
    return np.array([[p[0], skew, p[2]], [0, p[1], p[3]], [0, 0, 1]])


def assert_maps_equal(ours, theirs):
    for a, b in zip(ours, theirs):
        assert a.dtype == np.float32 and a.shape == (SIZE[1], SIZE[0])
        np.testing.assert_allclose(a, b, atol=TOL, rtol=0)


def test_fisheye_map_equals_cv2_fisheye():
    want = cv2.fisheye.initUndistortRectifyMap(K_of(FISHEYE), FISHEYE[4:8], R, P, SIZE, cv2.CV_32FC1)
    assert_maps_equal(undistort_rectify_map("fisheye", FISHEYE, R, P, SIZE), want)


@pytest.mark.parametrize("projection, flag, new_K", [
    ("perspective", cv2.omnidir.RECTIFY_PERSPECTIVE, P),
    ("cylindrical", cv2.omnidir.RECTIFY_CYLINDRICAL, ANGULAR_K),
    ("longlat", cv2.omnidir.RECTIFY_LONGLATI, ANGULAR_K),
])
def test_omnidir_map_equals_cv2_omnidir(projection, flag, new_K):
    K = K_of(OMNIDIR, skew=OMNIDIR[4])
    want = cv2.omnidir.initUndistortRectifyMap(K, OMNIDIR[6:], np.array([[OMNIDIR[5]]]), R, new_K, SIZE,
                                               cv2.CV_32FC1, flag)
    assert_maps_equal(undistort_rectify_map("omnidir", OMNIDIR, R, new_K, SIZE, projection=projection), want)


@pytest.mark.parametrize("model, n", [("radtan5", 5), ("tilted", 14)])
def test_pinhole_map_equals_cv2(model, n):
    want = cv2.initUndistortRectifyMap(K_of(FISHEYE), DIST14[:n], R, P, SIZE, cv2.CV_32FC1)
    assert_maps_equal(undistort_rectify_map(model, np.r_[FISHEYE[:4], DIST14[:n]], R, P, SIZE), want)


def test_a_ray_outside_the_valid_region_maps_to_minus_one():
    # ξ = 0.5 sees only Z_s > −0.5, i.e. rays within 120° of the axis: the longlat image's left and right
    # columns (longitude near 0 and π, 90° off the axis) are valid, its corners behind the camera are not.
    p = OMNIDIR.copy()
    p[5] = 0.5
    wide = ANGULAR_K.copy()
    wide[:2, :2] /= 2   # 360° × 360° of longitude and latitude
    mx, my = undistort_rectify_map("omnidir", p, None, wide, SIZE, projection="longlat")
    a, b = np.meshgrid(np.arange(SIZE[0]) / wide[0, 0], np.arange(SIZE[1]) / wide[1, 1])
    z = np.sin(a) * np.sin(b)   # the ray's cosine to the axis (longlat rays are unit)
    clear = np.abs(z + 0.5) > 1e-6   # off the region's rim, where rounding may fall either way
    np.testing.assert_array_equal((mx == -1)[clear], (z < -0.5)[clear])
    np.testing.assert_array_equal(mx == -1, my == -1)
    assert 0.1 < (mx == -1).mean() < 0.9


@pytest.mark.parametrize("balance, new_size, fov_scale", [(0.0, None, 1.0), (0.7, (200, 100), 1.3)])
def test_new_K_equals_cv2_fisheye_estimate(balance, new_size, fov_scale):
    want = cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(
        K_of(FISHEYE), FISHEYE[4:8], SIZE, R, balance=balance, new_size=new_size or (0, 0), fov_scale=fov_scale)
    got = estimate_new_K("fisheye", FISHEYE, SIZE, R, balance=balance, new_size=new_size, fov_scale=fov_scale)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_remap_round_trip_of_a_synthetic_image():
    # A smooth image f(ray) of the scene's directions: drawn through the lens and undistorted by the map, it is
    # f of the rectified pixel's ray again (up to bilinear interpolation of a smooth function).
    def scene(x, y, z):
        return (np.sin(3 * x / z) * np.cos(2 * y / z) + 1.5) * 80

    W, H = SIZE
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    x, y = cv2.fisheye.undistortPoints(np.stack([u, v], -1).reshape(-1, 1, 2), K_of(FISHEYE), FISHEYE[4:8]
                                       ).reshape(H, W, 2).transpose(2, 0, 1)
    lens_image = scene(x, y, np.ones_like(x)).astype(np.float32)
    new_K = estimate_new_K("fisheye", FISHEYE, SIZE, balance=0.0)
    mx, my = undistort_rectify_map("fisheye", FISHEYE, None, new_K, SIZE)
    out = cv2.remap(lens_image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=-1)
    a, b = (u - new_K[0, 2]) / new_K[0, 0], (v - new_K[1, 2]) / new_K[1, 1]
    inside = (mx > 1) & (mx < W - 2) & (my > 1) & (my < H - 2)
    assert inside.mean() > 0.9   # balance 0 crops to the lens' image
    np.testing.assert_allclose(out[inside], scene(a, b, np.ones_like(a))[inside], atol=1.5)


def test_longlat_new_K_of_an_equidistant_lens_is_the_lens_focal_length():
    # An equidistant lens (k = 0) centred on the image: the edge midpoints lie θ = (W/2)/f and (H/2)/f off the
    # axis, so longitude and latitude are π/2 ∓ θ and every candidate focal length is f; the centre (π/2, π/2)
    # lands at the image's centre: c = (W/2, H/2) − (π/2) f.
    W, H = SIZE
    f = 60.0   # the edges 76° and 57° off the axis, inside longitudes and latitudes of (0, π)
    lens = np.array([f, f, W / 2, H / 2, 0, 0, 0, 0, 0])
    got = estimate_new_K("fisheye", lens, SIZE, projection="longlat", balance=0.4)
    want = np.array([[f, 0, W / 2 - np.pi / 2 * f], [0, f, H / 2 - np.pi / 2 * f], [0, 0, 1]])
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_perspective_new_K_of_a_lens_wider_than_the_view_stops_at_80_degrees():
    # An equidistant lens whose edge midpoints lie 115° and 86° off the axis: each is moved in to 80°, so the
    # normalised edges are ±tan 80° and balance 0 gives f = (W/2)/tan 80°.
    W, H = SIZE
    lens = np.array([40.0, 40.0, W / 2, H / 2, 0, 0, 0, 0, 0])
    got = estimate_new_K("fisheye", lens, SIZE, balance=0.0)
    np.testing.assert_allclose(got[0, 0], (W / 2) / np.tan(np.radians(80)), rtol=1e-9)
    np.testing.assert_allclose(got[:2, 2], [W / 2, H / 2], atol=1e-9)
