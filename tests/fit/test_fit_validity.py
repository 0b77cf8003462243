"""Issue 12, the general fitter: a result that is no camera is never "converged"; bad models, options and
observations are refused by name before any fit (defects 1, 2, 8, 12, 13, 14)."""

import dataclasses

import numpy as np
import pytest

import camfit
from camfit.fit._result import make_result
from fit_scenes import H, W, make_scene


@pytest.fixture(scope="module")
def mono():
    rng = np.random.default_rng(12)
    obs, pts, truth = make_scene(rng, stereo=False, n_points=14, noise=0.3)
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
    prob = camfit.make_problem(pts, flipped, (W, H), pixel_convention="seed")
    np.testing.assert_allclose(prob.pixels, camfit.make_problem(pts, obs, (W, H)).pixels, atol=1e-12)
    assert dataclasses.replace(res).converged


@pytest.mark.parametrize("rig", [7, 10])
def test_doubtful_cold_start_tries_more_starts(rig):
    """Defect 4: 6 points per eye, unknown IPD, frustum and pose. The linear start's fit did not converge
    and the one restart (a 90° frustum) converged to a local minimum (RMS 9.8 and 39 px, against 0.98 and
    0.62 px at the true parameters), reported converged. With the grid of field-of-view starts (each
    image's pose by the PnP with that K) the fit reaches the optimum and says which start won. (Since the
    linear start stopped reweighting errors that are no gross outliers, its own fit reaches the optimum on
    rig 10 as well, and is kept there: the test asks that the further starts are tried and the best kept.)"""
    import json
    from pathlib import Path

    d = json.loads((Path(__file__).parent / "data" / f"six_point_rig_{rig}.json").read_text())
    prob = camfit.make_problem(d["points"], d["observations"], d["image_size"])
    res = camfit.fit(prob, camfit.FitModel())
    assert res.converged and res.rms_px <= 1.05 * d["rms_at_truth"]
    assert any("5 more starts were tried" in w and f"kept: {res.start}" in w for w in res.warnings)
    assert camfit.result_to_dict(res)["status"]["start"] == res.start
    assert abs(res.param("ipd") - d["ipd"]) < 0.02
