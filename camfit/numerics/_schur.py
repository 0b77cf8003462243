"""The damped normal equations of a bundle adjustment, solved once for every fit: Marquardt's damping, the Schur
complement over the pose blocks, the damped step and the decrease of the cost its quadratic model predicts.

Layout (``NormalEquations``): the JᵀJ of a residual whose rows each touch one pose block k (``dp`` numbers)
and a shared block (``G`` numbers) is the arrow matrix

    [[U, W], [Wᵀ, V]],  U = blockdiag(U_k) (P, dp, dp),  W (P, dp, G),  V (G, G),

and Jᵀr = [bp (P, dp); bg (G,)]. The damped system (JᵀJ + λ·D) δ = −Jᵀr with Marquardt's D = diag(JᵀJ) (plus
a floor, ``marquardt_diagonal``) is solved by eliminating the pose blocks: with the Schur complement
S = V − Σ_k W_kᵀ U_k⁻¹ W_k (``schur_complement``), S δg = −bg + Σ_k W_kᵀ U_k⁻¹ bp_k, then
δp_k = −U_k⁻¹ (bp_k + W_k δg). The covariance of the shared block is S⁻¹ of the undamped matrix (the poses
eliminated), which ``schur_complement`` gives the calibrations' reports too.

A fit whose layout differs (the joint stereo calibration's views as the pose blocks, its intrinsics as the
shared block) adapts its blocks to this one at its call site; a batch of small problems with no shared block
(the batched pose fit, batch-last) uses ``solve_damped_small``, the same damping by an unrolled LDLᵀ.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

DAMPING_FLOOR = 1e-12   # the damping's floor, relative to the largest diagonal entry (``marquardt_diagonal``)


class NormalEquations(NamedTuple):
    """The block normal equations JᵀJ = [[U, W], [Wᵀ, V]], Jᵀr = [bp; bg] and the cost Σ‖r‖² (module docstring)."""

    U: Float[Array, "P dp dp"]
    W: Float[Array, "P dp G"]
    V: Float[Array, "G G"]
    bp: Float[Array, "P dp"]
    bg: Float[Array, " G"]
    cost: Float[Array, ""]


def marquardt_diagonal(d, lam, floor):
    """The damping added to the diagonal ``d`` of JᵀJ: λ·(d + floor). Marquardt's scaling makes the step
    independent of the parameters' units; the floor (``DAMPING_FLOOR`` of the largest entry) keeps a column
    the data hardly see solvable."""
    return lam * (d + floor)


def damping_floor(*diagonals, rtol: float = DAMPING_FLOOR):
    """``rtol`` times the largest entry of the diagonals (``marquardt_diagonal``'s floor), never 0."""
    top = jnp.max(diagonals[0], initial=0.0)
    for d in diagonals[1:]:
        top = jnp.maximum(top, jnp.max(d, initial=0.0))
    return rtol * jnp.maximum(top, 1e-300)


def schur_complement(V, W, UiW):
    """S = V − Σ_k W_kᵀ (U_k⁻¹W_k): the shared block with the pose blocks eliminated; W, UiW (P, dp, G)."""
    return V - jnp.einsum("pij,pik->jk", W, UiW)


def _block_cho_solve(L, b):
    return jax.vmap(lambda Lk, bk: jax.scipy.linalg.cho_solve((Lk, True), bk))(L, b)


def block_solve(U, B):
    """U_k⁻¹B_k per pose block by Cholesky (U (P, dp, dp) symmetric positive definite, B (P, dp, m)): the
    U⁻¹W of ``schur_complement``."""
    return _block_cho_solve(jnp.linalg.cholesky(U), B)


def solve_damped(ne: NormalEquations, lam, free_pose, *, floor_rtol: float = DAMPING_FLOOR):
    """(δpose, δglob) = −(JᵀJ + λ·D)⁻¹Jᵀr by the Schur complement over the pose blocks (module docstring).

    D: Marquardt's diagonal with its floor (``marquardt_diagonal``); ``free_pose`` (P, dp) booleans: a fixed
    pose column gets 1 on the diagonal and a zero step.
    """
    dtype = ne.V.dtype
    G = ne.V.shape[-1]
    fp = free_pose.astype(dtype)
    dU = jnp.diagonal(ne.U, axis1=-2, axis2=-1)                   # (P, dp)
    dV = jnp.diagonal(ne.V)
    floor = damping_floor(dU, dV, rtol=floor_rtol)
    U = ne.U + jax.vmap(jnp.diag)(marquardt_diagonal(dU, lam, floor) * fp + (1 - fp))
    Lu = jnp.linalg.cholesky(U)
    UiW = _block_cho_solve(Lu, ne.W) if G else ne.W              # (P, dp, G)
    Uib = _block_cho_solve(Lu, ne.bp[..., None])[..., 0]          # (P, dp)
    if G:
        S = schur_complement(ne.V + jnp.diag(marquardt_diagonal(dV, lam, floor)), ne.W, UiW)
        rhs = ne.bg - jnp.einsum("pij,pi->j", ne.W, Uib)
        S = 0.5 * (S + S.T)
        dg = -jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(S), True), rhs)
        dpose = -(Uib + jnp.einsum("pij,j->pi", UiW, dg))
    else:
        dg = jnp.zeros((0,), dtype)
        dpose = -Uib
    return dpose * fp, dg


