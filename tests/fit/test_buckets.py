"""Shape buckets (camfit/fit/_buckets.py): problems of different sizes with the same images share one
compiled program, and each still reaches its own optimum (here cv2.solvePnP's, the reference)."""

import numpy as np

import camfit
from camfit._compile_cache import bucket_size
from camfit.fit._fit import _jitted_core
from fit_scenes import FRUSTUM_L, H, W, make_scene

TANS = ("tan_left", "tan_right", "tan_down", "tan_up")


def test_bucket_ladder_pads_by_at_most_a_quarter():
    sizes = [bucket_size(n, 8, per_octave=4) for n in range(1, 600)]
    assert all(b >= n for n, b in zip(range(1, 600), sizes))
    assert all(b <= max(8, 1.25 * n) for n, b in zip(range(1, 600), sizes))
    assert len(set(sizes)) <= 4 * 7 + 1                 # four sizes an octave from 8 to 640
    assert [bucket_size(n, 8, per_octave=4) for n in (49, 54, 56, 57, 60, 64, 65)] == [56, 56, 56, 64, 64, 64, 80]


def test_problems_of_other_sizes_share_the_program_and_match_solvepnp():
    import cv2

    obs, pts, _ = make_scene(np.random.default_rng(5), stereo=False, n_points=30, noise=0.5)
    fixed = {f"frustum.mono.{t}": float(v) for t, v in zip(TANS, np.asarray(FRUSTUM_L[:4]) / -FRUSTUM_L[4])}
    model = camfit.FitModel(stereo="mono", fixed=fixed)
    K = np.asarray(camfit.frustum_to_intrinsics(FRUSTUM_L, (W, H)))
    misses = []
    for n in (30, 29):                                  # both in the bucket of 32 rows (29…32)
        ob = [dict(obs[0], point_index=obs[0]["point_index"][:n], pixels=obs[0]["pixels"][:n])]
        res = camfit.fit(camfit.make_problem(pts, ob, (W, H)), model, restarts=False)
        misses.append(_jitted_core.cache_info().misses)
        sel = np.asarray(ob[0]["point_index"])
        ok, rvec, tvec = cv2.solvePnP(pts[sel], np.asarray(ob[0]["pixels"]), K, None,
                                      flags=cv2.SOLVEPNP_ITERATIVE)
        pose = camfit.result_to_dict(res)["eyes"]["mono"]["opencv"]["poses"][0]
        assert ok and res.converged
        assert res.residuals_px.shape == (n, 2)         # the problem's own observations, not the padding
        assert np.max(np.abs(np.array(pose["rvec"]) - rvec.ravel())) < 1e-6
        assert np.max(np.abs(np.array(pose["tvec"]) - tvec.ravel())) < 1e-6
    assert misses[1] == misses[0]                       # the second size compiled nothing new
