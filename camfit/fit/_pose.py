"""Fast batched eye-pose fitting (6 DoF, known intrinsics) and a fused projection.

``fit_pose_batch`` solves many perspective-n-point problems at once: B problems
of N known world points each, their observed pixels, and known intrinsics
(OpenCV's K, or a frustum and image size), with no initial guess. It returns
each eye's pose in camfit's conventions (``T_eye_world``, R_world_eye as a
quaternion (w, x, y, z), eye position) and OpenCV's (rvec, tvec).

It is the specialised fast path of ``camfit.fit`` for this one model (mono eye,
frustum fixed, no distortion, squared pixel error): the same optimum, reached
another way.

- Internally it works in OpenCV's camera frame (x right, y down, looking down
  +z): p = R_cv·X + t_cv. The map to the eye is exact:
  T_eye_world = [F·R_cv | F·t_cv] with F = diag(1, −1, −1), and
  R_world_eye = R_cvᵀ·F, whose quaternion is conj(q_cv)·(0, 1, 0, 0)
  (F is the half-turn about x).
- Layout: per-point arrays are (B, N) (points last) and per-problem ones (B,)
  or (k, k, B) (batch last), so the small per-problem algebra is elementwise
  over the batch and the sums over points are one variadic reduction over
  contiguous rows per pass (one read of the data), faster on XLA CPU than the
  batch-last (N, B) layout, whose sums over the leading axis stream badly
  (BENCHMARKS.md).
- Start (closed form, no guess; ``_closed_form._linear_start``): the DLT with known K, scaled by the depth of
  the points' centroid (which is positive for points in front), eliminated down
  to a 3×3 system from 35 moments of the data; its 3×3 part is made a rotation
  by Newton's polar iteration. For (near-)planar points the same elimination in
  the plane's frame gives the homography start; where the points are flat
  enough to matter, both starts are scored by their pixel error and the better
  one is kept. There, too, the start's twin on the other side of the eye (the
  same pixels for points on the plane) is taken where it puts more points in
  front (``_far_side``); the two poses an affine camera cannot tell apart
  (IPPE's construction on the affine map of the plane, ``_affine_pair``) are
  scored with it, the least pixel error starting the refinement and the
  runner-up refined as well (``_flat_starts``); and the other pose of planar
  PnP's two-fold ambiguity is refined from the mirror of the first's refined
  one (``_mirror_start``), the best of the three kept (``_choose``).
- Refinement: Levenberg–Marquardt on the 6-vector (τ, δ) of the update
  R ← Exp(δ)·R, d ← d + τ, where d is the centroid in the camera frame (the
  rotation is about the centroid, which decouples it from the translation).
  The Jacobian of the chain (rotate, translate, divide, intrinsics) is written
  out analytically; the 6×6 normal equations are solved by the engine's damped
  solve for small batch-last problems (``numerics.solve_damped_small``, an
  unrolled LDLᵀ). One pass over the points per iteration gives the
  candidate's cost, JᵀJ and Jᵀr together. The loop is camfit's one
  Levenberg–Marquardt loop (``numerics.levenberg_marquardt``), stepping the B
  problems together elementwise: each has its own damping and stops on the one
  rule (``step_small``, tol = ``xtol``) and is then frozen; the loop stops when
  every problem is done. With 0.5 px noise the closed-form start is within about
  10⁻³ rad, and three or four passes reach the rounding floor.
- Compilation: once per (shapes, dtype, options), with per-computation XLA CPU
  options (no global flags); JAX's persistent compilation cache, where the
  caller enables it, keeps the executable across processes.

``project_fast`` (the fused projection) lives in ``camfit.camera._project_fast``; it is re-exported here
for ``camfit.fit``.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._checks import check_finite, check_trailing, is_concrete
from .._compile_cache import compiled_once
from ._batchlast import _bl, _cross, _inv, _mm, _mv, _sum0, _sum_points, _t, _unit
from ..numerics import HOMOGRAPHY_START_RATIO, levenberg_marquardt, model_decrease, scaled_step, solve_damped_small
from ._closed_form import _SYM3, _linear_start, _mirror_pose
from ._sanity import check_step_count, check_tolerance
from ..camera._intrinsics import check_K, frustum_to_intrinsics
from ..camera._pixels import (check_image_size, check_pixel_convention, eye_quat_of_opencv, flip_pixels,
                              opencv_to_eye_frame)
from ..camera._project_fast import FastProjection, project_fast  # noqa: F401 - re-exported by camfit.fit
from ..geometry._quaternion import (quat_canonical, quat_conjugate, quat_exp, quat_from_matrix, quat_log,
                                   quat_multiply, quat_to_matrix)
from ..geometry._rigid import rigid_transform
from .._sharding import (batch_layout, broadcast_batch, compute_dtype, finish, per_device, place_batch, place_shared,
                         replicated)



class PoseFitResult(NamedTuple):
    """What ``fit_pose_batch`` returns (B problems).

    - ``T_eye_world`` (B, 4, 4): world → eye (camfit's eye: looks down −z, y up).
    - ``quaternion`` (B, 4): R_world_eye as (w, x, y, z), w ≥ 0.
    - ``position`` (B, 3): the eye's centre in the world.
    - ``rvec``, ``tvec`` (B, 3): OpenCV's world → camera pose (solvePnP's output).
    - ``rms_px`` (B,): sqrt(Σ‖r_i‖²/N), the root mean square pixel error per point (as ``fit_batch``).
    - ``converged`` (B,): the step fell below ``xtol``.
    - ``iterations`` (B,): passes over the points (Jacobian evaluations; the first evaluates the start),
      one Levenberg–Marquardt step each.
    """

    T_eye_world: Float[Array, "B 4 4"]
    quaternion: Float[Array, "B 4"]
    position: Float[Array, "B 3"]
    rvec: Float[Array, "B 3"]
    tvec: Float[Array, "B 3"]
    rms_px: Float[Array, " B"]
    converged: Bool[Array, " B"]
    iterations: Int[Array, " B"]


# ---------------------------------------------------------------------------------------------
# The chain, its cost and its analytic Jacobian


def _camera_points(R, d, Y):
    """w = R·Y (rotated centred points) and p = w + d as lists of three (B, N) arrays (never stacked:
    a stack would be materialised); R (3, 3, B), d (3, B), Y (3, B, N)."""
    w = [R[i, 0, :, None] * Y[0] + R[i, 1, :, None] * Y[1] + R[i, 2, :, None] * Y[2] for i in range(3)]
    return w, [w[i] + d[i, :, None] for i in range(3)]


def _cost(R, d, Y, a, b, fx, fy):
    """Σ squared pixel error of each problem, (B,)."""
    _, p = _camera_points(R, d, Y)
    iz = 1.0 / p[2]
    ru = fx[:, None] * (p[0] * iz - a)
    rv = fy[:, None] * (p[1] * iz - b)
    c = jnp.sum(ru * ru + rv * rv, -1)
    return jnp.where(jnp.isfinite(c), c, jnp.inf)


# The Jacobian rows' structural zeros: ∂r_u/∂τ_y = ∂r_v/∂τ_x = 0, so JᵀJ[τ_x, τ_y] = 0 and 20 of its 21
# upper-triangle entries are summed; _H_INDEX gathers them into (6, 6), the zero from an appended row.
_JU = (True, False, True, True, True, True)
_JV = (False, True, True, True, True, True)
_PAIRS = [(k, l) for k in range(6) for l in range(k, 6) if (_JU[k] and _JU[l]) or (_JV[k] and _JV[l])]
_H_INDEX = np.full((6, 6), len(_PAIRS))
for _i, (_k, _l) in enumerate(_PAIRS):
    _H_INDEX[_k, _l] = _H_INDEX[_l, _k] = _i


def _normal_equations(R, d, Y, a, b, fx, fy):
    """One pass over the points: cost (B,), JᵀJ (6, 6, B) and Jᵀr (6, B).

    Residuals r = (fx·(x/z − a), fy·(y/z − b)) in pixels; parameters (τ, δ) with
    p = Exp(δ)·w + d + τ, so ∂p/∂τ = I and ∂p/∂δ = −[w]× (w = R·Y):
    ∂r_u = fx/z·(1, 0, −x', −x'w_y, w_z + x'w_x, −w_y),
    ∂r_v = fy/z·(0, 1, −y', −w_z − y'w_y, y'w_x, w_x), with x' = x/z, y' = y/z.
    """
    w, p = _camera_points(R, d, Y)
    iz = 1.0 / p[2]
    xp, yp = p[0] * iz, p[1] * iz
    fx, fy = fx[:, None], fy[:, None]
    ru, rv = fx * (xp - a), fy * (yp - b)
    fi, gi = fx * iz, fy * iz
    wx, wy, wz = w[0], w[1], w[2]
    ju = [fi, None, -xp * fi, -xp * wy * fi, (wz + xp * wx) * fi, -wy * fi]
    jv = [None, gi, -yp * gi, -(wz + yp * wy) * gi, yp * wx * gi, wx * gi]

    def prod(u1, u2, v1, v2):
        t = None if u1 is None or u2 is None else u1 * u2
        if v1 is not None and v2 is not None:
            t = v1 * v2 if t is None else t + v1 * v2
        return t

    terms = [prod(ju[k], ju[l], jv[k], jv[l]) for k, l in _PAIRS]
    terms += [prod(ju[k], ru, jv[k], rv) for k in range(6)]
    terms.append(ru * ru + rv * rv)
    sums = _sum_points(terms)
    n_h = len(_PAIRS)
    H = jnp.concatenate([sums[:n_h], jnp.zeros_like(sums[:1])])[_H_INDEX]
    cost = sums[-1]
    return jnp.where(jnp.isfinite(cost), cost, jnp.inf), H, sums[n_h:n_h + 6]


# ---------------------------------------------------------------------------------------------
# The solver


AMBIGUOUS_CHI2 = 4.0       # two distinct minima closer in cost than this many noise variances: ambiguous
OUTLIER_RMS_FACTOR = 4.0   # an RMS above this multiple of the batch's median converged RMS …
OUTLIER_RMS_FLOOR = 0.05   # … plus this many pixels (so rounding-level RMS of noise-free data never counts): not converged
SAME_POSE_RAD = 1e-3       # two converged fits whose rotations differ by less than this found the same minimum …
SAME_POSE_XTOLS = 100      # … or by less than this many xtol, where that is more: float32's converged fits scatter
                           #   by ~1e-3 rad along a flat valley, where the cost's rounding cannot order them


def _fit_core(points, pixels, K, *, max_iterations: int, xtol: float, planar_ratio: float):
    """Arrays in, arrays out: points (B, N, 3), OpenCV pixels (B, N, 2), K (3, 3) or (B, 3, 3)."""
    dtype = pixels.dtype
    B = pixels.shape[0]
    K = jnp.broadcast_to(K.astype(dtype), (B, 3, 3))
    fx, fy = K[:, 0, 0] / K[:, 2, 2], K[:, 1, 1] / K[:, 2, 2]
    cx, cy = K[:, 0, 2] / K[:, 2, 2], K[:, 1, 2] / K[:, 2, 2]
    X = jnp.moveaxis(points.astype(dtype), -1, 0)     # (3, B, N)
    c = jnp.mean(X, -1)                               # (3, B): the centroid
    Y = X - c[:, :, None]
    a = (pixels[..., 0] - cx[:, None]) / fx[:, None]   # normalised image coordinates (B, N)
    b = (pixels[..., 1] - cy[:, None]) / fy[:, None]
    q, d, nrm, flat = _linear_start(Y, a, b, fx, fy, planar_ratio, _cost)
    (q, d), other = jax.lax.cond(jnp.any(flat), lambda: _flat_starts(q, d, nrm, flat, Y, a, b, fx, fy),
                                 lambda: ((q, d), (q, d)))
    refine = _refiner(Y, a, b, fx, fy, max_iterations, xtol)
    first = refine(q, d, jnp.zeros((B,), bool))

    def planar():   # the stacked copies are made in the branch: a batch with no flat problem never makes them
        thrice = _refiner(jnp.concatenate([Y] * 3, 1), *(jnp.concatenate([z] * 3) for z in (a, b, fx, fy)),
                          max_iterations, xtol)
        return _mirror_start(thrice, first, other, nrm, flat, Y, xtol)

    q, d, cost, converged, passes = jax.lax.cond(jnp.any(flat), planar, lambda: first)
    converged = _not_outlying(cost, converged, pixels.shape[1])
    return _pose_result(q, d, c, cost, converged, passes, pixels.shape[1])


def _refiner(Y, a, b, fx, fy, max_iterations: int, xtol: float):
    """``refine(q0, d0, skip) -> (q, d, cost, converged, passes)``: Levenberg–Marquardt on camfit's one loop
    from (q0 (B, 4), d0 (3, B)), leaving the ``skip`` problems at their start."""
    # Every leaf of the loop's state batch-last (q as (4, B)), so that a problem's choice between two states
    # is a plain ``where`` on its (B,) mask. One pass over the points per iteration gives the candidate's
    # cost, JᵀJ and Jᵀr together.
    def evaluate(x):
        qT, dd = x
        cost_x, H, g = _normal_equations(_bl(quat_to_matrix(_t(qT))), dd, Y, a, b, fx, fy)
        return cost_x, (H, g)

    def solve(normal, lam):
        H, g = normal
        step = solve_damped_small(H, g, lam)
        return step, model_decrease(_sum0(step * g), _sum0(step * _mv(H, step)))

    def apply(x, step):
        qT, dd = x
        return _t(quat_multiply(quat_exp(_t(step[3:])), _t(qT))), dd + step[:3]

    def measure(x, step):
        # The rotation is a tangent step about the current one (coordinate 0); the translation's is d.
        return scaled_step(step, jnp.concatenate([x[1], jnp.zeros_like(x[1])]), axis=0)

    def select(mask, u, v):
        return jax.tree.map(lambda s1, s2: jnp.where(mask, s1, s2), u, v)

    def refine(q0, d0, skip):
        out = levenberg_marquardt(evaluate, solve, apply, measure, (_t(q0), d0), max_steps=max_iterations - 1,
                                  tol=xtol, done0=skip, select=select, evaluate_last=False)
        qT, dd = out.x
        # Passes over the points: the start's, and one per step but the last (taken without one).
        return _t(qT), dd, out.cost, out.converged, out.steps + (~skip).astype(jnp.int32) - out.converged

    return refine


def _flat_starts(q, d, nrm, flat, Y, a, b, fx, fy):
    """(Near-)planar points: the two starts that Levenberg–Marquardt refines, ((q, d), (q', d')): of the linear
    one (or its twin on the other side of the eye, ``_far_side``) and the two of ``_affine_pair``, the one of
    least pixel error and the runner-up.

    The homography's pose takes the plane's tilt from its perspective terms, which a narrow view buries in
    the noise (starts tens of degrees off, and slow valleys after them); the affine pair takes it from the
    foreshortening, exact in that limit. Where the view is wide the linear start wins on its error. The
    runner-up is refined too: where the plane nearly faces the eye, the two minima are not each other's
    mirror, and the start of least error can lie in the basin of the worse one."""
    q, d = _far_side(q, d, nrm, flat, Y)
    (q1, d1), (q2, d2) = _affine_pair(Y, a, b, nrm)
    # The three scored in one pass, side by side along the batch axis.
    qs, ds = jnp.concatenate([q, q1, q2]), jnp.concatenate([d, d1, d2], -1)
    a3, b3, fx3, fy3 = (jnp.concatenate([x] * 3) for x in (a, b, fx, fy))
    costs = _cost(_bl(quat_to_matrix(qs)), ds, jnp.concatenate([Y] * 3, 1), a3, b3, fx3, fy3).reshape(3, -1)
    order = jnp.argsort(costs, axis=0, stable=True)             # ties keep the linear start first
    B = q.shape[0]
    best = jnp.where(flat, order[0], 0) * B + jnp.arange(B)
    runner_up = jnp.where(flat, order[1], 0) * B + jnp.arange(B)
    return (qs[best], ds[:, best]), (qs[runner_up], ds[:, runner_up])


def _affine_pair(Y, a, b, nrm):
    """The two poses ((q, d), (q', d')) of the plane ⊥ ``nrm`` that an affine camera cannot tell apart, from the
    affine map of the plane to the normalised image (IPPE's construction, Collins & Bartoli 2014, with that
    map in place of the homography's Jacobian at the centroid).

    With the centroid's ray v = (m, 1) turned onto the optical axis by R_v, the map's rows are, to first
    order, the top two rows of R_v·R on the plane over the centroid's depth: the depth is 1 over their
    largest singular value, and orthonormality gives the third row on the plane up to its sign (the
    plane's tilt towards or away from the eye)."""
    sums = _sum_points([a, b] + [a * y for y in Y] + [b * y for y in Y] + [Y[i] * Y[j] for i, j in _UPPER3])
    n = jnp.asarray(Y.shape[-1], Y.dtype)
    m = jnp.stack(sums[:2]) / n                                  # (2, B): ≈ the image of the centroid
    C = jnp.stack(sums[8:])[_SYM3]
    Ci = _inv(C + (1e-12 * (C[0, 0] + C[1, 1] + C[2, 2])) * jnp.eye(3, dtype=C.dtype)[:, :, None])
    plane = jnp.eye(3, dtype=C.dtype)[:, :, None] - nrm[:, None] * nrm[None]
    rows = [_mv(plane, _mv(Ci, jnp.stack(sums[2 + 3 * i:5 + 3 * i]))) for i in range(2)]   # the map on the plane
    v = _unit(jnp.concatenate([m, jnp.ones_like(m[:1])]))
    z = jnp.zeros_like(v[0])
    kx = jnp.stack([jnp.stack([z, z, -v[0]]), jnp.stack([z, z, -v[1]]), jnp.stack([v[0], v[1], z])])
    R_v = jnp.eye(3, dtype=C.dtype)[:, :, None] + kx + _mm(kx, kx) / (1.0 + v[2])   # R_v·v = e_z
    # The projection's differential at v, in R_v's frame: [B₂ | 0] with B₂ = [[1, 0, −m₀], [0, 1, −m₁]]·R_vᵀ.
    B2 = jnp.stack([jnp.stack([R_v[j, i] - m[i] * R_v[j, 2] for j in range(2)]) for i in range(2)])
    Bi = _inv(B2)
    g = [Bi[i, 0] * rows[0] + Bi[i, 1] * rows[1] for i in range(2)]   # (R_v·R)'s top rows / depth
    p, q_, r = _sum0(g[0] * g[0]), _sum0(g[1] * g[1]), _sum0(g[0] * g[1])
    gamma = jnp.sqrt(0.5 * (p + q_ + jnp.sqrt((p - q_) ** 2 + 4 * r * r)))   # 1 / the centroid's depth
    g = [gi / gamma for gi in g]
    rest = plane - g[0][:, None] * g[0][None] - g[1][:, None] * g[1][None]   # β βᵀ: the third row's square
    diag = jnp.stack([rest[0, 0], rest[1, 1], rest[2, 2]])
    j = jnp.argmax(diag, 0)
    col, top = jnp.take_along_axis(rest, j[None, None, :], axis=1)[:, 0], jnp.take_along_axis(diag, j[None], 0)[0]
    beta = jnp.where(top > 0, col * jax.lax.rsqrt(jnp.where(top > 0, top, 1.0)), 0.0)   # 0: facing the eye
    e1 = _unit(g[0] - _sum0(g[0] * nrm) * nrm)
    e2 = _cross(nrm, e1)
    d = jnp.concatenate([m, jnp.ones_like(m[:1])]) / gamma
    # Both signs side by side along the batch axis (one program for the two).
    G = jnp.concatenate([jnp.stack([g[0], g[1], beta]), jnp.stack([g[0], g[1], -beta])], -1)   # R_v·R on the plane
    n2, e1, e2 = (jnp.concatenate([x, x], -1) for x in (nrm, e1, e2))
    R = _mm(jnp.concatenate([_t(R_v)] * 2, -1), G + _cross(_mv(G, e1), _mv(G, e2))[:, None] * n2[None])
    q = quat_from_matrix(jnp.moveaxis(R, -1, 0))
    B = nrm.shape[-1]
    return (q[:B], d), (q[B:], d)


_UPPER3 = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]   # the order of _closed_form._SYM3's six moments


def _far_side(q, d, nrm, flat, Y):
    """(Near-)planar points: the start's twin on the other side of the eye's centre, (R·Rot_n(π), −d), where
    it puts more of the points in front of the eye than the start does.

    The closed form takes the points' centroid to be in front of the eye; a wide view of a steep plane can
    put it behind (a few far points behind the eye outweigh the near ones in front). For points on the
    plane the twin negates every camera point (Rot_n(π)·Y = −Y for Y ⊥ n), so it has the same pixels and
    only the points' side of the eye tells the two apart; off the plane they differ, and Levenberg–Marquardt
    started on the wrong side stops in a local minimum."""
    q_twin = quat_multiply(q, jnp.concatenate([jnp.zeros_like(nrm[:1]), nrm]).T)   # Rot_n(π): (0, n)

    def in_front(q_, d_):
        return jnp.sum(_camera_points(_bl(quat_to_matrix(q_)), d_, Y)[1][2] > 0, -1)

    use = flat & (in_front(q_twin, -d) > in_front(q, d))
    return jnp.where(use[:, None], q_twin, q), jnp.where(use, -d, d)


def _mirror_start(refine_thrice, first, other, nrm, flat, Y, xtol: float):
    """(Near-)planar points: the other pose of planar PnP's two-fold ambiguity, refined from the mirror of the
    ``first`` refined one (q, d, cost, converged, passes), and the ``other`` start (q, d) refined; the best of
    the three is kept (``_choose``). ``refine_thrice`` refines three stacked copies of the batch: the
    mirrors, the first where it ran out of steps (it goes on, else a start that converged to a local
    minimum would win against an unfinished first one), and the other starts."""
    q, d = first[:2]
    qm, dm = _mirror_pose(q, d, nrm)
    B, go_on = q.shape[0], flat & ~first[3]
    out = refine_thrice(jnp.concatenate([qm, q, other[0]]), jnp.concatenate([dm, d, other[1]], axis=1),
                        jnp.concatenate([~flat, ~go_on, ~flat]))
    mirror, on, second = ((out[0][k * B:(k + 1) * B], out[1][:, k * B:(k + 1) * B])
                          + tuple(x[k * B:(k + 1) * B] for x in out[2:]) for k in range(3))
    first = (jnp.where(go_on[:, None], on[0], q), jnp.where(go_on, on[1], d), jnp.where(go_on, on[2], first[2]),
             jnp.where(go_on, on[3], first[3]), first[4] + jnp.where(go_on, on[4], 0))
    return _choose([first, mirror, second], flat, Y, xtol)


def _choose(states, flat, Y, xtol: float):
    """The best of ``states`` (each (q, d, cost, converged, passes)) where ``flat``, else the first; passes add up.

    A lower cost wins, even unconverged: the other is then no minimum's best. But a converged pose keeps its
    place against one that came to the same pose (within SAME_POSE_RAD, or SAME_POSE_XTOLS steps of
    convergence where that is more: their costs differ by the convergence error; a choice on that would hang
    on how the program was compiled). Where another converged to a distinct pose that the data cannot tell
    apart (its cost within AMBIGUOUS_CHI2 noise variances of the best's), the pose is ambiguous and is not
    reported as converged."""
    same = jnp.cos(jnp.asarray(max(SAME_POSE_RAD, SAME_POSE_XTOLS * xtol), Y.dtype) / 2)

    def apart(q1, q2):
        return jnp.abs(quat_multiply(q1, quat_conjugate(q2))[:, 0]) < same

    q, d, cost, converged, _ = states[0]
    for q2, d2, cost2, conv2, _ in states[1:]:
        better = flat & (cost2 < cost) & ~(converged & ~apart(q2, q))
        q, d = jnp.where(better[:, None], q2, q), jnp.where(better, d2, d)
        cost, converged = jnp.where(better, cost2, cost), jnp.where(better, conv2, converged)
    sigma2 = cost / jnp.maximum(2 * Y.shape[-1] - 6, 1)
    ambiguous = jnp.zeros_like(flat)
    for q2, _, cost2, conv2, _ in states:
        ambiguous |= flat & converged & conv2 & apart(q2, q) & (jnp.abs(cost2 - cost) < AMBIGUOUS_CHI2 * sigma2)
    return q, d, cost, converged & ~ambiguous, sum(st[4] for st in states)


def _not_outlying(cost, converged, n_points: int):
    """``converged`` but where a problem's error is far above the noise the batch's other converged problems
    show: it has stopped in a local minimum (or its data are not those of one pose)."""
    rms_all = jnp.sqrt(cost / n_points)
    typical = jnp.nanmedian(jnp.where(converged, rms_all, jnp.nan))
    limit = OUTLIER_RMS_FACTOR * typical + OUTLIER_RMS_FLOOR
    return converged & ~(rms_all > jnp.where(jnp.isfinite(typical), limit, jnp.inf))


def _pose_result(q, d, c, cost, converged, passes, n_points: int) -> PoseFitResult:
    """The ``PoseFitResult`` of the fitted (q, d) about the centroid ``c``: back to OpenCV's
    (R_cv, t_cv = d − R_cv·c) and camfit's eye."""
    R_cv = quat_to_matrix(q)
    t_cv = _t(d) - jnp.einsum("bij,bj->bi", R_cv, _t(c))
    T_eye_world = rigid_transform(*opencv_to_eye_frame(R_cv, t_cv))
    q_we = quat_canonical(eye_quat_of_opencv(q))
    position = -jnp.einsum("bji,bj->bi", R_cv, t_cv)
    rms = jnp.sqrt(cost / n_points)
    return PoseFitResult(T_eye_world, q_we, position, quat_log(q), t_cv, rms, converged, passes)


def _degenerate(points, pixels):
    """(B,) int8 per problem: 0, or 1 where the points coincide or lie on one line, 2 where the pixels do, 3 where
    the points hold NaN or infinity, 4 where the pixels do — in the fit's own program (host checks per problem
    would cost more than the fit). The test: the second
    eigenvalue of the centred Gram is at its rounding floor, λ₂ ≲ 64·eps·λ₁, read from its invariants (the
    sum of its principal 2×2 minors over its squared trace; the determinant for the 2×2 of the pixels)."""
    X = jnp.moveaxis(points, -1, 0)
    Y = X - jnp.mean(X, -1, keepdims=True)
    u = pixels[..., 0] - jnp.mean(pixels[..., 0], -1, keepdims=True)
    v = pixels[..., 1] - jnp.mean(pixels[..., 1], -1, keepdims=True)
    xx, yy, zz, xy, xz, yz, uu, vv, uv = _sum_points([Y[0] * Y[0], Y[1] * Y[1], Y[2] * Y[2], Y[0] * Y[1],
                                                      Y[0] * Y[2], Y[1] * Y[2], u * u, v * v, u * v])
    floor = DEGENERATE_ULPS * jnp.finfo(pixels.dtype).eps
    t3, t2 = xx + yy + zz, uu + vv
    bad_points = (xx * yy - xy * xy) + (xx * zz - xz * xz) + (yy * zz - yz * yz) <= floor * t3 * t3
    bad_pixels = uu * vv - uv * uv <= floor * t2 * t2
    finite_points = jnp.all(jnp.isfinite(points), (-2, -1))
    finite_pixels = jnp.all(jnp.isfinite(pixels), (-2, -1))
    return jnp.select([~finite_points, ~finite_pixels, bad_points, bad_pixels], [3, 4, 1, 2], 0).astype(jnp.int8)


DEGENERATE_ULPS = 64


def _fit_checked(points, pixels, K, **kw):
    """``_fit_core`` and the problems' ``_degenerate`` flags, one program."""
    return _fit_core(points, pixels, K, **kw), _degenerate(points, pixels)


# XLA CPU options for this computation only (per compilation, nothing global): the loop emitters, without
# YNNPACK reductions, run these many-output reductions over the point axis about twice as fast.
_CPU_OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": "", "xla_cpu_use_fusion_emitters": False}


def _compiled_fit(points, pixels, K, max_iterations: int, xtol: float, planar_ratio: float, sharding=None):
    """The executable for these shapes, dtypes, options and input layout. ``sharding``: the batch layout
    (``camfit._sharding``) the arguments are laid out with; the results are laid out the same way."""
    platform = next(iter(pixels.devices())).platform if isinstance(pixels, jax.Array) else jax.default_backend()
    key = (points.shape, points.dtype, pixels.shape, pixels.dtype, K.shape, K.dtype, platform,
           max_iterations, xtol, planar_ratio, sharding,
           tuple(getattr(a, "sharding", None) for a in (points, pixels, K)))
    def lower():
        core = functools.partial(_fit_checked, max_iterations=max_iterations, xtol=xtol, planar_ratio=planar_ratio)
        layout = {}
        if sharding is not None:
            k_layout = sharding if K.ndim == 3 else replicated(sharding)
            core = per_device(core, sharding, (False, False, K.ndim != 3))
            layout = dict(in_shardings=(sharding, sharding, k_layout), out_shardings=sharding)
        return jax.jit(core, **layout).lower(points, pixels, K)

    return compiled_once(("camfit.fit_pose_batch",) + key, lower, _CPU_OPTIONS if platform == "cpu" else None)


def default_xtol(dtype) -> float:
    """The step (``step_small``'s units: radians, and translation over 1 + |centroid's coordinate|) below which a
    fit has converged."""
    return 1e-7 if np.dtype(dtype) == np.float64 else 1e-4


def _check_K(K):
    K = check_K(K)       # numpy stays numpy; anything else comes back a jax array
    if K.ndim > 3:
        raise ValueError(f"argument `K` must have shape (3, 3) or (B, 3, 3), got {tuple(K.shape)}.")
    return K


def _refuse_degenerate(flags, pts, pix) -> None:
    """Refuse, by name and problem, what has no pose (``_degenerate``'s flags, from the fit's program): points
    that coincide or lie on one line (any rotation about that line fits them: the fit would return RMS 0,
    converged), and pixels that coincide or lie on one line."""
    if not is_concrete(flags):
        return
    flags = np.asarray(flags)
    if not np.any(flags):
        return
    b = int(np.argmax(flags != 0))
    name, arr = (("points_world", pts), ("pixels", pix))[(int(flags[b]) - 1) % 2]
    if flags[b] > 2:
        check_finite(name, arr)
    x = np.asarray(arr, np.float64)
    x = x.reshape((-1,) + x.shape[-2:])
    where = f" in problem {b}" if x.shape[0] > 1 else ""      # (N, 3) points given once: no problem number
    x = x[b if x.shape[0] > 1 else 0]
    y = x - x.mean(0)
    top = float(np.linalg.eigvalsh(y.T @ y)[-1])
    mag = float(np.max(np.abs(x))) * np.sqrt(x.shape[0])
    what = "coincide" if np.sqrt(max(top, 0.0)) <= 1e-9 * max(mag, 1e-300) else "lie on one line"
    raise ValueError(f"argument `{name}` is degenerate{where}: its points {what}, which fixes no pose.")


def _as_dtype(x, dtype):
    """``x`` in ``dtype``, itself where it is so already (a jax array's ``astype`` costs a dispatch even then)."""
    return x if x.dtype == dtype and not getattr(x, "weak_type", False) else x.astype(dtype)


def fit_pose_batch(points_world: Float[Array, "*B N 3"], pixels: Float[Array, "*B N 2"], K=None, *,
                   frustum=None, image_size=None, pixel_convention: str = "opencv",
                   max_iterations: int = 20, xtol: float | None = None,
                   planar_ratio: float = HOMOGRAPHY_START_RATIO, devices=None, dtype=None) -> PoseFitResult:
    """Fit the 6-DoF pose of many eyes with known intrinsics, with no initial guess; see the module docstring.

    ``points_world`` (B, N, 3), or (N, 3) for the same target in every problem;
    ``pixels`` (B, N, 2), OpenCV's (origin at the centre of the top-left pixel,
    v down), or LaValle's (3.49, bottom-left) with ``pixel_convention="lavalle"`` ("seed": its deprecated name). The
    intrinsics are ``K`` ((3, 3) or (B, 3, 3), zero skew) or ``frustum`` ((6,)
    or (B, 6)) with ``image_size`` (W, H). N ≥ 6 points for non-planar targets,
    N ≥ 4 for planar ones, all in front of the eye. ``max_iterations`` bounds the
    passes over the points (each gives one Levenberg–Marquardt step);
    ``xtol`` is the step of convergence in ``step_small``'s units (``default_xtol``);
    ``planar_ratio``: where λ_min/tr of the points' scatter is below it, the
    homography start is tried as well. Works in float32 and float64 (the dtype
    of ``pixels``). Compiled once per (shapes, dtypes, options, input layout).

    Devices (docs/scaling.md): inputs laid out over several devices along the
    batch axis (``camfit.shard_batch``) are fitted where they lie and the
    results come back laid out the same way. ``devices`` (a sequence of jax
    devices) lays a batch of any size out over them: padded to a multiple of
    their number with copies of the last problem, and cut back to B.
    ``dtype``: what it computes in; by default the pixels' dtype on a CPU and
    float32 on a GPU or TPU (float64 is slow there; BENCHMARKS.md gives the
    float32 error).
    """
    pix = check_trailing("pixels", pixels, (2,), host=True)
    if pix.ndim == 2:
        pix = pix[None]
    if pix.ndim != 3:
        raise ValueError(f"argument `pixels` must have shape (B, N, 2), got {tuple(pix.shape)}.")
    B, N = pix.shape[0], pix.shape[1]
    if B == 0:
        raise ValueError("argument `pixels` holds an empty batch (shape (0, N, 2)); give at least one problem.")
    pts = check_trailing("points_world", points_world, (3,), host=True)
    if pts.shape not in ((N, 3), (B, N, 3)):
        raise ValueError(f"argument `points_world` must have shape ({B}, {N}, 3) or ({N}, 3) to match `pixels`, "
                         f"got {tuple(pts.shape)}.")
    if N < 4:
        raise ValueError(f"argument `pixels` holds {N} points per problem; a pose needs at least 4.")
    pixel_convention = check_pixel_convention(pixel_convention)
    max_iterations = check_step_count(max_iterations, "max_iterations")
    xtol = check_tolerance(xtol, "xtol")
    K = _intrinsics_of(K, frustum, image_size)
    if pixel_convention == "lavalle":
        if image_size is None:
            raise ValueError("argument `image_size` is required with pixel_convention='lavalle'.")
        pix = flip_pixels(pix, check_image_size(image_size)[1])
    pix = _as_dtype(pix, compute_dtype(pix.dtype, dtype, devices, pix))
    tol = default_xtol(pix.dtype) if xtol is None else float(xtol)
    K = _as_dtype(K, pix.dtype)
    return _fit_laid_out(pts, pix, K, int(max_iterations), tol, float(planar_ratio), devices)


def _intrinsics_of(K, frustum, image_size):
    """``fit_pose_batch``'s K (3, 3) or (B, 3, 3): the given one, or the frustum's with ``image_size``."""
    if (K is None) == (frustum is None):
        raise ValueError("arguments `K` and `frustum` are alternatives: give exactly one of them.")
    if frustum is not None:
        if image_size is None:
            raise ValueError("argument `image_size` is required with `frustum`.")
        K = frustum_to_intrinsics(frustum, image_size)
    return _check_K(K)


def _fit_laid_out(pts, pix, K, max_iterations: int, tol: float, planar_ratio: float, devices) -> PoseFitResult:
    """The compiled fit of checked inputs (pixels (B, N, 2)), on one device or laid out over several; the
    degenerate problems it flags are refused."""
    B, N = pix.shape[0], pix.shape[1]
    given = (pts, pix)   # for the messages of ``_refuse_degenerate``
    layout = batch_layout(B, devices, pix, *(a for a in (pts, K) if a.ndim == 3))
    if layout is None:
        # One executable for shared or per-problem points (numpy: a view, no copy).
        pts = _as_dtype(pts, pix.dtype)
        if pts.shape != (B, N, 3):
            pts = pts[None] if B == 1 else (np if isinstance(pts, np.ndarray) else jnp).broadcast_to(pts, (B, N, 3))
        fn = _compiled_fit(pts, pix, K, max_iterations, tol, planar_ratio)
        out, flags = fn(pts, pix, K)
        _refuse_degenerate(flags, *given)
        return out
    # Laid out over devices: pad to a multiple of them, each device fits its part, cut back.
    pix = place_batch(layout, pix)
    pts = (place_batch(layout, pts.astype(pix.dtype)) if pts.ndim == 3
           else broadcast_batch(layout, pts.astype(pix.dtype), (layout.padded, N, 3)))
    K = place_batch(layout, K) if K.ndim == 3 else place_shared(layout, K)
    fn = _compiled_fit(pts, pix, K, max_iterations, tol, planar_ratio, layout.sharding)
    out, flags = finish(layout, fn(pts, pix, K))
    _refuse_degenerate(flags, *given)
    return out


__all__ = ["PoseFitResult", "FastProjection", "fit_pose_batch", "project_fast", "default_xtol"]
