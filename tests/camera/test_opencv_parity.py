"""Parity with cv2.projectPoints: camfit's chain and OpenCV's pinhole camera give the same pixels.

For 1000 random eyes (random positions; look-at and random-quaternion
orientations), random asymmetric frusta, random image sizes, left/right/cyclopean
eyes with IPD in [0.05, 0.08] and random points in front of each eye, the pixels
of ``camfit.project`` and of ``cv2.projectPoints`` with ``camfit.eye_to_opencv``'s
(K, rvec, tvec) agree to 1e-9 px in float64. ``opencv_to_eye`` inverts the map.
"""

import cv2
import numpy as np
import pytest

import camfit

N_EYES = 1000
N_POINTS = 16
SIZES = [(640, 480), (1920, 1080), (1000, 1000), (321, 173)]
WHICH = ("left", "right", "cyclopean")


def random_rig(seed):
    rng = np.random.default_rng(seed)
    e = rng.uniform(-5, 5, (N_EYES, 3))
    half = N_EYES // 2
    # First half: look-at with random targets and random up vectors.
    target = e[:half] + rng.normal(size=(half, 3)) * rng.uniform(0.1, 10, (half, 1))
    up = rng.normal(size=(half, 3))
    T_look = np.asarray(camfit.look_at(e[:half], target, up))
    # Second half: random quaternion orientations (R_world_eye = R(q)).
    q = rng.normal(size=(N_EYES - half, 4))
    T_quat = np.asarray(camfit.eye_transform(e[half:], camfit.quat_to_matrix(q)))
    T = np.concatenate([T_look, T_quat])
    # Random asymmetric frusta: OpenXR-style angles, at least 0.1 rad wide.
    a_left = rng.uniform(-1.2, 0.2, N_EYES)
    a_right = a_left + rng.uniform(0.1, 1.6, N_EYES)
    a_down = rng.uniform(-1.2, 0.2, N_EYES)
    a_up = a_down + rng.uniform(0.1, 1.6, N_EYES)
    fov = np.stack([a_left, np.minimum(a_right, 1.45), a_up.clip(max=1.45), a_down], -1)
    near = -rng.uniform(0.01, 2.0, N_EYES)
    far = near * rng.uniform(1.5, 1e4, N_EYES)
    fr = np.asarray(camfit.fov_to_frustum(fov, near, far))
    ipd = rng.uniform(0.05, 0.08, N_EYES)
    which = np.array([WHICH[i % 3] for i in range(N_EYES)])
    size_index = rng.integers(0, len(SIZES), N_EYES)
    # Points in front of each (left/right/cyclopean) eye, spread over the window and 20% beyond.
    u = rng.uniform(-0.2, 1.2, (N_EYES, N_POINTS))
    v = rng.uniform(-0.2, 1.2, (N_EYES, N_POINTS))
    depth = rng.uniform(0.1, 50.0, (N_EYES, N_POINTS))
    s = depth / -near[:, None]
    l, r, b, t = (fr[:, i, None] for i in range(4))
    p_eye = np.stack([(l + (r - l) * u) * s, (b + (t - b) * v) * s, -depth], -1)
    E = np.select(
        [(which == w)[:, None, None] for w in WHICH],
        [np.asarray(camfit.camera.stereo_eye_transform(T, ipd, w)) for w in WHICH],
    )
    points = np.asarray(camfit.transform_points(camfit.rigid_inverse(E)[:, None], p_eye))
    return dict(T=T, fr=fr, ipd=ipd, which=which, size_index=size_index, points=points, near=near, far=far)


@pytest.fixture(scope="module")
def rig():
    return random_rig(2024)


def groups(rig):
    """(image size, which eye, the eyes that use them). Every call sees all eyes, so that the
    arrays keep one shape (no recompilation); each eye's own answer is picked afterwards."""
    for si, size in enumerate(SIZES):
        for which in WHICH:
            yield size, which, (rig["size_index"] == si) & (rig["which"] == which)


def test_project_matches_cv2_projectPoints_on_1000_eyes(rig):
    ours = np.full((N_EYES, N_POINTS, 2), np.nan)
    K, rvec, tvec = np.zeros((N_EYES, 3, 3)), np.zeros((N_EYES, 3)), np.zeros((N_EYES, 3))
    for size, which, sel in groups(rig):
        ipd = None if which == "cyclopean" else rig["ipd"]
        proj = camfit.project(
            rig["points"], rig["T"][:, None], rig["fr"][:, None], size,
            ipd=None if ipd is None else ipd[:, None], which=which,
        )
        assert np.all(np.asarray(proj.in_front))
        ours[sel] = np.asarray(proj.pixels)[sel]
        cam = camfit.eye_to_opencv(rig["T"], rig["fr"], size, ipd=ipd, which=which)
        K[sel], rvec[sel], tvec[sel] = (np.asarray(x)[sel] for x in cam[:3])
    assert np.all(np.isfinite(ours))
    max_diff = 0.0
    for i in range(N_EYES):
        ref, _ = cv2.projectPoints(rig["points"][i], rvec[i], tvec[i], K[i], None)
        max_diff = max(max_diff, float(np.max(np.abs(ref[:, 0, :] - ours[i]))))
    assert max_diff <= 1e-9, f"max |camfit - cv2.projectPoints| = {max_diff:.3g} px"


