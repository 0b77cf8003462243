"""Scenes: the known 3D points a camera fit is given.

Three kinds, all returned as ``(N, 3)`` float64 NumPy arrays in the frame the
caller asks for:

- ``random_points``: points scattered inside a viewing volume (given as
  tangent bounds and a depth range in an eye frame), so that every point is in
  view by construction;
- ``chessboard_corners``: the inner-corner grid of a planar calibration board
  (board frame: x along the rows, y along the columns, the board in z = 0, its
  front side facing +z);
- ``mesh_vertices``: the shared vertices of a closed mesh (icosphere, torus or
  cube) from camfit's shape module, with the triangles.

Convention: eye frames are camfit's (the eye looks down −z, x right, y up).
``T_world_eye`` maps eye coordinates to the world (the inverse of T_eye).
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Float, Int


def _rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(rng)


def _count(name: str, n, minimum: int) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < minimum:
        raise ValueError(f"argument `{name}` must be an integer ≥ {minimum}, got {n!r}.")
    return int(n)


def _to_world(p_eye: np.ndarray, T_world_eye) -> np.ndarray:
    if T_world_eye is None:
        return p_eye
    T = np.asarray(T_world_eye, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"argument `T_world_eye` must be a 4×4 matrix, got shape {T.shape}.")
    return p_eye @ T[:3, :3].T + T[:3, 3]


def random_points(rng, n: int, tangents, depth_range=(0.5, 4.0), T_world_eye=None
                  ) -> Float[np.ndarray, "N 3"]:
    """``n`` points inside the view volume of an eye, in the world frame.

    ``tangents`` = (tan_left, tan_right, tan_down, tan_up) bound the directions
    (x/|z| ∈ [tan_left, tan_right], y/|z| ∈ [tan_down, tan_up]); the depth −z
    is log-uniform in ``depth_range`` (metres, 0 < d_min < d_max), so near and
    far points are equally represented. ``T_world_eye`` (4×4, eye → world)
    places the eye; without it the points are in the eye frame.
    """
    rng = _rng(rng)
    n = _count("n", n, 1)
    tl, tr, td, tu = (float(v) for v in np.asarray(tangents, dtype=np.float64).reshape(4))
    if not (tl < tr and td < tu):
        raise ValueError("argument `tangents` must satisfy tan_left < tan_right and tan_down < tan_up.")
    d0, d1 = (float(v) for v in depth_range)
    if not (0 < d0 < d1):
        raise ValueError(f"argument `depth_range` must satisfy 0 < d_min < d_max, got {depth_range}.")
    a = rng.uniform(tl, tr, n)
    b = rng.uniform(td, tu, n)
    d = np.exp(rng.uniform(np.log(d0), np.log(d1), n))
    return _to_world(np.stack([a * d, b * d, -d], -1), T_world_eye)


def chessboard_corners(rows: int = 6, cols: int = 9, square: float = 0.04, T_world_board=None
                       ) -> Float[np.ndarray, "N 3"]:
    """Inner corners of a chessboard, ``rows × cols`` of them, ``square`` metres apart.

    In the board frame corner (i, j) (row i, column j; index i·cols + j, the
    order of cv2.findChessboardCorners on an upright board) sits at
    ((j − (cols−1)/2)·square, −(i − (rows−1)/2)·square, 0): centred on the
    origin, rows running down the board. ``T_world_board`` (4×4) places the
    board in the world.
    """
    rows = _count("rows", rows, 2)
    cols = _count("cols", cols, 2)
    if not (np.isfinite(square) and square > 0):
        raise ValueError(f"argument `square` must be a positive number, got {square!r}.")
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    p = np.stack([(j - (cols - 1) / 2) * square, -(i - (rows - 1) / 2) * square, np.zeros_like(i, float)], -1)
    return _to_world(p.reshape(-1, 3).astype(np.float64), T_world_board)


MESH_SHAPES = ("icosphere", "torus", "cube")


def _uv_sphere(n_lat: int = 8, n_lon: int = 12):
    """Fallback sphere (unit radius) when camfit's shape module is missing: poles plus latitude rings."""
    lat = np.pi * np.arange(1, n_lat) / n_lat
    lon = 2 * np.pi * np.arange(n_lon) / n_lon
    ring = np.stack([np.sin(lat)[:, None] * np.cos(lon), np.cos(lat)[:, None] * np.ones_like(lon),
                     np.sin(lat)[:, None] * np.sin(lon)], -1).reshape(-1, 3)
    v = np.concatenate([[[0.0, 1.0, 0.0]], ring, [[0.0, -1.0, 0.0]]])
    tris = []
    last = len(v) - 1
    for k in range(n_lon):
        k1 = (k + 1) % n_lon
        tris.append([0, 1 + k1, 1 + k])
        tris.append([last, 1 + (n_lat - 2) * n_lon + k, 1 + (n_lat - 2) * n_lon + k1])
    for r in range(n_lat - 2):
        for k in range(n_lon):
            k1 = (k + 1) % n_lon
            a, b = 1 + r * n_lon + k, 1 + r * n_lon + k1
            c, d = a + n_lon, b + n_lon
            tris += [[a, b, d], [a, d, c]]
    t = np.array(tris, dtype=np.int64)
    nrm = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    inward = np.einsum("fi,fi->f", nrm, v[t].mean(1)) < 0
    t[inward] = t[inward][:, ::-1]
    return v, t


