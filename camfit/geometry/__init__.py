"""Rotations and rigid transforms (LaValle §3.2–3.3): 2D rotations and the linear-map rules, yaw/pitch/roll,
quaternions and rotation vectors, 4×4 rigid transforms.
"""

from ._euler import YawPitchRoll as YawPitchRoll
from ._euler import gimbal_tolerance as gimbal_tolerance
from ._euler import matrix_to_ypr as matrix_to_ypr
from ._euler import rotation_pitch as rotation_pitch
from ._euler import rotation_roll as rotation_roll
from ._euler import rotation_yaw as rotation_yaw
from ._euler import ypr_to_matrix as ypr_to_matrix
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
from ._rotvec import rotation_angle as rotation_angle
from ._rotvec import rotvec_to_matrix as rotvec_to_matrix

# The public names are the ones imported above, one line each (the helpers stay in their private modules).
__all__ = [_n for _n in dict(globals()) if not _n.startswith("_")]
