"""camfit's least-squares engine: Levenberg–Marquardt over pose blocks and shared parameters.

Every observation i touches one pose block (its view's or rig pose's ``pose[k_i]``, ``dp`` numbers) and
the shared block ``glob`` (intrinsics or frustum per eye, IPD or the free stereo relation, distortion):
the bundle-adjustment structure. One iteration

1. evaluates each observation's residual rᵢ (k numbers) and its Jacobian blocks ∂rᵢ/∂pose (k × dp) and
   ∂rᵢ/∂glob (k × G) by forward mode on the small per-observation function (``jax.jacfwd``, vmapped),
2. accumulates the normal equations per pose block, U_k = Σ JpᵀJp, W_k = Σ JpᵀJg, V = Σ JgᵀJg,
3. damps them (Marquardt: λ·diag) and solves by the Schur complement over the 6 × 6 (dp × dp) pose
   blocks: S = V − Σ W_kᵀU_k⁻¹W_k, then δglob from S, then each δpose_k,
4. accepts or rejects the step by the gain ratio (Nielsen's damping update), and on acceptance
   ``recentre``s the parameters (rotations: the tangent increment is folded into the reference
   rotation, R ← R·Exp(δ), so rotations are always updated in tangent space).

Stopping rule (the one rule of camfit's loops, ``step_small``): every component of the last proposed
step is below ``tol·(1 + |x|)``. A problem whose cost is not finite stops as diverged. Missing or
down-weighted observations come as ``weights`` (0 drops one); robust losses are the model's business
(its residuals are scaled by √(ρ(s)/s), so ‖r̃‖² = ρ(‖r‖²) and the optimum is the robust one).

The loop is one ``lax.while_loop`` over one problem: under ``jax.vmap`` every problem keeps its own
damping and convergence (a converged problem is frozen while the others go on).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

REASONS = ("converged", "max_steps reached", "diverged or singular")


def step_small(delta, x, tol):
    """The stopping rule: all |δᵢ| ≤ tol·(1 + |xᵢ|) (optimistix's step test with atol = rtol = tol)."""
    return jnp.all(jnp.abs(delta) <= tol * (1.0 + jnp.abs(x)))


class EngineResult(NamedTuple):
    pose: Float[Array, "P dp"]
    glob: Float[Array, " G"]
    ref: object                   # the model's reference state (e.g. the reference rotations), recentred
    cost: Float[Array, ""]        # Σ‖rᵢ‖² (weighted) at the solution
    converged: Bool[Array, ""]
    steps: Int[Array, ""]
    reason: Int[Array, ""]        # index into REASONS


class NormalEquations(NamedTuple):
    U: Float[Array, "P dp dp"]
    W: Float[Array, "P dp G"]
    V: Float[Array, "G G"]
    bp: Float[Array, "P dp"]
    bg: Float[Array, " G"]
    cost: Float[Array, ""]


def normal_equations(f_obs: Callable, pose, glob, ref, data, obs_pose, weights, free_pose, free_glob,
                     n_poses: int) -> NormalEquations:
    """The block normal equations JᵀJ, Jᵀr of ½Σwᵢ‖rᵢ‖² at (pose, glob); fixed columns are zeroed."""
    dp = pose.shape[-1]

    def one(p, d):
        def f(z):
            r = f_obs(z[:dp], z[dp:], ref, d)
            return r, r

        J, r = jax.jacfwd(f, has_aux=True)(jnp.concatenate([p, glob]))
        return r, J

    r, J = jax.vmap(one)(pose[obs_pose], data)                # (M, k), (M, k, dp + G)
    sw = jnp.sqrt(weights)[:, None]
    r = r * sw
    cols = jnp.concatenate([free_pose[obs_pose], jnp.broadcast_to(free_glob, (obs_pose.shape[0],) + free_glob.shape)],
                           -1).astype(J.dtype)                   # (M, dp + G)
    J = J * sw[..., None] * cols[:, None, :]
    Jp, Jg = J[..., :dp], J[..., dp:]
    seg = lambda a: jax.ops.segment_sum(a, obs_pose, num_segments=n_poses)  # noqa: E731
    U = seg(jnp.einsum("mki,mkj->mij", Jp, Jp))
    W = seg(jnp.einsum("mki,mkj->mij", Jp, Jg))
    V = jnp.einsum("mki,mkj->ij", Jg, Jg)
    bp = seg(jnp.einsum("mki,mk->mi", Jp, r))
    bg = jnp.einsum("mki,mk->i", Jg, r)
    return NormalEquations(U, W, V, bp, bg, jnp.sum(r * r))


def _cost(f_obs, pose, glob, ref, data, obs_pose, weights):
    r = jax.vmap(lambda p, d: f_obs(p, glob, ref, d))(pose[obs_pose], data)
    return jnp.sum(weights[:, None] * r * r)


def solve_damped(ne: NormalEquations, lam, free_pose, free_glob):
    """(δpose, δglob) = −(JᵀJ + λ·diag)⁻¹Jᵀr by the Schur complement over the pose blocks.

    Marquardt's scaling: the damping is λ times the diagonal (plus a floor of 1e-12 of its largest
    entry, so a column the data hardly see stays solvable); a fixed column gets 1 on the diagonal.
    """
    dtype = ne.V.dtype
    G = ne.V.shape[-1]
    fp = free_pose.astype(dtype)
    fg = free_glob.astype(dtype)
    dU = jnp.diagonal(ne.U, axis1=-2, axis2=-1)                   # (P, dp)
    dV = jnp.diagonal(ne.V)
    floor = 1e-12 * jnp.maximum(jnp.maximum(jnp.max(dU, initial=0.0), jnp.max(dV, initial=0.0)), 1e-300)
    U = ne.U + jax.vmap(jnp.diag)(lam * (dU + floor) * fp + (1 - fp))
    Lu = jnp.linalg.cholesky(U)
    solve_u = jax.vmap(lambda L, b: jax.scipy.linalg.cho_solve((L, True), b))
    UiW = solve_u(Lu, ne.W) if G else ne.W                       # (P, dp, G)
    Uib = solve_u(Lu, ne.bp[..., None])[..., 0]                   # (P, dp)
    if G:
        S = ne.V + jnp.diag(lam * (dV + floor) * fg + (1 - fg)) - jnp.einsum("pij,pik->jk", ne.W, UiW)
        rhs = ne.bg - jnp.einsum("pij,pi->j", ne.W, Uib)
        S = 0.5 * (S + S.T)
        dg = -jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(S), True), rhs)
        dpose = -(Uib + jnp.einsum("pij,j->pi", UiW, dg))
    else:
        dg = jnp.zeros((0,), dtype)
        dpose = -Uib
    return dpose * fp, dg * fg


