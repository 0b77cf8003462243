"""camfit's least-squares engine: Levenberg–Marquardt over pose blocks and shared parameters.

Every observation i touches one pose block (its view's or rig pose's ``pose[k_i]``, ``dp`` numbers) and
the shared block ``glob`` (intrinsics or frustum per eye, IPD or the free stereo relation, distortion):
the bundle-adjustment structure. One iteration

1. evaluates each observation's residual rᵢ (k numbers) and its Jacobian blocks ∂rᵢ/∂pose (k × dp) and
   ∂rᵢ/∂glob (k × G): by default forward mode on the small per-observation function (``jax.jacfwd``,
   vmapped); a model that knows its structure passes its own ``jac`` (the fitter's
   ``_model.obs_jacobians``: the chain rule through the eye transforms per pose, the eye-frame points per
   image and the pixel per observation, equal to the default and cheaper),
2. accumulates the normal equations per pose block, U_k = Σ JpᵀJp, W_k = Σ JpᵀJg, V = Σ JgᵀJg (one matrix
   product per run of ``block`` observations that share a pose: an image's points),
3. damps them (Marquardt: λ·diag) and solves by the Schur complement over the 6 × 6 (dp × dp) pose
   blocks: S = V − Σ W_kᵀU_k⁻¹W_k, then δglob from S, then each δpose_k (``_schur.solve_damped``),
4. accepts or rejects the step by the cost (Nielsen's damping update from the gain ratio), and on
   acceptance ``recentre``s the parameters (rotations: the tangent increment is folded into the reference
   rotation, R ← R·Exp(δ), so rotations are always updated in tangent space).
5. once the plain step is small (below ``LMConfig.anderson_from``: the linear phase), takes instead the Anderson
   combination of it with the last accepted steps (``anderson_step``): Gauss–Newton with real residuals
   converges only linearly there, at the rate of the few largest eigenvalues of (JᵀJ)⁻¹Σrᵢ∇²rᵢ, and the
   combination removes those directions.

Stopping rule (the one rule of camfit's loops, ``step_small``): every component of the last proposed step is
below ``tol·(1 + |x|)``. At the rounding floor (the damped model predicts a decrease below
``LMConfig.floor_ulps`` ulps of the cost, ``at_rounding_floor``) the cost comparison is noise: a step is taken
unless it raises the cost beyond rounding (``LMConfig.rise_ulps`` ulps of it: a pixel residual of 0.3 px on
coordinates of ~600 px carries ~4000 ulps of the cost's rounding), and the loop also ends once the steps
stop shrinking (they are then the rounding of the solve). A step rejected there raises the damping like any other, so the loop still ends on a small step:
when a rejection at the floor ended it, short of ``tol``, the step counts and the last digits hung on how the
program was compiled (a batch split over two devices). A problem whose cost is not finite stops as diverged.
Missing or down-weighted observations come as ``weights`` (0 drops one); robust losses are the model's
business (its residuals are scaled by √(ρ(s)/s), so ‖r̃‖² = ρ(‖r‖²) and the optimum is the robust one).

The loop, ``levenberg_marquardt``, is camfit's one Levenberg–Marquardt loop: ``least_squares`` (the general
fitter's pose-block structure), the batched pose fit (``fit/_pose.py``) and the joint stereo calibration
(``calib/_stereo_fast.py``) each give it their own normal equations, damped solve and update. It is one
``lax.while_loop`` over a named state (``LoopState``), its constants in one configuration (``LMConfig``):
under ``jax.vmap``, or over a batch of problems stepped together elementwise, every
problem keeps its own damping and convergence (a converged problem is frozen while the others go on).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, Bool, Float, Int

from ._schur import DAMPING_FLOOR, NormalEquations, predicted_decrease, solve_damped

REASONS = ("converged", "max_steps reached", "diverged or singular")


class LMConfig(NamedTuple):
    """The constants of camfit's Levenberg–Marquardt loop, one documented place (as jaxls's
    ``TerminationConfig``); the defaults are the values every camfit fit runs with. A static argument: a new
    configuration compiles a new program."""

    lam0: float = 1e-5
    """The damping at the start (λ·diag): every camfit start is a closed-form one, close by."""
    lam_min: float = 1e-15
    """The damping never falls below this after an accepted step (a smaller λ changes no step in float64)."""
    lam_max: float = 1e16
    """A rejected step that raises λ beyond this stops the problem as stuck (no damping makes it descend)."""
    damping_floor: float = DAMPING_FLOOR
    """The floor of Marquardt's diagonal, relative to its largest entry (``_schur.marquardt_diagonal``)."""
    floor_ulps: float = 64
    """A predicted decrease below this many ulps of the cost is the rounding floor (``at_rounding_floor``)."""
    rise_ulps: float = 4096
    """At the floor a step that raises the cost by less than this many ulps of it is rounding, and is taken."""
    anderson_memory: int = 3
    """The accepted steps an Anderson step combines."""
    anderson_from: float = 1e-3
    """Anderson steps once the plain step is below this (``measure``'s units): the linear phase."""
    anderson_gamma_max: float = 1e3
    """Larger mixing coefficients mean a degenerate history: the plain step is taken."""
    anderson_ridge: float = 1e-12
    """Added to the unit diagonal of the history's normalised Gram matrix, so a repeated column stays solvable."""


