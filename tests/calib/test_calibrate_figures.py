"""`camfit calibrate`'s figures: drawn in worker processes (``calib/_figure_worker.py``; the coverage during
the fit), they are the same files, byte for byte, as drawn all in one process (``CAMFIT_FIGURE_WORKER=0``)."""

import os
import subprocess
import sys

import pytest

from camfit.calib import sample_stereo_9x6

FIGURES = ["coverage.png", "distortion.png", "epipolar.png", "per_view_rms.png", "residual_histogram.png",
           "residuals.png", "residuals_per_view.png", "uncertainty.png"]


@pytest.mark.parametrize("extra", [[], ["--drop-bad"]], ids=["all-views", "drop-bad"])
def test_figures_from_the_worker_equal_those_drawn_in_one_process(tmp_path, extra):
    # With --drop-bad the coverage started during the first fit shows a view that is then dropped: it must be
    # drawn again from the views kept (as the one-process run draws it).
    corners = str(sample_stereo_9x6() / "corners_9x6_subpix.npz")
    out = {}
    for worker in ("1", "0"):
        # The suite's own persistent cache (conftest.py's CAMFIT_CACHE_DIR, kept in the environment): the sample's
        # fits are programs that the in-process calibrations of other test files compile too, so they are read.
        env = {k: v for k, v in os.environ.items() if k != "CAMFIT_NO_CACHE"}
        env.update(CAMFIT_FIGURE_WORKER=worker)
        d = tmp_path / f"worker{worker}"
        run = subprocess.run([sys.executable, "-m", "camfit.cli.main", "calibrate", "--corners", corners, "-o", str(d)] + extra,
                             capture_output=True, text=True, env=env, timeout=600)
        assert run.returncode == 0, run.stderr
        assert ("in worker processes" in run.stderr) == (worker == "1")
        assert ("dropping 1 flagged view(s): 02" in run.stderr) == bool(extra), run.stderr
        out[worker] = {f: (d / f).read_bytes() for f in sorted(os.listdir(d)) if f.endswith(".png")}
    assert sorted(out["1"]) == FIGURES
    for f in FIGURES:
        assert len(out["1"][f]) > 10_000, f          # a drawn figure, not an empty canvas
        assert out["1"][f] == out["0"][f], f
