"""Small dense algebra on batch-last arrays, (k, k, B) and (k, B): the batch is the last axis, and each
operation is a handful of whole-array ops (few, well-fused XLA kernels, so compilation stays quick). The
batched pose fit (``_pose.py``) and its closed-form start (``_closed_form.py``) are written in it."""

from __future__ import annotations

import jax
import jax.numpy as jnp



def _sum0(x):
    """Sum over a short leading axis as unrolled adds (they fuse; a reduce would be a kernel of its own)."""
    out = x[0]
    for i in range(1, x.shape[0]):
        out = out + x[i]
    return out


def _mm(a, b):
    """(i, k, B) @ (k, j, B) -> (i, j, B), as k broadcast products added up (one fused loop)."""
    out = a[:, 0, None, :] * b[None, 0]
    for k in range(1, a.shape[1]):
        out = out + a[:, k, None, :] * b[None, k]
    return out


def _mv(a, v):
    """(i, k, B) @ (k, B) -> (i, B)."""
    out = a[:, 0] * v[0]
    for k in range(1, a.shape[1]):
        out = out + a[:, k] * v[k]
    return out


def _t(a):
    return jnp.swapaxes(a, 0, 1)


def _safe_div(x, y):
    """x / y with y = 0 read as 1 (the caller discards or never produces such entries)."""
    return x / jnp.where(y == 0, jnp.ones_like(y), y)


def _cof3(m):
    """Cofactor matrix of (3, 3, B): adj(m) = cof(m)ᵀ, det(m) = Σ_j m[0, j]·cof[0, j]."""
    def c(i, j):
        i1, i2, j1, j2 = (i + 1) % 3, (i + 2) % 3, (j + 1) % 3, (j + 2) % 3
        return m[i1, j1] * m[i2, j2] - m[i1, j2] * m[i2, j1]
    return jnp.stack([jnp.stack([c(i, j) for j in range(3)]) for i in range(3)])


def _det3(m):
    return _sum0(m[0] * _cof3(m)[0])


def _inv(m):
    """Inverse of (2, 2, B) or (3, 3, B) by cofactors."""
    if m.shape[0] == 2:
        det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
        adj = jnp.stack([jnp.stack([m[1, 1], -m[0, 1]]), jnp.stack([-m[1, 0], m[0, 0]])])
        return _safe_div(adj, det)
    c = _cof3(m)
    return _safe_div(_t(c), _sum0(m[0] * c[0]))


def _cross(u, v):
    """Cross product of (3, B) vectors."""
    return jnp.stack([u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]])


def _unit(v):
    n2 = _sum0(v * v)
    return v * jax.lax.rsqrt(jnp.where(n2 > 0, n2, jnp.ones_like(n2)))


def _sum_points(terms):
    """Σ over the point axis (the last) of each (B, N) term, in one variadic reduction: one read of the data,
    contiguous rows (XLA CPU streams these several times faster than sums over a leading axis)."""
    dtype = terms[0].dtype
    init = [jnp.zeros((), dtype)] * len(terms)
    return jnp.stack(jax.lax.reduce(terms, init, lambda x, y: [a + b for a, b in zip(x, y)], (1,)), 0)


def _bl(R):
    """(B, 3, 3) -> (3, 3, B)."""
    return jnp.moveaxis(R, 0, -1)
