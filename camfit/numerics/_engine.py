"""camfit's least-squares engine: Levenberg–Marquardt over pose blocks and shared parameters.

Every observation i touches one pose block (its view's or rig pose's ``pose[k_i]``, ``dp`` numbers) and
the shared block ``glob`` (intrinsics or frustum per eye, IPD or the free stereo relation, distortion):
the bundle-adjustment structure. One iteration

1. evaluates each observation's residual rᵢ (k numbers) and its Jacobian blocks ∂rᵢ/∂pose (k × dp) and
   ∂rᵢ/∂glob (k × G): by default forward mode on the small per-observation function (``jax.jacfwd``,
   vmapped); a model that knows its structure passes its own ``jac`` (the fitter's
   ``_model.obs_jacobians``: the chain rule through the eye transforms per pose, the eye-frame points per
   image and the pixel per observation, equal to the default and 5–8× cheaper),
2. accumulates the normal equations per pose block, U_k = Σ JpᵀJp, W_k = Σ JpᵀJg, V = Σ JgᵀJg (one matrix
   product per run of ``block`` observations that share a pose: an image's points),
3. damps them (Marquardt: λ·diag) and solves by the Schur complement over the 6 × 6 (dp × dp) pose
   blocks: S = V − Σ W_kᵀU_k⁻¹W_k, then δglob from S, then each δpose_k,
4. accepts or rejects the step by the cost (Nielsen's damping update from the gain ratio), and on
   acceptance ``recentre``s the parameters (rotations: the tangent increment is folded into the reference
   rotation, R ← R·Exp(δ), so rotations are always updated in tangent space).
5. once the plain step is small (below ANDERSON_FROM: the linear phase), takes instead the Anderson
   combination of it with the last accepted steps (``anderson_step``): Gauss–Newton with real residuals
   converges only linearly there, at the rate of the few largest eigenvalues of (JᵀJ)⁻¹Σrᵢ∇²rᵢ, and the
   combination removes those directions.

Stopping rule (the one rule of camfit's loops, ``step_small``): every component of the last proposed step is
below ``tol·(1 + |x|)``. At the rounding floor (the damped model predicts a decrease below FLOOR_ULPS ulps of
the cost, ``at_rounding_floor``) the cost comparison is noise: a step is taken unless it raises the cost
beyond rounding (RISE_ULPS ulps of it: a pixel residual of 0.3 px on coordinates of ~600 px carries ~4000 ulps
of the cost's rounding), and the loop also ends once the steps stop shrinking (they are then the rounding of
the solve). A step rejected there raises the damping like any other, so the loop still ends on a small step:
when a rejection at the floor ended it, short of ``tol``, the step counts and the last digits hung on how the
program was compiled (a batch split over two devices). A problem whose cost is not finite stops as diverged.
Missing or down-weighted observations come as ``weights`` (0 drops one); robust losses are the model's
business (its residuals are scaled by √(ρ(s)/s), so ‖r̃‖² = ρ(‖r‖²) and the optimum is the robust one).

The loop, ``levenberg_marquardt``, is camfit's one Levenberg–Marquardt loop: ``least_squares`` (the general
fitter's pose-block structure), the batched pose fit (``fit/_pose.py``) and the joint stereo calibration
(``calib/_stereo_fast.py``) each give it their own normal equations, damped solve and update. It is one
``lax.while_loop``: under ``jax.vmap``, or over a batch of problems stepped together elementwise, every
problem keeps its own damping and convergence (a converged problem is frozen while the others go on).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, Bool, Float, Int

REASONS = ("converged", "max_steps reached", "diverged or singular")


def step_small(delta, x, tol):
    """The stopping rule: all |δᵢ| ≤ tol·(1 + |xᵢ|) (optimistix's step test with atol = rtol = tol)."""
    return scaled_step(delta, x) <= tol


def at_rounding_floor(predicted, cost):
    """Whether the damped model predicts a decrease of the cost (Σ‖r‖²) below FLOOR_ULPS of its rounding:
    there the comparison of two costs is rounding noise, and so are the steps once they stop shrinking."""
    return predicted <= FLOOR_ULPS * jnp.finfo(cost.dtype).eps * cost


def scaled_step(delta, x, axis=None):
    """max |δᵢ| / (1 + |xᵢ|): the step in the units of ``step_small`` (over ``axis`` only: per problem of a
    batch laid out along the other axes)."""
    return jnp.max(jnp.abs(delta) / (1.0 + jnp.abs(x)), axis=axis, initial=0.0)


FLOOR_ULPS = 64
RISE_ULPS = 4096  # a rise of the cost at the floor below this many ulps of it is rounding: the step is taken
LAMBDA0 = 1e-5   # the damping at the start (λ·diag; every camfit start is a closed-form one, close by)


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


def per_observation_jacobian(f_obs: Callable) -> Callable:
    """The default ``jac`` of ``least_squares``: forward mode on each observation's residual, vmapped."""
    def jac(pose, glob, ref, data, obs_pose):
        dp = pose.shape[-1]

        def one(p, d):
            def f(z):
                r = f_obs(z[:dp], z[dp:], ref, d)
                return r, r

            J, r = jax.jacfwd(f, has_aux=True)(jnp.concatenate([p, glob]))
            return r, J

        r, J = jax.vmap(one)(pose[obs_pose], data)                # (M, k), (M, k, dp + G)
        return r, J[..., :dp], J[..., dp:]

    return jac


def normal_equations(jac: Callable, pose, glob, ref, data, obs_pose, weights, free_pose,
                     n_poses: int, block: int = 1) -> NormalEquations:
    """The block normal equations JᵀJ, Jᵀr of ½Σwᵢ‖rᵢ‖² at (pose, glob); fixed pose columns are zeroed.

    ``jac(pose, glob, ref, data, obs_pose) -> (r (M, k), ∂r/∂pose (M, k, dp), ∂r/∂glob (M, k, G))``.
    ``block``: the observations come in runs of ``block`` consecutive rows that share one pose block (an
    image's points), so each run's products are one matrix product.
    """
    r, Jp, Jg = jac(pose, glob, ref, data, obs_pose)
    sw = jnp.sqrt(weights)[:, None]
    r = r * sw
    Jp = Jp * sw[..., None] * free_pose[obs_pose][:, None, :].astype(Jp.dtype)
    Jg = Jg * sw[..., None]
    M, k, dp = Jp.shape
    A = jnp.concatenate([Jp, Jg, r[..., None]], -1).reshape(M // block, block * k, -1)   # runs × rows × columns
    # Each run's whole Gram matrix in one batched product (one kernel; the pose rows and the shared block
    # as two products were 5–10 % slower on the 13-view board): the pose rows go to their pose block, the
    # shared block is the sum over the runs.
    Gm = jnp.einsum("bai,baj->bij", A, A)                                              # (runs, dp+G+1, dp+G+1)
    O = jax.ops.segment_sum(Gm[:, :dp], obs_pose[::block], num_segments=n_poses)
    Vb = jnp.sum(Gm[:, dp:-1, dp:], 0)
    return NormalEquations(O[:, :, :dp], O[:, :, dp:-1], Vb[:, :-1], O[:, :, -1], Vb[:, -1], jnp.sum(r * r))


def solve_damped(ne: NormalEquations, lam, free_pose):
    """(δpose, δglob) = −(JᵀJ + λ·diag)⁻¹Jᵀr by the Schur complement over the pose blocks.

    Marquardt's scaling: the damping is λ times the diagonal (plus a floor of 1e-12 of its largest
    entry, so a column the data hardly see stays solvable); a fixed pose column gets 1 on the diagonal.
    """
    dtype = ne.V.dtype
    G = ne.V.shape[-1]
    fp = free_pose.astype(dtype)
    dU = jnp.diagonal(ne.U, axis1=-2, axis2=-1)                   # (P, dp)
    dV = jnp.diagonal(ne.V)
    floor = 1e-12 * jnp.maximum(jnp.maximum(jnp.max(dU, initial=0.0), jnp.max(dV, initial=0.0)), 1e-300)
    U = ne.U + jax.vmap(jnp.diag)(lam * (dU + floor) * fp + (1 - fp))
    Lu = jnp.linalg.cholesky(U)
    solve_u = jax.vmap(lambda L, b: jax.scipy.linalg.cho_solve((L, True), b))
    UiW = solve_u(Lu, ne.W) if G else ne.W                       # (P, dp, G)
    Uib = solve_u(Lu, ne.bp[..., None])[..., 0]                   # (P, dp)
    if G:
        S = ne.V + jnp.diag(lam * (dV + floor)) - jnp.einsum("pij,pik->jk", ne.W, UiW)
        rhs = ne.bg - jnp.einsum("pij,pi->j", ne.W, Uib)
        S = 0.5 * (S + S.T)
        dg = -jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(S), True), rhs)
        dpose = -(Uib + jnp.einsum("pij,j->pi", UiW, dg))
    else:
        dg = jnp.zeros((0,), dtype)
        dpose = -Uib
    return dpose * fp, dg


