"""Inside/outside by the generalised winding number, against analytic solids (sphere, torus, cube).

Points closer to the analytic surface than the mesh's largest deviation from it
(plus a margin) are left out: there the polygonal mesh and the smooth solid
honestly disagree.
"""

import numpy as np
import pytest

from camfit.mesh._inside import inside_mesh, winding_number
from camfit.mesh._mesh import Mesh
from camfit.mesh._shapes import cube, icosphere, torus


def _plane_distances(mesh):
    v = np.asarray(mesh.vertices)
    t = mesh.triangles
    n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return np.einsum("fi,fi->f", n, v[t[:, 0]])


def test_sphere_against_analytic_ball():
    mesh = icosphere(3)
    sag = 1.0 - _plane_distances(mesh).min()  # deepest point of a face below the unit sphere
    margin = sag + 0.005
    assert margin < 0.02
    rng = np.random.default_rng(1)
    p = rng.uniform(-1.2, 1.2, size=(4000, 3))
    d = np.linalg.norm(p, axis=1)
    keep = np.abs(d - 1.0) > margin
    res = inside_mesh(mesh, p)
    assert res.defined and res.reason == ""
    assert keep.sum() > 3500 and 0.2 < (d[keep] < 1).mean() < 0.8
    np.testing.assert_array_equal(res.inside[keep], d[keep] < 1.0)
    # Away from the surface the winding number is an integer to rounding.
    np.testing.assert_allclose(res.winding[keep], np.where(d[keep] < 1, 1.0, 0.0), atol=1e-9)


def test_torus_against_analytic_torus():
    R, r, nu, nv = 1.0, 0.4, 48, 24
    mesh = torus(R, r, nu, nv)
    # Largest gap between the polygonal and the smooth torus: the chord sags of both circles.
    margin = r * (1 - np.cos(np.pi / nv)) + (R + r) * (1 - np.cos(np.pi / nu)) + 0.005
    rng = np.random.default_rng(2)
    p = rng.uniform([-1.5, -0.5, -1.5], [1.5, 0.5, 1.5], size=(3000, 3))
    s = np.hypot(np.hypot(p[:, 0], p[:, 2]) - R, p[:, 1])  # distance from the tube's centre circle
    keep = np.abs(s - r) > margin
    res = inside_mesh(mesh, p)
    assert res.defined
    assert keep.sum() > 2700 and 0.2 < (s[keep] < r).mean() < 0.8
    np.testing.assert_array_equal(res.inside[keep], s[keep] < r)
    # The hole of the torus is outside.
    assert not inside_mesh(mesh, [[0.0, 0.0, 0.0]]).inside[0]


def test_cube_exact_and_batch_shape():
    mesh = cube(1.0)
    rng = np.random.default_rng(3)
    p = rng.uniform(-0.8, 0.8, size=(20, 50, 3))
    m = np.abs(p).max(-1)
    keep = np.abs(m - 0.5) > 1e-6
    res = inside_mesh(mesh, p)
    assert res.inside.shape == (20, 50) and res.winding.shape == (20, 50)
    np.testing.assert_array_equal(res.inside[keep], (m < 0.5)[keep])


def test_inward_orientation_gives_minus_one_and_same_answer():
    mesh = icosphere(2)
    flipped = Mesh(mesh.vertices, mesh.triangles[:, ::-1].copy())
    p = np.array([[0.0, 0.0, 0.0], [0.3, -0.2, 0.1], [2.0, 0.0, 0.0]])
    res = inside_mesh(flipped, p)
    assert res.defined
    np.testing.assert_allclose(res.winding, [-1.0, -1.0, 0.0], atol=1e-12)
    np.testing.assert_array_equal(res.inside, [True, True, False])


def test_two_nested_shells_count_twice():
    outer, inner = icosphere(2, radius=2.0), icosphere(2, radius=1.0)
    v = np.concatenate([outer.vertices, inner.vertices])
    mesh = Mesh(v, np.concatenate([outer.triangles, inner.triangles + outer.n_vertices]))
    w = winding_number(np.array([[0.0, 0.0, 0.0], [1.5, 0.0, 0.0], [3.0, 0.0, 0.0]]), mesh)
    np.testing.assert_allclose(w, [2.0, 1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("defect", ["hole", "fin", "flip"])
def test_incoherent_mesh_gives_undefined(defect):
    mesh = icosphere(2)
    v, t = np.asarray(mesh.vertices), mesh.triangles.copy()
    if defect == "hole":
        t = np.delete(t, 3, axis=0)
        word = "boundary"
    elif defect == "fin":
        v = np.concatenate([v, [[3.0, 0.0, 0.0]]])
        t = np.concatenate([t, [[t[0, 0], t[0, 1], len(v) - 1]]])
        word = "non-manifold"
    else:
        t[3] = t[3, ::-1]
        word = "inconsistently oriented"
    res = inside_mesh(Mesh(v, t), [[0.0, 0.0, 0.0]])
    assert not res.defined and res.inside is None and res.winding is None
    assert "not coherent" in res.reason and word in res.reason


def test_hole_gives_fractional_winding_number():
    # The generalised winding number of an open surface is not an integer: why the answer is withheld.
    mesh = icosphere(1)
    t = mesh.triangles[np.asarray(mesh.vertices)[mesh.triangles].mean(1)[:, 2] < 0.0]  # the lower hemisphere
    w = winding_number([[0.0, 0.0, 0.0]], Mesh(mesh.vertices, t))
    assert 0.3 < w[0] < 0.7


def test_points_on_vertices_are_finite():
    mesh = icosphere(1)
    w = winding_number(np.asarray(mesh.vertices), mesh)
    assert np.all(np.isfinite(w))


def test_points_argument_checked():
    with pytest.raises(ValueError, match="`points`"):
        inside_mesh(cube(), [[0.0, 0.0]])
    with pytest.raises(ValueError, match="NaN"):
        inside_mesh(cube(), [[0.0, np.nan, 0.0]])
