"""camfit: differentiable camera models and camera fitting in JAX.

The geometry is that of chapter 3 of LaValle's *Virtual Reality* (equation
numbers (3.N) in the docstrings are the chapter's); the conventions and the
exact map to OpenCV are in docs/conventions.md, the layout in
docs/architecture.md. ``__all__`` holds what the tour (README.md) and a
calibration script need; every name lives in its subpackage (``camfit.geometry``,
``camfit.camera``, ``camfit.mesh``, ``camfit.fit``, ``camfit.calib``, ``camfit.display``),
where the rest is reached. The other names this module offered before still work for one
release, with a DeprecationWarning naming their subpackage's spelling.
"""

from importlib.metadata import PackageNotFoundError as _PackageNotFoundError
from importlib.metadata import version as _version

import gc as _gc

from ._deprecated import moved_getattr as _moved_getattr

# The subpackages' imports (JAX's with them) make about a million objects that live as long as the process, and
# the cyclic garbage collector's passes over them would only slow the import (BENCHMARKS.md): it is
# off while they load, and back as it was after.
_GC_WAS_ON = _gc.isenabled()
_gc.disable()
try:
    # JAX's persistent compilation cache, on unless CAMFIT_NO_CACHE=1: a second Python process compiles
    # nothing camfit compiled before (camfit/_compile_cache.py says where it lives and how to move it).
    from ._compile_cache import enable_default_cache as _enable_default_cache
    from ._compile_cache import preload_lapack as _preload_lapack

    _enable_default_cache()
    _preload_lapack()   # JAX's LAPACK kernels, for the first fit, without importing all of scipy.linalg
    from . import camera as camera
    from . import fit as fit  # the subpackage, callable as camfit.fit(problem, model) (camfit/fit/__init__.py)
    from . import geometry as geometry
finally:
    if _GC_WAS_ON:
        _gc.enable()

# geometry
from .geometry import quat_from_axis_angle as quat_from_axis_angle
from .geometry import quat_rotate as quat_rotate
from .geometry import quat_multiply as quat_multiply
from .geometry import quat_to_matrix as quat_to_matrix
from .geometry import quat_from_matrix as quat_from_matrix
from .geometry import quat_slerp as quat_slerp
from .geometry import ypr_to_matrix as ypr_to_matrix
from .geometry import matrix_to_ypr as matrix_to_ypr
from .geometry import rotvec_to_matrix as rotvec_to_matrix
from .geometry import matrix_to_rotvec as matrix_to_rotvec
from .geometry import rigid_transform as rigid_transform
from .geometry import rigid_inverse as rigid_inverse
from .geometry import transform_points as transform_points
# camera
from .camera import look_at as look_at
from .camera import eye_transform as eye_transform
from .camera import make_frustum as make_frustum
from .camera import project as project
from .camera import eye_to_opencv as eye_to_opencv
from .camera import opencv_to_eye as opencv_to_eye
from .camera import frustum_to_intrinsics as frustum_to_intrinsics
from .camera import intrinsics_to_frustum as intrinsics_to_frustum
from .camera import fov_to_frustum as fov_to_frustum
# fit
from .fit import project_fast as project_fast
from .fit import FitModel as FitModel
from .fit import FitResult as FitResult
from .fit import make_problem as make_problem
from .fit import fit_batch as fit_batch
from .fit import fit_params as fit_params
from .fit import result_to_dict as result_to_dict
from .fit import fit_pose_batch as fit_pose_batch
from .fit import SOLVERS as SOLVERS
# calib, display and mesh (and their names below) are imported on first use (``__getattr__``): what the tour and
# ``camfit fit`` use does not wait for OpenCV's board detectors, the display fits or the mesh readers.
_LAZY_NAMES = {n: f"camfit.{sub}" for sub, names in {
    "mesh": "read_mesh write_mesh icosphere torus cube build_halfedges mesh_report inside_mesh project_mesh",
    "calib": "calibrate_camera calibrate_stereo board_object_points detect_corners load_stored_corners "
             "sample_stereo_9x6 read_opencv_yaml write_opencv_yaml stereo_rectify",
    "display": "calibrate_display DisplayCalibration DisplayScreen",
}.items() for n in names.split()}
_LAZY_SUBPACKAGES = ("calib", "display", "mesh")
# devices (docs/scaling.md)
from ._sharding import shard_batch as shard_batch