def _select(mask, a, b):
    """Per problem, ``a`` where ``mask`` else ``b`` (the mask broadcast over each leaf's trailing axes)."""
    return jax.tree.map(lambda u, v: jnp.where(jnp.reshape(mask, mask.shape + (1,) * (u.ndim - mask.ndim)), u, v),
                        a, b)


ANDERSON_MEMORY = 3     # the accepted steps an Anderson step combines
ANDERSON_FROM = 1e-3    # Anderson steps once the plain step is below this (``measure``'s units): the linear phase
ANDERSON_GAMMA_MAX = 1e3  # larger mixing coefficients mean a degenerate history: the plain step is taken


def anderson_step(f, dX, dF, cols, w, use):
    """Anderson acceleration (type II) of the proposal ``f`` (n,) from the history ΔX, ΔF (m, n; the newest
    first, ``cols`` of them valid): γ = argmin ‖w·(f − ΔFᵀγ)‖, step f − (ΔX + ΔF)ᵀγ; ``f`` itself where not
    ``use`` or where γ is degenerate.

    Near a least-squares optimum with real residuals, Gauss–Newton converges linearly at the rate of the
    largest eigenvalues of (JᵀJ)⁻¹S, S = Σ rᵢ∇²rᵢ (a board's k3 against the poses: ±0.12, BENCHMARKS.md
    session 15); those few slow directions are what the last steps' differences span, and the combination
    removes them, as a secant (Broyden-type) update of the missing S would."""
    m = dF.shape[0]
    valid = jnp.arange(m) < cols
    A = dF * w * valid[:, None]
    # Columns normalised (the history's steps span many orders of magnitude), the rest of G the identity.
    nA = jnp.sqrt(jnp.sum(A * A, -1))
    nA = jnp.where(valid & (nA > 0), nA, 1.0)
    An = A / nA[:, None]
    G = An @ An.T + jnp.diag(jnp.where(valid, 1e-12, 1.0))
    # G is symmetric positive definite: Cholesky (``jnp.linalg.solve``'s LU with pivoting added ~0.4 s to a
    # cold fit's compilation).
    gamma = jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(G), True), An @ (w * f)) / nA * valid
    ok = use & jnp.all(jnp.isfinite(gamma)) & (jnp.max(jnp.abs(gamma)) < ANDERSON_GAMMA_MAX)
    return jnp.where(ok, f - (dX + dF).T @ gamma, f)


