"""The fitter's start: θ₀ from the closed-form starts of ``_closed_form.py`` (per image: DLT or homography, Zhang's
focal lengths, or the pose for known intrinsics by ``fit_pose_batch``'s core), averaged per rig pose and eye."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..camera._pixels import opencv_to_eye_frame
from ..geometry._quaternion import quat_exp, quat_from_matrix, quat_normalize, quat_to_matrix
from ..numerics import HOMOGRAPHY_START_RATIO
from ._closed_form import (_k_to_tangents, decompose_projection, focal_from_homographies, plane_frame, pose_from_homography,
                    robust_dlt_homography, robust_dlt_projection, tangents_to_k)
from ._model import Layout, image_rows
from ._pose import _fit_core as _pose_core
from ._pose import default_xtol as default_pose_xtol
from ._problem import FitStructure


def image_cameras(points, pixels, structure: FitStructure, K_known=None, weights=None, dlts=None):
    """Per image (K, R_cv, t_cv) from the linear start; ``K_known`` (I, 3, 3) fixes K where given;
    ``weights`` (M,) weigh the DLT's and homography's rows (0 leaves an observation out; the PnP start for
    known intrinsics does not use them). ``dlts``: ``image_dlts`` of the same arrays, when the caller has
    them (the DLT start then starts its reweighting from them)."""
    W, H = structure.image_size
    idx, w = image_rows(structure)
    masks = jnp.asarray(w, dtype=points.dtype)
    if weights is not None:
        masks = masks * jnp.asarray(weights, points.dtype)[idx]
    X = points[np.array(structure.obs_point)[idx]]                  # (I, n, 3): each image's own rows
    uv = pixels[idx]
    if structure.planar:
        c, B = plane_frame(points)
        x2 = ((X - c) @ B)[..., :2]
        Hs = jax.vmap(robust_dlt_homography)(x2, uv, masks)
        cx, cy = (W - 1) / 2, (H - 1) / 2
        f0 = float(0.5 * (W + H) / 2 / np.tan(np.deg2rad(30.0)))   # a Python float: keeps float32 float32
        Ks = []
        eyes = np.array(structure.image_eye)
        for e in sorted(set(eyes.tolist())):
            sel = jnp.asarray((eyes == e).astype(np.float64), dtype=points.dtype)
            fx, fy, _ = focal_from_homographies(Hs, sel, cx, cy, f0)
            Ks.append((e, tangents_to_k(_k_to_tangents(
                jnp.array([[1.0, 0, cx], [0, 1.0, cy], [0, 0, 1.0]], points.dtype)
                .at[0, 0].set(fx).at[1, 1].set(fy), W, H), W, H)))
        Kd = dict(Ks)
        K_img = jnp.stack([Kd[int(e)] for e in eyes])
        if K_known is not None:
            K_img = K_known
        Rp, tp = jax.vmap(pose_from_homography)(Hs, K_img)
        Rs = Rp @ B.T
        return K_img, Rs, tp - jnp.einsum("nij,j->ni", Rs, c)
    if K_known is not None:
        # Known intrinsics (given, or a start from a guessed field of view): each image's pose by the fast
        # PnP of fit_pose_batch (its closed-form start and Levenberg–Marquardt), which stays sound with few
        # points where the DLT's 11 parameters fit the noise.
        R, t = pnp_poses(points, pixels, structure, K_known)
        return K_known, R, t
    Ps = jax.vmap(robust_dlt_projection)(X, uv, masks, dlts)
    return jax.vmap(decompose_projection)(Ps)


def pnp_poses(points, pixels, structure: FitStructure, K_img):
    """(R_cv, t_cv) of every image for known intrinsics ``K_img`` (I, 3, 3), by ``fit_pose_batch``'s core.

    Images with fewer observations than the largest are padded by repeating their own observations
    (the core wants one point count; a repeated point only weighs more in this start)."""
    obs_pt = np.array(structure.obs_point)
    idx, _ = image_rows(structure)
    dtype = pixels.dtype
    res = _pose_core(points[obs_pt[idx]], pixels[idx], K_img.astype(dtype), max_iterations=30,
                     xtol=default_pose_xtol(dtype), planar_ratio=HOMOGRAPHY_START_RATIO)
    return quat_to_matrix(quat_exp(res.rvec)), res.tvec


def _mean_quat(qs, w):
    """Sign-aligned weighted means of unit quaternions (q ≡ −q), normalised: ``qs`` (I, 4), ``w`` (…, I) → (…, 4)."""
    ref = qs[jnp.argmax(w, -1)]
    s = jnp.where(jnp.sum(qs * ref[..., None, :], -1) < 0, -1.0, 1.0)
    m = jnp.sum(qs * (s * w)[..., None], -2)
    return quat_normalize(jnp.where(jnp.sum(w, -1, keepdims=True) > 0, m, ref))


def initial_theta(points, pixels, structure: FitStructure, layout: Layout, theta_given, given_mask, weights=None,
                  dlts=None):
    """θ₀ and the reference quaternions q_ref (P + 1, 4) from the linear start.

    ``theta_given``/``given_mask`` (θ-sized) carry user ``initial``/``fixed``
    values that override the linear estimate; ``dlts``: see ``image_cameras``.
    """
    W, H = structure.image_size
    dtype = points.dtype
    eyes = np.array(structure.image_eye)
    poses = np.array(structure.image_pose)
    P = structure.n_poses
    fr_idx = np.array(layout.frustum)
    groups = np.array(layout.eye_group)[eyes]
    # Known intrinsics (all four tangents of the image's frustum group given) replace the DLT's K.
    tan_given = np.all(np.asarray(given_mask)[fr_idx[:, :4]], axis=1)
    K_known = None
    if np.all(tan_given[groups]):
        K_known = tangents_to_k(jnp.asarray(theta_given)[fr_idx[:, :4]][groups], W, H)
    K_img, R_cv, t_cv = image_cameras(points, pixels, structure, K_known, weights, dlts)
    R_img, t_img = opencv_to_eye_frame(R_cv, t_cv)      # seed eye axes: world → eye rotation
    centre = -jnp.einsum("nji,nj->ni", R_img, t_img)     # eye centre in the world
    q_img = quat_from_matrix(jnp.swapaxes(R_img, -1, -2))  # R_world_eye
    theta = jnp.zeros(layout.size, dtype)
    tans = _k_to_tangents(K_img, W, H)
    for g, row in enumerate(layout.frustum):   # each group's tangents: the mean over its images
        theta = theta.at[np.array(row[:4])].set(_group_mean(tans, groups == g))
    ipd0 = jnp.asarray(0.064, dtype)
    if layout.ipd is not None:
        ipd0 = jnp.where(given_mask[layout.ipd], theta_given[layout.ipd], _start_ipd(centre, eyes, poses, P, ipd0))
        theta = theta.at[layout.ipd].set(ipd0)
    q_rel, t_rel = jnp.array([1.0, 0, 0, 0], dtype), None
    if layout.stereo == "free":
        t_rel, q_rel = _start_relation(R_img, t_img, eyes, poses, P, dtype)
        theta = theta.at[np.array(layout.rel_pos)].set(t_rel)
    cyc, q_img_k = _rig_eye_views(R_img, t_img, centre, q_img, eyes, layout.stereo, ipd0, q_rel, t_rel)
    w = jnp.asarray(_pose_image_weights(poses, eyes, P, layout.stereo == "free"), dtype)
    q_pose = _mean_quat(q_img_k, w)                                                 # (P, 4)
    theta = theta.at[np.array(layout.pose_pos)].set(jnp.sum(cyc[None] * w[..., None], 1) / jnp.sum(w, 1)[:, None])
    for *_tangents, near, far in layout.frustum:
        theta = theta.at[near].set(-0.1).at[far].set(-100.0)
    theta = jnp.where(given_mask, theta_given, theta)
    qref = jnp.concatenate([q_pose, q_rel[None]], 0)
    return theta, qref


def _group_mean(tans, in_group: np.ndarray):
    """The mean of the images' tangents (I, 4) over the images ``in_group`` (I,) bool (zeros for none)."""
    sel = jnp.asarray(in_group, tans.dtype)
    return jnp.sum(tans * sel[:, None], 0) / jnp.maximum(jnp.sum(sel), 1.0)


