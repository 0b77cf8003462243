"""The half-edge structure, its queries and the coherence report, checked against trimesh,
scipy and brute-force linear searches (the chapter's slow way), on shapes with known topology."""

import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.csgraph
import trimesh

from camfit.mesh._halfedge import (
    boundary_loops,
    build_halfedges,
    connected_components,
    edge_faces,
    face_adjacency,
    triangles_sharing_edge,
    triangles_sharing_vertex,
    vertex_faces,
    vertex_one_ring,
)
from camfit.mesh._components import component_labels
from camfit.mesh._mesh import Mesh
from camfit.mesh._report import mesh_report
from camfit.mesh._shapes import cube, icosphere, torus

SHAPES = {
    "cube": (cube(), 2, 0),
    "icosphere3": (icosphere(3), 2, 0),
    "torus": (torus(1.0, 0.3, 24, 12), 0, 1),
}


def _tm(mesh):
    return trimesh.Trimesh(np.asarray(mesh.vertices), mesh.triangles, process=False)


@pytest.mark.parametrize("name", SHAPES)
def test_halfedge_invariants(name):
    mesh = SHAPES[name][0]
    he = build_halfedges(mesh.triangles, mesh.n_vertices)
    h = np.arange(he.n_halfedges)
    assert np.all(he.twin >= 0)  # closed and consistent: every half-edge has a twin
    assert np.array_equal(he.twin[he.twin], h)
    assert np.all(he.twin != h)
    assert np.array_equal(he.origin[he.twin], he.dest)
    assert np.array_equal(he.dest[he.twin], he.origin)
    assert np.array_equal(he.next[he.next[he.next]], h)
    assert np.array_equal(he.prev[he.next], h)
    assert np.array_equal(he.face[he.next], he.face)
    assert np.array_equal(he.face[he.twin] != he.face, np.ones(he.n_halfedges, bool))
    assert np.array_equal(he.origin[he.vertex_halfedge], np.arange(mesh.n_vertices))
    assert not he.boundary.any()
    # The edge index agrees with trimesh's unique edges.
    tm = _tm(mesh)
    assert he.n_edges == len(tm.edges_unique)
    np.testing.assert_array_equal(he.edges, tm.edges_unique[np.lexsort(tm.edges_unique.T[::-1])])
    # Each half-edge's edge holds its two vertices.
    np.testing.assert_array_equal(np.sort(np.stack([he.origin, he.dest], 1), 1), he.edges[he.edge])


@pytest.mark.parametrize("name", SHAPES)
def test_closed_shapes_coherent_with_euler_characteristic(name):
    mesh, chi, genus = SHAPES[name]
    rep = mesh_report(mesh)
    tm = _tm(mesh)
    assert rep.coherent and rep.closed and rep.consistently_oriented
    assert rep.euler_characteristic == chi == tm.euler_number
    assert rep.components == 1
    assert rep.component_reports[0].genus == genus
    assert rep.boundary_edges == rep.non_manifold_edges == rep.inconsistent_edges == 0
    assert rep.non_manifold_vertices == 0
    assert rep.edges == len(tm.edges_unique)
    assert tm.is_watertight and tm.is_winding_consistent
    assert rep.volume == pytest.approx(tm.volume, rel=1e-12)
    assert rep.volume > 0  # outward oriented


def test_icosphere_counts_match_formula():
    for k in range(4):
        rep = mesh_report(icosphere(k))
        assert (rep.vertices, rep.triangles, rep.edges) == (10 * 4**k + 2, 20 * 4**k, 30 * 4**k)


def test_removing_one_triangle_leaves_one_boundary_loop_of_three_edges():
    mesh = icosphere(2)
    removed = mesh.triangles[17]
    holed = Mesh(mesh.vertices, np.delete(mesh.triangles, 17, axis=0))
    rep = mesh_report(holed)
    assert not rep.coherent
    assert rep.boundary_edges == 3 and rep.boundary_loops == 1
    assert rep.euler_characteristic == 1
    assert rep.component_reports[0].genus == 0  # a disc
    he = build_halfedges(holed.triangles, holed.n_vertices)
    loops = boundary_loops(he)
    assert len(loops) == 1 and loops[0].size == 3
    loop = loops[0]
    np.testing.assert_array_equal(he.dest[loop], he.origin[np.roll(loop, -1)])  # a closed walk
    assert set(he.origin[loop].tolist()) == set(removed.tolist())
    # The hole runs against the removed triangle's orientation: its half-edges are the twins' directions.
    directed = {(int(a), int(b)) for a, b in zip(he.origin[loop], he.dest[loop])}
    assert directed == {(int(removed[(k + 1) % 3]), int(removed[k])) for k in range(3)}
    tm = _tm(holed)
    assert not tm.is_watertight