class LoopResult(NamedTuple):
    x: object                     # the solution (the caller's pytree)
    cost: Float[Array, "*b"]      # Σ‖rᵢ‖² at it
    normal: object                # the caller's normal equations at it (but after a blind last step)
    converged: Bool[Array, "*b"]
    steps: Int[Array, "*b"]       # iterations while active (each evaluates a candidate, but a blind last step)
    reason: Int[Array, "*b"]      # index into REASONS


def levenberg_marquardt(evaluate: Callable, solve: Callable, apply: Callable, measure: Callable, x0, *,
                        max_steps: int, tol, lam0: float = LAMBDA0, done0=None,
                        evaluate_last: bool = True, start_in_loop: bool = False,
                        select: Callable = _select, anderson: tuple | None = None) -> LoopResult:
    """camfit's one Levenberg–Marquardt loop: every fit in the tree (``least_squares`` here, the batched pose
    fit of ``fit/_pose.py``, the joint stereo calibration of ``calib/_stereo_fast.py``) runs on it, each with
    its own data layout and its own (analytic or forward-mode) normal equations.

    - ``evaluate(x) -> (cost, normal)``: Σ‖r‖² at ``x`` (shape ``b``: () for one problem, (B,) for a batch of
      problems stepped together elementwise) and the model's normal equations there (any pytree).
    - ``solve(normal, lam) -> (step, pred)``: the damped step and the decrease of Σ‖r‖² the damped model
      predicts for it (positive for a descent step).
    - ``apply(x, step) -> x``: the candidate (rotations: the tangent step folded into the rotation).
    - ``measure(x, step) -> (b)``: the step in the units of ``step_small`` (``scaled_step``).
    - ``evaluate_last``: False takes the last, small step without evaluating it (one pass fewer; the
      returned cost and normal equations are then those one small step before the solution).
    - ``start_in_loop``: the start is evaluated by the loop's first pass (no step, not counted), so
      ``evaluate`` has one call site (XLA inlines every call site: a second one, the start's outside the loop,
      doubles the compiled program's largest part).
    - ``anderson``: None, or ``(m, predict, units)`` for one problem (b = (); ``vmap`` for many):
      Anderson-accelerated steps (``anderson_step``) from the last ``m`` accepted ones once the plain step is
      below ANDERSON_FROM; ``predict(normal, step)`` is the (undamped) model's decrease of Σ‖r‖² for any
      step, ``units(x)`` the step's per-component scale (a pytree like the step, ``measure``'s units).
    - ``done0`` (b): problems to leave at their start (with ``start_in_loop`` never evaluated: their returned
      cost is 0); ``select(mask, a, b)``: the per-problem choice
      between two states (default: the mask broadcast over the trailing axes of each leaf).

    Each problem keeps its own damping (Marquardt's λ·diag is the solver's; λ moves by Nielsen's rule on the
    gain ratio) and stops on the one rule, ``step_small`` — or, at the rounding floor (``at_rounding_floor``),
    once its steps stop shrinking; there a step is taken unless it raises the cost beyond rounding. The
    last, small step is taken (its effect on the cost is rounding).
    A problem stops as diverged when its cost is not finite, as stuck when λ runs away.
    """
    if start_in_loop:   # ``evaluate(cand)`` is then its one call site: the loop's first pass scores x0
        evaluate = jax.jit(evaluate)   # its shapes here and its one call in the loop: one trace
        cost0, normal0 = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(evaluate, x0))
    else:
        cost0, normal0 = evaluate(x0)
    dtype = cost0.dtype
    b = cost0.shape
    tol = jnp.asarray(tol, dtype)
    full = lambda v, t=dtype: jnp.full(b, v, t)  # noqa: E731
    bad0 = full(False, bool) if start_in_loop else ~jnp.isfinite(cost0)
    done0 = bad0 if done0 is None else (jnp.asarray(done0) | bad0)
    #        it  x   cost   normal   lam        nu       done   conv  diverged  steps   s_prev
    state = (0, x0, cost0, normal0, full(lam0), full(2.0), done0, full(False, bool), bad0, full(0, jnp.int32),
             full(jnp.inf))
    rounding = RISE_ULPS * jnp.finfo(dtype).eps
    if anderson is not None:
        m_aa, predict, units = anderson
        flat0, unravel = ravel_pytree(units(x0))   # ``units`` has the step's structure: no trace of ``solve``
        n_aa = flat0.shape[0]
        z = jnp.zeros((m_aa, n_aa), dtype)
        zn = jnp.zeros(n_aa, dtype)
        #           ΔX ΔF f_prev d_prev columns                   pushable
        state += ((z, z, zn, zn, jnp.zeros((), jnp.int32), jnp.zeros((), bool)),)

    def cond(s):
        return (s[0] < max_steps + int(start_in_loop)) & ~jnp.all(s[6])

    def body(s):
        it, x, cost, normal, lam, nu, done, conv, diverged, steps, s_prev = s[:11]
        active = ~done
        first = (it == 0) if start_in_loop else jnp.zeros((), bool)
        step, pred = solve(normal, lam)
        s_now = measure(x, step)
        floor = at_rounding_floor(pred, cost) & ~first
        pred_taken = pred
        if anderson is not None:
            dX, dF, f_prev, d_prev, cols, pushable = s[11]
            f = ravel_pytree(step)[0]

            def accelerate(_):
                # The step that led here and the change of the proposal it brought: the newest column.
                dX2 = jnp.where(pushable, jnp.roll(dX, 1, 0).at[0].set(d_prev), dX)
                dF2 = jnp.where(pushable, jnp.roll(dF, 1, 0).at[0].set(f - f_prev), dF)
                c2 = jnp.where(pushable, jnp.minimum(cols + 1, m_aa), cols)
                d = anderson_step(f, dX2, dF2, c2, ravel_pytree(units(x))[0], c2 > 0)
                return d, jnp.where(c2 > 0, predict(normal, unravel(d)), pred), dX2, dF2, c2

            # Only in the last, linear phase: before it the history (damped, nonlinear steps) is dropped and
            # the work skipped (on 8-step fits it cost 6 % done every step: BENCHMARKS.md, session 15).
            near = (s_now <= ANDERSON_FROM) & ~first
            d, pred_taken, dX, dF, cols = jax.lax.cond(
                near, accelerate, lambda _: (f, pred, dX, dF, jnp.zeros_like(cols)), None)
            step = unravel(d)
        cand = apply(x, step)
        if start_in_loop:
            cand = jax.tree.map(lambda a, c: jnp.where(first, a, c), x, cand)
        # At the rounding floor a step is taken unless it raises the cost beyond rounding (comparing the costs
        # is noise there, while the Gauss–Newton steps still home in), and the loop ends once the steps stop
        # shrinking: what remains is the rounding of the solve, which ``step_small`` alone would wait out.
        # A step rejected there only raises the damping: the loop goes on to a small step (ending it on the
        # rejection left it short of ``tol``, on a decision that hung on rounding).
        small = ((s_now <= tol) | (floor & (s_now >= s_prev))) & ~first     # step_small, or stalled at the floor
        # The last (small) step is taken as it is: whether it lowers the cost is rounding (a decision on
        # rounding would make results hang on how the program was compiled, e.g. a batch split over devices),
        # so it is not evaluated unless ``evaluate_last`` (the cost and normal equations are then the last
        # point's, one small step before the solution).
        blind = active & small & (not evaluate_last)
        scored = active & ~blind

        cost_c, normal_c = jax.lax.cond(jnp.any(scored), lambda _: evaluate(cand), lambda _: (cost, normal), None)
        rho = (cost - cost_c) / jnp.where(pred_taken > 0, pred_taken, jnp.inf)
        accept = scored & jnp.isfinite(cost_c) & (first | (cost_c <= cost) | small | (floor & (cost_c <= cost * (
            1 + rounding))))
        lam_acc = lam * jnp.maximum(1.0 / 3.0, 1.0 - (2.0 * jnp.clip(rho, 0.0, 1.0) - 1.0) ** 3)
        moved = scored & ~first
        lam_n = jnp.where(moved, jnp.where(accept, jnp.maximum(lam_acc, 1e-15), lam * nu), lam)
        nu_n = jnp.where(moved, jnp.where(accept, 2.0, nu * 2.0), nu)
        x_n = select(accept | blind, cand, x)
        cost_n, normal_n = select(accept, (cost_c, normal_c), (cost, normal))
        stuck = moved & ~accept & (lam_n > 1e16)
        div = active & (~jnp.isfinite(cost_n) | (first & ~jnp.isfinite(cost_c)))
        stop = active & (small | stuck | div)
        out = (it + 1, x_n, cost_n, normal_n, lam_n, nu_n, done | stop, conv | (stop & small & ~div),
               diverged | div, steps + (active & ~first).astype(jnp.int32), jnp.where(floor, s_now, jnp.inf))
        if anderson is not None:
            # An accepted move is the next column's ΔX (its ΔF comes with the next proposal); a rejection
            # (or the start) clears the history: the next step is the plain one.
            took = accept & ~first
            out += ((dX, dF, f, d, jnp.where(took, cols, 0), took),)
        return out

    _, x, cost, normal, _, _, _, conv, diverged, steps, _ = jax.lax.while_loop(cond, body, state)[:11]
    reason = jnp.where(conv, 0, jnp.where(diverged, 2, 1))
    return LoopResult(x, cost, normal, conv, steps, reason)