def _start_ipd(centre, eyes: np.ndarray, poses: np.ndarray, P: int, default):
    """The median distance between the left and right eye centres of the poses that have both, else ``default``."""
    pairs = [(np.nonzero((poses == k) & (eyes == 0))[0], np.nonzero((poses == k) & (eyes == 1))[0]) for k in range(P)]
    pairs = np.array([(li[0], ri[0]) for li, ri in pairs if len(li) and len(ri)], int).reshape(-1, 2)
    if not len(pairs):
        return default
    return jnp.median(jnp.linalg.norm(centre[pairs[:, 0]] - centre[pairs[:, 1]], axis=-1))


def _start_relation(R_img, t_img, eyes: np.ndarray, poses: np.ndarray, P: int, dtype):
    """(t, q) of T_right_left from the first pose with both eyes; 6.4 cm along −x and no rotation without one."""
    for k in range(P):
        li, ri = np.nonzero((poses == k) & (eyes == 0))[0], np.nonzero((poses == k) & (eyes == 1))[0]
        if len(li) and len(ri):
            R_rel = R_img[ri[0]] @ R_img[li[0]].T
            return t_img[ri[0]] - R_rel @ t_img[li[0]], quat_from_matrix(R_rel)
    return jnp.array([-0.064, 0.0, 0.0], dtype), jnp.array([1.0, 0, 0, 0], dtype)


