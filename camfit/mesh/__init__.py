"""Meshes (LaValle §3.1): triangle meshes, half-edges, coherence report, inside/outside, shapes, OBJ/PLY I/O.
"""

from ._halfedge import HalfEdges as HalfEdges
from ._halfedge import boundary_loops as boundary_loops
from ._halfedge import build_halfedges as build_halfedges
from ._halfedge import connected_components as connected_components
from ._halfedge import edge_faces as edge_faces
from ._halfedge import face_adjacency as face_adjacency
from ._halfedge import triangles_sharing_edge as triangles_sharing_edge
from ._halfedge import triangles_sharing_vertex as triangles_sharing_vertex
from ._halfedge import vertex_faces as vertex_faces
from ._halfedge import vertex_one_ring as vertex_one_ring
from ._inside import InsideResult as InsideResult
from ._inside import inside_mesh as inside_mesh
from ._inside import winding_number as winding_number
from ._mesh import DegenerateTriangles as DegenerateTriangles
from ._mesh import Mesh as Mesh
from ._mesh import MeshProjection as MeshProjection
from ._mesh import WeldResult as WeldResult
from ._mesh import degenerate_triangles as degenerate_triangles
from ._mesh import make_mesh as make_mesh
from ._mesh import mesh_points as mesh_points
from ._mesh import project_mesh as project_mesh
from ._mesh import transform_mesh as transform_mesh
from ._mesh import triangle_areas as triangle_areas
from ._mesh import triangle_normals as triangle_normals
from ._mesh import weld_vertices as weld_vertices
from ._io import read_mesh as read_mesh
from ._io import read_obj as read_obj
from ._io import read_ply as read_ply
from ._io import write_mesh as write_mesh
from ._io import write_obj as write_obj
from ._io import write_ply as write_ply
from ._report import ComponentReport as ComponentReport
from ._report import MeshReport as MeshReport
from ._report import mesh_report as mesh_report
from ._shapes import cube as cube
from ._shapes import icosphere as icosphere
from ._shapes import torus as torus

# The public names are the ones imported above, one line each (the helpers stay in their private modules).
__all__ = [_n for _n in dict(globals()) if not _n.startswith("_")]
