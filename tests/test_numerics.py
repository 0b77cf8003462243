"""camfit.numerics, the one home of the fits' formulas: each checked against numpy/scipy's dense answer."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

from camfit import numerics
from camfit.calib._reweight import combined_errors, reweighted_fit
from camfit.numerics import _engine


def _arrow(rng, P=4, dp=6, G=5, rows=40):
    """Random block normal equations of a bundle-adjustment-shaped J, and the dense J, r they come from."""
    J = np.zeros((P * rows, P * dp + G))
    for k in range(P):
        J[k * rows:(k + 1) * rows, k * dp:(k + 1) * dp] = rng.normal(size=(rows, dp))
        J[k * rows:(k + 1) * rows, P * dp:] = rng.normal(size=(rows, G))
    J *= rng.uniform(0.1, 100.0, size=J.shape[1])      # columns of very different scales
    r = rng.normal(size=P * rows)
    N, b = J.T @ J, J.T @ r
    n = P * dp
    U = np.stack([N[k * dp:(k + 1) * dp, k * dp:(k + 1) * dp] for k in range(P)])
    W = np.stack([N[k * dp:(k + 1) * dp, n:] for k in range(P)])
    ne = numerics.NormalEquations(jnp.asarray(U), jnp.asarray(W), jnp.asarray(N[n:, n:]),
                                  jnp.asarray(b[:n].reshape(P, dp)), jnp.asarray(b[n:]), jnp.asarray(r @ r))
    return ne, N, b


def test_damped_block_solve_equals_the_dense_solve():
    """solve_damped's Schur-complement step equals numpy's dense solve of (JᵀJ + λ·(D + floor)) δ = −Jᵀr, with
    Marquardt's D = diag(JᵀJ) and the floor DAMPING_FLOOR of its largest entry; a fixed pose column's step is 0
    and the others solve the system without it."""
    ne, N, b = _arrow(np.random.default_rng(0))
    P, dp = ne.bp.shape
    for lam in (1e-5, 0.3, 1e3):
        d = np.diag(N)
        A = N + np.diag(lam * (d + numerics.CONFIG.damping_floor * d.max()))
        want = np.linalg.solve(A, -b)
        dpose, dg = numerics.solve_damped(ne, lam, jnp.ones((P, dp), bool))
        got = np.concatenate([np.asarray(dpose).ravel(), np.asarray(dg)])
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * np.max(np.abs(want)))
    free = np.ones((P, dp), bool)
    free[1, 2] = False
    # ``normal_equations`` zeroes a fixed column's rows of J: its row and column of JᵀJ are 0.
    U = ne.U.at[1, 2, :].set(0.0).at[1, :, 2].set(0.0)
    ne0 = ne._replace(U=U, W=ne.W.at[1, 2, :].set(0.0), bp=ne.bp.at[1, 2].set(0.0))
    dpose, dg = numerics.solve_damped(ne0, 0.3, jnp.asarray(free))
    keep = free.ravel().tolist() + [True] * len(ne.bg)
    Nk = N[np.ix_(keep, keep)]
    d = np.diag(Nk)
    A = Nk + np.diag(0.3 * (d + numerics.CONFIG.damping_floor * d.max()))
    want = np.linalg.solve(A, -b[keep])
    got = np.concatenate([np.asarray(dpose).ravel(), np.asarray(dg)])
    assert got[1 * dp + 2] == 0.0
    np.testing.assert_allclose(got[keep], want, rtol=1e-9, atol=1e-12 * np.max(np.abs(want)))


def test_predicted_decrease_is_the_dense_quadratic_model():
    """predicted_decrease(δ) = −2δᵀJᵀr − δᵀJᵀJδ, computed densely, for any step; for the damped step it is also
    the damped model's own δᵀ(−Jᵀr) + λδᵀDδ."""
    rng = np.random.default_rng(1)
    ne, N, b = _arrow(rng)
    P, dp = ne.bp.shape
    step = (jnp.asarray(rng.normal(size=(P, dp))), jnp.asarray(rng.normal(size=len(ne.bg))))
    x = np.concatenate([np.asarray(step[0]).ravel(), np.asarray(step[1])])
    np.testing.assert_allclose(float(numerics.predicted_decrease(ne, step)), -2 * x @ b - x @ N @ x, rtol=1e-11)
    lam = 0.7
    dpose, dg = numerics.solve_damped(ne, lam, jnp.ones((P, dp), bool))
    x = np.concatenate([np.asarray(dpose).ravel(), np.asarray(dg)])
    D = np.diag(N) + numerics.CONFIG.damping_floor * np.diag(N).max()
    np.testing.assert_allclose(float(numerics.predicted_decrease(ne, (dpose, dg))), -x @ b + lam * x @ (D * x),
                               rtol=1e-8)