def _rig_eye_views(R_img, t_img, centre, q_img, eyes: np.ndarray, stereo: str, ipd0, q_rel, t_rel):
    """Each image's estimate of its rig eye: (centre (I, 3), R_world_eye quaternion (I, 4)).

    "ipd": the cyclopean centre half an IPD along the eye's x̂; "free": the left eye, a right-only image mapped
    back through T_rel⁻¹ (E_left = [R_relᵀ R_r | R_relᵀ (t_r − t_rel)]); mono: the eye itself."""
    if stereo == "ipd":
        offs = jnp.asarray(np.where(eyes == 0, 0.5, np.where(eyes == 1, -0.5, 0.0)), centre.dtype)
        x_axis = jnp.swapaxes(R_img, -1, -2)[:, :, 0]       # eye x̂ in the world
        return centre + (offs * ipd0)[:, None] * x_axis, q_img
    if stereo == "free":
        R_rel = quat_to_matrix(q_rel)
        Rl = jnp.einsum("ij,njk->nik", R_rel.T, R_img)
        tl_ = jnp.einsum("ij,nj->ni", R_rel.T, t_img - t_rel)
        cl = -jnp.einsum("nji,nj->ni", Rl, tl_)
        right = jnp.asarray(eyes == 1)[:, None]
        return jnp.where(right, cl, centre), jnp.where(right, quat_from_matrix(jnp.swapaxes(Rl, -1, -2)), q_img)
    return centre, q_img


def _pose_image_weights(poses: np.ndarray, eyes: np.ndarray, P: int, prefer_left: bool) -> np.ndarray:
    """(P, I) numpy weights of the images in each rig pose's mean; ``prefer_left``: its left images where it has any."""
    Wp = (poses[None, :] == np.arange(P)[:, None]).astype(np.float64)
    if prefer_left:
        prefer = Wp * (eyes == 0)[None, :]
        Wp = np.where(prefer.sum(1, keepdims=True) > 0, prefer, Wp)
    return Wp