def test_open_grid_boundary_loop_against_outline():
    # A 4 × 3 grid of quads: one boundary loop of 2·(4 + 3) edges, χ = 1.
    nx, ny = 4, 3
    xs, ys = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), indexing="ij")
    v = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], 1).astype(float)
    idx = np.arange(v.shape[0]).reshape(nx + 1, ny + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    t = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    mesh = Mesh(v, t)
    he = build_halfedges(t, v.shape[0])
    loops = boundary_loops(he)
    assert [lp.size for lp in loops] == [2 * (nx + ny)]
    outline = _tm(mesh).outline()
    assert len(outline.entities) == 1 and len(outline.entities[0].points) == 2 * (nx + ny) + 1
    rep = mesh_report(mesh)
    assert rep.euler_characteristic == 1 and rep.component_reports[0].genus == 0
    # A boundary vertex's one-ring is ordered and starts on the boundary.
    corner_ring = vertex_one_ring(he, int(idx[0, 0]))
    assert set(corner_ring.tolist()) == {int(idx[1, 0]), int(idx[1, 1]), int(idx[0, 1])}
    assert int(corner_ring[0]) in (int(idx[1, 0]), int(idx[0, 1]))
    assert corner_ring.tolist() in ([idx[1, 0], idx[1, 1], idx[0, 1]], [idx[0, 1], idx[1, 1], idx[1, 0]])


def test_fin_on_an_edge_is_non_manifold():
    mesh = icosphere(1)
    a, b = mesh.triangles[0, :2]
    tip = np.asarray(mesh.vertices)[[a, b]].mean(0) * 2.0
    v = np.concatenate([mesh.vertices, tip[None]])
    t = np.concatenate([mesh.triangles, [[a, b, v.shape[0] - 1]]])
    finned = Mesh(v, t)
    rep = mesh_report(finned)
    assert not rep.coherent
    assert rep.non_manifold_edges == 1
    assert rep.boundary_edges == 2  # the fin's two free edges
    assert rep.non_manifold_vertices == 0  # the fin's vertices are counted through the edge
    assert any("non-manifold edge" in p for p in rep.problems)
    he = build_halfedges(t, v.shape[0])
    # The fin's two free edges form one open chain: broken at the non-manifold edge.
    assert [lp.size for lp in boundary_loops(he)] == [2] and rep.boundary_loops == 1
    e = he.edge[0]
    assert edge_faces(he, int(e)).size == 3
    assert set(triangles_sharing_edge(he, len(t) - 1).tolist()) >= {0}
    # trimesh agrees the mesh is not a closed 2-manifold; its face adjacency skips the fin's edge like ours.
    tm = _tm(finned)
    assert not tm.is_watertight
    np.testing.assert_array_equal(face_adjacency(he), _sorted_pairs(tm.face_adjacency))


def test_flipped_triangle_is_inconsistent_orientation():
    mesh = icosphere(2)
    t = mesh.triangles.copy()
    t[40] = t[40, ::-1]
    flipped = Mesh(mesh.vertices, t)
    rep = mesh_report(flipped)
    assert not rep.coherent and not rep.consistently_oriented
    assert rep.inconsistent_edges == 3
    assert rep.boundary_edges == rep.non_manifold_edges == rep.non_manifold_vertices == 0
    assert any("inconsistently oriented" in p for p in rep.problems)
    assert not _tm(flipped).is_winding_consistent
    he = build_halfedges(t, mesh.n_vertices)
    assert np.all(he.twin[3 * 40:3 * 40 + 3] == -1)


def test_pinched_vertex_is_non_manifold():
    # Two cubes touching at one corner: corner 7 of the first is corner 0 of the second.
    c = cube()
    v2 = np.asarray(c.vertices) + 1.0
    v = np.concatenate([c.vertices, v2[1:]])
    remap = np.concatenate([[7], np.arange(8, 15)])
    t = np.concatenate([c.triangles, remap[c.triangles]])
    rep = mesh_report(Mesh(v, t))
    assert rep.non_manifold_vertices == 1
    assert rep.non_manifold_edges == rep.boundary_edges == rep.inconsistent_edges == 0
    assert not rep.coherent
    assert rep.components == 1
    assert rep.euler_characteristic == 2 + 2 - 1
    assert rep.component_reports[0].genus is None


def test_two_shapes_components_euler_and_genus():
    s, tr = icosphere(2), torus(1.0, 0.3, 16, 8)
    v = np.concatenate([s.vertices, np.asarray(tr.vertices) + [5.0, 0, 0]])
    t = np.concatenate([s.triangles, tr.triangles + s.n_vertices])
    mesh = Mesh(v, t)
    rep = mesh_report(mesh)
    assert rep.coherent and rep.components == 2
    assert [c.euler_characteristic for c in rep.component_reports] == [2, 0]
    assert [c.genus for c in rep.component_reports] == [0, 1]
    assert rep.euler_characteristic == 2
    assert len(_tm(mesh).split(only_watertight=False)) == 2
    he = build_halfedges(t, v.shape[0])
    n, flabel, vlabel = connected_components(he)
    assert n == 2
    np.testing.assert_array_equal(flabel, np.repeat([0, 1], [s.n_triangles, tr.n_triangles]))
    adj = scipy.sparse.coo_matrix((np.ones(he.n_edges), he.edges.T), shape=(v.shape[0],) * 2)
    n_sp, lab_sp = scipy.sparse.csgraph.connected_components(adj, directed=False)
    assert n_sp == 2
    np.testing.assert_array_equal(vlabel, lab_sp)


def _search_labels(n, pairs):
    """Each node's lowest reachable node, by a breadth-first search from every node in index order."""
    nbrs = [[] for _ in range(n)]
    for a, b in pairs.tolist():
        nbrs[a].append(b)
        nbrs[b].append(a)
    label = [-1] * n
    for s in range(n):
        if label[s] < 0:
            label[s], todo = s, [s]
            while todo:
                u = todo.pop()
                for v in nbrs[u]:
                    if label[v] < 0:
                        label[v] = s
                        todo.append(v)
    return np.array(label)


def test_component_labels_match_a_search_and_name_the_lowest_node():
    rng = np.random.default_rng(3)
    for n, k in ((1, 0), (50, 30), (500, 400), (2000, 2500)):
        pairs = rng.integers(0, n, size=(k, 2))
        lab = component_labels(n, pairs)
        np.testing.assert_array_equal(lab, _search_labels(n, pairs))   # lowest node of each group, as welding needs
        assert lab.dtype == np.int64


def _sorted_pairs(p):
    p = np.sort(np.asarray(p), axis=1)
    return p[np.lexsort((p[:, 1], p[:, 0]))]


def _defective_mesh():
    """An icosphere with a hole, a fin and a flipped triangle (every defect at once)."""
    m = icosphere(2)
    t = m.triangles.copy()
    t[10] = t[10, ::-1]
    t = np.delete(t, 50, axis=0)
    a, b = t[70, :2]
    v = np.concatenate([m.vertices, [[3.0, 0.0, 0.0]]])
    t = np.concatenate([t, [[a, b, v.shape[0] - 1]]])
    return Mesh(v, t)


@pytest.mark.parametrize("mesh", [icosphere(3), torus(1.0, 0.3, 20, 10), _defective_mesh()],
                         ids=["icosphere", "torus", "defective"])
def test_face_adjacency_matches_trimesh(mesh):
    he = build_halfedges(mesh.triangles, mesh.n_vertices)
    np.testing.assert_array_equal(face_adjacency(he), _sorted_pairs(_tm(mesh).face_adjacency))


@pytest.mark.parametrize("mesh", [torus(1.0, 0.3, 12, 6), _defective_mesh()], ids=["torus", "defective"])
def test_sharing_queries_match_linear_search(mesh):
    """The chapter's low-level task: triangles sharing an edge or a vertex, against the linear search."""
    he = build_halfedges(mesh.triangles, mesh.n_vertices)
    t = mesh.triangles
    tm = _tm(mesh)
    sets = [set(row.tolist()) for row in t]
    for f in range(0, len(t), 7):
        by_edge = [g for g in range(len(t)) if g != f and len(sets[f] & sets[g]) >= 2]
        by_vertex = [g for g in range(len(t)) if g != f and len(sets[f] & sets[g]) >= 1]
        assert triangles_sharing_edge(he, f).tolist() == by_edge
        assert triangles_sharing_vertex(he, f).tolist() == by_vertex
    vf = tm.vertex_faces
    for v in range(0, mesh.n_vertices, 5):
        assert vertex_faces(he, v).tolist() == sorted(x for x in vf[v] if x >= 0)


@pytest.mark.parametrize("mesh", [icosphere(2), torus(1.0, 0.3, 12, 6), _defective_mesh()],
                         ids=["icosphere", "torus", "defective"])
def test_one_ring_matches_trimesh_neighbours(mesh):
    he = build_halfedges(mesh.triangles, mesh.n_vertices)
    tm = _tm(mesh)
    nb = tm.vertex_neighbors
    rep = mesh_report(mesh)
    tri_set = {tuple(np.roll(row, -int(np.argmin(row))).tolist()) for row in mesh.triangles}
    for v in range(mesh.n_vertices):
        ring = vertex_one_ring(he, v)
        assert sorted(ring.tolist()) == sorted(nb[v])
        assert len(set(ring.tolist())) == ring.size
        if rep.coherent:
            # Ordered around v: (v, ring[i], ring[i+1]) is a triangle with the mesh's orientation.
            for i in range(ring.size):
                tri = (v, int(ring[i]), int(ring[(i + 1) % ring.size]))
                k = int(np.argmin(tri))
                assert tri[k:] + tri[:k] in tri_set


def test_input_errors():
    with pytest.raises(ValueError, match="triangles"):
        build_halfedges(np.zeros((3, 4), int))
    with pytest.raises(ValueError, match="negative"):
        build_halfedges([[0, 1, -1]])
    with pytest.raises(ValueError, match="only 3 vertices"):
        build_halfedges([[0, 1, 3]], n_vertices=3)
    with pytest.raises(ValueError, match="integer"):
        build_halfedges([[0.5, 1, 2]])
    he = build_halfedges(cube().triangles)
    with pytest.raises(ValueError, match="`f`"):
        triangles_sharing_edge(he, 12)
    with pytest.raises(ValueError, match="`v`"):
        vertex_one_ring(he, -1)


def test_empty_mesh_is_not_coherent():
    rep = mesh_report(Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64)))
    assert not rep.coherent and rep.problems == ("no triangles",)
    assert rep.edges == 0 and rep.components == 0


def test_several_holes_counted_by_loops_and_genus():
    mesh = icosphere(3)
    he0 = build_halfedges(mesh.triangles, mesh.n_vertices)
    centroids = np.asarray(mesh.vertices)[mesh.triangles].mean(1)
    far = int(np.argmin(centroids @ centroids[0]))  # the triangle opposite triangle 0
    g = int(he0.face[he0.twin[0]])  # the triangle across triangle 0's first edge
    t = np.delete(mesh.triangles, [0, g, far], axis=0)  # two adjacent triangles and one far away
    holed = Mesh(mesh.vertices, t)
    he = build_halfedges(t, mesh.n_vertices)
    loops = boundary_loops(he)
    assert sorted(lp.size for lp in loops) == [3, 4]
    rep = mesh_report(holed)
    assert rep.boundary_loops == 2 and rep.boundary_edges == 7
    assert rep.edges == 1920 - 1  # the edge between the two adjacent removed triangles is gone
    assert rep.euler_characteristic == 2 - 2  # χ = 2 − 2g − b for a sphere with b = 2 holes
    assert rep.component_reports[0].genus == 0  # a sphere with two holes
    assert len(_tm(holed).outline().entities) == 2