def test_opencv_R_is_rodrigues_of_rvec_and_the_flip(rig):
    # All eyes at once (the shapes of the test above, so nothing new is compiled); check every 7th.
    cam = camfit.eye_to_opencv(rig["T"], rig["fr"], SIZES[0], ipd=rig["ipd"], which="left")
    R, rvec, tvec = (np.asarray(x) for x in (cam.R, cam.rvec, cam.tvec))
    E = np.asarray(camfit.camera.stereo_eye_transform(rig["T"], rig["ipd"], "left"))
    F = np.diag([1.0, -1.0, -1.0])
    for j in range(0, N_EYES, 7):
        R_cv, _ = cv2.Rodrigues(rvec[j])
        np.testing.assert_allclose(R_cv, R[j], atol=1e-14)
        np.testing.assert_allclose(R[j], F @ E[j, :3, :3], atol=1e-15)
        np.testing.assert_allclose(tvec[j], F @ E[j, :3, 3], atol=1e-15)


def test_opencv_to_eye_inverts_eye_to_opencv(rig):
    worst_T = worst_fr = 0.0
    for size, which, _ in groups(rig):
        ipd = None if which == "cyclopean" else rig["ipd"]
        K, rvec, tvec, _ = camfit.eye_to_opencv(rig["T"], rig["fr"], size, ipd=ipd, which=which)
        T_back, fr_back = camfit.opencv_to_eye(K, rvec, tvec, size, rig["near"], rig["far"], ipd=ipd, which=which)
        worst_T = max(worst_T, float(np.max(np.abs(np.asarray(T_back) - rig["T"]))))
        rel = np.abs(np.asarray(fr_back) - rig["fr"]) / np.abs(rig["fr"]).max(-1, keepdims=True)
        worst_fr = max(worst_fr, float(rel.max()))
    assert worst_T <= 1e-12
    assert worst_fr <= 1e-14


def test_symmetric_eye_at_origin_known_answer():
    # A centred 90-degree frustum on 101 x 51 pixels: K = [[50.5, 0, 50], [0, 25.5, 25], [0, 0, 1]],
    # the identity eye maps to rvec = 0 and tvec = 0 after the flip, and the optical axis hits the centre pixel.
    fr = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, -100.0])
    cam = camfit.eye_to_opencv(np.eye(4), fr, (101, 51))
    np.testing.assert_allclose(cam.K, [[50.5, 0, 50], [0, 25.5, 25], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(cam.R, np.diag([1.0, -1.0, -1.0]), atol=1e-15)  # a half turn about x
    assert np.linalg.norm(np.asarray(cam.rvec)) == pytest.approx(np.pi, abs=1e-15)
    np.testing.assert_array_equal(cam.tvec, np.zeros(3))
    pts = np.array([[0.0, 0.0, -3.0], [0.5, 0.5, -1.0]])  # straight ahead; up-right
    ref, _ = cv2.projectPoints(pts, np.asarray(cam.rvec), np.asarray(cam.tvec), np.asarray(cam.K), None)
    np.testing.assert_allclose(ref[:, 0], [[50.0, 25.0], [75.25, 12.25]], atol=1e-12)
    np.testing.assert_allclose(camfit.project(pts, np.eye(4), fr, (101, 51)).pixels, ref[:, 0], atol=1e-12)


def test_opencv_quat_of_eye_is_the_flip_of_the_eye_rotation():
    # scipy's rotations as the reference: R(q_cv) = F·R_eye_world = F·R_world_eyeᵀ, and cv2.Rodrigues of its log.
    from scipy.spatial.transform import Rotation

    from camfit.camera._pixels import opencv_quat_of_eye

    F = np.diag([1.0, -1.0, -1.0])
    rot = Rotation.random(50, random_state=3)
    q_we = np.roll(rot.as_quat(), 1, -1)                              # scipy's (x, y, z, w) → (w, x, y, z)
    q_we = np.concatenate([q_we, [[1.0, 0, 0, 0], [0.0, 1, 0, 0], [0.0, 0, 0, 1]]])   # identity, half-turns
    q_cv = np.asarray(opencv_quat_of_eye(q_we))
    R_want = F @ np.swapaxes(Rotation.from_quat(np.roll(q_we, -1, -1)).as_matrix(), -1, -2)
    np.testing.assert_allclose(Rotation.from_quat(np.roll(q_cv, -1, -1)).as_matrix(), R_want, atol=1e-15)
    for j in range(0, len(q_cv), 9):
        rvec = np.asarray(camfit.geometry.quat_log(q_cv[j]))
        np.testing.assert_allclose(cv2.Rodrigues(rvec)[0], R_want[j], atol=1e-14)
    # The way back: R_world_eye = R_cvᵀ·F, and the round trip is exact (a permutation with signs).
    from camfit.camera._pixels import eye_quat_of_opencv

    back = np.asarray(eye_quat_of_opencv(q_cv))
    np.testing.assert_allclose(Rotation.from_quat(np.roll(back, -1, -1)).as_matrix(),
                               np.swapaxes(R_want, -1, -2) @ F, atol=1e-15)
    np.testing.assert_array_equal(back, q_we)


def test_opencv_quat_of_eye_names_a_bad_shape():
    from camfit.camera._pixels import opencv_quat_of_eye

    from camfit.camera._pixels import eye_quat_of_opencv

    with pytest.raises(ValueError, match="q_world_eye"):
        opencv_quat_of_eye(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="q_cv"):
        eye_quat_of_opencv(np.zeros(5))
