"""Benchmarks against OpenCV, measured side by side in one run (what ``camfit bench`` prints)."""

from ._bench import bench_pose as bench_pose
from ._compile import bench_compile as bench_compile
from ._compile import compile_summary_lines as compile_summary_lines
from ._bench_fit import bench_fit as bench_fit
from ._bench_rig import bench_calibrate as bench_calibrate
from ._bench_rig import bench_rig as bench_rig
from ._bench_rig import calibrate_summary_lines as calibrate_summary_lines
from ._bench_wide import bench_fisheye as bench_fisheye
from ._bench_fit import fit_summary_lines as fit_summary_lines
from ._bench import bench_project as bench_project
from ._bench import bench_scaling as bench_scaling
from ._bench import bench_stereo as bench_stereo
from ._bench import machine_info as machine_info
from ._bench import plot_scaling as plot_scaling
from ._bench import pose_problems as pose_problems
from ._bench import summary_lines as summary_lines

# The public names are the ones imported above, one line each (the helpers stay in their private modules).
__all__ = [_n for _n in dict(globals()) if not _n.startswith("_")]
