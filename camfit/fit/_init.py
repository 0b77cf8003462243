"""Linear starts for the fitter: no initial guess needed.

- Non-planar points: the DLT of each image's 3×4 projection (Hartley-normalised),
  decomposed by RQ into K and the eye pose.
- Planar points (a board): each image's homography; the focal lengths from
  Zhang's constraints with the principal point at the image centre, then the
  pose from H and K (the rotation made orthonormal by SVD).

Everything here is written in jax.numpy so that many problems can be started
in one ``vmap``. The result is turned into the fitter's θ by ``initial_theta``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..camera._intrinsics import intrinsics_to_tangents, tangents_to_intrinsics
from ..camera._pixels import opencv_to_eye_frame
from ._model import Layout, image_rows
from ._pose import _fit_core as _pose_core
from ._pose import default_xtol as default_pose_xtol
from ._problem import FitStructure
from ..geometry._quaternion import quat_exp, quat_from_matrix, quat_normalize, quat_to_matrix



def _normaliser(x, w):
    """Similarity that moves the weighted centroid of ``x`` (M, d) to 0 and its mean distance to √d."""
    d = x.shape[-1]
    sw = jnp.maximum(jnp.sum(w), 1.0)
    c = jnp.sum(x * w[:, None], 0) / sw
    dist = jnp.sqrt(jnp.sum((x - c) ** 2, -1))
    s = jnp.sqrt(d) / jnp.maximum(jnp.sum(dist * w) / sw, 1e-300)
    T = jnp.eye(d + 1, dtype=x.dtype) * s
    T = T.at[:d, d].set(-s * c).at[d, d].set(1.0)
    return T


def _hom(x):
    return jnp.concatenate([x, jnp.ones_like(x[:, :1])], -1)


def _null_vector(r1, r2, w):
    """The unit v minimising ‖A·v‖ for the DLT rows A = [r1; r2]·w: the eigenvector of AᵀA (12 × 12 or 9 × 9)
    with the smallest eigenvalue, as OpenCV's homography and DLT kernels take it (the data are normalised
    first, so AᵀA is well conditioned; an SVD of the tall A costs ~M/12 times more)."""
    A1, A2 = r1 * w[:, None], r2 * w[:, None]
    _, V = jnp.linalg.eigh(A1.T @ A1 + A2.T @ A2)
    return V[:, 0]


def dlt_projection(X, uv, w):
    """3×4 P with uv ~ P·[X; 1] from the observations where w = 1 (w is 0/1 per row)."""
    Tx, Tu = _normaliser(X, w), _normaliser(uv, w)
    Xn = (_hom(X) @ Tx.T)
    un = (_hom(uv) @ Tu.T)
    z = jnp.zeros_like(Xn)
    r1 = jnp.concatenate([Xn, z, -un[:, :1] * Xn], -1)
    r2 = jnp.concatenate([z, Xn, -un[:, 1:2] * Xn], -1)
    Pn = _null_vector(r1, r2, w).reshape(3, 4)
    return jnp.linalg.inv(Tu) @ Pn @ Tx


def dlt_homography(x2, uv, w):
    """3×3 H with uv ~ H·[x; 1] for plane coordinates x2 (M, 2)."""
    Tx, Tu = _normaliser(x2, w), _normaliser(uv, w)
    xn = _hom(x2) @ Tx.T
    un = _hom(uv) @ Tu.T
    z = jnp.zeros_like(xn)
    r1 = jnp.concatenate([xn, z, -un[:, :1] * xn], -1)
    r2 = jnp.concatenate([z, xn, -un[:, 1:2] * xn], -1)
    Hn = _null_vector(r1, r2, w).reshape(3, 3)
    return jnp.linalg.inv(Tu) @ Hn @ Tx


IRLS_ROUNDS = 4


def _cauchy_weights(err, w):
    """Cauchy weights 1/(1 + (e/c)²), c = 2.5 × the median error of the rows in use (w > 0)."""
    med = jnp.nanmedian(jnp.where(w > 0, err, jnp.nan))
    c = 2.5 * jnp.maximum(med, 1e-12)
    return w / (1.0 + (err / c) ** 2)


def _irls(dlt, x, uv, w):
    """``dlt`` then IRLS_ROUNDS Cauchy-reweighted rounds (a ``fori_loop``: one round is compiled once)."""
    def round_(_, M):
        xp = _hom(x) @ M.T
        err = jnp.linalg.norm(xp[:, :2] / jnp.where(xp[:, 2:3] == 0, 1e-300, xp[:, 2:3]) - uv, axis=-1)
        return dlt(x, uv, _cauchy_weights(err, w))

    return jax.lax.fori_loop(0, IRLS_ROUNDS, round_, dlt(x, uv, w))


def robust_dlt_projection(X, uv, w):
    """``dlt_projection`` made robust to gross outliers by a few Cauchy-reweighted rounds."""
    return _irls(dlt_projection, X, uv, w)


def robust_dlt_homography(x2, uv, w):
    """``dlt_homography`` made robust to gross outliers by a few Cauchy-reweighted rounds."""
    return _irls(dlt_homography, x2, uv, w)


def decompose_projection(P):
    """P = λ·K·[R | t] → (K with K[2,2] = 1, R proper, t): RQ by QR of the flipped matrix."""
    P = P * jnp.sign(jnp.linalg.det(P[:, :3]))
    M = P[:, :3]
    J = jnp.eye(3, dtype=P.dtype)[::-1]
    Q, Rr = jnp.linalg.qr((J @ M).T)
    K = J @ Rr.T @ J
    R = J @ Q.T
    D = jnp.diag(jnp.sign(jnp.diag(K)))
    K, R = K @ D, D @ R
    t = jnp.linalg.solve(K, P[:, 3])
    # det(R) = +1 after the sign fix since det(M) > 0 and diag(K) > 0.
    return K / K[2, 2], R, t


def _polar(M):
    U, _, Vt = jnp.linalg.svd(M)
    d = jnp.sign(jnp.linalg.det(U @ Vt))
    return U @ jnp.diag(jnp.array([1.0, 1.0, 0.0], M.dtype) + jnp.array([0.0, 0.0, 1.0], M.dtype) * d) @ Vt


def pose_from_homography(H, K):
    """Camera pose (R_cv, t_cv) of the plane z = 0 from its homography and K."""
    A = jnp.linalg.solve(K, H)
    lam = 2.0 / (jnp.linalg.norm(A[:, 0]) + jnp.linalg.norm(A[:, 1]))
    lam = lam * jnp.where(A[2, 2] < 0, -1.0, 1.0)  # the plane's origin in front (t_z > 0)
    r1, r2, t = lam * A[:, 0], lam * A[:, 1], lam * A[:, 2]
    R = _polar(jnp.stack([r1, r2, jnp.cross(r1, r2)], -1))
    return R, t


def focal_from_homographies(Hs, ws, cx, cy, default_f):
    """fx, fy from Zhang's two constraints per view with the principal point fixed at (cx, cy)."""
    C = jnp.array([[1.0, 0, -cx], [0, 1.0, -cy], [0, 0, 1.0]], dtype=Hs.dtype)
    Hc = C @ Hs
    h1, h2 = Hc[:, :, 0], Hc[:, :, 1]
    a1 = jnp.stack([h1[:, 0] * h2[:, 0], h1[:, 1] * h2[:, 1]], -1)
    b1 = -h1[:, 2] * h2[:, 2]
    a2 = jnp.stack([h1[:, 0] ** 2 - h2[:, 0] ** 2, h1[:, 1] ** 2 - h2[:, 1] ** 2], -1)
    b2 = -(h1[:, 2] ** 2 - h2[:, 2] ** 2)
    scale = 1.0 / jnp.maximum(jnp.linalg.norm(Hc[:, :, :2], axis=(1, 2)) ** 2, 1e-300)
    A = jnp.concatenate([a1 * (scale * ws)[:, None], a2 * (scale * ws)[:, None]], 0)
    b = jnp.concatenate([b1 * scale * ws, b2 * scale * ws], 0)
    # The constraints are linear in (1/fx², 1/fy²); solve for u = (f0/fx)², (f0/fy)², which are O(1):
    # a·(1/f²) = (a/f0²)·u. (Until session 2 this multiplied by f0², so u came out ~1e-12, failed the
    # positivity test and the start always fell back to f0.)
    A = A / default_f ** 2
    sol, *_ = jnp.linalg.lstsq(A, b)
    # As OpenCV's initIntrinsicParams2D: |u| (noise can flip the sign of a weakly constrained one).
    sol = jnp.abs(sol)
    ok = jnp.all(sol > 1e-6) & jnp.all(jnp.isfinite(sol))
    sol = jnp.where(ok, sol, jnp.ones_like(sol))
    return default_f / jnp.sqrt(sol[0]), default_f / jnp.sqrt(sol[1]), ok


