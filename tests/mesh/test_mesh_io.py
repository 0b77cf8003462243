"""OBJ and PLY: round trips, files written by trimesh, files read by trimesh, and hand-written
files with the format's corners (polygons, extra properties and elements, big-endian, bad input)."""

import numpy as np
import pytest
import trimesh

from camfit.mesh._mesh import Mesh
from camfit.mesh._io import read_mesh, read_obj, read_ply, write_mesh, write_obj, write_ply
from camfit.mesh._shapes import icosphere, torus


@pytest.fixture(scope="module")
def shape():
    m = torus(1.0, 0.3, 12, 8)
    rng = np.random.default_rng(0)
    # Coordinates with all 53 bits in use, so only an exact writer round-trips them.
    return Mesh(np.asarray(m.vertices) + rng.uniform(-1e-3, 1e-3, m.vertices.shape), m.triangles)


@pytest.mark.parametrize("name,kw", [("m.obj", {}), ("m.ply", {"binary": True}), ("m.ply", {"binary": False})])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_round_trip_exact(tmp_path, shape, name, kw, dtype):
    mesh = Mesh(np.asarray(shape.vertices, dtype=dtype), shape.triangles)
    path = tmp_path / name
    write_mesh(path, mesh, **kw)
    back = read_mesh(path)
    np.testing.assert_array_equal(back.triangles, mesh.triangles)
    np.testing.assert_array_equal(back.vertices.astype(dtype), mesh.vertices)
    if name.endswith(".ply"):
        assert back.vertices.dtype == dtype
    # trimesh reads the same file to the same arrays.
    tm = trimesh.load(path, process=False)
    np.testing.assert_array_equal(tm.faces, mesh.triangles)
    np.testing.assert_allclose(tm.vertices, mesh.vertices, rtol=0, atol=1e-6 if dtype == np.float32 else 0)


@pytest.mark.parametrize("name,kw", [("t.ply", {}), ("t.ply", {"encoding": "ascii"}), ("t.obj", {})])
def test_reads_files_written_by_trimesh(tmp_path, shape, name, kw):
    tm = trimesh.Trimesh(shape.vertices, shape.triangles, process=False)
    path = tmp_path / name
    tm.export(path, **kw)
    back = read_mesh(path)
    np.testing.assert_array_equal(back.triangles, shape.triangles)
    # trimesh writes float32 PLY coordinates and 8-decimal OBJ coordinates.
    np.testing.assert_allclose(back.vertices, shape.vertices, rtol=0, atol=1e-7)


def test_reads_trimesh_ply_with_normals_and_colours(tmp_path):
    m = icosphere(1)
    tm = trimesh.Trimesh(m.vertices, m.triangles, process=False,
                         vertex_colors=np.tile([10, 20, 30, 255], (m.n_vertices, 1)))
    _ = tm.vertex_normals
    path = tmp_path / "c.ply"
    tm.export(path, include_attributes=True)
    header = path.read_bytes().split(b"end_header")[0]
    assert b"red" in header
    back = read_ply(path)
    np.testing.assert_array_equal(back.triangles, m.triangles)
    np.testing.assert_allclose(back.vertices, m.vertices, atol=1e-7)


def test_obj_polygons_indices_and_ignored_records(tmp_path):
    text = """# a unit square as one quad and a triangle, with texture and normal indices
o square
v 0 0 0
v 1 0 0
v 1 1 0 1.0
v 0 1 0 0.5 0.5 0.5
vt 0 0
vn 0 0 1
usemtl none
f 1/1/1 2/1/1 3/1/1 4/1/1
v 0.5 0.5 1
f -5//1 -4//1 -1//1
l 1 2
"""
    path = tmp_path / "q.obj"
    path.write_text(text)
    m = read_obj(path)
    np.testing.assert_array_equal(m.triangles, [[0, 1, 2], [0, 2, 3], [0, 1, 4]])
    np.testing.assert_array_equal(m.vertices[4], [0.5, 0.5, 1.0])


def _ply_header(fmt, nv, nf, extra_vertex="", extra_face="", extra_elements=""):
    return (f"ply\nformat {fmt} 1.0\ncomment test\nelement vertex {nv}\n"
            f"property float x\nproperty float y\nproperty float z\n{extra_vertex}"
            f"element face {nf}\nproperty list uchar int vertex_indices\n{extra_face}"
            f"{extra_elements}end_header\n").encode()