CONFIG = LMConfig()   # the defaults


def step_small(delta, x, tol):
    """The stopping rule: all |δᵢ| ≤ tol·(1 + |xᵢ|) (optimistix's step test with atol = rtol = tol)."""
    return scaled_step(delta, x) <= tol


def at_rounding_floor(predicted, cost, ulps: float = CONFIG.floor_ulps):
    """Whether the damped model predicts a decrease of the cost (Σ‖r‖²) below ``ulps`` of its rounding: there
    the comparison of two costs is rounding noise, and so are the steps once they stop shrinking."""
    return predicted <= ulps * jnp.finfo(cost.dtype).eps * cost


def scaled_step(delta, x, axis=None):
    """max |δᵢ| / (1 + |xᵢ|): the step in the units of ``step_small`` (over ``axis`` only: per problem of a
    batch laid out along the other axes)."""
    return jnp.max(jnp.abs(delta) / (1.0 + jnp.abs(x)), axis=axis, initial=0.0)


class EngineResult(NamedTuple):
    """What ``least_squares`` returns."""

    pose: Float[Array, "P dp"]
    glob: Float[Array, " G"]
    ref: object                   # the model's reference state (e.g. the reference rotations), recentred
    cost: Float[Array, ""]        # Σ‖rᵢ‖² (weighted) at the solution
    converged: Bool[Array, ""]
    steps: Int[Array, ""]
    reason: Int[Array, ""]        # index into REASONS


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
    # Each run's whole Gram matrix in one batched product (one kernel, faster than the pose rows and the
    # shared block as two): the pose rows go to their pose block, the shared block is the sum over the runs.
    Gm = jnp.einsum("bai,baj->bij", A, A)                                              # (runs, dp+G+1, dp+G+1)
    O = jax.ops.segment_sum(Gm[:, :dp], obs_pose[::block], num_segments=n_poses)
    Vb = jnp.sum(Gm[:, dp:-1, dp:], 0)
    return NormalEquations(O[:, :, :dp], O[:, :, dp:-1], Vb[:, :-1], O[:, :, -1], Vb[:, -1], jnp.sum(r * r))


def _select(mask, a, b):
    """Per problem, ``a`` where ``mask`` else ``b`` (the mask broadcast over each leaf's trailing axes)."""
    return jax.tree.map(lambda u, v: jnp.where(jnp.reshape(mask, mask.shape + (1,) * (u.ndim - mask.ndim)), u, v),
                        a, b)


