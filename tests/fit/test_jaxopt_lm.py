"""jaxopt's Levenberg–Marquardt behind camfit.fit: it stops "converged" and at optimistix LM's optimum.

Before the fix in camfit/_solvers.py these fits ran to max_steps ("not converged") although they
sat at the optimum: jaxopt's default stopping rule, ‖Jᵀr‖ ≤ tol, asked for a gradient below its
rounding floor. The reference here is another library's solver (optimistix LM) on the same problem.
"""

import numpy as np
import pytest

import camfit
from fit_scenes import H, W, board_sequence, make_scene


def stereo_problem():
    """A board in 4 views by both eyes of a headset, 0.5 px noise: both eyes' frusta, the free
    right-from-left transform and the poses (38 unknowns)."""
    obs, pts, _ = board_sequence(np.random.default_rng(0), n_views=4, stereo=True, noise=0.5, per_eye=True)
    return camfit.make_problem(pts, obs, (W, H)), camfit.FitModel(stereo="free", frustum="per_eye")


def test_jaxopt_lm_converges_to_the_optimistix_optimum():
    # (The pose-only problem was a second case here, 17 s of the suite; jaxopt LM's convergence at the
    # optimum is also checked on the stereo IPD model in test_fit.py::test_every_solver_reaches_the_engines_optimum.)
    prob, model = stereo_problem()
    ref = camfit.fit(prob, model, solver="optimistix.levenberg_marquardt", restarts=False)
    res = camfit.fit(prob, model, solver="jaxopt.levenberg_marquardt", restarts=False)
    assert ref.converged
    assert res.converged and res.reason == "converged", (res.reason, res.iterations)
    rel = np.max(np.abs(res.theta - ref.theta)) / np.max(np.abs(ref.theta))
    assert rel < 1e-8, rel
    assert abs(res.cost - ref.cost) <= 1e-10 * ref.cost


@pytest.mark.parametrize("solver", ["optimistix.levenberg_marquardt", "jaxopt.levenberg_marquardt",
                                    "jaxopt.gauss_newton"])
def test_every_solvers_implicit_gradient_is_the_engines(solver):
    """d(fitted θ·w)/d(pixels) through a library solver's fit against the engine's (which
    test_fit.py::test_implicit_derivatives_match_finite_differences checks against central differences):
    every solver's optimum is differentiated by the one rule at its own optimum. jaxopt GN's in forward mode
    (``jax.jacfwd``; the rule is a ``custom_jvp``, so forward mode works whatever the solver: through jaxopt's
    own ``custom_vjp`` it raised), the others' in reverse mode."""
    import jax
    import jax.numpy as jnp

    # Stereo, 12 points, shared frustum and IPD (11 unknowns): conditioned badly enough that CG on
    # the normal equations (jaxopt's default implicit solve) was a few % off.
    obs, pts, _ = make_scene(np.random.default_rng(2), stereo=True, n_points=12, noise=0.5)
    prob, model = camfit.make_problem(pts, obs, (W, H)), camfit.FitModel()
    w = {"ipd": 1.0, "x": -0.4, "tan_up": 0.3}

    def grad_for(solver):
        derivative = jax.jacfwd if solver == "jaxopt.gauss_newton" else jax.grad

        def out(pix):
            p = camfit.fit_params(prob, model, pixels=pix, solver=solver)
            return (w["ipd"] * p["ipd"] + w["x"] * p["rig_poses"]["position"][0, 0]
                    + w["tan_up"] * p["frustum"]["shared"]["tan_up"])

        return np.asarray(jax.jit(derivative(out))(jnp.asarray(prob.pixels)))

    ref = _engine_gradient(grad_for)
    got = grad_for(solver)
    assert np.max(np.abs(ref)) > 1e-6   # the fit does depend on the pixels
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-6 * np.max(np.abs(ref)))


_REF = {}


def _engine_gradient(grad_for):
    """The reference gradient, computed once for every solver (the problem is fixed)."""
    if "ref" not in _REF:
        _REF["ref"] = grad_for("camfit.levenberg_marquardt")
    return _REF["ref"]


@pytest.mark.parametrize("solver", ["optimistix.levenberg_marquardt", "optimistix.gauss_newton",
                                    "jaxopt.levenberg_marquardt", "jaxopt.gauss_newton"])
def test_solve_least_squares_implicit_derivative_is_the_analytic_one(solver):
    """``solve_least_squares`` differentiated through the library's own implicit rule (jaxopt's
    ``custom_root``, optimistix's ``ImplicitAdjoint``): for r(x) = A·x − b·s the optimum is
    x* = s·(AᵀA)⁻¹Aᵀb, so dx*/ds = (AᵀA)⁻¹Aᵀb (and jaxopt GN raised UnexpectedTracerError here once)."""
    import jax
    import jax.numpy as jnp

    from camfit.fit._solvers import solve_least_squares

    rng = np.random.default_rng(0)
    A, b = jnp.asarray(rng.normal(size=(9, 3))), jnp.asarray(rng.normal(size=9))

    def opt(s):
        x, ok, _, _ = solve_least_squares(lambda x, a: A @ x - b * a, jnp.zeros(3), s, solver, 50, 1e-12)
        return x, ok

    x, ok = jax.jit(opt)(2.0)
    dx = jax.jit(jax.jacrev(lambda s: opt(s)[0]))(2.0)   # reverse mode: jaxopt's rule is a custom_vjp
    exact = np.linalg.lstsq(np.asarray(A), np.asarray(b), rcond=None)[0]
    assert bool(ok)
    np.testing.assert_allclose(np.asarray(x), 2.0 * exact, rtol=1e-9)
    np.testing.assert_allclose(np.asarray(dx), exact, rtol=1e-9)