def plane_frame(points):
    """(centroid, B) with B's columns an orthonormal basis: the plane's two axes, then its normal."""
    c = points.mean(0)
    _, _, Vt = jnp.linalg.svd(points - c, full_matrices=False)
    B = Vt.T
    B = B.at[:, 2].multiply(jnp.sign(jnp.linalg.det(B)))
    return c, B


def _k_to_tangents(K, W, H):
    return intrinsics_to_tangents(K, (W, H))


def tangents_to_k(tan4, W, H):
    """OpenCV K of frustum tangents (tan_left, tan_right, tan_down, tan_up) on W × H pixels."""
    return tangents_to_intrinsics(tan4, (W, H))


def image_cameras(points, pixels, structure: FitStructure, K_known=None):
    """Per image (K, R_cv, t_cv) from the linear start; ``K_known`` (I, 3, 3) fixes K where given."""
    W, H = structure.image_size
    idx, w = image_rows(structure)
    masks = jnp.asarray(w, dtype=points.dtype)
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
    Ps = jax.vmap(robust_dlt_projection)(X, uv, masks)
    return jax.vmap(decompose_projection)(Ps)


def pnp_poses(points, pixels, structure: FitStructure, K_img):
    """(R_cv, t_cv) of every image for known intrinsics ``K_img`` (I, 3, 3), by ``fit_pose_batch``'s core.

    Images with fewer observations than the largest are padded by repeating their own observations
    (the core wants one point count; a repeated point only weighs more in this start)."""
    obs_pt = np.array(structure.obs_point)
    idx, _ = image_rows(structure)
    dtype = pixels.dtype
    res = _pose_core(points[obs_pt[idx]], pixels[idx], K_img.astype(dtype), max_iterations=30,
                     xtol=default_pose_xtol(dtype), planar_ratio=1e-2)
    return quat_to_matrix(quat_exp(res.rvec)), res.tvec


