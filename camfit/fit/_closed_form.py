"""Linear starts for the fitter: no initial guess needed.

- Non-planar points: the DLT of each image's 3×4 projection (Hartley-normalised),
  decomposed by RQ into K and the eye pose.
- Planar points (a board): each image's homography; the focal lengths from
  Zhang's constraints with the principal point at the image centre, then the
  pose from H and K (the rotation made orthonormal by SVD).
- Known intrinsics, many problems at once (``fit_pose_batch``'s start): the DLT
  with known K eliminated down to a 3×3 system from moments of the data, or the
  homography for (near-)planar points, batch-last; and the mirror pose of planar
  PnP's two-fold ambiguity.

This is the one module of closed-form starts; ``_start.py`` composes them (and
the pose fit for known intrinsics) into the fitter's θ.

Everything here is written in jax.numpy so that many problems can be started
in one ``vmap`` (the known-intrinsics start batch-last, in ``_batchlast``'s algebra).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..camera._intrinsics import intrinsics_to_tangents, tangents_to_intrinsics
from ._model import image_rows
from ._problem import FitStructure
from ..geometry._quaternion import quat_from_matrix, quat_to_matrix
from ._batchlast import _bl, _cof3, _cross, _det3, _inv, _mm, _mv, _safe_div, _sum0, _sum_points, _t, _unit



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
    # eigh rather than inverse iteration, which runs faster but compiles slower (BENCHMARKS.md).
    _, V = jnp.linalg.eigh(A1.T @ A1 + A2.T @ A2)
    return V[:, 0]


def nanmedian_small(x):
    """``jnp.nanmedian`` over the last axis (the same numbers: NaNs left out, the mean of the two middle values
    for an even count, NaN when all are NaN), by ranks instead of a sort: n² comparisons in one fused kernel,
    for the ~50 points of an image far cheaper than XLA's sort (BENCHMARKS.md).
    For a long last axis (over 256) it is ``jnp.nanmedian`` itself."""
    n = x.shape[-1]
    if n > 256:
        return jnp.nanmedian(x, axis=-1)
    ok = ~jnp.isnan(x)
    xi, xj, okj = x[..., :, None], x[..., None, :], ok[..., None, :]
    below = jnp.sum(okj & (xj < xi), -1)          # valid values below each x_i: x_i fills sorted places
    upto = jnp.sum(okj & (xj <= xi), -1)          # below … upto − 1 (nothing for a NaN)
    count = jnp.sum(ok, -1)

    def kth(k):
        hit = ok & (below <= k[..., None]) & (k[..., None] < upto)
        return jnp.min(jnp.where(hit, x, jnp.inf), -1)

    dt = x.dtype
    q = 0.5 * (count.astype(dt) - 1)              # jnp.quantile's linear rule at 0.5, weights as it forms them
    lo = jnp.floor(q)
    hw = q - lo
    lo_k = jnp.clip(lo, 0, jnp.maximum(count - 1, 0)).astype(count.dtype)
    hi_k = jnp.clip(jnp.ceil(q), 0, jnp.maximum(count - 1, 0)).astype(count.dtype)
    med = kth(lo_k) * (1 - hw) + kth(hi_k) * hw
    return jnp.where(count > 0, med, jnp.nan)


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
GROSS = 5.0   # an error beyond GROSS × the median error of its image is a gross outlier (Gaussian noise on ~50
              # points: the largest error is 2–3.5 × the median; P(one beyond 5×) ≈ 3e-8 per point)


def _cauchy_weights(err, med, w):
    """Cauchy weights 1/(1 + (e/c)²), c = 2.5 × ``med``, the median error of the rows in use (``_errors``)."""
    c = 2.5 * jnp.maximum(med, 1e-12)
    return w / (1.0 + (err / c) ** 2)


def _errors(M, x, uv, w):
    """The transfer errors of each row under M, and their median over the rows in use (w > 0)."""
    xp = _hom(x) @ M.T
    err = jnp.linalg.norm(xp[:, :2] / jnp.where(xp[:, 2:3] == 0, 1e-300, xp[:, 2:3]) - uv, axis=-1)
    return err, nanmedian_small(jnp.where(w > 0, err, jnp.nan))


def _irls(dlt, x, uv, w, M0=None):
    """``dlt``, then up to IRLS_ROUNDS Cauchy-reweighted rounds while some error is a gross outlier
    (beyond GROSS × the median: clean data take the plain DLT, and no reweighting of mere noise); a
    ``while_loop``, one round compiled once (under ``vmap``, each image keeps its own result). ``M0``: the
    plain ``dlt(x, uv, w)`` when the caller has it already."""
    def gross(s):
        i, _, err, med = s
        return (i < IRLS_ROUNDS) & (jnp.max(jnp.where(w > 0, err, 0.0)) > GROSS * med)

    def round_(s):
        i, _, err, med = s
        M = dlt(x, uv, _cauchy_weights(err, med, w))
        return (i + 1, M) + _errors(M, x, uv, w)

    M0 = dlt(x, uv, w) if M0 is None else M0
    return jax.lax.while_loop(gross, round_, (0, M0) + _errors(M0, x, uv, w))[1]


def robust_dlt_projection(X, uv, w, P0=None):
    """``dlt_projection`` made robust to gross outliers by a few Cauchy-reweighted rounds; ``P0``: the plain
    ``dlt_projection(X, uv, w)`` when the caller has it already."""
    return _irls(dlt_projection, X, uv, w, P0)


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
    # a·(1/f²) = (a/f0²)·u; a u near 1e-12 would fail the positivity test and fall back to f0.
    A = A / default_f ** 2
    sol, *_ = jnp.linalg.lstsq(A, b)
    # As OpenCV's initIntrinsicParams2D: |u| (noise can flip the sign of a weakly constrained one).
    sol = jnp.abs(sol)
    ok = jnp.all(sol > 1e-6) & jnp.all(jnp.isfinite(sol))
    sol = jnp.where(ok, sol, jnp.ones_like(sol))
    return default_f / jnp.sqrt(sol[0]), default_f / jnp.sqrt(sol[1]), ok


def median_focal_from_homographies(Hs, keep, cx, cy, default_f):
    """fx, fy, ok: the median over the views ``keep`` (V,) marks of each view's own ``focal_from_homographies``;
    ``ok`` is False where no kept view gives them (fx, fy are then NaN)."""
    one = jnp.ones(1, Hs.dtype)
    fx, fy, ok = jax.vmap(lambda H: focal_from_homographies(H[None], one, cx, cy, default_f))(Hs)
    use = keep & ok
    f = jnp.nanmedian(jnp.where(use[:, None], jnp.stack([fx, fy], -1), jnp.nan), axis=0)
    return f[0], f[1], jnp.any(use)


def plane_frame(points):
    """(centroid, B) with B's columns an orthonormal basis: the plane's two axes, then its normal."""
    c = points.mean(0)
    d = points - c
    # The principal axes from the 3 × 3 scatter matrix (eigh, ascending: reversed to the SVD's order), not the
    # SVD of the M × 3 points: the same axes to rounding, at a third of the cost for a board seen 13 times.
    _, V = jnp.linalg.eigh(d.T @ d)
    B = V[:, ::-1]
    B = B.at[:, 2].multiply(jnp.sign(jnp.linalg.det(B)))
    return c, B


def _k_to_tangents(K, W, H):
    return intrinsics_to_tangents(K, (W, H))


def tangents_to_k(tan4, W, H):
    """OpenCV K of frustum tangents (tan_left, tan_right, tan_down, tan_up) on W × H pixels."""
    return tangents_to_intrinsics(tan4, (W, H))


def image_dlts(points, pixels, structure: FitStructure, weights=None):
    """(I, 3, 4): the plain DLT of every image (traceable; ``fit`` computes it inside its own program);
    ``weights`` (M,) weigh its rows (0 leaves an observation out)."""
    idx, w = image_rows(structure)
    X = points[np.array(structure.obs_point)[idx]]
    w = jnp.asarray(w, points.dtype)
    if weights is not None:
        w = w * jnp.asarray(weights, points.dtype)[idx]
    return jax.vmap(dlt_projection)(X, pixels[idx], w)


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


# ---------------------------------------------------------------------------------------------
# The closed-form pose for known intrinsics, batch-last (the start of ``_pose.fit_pose_batch``)


def _linear_solve(C, Ma, Mb, Qm, va, vb, qv, ma, mb, n):
    """The DLT with t_z = 1 (known K), its translation rows eliminated: returns A (3, k, B) and g (2, B).

    Unknowns: p ∝ A·Y + (g₁, g₂, 1) for centred points Y (k coordinates), with
    the algebraic residuals a·(A₃·Y + 1) − (A₁·Y + g₁) and likewise for b. The
    normal equations give A₁ = C⁻¹(M_a A₃ + v_a), g₁ = (v_a·A₃ + m_a)/N, and a
    k×k system for A₃ (the Schur complement).
    """
    Ci = _inv(C)
    CiMa, CiMb = _mm(Ci, Ma), _mm(Ci, Mb)
    S = Qm - _mm(Ma, CiMa) - _mm(Mb, CiMb) - (va[:, None] * va[None] + vb[:, None] * vb[None]) / n
    rhs = _mv(Ma, _mv(Ci, va)) + _mv(Mb, _mv(Ci, vb)) + (ma * va + mb * vb) / n - qv
    A3 = _mv(_inv(S), rhs)
    A1 = _mv(Ci, _mv(Ma, A3) + va)
    A2 = _mv(Ci, _mv(Mb, A3) + vb)
    g = jnp.stack([(_sum0(va * A3) + ma) / n, (_sum0(vb * A3) + mb) / n])
    return jnp.stack([A1, A2, A3]), g


def _polar_rotation(A, iterations: int = 8):
    """The rotation nearest to s·A (s = sign det A) by Newton's polar iteration (determinant-scaled), and the
    scale tr(RᵀA)/3."""
    sgn = jnp.where(_det3(A) < 0, -1.0, 1.0).astype(A.dtype)

    def step(_, X):
        c = _cof3(X)                   # X⁻ᵀ = cof(X) / det(X)
        det = _sum0(X[0] * c[0])
        det = jnp.where(det == 0, jnp.ones_like(det), det)
        gam = jnp.abs(det) ** (-1.0 / 3.0)
        return 0.5 * (gam * X + c / (gam * det))

    X = jax.lax.fori_loop(0, iterations, step, A * sgn)
    s = _sum0(_sum0(X * A)) * sgn / 3.0
    return X, s


def _start_from_rows(A, g):
    """(q_cv (B, 4), d (3, B)) of the camera from the linear rows A ≈ R/d_z and g ≈ (d_x, d_y)/d_z."""
    X, s = _polar_rotation(A)
    q = quat_from_matrix(jnp.moveaxis(X, -1, 0))
    dz = _safe_div(jnp.ones_like(s), s)
    return q, jnp.stack([g[0] * dz, g[1] * dz, dz])


_SYM3 = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])   # the 6 moments of a symmetric 3×3, as its 9 entries


def _linear_start(Y, a, b, fx, fy, planar_ratio: float, cost):
    """Closed-form pose of each problem: the 3D DLT, and the homography where the points are (near) planar.
    ``cost(R, d, Y, a, b, fx, fy) -> (B,)``: the model's squared pixel error, which picks the better of the
    two where both are tried."""
    n = jnp.asarray(Y.shape[-1], Y.dtype)
    y0, y1, y2 = Y
    yy = [y0 * y0, y0 * y1, y0 * y2, y1 * y1, y1 * y2, y2 * y2]
    w2 = a * a + b * b
    terms = (yy + [a * t for t in yy] + [b * t for t in yy] + [w2 * t for t in yy]
             + [a * y for y in Y] + [b * y for y in Y] + [w2 * y for y in Y] + [a, b])
    mom = _sum_points(terms)
    C, Ma, Mb, Qm = (mom[6 * i:6 * i + 6][_SYM3] for i in range(4))
    va, vb, qv = mom[24:27], mom[27:30], mom[30:33]
    ma, mb = mom[33], mom[34]
    tr = C[0, 0] + C[1, 1] + C[2, 2]
    Cr = C + (1e-12 * tr) * jnp.eye(3, dtype=C.dtype)[:, :, None]
    A3d, g3d = _linear_solve(Cr, Ma, Mb, Qm, va, vb, qv, ma, mb, n)

    # The plane's normal: the dominant column of adj(C) (∝ n nᵀ for planar points), refined twice by
    # inverse iteration; ratio = λ_min / tr(C) says how flat the points are.
    adj = _t(_cof3(Cr))
    best = jnp.argmax(_sum0(adj * adj), 0)
    nvec = jnp.take_along_axis(adj, best[None, None, :], axis=1)[:, 0]
    for _ in range(2):
        nvec = _mv(adj, _unit(nvec))
    nrm = _unit(nvec)
    ratio = _safe_div(_sum0(nrm * _mv(C, nrm)), tr)
    q3, d3 = _start_from_rows(A3d, g3d)
    flat = ratio < planar_ratio

    def with_homography():
        # The homography start in the plane's frame (e1, e2, n), kept where the points are flat and it
        # gives the smaller pixel error.
        ref = jnp.abs(nrm[0]) < 0.9
        axis = jnp.stack([jnp.where(ref, 1.0, 0.0), jnp.where(ref, 0.0, 1.0), jnp.zeros_like(nrm[0])])
        e1 = _unit(_cross(nrm, axis.astype(nrm.dtype)))
        e2 = _cross(nrm, e1)
        E = jnp.stack([e1, e2], 1)                      # (3, 2, B): the plane's axes as columns
        C2, Ma2, Mb2, Q2 = (_mm(_t(E), _mm(m, E)) for m in (C, Ma, Mb, Qm))
        va2, vb2, qv2 = (_mv(_t(E), v) for v in (va, vb, qv))
        Hm, gp = _linear_solve(C2, Ma2, Mb2, Q2, va2, vb2, qv2, ma, mb, n)
        c1, c2 = Hm[:, 0], Hm[:, 1]
        scale = jax.lax.rsqrt(jnp.maximum(jnp.sqrt(_sum0(c1 * c1) * _sum0(c2 * c2)), jnp.finfo(n.dtype).tiny))
        cols = jnp.stack([c1, c2, _cross(c1, c2) * scale], 1)     # ≈ R·[e1 e2 n] / d_z
        qp, dp = _start_from_rows(_mm(cols, _t(jnp.stack([e1, e2, nrm], 1))), gp)
        cost3 = cost(_bl(quat_to_matrix(q3)), d3, Y, a, b, fx, fy)
        costp = cost(_bl(quat_to_matrix(qp)), dp, Y, a, b, fx, fy)
        use = flat & ((costp < cost3) | ~jnp.isfinite(cost3))
        return jnp.where(use[:, None], qp, q3), jnp.where(use, dp, d3)

    q, d = jax.lax.cond(jnp.any(flat), with_homography, lambda: (q3, d3))
    return q, d, nrm, flat


def _mirror_pose(q, d, nrm):
    """The second pose of planar PnP's two-fold ambiguity: R' = S_v·R·S_n, d unchanged.

    S_n = I − 2nnᵀ (n the plane's normal, world frame) leaves the plane's points where they are, and
    S_v = I − 2vvᵀ (v the unit line of sight to the centroid) reflects them through the plane across
    the line of sight, which an affine camera cannot tell from the original: R' is a proper rotation
    whose image of the plane agrees with R's to first order in the plane's depth extent. For a view
    near the affine limit (a narrow field of view) this is the other local minimum.
    """
    R = _bl(quat_to_matrix(q))                          # (3, 3, B)
    v = _unit(d)
    eye3 = jnp.eye(3, dtype=d.dtype)[:, :, None]
    Sv = eye3 - 2.0 * v[:, None] * v[None]
    Sn = eye3 - 2.0 * nrm[:, None] * nrm[None]
    Rm = _mm(Sv, _mm(R, Sn))
    return quat_from_matrix(jnp.moveaxis(Rm, -1, 0)), d