__all__ = [
    "geometry", "camera", "mesh", "fit", "calib", "display", "quat_from_axis_angle", "quat_rotate", "quat_multiply",
    "quat_to_matrix", "quat_from_matrix", "quat_slerp", "ypr_to_matrix", "matrix_to_ypr", "rotvec_to_matrix",
    "matrix_to_rotvec", "rigid_transform", "rigid_inverse", "transform_points", "look_at", "eye_transform",
    "make_frustum", "project", "eye_to_opencv", "opencv_to_eye", "frustum_to_intrinsics", "intrinsics_to_frustum",
    "fov_to_frustum", "project_fast", "FitModel", "FitResult", "make_problem", "fit_batch", "fit_params",
    "result_to_dict", "fit_pose_batch", "SOLVERS", "read_mesh", "write_mesh", "icosphere", "torus", "cube",
    "build_halfedges", "mesh_report", "inside_mesh", "project_mesh", "calibrate_camera", "calibrate_stereo",
    "board_object_points", "detect_corners", "load_stored_corners", "sample_stereo_9x6", "read_opencv_yaml",
    "write_opencv_yaml", "stereo_rectify", "calibrate_display", "DisplayCalibration", "DisplayScreen",
    "shard_batch",
]

# The names this module re-exported before, each now reached through its subpackage: one release with a
# DeprecationWarning that names the new spelling.
_moved = _moved_getattr(__name__, {n: (f"camfit.{sub}", f"camfit.{sub}.{n}") for sub, names in {
    "geometry": ("YawPitchRoll gimbal_tolerance rotation_pitch rotation_roll rotation_yaw quat_canonical "
                 "quat_conjugate quat_exp quat_identity quat_inverse quat_log quat_normalize quat_to_axis_angle "
                 "compose rigid_rotation rigid_translation translation_matrix LinearMapKind classify_linear_map "
                 "rotation_2d rotation_angle").split(),
    "camera": ("look_at_rotation FOV_FIELDS FRUSTUM_FIELDS check_frustum frustum_to_fov OpenCVCamera "
               "opencv_to_seed_pixels seed_to_opencv_pixels Projection box_to_cube_matrix canonical_view_matrix "
               "chain_matrix homogeneous_divide orthographic_project perspective_matrix perspective_project "
               "viewport_matrix EYES stereo_eye_transform stereo_offset DIST_FIELDS DIST_MODELS "
               "RadialMonotonicity Undistortion dist_to_8 distort_normalized max_normalized_radius "
               "normalized_to_pixels pixels_to_normalized project_opencv radial_monotonic_limit "
               "radial_monotonic_over_image undistort_normalized undistort_pixels").split(),
    "mesh": ("HalfEdges boundary_loops connected_components edge_faces face_adjacency triangles_sharing_edge "
             "triangles_sharing_vertex vertex_faces vertex_one_ring InsideResult winding_number "
             "DegenerateTriangles Mesh MeshProjection WeldResult degenerate_triangles make_mesh mesh_points "
             "transform_mesh triangle_areas triangle_normals weld_vertices read_obj read_ply write_obj "
             "write_ply ComponentReport MeshReport").split(),
    "fit": ("fit_arrays FitProblem FitStructure FastProjection PoseFitResult").split(),
    "calib": ("StereoCalibration Calibration run_calibration CameraCalibration").split(),
    "display": ["DisplayEye"],
}.items() for n in names} | {   # the joint fit's old names: its new spelling (they warn once more when called)
    "calibrate_camera_fast": ("camfit.calib", "camfit.calib.calibrate_camera"),
    "calibrate_stereo_fast": ("camfit.calib", "camfit.calib.calibrate_stereo"),
}, where=" at the top level")


def __getattr__(name: str):
    """calib, display, mesh and their names of ``__all__``, imported on first use; then the moved names."""
    import importlib

    if name in _LAZY_SUBPACKAGES:
        return importlib.import_module(f"{__name__}.{name}")
    if name in _LAZY_NAMES:
        value = getattr(importlib.import_module(_LAZY_NAMES[name]), name)
        globals()[name] = value
        return value
    return _moved(name, stacklevel=3)   # the warning points at the caller's line


__getattr__.moved = _moved.moved


def __dir__():
    return sorted(set(globals()) | set(__all__))

try:
    __version__ = _version("camfit")
except _PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