def test_schur_complement_is_the_inverse_of_the_shared_block():
    """S = V − Σ WᵀU⁻¹W (schur_complement with block_solve) is the inverse of (JᵀJ)⁻¹'s shared block
    (numpy's dense inverse), the covariance the calibrations report."""
    ne, N, _ = _arrow(np.random.default_rng(2))
    S = numerics.schur_complement(ne.V, ne.W, numerics.block_solve(ne.U, ne.W))
    G = ne.V.shape[0]
    np.testing.assert_allclose(np.linalg.inv(np.asarray(S)), np.linalg.inv(N)[-G:, -G:], rtol=1e-8)
    inv = np.asarray(numerics.arrow_inverse(jnp.asarray(N), ne.U.shape[0]))
    np.testing.assert_allclose(inv, np.linalg.inv(N), rtol=1e-7, atol=1e-10 * np.max(np.abs(inv)))


def test_small_damped_solve_and_decrease_per_problem_of_a_batch():
    """solve_damped_small (batch-last, unrolled LDLᵀ) equals scipy's dense solve of each problem's damped
    system, the floor taken per problem (a problem's step does not depend on the others of its batch), and
    model_decrease of its terms is the dense quadratic model."""
    rng = np.random.default_rng(3)
    B, n = 5, 6
    Js = rng.normal(size=(B, 30, n)) * np.logspace(-1, 3, B)[:, None, None]
    H = np.einsum("bri,brj->bij", Js, Js)
    g = rng.normal(size=(B, n))
    lam = np.array([1e-5, 1e-2, 1.0, 10.0, 1e4])
    got = np.asarray(numerics.solve_damped_small(jnp.asarray(np.moveaxis(H, 0, -1)), jnp.asarray(g.T),
                                                 jnp.asarray(lam))).T
    for k in range(B):
        d = np.diag(H[k])
        A = H[k] + np.diag(lam[k] * (d + numerics.CONFIG.damping_floor * d.max()))
        want = scipy.linalg.solve(A, -g[k], assume_a="pos")
        np.testing.assert_allclose(got[k], want, rtol=1e-9)
        dec = float(numerics.model_decrease(got[k] @ g[k], got[k] @ H[k] @ got[k]))
        np.testing.assert_allclose(dec, -2 * got[k] @ g[k] - got[k] @ H[k] @ got[k], rtol=1e-12)


def test_planarity_against_numpys_svd_and_the_named_thresholds():
    """planarity's ratios equal s₂/s₁, s₃/s₁ of numpy's SVD of the centred points; a board (z = 0), a board
    with corners measured to 1e-8, a cube's corners and a line are told apart by the named thresholds."""
    rng = np.random.default_rng(4)
    board = np.concatenate([rng.uniform(-1, 1, (40, 2)), np.zeros((40, 1))], 1)
    R = scipy.linalg.expm(np.cross(np.eye(3), rng.normal(size=3)))
    board = board @ R.T + [0.3, -2.0, 5.0]                               # a plane in general position
    measured = board + 1e-8 * rng.normal(size=board.shape)
    cube = rng.uniform(-1, 1, (40, 3))
    line = np.outer(rng.uniform(-1, 1, 40), [1.0, 2.0, -0.5]) + [1.0, 0.0, 0.0]
    for pts in (board, measured, cube, line):
        s = np.linalg.svd(pts - pts.mean(0), compute_uv=False)
        np.testing.assert_allclose(numerics.planarity(pts), (s[1] / s[0], s[2] / s[0]), rtol=1e-9, atol=1e-15)
    stack = numerics.planarity(np.stack([board, cube]))
    np.testing.assert_allclose(stack[1], [numerics.planarity(board)[1], numerics.planarity(cube)[1]])
    lin, pl = numerics.planarity(board)
    assert pl < numerics.PLANAR_RTOL and lin > numerics.COLLINEAR_RTOL
    lin, pl = numerics.planarity(measured)
    assert numerics.PLANAR_RTOL < pl < numerics.BOARD_PLANAR_RTOL          # a board, but not exactly planar
    lin, pl = numerics.planarity(cube)
    assert pl > numerics.NEAR_PLANAR
    assert numerics.planarity(line)[0] < numerics.COLLINEAR_RTOL


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_robust_factor_and_irls_weight_are_rho_and_its_derivative(loss):
    """robust_factor² · s = ρ(s) (1 at s = 0, with a finite gradient there), and irls_weights(e) = ρ'(e²)
    (jax.grad of robust_rho); l2 is ρ(s) = s, weight 1."""
    c = 0.7
    s = jnp.asarray([1e-6, 0.01, 0.3, 0.49, 0.5, 2.0, 40.0])
    rho = numerics.robust_rho(s, loss, c)
    np.testing.assert_allclose(np.asarray(numerics.robust_factor(s, loss, c) ** 2 * s), np.asarray(rho), rtol=1e-12)
    assert float(numerics.robust_factor(jnp.asarray(0.0), loss, c)) == 1.0
    assert np.isfinite(float(jax.grad(lambda x: numerics.robust_factor(x, loss, c))(0.0)))
    drho = np.asarray(jax.vmap(jax.grad(lambda x: numerics.robust_rho(x, loss, c)))(s))
    w = numerics.irls_weights(np.sqrt(np.asarray(s)), loss, c)
    assert isinstance(w, np.ndarray)
    np.testing.assert_allclose(w, drho, rtol=1e-10)
    assert numerics.irls_weights(np.array([np.nan]), loss, c)[0] == 0.0
    np.testing.assert_array_equal(numerics.irls_weights(np.array([0.5, 9.0]), "l2", c), [1.0, 1.0])


