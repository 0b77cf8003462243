"""`camfit display` (issue 14): ALIGNMENTS.json in, the display RESULT.json out, `--screen` re-calibration,
exit code 2 on bad input. Against the truth of noise-free synthetic sessions and cv2.projectPoints."""

import json

import cv2
import numpy as np

from camfit.cli.main import main
from data_synth import alignment_sessions


def _run(capsys, *args):
    code = main(["display", *map(str, args)])
    out, err = capsys.readouterr()
    return code, out, err


def test_display_screen_then_recalibration(tmp_path, capsys):
    ds = alignment_sessions(3, n_sessions=4, n_alignments=12, noise_px_range=(0.0, 0.0))
    doc = ds.to_dict()
    first, rewear = dict(doc, sessions=doc["sessions"][:3]), dict(doc, sessions=doc["sessions"][3:])
    rewear["sessions"] = [{e: {k: v[k][:3] for k in v} for e, v in rewear["sessions"][0].items()}]
    (tmp_path / "a.json").write_text(json.dumps(first))
    (tmp_path / "b.json").write_text(json.dumps(rewear))
    code, out, err = _run(capsys, tmp_path / "a.json", "-o", tmp_path / "r.json")
    assert code == 0, err
    assert "session 2 IPD" in out and "screen left" in out
    d = json.loads((tmp_path / "r.json").read_text())
    assert d["kind"] == "display_calibration" and d["model"] == "screen" and d["status"]["converged"]
    for i in range(3):
        for eye in ("left", "right"):
            e = d["sessions"][i][eye]
            np.testing.assert_allclose(e["eye_position"], ds.eye_positions[i][eye], atol=1e-9)
            X = np.array(doc["sessions"][i][eye]["points"])
            cv, _ = cv2.projectPoints(X, np.array(e["opencv"]["rvec"]), np.array(e["opencv"]["tvec"]),
                                      np.array(e["opencv"]["K"]), None)
            h = np.column_stack([X, np.ones(len(X))]) @ np.array(e["P"]).T
            np.testing.assert_allclose(cv.reshape(-1, 2), h[:, :2] / h[:, 2:], atol=1e-7)
            np.testing.assert_allclose(cv.reshape(-1, 2), ds.pixels_true[i][eye], atol=1e-6)
            assert set(e["openxr"]["fov"]) == {"angleLeft", "angleRight", "angleUp", "angleDown"}
    code, out, err = _run(capsys, tmp_path / "b.json", "--screen", tmp_path / "r.json", "--no-eye-prior",
                          "-o", tmp_path / "r2.json")
    assert code == 0, err
    d2 = json.loads((tmp_path / "r2.json").read_text())
    assert d2["screens_fixed"] and d2["n_free"] == 6
    for eye in ("left", "right"):
        np.testing.assert_allclose(d2["sessions"][0][eye]["eye_position"], ds.eye_positions[3][eye], atol=1e-9)
    true_ipd = np.linalg.norm(ds.eye_positions[3]["left"] - ds.eye_positions[3]["right"])
    assert abs(d2["sessions"][0]["ipd"] - true_ipd) < 1e-9


def test_display_bad_input_exits_2(tmp_path, capsys):
    bad = {"image_size": [1280, 1024], "sessions": [{"left": {"points": [[0, 0, -1.0]] * 3, "pixels": [[1, 2]] * 2}}]}
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    code, _, err = _run(capsys, tmp_path / "bad.json")
    assert code == 2 and "sessions[0].left" in err and "3 points but 2 pixels" in err
    bad["sessions"][0]["left"]["pixels"] = [[1, 2]] * 3
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    code, _, err = _run(capsys, tmp_path / "bad.json", "--model", "dlt")
    assert code == 2 and "has 3 alignments; model 'dlt' needs at least 6" in err
    code, _, err = _run(capsys, tmp_path / "missing.json")
    assert code == 2 and "does not exist" in err


def test_display_reads_lavalle_pixels(tmp_path, capsys):
    """ALIGNMENTS.json with the book's pixels (bottom-left origin): the truth's eyes, P in those pixels."""
    ds = alignment_sessions(3, n_sessions=3, n_alignments=12, noise_px_range=(0.0, 0.0), pixel_convention="lavalle")
    doc = dict(ds.to_dict(), pixel_convention="lavalle")
    (tmp_path / "a.json").write_text(json.dumps(doc))
    code, _, err = _run(capsys, tmp_path / "a.json", "-o", tmp_path / "r.json")
    assert code == 0, err
    d = json.loads((tmp_path / "r.json").read_text())
    assert d["pixel_convention"] == "lavalle"
    for i in range(3):
        for eye in ("left", "right"):
            e = d["sessions"][i][eye]
            np.testing.assert_allclose(e["eye_position"], ds.eye_positions[i][eye], atol=1e-9)
            X = np.array(doc["sessions"][i][eye]["points"])
            h = np.column_stack([X, np.ones(len(X))]) @ np.array(e["P"]).T
            np.testing.assert_allclose(h[:, :2] / h[:, 2:], doc["sessions"][i][eye]["pixels"], atol=1e-6)
