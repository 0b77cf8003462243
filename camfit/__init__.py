"""camfit: differentiable camera models and camera fitting in JAX.

The geometry is that of chapter 3 of LaValle's *Virtual Reality* (equation
numbers (3.N) in the docstrings are the chapter's); the conventions and the
exact map to OpenCV are in docs/conventions.md, the layout in
docs/architecture.md. Every public name is re-exported here and offered by its
subpackage: ``camfit.geometry``, ``camfit.camera``, ``camfit.mesh``,
``camfit.fit``, ``camfit.calib``, ``camfit.display``.
"""

from importlib.metadata import PackageNotFoundError as _PackageNotFoundError
from importlib.metadata import version as _version

import gc as _gc

# The subpackages' imports (JAX's with them) make about a million objects that live as long as the process:
# the cyclic garbage collector's passes over them were ~8 % of the import (76 ms of 0.92 s, gc's callbacks).
# It is off while they load, and back as it was after.
_GC_WAS_ON = _gc.isenabled()
_gc.disable()
try:
    # JAX's persistent compilation cache, on unless CAMFIT_NO_CACHE=1: a second Python process compiles
    # nothing camfit compiled before (camfit/_compile_cache.py says where it lives and how to move it).
    from ._compile_cache import enable_default_cache as _enable_default_cache

    _enable_default_cache()
    from . import calib as calib
    from . import display as display
    from . import camera as camera
    from . import fit as fit  # the subpackage, callable as camfit.fit(problem, model) (camfit/fit/__init__.py)
    from . import geometry as geometry
    from . import mesh as mesh
finally:
    if _GC_WAS_ON:
        _gc.enable()

