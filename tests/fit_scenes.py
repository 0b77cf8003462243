"""Synthetic fitting scenes for the tests: exact truth, made with camfit's own chain
(whose parity with cv2.projectPoints is tested separately)."""

from __future__ import annotations

import numpy as np

import camfit

W, H = 640, 480
FRUSTUM_L = np.array([-0.115, 0.085, -0.09, 0.078, -0.1, -100.0])   # asymmetric, like a headset's left eye
FRUSTUM_R = np.array([-0.085, 0.115, -0.088, 0.08, -0.1, -100.0])


def _observe(rng, pts, T, fr, which, k, stereo, ipd, free_rel, noise):
    """One image of the points by one eye of rig pose k (T = the rig's T_eye_world), with pixel noise."""
    if free_rel is not None:  # the left eye is the rig pose; the right one is free_rel from it
        pr = camfit.project(pts, free_rel @ T if which == "right" else T, fr, (W, H))
    else:
        pr = camfit.project(pts, T, fr, (W, H), ipd=ipd if stereo else None, which=which if stereo else "cyclopean")
    if not bool(np.all(pr.in_frustum)):
        raise RuntimeError("test scene has points outside the frustum; change the seed.")
    px = np.asarray(pr.pixels) + rng.normal(size=(len(pts), 2)) * noise
    return dict(eye=which, rig_pose=k, point_index=list(range(len(pts))), pixels=px.tolist())


def rig_pose(rng, pitch=None):
    """A random cyclopean pose (position, R_world_eye); ``pitch`` in radians pins the pitch (±π/2: straight up/down)."""
    yaw = rng.uniform(-np.pi, np.pi)
    p = rng.uniform(-0.6, 0.6) if pitch is None else pitch
    roll = rng.uniform(-0.3, 0.3)
    R = np.asarray(camfit.ypr_to_matrix(yaw, p, roll))
    e = rng.normal(size=3) * 0.3 + np.array([0.0, 1.6, 0.0])
    return e, R


def points_in_view(rng, e, R, n, depth=(1.5, 4.0), spread=0.35):
    """n points in front of the eye (along its −z), spread in a cone."""
    d = rng.uniform(*depth, n)
    xy = rng.uniform(-spread, spread, (n, 2)) * d[:, None] * 0.6
    p_eye = np.column_stack([xy, -d])
    return p_eye @ R.T + e


def make_scene(rng, *, stereo=True, per_eye=False, n_poses=1, n_points=30, ipd=0.0635, pitch=None, noise=0.0,
               planar=False, free_rel=None):
    """Returns (problem_observations, points, truth dict)."""
    poses = [rig_pose(rng, pitch) for _ in range(n_poses)]
    e0, R0 = poses[0]
    if planar:
        g = np.stack(np.meshgrid(np.arange(8), np.arange(6)), -1).reshape(-1, 2) * 0.04
        plane = np.column_stack([g - g.mean(0), np.zeros(len(g))])
        pts = plane @ R0.T + e0 - 2.0 * R0[:, 2]  # board 2 m in front of pose 0, facing it
    else:
        pts = points_in_view(rng, e0, R0, n_points)
    obs = []
    truth = dict(poses=poses, ipd=ipd, frusta={}, Ts=[])
    fr_l = FRUSTUM_L
    fr_r = FRUSTUM_R if per_eye else FRUSTUM_L
    for k, (e, R) in enumerate(poses):
        if k > 0 and not planar:
            R = R0 @ np.asarray(camfit.ypr_to_matrix(*rng.uniform(-0.1, 0.1, 3)))
            e = e0 + rng.normal(size=3) * 0.1
            poses[k] = (e, R)
        elif k > 0:
            R = R0 @ np.asarray(camfit.ypr_to_matrix(*rng.uniform(-0.35, 0.35, 3)))
            e = e0 + rng.normal(size=3) * 0.3
            poses[k] = (e, R)
        T = np.asarray(camfit.eye_transform(e, R))
        truth["Ts"].append(T)
        eyes = ("left", "right") if stereo else ("mono",)
        for which in eyes:
            fr = fr_r if which == "right" else fr_l
            obs.append(_observe(rng, pts, T, fr, which, k, stereo, ipd, free_rel, noise))
    truth["frusta"] = dict(left=fr_l, right=fr_r)
    return obs, pts, truth


def board_points(cols=9, rows=6, square=0.025):
    """Inner corners of a chessboard in its own frame (z = 0), as OpenCV's object points."""
    g = np.stack(np.meshgrid(np.arange(cols), np.arange(rows)), -1).reshape(-1, 2) * square
    return np.column_stack([g, np.zeros(len(g))]).astype(np.float64)


def board_sequence(rng, n_views=8, stereo=True, ipd=0.0635, noise=0.3, free_rel=None, per_eye=True):
    """A board seen from many rig poses (as cv2.calibrateCamera sees it): poses look at the board from
    0.35–0.6 m with tilts up to ~35°. Returns (observations, points, truth)."""
    pts = board_points()
    centre = pts.mean(0)
    obs, truth = [], dict(Ts=[], ipd=ipd)
    for k in range(n_views):
        d = rng.uniform(0.35, 0.6)
        tilt = rng.uniform(-0.6, 0.6, 2)
        direction = np.array([np.sin(tilt[0]), np.sin(tilt[1]), -1.0])
        direction /= np.linalg.norm(direction)
        e = centre - d * direction
        up = np.array([np.sin(rng.uniform(-0.3, 0.3)), 1.0, 0.0])
        T = np.asarray(camfit.look_at(e, centre + rng.normal(size=3) * 0.01, up))
        truth["Ts"].append(T)
        for which in (("left", "right") if stereo else ("mono",)):
            fr = FRUSTUM_R if (which == "right" and per_eye) else FRUSTUM_L
            obs.append(_observe(rng, pts, T, fr, which, k, stereo, ipd, free_rel, noise))
    return obs, pts, truth
