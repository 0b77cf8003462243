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


@pytest.mark.parametrize("solver", ["jaxopt.levenberg_marquardt", "jaxopt.gauss_newton"])
def test_jaxopt_implicit_gradient_matches_optimistix(solver):
    """d(fitted θ·w)/d(pixels) through jaxopt's implicit differentiation against optimistix LM's
    (jaxopt GN raised UnexpectedTracerError here before session 2)."""
    import jax
    import jax.numpy as jnp

    from camfit.fit._fit import given_values
    from camfit.fit._model import build_layout

    # Stereo, 12 points, shared frustum and IPD (11 unknowns): conditioned badly enough that CG on
    # the normal equations (jaxopt's default implicit solve) is a few % off.
    obs, pts, _ = make_scene(np.random.default_rng(2), stereo=True, n_points=12, noise=0.5)
    prob, model = camfit.make_problem(pts, obs, (W, H)), camfit.FitModel()
    lay = build_layout(prob.structure, model)
    vals, gmask = given_values(lay, prob.structure, model)
    w = jnp.asarray(np.random.default_rng(1).normal(size=lay.size))

    def grad_for(solver):
        def out(pix):
            th, *_ = camfit.fit_arrays(jnp.asarray(prob.points), pix, None, None, jnp.asarray(vals),
                                       structure=prob.structure, model=model, solver=solver,
                                       given_mask=tuple(gmask.tolist()))
            return jnp.sum(th * w)

        return np.asarray(jax.jit(jax.grad(out))(jnp.asarray(prob.pixels)))

    ref = _optimistix_gradient(grad_for)
    got = grad_for(solver)
    assert np.max(np.abs(ref)) > 1e-6   # the fit does depend on the pixels
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-6 * np.max(np.abs(ref)))


_REF = {}


def _optimistix_gradient(grad_for):
    """The reference gradient, computed once for both parametrisations (the problem is fixed)."""
    if "ref" not in _REF:
        _REF["ref"] = grad_for("optimistix.levenberg_marquardt")
    return _REF["ref"]
