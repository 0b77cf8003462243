"""Meshes: checks, welding, degenerate triangles, rigid motion and projection through the chain.

References: brute-force pairwise distances (welding), scipy's Rotation (T_rb),
cv2.projectPoints with camfit.eye_to_opencv (pixels), the analytic visible cap of a
sphere (front-facing triangles), and closed-form areas.
"""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.distance import cdist
from scipy.spatial.transform import Rotation

import camfit
from camfit.mesh._mesh import (
    Mesh,
    degenerate_triangles,
    make_mesh,
    mesh_points,
    project_mesh,
    transform_mesh,
    triangle_areas,
    triangle_normals,
    weld_vertices,
)
from camfit.mesh._report import mesh_report
from camfit.mesh._shapes import cube, icosphere, torus


def _soup(mesh):
    """Every triangle with its own three vertices: the polygon soup of the chapter."""
    v = np.asarray(mesh.vertices)[mesh.triangles.reshape(-1)]
    return Mesh(v, np.arange(v.shape[0]).reshape(-1, 3))


def test_make_mesh_checks():
    m = make_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    assert m.vertices.dtype == np.float64 and m.triangles.dtype == np.int64
    assert make_mesh(np.zeros((3, 3), np.float32), [[0, 1, 2]]).vertices.dtype == np.float32
    with pytest.raises(ValueError, match="`vertices` must have shape"):
        make_mesh(np.zeros((3, 2)), [[0, 1, 2]])
    with pytest.raises(ValueError, match="NaN"):
        make_mesh([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    with pytest.raises(ValueError, match="refers to vertex 3"):
        make_mesh(np.zeros((3, 3)), [[0, 1, 3]])
    with pytest.raises(ValueError, match="`triangles` must have shape"):
        make_mesh(np.zeros((3, 3)), [0, 1, 2])


def test_areas_and_normals_closed_form():
    c = cube(2.0)
    np.testing.assert_allclose(triangle_areas(c), np.full(12, 2.0), rtol=0, atol=1e-15)
    n = triangle_normals(c)
    centroids = np.asarray(c.vertices)[c.triangles].mean(1)
    # Outward: each normal is the axis of the face its centroid lies on.
    axis = np.argmax(np.abs(centroids), 1)
    expected = np.zeros((12, 3))
    expected[np.arange(12), axis] = np.sign(centroids[np.arange(12), axis])
    np.testing.assert_allclose(n, expected, atol=1e-15)
    # Sphere: total area approaches 4π from below.
    a = triangle_areas(icosphere(4)).sum()
    assert 4 * np.pi * 0.99 < a < 4 * np.pi


def test_weld_polygon_soup_back_to_shared_vertices():
    ico = icosphere(2)
    soup = _soup(ico)
    rng = np.random.default_rng(0)
    noisy = Mesh(soup.vertices + rng.uniform(-1e-7, 1e-7, soup.vertices.shape), soup.triangles)
    assert not mesh_report(noisy).coherent  # the soup: every edge is a boundary edge
    res = weld_vertices(noisy, tol=1e-5)
    assert res.mesh.n_vertices == ico.n_vertices
    assert res.merged == soup.n_vertices - ico.n_vertices
    rep = mesh_report(res.mesh)
    assert rep.coherent and rep.euler_characteristic == 2
    # Each welded vertex sits within tol of the original shared vertex it stands for.
    orig_index = ico.triangles.reshape(-1)
    d = np.linalg.norm(res.mesh.vertices[res.index_map] - np.asarray(ico.vertices)[orig_index], axis=1)
    assert d.max() < 1e-6
    # The groups are exactly those of the brute-force pairwise distance graph.
    close = cdist(noisy.vertices, noisy.vertices) <= 1e-5
    same = res.index_map[:, None] == res.index_map[None, :]
    np.testing.assert_array_equal(same, close)


def test_weld_keeps_lowest_index_and_order_and_tolerance_zero():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 0], [0, 1, 0], [1, 0, 1e-3]], float)
    t = np.array([[0, 1, 3], [2, 3, 4]])
    exact = weld_vertices(Mesh(v, t), 0.0)
    assert exact.merged == 1
    np.testing.assert_array_equal(exact.index_map, [0, 1, 0, 2, 3])
    np.testing.assert_array_equal(exact.mesh.triangles, [[0, 1, 2], [0, 2, 3]])
    loose = weld_vertices(Mesh(v, t), 2e-3)
    np.testing.assert_array_equal(loose.index_map, [0, 1, 0, 2, 1])
    np.testing.assert_array_equal(loose.mesh.vertices, v[[0, 1, 3]])
    np.testing.assert_array_equal(loose.mesh.triangles, [[0, 1, 2], [0, 2, 1]])
    assert degenerate_triangles(loose.mesh).count == 0
    with pytest.raises(ValueError, match="`tol`"):
        weld_vertices(Mesh(v, t), -1.0)


