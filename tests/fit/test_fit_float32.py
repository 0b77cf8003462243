"""float32 fits with jax's x64 on (as the test suite runs): the optimistix trust-region solvers used to
fail on a float64 scalar in their state ("structures do not match")."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import camfit
from fit_scenes import H, W, make_scene


@pytest.mark.parametrize("solver", ["optimistix.levenberg_marquardt", "optimistix.dogleg"])
def test_float32_fit_reaches_the_float64_optimum(solver):
    # 12 points: the float64 reference is then the program of tests/fit/test_fit.py's one-pose stereo fits
    # (the suite's workers share compiled programs through the persistent cache).
    obs, pts, truth = make_scene(np.random.default_rng(0), stereo=True, n_points=12, noise=0.3)
    prob = camfit.make_problem(pts, obs, (W, H))
    r64 = camfit.fit(prob, camfit.FitModel(stereo="ipd"))
    r32 = camfit.fit(prob, camfit.FitModel(stereo="ipd"), dtype=jnp.float32, solver=solver)
    assert r32.converged and r32.theta.dtype == np.float32
    # float32's rounding of 0.3 px-noise pixels moves the optimum by far less than σ(ipd).
    assert abs(r32.param("ipd") - r64.param("ipd")) < 0.01 * r64.stddev["ipd"]
    assert abs(r32.rms_px - r64.rms_px) < 1e-5
