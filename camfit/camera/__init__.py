"""The eye and its image (LaValle §3.4–3.5): pixel conventions and the OpenCV flips, frustum and K, look-at,
stereo eyes, the projection chain, OpenCV interop, lens distortion.
"""

from .._deprecated import moved_getattr as _moved_getattr

from ._eye import eye_transform as eye_transform
from ._eye import look_at as look_at
from ._eye import look_at_rotation as look_at_rotation
from ._frustum import FOV_FIELDS as FOV_FIELDS
from ._frustum import FRUSTUM_FIELDS as FRUSTUM_FIELDS
from ._frustum import check_frustum as check_frustum
from ._frustum import fov_to_frustum as fov_to_frustum
from ._frustum import frustum_to_fov as frustum_to_fov
from ._frustum import make_frustum as make_frustum
from ._opencv import OpenCVCamera as OpenCVCamera
from ._opencv import eye_to_opencv as eye_to_opencv
from ._intrinsics import frustum_to_intrinsics as frustum_to_intrinsics
from ._intrinsics import intrinsics_to_frustum as intrinsics_to_frustum
from ._project_fast import FastProjection as FastProjection
from ._project_fast import project_fast as project_fast
from ._opencv import opencv_to_eye as opencv_to_eye
from ._pixels import eye_to_opencv_frame as eye_to_opencv_frame
from ._pixels import opencv_to_eye_frame as opencv_to_eye_frame
from ._pixels import opencv_to_seed_pixels as opencv_to_seed_pixels
from ._pixels import seed_to_opencv_pixels as seed_to_opencv_pixels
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
from ._stereo import EYES as EYES
from ._stereo import stereo_eye_transform as stereo_eye_transform
from ._stereo import eye_from_world as eye_from_world
from ._stereo import stereo_offset as stereo_offset
from ._distortion import DIST_FIELDS as DIST_FIELDS
from ._distortion import DIST_MODELS as DIST_MODELS
from ._distortion import RadialMonotonicity as RadialMonotonicity
from ._distortion import Undistortion as Undistortion
from ._distortion import dist_to_8 as dist_to_8
from ._distortion import distort_normalized as distort_normalized
from ._distortion import max_normalized_radius as max_normalized_radius
from ._distortion import normalized_to_pixels as normalized_to_pixels
from ._distortion import pixels_to_normalized as pixels_to_normalized
from ._distortion import project_opencv as project_opencv
from ._distortion import radial_monotonic_limit as radial_monotonic_limit
from ._distortion import radial_monotonic_over_image as radial_monotonic_over_image
from ._distortion import undistort_normalized as undistort_normalized
from ._distortion import undistort_pixels as undistort_pixels
from ._distortion import OPENCV_DIST_FIELDS as OPENCV_DIST_FIELDS
from ._distortion import dist_to_model as dist_to_model
from ._fisheye import FISHEYE_FIELDS as FISHEYE_FIELDS
from ._fisheye import fisheye_distort_points as fisheye_distort_points
from ._fisheye import fisheye_project as fisheye_project
from ._fisheye import fisheye_undistort_points as fisheye_undistort_points
from ._fisheye import fisheye_unproject as fisheye_unproject
from ._omnidir import OMNIDIR_FIELDS as OMNIDIR_FIELDS
from ._omnidir import omnidir_project as omnidir_project
from ._omnidir import omnidir_unproject as omnidir_unproject
from ._double_sphere import DOUBLE_SPHERE_FIELDS as DOUBLE_SPHERE_FIELDS
from ._double_sphere import EUCM_FIELDS as EUCM_FIELDS
from ._double_sphere import double_sphere_project as double_sphere_project
from ._double_sphere import double_sphere_unproject as double_sphere_unproject
from ._double_sphere import eucm_project as eucm_project
from ._double_sphere import eucm_unproject as eucm_unproject
from ._models import CAMERA_MODELS as CAMERA_MODELS
from ._models import CameraModel as CameraModel
from ._models import ModelProjection as ModelProjection
from ._models import ModelUnprojection as ModelUnprojection
from ._models import camera_model as camera_model
from ._models import project_model as project_model
from ._models import unproject_model as unproject_model
from ._maps import RECTIFIED_PROJECTIONS as RECTIFIED_PROJECTIONS
from ._maps import estimate_new_K as estimate_new_K
from ._maps import rectified_rays as rectified_rays
from ._maps import undistort_rectify_map as undistort_rectify_map

# The public names are the ones imported above, one line each (the helpers stay in their private modules).
__all__ = [_n for _n in dict(globals()) if not _n.startswith("_")]

# The helpers this package re-exported before: one release with a warning.
__getattr__ = _moved_getattr(__name__, {n: (f"camfit.camera.{m}", f"camfit.camera.{m}.{n}") for m, names in {
    "_intrinsics": ("check_K", "intrinsics_to_tangents", "tangents_to_intrinsics"),
    "_pixels": ("OPENCV_FLIP", "check_image_size", "eye_quat_of_opencv", "flip_pixels", "opencv_quat_of_eye"),
}.items() for n in names})
