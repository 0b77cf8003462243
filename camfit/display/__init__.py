"""Head-mounted display calibration from alignments (a tracked point and the display pixel the wearer saw it
under): SPAAM's 3×4 matrix per eye ("dlt"), the chapter's eye ("frustum") and a screen rigid in the head frame
shared by every wearing ("screen"), fitted on camfit's engine (``camfit.numerics``)."""

from ._fit import calibrate_display as calibrate_display
from ._formats import DisplayCalibration as DisplayCalibration
from ._formats import DisplayEye as DisplayEye
from ._formats import DisplayScreen as DisplayScreen
from ._formats import screens_from_dict as screens_from_dict
from ._next import NextAlignment as NextAlignment
from ._next import next_alignment as next_alignment

__all__ = ["calibrate_display", "DisplayCalibration", "DisplayEye", "DisplayScreen", "screens_from_dict",
           "NextAlignment", "next_alignment"]
