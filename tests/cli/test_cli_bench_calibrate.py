"""`camfit bench calibrate --json` (issues 38, 39): the record's fields, and camfit's and OpenCV's RMS on the same
corners (the rig: camfit's joint optimum not above cv2.calibrateMultiview's, which holds each camera's intrinsics
at its own calibrateCamera result; the fisheye camera: the same optimum as cv2.fisheye.calibrate to 1e-6
relative). No timing is asserted: speed belongs to the benchmark itself."""

from __future__ import annotations

import json

import pytest

from camfit.bench._bench_rig import growth_exponent
from camfit.cli.main import main


def test_bench_calibrate_json_record_and_opencv_optima(capsys):
    argv = ["bench", "calibrate", "--cameras", "2", "--views", "12", "--opencv-max-views", "12", "--fisheye-views",
            "8", "--repeats", "1", "--json"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    rec = json.loads(captured.out)
    assert "camfit bench calibrate: fisheye" in captured.err        # progress on stderr, the record on stdout
    assert rec["benchmark"] == "calibrate" and rec["repeats"] == 1
    rig = rec["rig"]
    (row,) = rig["rows"]
    assert (row["cameras"], row["views"], row["opencv_run"]) == (2, 12, True)
    for k in ("camfit_wall_s", "camfit_cpu_s", "camfit_first_call_s", "opencv_wall_s", "opencv_first_call_s",
              "camfit_ms_per_view", "opencv_ms_per_view", "speedup"):
        assert row[k] > 0, k
    assert row["camfit_converged"]
    assert row["camfit_rms_px"] <= row["opencv_rms_px"] + 1e-12
    assert rig["camfit_rms_not_above_opencv"] is True
    # One size: no growth exponent, and no size above --opencv-max-views to explain.
    assert rig["camfit_growth_exponent"] is None and rig["camfit_linear"] is False
    assert rig["opencv_not_run"] is None and rig["opencv_max_views"] == 12
    assert set(rec["speedup_vs_calibratemultiview"]) == {"12"}

    f = rec["fisheye"]
    assert (f["views"], f["corners_per_view"], f["fov_deg"]) == (8, 35, 150.0)
    assert "opencv_error" not in f and f["camfit_converged"]
    assert f["opencv_rms_px"] == pytest.approx(f["camfit_rms_px"], rel=1e-6)
    assert f["same_optimum"] is True and rec["fisheye_same_optimum"] is True
    for k in ("camfit_wall_s", "opencv_wall_s", "camfit_first_call_s", "opencv_first_call_s", "speedup"):
        assert f[k] > 0, k
    assert rec["speedup_vs_fisheye_calibrate"] == f["speedup"]
    assert "wide_rig('fisheye', 0" in f["source"]


def test_growth_exponent_is_the_log_log_slope():
    assert growth_exponent([50, 200, 1000], [0.1, 0.4, 2.0]) == pytest.approx(1.0)
    assert growth_exponent([50, 200], [1.0, 16.0]) == pytest.approx(2.0)
    assert growth_exponent([50], [1.0]) is None