def least_squares(f_obs: Callable, pose0, glob0, ref0, data, obs_pose, *, n_poses: int,
                  recentre: Callable | None = None, weights=None, free_pose=None, free_glob=None,
                  max_steps: int = 100, tol: float = 1e-12, lam0: float = 1e-3) -> EngineResult:
    """Minimise Σᵢ wᵢ‖f_obs(pose[obs_pose[i]], glob, ref, dataᵢ)‖² by Levenberg–Marquardt (module docstring).

    - ``f_obs(pose_k (dp,), glob (G,), ref, data_i) -> (k,)``: one observation's residual.
    - ``pose0`` (P, dp), ``glob0`` (G,): the start; ``ref0``: any pytree the model needs (reference
      rotations), changed only by ``recentre(pose, glob, ref) -> (pose, glob, ref)`` after each accepted
      step (fold the rotation increments into ``ref``; identity by default).
    - ``data``: a pytree of per-observation arrays (leading axis M); ``obs_pose`` (M,) int.
    - ``weights`` (M,): 1 by default, 0 drops an observation; ``free_pose`` (dp,) or (P, dp) and
      ``free_glob`` (G,) booleans: False holds a parameter at its start.
    """
    dtype = glob0.dtype if glob0.size else pose0.dtype
    M = obs_pose.shape[0]
    dp, G = pose0.shape[-1], glob0.shape[-1]
    weights = jnp.ones((M,), dtype) if weights is None else jnp.asarray(weights, dtype)
    free_pose = jnp.broadcast_to(jnp.ones((dp,), bool) if free_pose is None else jnp.asarray(free_pose),
                                 (n_poses, dp))
    free_glob = jnp.ones((G,), bool) if free_glob is None else jnp.asarray(free_glob)
    recentre = recentre or (lambda p, g, r: (p, g, r))
    tol = jnp.asarray(tol, dtype)

    def ne_at(pose, glob, ref):
        return normal_equations(f_obs, pose, glob, ref, data, obs_pose, weights, free_pose, free_glob, n_poses)

    ne0 = ne_at(pose0, glob0, ref0)
    #        it  pose   glob   ref   ne   lam                    nu  done   conv   diverged
    state = (0, pose0, glob0, ref0, ne0, jnp.asarray(lam0, dtype), jnp.asarray(2.0, dtype),
             ~jnp.isfinite(ne0.cost), jnp.asarray(False), ~jnp.isfinite(ne0.cost))

    def cond(s):
        return (s[0] < max_steps) & ~s[7]

    def body(s):
        it, pose, glob, ref, ne, lam, nu, _, _, _ = s
        dpose, dg = solve_damped(ne, lam, free_pose, free_glob)
        pose_c, glob_c = pose + dpose, glob + dg
        cost_c = _cost(f_obs, pose_c, glob_c, ref, data, obs_pose, weights)
        # Predicted decrease of the damped model: δᵀ(λ·D·δ − Jᵀr) (positive for a descent step).
        pred = -(jnp.sum(dpose * ne.bp) + jnp.sum(dg * ne.bg)) - 0.5 * (
            jnp.sum(dpose * jnp.einsum("pij,pj->pi", ne.U, dpose)) + 2 * jnp.sum(dpose * jnp.einsum(
                "pij,j->pi", ne.W, dg)) + jnp.sum(dg * (ne.V @ dg)))
        rho = (ne.cost - cost_c) / jnp.where(pred > 0, 2 * pred, jnp.inf)
        accept = jnp.isfinite(cost_c) & (cost_c <= ne.cost)
        small = step_small(jnp.concatenate([dpose.reshape(-1), dg]),
                           jnp.concatenate([pose.reshape(-1), glob]), tol)
        lam_acc = lam * jnp.maximum(1.0 / 3.0, 1.0 - (2.0 * jnp.clip(rho, 0.0, 1.0) - 1.0) ** 3)
        lam_n = jnp.where(accept, jnp.maximum(lam_acc, 1e-15), lam * nu)
        nu_n = jnp.where(accept, 2.0, nu * 2.0)

        def take(_):
            p, g, r = recentre(pose_c, glob_c, ref)
            return p, g, r, ne_at(p, g, r)

        pose_n, glob_n, ref_n, ne_n = jax.lax.cond(accept, take, lambda _: (pose, glob, ref, ne), None)
        stuck = ~accept & (lam_n > 1e16)
        diverged = ~jnp.isfinite(ne_n.cost)
        done = small | stuck | diverged
        return (it + 1, pose_n, glob_n, ref_n, ne_n, lam_n, nu_n, done, small & ~diverged, diverged)

    it, pose, glob, ref, ne, _, _, _, conv, diverged = jax.lax.while_loop(cond, body, state)
    reason = jnp.where(conv, 0, jnp.where(diverged, 2, 1))
    return EngineResult(pose, glob, ref, ne.cost, conv, jnp.asarray(it), reason)
