"""Triangle meshes with shared vertices (§3.1, Fig. 3.2): the models that the chain moves and views.

A mesh is a vertex array ``(V, 3)`` and a triangle array ``(F, 3)`` of vertex
indices; each vertex is stored once and shared by the triangles around it (the
chapter's question 6). Triangles are counter-clockwise seen from the side their
normal points to (right-hand rule, ``n = (v1 − v0) × (v2 − v0)``).

Convention: the topology (``triangles``) is always a NumPy integer array — it
is discrete and never traced. ``vertices`` is a NumPy array after
``make_mesh`` and a JAX array after ``transform_mesh`` (so a fit can
differentiate through T_rb); the topology functions accept either.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._checks import check_trailing
from ._components import component_labels
from ..camera._projection import Projection, project
from ..camera._stereo import eye_from_world
from ..geometry._rigid import transform_points

Mat4 = Float[Array, "*batch 4 4"]


class Mesh(NamedTuple):
    """A triangle mesh: ``vertices`` (V, 3) floats and ``triangles`` (F, 3) vertex indices."""

    vertices: Float[np.ndarray, "V 3"] | Float[Array, "V 3"]
    triangles: Int[np.ndarray, "F 3"]

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_triangles(self) -> int:
        return int(self.triangles.shape[0])


def check_triangles(triangles, n_vertices: int | None = None, name: str = "triangles") -> np.ndarray:
    """Check that ``triangles`` is an (F, 3) array of integer indices in [0, n_vertices); return int64."""
    try:
        tri = np.asarray(triangles)
    except (TypeError, ValueError) as err:
        raise ValueError(f"argument `{name}` must be an (F, 3) array of vertex indices.") from err
    if tri.size == 0 and tri.ndim < 2:
        tri = tri.reshape(0, 3)
    if tri.ndim != 2 or tri.shape[1] != 3:
        raise ValueError(f"argument `{name}` must have shape (F, 3), got shape {tri.shape}.")
    if tri.dtype.kind not in "iu":
        if tri.dtype.kind == "f" and tri.size and np.all(np.isfinite(tri)) and np.all(tri == np.round(tri)):
            tri = tri.astype(np.int64)
        elif tri.size:
            raise ValueError(f"argument `{name}` must hold integer vertex indices, got dtype {tri.dtype}.")
    tri = tri.astype(np.int64, copy=False)
    if tri.size and tri.min() < 0:
        raise ValueError(f"argument `{name}` holds a negative vertex index ({tri.min()}).")
    if n_vertices is not None and tri.size and tri.max() >= n_vertices:
        raise ValueError(
            f"argument `{name}` refers to vertex {tri.max()} but the mesh has only {n_vertices} vertices."
        )
    return tri


def make_mesh(vertices: Float[np.ndarray, "V 3"], triangles: Int[np.ndarray, "F 3"]) -> Mesh:
    """A checked ``Mesh``: finite (V, 3) vertices (float dtype kept, integers → float64) and valid indices."""
    try:
        v = np.asarray(vertices)
    except (TypeError, ValueError) as err:
        raise ValueError("argument `vertices` must be a (V, 3) array of numbers.") from err
    if v.size == 0 and v.ndim < 2:
        v = v.reshape(0, 3)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"argument `vertices` must have shape (V, 3), got shape {v.shape}.")
    if v.dtype.kind in "iub":
        if v.dtype.kind == "b":
            raise ValueError(f"argument `vertices` must be real numbers, got dtype {v.dtype}.")
        v = v.astype(np.float64)
    elif v.dtype.kind != "f":
        raise ValueError(f"argument `vertices` must be real numbers, got dtype {v.dtype}.")
    if not np.all(np.isfinite(v)):
        raise ValueError("argument `vertices` holds NaN or infinite values.")
    return Mesh(v, check_triangles(triangles, v.shape[0]))


def triangle_normals(mesh: Mesh, normalize: bool = True) -> Float[np.ndarray, "F 3"]:
    """Normals (v1 − v0) × (v2 − v0); unit length when ``normalize`` (zero for zero-area triangles)."""
    v = np.asarray(mesh.vertices)
    t = mesh.triangles
    n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    if normalize:
        norm = np.linalg.norm(n, axis=-1, keepdims=True)
        n = np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)
    return n


def triangle_areas(mesh: Mesh) -> Float[np.ndarray, " F"]:
    """Area of each triangle, ½‖(v1 − v0) × (v2 − v0)‖."""
    return 0.5 * np.linalg.norm(triangle_normals(mesh, normalize=False), axis=-1)


class DegenerateTriangles(NamedTuple):
    """Indices of degenerate triangles.

    - ``repeated_index``: a vertex index appears twice (a topological defect:
      the triangle has a collapsed edge).
    - ``zero_area``: distinct indices but area ≤ ``area_tol`` (collinear or
      coincident vertices: a geometric defect).
    """

    repeated_index: Int[np.ndarray, " k"]
    zero_area: Int[np.ndarray, " m"]

    @property
    def count(self) -> int:
        return int(self.repeated_index.size + self.zero_area.size)


def degenerate_triangles(mesh: Mesh, area_tol: float = 0.0) -> DegenerateTriangles:
    """Report triangles with a repeated vertex index and triangles of area ≤ ``area_tol``."""
    if not np.isfinite(area_tol) or area_tol < 0:
        raise ValueError(f"argument `area_tol` must be a finite number ≥ 0, got {area_tol!r}.")
    t = mesh.triangles
    repeated = (t[:, 0] == t[:, 1]) | (t[:, 1] == t[:, 2]) | (t[:, 2] == t[:, 0])
    flat = (triangle_areas(mesh) <= area_tol) & ~repeated
    return DegenerateTriangles(np.flatnonzero(repeated), np.flatnonzero(flat))


class WeldResult(NamedTuple):
    """Result of ``weld_vertices``: the welded mesh, ``index_map`` (old vertex → new vertex), merge count."""

    mesh: Mesh
    index_map: Int[np.ndarray, " V"]
    merged: int


def weld_vertices(mesh: Mesh, tol: float = 0.0) -> WeldResult:
    """Merge vertices closer than ``tol`` (Euclidean) into one shared vertex (the chapter's question 6).

    Vertices are grouped by chaining: two vertices end up in one group when a
    path of vertices, each within ``tol`` of the next, joins them. Each group
    keeps the coordinates of its lowest-index vertex, and the welded vertices
    keep the order of those representatives. Triangles are re-indexed; a
    triangle whose corners merge becomes degenerate (see ``degenerate_triangles``),
    it is not dropped.
    """
    from scipy.spatial import cKDTree

    if not np.isfinite(tol) or tol < 0:
        raise ValueError(f"argument `tol` must be a finite number ≥ 0, got {tol!r}.")
    v = np.asarray(mesh.vertices)
    V = v.shape[0]
    if V == 0:
        return WeldResult(mesh, np.zeros(0, np.int64), 0)
    pairs = cKDTree(v).query_pairs(float(tol), output_type="ndarray").astype(np.int64)
    root = component_labels(V, pairs)  # root = lowest index in the group
    reps, index_map = np.unique(root, return_inverse=True)
    welded = Mesh(v[reps], index_map[mesh.triangles].astype(np.int64))
    return WeldResult(welded, index_map.astype(np.int64), int(V - reps.size))


def transform_mesh(T_world_model: Mat4, mesh: Mesh) -> Mesh:
    """Move a mesh by a rigid transform T_rb (3.21): vertices p → R p + t (``camfit.transform_points``).

    Returns a mesh whose vertices are a JAX array (differentiable in T); the
    triangles are shared. A proper rotation keeps the triangles' orientation.
    """
    T = check_trailing("T_world_model", T_world_model, (4, 4))
    if T.ndim != 2:
        raise ValueError(f"argument `T_world_model` must be one 4×4 matrix, got shape {tuple(T.shape)}.")
    return Mesh(transform_points(T, jnp.asarray(mesh.vertices)), mesh.triangles)


def mesh_points(mesh: Mesh, T_world_model: Mat4 | None = None) -> Float[Array, "V 3"]:
    """The mesh's vertices as the known 3D points of a fit (world frame when T_world_model is given)."""
    pts = jnp.asarray(mesh.vertices)
    if T_world_model is not None:
        pts = transform_points(check_trailing("T_world_model", T_world_model, (4, 4)), pts)
    return pts


class MeshProjection(NamedTuple):
    """Result of ``project_mesh``.

    - ``vertices``: ``camfit.Projection`` of every vertex (pixels, flags ``in_front``, ``in_frustum``).
    - ``triangle_in_frustum``: all three corners inside the frustum.
    - ``triangle_front_facing``: the triangle's normal side faces the eye (the
      eye lies on the side its counter-clockwise normal points to); for an
      outward-oriented closed mesh these are the triangles not culled as back faces.
    """

    vertices: Projection
    triangle_in_frustum: Bool[Array, " F"]
    triangle_front_facing: Bool[Array, " F"]


def project_mesh(mesh: Mesh, T_eye_world: Mat4, frustum, image_size, *, ipd=None, which: str = "cyclopean",
                 T_world_model: Mat4 | None = None) -> MeshProjection:
    """Project a mesh's vertices through the chain (3.41)/(3.51) with visibility flags (``camfit.project``).

    ``T_world_model`` is T_rb (model → world); the vertices are in the model frame when it is given.
    """
    pts = jnp.asarray(mesh.vertices)
    proj = project(pts, T_eye_world, frustum, image_size, ipd=ipd, which=which, T_world_model=T_world_model)
    E = eye_from_world(T_eye_world, ipd, which)
    if T_world_model is not None:
        E = E @ check_trailing("T_world_model", T_world_model, (4, 4))
    p_eye = transform_points(E.astype(pts.dtype), pts)
    t = mesh.triangles
    a, b, c = p_eye[t[:, 0]], p_eye[t[:, 1]], p_eye[t[:, 2]]
    n = jnp.cross(b - a, c - a)
    # The eye sits at the origin of its frame: front-facing when (eye − a)·n > 0.
    front = jnp.einsum("fi,fi->f", -a, n) > 0
    in_fr = proj.in_frustum
    tri_in = in_fr[t[:, 0]] & in_fr[t[:, 1]] & in_fr[t[:, 2]]
    return MeshProjection(proj, tri_in, front)