def anderson_step(f, dX, dF, cols, w, use, *, gamma_max: float = CONFIG.anderson_gamma_max,
                  ridge: float = CONFIG.anderson_ridge):
    """Anderson acceleration (type II) of the proposal ``f`` (n,) from the history ΔX, ΔF (m, n; the newest
    first, ``cols`` of them valid): γ = argmin ‖w·(f − ΔFᵀγ)‖, step f − (ΔX + ΔF)ᵀγ; ``f`` itself where not
    ``use`` or where γ is degenerate (not finite, or some |γᵢ| ≥ ``gamma_max``).

    Near a least-squares optimum with real residuals, Gauss–Newton converges linearly at the rate of the
    largest eigenvalues of (JᵀJ)⁻¹S, S = Σ rᵢ∇²rᵢ (a board's k3 against the poses, BENCHMARKS.md); those few
    slow directions are what the last steps' differences span, and the combination removes them, as a secant
    (Broyden-type) update of the missing S would."""
    m = dF.shape[0]
    valid = jnp.arange(m) < cols
    A = dF * w * valid[:, None]
    # Columns normalised (the history's steps span many orders of magnitude), the rest of G the identity.
    nA = jnp.sqrt(jnp.sum(A * A, -1))
    nA = jnp.where(valid & (nA > 0), nA, 1.0)
    An = A / nA[:, None]
    G = An @ An.T + jnp.diag(jnp.where(valid, ridge, 1.0))
    # G is symmetric positive definite: Cholesky, far less to compile than ``jnp.linalg.solve``'s pivoted LU.
    gamma = jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(G), True), An @ (w * f)) / nA * valid
    ok = use & jnp.all(jnp.isfinite(gamma)) & (jnp.max(jnp.abs(gamma)) < gamma_max)
    return jnp.where(ok, f - (dX + dF).T @ gamma, f)


class LoopResult(NamedTuple):
    """What ``levenberg_marquardt`` returns."""

    x: object                     # the solution (the caller's pytree)
    cost: Float[Array, "*b"]      # Σ‖rᵢ‖² at it
    normal: object                # the caller's normal equations at it (but after a blind last step)
    converged: Bool[Array, "*b"]
    steps: Int[Array, "*b"]       # iterations while active (each evaluates a candidate, but a blind last step)
    reason: Int[Array, "*b"]      # index into REASONS


class AndersonHistory(NamedTuple):
    """The Anderson steps' memory (one problem): the last accepted steps' differences, newest first."""

    dX: Float[Array, "m n"]       # the accepted steps
    dF: Float[Array, "m n"]       # the changes of the proposal they brought
    f_prev: Float[Array, " n"]    # the last plain proposal
    d_prev: Float[Array, " n"]    # the last step taken
    cols: Int[Array, ""]          # how many columns are valid
    pushable: Bool[Array, ""]     # the last step was accepted: it is the next column


class LoopState(NamedTuple):
    """The state of ``levenberg_marquardt``'s loop (per problem: shape b)."""

    it: Int[Array, ""]            # passes of the loop
    x: object                     # the current point (the caller's pytree)
    cost: Float[Array, "*b"]      # Σ‖r‖² at it
    normal: object                # the caller's normal equations at it
    lam: Float[Array, "*b"]       # the damping
    nu: Float[Array, "*b"]        # Nielsen's factor for the next rejection
    done: Bool[Array, "*b"]       # stopped (converged, stuck, diverged or left at its start)
    converged: Bool[Array, "*b"]
    diverged: Bool[Array, "*b"]
    steps: Int[Array, "*b"]       # iterations while active
    s_prev: Float[Array, "*b"]    # the last step's size at the rounding floor (∞ off it)
    history: AndersonHistory | None


class _Loop(NamedTuple):
    """One run's fixed parts: the caller's functions and the loop's options (``levenberg_marquardt``)."""

    evaluate: Callable
    solve: Callable
    apply: Callable
    measure: Callable
    select: Callable
    tol: object
    start_in_loop: bool
    evaluate_last: bool
    anderson: tuple | None        # (predict, units, unravel)
    config: LMConfig


