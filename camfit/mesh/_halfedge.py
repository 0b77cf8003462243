"""The half-edge structure (doubly-connected edge list, Fig. 3.3) of a triangle mesh, built with array code.

Half-edge ``h = 3·f + k`` runs along triangle ``f`` from corner ``k`` to corner
``k + 1 (mod 3)``; so ``face[h] = h // 3``, ``next`` and ``prev`` stay inside the
triangle, and ``origin[h] = triangles[f, k]``. The undirected edges are found by
one sort of integer keys ``(low·V + high)·2 + direction``: the half-edges of one
edge are then adjacent, so twins, edge valences and the edge → half-edge index
come out of array operations, with no per-triangle Python loop.

Convention: ``twin[h]`` is the half-edge that runs the other way along the same
edge when that edge borders exactly two triangles that traverse it in opposite
directions; otherwise it is −1 (boundary edges, edges of three or more
triangles, and edges whose two triangles are inconsistently oriented). A
half-edge is a *boundary* half-edge when its edge borders one triangle only.
Each vertex stores one outgoing half-edge, a boundary one when it has any (so
that walking around the vertex from it covers its whole fan), −1 for a vertex
no triangle uses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from jaxtyping import Bool, Int

from ._mesh import check_triangles
from ._components import component_labels

IntArr = Int[np.ndarray, " n"]


@dataclass(frozen=True, eq=False)
class HalfEdges:
    """The half-edge structure; ``H = 3F`` half-edges, ``E`` undirected edges.

    Per half-edge (H,): ``origin``, ``twin`` (−1: none), ``next``, ``prev``,
    ``face``, ``edge`` (undirected edge id), ``boundary``.
    Per edge: ``edges`` (E, 2) vertex pairs (low, high), ``edge_valence`` (E,)
    the number of half-edges (triangle sides) on it, and the index
    ``edge_halfedges[edge_start[e]:edge_start[e + 1]]`` of its half-edges.
    Per vertex (V,): ``vertex_halfedge``, one outgoing half-edge.
    """

    n_vertices: int
    triangles: Int[np.ndarray, "F 3"]
    origin: IntArr
    twin: IntArr
    next: IntArr
    prev: IntArr
    face: IntArr
    edge: IntArr
    boundary: Bool[np.ndarray, " H"]
    edges: Int[np.ndarray, "E 2"]
    edge_valence: IntArr
    edge_start: IntArr
    edge_halfedges: IntArr
    vertex_halfedge: IntArr
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_halfedges(self) -> int:
        return int(self.origin.size)

    @property
    def n_edges(self) -> int:
        return int(self.edge_valence.size)

    @property
    def n_faces(self) -> int:
        return int(self.triangles.shape[0])

    @property
    def dest(self) -> IntArr:
        """The vertex each half-edge points to (``origin[next]``)."""
        return self.origin[self.next]

    def vertex_face_index(self) -> tuple[IntArr, IntArr]:
        """CSR index vertex → triangles: ``v``'s triangles are ``faces[start[v]:start[v + 1]]`` (cached)."""
        if "vf" not in self._cache:
            order = np.argsort(self.origin, kind="stable")
            counts = np.bincount(self.origin, minlength=self.n_vertices)
            start = np.zeros(self.n_vertices + 1, np.int64)
            np.cumsum(counts, out=start[1:])
            self._cache["vf"] = (start, order // 3)
        return self._cache["vf"]


def index_dtype(n_vertices: int, n_halfedges: int) -> np.dtype:
    """int32 when every index fits (fewer than 2³¹ − 1 vertices and half-edges), else int64."""
    return np.dtype(np.int32) if max(n_vertices, n_halfedges) < 2**31 - 1 else np.dtype(np.int64)


def build_halfedges(triangles: Int[np.ndarray, "F 3"], n_vertices: int | None = None) -> HalfEdges:
    """The half-edge structure of ``triangles`` (F, 3) over ``n_vertices`` vertices (default: max index + 1).

    All index arrays share one integer dtype, ``index_dtype(V, H)`` (int32 for any
    mesh below 2³¹ half-edges, halving the memory traffic); ``triangles`` stays int64.
    """
    tri = check_triangles(triangles, n_vertices)
    V = int(n_vertices) if n_vertices is not None else (int(tri.max()) + 1 if tri.size else 0)
    F = tri.shape[0]
    H = 3 * F
    it = index_dtype(V, H)
    h = np.arange(H, dtype=it)
    origin = tri.reshape(-1).astype(it)
    nxt = h + 1
    nxt[2::3] -= 3
    prv = h - 1
    prv[0::3] += 3
    face = h // 3
    dest = origin[nxt]
    lo = np.minimum(origin, dest)
    hi = np.maximum(origin, dest)
    # One int64 key per half-edge: its undirected edge, then its direction in the lowest bit.
    key = (lo.astype(np.int64) * max(V, 1) + hi) * 2 + (origin > dest)
    order = np.argsort(key).astype(it, copy=False)
    skey = key[order]
    first = np.empty(H, dtype=bool)
    if H:
        first[0] = True
        np.not_equal(skey[1:] >> 1, skey[:-1] >> 1, out=first[1:])
    starts = np.flatnonzero(first).astype(it, copy=False)
    edge_start = np.append(starts, np.asarray(H, dtype=it))
    valence = np.diff(edge_start)
    edge = np.empty(H, dtype=it)
    edge[order] = np.cumsum(first, dtype=it) - 1
    h0 = order[starts]
    edges = np.stack([lo[h0], hi[h0]], axis=-1)
    # Twins: an edge of exactly two half-edges with opposite direction bits.
    pair = starts[valence == 2]
    opposite = (skey[pair] & 1) != (skey[pair + 1] & 1)
    a, b = order[pair[opposite]], order[pair[opposite] + 1]
    twin = np.full(H, -1, dtype=it)
    twin[a] = b
    twin[b] = a
    boundary = valence[edge] == 1
    vertex_halfedge = np.full(V, -1, dtype=it)
    vertex_halfedge[origin] = h
    bh = np.flatnonzero(boundary).astype(it, copy=False)
    vertex_halfedge[origin[bh]] = bh
    return HalfEdges(V, tri, origin, twin, nxt, prv, face, edge, boundary, edges, valence,
                     edge_start, order, vertex_halfedge)


# ---------------------------------------------------------------------------------------------
# Queries


def _check_face(he: HalfEdges, f) -> int:
    if not isinstance(f, (int, np.integer)) or not 0 <= int(f) < he.n_faces:
        raise ValueError(f"argument `f` must be a triangle index in [0, {he.n_faces}), got {f!r}.")
    return int(f)


def _check_vertex(he: HalfEdges, v) -> int:
    if not isinstance(v, (int, np.integer)) or not 0 <= int(v) < he.n_vertices:
        raise ValueError(f"argument `v` must be a vertex index in [0, {he.n_vertices}), got {v!r}.")
    return int(v)


def edge_faces(he: HalfEdges, e: int) -> IntArr:
    """The triangles that border undirected edge ``e`` (one for a boundary edge, ≥ 3 for a non-manifold one)."""
    if not isinstance(e, (int, np.integer)) or not 0 <= int(e) < he.n_edges:
        raise ValueError(f"argument `e` must be an edge index in [0, {he.n_edges}), got {e!r}.")
    return he.face[he.edge_halfedges[he.edge_start[e]:he.edge_start[e + 1]]]


def triangles_sharing_edge(he: HalfEdges, f: int) -> IntArr:
    """The other triangles sharing an edge with triangle ``f`` (sorted; all of them on non-manifold edges)."""
    f = _check_face(he, f)
    e = he.edge[3 * f:3 * f + 3]
    hs = np.concatenate([he.edge_halfedges[he.edge_start[k]:he.edge_start[k + 1]] for k in e])
    out = np.unique(he.face[hs])
    return out[out != f]


def triangles_sharing_vertex(he: HalfEdges, f: int) -> IntArr:
    """The other triangles sharing at least one vertex with triangle ``f`` (sorted; edge neighbours too)."""
    f = _check_face(he, f)
    start, faces = he.vertex_face_index()
    out = np.unique(np.concatenate([faces[start[v]:start[v + 1]] for v in he.triangles[f]]))
    return out[out != f]


def vertex_faces(he: HalfEdges, v: int) -> IntArr:
    """The triangles that use vertex ``v`` (sorted)."""
    v = _check_vertex(he, v)
    start, faces = he.vertex_face_index()
    return np.sort(faces[start[v]:start[v + 1]])


def face_adjacency(he: HalfEdges) -> Int[np.ndarray, "K 2"]:
    """Pairs (f, g), f < g, of triangles sharing an edge that borders exactly two triangles (sorted rows).

    This is the definition of trimesh's ``face_adjacency`` (edges of three or
    more triangles are left out); ``triangles_sharing_edge`` reports those too.
    """
    pair = he.edge_start[:-1][he.edge_valence == 2]
    f1 = he.face[he.edge_halfedges[pair]]
    f2 = he.face[he.edge_halfedges[pair + 1]]
    out = np.stack([np.minimum(f1, f2), np.maximum(f1, f2)], -1)
    return out[np.lexsort((out[:, 1], out[:, 0]))]


def vertex_one_ring(he: HalfEdges, v: int) -> IntArr:
    """The neighbours of vertex ``v``.

    For a manifold vertex of a consistently oriented neighbourhood they come in
    order around ``v``: counter-clockwise seen from the side the triangles'
    normals point to, starting (for a boundary vertex) at the boundary. Where
    the fan around ``v`` is broken (non-manifold or inconsistent edges) the
    neighbours come sorted by index instead.
    """
    v = _check_vertex(he, v)
    h0 = int(he.vertex_halfedge[v])
    if h0 < 0:
        return np.zeros(0, np.int64)
    start, faces = he.vertex_face_index()
    corners = int(start[v + 1] - start[v])
    ring, h, steps, closed, open_end = [], h0, 0, False, False
    while steps <= corners:
        ring.append(int(he.origin[he.next[h]]))
        steps += 1
        p = int(he.prev[h])
        nh = int(he.twin[p])
        if nh < 0:
            open_end = bool(he.boundary[p])
            if open_end:
                ring.append(int(he.origin[p]))
            break
        if nh == h0:
            closed = True
            break
        h = nh
    if steps == corners and (closed or (open_end and he.boundary[h0])):
        return np.asarray(ring, dtype=np.int64)
    nb = np.unique(he.triangles[faces[start[v]:start[v + 1]]])
    return nb[nb != v]


def boundary_next(he: HalfEdges) -> IntArr:
    """For each half-edge, the next boundary half-edge along its boundary loop (−1 if not boundary or broken).

    From boundary half-edge a→b the walk turns around b through twin pairs until
    it meets the boundary half-edge leaving b in the same fan; all walks run at
    once (the loop runs over the steps around a vertex, not over half-edges).
    """
    out = np.full(he.n_halfedges, -1, dtype=np.int64)
    bh = np.flatnonzero(he.boundary)
    g = he.next[bh]
    active = he.twin[g] >= 0
    for _ in range(he.n_halfedges + 1):
        if not active.any():
            break
        idx = np.flatnonzero(active)
        g[idx] = he.next[he.twin[g[idx]]]
        active[idx] = he.twin[g[idx]] >= 0
    ok = he.boundary[g]
    out[bh[ok]] = g[ok]
    return out


def boundary_loop_labels(he: HalfEdges) -> IntArr:
    """(H,) for each boundary half-edge the lowest half-edge of its loop (or open chain); −1 elsewhere.

    The vectorised count behind ``mesh_report``: the loops are the components of
    the boundary-successor graph. ``boundary_loops`` gives them in walking order.
    """
    nxt = boundary_next(he)
    bh = np.flatnonzero(nxt >= 0)
    label = component_labels(he.n_halfedges, np.stack([bh, nxt[bh]], -1))
    return np.where(he.boundary, label, -1)


def boundary_loops(he: HalfEdges) -> list[IntArr]:
    """The boundary loops, each an array of boundary half-edges in walking order.

    A loop's vertices are ``he.origin[loop]``.

    A closed mesh has none; removing one triangle from it leaves one loop of
    three half-edges. Where non-manifold edges break a loop, the open chain is
    returned starting at its first half-edge.
    """
    nxt = boundary_next(he)
    bh = np.flatnonzero(he.boundary)
    if bh.size == 0:
        return []
    has_pred = np.zeros(he.n_halfedges, dtype=bool)
    has_pred[nxt[nxt >= 0]] = True
    heads = bh[~has_pred[bh]]
    seen = np.zeros(he.n_halfedges, dtype=bool)
    loops = []
    for start in list(heads) + list(bh):
        if seen[start]:
            continue
        loop, h = [], int(start)
        while h >= 0 and not seen[h]:
            seen[h] = True
            loop.append(h)
            h = int(nxt[h])
        loops.append(np.asarray(loop, dtype=np.int64))
    return loops




def connected_components(he: HalfEdges) -> tuple[int, IntArr, IntArr]:
    """Components of the mesh graph (vertices joined by triangle edges).

    Returns ``(count, face_label (F,), vertex_label (V,))`` with labels
    0…count−1 ordered by lowest vertex; a vertex no triangle uses gets −1.
    Two triangles that touch only at a vertex are in one component.
    """
    root = component_labels(he.n_vertices, he.edges)
    used = np.zeros(he.n_vertices, dtype=bool)
    used[he.origin] = True
    roots, inv = np.unique(root[used], return_inverse=True)
    vlabel = np.full(he.n_vertices, -1, dtype=np.int64)
    vlabel[used] = inv
    flabel = vlabel[he.triangles[:, 0]] if he.n_faces else np.zeros(0, np.int64)
    return int(roots.size), flabel, vlabel
