"""camfit: differentiable camera models and camera fitting in JAX.

The geometry is that of chapter 3 of LaValle's *Virtual Reality* (equation
numbers (3.N) in the docstrings are the chapter's); the conventions and the
exact map to OpenCV are in docs/conventions.md.
"""

from ._euler import YawPitchRoll as YawPitchRoll
from ._euler import matrix_to_ypr as matrix_to_ypr
from ._euler import rotation_pitch as rotation_pitch
from ._euler import rotation_roll as rotation_roll
from ._euler import rotation_yaw as rotation_yaw
from ._euler import ypr_to_matrix as ypr_to_matrix
from ._eye import eye_transform as eye_transform
from ._eye import look_at as look_at
from ._eye import look_at_rotation as look_at_rotation
from ._fit import FitResult as FitResult
from ._fit import fit as fit
from ._fit import fit_arrays as fit_arrays
from ._fit import fit_batch as fit_batch
from ._fit_problem import FitModel as FitModel
from ._fit_problem import FitProblem as FitProblem
from ._fit_problem import FitStructure as FitStructure
from ._fit_problem import make_problem as make_problem
from ._fit_report import result_to_dict as result_to_dict
from ._solvers import SOLVERS as SOLVERS
from ._frustum import FOV_FIELDS as FOV_FIELDS
from ._frustum import FRUSTUM_FIELDS as FRUSTUM_FIELDS
from ._frustum import check_frustum as check_frustum
from ._frustum import fov_to_frustum as fov_to_frustum
from ._frustum import frustum_to_fov as frustum_to_fov
from ._frustum import make_frustum as make_frustum
from ._opencv import OpenCVCamera as OpenCVCamera
from ._opencv import eye_to_opencv as eye_to_opencv
from ._opencv import frustum_to_intrinsics as frustum_to_intrinsics
from ._opencv import intrinsics_to_frustum as intrinsics_to_frustum
from ._opencv import opencv_to_eye as opencv_to_eye
from ._opencv import opencv_to_seed_pixels as opencv_to_seed_pixels
from ._opencv import seed_to_opencv_pixels as seed_to_opencv_pixels
from ._projection import Projection as Projection
from ._projection import box_to_cube_matrix as box_to_cube_matrix
from ._projection import canonical_view_matrix as canonical_view_matrix
from ._projection import chain_matrix as chain_matrix
from ._projection import homogeneous_divide as homogeneous_divide
from ._projection import orthographic_project as orthographic_project
from ._projection import perspective_matrix as perspective_matrix
from ._projection import perspective_project as perspective_project
from ._projection import project as project
from ._projection import viewport_matrix as viewport_matrix
from ._quaternion import quat_canonical as quat_canonical
from ._quaternion import quat_conjugate as quat_conjugate
from ._quaternion import quat_exp as quat_exp
from ._quaternion import quat_from_axis_angle as quat_from_axis_angle
from ._quaternion import quat_from_matrix as quat_from_matrix
from ._quaternion import quat_identity as quat_identity
from ._quaternion import quat_inverse as quat_inverse
from ._quaternion import quat_log as quat_log
from ._quaternion import quat_multiply as quat_multiply
from ._quaternion import quat_normalize as quat_normalize
from ._quaternion import quat_rotate as quat_rotate
from ._quaternion import quat_slerp as quat_slerp
from ._quaternion import quat_to_axis_angle as quat_to_axis_angle
from ._quaternion import quat_to_matrix as quat_to_matrix
from ._rigid import compose as compose
from ._rigid import rigid_inverse as rigid_inverse
from ._rigid import rigid_rotation as rigid_rotation
from ._rigid import rigid_transform as rigid_transform
from ._rigid import rigid_translation as rigid_translation
from ._rigid import transform_points as transform_points
from ._rigid import translation_matrix as translation_matrix
from ._rotation2d import LinearMapKind as LinearMapKind
from ._rotation2d import classify_linear_map as classify_linear_map
from ._rotation2d import rotation_2d as rotation_2d
from ._rotvec import matrix_to_rotvec as matrix_to_rotvec
from ._rotvec import rotvec_to_matrix as rotvec_to_matrix
from ._stereo import EYES as EYES
from ._stereo import stereo_eye_transform as stereo_eye_transform
from ._stereo import stereo_offset as stereo_offset

__version__ = "0.1.0"
