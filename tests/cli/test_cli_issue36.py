"""Issue 36's command-line items: every bad input is exit 2 with a message naming the option or field (strict
JSON keys with `--lenient`, `-o` targets, globs, `--noise`, `--corners`, an `initial` block's length), and
`report --truth` runs in float64 without JAX's truncation warning."""

import json
import os
import warnings
from pathlib import Path

import jax
import numpy as np
import pytest

from camfit.calib import load_stored_corners
from camfit.cli.main import InputError, main, output_errors

DATA = Path(__file__).parent / "data"
SAMPLE = Path(__file__).parents[2] / "camfit" / "data" / "opencv_stereo_9x6" / "corners_9x6_subpix.npz"
SCENE = {
    "image_size": [640, 480],
    "eye": {"position": [0.1, 1.6, 2.0], "look_at": {"target": [0.0, 1.0, 0.0], "up": [0.0, 1.0, 0.0]}},
    "frustum": {"l": -0.1, "r": 0.12, "b": -0.08, "t": 0.09, "n": -0.1, "f": -100.0},
    "points": [[0.0, 1.0, 0.0], [0.2, 1.1, -0.3]],
}


def _run(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def _read_only_dir(tmp_path) -> Path:
    """A folder this process cannot write into (root ignores permission bits; /sys refuses new files)."""
    if os.geteuid() == 0:
        return Path("/sys")
    d = tmp_path / "read_only"
    d.mkdir()
    d.chmod(0o500)
    return d


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("issue36")
    assert main(["synth", "stereo-rig", "--seed", "4", "--points", "24", "-o", str(d)]) == 0
    assert main(["fit", str(d / "PROBLEM.json"), "-o", str(d / "RESULT.json")]) == 0
    return d


@pytest.fixture(scope="module")
def corners_json(tmp_path_factory):
    """OpenCV's 13-pair sample as a stored-corners .json (docs/formats.md)."""
    d = np.load(SAMPLE)
    doc = {"image_size": d["image_size"].tolist(), "object_points": d["object_points_m"].tolist(),
           "left": {k[4:]: d[k].reshape(-1, 2).tolist() for k in d.files if k.startswith("left")},
           "right": {k[5:]: d[k].reshape(-1, 2).tolist() for k in d.files if k.startswith("right")}}
    return doc


# ----------------------------------------------------------------------------- -o targets

def test_output_errors_names_the_option_and_the_file(tmp_path):
    with pytest.raises(InputError, match=r"option `-o`: cannot write '.*missing/x\.json' \(No such file"):
        with output_errors(tmp_path / "missing" / "x.json"), open(tmp_path / "missing" / "x.json", "w"):
            pass
    with pytest.raises(InputError, match=r"option `--out`: cannot write .* \(Is a directory\)"):
        with output_errors(tmp_path, "--out"), open(tmp_path, "w"):
            pass


def test_fit_output_in_a_missing_folder_a_folder_or_a_read_only_folder(run_dir, tmp_path, capsys):
    problem = run_dir / "PROBLEM.json"
    targets = {"missing folder": (tmp_path / "no_such" / "RESULT.json", "No such file"),
               "a folder": (tmp_path, "Is a directory"),
               "read-only": (_read_only_dir(tmp_path) / "RESULT.json", "ermission denied|not permitted")}
    for what, (target, why) in targets.items():
        code, _, err = _run(capsys, "fit", problem, "-o", target)
        assert code == 2, (what, err)
        assert "option `-o`" in err and str(target) in err and any(w in err for w in why.split("|")), (what, err)
        assert "Traceback" not in err


def test_synth_report_and_calibrate_outputs_name_the_option(run_dir, tmp_path, capsys, corners_json):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    ro = _read_only_dir(tmp_path)
    code, _, err = _run(capsys, "synth", "stereo-rig", "-o", a_file)
    assert code == 2 and "option `-o`" in err and str(a_file) in err, err
    code, _, err = _run(capsys, "synth", "stereo-rig", "-o", ro / "sub")
    assert code == 2 and "option `-o`" in err, err
    code, _, err = _run(capsys, "report", run_dir / "RESULT.json", "--no-figures", "-o", a_file)
    assert code == 2 and "option `-o`" in err and str(a_file) in err, err
    c = tmp_path / "corners.json"
    c.write_text(json.dumps(corners_json))
    code, _, err = _run(capsys, "calibrate", "--corners", c, "--no-figures", "-o", a_file)
    assert code == 2 and "option `-o`" in err and str(a_file) in err, err


# ----------------------------------------------------------------------------- options

def test_a_glob_matching_nothing_names_the_option(tmp_path, capsys):
    pattern = str(tmp_path / "nothing*.png")
    code, _, err = _run(capsys, "calibrate", "--left", pattern, "--no-figures")
    assert code == 2 and "option `--left`" in err and pattern in err, err


def test_synth_noise_not_finite_names_noise(tmp_path, capsys):
    for bad in ("inf", "nan", "-1"):
        code, _, err = _run(capsys, "synth", "stereo-rig", f"--noise={bad}", "-o", tmp_path / "s")
        assert code == 2 and "option `--noise`" in err and "sigma" not in err, err
    code, _, err = _run(capsys, "synth", "stereo-rig", "--depth-noise=inf", "-o", tmp_path / "s")
    assert code == 2 and "option `--depth-noise`" in err, err
    assert not (tmp_path / "s").exists()


def test_corners_given_a_folder_says_so(tmp_path, capsys):
    code, _, err = _run(capsys, "calibrate", "--corners", tmp_path, "--no-figures")
    assert code == 2 and "option `--corners`" in err and "is a directory" in err and "does not exist" not in err


def test_stored_corners_outside_image_size_are_named_by_view_and_corner(tmp_path, capsys, corners_json):
    doc = json.loads(json.dumps(corners_json))
    doc["left"]["03"] = (np.array(doc["left"]["03"]) * 2).tolist()   # as if from a 1280×960 image
    want = int(np.argmax(np.any(np.array(doc["left"]["03"]) > np.array([639.5, 479.5]), 1)))
    c = tmp_path / "c.json"
    c.write_text(json.dumps(doc))
    code, _, err = _run(capsys, "calibrate", "--corners", c, "--no-figures", "-o", tmp_path / "out")
    assert code == 2 and f"view left03 corner {want} " in err and "image_size" in err, err


def test_an_initial_block_of_the_wrong_length_names_the_field(run_dir, tmp_path, capsys):
    doc = json.loads((run_dir / "PROBLEM.json").read_text())
    for n in (2, 4):
        p = tmp_path / f"p{n}.json"
        p.write_text(json.dumps(dict(doc, initial={"rig_pose[0].position": [0.0] * n})))
        code, _, err = _run(capsys, "fit", p)
        assert code == 2 and "field `initial.rig_pose[0].position` must hold 3 values" in err, err
    # A block of the right length is a start (it was an internal error too: the model could not be hashed).
    truth = json.loads((run_dir / "TRUTH.json").read_text())["rig_poses"][0]["position"]
    p = tmp_path / "p3.json"
    p.write_text(json.dumps(dict(doc, initial={"rig_pose[0].position": truth})))
    code, out, err = _run(capsys, "fit", p, "--json")
    assert code == 0, err
    np.testing.assert_allclose(json.loads(out)["rig_poses"][0]["position"], truth, atol=0.05)


def test_report_truth_runs_in_float64_without_the_truncation_warning(run_dir, tmp_path, capsys):
    was = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", False)   # a fresh process: `camfit report` must turn float64 on itself
    try:
        with warnings.catch_warnings(record=True) as got:
            warnings.simplefilter("always")
            code, _, err = _run(capsys, "report", run_dir / "RESULT.json", "--truth", run_dir / "TRUTH.json",
                                "--no-figures", "-o", tmp_path)
        assert jax.config.jax_enable_x64
    finally:
        jax.config.update("jax_enable_x64", was)
    assert code == 0, err
    assert not [w for w in got if "truncated" in str(w.message)] and "truncated" not in err


# ----------------------------------------------------------------------------- strict keys

def test_scene_keys_are_strict_unless_lenient(tmp_path, capsys):
    for doc, field, hint in ((dict(SCENE, whcih="left"), "whcih", "which"),
                             (dict(SCENE, eye=dict(SCENE["eye"], postion=[0, 0, 0])), "eye.postion", "eye.position"),
                             (dict(SCENE, frustum=dict(SCENE["frustum"], nn=-1)), "frustum.nn", "frustum.n")):
        p = tmp_path / "s.json"
        p.write_text(json.dumps(doc))
        code, _, err = _run(capsys, "project", p)
        assert code == 2 and f"field `{field}` is not a known field (did you mean `{hint}`?)" in err, err
        code, out, err = _run(capsys, "project", p, "--lenient")
        assert code == 0 and f"warning: SCENE field `{field}`" in err, err
        assert len(json.loads(out)["pixels"]) == 2


def test_alignments_and_screen_keys_are_strict_unless_lenient(tmp_path, capsys):
    from camfit.cli.display import read_alignments
    from camfit.display import DisplayScreen, screens_from_dict
    from data_synth import alignment_sessions

    doc = alignment_sessions(3, n_sessions=2, n_alignments=8).to_dict()
    typo = dict(doc, pixel_conventon="opencv")
    p = tmp_path / "a.json"
    p.write_text(json.dumps(typo))
    code, _, err = _run(capsys, "display", p)
    assert code == 2 and "field `pixel_conventon` is not a known field (did you mean `pixel_convention`?)" in err
    eye = json.loads(json.dumps(doc))
    eye["sessions"][1]["right"]["pixles"] = []
    p.write_text(json.dumps(eye))
    code, _, err = _run(capsys, "display", p)
    assert code == 2 and "field `sessions[1].right.pixles`" in err and "`sessions[1].right.pixels`" in err, err
    with pytest.warns(UserWarning, match="ALIGNMENTS field `pixel_conventon`"):
        sessions, size, _ = read_alignments(typo, strict=False)
    assert size == tuple(doc["image_size"]) and len(sessions) == 2
    screen = DisplayScreen.from_corners([-0.2, -0.1, -1.0], [0.2, -0.1, -1.0], [-0.2, 0.1, -1.0], (640, 480),
                                        [0.0, 0.0, 0.0], eye="left").to_dict()
    bad = {"left": dict(screen, inverse_distanse=1.0)}
    with pytest.raises(ValueError, match=r"field `screens\.left\.inverse_distanse` is not a known field \(did you "
                                         r"mean `screens\.left\.inverse_distance`\?\)"):
        screens_from_dict(bad)
    with pytest.warns(UserWarning, match="inverse_distanse"):
        got = screens_from_dict(bad, strict=False)
    assert got["left"].inverse_distance == pytest.approx(screen["inverse_distance"])
    with pytest.raises(ValueError, match=r"field `screens\.lfet` is not a known field \(did you mean `screens\.left`"):
        screens_from_dict({"lfet": screen})


def test_stored_corners_keys_are_strict_unless_lenient(tmp_path, capsys, corners_json):
    c = tmp_path / "c.json"
    c.write_text(json.dumps(dict(corners_json, rigth={})))
    code, _, err = _run(capsys, "calibrate", "--corners", c, "--no-figures", "-o", tmp_path / "out")
    assert code == 2 and "option `--corners`" in err and "field `rigth` is not a known field (did you mean " \
        "`right`?)" in err, err
    with pytest.warns(UserWarning, match="corners field `rigth`"):
        obj, size, views = load_stored_corners(str(c), strict=False)
    assert size == (640, 480) and len(views["left"]) == len(views["right"]) == 13


def test_report_keys_are_strict_unless_lenient(run_dir, tmp_path, capsys):
    d = json.loads((run_dir / "RESULT.json").read_text())
    d["rms_pxx"] = 1.0
    r = tmp_path / "RESULT.json"
    r.write_text(json.dumps(d))
    code, _, err = _run(capsys, "report", r, "--no-figures", "--problem", run_dir / "PROBLEM.json")
    assert code == 2 and "field `rms_pxx` is not a known field (did you mean `rms_px`?)" in err, err
    p = json.loads((run_dir / "PROBLEM.json").read_text())
    (tmp_path / "PROBLEM.json").write_text(json.dumps(dict(p, fixd={})))
    code, out, err = _run(capsys, "report", r, "--no-figures", "--lenient")
    assert code == 0, err
    assert "warning: RESULT field `rms_pxx`" in err and "`fixd`" in err and "RMS" in out


# ----------------------------------------------------------------------------- the mirror diagnosis

def test_a_valid_near_planar_rig_is_not_blamed_on_pixel_convention(tmp_path, capsys):
    """One of the valid near-planar rigs the mirror diagnosis refused: its linear start's cameras are mirror
    images by chance (the 3-D DLT of near-planar points), but the pixels upside down fit no better."""
    d = json.loads((DATA / "near_planar_mirrored_rig.json").read_text())
    p = tmp_path / "PROBLEM.json"
    p.write_text(json.dumps(d["problem"]))
    code, out, err = _run(capsys, "fit", p, "--json")
    assert code == 0, err
    res = json.loads(out)
    assert res["status"]["converged"] and res["rms_px"] <= 1.05 * d["rms_at_truth"]
    assert any("nearly on one plane; depth is barely determined" in w for w in res["status"]["warnings"])
