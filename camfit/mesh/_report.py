"""The coherence report of a triangle mesh (§3.1, "inside vs outside").

A mesh is *coherent* (the chapter's term) when every edge borders exactly two
triangles, the two traverse it in opposite directions (consistent
orientation), triangles meet only along shared edges (no non-manifold edges or
vertices) and no triangle repeats a vertex. Only then is there an inside and an
outside. The report counts each defect, and gives the Euler characteristic
χ = V − E + F and, where the component is a surface, its genus
g = (2 − χ − b)/2 (b: boundary loops) per connected component.

Definitions of the counts:
- ``edges``: undirected edges; ``boundary_edges``: edges of one triangle;
  ``non_manifold_edges``: edges of three or more triangles;
  ``inconsistent_edges``: edges of two triangles that run along it in the same
  direction (one of the two is flipped).
- ``non_manifold_vertices``: vertices whose triangles form two or more fans
  (joined across edges of two triangles), not counting vertices on a
  non-manifold edge (those are already reported through the edge).
- ``degenerate_triangles``: triangles that repeat a vertex index (a topological
  defect); ``zero_area_triangles``: distinct indices but zero area (reported,
  not a coherence defect).
- ``isolated_vertices``: vertices no triangle uses (reported, left out of V in χ).
- ``consistently_oriented``: no inconsistent edges and no non-manifold edges
  (around which two orientations cannot be compared); ``closed``: no boundary
  edges; ``volume``: the signed volume (positive for outward normals), only
  for a coherent mesh.
- ``components``: components of the mesh graph (vertices joined by edges), so
  two triangles touching at one vertex are one component.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._halfedge import (
    HalfEdges,
    boundary_loop_labels,
    build_halfedges,
    connected_components,
)
from ._components import component_labels
from ._mesh import Mesh, degenerate_triangles


class ComponentReport(NamedTuple):
    """One connected component: its counts, χ, and genus (None where the component is not a surface)."""

    vertices: int
    triangles: int
    edges: int
    boundary_edges: int
    boundary_loops: int
    euler_characteristic: int
    closed: bool
    genus: int | None

    def to_dict(self) -> dict:
        return dict(self._asdict())


class MeshReport(NamedTuple):
    """Counts of the mesh's defects, its topology, and whether it is coherent (see the module docstring)."""

    vertices: int
    triangles: int
    edges: int
    boundary_edges: int
    boundary_loops: int
    non_manifold_edges: int
    inconsistent_edges: int
    non_manifold_vertices: int
    degenerate_triangles: int
    zero_area_triangles: int
    isolated_vertices: int
    components: int
    euler_characteristic: int
    consistently_oriented: bool
    closed: bool
    coherent: bool
    volume: float | None
    problems: tuple[str, ...]
    component_reports: tuple[ComponentReport, ...]

    def to_dict(self) -> dict:
        d = dict(self._asdict())
        d["problems"] = list(self.problems)
        d["component_reports"] = [c.to_dict() for c in self.component_reports]
        return d


def non_manifold_vertex_mask(he: HalfEdges) -> np.ndarray:
    """(V,) True for vertices whose triangles form two or more fans (vertices on non-manifold edges excluded).

    Corners (one per half-edge: the corner at its origin) are joined across
    each edge of exactly two triangles, whatever their orientation; the number
    of distinct groups among a vertex's corners is its number of fans.
    """
    V = he.n_vertices
    pair = he.edge_start[:-1][he.edge_valence == 2]
    h1 = he.edge_halfedges[pair]
    h2 = he.edge_halfedges[pair + 1]
    same = he.origin[h1] == he.origin[h2]
    c1u, c1w = h1, he.next[h1]
    c2u = np.where(same, h2, he.next[h2])
    c2w = np.where(same, he.next[h2], h2)
    links = np.concatenate([np.stack([c1u, c2u], -1), np.stack([c1w, c2w], -1)])
    label = component_labels(he.n_halfedges, links)
    H = max(he.n_halfedges, 1)
    fans = np.unique(he.origin.astype(np.int64) * H + label) // H  # one entry per (vertex, fan)
    n_fans = np.bincount(fans, minlength=V)
    on_nm_edge = np.zeros(V, dtype=bool)
    nm = he.edges[he.edge_valence > 2]
    on_nm_edge[nm.reshape(-1)] = True
    return (n_fans > 1) & ~on_nm_edge


def _plural(n: int, word: str, words: str) -> str:
    return f"{n} {word if n == 1 else words}"