def _anderson_history(units, x0, memory: int, dtype):
    """An empty ``AndersonHistory`` for steps shaped like ``units(x0)``, and the map from a flat step back."""
    flat0, unravel = ravel_pytree(units(x0))   # ``units`` has the step's structure: no trace of ``solve``
    z = jnp.zeros((memory, flat0.shape[0]), dtype)
    zn = jnp.zeros(flat0.shape[0], dtype)
    return AndersonHistory(z, z, zn, zn, jnp.zeros((), jnp.int32), jnp.zeros((), bool)), unravel


def _accelerate(L: _Loop, s: LoopState, step, pred, s_now, first):
    """The Anderson step in the linear phase (the plain one before it, whose history is then dropped and the
    work skipped): (step, its predicted decrease, the flat plain and taken steps, the history's new ΔX, ΔF,
    columns)."""
    predict, units, unravel = L.anderson
    h = s.history
    f = ravel_pytree(step)[0]

    def accelerate(_):
        # The step that led here and the change of the proposal it brought: the newest column.
        dX2 = jnp.where(h.pushable, jnp.roll(h.dX, 1, 0).at[0].set(h.d_prev), h.dX)
        dF2 = jnp.where(h.pushable, jnp.roll(h.dF, 1, 0).at[0].set(f - h.f_prev), h.dF)
        c2 = jnp.where(h.pushable, jnp.minimum(h.cols + 1, h.dX.shape[0]), h.cols)
        d = anderson_step(f, dX2, dF2, c2, ravel_pytree(units(s.x))[0], c2 > 0,
                          gamma_max=L.config.anderson_gamma_max, ridge=L.config.anderson_ridge)
        return d, jnp.where(c2 > 0, predict(s.normal, unravel(d)), pred), dX2, dF2, c2

    near = (s_now <= L.config.anderson_from) & ~first
    d, pred_taken, dX, dF, cols = jax.lax.cond(
        near, accelerate, lambda _: (f, pred, h.dX, h.dF, jnp.zeros_like(h.cols)), None)
    return unravel(d), pred_taken, (f, d, dX, dF, cols)


def _nielsen(lam, nu, rho, accept, moved, config: LMConfig):
    """Nielsen's damping update from the gain ratio ρ: on acceptance λ·max(1/3, 1 − (2ρ − 1)³) (at least
    ``lam_min``), ν = 2; on rejection λ·ν and ν doubled; unchanged where the problem did not move."""
    lam_acc = lam * jnp.maximum(1.0 / 3.0, 1.0 - (2.0 * jnp.clip(rho, 0.0, 1.0) - 1.0) ** 3)
    lam_n = jnp.where(moved, jnp.where(accept, jnp.maximum(lam_acc, config.lam_min), lam * nu), lam)
    nu_n = jnp.where(moved, jnp.where(accept, 2.0, nu * 2.0), nu)
    return lam_n, nu_n