def image_dlts(points, pixels, structure: FitStructure):
    """(I, 3, 4): the plain DLT of every image (traceable; ``fit`` computes it inside its own program)."""
    idx, w = image_rows(structure)
    X = points[np.array(structure.obs_point)[idx]]
    return jax.vmap(dlt_projection)(X, pixels[idx], jnp.asarray(w, points.dtype))


def mirrored_images(points, structure: FitStructure, Ps) -> list[int]:
    """Images (non-planar points, at least MIRROR_MIN_POINTS) whose DLT camera is a mirror image: with its
    3×3 part made det > 0, 90 % or more of the points lie behind it. Pixels in the wrong convention (rows
    flipped) give exactly this; a proper camera's DLT has det(M) > 0 and the points in front. Empty for planar
    points (a flipped board is a board seen from behind, which is a camera too). ``Ps``: ``image_dlts`` (the
    fit computes them in its own program)."""
    if structure.planar:
        return []
    obs_img = np.array(structure.obs_image)
    X = np.asarray(points, np.float64)[np.array(structure.obs_point)]
    Ps = np.asarray(Ps, np.float64)
    Xh = np.concatenate([X, np.ones((len(obs_img), 1))], 1)
    out = []
    for i, P in enumerate(Ps):
        if np.sum(obs_img == i) < MIRROR_MIN_POINTS:
            continue      # with few points the DLT's 11 parameters fit the noise: no evidence either way
        s = np.sign(np.linalg.det(P[:, :3]))
        w = (s * P[2]) @ Xh[obs_img == i].T
        if np.all(np.isfinite(w)) and np.mean(w < 0) >= 0.9:
            out.append(i)
    return out


MIRROR_MIN_POINTS = 10   # images with fewer points are not judged by mirrored_images


def _mean_quat(qs, w):
    """Sign-aligned weighted mean of unit quaternions (q ≡ −q), normalised."""
    ref = qs[jnp.argmax(w)]
    s = jnp.where(jnp.sum(qs * ref, -1) < 0, -1.0, 1.0)
    m = jnp.sum(qs * (s * w)[:, None], 0)
    return quat_normalize(jnp.where(jnp.sum(w) > 0, m, ref))


