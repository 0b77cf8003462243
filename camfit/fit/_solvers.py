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
        return _solve_optimistix(fn, x0, args, solver.split(".", 1)[1], max_steps, tol)
    return _solve_jaxopt(fn, x0, args, solver.split(".", 1)[1], max_steps, tol)


def _solve_optimistix(fn, x0, args, kind: str, max_steps: int, tol: float):
    """optimistix's ``kind`` solver on the dense residual vector; returns as ``solve_least_squares``."""
    import optimistix as optx

    import lineax as lx

    cls = {"levenberg_marquardt": optx.LevenbergMarquardt, "gauss_newton": optx.GaussNewton,
           "dogleg": optx.Dogleg}[kind]
    # Normal equations by Cholesky: XLA's CPU QR of the tall Jacobian is far slower (BENCHMARKS.md, "Why the
    # dense solvers are set up as they are"), and the damping keeps JᵀJ positive definite in float64.
    s = cls(rtol=tol, atol=tol, linear_solver=lx.Normal(lx.Cholesky()))
    if jnp.result_type(x0) != jnp.result_type(float):
        s = _typed_scalars(s)
    sol = optx.least_squares(fn, s, x0, args=args, max_steps=max_steps, throw=False)
    ok = sol.result == optx.RESULTS.successful
    maxed = sol.result == optx.RESULTS.max_steps_reached
    code = jnp.where(ok, 0, jnp.where(maxed, 1, 2))
    return sol.value, ok, sol.stats["num_steps"], code


def _typed_scalars(s):
    """``s`` with its search and descent starting their float scalars in the dtype of y.

    optimistix starts some scalar state (the trust region's step size, the dogleg's Newton norm) as a Python
    float, float64 under x64, which would promote a float32 problem's damped system."""
    import equinox as eqx

    for part in ("search", "descent"):
        obj = getattr(s, part, None)
        if obj is not None:
            typed = _typed_init(type(obj))(**{f: getattr(obj, f) for f in obj.__dataclass_fields__})
            s = eqx.tree_at(lambda t, part=part: getattr(t, part), s, typed)
    return s


def _solve_jaxopt(fn, x0, args, kind: str, max_steps: int, tol: float):
    """jaxopt's ``kind`` solver, stopped by camfit's step test and differentiated by LU; returns as
    ``solve_least_squares``.

    jaxopt's own stopping rules miss optima (its gradient test sits below the rounding floor, its step test
    never holds at x = 0), so ``_jaxopt_run`` loops on ``step_small``: BENCHMARKS.md, "Why the dense solvers
    are set up as they are". Every setting is a Python number, since a traced one leaks out of the implicit rule.
    """
    import jaxopt
    from jaxopt.linear_solve import solve_lu

    if kind == "levenberg_marquardt":
        s = jaxopt.LevenbergMarquardt(residual_fun=fn, maxiter=max_steps, xtol=tol, solver="cholesky",
                                      materialize_jac=True, jit=True)
    else:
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