def test_welding_can_collapse_a_triangle_and_it_is_reported():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1e-4, 0], [0, 1, 0]], float)
    t = np.array([[0, 1, 2], [0, 2, 3]])
    res = weld_vertices(Mesh(v, t), 1e-3)
    deg = degenerate_triangles(res.mesh)
    np.testing.assert_array_equal(deg.repeated_index, [0])
    assert mesh_report(res.mesh).degenerate_triangles == 1


def test_degenerate_triangles_report():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [0, 1, 0]], float)
    t = np.array([[0, 1, 3], [0, 1, 2], [0, 0, 3], [3, 4, 1], [1, 3, 0]])
    deg = degenerate_triangles(Mesh(v, t))
    np.testing.assert_array_equal(deg.repeated_index, [2])  # index 0 twice
    np.testing.assert_array_equal(deg.zero_area, [1, 3])  # collinear; coincident vertices 3 and 4
    assert deg.count == 3
    rep = mesh_report(Mesh(v, t))
    assert rep.degenerate_triangles == 1 and rep.zero_area_triangles == 2


def test_transform_mesh_matches_scipy_rotation():
    m = torus(1.0, 0.3, 10, 6)
    rot = Rotation.from_rotvec([0.3, -1.1, 0.7])
    t = np.array([0.5, -2.0, 3.0])
    T = camfit.rigid_transform(jnp.asarray(rot.as_matrix()), jnp.asarray(t))
    moved = transform_mesh(T, m)
    np.testing.assert_allclose(np.asarray(moved.vertices), rot.apply(m.vertices) + t, atol=1e-14)
    assert moved.triangles is m.triangles
    rep0, rep1 = mesh_report(m), mesh_report(moved)
    assert rep1.coherent and rep1.volume == pytest.approx(rep0.volume, rel=1e-12)  # a proper rotation
    np.testing.assert_allclose(np.asarray(mesh_points(m, T)), np.asarray(moved.vertices), atol=0)
    with pytest.raises(ValueError, match="T_world_model"):
        transform_mesh(jnp.eye(3), m)


def test_mesh_points_are_differentiable_known_points():
    m = cube()

    def loss(t):
        return jnp.sum(mesh_points(m, camfit.geometry.translation_matrix(t)) ** 2)

    t = jnp.array([0.1, 0.2, -0.3])
    g = jax.grad(loss)(t)
    # d/dt Σ‖v + t‖² = 2 Σ (v + t) = 2·8·t (the cube's vertices sum to zero).
    np.testing.assert_allclose(np.asarray(g), 16 * np.asarray(t), atol=1e-13)


