"""Nonlinear least-squares solvers by name: camfit's engine (the default, ``camfit/numerics/_engine.py``), and optimistix and
jaxopt on the dense residual vector behind one call.

``solve_least_squares(fn, x0, args, solver, max_steps, tol)`` minimises
½‖fn(x, args)‖² and returns ``(x, converged, steps, reason)``. Derivatives of
the solution with respect to ``args`` come by implicit differentiation (the
optimum's first-order condition), never by unrolling the iterations.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from ..numerics import REASONS, step_small  # noqa: F401 - REASONS: the engine's, re-exported for the reports

SOLVERS = (
    "camfit.levenberg_marquardt",
    "optimistix.levenberg_marquardt",
    "optimistix.gauss_newton",
    "optimistix.dogleg",
    "jaxopt.levenberg_marquardt",
    "jaxopt.gauss_newton",
)
DEFAULT_SOLVER = SOLVERS[0]   # camfit's own engine (numerics/_engine.py); the others run on the dense residual vector
ALIASES = {"lm": DEFAULT_SOLVER, "camfit": DEFAULT_SOLVER, "levenberg_marquardt": DEFAULT_SOLVER,
           "optimistix.lm": SOLVERS[1], "gauss_newton": SOLVERS[2], "gn": SOLVERS[2], "dogleg": SOLVERS[3],
           "jaxopt.lm": SOLVERS[4], "jaxopt.gn": SOLVERS[5]}


def canonical_solver(name: str) -> str:
    full = ALIASES.get(name, name)
    if full not in SOLVERS:
        raise ValueError(f"argument `solver` must be one of {', '.join(SOLVERS)} (or lm, gn, dogleg), got {name!r}.")
    return full


def solve_least_squares(fn, x0, args, solver: str, max_steps: int, tol: float):
    """Returns ``(x, converged, steps, reason_code)``; reason_code indexes ``REASONS``."""
    solver = canonical_solver(solver)
    if solver == DEFAULT_SOLVER:
        raise ValueError("camfit's own engine works on observation blocks, not on a dense residual function: "
                         "call camfit.fit (or fit_arrays) with solver='camfit.levenberg_marquardt'.")
    if solver.startswith("optimistix."):
        import optimistix as optx

        import lineax as lx

        cls = {"levenberg_marquardt": optx.LevenbergMarquardt, "gauss_newton": optx.GaussNewton,
               "dogleg": optx.Dogleg}[solver.split(".", 1)[1]]
        # Normal equations by Cholesky: XLA's CPU QR of the tall (m × p) Jacobian is ~50× slower
        # (measured: 450 ms against ~5 ms for a 1491 × 87 system), and JᵀJ is well conditioned
        # enough in float64 for these problems (the damping keeps it positive definite).
        s = cls(rtol=tol, atol=tol, linear_solver=lx.Normal(lx.Cholesky()))
        if jnp.result_type(x0) != jnp.result_type(float):
            # optimistix starts some scalar state (the trust region's step size, the dogleg's Newton
            # norm) as jnp.array(0.0 or 1.0): float64 when x64 is on, which then promotes a float32
            # problem's damped system ("structures do not match"). Start them in the dtype of y.
            import equinox as eqx

            for part in ("search", "descent"):
                obj = getattr(s, part, None)
                if obj is not None:
                    typed = _typed_init(type(obj))(**{f: getattr(obj, f) for f in obj.__dataclass_fields__})
                    s = eqx.tree_at(lambda t, part=part: getattr(t, part), s, typed)
        sol = optx.least_squares(fn, s, x0, args=args, max_steps=max_steps, throw=False)
        ok = sol.result == optx.RESULTS.successful
        maxed = sol.result == optx.RESULTS.max_steps_reached
        code = jnp.where(ok, 0, jnp.where(maxed, 1, 2))
        return sol.value, ok, sol.stats["num_steps"], code
    import jaxopt
    from jaxopt.linear_solve import solve_lu

    kind = solver.split(".", 1)[1]
    if kind == "levenberg_marquardt":
        # Why jaxopt's own stopping rules are not used: its default "grad-l2-norm" stops on
        # ‖Jᵀr‖ ≤ `tol` alone (`xtol`/`gtol` are ignored), and at the optimum ‖Jᵀr‖ cannot go below
        # its rounding floor ≈ eps·‖JᵀJ‖·‖x‖, which is above a fixed gradient tolerance on noisy
        # multi-view fits (measured, free-stereo board fit: floor ~2e-6, the threshold camfit used
        # 5e-7; optimistix's optimum has ‖Jᵀr‖ = 2e-6…2e-5 there). The loop then ran to maxiter with
        # the damping pinned at jaxopt's 2^32 cap: "not converged", though at the optimum. Its
        # "madsen-nielsen" rule tests ‖δ‖ ≤ xtol·(‖x‖ − xtol), relative only: it never holds when
        # the optimum is x = 0 (measured: a noise-free pose at the world origin ran to maxiter).
        # So the loop stops on the optimistix branch's step test (``step_small``, the one stopping rule, in
        # numerics/_engine.py): ``_jaxopt_run`` drives jaxopt's public ``init_state``/``update`` in its own loop (no
        # private method of jaxopt is overridden) and differentiates it with jaxopt's public ``custom_root``.
        # Steps come from the materialised JᵀJ + µI by Cholesky (as the optimistix branch), not
        # from jaxopt's default matrix-free CG (inexact; measured: a first, compiling free-stereo
        # board fit took 34 s with it against 17 s).
        # The implicit derivative's linear system (the Hessian of ½‖r‖² at the optimum) is solved
        # by LU, not by jaxopt's default CG on the normal equations (condition number squared,
        # relative tolerance 1e-5), which gave derivatives 2.5 % off on a 12-point stereo fit.
        # Every setting is a Python number: a traced one, stored on the solver, leaks out of the
        # implicit-differentiation rule (UnexpectedTracerError under jax.grad).
        s = jaxopt.LevenbergMarquardt(residual_fun=fn, maxiter=max_steps, xtol=tol, solver="cholesky",
                                      materialize_jac=True, jit=True)
    else:
        # The same stopping rule and implicit solve as the LM branch above (jaxopt's gradient-norm
        # test sat below its rounding floor, and a tolerance traced from x0 leaked out of the
        # implicit-differentiation rule: UnexpectedTracerError under jax.grad).
        s = jaxopt.GaussNewton(residual_fun=fn, maxiter=max_steps, tol=tol, jit=True)
    x, state = _jaxopt_run(s, x0, args, max_steps, tol, solve_lu)
    stopped = step_small(state.delta, x, tol)   # the loop's own test, re-evaluated at the end
    steps = state.iter_num
    finite = jnp.all(jnp.isfinite(x))
    ok = stopped & finite
    code = jnp.where(ok, 0, jnp.where(finite, 1, 2))
    return x, ok, steps, code


def _jaxopt_run(s, x0, args, max_steps: int, tol: float, solve):
    """jaxopt's own iterations (its public ``init_state`` and ``update``) in a loop stopped by ``step_small``,
    differentiated implicitly by ``jaxopt.implicit_diff.custom_root`` on the solver's ``optimality_fun``
    (∇½‖r‖²) with the linear solve ``solve``. The first step is taken before the test, as jaxopt's ``run``
    does (GaussNewton's initial state holds the start point as its ``delta``). Returns (x, state)."""
    from jaxopt.implicit_diff import custom_root

    def run(x_init, a):
        state = s.init_state(x_init, a)
        x, state = s.update(x_init, state, a)

        def cond(carry):
            x, state = carry
            return (state.iter_num < max_steps) & ~step_small(state.delta, x, tol)

        def body(carry):
            return tuple(s.update(*carry, a))

        return jax.lax.while_loop(cond, body, (x, state))

    return custom_root(s.optimality_fun, has_aux=True, solve=solve)(run)(x0, args)


@functools.cache
def _typed_init(base):
    """``base`` (an optimistix search or descent) whose ``init`` gives its float scalars the dtype of y."""

    class Typed(base):
        def init(self, y, f_info_struct):
            st = super().init(y, f_info_struct)
            dtype = jnp.result_type(*jax.tree_util.tree_leaves(y))

            def cast(a):
                if isinstance(a, jax.Array) and a.ndim == 0 and jnp.issubdtype(a.dtype, jnp.floating):
                    return a.astype(dtype)
                return a

            return jax.tree_util.tree_map(cast, st)

    Typed.__name__ = Typed.__qualname__ = f"Typed{base.__name__}"
    return Typed


def default_tol(dtype) -> float:
    return 1e-12 if jnp.dtype(dtype) == jnp.float64 else 1e-6


__all__ = ["SOLVERS", "solve_least_squares", "canonical_solver"]
