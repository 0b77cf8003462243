"""Inverses of the symmetric positive definite matrices the fits form: by Cholesky, and of the arrow-shaped
JᵀJ of a bundle adjustment (pose blocks on the diagonal, one shared block) by the Schur complement; and the
covariances σ²·(JᵀJ)⁺ the reports give, column-scaled before the pseudo-inverse (in the program and on the
host)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._schur import schur_complement


def arrow_inverse(N, n_blocks: int):
    """N⁻¹ of a symmetric N whose first 6·n_blocks rows and columns are n_blocks 6 × 6 diagonal blocks U (no
    coupling between two blocks), the rest the shared block V, coupled to them by W: by the Schur complement
    S = V − WᵀU⁻¹W (``schur_complement``), N⁻¹ = [[U⁻¹ + Z S⁻¹ Zᵀ, −Z S⁻¹], [−S⁻¹Zᵀ, S⁻¹]] with Z = U⁻¹W
    (jax.numpy, in the fit's program; each block inverted by ``spd_inverse``). A singular or indefinite block
    gives non-finite or huge entries."""
    N = jnp.asarray(N)
    n = 6 * n_blocks
    U = jnp.moveaxis(jnp.diagonal(N[:n, :n].reshape(n_blocks, 6, n_blocks, 6), axis1=0, axis2=2), -1, 0)
    W = N[:n, n:].reshape(n_blocks, 6, -1)
    Ui = spd_inverse(U)                                                     # (n_blocks, 6, 6)
    Zb = Ui @ W
    Si = spd_inverse(schur_complement(N[n:, n:], W, Zb))
    Z = Zb.reshape(n, -1)
    ZS = Z @ Si
    eye = jnp.eye(n_blocks, dtype=N.dtype)
    top = ZS @ Z.T + (Ui[:, :, None, :] * eye[:, None, :, None]).reshape(n, n)
    return jnp.block([[top, -ZS], [-ZS.T, Si]])


def spd_inverse(A):
    """A⁻¹ of symmetric positive definite matrices (…, n, n) by Cholesky, A⁻¹ = L⁻ᵀL⁻¹: two LAPACK calls, far less
    to trace and compile than ``jnp.linalg.inv``'s differentiable LU solve. NaN where A is not positive definite."""
    L = jax.lax.linalg.cholesky(A, symmetrize_input=False)
    eye = jnp.broadcast_to(jnp.eye(A.shape[-1], dtype=A.dtype), A.shape)
    Li = jax.lax.linalg.triangular_solve(L, eye, left_side=True, lower=True)
    return jnp.swapaxes(Li, -1, -2) @ Li


NULL_RTOL = 1e-12   # eigenvalues of a unit-diagonal normal matrix at or below this of the largest count as null


def scaled_inverse(S, null_rtol: float = NULL_RTOL):
    """(S⁺, each parameter's share of the null directions) of a symmetric positive semi-definite S (n, n), in
    the program (jax.numpy): S scaled to unit diagonal first (fx ~ 500 px beside k3 ~ 0.1), then inverted by
    eigenvalues over the directions the data determine (those above ``null_rtol`` of the largest; all of them
    in a well-posed fit, where this is the inverse). The share (n,) is Σ over the null directions of their
    squared components: a parameter with a large one is not determined. The calibrations' covariance
    σ²·S⁺ of the shared block, S its Schur complement (``_schur.schur_complement``)."""
    d = jnp.sqrt(jnp.maximum(jnp.diagonal(S), jnp.finfo(S.dtype).tiny))
    lam, V = jnp.linalg.eigh(S / jnp.outer(d, d))
    null = lam <= null_rtol * jnp.max(lam)
    Sinv = (V * jnp.where(null, 0.0, 1.0 / jnp.where(null, 1.0, lam))) @ V.T / jnp.outer(d, d)
    return Sinv, jnp.sum(jnp.where(null, V ** 2, 0.0), -1)


def scaled_covariance(N, sigma2, rcond: float = 1e-12):
    """σ²·N⁺ of a normal matrix N = JᵀJ (numpy, on the host), its columns scaled to unit norm before the
    pseudo-inverse (rcond ``rcond``): parameters of very different scales (a far plane of hundreds of metres
    beside angles) would otherwise fall under rcond and get a variance of ~0."""
    cs = np.sqrt(np.clip(np.diag(N), 0.0, None))
    cs = np.where(cs > 0, cs, 1.0)
    return sigma2 * np.linalg.pinv(N / np.outer(cs, cs), rcond=rcond, hermitian=True) / np.outer(cs, cs)
