"""Inverses of the symmetric positive definite matrices the fits form: by Cholesky, and of the arrow-shaped
JᵀJ of a bundle adjustment (pose blocks on the diagonal, one shared block) by the Schur complement, whole or
kept in its blocks; the covariances σ²·(JᵀJ)⁺ the reports give, column-scaled before the pseudo-inverse (in
the program and on the host); and the covariance algebra built on them: a covariance carried through a
sensitivity G (G·C·Gᵀ, dense or from the arrow inverse's blocks) and the rank update of a covariance by added
Jacobian rows (Sherman–Morrison–Woodbury)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._schur import block_solve, schur_complement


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


class ArrowInverse(NamedTuple):
    """N⁻¹ of an arrow-shaped N = [[U, W], [Wᵀ, V]] kept in its blocks (``arrow_inverse_blocks``): with them
    N⁻¹ = [[U⁻¹ + Z S⁻¹ Zᵀ, −Z S⁻¹], [−S⁻¹Zᵀ, S⁻¹]] (``arrow_inverse``), U⁻¹ block-diagonal."""

    Ui: Float[Array, "P dp dp"]
    Z: Float[Array, "P dp G"]
    Si: Float[Array, "G G"]


def arrow_inverse_blocks(ne) -> ArrowInverse:
    """The blocks (U_k⁻¹, Z_k = U_k⁻¹W_k, S⁻¹) of N⁻¹ for block normal equations ``ne`` (a ``NormalEquations``;
    only U (P, dp, dp), W (P, dp, G), V (G, G) are read), S = V − Σ_k W_kᵀZ_k the Schur complement over the
    pose blocks (``schur_complement``), without forming N⁻¹ (P·dp + G)²: the covariances of a whole solution
    (``arrow_covariance``) need no more."""
    if ne.U.ndim != 3 or ne.W.shape[:2] != ne.U.shape[:2] or ne.V.shape != ne.W.shape[-1:] * 2:
        raise ValueError(f"argument `ne` must hold U (P, dp, dp), W (P, dp, G), V (G, G), got U {ne.U.shape}, "
                         f"W {ne.W.shape}, V {ne.V.shape}.")
    Z = block_solve(ne.U, ne.W)
    S = schur_complement(ne.V, ne.W, Z)
    # S inverted at unit diagonal: its entries span the intrinsics' scales (fx ~ 500 px beside k3 ~ 0.1).
    d = jnp.sqrt(jnp.diagonal(S))
    return ArrowInverse(spd_inverse(ne.U), Z, spd_inverse(S / jnp.outer(d, d)) / jnp.outer(d, d))


def reduced_sensitivity(Gp: Float[Array, "*B k P dp"], Gg: Float[Array, "*B k G"],
                        Z: Float[Array, "P dp G"]) -> Float[Array, "*B k G"]:
    """H = G_g − Σ_k G_k Z_k: the sensitivity G = [G_k (pose blocks) | G_g (shared block)] of some output to
    an arrow-shaped problem's parameters with the pose blocks eliminated (Z_k = U_k⁻¹W_k), the Schur
    complement applied to G; H S⁻¹ Hᵀ is the shared block's share of G N⁻¹ Gᵀ (``arrow_covariance``)."""
    return Gg - jnp.einsum("...ivk,vkg->...ig", Gp, Z)


def arrow_covariance(G: Float[Array, "*B k n"], blocks: ArrowInverse) -> Float[Array, "*B k k"]:
    """G·N⁻¹·Gᵀ (…, k, k) for a sensitivity G (…, k, n) over [pose blocks | shared block], n = P·dp + G, from
    N⁻¹'s blocks (``arrow_inverse_blocks``) without forming N⁻¹: Σ_k G_k U_k⁻¹ G_kᵀ + H S⁻¹ Hᵀ with H the
    ``reduced_sensitivity`` (U⁻¹'s pose blocks do not couple)."""
    Ui, Z, Si = blocks
    P, dp = Ui.shape[:2]
    if G.ndim < 2 or G.shape[-1] != P * dp + Si.shape[0]:
        raise ValueError(f"argument `G` must have shape (..., k, {P * dp + Si.shape[0]}) (P·dp + G columns of "
                         f"`blocks`), got {tuple(G.shape)}.")
    Gp = G[..., :P * dp].reshape(G.shape[:-1] + (P, dp))
    Hm = reduced_sensitivity(Gp, G[..., P * dp:], Z)
    GU = jnp.einsum("...ivk,vkl->...ivl", Gp, Ui)
    HS = jnp.einsum("...ig,gh->...ih", Hm, Si)
    return jnp.einsum("...ivl,...jvl->...ij", GU, Gp) + jnp.einsum("...ih,...jh->...ij", HS, Hm)


def propagate_covariance(G: Float[Array, "*B k n"], C: Float[Array, "n n"]) -> Float[Array, "*B k k"]:
    """G·C·Gᵀ (…, k, k): a dense covariance C (n, n) of the parameters carried to outputs whose sensitivity is
    G (…, k, n) (first-order propagation; ``arrow_covariance`` the same for C = N⁻¹ kept in blocks)."""
    if G.ndim < 2 or G.shape[-1] != C.shape[-1]:
        raise ValueError(f"argument `G` must have shape (..., k, {C.shape[-1]}) (the columns of `C`), got "
                         f"{tuple(G.shape)}.")
    return jnp.einsum("...ip,pq,...jq->...ij", G, C, G)


def rank_update(C: Float[Array, "n n"], Jh: Float[Array, "k n"], sigma2) -> Float[Array, "n n"]:
    """C' = C − C Jₕᵀ (σ² I + Jₕ C Jₕᵀ)⁻¹ Jₕ C: the covariance σ²(JᵀJ + JₕᵀJₕ)⁻¹ of C = σ²(JᵀJ)⁻¹ with the rows
    Jₕ (k, n) added, σ² = ``sigma2`` their pixel variance (Sherman–Morrison–Woodbury: one k × k inverse,
    ``spd_inverse``, where a re-inversion would be n × n)."""
    if Jh.ndim != 2 or Jh.shape[-1] != C.shape[-1]:
        raise ValueError(f"argument `Jh` must have shape (k, {C.shape[-1]}) (the columns of `C`), got "
                         f"{tuple(Jh.shape)}.")
    CJt = C @ Jh.T
    S = sigma2 * jnp.eye(Jh.shape[0], dtype=C.dtype) + Jh @ CJt
    return C - CJt @ spd_inverse(S) @ CJt.T
