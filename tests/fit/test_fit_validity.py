"""Issue 12, the general fitter: a result that is no camera is never "converged"; bad models, options and
observations are refused by name before any fit (defects 1, 2, 8, 12, 13, 14)."""

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

import camfit
from camfit.fit._result import make_result
from fit_scenes import H, W, make_scene


@pytest.fixture(scope="module")
def mono():
    # 12 points, the default model: the program of tests/fit/test_fit.py's mono fits (the suite's workers share
    # compiled programs through the persistent cache).
    rng = np.random.default_rng(12)
    obs, pts, truth = make_scene(rng, stereo=False, n_points=12, noise=0.3)
    prob = camfit.make_problem(pts, obs, (W, H))
    return obs, pts, prob, camfit.fit(prob, camfit.FitModel(), restarts=False)


def test_an_invalid_frustum_is_never_converged(mono):
    """Defect 1: fy < 0 (tan_down > tan_up) came back as converged. The same solver output with the
    tangents swapped is reported not converged, with the reason, and with no standard deviations."""
    _, _, prob, res = mono
    assert res.converged and all(v is not None for v in res.stddev.values())
    lay = res.layout
    theta = res.theta.copy()
    td, tu = lay.index("frustum.mono.tan_down"), lay.index("frustum.mono.tan_up")
    theta[td], theta[tu] = theta[tu], theta[td]
    bad = make_result(prob, res.model, lay, res.solver, theta, res.qref, True, 5, 0)
    assert not bad.converged
    assert "tan_down" in bad.reason and "fy ≤ 0" in bad.reason
    assert all(v is None for v in bad.stddev.values())
    assert camfit.result_to_dict(bad)["status"]["converged"] is False
    theta = res.theta.copy()
    theta[lay.index("rig_pose[0].position.x")] = np.nan
    assert not make_result(prob, res.model, lay, res.solver, theta, res.qref, True, 5, 0).converged


@pytest.mark.parametrize("fixed, match", [
    ({"frustum.shared.tan_left": 0.5, "frustum.shared.tan_right": -0.5}, r"fixed\.frustum\.shared\.tan_left"),
    ({"frustum.mono": [0.1, 0.2, 0.3, -0.3, -0.1, -100.0]}, r"fixed\.frustum\.mono\.tan_down"),
    ({"ipd": -0.064}, r"`fixed\.ipd` must not be negative"),
    ({"ipd": "abc"}, r"`fixed\.ipd` must be a number"),
    ({"ipd": float("nan")}, r"`fixed\.ipd` must hold finite"),
])
def test_fixed_values_are_checked_like_make_frustum(fixed, match):
    """Defect 2 (and 10's `fixed.ipd: "abc"`): make_frustum refuses l ≥ r; FitModel did not."""
    with pytest.raises(ValueError, match=match):
        camfit.FitModel(fixed=fixed)
    with pytest.raises(ValueError):
        camfit.make_frustum(0.5, -0.5, -0.4, 0.4, -0.1, -100.0)


def test_options_are_checked(mono):
    _, _, prob, _ = mono
    for kw, match in ((dict(max_steps=0), "max_steps"), (dict(max_steps=-3), "max_steps"),
                      (dict(tol=-1e-9), "tol"), (dict(tol=float("nan")), "tol")):
        with pytest.raises(ValueError, match=f"`{match}`"):
            camfit.fit(prob, camfit.FitModel(), **kw)


def test_bad_observations_are_refused_by_field(mono):
    """Defect 8: image size (0, 0) and identical pixels reached the SVD ("SVD did not converge"); a
    non-dict observation raised AttributeError. Defect 12: one image listed twice was accepted."""
    obs, pts, _, _ = mono
    with pytest.raises(ValueError, match="`image_size`"):
        camfit.make_problem(pts, obs, (0, 0))
    with pytest.raises(ValueError, match=r"`observations\[1\]` must be an object"):
        camfit.make_problem(pts, [obs[0], "left"], (W, H))
    same = dict(obs[0], pixels=[[10.0, 20.0]] * len(obs[0]["pixels"]))
    with pytest.raises(ValueError, match=r"`observations\[0\]\.pixels` is degenerate: all pixels are the same"):
        camfit.make_problem(pts, [same], (W, H))
    line = dict(obs[0], pixels=[[10.0 + i, 20.0 + 2 * i] for i in range(len(obs[0]["pixels"]))])
    with pytest.raises(ValueError, match="one line"):
        camfit.make_problem(pts, [line], (W, H))
    with pytest.raises(ValueError, match=r"`observations\[1\]` repeats `observations\[0\]`"):
        camfit.make_problem(pts, [obs[0], dict(obs[0])], (W, H))


