"""Chessboard calibration: boards and corner detection, mono and stereo calibration (camfit's general fitter and
the joint fast stereo fit), what a calibration writes (RESULT.json section, calibration.yml/.json), its figures,
and the OpenCV sample data shipped with camfit."""

import importlib as _importlib
import warnings as _warnings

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
from ._export import calibration_section as calibration_section
from ._export import calibration_summary as calibration_summary
from ._export import camera_section as camera_section
from ._export import fast_calibration_dict as fast_calibration_dict
from ._export import write_calibration_yaml as write_calibration_yaml
from ._export import write_fast_yaml as write_fast_yaml
from ._export import sequential_record as sequential_record
from ._opencv_yaml import camera_record as camera_record
from ._opencv_yaml import read_opencv_yaml as read_opencv_yaml
from ._opencv_yaml import stereo_record as stereo_record
from ._opencv_yaml import write_opencv_json as write_opencv_json
from ._opencv_yaml import write_opencv_yaml as write_opencv_yaml
from ._rectify import Rectification as Rectification
from ._rectify import essential_fundamental as essential_fundamental
from ._rectify import stereo_rectify as stereo_rectify
from ._views import Detection as Detection
from ._views import ViewReport as ViewReport
from ._views import detect_views as detect_views
from ._views import flag_views as flag_views
from ._views import format_view_table as format_view_table
from ._views import natural_sorted as natural_sorted
from ._views import robust_weights as robust_weights
from ._views import stack_views as stack_views
from ._figures import calibration_figures as calibration_figures
from ._figures import fast_calibration_figures as fast_calibration_figures
from ._figures import per_view_rms_figure as per_view_rms_figure
from ._sample import sample_stereo_9x6 as sample_stereo_9x6
from ._stereo_fast import INTRINSIC_NAMES as INTRINSIC_NAMES
from ._stereo_fast import CameraCalibration as CameraCalibration
from ._stereo_fast import StereoCalibration as StereoCalibration
from ._stereo_fast import calibrate_camera_fast as calibrate_camera_fast
from ._stereo_fast import calibrate_stereo_fast as calibrate_stereo_fast

_MOVED_TO_DISPLAY = ("calibrate_display", "DisplayCalibration", "DisplayEye", "DisplayScreen", "screens_from_dict")


def __getattr__(name):
    """Display calibration is camfit.display (calib may not import it: the same level): one release with a warning."""
    if name not in _MOVED_TO_DISPLAY:
        raise AttributeError(f"module 'camfit.calib' has no attribute {name!r}")
    _warnings.warn(f"camfit.calib.{name} moved to camfit.display.{name}", DeprecationWarning, stacklevel=2)
    return getattr(_importlib.import_module("camfit.display"), name)
