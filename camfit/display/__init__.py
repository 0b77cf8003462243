"""Head-mounted display calibration from alignments (a tracked point and the display pixel the wearer saw it
under)."""

from ._fit import DisplayCalibration as DisplayCalibration
from ._fit import DisplayEye as DisplayEye
from ._fit import DisplayScreen as DisplayScreen
from ._fit import calibrate_display as calibrate_display
from ._fit import screens_from_dict as screens_from_dict