def test_a_mirror_image_is_named(mono):
    """Defect 14: rows flipped (the wrong pixel convention) iterated to RMS 4.5e14 px; the linear start's
    camera is a mirror image (det < 0), and the fit says so. The right convention fits."""
    obs, pts, _, res = mono
    flipped = [dict(o, pixels=[[u, (H - 1) - v] for u, v in o["pixels"]]) for o in obs]
    with pytest.raises(ValueError, match="mirror image.*`pixel_convention`"):
        camfit.fit(camfit.make_problem(pts, flipped, (W, H)), camfit.FitModel(), restarts=False)
    # The same pixels read in the seed's convention are the original ones again.
    prob = camfit.make_problem(pts, flipped, (W, H), pixel_convention="lavalle")
    np.testing.assert_allclose(prob.pixels, camfit.make_problem(pts, obs, (W, H)).pixels, atol=1e-12)
    assert dataclasses.replace(res).converged


def _six_point_rig(rig: int):
    """(the problem, the stored record) of tests/fit/data/six_point_rig_{rig}.json: 6 points per eye."""
    d = json.loads((Path(__file__).parent / "data" / f"six_point_rig_{rig}.json").read_text())
    return camfit.make_problem(d["points"], d["observations"], d["image_size"]), d


@pytest.mark.parametrize("rig", [7, 10])
def test_doubtful_cold_start_tries_more_starts(rig):
    """Defect 4: 6 points per eye, unknown IPD, frustum and pose. The linear start's fit did not converge
    and the one restart (a 90° frustum) converged to a local minimum (RMS 9.8 and 39 px, against 0.98 and
    0.62 px at the true parameters), reported converged. With the grid of field-of-view starts (each
    image's pose by the PnP with that K) the fit reaches the optimum and says which start won. (Since the
    linear start stopped reweighting errors that are no gross outliers, its own fit reaches the optimum on
    rig 10 as well, and is kept there: the test asks that the further starts are tried and the best kept.)"""
    prob, d = _six_point_rig(rig)
    res = camfit.fit(prob, camfit.FitModel())
    assert res.converged and res.rms_px <= 1.05 * d["rms_at_truth"]
    # The grid's five starts were tried (and, where the linear start's fit ran out of steps, that fit with more
    # steps), the warning counts them, and names the one kept.
    said = [m for w in res.warnings if (m := re.search(r"(\d+) more starts were tried \((.*)\); kept: (.*)\.$", w))]
    assert len(said) == 1, res.warnings
    n, names, kept = int(said[0][1]), said[0][2].split(", "), said[0][3]
    assert n == len(names) and {f"fov {f:g}° start" for f in (8, 25, 60, 90, 120)} <= set(names)
    assert kept == res.start
    assert camfit.result_to_dict(res)["status"]["start"] == res.start
    assert abs(res.param("ipd") - d["ipd"]) < 0.02


def test_a_fit_out_of_steps_is_continued_before_other_starts():
    """A linear start's fit that ran out of steps (``max_steps=3`` on a scene that needs 8: six-point rig 7) is
    in a slow valley, not at a bad start: the first further start is that fit with more steps, and the fit kept
    is the optimum that the linear start's fit reaches with enough steps (its cost to 1e-9 relative), converged.
    (The rig of test_doubtful_cold_start_tries_more_starts: its fits' start and report programs serve here.)"""
    prob = _six_point_rig(7)[0]
    # The reference: the linear start's fit with the steps the further starts get (5 × 3: one program for both).
    ref = camfit.fit(prob, camfit.FitModel(), max_steps=15, restarts=False)
    assert ref.converged and ref.iterations > 3
    res = camfit.fit(prob, camfit.FitModel(), max_steps=3)
    said = [m for w in res.warnings if (m := re.search(r"more starts were tried \((.*)\); kept", w))]
    assert said and said[0][1].split(", ")[0] == "linear start with more steps", res.warnings
    assert res.converged and abs(res.cost - ref.cost) <= 1e-9 * ref.cost


def test_a_converged_worse_minimum_does_not_replace_a_better_fit_out_of_steps(mono):
    """The rule by which ``fit`` keeps a further start (``_better_start``), on one real fit's result given other
    costs and reasons: a converged fit replaces one that ran out of steps only with a lower cost (a rational8
    board, BENCHMARKS.md session 20, kept a converged 1.31 px minimum over a 0.41 px fit still descending),
    and replaces a diverged one whatever its cost; of two fits out of steps the lower one is kept."""
    from camfit.fit._fit import _better_start

    res = mono[3]
    c = res.cost

    def as_(converged, reason, cost):
        return dataclasses.replace(res, converged=converged, reason=reason, cost=cost, warnings=[])

    out = as_(False, "max_steps reached", c)
    assert not _better_start(as_(True, "converged", 3 * c), out)
    assert _better_start(as_(True, "converged", 0.5 * c), out)
    assert _better_start(as_(True, "converged", 3 * c), as_(False, "diverged or singular", c))
    assert _better_start(as_(False, "max_steps reached", 0.5 * c), out)
    assert not _better_start(as_(False, "max_steps reached", 3 * c), out)
    assert not _better_start(as_(False, "max_steps reached", 0.5 * c), as_(True, "converged", c))
    behind = dataclasses.replace(out, warnings=["2 observed points lie behind their eye in the fitted model."])
    assert _better_start(as_(True, "converged", 3 * c), behind)


