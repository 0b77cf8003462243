"""Nonlinear least-squares solvers by name: optimistix and jaxopt behind one call.

``solve_least_squares(fn, x0, args, solver, max_steps, tol)`` minimises
½‖fn(x, args)‖² and returns ``(x, converged, steps, reason)``. Derivatives of
the solution with respect to ``args`` come by implicit differentiation (the
optimum's first-order condition), never by unrolling the iterations.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

SOLVERS = (
    "optimistix.levenberg_marquardt",
    "optimistix.gauss_newton",
    "optimistix.dogleg",
    "jaxopt.levenberg_marquardt",
    "jaxopt.gauss_newton",
)
ALIASES = {"lm": SOLVERS[0], "levenberg_marquardt": SOLVERS[0], "gauss_newton": SOLVERS[1], "gn": SOLVERS[1],
           "dogleg": SOLVERS[2], "jaxopt.lm": SOLVERS[3], "jaxopt.gn": SOLVERS[4]}
REASONS = ("converged", "max_steps reached", "diverged or singular")


def canonical_solver(name: str) -> str:
    full = ALIASES.get(name, name)
    if full not in SOLVERS:
        raise ValueError(f"argument `solver` must be one of {', '.join(SOLVERS)} (or lm, gn, dogleg), got {name!r}.")
    return full


def solve_least_squares(fn, x0, args, solver: str, max_steps: int, tol: float):
    """Returns ``(x, converged, steps, reason_code)``; reason_code indexes ``REASONS``."""
    solver = canonical_solver(solver)
    if solver.startswith("optimistix."):
        import optimistix as optx

        import lineax as lx

        cls = {"levenberg_marquardt": optx.LevenbergMarquardt, "gauss_newton": optx.GaussNewton,
               "dogleg": optx.Dogleg}[solver.split(".", 1)[1]]
        # Normal equations by Cholesky: XLA's CPU QR of the tall (m × p) Jacobian is ~50× slower
        # (measured: 450 ms against ~5 ms for a 1491 × 87 system), and JᵀJ is well conditioned
        # enough in float64 for these problems (the damping keeps it positive definite).
        s = cls(rtol=tol, atol=tol, linear_solver=lx.Normal(lx.Cholesky()))
        sol = optx.least_squares(fn, s, x0, args=args, max_steps=max_steps, throw=False)
        ok = sol.result == optx.RESULTS.successful
        maxed = sol.result == optx.RESULTS.max_steps_reached
        code = jnp.where(ok, 0, jnp.where(maxed, 1, 2))
        return sol.value, ok, sol.stats["num_steps"], code
    import jaxopt

    kind = solver.split(".", 1)[1]
    # jaxopt stops on the gradient norm ‖Jᵀr‖ alone, whose floor at the optimum is set by rounding
    # (∝ ‖J‖·‖r‖): make the tolerance relative to the start's gradient and cost.
    r0 = fn(x0, args)
    g0 = jax.grad(lambda x: 0.5 * jnp.sum(fn(x, args) ** 2))(x0)
    gtol = jax.lax.stop_gradient(tol * 1e3 * (1.0 + jnp.sqrt(jnp.sum(g0 * g0)) + jnp.sum(r0 * r0)))

    def res(x, a):
        return fn(x, a)

    if kind == "levenberg_marquardt":
        # jaxopt stops on the gradient norm ‖Jᵀr‖ (pixel units): scale its tolerance accordingly.
        s = jaxopt.LevenbergMarquardt(residual_fun=res, maxiter=max_steps, tol=gtol, xtol=tol, gtol=gtol,
                                      implicit_diff=True, jit=True)
    else:
        s = jaxopt.GaussNewton(residual_fun=res, maxiter=max_steps, tol=gtol, implicit_diff=True, jit=True)
    x, state = s.run(x0, args)
    steps = state.iter_num
    finite = jnp.all(jnp.isfinite(x))
    ok = (steps < max_steps) & finite
    code = jnp.where(ok, 0, jnp.where(finite, 1, 2))
    return x, ok, steps, code


def default_tol(dtype) -> float:
    return 1e-12 if jnp.dtype(dtype) == jnp.float64 else 1e-6


__all__ = ["SOLVERS", "solve_least_squares", "canonical_solver"]