def test_reweighted_fit_reaches_the_robust_optimum():
    """reweighted_fit on a location problem with outliers (the weighted mean as the fit) ends at the minimum
    of Σρ(e²) that scipy finds directly, and l2 is the plain fit alone."""
    rng = np.random.default_rng(5)
    x = np.concatenate([rng.normal(0.0, 0.3, 60), [8.0, 9.5, 12.0]])

    def once(w):
        return float(np.mean(x)) if w is None else float(np.sum(w * x) / np.sum(w))

    def errors(mu):
        return np.abs(x - mu)

    out = reweighted_fit(once, errors, "huber", 0.5, max_rounds=200, tol=1e-12)
    want = scipy.optimize.minimize_scalar(
        lambda mu: float(np.sum(numerics.robust_rho(jnp.asarray((x - mu) ** 2), "huber", 0.5))),
        bracket=(-1.0, 1.0), tol=1e-12).x
    assert abs(out.result - want) < 1e-8 and 1 < out.rounds < 200 and out.weights.shape == x.shape
    plain = reweighted_fit(once, errors, "l2", 0.5)
    assert plain.result == np.mean(x) and plain.rounds == 0 and plain.weights is None
    r = {"left": np.array([[[3.0, 4.0]]]), "right": np.array([[[0.0, 0.0]]])}
    np.testing.assert_allclose(combined_errors(r), [[np.sqrt(12.5)]])


def test_lm_config_holds_the_loops_constants_and_is_used():
    """LMConfig's defaults are the values camfit's fits ran with before they had names, and the loop reads
    them: a configuration whose λ cap is below the start stops a rejected problem as stuck at once."""
    cfg = numerics.LMConfig()
    assert (cfg.lam0, cfg.lam_min, cfg.lam_max, cfg.damping_floor) == (1e-5, 1e-15, 1e16, 1e-12)
    assert (cfg.floor_ulps, cfg.rise_ulps) == (64, 4096)
    assert (cfg.anderson_memory, cfg.anderson_from, cfg.anderson_gamma_max, cfg.anderson_ridge) == (3, 1e-3, 1e3,
                                                                                                    1e-12)

    # Rosenbrock's residuals: the first step from (−1.2, 1) is rejected at λ = lam0 = 1e-5.
    def evaluate(x):
        r = jnp.stack([10 * (x[1] - x[0] ** 2), 1 - x[0]])
        J = jnp.array([[-20 * x[0], 10.0], [-1.0, 0.0]])
        return r @ r, (J.T @ J, J.T @ r)

    def solve(normal, lam):
        H, g = normal
        step = jnp.linalg.solve(H + lam * jnp.diag(jnp.diag(H)), -g)
        return step, -2 * step @ g - step @ H @ step

    def run(config):
        return _engine.levenberg_marquardt(evaluate, solve, lambda x, st: x + st,
                                           lambda x, st: numerics.scaled_step(st, x), jnp.array([-1.2, 1.0]),
                                           max_steps=200, tol=1e-12, config=config)

    out = run(cfg)
    assert bool(out.converged)
    np.testing.assert_allclose(np.asarray(out.x), [1.0, 1.0], atol=1e-8)
    stuck = run(cfg._replace(lam_max=1e-6))
    assert not bool(stuck.converged) and int(stuck.reason) == 1 and int(stuck.steps) < int(out.steps)


