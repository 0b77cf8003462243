"""Inside or outside a coherent mesh (§3.1: the penny in the dolphin), by the generalised winding number.

The winding number of a closed, consistently oriented surface around a point
is the sum of the signed solid angles of its triangles divided by 4π: ±1
inside, 0 outside (−1 inside an inward-oriented mesh), and an integer jump
exactly across the surface. Each solid angle comes from the formula of Van
Oosterom and Strackee (1983),

    tan(Ω/2) = a·(b×c) / (|a||b||c| + (a·b)|c| + (b·c)|a| + (c·a)|b|),

with a, b, c the corners seen from the point, evaluated with atan2 so no
division can fail. There are no rays, so no special cases at edges and
vertices. For a mesh that is not coherent (a hole, a fin, a flipped triangle)
the question has no answer and the result says so (``defined = False``) rather
than guess; the generalised winding number itself is still available through
``winding_number``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from jaxtyping import Bool, Float

from ._mesh import Mesh
from ._report import MeshReport, mesh_report


class InsideResult(NamedTuple):
    """Result of ``inside_mesh``.

    - ``defined``: False when the mesh is not coherent; then ``inside`` and
      ``winding`` are None and ``reason`` names the defects.
    - ``inside``: (*batch,) True for points inside (|winding| > ½).
    - ``winding``: (*batch,) the generalised winding numbers.
    """

    defined: bool
    inside: Bool[np.ndarray, "*batch"] | None
    winding: Float[np.ndarray, "*batch"] | None
    reason: str


def _check_points(points) -> np.ndarray:
    try:
        p = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError("argument `points` must be an array of numbers with shape (*batch, 3).") from err
    if p.ndim < 1 or p.shape[-1] != 3:
        raise ValueError(f"argument `points` must have shape (*batch, 3), got shape {p.shape}.")
    if not np.all(np.isfinite(p)):
        raise ValueError("argument `points` holds NaN or infinite values.")
    return p


def winding_number(points: Float[np.ndarray, "*batch 3"], mesh: Mesh, *,
                   chunk_pairs: int = 1 << 15) -> Float[np.ndarray, "*batch"]:
    """The generalised winding number of ``mesh`` around each point (vectorised over points × triangles).

    Work is split into chunks of about ``chunk_pairs`` point–triangle pairs to bound memory.
    """
    p = _check_points(points)
    shape = p.shape[:-1]
    p = p.reshape(-1, 3)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    t = mesh.triangles
    F = t.shape[0]
    out = np.zeros(p.shape[0], dtype=np.float64)
    if F == 0 or p.shape[0] == 0:
        return out.reshape(shape)
    corners = [v[t[:, k]].T.copy() for k in range(3)]  # three (3, F) arrays, one row per axis
    step = max(1, int(chunk_pairs) // F)
    for s in range(0, p.shape[0], step):
        q = p[s:s + step]
        (ax, ay, az), (bx, by, bz), (cx, cy, cz) = (
            [X[i][None, :] - q[:, i:i + 1] for i in range(3)] for X in corners)
        la = np.sqrt(ax * ax + ay * ay + az * az)
        lb = np.sqrt(bx * bx + by * by + bz * bz)
        lc = np.sqrt(cx * cx + cy * cy + cz * cz)
        det = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
        den = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc
               + (bx * cx + by * cy + bz * cz) * la + (cx * ax + cy * ay + cz * az) * lb)
        out[s:s + step] = np.arctan2(det, den).sum(axis=1) / (2 * np.pi)
    return out.reshape(shape)


def inside_mesh(mesh: Mesh, points: Float[np.ndarray, "*batch 3"], *,
                report: MeshReport | None = None) -> InsideResult:
    """Whether each point lies inside ``mesh``; undefined (``defined = False``) unless the mesh is coherent.

    A point exactly on the surface has winding number ½ there and is reported
    outside; answers within rounding of the surface are not meaningful.
    """
    p = _check_points(points)
    rep = report if report is not None else mesh_report(mesh)
    if not rep.coherent:
        return InsideResult(False, None, None, "the mesh is not coherent: " + "; ".join(rep.problems) + ".")
    w = winding_number(p, mesh)
    return InsideResult(True, np.abs(w) > 0.5, w, "")