def test_project_mesh_matches_opencv_and_visible_cap():
    sphere = icosphere(3)
    eye = np.array([0.3, 0.2, 5.0])
    T_eye_world = camfit.look_at(jnp.asarray(eye), jnp.zeros(3), jnp.array([0.0, 1.0, 0.0]))
    frustum = camfit.make_frustum(-0.2, 0.2, -0.15, 0.15, -0.5, -100.0)
    size = (640, 480)
    T_rb = camfit.geometry.translation_matrix(jnp.array([0.1, -0.05, 0.0]))
    mp = project_mesh(sphere, T_eye_world, frustum, size, T_world_model=T_rb)
    cam = camfit.eye_to_opencv(T_eye_world, frustum, size)
    world = np.asarray(sphere.vertices) + [0.1, -0.05, 0.0]
    ref, _ = cv2.projectPoints(world, np.asarray(cam.rvec), np.asarray(cam.tvec), np.asarray(cam.K), None)
    np.testing.assert_allclose(np.asarray(mp.vertices.pixels), ref.reshape(-1, 2), atol=1e-9)
    assert bool(np.all(mp.vertices.in_front)) and bool(np.all(mp.triangle_in_frustum))
    # Analytic: a tangent plane at unit normal n of the sphere (centre c) faces the eye iff n·(e − c) > 1.
    # The flat triangle's normal differs from its centroid direction a little: keep a margin.
    c = np.array([0.1, -0.05, 0.0])
    n = triangle_normals(Mesh(world, sphere.triangles))
    s = n @ (eye - c)
    clear = np.abs(s - 1.0) > 0.2
    assert clear.mean() > 0.8
    np.testing.assert_array_equal(np.asarray(mp.triangle_front_facing)[clear], (s > 1.0)[clear])
    # Stereo: the left eye's vertices match OpenCV's left camera too.
    mpl = project_mesh(sphere, T_eye_world, frustum, size, ipd=0.064, which="left", T_world_model=T_rb)
    caml = camfit.eye_to_opencv(T_eye_world, frustum, size, ipd=0.064, which="left")
    refl, _ = cv2.projectPoints(world, np.asarray(caml.rvec), np.asarray(caml.tvec), np.asarray(caml.K), None)
    np.testing.assert_allclose(np.asarray(mpl.vertices.pixels), refl.reshape(-1, 2), atol=1e-9)


def test_project_mesh_flags_vertices_behind_the_eye():
    m = cube(1.0, center=(0.0, 0.0, 0.0))
    up = jnp.array([0.0, 1.0, 0.0])
    T_eye_world = camfit.look_at(jnp.array([0.0, 0.0, 0.2]), jnp.array([0.0, 0.0, -1.0]), up)
    frustum = camfit.make_frustum(-0.1, 0.1, -0.1, 0.1, -0.1, -10.0)
    mp = project_mesh(m, T_eye_world, frustum, (100, 100))
    z = np.asarray(m.vertices)[:, 2]
    np.testing.assert_array_equal(np.asarray(mp.vertices.in_front), z < 0.2)
    assert np.all(np.isnan(np.asarray(mp.vertices.pixels)[z > 0.2]))
    # Only the far face z = −0.5 lies wholly in the 90° frustum (|x|/|z_eye| = 0.5/0.7 < 1).
    far = np.all(z[m.triangles] < 0, axis=1)
    assert far.sum() == 2
    np.testing.assert_array_equal(np.asarray(mp.triangle_in_frustum), far)
    # The eye is inside the closed, outward-oriented cube: it sees only back faces.
    assert not bool(np.any(mp.triangle_front_facing))
    outside = project_mesh(m, camfit.look_at(jnp.array([0.0, 0.0, 3.0]), jnp.zeros(3), up), frustum, (100, 100))
    # From (0, 0, 3) only the face z = +0.5 faces the eye.
    np.testing.assert_array_equal(np.asarray(outside.triangle_front_facing), np.all(z[m.triangles] > 0, axis=1))


def test_shapes_geometry_and_argument_checks():
    s = icosphere(2, radius=2.5)
    np.testing.assert_allclose(np.linalg.norm(s.vertices, axis=1), 2.5, rtol=1e-15)
    R, r = 2.0, 0.5
    t = torus(R, r, 20, 10)
    v = np.asarray(t.vertices)
    # Every vertex lies on the analytic torus around the y axis.
    np.testing.assert_allclose(np.hypot(np.hypot(v[:, 0], v[:, 2]) - R, v[:, 1]), r, rtol=1e-14)
    assert (t.n_vertices, t.n_triangles) == (200, 400)
    c = cube(2.0, center=(1.0, 2.0, 3.0))
    np.testing.assert_allclose(np.asarray(c.vertices).min(0), [0, 1, 2])
    np.testing.assert_allclose(np.asarray(c.vertices).max(0), [2, 3, 4])
    assert mesh_report(c).volume == pytest.approx(8.0, rel=1e-15)
    with pytest.raises(ValueError, match="`r`"):
        torus(1.0, 1.0)
    with pytest.raises(ValueError, match="`n_minor`"):
        torus(1.0, 0.5, 8, 2)
    with pytest.raises(ValueError, match="`subdivisions`"):
        icosphere(-1)
    with pytest.raises(ValueError, match="`size`"):
        cube(0.0)