def initial_theta(points, pixels, structure: FitStructure, layout: Layout, theta_given, given_mask):
    """θ₀ and the reference quaternions q_ref (P + 1, 4) from the linear start.

    ``theta_given``/``given_mask`` (θ-sized) carry user ``initial``/``fixed``
    values that override the linear estimate.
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
    K_img, R_cv, t_cv = image_cameras(points, pixels, structure, K_known)
    R_img, t_img = opencv_to_eye_frame(R_cv, t_cv)      # seed eye axes: world → eye rotation
    centre = -jnp.einsum("nji,nj->ni", R_img, t_img)     # eye centre in the world
    q_img = quat_from_matrix(jnp.swapaxes(R_img, -1, -2))  # R_world_eye
    theta = jnp.zeros(layout.size, dtype)
    # Frustum tangents: mean over the images of each group.
    tans = _k_to_tangents(K_img, W, H)
    for g, row in enumerate(layout.frustum):
        sel = jnp.asarray(groups == g, dtype)
        tg = jnp.sum(tans * sel[:, None], 0) / jnp.maximum(jnp.sum(sel), 1.0)
        theta = theta.at[np.array(row[:4])].set(tg)
    # ipd: median distance between left and right eye centres at the same pose.
    ipd0 = jnp.asarray(0.064, dtype)
    if layout.ipd is not None and {0, 1} <= set(eyes.tolist()):
        ds = []
        for k in range(P):
            li, ri = np.nonzero((poses == k) & (eyes == 0))[0], np.nonzero((poses == k) & (eyes == 1))[0]
            if len(li) and len(ri):
                ds.append(jnp.linalg.norm(centre[li[0]] - centre[ri[0]]))
        if ds:
            ipd0 = jnp.median(jnp.stack(ds))
    if layout.ipd is not None:
        ipd0 = jnp.where(given_mask[layout.ipd], theta_given[layout.ipd], ipd0)
        theta = theta.at[layout.ipd].set(ipd0)
    q_rel = jnp.array([1.0, 0, 0, 0], dtype)
    x_axis = jnp.swapaxes(R_img, -1, -2)[:, :, 0]       # eye x̂ in the world
    if layout.stereo == "free":
        # T_right_left from the first pose that has both eyes.
        T_rel_t, found = jnp.zeros(3, dtype), False
        for k in range(P):
            li, ri = np.nonzero((poses == k) & (eyes == 0))[0], np.nonzero((poses == k) & (eyes == 1))[0]
            if len(li) and len(ri) and not found:
                Rl, tl_, Rr, tr_ = R_img[li[0]], t_img[li[0]], R_img[ri[0]], t_img[ri[0]]
                R_rel = Rr @ Rl.T
                T_rel_t = tr_ - R_rel @ tl_
                q_rel = quat_from_matrix(R_rel)
                found = True
        if not found:
            T_rel_t = jnp.array([-0.064, 0.0, 0.0], dtype)
        theta = theta.at[np.array(layout.rel_pos)].set(T_rel_t)
    q_pose = []
    for k in range(P):
        sel = poses == k
        if layout.stereo == "ipd":
            offs = jnp.asarray(np.where(eyes == 0, 0.5, np.where(eyes == 1, -0.5, 0.0)), dtype)
            cyc = centre + (offs * ipd0)[:, None] * x_axis
        elif layout.stereo == "free":
            # The rig pose is the left eye; a right-only image is mapped back through T_rel⁻¹:
            # E_left = [R_relᵀ R_r | R_relᵀ (t_r − t_rel)].
            R_rel = quat_to_matrix(q_rel)
            t_rel = theta[np.array(layout.rel_pos)]
            Rl = jnp.einsum("ij,njk->nik", R_rel.T, R_img)
            tl_ = jnp.einsum("ij,nj->ni", R_rel.T, t_img - t_rel)
            cl = -jnp.einsum("nji,nj->ni", Rl, tl_)
            right = jnp.asarray(eyes == 1)[:, None]
            cyc = jnp.where(right, cl, centre)
            q_img_k = jnp.where(right, quat_from_matrix(jnp.swapaxes(Rl, -1, -2)), q_img)
        else:
            cyc = centre
        w = jnp.asarray(sel, dtype)
        if layout.stereo == "free":
            prefer = jnp.asarray(sel & (eyes == 0), dtype)
            w = jnp.where(jnp.sum(prefer) > 0, prefer, w)
            qk = _mean_quat(q_img_k, w)
        else:
            qk = _mean_quat(q_img, w)
        ck = jnp.sum(cyc * w[:, None], 0) / jnp.sum(w)
        theta = theta.at[np.array(layout.pose_pos[k])].set(ck)
        q_pose.append(qk)
    # near / far
    for row in layout.frustum:
        theta = theta.at[row[4]].set(-0.1).at[row[5]].set(-100.0)
    theta = jnp.where(given_mask, theta_given, theta)
    qref = jnp.concatenate([jnp.stack(q_pose), q_rel[None]], 0)
    return theta, qref