def mesh_report(mesh: Mesh, he: HalfEdges | None = None) -> MeshReport:
    """The coherence report of ``mesh`` (builds the half-edge structure unless ``he`` is given)."""
    if he is None:
        he = build_halfedges(mesh.triangles, mesh.n_vertices)
    V, F, E = mesh.n_vertices, mesh.n_triangles, he.n_edges
    val = he.edge_valence
    n_boundary = int(np.sum(val == 1))
    n_nm_edges = int(np.sum(val > 2))
    pair = he.edge_start[:-1][val == 2]
    inconsistent = he.twin[he.edge_halfedges[pair]] < 0
    n_inconsistent = int(np.sum(inconsistent))
    nm_vertex = non_manifold_vertex_mask(he)
    n_nm_vertices = int(np.sum(nm_vertex))
    deg = degenerate_triangles(mesh)
    used = np.zeros(V, dtype=bool)
    used[he.origin] = True
    n_isolated = int(V - used.sum())
    loop_label = boundary_loop_labels(he)
    loop_roots = np.unique(loop_label[loop_label >= 0])

    n_comp, comps = _component_reports(he, used, pair[inconsistent], nm_vertex, deg, loop_roots)
    problems = _problems(F, n_boundary, n_nm_edges, n_inconsistent, n_nm_vertices, int(deg.repeated_index.size))
    coherent = not problems
    return MeshReport(
        vertices=V, triangles=F, edges=E, boundary_edges=n_boundary, boundary_loops=int(loop_roots.size),
        non_manifold_edges=n_nm_edges, inconsistent_edges=n_inconsistent, non_manifold_vertices=n_nm_vertices,
        degenerate_triangles=int(deg.repeated_index.size), zero_area_triangles=int(deg.zero_area.size),
        isolated_vertices=n_isolated, components=n_comp, euler_characteristic=int(used.sum() - E + F),
        consistently_oriented=n_inconsistent == 0 and n_nm_edges == 0, closed=n_boundary == 0,
        coherent=coherent, volume=_volume(mesh) if coherent else None, problems=tuple(problems),
        component_reports=tuple(comps),
    )


def _component_reports(he: HalfEdges, used, inconsistent_pairs, nm_vertex, deg, loop_roots):
    """(number of components, their ``ComponentReport``s): counts, χ, closedness and a genus where the component
    has no defect (non-manifold or inconsistent edge, non-manifold vertex, repeated vertex)."""
    val = he.edge_valence
    n_comp, flabel, vlabel = connected_components(he)
    elabel = vlabel[he.edges[:, 0]] if he.n_edges else np.zeros(0, np.int64)
    cV = np.bincount(vlabel[used], minlength=n_comp)
    cF = np.bincount(flabel, minlength=n_comp)
    cE = np.bincount(elabel, minlength=n_comp)
    cB = np.bincount(elabel[val == 1], minlength=n_comp)
    cL = np.bincount(vlabel[he.origin[loop_roots]], minlength=n_comp)
    bad = np.zeros(n_comp, dtype=np.int64)
    bad += np.bincount(elabel[val > 2], minlength=n_comp)
    bad += np.bincount(elabel[he.edge[he.edge_halfedges[inconsistent_pairs]]], minlength=n_comp)
    bad += np.bincount(vlabel[np.flatnonzero(nm_vertex)], minlength=n_comp)
    bad += np.bincount(flabel[deg.repeated_index], minlength=n_comp)
    comps = []
    for c in range(n_comp):
        chi = int(cV[c] - cE[c] + cF[c])
        g2 = 2 - chi - int(cL[c])
        genus = g2 // 2 if bad[c] == 0 and g2 >= 0 and g2 % 2 == 0 else None
        comps.append(ComponentReport(int(cV[c]), int(cF[c]), int(cE[c]), int(cB[c]), int(cL[c]), chi,
                                     bool(cB[c] == 0), genus))
    return n_comp, comps


def _problems(F: int, n_boundary: int, n_nm_edges: int, n_inconsistent: int, n_nm_vertices: int,
              n_repeated: int) -> list[str]:
    """The report's problems in words (none for a coherent mesh)."""
    problems = []
    if F == 0:
        problems.append("no triangles")
    for n, word, words in (
        (n_boundary, "boundary edge", "boundary edges"),
        (n_nm_edges, "non-manifold edge", "non-manifold edges"),
        (n_inconsistent, "inconsistently oriented edge", "inconsistently oriented edges"),
        (n_nm_vertices, "non-manifold vertex", "non-manifold vertices"),
        (n_repeated, "triangle with a repeated vertex", "triangles with a repeated vertex"),
    ):
        if n:
            problems.append(_plural(n, word, words))
    return problems


def _volume(mesh: Mesh) -> float:
    """The signed volume enclosed by a coherent mesh: Σ v₀·(v₁ × v₂)/6 over its triangles."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    t = mesh.triangles
    return float(np.einsum("fi,fi->", v[t[:, 0]], np.cross(v[t[:, 1]], v[t[:, 2]])) / 6.0)
