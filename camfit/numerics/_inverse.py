"""Inverses of the symmetric positive definite matrices the fits form: by Cholesky, and of the arrow-shaped
JᵀJ of a bundle adjustment (pose blocks on the diagonal, one shared block) by the Schur complement."""

from __future__ import annotations

import jax
import jax.numpy as jnp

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