# geometry
from .geometry import YawPitchRoll as YawPitchRoll
from .geometry import gimbal_tolerance as gimbal_tolerance
from .geometry import matrix_to_ypr as matrix_to_ypr
from .geometry import rotation_pitch as rotation_pitch
from .geometry import rotation_roll as rotation_roll
from .geometry import rotation_yaw as rotation_yaw
from .geometry import ypr_to_matrix as ypr_to_matrix
from .geometry import quat_canonical as quat_canonical
from .geometry import quat_conjugate as quat_conjugate
from .geometry import quat_exp as quat_exp
from .geometry import quat_from_axis_angle as quat_from_axis_angle
from .geometry import quat_from_matrix as quat_from_matrix
from .geometry import quat_identity as quat_identity
from .geometry import quat_inverse as quat_inverse
from .geometry import quat_log as quat_log
from .geometry import quat_multiply as quat_multiply
from .geometry import quat_normalize as quat_normalize
from .geometry import quat_rotate as quat_rotate
from .geometry import quat_slerp as quat_slerp
from .geometry import quat_to_axis_angle as quat_to_axis_angle
from .geometry import quat_to_matrix as quat_to_matrix
from .geometry import compose as compose
from .geometry import rigid_inverse as rigid_inverse
from .geometry import rigid_rotation as rigid_rotation
from .geometry import rigid_transform as rigid_transform
from .geometry import rigid_translation as rigid_translation
from .geometry import transform_points as transform_points
from .geometry import translation_matrix as translation_matrix
from .geometry import LinearMapKind as LinearMapKind
from .geometry import classify_linear_map as classify_linear_map
from .geometry import rotation_2d as rotation_2d
from .geometry import matrix_to_rotvec as matrix_to_rotvec
from .geometry import rotation_angle as rotation_angle
from .geometry import rotvec_to_matrix as rotvec_to_matrix
# camera
from .camera import eye_transform as eye_transform
from .camera import look_at as look_at
from .camera import look_at_rotation as look_at_rotation
from .camera import FOV_FIELDS as FOV_FIELDS
from .camera import FRUSTUM_FIELDS as FRUSTUM_FIELDS
from .camera import check_frustum as check_frustum
from .camera import fov_to_frustum as fov_to_frustum
from .camera import frustum_to_fov as frustum_to_fov
from .camera import make_frustum as make_frustum
from .camera import OpenCVCamera as OpenCVCamera
from .camera import eye_to_opencv as eye_to_opencv
from .camera import frustum_to_intrinsics as frustum_to_intrinsics
from .camera import intrinsics_to_frustum as intrinsics_to_frustum
from .camera import opencv_to_eye as opencv_to_eye
from .camera import opencv_to_seed_pixels as opencv_to_seed_pixels
from .camera import seed_to_opencv_pixels as seed_to_opencv_pixels
from .camera import Projection as Projection
from .camera import box_to_cube_matrix as box_to_cube_matrix
from .camera import canonical_view_matrix as canonical_view_matrix
from .camera import chain_matrix as chain_matrix
from .camera import homogeneous_divide as homogeneous_divide
from .camera import orthographic_project as orthographic_project
from .camera import perspective_matrix as perspective_matrix
from .camera import perspective_project as perspective_project
from .camera import project as project
from .camera import viewport_matrix as viewport_matrix
from .camera import EYES as EYES
from .camera import stereo_eye_transform as stereo_eye_transform
from .camera import stereo_offset as stereo_offset
from .camera import DIST_FIELDS as DIST_FIELDS
from .camera import DIST_MODELS as DIST_MODELS
from .camera import RadialMonotonicity as RadialMonotonicity
from .camera import Undistortion as Undistortion
from .camera import dist_to_8 as dist_to_8
from .camera import distort_normalized as distort_normalized
from .camera import max_normalized_radius as max_normalized_radius
from .camera import normalized_to_pixels as normalized_to_pixels
from .camera import pixels_to_normalized as pixels_to_normalized
from .camera import project_opencv as project_opencv
from .camera import radial_monotonic_limit as radial_monotonic_limit
from .camera import radial_monotonic_over_image as radial_monotonic_over_image
from .camera import undistort_normalized as undistort_normalized
from .camera import undistort_pixels as undistort_pixels
# mesh
from .mesh import HalfEdges as HalfEdges
from .mesh import boundary_loops as boundary_loops
from .mesh import build_halfedges as build_halfedges
from .mesh import connected_components as connected_components
from .mesh import edge_faces as edge_faces
from .mesh import face_adjacency as face_adjacency
from .mesh import triangles_sharing_edge as triangles_sharing_edge
from .mesh import triangles_sharing_vertex as triangles_sharing_vertex
from .mesh import vertex_faces as vertex_faces
from .mesh import vertex_one_ring as vertex_one_ring
from .mesh import InsideResult as InsideResult
from .mesh import inside_mesh as inside_mesh
from .mesh import winding_number as winding_number
from .mesh import DegenerateTriangles as DegenerateTriangles
from .mesh import Mesh as Mesh
from .mesh import MeshProjection as MeshProjection
from .mesh import WeldResult as WeldResult
from .mesh import degenerate_triangles as degenerate_triangles
from .mesh import make_mesh as make_mesh
from .mesh import mesh_points as mesh_points
from .mesh import project_mesh as project_mesh
from .mesh import transform_mesh as transform_mesh
from .mesh import triangle_areas as triangle_areas
from .mesh import triangle_normals as triangle_normals
from .mesh import weld_vertices as weld_vertices
from .mesh import read_mesh as read_mesh
from .mesh import read_obj as read_obj
from .mesh import read_ply as read_ply
from .mesh import write_mesh as write_mesh
from .mesh import write_obj as write_obj
from .mesh import write_ply as write_ply
from .mesh import ComponentReport as ComponentReport
from .mesh import MeshReport as MeshReport
from .mesh import mesh_report as mesh_report
from .mesh import cube as cube
from .mesh import icosphere as icosphere
from .mesh import torus as torus
# fit
from .fit import FitResult as FitResult
from .fit import fit_arrays as fit_arrays
from .fit import fit_batch as fit_batch
from .fit import fit_params as fit_params
from .fit import FitModel as FitModel
from .fit import FitProblem as FitProblem
from .fit import FitStructure as FitStructure
from .fit import make_problem as make_problem
from .fit import result_to_dict as result_to_dict
from .fit import SOLVERS as SOLVERS
from .fit import FastProjection as FastProjection
from .fit import PoseFitResult as PoseFitResult
from .fit import fit_pose_batch as fit_pose_batch
from .fit import project_fast as project_fast
# calib
from .calib import StereoCalibration as StereoCalibration
from .calib import Calibration as Calibration
from .calib import board_object_points as board_object_points
from .calib import calibrate_camera as calibrate_camera
from .calib import calibrate_stereo as calibrate_stereo
from .calib import detect_corners as detect_corners
from .calib import load_stored_corners as load_stored_corners
from .calib import run_calibration as run_calibration
from .calib import sample_stereo_9x6 as sample_stereo_9x6
from .calib import calibrate_stereo_fast as calibrate_stereo_fast
from .calib import calibrate_camera_fast as calibrate_camera_fast
from .calib import CameraCalibration as CameraCalibration
from .calib import read_opencv_yaml as read_opencv_yaml
from .calib import write_opencv_yaml as write_opencv_yaml
from .calib import stereo_rectify as stereo_rectify
# display
from .display import DisplayCalibration as DisplayCalibration
from .display import DisplayEye as DisplayEye
from .display import DisplayScreen as DisplayScreen
from .display import calibrate_display as calibrate_display
# devices (docs/scaling.md)
from ._sharding import shard_batch as shard_batch

try:
    __version__ = _version("camfit")
except _PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

