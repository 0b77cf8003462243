"""`camfit calibrate`'s figures: drawn in worker processes (``calib/_figure_worker.py``; the coverage during
the fit), they are the same files, byte for byte, as drawn all in one process (``CAMFIT_FIGURE_WORKER=0``)."""

import os
import subprocess
import sys

import pytest

from camfit.calib import sample_stereo_9x6

FIGURES = ["coverage.png", "distortion.png", "epipolar.png", "per_view_rms.png", "residual_histogram.png",
           "residuals.png", "residuals_per_view.png", "uncertainty.png"]


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    """One persistent compile cache for every run here: the joint fit of the 13 views is the same program in
    both cases, so only the first run compiles it (the suite's time)."""
    return tmp_path_factory.mktemp("compile_cache")


@pytest.mark.parametrize("extra", [[], ["--drop-bad"]], ids=["all-views", "drop-bad"])
def test_figures_from_the_worker_equal_those_drawn_in_one_process(tmp_path, cache_dir, extra):
    # With --drop-bad the coverage started during the first fit shows a view that is then dropped: it must be
    # drawn again from the views kept (as the one-process run draws it).
    corners = str(sample_stereo_9x6() / "corners_9x6_subpix.npz")
    out = {}
    for worker in ("1", "0"):
        # One persistent cache for all runs: the later ones compile nothing they share (the suite's time).
        env = {k: v for k, v in os.environ.items() if k != "CAMFIT_NO_CACHE"}
        env.update(CAMFIT_FIGURE_WORKER=worker, CAMFIT_CACHE_DIR=str(cache_dir))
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