def model_decrease(step_gradient, step_curvature):
    """The decrease of Σ‖r‖² the Gauss–Newton model predicts for a step δ, −2δᵀJᵀr − δᵀJᵀJδ, from its two
    terms δᵀJᵀr and δᵀJᵀJδ (positive for a descent step); each layout forms the two terms its own way."""
    return -2 * step_gradient - step_curvature


def predicted_decrease(ne: NormalEquations, step):
    """``model_decrease`` of a step (δpose (P, dp), δglob (G,)) on the block normal equations ``ne``."""
    dpose, dg = step
    return model_decrease(jnp.sum(dpose * ne.bp) + jnp.sum(dg * ne.bg), (
        jnp.sum(dpose * jnp.einsum("pij,pj->pi", ne.U, dpose)) + 2 * jnp.sum(dpose * jnp.einsum(
            "pij,j->pi", ne.W, dg)) + jnp.sum(dg * (ne.V @ dg))))


def solve_damped_small(H, g, lam, *, floor_rtol: float = DAMPING_FLOOR):
    """δ = −(H + λ·D)⁻¹ g per problem of a batch laid out batch-last (H (n, n, *B), g (n, *B), λ (*B,)), D as
    ``solve_damped``'s (its floor per problem), by an unrolled LDLᵀ factorisation (no roots, elementwise over
    the batch: many small problems vectorise where a batched Cholesky would not).

    The damped matrix is symmetric positive definite; a pivot that rounding makes non-positive is clamped to
    the smallest normal number.
    """
    n = H.shape[0]
    tiny = jnp.finfo(g.dtype).tiny
    diag = [H[i, i] for i in range(n)]
    top = diag[0]
    for d in diag[1:]:
        top = jnp.maximum(top, d)
    floor = floor_rtol * jnp.maximum(top, 1e-300)
    A = [[H[i, j] + marquardt_diagonal(diag[i], lam, floor) if i == j else H[i, j] for j in range(n)]
         for i in range(n)]
    L = [[None] * n for _ in range(n)]
    D, Di = [None] * n, [None] * n
    for j in range(n):
        D[j] = A[j][j] - sum(L[j][k] * L[j][k] * D[k] for k in range(j)) if j else A[j][j]
        Di[j] = 1.0 / jnp.maximum(D[j], tiny)
        for i in range(j + 1, n):
            s = A[i][j] - sum(L[i][k] * L[j][k] * D[k] for k in range(j)) if j else A[i][j]
            L[i][j] = s * Di[j]
    y = [None] * n
    for i in range(n):
        y[i] = -g[i] - sum(L[i][k] * y[k] for k in range(i)) if i else -g[i]
    x = [None] * n
    for i in reversed(range(n)):
        z = y[i] * Di[i]
        x[i] = z - sum(L[k][i] * x[k] for k in range(i + 1, n)) if i < n - 1 else z
    return jnp.stack(x)
