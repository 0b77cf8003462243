"""Chessboard calibration: boards and corner detection, mono and stereo calibration (camfit's general fitter and
the joint fast stereo fit), what a calibration writes (RESULT.json section, calibration.yml/.json), its figures,
and the OpenCV sample data shipped with camfit."""

from ._calibrate import Calibration as Calibration
from ._calibrate import board_object_points as board_object_points
from ._calibrate import calibrate_camera as calibrate_camera
from ._calibrate import calibrate_stereo as calibrate_stereo
from ._calibrate import detect_corners as detect_corners
from ._calibrate import find_images as find_images
from ._calibrate import intrinsics_of as intrinsics_of
from ._calibrate import load_stored_corners as load_stored_corners
from ._calibrate import run_calibration as run_calibration
from ._calibrate import view_key as view_key
from ._display import DisplayCalibration as DisplayCalibration
from ._display import DisplayEye as DisplayEye
from ._display import DisplayScreen as DisplayScreen
from ._display import calibrate_display as calibrate_display
from ._display import screens_from_dict as screens_from_dict
from ._export import calibration_section as calibration_section
from ._export import calibration_summary as calibration_summary
from ._export import camera_section as camera_section
from ._export import fast_calibration_dict as fast_calibration_dict
from ._export import write_calibration_yaml as write_calibration_yaml
from ._export import write_fast_yaml as write_fast_yaml
from ._figures import calibration_figures as calibration_figures
from ._figures import per_view_rms_figure as per_view_rms_figure
from ._sample import sample_stereo_9x6 as sample_stereo_9x6
from ._stereo_fast import INTRINSIC_NAMES as INTRINSIC_NAMES
from ._stereo_fast import StereoCalibration as StereoCalibration
from ._stereo_fast import calibrate_stereo_fast as calibrate_stereo_fast
