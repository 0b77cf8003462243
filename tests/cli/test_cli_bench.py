"""`camfit bench pose|stereo --json`: the records issue 7 asks for (fields, and accuracy against OpenCV
measured in the same run). No timing is asserted: speed belongs to the benchmarks themselves."""

from __future__ import annotations

import json

import cv2
import numpy as np

from camfit.cli.main import main


def _record(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_bench_pose_json_has_the_issue_fields(capsys):
    rec = _record(capsys, ["bench", "pose", "--batch", "20", "--points", "50", "--repeats", "1", "--json"])
    for k in ("speedup_vs_solvepnp_iterative", "speedup_vs_solvepnp_sqpnp", "compile_s"):
        assert rec[k] > 0
    for k in ("us_per_problem", "max_rotation_error_deg", "max_translation_error"):
        assert set(rec[k]) == {"camfit", "iterative", "sqpnp"}
    # The same optimum as SOLVEPNP_ITERATIVE on every problem: equal errors against the truth, and a
    # pixel RMS never above ITERATIVE's.
    assert abs(rec["max_rotation_error_deg"]["camfit"] - rec["max_rotation_error_deg"]["iterative"]) < 1e-4
    assert rec["camfit_rms_not_above_iterative"] == 1.0
    assert rec["camfit_converged"] == 1.0


def test_bench_stereo_json_matches_stereocalibrate(capsys, stereo_9x6_dir):
    rec = _record(capsys, ["bench", "stereo", "--repeats", "1", "--json"])
    assert rec["views"] == 13 and rec["corners_per_view"] == 54
    for k in ("speedup_vs_stereocalibrate_intrinsics_free", "speedup_vs_stereocalibrate_intrinsics_fixed"):
        assert rec[k] > 0
    # The shipped corners are OpenCV's stored ones: its RMS recomputed here from the stored sample corners agrees.
    d = np.load(stereo_9x6_dir / "corners_9x6_subpix.npz")
    names = sorted(k[4:] for k in d.files if k.startswith("left"))
    obj = [d["object_points_m"].astype(np.float32).reshape(-1, 1, 3)] * len(names)
    L = [d["left" + v].astype(np.float32).reshape(-1, 1, 2) for v in names]
    R = [d["right" + v].astype(np.float32).reshape(-1, 1, 2) for v in names]
    rms = cv2.stereoCalibrate(obj, L, R, None, None, None, None, tuple(int(v) for v in d["image_size"]),
                              flags=0)[0]
    s = rec["settings"]["from_scratch"]
    assert abs(s["opencv_rms_px"] - rms) < 1e-12
    for name, v in rec["settings"].items():
        assert v["camfit_converged"], name
        assert v["camfit_rms_px"] <= v["opencv_rms_px"] + 1e-12, name


def test_bench_fit_record_and_opencv_optimum():
    """`camfit bench fit`: the issue's keys, and on the common model camfit's RMS equals stereoCalibrate's and
    calibrateCamera's (tight termination, float64 inputs, computed in the same run) to 1e-9 relative."""
    from camfit.bench import bench_fit

    rec = bench_fit(repeats=1, stereo_views=(3,), mono_views=6)
    for k in ("speedup_vs_stereocalibrate", "speedup_vs_calibratecamera"):
        assert rec[k] > 0
    for k in ("ms_per_fit", "compile_s", "rms_px"):
        assert set(rec[k]) == {"stereo_ipd_3", "mono_board"}
    for name, s in rec["settings"].items():
        assert s["converged"], name
        assert s["common_model_rms_px"]["relative_difference"] < 1e-9, name
    # The seed's rig fits the IPD near the one it was drawn with (64 mm; 3 views, 0.3 px noise).
    assert abs(rec["settings"]["stereo_ipd_3"]["ipd_mm"] - 64.0) < 3.0


def test_best_of_alternating_runs_the_methods_in_turn_and_keeps_each_ones_best():
    import time

    from camfit.bench._bench import best_of_alternating

    calls, sleeps = [], {"a": iter([0.02, 0.001, 0.02]), "b": iter([0.001, 0.02, 0.02])}

    def run(name):
        def fn():
            calls.append(name)
            time.sleep(next(sleeps[name]))
        return fn

    rec = best_of_alternating({"a": run("a"), "b": run("b")}, 3, block=1)
    assert calls == ["a", "b", "a", "b", "a", "b"]
    for k in ("a", "b"):   # each one's best round (1 ms asleep), not the rounds' sum or the other's
        assert 0.001 <= rec[k]["wall_s"] < 0.015
        assert rec[k]["cpu_s"] < rec[k]["wall_s"] + 0.01


def test_best_of_alternating_runs_blocks_in_turn():
    from camfit.bench._bench import best_of_alternating

    calls = []
    best_of_alternating({"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, 2, block=3)
    assert calls == ["a"] * 3 + ["b"] * 3 + ["a"] * 3 + ["b"] * 3
