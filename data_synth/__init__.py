"""data_synth: seeded synthetic data for camfit — scenes, VR rigs, noise, and PROBLEM.json/TRUTH.json datasets.

data_synth imports camfit (and makes its data with camfit's own chain); camfit
never imports data_synth. The same seed and options always give the same data.

    import data_synth
    ds = data_synth.generate("stereo-rig", seed=3, pixel_sigma=0.5)
    ds.write("out")                      # out/PROBLEM.json, out/TRUTH.json
    problem, model = ds.fit_problem()    # as `camfit fit` reads it
"""

from ._dataset import KINDS as KINDS
from ._dataset import Dataset as Dataset
from ._dataset import SynthOptions as SynthOptions
from ._dataset import generate as generate
from ._dataset import load as load
from ._display import DisplaySessions as DisplaySessions
from ._display import alignment_sessions as alignment_sessions
from ._display import display_screen as display_screen
from ._display import screen_eye as screen_eye
from ._noise import add_outliers as add_outliers
from ._noise import add_pixel_noise as add_pixel_noise
from ._noise import stray_points as stray_points
from ._noise import visibility_flags as visibility_flags
from ._rigs import ADULT_IPD_RANGE as ADULT_IPD_RANGE
from ._rigs import Rig as Rig
from ._rigs import RigPose as RigPose
from ._rigs import camera_frustum as camera_frustum
from ._rigs import frustum_from_angles as frustum_from_angles
from ._rigs import headset_frusta as headset_frusta
from ._rigs import make_rig as make_rig
from ._rigs import orbit_poses as orbit_poses
from ._rigs import orientation_from_ypr as orientation_from_ypr
from ._rigs import random_orientation as random_orientation
from ._rigs import random_rig_pose as random_rig_pose
from ._rigs import sample_ipd as sample_ipd
from ._rigs import view_tangents as view_tangents
from ._scenes import MESH_SHAPES as MESH_SHAPES
from ._scenes import chessboard_corners as chessboard_corners
from ._scenes import front_facing_vertices as front_facing_vertices
from ._scenes import mesh_shape as mesh_shape
from ._scenes import mesh_vertices as mesh_vertices
from ._scenes import random_points as random_points
from .wide import FOV_BUCKETS as FOV_BUCKETS
from .wide import WIDE_MODELS as WIDE_MODELS
from .wide import WideRig as WideRig
from .wide import draw_lens as draw_lens
from .wide import wide_rig as wide_rig

__version__ = "0.1.0"