def test_ply_ascii_polygons_extra_properties_and_elements(tmp_path):
    body = "0 0 0 255\n1 0 0 255\n1 1 0 255\n0 1 0 255\n4 0 1 2 3 7\n3 0 1 3 8\n0 1\n"
    data = _ply_header("ascii", 4, 2, "property uchar alpha\n", "property int tag\n",
                       "element edge 1\nproperty int vertex1\nproperty int vertex2\n") + body.encode()
    path = tmp_path / "a.ply"
    path.write_bytes(data)
    m = read_ply(path)
    np.testing.assert_array_equal(m.triangles, [[0, 1, 2], [0, 2, 3], [0, 1, 3]])
    np.testing.assert_array_equal(m.vertices, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])


@pytest.mark.parametrize("endian,fmt", [("<", "binary_little_endian"), (">", "binary_big_endian")])
def test_ply_binary_mixed_polygons_and_endianness(tmp_path, endian, fmt):
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 1]], dtype=endian + "f4")
    extra = np.arange(5, dtype=endian + "f8")  # a double property after z
    vert = np.zeros(5, dtype=[("xyz", endian + "f4", (3,)), ("q", endian + "f8")])
    vert["xyz"], vert["q"] = v, extra
    faces = b""
    for poly in ([0, 1, 2, 3], [0, 1, 4], [1, 2, 4]):
        faces += np.uint8(len(poly)).tobytes() + np.asarray(poly, dtype=endian + "i4").tobytes()
    data = _ply_header(fmt, 5, 3, "property double q\n") + vert.tobytes() + faces
    path = tmp_path / "b.ply"
    path.write_bytes(data)
    m = read_ply(path)
    np.testing.assert_array_equal(m.triangles, [[0, 1, 2], [0, 2, 3], [0, 1, 4], [1, 2, 4]])
    np.testing.assert_array_equal(m.vertices, v.astype(np.float32))
    # trimesh reads only lists of one length; with triangles only it and we agree on the same layout.
    tri_faces = b"".join(np.uint8(3).tobytes() + np.asarray(f, dtype=endian + "i4").tobytes()
                         for f in ([0, 1, 4], [1, 2, 4], [2, 3, 4]))
    path3 = tmp_path / "b3.ply"
    path3.write_bytes(_ply_header(fmt, 5, 3, "property double q\n") + vert.tobytes() + tri_faces)
    tm, ours = trimesh.load(path3, process=False), read_ply(path3)
    np.testing.assert_array_equal(ours.triangles, tm.faces)
    np.testing.assert_array_equal(ours.vertices, tm.vertices)


def test_bad_files_raise_one_sentence(tmp_path):
    with pytest.raises(ValueError, match="cannot be read"):
        read_mesh(tmp_path / "missing.obj")
    with pytest.raises(ValueError, match=r"\.obj or \.ply"):
        read_mesh(tmp_path / "x.stl")
    p = tmp_path / "notply.ply"
    p.write_bytes(b"solid x\n")
    with pytest.raises(ValueError, match="not a PLY file"):
        read_ply(p)
    p = tmp_path / "short.ply"
    p.write_bytes(_ply_header("binary_little_endian", 3, 1) + b"\x00" * 10)
    with pytest.raises(ValueError, match="ends early"):
        read_ply(p)
    p = tmp_path / "range.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n")
    with pytest.raises(ValueError, match="does not define"):
        read_obj(p)
    p = tmp_path / "badv.obj"
    p.write_text("v 0 0\n")
    with pytest.raises(ValueError, match="line 1"):
        read_obj(p)
    p = tmp_path / "noface.ply"
    p.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n0\n")
    with pytest.raises(ValueError, match="x, y, z"):
        read_ply(p)


def test_written_files_keep_shared_vertices(tmp_path):
    # The file has V 'v' lines and F 'f' lines (no duplicated coordinates); binary PLY has the exact size.
    m = icosphere(2)
    p = tmp_path / "s.obj"
    write_obj(p, m)
    lines = p.read_text().splitlines()
    assert sum(ln.startswith("v ") for ln in lines) == m.n_vertices
    assert sum(ln.startswith("f ") for ln in lines) == m.n_triangles
    write_ply(tmp_path / "s.ply", m)
    data = (tmp_path / "s.ply").read_bytes()
    body = data[data.index(b"end_header\n") + len(b"end_header\n"):]
    assert len(body) == m.n_vertices * 3 * 8 + m.n_triangles * (1 + 3 * 4)  # doubles; uchar count + 3 ints