def least_squares(f_obs: Callable, pose0, glob0, ref0, data, obs_pose, *, n_poses: int,
                  recentre: Callable | None = None, weights=None, free_pose=None,
                  max_steps: int = 100, tol: float = 1e-12, lam0: float = LAMBDA0,
                  jac: Callable | None = None, block: int = 1, anderson: bool = True) -> EngineResult:
    """Minimise Σᵢ wᵢ‖f_obs(pose[obs_pose[i]], glob, ref, dataᵢ)‖² by Levenberg–Marquardt (module docstring).

    - ``f_obs(pose_k (dp,), glob (G,), ref, data_i) -> (k,)``: one observation's residual.
    - ``pose0`` (P, dp), ``glob0`` (G,): the start. The shared block holds free entries only: a fixed one
      is a constant of the model's ``f_obs`` (``fit/_fit._engine_fit``), so the Schur complement is as
      small as the free parameters. ``ref0``: any pytree the model needs (reference
      rotations), changed only by ``recentre(pose, glob, ref) -> (pose, glob, ref)`` after each
      step (fold the rotation increments into ``ref``; identity by default).
    - ``data``: a pytree of per-observation arrays (leading axis M); ``obs_pose`` (M,) int.
    - ``weights`` (M,): 1 by default, 0 drops an observation; ``free_pose`` (dp,) or (P, dp) booleans:
      False holds a pose parameter at its start.
    - ``jac``: the residuals and Jacobian blocks of all observations at once (``normal_equations``); by
      default forward mode on ``f_obs`` per observation. A model that knows its structure passes a cheaper
      one (``_model.obs_jacobians``: the chain rule through its parts), equal to the default.
    - ``block``: the observations come in runs of ``block`` rows with one pose (``normal_equations``; pad a
      short run with rows of weight 0).
    - ``anderson``: Anderson steps in the linear phase (``levenberg_marquardt``'s ``anderson``); False takes
      the plain steps only.
    """
    dtype = glob0.dtype if glob0.size else pose0.dtype
    M = obs_pose.shape[0]
    dp, G = pose0.shape[-1], glob0.shape[-1]
    weights = jnp.ones((M,), dtype) if weights is None else jnp.asarray(weights, dtype)
    free_pose = jnp.broadcast_to(jnp.ones((dp,), bool) if free_pose is None else jnp.asarray(free_pose),
                                 (n_poses, dp))
    recentre = recentre or (lambda p, g, r: (p, g, r))
    jac = jac or per_observation_jacobian(f_obs)

    def evaluate(x):
        ne = normal_equations(jac, *x, data, obs_pose, weights, free_pose, n_poses, block)
        return ne.cost, ne

    def predict(ne, step):
        # Predicted decrease of Σ‖r‖² by the model: −2δᵀJᵀr − δᵀJᵀJδ (positive for a descent step).
        dpose, dg = step
        return -2 * (jnp.sum(dpose * ne.bp) + jnp.sum(dg * ne.bg)) - (
            jnp.sum(dpose * jnp.einsum("pij,pj->pi", ne.U, dpose)) + 2 * jnp.sum(dpose * jnp.einsum(
                "pij,j->pi", ne.W, dg)) + jnp.sum(dg * (ne.V @ dg)))

    def solve(ne, lam):
        step = solve_damped(ne, lam, free_pose)
        return step, predict(ne, step)

    def apply(x, step):
        pose, glob, ref = x
        return recentre(pose + step[0], glob + step[1], ref)

    def measure(x, step):
        return scaled_step(jnp.concatenate([step[0].reshape(-1), step[1]]),
                           jnp.concatenate([x[0].reshape(-1), x[1]]))

    def step_units(x):   # the units of ``measure``
        return 1.0 / (1.0 + jnp.abs(x[0])), 1.0 / (1.0 + jnp.abs(x[1]))

    out = levenberg_marquardt(evaluate, solve, apply, measure, (pose0, glob0, ref0), max_steps=max_steps, tol=tol,
                              lam0=lam0, start_in_loop=True,
                              anderson=(ANDERSON_MEMORY, predict, step_units) if anderson else None)
    pose, glob, ref = out.x
    return EngineResult(pose, glob, ref, out.cost, out.converged, out.steps, out.reason)
