"""camfit synth → camfit fit → camfit report, end to end on one small problem.

The report's numbers are checked against TRUTH.json and RESULT.json read here
independently (scipy for the rotation angle). One fit structure only: the
fitter compiles once per structure.
"""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from camfit.cli.main import main


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("synth")
    assert main(["synth", "stereo-rig", "--seed", "4", "--points", "24", "--noise", "0.3",
                 "--frustum", "shared", "-o", str(d)]) == 0
    assert main(["fit", str(d / "PROBLEM.json"), "-o", str(d / "RESULT.json")]) == 0
    return d


def _report(run_dir, capsys, *extra):
    capsys.readouterr()
    rc = main(["report", str(run_dir / "RESULT.json"), "--truth", str(run_dir / "TRUTH.json"),
               "-o", str(run_dir / "rep"), "--json", *extra])
    return rc, json.loads(capsys.readouterr().out)


def test_synth_writes_the_documented_problem(run_dir):
    prob = json.loads((run_dir / "PROBLEM.json").read_text())
    truth = json.loads((run_dir / "TRUTH.json").read_text())
    assert prob["image_size"] == [1440, 1600] and len(prob["points"]) == 24
    assert [o["eye"] for o in prob["observations"]] == ["left", "right"]
    assert prob["model"] == {"stereo": "ipd", "frustum": "shared"}
    assert truth["generator"]["seed"] == 4 and 0.054 <= truth["ipd"] <= 0.074
    # the same command again writes the same bytes
    again = run_dir / "again"
    assert main(["synth", "stereo-rig", "--seed", "4", "--points", "24", "--noise", "0.3",
                 "--frustum", "shared", "-o", str(again)]) == 0
    assert (again / "PROBLEM.json").read_bytes() == (run_dir / "PROBLEM.json").read_bytes()


def test_report_numbers_agree_with_result_and_truth(run_dir, capsys):
    rc, rep = _report(run_dir, capsys)
    assert rc == 0
    res = json.loads((run_dir / "RESULT.json").read_text())
    truth = json.loads((run_dir / "TRUTH.json").read_text())
    rows = {r["quantity"]: r for r in rep["quantities"]}
    ipd = rows["IPD"]
    assert ipd["estimate"] == pytest.approx(1e3 * res["ipd"], rel=1e-12)
    assert ipd["truth"] == pytest.approx(1e3 * truth["ipd"], rel=1e-12)
    assert ipd["error"] == pytest.approx(1e3 * (res["ipd"] - truth["ipd"]), abs=1e-9)
    assert ipd["stddev"] == pytest.approx(1e3 * res["stddev"]["ipd"], rel=1e-12)
    assert abs(ipd["error"]) < 1.0          # 24 points at 0.3 px: well under a millimetre
    assert abs(ipd["z"]) < 5
    # orientation error: the angle of R_fit·R_trueᵀ, by scipy
    q_fit, q_true = (np.array(d["rig_poses"][0]["quaternion_wxyz"]) for d in (res, truth))
    ang = np.degrees((Rotation.from_quat(q_fit[[1, 2, 3, 0]]) * Rotation.from_quat(q_true[[1, 2, 3, 0]]).inv())
                     .magnitude())
    assert rows["rig_pose[0] orientation error"]["error"] == pytest.approx(ang, abs=1e-6)
    assert ang < 0.2
    a = rows["left angle_left"]
    assert a["error"] == pytest.approx(np.degrees(res["eyes"]["left"]["fov"]["angle_left"]
                                                  - truth["eyes"]["left"]["fov"]["angle_left"]), abs=1e-9)
    assert abs(a["z"]) < 5
    # near/far: not identifiable from 2D projections, and the report says so
    assert "not identifiable" in rows["left near plane n"]["note"]
    assert "frustum.shared.near" in rep["unidentifiable"]
    # per fitter parameter, errors against TRUTH.json's `parameters`
    par = {p["name"]: p for p in rep["parameters"]}
    for name in ("ipd", "rig_pose[0].position.x", "frustum.shared.tan_up"):
        assert par[name]["error"] == pytest.approx(res["parameters"][name] - truth["parameters"][name], abs=1e-12)
    assert par["frustum.shared.near"]["identifiable"] is False
    # per image RMS from the residuals and PROBLEM.json (found beside RESULT.json)
    r = np.asarray(res["residuals_px"])
    n0 = len(json.loads((run_dir / "PROBLEM.json").read_text())["observations"][0]["point_index"])
    assert rep["per_image"][0]["rms_px"] == pytest.approx(np.sqrt(np.mean(np.sum(r[:n0] ** 2, 1))), rel=1e-12)


def test_report_writes_markdown_and_png_figures(run_dir, capsys):
    rc, rep = _report(run_dir, capsys)
    names = sorted(p.name for p in (run_dir / "rep").iterdir())
    assert names == ["REPORT.md", "residual_hist.png", "residuals_left.png", "residuals_right.png",
                     "rms_per_image.png"]
    for f in rep["figures"]:
        with open(f, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    md = (run_dir / "rep" / "REPORT.md").read_text()
    assert "| ipd |" in md and "IPD" in md


def test_exit_codes(run_dir, capsys, tmp_path):
    rc, rep = _report(run_dir, capsys, "--check-z", "1e-9")      # some error is above 1e-9 sd
    assert rc == 1 and rep["check_z"]["failed"]
    assert main(["synth", "mono", "--pitch", "120", "-o", str(tmp_path)]) == 2
    assert "--pitch" in capsys.readouterr().err
    assert main(["synth", "mono", "--seed", "1", "--points", "8", "-o", str(tmp_path / "m")]) == 0
    capsys.readouterr()
    rc = main(["report", str(run_dir / "RESULT.json"), "--truth", str(tmp_path / "m" / "TRUTH.json"),
               "-o", str(tmp_path / "r")])
    assert rc == 2 and "not of the same problem" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "missing.json")]) == 2


def test_main_called_as_a_function_leaves_the_garbage_collector_on(run_dir):
    # `camfit fit` in its own process runs without the cyclic garbage collector (``entry``), and `import camfit`
    # turns it off while its subpackages load; this module imported camfit and the fixture ran
    # `main(["fit", …])` in this process, which must both leave it on for the rest of the process.
    import gc

    assert gc.isenabled()


@pytest.mark.parametrize("board, rows, cols", [("9x6", 6, 9), ("5x3", 3, 5), (None, 6, 9)])
def test_synth_board_is_columns_by_rows_as_calibrate_takes_it(tmp_path, capsys, board, rows, cols):
    # COLSxROWS as `camfit calibrate --board` and OpenCV's patternSize (cols, rows); the default is 9x6.
    out = tmp_path / "b"
    assert main(["synth", "calibration-board", "--seed", "1", "--poses", "3", *(["--board", board] if board else []),
                 "-o", str(out)]) == 0
    truth = json.loads((out / "TRUTH.json").read_text())
    scene = truth["scene"]
    assert (scene["rows"], scene["cols"]) == (rows, cols)
    pts = np.asarray(json.loads((out / "PROBLEM.json").read_text())["points"])
    assert len(pts) == rows * cols
    # Corner k = i·cols + j (OpenCV's order): consecutive corners along a row are one square apart.
    step = np.linalg.norm(np.diff(pts[:cols], axis=0), axis=1)
    np.testing.assert_allclose(step, scene["square"], rtol=1e-9)