def test_scaled_inverse_and_covariance_against_numpy():
    """scaled_inverse is numpy's inverse of a full-rank JᵀJ (columns of very different scales) and, where two
    columns are equal, gives those two (only) a large share of the null direction; scaled_covariance is
    σ²·(JᵀJ)⁻¹ at full rank and numpy's column-scaled pseudo-inverse otherwise."""
    rng = np.random.default_rng(6)
    J = rng.normal(size=(50, 5)) * [500.0, 1.0, 0.1, 3.0, 1e-3]
    N = J.T @ J
    Sinv, share = numerics.scaled_inverse(jnp.asarray(N))
    np.testing.assert_allclose(np.asarray(Sinv), np.linalg.inv(N), rtol=1e-9)
    assert float(jnp.max(share)) == 0.0
    np.testing.assert_allclose(numerics.scaled_covariance(N, 2.5), 2.5 * np.linalg.inv(N), rtol=1e-9)
    J[:, 3] = J[:, 1]
    N = J.T @ J
    _, share = numerics.scaled_inverse(jnp.asarray(N))
    assert np.all(np.asarray(share)[[1, 3]] > 0.4) and np.all(np.asarray(share)[[0, 2, 4]] < 1e-12)
    cs = np.sqrt(np.diag(N))
    want = 2.5 * np.linalg.pinv(N / np.outer(cs, cs), rcond=1e-12) / np.outer(cs, cs)
    np.testing.assert_allclose(numerics.scaled_covariance(N, 2.5), want, rtol=1e-8, atol=1e-12 * np.abs(want).max())


def test_arrow_inverse_blocks_and_covariance_against_the_dense_inverse():
    """arrow_inverse_blocks' (U_k⁻¹, U_k⁻¹W_k, S⁻¹) are the blocks of numpy's N⁻¹ (S⁻¹ its shared block);
    reduced_sensitivity and arrow_covariance give G N⁻¹ Gᵀ (and its shared share) of a dense G; a G whose
    columns do not match is refused by name."""
    ne, N, _ = _arrow(np.random.default_rng(7), P=3, dp=6, G=4, rows=20)
    P, dp, G = 3, 6, 4
    n = P * dp
    inv = np.linalg.inv(N)
    Ui, Z, Si = numerics.arrow_inverse_blocks(ne)
    U = np.asarray(ne.U)
    np.testing.assert_allclose(np.asarray(Ui), np.linalg.inv(U), rtol=1e-9)
    np.testing.assert_allclose(np.asarray(Z), np.linalg.solve(U, np.asarray(ne.W)), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(Si), inv[n:, n:], rtol=1e-9)
    Gs = np.random.default_rng(8).normal(size=(5, 2, n + G))
    want = np.einsum("mip,pq,mjq->mij", Gs, inv, Gs)
    got = np.asarray(numerics.arrow_covariance(jnp.asarray(Gs), (Ui, Z, Si)))
    np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-12 * np.abs(want).max())
    # H S⁻¹ Hᵀ, H = G_g − Σ G_k Z_k: the covariance of G's outputs were the poses known (their Schur share).
    H = numerics.reduced_sensitivity(jnp.asarray(Gs[..., :n].reshape(5, 2, P, dp)), jnp.asarray(Gs[..., n:]), Z)
    Hd = Gs[..., n:] - Gs[..., :n] @ np.linalg.solve(N[:n, :n], N[:n, n:])
    np.testing.assert_allclose(np.asarray(H), Hd, rtol=1e-9, atol=1e-12 * np.abs(Hd).max())
    with pytest.raises(ValueError, match="argument `G`"):
        numerics.arrow_covariance(jnp.zeros((2, n + G + 1)), (Ui, Z, Si))


def test_propagate_covariance_and_rank_update_against_numpy():
    """propagate_covariance is the dense G C Gᵀ; rank_update of C = σ²(JᵀJ)⁻¹ by rows Jₕ is numpy's
    σ²(JᵀJ + JₕᵀJₕ)⁻¹ formed anew; rows of the wrong width are refused by name."""
    rng = np.random.default_rng(9)
    J, Jh, Gs, s2 = rng.normal(size=(30, 5)), rng.normal(size=(2, 5)), rng.normal(size=(4, 2, 5)), 0.7
    C = s2 * np.linalg.inv(J.T @ J)
    np.testing.assert_allclose(np.asarray(numerics.propagate_covariance(jnp.asarray(Gs), jnp.asarray(C))),
                               np.einsum("mip,pq,mjq->mij", Gs, C, Gs), rtol=1e-12)
    want = s2 * np.linalg.inv(J.T @ J + Jh.T @ Jh)
    np.testing.assert_allclose(np.asarray(numerics.rank_update(jnp.asarray(C), jnp.asarray(Jh), s2)), want,
                               rtol=1e-9, atol=1e-12 * np.abs(want).max())
    with pytest.raises(ValueError, match="argument `Jh`"):
        numerics.rank_update(jnp.asarray(C), jnp.zeros((2, 4)), s2)
