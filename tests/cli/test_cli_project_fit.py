"""The command-line contracts of `camfit project` and `camfit fit` (issues 2 and 3)."""

import copy
import json

import numpy as np
import pytest

import camfit
from camfit.cli.main import main
from fit_scenes import FRUSTUM_L, H, W, make_scene

SCENE = {
    "image_size": [640, 480],
    "eye": {"position": [0.1, 1.6, 2.0], "look_at": {"target": [0.0, 1.0, 0.0], "up": [0.0, 1.0, 0.0]}},
    "frustum": {"l": -0.1, "r": 0.12, "b": -0.08, "t": 0.09, "n": -0.1, "f": -100.0},
    "ipd": 0.064,
    "which": "right",
    "points": [[0.0, 1.0, 0.0], [0.2, 1.1, -0.3], [0.0, 1.6, 3.0], [5.0, 1.0, 0.0]],
}


def run_cli(tmp_path, capsys, doc, *extra, name="scene.json", cmd="project"):
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    code = main([cmd, str(p), *extra])
    out, err = capsys.readouterr()
    return code, out, err


def test_project_matches_opencv_and_flags_points(tmp_path, capsys):
    import cv2

    code, out, err = run_cli(tmp_path, capsys, SCENE)
    assert code == 0, err
    d = json.loads(out)
    pts = np.array(SCENE["points"])
    T = camfit.look_at(np.array(SCENE["eye"]["position"]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    fr = np.array([SCENE["frustum"][k] for k in "lrbtnf"])
    cam = camfit.eye_to_opencv(T, fr, (640, 480), ipd=0.064, which="right")
    uv, _ = cv2.projectPoints(pts[[0, 1, 3]], np.asarray(cam.rvec), np.asarray(cam.tvec), np.asarray(cam.K), None)
    got = np.array([d["pixels"][i] for i in (0, 1, 3)])
    assert np.max(np.abs(got - uv[:, 0])) < 1e-9
    # Point 2 is behind the eye: never projected; point 3 is in front but outside the frustum.
    assert d["in_front"] == [True, True, False, True]
    assert d["pixels"][2] == [None, None] and d["ndc_z"][2] is None
    assert d["in_frustum"] == [True, True, False, False]
    # Seed pixels are OpenCV's flipped: v_seed = (H − 1) − v.
    assert abs(d["pixels_seed"][0][1] - (479 - d["pixels"][0][1])) < 1e-12


def test_project_with_quaternion_equals_look_at(tmp_path, capsys):
    R = camfit.camera.look_at_rotation(np.array([0.1, 1.6, 2.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    q = np.asarray(camfit.quat_from_matrix(R)).tolist()
    s2 = copy.deepcopy(SCENE)
    s2["eye"] = {"position": [0.1, 1.6, 2.0], "quaternion_wxyz": q}
    _, out1, _ = run_cli(tmp_path, capsys, SCENE)
    _, out2, _ = run_cli(tmp_path, capsys, s2, name="s2.json")
    a, b = json.loads(out1)["pixels"][0], json.loads(out2)["pixels"][0]
    assert np.max(np.abs(np.array(a) - np.array(b))) < 1e-9


@pytest.mark.parametrize("edit, field", [
    (lambda s: s.pop("points"), "points"),
    (lambda s: s["eye"].pop("position"), "eye.position"),
    (lambda s: s["eye"].update(position=[0.0, 1.0]), "eye.position"),
    (lambda s: s["points"].__setitem__(1, [0.0, float("nan"), 1.0]), "points[1][1]"),
    (lambda s: s["frustum"].update(n=0.1), "frustum.n"),
    (lambda s: s["frustum"].update(l=0.2), "frustum.l"),
    (lambda s: s["frustum"].update(f=-0.01), "frustum.f"),
    (lambda s: s["eye"]["look_at"].update(target=[0.1, 1.6, 2.0]), "eye.look_at.target"),
    (lambda s: s.update(which="middle"), "which"),
    (lambda s: s.pop("ipd"), "ipd"),
    (lambda s: s.update(image_size=[640, -1]), "image_size"),
])
def test_project_bad_input_one_line_naming_the_field(tmp_path, capsys, edit, field):
    s = copy.deepcopy(SCENE)
    edit(s)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(s).replace("NaN", "NaN"))
    code = main(["project", str(p)])
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and f"`{field}`" in err


def test_fit_cli_writes_result_and_refuses_bad_problems(tmp_path, capsys):
    rng = np.random.default_rng(3)
    obs, pts, truth = make_scene(rng, stereo=True, n_points=15)
    doc = {"image_size": [W, H], "points": pts.tolist(), "observations": obs, "model": {"stereo": "ipd"}}
    out_path = tmp_path / "result.json"
    code, out, err = run_cli(tmp_path, capsys, doc, "-o", str(out_path), name="problem.json", cmd="fit")
    assert code == 0, err
    d = json.loads(out_path.read_text())
    assert abs(d["ipd"] - truth["ipd"]) < 1e-9
    assert abs(d["eyes"]["left"]["fov"]["angle_left"] - np.arctan(FRUSTUM_L[0] / -FRUSTUM_L[4])) < 1e-9
    assert set(d["unidentifiable"]) == {"frustum.shared.near", "frustum.shared.far"}
    assert len(d["rig_poses"]) == 1 and len(d["eyes"]["left"]["opencv"]["poses"]) == 1
    # Bad problems: one line naming the field, exit 2, never a traceback.
    bad = copy.deepcopy(doc)
    bad["observations"][0]["point_index"][0] = 999
    code, out, err = run_cli(tmp_path, capsys, bad, name="bad.json", cmd="fit")
    assert code == 2 and "point_index" in err and len(err.strip().splitlines()) == 1
    bad = copy.deepcopy(doc)
    bad["observations"][1]["pixels"] = bad["observations"][1]["pixels"][:3]
    code, out, err = run_cli(tmp_path, capsys, bad, name="bad2.json", cmd="fit")
    assert code == 2 and "pixels" in err
    bad = copy.deepcopy(doc)
    bad["model"]["stereo"] = "wide"
    code, out, err = run_cli(tmp_path, capsys, bad, name="bad3.json", cmd="fit")
    assert code == 2 and "model.stereo" in err


# ---- issue 36: strict PROBLEM/RESULT fields; `camfit fit` on random pixels is never "converged"

def _small_problem():
    obs, pts, _ = make_scene(np.random.default_rng(3), stereo=True, n_points=15)
    return {"image_size": [W, H], "points": pts.tolist(), "observations": obs, "model": {"stereo": "ipd"}}


@pytest.mark.parametrize("path, key, field, hint", [
    (("model",), "stero", "model.stero", "model.stereo"),
    ((), "fixd", "fixd", "fixed"),
    (("observations", 1), "weigths", "observations[1].weigths", "observations[1].weights"),
])
def test_fit_cli_refuses_an_unknown_field_with_the_nearest_one(tmp_path, capsys, path, key, field, hint):
    """A typo of an optional field (`model.stero`, `fixd`) was ignored, exit 0: the IPD was not held."""
    doc = _small_problem()
    at = doc
    for p in path:
        at = at[p]
    at[key] = {"ipd": 0.06} if key == "fixd" else ("free" if key == "stero" else [1.0] * 15)
    code, out, err = run_cli(tmp_path, capsys, doc, name="typo.json", cmd="fit")
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1, err
    assert f"field `{field}` is not a known field (did you mean `{hint}`?)" in err
    code, out, err = run_cli(tmp_path, capsys, doc, "--lenient", name="typo.json", cmd="fit")
    assert code == 0 and "status: converged" in out
    assert f"warning: PROBLEM field `{field}` is not a known field and is ignored." in err


def test_problem_and_result_readers_are_strict_with_an_escape():
    from camfit.fit import problem_from_dict
    from camfit.fit._formats import check_result_dict

    doc = _small_problem()
    doc["model"]["frustrum"] = "per_eye"
    with pytest.raises(ValueError, match=r"`model\.frustrum` is not a known field \(did you mean `model\.frustum`"):
        problem_from_dict(doc)
    with pytest.warns(UserWarning, match="`model.frustrum`"):
        prob, model = problem_from_dict(doc, strict=False)
    assert model.frustum == "shared"        # ignored, not read as the field it resembles
    del doc["model"]["frustrum"]
    prob, model = problem_from_dict(doc)
    d = json.loads(json.dumps(camfit.result_to_dict(camfit.fit(prob, model))))
    assert check_result_dict(d) is d        # every field that result_to_dict writes is known
    d["rms_pix"] = 1.0
    with pytest.raises(ValueError, match=r"`rms_pix` is not a known field \(did you mean `rms_px`"):
        check_result_dict(d)
    d.pop("rms_pix")
    d["status"]["convergd"] = True
    with pytest.raises(ValueError, match=r"`status\.convergd`.*`status\.converged`"):
        check_result_dict(d)
    assert check_result_dict(d, strict=False) is d


def test_fit_cli_on_uniformly_random_pixels_exits_1(tmp_path, capsys):
    """`camfit synth` with its pixels replaced by uniform random ones: `camfit fit` said "converged" (exit 0)
    with the focal lengths collapsed and the points behind the eye. It must exit 1, saying why."""
    assert main(["synth", "mono", "-o", str(tmp_path / "s")]) == 0
    capsys.readouterr()
    doc = json.loads((tmp_path / "s" / "PROBLEM.json").read_text())
    rng = np.random.default_rng(0)
    Wd, Hd = doc["image_size"]
    for ob in doc["observations"]:
        ob["pixels"] = rng.uniform((0, 0), (Wd, Hd), (len(ob["pixels"]), 2)).tolist()
    code, out, err = run_cli(tmp_path, capsys, doc, "--json", name="random.json", cmd="fit")
    assert code == 1, out
    st = json.loads(out)["status"]
    assert st["converged"] is False
    assert any("cannot have taken these pictures" in w for w in st["warnings"]), st["warnings"]


def test_fit_summary_gives_a_wide_lens_terms_not_its_tangents_angles():
    """For a wide lens the frustum's tangents are K's, not the lens' field of view: the summary prints the lens'
    terms as RESULT.json names them (``eyes.<eye>.opencv.lens``) and no fov° that would mislead."""
    from camfit.cli.fit import summary

    eye = dict(fov=dict(angle_left=-0.9, angle_right=0.9, angle_up=0.7, angle_down=-0.7),
               opencv=dict(K=[[230.0, 0, 322.0], [0, 231.0, 238.0], [0, 0, 1]], dist=[0.02, -0.01, 0.003, -0.001],
                           lens=dict(k1=0.02, k2=-0.01, k3=0.003, k4=-0.001), poses=[]))
    d = dict(status=dict(converged=True, iterations=9, reason="converged", solver="s", warnings=[]), rms_px=0.4,
             rank=12, n_free=12, ipd=None, eyes=dict(mono=eye), rig_poses=[], unidentifiable=[], outliers=[],
             model=dict(distortion="fisheye"))
    line = summary(d).splitlines()[2]
    assert line == ("mono eye: fx=230.0000 fy=231.0000 cx=322.0000 cy=238.0000  fisheye lens k1=0.02 k2=-0.01 "
                    "k3=0.003 k4=-0.001")


def test_a_command_imports_only_its_own_module_and_not_opencv():
    """``camfit fit …`` builds the parser of ``fit`` alone (``--cache-dir``'s value is not the command): the other
    commands' modules, and OpenCV, which some import, stay unloaded; ``camfit --help`` still lists every command."""
    import subprocess
    import sys

    code = ("import sys; from camfit.cli.main import build_parser, _command_of\n"
            "assert _command_of(['--cache-dir', 'fit', '--no-cache', 'fit', 'P.json']) == 'fit'\n"
            "assert _command_of(['--help']) is None and _command_of(['nosuch']) is None\n"
            "p = build_parser(_command_of(['fit', 'P.json']))\n"
            "print('cv2' in sys.modules, sorted(m for m in sys.modules if m.startswith('camfit.cli.')))\n"
            "print(sorted(build_parser()._subparsers._group_actions[0].choices))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.splitlines()
    assert out[0] == "False ['camfit.cli.fit', 'camfit.cli.main']"
    assert out[1] == str(sorted(("demo", "project", "fit", "synth", "calibrate", "board", "mesh", "report", "bench",
                                 "display")))