# ---- issue 36: fit's arguments by name; a fit no camera could have made is never "converged"

def test_fit_refuses_what_is_no_problem_model_or_float_dtype(mono):
    """`fit` given a dict raised an AttributeError, and `dtype=int32` a TypeError from inside lax.while_loop."""
    _, _, prob, _ = mono
    with pytest.raises(ValueError, match="argument `problem` must be a FitProblem"):
        camfit.fit({"points": [], "observations": []})
    with pytest.raises(ValueError, match="argument `model` must be a FitModel"):
        camfit.fit(prob, {"stereo": "ipd"})
    for dt in (np.int32, "int64", bool, "no such type"):
        with pytest.raises(ValueError, match="argument `dtype` must be a floating dtype"):
            camfit.fit(prob, dtype=dt)


def _checked(prob, res, theta=None, qref=None):
    from camfit.fit._sanity import checked_result

    theta = res.theta if theta is None else theta
    qref = res.qref if qref is None else qref
    raw = make_result(prob, res.model, res.layout, res.solver, theta, qref, True, 5, 0)
    assert raw.converged      # the solver's own test and ``invalid_parameters`` pass: only the new check refuses
    return checked_result(raw, prob, res.model)


def test_a_sound_fit_passes_the_plausibility_checks(mono):
    from camfit.fit._sanity import plausibility, unexplained_share

    _, _, prob, res = mono
    assert res.converged and plausibility(res, prob) == []
    assert unexplained_share(res, prob) < 0.01        # residuals ~0.3 px against pixels spread over ~100 px


def test_a_collapsed_focal_length_is_never_converged(mono):
    """`camfit fit` on random pixels said "converged" with fx = fy = 0. Tangents ±1e4 (fx = 640/2e4 = 0.032 px,
    a 179.99° field of view) are a camera to ``invalid_parameters`` (l < r); the plausibility check refuses it."""
    _, _, prob, res = mono
    theta = res.theta.copy()
    for name, v in (("tan_left", -1e4), ("tan_right", 1e4)):
        theta[res.layout.index(f"frustum.mono.{name}")] = v
    bad = _checked(prob, res, theta)
    assert not bad.converged and bad.reason.startswith("invalid result:")
    assert "frustum.mono: the focal length collapsed, fx 0.032 px" in bad.reason
    assert all(v is None for v in bad.stddev.values())
    assert camfit.result_to_dict(bad)["status"]["converged"] is False


def test_points_behind_the_eye_are_never_converged(mono):
    """The fitted eye turned by π about its own y axis sees every point behind it."""
    _, _, prob, res = mono
    turn = np.asarray(camfit.quat_multiply(res.qref, np.array([0.0, 0.0, 1.0, 0.0])))
    bad = _checked(prob, res, qref=turn)
    assert not bad.converged and f"{prob.structure.n_obs} of {prob.structure.n_obs} observed points lie behind" \
        in bad.reason


def test_residuals_as_large_as_the_pixels_spread_are_never_converged(mono):
    """The sound fit's model against uniformly random pixels: its median residual is about the pixels' own
    spread (``UNEXPLAINED``)."""
    _, _, prob, res = mono
    rng = np.random.default_rng(0)
    rand = dataclasses.replace(prob, pixels=rng.uniform((0, 0), (W, H), prob.pixels.shape))
    bad = _checked(rand, res)
    assert not bad.converged and "the model explains little" in bad.reason


def test_an_ipd_held_at_zero_on_stereo_data_is_warned():
    """A fixed `ipd = 0` on stereo data converged at 5.33 px RMS (noise 0.5 px) with no warning."""
    from camfit.fit._sanity import boundary_warnings

    obs, pts, truth = make_scene(np.random.default_rng(5), stereo=True, n_points=20, noise=0.5)
    prob = camfit.make_problem(pts, obs, (W, H))
    held = camfit.fit(prob, camfit.FitModel(fixed={"ipd": 0.0}), restarts=False)
    assert any("IPD is held at 0" in w for w in held.warnings), held.warnings
    assert held.rms_px > 3 * 0.5      # the warning is about a real misfit: the pixel noise is 0.5 px
    assert boundary_warnings(held, camfit.FitModel(fixed={"ipd": truth["ipd"]})) == []
    assert boundary_warnings(held, camfit.FitModel()) == []