def _body(L: _Loop, s: LoopState) -> LoopState:
    """One pass: propose a damped (or Anderson) step, score its candidate, accept or reject it, update λ."""
    active = ~s.done
    first = (s.it == 0) if L.start_in_loop else jnp.zeros((), bool)
    step, pred = L.solve(s.normal, s.lam)
    s_now = L.measure(s.x, step)
    floor = at_rounding_floor(pred, s.cost, L.config.floor_ulps) & ~first
    pred_taken = pred
    if L.anderson is not None:
        step, pred_taken, memory = _accelerate(L, s, step, pred, s_now, first)
    cand = L.apply(s.x, step)
    if L.start_in_loop:
        cand = jax.tree.map(lambda a, c: jnp.where(first, a, c), s.x, cand)
    # At the rounding floor a step is taken unless it raises the cost beyond rounding (comparing the costs
    # is noise there, while the Gauss–Newton steps still home in), and the loop ends once the steps stop
    # shrinking: what remains is the rounding of the solve, which ``step_small`` alone would wait out.
    # A step rejected there only raises the damping: the loop goes on to a small step (ending it on the
    # rejection left it short of ``tol``, on a decision that hung on rounding).
    small = ((s_now <= L.tol) | (floor & (s_now >= s.s_prev))) & ~first     # step_small, or stalled at the floor
    # The last (small) step is taken as it is: whether it lowers the cost is rounding (a decision on
    # rounding would make results hang on how the program was compiled, e.g. a batch split over devices),
    # so it is not evaluated unless ``evaluate_last`` (the cost and normal equations are then the last
    # point's, one small step before the solution).
    blind = active & small & (not L.evaluate_last)
    scored = active & ~blind
    cost_c, normal_c = jax.lax.cond(jnp.any(scored), lambda _: L.evaluate(cand), lambda _: (s.cost, s.normal),
                                    None)
    rho = (s.cost - cost_c) / jnp.where(pred_taken > 0, pred_taken, jnp.inf)
    rounding = L.config.rise_ulps * jnp.finfo(s.cost.dtype).eps
    accept = scored & jnp.isfinite(cost_c) & (first | (cost_c <= s.cost) | small | (floor & (cost_c <= s.cost * (
        1 + rounding))))
    moved = scored & ~first
    lam_n, nu_n = _nielsen(s.lam, s.nu, rho, accept, moved, L.config)
    x_n = L.select(accept | blind, cand, s.x)
    cost_n, normal_n = L.select(accept, (cost_c, normal_c), (s.cost, s.normal))
    stuck = moved & ~accept & (lam_n > L.config.lam_max)
    div = active & (~jnp.isfinite(cost_n) | (first & ~jnp.isfinite(cost_c)))
    stop = active & (small | stuck | div)
    history = None
    if L.anderson is not None:
        # An accepted move is the next column's ΔX (its ΔF comes with the next proposal); a rejection
        # (or the start) clears the history: the next step is the plain one.
        f, d, dX, dF, cols = memory
        took = accept & ~first
        history = AndersonHistory(dX, dF, f, d, jnp.where(took, cols, 0), took)
    return LoopState(s.it + 1, x_n, cost_n, normal_n, lam_n, nu_n, s.done | stop,
                     s.converged | (stop & small & ~div), s.diverged | div,
                     s.steps + (active & ~first).astype(jnp.int32), jnp.where(floor, s_now, jnp.inf), history)


