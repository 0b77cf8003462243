"""Observation weights in the general fitter (``observations[i].weights``, ``FitProblem.weights``).

Weighted least squares minimises Σ wᵢ‖rᵢ‖². The checks compare problems that different constructions make
equal by that definition alone: weight 0 is the observation left out, weight 2 is the observation listed
twice, and a weight the same for every observation changes nothing but the unit-weight variance. The
derivatives with respect to the weights (``fit_params``) are checked against finite differences in
tests/fit/test_fit.py (test_implicit_derivatives_match_finite_differences).
"""

import copy

import numpy as np
import pytest

import camfit
from fit_scenes import H, W, make_scene


def _scene():
    # 48 points per image, 43 without the five left out: one shape bucket (41–48 rows, camfit/fit/_buckets.py),
    # so that the problems of every test here but the one with extra images run one compiled fit.
    obs, pts, _ = make_scene(np.random.default_rng(3), stereo=True, n_poses=2, n_points=48, noise=0.5)
    return obs, pts


def _rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(np.asarray(b))))


def test_weight_zero_is_the_observation_left_out():
    obs, pts = _scene()
    zero, drop = copy.deepcopy(obs), copy.deepcopy(obs)
    for z, d in zip(zero, drop):
        n = len(z["point_index"])
        z["weights"] = [1.0] * (n - 5) + [0.0] * 5
        d["point_index"], d["pixels"] = d["point_index"][:n - 5], d["pixels"][:n - 5]
    # The dropped points' pixels are moved far off: with weight 0 they must not matter at all.
    for z in zero:
        z["pixels"] = [list(p) for p in z["pixels"][:-5]] + [[p[0] + 80.0, p[1] - 60.0] for p in z["pixels"][-5:]]
    model = camfit.FitModel()
    rz = camfit.fit(camfit.make_problem(pts, zero, (W, H)), model)
    rd = camfit.fit(camfit.make_problem(pts, drop, (W, H)), model)
    assert rz.converged and rd.converged
    assert _rel(rz.theta, rd.theta) < 1e-9
    assert rz.rms_px == pytest.approx(rd.rms_px, rel=1e-9)          # over the observations in use
    assert rz.sigma2 == pytest.approx(rd.sigma2, rel=1e-9)          # the same degrees of freedom
    for k, v in rd.stddev.items():
        assert rz.stddev[k] == pytest.approx(v, rel=1e-6), k
    assert len(rz.outliers) == 0                                    # weight-0 points are no outliers


def test_weight_two_counts_an_observation_twice():
    obs, pts = _scene()
    doubled, twice = copy.deepcopy(obs), copy.deepcopy(obs)
    extra = []
    for i, (o, t) in enumerate(zip(doubled, twice)):
        n = len(o["point_index"])
        o["weights"] = [2.0] * 10 + [1.0] * (n - 10)
        # The same ten observations again, as a second image of the same eye and rig pose.
        extra.append(dict(eye=t["eye"], rig_pose=t["rig_pose"], point_index=t["point_index"][:10],
                          pixels=t["pixels"][:10]))
    model = camfit.FitModel()
    rw = camfit.fit(camfit.make_problem(pts, doubled, (W, H)), model)
    rt = camfit.fit(camfit.make_problem(pts, twice + extra, (W, H)), model)
    assert rw.converged and rt.converged
    assert _rel(rw.theta, rt.theta) < 1e-8


def test_a_common_weight_changes_only_the_unit_weight_variance():
    obs, pts = _scene()
    model = camfit.FitModel()
    base = camfit.fit(camfit.make_problem(pts, obs, (W, H)), model)
    four = copy.deepcopy(obs)
    for o in four:
        o["weights"] = [4.0] * len(o["point_index"])
    r4 = camfit.fit(camfit.make_problem(pts, four, (W, H)), model)
    assert _rel(r4.theta, base.theta) < 1e-10
    assert r4.sigma2 == pytest.approx(4.0 * base.sigma2, rel=1e-9)
    assert _rel(r4.covariance, base.covariance) < 1e-8
    assert r4.rms_px == pytest.approx(base.rms_px, rel=1e-12)      # pixels, not weighted pixels


@pytest.mark.parametrize("bad, what", [([-1.0], "≥ 0"), ([float("nan")], "finite"), (None, "hold")])
def test_bad_weights_are_refused_by_name(bad, what):
    obs, pts = _scene()
    n = len(obs[0]["point_index"])
    obs[0]["weights"] = [1.0] * (n - 1) + bad if bad is not None else [1.0] * (n - 1)
    with pytest.raises(ValueError, match=r"observations\[0\]\.weights") as err:
        camfit.make_problem(pts, obs, (W, H))
    assert what in str(err.value)


def test_bad_weights_to_fit_params_are_refused_by_name():
    obs, pts = _scene()
    prob = camfit.make_problem(pts, obs, (W, H))
    w = np.ones(prob.structure.n_obs)
    w[4] = -0.5
    with pytest.raises(ValueError, match=r"argument `weights` must be finite and ≥ 0"):
        camfit.fit_params(prob, camfit.FitModel(), weights=w)
    with pytest.raises(ValueError, match=r"argument `weights` must have shape"):
        camfit.fit_params(prob, camfit.FitModel(), weights=w[:-1])


def test_too_few_weighted_points_are_refused():
    obs, pts = _scene()
    obs[1]["weights"] = [1.0] * 5 + [0.0] * (len(obs[1]["point_index"]) - 5)
    with pytest.raises(ValueError, match=r"observations\[1\]` sees 5 points of weight > 0"):
        camfit.fit(camfit.make_problem(pts, obs, (W, H)))
