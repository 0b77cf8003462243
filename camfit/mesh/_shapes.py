"""Standard closed shapes generated in code: cube, icosphere, torus.

Every shape is closed, shares its vertices, and is consistently oriented with
outward normals (counter-clockwise seen from outside; positive signed volume).
World axes as in Fig. 3.1: y is up; the torus turns around the y axis.
"""

from __future__ import annotations

import numpy as np

from ._mesh import Mesh

# Cube corner i has coordinates (bit2, bit1, bit0) = (x, y, z) ∈ {0, 1}³.
_CUBE_TRIANGLES = np.array(
    [[0, 1, 3], [0, 3, 2],  # x = 0
     [4, 6, 7], [4, 7, 5],  # x = 1
     [0, 4, 5], [0, 5, 1],  # y = 0
     [2, 3, 7], [2, 7, 6],  # y = 1
     [0, 2, 6], [0, 6, 4],  # z = 0
     [1, 5, 7], [1, 7, 3]],  # z = 1
    dtype=np.int64,
)


def _check_positive(name: str, x) -> float:
    try:
        x = float(x)
    except (TypeError, ValueError) as err:
        raise ValueError(f"argument `{name}` must be a positive number, got {x!r}.") from err
    if not np.isfinite(x) or x <= 0:
        raise ValueError(f"argument `{name}` must be a positive number, got {x!r}.")
    return x


def _check_count(name: str, n, minimum: int) -> int:
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < minimum:
        raise ValueError(f"argument `{name}` must be an integer ≥ {minimum}, got {n!r}.")
    return int(n)


def cube(size: float = 1.0, center=(0.0, 0.0, 0.0)) -> Mesh:
    """Axis-aligned cube of edge length ``size``: 8 vertices, 12 triangles."""
    size = _check_positive("size", size)
    bits = (np.arange(8)[:, None] >> np.array([2, 1, 0])) & 1
    v = (bits - 0.5) * size + np.asarray(center, dtype=np.float64).reshape(3)
    return Mesh(v.astype(np.float64), _CUBE_TRIANGLES.copy())


def _orient_outward(v: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Flip each triangle whose normal points towards the origin (for star-shaped shapes about the origin)."""
    n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    inward = np.einsum("fi,fi->f", n, v[t].mean(1)) < 0
    t = t.copy()
    t[inward] = t[inward][:, ::-1]
    return t


def icosphere(subdivisions: int = 2, radius: float = 1.0) -> Mesh:
    """Sphere from a regular icosahedron, each triangle split in four ``subdivisions`` times.

    10·4^k + 2 vertices (all at distance ``radius`` from the origin) and 20·4^k triangles.
    """
    k = _check_count("subdivisions", subdivisions, 0)
    radius = _check_positive("radius", radius)
    phi = (1 + 5 ** 0.5) / 2
    v = np.array(
        [[-1, phi, 0], [1, phi, 0], [-1, -phi, 0], [1, -phi, 0],
         [0, -1, phi], [0, 1, phi], [0, -1, -phi], [0, 1, -phi],
         [phi, 0, -1], [phi, 0, 1], [-phi, 0, -1], [-phi, 0, 1]],
        dtype=np.float64,
    )
    t = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
         [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
         [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
         [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]],
        dtype=np.int64,
    )
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    t = _orient_outward(v, t)
    for _ in range(k):
        e = np.sort(t[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        V = v.shape[0]
        ukey, inv = np.unique(e[:, 0] * V + e[:, 1], return_inverse=True)
        mid = v[ukey // V] + v[ukey % V]
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = inv.reshape(-1, 3) + v.shape[0]  # midpoints of (a,b), (b,c), (c,a)
        a, b, c = t[:, 0], t[:, 1], t[:, 2]
        ab, bc, ca = m[:, 0], m[:, 1], m[:, 2]
        t = np.stack([np.stack([a, ab, ca], 1), np.stack([b, bc, ab], 1),
                      np.stack([c, ca, bc], 1), np.stack([ab, bc, ca], 1)], 1).reshape(-1, 3)
        v = np.concatenate([v, mid])
    return Mesh(v * radius, t.astype(np.int64))


def torus(R: float = 1.0, r: float = 0.25, n_major: int = 32, n_minor: int = 16) -> Mesh:
    """Ring torus around the y axis: tube radius ``r`` at distance ``R`` > ``r`` from the axis.

    Vertex (i, j) sits at major angle 2πi/n_major, minor angle 2πj/n_minor:
    ((R + r cos v) cos u, r sin v, (R + r cos v) sin u). n_major·n_minor
    vertices, 2·n_major·n_minor triangles, Euler characteristic 0.
    """
    R = _check_positive("R", R)
    r = _check_positive("r", r)
    if r >= R:
        raise ValueError(f"argument `r` must be smaller than `R` for a ring torus, got r={r} ≥ R={R}.")
    nu = _check_count("n_major", n_major, 3)
    nv = _check_count("n_minor", n_minor, 3)
    u = 2 * np.pi * np.arange(nu) / nu
    w = 2 * np.pi * np.arange(nv) / nv
    rho = R + r * np.cos(w)[None, :]
    v = np.stack([rho * np.cos(u)[:, None], np.broadcast_to(r * np.sin(w)[None, :], (nu, nv)),
                  rho * np.sin(u)[:, None]], -1).reshape(-1, 3)
    i = np.arange(nu)[:, None]
    j = np.arange(nv)[None, :]
    a = i * nv + j
    b = ((i + 1) % nu) * nv + j
    c = ((i + 1) % nu) * nv + (j + 1) % nv
    d = i * nv + (j + 1) % nv
    t = np.stack([np.stack([a, c, b], -1), np.stack([a, d, c], -1)], 2).reshape(-1, 3)
    # Orientation check on the first quad: its normal must point away from the tube's centre line.
    p = v[t[0]]
    n = np.cross(p[1] - p[0], p[2] - p[0])
    centre = R * np.array([np.cos(u[0]), 0.0, np.sin(u[0])])
    if np.dot(n, p.mean(0) - centre) < 0:
        t = t[:, ::-1].copy()
    return Mesh(v, t.astype(np.int64))