def mesh_shape(shape: str = "icosphere", size: float = 1.0):
    """(vertices (V, 3), triangles (F, 3)) of a closed, outward-oriented mesh of overall radius ``size``.

    Uses camfit's shape module (``camfit.mesh._shapes``: icosphere with 2
    subdivisions, torus R = 0.75·size, r = 0.25·size, cube of edge
    size·2/√3 so its corners lie on the sphere of radius ``size``). The hook
    ``_uv_sphere`` stands in for the icosphere when that module is absent.
    """
    if shape not in MESH_SHAPES:
        raise ValueError(f"argument `shape` must be one of {MESH_SHAPES}, got {shape!r}.")
    if not (np.isfinite(size) and size > 0):
        raise ValueError(f"argument `size` must be a positive number, got {size!r}.")
    try:
        from camfit.mesh import _shapes
    except ImportError:  # the hook: camfit without its mesh module
        _shapes = None
    if _shapes is None:
        if shape != "icosphere":
            raise ValueError(f"argument `shape` {shape!r} needs camfit's shape module (camfit.mesh._shapes).")
        v, t = _uv_sphere()
        return v * size, t
    if shape == "icosphere":
        m = _shapes.icosphere(2, size)
    elif shape == "torus":
        m = _shapes.torus(0.75 * size, 0.25 * size, 24, 12)
    else:
        m = _shapes.cube(2 * size / np.sqrt(3))
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.triangles, dtype=np.int64)


def mesh_vertices(shape: str = "icosphere", size: float = 1.0, T_world_model=None
                  ) -> tuple[Float[np.ndarray, "V 3"], Int[np.ndarray, "F 3"]]:
    """The mesh's shared vertices placed in the world by ``T_world_model`` (T_rb, 3.21), and its triangles."""
    v, t = mesh_shape(shape, size)
    return _to_world(v, T_world_model), t


def front_facing_vertices(vertices, triangles, eye_position) -> np.ndarray:
    """Per vertex: True when some triangle around it faces the eye (its outward normal side holds the eye).

    For a convex mesh this is exactly the set of vertices not hidden by the
    mesh itself; for others (a torus) it is the usual back-face test, which
    keeps some self-occluded vertices.
    """
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles)
    e = np.asarray(eye_position, dtype=np.float64).reshape(3)
    n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    front = np.einsum("fi,fi->f", e - v[t[:, 0]], n) > 0
    vis = np.zeros(len(v), bool)
    for k in range(3):
        vis[t[front, k]] = True
    return vis