def levenberg_marquardt(evaluate: Callable, solve: Callable, apply: Callable, measure: Callable, x0, *,
                        max_steps: int, tol, lam0: float | None = None, done0=None,
                        evaluate_last: bool = True, start_in_loop: bool = False,
                        select: Callable = _select, anderson: tuple | None = None,
                        config: LMConfig = CONFIG) -> LoopResult:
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
      below ``config.anderson_from``; ``predict(normal, step)`` is the (undamped) model's decrease of Σ‖r‖² for
      any step, ``units(x)`` the step's per-component scale (a pytree like the step, ``measure``'s units).
    - ``done0`` (b): problems to leave at their start (with ``start_in_loop`` never evaluated: their returned
      cost is 0); ``select(mask, a, b)``: the per-problem choice
      between two states (default: the mask broadcast over the trailing axes of each leaf).
    - ``config``: the loop's constants (``LMConfig``); ``lam0`` overrides its starting damping.

    Each problem keeps its own damping (Marquardt's λ·diag is the solver's; λ moves by Nielsen's rule on the
    gain ratio, ``_nielsen``) and stops on the one rule, ``step_small`` — or, at the rounding floor
    (``at_rounding_floor``), once its steps stop shrinking; there a step is taken unless it raises the cost
    beyond rounding. The last, small step is taken (its effect on the cost is rounding).
    A problem stops as diverged when its cost is not finite, as stuck when λ runs away.
    """
    if start_in_loop:   # ``evaluate(cand)`` is then its one call site: the loop's first pass scores x0
        evaluate = jax.jit(evaluate)   # its shapes here and its one call in the loop: one trace
        cost0, normal0 = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(evaluate, x0))
    else:
        cost0, normal0 = evaluate(x0)
    dtype = cost0.dtype
    full = lambda v, t=dtype: jnp.full(cost0.shape, v, t)  # noqa: E731
    bad0 = full(False, bool) if start_in_loop else ~jnp.isfinite(cost0)
    done0 = bad0 if done0 is None else (jnp.asarray(done0) | bad0)
    history, aa = None, None
    if anderson is not None:
        m_aa, predict, units = anderson
        history, unravel = _anderson_history(units, x0, m_aa, dtype)
        aa = (predict, units, unravel)
    state = LoopState(0, x0, cost0, normal0, full(config.lam0 if lam0 is None else lam0), full(2.0), done0,
                      full(False, bool), bad0, full(0, jnp.int32), full(jnp.inf), history)
    L = _Loop(evaluate, solve, apply, measure, select, jnp.asarray(tol, dtype), start_in_loop, evaluate_last, aa,
              config)
    n_passes = max_steps + int(start_in_loop)
    out = jax.lax.while_loop(lambda s: (s.it < n_passes) & ~jnp.all(s.done), lambda s: _body(L, s), state)
    reason = jnp.where(out.converged, 0, jnp.where(out.diverged, 2, 1))
    return LoopResult(out.x, out.cost, out.normal, out.converged, out.steps, reason)


def _pose_block_problem(jac, data, obs_pose, weights, free_pose, n_poses: int, block: int, recentre: Callable,
                        floor_rtol: float):
    """``levenberg_marquardt``'s functions for ``least_squares``' layout: x = (pose, glob, ref)."""
    def evaluate(x):
        ne = normal_equations(jac, *x, data, obs_pose, weights, free_pose, n_poses, block)
        return ne.cost, ne

    def solve(ne, lam):
        step = solve_damped(ne, lam, free_pose, floor_rtol=floor_rtol)
        return step, predicted_decrease(ne, step)

    def apply(x, step):
        pose, glob, ref = x
        return recentre(pose + step[0], glob + step[1], ref)

    def measure(x, step):
        return scaled_step(jnp.concatenate([step[0].reshape(-1), step[1]]),
                           jnp.concatenate([x[0].reshape(-1), x[1]]))

    def step_units(x):   # the units of ``measure``
        return 1.0 / (1.0 + jnp.abs(x[0])), 1.0 / (1.0 + jnp.abs(x[1]))

    return evaluate, solve, apply, measure, step_units


def least_squares(f_obs: Callable, pose0, glob0, ref0, data, obs_pose, *, n_poses: int,
                  recentre: Callable | None = None, weights=None, free_pose=None,
                  max_steps: int = 100, tol: float = 1e-12, lam0: float | None = None,
                  jac: Callable | None = None, block: int = 1, anderson: bool = True,
                  config: LMConfig = CONFIG) -> EngineResult:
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
      the plain steps only. ``config``: the loop's constants (``LMConfig``); ``lam0`` overrides its
      starting damping.
    """
    dtype = glob0.dtype if glob0.size else pose0.dtype
    M = obs_pose.shape[0]
    dp = pose0.shape[-1]
    weights = jnp.ones((M,), dtype) if weights is None else jnp.asarray(weights, dtype)
    free_pose = jnp.broadcast_to(jnp.ones((dp,), bool) if free_pose is None else jnp.asarray(free_pose),
                                 (n_poses, dp))
    evaluate, solve, apply, measure, step_units = _pose_block_problem(
        jac or per_observation_jacobian(f_obs), data, obs_pose, weights, free_pose, n_poses, block,
        recentre or (lambda p, g, r: (p, g, r)), config.damping_floor)
    out = levenberg_marquardt(evaluate, solve, apply, measure, (pose0, glob0, ref0), max_steps=max_steps, tol=tol,
                              lam0=lam0, start_in_loop=True, config=config,
                              anderson=(config.anderson_memory, predicted_decrease, step_units) if anderson else None)
    pose, glob, ref = out.x
    return EngineResult(pose, glob, ref, out.cost, out.converged, out.steps, out.reason)
